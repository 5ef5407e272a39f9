"""`MjRobot`: the `states.robot.Robot` protocol over an MjWorld's Panda, the peer of
`app.backends.sim.robot.SimRobot` and written to behave as it does.

Trajectories stream as position targets with velocity feed-forward at the Panda's torque
limits, interpolated at every physics step; deadlines, contacts and the safety monitor are
checked at the control rate. The gripper drives each finger's target towards width / 2 at
`robot.gripper_speed` with at most the commanded force, and is done by `SimRobot`'s rule
(`fingers_done`). Compute charging, the clocks (alone or head to head) and the realism of the
joint readings, finger readings and the camera path (mount, lens, spurious tags, noise,
latency, drops, motion blur) are SimRobot's. Not here: the scheduled faults (written over
PyBullet's world).
"""

from __future__ import annotations

import time as _time

import numpy as np

from app.backends.mj.camera import MjRenderer
from app.backends.mj.monitor import MjSafetyMonitor
from app.backends.mj.world import MjWorld
from app.backends.sim import imaging, layout
from app.backends.sim.lockstep import SoloClock
from app.backends.sim.realism import RobotRealism
from app.backends.sim.robot import (FLOW_STRIDE, GRIPPER_MIN_S, GRIPPER_SETTLE_S, MAX_CHARGE_S,
                                    SimRobot, _backend_call, fingers_done)
from motion import panda
from motion.trajectory import Trajectory
from settings.model import Settings
from states.robot import CameraFrame, ExecResult, GripperState

MAX_FORCE = 70.0  # [N] the Franka Hand's grasp force limit (DESIGN section 2)


