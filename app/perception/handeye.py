"""Hand-eye self-calibration: the wrist camera's mount (T_ee_camera) from views of still blocks.

The static blocks stand still while the wrist looks at them from several orientations (wrist
yaws and tilts); each view gives the TCP pose (forward kinematics of the measured joints) and
the tags in the image. That is the classical AX = XB problem. OpenCV's `cv2.calibrateHandEye`
(Park's method) gives a first estimate from each block's per-view pose; a joint fit then
refines the mount (6 DoF), every block's resting pose (x, y, z, yaw; the face up as seen),
the encoder offsets of joints 2-6 (when the views carry their joints: each view's forward
kinematics is then off by a different amount, which the mount alone would absorb), the tags'
apparent scale and each tag's placement on its face (offset and turn: tags are
printed and glued by hand, to about a millimetre) against all tag corners of all views, by
Levenberg-Marquardt on the reprojection error, with each block's centre held near a known
position by a prior: a static block rests on a platform of known height (its z), a placed
block was released at a known TCP pose. Without the placements, a side tag glued 1 mm off
tilted the fitted mount by up to 0.8 deg and, through the scale (which only tags on more than
one face make observable), moved its z by up to 4.4 mm. A camera's published focal length
is itself an estimate: 1 % off, it puts every tag 1 % too far, which from views all taken at
one distance is the same as a mount shifted along the optical axis (3 mm at 0.32 m); from two
distances the two differ, and the fit estimates the focal lengths' correction as well (the
principal point's error is a turn of the camera, which the mount's rotation takes). The
wrist's yaw axis
is vertical, so the views alone observe the mount's z only through the tilts; the height prior
pins it. Tags fitting far worse than the rest (a spurious detection) are dropped and the fit
repeated.

Pure: observations in, estimate out. Nothing here knows the simulator or its world truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from app.perception.detect import PerceptionError, tag_corners
from app.perception.rotations import rot_z, snap_upright
from app.tags import T_block_tag, block_of

PX_SIGMA = 0.5  # [px] corner noise the reprojection residuals are scaled by
LM_ITERATIONS = 30  # [1] at most, per fit
LM_STEP_TOL = 1e-9  # [1] relative cost change that ends a fit
FD_STEP = 1e-6  # [m or rad] finite-difference step of the Jacobian
# [m], [rad] 1-sigma of a tag's placement on its face (printed and glued by hand: offset from
# the face's centre, turned): a prior, so that a tag seen alone does not move its block
TAG_PLACEMENT_M = 0.001
TAG_PLACEMENT_RAD = math.radians(1.5)
OUTLIER_PX = 2.0  # [px] a tag whose RMS corner error exceeds this ...
OUTLIER_RATIO = 4.0  # [1] ... and this many times the median tag's is dropped
MIN_VIEWS = 4  # [1] views of one block needed for calibrateHandEye
HANDEYE_METHOD = cv2.CALIB_HAND_EYE_PARK  # measured: PARK and HORAUD best, ANDREFF raises
# The joints whose encoder offsets the fit may estimate (0-based: joints 2-6). A joint-1 offset
# turns every block about the base and a joint-7 offset turns the mount about the flange, so
# neither can be told apart from the blocks' or the mount's own pose.
FIT_JOINTS = (1, 2, 3, 4, 5)


class CalibrationError(PerceptionError):
    """Too little to calibrate from (the message says what is missing)."""


@dataclass(frozen=True)
class View:
    """One camera frame for calibration: where the TCP was and which tags it saw."""

    T_base_ee: np.ndarray  # (4, 4) TCP pose at capture (FK of the measured joints)
    K: np.ndarray  # (3, 3) [px] intrinsics
    tags: tuple[tuple[int, np.ndarray], ...]  # (tag id, (4, 2) corners [px]) per tag
    q: np.ndarray | None = None  # (7,) [rad] the measured joints T_base_ee came from, if known


@dataclass(frozen=True)
class Prior:
    """What is known of a block's centre before the views: base-frame xyz with 1-sigma per
    axis (math.inf where nothing is known)."""

    xyz: tuple[float, float, float]  # [m]
    sigma: tuple[float, float, float]  # [m]


@dataclass
class MountEstimate:
    """The calibrated mount and how well it explains the views."""

    T_ee_camera: np.ndarray  # (4, 4) camera pose in the TCP frame (OpenCV axes)
    residual_px: float  # [px] RMS corner reprojection error over the tags kept
    views: int  # [1] views that contributed
    tags: int  # [1] tag observations kept
    dropped: int  # [1] tag observations dropped as outliers
    initial: str  # where the fit started: "handeye" (cv2.calibrateHandEye) or "prior"
    std_mm: float = math.nan  # [mm] 1-sigma of the mount translation (largest axis), from the fit
    blocks: dict[int, np.ndarray] = field(default_factory=dict)  # block -> fitted T_base_block
    tag_scale: float = 0.0  # [1] the tags' apparent size - 1, as fitted
    tag_offset_mm: float = 0.0  # [mm] largest fitted offset of a tag on its face
    # [mrad] per joint, measured minus true angle as fitted (0 for the joints not fitted)
    joint_offsets_mrad: tuple[float, ...] = (0.0,) * 7
    focal_correction: float = 0.0  # [1] the focal length as fitted over the views' own, - 1

    def as_dict(self) -> dict:
        """The report's form: translation [m], rotation as roll-pitch-yaw [deg], quality."""
        return {"translation_m": [round(float(v), 5) for v in self.T_ee_camera[:3, 3]],
                "rpy_deg": [round(v, 3) for v in rpy_deg(self.T_ee_camera[:3, :3])],
                "residual_px": round(self.residual_px, 3), "views": self.views,
                "tags": self.tags, "dropped": self.dropped, "initial": self.initial,
                "std_mm": round(self.std_mm, 3), "tag_scale": round(self.tag_scale, 5),
                "tag_offset_mm": round(self.tag_offset_mm, 2),
                "joint_offsets_mrad": [round(float(v), 3) for v in self.joint_offsets_mrad],
                "focal_correction": round(self.focal_correction, 5)}


