"""Contract test of the franka backend against a RECORDING FAKE of the course's ArmController.

There is no real robot here: the fake below records what the adapter sends and moves its
joints to the commanded positions. It keeps to the course API's facts (its source, and
franka_ros_interface's hand under it): `exec_gripper_cmd` clamps the width to [0.0001, 0.2] m
and the force to [0.01, 50] N, a force of 0 or None is a move, and it returns whether the
action finished, not whether it grasped; the hand's grasp succeeds only when the fingers stop
within 5 mm of the commanded width, and the force reading is always 0. After a collision
reflex the arm ignores every command until enable_robot(). Its readings come as plain lists,
as through the bridge's JSON. It checks the adapter keeps to the course API's calls and rules,
not that a Panda would do the same.
"""

from __future__ import annotations

import numpy as np
from types import SimpleNamespace
import pytest

from app.backends.course.adapter import (
    GRASP_EPSILON, GRIPPER_FORCE_CAP, STREAM_POSE_STEP, FrankaRobot, ReflexError, check_team,
)
from motion import panda
from motion.trajectory import Trajectory
from settings.model import Settings
from states.robot import BackendError, BackendLost
from states.skills import CLOSE_WIDTH, OPEN_WIDTH, Skills

# these fakes have no controller switch (tests/test_franka_contract.py tests the priming for one)
NO_SWITCH = 0.0  # [s]

CONTROL_HZ = 100.0  # [Hz]
Q_ATOL = 1e-9  # [rad]
DETECT_WITHIN_S = 0.1  # [s] an arm that stops following is noticed this soon
# The hand behind the course API (franka_ros_interface's GripperInterface, the Franka Hand)
HAND_MIN_WIDTH, HAND_MAX_WIDTH = 0.0001, 0.2  # [m] exec_gripper_cmd's clamp
HAND_MIN_FORCE, HAND_MAX_FORCE = 0.01, 50.0  # [N] ditto
HAND_TRAVEL = 0.08  # [m] the fingers open no wider
HAND_EPSILON = 0.005  # [m] a grasp succeeds when the fingers stop this close to the width
BLOCK = 0.05  # [m] the arena's block


class RecordingArmController:
    """RECORDING FAKE of core.interfaces.ArmController: records the calls, with its signatures;
    the joints go to the commanded positions; readings are plain lists.

    The hand: `object_width` [m] is what lies between the fingers (None: nothing). A grasp
    (a force) closes until the fingers meet it, or fully; `grasped` is the hand's own verdict
    on the last grasp (the fingers within HAND_EPSILON of the commanded width), which the
    course API does not return. A move (no force) goes to the width, or stops on the object."""

    def __init__(self, q0, object_width: float | None = None):
        self.q = np.array(q0, dtype=float)
        self.dq = np.zeros(7)
        self.width = HAND_TRAVEL  # [m] the fingers' opening
        self.object_width = object_width
        self.grasped: bool | None = None
        self.force = 0.0  # [N] the last grasp's, as clamped (the hand reads none back)
        self.calls: list[tuple] = []

    def get_positions(self, include_gripper=False):
        return self.q.tolist()

    def get_velocities(self, include_gripper=False):
        return self.dq.tolist()

    def safe_set_joint_positions_velocities(self, positions, velocities):
        positions = np.asarray(positions, float)
        self.calls.append(("stream", positions.copy(), np.asarray(velocities, float).copy()))
        # the course's own checks: pose step and velocity step
        assert np.linalg.norm(positions - self.q) <= STREAM_POSE_STEP
        self.q, self.dq = positions, np.asarray(velocities, float)

    def enable_robot(self):
        self.calls.append(("enable_robot",))

    def exec_gripper_cmd(self, pos, force=None):
        self.calls.append(("gripper", pos, force))
        width = min(HAND_MAX_WIDTH, max(HAND_MIN_WIDTH, pos))
        between = self.object_width is not None and self.object_width <= self.width
        if force:  # the course's own test: 0 or None is a move
            self.force = min(max(HAND_MIN_FORCE, force), HAND_MAX_FORCE)
            if width >= self.width:
                self.width = min(width, HAND_TRAVEL)
            else:
                self.width = self.object_width if between else 0.0
            self.grasped = abs(self.width - width) <= HAND_EPSILON
        else:
            target = min(width, HAND_TRAVEL)
            self.width = max(target, self.object_width) if between else target
        return True  # the action finished (within its 15 s), whatever the grasp's verdict

    def get_gripper_state(self):
        return {"position": [self.width / 2, self.width / 2], "force": [0.0, 0.0]}


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, s):
        self.t += s


