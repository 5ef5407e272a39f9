"""`python -m app eval`: many matches on an engine (app/commands/engines.py: a local process
pool, or Ray), one summary per seed, an aggregate.

A crash in one match is caught in its worker and recorded in its row (`error`); a worker that
dies becomes a crash row too; the others go on. Each worker builds its own simulator (nothing
is shared between processes). Ctrl-C or SIGTERM cancels what is outstanding and keeps what
finished; a report in `--reports` is whole or absent (app.files writes it atomically, a signal
waiting until it is in place).
"""

from __future__ import annotations

import functools
import math
import statistics
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable, TextIO

from app.files import write_json_atomic
from settings.model import Settings

# A run gives up on its outstanding matches when none finished for this long [s] of wall time:
# STALL_FACTOR x the match duration + STALL_MARGIN_S (a match takes 0.1-0.3 x its duration).
STALL_FACTOR = 4.0
STALL_MARGIN_S = 300.0
FAILURES_KEPT = 5  # the first failures' reasons an eval row keeps
SUMMARY_KEYS = ("seed", "team", "strategy", "score", "stacked", "elapsed_s", "wall_s", "safety")


def summarize(report: dict[str, Any]) -> dict[str, Any]:
    """One eval row from a match report (DESIGN section 5); head to head it also has the
    opponent's strategy, score, stacked and safety, and the result."""
    row = {k: report.get(k) for k in SUMMARY_KEYS}
    row["profile"] = (report.get("realism") or {}).get("profile", "nominal")
    row["perception"] = report.get("perception")
    opp = report.get("opponent") or {}
    if opp.get("safety") is not None:  # the opponent played
        row["opponent"] = {k: opp.get(k) for k in ("team", "strategy", "score", "stacked",
                                                    "safety")}
        row["result"] = report.get("result")
    row.update(_diagnosis(report))
    if report.get("faults") is not None:  # the injected faults and what became of them
        row["faults"] = report["faults"]
    row["error"] = None
    return row


def _diagnosis(report: dict[str, Any]) -> dict[str, Any]:
    """What a reader of an eval needs to see why a seed scored what it did: why the match
    stopped, its failures, when the last block was released (the controller's Release that
    went ok), the self-calibration's error against the true mount (simulation only) and the
    controller state each safety event happened in."""
    transitions = report.get("transitions") or []
    released = [t["t"] for t in transitions
                if t.get("source", "").endswith("_Place_Release") and t.get("trigger") == "ok"]
    calibration = report.get("calibration") or {}
    failures = report.get("failures") or []
    events = (report.get("safety") or {}).get("events") or []
    return {
        "stop_reason": report.get("stop_reason"),
        "failures": len(failures),
        "failure_reasons": [f.get("reason") for f in failures[:FAILURES_KEPT]],
        "last_block_s": released[-1] if released else None,
        "recoveries": sum(1 for t in transitions if t.get("dest") == "Recover"),
        "calibration_error": calibration.get("error_vs_true"),
        "safety_states": [{**e, "state": _state_at(transitions, e.get("t"))}
                          for e in events[:FAILURES_KEPT]],
    }


def _state_at(transitions: list[dict], t: float | None) -> str | None:
    """The state the controller was in at match time t [s]: the last transition's destination
    at or before t (None before the first, or without a time)."""
    if t is None:
        return None
    before = [r for r in transitions if r.get("t") is not None and r["t"] <= t]
    return before[-1].get("dest") if before else None


def _crash_row(settings: Settings, seed: int, error: str, wall_s: float | None) -> dict[str, Any]:
    """The row of a match that did not finish: no score, the error recorded."""
    return {"seed": seed, "team": settings.team, "strategy": settings.strategy.name, "score": 0,
            "stacked": {"static": 0, "dynamic": 0}, "elapsed_s": None, "wall_s": wall_s,
            "safety": None, "profile": settings.realism.profile, "perception": None,
            "error": error}


def report_name(team: str, seed: int) -> str:
    """The file name of one match's run report in an eval's --reports folder."""
    return f"{team}_seed{seed}.json"


