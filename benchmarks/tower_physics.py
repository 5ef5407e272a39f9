"""Why a match's physics step costs 2-4x a quiet one: the cost of a tower that is awake.

    .venv/bin/python benchmarks/tower_physics.py [--levels N] [--seconds S] [--json FILE]
    .venv/bin/python benchmarks/tower_physics.py --creep [--gap S]     # the early sleep's bound

Builds the arena (both Pandas standing still), stacks N blocks on the blue goal platform and
times physics steps (CPU time, `time.process_time`) in three phases: the first seconds after
the stack is built (awake: Bullet puts a body to sleep only after 2 s below its sleep
threshold), the same stack woken every second (as a match does: every place, and the hand
near the tower, wakes it), and the stack left alone (asleep). For each solver setting it also
prints how far the top block crept from the column, because the solver's iterations are what
keeps a 12-block tower standing (NOTES: 50 iterations topple it; 150 mostly stand).

A match keeps the tower awake for about 3.5 s per placed block (lower, release, retreat, then
the 2 s sleep timer): a third of a 140 s match with 12 blocks, at about 1.5 ms a step instead
of 0.1 ms asleep. That, not the camera, bounds a tower match's real-time factor.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import pybullet as pb  # noqa: E402

from app.backends.sim import SimWorld, layout  # noqa: E402
from settings.model import Settings  # noqa: E402

VARIANTS = {  # label -> PyBullet engine parameters on top of the arena's
    "arena (150 iterations, residual 1e-7)": {},
    "100 iterations": {"numSolverIterations": 100},
    "residual 1e-5": {"solverResidualThreshold": 1e-5},
}
JITTER_M = 0.002  # [m] 1-sigma placement error of each stacked block (a placed tower's)


def stack(world: SimWorld, levels: int, seed: int = 0) -> list[str]:
    """`levels` blocks on the blue goal platform, each JITTER_M off the column; their names."""
    a = world.arena
    x, y = layout.goal_platform_xy(a, "blue")
    top = world.goal_top["blue"]
    rng = np.random.default_rng(seed)
    names = sorted(world.blocks, key=lambda n: world.blocks[n].block)[:levels]
    for i, name in enumerate(names):
        T = np.eye(4)
        T[:3, 3] = (x + rng.normal(0, JITTER_M), y + rng.normal(0, JITTER_M),
                    top + a.block_size * (i + 0.5) + 0.0005)
        world.place_block(name, T)
    return names


def _ms_per_step(world: SimWorld, steps: int, wake: list[str] | None = None) -> float:
    period = int(round(1.0 / world.dt))
    c = time.process_time()
    done = 0
    while done < steps:
        if wake:
            for n in wake:
                world.p.changeDynamics(world.blocks[n].body, -1,
                                       activationState=pb.ACTIVATION_STATE_WAKE_UP)
        n = min(period, steps - done)
        world.step(n)
        done += n
    return 1000 * (time.process_time() - c) / steps


def measure(levels: int, seconds: float, params: dict) -> dict:
    s = Settings()
    with SimWorld(s) as world:
        if params:
            world.p.setPhysicsEngineParameter(**params)
        names = stack(world, levels)
        steps = int(round(seconds / world.dt))
        first = _ms_per_step(world, int(round(1.5 / world.dt)))
        woken = _ms_per_step(world, steps, wake=names)
        world.step(int(round(3.0 / world.dt)))  # the sleep timer runs out
        asleep = _ms_per_step(world, steps)
        x, y = layout.goal_platform_xy(s.arena, "blue")
        top = world.block_pose(names[-1])[:3, 3]
        return {"first_ms": first, "woken_ms": woken, "asleep_ms": asleep,
                "top_off_mm": 1000 * float(np.hypot(top[0] - x, top[1] - y))}


CREEP_DROP_M = 0.003  # [m] each block is let go this far above the top (a release)
SLEEP_VARIANTS = {"Bullet's 2 s timer only": 0.0, "early sleep (sim.sleep_after_s 0.25)": 0.25}


def creep(after_s: float, levels: int, gap_s: float, seed: int = 0) -> dict:
    """A tower built as a match builds it: one block every gap_s [s], each let go
    CREEP_DROP_M above the top with the placements' jitter, the tower left standing to the
    end. Creep: how far each block moved from where it lay 1 s after its place."""
    s = Settings().model_copy(deep=True)
    s.sim.sleep_after_s = after_s
    a = s.arena
    with SimWorld(s) as world:
        x, y = layout.goal_platform_xy(a, "blue")
        rng = np.random.default_rng(seed)
        names = sorted(world.blocks, key=lambda n: world.blocks[n].block)[:levels]
        settled = {}
        c = time.process_time()
        for i, name in enumerate(names):
            T = np.eye(4)
            T[:3, 3] = (x + rng.normal(0, JITTER_M), y + rng.normal(0, JITTER_M),
                        world.goal_top["blue"] + a.block_size * (i + 0.5) + CREEP_DROP_M)
            world.place_block(name, T)
            world.step(int(round(1.0 / world.dt)))
            settled[name] = world.block_pose(name)[:3, 3].copy()
            world.step(int(round((gap_s - 1.0) / world.dt)))
        cpu = time.process_time() - c
        moved = {n: 1000 * float(np.linalg.norm(world.block_pose(n)[:3, 3] - settled[n]))
                 for n in names}
        top = world.block_pose(names[-1])[:3, 3]
        return {"top_creep_mm": moved[names[-1]], "max_creep_mm": max(moved.values()),
                "top_off_column_mm": 1000 * float(np.hypot(top[0] - x, top[1] - y)),
                "standing": bool(top[2] > world.goal_top["blue"] + a.block_size * (levels - 1)),
                "cpu_ms_per_step": 1000 * cpu / (levels * gap_s / world.dt)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--creep", action="store_true",
                    help="build the tower block by block, with and without the early sleep")
    ap.add_argument("--gap", type=float, default=10.0, help="--creep: seconds between places")
    ap.add_argument("--seeds", type=int, default=3, help="--creep: jitter seeds")
    ap.add_argument("--levels", type=int, default=12, help="blocks in the stack (default 12)")
    ap.add_argument("--seconds", type=float, default=5.0, help="per phase [s] (default 5)")
    ap.add_argument("--json", metavar="FILE", help="write the rows as JSON")
    args = ap.parse_args(argv)
    rows = {}
    if args.creep:
        print(f"{'variant':40s} {'top creep':>10s} {'max creep':>10s} {'top off':>8s} "
              f"{'ms/step':>8s} standing")
        for label, after in SLEEP_VARIANTS.items():
            runs = [creep(after, args.levels, args.gap, seed) for seed in range(args.seeds)]
            rows[label] = runs
            for r in runs:
                print(f"{label:40s} {r['top_creep_mm']:7.2f} mm {r['max_creep_mm']:7.2f} mm "
                      f"{r['top_off_column_mm']:5.1f} mm {r['cpu_ms_per_step']:8.3f} "
                      f"{r['standing']}")
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=2))
        return 0
    print(f"{'solver':40s} {'first 1.5 s':>12s} {'woken':>8s} {'asleep':>8s}  top off column")
    for label, params in VARIANTS.items():
        r = measure(args.levels, args.seconds, params)
        rows[label] = r
        print(f"{label:40s} {r['first_ms']:9.3f} ms {r['woken_ms']:5.3f} ms "
              f"{r['asleep_ms']:5.3f} ms  {r['top_off_mm']:.1f} mm")
    print("(CPU ms per physics step at 240 Hz, both Pandas and 16 blocks in the arena)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
