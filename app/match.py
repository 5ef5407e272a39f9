"""One match on the PyBullet backend: wiring, the start signal, the referee, the run report.

Data flows one way: settings -> backend + perception -> state machine -> motion -> backend.
Ground truth is read here only for the referee and for the report's perception statistics;
the state machine sees camera frames through perception and nothing else.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Callable, TextIO

import numpy as np

from app.perception import accuracy
from app.robot import CameraFrame
from app.safety import SafeRobot
from motion.trajectory import Limits
from settings.model import Settings
from states.blackboard import Detection


class AuditedPerception:
    """Perception that also measures, per frame, how far its beliefs are from ground truth.

    Only the blocks whose belief this frame refreshed are compared (a dynamic block's older
    belief is about an older time); errors as `app.perception.accuracy.pose_errors`.
    """

    def __init__(self, perception, truth: Callable[[], dict[str, np.ndarray]]):
        self.perception = perception
        self._truth = truth
        self.position_mm: list[float] = []
        self.rotation_deg: list[float] = []

    def update(self, frame: CameraFrame) -> list[Detection]:
        raw = self.perception.update(frame)
        truth = self._truth()
        for name, d in self.perception.blocks(frame.t).items():
            if d.t == frame.t and name in truth:
                mm, deg = accuracy.pose_errors(d.T_base_block, truth[name])
                self.position_mm.append(mm)
                self.rotation_deg.append(deg)
        return raw

    def blocks(self, now: float | None = None) -> dict[str, Detection]:
        return self.perception.blocks(now)

    def __getattr__(self, name: str):  # predict, turntable, forget: the rest of Perception
        return getattr(self.perception, name)

    def stats(self) -> dict[str, dict]:
        return {"position_error_mm": accuracy.summary(self.position_mm),
                "yaw_error_deg": accuracy.summary(self.rotation_deg)}


class MatchProgress:
    """State, match time left, blocks stacked: one updating line on a terminal, a line per phase
    change otherwise."""

    def __init__(self, duration_s: float, stream: TextIO | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.duration = duration_s
        self._phase = None

    def __call__(self, record: dict[str, Any], stacked: dict[str, int]) -> None:
        left = max(0.0, self.duration - record["t"])
        state = record["dest"]
        phase = state.split("_")[0]
        n = stacked.get("static", 0) + stacked.get("dynamic", 0)
        line = (f"t-{left:5.1f}s  {state:<22} stacked {n} "
                f"({stacked.get('static', 0)} static, {stacked.get('dynamic', 0)} dynamic)")
        if self.tty:
            self.stream.write("\r" + line.ljust(78))
            self.stream.flush()
        elif phase != self._phase:
            self.stream.write(line + "\n")
        self._phase = phase

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def play(settings: Settings, progress: MatchProgress | None = None) -> dict[str, Any]:
    """Build the arena, play one match, score it; returns the run report (DESIGN section 5)."""
    from app.perception import Perception
    from app.sim import SimRobot, SimWorld, score
    from states.controller import run_match
    from states.strategies import get_strategy

    wall0 = time.perf_counter()
    strategy = get_strategy(settings.strategy.name)(settings)
    with SimWorld(settings) as world:
        sim = SimRobot(world)
        limits = Limits.scaled(settings.robot.velocity_scale, settings.robot.acceleration_scale,
                               settings.robot.jerk_scale)
        robot = SafeRobot(sim, limits, settings.safety.floor_z, settings.safety.joint_margin)
        perception = AuditedPerception(
            Perception(settings.arena, settings.team),
            lambda: world.block_poses_local(settings.team),
        )
        sim.start()  # the start signal: the controller computes nothing before this
        result = run_match(robot, perception, settings, strategy, on_transition=progress)
        elapsed = sim.time()
        final = score(world, settings.team)
        safety = sim.safety_report()
        safety["refused"] = len(robot.refused)
        safety["violations"] = int(safety.get("violations", 0)) + len(robot.refused)
        charged = sim.charged_s
    if progress is not None:
        progress.close()
    stacked = final.stacked
    return {
        "team": settings.team,
        "seed": settings.seed,
        "backend": settings.backend,
        "strategy": settings.strategy.name,
        "score": final.total,
        "duration_s": settings.match.duration_s,
        "elapsed_s": round(elapsed, 2),
        "wall_s": round(time.perf_counter() - wall0, 2),
        "charged_compute_s": round(charged, 2),
        "blocks": [vars(b) for b in final.blocks],
        "stacked": stacked,
        "believed_stacked": result.stacked,
        "final_state": result.final_state,
        "transitions": result.transitions,
        "failures": result.failures,
        "perception": perception.stats(),
        "safety": safety,
        "settings": settings.model_dump(mode="json"),
    }


def summary_line(report: dict[str, Any]) -> str:
    st = report["stacked"]
    return (f"{report['team']} seed {report['seed']}: score {report['score']} "
            f"({st.get('static', 0)} static + {st.get('dynamic', 0)} dynamic) in "
            f"{report['elapsed_s']:.1f} s of match time, {report['wall_s']:.1f} s wall, "
            f"safety violations {report['safety'].get('violations', 0)}")

