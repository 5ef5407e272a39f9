"""Faults (issue 33): the settings' parser, each injection in the simulated world and at our
robot's calls, what the skills notice (over the scripted FakeRobot of test_skills), the report's
`faults` section and the fault table's arithmetic; one slow real match."""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet as pb
import pytest

from app.backends.sim import SimRobot, SimWorld, layout
from app.backends.sim.faults import FaultInjector
from app.backends.sim.robot import STOPPED
from app.commands import fault_table
from app.match.faults import fault_report
from motion import panda
from motion.trajectory import plan_joint, Limits
from settings import SettingsError, load_settings
from settings.faults import FaultError, parse
from states.robot import CameraUnavailable, ExecResult
from states.skills import CAMERA_NOTICE_S, CameraStale, SkillError, stale_reason
from tests.test_skills import FakeRobot, FakeWorld, block_pose, make_skills
from tests.sim_set_up import set_arm


# -- the settings ------------------------------------------------------------------------------

def test_parse_round_trips_every_form():
    for text in ("camera_freeze@20:10", "camera_freeze@20:10:restamp", "camera_blackout@5:2.5",
                 "turntable_stall@45:10", "tower_bump@60", "block_nudge@22:0.05",
                 "grasp_slip@3", "arm_stop@30:5", "compute_stall@30:5"):
        f = parse(text)
        assert f.spec() == text and parse(f.spec()) == f
    assert parse("camera_freeze@20:10:restamp").restamp
    assert parse("grasp_slip@3").n == 3 and parse("grasp_slip@3").t is None


@pytest.mark.parametrize("text, says", [
    ("tower_bmp@60", "unknown fault 'tower_bmp'"),
    ("tower_bump", "give the time after '@'"),
    ("grasp_slip@0", "grasp count N >= 1"),
    ("arm_stop@-1:5", "time 0 <="),
    ("arm_stop@30", "arm_stop takes arm_stop@T:SECONDS"),
    ("block_nudge@30:0.5", "distance must be a number in (0, 0.15]"),
    ("camera_freeze@3:2:later", "may only be 'restamp'"),
])
def test_bad_faults_name_the_problem_and_the_forms(text, says):
    with pytest.raises(FaultError, match="^fault .*") as err:
        parse(text)
    assert says in str(err.value) and "\n" not in str(err.value)


def test_settings_take_faults_from_cli_and_reject_bad_ones_in_one_line():
    s = load_settings(cli={"fault": ["tower_bump@60.0", "arm_stop@30:5"]})
    assert s.faults == ["tower_bump@60", "arm_stop@30:5"]  # canonical text
    with pytest.raises(SettingsError) as err:
        load_settings(cli={"fault": ["tower_bump@x"]})
    assert str(err.value).startswith("settings: faults: fault 'tower_bump@x'")
    assert "(from --fault)" in str(err.value)


# -- the skills' side: stale frames, protective stops ---------------------------------------------

class FrozenRobot(FakeRobot):
    """FakeRobot whose camera gives its last frame again (same stamp, or `restamp`: new stamp,
    old pixels) or no frame, from `t_from` to `t_to` [s]."""

    def __init__(self, world, mode: str, t_from: float, t_to: float, **kw):
        super().__init__(world, **kw)
        self.mode, self.t_from, self.t_to = mode, t_from, t_to
        self.last = None

    def camera(self):
        if self.t_from <= self.t < self.t_to and (self.last is not None
                                                  or self.mode == "blackout"):
            self.frames += 1
            if self.mode == "blackout":
                self.t += 0.1
                raise CameraUnavailable("no camera frame within 0.1 s")
            if self.mode == "freeze":
                return self.last
            from motion import kinematics  # the pose of now, under the old pixels

            return dataclasses.replace(self.last, t=self.t, T_base_camera=kinematics.forward(
                self.q) @ panda.T_EE_CAMERA)
        self.last = super().camera()
        return self.last


