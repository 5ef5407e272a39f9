"""The safety gate refuses unsafe commands before any backend sees them."""

from __future__ import annotations

import numpy as np
import pytest

from states.robot import ExecResult, GripperState, JointState, SafetyError
from app.match.safety import SafeRobot
from motion import panda
from motion.trajectory import JERK_RTOL, RATE_RTOL, Limits, Trajectory, floor_points, plan_joint

FLOOR_Z = 0.195  # [m]
DT = 1 / 240  # [s]


class RecordingBackend:
    """Test double of a backend: records what reaches it, does nothing else."""

    def __init__(self):
        self.executed: list[Trajectory] = []
        self.calls: list[tuple] = []  # (trajectory, deadline, stop_on_contact) per execute
        self.gripped: list[tuple[float, float, float]] = []
        self.waited: list[float] = []

    def time(self):
        return 12.5

    def joint_state(self):
        return JointState(panda.Q_NEUTRAL.copy(), np.zeros(7), 12.5)

    def execute(self, trajectory, deadline=None, stop_on_contact=False):
        self.executed.append(trajectory)
        self.calls.append((trajectory, deadline, stop_on_contact))
        return ExecResult(True, "", trajectory.duration, trajectory.end)

    def gripper(self, width, force, deadline):
        self.gripped.append((width, force, deadline))
        return GripperState((width / 2, width / 2), (0.0, 0.0), 0.0)

    def gripper_state(self):
        return GripperState((0.01, 0.015), (1.0, 2.0), 12.5)

    def camera(self):
        return "frame"

    def wait(self, seconds):
        self.waited.append(seconds)

    def enable(self):
        self.enabled = getattr(self, "enabled", 0) + 1
        return True


LIMITS = Limits.scaled(1.0, 1.0, 1.0)
MARGIN = 0.05  # [rad] joint margin of the gated tests
EPS = 1e-6  # [rad], [m] just inside / outside a position bound
# [s] sample period of the rate tests (a jerk at its limit stays within acceleration)
RATE_DT = 1e-3
RATE_EPS = 1e-3  # [1] relative step just outside a rate bound (beyond validate's slack)


def _gate(margin: float = 0.0, floor_z: float = FLOOR_Z):
    backend = RecordingBackend()
    return backend, SafeRobot(backend, LIMITS, floor_z=floor_z, margin=margin)


def _still(q, n: int = 3) -> Trajectory:
    """n samples holding q, at rest."""
    q = np.asarray(q, float)
    return Trajectory(dt=DT, q=np.tile(q, (n, 1)), dq=np.zeros((n, 7)), ddq=np.zeros((n, 7)))


def _with(field: str, k: int, value: float) -> Trajectory:
    """Three samples at Q_NEUTRAL with one joint's velocity, acceleration or jerk at value."""
    t = _still(panda.Q_NEUTRAL)
    dq, ddq = t.dq.copy(), t.ddq.copy()
    if field == "velocity":
        dq[:, k] = value
    elif field == "acceleration":  # held, so that the jerk stays zero
        ddq[:, k] = value
    else:  # jerk: acceleration ramps by value * dt over one sample
        ddq[2, k] = value * RATE_DT
    return Trajectory(dt=RATE_DT, q=t.q, dq=dq, ddq=ddq)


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


@pytest.mark.parametrize("k", range(7))
@pytest.mark.parametrize("side", ["lower", "upper"])
def test_joint_margin_is_held_on_both_sides_of_every_joint(k, side):
    """A configuration just inside the limits less the margin passes; just outside it (still
    inside the bare limits) is refused."""
    lo, hi = panda.Q_MIN[k] + MARGIN, panda.Q_MAX[k] - MARGIN
    bound, out = (lo, -1.0) if side == "lower" else (hi, 1.0)
    for value, ok in ((bound - out * EPS, True), (bound + out * EPS, False)):
        q = panda.Q_NEUTRAL.copy()
        if k == 1:
            q[3] = -3.0  # the shoulder far forward: fold the elbow to keep the hand off the table
        q[k] = value
        backend, gate = _gate(margin=MARGIN, floor_z=0.0)
        if ok:
            assert gate.execute(_still(q)).ok, (k, side, value)
            assert len(backend.executed) == 1
        else:
            with pytest.raises(SafetyError, match=f"joint {k + 1} position"):
                gate.execute(_still(q))
            assert backend.executed == [] and len(gate.refused) == 1


@pytest.mark.parametrize("field, cap, rtol", [("velocity", LIMITS.v, RATE_RTOL),
                                              ("acceleration", LIMITS.a, RATE_RTOL),
                                              ("jerk", LIMITS.j, JERK_RTOL)])
