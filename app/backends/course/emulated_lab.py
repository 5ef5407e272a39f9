"""The lab as the bridge sees it, EMULATED: the PyBullet arena as the plant, the course API
emulation (`emulation`) as `core.interfaces`, the emulated topics as the wrist camera's.

`python -m app.backends.course.bridge --emulate SETTINGS.json` serves this exactly as it serves
the lab (`bridge.LabCourse`): the same calls, the same wire. Being a simulation it also answers
`emulation.*` calls that the lab has no counterpart for: the start signal, the world's truth for
the perception statistics, the referee's score, the safety monitor and the report sections.
Python 3.11, with this project's packages (it is the simulator's side, not the lab's).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from app.backends.course import adapter as franka
from app.backends.course import emulation as emu
from app.backends.sim import SimRobot, SimWorld, realism
from app.backends.sim.faults import FaultInjector
from app.backends.sim.referee import score
from settings.model import Settings
from states.robot import CameraUnavailable


def camera_offset(settings: Settings) -> np.ndarray:
    o = settings.offsets
    return np.array([o.camera_x, o.camera_y, o.camera_z])


class CourseEmulation:
    """The course API EMULATION around one SimRobot plant: arm, camera, detector, topics and
    the adapter's image source, wired as on the lab machine (not the robot)."""

    def __init__(self, plant: SimRobot, settings: Settings):
        from app.perception import Perception

        f = settings.franka
        self.arm = emu.EmulatedArmController(plant)
        self.topics = emu.Topics()
        self.camera = emu.EmulatedCamera(plant, self.topics, f.image_topic, f.camera_info_topic,
                                         f.emulated_encoding)
        lab_pipeline = Perception(settings.arena, settings.team)
        self.detector = emu.EmulatedObjectDetector(self.camera, lab_pipeline.estimate)
        # the adapter's image source: the hardware's decoding, fed by the emulated topics
        self.image_source = franka.ImageSource(poll=self.publish)
        self.topics.subscribe(f.image_topic, self.image_source.on_image)
        self.topics.subscribe(f.camera_info_topic, self.image_source.on_info)
        self.settings = settings

    def publish(self) -> None:
        """A frame on the topics, or none while the camera is dark (a fault): the image source
        keeps the last one it had, as rospy's subscriber does."""
        try:
            self.camera.publish()
        except CameraUnavailable:
            pass

    def startup_check(self) -> np.ndarray:
        return franka.startup_check(self.arm, self.detector, self.image_source,
                                    self.arm.get_time, self.arm.sleep,
                                    self.settings.franka.startup_timeout_s)

    def robot(self, T_ee_camera: np.ndarray) -> franka.FrankaRobot:
        """The unchanged adapter over the emulation (its clock starts now)."""
        T = np.array(T_ee_camera, dtype=float)
        T[:3, 3] += camera_offset(self.settings)
        return franka.FrankaRobot(self.arm, self.arm.get_time, self.arm.sleep, self.image_source,
                                  T, self.settings.robot.control_hz,
                                  grasp_width=self.settings.arena.block_size)

    def report(self) -> dict[str, Any]:

        return {
            "what": emu.EMULATION,
            "silent_refusals": len(self.arm.refusals),
            "refusal_log": [f"t={r.t:.3f} s: {r.reason}" for r in self.arm.refusals[:10]],
            "commands_accepted": self.arm.commands,
            "impedance": {"kp": self.arm.kp, "kd": self.arm.kd},
            "image_encoding": self.camera.encoding,
            "frames_published": self.camera.frames,
        }


