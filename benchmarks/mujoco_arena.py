"""Benchmark of the MuJoCo backend against PyBullet's: physics of the full arena, a settled
12-block tower, and wrist-camera frames, in CPU time (the machine is shared: wall time lies).
(Not named mujoco.py: a script's folder comes first on sys.path and would shadow the package.)

    .venv/bin/python benchmarks/mujoco_arena.py [--seconds S] [--frames N] [--json FILE]

Issue 34's measurements: the full arena about 75 ms of CPU per simulated second (about
PyBullet's), a 640 x 480 frame 58-95 ms on llvmpipe without shadows.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from settings.model import Settings  # noqa: E402

TOWER = [f"cube{i}_static" for i in range(4)] + [f"cube{i}_dynamic" for i in range(8, 16)]


def _cpu(f) -> float:
    t0 = time.process_time()
    f()
    return time.process_time() - t0


def _tower(world) -> None:
    """The 12 blocks stacked on blue's goal platform (START_OVERLAP into each other)."""
    from app.backends.mj import params
    from app.backends.sim import layout

    a = world.arena
    x, y = layout.goal_platform_xy(a, "blue")
    for k, name in enumerate(TOWER):
        T = np.eye(4)
        T[:3, 3] = (x, y, a.platform_height + a.block_size * (k + 0.5)
                    - params.START_OVERLAP * (k + 1))
        world.place_block(name, T)


def bench(seconds: float, frames: int) -> dict:
    from app.backends.mj.camera import MjRenderer
    from app.backends.mj.world import MjWorld
    from app.backends.sim import SimWorld, layout
    from app.backends.sim.camera import Renderer
    from motion import kinematics, panda

    s = Settings()
    out: dict = {}
    build = time.process_time()
    with MjWorld(s) as w:
        out["mujoco_build_cpu_s"] = round(time.process_time() - build, 3)
        n = int(seconds / w.dt)
        out["mujoco_arena_ms_per_sim_s"] = round(1000 * _cpu(lambda: w.step(n)) / seconds, 1)
        _tower(w)
        w.step(int(0.5 / w.dt))
        out["mujoco_tower_ms_per_sim_s"] = round(1000 * _cpu(lambda: w.step(n)) / seconds, 1)
        T = layout.T_world_base(w.arena, "blue") @ kinematics.forward(panda.Q_NEUTRAL) \
            @ panda.T_EE_CAMERA
        r = MjRenderer(w, "blue", s.sim.camera_width, s.sim.camera_height, s.sim.camera_hfov_deg)
        out["mujoco_first_frame_cpu_s"] = round(_cpu(lambda: r.render(T)), 3)
        out["mujoco_frame_cpu_ms"] = round(
            1000 * _cpu(lambda: [r.render(T) for _ in range(frames)]) / frames, 1)
        r.close()
    with SimWorld(s) as w:
        n = int(seconds / w.dt)
        out["pybullet_arena_ms_per_sim_s"] = round(1000 * _cpu(lambda: w.step(n)) / seconds, 1)
        T = layout.T_world_base(w.arena, "blue") @ kinematics.forward(panda.Q_NEUTRAL) \
            @ panda.T_EE_CAMERA
        r = Renderer(w.p, s.sim.camera_width, s.sim.camera_height, s.sim.camera_hfov_deg)
        out["pybullet_frame_cpu_ms"] = round(
            1000 * _cpu(lambda: [r.render(T) for _ in range(frames)]) / frames, 1)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="[s] simulated per measurement")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    out = bench(args.seconds, args.frames)
    for k, v in out.items():
        print(f"{k:32s} {v}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
