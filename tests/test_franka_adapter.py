"""The franka adapter's own guards, against test doubles of the course API (no simulator).

What a Panda does is not shown here: the doubles below follow or ignore commands as told. The
same guards are played over the course API emulation in tests/test_franka_sim.py.
"""

from __future__ import annotations

import numpy as np
import pytest

import math

from app.backends.course import adapter as franka
from app.backends.course.adapter import (
    END_SETTLE_S, STALL_TOL, STREAM_POSE_STEP, STREAM_VELOCITY_STEP, FrankaRobot, ImageSource,
    StreamTolerances, image_from_message, startup_check,
)
from app.perception import Perception
from app.perception.course import CoursePerception, euler_xyz, from_euler_xyz
from app.perception.rotations import angle_modulo_symmetry, rot_z, up_axis
from states.robot import BackendError, CameraFrame
from app.backends.course.emulation import ENCODINGS, camera_info_message, image_message
from motion import kinematics, panda
from motion.trajectory import Limits, plan_joint
from settings.model import Settings
from tests.test_franka_contract import CONTROL_HZ, FakeClock, RecordingArmController, _line

# these fakes have no controller switch (tests/test_franka_contract.py tests the priming for one)
NO_SWITCH = 0.0  # [s]

DETECT_WITHIN_S = 0.1  # [s] the bound on noticing a refused stream
INJECTED_NORM = 0.32  # [rad] the injected command: norm over 7 joints ...
INJECTED_MAX = 0.13  # [rad] ... while no joint is further than this
POSE_ATOL = 1e-9  # [m] exact arithmetic
NEW_MESSAGE_M = 1e-4  # [m] a new message's pose differs from the last one's by this much
WRAP_FIXED_DEG = 1.0  # [deg] a repaired rotation is within this of the truth (modulo symmetry)


def injected_offset() -> np.ndarray:
    """A 7-joint offset with norm INJECTED_NORM and no joint beyond INJECTED_MAX."""
    d = np.full(7, INJECTED_NORM / np.sqrt(7)) * np.array([1, -1, 1, -1, 1, -1, 1])
    assert np.linalg.norm(d) == pytest.approx(INJECTED_NORM) and np.abs(d).max() < INJECTED_MAX
    return d


class IgnoringArm(RecordingArmController):
    """Follows commands until backend time `t_fail`, then silently ignores them (as the course
    API does with a command it refuses)."""

    def __init__(self, q0, clock, t_fail):
        super().__init__(q0)
        self.clock, self.t_fail = clock, t_fail

    def safe_set_joint_positions_velocities(self, positions, velocities):
        self.calls.append(("stream", np.asarray(positions, float).copy(),
                           np.asarray(velocities, float).copy()))
        if self.clock() < self.t_fail:
            self.q, self.dq = np.asarray(positions, float), np.asarray(velocities, float)


def test_norm_check_refuses_what_a_per_joint_check_passes():
    """The injected start (0.32 rad by the norm, every joint < 0.13 rad) raises before sending."""
    arm, clock = RecordingArmController(panda.Q_NEUTRAL), FakeClock()
    robot = FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ, switch_prime_s=NO_SWITCH)
    start = panda.Q_NEUTRAL + injected_offset()
    assert np.abs(start - panda.Q_NEUTRAL).max() < STREAM_POSE_STEP  # a per-joint check passes
    with pytest.raises(BackendError, match="norm over 7 joints"):
        robot.execute(_line(start, start + 0.05, 0.5))
    assert arm.calls == []


def test_norm_check_refuses_a_velocity_step_over_two_rad_per_s():
    """A first sample whose velocity is 2.1 rad/s (norm) from the measured one is not sent."""
    arm, clock = RecordingArmController(panda.Q_NEUTRAL), FakeClock()
    robot = FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ, switch_prime_s=NO_SWITCH)
    traj = _line(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.05, 0.5)
    traj.dq[:] = 2.1 / np.sqrt(7)
    assert np.linalg.norm(traj.dq[0]) > STREAM_VELOCITY_STEP
    with pytest.raises(BackendError, match="rad/s"):
        robot.execute(traj)
    assert arm.calls == []