class EmulatedCourse:
    """What `bridge.Bridge` serves in franka-sim: the arm, the detector and the camera topics
    of the course API emulation over one simulated Panda."""

    emulated = True

    def __init__(self, settings: Settings, camera):
        """`camera`: the bridge's store of the newest Image and CameraInfo
        (`bridge.CameraTopics`), subscribed here to the emulated topics as the bridge subscribes
        it to the lab's."""
        self.settings = settings
        f = settings.franka
        present = settings.opponent.strategy != "absent"
        self.world = SimWorld(settings, opponent=present, opponent_plays=False)
        try:
            self.plant = SimRobot(self.world)
            self.emulation = CourseEmulation(self.plant, settings)
            self.arm, self.detector = self.emulation.arm, self.emulation.detector
            self.faults = None
            if settings.faults:  # the world's events, the camera's, and the protective stop
                self.faults = FaultInjector(self.world, settings.team, settings.faults,
                                            settings.seed, self.plant._now)
                self.plant.faults = self.faults
                self.world.on_step.append(self._stop_arm)
                self.arm = _StoppableArm(self.arm, self.faults)
            self.camera = camera
            self.emulation.topics.subscribe(f.image_topic, self.camera.on_image)
            self.emulation.topics.subscribe(f.camera_info_topic, self.camera.on_info)
        except BaseException:
            self.world.close()
            raise

    @classmethod
    def from_file(cls, path: str | Path, camera) -> "EmulatedCourse":
        return cls(Settings.model_validate(json.loads(Path(path).read_text())), camera)

    # -- what the lab has too --------------------------------------------------------------
    def time(self) -> float:
        return self.arm.get_time()

    def sleep(self, seconds: float) -> None:
        self.arm.sleep(seconds)

    def param(self, name: str):
        return {"team": self.settings.team}.get(name)  # the lab's launch file sets `team`

    def poll_camera(self) -> None:
        self.emulation.publish()  # frames are rendered when asked, not at 30 fps

    # -- the simulation's own calls (emulation.*) --------------------------------------------
    def extra(self, name: str, args: list) -> Any:
        calls = {
            "start": self._start,
            "truth": self._truth,
            "mount": lambda: self.plant.T_ee_camera_true,
            "score": lambda team: self._score(team),
            "safety": self._safety,
            "charged_s": lambda: self.plant.charged_s,
            "report": self._report,
        }
        if name not in calls:
            raise KeyError(f"emulation.{name}: expected one of {', '.join(calls)}")
        return calls[name](*args)

    def _stop_arm(self) -> None:
        """An arm_stop fault trips the emulation's collision reflex at its time (once)."""
        if self.faults.arm_stopped() and self.emulation.arm.reflex is None and not getattr(
                self, "_tripped", False):
            self._tripped = True
            self.emulation.arm.trip_reflex("injected fault: protective stop")

    def _start(self) -> None:
        self.plant.start()  # the start signal: backend time 0

    def _truth(self) -> dict[str, np.ndarray]:
        with self.plant.uncharged():  # the report's audit, not the controller's compute
            return self.world.block_poses_local(self.settings.team)

    def _score(self, team: str) -> dict[str, Any]:
        with self.plant.uncharged():  # the referee's work
            s = score(self.world, team)
        return {"team": s.team, "total": s.total, "blocks": [vars(b) for b in s.blocks],
                "stacked": s.stacked, "points_by_kind": s.points_by_kind,
                "max_altitude_mm": s.max_altitude_mm}

    def _safety(self) -> dict[str, Any]:
        safety = self.plant.safety_report()
        safety["silent_refusals"] = len(self.arm.refusals)
        return safety

    def _report(self) -> dict[str, Any]:
        out = {"charged_compute_s": round(self.plant.charged_s, 2),
               "emulation": self.emulation.report(),
               "realism": realism.report(self.world.realism, self.plant.realism)}
        if self.faults is not None:
            out["faults"] = self.faults.report()
        return out

    def close(self) -> None:
        self.world.close()


class _StoppableArm:
    """The emulated ArmController under an arm_stop fault: enable_robot() clears the reflex
    only once the stop's cause is over (before, the real arm stays in its error state)."""

    def __init__(self, arm, faults: FaultInjector):
        self._arm, self._faults = arm, faults

    def enable_robot(self) -> None:
        if self._faults.enable():
            self._arm.enable_robot()

    def __getattr__(self, name: str):
        return getattr(self._arm, name)
