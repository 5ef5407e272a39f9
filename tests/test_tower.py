"""The `tower` strategy over pure geometry and the scripted fakes of test_skills (no simulator)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from motion import grasp, kinematics
from settings.model import Settings
from states.blackboard import Blackboard
from states.controller import run_match
from states.strategies import get_strategy
from states.strategies import tower as tower_module
from states.strategies.seed import SeedStrategy
from states.strategies.tower import (
    FINGER_BOX, HAND_BOX, HAND_REACH, MAX_LEVELS, NEIGHBOUR_CLEARANCE, NEIGHBOUR_DWELL_S,
    TOWER_PARAMS, TowerStrategy, hand_clearance, open_hand_clearance,
)
from test_machine import RING_R, STATIC_XY, TURNTABLE_XY, ring_block
from test_skills import BLOCK, POS_TOL, FakePerception, FakeRobot, FakeWorld, block_pose

FOOTPRINT_MARGIN = 0.02  # [m] a tower block's footprint kept this far inside the goal platform
UPRIGHT_TOL = 1e-6  # [1] |cos| of a placed block's z axis from world z
LEVEL_TOL = 0.006  # [m] a stacked block's centre from its level's height
TOWER_XY_TOL = 0.002  # [m] a stacked block's centre from the tower centre, column placing
# [m] with places half-following the measured top, an in-hand offset e (< TOWER_XY_TOL) puts a
# block within 2 e of the one below and within 2 e of the column, at steady state
SUPPORT_XY_TOL = 2 * TOWER_XY_TOL
TOWER_DRIFT_TOL = 0.006
TOWER_CLEAR_XY = 0.3  # [m] the safe TCP at least this far from the tower axis
CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * BLOCK / 2


def strategy(team: str = "blue", duration: float = 240.0) -> TowerStrategy:
    s = Settings(team=team)
    s.match.duration_s = duration
    s.strategy.name = "tower"
    return get_strategy("tower")(s)


def blackboard_at(level: int) -> Blackboard:
    bb = Blackboard("blue", 240.0)
    bb.tower_height = level * BLOCK
    return bb


def test_tower_registered_by_name():
    """The settings' name "tower" builds a TowerStrategy."""
    assert isinstance(strategy(), TowerStrategy)


@pytest.mark.parametrize("team", ["blue", "red"])
def test_tower_stands_well_inside_the_goal_platform(team):
    """The tower's block footprint lies inside the goal platform square with a margin."""
    st = strategy(team)
    a = st.settings.arena
    gx, gy = a.goal_platform_xy[0], a.goal_platform_xy[1] * a.mirror_y(team)
    reach = a.platform_size / 2 - BLOCK / 2 * math.sqrt(2) - FOOTPRINT_MARGIN  # any yaw
    assert max(abs(st.tower_xy[0] - gx), abs(st.tower_xy[1] - gy)) <= reach, st.tower_xy


@pytest.mark.parametrize("team", ["blue", "red"])
def test_every_level_has_a_reachable_leaning_place(team):
    """For every level 0-11 the chosen lean and pre-place reach the pre-place, the place and the
    look back at the tower by IK, and the place puts the block's centre on that level."""
    st = strategy(team)
    a = st.settings.arena
    for level in range(MAX_LEVELS):
        plan = st.level_plan(level)
        assert plan is not None, f"level {level}: no lean reaches the place"
        lean, preplace = plan
        assert lean in st.leans and preplace in st.preplace_heights
        seed = None
        for T in st._place_poses(level, lean, preplace):
            seed = kinematics.inverse(T, st.seed_for(T) if seed is None else seed)
            np.testing.assert_allclose(kinematics.forward(seed), T, atol=POS_TOL,
                                       err_msg=f"{team} level {level}")
        T_pre, T_place, _ = st._place_poses(level, lean, preplace)
        T_block = T_place.copy()
        T_block[:3, 3] -= st.depth(lean) * T_place[:3, 2]
        z = a.platform_height + grasp.stack_height(level, 0.0) + st.offsets.place_clearance
        assert T_block[2, 3] == pytest.approx(z, abs=POS_TOL), f"level {level}"