def test_stream_into_a_void_is_detected_within_a_tenth_of_a_second():
    """An arm that stops following mid-stream raises BackendError within 0.1 s and is held."""
    clock = FakeClock()
    t_fail = clock.t + 0.3
    arm = IgnoringArm(panda.Q_NEUTRAL, clock, t_fail)
    robot = FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ, switch_prime_s=NO_SWITCH)
    with pytest.raises(BackendError, match="stopped following"):
        robot.execute(_line(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 1.0, 2.0))
    assert t_fail < clock.t <= t_fail + DETECT_WITHIN_S
    last = arm.calls[-1]
    np.testing.assert_allclose(last[1], arm.q, atol=POSE_ATOL, err_msg="held at the measured pose")
    np.testing.assert_allclose(last[2], 0.0, err_msg="held at rest")


def test_a_trailing_arm_that_keeps_following_is_not_a_stall():
    """An arm that trails a moving stream by a constant lag (beyond the tolerance, but moving
    with the commands) and reaches a command repeated finishes the trajectory."""

    class Trailing(RecordingArmController):
        def safe_set_joint_positions_velocities(self, positions, velocities):
            self.calls.append(("stream",))
            target = np.asarray(positions, float)
            step = target - self.q
            lag = 0.0 if np.array_equal(target, self.calls_target) else 2 * STALL_TOL
            n = np.linalg.norm(step)
            self.q = target - (step / n) * min(lag, n) if n > 0 else target
            self.calls_target = target

        calls_target = None

    arm, clock = Trailing(panda.Q_NEUTRAL), FakeClock()
    robot = FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ, switch_prime_s=NO_SWITCH)
    assert robot.execute(_line(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.5, 1.0)).ok


# -- an arm under impedance control that coasts when its commands are ignored --------------------

IMPEDANCE_TAU_S = 0.14  # [s] the course API emulation's convergence time constant (kp 0.03)
SLOW = Limits.scaled(0.3, 0.2, 0.2)  # 30 % velocity
STREAM_HZ = 240.0  # [Hz] the default control rate


class CoastingArm(RecordingArmController):
    """Joint impedance towards the last accepted (q, dq): velocity dq + (q - measured) / TAU,
    integrated by its clock; from backend time `t_fail` every command is silently ignored, so
    the arm coasts on the last one's velocity and comes to rest a little past it (what the
    course API emulation's arm does, by benchmark)."""

    SUBSTEP_S = 1e-3

    def __init__(self, q0, t_fail=None):
        super().__init__(q0)
        self.t, self.t_fail = 100.0, t_fail
        self.q_t, self.dq_t = self.q.copy(), np.zeros(7)

    def __call__(self):  # the clock
        return self.t

    def sleep(self, seconds):
        end = self.t + seconds
        while self.t < end - 1e-12:
            h = min(self.SUBSTEP_S, end - self.t)
            self.dq = self.dq_t + (self.q_t - self.q) / IMPEDANCE_TAU_S
            self.q = self.q + self.dq * h
            self.t += h

    def safe_set_joint_positions_velocities(self, positions, velocities):
        self.calls.append(("stream",))
        if self.t_fail is None or self.t < self.t_fail:
            self.q_t = np.asarray(positions, float).copy()
            self.dq_t = np.asarray(velocities, float).copy()


def _coasting(t_fail_after=None, phase=None, limits=SLOW):
    """A robot over a CoastingArm, and a 1-rad-per-joint-ish move; the arm ignores commands
    from `phase` of the move's duration on (never when None)."""
    arm = CoastingArm(panda.Q_NEUTRAL)
    robot = FrankaRobot(arm, arm, arm.sleep, control_hz=STREAM_HZ, switch_prime_s=NO_SWITCH)
    q1 = panda.Q_NEUTRAL + np.array([0.8, 0.4, -0.5, 0.6, 0.5, -0.4, 1.0])
    move = plan_joint(panda.Q_NEUTRAL, q1, limits, 1.0 / STREAM_HZ)
    if phase is not None:
        arm.t_fail = arm.t + phase * move.duration
    return arm, robot, move


