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
    """State, match time left, blocks stacked and score so far: one updating line on a
    terminal, a line per phase change otherwise (never a flood)."""

    def __init__(self, duration_s: float, stream: TextIO | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.duration = duration_s
        self.score_fn: Callable[[], int] | None = None  # the referee's score, where one exists
        self.opponent_score_fn: Callable[[], int] | None = None  # theirs, head to head
        self._phase = None

    def __call__(self, record: dict[str, Any], stacked: dict[str, int]) -> None:
        state = record["dest"]
        phase = state.split("_")[0]
        if not self.tty and phase == self._phase:
            return
        self._phase = phase
        left = max(0.0, self.duration - record["t"])
        n_static, n_dynamic = stacked.get("static", 0), stacked.get("dynamic", 0)
        score = "" if self.score_fn is None else f"  score {self.score_fn()}"
        if self.opponent_score_fn is not None:
            score += f" vs {self.opponent_score_fn()}"
        line = (f"t-{left:5.1f}s  {state:<22} stacked {n_static + n_dynamic} "
                f"({n_static} static, {n_dynamic} dynamic){score}")
        if self.tty:
            self.stream.write("\r" + line.ljust(88))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def calibration_report(calibration: dict | None, T_ee_camera_true: np.ndarray | None):
    """The controller's calibration record, with (simulation only) its error against the true
    mount, computed here from the simulator's truth, never by the controller."""
    if calibration is None or not calibration.get("ok"):
        return calibration
    from app.perception.handeye import from_rpy_deg, mount_error

    out = dict(calibration)
    if T_ee_camera_true is not None:
        T = np.eye(4)
        T[:3, :3] = from_rpy_deg(calibration["rpy_deg"])
        T[:3, 3] = calibration["translation_m"]
        mm, deg = mount_error(T, T_ee_camera_true)
        out["error_vs_true"] = {"translation_mm": round(mm, 2), "rotation_deg": round(deg, 3)}
    return out


def _limits(settings: Settings) -> Limits:
    r = settings.robot
    return Limits.scaled(r.velocity_scale, r.acceleration_scale, r.jerk_scale)


def _report(settings: Settings, match_result, wall0: float, elapsed: float,
            **extra) -> dict[str, Any]:
    """The run report of DESIGN section 5 (score fields come from the backend's referee)."""
    return {
        "team": settings.team,
        "seed": settings.seed,
        "backend": settings.backend,
        "strategy": settings.strategy.name,
        **extra,
        "duration_s": settings.match.duration_s,
        "elapsed_s": round(elapsed, 2),
        "wall_s": round(time.perf_counter() - wall0, 2),
        "believed_stacked": match_result.stacked,
        "final_state": match_result.final_state,
        "stop_reason": getattr(match_result.blackboard, "stop_reason", "") or "",
        "close_looks": list(getattr(match_result.blackboard, "close_looks", [])),
        "transitions": match_result.transitions,
        "failures": match_result.failures,
        "settings": settings.model_dump(mode="json"),
    }


def play(settings: Settings, progress: MatchProgress | None = None,
         observers: list | None = None) -> dict[str, Any]:
    """Play one match on the chosen backend; returns the run report (DESIGN section 5).

    `observers`: factories of `app.viz.observe.Observer` (video, Rerun log, report traces),
    pybullet backend only; their report sections are added to the report."""
    if settings.backend == "franka":
        return _play_franka(settings, progress)
    if settings.backend == "franka-sim":
        from app.franka_match import play_franka_sim

        return play_franka_sim(settings, progress)
    return _play_pybullet(settings, progress, observers)


def _play_pybullet(settings: Settings, progress: MatchProgress | None,
                   observers: list | None = None) -> dict[str, Any]:
    from app.headtohead import Match, opponent_entry, outcome
    from app.sim import SimWorld, realism, score
    from app.viz.observe import Watch
    from settings.opponent import opponent_settings

    wall0 = time.perf_counter()
    opponent = opponent_settings(settings)  # None unless the other team's Panda plays
    present = settings.opponent.strategy != "absent"
    with (SimWorld(settings, opponent=present, opponent_plays=opponent is not None) as world,
          Watch(observers) as watch):
        match = Match(world, settings, opponent)
        ours = match.ours
        if progress is not None:
            progress.score_fn = lambda: match.score_so_far(settings.team)
            if opponent is not None:
                progress.opponent_score_fn = lambda: match.score_so_far(match.other_team)
        hooks = watch.attach(match, progress)  # a no-op without observers
        match.play(**hooks)  # the start signal, then the match to its end
        result = ours.result
        elapsed = ours.sim.time() if opponent is None else result.elapsed_s
        observed = watch.finish(result)
        final = score(world, settings.team)
        theirs = score(world, match.other_team)
        safety = ours.safety()
        charged = ours.sim.charged_s
        entry = opponent_entry(match, settings, theirs)
        verdict = outcome(match, final, theirs)
        truth = realism.report(world.realism, ours.sim.realism)  # what our robot was up against
    if progress is not None:
        progress.close()
    return _report(
        settings, result, wall0, elapsed,
        score=final.total,
        blocks=[vars(b) for b in final.blocks],
        stacked=final.stacked,
        perception=ours.perception.stats(),
        calibration=calibration_report(result.blackboard.calibration,
                                       ours.sim.T_ee_camera_true),
        safety=safety,
        charged_compute_s=round(charged, 2),
        opponent=entry,
        result=verdict,
        realism=truth,
        **observed,
    )


def _play_franka(settings: Settings, progress: MatchProgress | None) -> dict[str, Any]:
    """On the lab's Panda (app.franka_match.play_franka)."""
    from app.franka_match import play_franka

    return play_franka(settings, progress)


def summary_line(report: dict[str, Any]) -> str:
    st = report["stacked"]
    line = (f"{report['team']} seed {report['seed']}: score {report['score']} "
            f"({st.get('static', 0)} static + {st.get('dynamic', 0)} dynamic) in "
            f"{report['elapsed_s']:.1f} s of match time, {report['wall_s']:.1f} s wall, "
            f"safety violations {report['safety'].get('violations', 0)}")
    opp = report.get("opponent") or {}
    if opp.get("safety") is not None:  # head to head
        ost = opp["stacked"]
        line += (f"; {report['result']} against {opp['team']} ({opp['strategy']}) "
                 f"{opp['score']} ({ost.get('static', 0)} static + {ost.get('dynamic', 0)} "
                 f"dynamic), its safety violations {opp['safety'].get('violations', 0)}")
    return line

