"""How right perception was: believed block poses against ground truth (simulation only).

Feeds the run report's `perception` section (DESIGN section 5): centre distance and rotation
angle modulo the cube's symmetries (for a resting block, its yaw error).
"""

from __future__ import annotations

import math

import numpy as np

from app.perception.rotations import angle_modulo_symmetry
from states.blackboard import Detection


def summary(x: list[float]) -> dict:
    if not x:
        return {"median": None, "p95": None, "n": 0}
    a = np.asarray(x, dtype=float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "n": int(a.size)}


def belief_errors(believed: dict[str, Detection], truth: dict[str, np.ndarray]) -> dict:
    """{"position_error_mm": {median, p95, n}, "yaw_error_deg": {...}} over the blocks in both.

    `truth` maps names to ground-truth T_base_block at the detections' times.
    """
    pos, rot = [], []
    for name, d in believed.items():
        if name in truth:
            mm, deg = pose_errors(d.T_base_block, truth[name])
            pos.append(mm)
            rot.append(deg)
    return {"position_error_mm": summary(pos), "yaw_error_deg": summary(rot)}


def pose_errors(T_believed: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(centre distance [mm], rotation angle modulo the cube's symmetries [deg])."""
    mm = 1000.0 * float(np.linalg.norm(T_believed[:3, 3] - T_true[:3, 3]))
    return mm, math.degrees(angle_modulo_symmetry(T_believed[:3, :3], T_true[:3, :3]))
