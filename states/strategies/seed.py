"""`seed`: the reference solution, kept as a baseline, with the parameters its authors gave.

Static: scan from one pose per team, take the nearest block not yet tried, top-down (gripper
along world -z) 5 cm above it, straight down to its mid-height, close, check the fingers;
retract 10 cm. Place: on the goal platform at x = 0.562, |y| = 0.13 (toward the robot's
centre line), at the measured tower height. Dynamic (after the static blocks): a fixed pose on
the ring of blocks beside the turntable, gripper rolled 25 degrees, IK seeded from a hover pose
above it; open, wait, close, check; after a few misses back to the hover pose and again.
"""

from __future__ import annotations

import math

import numpy as np

from states.blackboard import Blackboard, Detection
from states.strategy import DynamicPlan, GraspPlan, PlacePlan, Strategy

PI = math.pi
SCAN_RED = np.array([-PI / 12, 0.0, 0.0, -PI / 2, 0.0, PI / 2, PI / 4])  # [rad]
SCAN_BLUE = np.array([PI / 12, 0.0, 0.0, -PI / 2, 0.0, PI / 2, -PI / 4])  # [rad]
SAFE = np.array([0.0, 0.0, 0.0, -PI / 2, 0.0, PI / 2, PI / 4])  # [rad]
TOWER_X = 0.562  # [m] tower centre, base x
TOWER_ABS_Y = 0.13  # [m] |y| of the tower centre (goal platform centre is at |y| 0.169)
HOVER_HEIGHT = 0.15  # [m] hover pose above the dynamic waiting pose
WAIT_ANGLE = 0.0  # [rad] waiting point on the ring, from the point nearest the base (+ CCW)
# [m] the rolled fingers' lower pad sits sin(roll) * half-opening below the TCP: raise the TCP
# so that it clears the spinning turntable surface (at mid-height it drags on it).
DYNAMIC_RAISE = 0.015


def block_yaw(T_base_block: np.ndarray) -> float:
    """[rad] yaw of the block's horizontal faces in (-pi/4, pi/4] (a cube looks the same every
    quarter turn), whichever face is up."""
    R = T_base_block[:3, :3]
    up = int(np.argmax(np.abs(R[2, :])))
    side = R[:, (up + 1) % 3]  # a horizontal face normal (up to the block's tilt)
    yaw = math.atan2(side[1], side[0])
    return (yaw + PI / 4) % (PI / 2) - PI / 4


class SeedStrategy(Strategy):
    """The reference solution's choices."""

    name = "seed"

    def __init__(self, settings):
        super().__init__(settings)
        s = settings
        self.block = s.arena.block_size
        self.offsets = s.offsets
        self.roll = math.radians(s.strategy.dynamic_roll_deg)
        self.max_attempts = s.strategy.max_grasp_attempts
        self.budget_s["DynamicWait"] = s.strategy.dynamic_wait_s + 25.0
        self.goal_xy = (s.arena.goal_platform_xy[0], s.arena.goal_platform_xy[1] * self.mirror)
        self.tower_xy = (TOWER_X, -TOWER_ABS_Y * self.mirror)
        self.turntable_xy = (0.0, -s.arena.base_world_y * self.mirror)
        self._dynamic_count = 0

    def scan_poses(self) -> list[np.ndarray]:
        return [(SCAN_BLUE if self.team == "blue" else SCAN_RED).copy()]

    def safe_pose(self) -> np.ndarray:
        return SAFE.copy()

    def _on_goal(self, d: Detection) -> bool:
        half = self.settings.arena.platform_size / 2
        x, y = d.T_base_block[:2, 3]
        return max(abs(x - self.goal_xy[0]), abs(y - self.goal_xy[1])) <= half

    def choose_target(self, bb: Blackboard) -> str | None:
        """The fewest-tried, then nearest, static block not on the tower and not given up."""
        options = [
            d for name, d in bb.detections.items()
            if d.kind == "static" and name not in bb.skipped and name not in bb.tower_blocks
            and bb.attempts.get(name, 0) < self.max_attempts and not self._on_goal(d)
        ]  # fmt: skip
        if not options:
            return None
        def order(d: Detection) -> tuple[int, float]:
            return bb.attempts.get(d.name, 0), float(np.hypot(*d.T_base_block[:2, 3]))

        return min(options, key=order).name

    def grasp(self, bb: Blackboard, detection: Detection) -> GraspPlan:
        p = detection.T_base_block[:3, 3].copy()
        p[2] -= self.offsets.grasp_depth
        T_grasp = self.top_down(p, block_yaw(detection.T_base_block))
        up = np.array([0.0, 0.0, 1.0])
        T_pre, T_lift = T_grasp.copy(), T_grasp.copy()
        T_pre[:3, 3] += up * self.offsets.pregrasp_height
        T_lift[:3, 3] += up * self.offsets.retract_height
        return GraspPlan(detection.name, "static", T_pre, T_grasp, T_lift, self.seed_for(T_pre))

    def place(self, bb: Blackboard, kind: str) -> PlacePlan:
        a = self.settings.arena
        z = a.platform_height + bb.tower_height + self.block / 2 + self.offsets.place_clearance
        # Dynamic blocks keep the grasp's orientation (the same roll), so they land upright.
        # (Leaning toward the base instead is unreachable above about 0.5 m.)
        roll = self.roll if kind == "dynamic" else 0.0
        T_place = self.top_down((*self.tower_xy, z), 0.0, roll)
        T_pre, T_back = T_place.copy(), T_place.copy()
        T_pre[2, 3] += self.offsets.preplace_height
        T_back[2, 3] += self.offsets.preplace_height
        return PlacePlan(self.tower_xy, T_pre, T_place, T_back, self.seed_for(T_pre))

    def wait_pose(self) -> np.ndarray:
        """TCP pose on the ring of dynamic blocks where it passes nearest the base, at block
        mid-height, fingers straddling the ring, rolled away from the base."""
        a = self.settings.arena
        cx, cy = self.turntable_xy
        toward_base = math.atan2(-cy, -cx) + WAIT_ANGLE
        x = cx + a.dynamic_radius * math.cos(toward_base)
        y = cy + a.dynamic_radius * math.sin(toward_base)
        z = a.turntable_height + self.block / 2 - self.offsets.grasp_depth + DYNAMIC_RAISE
        return self.top_down((x, y, z), 0.0, self.roll)

    def dynamic(self, bb: Blackboard) -> DynamicPlan | None:
        if not self.go_dynamic(bb):
            return None
        s = self.settings
        T_wait = self.wait_pose()
        T_hover, T_lift = T_wait.copy(), T_wait.copy()
        T_hover[2, 3] += HOVER_HEIGHT
        T_lift[2, 3] += self.offsets.retract_height
        q_seed = self.seed_for(T_hover)
        name = f"dynamic{bb.stacked['dynamic'] + 1}"
        grasp = GraspPlan(name, "dynamic", T_wait, T_wait, T_lift, q_seed)
        wait, attempts = s.strategy.dynamic_wait_s, s.strategy.dynamic_attempts
        return DynamicPlan(T_hover, q_seed, wait, attempts, grasp)