@pytest.mark.parametrize("mode", ["freeze", "restamp", "blackout"])
def test_a_frozen_camera_is_noticed_waited_out_and_never_reaches_perception(mode):
    world = FakeWorld({"cube0_static": block_pose(0.55, 0.17)})
    skills, _, perception = make_skills(world, q0=panda.Q_NEUTRAL)
    robot = FrozenRobot(world, mode, 0.1, 2.0, q0=panda.Q_NEUTRAL)
    skills.robot = robot
    skills.look()  # a fresh frame at t = 0
    skills.move_joints(np.array(panda.Q_NEUTRAL) + 0.05, 100.0)  # the camera moves
    t_look = robot.t
    assert 0.1 < t_look < 1.0
    updates = perception.updates
    skills.look(deadline=10.0)  # waits the freeze out
    assert robot.t >= 2.0 and perception.updates == updates + 1  # only the fresh frame
    camera = [n for n in skills.notices if n["what"] == "camera"]
    assert [n["recovered"] for n in camera] == [False, True]
    assert camera[0]["t"] - t_look <= CAMERA_NOTICE_S + 0.11  # noticed within a quarter second
    assert camera[1]["t"] >= 2.0


def test_a_look_that_cannot_wait_raises_camera_stale():
    world = FakeWorld({})
    skills, _, perception = make_skills(world, q0=panda.Q_NEUTRAL)
    robot = FrozenRobot(world, "freeze", 0.5, 30.0, q0=panda.Q_NEUTRAL)
    skills.robot = robot
    skills.look()
    robot.t = 1.0
    with pytest.raises(CameraStale):
        skills.look(deadline=2.0)
    assert robot.t <= 2.0 + 1e-9 and perception.updates == 1


def test_stale_reason_rules():
    image = np.zeros((4, 4, 3), np.uint8)
    T = np.eye(4)
    frame = dataclasses.replace(
        make_frame(image, T, 1.0))
    last = (1.0, None, T, False)
    assert stale_reason(frame, last) == "the same stamp again"
    digest = _digest_of(image)
    moved = T.copy()
    moved[0, 3] += 0.01
    assert stale_reason(make_frame(image, moved, 2.0), (1.0, digest, T, False)) is not None
    assert stale_reason(make_frame(image, T, 2.0), (1.0, digest, T, False)) is None  # a still
    #   camera over a still scene may see the same pixels
    assert stale_reason(make_frame(image, T, 2.0), (1.0, digest, T, True)) is not None
    other = image.copy()
    other[0, 0, 0] = 1
    assert stale_reason(make_frame(other, moved, 2.0), (1.0, digest, T, True)) is None
    assert stale_reason(frame, None) is None


def make_frame(image, T, t):
    from states.robot import CameraFrame

    return CameraFrame(image, np.eye(3), T, t)


def _digest_of(image):
    from states.skills import _digest

    return _digest(image)


class StoppingRobot(FakeRobot):
    """FakeRobot under a protective stop: its motions return STOPPED and enable() refuses until
    `until` [s]."""

    def __init__(self, world, until: float, **kw):
        super().__init__(world, **kw)
        self.until = until
        self.enables = 0

    def execute(self, trajectory, deadline=None, stop_on_contact=False):
        if self.t < self.until or self.enables == 0:
            return ExecResult(False, STOPPED, self.t, self.q.copy())
        return super().execute(trajectory, deadline, stop_on_contact)

    def enable(self):
        self.enables += 1
        return self.t >= self.until


def test_a_protective_stop_is_noticed_and_re_enabled_when_it_can_be():
    world = FakeWorld({})
    skills, _, _ = make_skills(world, q0=panda.Q_NEUTRAL)
    robot = StoppingRobot(world, 2.0, q0=panda.Q_NEUTRAL)
    skills.robot = robot
    goal = np.array(panda.Q_NEUTRAL) + 0.1
    with pytest.raises(SkillError, match=STOPPED):
        skills.move_joints(goal, deadline=10.0)
    assert robot.t >= 2.0 and robot.enables >= 2  # refused while the stop lasted
    assert [(n["what"], n["recovered"]) for n in skills.notices] == [("arm", False),
                                                                      ("arm", True)]
    skills.move_joints(goal, deadline=20.0)  # enabled: the motion runs
    assert np.allclose(robot.q, goal)