@pytest.mark.parametrize("clearance", [None, 0.004, 0.018])
@pytest.mark.parametrize("lean_deg", [0.0, 25.0, 35.0, 40.0, 45.0, 60.0])
def test_held_block_keeps_clear_of_the_hand(lean_deg, clearance):
    """At any lean the dynamic grasp holds the block so that no corner comes nearer the hand's
    underside (HAND_REACH behind the TCP) than "hand_clearance" (the default or set)."""
    st = strategy()
    if clearance is None:
        clearance = TOWER_PARAMS["hand_clearance"]
    else:
        st.settings.strategy.params["hand_clearance"] = clearance
    st.roll = math.radians(lean_deg)
    T_block = ring_block(-20.0, yaw=0.3)
    grasps = st._dynamic_grasps(T_block)
    assert grasps, "no leaning grasp"
    for T_grasp in grasps:
        corners = (np.linalg.inv(T_grasp) @ T_block @ np.c_[CORNERS, np.ones(8)].T).T
        behind = -corners[:, 2].min()  # [m] furthest back toward the hand along TCP z
        assert behind <= HAND_REACH - clearance + 1e-9, f"{lean_deg} deg: {behind:.4f} m"
        if lean_deg >= 35.0:  # the clearance, not the offsets' depth, sets how deep
            assert behind == pytest.approx(HAND_REACH - clearance, abs=1e-9)
        fingers = T_grasp[:3, 1]
        assert abs(fingers[2]) < 1e-9, "fingers should close horizontally"


def test_place_sets_the_block_down_upright_with_its_grasp_lean():
    """A block grasped at the lean chosen for its level is released upright on the tower centre
    at that level's height, as read from the grasp pose, whatever the current lean."""
    st = strategy()
    level = 9
    bb = blackboard_at(level)
    lean, _ = st.level_plan(level)
    st.roll = lean
    T_block = grasp.normalize_block_pose(ring_block(-10.0, yaw=0.2))
    T_grasp = st._dynamic_grasps(T_block)[0]
    T_tcp_block = np.linalg.inv(T_grasp) @ T_block
    bb.grasp = type("G", (), {"T_grasp": T_grasp, "name": "cube9_dynamic"})()
    bb.holding = "cube9_dynamic"
    st.roll = 0.0  # holding, the place must not depend on the strategy's current lean
    place = st.place(bb, "dynamic")
    T_released = place.T_place @ T_tcp_block
    assert abs(T_released[2, 2]) > 1 - UPRIGHT_TOL, "block should land upright"
    np.testing.assert_allclose(T_released[:2, 3], st.tower_xy, atol=POS_TOL)
    z = st.settings.arena.platform_height + grasp.stack_height(level, 0.0)
    assert T_released[2, 3] == pytest.approx(z + st.offsets.place_clearance, abs=POS_TOL)


@pytest.mark.parametrize("team", ["blue", "red"])
def test_watching_pose_is_reachable_and_upstream(team):
    """The turntable watching pose is reachable and lies upstream of the ring point nearest the
    base (blocks come from there)."""
    st = strategy(team)
    T = st.wait_pose()
    kinematics.inverse(T, st.seed_for(T))
    assert st._ring_angle(T[:2, 3]) < 0.0


def test_far_intercept_is_not_waited_for():
    """A block that reaches the grasp zone only long after the earliest time is not committed
    to (None: look again); the same block nearer the zone is intercepted."""
    st = strategy()
    bb = blackboard_at(4)
    commit = st._param("dynamic_commit_s")
    far = ring_block(-60.0 - math.degrees(3 * commit * st.settings.arena.turntable_speed))
    near = ring_block(-30.0)
    world = FakeWorld({}, turntable_xy=TURNTABLE_XY)
    for T0, expect in ((far, False), (near, True)):
        predict = lambda name, t, T0=T0: world.turned(T0, t)  # noqa: E731 - exact truth
        found = st.intercept(bb, ["cube8_dynamic"], predict, 1.0, st.safe_pose(),
                             kinematics.inverse)
        assert (found is not None) == expect, f"block at {T0[:2, 3]}"


