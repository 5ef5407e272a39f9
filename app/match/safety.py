"""The safety gate every command passes before it reaches a backend, simulated or real.

`SafeRobot` wraps any `Robot`: a trajectory is validated on its samples (joint positions,
velocity, acceleration, jerk, the workspace floor) before a single sample is sent, and gripper
commands are checked against the hand's range. A refused command raises `SafetyError` and is
counted; nothing partial is sent.
"""

from __future__ import annotations

from motion import panda
from motion.trajectory import Limits, Trajectory, TrajectoryError, validate

from states.robot import CameraFrame, ExecResult, GripperState, JointState, Robot, SafetyError

MAX_GRIPPER_FORCE = 70.0  # [N] the Franka Hand's continuous force


class SafeRobot:
    """A Robot that refuses anything outside the limits (the one gate for every backend)."""

    def __init__(self, robot: Robot, limits: Limits, floor_z: float, margin: float = 0.0):
        if floor_z < 0:
            raise ValueError(f"floor_z must be >= 0 m, got {floor_z}")
        self.robot = robot
        self.limits = limits
        self.floor_z = floor_z
        self.margin = margin
        self.refused: list[str] = []  # one message per refused command

    def _refuse(self, message: str) -> SafetyError:
        self.refused.append(message)
        return SafetyError(message)

    def time(self) -> float:
        return self.robot.time()

    def joint_state(self) -> JointState:
        return self.robot.joint_state()

    def execute(
        self, trajectory: Trajectory, deadline: float | None = None, stop_on_contact: bool = False
    ) -> ExecResult:
        try:
            validate(trajectory, self.limits, floor_z=self.floor_z, margin=self.margin)
        except TrajectoryError as exc:
            raise self._refuse(f"trajectory refused: {exc}") from exc
        return self.robot.execute(trajectory, deadline=deadline, stop_on_contact=stop_on_contact)

    def gripper(self, width: float, force: float, deadline: float) -> GripperState:
        if not 0.0 <= width <= panda.GRIPPER_MAX_WIDTH:
            raise self._refuse(
                f"gripper width {width} m outside [0, {panda.GRIPPER_MAX_WIDTH}]"
            )
        if not 0.0 < force <= MAX_GRIPPER_FORCE:
            raise self._refuse(f"gripper force {force} N outside (0, {MAX_GRIPPER_FORCE}]")
        return self.robot.gripper(width, force, deadline)

    def gripper_state(self) -> GripperState:
        return self.robot.gripper_state()

    def camera(self) -> CameraFrame:
        return self.robot.camera()

    def enable(self) -> bool:
        return self.robot.enable()

    def wait(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError(f"wait takes seconds >= 0, got {seconds}")
        self.robot.wait(seconds)
