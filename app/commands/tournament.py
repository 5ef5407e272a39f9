"""`python -m app tournament`: every ordered pair of strategies head to head, each seed on both
sides, in a local process pool (app/commands/engines.py).

A match is one (seed, blue strategy, red strategy); the ordered pair (a, b) is seen from a's
side in the matches where a plays blue against b and where a plays red against b, so each
match counts for two pairs (or twice for one, in self-play) and is played once. The JSON
(`--out`):

    {"strategies": ["seed", "tower"],
     "pairs": [{"ours": "tower", "theirs": "seed", "matches": 40, "our_mean": ..., "their_mean":
                ..., "wins": .., "draws": .., "losses": .., "our_dynamic_mean": ...,
                "their_dynamic_mean": ..., "our_violations": .., "their_violations": ..,
                "robot_contacts": .., "crashes": ..}, ...],
     "runs": [{"seed": 0, "blue": {"strategy", "score", "stacked", "violations", "counts"},
               "red": {...}, "result": "win" | "loss" | "draw" (blue's), "elapsed_s",
               "wall_s", "error": null or the message}, ...]}

Pairs come in the order (strategies[i], strategies[j]) for i, then j. Interrupted (Ctrl-C,
SIGTERM): the runs and pairs of the finished matches only, `"interrupted": true` and
`"cancelled": [{"seed", "blue", "red"}, ...]`, the matches not played.
"""

from __future__ import annotations

import statistics
import sys
import time
import traceback
from typing import Any, Callable, TextIO

from settings.model import Settings

FLIP = {"win": "loss", "loss": "win", "draw": "draw"}


def match_settings(settings: Settings, seed: int, blue: str, red: str) -> Settings:
    """Our settings as the blue team playing `blue` against `red` on `seed`."""
    opp = settings.opponent.model_copy(update={"strategy": red})
    strategy = settings.strategy.model_copy(update={"name": blue})
    return settings.model_copy(update={"seed": seed, "team": "blue", "strategy": strategy,
                                       "opponent": opp})


def _side(strategy: str, score, stacked, safety, race=None) -> dict[str, Any]:
    safety = safety or {}
    race = race or {}
    return {"strategy": strategy, "score": score, "stacked": stacked,
            "violations": safety.get("violations"), "counts": safety.get("counts"),
            "first_turntable_grasp_s": race.get("first_turntable_grasp_s"),
            "dynamic_cycle_s_mean": race.get("dynamic_cycle_s_mean")}


def _crash_row(seed: int, blue: str, red: str, error: str, wall_s: float | None,
               trace: str | None) -> dict[str, Any]:
    """The row of a match that did not finish: no scores, the error recorded."""
    row = {"seed": seed, "blue": _side(blue, 0, None, None), "red": _side(red, 0, None, None),
           "result": None, "elapsed_s": None, "wall_s": wall_s, "error": error}
    return row | ({"traceback": trace} if trace else {})


def _play_match(settings_json: str, seed: int, blue: str, red: str) -> dict[str, Any]:
    """Worker: one match; never raises (a crash becomes the row's error)."""
    from app.match import play

    settings = match_settings(Settings.model_validate_json(settings_json), seed, blue, red)
    start = time.perf_counter()
    try:
        report = play(settings)
    except Exception as exc:  # recorded: one crash must not stop the tournament
        return _crash_row(seed, blue, red, f"{type(exc).__name__}: {exc}",
                          round(time.perf_counter() - start, 2), traceback.format_exc(limit=8))
    opp = report["opponent"]
    return {"seed": seed,
            "blue": _side(blue, report["score"], report["stacked"], report["safety"],
                          report.get("race")),
            "red": _side(red, opp["score"], opp["stacked"], opp["safety"], opp.get("race")),
            "result": report["result"], "elapsed_s": report["elapsed_s"],
            "wall_s": report["wall_s"], "error": None}


def _views(run: dict[str, Any]) -> list[tuple[dict, dict, str | None]]:
    """(ours, theirs, our result) of a match from each side."""
    r = run["result"]
    return [(run["blue"], run["red"], r), (run["red"], run["blue"], FLIP.get(r))]