def test_stops_at_twelve_blocks():
    """With 12 blocks on the tower the strategy ends the match; with 11 it goes on."""
    st = strategy()
    assert st.should_stop(blackboard_at(MAX_LEVELS)) != ""
    assert st.should_stop(blackboard_at(MAX_LEVELS - 1)) == ""


def test_fake_match_stacks_the_whole_ring():
    """Over the fakes, one static block then eight turntable blocks (45 degrees apart, any yaw):
    more than four dynamic blocks end up on the tower, each on its own level, centred on the
    block below it and near the column (places follow the measured top half-way)."""
    rng = np.random.default_rng(5)
    blocks = {"cube0_static": block_pose(*STATIC_XY)}
    for i in range(8):
        blocks[f"cube{8 + i}_dynamic"] = ring_block(
            -45.0 * i + rng.uniform(-5, 5), yaw=rng.uniform(0, 2 * math.pi),
            r=RING_R + rng.uniform(-0.012, 0.012))
    st = strategy(duration=240.0)
    world = FakeWorld(blocks, turntable_xy=TURNTABLE_XY)
    robot = FakeRobot(world)
    result = run_match(robot, FakePerception(world), st.settings, st, 240.0)
    assert result.stacked["dynamic"] > 4, result.blackboard.stop_reason
    assert world.held is None and result.final_state == "Done"
    below = np.array(st.tower_xy)
    for level, name in enumerate(result.blackboard.tower_blocks):
        T = world.blocks[name]
        assert np.hypot(*(T[:2, 3] - below)) < SUPPORT_XY_TOL, name
        assert np.hypot(*(T[:2, 3] - st.tower_xy)) < TOWER_DRIFT_TOL, name
        assert abs(T[2, 3] - (0.2 + BLOCK / 2 + level * BLOCK)) < LEVEL_TOL, name
        below = T[:2, 3]


def test_safe_pose_keeps_off_the_tower_once_dynamic():
    """Once the dynamic phase has begun, the safe pose is the turntable watching pose, away from
    the tower, and IK seeds stay those of the static phase."""
    st = strategy()
    T_probe = st.top_down((0.4, -0.3, 0.5))
    seed_before = st.seed_for(T_probe)
    assert st.dynamic(blackboard_at(4)) is not None
    T_hand = kinematics.forward(st.safe_pose())
    np.testing.assert_allclose(T_hand, st.wait_pose(), atol=POS_TOL)
    assert np.hypot(*(T_hand[:2, 3] - st.tower_xy)) > TOWER_CLEAR_XY
    np.testing.assert_allclose(st.seed_for(T_probe), seed_before, atol=0.0)


TRANSIT_CLEAR = 0.04  # [m] from the tower axis: a block's half-diagonal (0.035) and 5 mm
TRANSIT_ABOVE = 0.005  # [m] points this little above the tower top count as beside it
HAND_POINTS = np.array([[x, y, z, 1.0] for x in (-0.0316, 0.0316) for y in (-0.1, 0.0, 0.1)
                        for z in (-HAND_REACH, -0.13)])  # the hand's box in the TCP frame


