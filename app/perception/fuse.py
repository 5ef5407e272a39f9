"""Fusion: a block's faces in one frame (`estimate_block`), a block across frames (`BlockTrack`).

In one frame every tag offers two IPPE hypotheses of the block pose. The hypothesis agreed on
by most tags (modulo the cube's symmetries; a resting block, most upright, breaks ties) is the
reference; each tag keeps its hypothesis nearest to it, and tags still further than
AGREE_ROT away (an IPPE flip of 20-60 degrees, a misread face) are dropped. A block resting on
a known surface is then refined from the kept tags' corners (x, y, yaw at a known height),
others in 6 DoF. Across frames, a track keeps its recent estimates (propagated with the
turntable when on it) and fuses those that agree with the newest confirmed one: Huber mean of
positions, chordal mean of rotations.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from app.perception.detect import TagObservation
from app.perception.refine import refine_free, refine_resting, top_face_pose
from app.perception.regions import Regions
from app.perception.rotations import (
    angle_modulo_symmetry, chordal_mean, nearest_symmetry, pairwise_symmetric_cosines, rot_z,
    up_axis,
)
from app.tags import T_block_tag

AGREE_ROT = math.radians(12.0)  # [rad] tags of one block agreeing on its rotation
REPROJ_ADMIT_PX = 2.0  # [px] an IPPE hypothesis worse than this is not considered
RESTING_TILT = math.radians(20.0)  # [rad] a block tilted less than this may rest flat
RESTING_Z_TOL = 0.020  # [m] centre height within this of a known resting height: it rests
TOP_FACE_TILT = math.radians(25.0)  # [rad] a tag this close to +z is taken as the top face
REFINE_MAX_PX = 2.5  # [px] a refined fit worse than this is not trusted
TRACK_POS_TOL = 0.010  # [m] two estimates of a block farther apart than this disagree
TRACK_ROT_TOL = math.radians(10.0)  # [rad] ditto, rotation (modulo symmetry)
TRACK_WINDOW = 30  # [frames] estimates kept per block
TRACK_CONFIRM_RECENT = 3  # [frames] the reference is the newest of these with support
HUBER_K = 0.002  # [m] Huber threshold of the position average


@dataclass(frozen=True)
class BlockEstimate:
    """A block's pose from one frame."""

    block: int
    T_base_block: np.ndarray  # (4, 4)
    t: float  # [s]
    tags: int  # [1] tags that agreed
    rejected: int  # [1] tags dropped as inconsistent
    rms_px: float  # [px] corner reprojection error of the final fit
    resting: bool  # fitted as resting flat at a known height


def _hypotheses(obs: list[TagObservation], block_size: float):
    out = []  # (tag index, T_base_block, reprojection px)
    for i, o in enumerate(obs):
        for j, e in enumerate(o.reprojection_px):
            if j == 0 or e <= REPROJ_ADMIT_PX:
                out.append((i, o.T_base_block(j, block_size), e))
    return out


def consensus(obs: list[TagObservation], block_size: float):
    """(reference pose, kept observations, rejected count) of one block's tags in one frame."""
    hyps = _hypotheses(obs, block_size)
    owner = np.array([i for i, _, _ in hyps])
    Ts = np.array([T for _, T, _ in hyps])
    agree = pairwise_symmetric_cosines(Ts[:, :3, :3]) >= math.cos(AGREE_ROT)
    best, ref = None, 0
    for h, (_, T, e) in enumerate(hyps):
        support = len(set(owner[agree[h]].tolist()))
        key = (support, -up_axis(T[:3, :3])[2], -e)
        if best is None or key > best:
            best, ref = key, h
    T_ref = Ts[ref]
    kept, Rs, ps = [], [], []
    for i, o in enumerate(obs):
        own = [(angle_modulo_symmetry(Ts[h, :3, :3], T_ref[:3, :3]), Ts[h])
               for h in np.flatnonzero(owner == i)]
        ang, T = min(own, key=lambda a: a[0])
        if ang <= AGREE_ROT:
            kept.append(o)
            Rs.append(nearest_symmetry(T[:3, :3], T_ref[:3, :3]))
            ps.append(T[:3, 3])
    T_mean = np.eye(4)
    T_mean[:3, :3] = chordal_mean(Rs, R_ref=T_ref[:3, :3])
    T_mean[:3, 3] = np.median(ps, axis=0)
    return T_mean, kept, len(obs) - len(kept)


