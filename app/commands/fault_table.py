"""`python -m app eval --faults --seeds A:B`: the fault table (issue 33). Every fault of `TABLE`
(or each `--fault` given, as the table's rows) is played on the same seeds as a baseline without
it, for both teams, on one local pool; seed i plays the row's i-th time (cycling), so a few
seeds see a fault at a few moments of the match.

Per row: the matches, the mean score and the mean and worst score lost against the same team
and seed without the fault, how many injections the controller noticed and how fast (from the
injection, and for the camera from its first request after it), the Recover entries, the blocks
the fault took that the tower lost, crashes, hangs (a match given up by the pool's stall
deadline, or one that ran past its time plus a minute) and safety violations.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

from app.commands import eval as evaluation
from settings.model import Settings

# fault -> its forms, one per time (seed i plays form i % len). The times fall where each fault
# has something to act on in a solo match: statics are picked about 17-37 s, the turntable's
# blocks about 37-135 s; the tower stands from about 20 s.
TABLE: dict[str, tuple[str, ...]] = {
    "camera_freeze": ("camera_freeze@20:10", "camera_freeze@50:10:restamp",
                      "camera_freeze@80:10"),
    "camera_blackout": ("camera_blackout@25:10", "camera_blackout@60:10",
                        "camera_blackout@95:10"),
    "turntable_stall": ("turntable_stall@45:10", "turntable_stall@75:10",
                        "turntable_stall@105:10"),
    "tower_bump": ("tower_bump@60", "tower_bump@90", "tower_bump@120"),
    "block_nudge": ("block_nudge@22:0.05", "block_nudge@26:0.05", "block_nudge@30:0.05"),
    "grasp_slip": ("grasp_slip@2", "grasp_slip@5", "grasp_slip@8"),
    "arm_stop": ("arm_stop@30:5", "arm_stop@65:5", "arm_stop@100:5"),
    "compute_stall": ("compute_stall@30:5", "compute_stall@60:5", "compute_stall@90:5"),
}
TEAMS = ("blue", "red")
HANG_MARGIN_S = 60.0  # [s] a match running this long past its time (plus overtime) hangs
BASELINE = "none"


def table_rows(given: list[str]) -> dict[str, tuple[str, ...]]:
    """The table's rows: TABLE, or one row per fault the settings list (`--fault`)."""
    if not given:
        return dict(TABLE)
    return {spec: (spec,) for spec in given}


def run(settings: Settings, seeds: range, workers: int, reports: Path | None = None
        ) -> dict[str, Any]:
    """Every row x team x seed, and the baseline, on one local pool; the table JSON."""
    from app.commands import engines

    rows = table_rows(list(settings.faults))
    jobs: dict[tuple, tuple] = {}
    for team in TEAMS:
        for i, seed in enumerate(seeds):
            for name, forms in [(BASELINE, ("",))] + list(rows.items()):
                spec = forms[i % len(forms)]
                s = settings.model_copy(update={"team": team, "faults": [spec] if spec else []})
                folder = None
                if reports is not None:
                    folder = reports / _folder(name)
                    folder.mkdir(parents=True, exist_ok=True)
                jobs[(name, team, seed)] = (s.model_dump_json(), seed,
                                            None if folder is None else str(folder))
    results: dict[tuple, dict[str, Any]] = {}

    def record(key: tuple, outcome: Any) -> None:
        if isinstance(outcome, engines.TaskError):
            name, team, seed = key
            outcome = evaluation._crash_row(settings.model_copy(update={"team": team}), seed,
                                            outcome.message, None)
        outcome["fault_row"] = key[0]
        results[key] = outcome

    deadline = evaluation.STALL_FACTOR * settings.match.duration_s + evaluation.STALL_MARGIN_S
    start = time.perf_counter()
    with engines.LocalEngine(workers) as local:
        finished = local.run(evaluation._play_one, jobs, record, deadline)
    runs = [results[k] for k in jobs if k in results]
    out: dict[str, Any] = {"rows": summarize(runs, list(rows), settings), "runs": runs,
                           "wall_s": round(time.perf_counter() - start, 2),
                           "seeds": [seeds.start, seeds.stop]}
    if not finished:
        out["interrupted"] = True
        out["cancelled"] = [list(k) for k in jobs if k not in results]
    return out