def _line(q0, q1, duration, dt=0.01):
    n = int(round(duration / dt)) + 1
    s = np.linspace(0, 1, n)[:, None]
    q = q0 + (q1 - q0) * s
    dq = np.tile((q1 - q0) / duration, (n, 1))
    return Trajectory(dt=dt, q=q, dq=dq, ddq=np.zeros_like(q))


def _robot(q0=panda.Q_NEUTRAL, object_width=None):
    arm, clock = RecordingArmController(q0, object_width), FakeClock()
    return arm, clock, FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ,
                            switch_prime_s=NO_SWITCH)


def _skills(robot) -> Skills:
    s = Settings()
    return Skills(robot, None, s.robot, s.safety, s.tolerances)


def test_execute_streams_positions_and_velocities_to_the_end():
    """execute() streams every control period through the safe API and ends on the last sample."""
    arm, clock, robot = _robot()
    q1 = panda.Q_NEUTRAL + 0.2
    result = robot.execute(_line(panda.Q_NEUTRAL, q1, 0.5))
    streams = [c for c in arm.calls if c[0] == "stream"]
    assert result.ok
    assert len(streams) >= 0.5 * CONTROL_HZ
    np.testing.assert_allclose(streams[-1][1], q1, atol=Q_ATOL, err_msg="last streamed pose")
    assert robot.time() == pytest.approx(0.5, abs=2 / CONTROL_HZ)


def test_execute_stops_at_the_deadline():
    """A deadline in backend time stops streaming and reports it."""
    arm, clock, robot = _robot()
    result = robot.execute(_line(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 0.2, 1.0), deadline=0.3)
    assert not result.ok and result.reason == "deadline"
    assert result.t < 0.3 + 2 / CONTROL_HZ


def test_execute_refuses_a_trajectory_far_from_the_measured_pose():
    """A trajectory that starts away from where the arm is never sends a sample."""
    arm, clock, robot = _robot()
    far = panda.Q_NEUTRAL + 0.5
    with pytest.raises(BackendError, match="measured pose"):
        robot.execute(_line(far, far + 0.1, 0.5))
    assert arm.calls == []


# -- the hand -------------------------------------------------------------------------------------


def test_a_grasp_commanded_at_width_zero_fails_on_a_50_mm_block():
    """What the skills' close used to send, exec_gripper_cmd(0, F), on a 50 mm block: the
    action finishes (True) but the hand's grasp fails (50 mm is not within 5 mm of 0)."""
    arm = RecordingArmController(panda.Q_NEUTRAL, object_width=BLOCK)
    assert arm.exec_gripper_cmd(CLOSE_WIDTH, Settings().robot.gripper_force) is True
    assert arm.grasped is False
    assert arm.get_gripper_state()["force"] == [0.0, 0.0]


@pytest.mark.parametrize("block", [0.046, 0.048, BLOCK, 0.052, 0.054])
def test_the_skills_close_grasps_a_block_at_its_width(block):
    """The skills' close (width 0) on a block of 50 mm, or a few mm off, is commanded at the
    block's width: the hand's grasp succeeds and the skills read it as held."""
    arm, clock, robot = _robot(object_width=block)
    force = Settings().robot.gripper_force
    state = robot.gripper(CLOSE_WIDTH, force, deadline=5.0)
    (_, width, sent_force), = [c for c in arm.calls if c[0] == "gripper"]
    assert abs(BLOCK - width) < GRASP_EPSILON and sent_force == force
    assert arm.grasped is True, f"{1000 * block:.0f} mm block, commanded {1000 * width} mm"
    assert robot.last_grasp.held and _skills(robot).holding(robot.gripper_state())
    assert state.forces == (0.0, 0.0)  # what the hand reads: no force is made up


@pytest.mark.parametrize("block", [None, 0.038, 0.057], ids=["nothing", "38mm", "57mm"])
def test_a_grasp_outside_the_epsilon_window_is_a_miss_the_skills_read(block):
    """Nothing between the fingers (they close fully), or an object whose width the hand's
    grasp rejects (57 mm reads inside the skills' band, but the hand holds it with no force):
    a miss; the hand is left open and the skills read it as not holding."""
    arm, clock, robot = _robot(object_width=block)
    state = robot.gripper(CLOSE_WIDTH, 20.0, deadline=5.0)
    assert arm.grasped is False
    assert not robot.last_grasp.held
    assert not _skills(robot).holding(state) and not _skills(robot).holding()
    assert state.width == pytest.approx(HAND_TRAVEL)