def estimate_block(obs: list[TagObservation], regions: Regions | None, tag_size: float,
                   block_size: float) -> BlockEstimate:
    """One block's pose from its tags in one frame (all `obs` share the block and the camera)."""
    T, kept, rejected = consensus(obs, block_size)
    t, n = obs[0].t, len(kept)
    free = None
    z_rest = _resting_z(T, regions)
    if z_rest is None and n >= 2:  # IPPE's depth may be off: decide again on a 6-DoF fit
        free = refine_free(T, kept, tag_size, block_size)
        if free[1] <= REFINE_MAX_PX:
            T = free[0]
            z_rest = _resting_z(T, regions)
    if z_rest is not None:
        T_init = T
        for o in kept:
            R_face = T[:3, :3] @ _face_normal(o.face)
            if R_face[2] >= math.cos(TOP_FACE_TILT):
                top = top_face_pose(o, z_rest + block_size / 2, tag_size, block_size)
                if top is not None:
                    T_init = top[0]
                break
        T_fit, rms, used = refine_resting(T_init, kept, z_rest, tag_size, block_size)
        if rms <= REFINE_MAX_PX:
            return BlockEstimate(obs[0].block, T_fit, t, len(used),
                                 rejected + n - len(used), rms, True)
    if free is not None and free[1] <= REFINE_MAX_PX:
        return BlockEstimate(obs[0].block, free[0], t, n, rejected, free[1], False)
    rms = min(o.reprojection_px[0] for o in kept)
    return BlockEstimate(obs[0].block, T, t, n, rejected, rms, False)


def _resting_z(T: np.ndarray, regions: Regions | None) -> float | None:
    if regions is None or up_axis(T[:3, :3])[2] > RESTING_TILT:
        return None
    return regions.resting_z(T[:3, 3], RESTING_Z_TOL)


def _face_normal(face: int) -> np.ndarray:
    return T_block_tag(face)[:3, 2]


def rotate_about(T: np.ndarray, centre_xy, angle: float) -> np.ndarray:
    """T turned by `angle` [rad] about the vertical axis through centre_xy."""
    R = rot_z(angle)
    out = np.array(T, dtype=float)
    c = np.array([centre_xy[0], centre_xy[1], 0.0])
    out[:3, :3] = R @ out[:3, :3]
    out[:3, 3] = R @ (out[:3, 3] - c) + c
    return out


def huber_mean(points: np.ndarray, weights: np.ndarray, k: float = HUBER_K, iters: int = 5):
    """Robust weighted mean of (N, 3) points: IRLS with Huber weights, started at the median."""
    m = np.median(points, axis=0)
    for _ in range(iters):
        r = np.linalg.norm(points - m, axis=1)
        w = weights * np.where(r <= k, 1.0, k / np.maximum(r, 1e-12))
        m = (w[:, None] * points).sum(axis=0) / w.sum()
    return m


class BlockTrack:
    """One block's recent per-frame estimates and their fusion."""

    def __init__(self, block: int, window: int = TRACK_WINDOW):
        self.block = block
        self.estimates: deque[BlockEstimate] = deque(maxlen=window)

    def add(self, est: BlockEstimate) -> None:
        self.estimates.append(est)

    @property
    def last_t(self) -> float:
        return self.estimates[-1].t if self.estimates else -math.inf

    def _agree(self, a: np.ndarray, b: np.ndarray) -> bool:
        return (np.linalg.norm(a[:3, 3] - b[:3, 3]) <= TRACK_POS_TOL
                and angle_modulo_symmetry(a[:3, :3], b[:3, :3]) <= TRACK_ROT_TOL)

    def fused(self, t_ref: float, rotating=None):
        """(BlockEstimate at t_ref, frames) from the estimates that agree with the reference.

        `rotating(T) -> (centre_xy, omega)` or None says whether and how a pose turns with the
        turntable; each estimate is then propagated to t_ref before comparing and averaging.
        The reference is the newest of the last TRACK_CONFIRM_RECENT estimates that another
        estimate agrees with (so one stray frame neither moves nor confirms a block).
        """
        if not self.estimates:
            return None
        poses = []
        for e in self.estimates:
            spin = rotating(e.T_base_block) if rotating else None
            T = e.T_base_block if spin is None else rotate_about(
                e.T_base_block, spin[0], spin[1] * (t_ref - e.t))
            poses.append(T)
        n = len(poses)
        ref = n - 1
        for i in range(n - 1, max(n - 1 - TRACK_CONFIRM_RECENT, -1), -1):
            if any(self._agree(poses[i], poses[j]) for j in range(n) if j != i):
                ref = i
                break
        idx = [j for j in range(n) if j == ref or self._agree(poses[ref], poses[j])]
        R_ref = poses[ref][:3, :3]
        w = np.array([float(self.estimates[j].tags) for j in idx])
        T = np.eye(4)
        T[:3, :3] = chordal_mean([poses[j][:3, :3] for j in idx], w, R_ref=R_ref)
        T[:3, 3] = huber_mean(np.array([poses[j][:3, 3] for j in idx]), w)
        newest = self.estimates[max(idx)]
        est = replace(newest, T_base_block=T, t=newest.t,
                      tags=int(sum(self.estimates[j].tags for j in idx)),
                      rms_px=float(np.mean([self.estimates[j].rms_px for j in idx])))
        return est, len(idx)
