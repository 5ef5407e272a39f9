"""How right perception was: believed block poses against ground truth (simulation only).

Feeds the run report's `perception` section (DESIGN section 5): centre distance and rotation
angle modulo the cube's symmetries (for a resting block, its yaw error).
"""

from __future__ import annotations

import math

import numpy as np

from app.perception.rotations import angle_modulo_symmetry


def summary(x: list[float]) -> dict:
    if not x:
        return {"median": None, "p95": None, "n": 0}
    a = np.asarray(x, dtype=float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "n": int(a.size)}


def pose_errors(T_believed: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(centre distance [mm], rotation angle modulo the cube's symmetries [deg])."""
    mm = 1000.0 * float(np.linalg.norm(T_believed[:3, 3] - T_true[:3, 3]))
    return mm, math.degrees(angle_modulo_symmetry(T_believed[:3, :3], T_true[:3, :3]))
