"""Grasp geometry: block pose normalisation, grasp and place TCP poses, stack heights (pure numpy).

Every pose is a (4, 4) transform in the robot's base frame. A grasp holds the cube across two
parallel faces: the fingers close along the TCP's y axis, which is always one of the block's
horizontal face normals. Three families differ in how the hand is pitched about that finger
axis: "top" (TCP z straight down), "tilted" (TCP z pitched by `tilt` away from the robot, the
hand leaning back towards it) and "side" (TCP z horizontal, approaching from the robot side).
Top-down reaches about 9 blocks high over the goal platform; tilted and side reach higher
(NOTES.md "Reach").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from motion import kinematics

FAMILIES = ("top", "tilted", "side")
TILT = math.radians(35.0)  # [rad] pitch of the "tilted" family from vertical
BLOCK = 0.05  # [m] cube side
PLATFORM_TOP = 0.20  # [m] platform top surface z


class GraspError(ValueError):
    """No grasp or place pose of the allowed families is reachable."""


class Offsets(Protocol):
    """The fields of settings.OffsetSettings used here, all [m]."""

    pregrasp_height: float
    grasp_depth: float
    retract_height: float
    place_clearance: float
    preplace_height: float


@dataclass(frozen=True)
class _DefaultOffsets:
    pregrasp_height: float = 0.05
    grasp_depth: float = 0.0
    retract_height: float = 0.10
    place_clearance: float = 0.004
    preplace_height: float = 0.10


@dataclass(frozen=True, eq=False)
class Grasp:
    """A chosen pick: TCP poses and the configurations IK found for them."""

    family: str  # "top", "tilted" or "side"
    T_pre: np.ndarray  # (4, 4) TCP before the straight approach
    T_grasp: np.ndarray  # (4, 4) TCP where the fingers close
    T_retract: np.ndarray  # (4, 4) TCP after the straight lift
    q_pre: np.ndarray  # (7,) [rad]
    q_grasp: np.ndarray  # (7,) [rad]
    q_retract: np.ndarray  # (7,) [rad]


@dataclass(frozen=True, eq=False)
class Place:
    """A chosen place at stack level `level`: block target, TCP poses and configurations."""

    family: str
    level: int  # 0 = on the platform
    T_block: np.ndarray  # (4, 4) resting pose of the placed block
    T_pre: np.ndarray  # (4, 4) TCP before lowering (and where to retreat to after release)
    T_place: np.ndarray  # (4, 4) TCP at release, the block place_clearance above its rest
    q_pre: np.ndarray  # (7,) [rad]
    q_place: np.ndarray  # (7,) [rad]


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


_FLIP = np.diag([1.0, -1.0, -1.0])  # TCP z = -block z, fingers along the block's y


def _pose(R: np.ndarray, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def normalize_block_pose(T_base_block) -> np.ndarray:
    """The same physical cube with a canonical frame (the course's calc_target_pose).

    The block axis closest to world z becomes z, pointing up; of the four remaining
    horizontal axis directions the one closest to world y becomes y; x = y cross z. All 24
    frame labellings of one cube give the same result.
    """
    T = np.asarray(T_base_block, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_base_block must be a finite (4, 4) pose, got shape {T.shape}")
    R = T[:3, :3]
    k = int(np.argmax(np.abs(R[2])))
    z = R[:, k] * math.copysign(1.0, R[2, k])
    others = [R[:, i] * s for i in range(3) if i != k for s in (1.0, -1.0)]
    y = max(others, key=lambda v: v[1])
    return _pose(np.column_stack([np.cross(y, z), y, z]), T[:3, 3])


def block_yaw(T_block) -> float:
    """[rad] yaw of a normalised block's x axis about world z, in (-pi, pi]."""
    T = np.asarray(T_block, dtype=float)
    return math.atan2(T[1, 0], T[0, 0])


def stack_height(level: int, platform_top: float = PLATFORM_TOP, block: float = BLOCK) -> float:
    """[m] z of the centre of a block at stack level `level` (0 = resting on the platform)."""
    if level < 0:
        raise ValueError(f"stack level must be >= 0, got {level}")
    return platform_top + block / 2 + block * level


def _pitch(family: str, tilt: float) -> float:
    if family not in FAMILIES:
        raise ValueError(f"unknown grasp family {family!r}; valid: {', '.join(FAMILIES)}")
    return {"top": 0.0, "tilted": tilt, "side": math.pi / 2}[family]


def grasp_tcp(T_block, k: int, family: str = "top", grasp_depth: float = 0.0, tilt: float = TILT):
    """TCP pose (4, 4) grasping a normalised block across two parallel faces.

    k in 0..3 picks the pair of faces (normal to the block's y turned k * 90 deg) and the
    hand's yaw; the hand is pitched about the finger axis by the family's angle, so TCP z
    leans towards the block's x turned k * 90 deg. The TCP sits grasp_depth [m] beyond the
    block centre along TCP z (+ is deeper).
    """
    T = np.asarray(T_block, dtype=float)
    R = T[:3, :3] @ rot_z(k * math.pi / 2) @ _FLIP @ _rot_y(_pitch(family, tilt))
    return _pose(R, T[:3, 3] + grasp_depth * R[:, 2])


def grasp_yaw_candidates(T_block, grasp_depth: float = 0.0) -> list[np.ndarray]:
    """The four top-down grasps of a (normalised) block, 90 deg apart about its z."""
    T = normalize_block_pose(T_block)
    return [grasp_tcp(T, k, "top", grasp_depth) for k in range(4)]


def pick_poses(
    T_grasp, pregrasp_height: float = 0.05, retract_height: float = 0.10
) -> tuple[np.ndarray, np.ndarray]:
    """(T_pre, T_retract): pregrasp_height [m] back along the approach; retract_height [m] up."""
    T = np.asarray(T_grasp, dtype=float)
    T_pre, T_retract = T.copy(), T.copy()
    T_pre[:3, 3] -= pregrasp_height * T[:3, 2]
    T_retract[2, 3] += retract_height
    return T_pre, T_retract


def place_pose(
    n: int,
    goal_xy,
    platform_top: float = PLATFORM_TOP,
    block: float = BLOCK,
    *,
    yaw: float = 0.0,
    k: int = 0,
    family: str = "top",
    grasp_depth: float = 0.0,
    clearance: float = 0.004,
    preplace_height: float = 0.10,
    tilt: float = TILT,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T_block, T_place, T_pre) for stack level n on the goal platform at goal_xy [m].

    The block rests with its centre at platform_top + block/2 + block * n and yaw [rad]; the
    TCP releases it `clearance` [m] higher, holding it as `grasp_tcp(..., k, family)` does, and
    comes there from T_pre, preplace_height [m] back along the approach (straight above when
    top-down).
    """
    x, y = (float(v) for v in goal_xy)
    T_block = _pose(rot_z(yaw), (x, y, stack_height(n, platform_top, block)))
    T_release = T_block.copy()
    T_release[2, 3] += clearance
    T_place = grasp_tcp(T_release, k, family, grasp_depth, tilt)
    T_pre = T_place.copy()
    T_pre[:3, 3] -= preplace_height * T_place[:3, 2]
    return T_block, T_place, T_pre


def turntable_grasp(
    T_block, roll: float, *, base_xy=(0.0, 0.0), grasp_depth: float = 0.0
) -> np.ndarray:
    """TCP pose grasping a turntable block with the hand rolled by `roll` [rad] towards the robot.

    The fingers close across the block's face pair most nearly perpendicular to the line from
    the robot base (base_xy [m]) to the block, and the hand is pitched about that finger axis
    so it leans back towards the robot (a "tilted" grasp of angle roll; 0 is top-down).
    """
    T = normalize_block_pose(T_block)
    out = T[:2, 3] - np.asarray(base_xy, dtype=float)
    return grasp_tcp(T, _outward_k(T, out), "tilted", grasp_depth, tilt=roll)


def _outward_k(T_block: np.ndarray, direction_xy) -> int:
    """The k whose lean direction (block x turned k * 90 deg) is closest to direction_xy."""
    yaw = block_yaw(T_block)
    want = math.atan2(direction_xy[1], direction_xy[0])
    return round((want - yaw) / (math.pi / 2)) % 4


def _ks(T_block: np.ndarray, family: str) -> list[int]:
    """Face pairs to try: all four top-down; else those leaning away from the base."""
    if family == "top":
        return [0, 1, 2, 3]
    yaw, out = block_yaw(T_block), math.atan2(T_block[1, 3], T_block[0, 3])

    def off(k: int) -> float:  # [rad] between the lean direction and straight away from the base
        return abs(math.remainder(yaw + k * math.pi / 2 - out, 2 * math.pi))

    ranked = sorted(range(4), key=off)
    return [k for k in ranked if off(k) < math.pi / 2] or ranked[:1]


def _solve_chain(ik, poses, q_current, margin) -> list[np.ndarray] | None:
    """IK for each pose in turn, each seeded by the previous solution; None if one fails."""
    out, seed = [], q_current
    for T in poses:
        try:
            seed = np.asarray(ik(T, seed, margin=margin), dtype=float)
        except kinematics.IKError:
            return None
        out.append(seed)
    return out


def _offsets(offsets) -> Offsets:
    return _DefaultOffsets() if offsets is None else offsets


def _pick_in_family(T, family, q_current, off, tilt, ik, margin) -> Grasp | None:
    best = None
    for k in _ks(T, family):
        T_grasp = grasp_tcp(T, k, family, off.grasp_depth, tilt)
        T_pre, T_retract = pick_poses(T_grasp, off.pregrasp_height, off.retract_height)
        qs = _solve_chain(ik, (T_pre, T_grasp, T_retract), q_current, margin)
        if qs is None:
            continue
        q_pre, q_grasp, q_retract = qs
        cost = float(np.linalg.norm(q_pre - q_current))
        if best is None or cost < best[0]:
            best = (cost, Grasp(family, T_pre, T_grasp, T_retract, q_pre, q_grasp, q_retract))
    return None if best is None else best[1]


def choose_grasp(
    T_block,
    q_current,
    offsets: Offsets | None = None,
    *,
    families=("top",),
    tilt: float = TILT,
    ik=None,
    margin: float = 0.0,
) -> Grasp:
    """The reachable grasp nearest q_current, from the first family in `families` that has one.

    Candidates are the face pairs of the normalised block (four for top-down, the ones leaning
    away from the robot otherwise); each needs IK (seeded from q_current, then along the
    approach) for its pre-grasp, grasp and retract poses, so joint 7 and every other joint stay
    inside their limits (shrunk by margin [rad]). Nearest: smallest joint distance to the
    pre-grasp configuration. `ik(target, seed, margin=)` defaults to kinematics.inverse.
    """
    ik, off = ik or kinematics.inverse, _offsets(offsets)
    T = normalize_block_pose(T_block)
    q_current = np.asarray(q_current, dtype=float)
    for family in families:
        grasp = _pick_in_family(T, family, q_current, off, tilt, ik, margin)
        if grasp is not None:
            return grasp
    raise GraspError(
        f"no {'/'.join(families)} grasp of the block at {np.round(T[:3, 3], 3)} is reachable"
    )


def choose_place(
    n: int,
    goal_xy,
    q_current,
    offsets: Offsets | None = None,
    *,
    family: str = "top",
    yaw: float = 0.0,
    platform_top: float = PLATFORM_TOP,
    block: float = BLOCK,
    tilt: float = TILT,
    ik=None,
    margin: float = 0.0,
) -> Place:
    """The reachable place at level n for a block held as `family`, nearest q_current.

    The block's resting yaw is `yaw` plus a multiple of 90 deg (the cube looks the same); for
    leaning families only the lean away from the robot is tried. Raises GraspError if none.
    """
    ik, off = ik or kinematics.inverse, _offsets(offsets)
    q_current = np.asarray(q_current, dtype=float)
    T_probe = _pose(rot_z(yaw), (*goal_xy, stack_height(n, platform_top, block)))
    best = None
    for k in _ks(T_probe, family):
        T_block, T_place, T_pre = place_pose(
            n, goal_xy, platform_top, block, yaw=yaw, k=k, family=family,
            grasp_depth=off.grasp_depth, clearance=off.place_clearance,
            preplace_height=off.preplace_height, tilt=tilt,
        )  # fmt: skip
        qs = _solve_chain(ik, (T_pre, T_place), q_current, margin)
        if qs is None:
            continue
        q_pre, q_place = qs
        cost = float(np.linalg.norm(q_pre - q_current))
        if best is None or cost < best[0]:
            best = (cost, Place(family, n, T_block, T_pre, T_place, q_pre, q_place))
    if best is None:
        raise GraspError(f"no {family} place at level {n} over {tuple(goal_xy)} is reachable")
    return best[1]


def choose_pick_and_place(
    T_block,
    n: int,
    goal_xy,
    q_current,
    offsets: Offsets | None = None,
    *,
    families=FAMILIES,
    yaw: float = 0.0,
    platform_top: float = PLATFORM_TOP,
    block: float = BLOCK,
    tilt: float = TILT,
    ik=None,
    margin: float = 0.0,
) -> tuple[Grasp, Place]:
    """The first family (in order: top-down, tilted, side) that reaches both the pick and level n.

    The block keeps its place in the hand from pick to place, so both use one family.
    """
    ik = ik or kinematics.inverse
    T = normalize_block_pose(T_block)
    q_current = np.asarray(q_current, dtype=float)
    why = []
    for family in families:
        grasp = _pick_in_family(T, family, q_current, _offsets(offsets), tilt, ik, margin)
        if grasp is None:
            why.append(f"{family}: pick unreachable")
            continue
        try:
            place = choose_place(
                n, goal_xy, grasp.q_retract, offsets, family=family, yaw=yaw,
                platform_top=platform_top, block=block, tilt=tilt, ik=ik, margin=margin,
            )  # fmt: skip
        except GraspError:
            why.append(f"{family}: level {n} unreachable")
            continue
        return grasp, place
    raise GraspError("; ".join(why) or "no family given")
