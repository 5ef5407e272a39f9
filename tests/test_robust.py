"""Closed-loop behaviours over the scripted fakes of test_skills: a block slipping out during
the lift is grasped again; a stalled turntable is detected and not reached into; a static block
is looked at again from close range before the descent; a turntable block predicted unsurely
is not reached for."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from motion import grasp, kinematics, panda
from motion.trajectory import TrajectoryError
from settings.model import Settings
from states.controller import run_match
from states.skills import Skills
from states.strategies import get_strategy
from test_machine import STATIC_XY, TURNTABLE_XY, on_tower, ring_block, triggers
from test_skills import TURNTABLE_SPEED, FakePerception, FakeRobot, FakeWorld, block_pose


def _skills(**kw) -> SimpleNamespace:
    """A skills double: what the test gives, plus the notices every action may add to."""
    kw.setdefault("notices", [])
    kw.setdefault("arm_stopped", False)
    kw.setdefault("note", lambda what, detail, recovered=False: kw["notices"].append(
        {"what": what, "detail": detail, "recovered": recovered}))
    return SimpleNamespace(**kw)


class SlippingRobot(FakeRobot):
    """Test double: the first block caught slips out at the start of the move after the close
    (the retract) and falls back where it was; later grasps hold."""

    def __init__(self, world, **kw):
        super().__init__(world, **kw)
        self.slipped = False
        self._caught_at = None

    def gripper(self, width, force, deadline):
        state = super().gripper(width, force, deadline)
        if self.world.held is not None and self._caught_at is None:
            self._caught_at = self.executes
        return state

    def execute(self, trajectory, deadline=None, stop_on_contact=False):
        if (not self.slipped and self._caught_at is not None and self.world.held is not None
                and self.executes == self._caught_at):
            self.slipped = True
            self.world.drop()  # falls back onto the platform, upright where it was held
            self.width = 0.0  # the fingers close on nothing
        return super().execute(trajectory, deadline, stop_on_contact)


def _settings(static_only=True, duration=240.0) -> Settings:
    s = Settings(team="blue")
    s.strategy.static_only = static_only
    s.match.duration_s = duration
    return s


def test_a_slip_after_the_lift_leads_to_a_new_grasp():
    """The finger width read after the lift shows the block slipped out: the failure is
    recorded, the platform is scanned again and the block grasped again and stacked."""
    name = "cube0_static"
    s = _settings()
    world = FakeWorld({name: block_pose(*STATIC_XY)})
    robot = SlippingRobot(world)
    result = run_match(robot, FakePerception(world), s, get_strategy("tower")(s), 240.0)
    assert robot.slipped
    assert any("slipped" in f["reason"] for f in result.failures), result.failures
    steps = triggers(result)
    assert ("Static_Retract", "Recover", "fail") in steps
    assert ("Recover", "Static_Scan", "rescan") in steps
    assert robot.closes == 2, "grasped once more after the slip"
    assert result.stacked["static"] == 1 and world.held is None


class StallingWorld(FakeWorld):
    """Test double: the turntable stands still until `resume_t` [s], then turns again."""

    def __init__(self, blocks, resume_t: float):
        super().__init__(blocks, turntable_xy=TURNTABLE_XY, omega=0.0)
        self.resume_t = resume_t

    def advance(self, t):
        if self.t < self.resume_t:
            self.omega = 0.0
            super().advance(min(t, self.resume_t))
        if t > self.resume_t:
            self.omega = TURNTABLE_SPEED
            super().advance(t)


class SpeedPerception(FakePerception):
    """Test double: also measures the turntable's speed (the world's, to 1 mrad/s)."""

    def __init__(self, world):
        super().__init__(world)
        self.forgotten = 0

    def turntable_speed(self):
        return self.world.omega, 0.001

    def forget_turntable(self):
        self.forgotten += 1
        for name in [n for n in self.known if n.endswith("_dynamic")]:
            self.forget(name)


def test_a_stalled_turntable_is_not_reached_into():
    """While the turntable measures still (something stalls it) the arm holds back at the
    watching pose and forgets the tracks; once it turns again a block is intercepted."""
    blocks = {"cube0_static": block_pose(*STATIC_XY), "cube8_dynamic": ring_block(-20.0)}
    resume = 50.0  # [s]
    s = _settings(static_only=False, duration=120.0)
    world = StallingWorld(blocks, resume)
    robot = FakeRobot(world)
    perception = SpeedPerception(world)
    result = run_match(robot, perception, s, get_strategy("seed")(s), 120.0)
    stalls = [f for f in result.failures if "stalled" in f["reason"]]
    assert stalls and all(f["t"] < resume + 1.0 for f in stalls), result.failures
    assert perception.forgotten >= 1
    dynamic_closes = [r["t"] for r in result.transitions if r["dest"] == "Dynamic_Grasp_Close"]
    assert dynamic_closes and min(dynamic_closes) > resume, "no grasp while it stood still"
    assert result.stacked["dynamic"] == 1
    assert on_tower(world, "cube8_dynamic", 1)


class FarSightedPerception(FakePerception):
    """Test double: from further than `near` [m] (camera to block) it believes each block
    `error` [m] off along base x (a scan from afar, a camera mount slightly off); from closer it
    sees the truth, or nothing with `blind_near`. Has the mount a real perception uses."""

    def __init__(self, world, error=0.014, near=0.25, blind_near=False):
        super().__init__(world)
        self.T_ee_camera = panda.T_EE_CAMERA.copy()
        self.error, self.near, self.blind_near = error, near, blind_near
        self.near_frames = 0

    def update(self, frame):
        out = []
        for d in super().update(frame):
            near = np.linalg.norm(d.T_base_block[:3, 3] - frame.T_base_camera[:3, 3]) < self.near
            self.near_frames += near
            if near and self.blind_near:
                self.known.pop(d.name, None)
                continue
            if not near:
                T = d.T_base_block.copy()
                T[0, 3] += self.error
                d = dataclasses.replace(d, T_base_block=T)
                self.known[d.name] = d
            out.append(d)
        return out


def _static_match(strategy: str, perception_kw=None):
    name = "cube0_static"
    s = _settings()
    world = FakeWorld({name: block_pose(*STATIC_XY)})
    robot = FakeRobot(world)
    perception = FarSightedPerception(world, **(perception_kw or {}))
    result = run_match(robot, perception, s, get_strategy(strategy)(s), 240.0)
    return result, robot, perception, world


def test_a_close_look_before_the_descent_corrects_the_grasp():
    """The scan puts the block 14 mm off (beyond what the fingers catch): `tower` looks again
    from close range before descending, grasps it at the first close and records the shift;
    `seed` (no second look) closes on the scan's estimate and misses."""
    result, robot, perception, world = _static_match("tower")
    looks = result.blackboard.close_looks
    assert len(looks) == 1 and looks[0]["seen"] and looks[0]["block"] == "cube0_static"
    assert looks[0]["shift_mm"] == pytest.approx(14.0, abs=0.5)
    assert perception.near_frames >= 1
    assert robot.closes == 1 and result.stacked["static"] == 1 and world.held is None

    result, robot, _, _ = _static_match("seed")
    assert not result.blackboard.close_looks
    assert any("missed" in f["reason"] for f in result.failures), result.failures


def test_the_close_look_records_the_shift_of_the_grasp_point_to_the_hundredth_mm():
    """The recorded shift is the distance the close look moved the grasp point [mm], rounded
    to 0.01 mm: a scan 11.37 mm off along x records 11.37."""
    result, _, _, _ = _static_match("tower", {"error": 0.01137})
    looks = result.blackboard.close_looks
    assert looks and looks[0]["seen"]
    assert looks[0]["shift_mm"] == pytest.approx(11.37, abs=0.001), looks[0]


def test_a_close_look_that_sees_nothing_keeps_the_plan():
    """When the close look does not see the block, the grasp stays the scan's (recorded as
    unseen): with an exact scan the block is still taken at the first close."""
    result, robot, _, world = _static_match("tower", {"error": 0.0, "blind_near": True})
    looks = result.blackboard.close_looks
    assert looks and not looks[0]["seen"] and "shift_mm" not in looks[0]
    assert robot.closes == 1 and result.stacked["static"] == 1


class AgingPerception(FakePerception):
    """Test double: a turntable block's predicted position grows 2 mm less certain (1-sigma)
    per second since it was last seen; nothing is seen in the backend-time window `blind` [s]
    (the block passes out of view)."""

    def __init__(self, world, blind=(0.0, 0.0)):
        super().__init__(world)
        self.blind = blind

    def update(self, frame):
        if self.blind[0] <= frame.t < self.blind[1]:
            return []
        return super().update(frame)

    def predict(self, name, t):
        T, _ = super().predict(name, t)
        return T, 0.002 * max(0.0, t - self.known[name].t)


def _aging_match(blind, sigma_max=None):
    s = _settings(static_only=False, duration=120.0)
    if sigma_max is not None:
        s.strategy.params["dynamic_sigma_max"] = sigma_max
    world = FakeWorld({"cube8_dynamic": ring_block(-120.0)}, turntable_xy=TURNTABLE_XY)
    result = run_match(FakeRobot(world), AgingPerception(world, blind), s,
                       get_strategy("seed")(s), 120.0)
    return [r["t"] for r in result.transitions if r["dest"] == "Dynamic_Grasp_Close"], result


def test_a_block_predicted_unsurely_is_not_reached_for():
    """Seen only in the first seconds, then out of view until t = 80 s: its prediction 20 s on
    is 40 mm unsure, so the hand does not come down on it blind (with no limit on the
    uncertainty it does, at about 23 s); watched all along, the same block is taken."""
    closes, _ = _aging_match(blind=(3.0, 80.0))
    assert not [t for t in closes if t < 80.0], closes

    closes, result = _aging_match(blind=(0.0, 0.0))
    assert closes and result.stacked["dynamic"] == 1

    closes, _ = _aging_match(blind=(3.0, 80.0), sigma_max=math.inf)
    assert [t for t in closes if t < 80.0], "the test's blind intercept did not arise"



class PathRecordingRobot(FakeRobot):
    """Test double: records each executed trajectory's TCP positions (50 samples)."""

    def __init__(self, world, **kw):
        super().__init__(world, **kw)
        self.paths: list[np.ndarray] = []

    def execute(self, trajectory, deadline=None, stop_on_contact=False):
        taus = np.linspace(0.0, trajectory.duration, 50)
        self.paths.append(np.array([kinematics.forward(trajectory.at(t)[0])[:3, 3]
                                    for t in taus]))
        return super().execute(trajectory, deadline, stop_on_contact)


def _approach_off_line(robot: PathRecordingRobot, result) -> float:
    """[m] how far the one move that ended at the final grasp's pre-grasp (from over 2 cm
    away) strayed from the straight line between its ends."""
    pre = result.blackboard.grasp.T_pregrasp[:3, 3]
    approaches = [P for P in robot.paths
                  if np.linalg.norm(P[-1] - pre) < 1e-4 and np.linalg.norm(P[0] - pre) > 0.02]
    assert len(approaches) == 1, f"{len(approaches)} moves end at the pre-grasp"
    P = approaches[0]
    chord = (P[-1] - P[0]) / np.linalg.norm(P[-1] - P[0])
    off = P - P[0] - np.outer((P - P[0]) @ chord, chord)
    return float(np.linalg.norm(off, axis=1).max())


