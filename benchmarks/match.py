"""Where one match's time goes: physics, rendering, perception, planning, the safety monitor,
and everything else (the state machine, streaming, compute charging's bookkeeping).

    .venv/bin/python benchmarks/match.py [match options of python -m app] [--json FILE]
    e.g. benchmarks/match.py --team red --seed 3 --profile hardware --set sim.renderer=tiny

It plays one match through `app.match.play` (vision on, compute charged unless `--set
sim.charge_compute=false`) with timers wrapped around the functions of each part, and prints
per part the wall time, the CPU time (`time.process_time`, less affected by other processes on
a shared machine), the calls and the time per call. Timers are exclusive: a part's time does
not include a nested part's (physics stepped inside a camera call counts as physics).
The timers cost about 2 us a call; the real-time factor is printed both for wall time and for
CPU time (match seconds per CPU second: what the machine reaches when it is not shared).
Physics is split by whether a block on our goal platform is awake (Bullet zeroes a sleeping
body's velocity; sampled every SAMPLE_STEPS steps).

Over many matches, against a baseline commit measured in the same run:

    .venv/bin/python benchmarks/match.py --seeds 0:10 --teams blue,red --baseline HEAD~3 --jobs 2

plays each (team, seed) in its own process (this file, run against a git worktree of the
baseline for its matches) and prints the medians of the real-time factors and of each part's
CPU time, and their ratios to the baseline's.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PARTS = ("physics (tower awake)", "physics (tower asleep)", "rendering", "camera effects",
         "perception", "planning", "safety monitor")
SAMPLE_STEPS = 12  # [steps] how often the tower's wakefulness is sampled
ROOT = Path(__file__).resolve().parents[1]


class Timers:
    """Exclusive wall and CPU timers per part (a part entered inside another pauses it)."""

    def __init__(self):
        self.wall = dict.fromkeys(PARTS, 0.0)
        self.cpu = dict.fromkeys(PARTS, 0.0)
        self.calls = dict.fromkeys(PARTS, 0)
        self._stack: list[list] = []  # [part, wall mark, cpu mark]

    def _pause_top(self, w: float, c: float) -> None:
        if self._stack:
            top = self._stack[-1]
            self.wall[top[0]] += w - top[1]
            self.cpu[top[0]] += c - top[2]

    def wrap(self, part: str, fn):
        def timed(*args, **kwargs):
            w, c = time.perf_counter(), time.process_time()
            self._pause_top(w, c)
            self._stack.append([part, w, c])
            self.calls[part] += 1
            try:
                return fn(*args, **kwargs)
            finally:
                w, c = time.perf_counter(), time.process_time()
                self._pause_top(w, c)
                self._stack.pop()
                if self._stack:
                    self._stack[-1][1], self._stack[-1][2] = w, c

        timed.__wrapped__ = fn
        return timed


def instrument(timers: Timers) -> None:
    """Wrap the functions of each part, wherever they were imported by name."""
    import motion.kinematics
    import motion.trajectory
    from app.perception.perception import Perception
    from app.backends.sim import imaging
    from app.backends.sim.camera import Renderer
    from app.backends.sim.monitor import SafetyMonitor
    from app.backends.sim.world import SimWorld

    awake = timers.wrap("physics (tower awake)", SimWorld.step)
    asleep = timers.wrap("physics (tower asleep)", SimWorld.step)
    state = {"n": 0, "awake": True}

    def step(world, n: int = 1):
        state["n"] += 1
        if state["n"] % SAMPLE_STEPS == 0:
            state["awake"] = _tower_awake(world)
        return (awake if state["awake"] else asleep)(world, n)

    SimWorld.step = step
    for name in ("render", "render_layers"):
        setattr(Renderer, name, timers.wrap("rendering", getattr(Renderer, name)))
    Perception.update = timers.wrap("perception", Perception.update)
    SafetyMonitor.check_state = timers.wrap("safety monitor", SafetyMonitor.check_state)
    swaps = {}
    for fn in ("inverse",):
        swaps[getattr(motion.kinematics, fn)] = timers.wrap("planning",
                                                              getattr(motion.kinematics, fn))
    for fn in ("plan_joint", "plan_line", "plan_chain", "validate"):
        orig = getattr(motion.trajectory, fn, None)
        if orig is not None:
            swaps[orig] = timers.wrap("planning", orig)
    for fn in ("add_noise", "blur", "flow_field", "paste_false_tag"):
        swaps[getattr(imaging, fn)] = timers.wrap("camera effects", getattr(imaging, fn))
    _import_users()
    for mod in list(sys.modules.values()):  # every module that imported one by name
        name = getattr(mod, "__name__", "") or ""
        if name.split(".")[0] not in ("app", "motion", "states"):
            continue
        for attr, value in list(vars(mod).items()):
            try:
                new = swaps.get(value)
            except TypeError:  # unhashable
                continue
            if new is not None:
                setattr(mod, attr, new)


def _tower_awake(world) -> bool:
    """Whether a block on our goal platform moves at all (a sleeping body's velocity is 0)."""
    from app.backends.sim import layout

    cx, cy = layout.goal_platform_xy(world.arena, world.settings.team)
    half = world.arena.platform_size / 2
    for b in world.blocks.values():
        (x, y, _), _ = world.p.getBasePositionAndOrientation(b.body)
        if abs(x - cx) < half and abs(y - cy) < half:
            v, w = world.p.getBaseVelocity(b.body)
            if any(v) or any(w):
                return True
    return False


def _import_users() -> None:
    """Import every module a match uses, so their by-name imports are found and swapped."""
    import app.backends.pybullet  # noqa: F401
    import app.match  # noqa: F401
    import app.match.safety  # noqa: F401
    import app.backends.sim.robot  # noqa: F401
    import states.actions  # noqa: F401
    import states.controller  # noqa: F401
    import states.skills  # noqa: F401
    import states.strategies  # noqa: F401


def main(argv=None) -> int:
    """Takes the match options of `python -m app` (--team, --seed, --strategy, --profile,
    --opponent, --set, ...) plus --json FILE; or --seeds A:B (--teams, --baseline, --jobs)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], add_help=False,
                                 allow_abbrev=False)  # --seed is the match's, not --seeds
    ap.add_argument("--json", type=Path, help="write the figures to this file")
    ap.add_argument("--seeds", help="A:B: many matches, each in its own process")
    ap.add_argument("--teams", default="blue,red", help="with --seeds: the teams")
    ap.add_argument("--baseline", help="with --seeds: a commit measured in the same run")
    ap.add_argument("--jobs", type=int, default=1, help="with --seeds: processes at once")
    args, rest = ap.parse_known_args(argv)
    if args.seeds:
        return many(args, rest)
    from app import cli

    match_args = cli.build_parser().parse_args(rest)
    if match_args.command is not None:
        raise SystemExit(
            f"benchmarks/match.py takes match options only, not {match_args.command!r}")
    settings = cli._load(match_args)

    timers = Timers()
    instrument(timers)
    from app.match import play

    w0, c0 = time.perf_counter(), time.process_time()
    report = play(settings)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0

    parts = {}
    for part in PARTS:
        parts[part] = {"wall_s": timers.wall[part], "cpu_s": timers.cpu[part],
                       "calls": timers.calls[part]}
    parts["other"] = {"wall_s": wall - sum(timers.wall.values()),
                      "cpu_s": cpu - sum(timers.cpu.values()), "calls": None}
    elapsed = report["elapsed_s"]
    out = {"team": settings.team, "seed": settings.seed, "strategy": report["strategy"],
           "score": report["score"], "violations": report["safety"]["violations"],
           "elapsed_s": elapsed, "wall_s": wall, "cpu_s": cpu,
           "real_time_factor_wall": elapsed / wall, "real_time_factor_cpu": elapsed / cpu,
           "charged_compute_s": report.get("charged_compute_s"), "parts": parts}
    print(f"{settings.team} seed {settings.seed} ({report['strategy']}): score {report['score']}, "
          f"{elapsed:.1f} s of match time in {wall:.1f} s wall ({elapsed / wall:.1f}x), "
          f"{cpu:.1f} s CPU ({elapsed / cpu:.1f}x), charged compute "
          f"{report.get('charged_compute_s')} s")
    print(f"{'part':<16} {'wall s':>8} {'wall %':>7} {'CPU s':>8} {'CPU %':>7} {'calls':>7} "
          f"{'CPU ms/call':>12}")
    for part, v in parts.items():
        per = "" if not v["calls"] else f"{1000 * v['cpu_s'] / v['calls']:.3f}"
        calls = "" if v["calls"] is None else str(v["calls"])
        print(f"{part:<16} {v['wall_s']:8.2f} {100 * v['wall_s'] / wall:6.1f}% "
              f"{v['cpu_s']:8.2f} {100 * v['cpu_s'] / cpu:6.1f}% {calls:>7} {per:>12}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


def _one(root: Path, script: Path, team: str, seed: int, rest: list[str]) -> dict:
    """One match in its own process over the code at `root`; its figures."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "m.json"
        cmd = [sys.executable, str(script), "--team", team, "--seed", str(seed), *rest,
               "--json", str(out)]
        subprocess.run(cmd, cwd=root, check=True, stdout=subprocess.DEVNULL)
        return json.loads(out.read_text())


def _medians(runs: list[dict]) -> dict:
    return {"real_time_factor_cpu": statistics.median(r["real_time_factor_cpu"] for r in runs),
            "real_time_factor_wall": statistics.median(r["real_time_factor_wall"] for r in runs),
            "cpu_s": statistics.median(r["cpu_s"] for r in runs),
            "score": statistics.median(r["score"] for r in runs),
            "violations": sum(r["violations"] for r in runs),
            "parts": {p: statistics.median(r["parts"].get(p, {}).get("cpu_s", 0.0) for r in runs)
                      for p in list(PARTS) + ["other"]}}


def many(args, rest: list[str]) -> int:
    """Every (team, seed), here and (with --baseline) at the baseline commit; the medians."""
    a, b = (int(x) for x in args.seeds.split(":"))
    teams = args.teams.split(",")
    cases = [(t, s) for t in teams for s in range(a, b)]
    trees: dict[str, Path] = {"here": ROOT}
    tmp = None
    if args.baseline:
        tmp = Path(tempfile.mkdtemp(prefix="bench-baseline-"))
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tmp),
                        args.baseline], check=True, stdout=subprocess.DEVNULL)
        shutil.copy(Path(__file__), tmp / "benchmarks" / "match.py")  # this file's timers
        trees["baseline"] = tmp
    try:
        jobs = [(name, root, t, s) for t, s in cases for name, root in trees.items()]
        with ThreadPoolExecutor(args.jobs) as pool:
            done = list(pool.map(lambda j: (j[0], _one(j[1], j[1] / "benchmarks" / "match.py",
                                                       j[2], j[3], rest)), jobs))
    finally:
        if tmp is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tmp)],
                           check=False)
    result = {name: _medians([r for n, r in done if n == name]) for name in trees}
    result["cases"] = [{"tree": n, **{k: r[k] for k in ("team", "seed", "score", "elapsed_s",
                                                         "cpu_s", "real_time_factor_cpu")}}
                       for n, r in done]
    print(f"{len(cases)} matches per tree ({', '.join(teams)}, seeds {a}-{b - 1}); medians:")
    names = list(trees)
    print(f"{'':<24}" + "".join(f"{n:>12}" for n in names)
          + ("" if len(names) == 1 else f"{'ratio':>10}"))
    rows = [("real-time factor (CPU)", "real_time_factor_cpu"),
            ("real-time factor (wall)", "real_time_factor_wall"), ("CPU s", "cpu_s"),
            ("score", "score"), ("violations (sum)", "violations")]
    for label, key in rows:
        vals = [result[n][key] for n in names]
        ratio = "" if len(vals) == 1 or not vals[1] else f"{vals[0] / vals[1]:10.2f}"
        print(f"{label:<24}" + "".join(f"{v:12.2f}" for v in vals) + ratio)
    for part in list(PARTS) + ["other"]:
        vals = [result[n]["parts"][part] for n in names]
        ratio = "" if len(vals) == 1 or not vals[1] else f"{vals[0] / vals[1]:10.2f}"
        print(f"{'  ' + part + ' CPU s':<24}" + "".join(f"{v:12.2f}" for v in vals) + ratio)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