def test_a_stop_past_the_deadline_is_not_re_enabled():
    world = FakeWorld({})
    skills, _, _ = make_skills(world, q0=panda.Q_NEUTRAL)
    robot = StoppingRobot(world, 50.0, q0=panda.Q_NEUTRAL)
    skills.robot = robot
    with pytest.raises(SkillError):
        skills.move_joints(np.array(panda.Q_NEUTRAL) + 0.1, deadline=3.0)
    assert robot.t <= 3.0 and not any(n["recovered"] for n in skills.notices)


# -- the report's section and the table ---------------------------------------------------------

def test_fault_report_matches_injections_with_notices():
    transitions = [{"t": 10.0, "source": "Static_Place_Release", "dest": "Static_Place_Retreat",
                    "trigger": "ok"},
                   {"t": 21.0, "source": "Static_Scan", "dest": "Static_Grasp", "trigger": "found"},
                   {"t": 30.0, "source": "Static_Place_Release", "dest": "Static_Place_Retreat",
                    "trigger": "ok"}]
    notices = [{"t": 5.0, "what": "camera", "detail": "old", "recovered": False},
               {"t": 20.5, "what": "camera", "detail": "the same stamp again", "recovered": False},
               {"t": 25.0, "what": "camera", "detail": "fresh frames again", "recovered": True},
               {"t": 29.0, "what": "grasp", "detail": "slipped", "recovered": False}]
    injected = [
        {"name": "camera_freeze", "spec": "camera_freeze@20:5", "injected_t": 20.0, "ends_t": 25.0},
        {"name": "grasp_slip", "spec": "grasp_slip@2", "injected_t": 28.9, "block": "cube1_static"},
        {"name": "tower_bump", "spec": "tower_bump@8", "injected_t": 8.0, "block": "cube0_static"},
        {"name": "arm_stop", "spec": "arm_stop@99:5", "injected_t": None},
    ]
    out = fault_report(injected, notices, transitions, {"cube1_static"})
    cam, slip, bump, stop = out
    assert (cam["noticed_t"], cam["notice_latency_s"], cam["back_to_work_t"]) == (20.5, 0.5, 25.0)
    assert cam["action"].startswith("Static_Scan -> Static_Grasp")
    assert cam["cost"] == {"seconds": 5.0, "block_lost": None}
    assert slip["noticed_by"] == "slipped" and slip["back_to_work_t"] == 30.0
    assert slip["cost"]["block_lost"] is False  # it is on the tower at the end
    assert bump["noticed_t"] is None and bump["back_to_work_t"] == 10.0
    assert bump["cost"]["block_lost"] is True
    assert stop["skipped"] and stop["noticed_t"] is None


def test_fault_table_counts_loss_against_the_same_team_and_seed():
    def row(name, team, seed, score, **kw):
        return {"fault_row": name, "team": team, "seed": seed, "score": score, "error": None,
                "safety": {"violations": kw.pop("violations", 0)}, "elapsed_s": 130.0, **kw}

    applied = {"injected_t": 20.0, "noticed_t": 20.5, "notice_latency_s": 0.5,
               "first_request_t": 20.4, "cost": {"block_lost": True}}
    runs = [row("none", "blue", 0, 68000), row("none", "red", 0, 60000),
            row("x", "blue", 0, 56500, faults=[applied], recoveries=2),
            row("x", "red", 0, 60000, faults=[{"injected_t": None, "skipped": "never"}],
                violations=1),
            {"fault_row": "x", "team": "blue", "seed": 1, "score": 0, "safety": None,
             "error": "TimeoutError: no match finished within 1260 s", "elapsed_s": None}]
    settings = load_settings()
    base, x = fault_table.summarize(runs, ["x"], settings)
    assert base["lost_mean"] == 0 and base["matches"] == 2
    assert x["matches"] == 3 and x["lost_mean"] == 11500 / 2 and x["lost_max"] == 11500
    assert (x["applied"], x["skipped"], x["noticed"]) == (1, 1, 1)
    assert x["notice_from_request_s_max"] == pytest.approx(0.1)
    assert (x["blocks_lost"], x["hangs"], x["crashes"], x["violations"]) == (1, 1, 0, 1)
    assert x["recoveries_mean"] == 1.0
    assert "x" in fault_table.table({"rows": [base, x], "runs": runs, "wall_s": 10.0})