def test_the_approach_after_a_close_look_is_a_straight_line():
    """From the close look the hand goes straight to the pre-grasp (a TCP line): the joint move
    there could swing through another IK branch (hardware red seed 14: the fingertips dipped
    under the floor and the gate refused the block)."""
    name = "cube0_static"
    s = _settings()
    world = FakeWorld({name: block_pose(*STATIC_XY)})
    robot = PathRecordingRobot(world)
    result = run_match(robot, FarSightedPerception(world), s, get_strategy("tower")(s), 240.0)
    assert result.blackboard.close_looks and result.stacked["static"] == 1
    assert _approach_off_line(robot, result) < 1e-3, "the approach leaves the straight line"


class FrameClock(AgingPerception):
    """Test double: AgingPerception that records each camera frame's backend time."""

    def __init__(self, world, blind=(0.0, 0.0)):
        super().__init__(world, blind)
        self.frame_t: list[float] = []

    def update(self, frame):
        self.frame_t.append(frame.t)
        return super().update(frame)


def test_an_empty_turntable_is_watched_lazily_until_a_block_comes():
    """A turntable block out of view until t = 100 s: after "dynamic_idle_after_s" (30 s) with
    nothing in view, DynamicWait takes one frame every "dynamic_idle_wait_s" (4 s) instead of
    3 frames every 1.5 s (0.25 s apart, then 1 s); the first look that sees the block again is
    followed at once by a full look, and the block is taken (never from a one-frame track)."""
    s = _settings(static_only=False, duration=180.0)
    world = FakeWorld({"cube8_dynamic": ring_block(40.0)}, turntable_xy=TURNTABLE_XY)
    perception = FrameClock(world, blind=(0.0, 100.0))
    result = run_match(FakeRobot(world), perception, s, get_strategy("seed")(s), 180.0)
    assert result.stacked["dynamic"] == 1
    t0 = next(r["t"] for r in result.transitions if r["dest"] == "Dynamic_DynamicWait")
    ft = np.array(perception.frame_t)

    def rate(a, b):  # [frames/s] in the backend-time window [a, b)
        return np.count_nonzero((ft >= a) & (ft < b)) / (b - a)

    assert rate(t0, t0 + 28.0) == pytest.approx(3 / 1.5, rel=0.1)
    assert rate(t0 + 36.0, 96.0) == pytest.approx(1 / 4.0, rel=0.15)
    first = ft[ft >= 100.0][0]  # the first frame that can see it
    assert first < 100.0 + 4.0 + 0.01
    grasped = next(r["t"] for r in result.transitions if r["dest"] == "Dynamic_Grasp_Approach")
    assert first <= grasped < first + 4.0, "taken soon after the first look that sees it"
    assert np.count_nonzero((ft >= first) & (ft < grasped)) >= 1 + 3, \
        "not reached for from a one-frame look: a full look first"


def test_a_close_look_whose_line_down_is_unplannable_approaches_by_a_joint_move(monkeypatch):
    """When the straight line from the close look to the pre-grasp cannot be planned, the
    approach falls back to the joint move (gated like any other) and the block is taken."""
    line = Skills.move_line
    refused = []

    def move_line(self, T_goal, deadline, what="line"):
        if what == "approach from the close look":
            refused.append(what)
            raise TrajectoryError("line unreachable (test)")
        return line(self, T_goal, deadline, what)

    monkeypatch.setattr(Skills, "move_line", move_line)
    name = "cube0_static"
    s = _settings()
    world = FakeWorld({name: block_pose(*STATIC_XY)})
    robot = PathRecordingRobot(world)
    result = run_match(robot, FarSightedPerception(world), s, get_strategy("tower")(s), 240.0)
    assert refused and result.stacked["static"] == 1 and robot.closes == 1
    assert _approach_off_line(robot, result) > 0.01, "a joint move, not the line"


@pytest.mark.parametrize("out_of_reach", ["", "above", "both"])
def test_after_a_place_on_the_dynamic_blocks_the_hand_leaves_the_tower_level(
        monkeypatch, out_of_reach):
    """Dynamic first, a static block placed on the dynamic ones (its plan rose to the pre-place
    height): the next move away, to the close look at the next static block, is a straight
    line at the retreat height to right above the look, then straight down. The joint move
    from the retreat to the look swept the forearm down across the tower's top (head to head,
    red seeds 0, 15 and 18: link 4 on the top block, the tower down to one block). Where the
    line to above the look is out of reach (red seed 18: x 0.59 m at 0.68 m), the level line
    goes sideways only (to the look's y, keeping x), then down to the look. Where neither
    level line can be planned, the look is reached by the joint move, as before."""
    labels: list[tuple[str, int]] = []  # (label, index of its path in robot.paths): moves made
    for meth in ("move_line", "move_joints"):
        orig = getattr(Skills, meth)

        def wrapped(self, goal, deadline, what="", _orig=orig, _meth=meth):
            x_now = kinematics.forward(self.q())[0, 3]
            if what == "away from the tower, level" and (
                    out_of_reach == "both"
                    or (out_of_reach == "above" and abs(goal[0, 3] - x_now) > 1e-6)):
                raise TrajectoryError("line out of reach (test)")
            n = len(robot.paths)
            out = _orig(self, goal, deadline, what)
            labels.append((what, n))
            return out

        monkeypatch.setattr(Skills, meth, wrapped)
    s = _settings(static_only=False, duration=200.0)
    s.strategy.params.update({"dynamic_first": "always", "dynamic_first_idle_s": 10.0})
    world = FakeWorld({"cube8_dynamic": ring_block(-70.0, 0.4),
                       "cube0_static": block_pose(*STATIC_XY),
                       "cube1_static": block_pose(STATIC_XY[0] + 0.07, STATIC_XY[1] + 0.05)},
                      turntable_xy=TURNTABLE_XY)
    robot = PathRecordingRobot(world)
    perception = FarSightedPerception(world, error=0.0)  # close looks, no error
    result = run_match(robot, perception, s, get_strategy("tower")(s), 200.0)
    assert result.stacked == {"static": 2, "dynamic": 1}, result.failures
    assert result.blackboard.tower_blocks[0] == "cube8_dynamic"
    names = [w for w, _ in labels]
    retreats = [i for i, w in enumerate(names) if w == "retreat"]
    assert len(retreats) == 3  # the dynamic block's, then each static block's
    i = retreats[1]  # the first static block on the dynamic one
    tower_xy = robot.paths[labels[i][1]][-1][:2]  # the retreat ends over the column
    z_retreat = robot.paths[labels[i + 1][1] - 1][-1][2]  # where the hand is before leaving
    if out_of_reach == "both":
        assert names[i + 1] == "close look", names[i: i + 3]
        return
    assert names[i + 1: i + 3] == ["away from the tower, level", "down to the close look"]
    level, down = robot.paths[labels[i + 1][1]], robot.paths[labels[i + 2][1]]
    assert np.ptp(level[:, 2]) < 1e-3 and level[0, 2] == pytest.approx(z_retreat, abs=1e-3)
    assert np.linalg.norm(level[-1, :2] - tower_xy) > 0.1
    look = down[-1]
    assert level[-1, 1] == pytest.approx(look[1], abs=1e-3)
    if out_of_reach == "above":  # sideways only, then the line down to the look is slanted
        assert np.ptp(level[:, 0]) < 1e-3 and abs(look[0] - level[-1, 0]) > 0.01
    else:
        assert np.ptp(down[:, 0]) < 1e-3 and np.ptp(down[:, 1]) < 1e-3, "straight down"
    # no point of the way to the look comes lower than the retreat near the tower
    for P in (level, down):
        near = np.linalg.norm(P[:, :2] - tower_xy, axis=1) < 0.1
        assert np.all(P[near, 2] >= z_retreat - 1e-3)
    # the dynamic block's place did not rise: its next move is the usual joint move
    assert names[retreats[0] + 1] != "away from the tower, level"


def test_a_rise_before_the_transit_out_of_reach_goes_as_high_as_it_reaches(monkeypatch):
    """Dynamic first, a static block for the top of the dynamic ones rises straight up before
    the transit; where the line to the pre-place height cannot be planned (here: refused above
    0.5 m), it rises to the highest of the heights RISE_STEP apart below it that can be
    planned, rather than not at all."""
    from states import actions

    cap = 0.5
    line = Skills.move_line
    starts: list[tuple[str, float]] = []  # (label, TCP z at its start)

    def move_line(self, T_goal, deadline, what="line"):
        if what == "up before the transit" and T_goal[2, 3] > cap:
            raise TrajectoryError("line out of reach (test)")
        starts.append((what, float(kinematics.forward(self.q())[2, 3])))
        return line(self, T_goal, deadline, what)

    joints = Skills.move_joints

    def move_joints(self, q, deadline, what="joint move"):
        starts.append((what, float(kinematics.forward(self.q())[2, 3])))
        return joints(self, q, deadline, what)

    monkeypatch.setattr(Skills, "move_line", move_line)
    monkeypatch.setattr(Skills, "move_joints", move_joints)
    s = _settings(static_only=False, duration=200.0)
    s.strategy.params.update({"dynamic_first": "always", "dynamic_first_idle_s": 10.0})
    world = FakeWorld({"cube8_dynamic": ring_block(-70.0, 0.4),
                       "cube0_static": block_pose(*STATIC_XY)}, turntable_xy=TURNTABLE_XY)
    strategy = get_strategy("tower")(s)
    place = strategy.place

    def high_place(bb, kind):  # as over a tall tower: the pre-place height 0.6 m
        plan = place(bb, kind)
        return plan if plan.rise_to is None else dataclasses.replace(plan, rise_to=0.6)

    strategy.place = high_place
    result = run_match(FakeRobot(world), FakePerception(world), s, strategy, 200.0)
    assert result.blackboard.tower_blocks == ["cube8_dynamic", "cube0_static"]
    labels = [w for w, _ in starts]
    i = labels.index("up before the transit")
    z_lift = starts[i][1]
    z_transit = starts[i + 1][1]
    assert labels[i + 1] == "transit"
    assert z_transit == pytest.approx(0.5, abs=1e-3), (z_lift, z_transit)  # 0.6, 0.55, 0.5
    assert z_transit > z_lift + actions.RISE_STEP / 2


def test_rise_heights_step_down_from_the_top_while_above_the_start():
    from states.actions import RISE_STEP, rise_heights

    assert rise_heights(0.33, 0.68) == pytest.approx([0.68, 0.63, 0.58, 0.53, 0.48, 0.43, 0.38])
    assert rise_heights(0.66, 0.68) == []  # already within half a step
    assert rise_heights(0.60, 0.68) == pytest.approx([0.68, 0.63])
    assert rise_heights(0.7, 0.68) == [] and RISE_STEP == pytest.approx(0.05)
    z = 0.4
    assert rise_heights(z, z + RISE_STEP / 2) == []  # exactly half a step above: no rise


@pytest.mark.parametrize("dx, dy, over", [(0.04, 0.04, False), (0.04, 0.0, True),
                                          (0.0, 0.04, True), (0.03, 0.03, True),
                                          (0.0, 0.06, False), (-0.06, 0.0, False)])
def test_over_the_tower_is_within_a_block_of_its_column_in_both_axes(dx, dy, over):
    """Recover counts a dynamic block it sets down as carried off only with the TCP within a
    block's length of the tower column, measured in x and y together."""
    from states.actions.place import _over_tower

    q = np.asarray(panda.Q_NEUTRAL, dtype=float)
    T = kinematics.forward(q)
    c = SimpleNamespace(skills=_skills(q=lambda: q), settings=Settings())
    place = SimpleNamespace(tower_xy=(T[0, 3] + dx, T[1, 3] + dy))
    assert _over_tower(c, place) is over