# -- small rotation helpers ---------------------------------------------------------------
def rpy_deg(R: np.ndarray) -> list[float]:
    """[deg] roll, pitch, yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return [math.degrees(a) for a in (roll, pitch, yaw)]


def from_rpy_deg(rpy) -> np.ndarray:
    """(3, 3) Rz(yaw) Ry(pitch) Rx(roll) from [deg]."""
    r, p, y = (math.radians(float(a)) for a in rpy)
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def mount_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """([mm], [deg]) translation and rotation between two mounts."""
    d = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])) * 1000.0
    c = (np.trace(T_est[:3, :3].T @ T_true[:3, :3]) - 1.0) / 2.0
    return d, math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _exp(w: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(w, float).reshape(3, 1))[0]


def with_correction(T_ee_camera: np.ndarray, translation, rotation_deg) -> np.ndarray:
    """(4, 4) a mount moved by `translation` [m] (TCP frame) and turned by the rotation vector
    `rotation_deg` [deg] (about TCP x, y, z): the settings' `calibration` correction."""
    T = np.array(T_ee_camera, dtype=float)
    T[:3, :3] = _exp(np.radians(np.asarray(rotation_deg, float))) @ T[:3, :3]
    T[:3, 3] += np.asarray(translation, float)
    return T


def correction_of(T_ee_camera: np.ndarray, T_reference: np.ndarray):
    """(translation [m], rotation vector [deg]) taking T_reference to T_ee_camera, as
    `with_correction` applies them."""
    R = T_ee_camera[:3, :3] @ T_reference[:3, :3].T
    w = np.degrees(cv2.Rodrigues(R)[0].ravel())
    return T_ee_camera[:3, 3] - T_reference[:3, 3], w


# -- the first estimate: cv2.calibrateHandEye per block -----------------------------------
def _block_model(faces, tag_size: float, block_size: float) -> np.ndarray:
    """(4 n, 3) corners of the given faces' tags in the block frame, OpenCV marker order."""
    model = np.hstack([tag_corners(tag_size), np.ones((4, 1))])
    return np.vstack([(T_block_tag(f, block_size) @ model.T)[:3].T for f in faces])