@pytest.mark.parametrize("phase", [0.05, 0.2, 0.4, 0.6, 0.75])
def test_a_coasting_arm_whose_commands_are_ignored_is_noticed_within_a_tenth_of_a_second(phase):
    """At 30 % velocity the ignored arm keeps moving on the last command's velocity; the
    adapter still raises BackendError within 0.1 s of the first ignored command (a fixed
    0.03 rad tolerance took 0.10-0.15 s here) and holds the arm."""
    arm, robot, move = _coasting(phase=phase)
    with pytest.raises(BackendError, match="stopped following"):
        robot.execute(move)
    assert arm.t_fail < arm.t <= arm.t_fail + DETECT_WITHIN_S, arm.t - arm.t_fail


@pytest.mark.parametrize("limits", [SLOW, Limits.scaled(1.0, 0.5, 0.1)], ids=["30%", "default"])
def test_a_coasting_arm_that_follows_is_not_a_stall(limits):
    """The same impedance arm, its commands accepted, finishes the move at 30 % and at the
    default limits, and ends within reach of the last sample."""
    arm, robot, move = _coasting(limits=limits)
    result = robot.execute(move)
    assert result.ok, result
    assert robot.time() <= move.duration + END_SETTLE_S


def test_ignored_last_samples_leave_the_end_unreached_and_raise():
    """Commands ignored over the last 10 % of the move: the arm stops short of the end, and
    execute raises BackendError instead of reporting success."""
    arm, robot, move = _coasting(phase=0.9)
    with pytest.raises(BackendError, match="did not reach"):
        robot.execute(move)
    assert arm.t <= arm.t_fail + 0.1 * move.duration + 2 * END_SETTLE_S


def test_a_deadline_holds_the_arm_where_it_is():
    """Stopping at a deadline commands the measured pose at rest, not the last moving sample."""
    arm, clock = RecordingArmController(panda.Q_NEUTRAL), FakeClock()
    robot = FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ, switch_prime_s=NO_SWITCH)
    robot.execute(_line(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.2, 1.0), deadline=0.3)
    np.testing.assert_allclose(arm.calls[-1][2], 0.0, err_msg="velocity of the hold")


# -- the tolerances, as constructor arguments ------------------------------------------------

WRIST_ERROR = np.array([0, 0, 0, 0, 0.012, 0.012, 0.012])  # [rad] 0.021 by the norm


class SteadyErrorArm(RecordingArmController):
    """Follows every command but settles WRIST_ERROR short of it on the wrist joints (a soft
    impedance law's steady-state error under gravity)."""

    def safe_set_joint_positions_velocities(self, positions, velocities):
        self.calls.append(("stream",))
        self.q = np.asarray(positions, float) - WRIST_ERROR
        self.dq = np.asarray(velocities, float)


def test_a_steady_state_wrist_error_trips_the_default_end_tolerance_not_a_wider_one():
    """The arm follows the stream but ends 0.021 rad (norm) short: the default END_TOL (0.01)
    raises, StreamTolerances(end_tol=0.03) given to the constructor lets the move end."""
    start, end = panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.3
    clock = FakeClock()
    robot = FrankaRobot(SteadyErrorArm(start), clock, clock.sleep, control_hz=CONTROL_HZ,
                            switch_prime_s=NO_SWITCH)
    with pytest.raises(BackendError, match="did not reach"):
        robot.execute(_line(start, end, 0.5))
    clock = FakeClock()
    robot = FrankaRobot(SteadyErrorArm(start), clock, clock.sleep, control_hz=CONTROL_HZ,
                        tolerances=StreamTolerances(end_tol=0.03))
    assert robot.execute(_line(start, end, 0.5)).ok
    assert robot.tolerances.stall_tol == STALL_TOL  # the others keep their defaults


@pytest.mark.parametrize("bad", [dict(stall_tol=0.0), dict(stall_lag_s=-1e-3),
                                 dict(stall_lag_s2=-1.0), dict(stall_periods=-1),
                                 dict(stall_periods=1.5), dict(follow_fraction=0.0),
                                 dict(follow_fraction=1.2), dict(end_tol=0.0),
                                 dict(end_settle_s=0.0)], ids=lambda d: next(iter(d)))