def pairs(strategies: list[str], runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per ordered pair (ours, theirs), from every match and side they met."""
    out = []
    for a in strategies:
        for b in strategies:
            seen = [(o, t, r, run) for run in runs for o, t, r in _views(run)
                    if o["strategy"] == a and t["strategy"] == b]
            ok = [(o, t, r) for o, t, r, run in seen if run["error"] is None]
            results = [r for _, _, r in ok]

            def mean(values):
                values = list(values)
                return statistics.fmean(values) if values else 0.0

            def known(key, side):  # the mean over the matches where it happened
                values = [v[key] for v in side if v.get(key) is not None]
                return round(statistics.fmean(values), 2) if values else None

            out.append({
                "ours": a, "theirs": b, "matches": len(seen),
                "our_mean": mean(o["score"] for o, _, _ in ok),
                "their_mean": mean(t["score"] for _, t, _ in ok),
                "wins": results.count("win"), "draws": results.count("draw"),
                "losses": results.count("loss"),
                "our_dynamic_mean": mean(o["stacked"]["dynamic"] for o, _, _ in ok),
                "their_dynamic_mean": mean(t["stacked"]["dynamic"] for _, t, _ in ok),
                "our_violations": sum(o["violations"] or 0 for o, _, _ in ok),
                "their_violations": sum(t["violations"] or 0 for _, t, _ in ok),
                "robot_contacts": sum(((o["counts"] or {}).get("robot", 0)
                                       + (t["counts"] or {}).get("robot", 0)) for o, t, _ in ok),
                "crashes": len(seen) - len(ok),
                "our_first_turntable_grasp_s": known("first_turntable_grasp_s",
                                                     [o for o, _, _ in ok]),
                "their_first_turntable_grasp_s": known("first_turntable_grasp_s",
                                                       [t for _, t, _ in ok]),
                "our_dynamic_cycle_s": known("dynamic_cycle_s_mean", [o for o, _, _ in ok]),
                "their_dynamic_cycle_s": known("dynamic_cycle_s_mean", [t for _, t, _ in ok]),
            })
    return out


def _progress(stream: TextIO, done: int, total: int, row: dict[str, Any]) -> None:
    b, r = row["blue"], row["red"]
    status = row["error"] or f"{b['score']} - {r['score']} ({row['result']})"
    stream.write(f"tournament {done}/{total} seed {row['seed']} {b['strategy']} (blue) vs "
                 f"{r['strategy']} (red): {status}\n")
    stream.flush()


def run(
    settings: Settings,
    strategies: list[str],
    seeds: range,
    workers: int,
    worker: Callable[[str, int, str, str], dict[str, Any]] = _play_match,
    stream: TextIO | None = None,
) -> dict[str, Any]:
    """Every (seed, blue strategy, red strategy) once, on a local engine of `workers` processes
    (one: this process); returns the tournament JSON. A match that raised, or whose worker
    died, is a crash row. Interrupted (Ctrl-C, SIGTERM): the finished matches only,
    `interrupted` true and the `cancelled` ones."""
    from app.commands import engines

    stream = sys.stderr if stream is None else stream
    blob = settings.model_dump_json()
    jobs = [(s, blue, red) for s in seeds for blue in strategies for red in strategies]
    rows: dict[tuple, dict[str, Any]] = {}

    def record(job: tuple, outcome: Any) -> None:
        if isinstance(outcome, engines.TaskError):
            outcome = _crash_row(*job, outcome.message, None, outcome.traceback)
        rows[job] = outcome
        _progress(stream, len(rows), len(jobs), outcome)

    with engines.LocalEngine(workers) as pool:
        finished = pool.run(worker, {job: (blob, *job) for job in jobs}, record)
    runs = [rows[job] for job in jobs if job in rows]
    result: dict[str, Any] = {"strategies": list(strategies),
                              "pairs": pairs(list(strategies), runs), "runs": runs}
    if not finished:
        result["interrupted"] = True
        result["cancelled"] = [{"seed": s, "blue": blue, "red": red}
                               for s, blue, red in jobs if (s, blue, red) not in rows]
    return result


def table(result: dict[str, Any]) -> str:
    """The terminal table: one line per ordered pair."""
    lines = [f"{'ours':<13} {'theirs':<13} {'matches':>7} {'our mean':>9} {'their mean':>10} "
             f"{'W':>3} {'D':>3} {'L':>3} {'our dyn':>7} {'their dyn':>9} {'1st grasp':>9} "
             f"{'cycle s':>7} {'viol':>5} {'crash':>5}"]

    def fmt(v) -> str:
        return "-" if v is None else f"{v:.1f}"

    for p in result["pairs"]:
        lines.append(
            f"{p['ours']:<13} {p['theirs']:<13} {p['matches']:>7} {p['our_mean']:>9.0f} "
            f"{p['their_mean']:>10.0f} {p['wins']:>3} {p['draws']:>3} {p['losses']:>3} "
            f"{p['our_dynamic_mean']:>7.2f} {p['their_dynamic_mean']:>9.2f} "
            f"{fmt(p.get('our_first_turntable_grasp_s')):>9} "
            f"{fmt(p.get('our_dynamic_cycle_s')):>7} "
            f"{p['our_violations'] + p['their_violations']:>5} {p['crashes']:>5}")
    if result.get("interrupted"):
        lines.append(f"interrupted: {len(result['runs'])} matches played, "
                     f"{len(result['cancelled'])} cancelled")
    return "\n".join(lines)
