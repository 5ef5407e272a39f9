"""The run report of DESIGN section 5: the fields every backend fills the same way, the
opponent's entry and the verdict head to head, and the one-line summary."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from app.match.race import race
from settings.model import Settings


def finish_time(transitions: list[dict]) -> float | None:
    """[s] backend time of the last completed place (the tie-breaker "finished stacking")."""
    times = [r["t"] for r in transitions
             if r["source"].endswith("Place_Release") and r["trigger"] == "ok"]
    return max(times) if times else None


def outcome(ours, theirs, our_result, their_result) -> str:
    """win / loss / draw by the rules' score and tie-breakers (scores: referee `Score`s;
    results: the controllers' `MatchResult`s, None for a robot that did not play)."""
    our_finish = finish_time(our_result.transitions) if our_result is not None else None
    their_finish = finish_time(their_result.transitions) if their_result is not None else None
    from app.backends.sim.referee import result as match_result  # the rules' tie-breakers

    return match_result(ours, theirs, our_finish, their_finish)


def run_report(settings: Settings, match_result, wall0: float, elapsed: float,
               **extra) -> dict[str, Any]:
    """The run report (score fields, `extra`, come from the backend's referee and sections)."""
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
        "notices": list(getattr(match_result, "notices", [])),
        "race": race(match_result.transitions),
        "settings": settings.model_dump(mode="json"),
    }


def interrupted_report(settings: Settings, why: str, transitions: list[dict],
                       stacked: dict[str, int], wall0: float) -> dict[str, Any]:
    """The run report of a match stopped by a signal: only what the wiring knew without asking
    the backend again (it may be in the middle of a call). `interrupted` is true; `error` and
    `stop_reason` say why (`why`, e.g. 'interrupted by SIGTERM'); `elapsed_s` [s] is the match
    time of the last transition (the time reached, to within one state); `stacked` what the
    controller believed it had stacked. No score, blocks, perception, safety or failures: the
    referee and the controller were not reached."""
    last = transitions[-1] if transitions else {}
    return {
        "team": settings.team,
        "seed": settings.seed,
        "backend": settings.backend,
        "strategy": settings.strategy.name,
        "interrupted": True,
        "error": why,
        "score": None,
        "stacked": dict(stacked),
        "duration_s": settings.match.duration_s,
        "elapsed_s": round(last.get("t", 0.0), 2),
        "wall_s": round(time.perf_counter() - wall0, 2),
        "believed_stacked": dict(stacked),
        "final_state": last.get("dest"),
        "stop_reason": why,
        "transitions": list(transitions),
        "settings": settings.model_dump(mode="json"),
    }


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

