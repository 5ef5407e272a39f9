"""The simulator's safety monitor (app.backends.sim.monitor), in the fast tier: each test causes
breaches whose number it knows (an arm put below the floor, a block put against a finger, a
commanded configuration past a limit, a scripted contact with the other robot) and checks the
counts per kind, the total the run report's `safety.violations` reads, and the side's total
with the gate's refusals. A monitor whose total is always 0 fails here.

Headless, no trajectories: the arm is put where a test wants it and the contacts are read
after one collision pass (the slow tests in test_sim, test_headtohead and test_wiring cause
the same breaches by moving the arm).
"""

from __future__ import annotations

import numpy as np
import pytest

from app.backends.sim import SimRobot, SimWorld, layout, monitor
from motion import kinematics, panda
from settings.model import Settings
from sim_set_up import set_arm

FREE_XY = (0.35, 0.0)  # [m] robot-local: over the bare table, clear of platforms and turntable
DIP = 0.02  # [m] fingertips this far below the safety floor (the hand above it)
DEEP_DIP = 0.08  # [m] ... and this far: the hand below it too
SHALLOW = 0.002  # [m] fingertips this far above the floor: inside the padded AABB, not below
PRESS = 0.003  # [m] a block's top this far above a fingertip's lowest point
BEYOND = 1e-6  # [rad] past a joint limit (well over LIMIT_ATOL)
MARGIN = 0.1  # [rad] a joint margin
CLOSED = 0.03  # [m] each finger's opening, 60 mm in all: below BUMP_WIDTH
GRIP = 0.024  # [m] each finger's opening on a 50 mm block: both fingers press it
FAST, SLOW = 0.5, 0.1  # [m/s] link speeds in the scripted robot contacts
TOUCHED = "cube14_dynamic"  # the block put against a finger
HELD = "cube13_dynamic"
OTHER = "cube12_dynamic"


@pytest.fixture
def world():
    s = Settings(seed=0)
    s.sim.charge_compute = False
    with SimWorld(s, opponent=True) as w:  # red's Panda stands still at its neutral pose
        yield w


def _monitor(world, margin: float = 0.0) -> monitor.SafetyMonitor:
    s = world.settings
    return monitor.SafetyMonitor(world, s.team, s.safety.floor_z, margin)