@pytest.mark.parametrize("above_reachable", [True, False])
def test_a_turntable_pre_grasp_is_reached_from_above_or_by_one_joint_move(monkeypatch,
                                                                        above_reachable):
    """The hand goes to a turntable grasp's pre-grasp by a joint move to the pose straight
    above it and a line down; where that pose is out of reach, by one joint move to the
    pre-grasp itself. Either way the block is caught and stacked."""
    from states.actions import dynamic

    if not above_reachable:
        monkeypatch.setattr(dynamic, "_above_pregrasp", lambda c, g, q_pre: None)
    moves: list[tuple[str, str]] = []  # (method, label) of each move made
    for meth in ("move_line", "move_joints"):
        orig = getattr(Skills, meth)

        def wrapped(self, goal, deadline, what="", _orig=orig, _meth=meth):
            out = _orig(self, goal, deadline, what)
            moves.append((_meth, what))
            return out

        monkeypatch.setattr(Skills, meth, wrapped)
    s = _settings(static_only=False, duration=200.0)
    world = FakeWorld({"cube8_dynamic": ring_block(-70.0, 0.4)}, turntable_xy=TURNTABLE_XY)
    result = run_match(FakeRobot(world), FakePerception(world), s, get_strategy("tower")(s), 200.0)
    assert result.stacked["dynamic"] == 1, result.failures
    i = moves.index(("move_line" if above_reachable else "move_joints", "to the pre-grasp"))
    if above_reachable:
        assert moves[i - 1] == ("move_joints", "above the pre-grasp")
    else:
        assert ("move_joints", "above the pre-grasp") not in moves


@pytest.mark.parametrize("turn", ["", "the turntable is empty"])
def test_the_dynamic_phase_ends_in_the_static_blocks_or_the_match(turn):
    """The dynamic phase ends, for a reason: where the strategy turns to the static blocks
    (it played the turntable first), 'cleared', with no stop reason and the turn's reason
    recorded; else 'stop', with the reason."""
    from states.actions.dynamic import _end_dynamic

    asked = []

    def turn_static(bb, idle_s):
        asked.append((bb, idle_s))
        return turn

    bb = SimpleNamespace(stop_reason="before", static_turn="before")
    c = SimpleNamespace(bb=bb, strategy=SimpleNamespace(turn_static=turn_static))
    out = _end_dynamic(c, "no block within reach")
    assert asked == [(bb, math.inf)]  # the phase is over: as if idle for ever
    if turn:
        assert out == "cleared" and bb.stop_reason == ""
        assert bb.static_turn == "the turntable is empty (no block within reach)"
    else:
        assert out == "stop" and bb.stop_reason == "no block within reach"
        assert bb.static_turn == "before"


def test_an_unplannable_intercept_is_recorded_and_the_block_watched_on(monkeypatch):
    """When the moves of an intercept cannot be planned, the intercept is given up with a
    failure naming the block and the error, and the block is watched on and caught later."""
    from states.actions import dynamic

    duration = dynamic._pregrasp_duration
    calls = []

    def first_unplannable(c, g, q_pre, q_above):
        calls.append(g.name)
        if len(calls) == 1:
            raise TrajectoryError("no path (test)")
        return duration(c, g, q_pre, q_above)

    monkeypatch.setattr(dynamic, "_pregrasp_duration", first_unplannable)
    s = _settings(static_only=False, duration=200.0)
    world = FakeWorld({"cube8_dynamic": ring_block(-70.0, 0.4)}, turntable_xy=TURNTABLE_XY)
    result = run_match(FakeRobot(world), FakePerception(world), s, get_strategy("tower")(s), 200.0)
    # this world has no static block: the tower's scan looks twice more for its four first
    scans = [f for f in result.failures if f["state"] == "Static_Scan"]
    assert [f["reason"] for f in scans] == ["scanning again: 0 of the 4 static blocks seen"] * 2
    reasons = [f["reason"] for f in result.failures if f not in scans]
    assert reasons[0] == ("intercept of cube8_dynamic unplannable: TrajectoryError: no path "
                          "(test)"), reasons
    assert result.failures[len(scans)]["state"] == "Dynamic_DynamicWait"
    assert result.stacked["dynamic"] == 1 and len(calls) > 1


def _speed_context(omega: float, sigma: float):
    perception = SimpleNamespace(turntable_speed=lambda: (omega, sigma))
    return SimpleNamespace(skills=_skills(perception=perception), settings=Settings())


def test_a_stall_is_a_speed_surely_below_its_share_of_the_configured_one():
    """The turntable counts as stalled only when its measured speed plus 3 sigma is below
    STALL_RATIO of the configured speed: an uncertain slow reading, or one exactly at the
    limit, is no stall; a sure one just under it is."""
    from states.actions import STALL_RATIO, turntable_stalled

    limit = STALL_RATIO * abs(Settings().arena.turntable_speed)
    assert turntable_stalled(_speed_context(limit, 0.0)) == ""  # at the limit: not below it
    assert "stalled" in turntable_stalled(_speed_context(0.5 * limit, 0.05 * limit))
    # slow, but 3 sigma reach the limit: not sure enough (nor with the sigma subtracted)
    assert turntable_stalled(_speed_context(0.5 * limit, 0.2 * limit)) == ""
    # 3 sigma short of the limit, 4 sigma past it: stalled (the margin is 3 sigma, not 4)
    assert "stalled" in turntable_stalled(_speed_context(0.5 * limit, 0.15 * limit))
    assert turntable_stalled(_speed_context(-0.5 * limit, 0.05 * limit)) != ""  # either sense


def _intercept_context(t_arrive: float, above_reachable: bool = True, sigma: float = 0.0,
                       lead_s: float = 1.0):
    """A context for `_earliest_intercept` / `_intercept`: one candidate block arriving at
    t_arrive [s], moves of fixed durations (joint 1.5 s, line 0.5 s), the clock at 10 s."""
    from states.strategy import DynamicPlan

    q_now, q_pre, q_above = np.zeros(7), np.full(7, 0.1), np.full(7, 0.2)
    calls = []

    def ik(T, seed):
        if not above_reachable:
            raise kinematics.IKError("out of reach")
        return q_above

    def joint_duration(a, b):
        calls.append(("joint", a, b))
        return 1.5

    def line_duration(a, T):
        calls.append(("line", a, T))
        return 0.5

    g = SimpleNamespace(name="cube10_dynamic", t_arrive=t_arrive, T_pregrasp=np.eye(4),
                        T_grasp=np.eye(4))
    perception = SimpleNamespace(predict=lambda name, t: (np.eye(4), sigma))
    skills = _skills(time=lambda: 10.0, q=lambda: q_now, ik=ik, perception=perception,
                             joint_duration=joint_duration, line_duration=line_duration)
    strategy = SimpleNamespace(intercept=lambda bb, names, predict, t, q, ik_: (g, q_pre))
    c = SimpleNamespace(skills=skills, strategy=strategy, bb=SimpleNamespace())
    plan = DynamicPlan(np.eye(4), q_now, 1.0, 3, lead_s=lead_s, sigma_max=0.01)
    return c, plan, g, calls, (q_now, q_pre, q_above)


@pytest.mark.parametrize("above_reachable", [True, False])
def test_an_intercept_is_taken_with_half_the_lead_to_spare_and_not_a_moment_less(
        above_reachable):
    """An intercept is accepted when the block arrives no earlier than now + the move to the
    pre-grasp + the descent + DESCENT_SLACK_S + half the plan's lead, the move timed by way of
    the pose above the pre-grasp (or straight to it where that pose is out of reach)."""
    from states.actions.dynamic import DESCENT_SLACK_S, _earliest_intercept

    move_s = 1.5 + 0.5 if above_reachable else 1.5
    need = 10.0 + move_s + 0.5 + DESCENT_SLACK_S + 1.0 / 2
    c, plan, g, calls, (q_now, q_pre, q_above) = _intercept_context(need, above_reachable)
    found = _earliest_intercept(c, plan, ["cube10_dynamic"])
    assert found is not None and found[0] is g and found[1] is q_pre
    assert found[2] is (q_above if above_reachable else None)
    joint = [(a, b) for kind, a, b in calls if kind == "joint"]
    assert joint and all(a is q_now and b is (q_above if above_reachable else q_pre)
                         for a, b in joint)

    c, plan, *_ = _intercept_context(need - 0.01, above_reachable)
    assert _earliest_intercept(c, plan, ["cube10_dynamic"]) is None


def test_an_intercept_is_reached_for_with_its_prediction_as_sure_as_the_limit():
    """A block predicted exactly to the plan's sigma_max is reached for; one predicted less
    surely, or not at all, is not, and with no other candidate there is no intercept."""
    from states.actions.dynamic import _intercept

    for sigma, reached in ((0.01, True), (0.0100001, False)):
        c, plan, g, *_ = _intercept_context(100.0, sigma=sigma)
        names = ["cube10_dynamic"]
        found = _intercept(c, plan, names)
        assert (found is not None) is reached
        assert names == ["cube10_dynamic"], "the caller's list is not changed"

    c, plan, *_ = _intercept_context(100.0)

    def lost(name, t):
        raise KeyError(name)  # the tracker lost the block: no prediction at all

    c.skills.perception.predict = lost
    assert _intercept(c, plan, ["cube10_dynamic"]) is None


def _recover_context(t: float, holding: bool, kind: str = "static", open_fails: bool = False,
                     held_recoveries: int = 0):
    """A context for Recover at backend time t [s] (match end 240 s), its strategy's
    overtime 20 s and cycle margin 3 s; no cycle (the block in hand is the phase's kind)."""
    failures = []

    def open_(deadline):
        if open_fails:
            raise RuntimeError("gripper fault")

    skills = _skills(time=lambda: t, holding=lambda: holding, q=lambda: np.zeros(7),
                             lift=lambda h, deadline: None, open=open_,
                             move_joints=lambda q, deadline, what: None)
    bb = SimpleNamespace(recoveries=0, holding="cube4_static" if holding else None,
                         match_end=240.0, stop_reason="", rescan=False, now=0.0,
                         carried_off=set(), fail=lambda state, reason: failures.append(reason))
    strategy = SimpleNamespace(overtime_s=20.0, cycle_margin_s=3.0, max_recoveries=6,
                               safe_pose=lambda: np.zeros(7))
    c = SimpleNamespace(bb=bb, strategy=strategy, skills=skills, cycle=None, placed=None,
                        held_recoveries=held_recoveries, leave_level=True,
                        phase="Dynamic" if kind == "dynamic" else "Static", deadline=t + 5.0,
                        model=SimpleNamespace(state="Recover"), settings=Settings())
    return c, failures


@pytest.mark.parametrize("kind", ["static", "dynamic"])
def test_recover_places_a_held_block_in_overtime_until_its_last_cycle(kind):
    """After the match end a block in hand is still placed while a cycle fits in the
    overtime (before match end + overtime - cycle margin: 257 s); from then on it is set
    down where it is and the match stops. Recover leaves no level move pending."""
    from states.actions import recover

    c, failures = _recover_context(250.0, holding=True, kind=kind)
    assert recover(c) == f"place{kind}" and not failures
    assert not c.leave_level

    c, failures = _recover_context(240.0 + 20.0 - 3.0, holding=True, kind=kind)
    assert recover(c) == "stop"
    assert failures == ["set cube4_static down where it was (could not place it)"]
    assert c.bb.holding is None and c.bb.stop_reason == "match time is up"


