"""The emulated lab (app.backends.course.emulated_lab): the franka-sim run report's
`silent_refusals` (in its `emulation` and `safety` sections) is the number of commands the
course API emulation ignored. Each test provokes refusals it counts (a position step, a
velocity step, the table check, commands during a collision reflex) so that a report whose
count is always 0, or counts one kind only, fails; fast (one arena, no match).
"""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from app.backends.course import emulation as emu
from app.backends.course.emulated_lab import CourseEmulation, EmulatedCourse
from app.backends.course.bridge import CameraTopics
from motion import kinematics, panda
from settings.model import Settings

FAR = np.array([1, -1, 1, -1, 1, -1, 1]) * 0.32 / math.sqrt(7)  # [rad] 0.32 rad by the norm
FAST = np.full(7, 2.1 / math.sqrt(7))  # [rad/s] 2.1 rad/s by the norm, from rest
FREE_X = 0.38  # [m] base frame: over nothing but the table
REFLEX_COMMANDS = 3  # streamed commands sent during the reflex


def _settings() -> Settings:
    s = Settings(seed=0)
    s.sim.charge_compute = False
    return s


def _top_down(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, z)
    return T


def _provoke(arm: emu.EmulatedArmController) -> list[str]:
    """One refusal of each of the course layer's kinds and REFLEX_COMMANDS during a reflex;
    returns the reasons expected, in order."""
    q_above = kinematics.inverse(_top_down(FREE_X, 0.0, 0.07), panda.Q_NEUTRAL)
    q_below = kinematics.inverse(_top_down(FREE_X, 0.0, 0.04), q_above)
    arm.set_test_pose(q_above)
    arm.plant.wait(0.1)
    q = arm.plant.joint_state().q
    arm.safe_set_joint_positions_velocities(q + FAR, np.zeros(7))
    arm.safe_set_joint_positions_velocities(q, FAST)
    arm.safe_set_joint_positions_velocities(q_below, np.zeros(7))
    arm.trip_reflex()
    for _ in range(REFLEX_COMMANDS):
        arm.safe_set_joint_positions_velocities(q, np.zeros(7))
        arm.plant.wait(arm.plant.control_dt)
    arm.enable_robot()
    arm.safe_set_joint_positions_velocities(q, np.zeros(7))  # acted on: not a refusal
    return ["position step", "velocity step", "table check"] + ["collision reflex"] * 3


@pytest.fixture(scope="module")
def course():
    c = EmulatedCourse(_settings(), CameraTopics())
    yield c
    c.close()


@pytest.mark.timeout(60)
def test_the_emulation_report_counts_every_refusal_provoked(course):
    """3 course-layer refusals and 3 during a reflex: `silent_refusals` 6, the log lists each
    reason with its time; a command after enable_robot() is not one."""
    from app.backends.sim import SimRobot

    emulation = CourseEmulation(SimRobot(course.world), course.settings)
    emulation.arm.log = io.StringIO()
    assert emulation.report()["silent_refusals"] == 0
    reasons = _provoke(emulation.arm)
    report = emulation.report()
    assert report["silent_refusals"] == len(reasons) == 6, report
    log = report["refusal_log"]
    assert len(log) == len(reasons), log
    for line, reason in zip(log, reasons):
        assert line.startswith("t=") and " s: " in line and reason in line, (line, reason)
    t = [float(line[2:].split(" s: ")[0]) for line in log]
    assert t == sorted(t) and t[-1] > t[0], log


@pytest.mark.timeout(60)
def test_the_refusal_log_keeps_the_first_ten_and_the_count_all(course):
    """12 refused position steps: counted 12, the first 10 logged."""
    from app.backends.sim import SimRobot

    emulation = CourseEmulation(SimRobot(course.world), course.settings)
    arm = emulation.arm
    arm.log = io.StringIO()
    q = arm.plant.joint_state().q
    for _ in range(12):
        arm.safe_set_joint_positions_velocities(q + FAR, np.zeros(7))
    report = emulation.report()
    assert report["silent_refusals"] == 12 and len(report["refusal_log"]) == 10, report
    assert len(arm.log.getvalue().splitlines()) == 12  # one printed line each


@pytest.mark.timeout(60)
def test_the_safety_section_over_the_bridge_counts_the_refusals_beside_the_monitor(course):
    """What the bridge serves as `emulation.safety` (the franka-sim report's `safety`): the
    simulator's monitor report plus `silent_refusals`, the emulated arm's count; and
    `emulation.report` carries the same count."""
    course.arm.log = io.StringIO()
    before = len(course.arm.refusals)
    reasons = _provoke(course.arm)
    safety = course.extra("safety", [])
    assert safety["silent_refusals"] == before + len(reasons), safety
    assert set(safety) >= {"violations", "counts", "events"}, safety
    assert safety["violations"] == sum(safety["counts"].values()), safety
    assert course.extra("report", [])["emulation"]["silent_refusals"] == before + len(reasons)
