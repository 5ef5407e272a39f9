"""Skills over a scripted FakeRobot and FakePerception (test doubles, no simulator).

The fakes share a FakeWorld: blocks as poses, one held block that follows the TCP, a released
block dropped onto whatever is under it. FakeRobot.execute jumps to the trajectory's end and
advances its clock by the trajectory's duration (times `slowdown`); FakeRobot.camera returns a
blank frame; FakePerception reports the world's free blocks. test_machine.py imports them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from states.robot import BackendError, CameraFrame, ExecResult, GripperState, JointState, Robot
from motion import kinematics, panda
from motion.trajectory import TrajectoryError
from settings.model import Settings
from states.blackboard import Detection
from states.skills import LateError, SkillError, Skills
from states.strategies.seed import SAFE

BLOCK = 0.05  # [m] cube side
CATCH_TOL = 0.01  # [m] the TCP must be this close to a block centre for the fingers to catch it
GRIPPER_S = 0.1  # [s] fixed part of a gripper command in the fake
POS_TOL = 1e-3  # [m] pose agreement in assertions
TIME_TOL = 1e-9  # [s] clock agreement


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def block_pose(x: float, y: float, z: float = 0.225, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw)
    T[:3, 3] = (x, y, z)
    return T


TURNTABLE_RADIUS = 0.3048  # [m]
TURNTABLE_SPEED = 0.0523  # [rad/s] about +z


class FakeWorld:
    """Blocks as (4, 4) poses in the base frame; surfaces at z = 0.2 (platforms, turntable).

    With `turntable_xy` (its centre, base frame [m]), free dynamic blocks resting on it turn
    about it at `omega` [rad/s] as `advance(t)` moves the world's clock.
    """

    def __init__(self, blocks: dict[str, np.ndarray], turntable_xy=None,
                 omega: float = TURNTABLE_SPEED):
        self.blocks = {n: T.copy() for n, T in blocks.items()}
        self.held: str | None = None
        self.T_tcp_block = np.eye(4)
        self.turntable_xy = None if turntable_xy is None else np.asarray(turntable_xy, float)
        self.omega = omega
        self.t = 0.0

    def on_turntable(self, T: np.ndarray) -> bool:
        if self.turntable_xy is None:
            return False
        return np.hypot(*(T[:2, 3] - self.turntable_xy)) < TURNTABLE_RADIUS and T[2, 3] < 0.26

    def turned(self, T: np.ndarray, dt: float) -> np.ndarray:
        """A pose on the turntable turned by its motion over dt [s]."""
        R = np.eye(4)
        R[:3, :3] = rot_z(self.omega * dt)
        C = np.eye(4)
        C[:2, 3] = self.turntable_xy
        return C @ R @ np.linalg.inv(C) @ T

    def advance(self, t: float) -> None:
        """Move the clock to t [s]; free dynamic blocks on the turntable turn with it."""
        dt, self.t = t - self.t, t
        for name, T in self.blocks.items():
            if name != self.held and self.kind(name) == "dynamic" and self.on_turntable(T):
                self.blocks[name] = self.turned(T, dt)

    def kind(self, name: str) -> str:
        return "dynamic" if name.endswith("dynamic") else "static"

    def catch(self, T_tcp: np.ndarray) -> str | None:
        for name, T in self.blocks.items():
            if np.linalg.norm(T[:3, 3] - T_tcp[:3, 3]) < CATCH_TOL:
                self.held = name
                self.T_tcp_block = np.linalg.inv(T_tcp) @ T
                return name
        return None

    def follow(self, T_tcp: np.ndarray) -> None:
        if self.held is not None:
            self.blocks[self.held] = T_tcp @ self.T_tcp_block

    def drop(self) -> None:
        """The held block falls upright onto the highest block under it, else z = 0.2."""
        if self.held is None:
            return
        T = self.blocks[self.held]
        support = 0.2
        for name, other in self.blocks.items():
            if name != self.held and np.hypot(*(other[:2, 3] - T[:2, 3])) < BLOCK * 0.8:
                support = max(support, other[2, 3] + BLOCK / 2)
        yaw = math.atan2(T[1, 0], T[0, 0])
        self.blocks[self.held] = block_pose(T[0, 3], T[1, 3], support + BLOCK / 2, yaw)
        self.held = None


class FakeRobot:
    """A scripted Robot: instant, exact motion; fingers catch a block at the TCP.

    `misses`: the indices of closes (0-based) that catch nothing whatever is there.
    `raise_on_execute`: indices of execute calls that raise BackendError.
    `slowdown`: executes take this many times their planned duration (after `slow_from`
    closes); a move that would pass its deadline stops there with reason "deadline".
    `stalls`: {execute index: seconds}: that execute first stalls this long [s], then completes
    even past its deadline (a backend that overran it).
    `slips`: indices of closes whose block slips out of the fingers on the next execute.
    `stuck`: indices of opens with a block held (0-based) that leave the fingers closed on it.
    """

    def __init__(self, world: FakeWorld, q0=SAFE, misses=(), raise_on_execute=(), slowdown=1.0,
                 slow_from: int = 0, gripper_speed: float = 0.1, stalls=None, slips=(),
                 stuck=()):
        self.world = world
        self.q = np.array(q0, dtype=float)
        self.t = 0.0
        self.width = panda.GRIPPER_MAX_WIDTH
        self.misses = set(misses)
        self.raise_on_execute = set(raise_on_execute)
        self.slowdown, self.slow_from = slowdown, slow_from
        self.gripper_speed = gripper_speed
        self.stalls = dict(stalls or {})
        self.moves: list[tuple[float, float]] = []  # (start, end) [s] of every execute
        self.slips = set(slips)
        self.stuck = set(stuck)
        self.held_opens = 0
        self.closes = 0
        self.executes = 0
        self.frames = 0

    def time(self) -> float:
        return self.t

    def joint_state(self) -> JointState:
        return JointState(self.q.copy(), np.zeros(7), self.t)

    def execute(self, trajectory, deadline=None, stop_on_contact=False) -> ExecResult:
        i = self.executes
        self.executes += 1
        if i in self.raise_on_execute:
            raise BackendError(f"scripted backend failure on execute #{i}")
        k = self.slowdown if self.closes >= self.slow_from else 1.0
        duration = trajectory.duration * k
        if self.world.held is not None and self.closes - 1 in self.slips:
            self.slips.discard(self.closes - 1)
            self.world.drop()
            self.width = 0.0
        stall = self.stalls.get(i)
        if stall is not None:
            duration += stall
        t_start = self.t
        if deadline is not None and self.t + duration > deadline and stall is None:
            tau = max(deadline - self.t, 0.0) / k
            self.q = trajectory.at(tau)[0]
            self.t = max(self.t, deadline)
            self.world.advance(self.t)
            self.world.follow(kinematics.forward(self.q))
            self.moves.append((t_start, self.t))
            return ExecResult(False, "deadline", self.t, self.q.copy())
        self.t += duration
        self.world.advance(self.t)
        self.q = trajectory.end.copy()
        self.world.follow(kinematics.forward(self.q))
        self.moves.append((t_start, self.t))
        return ExecResult(True, "", self.t, self.q.copy())

    def gripper(self, width: float, force: float, deadline: float) -> GripperState:
        target = float(np.clip(width, 0.0, panda.GRIPPER_MAX_WIDTH))
        opening = target >= self.width
        if opening and self.world.held is not None:
            self.held_opens += 1
        if opening and self.world.held is not None and self.held_opens - 1 in self.stuck:
            pass  # the fingers stay closed on the block
        elif opening:  # opening (or staying open)
            self.world.drop()
            self.width = target
        else:  # closing: stop at a block if one is caught
            caught = None
            if self.closes not in self.misses:
                caught = self.world.catch(kinematics.forward(self.q))
            self.closes += 1
            self.width = BLOCK if caught else target
        took = GRIPPER_S + panda.GRIPPER_MAX_WIDTH / self.gripper_speed  # [s]
        self.t = min(self.t + took, max(deadline, self.t))
        self.world.advance(self.t)
        return self.gripper_state()

    def gripper_state(self) -> GripperState:
        return GripperState((self.width / 2, self.width / 2), (0.0, 0.0), self.t)

    def camera(self) -> CameraFrame:
        self.frames += 1
        K = np.array([[494.0, 0, 400.0], [0, 494.0, 223.0], [0, 0, 1.0]])
        T = kinematics.forward(self.q) @ panda.T_EE_CAMERA
        image = np.zeros((448, 800, 3), np.uint8)
        image.flat[:4] = np.frombuffer(self.frames.to_bytes(4, "little"), np.uint8)  # a real
        return CameraFrame(image, K, T, self.t)  # sensor's noise: no two frames the same

    def wait(self, seconds: float) -> None:
        self.t += max(0.0, seconds)
        self.world.advance(self.t)

    def enable(self) -> bool:
        return True


class FakePerception:
    """Reports the world's free blocks at their true poses; `hidden` blocks are never seen and
    `poses` overrides what is believed about a block (a wrong or unreachable estimate)."""

    def __init__(self, world: FakeWorld, hidden=(), poses=None):
        self.world = world
        self.hidden = set(hidden)
        self.poses = dict(poses or {})
        self.known: dict[str, Detection] = {}
        self.updates = 0
        self.forgotten_names: list[str] = []  # names passed to forget(), in order

    def update(self, frame: CameraFrame) -> list[Detection]:
        self.updates += 1
        out = []
        for name, T in self.world.blocks.items():
            if name in self.hidden or name == self.world.held:
                continue
            T = self.poses.get(name, T)
            block = int(name[4:].split("_")[0])
            d = Detection(name, block, self.world.kind(name), T.copy(), frame.t, 1, 1, 1.0)
            self.known[name] = d
            out.append(d)
        return out

    def blocks(self, now: float | None = None) -> dict[str, Detection]:
        return dict(self.known)

    def forget(self, name: str) -> None:
        self.forgotten_names.append(name)
        self.known.pop(name, None)

    def predict(self, name: str, t: float) -> tuple[np.ndarray, float]:
        """A turntable block's pose at time t [s], turned on from where it was last seen
        (exact: the fake knows the turntable's motion); KeyError when never seen."""
        return self.predict_from(self.known[name], t), 0.0

    def predict_from(self, d: Detection, t: float) -> np.ndarray:
        """A turntable block's pose at time t [s] from one detection, turned on (exact)."""
        if not self.world.on_turntable(d.T_base_block):
            return d.T_base_block.copy()
        return self.world.turned(d.T_base_block, t - d.t)


class ForgetsOnce(FakePerception):
    """Forgets every block once, right after the first scan's frames have been read."""

    def blocks(self, now=None):
        out = super().blocks(now)
        if self.updates == 2 and not getattr(self, "dropped", False):
            self.dropped = True
            self.known.clear()
        return out


def make_skills(world: FakeWorld, **robot_kw) -> tuple[Skills, FakeRobot, FakePerception]:
    s = Settings()
    robot = FakeRobot(world, **robot_kw)
    perception = FakePerception(world)
    return Skills(robot, perception, s.robot, s.safety, s.tolerances), robot, perception


def test_fake_robot_is_a_robot():
    """The FakeRobot satisfies the Robot protocol the skills are written against."""
    assert isinstance(FakeRobot(FakeWorld({})), Robot)


def test_move_joints_reaches_goal_and_advances_clock():
    """A joint move ends at its goal and the backend clock advances by its planned duration."""
    skills, robot, _ = make_skills(FakeWorld({}))
    goal = SAFE + np.array([0.3, -0.2, 0.1, 0.2, 0.0, 0.1, -0.3])
    duration = skills.move_joints(goal, deadline=100.0)
    np.testing.assert_allclose(robot.q, goal, atol=1e-9, err_msg="joint move end")
    assert duration > 0
    assert abs(robot.t - duration) < TIME_TOL


def test_move_joints_past_deadline_raises():
    """A move that cannot finish before its deadline stops there and raises SkillError."""
    skills, robot, _ = make_skills(FakeWorld({}))
    with pytest.raises(SkillError, match="deadline"):
        skills.move_joints(SAFE + 1.0 * np.sign(panda.Q_MAX - SAFE) * 0.5, deadline=0.05)
    assert robot.t == pytest.approx(0.05, abs=TIME_TOL)


def test_move_line_goes_straight_down():
    """A Cartesian descend ends at the goal pose with the orientation kept."""
    skills, robot, _ = make_skills(FakeWorld({}))
    T0 = kinematics.forward(robot.q)
    T1 = T0.copy()
    T1[2, 3] -= 0.08
    skills.move_line(T1, deadline=100.0)
    T = kinematics.forward(robot.q)
    np.testing.assert_allclose(T[:3, 3], T1[:3, 3], atol=POS_TOL, err_msg="line end position")
    np.testing.assert_allclose(T[:3, :3], T0[:3, :3], atol=1e-3, err_msg="line orientation")


def test_move_line_below_floor_is_refused():
    """A line whose end is below the safety floor is refused before anything moves."""
    skills, robot, _ = make_skills(FakeWorld({}))
    T = kinematics.forward(robot.q)
    T[2, 3] = 0.15  # [m] below floor_z = 0.195
    with pytest.raises(TrajectoryError):
        skills.move_line(T, deadline=100.0)
    assert robot.executes == 0


def test_grasp_judged_from_finger_width():
    """holding() is true for a block-wide opening and false for closed or open fingers."""
    T_block = block_pose(0.5, 0.0, 0.3)
    skills, robot, _ = make_skills(FakeWorld({"cube0_static": T_block}))
    T = kinematics.forward(robot.q)
    T[:3, 3] = T_block[:3, 3]
    skills.move_line(T, 100.0)
    assert skills.holding(skills.close(100.0)), "caught block should read as held"
    assert not skills.holding(skills.open(100.0)), "open fingers should not read as held"
    skills.move_line(kinematics.forward(SAFE), 100.0)
    assert not skills.holding(skills.close(100.0)), "closed on nothing should not read as held"


def test_scan_feeds_perception_and_returns_blocks():
    """A scan moves to each pose, takes the asked frames and returns what perception confirmed."""
    world = FakeWorld({"cube0_static": block_pose(0.55, 0.17)})
    skills, robot, perception = make_skills(world, q0=panda.Q_NEUTRAL)
    seen = skills.scan([SAFE], frames=2, deadline=100.0)
    assert set(seen) == {"cube0_static"}
    # the fake's camera takes no time: the second request, in the same instant, has the first
    # frame's stamp (no new view) and is asked again after CAMERA_RETRY_S
    assert perception.updates == 2 and robot.frames == 3
    np.testing.assert_allclose(robot.q, SAFE, atol=1e-9, err_msg="scan pose")


def test_wait_never_passes_deadline():
    """wait() holds for the asked time but stops at the deadline."""
    skills, robot, _ = make_skills(FakeWorld({}))
    skills.wait(5.0, deadline=2.0)
    assert robot.t == pytest.approx(2.0, abs=TIME_TOL)
    skills.wait(1.0, deadline=10.0)
    assert robot.t == pytest.approx(3.0, abs=TIME_TOL)


def test_timed_line_ends_at_the_asked_time():
    """move_line_at waits so that the line ends at t_end exactly, at the goal pose."""
    skills, robot, _ = make_skills(FakeWorld({}))
    T1 = kinematics.forward(robot.q)
    T1[2, 3] -= 0.06
    duration = skills.move_line_at(T1, t_end=3.0, deadline=10.0)
    assert robot.t == pytest.approx(3.0, abs=TIME_TOL)
    assert 0 < duration < 3.0
    T = kinematics.forward(robot.q)
    np.testing.assert_allclose(T[:3, 3], T1[:3, 3], atol=POS_TOL, err_msg="timed line end")


def test_timed_line_too_late_does_not_move():
    """A timed line that could only end late raises LateError and leaves the arm where it was."""
    skills, robot, _ = make_skills(FakeWorld({}))
    T1 = kinematics.forward(robot.q)
    T1[2, 3] -= 0.06
    with pytest.raises(LateError, match="late"):
        skills.move_line_at(T1, t_end=0.01, deadline=10.0)
    assert robot.executes == 0 and robot.t == 0.0


def test_watch_spaces_its_frames():
    """watch() takes the asked frames interval_s apart and returns perception's blocks."""
    world = FakeWorld({"cube8_dynamic": block_pose(0.0, -0.75)}, turntable_xy=(0.0, -0.99))
    skills, robot, perception = make_skills(world)
    seen = skills.watch(frames=3, interval_s=0.25, deadline=10.0)
    assert robot.frames == 3 and robot.t == pytest.approx(0.5, abs=TIME_TOL)
    assert set(seen) == {"cube8_dynamic"}


def test_fake_turntable_turns_dynamic_blocks_only():
    """The fake turntable turns a dynamic block on it by omega * dt and leaves others alone."""
    blocks = {"cube8_dynamic": block_pose(0.0, -0.75), "cube0_static": block_pose(0.5, 0.2)}
    world = FakeWorld(blocks, turntable_xy=(0.0, -0.99))
    world.advance(10.0)
    a = math.atan2(world.blocks["cube8_dynamic"][1, 3] + 0.99, world.blocks["cube8_dynamic"][0, 3])
    assert a == pytest.approx(math.pi / 2 + 10.0 * TURNTABLE_SPEED, abs=1e-9)
    np.testing.assert_allclose(world.blocks["cube0_static"][:3, 3], (0.5, 0.2, 0.225), atol=1e-12)


WIDTH_EPS = 1e-6  # [m] just inside / outside a finger-width bound


def _fingers(width: float) -> GripperState:
    return GripperState((width / 2, width / 2), (0.0, 0.0), 0.0)


def test_grasp_width_check_on_both_sides_of_each_bound():
    """A finger opening just inside [grasp_width_min, grasp_width_max] reads as holding; just
    outside either bound it does not (a missed close, or fingers around nothing)."""
    skills, _, _ = make_skills(FakeWorld({}))
    lo, hi = skills.tol.grasp_width_min, skills.tol.grasp_width_max
    assert 0.0 < lo < BLOCK < hi < panda.GRIPPER_MAX_WIDTH
    for width, held in ((lo - WIDTH_EPS, False), (lo, True), (lo + WIDTH_EPS, True),
                        (hi - WIDTH_EPS, True), (hi, True), (hi + WIDTH_EPS, False)):
        assert skills.holding(_fingers(width)) is held, (width, lo, hi)


def test_grasp_width_check_follows_the_settings():
    """The bounds come from the tolerance settings, not from constants."""
    s = Settings()
    s.tolerances.grasp_width_min, s.tolerances.grasp_width_max = 0.030, 0.035
    robot = FakeRobot(FakeWorld({}))
    skills = Skills(robot, FakePerception(robot.world), s.robot, s.safety, s.tolerances)
    assert skills.holding(_fingers(0.032))
    assert not skills.holding(_fingers(BLOCK))
    robot.width = 0.0325
    assert skills.holding(), "without a state given, the robot's own reading is used"


def test_released_on_both_sides_of_its_width():
    """Fingers read as released from RELEASED_WIDTH open, not just below it."""
    from states.skills import RELEASED_WIDTH

    skills, _, _ = make_skills(FakeWorld({}))
    assert skills.released(_fingers(RELEASED_WIDTH))
    assert not skills.released(_fingers(RELEASED_WIDTH - WIDTH_EPS))


class RecordingFakeRobot(FakeRobot):
    """FakeRobot that records gripper commands (width, force, deadline) and execute deadlines."""

    def __init__(self, world, **kw):
        super().__init__(world, **kw)
        self.grips: list[tuple[float, float, float]] = []
        self.deadlines: list[float | None] = []

    def gripper(self, width, force, deadline):
        self.grips.append((width, force, deadline))
        return super().gripper(width, force, deadline)

    def execute(self, trajectory, deadline=None, stop_on_contact=False):
        self.deadlines.append(deadline)
        return super().execute(trajectory, deadline, stop_on_contact)


def _recording_skills(**robot_kw):
    s = Settings()
    robot = RecordingFakeRobot(FakeWorld({}), **robot_kw)
    return Skills(robot, FakePerception(robot.world), s.robot, s.safety, s.tolerances), robot, s


def test_gripper_commands_use_the_settings_force_and_full_widths():
    """open() commands the full opening, close() zero, both at robot.gripper_force, with the
    deadline given; a full stroke takes width / speed plus the settling allowance."""
    from states.skills import GRIPPER_SETTLE_S, OPEN_WIDTH

    skills, robot, s = _recording_skills()
    skills.close(5.0)
    skills.open(6.0)
    assert robot.grips == [(0.0, s.robot.gripper_force, 5.0),
                           (OPEN_WIDTH, s.robot.gripper_force, 6.0)]
    assert OPEN_WIDTH == panda.GRIPPER_MAX_WIDTH
    assert skills.gripper_duration() == pytest.approx(
        OPEN_WIDTH / s.robot.gripper_speed + GRIPPER_SETTLE_S)


def test_moves_return_their_duration_and_pass_the_deadline():
    """move_joints and move_line return the planned duration the clock then advanced by, and
    hand the deadline to the backend; a goal already reached moves nothing."""
    skills, robot, _ = _recording_skills()
    T = kinematics.forward(robot.q)
    T[2, 3] -= 0.05
    d = skills.move_line(T, deadline=50.0, what="down")
    assert d > 0 and robot.t == pytest.approx(d, abs=TIME_TOL) and robot.deadlines == [50.0]
    assert d == pytest.approx(skills.line_duration(SAFE, T), rel=1e-9)
    t0 = robot.t
    assert skills.move_line(T, deadline=50.0) == 0.0 and robot.t == t0
    assert skills.move_joints(robot.q.copy(), deadline=50.0) == 0.0 and robot.executes == 1
    q_before, goal = robot.q.copy(), robot.q + 0.2
    d = skills.move_joints(goal, deadline=60.0)
    assert d == pytest.approx(skills.joint_duration(q_before, goal), rel=1e-9)
    assert robot.t == pytest.approx(t0 + d, abs=TIME_TOL) and robot.deadlines[-1] == 60.0


def test_a_stopped_motion_says_what_and_why():
    """A motion the backend stops raises SkillError naming the motion, the reason and the
    time."""
    skills, robot, _ = _recording_skills()
    with pytest.raises(SkillError, match=r"^reach stopped: deadline at t=0\.05 s$"):
        skills.move_joints(SAFE + 0.5, deadline=0.05, what="reach")


def test_lift_goes_straight_up_by_dz():
    """lift(dz) raises the TCP by dz [m], orientation and x, y kept."""
    skills, robot, _ = _recording_skills()
    T0 = kinematics.forward(robot.q)
    skills.lift(0.04, deadline=50.0)
    T = kinematics.forward(robot.q)
    np.testing.assert_allclose(T[:3, 3], T0[:3, 3] + (0, 0, 0.04), atol=POS_TOL)
    np.testing.assert_allclose(T[:3, :3], T0[:3, :3], atol=1e-3)


def test_ik_respects_the_safety_margin():
    """Skills.ik returns a configuration reaching the pose within the IK tolerance and inside
    the joint limits less the safety margin."""
    skills, robot, s = _recording_skills()
    T = kinematics.forward(SAFE)
    T[0, 3] += 0.05
    q = skills.ik(T, SAFE)
    dp, dr = kinematics.pose_error(kinematics.forward(q), T)
    assert dp <= s.tolerances.ik_position and dr <= s.tolerances.ik_rotation
    assert kinematics.within_limits(q, margin=s.safety.joint_margin)


def test_scan_and_watch_stop_at_their_deadline():
    """A scan or a watch that reaches its deadline before a frame raises SkillError instead of
    taking more frames."""
    world = FakeWorld({"cube0_static": block_pose(0.55, 0.17)})
    skills, robot, _ = make_skills(world)
    robot.t = 10.0
    with pytest.raises(SkillError, match="scan passed its deadline"):
        skills.scan([SAFE], frames=2, deadline=10.0)
    with pytest.raises(SkillError, match="watching passed its deadline"):
        skills.watch(frames=2, interval_s=0.5, deadline=10.0)
    assert robot.frames == 0
    seen = skills.watch(frames=1, interval_s=0.5, deadline=10.5)
    assert robot.frames == 1 and robot.t == 10.0 and set(seen) == {"cube0_static"}


def test_wait_until_holds_to_the_time_but_not_past_the_deadline():
    """wait_until(t) ends at t, or at the deadline when that comes first; a past t waits not."""
    skills, robot, _ = make_skills(FakeWorld({}))
    skills.wait_until(2.0, deadline=10.0)
    assert robot.t == pytest.approx(2.0)
    skills.wait_until(1.0, deadline=10.0)
    assert robot.t == pytest.approx(2.0)
    skills.wait_until(20.0, deadline=5.0)
    assert robot.t == pytest.approx(5.0)


def test_timed_line_after_the_deadline_is_refused():
    """A timed line whose end time is past the deadline raises LateError before anything moves;
    one within late_tol of its start is still run."""
    skills, robot, _ = make_skills(FakeWorld({}))
    T1 = kinematics.forward(robot.q)
    T1[2, 3] -= 0.06
    with pytest.raises(LateError, match="after the deadline"):
        skills.move_line_at(T1, t_end=5.0, deadline=4.0)
    assert robot.executes == 0
    d = skills.line_duration(robot.q, T1)
    skills.move_line_at(T1, t_end=d - 0.05, deadline=10.0)  # 0.05 s late: within late_tol
    assert robot.executes == 1 and robot.t == pytest.approx(d, abs=TIME_TOL)


def test_ik_keeps_the_configured_margin_where_the_plain_solution_would_not():
    """With a joint margin set, a pose whose nearest solution has the elbow inside the margin
    band is reached another way, every joint clear of its limit by the margin."""
    s = Settings()
    s.safety.joint_margin = 0.05  # [rad]
    robot = FakeRobot(FakeWorld({}))
    skills = Skills(robot, FakePerception(robot.world), s.robot, s.safety, s.tolerances)
    q = np.array(SAFE, dtype=float)
    q[3] = panda.Q_MAX[3] - s.safety.joint_margin / 2  # elbow within the margin of its limit
    T = kinematics.forward(q)
    assert not kinematics.within_limits(kinematics.inverse(T, q), margin=s.safety.joint_margin)
    q_ik = skills.ik(T, q)
    assert kinematics.within_limits(q_ik, margin=s.safety.joint_margin)
    dp, dr = kinematics.pose_error(kinematics.forward(q_ik), T)
    assert dp <= s.tolerances.ik_position and dr <= s.tolerances.ik_rotation


class NowRecordingPerception(FakePerception):
    """FakePerception that records the `now` each blocks() call is given."""

    def __init__(self, world):
        super().__init__(world)
        self.nows: list[float | None] = []

    def blocks(self, now=None):
        self.nows.append(now)
        return super().blocks(now)


def test_scan_and_watch_ask_perception_at_the_backend_time():
    """scan and watch ask perception for its blocks as of the backend time after their last
    frame (perception drops tracks that are stale by then)."""
    s = Settings()
    world = FakeWorld({"cube0_static": block_pose(0.55, 0.17)})
    robot = FakeRobot(world)
    perception = NowRecordingPerception(world)
    skills = Skills(robot, perception, s.robot, s.safety, s.tolerances)
    skills.watch(frames=3, interval_s=0.25, deadline=10.0)
    skills.scan([SAFE + 0.1], frames=1, deadline=20.0)
    assert robot.t > 0.5
    assert perception.nows == [pytest.approx(0.5), pytest.approx(robot.t)]


def _timed_line_goal(robot) -> np.ndarray:
    T1 = kinematics.forward(robot.q)
    T1[2, 3] -= 0.06
    return T1


def test_timed_line_exactly_late_tol_late_still_runs():
    """A timed line that can only end exactly late_tol [s] late is still run (only more than
    late_tol late is refused); its deadline goes to the backend."""
    skills, robot, _ = _recording_skills()
    T1 = _timed_line_goal(robot)
    d = skills.line_duration(robot.q, T1)
    t_end, late_tol = 3.0, 0.1
    robot.t = (t_end - d) + late_tol  # the line would start exactly late_tol late
    skills.move_line_at(T1, t_end=t_end, deadline=10.0, late_tol=late_tol)
    assert robot.executes == 1 and robot.deadlines == [10.0]


def test_a_late_timed_line_says_how_late_by_its_default_name():
    """The refusal names the motion ("timed line" unless told) and how late it would end."""
    skills, robot, _ = make_skills(FakeWorld({}))
    T1 = _timed_line_goal(robot)
    d = skills.line_duration(robot.q, T1)
    robot.t = 1.5
    with pytest.raises(LateError, match=r"^timed line would end 0\.50 s late \(t_end "):
        skills.move_line_at(T1, t_end=1.0 + d, deadline=10.0)
    assert robot.executes == 0


def test_timed_line_may_end_exactly_at_the_deadline():
    """A timed line whose end time is the deadline itself runs, ends then, and hands that
    deadline to the backend."""
    skills, robot, _ = _recording_skills()
    T1 = _timed_line_goal(robot)
    d = skills.line_duration(robot.q, T1)
    t_end = 1.5 * d  # t_end - d is exact (Sterbenz), so the line ends at t_end to the bit
    skills.move_line_at(T1, t_end=t_end, deadline=t_end)
    assert robot.executes == 1 and robot.deadlines == [t_end] and robot.t == t_end


def test_a_stopped_timed_line_says_what_stopped():
    """A timed line the backend stops at its deadline raises SkillError naming the motion."""
    skills, robot, _ = make_skills(FakeWorld({}), slowdown=3.0)
    T1 = _timed_line_goal(robot)
    d = skills.line_duration(robot.q, T1)
    with pytest.raises(SkillError, match=r"^timed line stopped: deadline"):
        skills.move_line_at(T1, t_end=d, deadline=1.5 * d)
    assert robot.executes == 1


def test_ik_is_asked_with_the_settings_margin_and_tolerances(monkeypatch):
    """Skills.ik hands the safety margin and both IK tolerances of the settings to the solver
    (values off their defaults, so a dropped argument shows); a position tolerance tighter
    than any float solution can meet makes it fail."""
    from motion.kinematics import IKError

    s = Settings()
    s.safety.joint_margin, s.tolerances.ik_position, s.tolerances.ik_rotation = 0.02, 5e-4, 4e-3
    robot = FakeRobot(FakeWorld({}))
    skills = Skills(robot, FakePerception(robot.world), s.robot, s.safety, s.tolerances)
    calls = []
    inverse = kinematics.inverse

    def spy(target, seed, **kw):
        calls.append(kw)
        return inverse(target, seed, **kw)

    monkeypatch.setattr(kinematics, "inverse", spy)
    T = kinematics.forward(SAFE)
    T[0, 3] += 0.05
    skills.ik(T, SAFE)
    assert calls == [{"margin": 0.02, "pos_tol": 5e-4, "rot_tol": 4e-3}]
    monkeypatch.setattr(kinematics, "inverse", inverse)
    s.tolerances.ik_position = 1e-17  # [m] below any float residual
    with pytest.raises(IKError, match="missed the tolerance"):
        skills.ik(T, SAFE)


class TrajectoryRecordingRobot(FakeRobot):
    """FakeRobot that keeps every trajectory it is given."""

    def __init__(self, world, **kw):
        super().__init__(world, **kw)
        self.trajectories = []

    def execute(self, trajectory, deadline=None, stop_on_contact=False):
        self.trajectories.append(trajectory)
        return super().execute(trajectory, deadline, stop_on_contact)


def test_durations_are_planned_at_the_control_rate():
    """joint_duration, line_duration and the moves plan at the settings' control rate: samples
    one control period apart, durations a whole number of periods, the same as the move's."""
    s = Settings()
    s.robot.control_hz = 100.0  # [Hz] not the planner's default 240
    robot = TrajectoryRecordingRobot(FakeWorld({}))
    skills = Skills(robot, FakePerception(robot.world), s.robot, s.safety, s.tolerances)
    goal = robot.q + 0.2
    d = skills.joint_duration(robot.q, goal)
    assert d / 0.01 == pytest.approx(round(d / 0.01), abs=1e-6)
    assert skills.move_joints(goal, deadline=50.0) == pytest.approx(d, rel=1e-12)
    T = kinematics.forward(robot.q)
    T[2, 3] -= 0.05
    d = skills.line_duration(robot.q, T)
    assert d / 0.01 == pytest.approx(round(d / 0.01), abs=1e-6)
    assert skills.move_line(T, deadline=50.0) == pytest.approx(d, rel=1e-12)
    assert [tr.dt for tr in robot.trajectories] == [0.01, 0.01]


def test_lines_keep_the_settings_deviation_and_margin():
    """A straight line is planned to the settings' line deviation (a 5 cm line cannot stay
    within 1 um of the line) and within the joint margin (a line that needs the elbow inside the
    margin band is refused, though it plans without the margin)."""
    s = Settings()
    s.tolerances.line_deviation = 1e-6  # [m]
    robot = FakeRobot(FakeWorld({}))
    skills = Skills(robot, FakePerception(robot.world), s.robot, s.safety, s.tolerances)
    T = kinematics.forward(robot.q)
    T[2, 3] -= 0.05
    with pytest.raises(TrajectoryError, match="deviates"):
        skills.line_duration(robot.q, T)
    with pytest.raises(TrajectoryError, match="deviates"):
        skills.move_line(T, deadline=50.0)
    assert robot.executes == 0

    q0 = np.array(SAFE, dtype=float)
    q0[3] = panda.Q_MAX[3] - 0.12  # [rad] elbow clear of the 0.05 rad band
    q1 = q0.copy()
    q1[3] = panda.Q_MAX[3] - 0.02  # [rad] inside it
    T1 = kinematics.forward(q1)
    for margin, plans in ((0.0, True), (0.05, False)):
        s = Settings()
        s.safety.joint_margin = margin
        robot = FakeRobot(FakeWorld({}), q0=q0)
        skills = Skills(robot, FakePerception(robot.world), s.robot, s.safety, s.tolerances)
        if plans:
            assert skills.move_line(T1, deadline=50.0) > 0.0 and robot.executes == 1
        else:  # the planner keeps the margin itself: no duration is quoted for such a line
            with pytest.raises(TrajectoryError, match="joint path jumps"):
                skills.line_duration(q0, T1)
            with pytest.raises(TrajectoryError):
                skills.move_line(T1, deadline=50.0)
            assert robot.executes == 0


def test_a_line_exactly_the_no_op_tolerance_away_is_moved():
    """move_line skips only goals closer than NOOP_LINE_TOL; one exactly that far is run."""
    from states.skills import NOOP_LINE_TOL

    skills, robot, _ = _recording_skills()
    T0 = kinematics.forward(robot.q)
    T = T0.copy()
    T[1, 3] = T0[1, 3] + NOOP_LINE_TOL
    assert kinematics.pose_error(T0, T)[0] == NOOP_LINE_TOL  # to the bit
    assert skills.move_line(T, deadline=50.0) > 0.0 and robot.executes == 1


def test_a_stopped_line_says_line_by_default():
    """A straight line the backend stops raises SkillError naming it "line" unless told."""
    skills, robot, _ = make_skills(FakeWorld({}))
    T = kinematics.forward(robot.q)
    T[2, 3] -= 0.05
    with pytest.raises(SkillError, match=r"^line stopped: deadline at t=0\.05 s$"):
        skills.move_line(T, deadline=0.05)


def test_a_stopped_scan_move_says_so():
    """A scan whose move to a scan pose the backend stops raises SkillError naming the scan
    move, before any frame is taken."""
    world = FakeWorld({"cube0_static": block_pose(0.55, 0.17)})
    skills, robot, _ = make_skills(world)
    with pytest.raises(SkillError, match=r"^scan move stopped: deadline at t=0\.05 s$"):
        skills.scan([SAFE + 0.3], frames=2, deadline=0.05)
    assert robot.frames == 0


def test_a_stopped_joint_move_says_joint_move_by_default():
    """A joint move the backend stops raises SkillError naming it "joint move" unless told."""
    skills, robot, _ = make_skills(FakeWorld({}))
    with pytest.raises(SkillError, match=r"^joint move stopped: deadline at t=0\.05 s$"):
        skills.move_joints(SAFE + 0.5, deadline=0.05)


def test_moves_keep_the_settings_scaled_limits_and_margin():
    """A joint move is planned within the settings' scaled velocity, acceleration and jerk
    (time-optimal, so the jerk bound binds: at full jerk the move would be shorter), and a move
    into the joint-margin band is refused before anything moves."""
    from motion import trajectory as traj

    s = Settings()
    robot = TrajectoryRecordingRobot(FakeWorld({}))
    skills = Skills(robot, FakePerception(robot.world), s.robot, s.safety, s.tolerances)
    goal = robot.q + 0.3
    skills.move_joints(goal, deadline=50.0)
    (tr,) = robot.trajectories
    rs = s.robot
    limits = traj.Limits.scaled(rs.velocity_scale, rs.acceleration_scale, rs.jerk_scale)
    traj.validate(tr, limits, s.safety.floor_z, s.safety.joint_margin)
    full_jerk = traj.Limits.scaled(rs.velocity_scale, rs.acceleration_scale, 1.0)
    assert rs.jerk_scale < 1.0
    assert traj.plan_joint(SAFE, goal, full_jerk, skills.dt).duration < tr.duration

    s.safety.joint_margin = 0.05  # [rad]
    robot = FakeRobot(FakeWorld({}))
    skills = Skills(robot, FakePerception(robot.world), s.robot, s.safety, s.tolerances)
    q1 = robot.q.copy()
    q1[3] = panda.Q_MAX[3] - 0.02  # [rad] elbow inside the band
    with pytest.raises(traj.LimitViolation):
        skills.move_joints(q1, deadline=50.0)
    assert robot.executes == 0


def test_a_joint_goal_exactly_the_no_op_tolerance_away_is_moved_to():
    """move_joints skips only goals closer than NOOP_JOINT_TOL in every joint."""
    from states.skills import NOOP_JOINT_TOL

    skills, robot, _ = make_skills(FakeWorld({}))
    assert robot.q[0] == 0.0
    goal = robot.q.copy()
    goal[0] = NOOP_JOINT_TOL  # exactly that far: 0 + tol - 0 == tol
    assert skills.move_joints(goal, deadline=50.0) > 0.0 and robot.executes == 1
    goal[0] = 1.5 * NOOP_JOINT_TOL - 1e-12  # closer than the tolerance from the new q
    assert skills.move_joints(goal, deadline=50.0) == 0.0 and robot.executes == 1