def test_recover_records_a_failed_opening_and_goes_on():
    """An empty hand is opened; when the gripper fails, the failure names the step and the
    error, and Recover still rescans. A block in hand past the held-recovery cap with no
    cycle (nothing known of the place) is set down without counting it carried off. At the
    match end itself the time is up."""
    from states.actions import MAX_HELD_RECOVERIES, recover

    c, failures = _recover_context(100.0, holding=False, open_fails=True)
    assert recover(c) == "rescan"
    assert failures == ["opening failed: RuntimeError: gripper fault"]
    assert c.bb.rescan is True

    c, failures = _recover_context(100.0, holding=True, held_recoveries=MAX_HELD_RECOVERIES)
    assert recover(c) == "rescan"
    assert failures == ["set cube4_static down where it was (could not place it)"]
    assert c.bb.holding is None and c.bb.carried_off == set()

    c, failures = _recover_context(240.0, holding=False)  # at the match end itself: time up
    assert recover(c) == "stop" and c.bb.stop_reason == "match time is up" and not failures


def _watch_context(ik_fails: bool = False, plan=True, attempts_made: int = 0):
    """A context for DynamicWait up to its first look: the strategy's plan allows 3 attempts
    and, at the first look, turns to the static blocks (but not when the phase ends)."""
    from states.strategy import DynamicPlan

    moves = []

    def ik(T, seed):
        if ik_fails:
            raise kinematics.IKError("out of reach")
        return np.zeros(7)

    skills = _skills(ik=ik, time=lambda: 50.0, open=lambda deadline: None,
                             move_joints=lambda q, deadline, what: moves.append((what, deadline)),
                             watch=lambda frames, interval, deadline: {})
    p = DynamicPlan(np.eye(4), np.zeros(7), 1.0, 3) if plan else None
    # no turn when the phase ends (idle for ever: `_end_dynamic` then stops), one at a look
    strategy = SimpleNamespace(should_stop=lambda bb: "", dynamic=lambda bb: p,
                               turn_static=lambda bb, idle_s: "" if idle_s == math.inf
                               else "the turntable is empty")
    bb = SimpleNamespace(stop_reason="", static_turn="", dynamic_attempts=attempts_made,
                         attempts={"cube10_dynamic": 1, "cube4_static": 2},
                         turntable_seen_t=None, tower_blocks=[], now=0.0, match_end=240.0)
    return SimpleNamespace(bb=bb, strategy=strategy, skills=skills, leave_level=True,
                           deadline=90.0), moves


def test_dynamic_wait_ends_the_phase_for_a_reason_when_it_cannot_watch():
    """Without a plan from the strategy, or with its watching pose out of reach, DynamicWait
    ends the dynamic phase and says why; it leaves no level move pending either way."""
    from states.actions import dynamic_wait

    c, moves = _watch_context(plan=False)
    assert dynamic_wait(c) == "stop"
    assert c.bb.stop_reason == "the strategy ends the dynamic phase" and not c.leave_level
    c, moves = _watch_context(ik_fails=True)
    assert dynamic_wait(c) == "stop" and not moves and not c.leave_level
    assert c.bb.stop_reason == "turntable watching pose unreachable: IKError: out of reach"


@pytest.mark.parametrize("attempts_made, reset", [(2, False), (3, True)])
def test_dynamic_wait_forgets_the_turntable_attempts_once_the_plan_allows_no_more(
        attempts_made, reset):
    """With as many turntable closes made as the plan's attempts, every turntable block may
    be tried again (the count and the dynamic blocks' attempts are cleared, the static ones
    kept); below that nothing is forgotten. The move to the watching pose keeps the
    deadline."""
    from states.actions import dynamic_wait

    c, moves = _watch_context(attempts_made=attempts_made)
    assert dynamic_wait(c) == "cleared" and c.bb.static_turn == "the turntable is empty"
    assert moves == [("to the turntable watching pose", 90.0)]
    if reset:
        assert c.bb.dynamic_attempts == 0 and c.bb.attempts == {"cube4_static": 2}
    else:
        assert c.bb.dynamic_attempts == attempts_made and "cube10_dynamic" in c.bb.attempts


def test_a_line_goes_to_the_first_plannable_pose_within_the_deadline():
    """`_line_to_first` moves in a straight line to the first pose that can be planned (with
    the cycle's deadline and its label) and says so; when none can, nothing moves."""
    from states.actions.context import _line_to_first

    moves = []

    def move_line(T, deadline, what):
        if T[2, 3] > 1.0:
            raise TrajectoryError("unreachable")
        moves.append((T[2, 3], deadline, what))

    high, low = np.eye(4), np.eye(4)
    high[2, 3], low[2, 3] = 2.0, 0.5
    c = SimpleNamespace(skills=_skills(move_line=move_line), deadline=33.0)
    assert _line_to_first(c, [high, low], "up") is True
    assert moves == [(0.5, 33.0, "up")]
    assert _line_to_first(c, [high], "up") is False and len(moves) == 1


@pytest.mark.parametrize("above", [True, False])
def test_the_moves_to_a_turntable_pre_grasp_are_labelled_and_keep_the_deadline(above):
    """By way of the pose above: a joint move there ("above the pre-grasp") and a line down
    ("to the pre-grasp"); without it, one joint move ("to the pre-grasp"). Each keeps the
    cycle's deadline, and the label names the move in a failure."""
    from states.actions.dynamic import _to_pregrasp

    moves = []
    q_pre, q_above = np.full(7, 0.1), np.full(7, 0.2)
    skills = _skills(
        move_joints=lambda q, deadline, what: moves.append(("joints", q, deadline, what)),
        move_line=lambda T, deadline, what: moves.append(("line", T, deadline, what)))
    g = SimpleNamespace(T_pregrasp=np.eye(4))
    _to_pregrasp(SimpleNamespace(skills=skills, deadline=70.0), g, q_pre,
                 q_above if above else None)
    if above:
        assert moves == [("joints", q_above, 70.0, "above the pre-grasp"),
                         ("line", g.T_pregrasp, 70.0, "to the pre-grasp")]
    else:
        assert moves == [("joints", q_pre, 70.0, "to the pre-grasp")]


def _watching_context(t0: float, deadline: float, match_end: float = 240.0,
                      seen_t: float | None = None):
    """A context for DynamicWait's watching loop: no block ever comes (every look sees
    nothing), the clock starts at t0 [s] and moves only by the waits; looks of 2 frames 0.25 s
    apart, 1 s between them, lazy (1 frame every 4 s) once idle 10 s."""
    from states.strategy import DynamicPlan

    clock, watches, waits = [t0], [], []

    def wait(s, deadline_):
        waits.append(s)
        clock[0] += s

    skills = _skills(ik=lambda T, seed: np.zeros(7), time=lambda: clock[0],
                             open=lambda deadline_: None, perception=SimpleNamespace(),
                             move_joints=lambda q, deadline_, what: None, wait=wait,
                             watch=lambda frames, interval, deadline_: watches.append(
                                 (frames, interval)) or {})
    p = DynamicPlan(np.eye(4), np.zeros(7), 1.0, 3, look_frames=2, look_interval_s=0.25,
                    idle_after_s=10.0, idle_wait_s=4.0)
    strategy = SimpleNamespace(should_stop=lambda bb: "", dynamic=lambda bb: p,
                               turn_static=lambda bb, idle_s: "")
    bb = SimpleNamespace(stop_reason="", static_turn="", dynamic_attempts=0, attempts={},
                         turntable_seen_t=seen_t, tower_blocks=[], now=0.0,
                         match_end=match_end)
    c = SimpleNamespace(bb=bb, strategy=strategy, skills=skills, leave_level=True,
                        deadline=deadline, settings=Settings())
    return c, watches, waits


@pytest.mark.parametrize("deadline, match_end, waits_made", [
    (51.5, 240.0, []),  # the next look (now + wait + its frames: 51.5 s) would end at it
    (90.0, 51.5, []),  # the match end binds as the deadline does
    (51.6, 240.0, [1.0]),  # it fits once: one wait, then the next would not
])
def test_dynamic_wait_watches_on_only_while_the_next_look_ends_before_the_deadline(
        deadline, match_end, waits_made):
    """With nothing in reach, DynamicWait waits for the next look only when that look (the
    wait plus its frames) ends before the cycle's deadline and the match end; a look that
    would end exactly at either is not started, and the phase ends saying why."""
    from states.actions import dynamic_wait

    c, watches, waits = _watching_context(50.0, deadline, match_end)
    assert dynamic_wait(c) == "stop"
    assert c.bb.stop_reason == "no dynamic block comes within reach"
    assert waits == waits_made and watches == [(2, 0.25)] * (len(waits_made) + 1)


def test_dynamic_wait_watches_lazily_from_exactly_the_idle_time():
    """A turntable with no block in view for exactly `idle_after_s` is idle: the next looks
    are single frames `idle_wait_s` apart (the time left then fits two of them)."""
    from states.actions import dynamic_wait

    c, watches, waits = _watching_context(50.0, 60.0, seen_t=40.0)
    assert dynamic_wait(c) == "stop"
    assert waits == [4.0, 4.0] and watches == [(2, 0.25), (1, 0.25), (1, 0.25)]


def _cycle_context(monkeypatch, ik_fails_at: float | None = None):
    """DynamicWait with an intercept found at once (block arriving at 53 s, the clock at
    50 s): joints per pose (told apart by T[0, 0]) in different directions, joint moves at
    1 rad/s of their distance, lines 0.5 s, gripper actions 0.8 s; the strategy's places
    recorded by kind."""
    from states.actions import dynamic
    from states.strategy import PlacePlan

    c, watches, waits = _watching_context(50.0, 90.0)
    rng = np.random.default_rng(7)
    q = {k: rng.uniform(-1.0, 1.0, 7) for k in
         ("now", "above", "pre", "grasp", "lift", "preplace", "place")}
    g = SimpleNamespace(name="cube10_dynamic", t_arrive=53.0, T_grasp=np.eye(4) * 2,
                        T_lift=np.eye(4) * 3, T_pregrasp=np.eye(4))
    monkeypatch.setattr(dynamic, "_intercept", lambda c_, plan, names: (g, q["pre"], q["above"]))
    place = PlacePlan((0.5, 0.1), np.eye(4) * 4, np.eye(4) * 5, np.eye(4) * 6, np.zeros(7))
    kinds = []
    c.strategy.place = lambda bb, kind: kinds.append(kind) or place
    by_pose = {1.0: "now", 2.0: "grasp", 3.0: "lift", 4.0: "preplace", 5.0: "place"}  # 1: hover

    def ik(T, seed):
        if float(T[0, 0]) == ik_fails_at:
            raise kinematics.IKError("out of reach")
        return q[by_pose[float(T[0, 0])]]

    sk = c.skills
    sk.ik, sk.q = ik, lambda: q["now"]
    sk.joint_duration = lambda a, b: float(np.linalg.norm(b - a))
    sk.line_duration = lambda a, T: 0.5
    sk.gripper_duration = lambda: 0.8
    sk.move_line = lambda T, deadline_, what: None
    sk.wait_until = lambda t, deadline_: None
    c.strategy.cycle_margin, c.strategy.cycle_margin_s = 1.25, 3.0
    return c, q, kinds


