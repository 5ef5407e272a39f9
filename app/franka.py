"""The real Franka through the course's ROS API (`core.interfaces.ArmController`).

Imported only when `--backend franka` is chosen; the course's packages (rospy, core, the
meam520_labs messages) exist only on the lab machines, so `connect()` imports them lazily and
fails with one clear line elsewhere. `FrankaRobot` itself only talks to the objects it is
given, which is what the contract test drives with a recording fake of the course API.

On hardware the safety gate (`app.safety.SafeRobot`) validates every trajectory before it gets
here; this adapter additionally keeps to the course's own streaming checks (each streamed
sample within 0.25 rad of the measured pose, a velocity step under 2 rad/s).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from motion import kinematics, panda
from motion.trajectory import Trajectory

from app.robot import BackendError, CameraFrame, ExecResult, GripperState, JointState

STREAM_POSE_STEP = 0.25  # [rad] the course's safe_set_joint_positions_velocities threshold
GRIPPER_FORCE_CAP = 50.0  # [N] the course's ROS interface clamps grasp force to this
GRIPPER_SETTLE_S = 1.0  # [s] the hand's grasp action returns when done; this bounds the wait


class FrankaRobot:
    """Robot protocol over the course's ArmController (+ an image source for the camera).

    arm: an ArmController (or anything with its methods).
    clock: backend time [s] (rospy.get_time on hardware).
    sleep: sleeps that many seconds of backend time (rospy.sleep).
    image_source: returns (RGB image, K) of the newest wrist-camera frame, or None.
    T_ee_camera: camera pose in the TCP frame (the course's per-team calibration).
    """

    def __init__(
        self,
        arm: Any,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
        image_source: Callable[[], tuple[np.ndarray, np.ndarray] | None] | None = None,
        T_ee_camera: np.ndarray = panda.T_EE_CAMERA,
        control_hz: float = 240.0,
    ):
        if control_hz <= 0:
            raise ValueError(f"control_hz must be > 0 Hz, got {control_hz}")
        self.arm = arm
        self._clock = clock
        self._sleep = sleep
        self._image_source = image_source
        self.T_ee_camera = np.asarray(T_ee_camera, dtype=float)
        self.dt = 1.0 / control_hz
        self._t0 = clock()

    def time(self) -> float:
        return self._clock() - self._t0

    def joint_state(self) -> JointState:
        q = np.asarray(self.arm.get_positions(), dtype=float)
        dq = np.asarray(self.arm.get_velocities(), dtype=float)
        return JointState(q=q, dq=dq, t=self.time())

    def execute(
        self, trajectory: Trajectory, deadline: float | None = None, stop_on_contact: bool = False
    ) -> ExecResult:
        start = self.time()
        q_now = np.asarray(self.arm.get_positions(), dtype=float)
        if np.max(np.abs(trajectory.q[0] - q_now)) > STREAM_POSE_STEP:
            raise BackendError(
                f"trajectory starts {np.max(np.abs(trajectory.q[0] - q_now)):.3f} rad from the "
                f"measured pose (> {STREAM_POSE_STEP}): replan from the current state"
            )
        while True:
            t = self.time()
            if deadline is not None and t >= deadline:
                return ExecResult(False, "deadline", t, self.joint_state().q)
            q, dq = trajectory.at(t - start)
            self.arm.safe_set_joint_positions_velocities(q, dq)
            if t - start >= trajectory.duration:
                return ExecResult(True, "", t, self.joint_state().q)
            self._sleep(self.dt)

    def gripper(self, width: float, force: float, deadline: float) -> GripperState:
        opening = width >= self.gripper_state().width
        if opening:
            self.arm.exec_gripper_cmd(width)
        else:
            self.arm.exec_gripper_cmd(width, min(force, GRIPPER_FORCE_CAP))
        wait = min(GRIPPER_SETTLE_S, max(0.0, deadline - self.time()))
        if wait > 0:
            self._sleep(wait)
        return self.gripper_state()

    def gripper_state(self) -> GripperState:
        state = self.arm.get_gripper_state()
        if not state:
            raise BackendError("the Franka Hand reports no state (is the gripper connected?)")
        pos = [float(v) for v in state["position"]]
        force = [float(v) for v in state["force"]]
        return GripperState(positions=(pos[0], pos[1]), forces=(force[0], force[1]), t=self.time())

    def camera(self) -> CameraFrame:
        if self._image_source is None:
            raise BackendError("no wrist-camera image source was given to the franka backend")
        got = self._image_source()
        if got is None:
            raise BackendError("the wrist camera has not published a frame yet")
        image, K = got
        q = np.asarray(self.arm.get_positions(), dtype=float)
        T_base_camera = kinematics.forward(q) @ self.T_ee_camera
        return CameraFrame(image=image, K=np.asarray(K, float), T_base_camera=T_base_camera,
                           t=self.time())

    def wait(self, seconds: float) -> None:
        end = self.time() + seconds
        while self.time() < end:
            self._sleep(min(self.dt, end - self.time()))


def connect(team: str, control_hz: float, camera_offset: tuple[float, float, float]):
    """Connect to the lab's ROS master and wrap the course's ArmController (hardware only)."""
    try:
        import rospy  # noqa: F401  (the course's environment)
        from core.interfaces import ArmController, ObjectDetector
    except ImportError as exc:
        raise BackendError(
            "the franka backend needs the course's ROS environment (rospy, core.interfaces): "
            f"{exc.name} is not importable here; use --backend pybullet"
        ) from exc
    import rospy

    rospy.init_node("panda_stacker")
    arm = ArmController()
    detector = ObjectDetector()
    T_ee_camera = np.array(detector.get_H_ee_camera(), dtype=float)
    T_ee_camera[:3, 3] += np.asarray(camera_offset, float)
    source = _RosImageSource(rospy)
    return FrankaRobot(arm, rospy.get_time, rospy.sleep, source, T_ee_camera, control_hz)


class _RosImageSource:
    """Newest /image_raw frame and /camera_info intrinsics, without cv_bridge."""

    def __init__(self, rospy):
        from sensor_msgs.msg import CameraInfo, Image

        self._image = None
        self._K = None
        rospy.Subscriber("/image_raw", Image, self._on_image, queue_size=1)
        rospy.Subscriber("/camera_info", CameraInfo, self._on_info, queue_size=1)

    def _on_image(self, msg) -> None:
        channels = 3 if msg.encoding in ("rgb8", "bgr8") else 1
        img = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, channels)
        if msg.encoding == "bgr8":
            img = img[:, :, ::-1]
        elif channels == 1:
            img = np.repeat(img, 3, axis=2)
        self._image = np.ascontiguousarray(img)

    def _on_info(self, msg) -> None:
        self._K = np.array(msg.K, dtype=float).reshape(3, 3)

    def __call__(self):
        if self._image is None or self._K is None:
            return None
        return self._image, self._K
