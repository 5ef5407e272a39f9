"""The match wiring: a side's `safety` section (the run report's `safety.violations`) counts
every breach the simulator's monitor saw and every command the safety gate refused."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from app.backends.pybullet import robot_parts
from app.backends.sim import SimRobot, SimWorld, layout, monitor
from app.match.wiring import build_side
from motion import kinematics, panda
from motion.trajectory import Trajectory, plan_joint
from settings.model import Settings
from states.robot import SafetyError
from sim_set_up import set_arm

CLEAR = 0.10  # [m] approach height above a target
PRESS = 0.003  # [m] fingertip pressed into the block's top
DIP = 0.02  # [m] fingertips below the safety floor
FREE_XY = (0.35, 0.0)  # [m] robot-local: over the bare table, clear of platforms and turntable
TRAVEL_Z = 0.30  # [m] TCP height of the move to FREE_XY
HELD_ATOL = 1e-3  # [rad] a refused trajectory leaves the arm where it was
SETTLE_S = 0.2  # [s] held after each breach: a lasting condition counts once
MOVE_S = 10.0  # [s] deadline of each scripted command
BAD_WIDTH = 0.09  # [m] gripper width past the hand's 0.08
GRIP_FORCE = 20.0  # [N]
OPEN_ATOL = 1e-3  # [m] finger width of the open hand vs its maximum
TOUCHED = "cube8_dynamic"  # the block the finger presses on
DROP = 1e-4  # [m] the block placed this far above the platform, to settle onto it
BEYOND_LIMIT = 0.01  # [rad] a commanded joint angle past its limit


def _top_down(p) -> np.ndarray:
    """TCP pose at p (base frame) pointing straight down, its y axis along base -y."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = p
    return T


def _move_to(robot, p) -> Trajectory:
    """A joint move, within the gate's limits, from where `robot` is to the top-down TCP pose
    at p."""
    q0 = robot.joint_state().q
    return plan_joint(q0, kinematics.inverse(_top_down(p), q0), robot.limits)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_reported_violations_are_the_breaches_caused_plus_the_refused_commands():
    """One finger pressed on a block (1 contact), a move dipping the fingertips below the floor
    refused by the gate (1 refusal), the arm then put there and held (2 floor breaches, one per
    finger, each counted once however long it lasts), a gripper width past the hand's (1 more
    refusal): the monitor reports 3, the side's safety section 3 + 2 = 5."""
    s = Settings(seed=0)
    s.sim.charge_compute = False
    with SimWorld(s, opponent=False) as world:
        sim = SimRobot(world)
        side = build_side(s, robot_parts(world, sim))
        gate = side.robot
        a = world.arena
        T_block = np.eye(4)
        T_block[:2, 3] = layout.goal_platform_xy(a, s.team)  # our own platform: a plain contact
        T_block[2, 3] = a.platform_height + a.block_size / 2 + DROP
        world.place_block(TOUCHED, T_block)
        sim.wait(SETTLE_S)
        assert side.safety()["violations"] == 0, side.safety()

        # finger 9 (TCP +y, base -y) over the block's centre, the other 80 mm clear of it
        centre = world.block_poses_local(s.team)[TOUCHED][:3, 3]
        over = centre + (0.0, panda.GRIPPER_MAX_WIDTH / 2, 0.0)
        press_z = a.block_size / 2 + panda.FINGERTIP_HALF_LENGTH - PRESS
        assert sum(sim.gripper_state().positions) >= panda.GRIPPER_MAX_WIDTH - OPEN_ATOL
        for p in (over + (0, 0, CLEAR), over + (0, 0, press_z)):
            assert gate.execute(_move_to(gate, p), deadline=gate.time() + MOVE_S).ok
        sim.wait(SETTLE_S)
        for p in (over + (0, 0, CLEAR), (*FREE_XY, TRAVEL_Z)):
            assert gate.execute(_move_to(gate, p), deadline=gate.time() + MOVE_S).ok

        tcp_z = s.safety.floor_z + panda.FINGERTIP_HALF_LENGTH - DIP  # base z = world z here
        dip = _move_to(gate, (*FREE_XY, tcp_z))
        q_before = gate.joint_state().q
        with pytest.raises(SafetyError, match="floor"):
            gate.execute(dip)
        assert_allclose(gate.joint_state().q, q_before, atol=HELD_ATOL, err_msg="refused dip")
        set_arm(world, sim.team, dip.end)  # knocked there: the monitor sees the world, not commands
        sim.wait(SETTLE_S)
        with pytest.raises(SafetyError, match="width"):
            gate.gripper(BAD_WIDTH, GRIP_FORCE, deadline=gate.time() + MOVE_S)

        seen = sim.safety_report()
        assert seen["counts"] == {"joint_limit": 0, "floor": 2, "contact": 1, "robot": 0,
                                  "foreign_block": 0}, seen
        assert seen["violations"] == 3, seen
        assert [e["kind"] for e in seen["events"]] == ["contact", "floor", "floor"], seen
        assert f"link 9 touches {TOUCHED}" in seen["events"][0]["detail"], seen
        assert [e["detail"].split(" at ")[0] for e in seen["events"][1:]] == [
            "link 9", "link 10"], seen  # both fingertips, the hand above the floor
        safety = side.safety()
        assert safety["refused"] == 2, safety
        assert safety["violations"] == 5, safety


STUB_BREACHES = 3  # breaches the stubbed monitor reports
SHORT_MATCH_S = 0.5  # [s] backend time: the controller barely starts


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_a_played_match_reports_its_side_s_safety_total(monkeypatch):
    """`play` writes the side's safety section into the run report: a monitor that saw 3
    breaches and a gate that refused nothing give `safety.violations` 3."""
    import app.backends.sim.session as backend  # where the simulated sessions build parts
    from app.match import wiring

    real = backend.robot_parts

    def parts(world, sim):
        out = real(world, sim)
        out.safety = lambda: {"violations": STUB_BREACHES, "counts": {"contact": STUB_BREACHES}}
        return out

    monkeypatch.setattr(backend, "robot_parts", parts)
    s = Settings(seed=0)
    s.match.duration_s = SHORT_MATCH_S
    report = wiring.play(s)
    assert report["safety"] == {"violations": STUB_BREACHES, "counts": {"contact": STUB_BREACHES},
                                "refused": 0}, report["safety"]


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_the_total_counts_every_breach_past_the_events_kept_in_full():
    """12 commanded configurations past joint 4's upper limit: 12 breaches counted and in the
    side's total, though only the first MAX_EVENTS (10) are recorded in full."""
    s = Settings(seed=0)
    s.sim.charge_compute = False
    n = monitor.MAX_EVENTS + 2
    with SimWorld(s, opponent=False) as world:
        sim = SimRobot(world)
        side = build_side(s, robot_parts(world, sim))
        q = panda.Q_NEUTRAL.copy()
        q[3] = panda.Q_MAX[3] + BEYOND_LIMIT
        assert not any(sim.monitor.check_command(q, t=0.1 * i) for i in range(n))
        report = sim.safety_report()
        assert report["counts"]["joint_limit"] == n and report["violations"] == n, report
        assert len(report["events"]) == monitor.MAX_EVENTS, report
        assert side.safety()["violations"] == n, side.safety()