def camera_block_pose(tags, K, tag_size: float, block_size: float) -> np.ndarray | None:
    """(4, 4) T_camera_block from one view's tags of one block: all their corners by PnP
    (IPPE's square solution for a single tag, the better of its two), None when it fails."""
    faces = [block_of(t)[1] for t, _ in tags]
    X = _block_model(faces, tag_size, block_size)
    uv = np.vstack([c for _, c in tags]).astype(np.float64)
    K = np.asarray(K, np.float64)
    obj = tag_corners(tag_size)
    best = None
    for t, c in tags:  # each tag's IPPE solutions seed the all-corner fit; keep the best
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, c.astype(np.float64), K, None,
                                                 flags=cv2.SOLVEPNP_IPPE_SQUARE)
        for r, tv in zip(rvecs[:n], tvecs[:n]):
            T_ct = np.eye(4)
            T_ct[:3, :3], T_ct[:3, 3] = _exp(r), np.ravel(tv)
            T_cb = T_ct @ np.linalg.inv(T_block_tag(block_of(t)[1], block_size))
            if len(tags) > 1:
                rv, tv2 = cv2.Rodrigues(T_cb[:3, :3])[0], T_cb[:3, 3].reshape(3, 1).copy()
                ok, rv, tv2 = cv2.solvePnP(X, uv, K, None, rv, tv2, useExtrinsicGuess=True,
                                           flags=cv2.SOLVEPNP_ITERATIVE)
                if not ok:
                    continue
                T_cb = np.eye(4)
                T_cb[:3, :3], T_cb[:3, 3] = _exp(rv), np.ravel(tv2)
            if T_cb[2, 3] <= 0:
                continue
            err = _rms(uv, _project(K, T_cb, X))
            if best is None or err < best[0]:
                best = (err, T_cb)
    return None if best is None else best[1]


def _project(K, T_camera_x, X) -> np.ndarray:
    C = X @ T_camera_x[:3, :3].T + T_camera_x[:3, 3]
    uv = C @ K.T
    return uv[:, :2] / uv[:, 2:3]


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def handeye(views: list[View], blocks, tag_size: float, block_size: float,
            method: int = HANDEYE_METHOD) -> np.ndarray | None:
    """(4, 4) T_ee_camera by cv2.calibrateHandEye: one solve per block seen in MIN_VIEWS views
    or more, the solutions averaged (chordal mean of the rotations); None when no block was
    seen often enough."""
    per_block: dict[int, tuple[list, list]] = {}
    for v in views:
        by_block: dict[int, list] = {}
        for t, c in v.tags:
            b = block_of(t)[0]
            if b in blocks:
                by_block.setdefault(b, []).append((t, c))
        for b, tags in by_block.items():
            T_cb = camera_block_pose(tags, v.K, tag_size, block_size)
            if T_cb is not None:
                per_block.setdefault(b, ([], []))
                per_block[b][0].append(v.T_base_ee)
                per_block[b][1].append(T_cb)
    Rs, ts = [], []
    for b, (ee, cb) in per_block.items():
        if len(ee) < MIN_VIEWS:
            continue
        try:
            R, t = cv2.calibrateHandEye([T[:3, :3] for T in ee], [T[:3, 3] for T in ee],
                                        [T[:3, :3] for T in cb], [T[:3, 3] for T in cb],
                                        method=method)
        except cv2.error:
            continue
        if np.all(np.isfinite(R)) and np.all(np.isfinite(t)):
            Rs.append(R)
            ts.append(np.ravel(t))
    if not Rs:
        return None
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.median(np.array(ts), axis=0)
    return T