def test_a_dynamic_cycle_is_timed_by_way_of_the_pose_above_and_through_the_dynamic_place(
        monkeypatch):
    """The estimate a dynamic cycle must fit in the match runs from the measured joints by
    way of the pose above the pre-grasp, down to the grasp, up to the lift and through the
    dynamic place (pre-place, place, back up), with three gripper actions, and waits for the
    block's arrival."""
    from states.actions import dynamic_wait

    c, q, kinds = _cycle_context(monkeypatch)
    assert dynamic_wait(c) == "ok" and kinds == ["dynamic"]
    path = [q[k] for k in ("now", "above", "pre", "grasp", "lift", "preplace", "place",
                           "preplace")]
    moves = sum(float(np.linalg.norm(b - a)) for a, b in zip(path[:-1], path[1:]))
    expected = 1.25 * (moves + 3 * 0.8 + (53.0 - 50.0)) + 3.0
    assert c.bb.cycle_estimate_s == pytest.approx(expected)
    assert c.cycle.estimate_s == pytest.approx(expected) and c.bb.target == "cube10_dynamic"


@pytest.mark.parametrize("pose", [2.0, 3.0])  # the grasp, the lift
def test_a_dynamic_cycle_out_of_reach_ends_the_phase_saying_why(monkeypatch, pose):
    """An intercept whose grasp or lift IK cannot reach ends the dynamic phase (the strategy
    turns to nothing here) with the error as the reason; nothing is grasped."""
    from states.actions import dynamic_wait

    c, q, kinds = _cycle_context(monkeypatch, ik_fails_at=pose)
    assert dynamic_wait(c) == "stop"
    assert c.bb.stop_reason == "dynamic cycle unreachable: IKError: out of reach"
    assert not kinds and getattr(c, "cycle", None) is None


def test_recover_forgets_the_cycle():
    """After Recover (an empty hand), no cycle is left for the next state to take up."""
    from states.actions import recover

    c, failures = _recover_context(100.0, holding=False)
    c.cycle = SimpleNamespace(place=None, grasp=SimpleNamespace(name="cube4_static"))
    assert recover(c) == "rescan" and c.cycle is None and not failures


def _pregrasp_context(shift_m: float, seen: bool = True, tracked: bool = True):
    """A context for the look from the pre-grasp: a turntable block whose track predicts it
    at (0.6, 0.3) at the grasp time, and whose look's own frame, turned on to the grasp time,
    puts it shift_m [m] further along base y. The timed descent takes 0.5 s; `events` lists
    the waits and looks in order."""
    from states.actions import Cycle
    from states.strategy import GraspPlan

    events = []
    T_grasp, T_lift = np.eye(4), np.eye(4)
    T_grasp[:3, 3], T_lift[:3, 3] = (0.6, 0.3, 0.25), (0.6, 0.3, 0.41)
    g = GraspPlan("cube10_dynamic", "dynamic", np.eye(4), T_grasp, T_lift, np.zeros(7),
                  t_arrive=60.0)
    q_now = np.full(7, 0.1)
    detection = SimpleNamespace(name=g.name, t=59.1, T_base_block=np.eye(4))

    def predict(name, t):  # the track's prediction: one new frame hardly moves it
        if not tracked:
            raise KeyError(name)
        assert name == g.name and t == 60.0, (name, t)
        T = np.eye(4)
        T[:3, 3] = (0.6, 0.3, 0.225)
        return T, 0.001

    def predict_from(d, t):
        assert d is detection and t == 60.0, (d, t)
        T = np.eye(4)
        T[:3, 3] = (0.6, 0.3 + shift_m, 0.225)
        return T

    def look(deadline=None):
        events.append("look")
        return [detection] if seen else [SimpleNamespace(name="cube11_dynamic")]

    def line_duration(q, T):
        assert q is q_now and T is g.T_grasp, "the descent's line, from where the arm is"
        return 0.5

    skills = _skills(time=lambda: 59.11234, look=look, q=lambda: q_now,
                             line_duration=line_duration,
                             wait_until=lambda t, deadline: events.append(("wait", t, deadline)),
                             perception=SimpleNamespace(predict=predict,
                                                        predict_from=predict_from))
    bb = SimpleNamespace(close_looks=[], grasp=g)
    cycle = Cycle(g, np.zeros(7), 0.0)
    return SimpleNamespace(bb=bb, skills=skills, cycle=cycle, deadline=70.0), g, events


def test_a_look_from_the_pre_grasp_moves_the_turntable_grasp_with_the_track():
    """The grasp (not the lift: it was found reachable as it is) moves by the change the
    look makes to the block's predicted position at the grasp time; the cycle and the
    blackboard take the new grasp, and the look is recorded with its shift."""
    from states.actions.grasp import PREGRASP_LOOK_LEAD_S, _look_from_pregrasp

    c, g, events = _pregrasp_context(0.0081234)
    new = _look_from_pregrasp(c, g)
    # the frame is taken PREGRASP_LOOK_LEAD_S before the 0.5 s descent must start
    assert events == [("wait", 60.0 - 0.5 - PREGRASP_LOOK_LEAD_S, 70.0), "look"]
    assert new.t_arrive == 60.0 and new.name == g.name
    assert_allclose(new.T_grasp[:3, 3], (0.6, 0.3081234, 0.25), atol=1e-12)
    assert_allclose(new.T_lift, g.T_lift)
    assert_allclose(new.T_pregrasp, g.T_pregrasp)
    assert c.cycle.grasp is new and c.bb.grasp is new
    assert c.bb.close_looks == [{"block": "cube10_dynamic", "t": 59.112, "seen": True,
                                 "from": "pre-grasp", "shift_mm": 8.12}]


@pytest.mark.parametrize("seen, tracked", [(False, True), (True, False)])
def test_a_look_from_the_pre_grasp_that_sees_nothing_keeps_the_grasp(seen, tracked):
    """A look that does not show the block, or a block the tracker cannot predict, leaves
    the grasp as planned (an untracked block is not looked at)."""
    from states.actions.grasp import _look_from_pregrasp

    c, g, events = _pregrasp_context(0.008, seen=seen, tracked=tracked)
    assert _look_from_pregrasp(c, g) is g and c.cycle.grasp is g
    assert ("look" in events) is tracked
    assert c.bb.close_looks == ([{"block": "cube10_dynamic", "t": 59.112, "seen": False,
                                  "from": "pre-grasp"}] if tracked else [])


def test_a_look_from_the_pre_grasp_far_from_the_track_skips_the_intercept():
    """A change just short of PREGRASP_SHIFT_MAX is followed; one just beyond it (the look
    and the track disagree by more than the open fingers clear) raises TrackMismatch, which
    the descent turns into a skip."""
    from states.actions.grasp import PREGRASP_SHIFT_MAX, TrackMismatch, _look_from_pregrasp, descend

    c, g, _ = _pregrasp_context(PREGRASP_SHIFT_MAX - 1e-4)
    assert _look_from_pregrasp(c, g).T_grasp[1, 3] == pytest.approx(0.3 + PREGRASP_SHIFT_MAX - 1e-4)
    c, g, _ = _pregrasp_context(PREGRASP_SHIFT_MAX + 0.00049)
    with pytest.raises(TrackMismatch, match="cube10_dynamic 15 mm from its track"):
        _look_from_pregrasp(c, g)
    c, g, _ = _pregrasp_context(PREGRASP_SHIFT_MAX + 1e-4)  # the same, through the descent
    failures = []
    c.bb.fail = lambda state, reason: failures.append(reason)
    c.model = SimpleNamespace(state="Dynamic_Grasp_Descend")
    c.bb.now = 0.0
    c.strategy = SimpleNamespace(pregrasp_look=lambda bb, plan: True)
    c.skills.move_line_at = lambda *a, **k: pytest.fail("descended on a mismatched track")
    assert descend(c) == "skip"
    assert failures and "TrackMismatch" in failures[0], failures


def _close_look_context(distance=0.18, ik_ok=True, frames=None, leave_level=False,
                        line_fails=False):
    """A context for `_look_close`: a static block seen by the scan at (0.5, 0.2), its grasp
    top-down turned 30 deg; each look returns the next of `frames` (lists of detections);
    every call recorded. The clock reads 12.34567 s."""
    from states.actions import Cycle
    from states.blackboard import Detection
    from states.strategy import GraspPlan

    calls = []
    T_grasp = np.eye(4)
    T_grasp[:3, :3] = grasp.rot_z(math.radians(30.0)) @ np.diag([1.0, -1.0, -1.0])
    T_grasp[:3, 3] = (0.5, 0.2, 0.25)
    g = GraspPlan("cube4_static", "static", np.eye(4), T_grasp, np.eye(4), np.zeros(7))
    T_scan = np.eye(4)
    T_scan[:3, 3] = (0.5, 0.2, 0.225)
    scan = Detection("cube4_static", 4, "static", T_scan, 5.0, 1, 3, 1.0)
    q_view = np.full(7, 0.3)
    frames = list(frames or [])

    def close_look(bb, plan):
        calls.append(("close_look", bb, plan))
        return distance

    def grasp_from(bb, d):
        calls.append(("grasp", d, bb))
        T = T_grasp.copy()
        T[:3, 3] = d.T_base_block[:3, 3] + (0.0, 0.0, 0.025)
        return dataclasses.replace(g, T_grasp=T, T_pregrasp=T + 1.0)

    def ik(T, seed):
        calls.append(("ik", T))
        if not ik_ok:
            raise kinematics.IKError("out of reach")
        return q_view

    def move_line(T, deadline, what):
        if line_fails and what == "down to the close look":
            raise TrajectoryError("line leaves reach")
        calls.append(("line", deadline, what))

    skills = _skills(
        ik=ik, q=lambda: np.zeros(7), time=lambda: 12.34567, move_line=move_line,
        move_joints=lambda q, deadline, what: calls.append(("joints", q, deadline, what)),
        wait=lambda s, deadline: calls.append(("wait", s)),
        look=lambda deadline=None: frames.pop(0) if frames else [],
        perception=SimpleNamespace(T_ee_camera=panda.T_EE_CAMERA))
    bb = SimpleNamespace(detections={"cube4_static": scan}, close_looks=[], grasp=g)
    cycle = Cycle(g, np.zeros(7), 0.0)
    c = SimpleNamespace(bb=bb, skills=skills, cycle=cycle, leave_level=leave_level,
                        deadline=44.0, strategy=SimpleNamespace(close_look=close_look,
                                                                grasp=grasp_from))
    return c, g, calls, scan, q_view


def _seen(name: str, xyz, yaw_deg: float, t: float = 12.0):
    from states.blackboard import Detection

    T = np.eye(4)
    T[:3, :3] = grasp.rot_z(math.radians(yaw_deg))
    T[:3, 3] = xyz
    return Detection(name, 4, "static", T, t, 1, 1, 1.0)