def _folder(name: str) -> str:
    return name.replace("@", "_at_").replace(":", "_")


def _hung(row: dict[str, Any], settings: Settings) -> bool:
    if row.get("error"):
        return "TimeoutError" in row["error"]
    limit = settings.match.duration_s + HANG_MARGIN_S + 30.0  # 30 s: any strategy's overtime
    return (row.get("elapsed_s") or 0.0) > limit


def summarize(runs: list[dict[str, Any]], names: list[str], settings: Settings
              ) -> list[dict[str, Any]]:
    """One summary per table row (the baseline first): see the module doc."""
    base = {(r["team"], r["seed"]): r["score"] for r in runs
            if r["fault_row"] == BASELINE and r.get("error") is None}
    out = []
    for name in [BASELINE] + names:
        mine = [r for r in runs if r["fault_row"] == name]
        ok = [r for r in mine if r.get("error") is None]
        lost = [base[(r["team"], r["seed"])] - r["score"] for r in ok
                if (r["team"], r["seed"]) in base]
        faults = [f for r in ok for f in (r.get("faults") or [])]
        applied = [f for f in faults if f.get("injected_t") is not None and "skipped" not in f]
        noticed = [f for f in applied if f.get("noticed_t") is not None]
        latency = [f["notice_latency_s"] for f in noticed]
        from_request = [round(f["noticed_t"] - f["first_request_t"], 3) for f in noticed
                        if f.get("first_request_t") is not None]
        out.append({
            "fault": name,
            "matches": len(mine),
            "mean": statistics.fmean([r["score"] for r in ok]) if ok else 0.0,
            "lost_mean": statistics.fmean(lost) if lost else 0.0,
            "lost_max": max(lost) if lost else 0,
            "applied": len(applied),
            "skipped": len(faults) - len(applied),
            "noticed": len(noticed),
            "notice_s_median": statistics.median(latency) if latency else None,
            "notice_s_max": max(latency) if latency else None,
            "notice_from_request_s_max": max(from_request) if from_request else None,
            "recoveries_mean": (statistics.fmean([r.get("recoveries", 0) for r in ok])
                                if ok else 0.0),
            "blocks_lost": sum(1 for f in applied if (f.get("cost") or {}).get("block_lost")),
            "crashes": sum(1 for r in mine if r.get("error") and not _hung(r, settings)),
            "hangs": sum(1 for r in mine if _hung(r, settings)),
            "violations": sum((r.get("safety") or {}).get("violations", 0) for r in ok),
        })
    return out


def table(result: dict[str, Any]) -> str:
    """The terminal table."""
    head = (f"{'fault':<24} {'n':>3} {'mean':>7} {'lost':>7} {'worst':>6} {'noticed':>9} "
            f"{'notice s':>9} {'recov':>5} {'blocks':>6} {'crash':>5} {'hang':>4} {'viol':>4}")
    lines = [head]
    for r in result["rows"]:
        seen = f"{r['noticed']}/{r['applied']}" if r["fault"] != BASELINE else "-"
        med = r["notice_s_median"]
        lines.append(
            f"{r['fault']:<24} {r['matches']:>3} {r['mean']:>7.0f} {r['lost_mean']:>7.0f} "
            f"{r['lost_max']:>6} {seen:>9} {'-' if med is None else f'{med:.2f}':>9} "
            f"{r['recoveries_mean']:>5.1f} {r['blocks_lost']:>6} {r['crashes']:>5} "
            f"{r['hangs']:>4} {r['violations']:>4}")
    lines.append(f"{len(result['runs'])} matches in {result['wall_s']:.0f} s of wall time")
    if result.get("interrupted"):
        lines.append(f"interrupted: {len(result['cancelled'])} matches cancelled")
    return "\n".join(lines)