def test_stream_tolerances_refuse_values_that_cannot_work(bad):
    """Each tolerance is checked; the error names it."""
    with pytest.raises(ValueError, match=next(iter(bad))):
        StreamTolerances(**bad)


def test_stream_tolerances_accept_the_bounds_of_their_ranges():
    """The bounds themselves are allowed: no period tolerated beyond the tolerance
    (stall_periods=0), the whole of the commands' advance (follow_fraction=1), no speed or
    acceleration term (stall_lag_s=0, stall_lag_s2=0)."""
    for ok in (dict(stall_periods=0), dict(follow_fraction=1.0), dict(stall_lag_s=0.0),
               dict(stall_lag_s2=0.0)):
        (name, value), = ok.items()
        assert getattr(StreamTolerances(**ok), name) == value


def test_stream_refusal_at_margin_one_is_the_courses_own_check():
    """The course ignores a command more than 0.25 rad or 2.0 rad/s (norms over 7 joints) from
    the measured state: at margin 1 exactly those steps pass and a hair more is refused; at the
    default margin the refusal says what we keep under (0.8 of each: 0.2 rad, 1.6 rad/s)."""
    zero = np.zeros(7)
    e0 = np.eye(7)[0]
    assert franka.stream_refusal(STREAM_POSE_STEP * e0, zero, zero, zero, margin=1.0) is None
    assert franka.stream_refusal(zero, STREAM_VELOCITY_STEP * e0, zero, zero, margin=1.0) is None
    assert franka.stream_refusal(0.2501 * e0, zero, zero, zero, margin=1.0) is not None
    assert franka.stream_refusal(zero, 2.001 * e0, zero, zero, margin=1.0) is not None
    pose = franka.stream_refusal(0.21 * e0, zero, zero, zero)
    assert pose.startswith("0.210 rad from the measured pose") and "we keep under 0.2)" in pose
    speed = franka.stream_refusal(zero, 1.7 * e0, zero, zero)
    assert speed.startswith("1.700 rad/s from the measured velocity")
    assert "we keep under 1.6)" in speed


# -- the stream watch, period by period -----------------------------------------------------

WATCH_T0 = 10.0  # [s] backend time of the first command (a match is under way)
WATCH_DT = 1.0 / STREAM_HZ  # [s] one control period


def test_the_stall_tolerance_grows_with_the_commands_acceleration():
    """From rest, the next sample's velocity 0.1 rad/s after one period (24 rad/s^2) adds
    stall_lag_s2 x 24 = 2.4 mrad to stall_tol's 6 mrad: an arm that has not moved is 8 mrad
    behind and within it, 9 mrad behind and not (stall_periods=0: the first period counts)."""
    e0 = np.eye(7)[0]
    tol = StreamTolerances(stall_periods=0)
    for lag, stalled in ((0.008, False), (0.009, True)):
        watch = franka.StreamWatch(tol)
        watch.sent(panda.Q_NEUTRAL, np.zeros(7), panda.Q_NEUTRAL, WATCH_T0)
        why = watch.check(panda.Q_NEUTRAL, panda.Q_NEUTRAL + lag * e0, 0.1 * e0,
                          WATCH_T0 + WATCH_DT)
        assert (why is not None) == stalled, (lag, why)
    assert "tolerance 0.0084" in why and "24.0 rad/s^2" in why


def test_the_stall_tolerance_grows_with_the_last_commands_speed():
    """A last command at 1 rad/s (norm) adds stall_lag_s x 1 = 4 mrad to stall_tol's 6 mrad: an
    arm that has not moved is 8 mrad behind the next sample (same velocity) and within it,
    11 mrad behind and not (stall_periods=0)."""
    e0 = np.eye(7)[0]
    tol = StreamTolerances(stall_periods=0)
    for lag, stalled in ((0.008, False), (0.011, True)):
        watch = franka.StreamWatch(tol)
        watch.sent(panda.Q_NEUTRAL, e0, panda.Q_NEUTRAL, WATCH_T0)
        why = watch.check(panda.Q_NEUTRAL, panda.Q_NEUTRAL + lag * e0, e0, WATCH_T0 + WATCH_DT)
        assert (why is not None) == stalled, (lag, why)
    assert "tolerance 0.0100 at 1.00 rad/s" in why