def test_a_close_look_is_taken_straight_above_the_block_turned_as_the_grasp():
    """The strategy is asked with the blackboard and the plan; the look's pose is the camera
    `distance` straight above the scan's block, turned by the grasp's yaw, reached by a joint
    move within the deadline; the grasp is planned again from the look's frames (their mean
    position, the last frame's rotation) and recorded to the millisecond."""
    from states.actions.grasp import CLOSE_LOOK_FRAMES, _look_close
    from states.calibration import SETTLE_S, view_pose

    assert CLOSE_LOOK_FRAMES == 2
    frames = [[_seen("cube4_static", (0.504, 0.2, 0.225), 10.0, t=12.1)],
              [_seen("cube11_dynamic", (0.9, 0.0, 0.2), 0.0),
               _seen("cube4_static", (0.506, 0.198, 0.225), 12.0, t=12.2)]]
    c, g, calls, scan, q_view = _close_look_context(frames=frames)
    assert _look_close(c) is True
    assert calls[0] == ("close_look", c.bb, g)
    T_view = view_pose((0.5, 0.2, 0.225), 0.18, math.radians(30.0), 0.0, 0.0, panda.T_EE_CAMERA)
    assert calls[1][0] == "ik"
    assert_allclose(calls[1][1], T_view, atol=1e-12)
    assert calls[2] == ("joints", q_view, 44.0, "close look") and calls[3] == ("wait", SETTLE_S)
    d = calls[4][1]
    assert calls[4][0] == "grasp" and d is c.bb.detections["cube4_static"] and calls[4][2] is c.bb
    assert d.t == 12.2  # the last frame's detection, its position the mean
    assert_allclose(d.T_base_block[:3, 3], (0.505, 0.199, 0.225), atol=1e-12)
    assert_allclose(d.T_base_block[:3, :3], grasp.rot_z(math.radians(12.0)), atol=1e-12)
    assert c.bb.close_looks == [{"block": "cube4_static", "t": 12.346, "seen": True,
                                 "shift_mm": round(1000 * math.hypot(0.005, 0.001), 2)}]
    assert c.cycle.grasp is c.bb.grasp and c.cycle.grasp.T_grasp[0, 3] == pytest.approx(0.505)
    assert calls[5][0] == "ik" and calls[5][1] is c.cycle.grasp.T_pregrasp
    assert c.cycle.q_pregrasp is q_view  # the new pre-grasp's IK, seeded by the look's


@pytest.mark.parametrize("line_fails", [False, True])
def test_a_close_look_after_a_tall_tower_goes_level_then_down_or_by_a_joint_move(line_fails):
    """Leaving a tall tower's place, the hand first goes level, then down to the look in a
    straight line within the deadline; where that line cannot be planned, by a joint move."""
    from states.actions.grasp import _look_close

    c, g, calls, scan, q_view = _close_look_context(leave_level=True, line_fails=line_fails)
    assert _look_close(c) is True
    moves = [k for k in calls if k[0] in ("line", "joints")]
    assert moves[0] == ("line", 44.0, "away from the tower, level")
    if line_fails:
        assert moves[1:] == [("joints", q_view, 44.0, "close look")]
    else:
        assert moves[1:] == [("line", 44.0, "down to the close look")]


@pytest.mark.parametrize("case", ["no distance", "out of reach"])
def test_no_close_look_leaves_the_arm_and_the_plan(case):
    """With no distance from the strategy, or the look's pose out of reach, there is no look
    (False: the arm did not move) and the scan's grasp stands."""
    from states.actions.grasp import _look_close

    c, g, calls, *_ = _close_look_context(distance=None if case == "no distance" else 0.18,
                                          ik_ok=case != "out of reach")
    assert _look_close(c) is False
    assert not [k for k in calls if k[0] in ("line", "joints", "wait", "grasp")]
    assert c.cycle.grasp is g and not c.bb.close_looks


def test_a_close_look_that_sees_nothing_says_the_arm_moved():
    """A look that does not show the block keeps the grasp but reports that the arm moved
    (True): the approach then comes straight down from the look."""
    from states.actions.grasp import _look_close

    c, g, calls, *_ = _close_look_context(frames=[[], []])
    assert _look_close(c) is True and c.cycle.grasp is g
    assert c.bb.close_looks == [{"block": "cube4_static", "t": 12.346, "seen": False}]


def test_a_close_look_seen_in_one_frame_of_two_plans_from_that_frame():
    """Where only one of the look's frames shows the block, the grasp is planned from it."""
    from states.actions.grasp import _look_close

    frames = [[], [_seen("cube4_static", (0.503, 0.201, 0.225), 8.0)]]
    c, g, calls, *_ = _close_look_context(frames=frames)
    assert _look_close(c) is True and c.bb.close_looks[0]["seen"]
    assert_allclose(c.bb.detections["cube4_static"].T_base_block[:3, 3], (0.503, 0.201, 0.225))
    assert c.cycle.grasp.T_grasp[0, 3] == pytest.approx(0.503)


# -- the look at the tower after a place -------------------------------------------------
TOWER_XY = (0.5, -0.1)


def _top(name: str, level: int, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0):
    """A detection of a block standing at `level` (0: on the platform) over the column."""
    from states.blackboard import Detection

    a = Settings().arena
    T = np.eye(4)
    T[:3, 3] = (TOWER_XY[0] + dx, TOWER_XY[1] + dy,
                a.platform_height + (level + 0.5) * a.block_size + dz)
    return Detection(name, 4, "static", T, 50.0, 1, 1, 1.0)


def _tower_context(levels: int, looks=(), retreat_fails: bool = False, again_fails=False):
    """A context for Retreat after a block was released on a tower of `levels` blocks (the
    blackboard's height: `levels` blocks); each look returns the next of `looks`; moves and
    failures recorded."""
    from states.blackboard import Blackboard
    from states.strategy import GraspPlan, PlacePlan

    a = Settings().arena
    bb = Blackboard(team="blue", match_end=240.0)
    bb.tower_height = levels * a.block_size
    moves, looks = [], list(looks)

    def move_line(T, deadline, what):
        if (retreat_fails and what == "retreat") or (again_fails and "again" in what):
            raise TrajectoryError("line unreachable")
        moves.append((T, deadline, what))

    T_pre, T_place, T_back = np.eye(4), np.eye(4), np.eye(4)
    T_pre[2, 3], T_place[2, 3], T_back[2, 3] = 0.6, 0.5, 0.55
    place = PlacePlan(TOWER_XY, T_pre, T_place, T_back, np.zeros(7))
    # the cycle's grasp was another block's (Recover placed the one found in hand)
    g = GraspPlan("cube9_static", "static", np.eye(4), np.eye(4), np.eye(4), np.zeros(7))
    skills = _skills(time=lambda: 50.0, move_line=move_line,
                             look=lambda deadline=None: looks.pop(0) if looks else [])
    cycle = SimpleNamespace(grasp=g, place=place)
    c = SimpleNamespace(bb=bb, skills=skills, settings=Settings(), deadline=60.0, cycle=cycle,
                        placed=("cube4_static", "static"), leave_level=False,
                        strategy=SimpleNamespace(tower_frames=1),
                        model=SimpleNamespace(state="Static_Place_Retreat"))
    return c, moves, place


def test_the_tower_look_takes_the_new_top_block_over_the_column():
    """The look shows the block just placed on top: the height is its top face above the
    platform, the top's position is kept, the tower counts it, nothing is looked at again."""
    from states.actions import retreat

    a = Settings().arena
    c, moves, place = _tower_context(3, [[_top("cube5_static", 2),
                                          _top("cube4_static", 3, dx=0.004, dy=-0.002,
                                               dz=0.001)]])
    assert retreat(c) == "ok" and c.cycle is None and c.placed is None
    assert c.bb.tower_height == pytest.approx(4 * a.block_size + 0.001)
    assert c.bb.tower_top_xy == pytest.approx((TOWER_XY[0] + 0.004, TOWER_XY[1] - 0.002))
    assert c.bb.tower_measured is True and c.bb.stacked["static"] == 1
    assert c.bb.tower_blocks == ["cube4_static"] and not c.bb.failures
    assert [m[2] for m in moves] == ["retreat"] and moves[0][1] == 60.0


@pytest.mark.parametrize("looks, reason", [
    ([], "tower not seen after placing cube4_static: height assumed one block higher"),
    ([[_top("cube5_static", 2)]] * 3,  # the old top only, in every look: the new one unread
     "cube4_static not seen on the tower (the block below it is): height assumed one block "
     "higher"),
])
def test_a_tower_look_without_the_new_block_counts_it_one_block_higher(looks, reason):
    """Seeing nothing on the tower, or only its old top with the block just placed nowhere,
    the height is taken one block higher, unmeasured (false in the report), and the block
    counts; the hand looks again from higher (each of LOOK_AGAIN_RAISES) before deciding."""
    from states.actions import LOOK_AGAIN_RAISES, retreat

    a = Settings().arena
    c, moves, place = _tower_context(3, looks)
    assert retreat(c) == "ok"
    assert c.bb.tower_height == pytest.approx(4 * a.block_size)
    assert c.bb.beliefs()["tower_measured"] is False and c.bb.stacked["static"] == 1
    assert [f.reason for f in c.bb.failures] == [reason]
    raises = [m[0][2, 3] - place.T_retreat[2, 3] for m in moves[1:]]
    assert [m[1:] for m in moves[1:]] == [(60.0, "look at the tower again, higher")] * 2
    assert raises == pytest.approx(list(LOOK_AGAIN_RAISES))


def test_a_block_not_on_the_tower_is_not_counted_and_says_the_height_measured():
    """A look whose top is lower than before (the block fell, and the one below too) does
    not count the block; the failure gives the measured height to the millimetre; blocks off
    the tower's footprint (a block's length away in x alone) are not its top."""
    from states.actions import retreat

    a = Settings().arena
    off = _top("cube6_static", 10, dx=1.2 * a.block_size)  # higher, but beside the tower
    c, moves, place = _tower_context(11, [[_top("cube5_static", 9, dz=0.0004), off]] * 3)
    assert retreat(c) == "ok"
    assert c.bb.tower_height == pytest.approx(10 * a.block_size + 0.0004)
    assert c.bb.stacked["static"] == 0 and c.bb.tower_blocks == []
    assert c.bb.failures[-1].reason == "cube4_static not on the tower: measured height 500 mm"


def test_an_unplannable_retreat_backs_straight_up_to_the_pre_place_and_says_why():
    """When the retreat's line cannot be planned, the hand goes back up to the pre-place the
    way it came (within the deadline) and the failure names the error; the look follows."""
    from states.actions import retreat

    c, moves, place = _tower_context(3, [[_top("cube4_static", 3)]], retreat_fails=True)
    assert retreat(c) == "ok"
    assert moves[0] == (place.T_preplace, 60.0, "retreat up")
    assert [f.reason for f in c.bb.failures] == [
        "retreat unplannable, backing straight up: TrajectoryError: line unreachable"]
    assert c.bb.stacked["static"] == 1


@pytest.mark.parametrize("dz_blocks, new", [(-0.45, True), (-0.55, False), (-0.6, False),
                                            (-0.4, True)])
def test_a_new_top_is_seen_above_half_a_block_below_where_it_should_stand(dz_blocks, new):
    """The block just placed counts as seen when a block on the footprint stands higher than
    half a block below its expected centre (the old height plus half a block)."""
    from states.actions.place import _new_top_seen

    a = Settings().arena
    c, _, place = _tower_context(3)
    d = _top("cube4_static", 3, dz=dz_blocks * a.block_size)
    assert _new_top_seen(c, [d], place) is new


@pytest.mark.parametrize("dh_blocks, hidden", [(0.4, True), (-0.4, True), (0.8, False),
                                               (0.0, True)])