class MjRobot:
    """A team's Panda in `world`, implementing states.robot.Robot."""

    # SimRobot's own, engine-independent (they read only the clock, the realism, the monitor
    # and the engine-specific methods below)
    start = SimRobot.start
    uncharged = SimRobot.uncharged
    _now = SimRobot._now
    time = SimRobot.time
    _measured = SimRobot._measured
    joint_state = SimRobot.joint_state
    _validate = SimRobot._validate
    wait = SimRobot.wait
    gripper_state = SimRobot.gripper_state
    T_base_camera = SimRobot.T_base_camera
    T_world_camera_true = SimRobot.T_world_camera_true
    image = SimRobot.image
    camera = SimRobot.camera  # its scheduled faults' branches are inert here (faults is None)
    safety_report = SimRobot.safety_report

    def __init__(self, world: MjWorld, settings: Settings | None = None, clock=None):
        s = world.settings if settings is None else settings
        self.world = world
        self.clock = SoloClock(world.step) if clock is None else clock
        self.team = s.team
        self.body = world.robots[self.team]
        self.settings = s
        self.T_world_base = layout.T_world_base(world.arena, self.team)
        self.control_dt = 1.0 / s.robot.control_hz  # [s]
        self.substeps = max(1, int(round(1.0 / (world.dt * s.robot.control_hz))))
        self.monitor = MjSafetyMonitor(world, self.team, s.safety.floor_z, s.safety.joint_margin)
        self.renderer = MjRenderer(world, self.team, s.sim.camera_width, s.sim.camera_height,
                                   s.sim.camera_hfov_deg)
        self.realism = RobotRealism.draw(s, self.team)
        self.T_ee_camera = panda.T_EE_CAMERA.copy()
        self.T_ee_camera[:3, 3] += (s.offsets.camera_x, s.offsets.camera_y, s.offsets.camera_z)
        self.T_ee_camera_true = self.realism.T_ee_camera_true
        self.lens = self.realism.lens(self.renderer.K, (s.sim.camera_width, s.sim.camera_height))
        self._last_frame: CameraFrame | None = None
        self.charge_compute = s.sim.charge_compute
        self.frame_stamp = s.sim.frame_stamp
        self.compute_factor = s.realism.compute_factor
        self.charged_s = 0.0  # [s] backend time charged for controller compute
        self.faults = None  # scheduled faults are PyBullet's only (app.backends.sim.faults)
        self._finger_target = world.finger_states(self.team)[0][0]  # [m] each finger's setpoint
        self.start()

    # -- clock and charging (SimRobot's) ----------------------------------------------------

    def _charge(self):
        if not self.charge_compute:
            return
        spent = min(_time.perf_counter() - self._wall_mark, MAX_CHARGE_S) * self.compute_factor
        owed = self._owed_s + spent
        n = int(owed / self.world.dt)
        self._owed_s = owed - n * self.world.dt
        if n > 0:
            self.charged_s += n * self.world.dt
            yield from self._step(n)

    def _control_tick(self) -> bool:
        return (self.world.steps - self._t0_steps) % self.substeps == 0

    def _step(self, n: int):
        """Physics steps, the monitor checked once per control period."""
        for _ in range(n):
            yield
            if self._control_tick():
                self.monitor.check_state(self._now())

    # -- arm --------------------------------------------------------------------------------

    def _q_dq(self) -> tuple[np.ndarray, np.ndarray]:
        return self.world.arm_state(self.team)

    @_backend_call
    def execute(self, trajectory: Trajectory, deadline: float | None = None,
                stop_on_contact: bool = False):
        self._validate(trajectory)
        offsets = self.realism.joint_offsets  # commands are in the encoders' terms
        dt = self.world.dt
        k = 0
        reason, contacts = "", ()
        while True:
            tau = k * dt
            if tau > trajectory.duration + 1e-12:
                break
            if deadline is not None and self._now() >= deadline:
                reason = "deadline"
                break
            q, dq = trajectory.at(tau)
            self.world.command_arm(self.team, q - offsets, dq)
            yield
            k += 1
            if self._control_tick():
                touched = self.monitor.check_state(self._now())
                if stop_on_contact and touched:
                    reason = "contact"
                    contacts = tuple(sorted({self.world.names.get(b, str(b)) for _, b in touched}))
                    break
        q_end, _ = self._q_dq()
        if reason:
            self.world.command_arm(self.team, q_end, np.zeros(7))  # hold where it stopped
        else:
            self.world.command_arm(self.team, trajectory.end - offsets, np.zeros(7))
        return ExecResult(ok=not reason, reason=reason, t=self._now(), q=q_end + offsets,
                          contacts=contacts)

    @_backend_call
    def enable(self) -> bool:
        """Nothing stops this arm but the controller (no faults here): always enabled."""
        return True

    # -- gripper ----------------------------------------------------------------------------

    def _gripper_state(self) -> GripperState:
        states = self.world.finger_states(self.team)
        return GripperState(
            positions=self.realism.finger_reading((states[0][0], states[1][0])),
            forces=(abs(states[0][3]), abs(states[1][3])),
            t=self._now(),
        )

    @_backend_call
    def gripper(self, width: float, force: float, deadline: float):
        """Drive both fingers to width/2 with at most `force` [N] each, at robot.gripper_speed;
        done by SimRobot's rule (`fingers_done`) or at the deadline."""
        width = float(np.clip(width, 0.0, panda.GRIPPER_MAX_WIDTH))
        force = float(np.clip(force, 0.0, MAX_FORCE))
        step = self.settings.robot.gripper_speed / 2 * self.world.dt  # [m] per finger per step
        goal = width / 2
        # the setpoint starts where the fingers are, as a motor's ramp does
        self._finger_target = float(np.mean([s[0] for s in self.world.finger_states(self.team)]))
        t_start, settled_since = self._now(), None
        while self._now() < deadline:
            for _ in range(self.substeps):
                self._finger_target += float(np.clip(goal - self._finger_target, -step, step))
                self.world.command_fingers(self.team, self._finger_target, force)
                yield
                if self._control_tick():
                    self.monitor.check_state(self._now())
            ramping = abs(goal - self._finger_target) > 1e-9
            states = self.world.finger_states(self.team)
            done = fingers_done(states, force) and (not ramping or force > 0 and min(
                abs(s[3]) for s in states) >= 0.95 * force)
            if not done or self._now() - t_start < GRIPPER_MIN_S:
                settled_since = None
            elif settled_since is None:
                settled_since = self._now()
            elif self._now() - settled_since >= GRIPPER_SETTLE_S:
                break
        return self._gripper_state()

    def held_block(self) -> str | None:
        """The block both fingers touch now (truth), if any."""
        held = self.monitor.held_blocks()
        return next((b.name for b in self.world.blocks.values() if b.body in held), None)

    # -- camera -----------------------------------------------------------------------------

    def _flow(self, depth, body, T_world_camera, exposure_s) -> np.ndarray:
        """[px] image motion of what each pixel sees during the exposure: every body moves
        with its own velocity (blocks, the disk, our links; the rest stands), the camera with
        the hand. On every FLOW_STRIDE-th pixel, interpolated (SimRobot's)."""
        import cv2

        w = self.world
        full_h, full_w = depth.shape
        depth, body = depth[::FLOW_STRIDE, ::FLOW_STRIDE], body[::FLOW_STRIDE, ::FLOW_STRIDE]
        K = self.renderer.K.copy()
        K[:2] /= FLOW_STRIDE
        Pw = imaging.world_points(depth, K, T_world_camera)
        hand = w.arms[self.team].bodies[8]
        v_hand, w_cam = w.body_velocity(hand)
        c = T_world_camera[:3, 3]
        v_cam = v_hand + np.cross(w_cam, c - w.data.xpos[hand])
        V = np.zeros_like(Pw)
        for b in np.unique(body):
            if b < 0:
                continue
            v, wb = w.body_velocity(int(b))
            if not (v.any() or wb.any()):
                continue
            mask = body == b
            V[mask] = v + np.cross(wb, Pw[mask] - w.data.xpos[b])
        coarse = imaging.flow_field(depth, K, T_world_camera, V, (v_cam, w_cam), exposure_s)
        coarse = (coarse * FLOW_STRIDE).astype(np.float32)
        return cv2.resize(coarse, (full_w, full_h), interpolation=cv2.INTER_LINEAR)

