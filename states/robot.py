"""The one robot interface the state machine talks to; both backends (app/) implement it.

It lives here, beside its user, so that `states/` depends on nothing in `app/`.

All times are backend time [s] (`Robot.time()`), never the wall clock. Every call that waits
takes or implies a deadline in backend time, so nothing can hang.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from motion.trajectory import Trajectory


class BackendError(RuntimeError):
    """A backend could not do what was asked (not a planning or safety error)."""


class BackendLost(RuntimeError):
    """The backend is gone (the lab's bridge died, a connection broke): no later call can
    succeed, so the controller ends the match instead of recovering."""


class ArmStopped(BackendError):
    """The arm stopped following its commands (a protective stop or collision reflex, a
    refusal): it was held where it is; it may need re-enabling before it moves again."""


class CameraUnavailable(BackendError):
    """No camera frame arrived within the camera's timeout (a dark or stalled stream)."""


class SafetyError(RuntimeError):
    """A command was refused because it would break a joint, rate or floor limit."""


@dataclass(frozen=True)
class JointState:
    q: np.ndarray  # (7,) [rad]
    dq: np.ndarray  # (7,) [rad/s]
    t: float  # [s] backend time of the reading


@dataclass(frozen=True)
class GripperState:
    """As the course's get_gripper_state(): the two finger positions and forces."""

    positions: tuple[float, float]  # [m] each finger from the centre
    forces: tuple[float, float]  # [N]
    t: float  # [s]

    @property
    def width(self) -> float:
        """[m] opening between the fingers."""
        return float(self.positions[0] + self.positions[1])


@dataclass(frozen=True)
class CameraFrame:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    K: np.ndarray  # (3, 3) intrinsics [px]
    T_base_camera: np.ndarray  # (4, 4) camera pose in the base frame at capture (OpenCV axes)
    t: float  # [s] backend time of capture
    dist: np.ndarray | None = None  # (5,) the image's lens distortion as the camera publishes
    #                                 it, OpenCV's (k1, k2, p1, p2, k3); None: a pinhole


@dataclass(frozen=True)
class ExecResult:
    ok: bool
    reason: str  # "" when ok; else "deadline", "contact", "safety: ..."
    t: float  # [s] backend time at the end
    q: np.ndarray  # (7,) joint positions at the end
    contacts: tuple[str, ...] = field(default=())  # names of bodies touched, when stopped


@runtime_checkable
class Robot(Protocol):
    """What a backend offers. Implementations: app.sim.SimRobot, app.franka.FrankaRobot."""

    def time(self) -> float:
        """Backend time [s] since the start signal."""

    def joint_state(self) -> JointState: ...

    def execute(
        self, trajectory: Trajectory, deadline: float | None = None, stop_on_contact: bool = False
    ) -> ExecResult:
        """Stream a validated trajectory at the control rate (position + velocity feed-forward).

        Returns when it ends, at `deadline` (backend time) or, with stop_on_contact, at the first
        unexpected contact of the arm. Raises SafetyError before moving if it breaks a limit.
        """

    def gripper(self, width: float, force: float, deadline: float) -> GripperState:
        """Move the fingers to `width` [m] (closing: grasp with `force` [N]); returns when they
        settle or at `deadline`."""

    def gripper_state(self) -> GripperState: ...

    def camera(self) -> CameraFrame:
        """One wrist-camera frame."""

    def wait(self, seconds: float) -> None:
        """Hold the current pose for `seconds` of backend time."""

    def enable(self) -> bool:
        """Re-enable the arm after a protective stop (an ExecResult with reason "protective
        stop"); False while the arm cannot be re-enabled yet. True when it was not stopped."""