def test_the_old_top_hides_the_new_block_within_half_a_block_of_the_old_height(dh_blocks,
                                                                                hidden):
    """Only a top within half a block of the height before the place, with the block just
    placed nowhere in the look, stands for a block on it unseen."""
    from states.actions.place import _hidden_on_top

    a = Settings().arena
    c, _, _ = _tower_context(3)
    height = c.bb.tower_height + dh_blocks * a.block_size
    assert _hidden_on_top(c, [_top("cube5_static", 2)], height, "cube4_static") is hidden
    assert _hidden_on_top(c, [_top("cube4_static", 3)], height, "cube4_static") is False


def _release_context(width: float, holding: str | None, grasped: str = "cube10_dynamic"):
    """A context for Release: the fingers open to `width` [m] (released from 75 mm)."""
    from states.blackboard import Blackboard
    from states.strategy import GraspPlan

    bb = Blackboard(team="red", match_end=240.0)
    bb.holding = holding
    g = GraspPlan(grasped, "dynamic", np.eye(4), np.eye(4), np.eye(4), np.zeros(7))
    opened = []
    skills = _skills(time=lambda: 80.0,
                             open=lambda deadline: opened.append(deadline)
                             or SimpleNamespace(width=width),
                             released=lambda state: state.width >= 0.075)
    c = SimpleNamespace(bb=bb, skills=skills, cycle=SimpleNamespace(grasp=g), placed=None,
                        held_recoveries=2, deadline=85.0,
                        model=SimpleNamespace(state="Dynamic_Place_Release"))
    return c, opened


@pytest.mark.parametrize("holding, placed", [
    ("cube11_dynamic", "cube11_dynamic"),  # the block in hand as the blackboard has it
    (None, "cube10_dynamic"),  # else the cycle's grasp
])
def test_a_release_places_the_block_in_hand_and_clears_the_recoveries(holding, placed):
    """Open within the deadline: the block placed is the one the blackboard holds (else the
    grasped one), a dynamic one is carried off the turntable, the hand is empty and the
    held-block recoveries start again from 0."""
    from states.actions import release

    c, opened = _release_context(0.08, holding)
    assert release(c) == "ok" and opened == [85.0]
    assert c.placed == (placed, "dynamic") and c.bb.carried_off == {placed}
    assert c.bb.holding is None and c.held_recoveries == 0 and not c.bb.failures


def test_a_release_whose_fingers_stop_short_is_stuck_and_says_their_width():
    """Fingers that stop short of released are `stuck`, the width in the failure to 0.1 mm;
    the block is still in hand and nothing is placed."""
    from states.actions import release

    c, _ = _release_context(0.0537, "cube11_dynamic")
    assert release(c) == "stuck"
    assert [f.reason for f in c.bb.failures] == ["fingers did not open: 53.7 mm"]
    assert c.placed is None and c.bb.holding == "cube11_dynamic" and c.held_recoveries == 2


def test_the_lower_is_a_labelled_line_to_the_place_within_the_deadline():
    """Lower: a straight TCP line to the plan's place pose, with the cycle's deadline and
    its label (which a failure names)."""
    from states.actions import lower

    moves = []
    place = SimpleNamespace(T_place=np.eye(4) * 2)
    c = SimpleNamespace(skills=_skills(move_line=lambda T, d, what: moves.append(
        (T, d, what))), cycle=SimpleNamespace(place=place), deadline=91.0)
    assert lower(c) == "ok" and moves == [(place.T_place, 91.0, "lower")]


@pytest.mark.parametrize("held", [True, False])
def test_a_block_slipping_out_in_the_retract_fails_and_asks_for_a_new_scan(held):
    """The retract is a line to the grasp's lift pose within the deadline; a block no longer
    in hand after it is a failure naming it, the hand counts as empty and the next Scan takes
    new frames; one still held goes on."""
    from states.actions import retract
    from states.blackboard import Blackboard

    moves = []
    bb = Blackboard(team="blue", match_end=240.0)
    bb.holding, bb.rescan = "cube4_static", False
    g = SimpleNamespace(T_lift=np.eye(4) * 3)
    skills = _skills(time=lambda: 30.0, holding=lambda: held,
                             move_line=lambda T, d, what: moves.append((T, d, what)))
    c = SimpleNamespace(bb=bb, skills=skills, cycle=SimpleNamespace(grasp=g), deadline=40.0,
                        model=SimpleNamespace(state="Static_Retract"))
    assert retract(c) == ("ok" if held else "fail")
    assert moves == [(g.T_lift, 40.0, "retract")]
    if held:
        assert bb.holding == "cube4_static" and not bb.rescan and not bb.failures
    else:
        assert bb.holding is None and bb.rescan is True
        assert [f.reason for f in bb.failures] == ["cube4_static slipped out during the retract"]


@pytest.mark.parametrize("kind", ["static", "dynamic"])
def test_a_close_counts_an_attempt_at_the_block_and_a_turntable_close(kind):
    """Each close counts one more attempt at its block (on top of earlier ones); a turntable
    block's close counts one more turntable close too, a static block's does not."""
    from states.actions import close
    from states.blackboard import Blackboard

    bb = Blackboard(team="blue", match_end=240.0)
    name = f"cube4_{kind}"
    bb.attempts, bb.dynamic_attempts = {name: 1, "cube5_static": 1}, 2
    closed = []
    c = SimpleNamespace(bb=bb, cycle=SimpleNamespace(grasp=SimpleNamespace(name=name, kind=kind)),
                        skills=_skills(close=lambda deadline: closed.append(deadline)),
                        deadline=33.0)
    assert close(c) == "ok" and closed == [33.0]
    assert bb.attempts == {name: 2, "cube5_static": 1}
    assert bb.dynamic_attempts == (3 if kind == "dynamic" else 2)


def test_forgetting_a_block_needs_no_forget_in_perception():
    """A perception without `forget` (another backend's) is left alone; one with it forgets
    the block named."""
    from states.actions.grasp import _forget

    _forget(SimpleNamespace(skills=_skills(perception=SimpleNamespace())), "cube4_static")
    forgotten = []
    perception = SimpleNamespace(forget=forgotten.append)
    _forget(SimpleNamespace(skills=_skills(perception=perception)), "cube4_static")
    assert forgotten == ["cube4_static"]


@pytest.mark.parametrize("moving", [False, True])
def test_the_descent_is_a_labelled_line_within_the_deadline_timed_for_a_moving_block(moving):
    """A standing block: a straight line down to the grasp ("descend"); a moving one: the line
    timed to end at its arrival ("timed descent"); both within the cycle's deadline."""
    from states.actions import descend

    moves = []
    g = SimpleNamespace(name="cube4_static", kind="static", T_grasp=np.eye(4) * 2,
                        t_arrive=70.0 if moving else None)
    skills = _skills(
        move_line=lambda T, d, what: moves.append((T, d, what)),
        move_line_at=lambda T, t, d, what: moves.append((T, t, d, what)))
    asked = []
    c = SimpleNamespace(cycle=SimpleNamespace(grasp=g), skills=skills, deadline=75.0,
                        bb=SimpleNamespace(), strategy=SimpleNamespace(
                            pregrasp_look=lambda bb, plan: asked.append((bb, plan)) and False))
    assert descend(c) == "ok" and asked == ([(c.bb, g)] if moving else [])
    assert moves == ([(g.T_grasp, 70.0, 75.0, "timed descent")] if moving
                     else [(g.T_grasp, 75.0, "descend")])


def test_the_approach_asks_for_the_block_now_and_comes_down_from_the_close_look(monkeypatch):
    """A static block is looked up among perception's blocks as of now; after a close look
    the hand comes straight down from it to the pre-grasp, within the deadline."""
    from states.actions import grasp

    asked, moves = [], []
    g = SimpleNamespace(name="cube4_static", kind="static", T_pregrasp=np.eye(4) * 2)
    perception = SimpleNamespace(blocks=lambda t: asked.append(t) or {"cube4_static": None})
    skills = _skills(time=lambda: 21.5, perception=perception,
                             open=lambda deadline: None,
                             move_line=lambda T, d, what: moves.append((T, d, what)))
    c = SimpleNamespace(bb=SimpleNamespace(), cycle=SimpleNamespace(grasp=g), skills=skills,
                        deadline=30.0)
    monkeypatch.setattr(grasp, "_look_close", lambda c_: True)
    assert grasp.approach(c) == "ok" and asked == [21.5]
    assert moves == [(g.T_pregrasp, 30.0, "approach from the close look")]


def _verify_context(width: float, held: bool, attempts: dict, max_attempts: int = 1):
    from states.blackboard import Blackboard

    bb = Blackboard(team="blue", match_end=240.0)
    bb.attempts, bb.rescan = dict(attempts), False
    states, moves = [], []
    state = SimpleNamespace(width=width)
    g = SimpleNamespace(name="cube4_static", kind="static", T_pregrasp=np.eye(4) * 2,
                        T_lift=np.eye(4) * 3)
    skills = _skills(
        time=lambda: 22.0, robot=SimpleNamespace(gripper_state=lambda: state),
        holding=lambda s: states.append(s) or held, open=lambda deadline: None,
        tol=SimpleNamespace(grasp_width_min=0.04447, grasp_width_max=0.07048),
        perception=SimpleNamespace(), move_line=lambda T, d, what: moves.append((T, d, what)))
    settings = SimpleNamespace(strategy=SimpleNamespace(max_grasp_attempts=max_attempts))
    c = SimpleNamespace(bb=bb, skills=skills, cycle=SimpleNamespace(grasp=g), deadline=28.0,
                        settings=settings, model=SimpleNamespace(state="Static_Grasp_Verify"))
    return c, state, states, moves


def test_the_grasp_check_reads_the_fingers_state_once_and_a_miss_says_the_widths():
    """The check judges the gripper state it read (not a fresh one); a miss names the finger
    width to 0.1 mm and the widths a block reads as, to the mm, and goes back to the
    pre-grasp; a held block is the blackboard's."""
    from states.actions import verify

    c, state, states, moves = _verify_context(0.07994, held=False, attempts={"cube4_static": 1},
                                              max_attempts=2)
    assert verify(c) == "missed" and states == [state]
    assert [f.reason for f in c.bb.failures] == [
        "grasp of cube4_static missed: fingers at 79.9 mm (a block reads 44-70 mm)"]
    assert moves == [(c.cycle.grasp.T_pregrasp, 28.0, "back to pre-grasp")]
    assert c.bb.rescan is True and c.bb.skipped == set()

    c, state, states, _ = _verify_context(0.05, held=True, attempts={"cube4_static": 1})
    assert verify(c) == "held" and states == [state] and c.bb.holding == "cube4_static"


def test_a_miss_skips_a_static_block_only_at_its_attempt_limit():
    """A missed static block is skipped once its attempts reach the limit; one not counted
    yet (no close recorded) is not."""
    from states.actions import verify

    c, *_ = _verify_context(0.0, held=False, attempts={"cube4_static": 1}, max_attempts=1)
    assert verify(c) == "missed" and c.bb.skipped == {"cube4_static"}
    c, *_ = _verify_context(0.0, held=False, attempts={}, max_attempts=1)
    assert verify(c) == "missed" and c.bb.skipped == set()