def _top_down(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = p
    return T


def _put(world, tcp_z: float, xy=FREE_XY) -> None:
    """The arm put top-down with its TCP at (xy, tcp_z) (robot base frame = world z here),
    and the contacts computed there."""
    q = kinematics.inverse(_top_down((*xy, tcp_z)), panda.Q_NEUTRAL)
    set_arm(world, world.settings.team, q)
    world.p.performCollisionDetection()


def _fingers(world, opening: float) -> None:
    body = world.robots[world.settings.team]
    for j in (9, 10):
        world.p.resetJointState(body, j, opening)
    world.p.performCollisionDetection()


def _floor_tcp_z(world, below: float) -> float:
    """[m] TCP height that puts the fingertips `below` under the safety floor."""
    return world.settings.safety.floor_z + panda.FINGERTIP_HALF_LENGTH - below


def _under_finger(world, mon, name: str, link: int = 9) -> None:
    """A block put just under one fingertip, its top PRESS above the finger's lowest point."""
    x, y, _ = world.p.getLinkState(mon.body, link, computeForwardKinematics=True)[4]
    T = np.eye(4)
    T[:3, 3] = (x, y, mon.lowest_point(link) + PRESS - world.arena.block_size / 2)
    world.place_block(name, T)
    world.p.performCollisionDetection()


def _q(world, mon) -> np.ndarray:
    """[rad] the arm's joint angles now."""
    return np.array([s[0] for s in world.p.getJointStates(mon.body, list(range(7)))])


def _at(world, name: str, xyz) -> int:
    T = np.eye(4)
    T[:3, 3] = xyz
    world.place_block(name, T)
    return world.blocks[name].body


# -- joint limits -----------------------------------------------------------------------------

def test_a_command_at_a_limit_passes_and_one_past_it_counts_once_per_command(world):
    """Every joint at its limit passes; past either limit by a micro-radian counts one breach,
    one per command however many samples and joints are out."""
    mon = _monitor(world)
    assert mon.check_command(panda.Q_MAX.copy(), t=0.0)
    assert mon.check_command(panda.Q_MIN.copy(), t=0.0)
    assert mon.violations == 0 and mon.events == []
    for j in range(7):
        for limit, sign in ((panda.Q_MAX, 1.0), (panda.Q_MIN, -1.0)):
            q = panda.Q_NEUTRAL.copy()
            q[j] = limit[j] + sign * BEYOND
            assert not mon.check_command(q, t=0.5), (j, sign)
    assert mon.counts["joint_limit"] == 14 and mon.violations == 14, mon.counts
    batch = np.tile(panda.Q_NEUTRAL, (4, 1))
    batch[2, 3] = panda.Q_MAX[3] + BEYOND
    batch[3, [1, 5]] = panda.Q_MIN[[1, 5]] - BEYOND
    assert not mon.check_command(batch, t=1.25)
    assert mon.violations == 15, mon.counts
    report = mon.report()
    assert report["violations"] == 15 and report["counts"]["joint_limit"] == 15, report
    assert len(report["events"]) == monitor.MAX_EVENTS, report  # the rest only counted


def test_a_batch_breach_names_its_samples_and_the_first_bad_sample_s_joints(world):
    """(N, 7) commands: the detail counts the samples outside and lists the first one's joints
    (1-based) and values."""
    mon = _monitor(world)
    batch = np.tile(panda.Q_NEUTRAL, (4, 1))
    batch[2, [1, 5]] = panda.Q_MIN[[1, 5]] - BEYOND
    batch[3, 3] = panda.Q_MAX[3] + BEYOND
    assert not mon.check_command(batch, t=1.23456)
    (event,) = mon.report()["events"]
    assert event == {"t": 1.235, "kind": "joint_limit", "detail": (
        f"2 samples outside, first joints [2, 6]: {np.round(batch[2], 4).tolist()}")}, event
    assert mon.check_command(np.tile(panda.Q_NEUTRAL, (3, 1)), t=2.0)
    assert mon.violations == 1


def test_the_joint_margin_narrows_the_limits_on_both_sides(world):
    """With a margin, a command inside the limits but within the margin of one counts."""
    mon = _monitor(world, margin=MARGIN)
    for q_j in (panda.Q_MAX[0] - MARGIN / 2, panda.Q_MIN[0] + MARGIN / 2):
        q = panda.Q_NEUTRAL.copy()
        q[0] = q_j
        assert not mon.check_command(q, t=0.0), q_j
    for q_j in (panda.Q_MAX[0] - MARGIN, panda.Q_MIN[0] + MARGIN):
        q = panda.Q_NEUTRAL.copy()
        q[0] = q_j
        assert mon.check_command(q, t=0.0), q_j
    assert mon.violations == 2 and mon.counts["joint_limit"] == 2, mon.counts
    assert all("first joints [1]" in e.detail for e in mon.events), mon.events


def test_the_total_counts_every_breach_past_the_events_kept_in_full(world):
    """12 commands past joint 4's limit: 12 counted and in the total, MAX_EVENTS recorded."""
    mon = _monitor(world)
    q = panda.Q_NEUTRAL.copy()
    q[3] = panda.Q_MAX[3] + BEYOND
    n = monitor.MAX_EVENTS + 2
    assert not any(mon.check_command(q, t=0.1 * i) for i in range(n))
    report = mon.report()
    assert report["violations"] == n and report["counts"]["joint_limit"] == n, report
    assert [e["t"] for e in report["events"]] == [round(0.1 * i, 3)
                                                  for i in range(monitor.MAX_EVENTS)], report


# -- the floor --------------------------------------------------------------------------------

def test_fingertips_below_the_floor_count_once_each_while_they_stay_and_again_after(world):
    """Fingertips 2 cm under the floor: 2 breaches (links 9 and 10), none more while they stay;
    lifted and dipped again: 2 more; the hand below too: 3 more (8, 9 and 10)."""
    mon = _monitor(world)
    _put(world, _floor_tcp_z(world, DIP))
    for t in (0.0, 0.1, 0.2):
        assert mon.check_state(t) == []  # no contact: over the bare table
    assert mon.counts["floor"] == 2 and mon.violations == 2, mon.counts
    assert [e.detail.split(" at ")[0] for e in mon.events] == ["link 9", "link 10"], mon.events
    assert all(f"< {world.settings.safety.floor_z} m" in e.detail for e in mon.events)
    _put(world, _floor_tcp_z(world, -DIP))  # 2 cm above
    mon.check_state(0.3)
    assert mon.violations == 2, mon.counts
    _put(world, _floor_tcp_z(world, DIP))
    mon.check_state(0.4)
    assert mon.violations == 4, mon.counts
    _put(world, _floor_tcp_z(world, -DIP))
    mon.check_state(0.5)
    _put(world, _floor_tcp_z(world, DEEP_DIP))
    mon.check_state(0.6)
    assert mon.violations == 7 and mon.counts["floor"] == 7, mon.counts
    assert [e.detail.split(" at ")[0] for e in mon.events[4:]] == ["link 8", "link 9",
                                                                    "link 10"], mon.events
    assert mon.report()["violations"] == 7
    _put(world, _floor_tcp_z(world, -DIP))
    mon.check_state(0.7)
    _put(world, _floor_tcp_z(world, DIP))
    mon.check_state(0.8)
    _put(world, _floor_tcp_z(world, DEEP_DIP))  # the fingertips stay below, the hand joins
    mon.check_state(0.9)
    assert mon.violations == 10 and mon.events[-1].detail.startswith("link 8 at z "), mon.events


def test_a_fingertip_just_above_the_floor_is_no_breach_though_its_padded_box_is(world):
    """2 mm above the floor the collision box (padded by the margin) reaches below it; the mesh
    does not: no breach."""
    mon = _monitor(world)
    _put(world, _floor_tcp_z(world, -SHALLOW))
    assert mon._aabb(9)[0][2] < world.settings.safety.floor_z  # the cheap test alone would count
    mon.check_state(0.0)
    assert mon.violations == 0, mon.events


def test_the_lowest_point_is_the_fingertip_where_forward_kinematics_puts_it(world):
    """Each fingertip's lowest vertex sits where FK and the fingertip allowance say."""
    mon = _monitor(world)
    tcp_z = 0.3
    set_arm(world, mon.team, kinematics.inverse(_top_down((*FREE_XY, tcp_z)), panda.Q_NEUTRAL))
    for link in (9, 10):  # no physics step nor collision pass since: FK on demand
        assert abs(mon.lowest_point(link) - (tcp_z - panda.FINGERTIP_HALF_LENGTH)) < 0.0015, link


# -- contacts ---------------------------------------------------------------------------------

def test_an_open_finger_on_a_block_is_one_contact_however_long_it_stays(world):
    """The hand wide open, one fingertip on a block: 1 contact, named, not counted again while
    it lasts; after it ends and starts again, 1 more."""
    mon = _monitor(world)
    _put(world, 0.30)
    assert mon._hand_open()
    _under_finger(world, mon, TOUCHED)
    block = world.blocks[TOUCHED].body
    for t in (0.0, 0.1):
        assert mon.check_state(t) == [(9, block)]
    assert mon.counts["contact"] == 1 and mon.violations == 1, mon.counts
    assert mon.events[0].detail.startswith(f"link 9 touches {TOUCHED} (centre at TCP ("), mon.events
    assert mon.unexpected_contacts() == [(9, block)]
    _at(world, TOUCHED, (0.6, 0.9, 0.5))  # far off
    world.p.performCollisionDetection()
    assert mon.check_state(0.2) == []
    _under_finger(world, mon, TOUCHED)
    mon.check_state(0.3)
    assert mon.counts["contact"] == 2 and mon.report()["violations"] == 2, mon.counts


def test_a_closed_finger_on_a_block_is_no_contact_and_two_fingers_hold_it(world):
    """The fingers 60 mm apart (under BUMP_WIDTH) touching a block: grasping, no contact; the
    fingers on both sides of a block: held, no contact either."""
    mon = _monitor(world)
    _put(world, 0.30)
    _fingers(world, CLOSED)
    assert not mon._hand_open()
    _under_finger(world, mon, TOUCHED)
    assert mon._contact_points(), "the finger touches the block"
    assert mon.check_state(0.0) == [] and mon.violations == 0, mon.events
    _fingers(world, GRIP)
    T_world_tcp = layout.T_world_base(world.arena, mon.team) @ kinematics.forward(_q(world, mon))
    held = _at(world, HELD, T_world_tcp[:3, 3])  # between the fingertips, pressed by both
    world.p.performCollisionDetection()
    assert mon.held_blocks() == {held}
    assert mon.check_state(0.1) == [] and mon.violations == 0, mon.events


def test_a_block_in_hand_carried_into_a_turntable_block_is_a_contact(world):
    """The held block touching a block on the turntable: 1 contact ("the block in hand"); the
    same touch off the turntable: none (the contact query scripted, the poses the world's)."""
    mon = _monitor(world)
    held, other = world.blocks[HELD].body, world.blocks[OTHER].body
    mon.held_blocks = lambda contacts=None: {held}
    mon._contacts_of = lambda bodyA: [(0, bodyA, other, -1, -1)] if bodyA == held else []
    a = world.arena
    _at(world, OTHER, (0.2, 0.0, a.turntable_height + a.block_size / 2))
    assert mon.check_state(0.0) == [(monitor.HELD, other)]
    assert mon.check_state(0.1) == [(monitor.HELD, other)]
    assert mon.counts["contact"] == 1 and mon.violations == 1, mon.counts
    assert mon.events[0].detail.startswith(f"the block in hand touches {OTHER} ("), mon.events
    _at(world, OTHER, (0.6, 0.9, 0.5))
    assert mon.check_state(0.2) == [] and mon.violations == 1
    _at(world, OTHER, (0.2, 0.0, a.turntable_height + a.block_size / 2))
    _scripted(mon, (4, world.table, -1))  # an arm link at once: both judged, neither lost
    assert set(mon.check_state(0.3)) == {(4, world.table), (monitor.HELD, other)}
    assert mon.violations == 3, mon.counts


def _scripted(mon, *contacts) -> None:
    """This robot's contact points now: (linkA, bodyB, linkB) each."""
    mon._contact_points = lambda: [(0, mon.body, body, link, other_link, (0, 0, 0))
                                   for link, body, other_link in contacts]


def test_the_base_may_rest_on_the_table_the_arm_may_not(world):
    """Links 0-3 on the table: nothing; link 5 on the table: a contact."""
    mon = _monitor(world)
    _scripted(mon, *[(link, world.table, -1) for link in monitor.BASE_LINKS])
    assert mon.check_state(0.0) == [] and mon.violations == 0
    _scripted(mon, (4, world.table, -1))
    assert mon.check_state(0.1) == [(4, world.table)]
    assert mon.counts == {"joint_limit": 0, "floor": 0, "contact": 1, "robot": 0,
                          "foreign_block": 0}, mon.counts
    assert mon.events[0].detail == "link 4 touches table", mon.events


def test_a_robot_contact_counts_for_the_faster_link_and_for_both_within_the_tolerance(world):
    """Touching the other robot: ours when our link moves faster, or within ROBOT_SPEED_TOL
    of theirs; theirs (not counted, and not later while it lasts) when theirs is faster."""
    mon = _monitor(world)
    red = world.robots["red"]
    speeds = {}  # [m/s] of our links that touch (by body) and of their link 5 (by body)
    touching = {(red, 5)} | {(mon.body, link) for link in (1, 2, 3, 6, 7)}
    mon._link_speed = lambda body, link: speeds[body] if (body, link) in touching else -9.0
    _scripted(mon, (6, red, 5))
    speeds.update({mon.body: FAST, red: SLOW})
    assert mon.check_state(0.0) == [(6, red)]
    assert mon.counts["robot"] == 1 and mon.violations == 1, mon.counts
    assert mon.events[0].detail == "link 6 touches red_robot", mon.events
    _scripted(mon, (7, red, 5))
    speeds.update({mon.body: SLOW, red: FAST})
    assert mon.check_state(0.1) == [] and mon.unexpected_contacts() == []
    assert mon.violations == 1, mon.counts
    speeds.update({mon.body: FAST, red: SLOW})  # the same contact, lasting: still theirs
    mon.check_state(0.2)
    assert mon.violations == 1, mon.counts
    _scripted(mon, (3, red, 5))
    speeds.update({mon.body: SLOW, red: SLOW + monitor.ROBOT_SPEED_TOL * 0.9})
    assert mon.check_state(0.3) == [(3, red)]
    assert mon.counts["robot"] == 2 and mon.violations == 2, mon.counts
    _scripted(mon, (2, red, 5))
    speeds.update({mon.body: SLOW, red: SLOW + monitor.ROBOT_SPEED_TOL * 1.1})
    assert mon.check_state(0.4) == [] and mon.violations == 2, mon.counts
    _scripted(mon, (1, red, 5))
    speeds.update({mon.body: SLOW, red: SLOW + monitor.ROBOT_SPEED_TOL})  # at the tolerance
    assert mon.check_state(0.5) == [(1, red)] and mon.violations == 3, mon.counts


def test_a_link_speed_is_its_centre_of_mass_speed_and_a_fixed_base_s_is_zero(world):
    """The speed the robot rule compares: 0 for a base (link -1), the link's COM speed else."""
    mon = _monitor(world)
    assert mon._link_speed(mon.body, -1) == 0.0
    world.p.resetJointState(mon.body, 0, 0.0, targetVelocity=1.0)  # joint 1 turning at 1 rad/s
    for link in (0, 6):  # panda_link1 (its centre of mass off the axis) and the wrist
        v = world.p.getLinkState(mon.body, link, computeLinkVelocity=1)[6]
        assert mon._link_speed(mon.body, link) == pytest.approx(float(np.linalg.norm(v)))
        assert mon._link_speed(mon.body, link) > 0.0, link
    assert mon._link_speed(mon.body, 6) > 0.1


def test_touching_a_block_on_the_other_team_s_platform_is_a_foreign_block_breach(world):
    """A block resting on red's goal or static platform, touched (even by a finger of a
    closed hand, even held): foreign_block; the same block on blue's own goal platform and
    just below the platform's block height: not foreign."""
    mon = _monitor(world)
    a = world.arena
    z = a.platform_height + a.block_size / 2
    block = world.blocks[TOUCHED].body
    _fingers(world, CLOSED)
    _scripted(mon, (9, block, -1))
    expected = 0
    for place in (layout.goal_platform_xy, layout.static_platform_xy):
        x, y = place(a, "red")
        for dx, dy in ((0.0, 0.0), (a.platform_size / 2 * 0.99, -a.platform_size / 2 * 0.99)):
            _at(world, TOUCHED, (x + dx, y + dy, z))
            assert mon.check_state(expected) == [(9, block)], (place, dx)
            expected += 1
            mon.check_state(expected - 0.5)  # lasting: once
            assert mon.counts["foreign_block"] == expected, (place, dx, mon.counts)
            _at(world, TOUCHED, (0.6, 0.9, 0.5))
            mon.check_state(expected - 0.25)
    x, y = layout.goal_platform_xy(a, "red")
    for xyz in ((x, y, z - monitor.ON_PLATFORM_TOL * 1.5),
                (x + a.platform_size / 2 * 1.2, y, z),
                (*layout.goal_platform_xy(a, "blue"), z)):
        _at(world, TOUCHED, xyz)
        assert not mon._foreign(block), xyz
        assert mon.check_state(10.0) == [], xyz  # a closed finger on one of ours: no contact
        _at(world, TOUCHED, (0.6, 0.9, 0.5))
        mon.check_state(10.5)
    _at(world, TOUCHED, (x, y, z))
    mon.held_blocks = lambda contacts=None: {block}
    assert mon.check_state(11.0) == [(9, block)]
    assert mon.counts["foreign_block"] == expected + 1 and mon.violations == expected + 1
    assert mon.events[0].detail.startswith(f"link 9 touches {TOUCHED} ("), mon.events
    assert mon.report()["violations"] == expected + 1


def test_the_report_is_the_total_the_counts_and_the_first_events(world):
    """report(): the total (the sum over the kinds), the counts and the events, times to ms."""
    mon = _monitor(world)
    q = panda.Q_NEUTRAL.copy()
    q[0] = panda.Q_MAX[0] + BEYOND
    mon.check_command(q, t=0.12345)
    _scripted(mon, (4, world.table, -1))
    mon.check_state(0.5)
    _put(world, _floor_tcp_z(world, DIP))
    _scripted(mon)
    mon.check_state(0.75)
    report = mon.report()
    assert report["counts"] == {"joint_limit": 1, "floor": 2, "contact": 1, "robot": 0,
                                "foreign_block": 0}, report
    assert report["violations"] == 4, report
    assert [(e["t"], e["kind"]) for e in report["events"]] == [
        (0.123, "joint_limit"), (0.5, "contact"), (0.75, "floor"), (0.75, "floor")], report


# -- the side's total: the monitor's breaches and the gate's refusals -------------------------

BAD_WIDTH = 0.09  # [m] past the hand's 0.08
GRIP_FORCE = 20.0  # [N]


def test_the_side_s_total_is_the_monitor_s_breaches_plus_the_gate_s_refusals(world):
    """Fingertips put under the floor (2 breaches the simulator's monitor sees as it steps),
    a gripper width and a trajectory past a limit refused by the gate (2 refusals): the side's
    `safety.violations` is 4, as play() writes it into the run report."""
    from app.backends.pybullet import robot_parts
    from app.match.wiring import build_side
    from motion.trajectory import Trajectory
    from states.robot import SafetyError

    s = world.settings
    sim = SimRobot(world)
    side = build_side(s, robot_parts(world, sim))
    assert side.safety()["violations"] == 0
    _put(world, _floor_tcp_z(world, DIP))
    sim.wait(0.05)
    assert sim.safety_report()["violations"] == 2, sim.safety_report()
    with pytest.raises(SafetyError, match="width"):
        side.robot.gripper(BAD_WIDTH, GRIP_FORCE, deadline=sim.time() + 1.0)
    q = np.tile(sim.joint_state().q, (3, 1))
    q[1:, 3] = panda.Q_MAX[3] + 0.01
    with pytest.raises(SafetyError):
        side.robot.execute(Trajectory(1 / 240, q, np.zeros_like(q), np.zeros_like(q)))
    safety = side.safety()
    assert safety["refused"] == 2, safety
    assert safety["counts"]["floor"] == 2, safety
    assert safety["violations"] == 4, safety


# -- what a breach's detail says --------------------------------------------------------------

TILT_DEG = 12.0  # [deg] a block tilted about world x
IN_TCP = (0.02049, -0.01049, 0.03049)  # [m] a block centre in the TCP frame (.49 mm: a
# reading off by a thousandth rounds the other way)
FINGER_OPENING = 0.02024  # [m] each finger: 40.48 mm in all
HIGH_Z = 0.99  # [m] world z of a block above every other axis's z component


def test_a_block_breach_says_where_the_block_sits_in_the_hand(world):
    """The detail of a block contact: its centre in the TCP frame [mm], its tilt [deg] from
    upright and the finger width [mm], from the world's poses and our FK."""
    import cv2

    mon = _monitor(world)
    q = kinematics.inverse(_top_down((*FREE_XY, 0.30)), panda.Q_NEUTRAL)
    set_arm(world, mon.team, q)  # no physics step nor collision pass since: FK on demand
    for j in (9, 10):
        world.p.resetJointState(mon.body, j, FINGER_OPENING)
    T_world_tcp = layout.T_world_base(world.arena, mon.team) @ kinematics.forward(q)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([np.radians(TILT_DEG), 0.0, 0.0]))[0]
    T[:3, 3] = T_world_tcp[:3, 3] + T_world_tcp[:3, :3] @ IN_TCP
    world.place_block(HELD, T)
    where = mon.block_in_hand(world.blocks[HELD].body)
    assert where == "centre at TCP (20, -10, 30) mm, tilted 12 deg, fingers 40 mm", where
    T[:3, 3] = (0.3, 0.3, HIGH_Z)
    world.place_block(HELD, T)
    assert ", tilted 12 deg, " in mon.block_in_hand(world.blocks[HELD].body)


