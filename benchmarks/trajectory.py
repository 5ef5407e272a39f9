"""Planning time per move and durations of typical pick-and-place moves.

Run: .venv/bin/python benchmarks/trajectory.py   (a benchmark, not a test: numbers are noisy)
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from motion import grasp, kinematics, panda
from motion.trajectory import Limits, plan_joint, plan_line, validate

DT = 1 / 240  # [s]
MOVES = 200  # random joint moves timed
LINES = 40  # random Cartesian lines timed
LIMIT_SETS = {
    "full": Limits.scaled(1.0, 1.0, 1.0),
    "settings default (1.0 / 0.5 / 0.1)": Limits.scaled(1.0, 0.5, 0.1),
    "scaled (0.3 / 0.2 / 0.2)": Limits.scaled(0.3, 0.2, 0.2),
}
STATIC_XY = (0.562, 0.169)  # [m] blue static platform
GOAL_XY = (0.562, -0.169)  # [m] blue goal platform
SCAN_Z = 0.50  # [m] TCP height of the scan pose over the static platform
TOWER_LEVELS = (0, 6, 7, 9, 11)  # stack levels whose pick and place is timed (family by reach)


def _ms(samples: list[float]) -> str:
    median, p95 = 1e3 * statistics.median(samples), 1e3 * np.percentile(samples, 95)
    return f"median {median:.3f} ms, p95 {p95:.3f} ms"


def _down(x, y, z, yaw=0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, z)
    return T


def bench_joint(rng, limits) -> tuple[list[float], list[float]]:
    mid, half = (panda.Q_MIN + panda.Q_MAX) / 2, (panda.Q_MAX - panda.Q_MIN) / 2
    plan_t, check_t = [], []
    for _ in range(MOVES):
        q0, q1 = (mid + 0.8 * half * rng.uniform(-1, 1, 7) for _ in range(2))
        t0 = time.perf_counter()
        traj = plan_joint(q0, q1, limits, DT)
        t1 = time.perf_counter()
        validate(traj, limits, floor_z=-np.inf)
        plan_t.append(t1 - t0)
        check_t.append(time.perf_counter() - t1)
    return plan_t, check_t


def bench_lines(rng, limits) -> list[float]:
    out = []
    for i in range(LINES):
        x, y, z = rng.uniform(0.4, 0.65), rng.uniform(-0.25, 0.25), rng.uniform(0.25, 0.45)
        yaw = rng.uniform(-1.0, 1.0)
        q0 = kinematics.inverse(_down(x, y, z, yaw), panda.Q_NEUTRAL)
        dz = -0.05 if i % 2 else 0.10  # the descend and the lift
        t0 = time.perf_counter()
        plan_line(q0, _down(x, y, z + dz, yaw), limits, DT)
        out.append(time.perf_counter() - t0)
    return out


def pick_and_place(limits, level: int = 2) -> tuple[str, list[tuple[str, float, float]]]:
    """The grasp family and (name, planning [s], duration [s]) of each move of a pick and place."""
    q_scan = kinematics.inverse(_down(*STATIC_XY, SCAN_Z), panda.Q_NEUTRAL)
    T_block = np.eye(4)
    T_block[:3, 3] = (STATIC_XY[0] + 0.03, STATIC_XY[1] - 0.02, 0.225)
    T_block[:3, :3] = _down(0, 0, 0, 0.4)[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    pick, place = grasp.choose_pick_and_place(T_block, level, GOAL_XY, q_scan)
    steps = [
        ("scan -> pre-grasp (joint)", lambda: plan_joint(q_scan, pick.q_pre, limits, DT)),
        ("descend 5 cm (line)", lambda: plan_line(pick.q_pre, pick.T_grasp, limits, DT)),
        ("lift 10 cm (line)", lambda: plan_line(pick.q_grasp, pick.T_retract, limits, DT)),
        ("transit to goal (joint)", lambda: plan_joint(pick.q_retract, place.q_pre, limits, DT)),
        ("lower 10 cm (line)", lambda: plan_line(place.q_pre, place.T_place, limits, DT)),
    ]
    out = []
    for name, plan in steps:
        t0 = time.perf_counter()
        traj = plan()
        t1 = time.perf_counter()
        validate(traj, limits)
        out.append((name, t1 - t0, traj.duration))
    return pick.family, out


def main() -> None:
    rng = np.random.default_rng(0)
    for label, limits in LIMIT_SETS.items():
        print(f"== limits: {label} (velocity / acceleration / jerk scale)")
        plan_t, check_t = bench_joint(rng, limits)
        print(f"joint move planning ({MOVES} random):   {_ms(plan_t)}")
        print(f"joint move validation:               {_ms(check_t)}")
        print(f"Cartesian line planning ({LINES}, 5-10 cm): {_ms(bench_lines(rng, limits))}")
        total = 0.0
        for name, plan_s, duration in pick_and_place(limits)[1]:
            total += duration
            print(f"  {name:28s} duration {duration:6.3f} s   planned in {1e3 * plan_s:6.2f} ms")
        print(f"  {'pick and place, moves only':28s} duration {total:6.3f} s")
        for level in TOWER_LEVELS:
            family, moves = pick_and_place(limits, level)
            total = sum(d for _, _, d in moves)
            print(f"  level {level:2d} ({family:6s}) moves only   duration {total:6.3f} s")


if __name__ == "__main__":
    main()
