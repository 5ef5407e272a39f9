"""The Franka Panda's fixed numbers (DESIGN section 2): kinematics, limits, TCP, camera."""

from __future__ import annotations

import numpy as np

# Modified (Craig) DH parameters, joint i: T = RotX(alpha) TransX(a) RotZ(q) TransZ(d).
DH_A = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088)  # [m]
DH_D = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0)  # [m]
DH_ALPHA = (0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2)  # [rad]
FLANGE_D = 0.107  # [m] flange along joint 7's axis
HAND_YAW = -np.pi / 4  # [rad] hand rotation about the flange z
TCP_D = 0.1034  # [m] flange to the point between the fingertips

Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])  # [rad]
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])  # [rad]
V_MAX = np.array([2.175] * 4 + [2.61] * 3)  # [rad/s]
A_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])  # [rad/s^2]
J_MAX = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])  # [rad/s^3]

Q_NEUTRAL = np.array(
    [-0.01779206, -0.76012354, 0.01978261, -2.34205014, 0.02984053, 1.54119353, 0.75344866]
)

# Wrist camera pose in the TCP frame.
T_EE_CAMERA = np.array(
    [[0.0, -1.0, 0.0, 0.05], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, -0.06], [0.0, 0.0, 0.0, 1.0]]
)

GRIPPER_MAX_WIDTH = 0.08  # [m]
FINGERTIP_HALF_LENGTH = 0.01  # [m] fingertip pad below the TCP point (for floor checks)