# -- the simulator's side ---------------------------------------------------------------------

@pytest.fixture
def world():
    with SimWorld(load_settings(cli={"team": "blue", "seed": 1, "opponent": "absent"}),
                  opponent=False) as w:
        yield w


def _stack(world, n: int) -> list[str]:
    cx, cy = layout.goal_platform_xy(world.arena, "blue")
    names = [b for b in world.blocks if b.endswith("_dynamic")][:n]
    for k, name in enumerate(names):
        T = np.eye(4)
        T[:3, 3] = (cx, cy, world.goal_top["blue"] + 0.025 + 0.05 * k)
        world.place_block(name, T)
    world.step(240)
    return names


def _injector(world, *faults):
    t0 = world.t
    return FaultInjector(world, "blue", list(faults), 1, lambda: world.t - t0)


def test_tower_bump_pushes_the_top_block_off_and_leaves_the_rest(world):
    names = _stack(world, 3)
    before = {n: world.block_pose(n)[:3, 3].copy() for n in names}
    inj = _injector(world, "tower_bump@0.1")
    world.step(480)
    assert inj.records[0]["block"] == names[-1] and inj.records[0]["level"] == 3
    top = world.block_pose(names[-1])[:3, 3]
    assert top[2] < 0.05  # on the table
    for n in names[:-1]:
        assert np.linalg.norm(world.block_pose(n)[:3, 3] - before[n]) < 0.002


def test_tower_bump_without_a_tower_is_skipped(world):
    inj = _injector(world, "tower_bump@0.05")
    world.step(30)
    assert inj.records[0]["skipped"] == "no tower to bump"


def test_block_nudge_moves_one_static_block_by_the_distance_on_the_platform(world):
    ours = [b for b in world.blocks if b.endswith("_static")
            and world.blocks[b].block in range(0, 4)]
    before = {n: world.block_pose(n)[:3, 3].copy() for n in ours}
    inj = _injector(world, "block_nudge@0.05:0.04")
    world.step(120)
    rec = inj.records[0]
    moved = {n: float(np.linalg.norm(world.block_pose(n)[:2, 3] - before[n][:2])) for n in ours}
    assert rec["block"] in ours and moved[rec["block"]] == pytest.approx(rec["moved_m"], abs=2e-3)
    assert rec["moved_m"] > 0.0
    assert all(m < 1e-3 for n, m in moved.items() if n != rec["block"])
    cx, cy = layout.static_platform_xy(world.arena, "blue")
    x, y, z = world.block_pose(rec["block"])[:3, 3]
    assert abs(x - cx) < 0.1 and abs(y - cy) < 0.1 and z == pytest.approx(0.225, abs=0.005)


def test_turntable_stall_holds_the_disk_then_it_turns_again(world):
    inj = _injector(world, "turntable_stall@0.1:1")
    world.step(60)  # 0.25 s: stalled since 0.1 s
    a0 = world.turntable_angle()
    world.step(120)
    assert abs(world.turntable_angle() - a0) < 1e-3  # held (0.5 s at speed: 26 mrad)
    world.step(480)  # past its end
    a1 = world.turntable_angle()
    world.step(240)
    assert world.turntable_angle() - a1 > 0.04  # turning at about 0.05 rad/s again
    assert inj.records[0]["ends_t"] == pytest.approx(1.1)


@pytest.fixture
def robot(world):
    sim = SimRobot(world)
    set_arm(world, "blue", panda.Q_NEUTRAL)
    return sim


def _attach(robot, *faults):
    inj = FaultInjector(robot.world, "blue", list(faults), 1, robot._now)
    robot.faults = inj
    return inj


def test_camera_faults_at_the_robot(robot):
    _attach(robot, "camera_freeze@0.2:0.3", "camera_blackout@1:0.3")
    first = robot.camera()
    robot.wait(0.25)
    frozen = robot.camera()
    assert frozen is first  # the same frame, stamp and all
    robot.wait(0.5)  # t about 0.75: the freeze is over
    fresh = robot.camera()
    assert fresh.t > first.t
    robot.wait(0.3)  # t about 1.05: dark
    t = robot.time()
    with pytest.raises(CameraUnavailable):
        robot.camera()
    assert robot.time() - t == pytest.approx(0.1, abs=0.01)  # the camera's timeout passed