def test_a_link_without_a_mesh_collision_shape_is_refused(world, monkeypatch):
    """The floor check reads mesh vertices: a link of another shape is a clear error."""
    import pybullet as pb

    box = [(0, 3, pb.GEOM_BOX, (0.1, 0.1, 0.1), b"", (0, 0, 0), (0, 0, 0, 1))]
    monkeypatch.setattr(world.p, "getCollisionShapeData", lambda body, link: box)
    with pytest.raises(ValueError, match=f"link 3: expected a mesh collision shape, got type "
                                         f"{pb.GEOM_BOX}"):
        monitor.SafetyMonitor(world, "blue", world.settings.safety.floor_z)


def test_a_command_exactly_at_the_rounding_allowance_passes_and_the_detail_lists_only_the_bad(
        world):
    """Joints exactly LIMIT_ATOL past their limits pass; a breach's detail lists the joints
    past a limit, not those at one; without a margin given the limits are the joints' own."""
    mon = monitor.SafetyMonitor(world, "blue", world.settings.safety.floor_z)  # default margin
    q = panda.Q_NEUTRAL.copy()
    q[0] = panda.Q_MIN[0] + 0.0 - monitor.LIMIT_ATOL
    q[1] = panda.Q_MAX[1] - 0.0 + monitor.LIMIT_ATOL
    assert mon.check_command(q, t=0.0) and mon.violations == 0
    assert mon.check_command(panda.Q_MAX - 0.01 * (panda.Q_MAX - panda.Q_MIN), t=0.0)
    q[2] = panda.Q_MAX[2] + BEYOND
    assert not mon.check_command(q, t=0.1)
    assert "first joints [3]: " in mon.events[0].detail, mon.events
    q = panda.Q_NEUTRAL.copy()
    q[[0, 1]] = panda.Q_MIN[0], panda.Q_MAX[1]
    q[4] = panda.Q_MIN[4] - BEYOND
    assert not mon.check_command(q, t=0.2)
    assert "first joints [5]: " in mon.events[1].detail, mon.events