# -- the joint fit ------------------------------------------------------------------------
class _Problem:
    """Residuals of the mount, the blocks' resting poses, the joints' encoder offsets, the
    tags' apparent scale and each tag's placement on its face against every kept corner, and
    of the priors.

    Parameters: the mount change (6), per block x, y, z, yaw (4 each), per fitted joint its
    true minus measured angle [rad] (one each, none without `fk`), the apparent scale - 1 (1),
    the focal lengths over the views' own - 1 (1, none when focal_sigma is 0), per tag seen
    its offset on its face dx, dy [m] and turn [rad] (3 each)."""

    def __init__(self, views, obs, priors, R0, T0, tag_size, block_size, fk=None,
                 joint_sigma=0.0, focal_sigma=0.0):
        self.views = views
        self.obs = obs  # list of (view index, block index, face, (4, 2) corners)
        self.priors = priors  # list per block index: Prior or None
        self.R0 = R0  # (B, 3, 3) each block's orientation before its yaw
        self.T0 = T0  # (4, 4) the mount the fit starts from
        self.model = tag_corners(tag_size)
        self.faces = [T_block_tag(f, block_size) for _, _, f, _ in obs]
        self.joint_index = 6 + 4 * len(R0)
        self.fk = fk if fk is not None and joint_sigma > 0 else None
        self.joints = FIT_JOINTS if self.fk is not None else ()
        self.joint_sigma = joint_sigma
        if self.fk is not None:  # each view's pose is fk(q + offsets), anchored to T_base_ee
            self.fk_anchor = [v.T_base_ee @ np.linalg.inv(fk(v.q)) for v in views]
        self._view_cache: tuple[tuple, list] | None = None
        self.scale_index = self.joint_index + len(self.joints)
        self.tags = sorted({(b, f) for _, b, f, _ in obs})  # the (block index, face)s seen
        self.tag_of = [self.tags.index((b, f)) for _, b, f, _ in obs]
        self.focal_sigma = focal_sigma
        # the focal length's correction (one parameter, none when focal_sigma is 0)
        self.focal_index = self.scale_index + 1 if focal_sigma > 0 else None
        self.placement_index = self.scale_index + 1 + (focal_sigma > 0)  # the first placement
        self.size = self.placement_index + 3 * len(self.tags)
        # each placement parameter's prior sigma, in parameter order (dx, dy, turn per tag)
        self.placement_sigma = np.tile([TAG_PLACEMENT_M, TAG_PLACEMENT_M, TAG_PLACEMENT_RAD],
                                       len(self.tags))

    def drop(self, bad) -> None:
        """Leave out the observations flagged in `bad` (their tags' parameters stay)."""
        keep = [not b for b in bad]
        self.obs = [x for x, k in zip(self.obs, keep) if k]
        self.faces = [x for x, k in zip(self.faces, keep) if k]
        self.tag_of = [x for x, k in zip(self.tag_of, keep) if k]

    def observations_of(self) -> dict[int, list[int]]:
        """tag index -> the indices of its observations."""
        out: dict[int, list[int]] = {}
        for k, t in enumerate(self.tag_of):
            out.setdefault(t, []).append(k)
        return out

    def corners(self, k: int, p) -> np.ndarray:
        """(4, 3) observation k's tag corners in the block frame: the tag drawn 1 + p's scale
        times its nominal size (the detector's corners sit slightly in or out of the true
        ones), offset and turned on its face by its placement parameters."""
        j = self.placement_index + 3 * self.tag_of[k]
        dx, dy, th = p[j: j + 3]
        c, s = math.cos(th), math.sin(th)
        M = (1.0 + p[self.scale_index]) * self.model @ np.array([[c, s, 0.0], [-s, c, 0.0],
                                                                  [0.0, 0.0, 1.0]])
        M = M + np.array([dx, dy, 0.0])
        T = self.faces[k]
        return M @ T[:3, :3].T + T[:3, 3]

    def view_poses(self, p) -> list[np.ndarray]:
        """(4, 4) each view's TCP pose: its measured one, or with the fitted joint offsets."""
        if not self.joints:
            return [v.T_base_ee for v in self.views]
        d = tuple(float(x) for x in p[self.joint_index: self.scale_index])
        if self._view_cache is None or self._view_cache[0] != d:
            out = []
            for v, A in zip(self.views, self.fk_anchor):
                q = np.array(v.q, float)
                q[list(self.joints)] += d
                out.append(A @ self.fk(q))
            self._view_cache = (d, out)
        return self._view_cache[1]

    def focal(self, p) -> float:
        """[1] the fitted focal length over the views' own, - 1 (0 when not fitted)."""
        return 0.0 if self.focal_index is None else float(p[self.focal_index])

    def joint_offsets(self, p) -> np.ndarray:
        """(7,) [rad] measured minus true joint angle, as fitted (0 where not fitted)."""
        out = np.zeros(7)
        out[list(self.joints)] = -np.asarray(p[self.joint_index: self.scale_index])
        return out

    def poses(self, p):
        B = len(self.R0)
        T_ee_cam = self.T0 @ _delta(p[:6])
        blocks = []
        for b in range(B):
            x, y, z, psi = p[6 + 4 * b: 10 + 4 * b]
            T = np.eye(4)
            T[:3, :3] = rot_z(psi) @ self.R0[b]
            T[:3, 3] = (x, y, z)
            blocks.append(T)
        return T_ee_cam, blocks

    def corner_residuals(self, p, only=None) -> list[np.ndarray]:
        """(4, 2) [px] residual per observation (of the observation indices `only`)."""
        T_ee_cam, blocks = self.poses(p)
        T_cam_base = [np.linalg.inv(T @ T_ee_cam) for T in self.view_poses(p)]
        f = self.focal(p)
        out = []
        for k in range(len(self.obs)) if only is None else only:
            i, b, _, uv = self.obs[k]
            T_cx = T_cam_base[i] @ blocks[b]
            out.append(uv - _project(focal_corrected(self.views[i].K, f), T_cx,
                                     self.corners(k, p)))
        return out

    def residuals(self, p) -> np.ndarray:
        r = [np.concatenate([e.ravel() for e in self.corner_residuals(p)]) / PX_SIGMA]
        r.append(p[self.placement_index:] / self.placement_sigma)
        if self.focal_index is not None:
            r.append(np.array([p[self.focal_index] / self.focal_sigma]))
        for b, prior in enumerate(self.priors):
            if prior is None:
                continue
            xyz = p[6 + 4 * b: 9 + 4 * b]
            for k in range(3):
                if math.isfinite(prior.sigma[k]):
                    r.append(np.array([(xyz[k] - prior.xyz[k]) / prior.sigma[k]]))
        r.append(np.asarray(p[self.joint_index: self.scale_index]) / max(self.joint_sigma, 1e-12))
        return np.concatenate(r)