@pytest.mark.parametrize("team", ["blue", "red"])
def test_transit_to_the_tower_passes_above_it(team):
    """The joint move from a turntable lift to the pre-place of every dynamic level keeps the hand
    and the held block out of the tower's column below its top (by TRANSIT_CLEAR)."""
    from motion import trajectory as traj

    st = strategy(team)
    limits = traj.Limits.scaled(1.0, 0.5, 0.1)  # the default robot settings
    mirror = st.mirror
    for level in range(4, MAX_LEVELS):
        bb = blackboard_at(level)
        st.roll = st.level_plan(level)[0]
        top = st.settings.arena.platform_height + level * BLOCK
        for phi in (-40.0, 0.0, 40.0):
            T_block = ring_block(phi, yaw=0.3)
            T_block[1, 3] *= mirror
            T_block = grasp.normalize_block_pose(T_block)
            T_pre, T_grasp, T_lift, q_pre = st._reachable(  # the strategy's own heights
                T_block, st._param("dynamic_pregrasp_height"), st.dynamic_lift(),
                st.seed_for(T_block), kinematics.inverse)
            q_lift = kinematics.inverse(T_lift, kinematics.inverse(T_grasp, q_pre))
            place = st.place(bb, "dynamic")  # as DynamicWait plans it: nothing held yet
            q_end = kinematics.inverse(place.T_preplace, place.q_seed)
            T_tcp_block = np.linalg.inv(T_grasp) @ T_block
            points = np.vstack([HAND_POINTS, (T_tcp_block @ np.c_[CORNERS, np.ones(8)].T).T])
            for q in traj.plan_joint(q_lift, q_end, limits, 1 / 60).q:
                p = (kinematics.forward(q) @ points.T).T
                low = p[:, 2] < top + TRANSIT_ABOVE
                d = np.hypot(p[low, 0] - st.tower_xy[0], p[low, 1] - st.tower_xy[1])
                assert d.size == 0 or d.min() > TRANSIT_CLEAR, f"{team} level {level} phi {phi}"


@pytest.mark.parametrize("kind", ["static", "dynamic"])
def test_a_top_measured_off_the_column_moves_the_place(kind):
    """When the last look saw the tower's top block 6 mm off the column, the next place (its
    pre-place, place and retreat) moves toward it by the follow gain's share of the offset."""
    st = strategy()
    level = 5
    bb = blackboard_at(level)
    st.roll = st.level_plan(level)[0]
    nominal = st.place(bb, kind)
    offset = np.array([0.004, -0.0045])
    bb.tower_top_xy = tuple(np.add(st.tower_xy, offset))
    moved = st.place(bb, kind)
    for a, b in ((nominal.T_preplace, moved.T_preplace), (nominal.T_place, moved.T_place),
                 (nominal.T_retreat, moved.T_retreat)):
        np.testing.assert_allclose(b[:2, 3] - a[:2, 3], offset * st._tparam("top_follow_gain"),
                                   atol=1e-12)
        np.testing.assert_allclose(b[2, 3], a[2, 3], atol=1e-12)
    assert st.should_stop(bb) == ""


def test_a_leaning_tower_stops_building():
    """A top block measured 3 cm off the column (beyond top_follow_max: the tower leans) ends
    building upward, and the place does not follow it; at 2 cm the next block still goes on,
    following half the offset (10 mm back from the top block's centre)."""
    st = strategy()
    bb = blackboard_at(7)
    nominal = st.place(bb, "static")
    bb.tower_top_xy = (st.tower_xy[0] + 0.03, st.tower_xy[1])
    assert "leans" in st.should_stop(bb)
    np.testing.assert_allclose(st.place(bb, "static").T_place, nominal.T_place)
    bb.tower_top_xy = (st.tower_xy[0] + 0.02, st.tower_xy[1])
    assert st.should_stop(bb) == ""
    moved = st.place(bb, "static").T_place[:3, 3] - nominal.T_place[:3, 3]
    np.testing.assert_allclose(moved, [0.02 * st._tparam("top_follow_gain"), 0.0, 0.0],
                               atol=1e-12)


def _hand_gap(st, g, others, predict) -> float:
    """[m] least hand clearance of a grasp plan to the other blocks, over pre-grasp, grasp
    and lift, the others where they are at its t_arrive."""
    T_pre, T_lift = grasp.pick_poses(g.T_grasp, st._param("dynamic_pregrasp_height"),
                                     st.dynamic_lift())
    return min(hand_clearance(T, predict(n, g.t_arrive), BLOCK)
               for T in (T_pre, g.T_grasp, T_lift) for n in others)