def test_gripper_stays_within_the_course_clamps_and_open_sends_no_force():
    """A grasp's force is clamped to the course's [0.01, 50] N (never 0, which is a move);
    opening moves the fingers without a force, within the hand's travel."""
    arm, clock, robot = _robot(object_width=BLOCK)
    robot.gripper(0.0, 70.0, deadline=5.0)
    robot.gripper(0.12, 20.0, deadline=10.0)
    robot.gripper(0.0, 0.0, deadline=15.0)
    grips = [c for c in arm.calls if c[0] == "gripper"]
    assert grips[0][2] == GRIPPER_FORCE_CAP
    assert grips[1] == ("gripper", OPEN_WIDTH, None)
    assert grips[2][2] == HAND_MIN_FORCE and arm.grasped is True
    assert all(HAND_MIN_WIDTH <= w <= HAND_TRAVEL for _, w, _ in grips)


def test_the_grasp_width_is_a_constructor_argument_within_the_hand():
    """grasp_width sets where a close is commanded; outside the hand's travel it is refused."""
    arm, clock = RecordingArmController(panda.Q_NEUTRAL, object_width=0.04), FakeClock()
    robot = FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ, grasp_width=0.04)
    robot.gripper(CLOSE_WIDTH, 20.0, deadline=5.0)
    assert arm.grasped is True
    for bad in (0.0, 0.009, 0.09):
        with pytest.raises(ValueError, match="grasp_width"):
            FrankaRobot(arm, clock, clock.sleep, grasp_width=bad)


# -- the collision reflex -------------------------------------------------------------------------


class ReflexArm(RecordingArmController):
    """The RECORDING FAKE with a collision reflex at backend time `t_reflex`: from then on every
    command is recorded and ignored until enable_robot() is called (as the real arm does)."""

    def __init__(self, q0, clock, t_reflex):
        super().__init__(q0)
        self.clock, self.t_reflex = clock, t_reflex
        self.reflex = False

    def safe_set_joint_positions_velocities(self, positions, velocities):
        if self.t_reflex is not None and self.clock() >= self.t_reflex:
            self.reflex, self.t_reflex = True, None
        if self.reflex:
            self.calls.append(("ignored",))
            self.dq = np.zeros(7)  # the reflex stopped the arm
            return
        super().safe_set_joint_positions_velocities(positions, velocities)

    def enable_robot(self):
        super().enable_robot()
        self.reflex = False


def test_a_collision_reflex_is_cleared_with_enable_robot_and_reported_for_recover():
    """An arm that stops following after a reflex: execute notices within 0.1 s, calls
    enable_robot() once, holds the arm and raises ReflexError (a BackendError, not a lost
    backend: the controller's on_exception sends it to Recover); the arm then follows again."""
    clock = FakeClock()
    t_reflex = clock.t + 0.3
    arm = ReflexArm(panda.Q_NEUTRAL, clock, t_reflex)
    robot = FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ, switch_prime_s=NO_SWITCH)
    with pytest.raises(ReflexError, match=r"enable_robot\(\) called") as err:
        robot.execute(_line(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 1.0, 2.0))
    assert isinstance(err.value, BackendError) and not isinstance(err.value, BackendLost)
    assert t_reflex < clock.t <= t_reflex + DETECT_WITHIN_S
    kinds = [c[0] for c in arm.calls]
    assert kinds.count("enable_robot") == 1 and robot.reflexes_cleared == 1
    after = arm.calls[kinds.index("enable_robot") + 1:]
    assert after and after[-1][0] == "stream", "held once re-enabled"
    np.testing.assert_allclose(after[-1][2], 0.0, err_msg="held at rest")
    q = np.asarray(robot.joint_state().q)
    assert robot.execute(_line(q, q + 0.1, 0.3)).ok


def test_an_arm_without_enable_robot_stalls_with_a_plain_backend_error():
    """Without enable_robot() nothing can clear a reflex: a BackendError that says so."""
    clock = FakeClock()
    arm = ReflexArm(panda.Q_NEUTRAL, clock, clock.t + 0.2)
    arm.enable_robot = None
    robot = FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ, switch_prime_s=NO_SWITCH)
    with pytest.raises(BackendError, match="no enable_robot") as err:
        robot.execute(_line(panda.Q_NEUTRAL, panda.Q_NEUTRAL + 1.0, 2.0))
    assert not isinstance(err.value, ReflexError)