def _play_one(settings_json: str, seed: int, reports: str | None = None) -> dict[str, Any]:
    """Worker: one match; never raises (a crash becomes the row's error). With `reports` (a
    folder) it also writes the match's whole run report there, as `report_name` says."""
    from app.match import play

    settings = Settings.model_validate_json(settings_json).model_copy(update={"seed": seed})
    start = time.perf_counter()
    try:
        report = play(settings)
        if reports is not None:
            write_json_atomic(Path(reports) / report_name(settings.team, seed), report)
        return summarize(report)
    except Exception as exc:  # recorded, not re-raised: one crash must not stop the others
        row = _crash_row(settings, seed, f"{type(exc).__name__}: {exc}",
                         round(time.perf_counter() - start, 2))
        row["traceback"] = traceback.format_exc(limit=8)
        return row


def aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    scores = [r["score"] for r in runs if r["error"] is None]
    violations = sum((r.get("safety") or {}).get("violations", 0) for r in runs)
    return {
        "mean": statistics.fmean(scores) if scores else 0.0,
        "median": statistics.median(scores) if scores else 0.0,
        "min": min(scores) if scores else 0,
        "max": max(scores) if scores else 0,
        "crashes": sum(1 for r in runs if r["error"] is not None),
        "violations": violations,
        "all_static": sum(1 for r in runs if (r.get("stacked") or {}).get("static", 0) >= 4),
        **_timing_and_calibration(runs),
        **_head_to_head(runs),
    }


def _spread(values: list[float]) -> dict[str, float] | None:
    """median, p95 and max of a sample (None when empty)."""
    if not values:
        return None
    ordered = sorted(values)
    p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]
    return {"median": statistics.median(ordered), "p95": p95, "max": ordered[-1]}