def test_camera_freeze_restamped_gives_old_pixels_under_a_new_stamp(robot):
    _attach(robot, "camera_freeze@0.1:1:restamp")
    first = robot.camera()
    robot.wait(0.3)
    again = robot.camera()
    assert again.t > first.t and again.image is first.image


def test_arm_stop_holds_the_arm_until_enabled_after_its_seconds(robot):
    inj = _attach(robot, "arm_stop@0.2:0.5")
    q0 = robot.joint_state().q
    goal = q0 + np.array([0.3, 0, 0, 0, 0, 0, 0])
    traj = plan_joint(q0, goal, Limits.scaled(0.5, 0.5, 0.5), 1e-3)
    result = robot.execute(traj)
    assert not result.ok and result.reason == STOPPED
    assert result.t == pytest.approx(0.2, abs=0.01)
    assert not robot.enable()  # the stop's cause lasts 0.5 s
    robot.wait(0.6)
    assert robot.enable() and inj.records[0]["enabled_t"] >= 0.7 - 1e-6
    q = robot.joint_state().q
    assert robot.execute(plan_joint(q, goal, Limits.scaled(0.5, 0.5, 0.5), 1e-3)).ok


def test_compute_stall_charges_its_seconds_once(robot):
    _attach(robot, "compute_stall@0.1:2")
    robot.wait(0.2)
    t = robot.time()
    assert t >= 2.2 - 1e-6  # the call after 0.1 s paid 2 s
    assert robot.time() - t < 0.5


def test_grasp_slip_counts_grasps_and_lets_go_at_the_lift(world, robot):
    inj = _attach(robot, "grasp_slip@1")
    inj.on_grasp()
    assert inj._slip == 0  # armed for the next motion
    inj.on_motion(0.2, robot)  # nothing in the fingers: recorded as skipped
    assert inj.records[0]["skipped"] == "nothing held at the lift"


# -- one real match ----------------------------------------------------------------------------

@pytest.mark.slow
def test_a_match_with_a_slipping_grasp_notices_it_and_goes_on(tmp_path):
    from app.match import play

    settings = load_settings(cli={"team": "red", "seed": 2, "duration": 60,
                                  "fault": ["grasp_slip@1"]})
    report = play(settings)
    (fault,) = report["faults"]
    assert fault["block"].endswith("_static") and fault["noticed_by"].endswith(
        "slipped out during the retract")
    assert fault["notice_latency_s"] < 1.0 and fault["back_to_work_t"] is not None
    assert report["safety"]["violations"] == 0
    assert report["stacked"]["static"] >= 2  # it went on stacking
    assert pb is not None


# -- the controller's answers to the nudge and the stall -------------------------------------------

def _detection(name, T):
    from states.blackboard import Detection

    return Detection(name, int(name[4:].split("_")[0]), "static", T, 0.0, 1, 1, 1.0)


@pytest.mark.parametrize("axis", [0, 1])
def test_a_static_grasp_turns_its_fingers_away_from_a_close_neighbour(axis):
    """A neighbour 70 mm off along either face axis: the open fingers (along TCP y) end up
    across the line to it, never pointing at it, and the grasp keeps its clearance."""
    from states.blackboard import Blackboard
    from states.strategies import get_strategy
    from states.strategies.tower import NEIGHBOUR_CLEARANCE

    settings = load_settings()
    st = get_strategy("tower")(settings)
    bb = Blackboard(team="blue", match_end=240.0)
    T = block_pose(0.55, 0.17)
    N = T.copy()
    N[axis, 3] += 0.07
    bb.detections = {"cube0_static": _detection("cube0_static", T),
                     "cube1_static": _detection("cube1_static", N)}
    g = st.grasp(bb, bb.detections["cube0_static"])
    toward = np.eye(3)[axis]
    assert abs(g.T_grasp[:3, 1] @ toward) < 0.1  # the finger axis is across the neighbour
    heights = (settings.offsets.pregrasp_height, settings.offsets.retract_height)
    assert st.clears(g.T_grasp, [N], heights)
    assert NEIGHBOUR_CLEARANCE > 0
    alone = st.grasp(Blackboard(team="blue", match_end=240.0), bb.detections["cube0_static"])
    assert np.allclose(alone.T_grasp, st.top_down(T[:3, 3] - [0, 0, settings.offsets.grasp_depth]))


