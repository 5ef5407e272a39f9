"""The safety gate refuses unsafe commands before any backend sees them."""

from __future__ import annotations

import numpy as np
import pytest

from app.robot import ExecResult, GripperState, SafetyError
from app.safety import SafeRobot
from motion import panda
from motion.trajectory import Limits, Trajectory, plan_joint

FLOOR_Z = 0.195  # [m]
DT = 1 / 240  # [s]


class RecordingBackend:
    """Test double of a backend: records what reaches it, does nothing else."""

    def __init__(self):
        self.executed: list[Trajectory] = []
        self.gripped: list[tuple[float, float]] = []

    def time(self):
        return 0.0

    def execute(self, trajectory, deadline=None, stop_on_contact=False):
        self.executed.append(trajectory)
        return ExecResult(True, "", trajectory.duration, trajectory.end)

    def gripper(self, width, force, deadline):
        self.gripped.append((width, force))
        return GripperState((width / 2, width / 2), (0.0, 0.0), 0.0)


def _gate():
    backend = RecordingBackend()
    return backend, SafeRobot(backend, Limits.scaled(1.0, 1.0, 1.0), floor_z=FLOOR_Z)


def test_a_planned_move_passes_the_gate():
    """A ruckig move within the limits reaches the backend unchanged."""
    backend, gate = _gate()
    traj = plan_joint(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.3, Limits.scaled(0.5, 0.5, 0.5), DT)
    assert gate.execute(traj).ok
    assert backend.executed == [traj]


def test_a_too_fast_trajectory_never_reaches_the_backend():
    """A jump of 0.5 rad in one sample breaks the velocity limit and is refused whole."""
    backend, gate = _gate()
    q = np.vstack([panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.5])
    fast = Trajectory(dt=DT, q=q, dq=np.vstack([np.zeros(7), np.full(7, 0.5 / DT)]),
                      ddq=np.zeros((2, 7)))
    with pytest.raises(SafetyError, match="velocity"):
        gate.execute(fast)
    assert backend.executed == [] and len(gate.refused) == 1


def test_a_trajectory_below_the_floor_is_refused():
    """A configuration that puts the hand under the platform surface is refused."""
    backend, gate = _gate()
    q_low = panda.Q_NEUTRAL.copy()
    q_low[1], q_low[3] = 1.2, -0.5  # shoulder forward, elbow open: the hand dips to the table
    traj = Trajectory(dt=DT, q=np.vstack([q_low, q_low]), dq=np.zeros((2, 7)),
                      ddq=np.zeros((2, 7)))
    with pytest.raises(SafetyError, match="floor|z"):
        gate.execute(traj)
    assert backend.executed == []


@pytest.mark.parametrize("width, force", [(0.09, 20.0), (-0.01, 20.0), (0.05, 0.0), (0.05, 80.0)])
def test_gripper_commands_outside_the_hand_range_are_refused(width, force):
    """Width outside [0, 0.08] m or force outside (0, 70] N is refused."""
    backend, gate = _gate()
    with pytest.raises(SafetyError):
        gate.gripper(width, force, deadline=1.0)
    assert backend.gripped == []