def test_intercept_keeps_the_hand_off_a_close_neighbour():
    """Two turntable blocks 32 degrees apart (the closest the arena's noise allows is about
    33), the first turned so the fingers close along the ring: at the top level's lean the
    seed's choice puts the 0.2 m hand into the neighbour; the tower's intercept keeps
    NEIGHBOUR_CLEARANCE from every other block."""
    st = strategy()
    bb = blackboard_at(MAX_LEVELS - 1)
    st.roll = st.level_plan(MAX_LEVELS - 1)[0]
    world = FakeWorld({}, turntable_xy=TURNTABLE_XY)
    blocks = {"cube8_dynamic": ring_block(-40.0, yaw=0.0),
              "cube9_dynamic": ring_block(-8.0, yaw=0.3)}
    predict = lambda name, t: world.turned(blocks[name], t)  # noqa: E731 - exact truth
    names = sorted(blocks)
    seed_way = SeedStrategy.intercept(st, bb, ["cube8_dynamic"], predict, 1.0, st.safe_pose(),
                                      kinematics.inverse)
    assert seed_way is not None
    assert _hand_gap(st, seed_way[0], ["cube9_dynamic"], predict) < 0.001, "the case bites"
    found = st.intercept(bb, names, predict, 1.0, st.safe_pose(), kinematics.inverse)
    assert found is not None
    g = found[0]
    others = [n for n in names if n != g.name]
    assert _hand_gap(st, g, others, predict) >= NEIGHBOUR_CLEARANCE


def test_hand_clearance_measures_the_gap():
    """hand_clearance is the gap between the hand box and a cube: a cube straight beyond the
    hand's end along the finger axis by 3 cm is 3 cm clear; one centred at the TCP (between
    the fingers) is 12 mm below the hand; one inside the hand is 0."""
    T_tcp = np.eye(4)
    far = np.eye(4)
    far[:3, 3] = (0.0, HAND_BOX[1][1] + 0.03 + BLOCK / 2, HAND_BOX[2][1])
    assert hand_clearance(T_tcp, far, BLOCK) == pytest.approx(0.03, abs=1e-9)
    assert hand_clearance(T_tcp, np.eye(4), BLOCK) == pytest.approx(
        -HAND_BOX[2][1] - BLOCK / 2, abs=1e-9)
    inside = np.eye(4)
    inside[:3, 3] = (0.0, 0.0, -0.08)
    assert hand_clearance(T_tcp, inside, BLOCK) == 0.0


def test_open_hand_clearance_counts_the_fingers():
    """A cube just past a fingertip, below the hand, is as near as it is to that finger (the
    hand box alone would put it 2 cm further); one between the open fingers keeps the gap to
    their inner faces; a neighbour that only a finger would touch fails `clears`."""
    T_tcp = np.eye(4)
    tip = np.eye(4)  # 5 mm beyond the tip of the +y finger along the approach
    tip[:3, 3] = (0.0, sum(FINGER_BOX[1]) / 2, FINGER_BOX[2][1] + 0.005 + BLOCK / 2)
    assert open_hand_clearance(T_tcp, tip, BLOCK) == pytest.approx(0.005, abs=1e-9)
    assert hand_clearance(T_tcp, tip, BLOCK) > 0.05
    mirrored = tip.copy()
    mirrored[1, 3] *= -1
    assert open_hand_clearance(T_tcp, mirrored, BLOCK) == pytest.approx(0.005, abs=1e-9)
    assert open_hand_clearance(T_tcp, np.eye(4), BLOCK) == pytest.approx(
        FINGER_BOX[1][0] - BLOCK / 2, abs=1e-9)
    st = TowerStrategy(Settings())
    T_grasp = np.eye(4)
    T_grasp[:3, :3] = np.diag([1.0, -1.0, -1.0])  # top-down: the fingertips point down
    T_grasp[:3, 3] = (0.5, 0.3, 0.3)
    below_tip = np.eye(4)  # 8 mm under the -y finger's tip (world -z: TCP +z)
    below_tip[:3, 3] = T_grasp[:3, 3] + (0.0, sum(FINGER_BOX[1]) / 2,
                                         -(FINGER_BOX[2][1] + 0.008 + BLOCK / 2))
    assert open_hand_clearance(T_grasp, below_tip, BLOCK) == pytest.approx(0.008, abs=1e-9)
    assert not st.clears(T_grasp, [below_tip])
    below_tip[2, 3] -= NEIGHBOUR_CLEARANCE
    assert st.clears(T_grasp, [below_tip])