# -- the team -------------------------------------------------------------------------------------


def test_check_team_passes_a_match_and_names_both_on_a_mismatch():
    """The ROS parameter `team` equal to --team passes; otherwise one line naming both."""
    check_team("blue", "blue")
    check_team("red", b"red")
    for value, fix in (("red", "--team red"), (None, "one of red, blue"), ("green", "one of")):
        with pytest.raises(BackendError) as err:
            check_team("blue", value)
        message = str(err.value)
        assert "\n" not in message and "--team blue" in message and repr(value) in message
        assert fix in message


# -- the camera -----------------------------------------------------------------------------------


def test_camera_without_a_source_is_a_clear_error():
    """No image source gives a BackendError that says so."""
    arm, clock, robot = _robot()
    with pytest.raises(BackendError, match="image source"):
        robot.camera()


def test_camera_pose_is_fk_times_the_mount():
    """The frame's camera pose is the TCP pose from FK times T_ee_camera."""
    from motion import kinematics

    arm, clock = RecordingArmController(panda.Q_NEUTRAL), FakeClock()
    K = [[500.0, 0, 400], [0, 500, 224], [0, 0, 1]]  # a plain list, as through the bridge
    robot = FrankaRobot(arm, clock, clock.sleep, lambda: (np.zeros((448, 800, 3), np.uint8), K))
    frame = robot.camera()
    np.testing.assert_allclose(
        frame.T_base_camera, kinematics.forward(panda.Q_NEUTRAL) @ panda.T_EE_CAMERA, atol=1e-12
    )
    assert isinstance(frame.K, np.ndarray) and frame.K.shape == (3, 3)


def test_a_frame_is_stamped_with_its_images_capture_time():
    """The image's header stamp (the course's clock, as the driver stamped it) is the frame's
    time, in backend time; a stamp in the future is now, and an image without a header is
    stamped on arrival. Through the bridge's image source the stamp survives the socket."""
    from app.backends.course.adapter import ImageSource
    from app.backends.course.emulation import camera_info_message, image_message

    arm, clock = RecordingArmController(panda.Q_NEUTRAL), FakeClock()
    source = ImageSource()
    source.on_info(camera_info_message(np.eye(3), 5, 6, 0.0))
    robot = FrankaRobot(arm, clock, clock.sleep, source)
    robot.start()  # backend time 0 at clock 100 s
    clock.t += 2.0
    source.on_image(image_message(np.zeros((6, 5, 3), np.uint8), "rgb8", 101.95))
    assert robot.camera().t == pytest.approx(1.95)
    source.on_image(image_message(np.zeros((6, 5, 3), np.uint8), "rgb8", 103.0))
    assert robot.camera().t == pytest.approx(2.0), "never later than now"
    source.on_image(SimpleNamespace(encoding="rgb8", height=6, width=5, step=15,
                                    data=bytes(90)))
    assert source.stamp is None and robot.camera().t == pytest.approx(2.0)


def test_a_stream_after_a_pause_first_holds_for_the_controller_switch():
    """The course's interface falls back to its trajectory controller after 0.2 s without
    commands and only switches on the next one: a stream after a pause begins with
    switch_prime_s of hold commands at the measured pose; one right after another does not."""
    arm, clock = RecordingArmController(panda.Q_NEUTRAL), FakeClock()
    robot = FrankaRobot(arm, clock, clock.sleep, control_hz=CONTROL_HZ, switch_prime_s=0.05)
    q1 = panda.Q_NEUTRAL + 0.1
    robot.execute(_line(panda.Q_NEUTRAL, q1, 0.2))
    streams = [c for c in arm.calls if c[0] == "stream"]
    is_hold = [bool(np.allclose(c[1], panda.Q_NEUTRAL) and not np.any(c[2])) for c in streams]
    n_holds = is_hold.index(False)  # the holds come first
    assert n_holds >= 0.05 * CONTROL_HZ - 1 and robot.switches == 1
    n = len(streams)
    robot.execute(_line(q1, q1 + 0.1, 0.2))  # at once: the controller is still running
    assert robot.switches == 1
    assert np.allclose([c for c in arm.calls if c[0] == "stream"][n][1], q1, atol=Q_ATOL)
    clock.sleep(0.3)  # a pause: the interface fell back
    robot.execute(_line(q1 + 0.1, q1 + 0.2, 0.2))
    assert robot.switches == 2