def test_an_arm_moving_exactly_the_follow_fraction_of_the_advance_is_following():
    """Not following is moving *less* than follow_fraction of the commands' advance: with
    follow_fraction 0.5, an arm that moved 10 mrad while the commands advanced 20 mrad is
    following, though it is further behind than the tolerance (exact binary arithmetic from
    zero); 9 mrad is not."""
    e0 = np.eye(7)[0]
    zero = np.zeros(7)
    tol = StreamTolerances(stall_periods=0, follow_fraction=0.5)
    for moved, stalled in ((0.01, False), (0.009, True)):
        watch = franka.StreamWatch(tol)
        watch.sent(0.02 * e0, zero, zero, WATCH_T0)
        why = watch.check(moved * e0, 0.04 * e0, zero, WATCH_T0 + WATCH_DT)
        assert (why is not None) == stalled, (moved, why)


def test_a_lag_exactly_at_the_tolerance_is_not_behind():
    """Behind is further than the tolerance: at rest (no speed, no acceleration) a lag of
    exactly stall_tol from a standing arm is within it, a hair more is not (exact binary
    arithmetic from zero; stall_periods=0)."""
    e0 = np.eye(7)[0]
    zero = np.zeros(7)
    tol = StreamTolerances(stall_periods=0)
    for lag, stalled in ((STALL_TOL, False), (STALL_TOL * (1 + 1e-9), True)):
        watch = franka.StreamWatch(tol)
        watch.sent(zero, zero, zero, WATCH_T0)
        why = watch.check(zero, lag * e0, zero, WATCH_T0 + WATCH_DT)
        assert (why is not None) == stalled, (lag, why)


def test_the_periods_behind_must_be_in_a_row():
    """Default tolerances (stall_periods=2): an arm that stays put for two periods of a stream
    advancing 10 mrad a period, catches up, and stays put for two more has not stopped
    following; a third period behind in a row is a stall."""
    e0 = np.eye(7)[0]
    watch = franka.StreamWatch()
    command = [panda.Q_NEUTRAL + 0.01 * k * e0 for k in range(7)]
    # the measured pose at each period: put, put, caught up with command 2, then put there
    measured = [command[0], command[0], command[2], command[2], command[2], command[2]]
    watch.sent(command[0], np.zeros(7), command[0], WATCH_T0)
    verdicts = []
    for k in range(1, 7):
        t = WATCH_T0 + k * WATCH_DT
        q_now = measured[k - 1]
        verdicts.append(watch.check(q_now, command[k], np.zeros(7), t))
        watch.sent(command[k], np.zeros(7), q_now, t)
    assert verdicts[:5] == [None] * 5, verdicts
    assert verdicts[5] is not None and "for 3 control periods (> 2)" in verdicts[5]


def test_the_constructor_refuses_tolerances_of_the_wrong_type():
    """tolerances must be a StreamTolerances (not a bare number)."""
    clock = FakeClock()
    with pytest.raises(ValueError, match="StreamTolerances"):
        FrankaRobot(RecordingArmController(panda.Q_NEUTRAL), clock, clock.sleep,
                    tolerances=0.03)


# -- deadlines ----------------------------------------------------------------------------------


def test_a_gripper_command_that_does_not_block_is_awaited_no_longer_than_the_deadline():
    """exec_gripper_cmd returning None (it did not block) is waited for, but not past the
    deadline in backend time."""

    class NonBlocking(RecordingArmController):
        def exec_gripper_cmd(self, pos, force=None):
            super().exec_gripper_cmd(pos, force)
            return None

    clock = FakeClock()
    robot = FrankaRobot(NonBlocking(panda.Q_NEUTRAL), clock, clock.sleep, control_hz=CONTROL_HZ,
                            switch_prime_s=NO_SWITCH)
    robot.gripper(0.08, 20.0, deadline=0.2)
    assert robot.time() <= 0.2 + 1e-9