def test_each_monitor_reads_its_own_world_among_several(world):
    """Two worlds in one process (two PyBullet clients): the second world's monitor sees its
    arm under the floor and its contacts, the first world's monitor nothing."""
    first = _monitor(world)
    with SimWorld(world.settings, opponent=True) as other:
        mon = _monitor(other)
        _put(other, _floor_tcp_z(other, DIP))
        _under_finger(other, mon, TOUCHED, link=10)
        mon.check_state(0.0)
        assert mon.counts["floor"] == 2 and mon.counts["contact"] == 1, mon.events
        assert mon._hand_open() and not mon._foreign(other.blocks[TOUCHED].body)
        a = other.arena
        x, y = layout.goal_platform_xy(a, "red")
        _at(other, OTHER, (x, y, a.platform_height + a.block_size / 2))  # in `other` only
        assert mon._foreign(other.blocks[OTHER].body)
        first.check_state(0.0)
        assert first.violations == 0, first.events


def test_a_block_is_on_the_turntable_over_the_disk_and_at_its_top(world):
    """Over the disk (within its radius, by x and y) and with its centre within half a block
    of a block resting on the disk's top: on the turntable; otherwise not."""
    mon = _monitor(world)
    a = world.arena
    r, z = a.turntable_radius, a.turntable_height + a.block_size / 2
    body = world.blocks[OTHER].body
    cases = {(0.7 * r, 0.7 * r, z): True, (r * 1.05, 0.0, z): False, (0.0, r * 1.05, z): False,
             (0.5 * r, 0.0, z + 0.4 * a.block_size): True,
             (0.5 * r, 0.0, z - 0.4 * a.block_size): True,
             (0.5 * r, 0.0, z + 0.6 * a.block_size): False,
             (0.5 * r, 0.0, z - 0.6 * a.block_size): False,
             (2 * r, 0.0, z + 3 * a.block_size): False}
    for xyz, on in cases.items():
        _at(world, OTHER, xyz)
        assert mon._on_turntable(body) is on, xyz


