"""Block pose from the tag corners of one frame, using what is known about where blocks rest.

A block resting on a known surface has one face up and a known centre height, so only x, y and
yaw are free. `top_face_pose` intersects the corner rays of an up-facing tag with the top-face
plane and fits the square (closed form, immune to IPPE's flips); `refine_resting` then fits
x, y, yaw to all the block's corners in the frame by Gauss-Newton on the reprojection error.
Blocks not known to rest are refined in 6 DoF from all their corners (`refine_free`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from app.perception.detect import T_tag_block, TagObservation, tag_corners
from app.perception.rotations import rot_z, snap_upright
from app.tags import T_block_tag

GN_ITERATIONS = 8  # [iterations] at most
GN_STEP_TOL = 1e-7  # [m or rad] stop once a step is this small
TAG_OUTLIER_PX = 1.0  # [px] a tag fitting worse than this ...
TAG_OUTLIER_RATIO = 3.0  # [1] ... and this many times the median tag is dropped


def block_corners(obs: list[TagObservation], tag_size: float, block_size: float):
    """All observed corners: (N, 3) in the block frame and (N, 2) [px] in the image."""
    X, uv = [], []
    model = np.hstack([tag_corners(tag_size), np.ones((4, 1))])
    for o in obs:
        X.append((T_block_tag(o.face, block_size) @ model.T)[:3].T)
        uv.append(o.corners)
    return np.vstack(X), np.vstack(uv)


def project(K: np.ndarray, T_camera_base: np.ndarray, P_base: np.ndarray) -> np.ndarray:
    """(N, 2) [px] pixels of base-frame points (N, 3)."""
    C = P_base @ T_camera_base[:3, :3].T + T_camera_base[:3, 3]
    uv = C @ K.T
    return uv[:, :2] / uv[:, 2:3]


def top_face_pose(o: TagObservation, z_top: float, tag_size: float, block_size: float):
    """(T_base_block, rms_m) from an up-facing tag: its corner rays meet the plane z = z_top.

    The four points are fitted by a square of side tag_size (2-D Procrustes, rotation only);
    the tag's in-plane axes then give the block's yaw, the face its roll and pitch.
    Returns None if a ray misses the plane (points away from it).
    """
    T = o.T_base_camera
    rays = np.column_stack([o.corners, np.ones(4)]) @ np.linalg.inv(o.K).T  # camera frame
    d = rays @ T[:3, :3].T  # base frame directions
    origin = T[:3, 3]
    if np.any(np.abs(d[:, 2]) < 1e-9):
        return None
    s = (z_top - origin[2]) / d[:, 2]
    if np.any(s <= 0):
        return None
    pts = origin + s[:, None] * d  # (4, 3)
    model = tag_corners(tag_size)[:, :2]
    c = pts[:, :2].mean(axis=0)
    A = (pts[:, :2] - c).T @ model  # cross-covariance, 2 x 2
    theta = math.atan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1])
    R_base_tag = rot_z(theta)
    fitted = model @ R_base_tag[:2, :2].T + c
    rms = float(np.sqrt(np.mean(np.sum((fitted - pts[:, :2]) ** 2, axis=1))))
    T_base_tag = np.eye(4)
    T_base_tag[:3, :3] = R_base_tag
    T_base_tag[:3, 3] = [c[0], c[1], z_top]
    return T_base_tag @ T_tag_block(o.face, block_size), rms


def per_tag_rms(T: np.ndarray, obs: list[TagObservation], tag_size: float, block_size: float):
    """[px] RMS corner reprojection error of each observation under block pose T."""
    X, uv = block_corners(obs, tag_size, block_size)
    res = uv - project(obs[0].K, np.linalg.inv(obs[0].T_base_camera), X @ T[:3, :3].T + T[:3, 3])
    return np.sqrt(np.mean(np.sum(res**2, axis=1).reshape(-1, 4), axis=1))


def refine_resting(T_init: np.ndarray, obs: list[TagObservation], z_centre: float,
                   tag_size: float, block_size: float):
    """(T_base_block, rms_px, kept obs): x, y, yaw fitted to the corners, block upright at z_centre.

    T_init's most vertical axis is snapped onto +z first; all observations share one camera.
    A tag fitting much worse than the others (a sloppy grazing-angle detection) is dropped
    and the fit repeated.
    """
    T, rms = _fit_resting(T_init, obs, z_centre, tag_size, block_size)
    if len(obs) > 1:
        e = per_tag_rms(T, obs, tag_size, block_size)
        worst = int(np.argmax(e))
        if e[worst] > max(TAG_OUTLIER_PX, TAG_OUTLIER_RATIO * float(np.median(e))):
            kept = [o for i, o in enumerate(obs) if i != worst]
            T, rms = _fit_resting(T, kept, z_centre, tag_size, block_size)
            return T, rms, kept
    return T, rms, obs


def _fit_resting(T_init, obs, z_centre, tag_size, block_size):
    R0 = snap_upright(T_init[:3, :3])
    X, uv = block_corners(obs, tag_size, block_size)
    K = obs[0].K
    T_camera_base = np.linalg.inv(obs[0].T_base_camera)
    Rcb, tcb = T_camera_base[:3, :3], T_camera_base[:3, 3]
    x, y, psi = float(T_init[0, 3]), float(T_init[1, 3]), 0.0
    Xr = X @ R0.T  # block points rotated by R0, (N, 3)
    for _ in range(GN_ITERATIONS):
        Rz = rot_z(psi)
        V = Xr @ Rz.T  # p-relative points in the base frame
        P = V + [x, y, z_centre]
        C = P @ Rcb.T + tcb
        z = C[:, 2:3]
        proj = (C @ K.T)[:, :2] / z
        r = (uv - proj).ravel()
        # d(proj)/dC, (N, 2, 3)
        fx, fy = K[0, 0], K[1, 1]
        J_c = np.zeros((len(C), 2, 3))
        J_c[:, 0, 0] = fx / z[:, 0]
        J_c[:, 0, 2] = -fx * C[:, 0] / z[:, 0] ** 2
        J_c[:, 1, 1] = fy / z[:, 0]
        J_c[:, 1, 2] = -fy * C[:, 1] / z[:, 0] ** 2
        # dP/d(x, y, psi): e_x, e_y, e_z x V; then dC = Rcb dP.
        dP = np.zeros((len(C), 3, 3))
        dP[:, 0, 0] = 1.0
        dP[:, 1, 1] = 1.0
        dP[:, 0, 2] = -V[:, 1]
        dP[:, 1, 2] = V[:, 0]
        J = np.einsum("nij,jk,nkl->nil", J_c, Rcb, dP).reshape(-1, 3)
        step, *_ = np.linalg.lstsq(J, r, rcond=None)
        x, y, psi = x + step[0], y + step[1], psi + step[2]
        if np.max(np.abs(step)) < GN_STEP_TOL:
            break
    T = np.eye(4)
    T[:3, :3] = rot_z(psi) @ R0
    T[:3, 3] = [x, y, z_centre]
    res = uv - project(K, T_camera_base, X @ T[:3, :3].T + T[:3, 3])
    return T, float(np.sqrt(np.mean(np.sum(res**2, axis=1))))


def refine_free(T_init: np.ndarray, obs: list[TagObservation], tag_size: float,
                block_size: float):
    """(T_base_block, rms_px): 6-DoF fit of all corners (Levenberg-Marquardt from T_init)."""
    X, uv = block_corners(obs, tag_size, block_size)
    K = obs[0].K
    T_camera_base = np.linalg.inv(obs[0].T_base_camera)
    T_cb = T_camera_base @ T_init
    rvec = cv2.Rodrigues(T_cb[:3, :3])[0]
    tvec = T_cb[:3, 3].reshape(3, 1).copy()
    ok, rvec, tvec = cv2.solvePnP(X, uv, K, None, rvec, tvec, useExtrinsicGuess=True,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return T_init, math.inf
    T_c = np.eye(4)
    T_c[:3, :3] = cv2.Rodrigues(rvec)[0]
    T_c[:3, 3] = tvec.ravel()
    T = obs[0].T_base_camera @ T_c
    res = uv - project(K, T_camera_base, X @ T[:3, :3].T + T[:3, 3])
    return T, float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