@pytest.mark.parametrize("k", [0, 3, 6])
def test_rate_limits_on_both_sides(field, cap, rtol, k):
    """A velocity, acceleration or jerk at the joint's limit passes (either sign); one just
    beyond it is refused, naming the quantity, and reaches no backend."""
    for sign in (1.0, -1.0):
        backend, gate = _gate(floor_z=0.0)
        assert gate.execute(_with(field, k, sign * cap[k])).ok, (field, k, sign)
        over = sign * cap[k] * (1 + rtol) * (1 + RATE_EPS)
        with pytest.raises(SafetyError, match=f"joint {k + 1} {field}"):
            gate.execute(_with(field, k, over))
        assert len(backend.executed) == 1 and len(gate.refused) == 1


def test_floor_on_both_sides():
    """A pose whose lowest checked point is at z passes a floor just below z and is refused by
    a floor just above it."""
    q = panda.Q_NEUTRAL.copy()
    q[1], q[3] = 0.9, -1.2  # the hand low in front of the base
    z = float(floor_points(q[None])[0, :, 2].min())
    backend, gate = _gate(floor_z=z - EPS)
    assert gate.execute(_still(q)).ok
    backend, gate = _gate(floor_z=z + EPS)
    with pytest.raises(SafetyError, match="floor"):
        gate.execute(_still(q))
    assert backend.executed == []


def test_a_negative_floor_is_refused_at_construction():
    """The gate takes no floor below the table (z >= 0)."""
    with pytest.raises(ValueError, match="floor_z"):
        SafeRobot(RecordingBackend(), LIMITS, floor_z=-EPS)
    assert SafeRobot(RecordingBackend(), LIMITS, floor_z=0.0).floor_z == 0.0


@pytest.mark.parametrize("width, force, ok", [
    (0.0, 20.0, True), (panda.GRIPPER_MAX_WIDTH, 20.0, True),
    (-EPS, 20.0, False), (panda.GRIPPER_MAX_WIDTH + EPS, 20.0, False),
    (0.05, 70.0, True), (0.05, EPS, True),
    (0.05, 70.0 + EPS, False), (0.05, 0.0, False), (0.05, -1.0, False),
])  # fmt: skip
def test_gripper_width_and_force_on_both_sides(width, force, ok):
    """Width in [0, 0.08] m and force in (0, 70] N reach the backend unchanged; just outside
    either is refused with a message naming it."""
    backend, gate = _gate()
    if ok:
        state = gate.gripper(width, force, deadline=3.0)
        assert backend.gripped == [(width, force, 3.0)] and state.width == pytest.approx(width)
        assert gate.refused == []
    else:
        with pytest.raises(SafetyError, match="width" if force == 20.0 else "force"):
            gate.gripper(width, force, deadline=3.0)
        assert backend.gripped == [] and len(gate.refused) == 1
        assert ("width" if force == 20.0 else "force") in gate.refused[0]


def test_wait_refuses_negative_seconds_and_passes_zero():
    """wait(-epsilon) raises before the backend waits; wait(0) and wait(t) pass through."""
    backend, gate = _gate()
    with pytest.raises(ValueError, match="seconds >= 0"):
        gate.wait(-1e-9)
    assert backend.waited == []
    gate.wait(0.0)
    gate.wait(1.5)
    assert backend.waited == [0.0, 1.5]


def test_execute_passes_deadline_and_contact_flag_and_reads_pass_through():
    """An accepted trajectory reaches the backend with its deadline and stop_on_contact; the
    gate's readings are the backend's."""
    backend, gate = _gate()
    traj = plan_joint(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.1, Limits.scaled(0.5, 0.5, 0.5), DT)
    result = gate.execute(traj, deadline=7.0, stop_on_contact=True)
    assert result.ok and backend.calls == [(traj, 7.0, True)]
    gate.execute(traj)
    assert backend.calls[-1] == (traj, None, False)
    assert gate.time() == 12.5 and gate.camera() == "frame"
    np.testing.assert_array_equal(gate.joint_state().q, panda.Q_NEUTRAL)
    assert gate.gripper_state().positions == (0.01, 0.015)


def test_each_refusal_is_counted_with_its_reason():
    """Every refused command adds one message to `refused`, in order; accepted ones add none."""
    backend, gate = _gate()
    with pytest.raises(SafetyError):
        gate.gripper(1.0, 20.0, 1.0)
    gate.gripper(0.04, 20.0, 1.0)
    with pytest.raises(SafetyError):
        gate.execute(_with("velocity", 0, 10.0))
    assert len(gate.refused) == 2
    assert gate.refused[0].startswith("gripper width 1.0 m")
    assert gate.refused[1].startswith("trajectory refused: joint 1 velocity")


def test_without_a_margin_the_bare_limits_hold():
    """The gate's margin defaults to none: a joint just inside its bare limit passes."""
    q = panda.Q_NEUTRAL.copy()
    q[6] = panda.Q_MAX[6] - EPS
    backend = RecordingBackend()
    assert SafeRobot(backend, LIMITS, floor_z=0.0).execute(_still(q)).ok
    assert len(backend.executed) == 1
