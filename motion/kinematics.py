"""Forward and inverse kinematics of the Panda in its base frame (pure numpy, no I/O).

Frames follow DESIGN section 2: modified DH joints 1-7, the flange 0.107 m along joint 7,
the hand rotated -pi/4 about z, and the TCP 0.1034 m further along z.
"""

from __future__ import annotations

import math

import numpy as np

from motion import panda


class IKError(ValueError):
    """No joint configuration within the limits reaches the target."""


def _dh(alpha: float, a: float, d: float, q: float) -> np.ndarray:
    """Modified DH transform RotX(alpha) TransX(a) RotZ(q) TransZ(d)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    cq, sq = math.cos(q), math.sin(q)
    return np.array(
        [
            [cq, -sq, 0.0, a],
            [sq * ca, cq * ca, -sa, -d * sa],
            [sq * sa, cq * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


_T_7_FLANGE = np.array(
    [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, panda.FLANGE_D], [0, 0, 0, 1.0]]
)
_c, _s = math.cos(panda.HAND_YAW), math.sin(panda.HAND_YAW)
T_FLANGE_TCP = np.array(
    [[_c, -_s, 0, 0], [_s, _c, 0, 0], [0, 0, 1.0, panda.TCP_D], [0, 0, 0, 1.0]]
)
T_7_TCP = _T_7_FLANGE @ T_FLANGE_TCP


def link_frames(q) -> np.ndarray:
    """Frames of joints 1..7, the flange and the TCP in the base frame: (9, 4, 4).

    Index i (0-6) is the frame of joint i+1 (its z axis is the joint axis, origin on it);
    7 is the flange, 8 the TCP.
    """
    q = np.asarray(q, dtype=float)
    out = np.empty((9, 4, 4))
    T = np.eye(4)
    for i in range(7):
        T = T @ _dh(panda.DH_ALPHA[i], panda.DH_A[i], panda.DH_D[i], float(q[i]))
        out[i] = T
    out[7] = T @ _T_7_FLANGE
    out[8] = T @ T_7_TCP
    return out


def forward(q) -> np.ndarray:
    """TCP pose in the base frame, (4, 4)."""
    q = np.asarray(q, dtype=float)
    T = np.eye(4)
    for i in range(7):
        T = T @ _dh(panda.DH_ALPHA[i], panda.DH_A[i], panda.DH_D[i], float(q[i]))
    return T @ T_7_TCP


def within_limits(q, margin: float = 0.0) -> bool:
    """True when every joint is inside its limits by at least margin [rad]."""
    q = np.asarray(q, dtype=float)
    return bool(np.all(q >= panda.Q_MIN + margin) and np.all(q <= panda.Q_MAX - margin))