# -- the image message path ---------------------------------------------------------------------


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_image_messages_decode_to_rgb(encoding):
    """rgb8, bgr8 and mono8 messages come back as the RGB image (mono8: its luma, three times)."""
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    out = image_from_message(image_message(rgb, encoding, stamp=1.0))
    assert out.shape == (6, 5, 3) and out.dtype == np.uint8
    if encoding == "mono8":
        luma = np.round(rgb @ np.array([0.299, 0.587, 0.114])).astype(np.uint8)
        np.testing.assert_array_equal(out, np.repeat(luma[:, :, None], 3, axis=2))
    else:
        np.testing.assert_array_equal(out, rgb, err_msg=encoding)


def test_image_rows_with_padding_and_bad_encodings():
    """A row `step` wider than the pixels is honoured; an unknown encoding is named."""
    from dataclasses import replace

    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    padded = np.zeros((2, 12), np.uint8)
    padded[:, :9] = rgb.reshape(2, 9)
    msg = replace(image_message(rgb, "rgb8", 0.0), step=12, data=padded.tobytes())
    np.testing.assert_array_equal(image_from_message(msg), rgb)
    with pytest.raises(BackendError, match="'yuv422'"):
        image_from_message(replace(msg, encoding="yuv422"))


def test_image_source_gives_the_newest_frame_and_its_intrinsics():
    """The source returns None until both topics delivered, then the newest image and K."""
    source = ImageSource()
    K = np.array([[493.9, 0, 400], [0, 493.9, 223], [0, 0, 1]])
    assert source() is None
    source.on_info(camera_info_message(K, 5, 6, 0.0))
    assert source() is None
    for value in (10, 20):
        source.on_image(image_message(np.full((6, 5, 3), value, np.uint8), "bgr8", 0.0))
    image, K_out = source()
    assert image[0, 0, 0] == 20 and source.frames == 2
    np.testing.assert_array_equal(K_out, K)


# -- the start-up check -------------------------------------------------------------------------


class Detector:
    def __init__(self, mount=panda.T_EE_CAMERA):
        self.mount = mount

    def get_H_ee_camera(self):
        return self.mount


def _source_with_frames() -> ImageSource:
    source = ImageSource()
    source.on_info(camera_info_message(np.eye(3), 5, 6, 0.0))
    source.on_image(image_message(np.zeros((6, 5, 3), np.uint8), "rgb8", 0.0))
    return source


def _check(arm, detector, source):
    clock = FakeClock()
    return startup_check(arm, detector, source, clock, clock.sleep, timeout_s=1.0)


def test_startup_check_passes_and_returns_the_mount():
    """With everything there the check returns the camera mount, also when the readings come
    as plain lists (through the bridge's JSON)."""
    T = _check(RecordingArmController(panda.Q_NEUTRAL), Detector(), _source_with_frames())
    np.testing.assert_array_equal(T, panda.T_EE_CAMERA)
    T = _check(RecordingArmController(panda.Q_NEUTRAL), Detector(panda.T_EE_CAMERA.tolist()),
               _source_with_frames())
    assert isinstance(T, np.ndarray)
    np.testing.assert_array_equal(T, panda.T_EE_CAMERA)


def test_startup_check_needs_a_positive_timeout():
    """The frames' wait needs a deadline: a timeout that is not > 0 is refused."""
    clock = FakeClock()
    with pytest.raises(ValueError, match="timeout_s"):
        startup_check(RecordingArmController(panda.Q_NEUTRAL), Detector(),
                      _source_with_frames(), clock, clock.sleep, timeout_s=0.0)


@pytest.mark.parametrize("missing", franka.STARTUP_CHECKS)
def test_startup_check_names_the_first_missing_piece(missing):
    """Each missing piece, with all later ones missing too, is named alone on one line."""
    arm = RecordingArmController(panda.Q_NEUTRAL)
    detector, source = Detector(), _source_with_frames()
    order = franka.STARTUP_CHECKS
    gone = set(order[order.index(missing):])
    if "arm state" in gone:
        arm.get_positions = lambda include_gripper=False: None
    if "gripper state" in gone:
        arm.get_gripper_state = lambda: None
    if "camera frames" in gone:
        source = ImageSource()
    if "camera mount" in gone:
        detector = Detector(mount=None)
    with pytest.raises(BackendError) as err:
        _check(arm, detector, source)
    message = str(err.value)
    assert message.startswith(f"start-up check: no {missing}:") and "\n" not in message


