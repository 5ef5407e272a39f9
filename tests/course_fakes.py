"""A RECORDING FAKE of the course's robot API (the lab's side of the bridge), for the bridge's
and preflight's tests: an arm that goes where it is commanded, a gripper, a detector, a camera
publishing a grey frame, a ROS parameter store and a clock that advances only when slept.
Not the robot and not the emulation: every behaviour here is stated by the test that uses it.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from types import SimpleNamespace

import numpy as np

from app.backends.course.bridge import Bridge, CameraTopics, serve
from motion import panda

K = [494.0, 0.0, 399.5, 0.0, 494.0, 223.5, 0.0, 0.0, 1.0]  # [px] 800 x 448, 78 deg


class FakeArm:
    def __init__(self, course: "FakeCourse"):
        self.course = course
        self.q = np.array(panda.Q_NEUTRAL, dtype=float)
        self.dq = np.zeros(7)
        self.width = 0.08
        self.calls: list[tuple] = []
        self.states_available = True
        self.gripper_connected = True

    def get_positions(self, include_gripper=False):
        self.calls.append(("get_positions",))
        return self.q.copy() if self.states_available else None

    def get_velocities(self, include_gripper=False):
        return self.dq.copy() if self.states_available else None

    def safe_set_joint_positions_velocities(self, positions, velocities):
        self.calls.append(("stream",))
        self.q = np.asarray(positions, dtype=float)
        self.dq = np.asarray(velocities, dtype=float)

    def safe_move_to_position(self, q, timeout=10.0, threshold=0.00085):
        self.q = np.asarray(q, dtype=float)

    def exec_gripper_cmd(self, pos, force=None):
        self.calls.append(("gripper", pos, force))
        self.width = float(pos)
        return True

    def get_gripper_state(self):
        if not self.gripper_connected:
            return None
        return {"position": [self.width / 2, self.width / 2], "force": [0.0, 0.0]}

    def enable_robot(self):
        self.calls.append(("enable_robot",))

    def set_gripper_speed(self, speed):
        pass

    def neutral_position(self):
        return np.array(panda.Q_NEUTRAL)

    def boom(self):  # not a course call: the bridge must refuse to forward it
        raise AssertionError("forwarded a call outside the course API")


class FakeDetector:
    feed = "a recording fake of the course's ObjectDetector"

    def __init__(self):
        self.detections: list = []
        self.mount = np.array(panda.T_EE_CAMERA)

    def get_detections(self):
        return list(self.detections)

    def get_H_ee_camera(self):
        return None if self.mount is None else self.mount.copy()


class FakeCourse:
    """Stands where `bridge.LabCourse` stands on the lab machine."""

    emulated = False

    def __init__(self, team_param="blue"):
        self.now = 100.0  # [s] ROS time
        self.params = {"team": team_param}
        self.arm = FakeArm(self)
        self.detector = FakeDetector()
        self.camera = CameraTopics()
        self.publishing = True
        self.D = ()  # the CameraInfo's distortion (plumb_bob); empty: a pinhole
        self.latency = 0.0  # [s] an image's header stamp is this much before its delivery

    def time(self):
        return self.now

    def sleep(self, seconds):
        self.now += max(0.0, float(seconds))

    def param(self, name):
        return self.params.get(name)

    def poll_camera(self):
        if self.publishing:
            image = np.full((448, 800, 3), 128, np.uint8)
            self.camera.on_info(SimpleNamespace(K=K, D=self.D))
            self.camera.on_image(SimpleNamespace(
                encoding="rgb8", height=448, width=800, step=800 * 3, data=image.tobytes(),
                header=SimpleNamespace(stamp=self.now - self.latency)))


@contextmanager
def served(course: FakeCourse, team: str = "blue"):
    """The real Bridge over `course`, listening on a free local port in a thread: yields the
    port."""
    import io

    bridge = Bridge(course, team)
    ready = threading.Event()

    class Announce(io.StringIO):
        def flush(self):
            ready.set()

    announce = Announce()
    thread = threading.Thread(target=serve, args=(bridge, "127.0.0.1", 0, True, announce),
                              daemon=True)
    thread.start()
    assert ready.wait(5), "the bridge did not start"
    port = int(announce.getvalue().strip().rsplit(":", 1)[1])
    yield port
    thread.join(5)