CLOSING_S = 0.3  # [s] the block keeps turning this long past its planned centring (the close)
CLOSING_GAP = 0.008  # [m] and stays at least this far from the hand meanwhile


@pytest.mark.parametrize("level", [8, MAX_LEVELS - 1])
def test_a_turning_block_stays_clear_of_the_hand_while_the_fingers_close(level):
    """At the top levels' lean (40-45 deg) every face-aligned grasp around the grasp zone keeps
    the hand box CLOSING_GAP from its block while the block turns on for CLOSING_S past the
    grasp pose (the link-8 contacts on the last block at 115-117 s: with 8 mm of design
    clearance the gap fell to under 5 mm)."""
    st = strategy("red")
    st.roll = st.level_plan(level)[0]
    world = FakeWorld({}, turntable_xy=st.turntable_xy)
    toward = math.atan2(-st.turntable_xy[1], -st.turntable_xy[0])
    worst = math.inf
    for phi in range(-60, 1, 10):
        a = toward + math.radians(phi)
        for yaw in np.linspace(0.0, math.pi / 2, 7):
            T0 = np.eye(4)
            T0[:3, :3] = grasp.rot_z(yaw)
            T0[:3, 3] = (st.turntable_xy[0] + RING_R * math.cos(a),
                         st.turntable_xy[1] + RING_R * math.sin(a), 0.2 + BLOCK / 2)
            for T_grasp in st._dynamic_grasps(T0):
                for dt in np.linspace(0.0, CLOSING_S, 4):
                    worst = min(worst, hand_clearance(T_grasp, world.turned(T0, dt), BLOCK))
    assert worst >= CLOSING_GAP, f"level {level}: {1000 * worst:.1f} mm"


def _gap_later(st, g, others, predict, dt: float) -> float:
    """[m] least hand clearance of a grasp plan (pre-grasp, grasp, lift) to the other blocks
    where they are dt [s] after its t_arrive."""
    T_pre, T_lift = grasp.pick_poses(g.T_grasp, st._param("dynamic_pregrasp_height"),
                                     st.dynamic_lift())
    return min(hand_clearance(T, predict(n, g.t_arrive + dt), BLOCK)
               for T in (T_pre, g.T_grasp, T_lift) for n in others)


def test_the_hand_stays_clear_of_the_next_block_while_it_is_still_down(monkeypatch):
    """A block 34 degrees upstream of the one grasped comes 12.6 mm nearer every second: clear
    at the grasp time, it reaches within NEIGHBOUR_CLEARANCE of the hand NEIGHBOUR_DWELL_S
    later (fingers closing, the grasp checked, the lift) unless the grasp is chosen for both
    times, as it is."""
    blocks = {"cube8_dynamic": ring_block(0.0, yaw=0.0),
              "cube9_dynamic": ring_block(-34.0, yaw=0.3)}
    world = FakeWorld({}, turntable_xy=TURNTABLE_XY)
    predict = lambda name, t: world.turned(blocks[name], t)  # noqa: E731 - exact truth

    def chosen():
        st = strategy()
        g = st.intercept(blackboard_at(4), sorted(blocks), predict, 1.0, st.safe_pose(),
                         kinematics.inverse)[0]
        return st, g, [n for n in blocks if n != g.name]

    st, g, others = chosen()
    for dt in (0.0, NEIGHBOUR_DWELL_S):
        assert _gap_later(st, g, others, predict, dt) >= NEIGHBOUR_CLEARANCE, dt

    monkeypatch.setattr(tower_module, "NEIGHBOUR_DWELL_S", 0.0)
    st, g, others = chosen()
    assert _gap_later(st, g, others, predict, 2.0) < NEIGHBOUR_CLEARANCE, "the case bites"


@pytest.mark.parametrize("mode, opponent, first", [
    ("contested", "still", False), ("contested", "absent", False), ("contested", "seed", True),
    ("always", "still", True), ("never", "seed", False)])