# -- perception.source = course -----------------------------------------------------------------


class ListDetector:
    def __init__(self, pairs):
        self.pairs = pairs

    def get_detections(self):
        return self.pairs


def _resting_block(s: Settings, yaw: float = 0.0) -> np.ndarray:
    """(4, 4) a block resting flat on blue's static platform at `yaw` [rad]."""
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw)
    T[:3, 3] = (0.5, 0.17, s.arena.platform_height + s.arena.block_size / 2)
    return T


def _frame(T_base_camera, t) -> CameraFrame:
    return CameraFrame(np.zeros((2, 2, 3), np.uint8), np.eye(3), T_base_camera, t)


def test_course_detections_become_the_same_belief_in_the_base_frame():
    """(name, H_camera_block) pairs are put in the base frame and confirmed after two frames
    (two messages: the second's pose differs, as a new measurement's does)."""
    s = Settings()
    T_base_camera = kinematics.forward(panda.Q_NEUTRAL) @ panda.T_EE_CAMERA
    T_base_block = _resting_block(s)
    perception = CoursePerception(Perception(s.arena, "blue"), ListDetector([]))
    for t, dx in ((1.0, 0.0), (1.1, NEW_MESSAGE_M)):
        T = T_base_block.copy()
        T[0, 3] += dx
        H = np.linalg.inv(T_base_camera) @ T
        perception.detector = ListDetector([("cube1_static", H), ("not_a_cube", H)])
        raw = perception.update(_frame(T_base_camera, t))
    assert [d.name for d in raw] == ["cube1_static"] and perception.unknown == ["not_a_cube"] * 2
    belief = perception.blocks(1.1)
    assert set(belief) == {"cube1_static"}
    np.testing.assert_allclose(belief["cube1_static"].T_base_block, T_base_block,
                               atol=NEW_MESSAGE_M)


def test_a_repeated_detection_list_is_not_a_new_frame():
    """The course's detector returns its last list until the next message: the same list
    (bitwise, even rebuilt as plain lists) adds no observation, so it cannot confirm a block
    alone, and comes back as first seen: that frame's time and base-frame pose, not the
    moved camera's. The next message (a different pose) is a new frame."""
    s = Settings()
    T_cam1 = kinematics.forward(panda.Q_NEUTRAL) @ panda.T_EE_CAMERA
    T_cam2 = T_cam1.copy()
    T_cam2[:3, 3] += (0.03, -0.02, 0.01)  # the arm moved before the next look
    T_base_block = _resting_block(s)
    H = np.linalg.inv(T_cam1) @ T_base_block
    perception = CoursePerception(Perception(s.arena, "blue"),
                                  ListDetector([("cube1_static", H)]))
    (first,) = perception.update(_frame(T_cam1, 1.0))
    perception.detector = ListDetector([("cube1_static", H.tolist())])  # the same, via JSON
    (again,) = perception.update(_frame(T_cam2, 1.5))
    assert perception.repeats == 1 and again.t == first.t == 1.0
    np.testing.assert_allclose(again.T_base_block, T_base_block, atol=POSE_ATOL)
    assert perception.blocks(1.5) == {} and perception.track("cube1_static").frames == 1
    H2 = np.linalg.inv(T_cam2) @ T_base_block  # a new message, from the new pose
    perception.detector = ListDetector([("cube1_static", H2)])
    perception.update(_frame(T_cam2, 2.0))
    assert set(perception.blocks(2.0)) == {"cube1_static"} and perception.repeats == 1


# -- the course's orientations, averaged over faces in Euler angles --------------------------