def _timing_and_calibration(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The mean match time to the last released block, and the distribution of the
    self-calibration's error against the true mount, over the runs that have them."""
    last = [r["last_block_s"] for r in runs if r.get("last_block_s") is not None]
    errors = [r["calibration_error"] for r in runs if r.get("calibration_error")]
    out: dict[str, Any] = {"last_block_s_mean": statistics.fmean(last) if last else None}
    if errors:
        out["calibration_mm"] = _spread([e["translation_mm"] for e in errors])
        out["calibration_deg"] = _spread([e["rotation_deg"] for e in errors])
    return out


def _head_to_head(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Head to head: the opponent's mean score and violations, wins, draws and losses."""
    played = [r for r in runs if r.get("opponent") is not None]
    if not played:
        return {}
    results = [r["result"] for r in played]
    return {
        "opponent_mean": statistics.fmean(r["opponent"]["score"] for r in played),
        "opponent_violations": sum((r["opponent"].get("safety") or {}).get("violations", 0)
                                   for r in played),
        "wins": results.count("win"), "draws": results.count("draw"),
        "losses": results.count("loss"),
    }


class Progress:
    """One updating bar on a terminal; a line per finished match otherwise."""

    def __init__(self, total: int, stream: TextIO | None = None):
        # sys.stderr as it is now (not as it was at import: tests and callers may replace it)
        self.total, self.done = total, 0
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()

    def step(self, row: dict[str, Any]) -> None:
        self.done += 1
        status = f"seed {row['seed']}: {row['score']}" + (" CRASH" if row["error"] else "")
        if self.tty:
            filled = int(30 * self.done / self.total)
            self.stream.write(
                f"\r[{'#' * filled}{'.' * (30 - filled)}] {self.done}/{self.total}  {status:<24}"
            )
            if self.done == self.total:
                self.stream.write("\n")
        else:
            self.stream.write(f"eval {self.done}/{self.total} {status}\n")
        self.stream.flush()

    def close(self) -> None:
        """End the bar's line early (an interrupted run)."""
        if self.tty and 0 < self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()


def run(
    settings: Settings,
    seeds: range,
    workers: int,
    worker: Callable[[str, int], dict[str, Any]] = _play_one,
    engine=None,
    reports: Path | None = None,
) -> dict[str, Any]:
    """All seeds' matches, one job `worker(settings_json, seed)` each, on `engine` (an entered
    app.commands.engines engine; default: a local pool of `workers`); the eval JSON of DESIGN
    section 5. With `reports` (an existing folder), `worker(settings_json, seed, reports=...)`
    also writes each match's run report there.

    Interrupted (Ctrl-C, SIGTERM): the finished rows only, `interrupted` true and the
    `cancelled` seeds."""
    from app.commands import engines

    if reports is not None:  # a module-level function and a str: picklable for any engine
        worker = functools.partial(worker, reports=str(reports))

    blob = settings.model_dump_json()
    bar = Progress(len(seeds))
    rows: dict[int, dict[str, Any]] = {}

    def record(seed: int, outcome: Any) -> None:
        if isinstance(outcome, engines.TaskError):
            outcome = _crash_row(settings, seed, outcome.message, None) | (
                {"traceback": outcome.traceback} if outcome.traceback else {})
        rows[seed] = outcome
        bar.step(outcome)

    jobs = {s: (blob, s) for s in seeds}
    deadline = STALL_FACTOR * settings.match.duration_s + STALL_MARGIN_S
    start = time.perf_counter()
    if engine is None:
        with engines.LocalEngine(workers) as local:
            finished, name = local.run(worker, jobs, record, deadline), local.describe()
    else:
        finished, name = engine.run(worker, jobs, record, deadline), engine.describe()
    runs = [rows[s] for s in seeds if s in rows]
    result: dict[str, Any] = {"runs": runs, "summary": aggregate(runs), "engine": name,
                              "wall_s": round(time.perf_counter() - start, 2)}
    if not finished:
        result["interrupted"] = True
        result["cancelled"] = [s for s in seeds if s not in rows]
        bar.close()
    return result


def table(result: dict[str, Any]) -> str:
    """A short terminal table of an eval result."""
    lines = [f"{'seed':>5} {'score':>7} {'static':>6} {'dyn':>4} {'match s':>8} {'wall s':>7}"
             "  error"]
    for r in result["runs"]:
        st = r.get("stacked") or {}
        opp = r.get("opponent")
        versus = "" if opp is None else f"  {r['result']} vs {opp['score']}"
        lines.append(
            f"{r['seed']:>5} {r['score']:>7} {st.get('static', 0):>6} {st.get('dynamic', 0):>4} "
            f"{_fmt(r.get('elapsed_s')):>8} {_fmt(r.get('wall_s')):>7}  {r['error'] or ''}{versus}"
            f"{_why(r)}"
        )
    s = result["summary"]
    if "wins" in s:
        lines.append(f"against the opponent: mean {s['opponent_mean']:.0f}, wins {s['wins']} "
                     f"draws {s['draws']} losses {s['losses']}, its violations "
                     f"{s['opponent_violations']}")
    lines.append(
        f"mean {s['mean']:.0f}  median {s['median']:.0f}  min {s['min']}  max {s['max']}  "
        f"all-4-static {s['all_static']}/{len(result['runs'])}  crashes {s['crashes']}  "
        f"violations {s['violations']}"
    )
    if s.get("last_block_s_mean") is not None:
        lines.append(f"last block released at {s['last_block_s_mean']:.1f} s (mean)")
    if s.get("calibration_mm"):
        mm, deg = s["calibration_mm"], s["calibration_deg"]
        lines.append(f"calibration error: {mm['median']:.2f} / {mm['p95']:.2f} / "
                     f"{mm['max']:.2f} mm and {deg['median']:.3f} / {deg['p95']:.3f} / "
                     f"{deg['max']:.3f} deg (median / p95 / max)")
    if result.get("wall_s"):
        n = len(result["runs"])
        lines.append(f"{n} matches in {result['wall_s']:.0f} s of wall time on "
                     f"{result.get('engine', '?')}: {60 * n / result['wall_s']:.2f} per minute")
    if result.get("interrupted"):
        lines.append(f"interrupted: seeds {result['cancelled']} cancelled")
    return "\n".join(lines)


def _why(row: dict[str, Any]) -> str:
    """For a row that is not a full tower: why it stopped and its first failure."""
    st = row.get("stacked") or {}
    if row.get("error") or st.get("static", 0) + st.get("dynamic", 0) >= 12:
        return ""
    first = (row.get("failure_reasons") or [""])[0]
    return (f"  stop: {row.get('stop_reason') or '-'}"
            + (f"; first failure: {first}" if first else ""))


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.1f}"