def test_dynamic_first_by_mode_and_opponent(mode, opponent, first):
    """"dynamic_first": "contested" (the default) plays the turntable first only head to head
    (the other robot plays a strategy); "always" and "never" regardless."""
    s = Settings(team="blue")
    s.opponent.strategy = opponent
    if mode != TOWER_PARAMS["dynamic_first"]:
        s.strategy.params["dynamic_first"] = mode
    st = TowerStrategy(s)
    bb = blackboard_at(0)
    assert st.dynamic_first(bb) is first
    assert st.turn_static(bb, 0.0) == ""


def test_a_static_block_placed_on_dynamic_ones_rises_before_the_transit():
    """A static place rises straight up to its pre-place height first once dynamic blocks are
    on the tower (dynamic first), and backs off 0.15 m above its place (0.12 where that is
    out of reach); otherwise, and for a dynamic place, no rise."""
    st = strategy()
    bb = blackboard_at(5)
    assert st.place(bb, "static").rise_to is None
    bb.stacked = {"static": 0, "dynamic": 5}
    plan = st.place(bb, "static")
    assert plan.rise_to == pytest.approx(plan.T_preplace[2, 3], abs=1e-12)
    assert plan.T_retreat[2, 3] - plan.T_place[2, 3] == pytest.approx(0.15, abs=1e-12)
    np.testing.assert_allclose(plan.T_retreat[:3, :3], plan.T_place[:3, :3], atol=1e-12)
    assert st.place(bb, "dynamic").rise_to is None
    bb = blackboard_at(7)
    bb.stacked = {"static": 0, "dynamic": 7}
    plan = st.place(bb, "static")  # 0.15 m above level 7 is out of reach
    assert plan.T_retreat[2, 3] - plan.T_place[2, 3] == pytest.approx(0.12, abs=1e-12)


def test_an_unknown_dynamic_first_mode_is_refused_by_name():
    s = Settings(team="blue")
    s.strategy.params["dynamic_first"] = "sometimes"
    with pytest.raises(ValueError, match="dynamic_first.*'sometimes'.*contested, always, never"):
        TowerStrategy(s)


def test_dynamic_first_gives_way_to_the_static_blocks_once():
    """Dynamic first, the turntable gives way to the static blocks after "dynamic_first_idle_s"
    with nothing in view, or with "static_reserve_s" of the match left, or when it can offer
    nothing more; after that, neither dynamic first nor a second dynamic phase."""
    def fresh():
        s = Settings(team="blue")
        s.strategy.params["dynamic_first"] = "always"
        return TowerStrategy(s)

    bb = blackboard_at(0)
    bb.now = 100.0  # of 240 s
    st = fresh()
    idle = TOWER_PARAMS["dynamic_first_idle_s"]
    assert st.turn_static(bb, idle - 0.1) == ""
    assert st.turn_static(bb, idle) == f"no turntable block in view for {idle:.0f} s"
    assert not st.dynamic_first(bb) and not st.go_dynamic(bb)
    assert st.turn_static(bb, math.inf) == "", "only once"
    bb.now = 180.0
    st = fresh()
    assert st.turn_static(bb, 0.0) == "60 s of the match kept for the static blocks"
    st = fresh()
    bb.now = 10.0
    assert st.turn_static(bb, math.inf) == "the dynamic phase ends"
    assert fresh().go_dynamic(bb)


def test_tower_classic_is_tower_with_its_defaults_frozen(monkeypatch):
    """The reference preset: registered, the same code, its own parameter defaults, so a
    change of tower's defaults leaves it as it was."""
    from states.strategies.tower import TOWER_PARAMS

    cls = get_strategy("tower-classic")
    assert issubclass(cls, get_strategy("tower")) and cls.name == "tower-classic"
    monkeypatch.setitem(TOWER_PARAMS, "tower_x", 0.42)  # tower's default moves on
    assert get_strategy("tower")(Settings()).tower_xy[0] == 0.42
    st = cls(Settings(strategy={"name": "tower-classic"}))
    assert st.tower_xy == (0.5, -0.1)
    tuned = cls(Settings(strategy={"name": "tower-classic", "params": {"tower_x": 0.45}}))
    assert tuned.tower_xy[0] == 0.45  # explicit parameters still apply