def _looking_down(p_block) -> np.ndarray:
    """(4, 4) a camera 0.3 m above a block, looking straight down (its z = base -z)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = np.asarray(p_block) + (0.01, -0.02, 0.30)
    return T


def _lab_average(T_camera_block, faces_roll_offsets, faces_yaw_offsets=None) -> np.ndarray:
    """H_camera_block as the lab's pipeline makes it: each face's Euler angles (static xyz)
    are the block's own plus a small reading error that may carry them across the +/-pi cut,
    wrapped to (-pi, pi], then averaged arithmetically."""
    roll, pitch, yaw = euler_xyz(T_camera_block[:3, :3])
    n = len(faces_roll_offsets)
    yaw_offsets = faces_yaw_offsets or [0.0] * n
    wrap = lambda a: math.atan2(math.sin(a), math.cos(a))  # noqa: E731
    faces = [(wrap(roll + dr), pitch, wrap(yaw + dy))
             for dr, dy in zip(faces_roll_offsets, yaw_offsets)]
    H = np.array(T_camera_block, dtype=float)
    H[:3, :3] = from_euler_xyz(*np.mean(faces, axis=0))
    return H


@pytest.mark.parametrize("offsets", [(0.01, 0.01, -0.01), (0.01, -0.01, -0.01)],
                         ids=["one-of-three-wrapped", "two-of-three-wrapped"])
def test_a_pose_averaged_across_the_euler_wrap_is_laid_flat_again(offsets):
    """Seen from above, a flat block sits at a roll of pi in the camera frame, on the cut: its
    faces' rolls straddle it and the lab's average is 120 degrees off (30 from any symmetry).
    CoursePerception's estimate is the block's true rotation (modulo symmetry), yaw included,
    resting flat."""
    s = Settings()
    T_base_block = _resting_block(s, yaw=0.3)
    T_base_camera = _looking_down(T_base_block[:3, 3])
    H = _lab_average(np.linalg.inv(T_base_camera) @ T_base_block, offsets)
    R_course = (T_base_camera @ H)[:3, :3]
    assert math.degrees(angle_modulo_symmetry(R_course, T_base_block[:3, :3])) > 25.0
    perception = CoursePerception(Perception(s.arena, "blue"), ListDetector([("cube1_static", H)]))
    (est,) = perception.estimates(_frame(T_base_camera, 1.0))
    error = math.degrees(angle_modulo_symmetry(est.T_base_block[:3, :3], T_base_block[:3, :3]))
    assert error < WRAP_FIXED_DEG and est.resting and perception.unwrapped == 1
    np.testing.assert_allclose(est.T_base_block[:3, 3], T_base_block[:3, 3], atol=POSE_ATOL)


def test_a_pose_without_a_wrap_keeps_the_courses_rotation_and_a_tilted_one_at_rest_is_rejected():
    """A clean average is used as given (snapped upright); a block at a resting height whose
    rotation no wrap candidate lays flat is rejected, named in `inconsistent`."""
    s = Settings()
    T_base_block = _resting_block(s, yaw=0.3)
    T_base_camera = _looking_down(T_base_block[:3, 3])
    clean = _lab_average(np.linalg.inv(T_base_camera) @ T_base_block, (-0.01, -0.01, -0.01))
    tilted = np.linalg.inv(T_base_camera) @ T_base_block
    tilted[:3, :3] = tilted[:3, :3] @ from_euler_xyz(0.0, math.radians(45.0), 0.0)
    perception = CoursePerception(Perception(s.arena, "blue"), ListDetector(
        [("cube1_static", clean), ("cube2_static", tilted)]))
    (est,) = perception.estimates(_frame(T_base_camera, 1.0))
    assert est.block == 1 and perception.unwrapped == 0
    assert perception.inconsistent == ["cube2_static"]
    assert math.degrees(angle_modulo_symmetry(est.T_base_block[:3, :3],
                                              T_base_block[:3, :3])) < WRAP_FIXED_DEG
    assert up_axis(est.T_base_block[:3, :3])[2] < 1e-9


def test_course_source_on_the_pybullet_backend_is_one_clear_error():
    """perception.source = course needs a course detector: on pybullet it is refused, naming it."""
    from settings import SettingsError, load_settings

    with pytest.raises(SettingsError, match=r"^settings: perception.source 'course' needs"):
        load_settings(None, ["perception.source=course"], cli={"backend": "pybullet"})
    s = load_settings(None, ["perception.source=course"], cli={"backend": "franka-sim"})
    assert s.perception.source == "course"