def focal_corrected(K: np.ndarray, correction: float) -> np.ndarray:
    """(3, 3) the intrinsics K with both focal lengths (and the skew) times 1 + correction,
    the principal point kept."""
    if correction == 0.0:
        return K
    out = np.array(K, dtype=float)
    out[:2, :2] *= 1.0 + correction
    return out


def _delta(d) -> np.ndarray:
    """(4, 4) a small mount change: rotation vector d[:3] [rad], translation d[3:] [m]."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _exp(d[:3]), d[3:6]
    return T


def _jacobian(problem: _Problem, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Forward differences of the residuals. A tag's placement moves only that tag's corner
    rows and its own prior row (the placement priors follow the corners in parameter order),
    so those columns are differenced over those rows alone."""
    J = np.zeros((len(r), len(p)))
    first = problem.placement_index
    for k in range(first):
        q = p.copy()
        q[k] += FD_STEP
        J[:, k] = (problem.residuals(q) - r) / FD_STEP
    n_corner = 8 * len(problem.obs)
    for t, ks in problem.observations_of().items():
        rows = np.concatenate([np.arange(8 * i, 8 * i + 8) for i in ks])
        for k in range(first + 3 * t, first + 3 * t + 3):
            q = p.copy()
            q[k] += FD_STEP
            new = np.concatenate([e.ravel() for e in problem.corner_residuals(q, ks)]) / PX_SIGMA
            J[rows, k] = (new - r[rows]) / FD_STEP
    j = np.arange(len(problem.placement_sigma))
    J[n_corner + j, first + j] = 1.0 / problem.placement_sigma  # the priors are linear
    return J