def test_the_recent_speed_shows_a_stall_the_full_fit_lags_behind():
    from app.perception.turntable import TurntableTracker

    tr = TurntableTracker((0.0, 0.0), omega_prior=0.0523, window_s=12.0)
    for k in range(130):  # 10 s turning at 0.05 rad/s, then 3 s held still
        t = 0.1 * k
        a = 0.05 * min(t, 10.0)
        T = np.eye(4)
        T[:3, 3] = (0.3 * np.cos(a), 0.3 * np.sin(a), 0.225)
        tr.add("cube8_dynamic", t, T)
    assert tr.omega > 0.03  # the full window still says turning
    omega, sigma = tr.recent_omega(2.0)
    assert abs(omega) < 1e-3 and sigma < 1e-3


def test_block_nudge_keeps_away_from_our_hand(world):
    """With the hand lowered over a static block, that block is never the one nudged, and no
    block is nudged to within NUDGE_HAND of the hand."""
    from app.backends.sim.faults import NUDGE_HAND
    from app.backends.sim.world import HAND_LINK
    from motion import kinematics

    target = world.block_pose("cube0_static")
    T_base = np.linalg.inv(layout.T_world_base(world.arena, "blue")) @ target
    T_tcp = np.eye(4)
    T_tcp[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_tcp[:3, 3] = T_base[:3, 3] + (0, 0, 0.08)
    set_arm(world, "blue", kinematics.inverse(T_tcp, panda.Q_NEUTRAL))
    world.step(24)
    hand = np.array(world.p.getLinkState(world.robots["blue"], HAND_LINK)[0][:2])
    for seed in range(6):
        inj = FaultInjector(world, "blue", ["block_nudge@0:0.05"], seed, lambda: 1.0)
        world.step(1)
        rec = inj.records[0]
        assert rec.get("block") != "cube0_static"
        if "block" in rec:
            xy = world.block_pose(rec["block"])[:2, 3]
            assert np.hypot(*(xy - hand)) > NUDGE_HAND
        world.on_step.remove(inj._tick)


# -- franka-sim: the emulated lab takes the faults too ---------------------------------------------

def test_the_emulated_lab_trips_a_reflex_it_clears_only_after_the_stop():
    from app.backends.course.bridge import CameraTopics
    from app.backends.course.emulated_lab import EmulatedCourse

    settings = load_settings(cli={"team": "blue", "seed": 1, "backend": "franka-sim",
                                  "opponent": "absent",
                                  "fault": ["arm_stop@0.2:0.5", "camera_blackout@0.8:0.3"]})
    course = EmulatedCourse(settings, CameraTopics())
    try:
        course.extra("start", [])
        course.sleep(0.3)
        assert course.emulation.arm.reflex is not None  # the protective stop, as a reflex
        course.arm.enable_robot()
        assert course.emulation.arm.reflex is not None  # its cause lasts until 0.7 s
        course.sleep(0.5)
        course.arm.enable_robot()
        assert course.emulation.arm.reflex is None
        published = course.emulation.camera.frames
        course.poll_camera()  # t about 0.8: dark, nothing published (and nothing raised)
        assert course.emulation.camera.frames == published
        injected = {f["name"]: f for f in course.extra("report", [])["faults"]}
        assert injected["arm_stop"]["injected_t"] == 0.2
        assert injected["arm_stop"]["enabled_t"] >= 0.7 - 1e-6
    finally:
        course.close()


def test_the_race_times_each_dynamic_cycle_and_its_legs():
    """From transitions: the first turntable grasp, each released cycle's legs and length; a
    cycle that went to Recover is not one."""
    from app.match.race import race

    def tr(t, source, dest, trigger="ok"):
        return {"t": t, "source": source, "dest": dest, "trigger": trigger}

    D = "Dynamic_"
    cycle = lambda t0: [  # noqa: E731
        tr(t0 + 4.0, D + "DynamicWait", D + "Grasp_Approach"),
        tr(t0 + 4.1, D + "Grasp_Approach", D + "Grasp_Descend"),
        tr(t0 + 5.5, D + "Grasp_Descend", D + "Grasp_Close"),
        tr(t0 + 6.0, D + "Grasp_Close", D + "Grasp_Verify"),
        tr(t0 + 6.0, D + "Grasp_Verify", D + "Retract", "held"),
        tr(t0 + 6.5, D + "Retract", D + "Place_Transit"),
        tr(t0 + 8.0, D + "Place_Transit", D + "Place_Lower"),
        tr(t0 + 8.4, D + "Place_Lower", D + "Place_Release"),
        tr(t0 + 8.9, D + "Place_Release", D + "Place_Retreat"),
        tr(t0 + 9.5, D + "Place_Retreat", D + "DynamicWait")]
    ts = ([tr(40.0, "Static_Scan", D + "DynamicWait", "cleared")] + cycle(40.0) + cycle(49.5)
          + [tr(63.5, D + "DynamicWait", D + "Grasp_Approach"),
             tr(63.6, D + "Grasp_Approach", "Recover", "fail")])
    out = race(ts)
    assert out["first_turntable_grasp_s"] == 46.0
    assert [leg["cycle_s"] for leg in out["dynamic_legs"]] == [9.5, 9.5]
    leg = out["dynamic_legs"][0]
    assert (leg["grasp_s"], leg["lift_s"], leg["transit_s"], leg["place_s"]) == (2.0, 0.5, 1.5,
                                                                                  1.5)
    assert out["dynamic_cycle_s_mean"] == 9.5
    assert race([])["first_turntable_grasp_s"] is None


def test_a_look_that_could_not_wait_starts_the_stale_streak_the_next_look_notices():
    world = FakeWorld({})
    skills, _, _ = make_skills(world, q0=panda.Q_NEUTRAL)
    robot = FrozenRobot(world, "freeze", 0.5, 30.0, q0=panda.Q_NEUTRAL)
    skills.robot = robot
    skills.look()
    robot.t = 1.0
    with pytest.raises(CameraStale):
        skills.look(deadline=robot.t)  # the pre-grasp look: no time to wait
    assert not skills.notices
    robot.t = 1.5
    with pytest.raises(CameraStale):
        skills.look(deadline=robot.t)
    assert [(n["what"], n["t"]) for n in skills.notices] == [("camera", 1.5)]


class ReflexRobot(FakeRobot):
    """FakeRobot as the lab's adapter behaves in a collision reflex until `until` [s]: every
    motion raises ArmStopped (it held the arm and called enable_robot())."""

    def __init__(self, world, until: float, **kw):
        super().__init__(world, **kw)
        self.until = until
        self.tries = 0

    def execute(self, trajectory, deadline=None, stop_on_contact=False):
        from states.robot import ArmStopped

        if self.t < self.until:
            self.tries += 1
            self.t += 0.05
            raise ArmStopped("the arm stopped following the stream")
        return super().execute(trajectory, deadline, stop_on_contact)


def test_waiting_for_a_stopped_arm_paces_its_tries_until_it_moves():
    from states.robot import ArmStopped

    world = FakeWorld({})
    skills, _, _ = make_skills(world, q0=panda.Q_NEUTRAL)
    robot = ReflexRobot(world, 2.0, q0=panda.Q_NEUTRAL)
    skills.robot = robot
    with pytest.raises(ArmStopped):
        skills.move_joints(np.array(panda.Q_NEUTRAL) + 0.1, deadline=10.0)
    assert skills.arm_stopped
    assert skills.wait_for_arm(deadline=10.0)
    assert robot.t >= 2.0 and robot.tries <= 6  # a try every half second, not a burst
    assert not skills.arm_stopped
    assert [(n["what"], n["recovered"]) for n in skills.notices] == [("arm", False),
                                                                      ("arm", True)]
    robot.until = 100.0
    skills.arm_stopped = True
    assert not skills.wait_for_arm(deadline=robot.t + 1.0)  # gives up at the deadline