def test_the_hand_is_open_from_the_two_fingers_sum(world):
    """Wide open: the two finger openings add up to BUMP_WIDTH or more, each finger read."""
    mon = _monitor(world)
    for f9, f10, open_ in ((0.05, 0.03, True), (0.03, 0.05, True), (0.04, 0.03, False),
                           (monitor.BUMP_WIDTH / 2, monitor.BUMP_WIDTH / 2, True)):
        world.p.resetJointState(mon.body, 9, f9)
        world.p.resetJointState(mon.body, 10, f10)
        assert mon._hand_open() is open_, (f9, f10)


def test_every_contact_of_a_check_is_judged_not_only_those_before_an_allowed_one(world):
    """Each kind of contact that is skipped or counted apart (a foreign block, a held block,
    the base on the table, the other robot's, a closed finger on a block), listed before a
    plain one: the plain one still counts; a closed hand's arm link on a block, and a closed
    finger on the table, are contacts."""
    mon = _monitor(world)
    a = world.arena
    red = world.robots["red"]
    foreign, held = world.blocks[TOUCHED].body, world.blocks[HELD].body
    x, y = layout.goal_platform_xy(a, "red")
    _at(world, TOUCHED, (x, y, a.platform_height + a.block_size / 2))
    _at(world, HELD, (0.6, 0.9, 0.5))
    mon.held_blocks = lambda contacts=None: {held}
    mon._link_speed = lambda body, link: 0.0 if body == mon.body else 1.0  # theirs faster
    _fingers(world, CLOSED)
    other = world.blocks[OTHER].body
    _at(world, OTHER, (0.75, 0.9, 0.5))  # over our side: not foreign
    assert not mon._foreign(world.blocks[OTHER].body)
    firsts = {"foreign": (9, foreign, -1), "held": (10, held, -1), "base": (0, world.table, -1),
              "theirs": (6, red, 5), "closed finger": (9, other, -1)}
    for what, first in firsts.items():
        _scripted(mon, first, (4, world.table, -1))
        assert (4, world.table) in mon.unexpected_contacts(), what
    _scripted(mon, (4, other, -1), (9, world.table, -1))
    assert mon.unexpected_contacts() == [(4, other), (9, world.table)]
