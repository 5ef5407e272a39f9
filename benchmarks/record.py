"""What seeing a match costs: the real-time factor of one match played plain, with --record
(video), with --log (Rerun) and with --report's traces, the same match each time.

    .venv/bin/python benchmarks/record.py [--team blue] [--seed 0] [--duration 60]
        [--strategy S] [--repeats 1] [--no-log] [--json FILE]

Compute charging is off so every variant plays the identical match (the same transitions:
checked), and the factor is match seconds per second of wall time and per CPU second (this
process and its children, e.g. ffmpeg): on a shared machine wall time also counts waiting for
a core, CPU time does not. Each variant's median over --repeats, and its ratio to the plain
match measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.match import play  # noqa: E402
from app.viz.setup import observers  # noqa: E402
from settings import load_settings  # noqa: E402


def _cpu() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _one(settings, folder: Path, variant: str) -> dict:
    kwargs = {"record": folder / "m.mp4"} if variant == "record" else {}
    if variant == "log":
        kwargs = {"log": folder / "m.rrd"}
    if variant == "traces":
        kwargs = {"trace": True}
    obs = observers(settings, **kwargs) if kwargs else None
    wall0, cpu0 = time.perf_counter(), _cpu()
    report = play(settings, None, obs)
    wall, cpu = time.perf_counter() - wall0, _cpu() - cpu0
    files = [p for p in folder.iterdir() if p.suffix in (".mp4", ".rrd")]
    size = sum(p.stat().st_size for p in files)
    for p in files:
        p.unlink()
    return {"elapsed_s": report["elapsed_s"], "wall_s": wall, "cpu_s": cpu,
            "rtf_wall": report["elapsed_s"] / wall, "rtf_cpu": report["elapsed_s"] / cpu,
            "file_mb": size / 1e6, "transitions": report["transitions"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--team", default="blue")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--strategy", default=None, help="default: the settings' (tower)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--no-log", action="store_true", help="skip the Rerun variant")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    settings = load_settings(None, ["sim.charge_compute=false"], cli={
        "team": args.team, "seed": args.seed, "duration": args.duration,
        "strategy": args.strategy})
    args.strategy = settings.strategy.name
    variants = ["plain", "record", "traces"] + ([] if args.no_log else ["log"])
    results: dict[str, list[dict]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for v in variants:  # interleaved: a load change on the machine hits every variant
                results[v].append(_one(settings, Path(tmp), v))
                print(f"{v:>7}: {results[v][-1]['elapsed_s']:.1f} s of match in "
                      f"{results[v][-1]['wall_s']:.1f} s wall", file=sys.stderr)
    same = all(r["transitions"] == results["plain"][0]["transitions"]
               for rs in results.values() for r in rs)
    rows = {}
    base = {k: statistics.median(r[k] for r in results["plain"]) for k in ("rtf_wall", "rtf_cpu")}
    print(f"{args.team} seed {args.seed} {args.strategy}, --duration {args.duration:g}, "
          f"{args.repeats} repeat(s), {os.cpu_count()} cores; same match in every variant: {same}")
    print(f"{'variant':>8} {'match s':>8} {'wall s':>7} {'cpu s':>7} {'RTF wall':>9} "
          f"{'RTF cpu':>8} {'vs plain (cpu)':>14} {'file MB':>8}")
    for v, rs in results.items():
        med = {k: statistics.median(r[k] for r in rs) for k in rs[0] if k != "transitions"}
        rows[v] = med
        print(f"{v:>8} {med['elapsed_s']:>8.1f} {med['wall_s']:>7.1f} {med['cpu_s']:>7.1f} "
              f"{med['rtf_wall']:>8.2f}x {med['rtf_cpu']:>7.2f}x "
              f"{med['rtf_cpu'] / base['rtf_cpu']:>13.2f}x {med['file_mb']:>8.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"same_match": same, "variants": rows}, indent=2))
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
