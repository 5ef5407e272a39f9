"""Joint, chained and Cartesian trajectories, and their validation against limits and the floor."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from motion import kinematics, panda
from motion.trajectory import (
    FLOOR_POINTS,
    Limits,
    LimitViolation,
    Trajectory,
    TrajectoryError,
    floor_points,
    plan_chain,
    plan_joint,
    plan_line,
    validate,
)

DT = 1 / 240  # [s]
EXACT_ATOL = 1e-12  # [rad] end state "exactly" reached
TIME_ATOL = 1e-9  # [s]
BOX_ATOL = 1e-9  # [rad] slack when checking that a rest-to-rest move stays between its ends
LINE_TOL = 1e-3  # [m] allowed TCP deviation from a Cartesian line
IK_POS_TOL = 1e-4  # [m] IK position tolerance (kinematics.inverse default)
FRAME_ATOL = 1e-12  # [m] batched frames against link_frames
FULL = Limits.scaled(1.0, 1.0, 1.0)
SLOW = Limits.scaled(0.3, 0.2, 0.2)
Q_RANGE = 0.8  # [1] fraction of each joint range used for random configurations


def _config(rng) -> np.ndarray:
    mid, half = (panda.Q_MIN + panda.Q_MAX) / 2, (panda.Q_MAX - panda.Q_MIN) / 2
    return mid + Q_RANGE * half * rng.uniform(-1, 1, 7)


def _line_deviation(traj: Trajectory, p0, p1) -> float:
    """[m] largest distance of a sampled TCP from the segment p0-p1 (FK per sample)."""
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    worst = 0.0
    for q in traj.q:
        d = kinematics.forward(q)[:3, 3] - p0
        along = min(max(float(d @ u), 0.0), float(np.linalg.norm(p1 - p0)))
        worst = max(worst, float(np.linalg.norm(d - along * u)))
    return worst


def _tcp_down(x, y, z, yaw=0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, z)
    return T


def test_joint_move_ends_exactly_within_limits():
    """Random joint moves at full and scaled limits end exactly on target, within every limit."""
    rng = np.random.default_rng(7)
    for limits in (FULL, SLOW):
        for _ in range(10):
            q0, q1 = _config(rng), _config(rng)
            traj = plan_joint(q0, q1, limits, DT)
            np.testing.assert_allclose(traj.q[0], q0, atol=EXACT_ATOL)
            np.testing.assert_allclose(traj.q[-1], q1, atol=EXACT_ATOL)
            np.testing.assert_allclose(traj.dq[[0, -1]], 0.0, atol=EXACT_ATOL)
            assert traj.dt == DT
            validate(traj, limits, floor_z=-np.inf)


def test_joint_move_durations_match_known_figures():
    """A 1 rad move takes about 0.6 s at full limits, 1.7 s at 0.3 velocity and 0.2 acc/jerk."""
    DURATION_ATOL = 0.15  # [s] against the figures in NOTES.md
    q0 = panda.Q_NEUTRAL.copy()
    q1 = q0 + np.array([1.0, 0, 0, 0, 0, 0, 0])
    assert abs(plan_joint(q0, q1, FULL, DT).duration - 0.6) < DURATION_ATOL
    assert abs(plan_joint(q0, q1, SLOW, DT).duration - 1.7) < DURATION_ATOL


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_rest_to_rest_move_stays_between_its_ends(seed):
    """A rest-to-rest joint move stays in the box spanned by its ends (no overshoot)."""
    rng = np.random.default_rng(seed)
    q0, q1 = _config(rng), _config(rng)
    traj = plan_joint(q0, q1, SLOW, DT)
    assert np.all(traj.q >= np.minimum(q0, q1) - BOX_ATOL)
    assert np.all(traj.q <= np.maximum(q0, q1) + BOX_ATOL)


def test_moving_start_state_is_respected():
    """A move that starts moving begins at that velocity and still ends at rest on target."""
    q0 = panda.Q_NEUTRAL.copy()
    dq0 = np.array([0.3, -0.2, 0, 0.1, 0, 0, 0.2])
    traj = plan_joint(q0, q0 + 0.2, FULL, DT, dq0=dq0)
    np.testing.assert_allclose(traj.dq[0], dq0, atol=EXACT_ATOL)
    np.testing.assert_allclose(traj.q[-1], q0 + 0.2, atol=EXACT_ATOL)


def test_validate_names_a_too_fast_joint():
    """A move planned at full limits fails at scaled limits, naming joint, quantity and time."""
    q0 = panda.Q_NEUTRAL.copy()
    traj = plan_joint(q0, q0 + np.array([0, 0, 0, 1.0, 0, 0, 0]), FULL, DT)
    with pytest.raises(
        LimitViolation,
        match=r"joint 4 (velocity|acceleration|jerk) [0-9.]+ .* > [0-9.]+ at t=[0-9.]+ s",
    ):
        validate(traj, SLOW, floor_z=-np.inf)


def test_validate_catches_a_velocity_spike():
    """A single sample faster than the velocity limit is reported with its joint, value and time."""
    traj = plan_joint(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.1, SLOW, DT)
    dq = traj.dq.copy()
    dq[10, 2] = 1.1 * SLOW.v[2]
    with pytest.raises(
        LimitViolation, match=r"joint 3 velocity 0\.71\d\d rad/s > 0\.6525 at t=0\.042 s"
    ):
        validate(Trajectory(DT, traj.q, dq, traj.ddq), SLOW, floor_z=-np.inf)


def test_validate_catches_a_jerk_step():
    """An acceleration step between two samples breaks the jerk limit and is reported."""
    limits = Limits.scaled(1.0, 1.0, 0.01)
    n = 20
    ddq = np.zeros((n, 7))
    ddq[5:, 6] = 0.1 * limits.a[6]  # within the acceleration limit, but a step: 480 rad/s^3 > 100
    traj = Trajectory(DT, np.tile(panda.Q_NEUTRAL, (n, 1)), np.zeros((n, 7)), ddq)
    with pytest.raises(LimitViolation, match=r"joint 7 jerk 480 rad/s\^3 > 100 at t=0\.021 s"):
        validate(traj, limits, floor_z=-np.inf)


def test_validate_catches_a_joint_out_of_limits():
    """A configuration beyond joint 4's upper limit is reported as joint 4's position."""
    q1 = panda.Q_NEUTRAL.copy()
    q1[3] = panda.Q_MAX[3] + 0.05
    traj = plan_joint(panda.Q_NEUTRAL, q1, FULL, DT)  # ruckig itself ignores position limits
    with pytest.raises(
        LimitViolation, match=r"joint 4 position -0\.0\d+ rad > -0\.0698 at t=[0-9.]+ s"
    ):
        validate(traj, FULL, floor_z=-np.inf)


def test_validate_margin_shrinks_the_joint_range():
    """A joint 0.05 rad inside its limit passes without margin and fails with 0.1 rad."""
    q = panda.Q_NEUTRAL.copy()
    q[0] = panda.Q_MAX[0] - 0.05
    traj = Trajectory(DT, q[None], np.zeros((1, 7)), np.zeros((1, 7)))
    validate(traj, FULL, floor_z=-np.inf)
    with pytest.raises(LimitViolation, match="joint 1 position"):
        validate(traj, FULL, floor_z=-np.inf, margin=0.1)


def test_validate_catches_fingertips_under_the_floor():
    """With the TCP 5 mm above the floor the fingertips (1 cm lower) are under it and are named."""
    FLOOR = 0.195  # [m]
    q = kinematics.inverse(_tcp_down(0.5, 0.0, FLOOR + 0.005), panda.Q_NEUTRAL)
    traj = Trajectory(DT, q[None], np.zeros((1, 7)), np.zeros((1, 7)))
    with pytest.raises(
        LimitViolation, match=r"fingertip z 0\.190\d m < floor 0\.1950 at t=0\.000 s"
    ):
        validate(traj, FULL, floor_z=FLOOR)
    q = kinematics.inverse(_tcp_down(0.5, 0.0, FLOOR + 0.02), panda.Q_NEUTRAL)
    validate(Trajectory(DT, q[None], np.zeros((1, 7)), np.zeros((1, 7))), FULL, floor_z=FLOOR)


def test_validate_catches_the_tcp_under_the_floor_mid_move():
    """A descent that ends below the floor fails at the first sample under it, not at the start."""
    q0 = kinematics.inverse(_tcp_down(0.5, 0.0, 0.30), panda.Q_NEUTRAL)
    q1 = kinematics.inverse(_tcp_down(0.5, 0.0, 0.10), q0)
    traj = plan_joint(q0, q1, FULL, DT)
    with pytest.raises(LimitViolation, match=r"fingertip z .* at t=0\.[0-9]+ s") as info:
        validate(traj, FULL, floor_z=0.195)
    t = float(str(info.value).rsplit("t=", 1)[1].split()[0])
    assert 0.0 < t < traj.duration


def test_floor_points_match_the_link_frames():
    """Batched floor points equal TCP, fingertips, joint 5-7 and flange origins of link_frames."""
    rng = np.random.default_rng(3)
    qs = np.array([_config(rng) for _ in range(5)])
    pts = floor_points(qs)
    for q, p in zip(qs, pts):
        F = kinematics.link_frames(q)
        tip = F[8, :3, 3] + panda.FINGERTIP_HALF_LENGTH * F[8, :3, 2]
        half = panda.GRIPPER_MAX_WIDTH / 2 * F[8, :3, 1]
        want = [
            F[8, :3, 3],
            tip + half,
            tip - half,
            F[4, :3, 3],
            F[5, :3, 3],
            F[6, :3, 3],
            F[7, :3, 3],
        ]
        np.testing.assert_allclose(p, np.array(want), atol=FRAME_ATOL)
    assert len(FLOOR_POINTS) == pts.shape[1]


def test_chain_stops_at_every_configuration_without_duplicates():
    """A chain through three configurations stops at each, without duplicate samples."""
    q = [panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.3, panda.Q_NEUTRAL - 0.2]
    traj = plan_chain(q, SLOW, DT)
    parts = [plan_joint(a, b, SLOW, DT) for a, b in itertools.pairwise(q)]
    assert len(traj.q) == len(parts[0].q) + len(parts[1].q) - 1
    i = len(parts[0].q) - 1
    np.testing.assert_allclose(traj.q[i], q[1], atol=EXACT_ATOL)
    np.testing.assert_allclose(traj.dq[i], 0.0, atol=EXACT_ATOL)
    np.testing.assert_allclose(traj.q[-1], q[2], atol=EXACT_ATOL)
    validate(traj, SLOW, floor_z=-np.inf)


def test_chain_needs_two_configurations():
    """A chain of one configuration is refused."""
    with pytest.raises(TrajectoryError, match="at least 2"):
        plan_chain([panda.Q_NEUTRAL], SLOW, DT)


@pytest.mark.parametrize(
    "name, start, goal",
    [
        ("descend 5 cm", (0.5, 0.1, 0.33, 0.3), (0.5, 0.1, 0.28, 0.3)),
        ("lift 10 cm", (0.56, -0.17, 0.25, -0.4), (0.56, -0.17, 0.35, -0.4)),
        ("diagonal with yaw", (0.4, -0.2, 0.4, 0.0), (0.55, 0.1, 0.3, 0.8)),
        ("long reach", (0.35, 0.0, 0.5, 0.0), (0.7, 0.0, 0.25, 0.0)),
    ],
)
def test_cartesian_line_stays_within_1_mm(name, start, goal):
    """A TCP line keeps every sample within 1 mm, ends on the goal and keeps the limits."""
    T0, T1 = _tcp_down(*start[:3], start[3]), _tcp_down(*goal[:3], goal[3])
    q0 = kinematics.inverse(T0, panda.Q_NEUTRAL)
    for limits in (FULL, SLOW):
        traj = plan_line(q0, T1, limits, DT, max_deviation=LINE_TOL)
        assert _line_deviation(traj, T0[:3, 3], T1[:3, 3]) <= LINE_TOL, name
        dp, _dr = kinematics.pose_error(kinematics.forward(traj.q[-1]), T1)
        assert dp <= IK_POS_TOL, name
        np.testing.assert_allclose(traj.dq[[0, -1]], 0.0, atol=EXACT_ATOL, err_msg=name)
        validate(traj, limits)


def test_cartesian_line_to_an_unreachable_goal_fails():
    """A line leaving the workspace raises TrajectoryError saying where."""
    q0 = kinematics.inverse(_tcp_down(0.5, 0.0, 0.4), panda.Q_NEUTRAL)
    with pytest.raises(TrajectoryError, match="unreachable"):
        plan_line(q0, _tcp_down(1.2, 0.0, 0.4), FULL, DT)


def test_limits_refuse_scales_outside_0_1():
    """Limits.scaled refuses scales outside (0, 1]; Limits refuses values above the Panda's."""
    for bad in (1.01, 0.0, -0.5):
        with pytest.raises(ValueError, match="velocity_scale"):
            Limits.scaled(bad, 1.0, 1.0)
    with pytest.raises(ValueError, match="jerk_scale"):
        Limits.scaled(1.0, 1.0, 2.0)
    with pytest.raises(ValueError, match="joint 2 .* above"):
        Limits(panda.V_MAX, panda.A_MAX * np.array([1, 1.5, 1, 1, 1, 1, 1]), panda.J_MAX)
    np.testing.assert_allclose(Limits.scaled(0.5, 0.5, 0.5).v, 0.5 * panda.V_MAX)
