"""Rotations of a cube: its 24 symmetries, averaging modulo them, gravity snapping (pure numpy).

A cube looks the same after any of 24 rotations (signed permutation matrices with det +1), so
two estimates of one block may differ by such a symmetry when the faces behind them are not
told apart. Averages here align every rotation to a reference by the nearest symmetry, then
take the chordal mean (the SVD projection of the summed matrices); Euler angles never appear.
"""

from __future__ import annotations

import itertools
import math

import numpy as np


def _cube_symmetries() -> np.ndarray:
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            S = np.zeros((3, 3))
            for row, (col, sign) in enumerate(zip(perm, signs)):
                S[row, col] = sign
            if np.linalg.det(S) > 0:
                out.append(S)
    return np.array(out)


CUBE_SYMMETRIES = _cube_symmetries()  # (24, 3, 3): R and R @ S describe the same cube


def rot_z(angle: float) -> np.ndarray:
    """Rotation about +z by `angle` [rad], (3, 3)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def angle_between(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """[rad] angle of the rotation taking Ra to Rb."""
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(math.acos(min(1.0, max(-1.0, c))))


def nearest_symmetry(R: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """The R @ S (S a cube symmetry) closest to R_ref."""
    # trace(R_ref^T R S) is largest for the closest; one einsum over the 24 candidates.
    M = R_ref.T @ R
    scores = np.einsum("ij,kji->k", M, CUBE_SYMMETRIES)
    return R @ CUBE_SYMMETRIES[int(np.argmax(scores))]


def pairwise_symmetric_cosines(Rs: np.ndarray) -> np.ndarray:
    """(N, N) cos of the angle between every pair of (N, 3, 3) rotations, modulo symmetry."""
    M = np.einsum("aji,bjk->abik", Rs, Rs)  # Ra^T Rb
    traces = np.einsum("abij,sji->abs", M, CUBE_SYMMETRIES).max(axis=2)
    return np.clip((traces - 1.0) / 2.0, -1.0, 1.0)


def angle_modulo_symmetry(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """[rad] smallest angle between Ra and Rb once cube symmetries are allowed."""
    return angle_between(nearest_symmetry(Ra, Rb), Rb)


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation nearest to a 3 x 3 matrix (Frobenius norm)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def chordal_mean(Rs, weights=None, R_ref: np.ndarray | None = None, symmetric: bool = True):
    """Weighted chordal mean of rotations, each first aligned to R_ref by the nearest symmetry.

    R_ref defaults to the first rotation; with symmetric=False no alignment is done.
    """
    Rs = [np.asarray(R, dtype=float) for R in Rs]
    if not Rs:
        raise ValueError("chordal_mean needs at least one rotation")
    w = np.ones(len(Rs)) if weights is None else np.asarray(weights, dtype=float)
    ref = Rs[0] if R_ref is None else R_ref
    M = np.zeros((3, 3))
    for R, wi in zip(Rs, w):
        M += wi * (nearest_symmetry(R, ref) if symmetric else R)
    return project_to_rotation(M)


def up_axis(R: np.ndarray) -> tuple[int, float, float]:
    """(axis index, sign, tilt [rad]) of the block axis closest to the base's +z."""
    zs = R[2, :]  # z components of the block's x, y, z axes
    i = int(np.argmax(np.abs(zs)))
    sign = 1.0 if zs[i] > 0 else -1.0
    return i, sign, float(math.acos(min(1.0, abs(zs[i]))))


def snap_upright(R: np.ndarray) -> np.ndarray:
    """R with its most vertical axis turned exactly onto +z by the smallest rotation."""
    i, sign, tilt = up_axis(R)
    a = sign * R[:, i]
    if tilt < 1e-12:
        return R.copy()
    axis = np.cross(a, [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    Rfix = np.eye(3) + math.sin(tilt) * K + (1 - math.cos(tilt)) * K @ K
    return Rfix @ R


def canonical_rotation(R: np.ndarray) -> np.ndarray:
    """The one representative of R's 24 symmetric twins: z most up, x nearest base +x."""
    cands = R @ CUBE_SYMMETRIES
    # Highest z.z first, then highest x.x; ties broken by index (stable).
    score = cands[:, 2, 2] * 10.0 + cands[:, 0, 0]
    return cands[int(np.argmax(score))]


def canonical_pose(T: np.ndarray) -> np.ndarray:
    """T with its rotation replaced by `canonical_rotation` (same cube, same space)."""
    out = np.array(T, dtype=float)
    out[:3, :3] = canonical_rotation(out[:3, :3])
    return out