def _lm(problem: _Problem, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt from p; returns (p, J^T J at the end)."""
    lam = 1e-3
    r = problem.residuals(p)
    cost = float(r @ r)
    JtJ = np.eye(len(p))
    for _ in range(LM_ITERATIONS):
        J = _jacobian(problem, p, r)
        JtJ, g = J.T @ J, J.T @ r
        while True:
            step = np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ) + 1e-12), -g)
            q = p + step
            rq = problem.residuals(q)
            cq = float(rq @ rq)
            if cq < cost:
                lam = max(lam / 10, 1e-9)
                break
            lam *= 10
            if lam > 1e9:
                return p, JtJ
        done = (cost - cq) <= LM_STEP_TOL * max(cost, 1e-12)
        p, r, cost = q, rq, cq
        if done:
            break
    return p, JtJ


def solve_mount(views: list[View], T_ee_camera_prior: np.ndarray, priors: dict[int, Prior],
                tag_size: float = 0.03773, block_size: float = 0.05, fk=None,
                joint_sigma: float = 0.0, focal_sigma: float = 0.0) -> MountEstimate:
    """The mount that best explains the views of the blocks in `priors` (other tags ignored).

    Starts from cv2.calibrateHandEye's estimate or the prior mount, whichever explains the
    views better; raises CalibrationError with too few views or blocks. With `fk` (measured
    joints -> TCP pose) and `joint_sigma` > 0 [rad], and every view's joints known, the
    encoder offsets of FIT_JOINTS are fitted too, each with a zero-mean prior of joint_sigma:
    a view's kinematic error then does not land on the mount.
    """
    T_prior = np.asarray(T_ee_camera_prior, float)
    blocks = sorted(priors)
    used = [v for v in views if any(block_of(t)[0] in priors for t, _ in v.tags)]
    if any(v.q is None for v in used):
        fk = None  # a view without its joints: the kinematics are taken as measured
    if len(used) < MIN_VIEWS:
        raise CalibrationError(f"calibration needs {MIN_VIEWS} views showing a known block, "
                               f"got {len(used)}")
    T_he = handeye(used, set(blocks), tag_size, block_size)
    starts = [("prior", T_prior)] + ([("handeye", T_he)] if T_he is not None else [])
    best = None
    for label, T0 in starts:
        init = _initial_blocks(used, T0, blocks, tag_size, block_size)
        if not init:
            continue
        keep = sorted(init)
        obs = [(i, keep.index(block_of(t)[0]), block_of(t)[1], np.asarray(c, float))
               for i, v in enumerate(used) for t, c in v.tags if block_of(t)[0] in init]
        R0 = np.array([snap_upright(init[b][:3, :3]) for b in keep])
        prob = _Problem(used, obs, [priors[b] for b in keep], R0, T0, tag_size, block_size, fk,
                        joint_sigma, focal_sigma)
        p = np.zeros(prob.size)  # mount, blocks, joint offsets, apparent scale - 1, placements
        for k, b in enumerate(keep):
            T = init[b]
            M = T[:3, :3] @ R0[k].T  # rot_z(psi) by construction, up to the snap
            p[6 + 4 * k: 10 + 4 * k] = (*T[:3, 3], math.atan2(M[1, 0], M[0, 0]))
        r = prob.residuals(p)
        cost = float(r @ r)
        if best is None or cost < best[0]:
            best = (cost, label, prob, p, keep)
    if best is None:
        raise CalibrationError("no known block was seen well enough to calibrate")
    _, label, prob, p, keep = best
    p, JtJ = _lm(prob, p)
    dropped = 0
    for _ in range(3):  # drop the worst-fitting tags (a spurious detection), fit again
        e = np.array([math.sqrt(float(np.mean(np.sum(x**2, axis=1))))
                      for x in prob.corner_residuals(p)])
        bad = e > max(OUTLIER_PX, OUTLIER_RATIO * float(np.median(e)))
        if not bad.any():
            break
        dropped += int(bad.sum())
        prob.drop(bad)
        p, JtJ = _lm(prob, p)
    res = prob.corner_residuals(p)
    rms = math.sqrt(float(np.mean([np.mean(np.sum(x**2, axis=1)) for x in res])))
    try:
        cov = np.linalg.inv(JtJ)[3:6, 3:6] * max(1.0, (rms / PX_SIGMA) ** 2)
        std_mm = 1000.0 * math.sqrt(float(np.max(np.diag(cov))))
    except np.linalg.LinAlgError:
        std_mm = math.nan
    T_ee_cam, block_poses = prob.poses(p)
    placement = p[prob.placement_index:].reshape(-1, 3)  # dx, dy, turn per tag
    return MountEstimate(T_ee_cam, rms, len({o[0] for o in prob.obs}), len(prob.obs), dropped,
                         label, std_mm, {b: block_poses[k] for k, b in enumerate(keep)},
                         float(p[prob.scale_index]),
                         1000.0 * float(np.max(np.hypot(placement[:, 0], placement[:, 1]))),
                         tuple(1000.0 * float(v) for v in prob.joint_offsets(p)),
                         prob.focal(p))


def _initial_blocks(views, T_ee_camera, blocks, tag_size, block_size) -> dict[int, np.ndarray]:
    """block -> T_base_block from the views under a mount: the per-view poses' median position
    and the orientation of the view nearest that median."""
    seen: dict[int, list[np.ndarray]] = {}
    for v in views:
        by_block: dict[int, list] = {}
        for t, c in v.tags:
            if block_of(t)[0] in blocks:
                by_block.setdefault(block_of(t)[0], []).append((t, c))
        for b, tags in by_block.items():
            T_cb = camera_block_pose(tags, v.K, tag_size, block_size)
            if T_cb is not None:
                seen.setdefault(b, []).append(v.T_base_ee @ T_ee_camera @ T_cb)
    out = {}
    for b, Ts in seen.items():
        P = np.array([T[:3, 3] for T in Ts])
        med = np.median(P, axis=0)
        T = Ts[int(np.argmin(np.linalg.norm(P - med, axis=1)))].copy()
        T[:3, 3] = med
        out[b] = T
    return out
