"""The same matches under both physics engines: PyBullet and MuJoCo, side by side.

    .venv/bin/python benchmarks/engines.py --seeds 0:20 [--teams blue,red]
        [--profiles nominal,hardware] [--dir DIR] [--workers N] [--set dotted.key=value ...]

For every (profile, team) it plays the seeds with `--backend pybullet` and `--backend mujoco`
through `app.commands.eval` (one eval JSON per engine, profile and team in DIR, and the run
reports in DIR/reports/ENGINE_PROFILE; an eval JSON already in DIR is read, not played again, so
an interrupted run resumes), then prints per (profile, team) each engine's mean, violations,
crashes and mean time to the last block, and every seed on which the engines differ by a
block or more: a different number of blocks stacked, or scores more than MIN_BLOCK_POINTS
apart (the least a block is worth: a static block at the bottom, 10 x 25 mm). `--json FILE`
also writes the table's numbers.

Needs the `[mujoco]` extra. Compute charging follows the settings (`--set
sim.charge_compute=false` takes the machine's load out of the scores, for both engines alike).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ENGINES = ("pybullet", "mujoco")
MIN_BLOCK_POINTS = 250  # [points] 10 x 25 mm: a static block at level 1, the least a block scores


def eval_path(folder: Path, engine: str, profile: str, team: str) -> Path:
    return folder / f"{engine}_{profile}_{team}.json"


def play(folder: Path, engine: str, profile: str, team: str, seeds: range, workers: int,
         overrides: list[str]) -> dict[str, Any]:
    """One eval (read from DIR when it is there)."""
    path = eval_path(folder, engine, profile, team)
    if path.exists():
        return json.loads(path.read_text())
    from app.commands import eval as evaluation
    from app.files import write_json_atomic
    from settings import load_settings

    settings = load_settings(None, overrides, cli={"team": team, "backend": engine,
                                                   "profile": profile})
    reports = folder / "reports" / f"{engine}_{profile}"
    reports.mkdir(parents=True, exist_ok=True)
    result = evaluation.run(settings, seeds, workers, reports=reports)
    if result.get("interrupted"):
        raise KeyboardInterrupt
    write_json_atomic(path, result)
    return result


def _stacked(row: dict[str, Any]) -> int:
    s = row.get("stacked") or {}
    return int(s.get("static", 0)) + int(s.get("dynamic", 0))


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Per-engine summary of two evals of the same seeds, and the seeds that differ by a block
    or more (with what each engine's match said about it)."""
    out: dict[str, Any] = {}
    for name, ev in (("pybullet", a), ("mujoco", b)):
        s = ev["summary"]
        out[name] = {"mean": s["mean"], "violations": s["violations"], "crashes": s["crashes"],
                     "last_block_s": s.get("last_block_s_mean"), "n": len(ev["runs"])}
    rows_a = {r["seed"]: r for r in a["runs"]}
    rows_b = {r["seed"]: r for r in b["runs"]}
    differ = []
    for seed in sorted(set(rows_a) & set(rows_b)):
        ra, rb = rows_a[seed], rows_b[seed]
        if ra.get("error") or rb.get("error") or _stacked(ra) != _stacked(rb) or abs(
                (ra["score"] or 0) - (rb["score"] or 0)) > MIN_BLOCK_POINTS:
            differ.append({"seed": seed, **{
                name: {"score": r["score"], "stacked": _stacked(r), "error": r.get("error"),
                       "failures": r.get("failure_reasons"), "stop": r.get("stop_reason")}
                for name, r in (("pybullet", ra), ("mujoco", rb))}})
    out["differ"] = differ
    return out


def table(results: dict[tuple[str, str], dict[str, Any]]) -> str:
    lines = ["| profile | team | PyBullet mean | MuJoCo mean | violations (PB / MJ) | crashes "
             "(PB / MJ) | last block (PB / MJ) | seeds a block apart |",
             "|---|---|---|---|---|---|---|---|"]
    fmt_t = lambda v: "-" if v is None else f"{v:.1f} s"  # noqa: E731
    for (profile, team), c in results.items():
        p, m = c["pybullet"], c["mujoco"]
        lines.append(f"| {profile} | {team} | {p['mean']:,.0f} | {m['mean']:,.0f} | "
                     f"{p['violations']} / {m['violations']} | {p['crashes']} / {m['crashes']} | "
                     f"{fmt_t(p['last_block_s'])} / {fmt_t(m['last_block_s'])} | "
                     f"{', '.join(str(d['seed']) for d in c['differ']) or 'none'} |")
    for (profile, team), c in results.items():
        for d in c["differ"]:
            p, m = d["pybullet"], d["mujoco"]
            lines.append(f"- {profile} {team} seed {d['seed']}: PyBullet {p['score']} "
                         f"({p['stacked']} blocks; {p['error'] or p['failures']}), MuJoCo "
                         f"{m['score']} ({m['stacked']} blocks; {m['error'] or m['failures']})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", required=True, help="A:B, seeds A to B-1")
    ap.add_argument("--teams", default="blue,red")
    ap.add_argument("--profiles", default="nominal,hardware")
    ap.add_argument("--dir", default="engines-eval", help="eval JSONs and reports (made)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--json", help="also write the table's numbers here")
    args = ap.parse_args(argv)
    a, b = (int(x) for x in args.seeds.split(":"))
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    results: dict[tuple[str, str], dict[str, Any]] = {}
    try:
        for profile in args.profiles.split(","):
            for team in args.teams.split(","):
                evals = [play(folder, e, profile, team, range(a, b), args.workers,
                              args.overrides) for e in ENGINES]
                results[(profile, team)] = compare(*evals)
    except KeyboardInterrupt:
        print("interrupted: the evals finished so far are in", folder, file=sys.stderr)
        return 130
    print(table(results))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {f"{p}/{t}": c for (p, t), c in results.items()}, indent=1))
    means = [c[e]["mean"] for c in results.values() for e in ENGINES]
    print(f"mean over all: {statistics.fmean(means):,.0f}" if means else "no matches")
    return 0


if __name__ == "__main__":
    sys.exit(main())