@pytest.mark.parametrize("leave_level", [False, True])
def test_an_approach_without_a_close_look_is_a_joint_move_after_leaving_the_tower(
        monkeypatch, leave_level):
    """With no close look the approach is one labelled joint move to the pre-grasp's IK
    (seeded by the cycle's) within the deadline; after a tall tower's place the hand first
    leaves level toward that pre-grasp, once: the level move is spent."""
    from states import actions

    moves = []
    g = SimpleNamespace(name="cube10_dynamic", kind="dynamic", T_pregrasp=np.eye(4))
    g.T_pregrasp[:3, 3] = (0.4, 0.3, 0.35)
    q_seed, q_pre = np.full(7, 0.1), np.full(7, 0.2)
    skills = _skills(
        time=lambda: 21.5, open=lambda deadline: None, q=lambda: np.zeros(7),
        ik=lambda T, seed: q_pre if T is g.T_pregrasp and seed is q_seed else pytest.fail(),
        move_line=lambda T, d, what: moves.append(("line", T[:3, 3].round(3).tolist(), d,
                                                   what)),
        move_joints=lambda q, d, what: moves.append(("joints", q, d, what)))
    c = SimpleNamespace(bb=SimpleNamespace(), skills=skills, deadline=30.0,
                        cycle=SimpleNamespace(grasp=g, q_pregrasp=q_seed),
                        leave_level=leave_level)
    assert actions.approach(c) == "ok" and c.leave_level is False
    here_z = round(float(kinematics.forward(np.zeros(7))[2, 3]), 3)  # the hand stays this high
    level = [("line", [0.4, 0.3, max(0.35, here_z)], 30.0, "away from the tower, level")
             ] if leave_level else []
    assert moves == level + [("joints", q_pre, 30.0, "approach")]


def _scan_context(stop="", dynamic_first=False, go_dynamic=False, targets=(), ik_fails=(),
                  rescan=True, match_end=240.0, scan_retries=0, scans=None):
    """A context for Scan: the strategy's stop reason, turn and targets (in order); IK fails
    for the grasps of the blocks named in `ik_fails`; joint moves 1 s each, grippers 0.5 s;
    the scan sees cube4 and cube5 (cube6 was known before and is gone), or the `scans`'
    names in turn (one list per scan)."""
    from states.blackboard import Blackboard, Detection
    from states.strategy import GraspPlan, PlacePlan

    def det(name):
        return Detection(name, 4, "static", np.eye(4), 10.0, 1, 1, 1.0)

    bb = Blackboard(team="blue", match_end=match_end)
    bb.rescan, bb.detections = rescan, {"cube6_static": det("cube6_static")}
    calls, targets = [], list(targets)
    pose = np.eye(4)
    plans = {n: GraspPlan(n, "static", pose * 2, pose * 3, pose * 4, np.zeros(7))
             for n in ("cube4_static", "cube5_static")}

    def ik(T, seed):
        name = next((n for n, p in plans.items() if T is p.T_pregrasp), None)
        if name in ik_fails:
            raise kinematics.IKError("out of reach")
        return np.zeros(7)

    def asked(value):  # the strategy's answer, once it is asked about this blackboard
        return lambda bb_: value if bb_ is bb else pytest.fail("asked about another board")

    strategy = SimpleNamespace(
        should_stop=asked(stop), dynamic_first=asked(dynamic_first),
        go_dynamic=asked(go_dynamic), scan_poses=lambda: [np.zeros(7)], scan_frames=2,
        scan_retries=scan_retries,
        choose_target=lambda bb_: next((t for t in targets if t not in bb_.skipped), None),
        grasp=lambda bb_, d: plans[d.name] if bb_ is bb else pytest.fail("another board"),
        cycle_margin=1.0, cycle_margin_s=2.0,
        place=lambda bb_, kind: calls.append(("place", kind))
        or PlacePlan((0.5, 0.1), pose * 5, pose * 6, pose * 7, np.zeros(7)))
    skills = _skills(
        time=lambda: 30.0, q=lambda: np.zeros(7), ik=ik, joint_duration=lambda a, b: 1.0,
        gripper_duration=lambda: 0.5,
        scan=lambda poses, frames, deadline: calls.append(("scan", len(poses), frames,
                                                           deadline))
        or {n: det(n) for n in (scans.pop(0) if scans else ("cube4_static", "cube5_static"))})
    c = SimpleNamespace(bb=bb, strategy=strategy, skills=skills, deadline=50.0, cycle=None,
                        leave_level=False, model=SimpleNamespace(state="Static_Scan"))
    return c, calls, plans


def test_scan_stops_when_the_strategy_says_so_and_turns_when_it_plays_the_turntable_first():
    """The strategy's stop reason ends the match at Scan, before any look; a strategy that
    plays the turntable first turns to it."""
    from states.actions import scan

    c, calls, _ = _scan_context(stop="the tower has 12 blocks")
    assert scan(c) == "stop" and c.bb.stop_reason == "the tower has 12 blocks" and not calls
    c, calls, _ = _scan_context(dynamic_first=True, go_dynamic=True)
    assert scan(c) == "cleared" and not calls and c.bb.stop_reason == ""


def test_scan_looks_anew_names_the_blocks_gone_and_plans_a_cycle_on_the_target():
    """A rescan looks from the strategy's poses (its frames, the deadline), says which known
    static block went missing, and plans the cycle on the first reachable target: a block
    out of reach is skipped with the error; the cycle's estimate is the joint moves (pre-grasp,
    grasp, lift, pre-place, place, pre-place: 6 s) and three gripper actions with margins."""
    from states.actions import scan

    c, calls, plans = _scan_context(targets=["cube5_static", "cube4_static"],
                                    ik_fails={"cube5_static"})
    assert scan(c) == "found"
    assert calls == [("scan", 1, 2, 50.0), ("place", "static")]  # the cycle's place: static
    assert c.bb.rescan is False and c.bb.now == 30.0
    assert [f.reason for f in c.bb.failures] == [
        "cube6_static went missing", "cube5_static skipped: IKError: out of reach"]
    assert c.bb.skipped == {"cube5_static"}
    estimate = 1.0 * (6 * 1.0 + 3 * 0.5) + 2.0
    assert c.bb.target == "cube4_static" and c.bb.grasp is plans["cube4_static"]
    assert c.cycle.grasp is plans["cube4_static"] and c.cycle.estimate_s == estimate
    assert c.bb.cycle_estimate_s == estimate


@pytest.mark.parametrize("go_dynamic, outcome", [(True, "cleared"), (False, "stop")])
def test_scan_with_no_target_left_turns_to_the_turntable_or_stops(go_dynamic, outcome):
    """No static block left to take: the turntable's turn, or the match ends saying so."""
    from states.actions import scan

    c, calls, _ = _scan_context(go_dynamic=go_dynamic, rescan=False)
    c.bb.detections = {"cube4_static": c.bb.detections["cube6_static"]}
    assert scan(c) == outcome and not calls
    assert c.bb.stop_reason == ("" if go_dynamic else "no static block left")


def test_scan_looks_again_while_one_of_the_four_static_blocks_is_unaccounted_for():
    """A scan that leaves one of the team's four static blocks neither seen, on the tower nor
    given up scans again (saying how many it saw), up to the strategy's retries; a dynamic
    block on the tower is not one of the four."""
    from states.actions import scan

    c, calls, _ = _scan_context(targets=["cube4_static"], scan_retries=2)
    c.bb.tower_blocks, c.bb.skipped = ["cube9_dynamic"], {"cube7_static"}
    assert scan(c) == "found"
    assert [x for x in calls if x[0] == "scan"] == [("scan", 1, 2, 50.0)] * 3
    assert [f.reason for f in c.bb.failures][:2] == [
        "scanning again: 3 of the 4 static blocks seen"] * 2
    # seen again: the retries end as soon as all four are accounted for
    c, calls, _ = _scan_context(targets=["cube4_static"], scan_retries=2,
                                scans=[["cube4_static"], ["cube4_static", "cube5_static"]])
    c.bb.tower_blocks, c.bb.skipped = ["cube6_static"], {"cube7_static"}
    assert scan(c) == "found"
    assert [x for x in calls if x[0] == "scan"] == [("scan", 1, 2, 50.0)] * 2
    assert [f.reason for f in c.bb.failures] == ["scanning again: 3 of the 4 static blocks seen"]
    assert set(c.bb.detections) == {"cube4_static", "cube5_static"}
    # all four at once: one scan; a strategy without retries scans once whatever it saw
    c, calls, _ = _scan_context(targets=["cube4_static"], scan_retries=2)
    c.bb.tower_blocks, c.bb.skipped = ["cube6_static"], {"cube7_static"}
    assert scan(c) == "found" and [x[0] for x in calls].count("scan") == 1
    c, calls, _ = _scan_context(targets=["cube4_static"], scan_retries=0)
    assert scan(c) == "found" and [x[0] for x in calls].count("scan") == 1


def test_scan_stops_when_the_cycle_does_not_fit_in_the_match():
    """A cycle that does not fit in the time left ends the match with the reason."""
    from states.actions import scan

    c, _, _ = _scan_context(targets=["cube4_static"], match_end=35.0)
    assert scan(c) == "stop" and c.cycle is None
    assert c.bb.stop_reason == "no time for a cycle on cube4_static: needs 9.5 s, 5.0 s left"


def test_a_higher_look_out_of_reach_still_measures_the_tower():
    """When the look again from higher cannot be planned, the tower is measured from what
    was seen (here nothing: one block higher, unmeasured)."""
    from states.actions import retreat

    a = Settings().arena
    c, moves, _ = _tower_context(3, [], again_fails=True)
    assert retreat(c) == "ok" and [m[2] for m in moves] == ["retreat"]
    assert c.bb.tower_height == pytest.approx(4 * a.block_size)
    assert c.bb.tower_blocks == ["cube4_static"] and c.cycle is None


def test_a_rescan_after_a_tall_tower_leaves_level_toward_the_first_scan_pose():
    """After a place that rose to its pre-place height, the rescan's hand first goes level
    toward the first scan pose (its FK), within the deadline."""
    from states.actions import scan

    c, calls, _ = _scan_context(targets=["cube4_static"])
    lines = []
    c.leave_level = True
    c.skills.move_line = lambda T, d, what: lines.append((T[:2, 3].round(4).tolist(), d, what))
    assert scan(c) == "found" and c.leave_level is False
    xy = kinematics.forward(np.zeros(7))[:2, 3].round(4).tolist()
    assert lines == [(xy, 50.0, "away from the tower, level")]


def test_the_transit_is_a_labelled_joint_move_to_the_pre_place_within_the_deadline():
    """Transit asks the strategy for the place of the block in hand's kind and makes one
    labelled joint move to its pre-place's IK (seeded by the plan's), within the deadline."""
    from states.actions import transit
    from states.strategy import PlacePlan

    moves, kinds = [], []
    place = PlacePlan((0.5, 0.1), np.eye(4) * 5, np.eye(4) * 6, np.eye(4) * 7, np.full(7, 0.1))
    q_pre = np.full(7, 0.2)
    g = SimpleNamespace(name="cube4_static", kind="static")
    skills = _skills(
        ik=lambda T, seed: q_pre if T is place.T_preplace and seed is place.q_seed
        else pytest.fail(), move_joints=lambda q, d, what: moves.append((q, d, what)))
    c = SimpleNamespace(bb=SimpleNamespace(), skills=skills, deadline=66.0,
                        cycle=SimpleNamespace(grasp=g, place=None),
                        strategy=SimpleNamespace(place=lambda bb, kind: kinds.append(kind)
                                                 or place))
    assert transit(c) == "ok" and kinds == ["static"] and c.cycle.place is place
    assert moves == [(q_pre, 66.0, "transit")]
