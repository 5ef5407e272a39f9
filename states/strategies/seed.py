"""`seed`: the reference solution, kept as a baseline, with the parameters its authors gave.

Static: scan from one pose per team, take the nearest block not yet tried, top-down (gripper
along world -z) 5 cm above it, straight down to its mid-height, close, check the fingers;
retract 10 cm. Place: on the goal platform at x = 0.562, |y| = 0.13 (toward the robot's
centre line), at the measured tower height.

Dynamic (after the static blocks), the seed's shape timed by vision instead of blind: watch
the turntable from above the ring point nearest the base, pick the block that will next pass
through reach, predict its pose at an intercept time, wait at a pre-grasp above that pose and
descend straight so that the open fingers surround it then; close at once, check the fingers;
after a few misses start afresh. The grasp holds two parallel faces with the hand leaning
back toward the base by `strategy.dynamic_roll_deg` (pitched about the finger axis, fingers
horizontal; 0 is top-down): 25 degrees reaches about +/-45 degrees of ring around the nearest
point, top-down only +/-15. Dynamic blocks are placed leaning the same way (so they land
upright), and the tower is looked at from along the lean. Tunables: DYNAMIC_PARAMS, each
overridable in `strategy.params`.
"""

from __future__ import annotations

import math

import numpy as np

from motion import grasp, panda
from motion.trajectory import PLAN_ERRORS
from states.blackboard import Blackboard, Detection
from states.strategy import DynamicPlan, GraspPlan, PlacePlan, Strategy

PI = math.pi
SCAN_RED = np.array([-PI / 12, 0.0, 0.0, -PI / 2, 0.0, PI / 2, PI / 4])  # [rad]
SCAN_BLUE = np.array([PI / 12, 0.0, 0.0, -PI / 2, 0.0, PI / 2, -PI / 4])  # [rad]
SAFE = np.array([0.0, 0.0, 0.0, -PI / 2, 0.0, PI / 2, PI / 4])  # [rad]
TOWER_X = 0.562  # [m] tower centre, base x
TOWER_ABS_Y = 0.13  # [m] |y| of the tower centre (goal platform centre is at |y| 0.169)
TOWER_LOOK_DISTANCE = 0.13  # [m] camera to the tower top when looking at it after a leaning place
WAIT_ANGLE = 0.0  # [rad] watching point on the ring, from the point nearest the base (+ CCW)
# The dynamic phase's parameters (override any of them in settings.strategy.params).
DYNAMIC_PARAMS = {
    "dynamic_watch_height": 0.25,  # [m] TCP above block mid-height when watching the turntable
    "dynamic_watch_inward": 0.05,  # [m] watching TCP this much nearer the base than the ring
    "dynamic_look_frames": 3,  # [frames] per look at the turntable
    "dynamic_look_interval_s": 0.25,  # [s] between those frames
    "dynamic_look_wait_s": 1.0,  # [s] before looking again when no block comes within reach
    # [s] no turntable block in view for this long: one frame per look, "dynamic_idle_wait_s"
    # apart (an emptied turntable watched at full rate cost two robots 3 frames per 1.5 s
    # each for the last three minutes of a head-to-head match)
    "dynamic_idle_after_s": 30.0,
    "dynamic_idle_wait_s": 4.0,
    "dynamic_lead_s": 1.0,  # [s] margin beyond the planned move and descent to an intercept
    "dynamic_zone_deg": 60.0,  # [deg] half-width of the ring arc (about the point nearest the
    # base) searched for intercepts; IK decides within it
    "dynamic_step_s": 0.25,  # [s] time step of the intercept search
    "dynamic_horizon_s": 40.0,  # [s] how far ahead an intercept may be
    "dynamic_close_lead_s": 0.15,  # [s] the descent ends this long before the block is centred
    # between the fingers (they close on it meanwhile)
    "dynamic_pregrasp_height": 0.06,  # [m] pre-grasp back along the approach from the grasp
    # [m] 1-sigma of a block's predicted position at the grasp, at most, to reach for it
    # (measured under the hardware profile: 3-sample tracks predicted 7-9 s ahead have 9-12 mm
    # and miss by 5-8 mm; a track last seen 95 s before had 113 mm and the fingers landed on it)
    "dynamic_sigma_max": 0.015,
    "dynamic_contested_commit_s": 10.0,  # [s] head to head only: furthest an intercept may lie
    # beyond the earliest time asked; a later one is not waited for at the pre-grasp, where the
    # camera cannot see the block coming (the opponent may take it meanwhile): watch instead
}


def block_yaw(T_base_block: np.ndarray) -> float:
    """[rad] yaw of the block's horizontal faces in [-pi/4, pi/4) (a cube looks the same every
    quarter turn), whichever face is up."""
    yaw = grasp.block_yaw(grasp.normalize_block_pose(T_base_block))
    return (yaw + PI / 4) % (PI / 2) - PI / 4


class SeedStrategy(Strategy):
    """The reference solution's choices."""

    name = "seed"
    PARAMS = DYNAMIC_PARAMS

    def __init__(self, settings):
        super().__init__(settings)
        s = settings
        self.block = s.arena.block_size
        self.offsets = s.offsets
        self.roll = math.radians(s.strategy.dynamic_roll_deg)
        self.max_attempts = s.strategy.max_grasp_attempts
        self.goal_xy = (s.arena.goal_platform_xy[0], s.arena.goal_platform_xy[1] * self.mirror)
        self.tower_xy = (TOWER_X, -TOWER_ABS_Y * self.mirror)
        self.turntable_xy = (0.0, -s.arena.base_world_y * self.mirror)
        self.contested = s.opponent.plays  # the other team's Panda takes turntable blocks too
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
        if kind == "dynamic":  # held leaning as grasped: lean the same, away from the base (+x)
            T_up = np.eye(4)
            T_up[:3, 3] = (*self.tower_xy, z)
            T_place = grasp.grasp_tcp(T_up, 0, self._family(), 0.0, tilt=self.roll)
        else:
            T_place = self.top_down((*self.tower_xy, z))
        T_pre = T_place.copy()
        T_pre[2, 3] += self.offsets.preplace_height
        T_back = T_pre.copy()
        if kind == "dynamic" and self.roll > 0.0:  # leaning: back off along the lean so the
            T_back = self._sighted(T_place)  # camera looks straight at the new tower top
        return PlacePlan(self.tower_xy, T_pre, T_place, T_back, self.seed_for(T_pre))

    # -- dynamic: watch, intercept, place with the grasp's lean ----------------------------
    def _param(self, key: str) -> float:
        return float(self.settings.strategy.params.get(key, DYNAMIC_PARAMS[key]))

    def dynamic_lift(self) -> float:
        """[m] how far a turntable block is lifted straight up before the transit."""
        return self.offsets.retract_height

    def _ring_angle(self, xy) -> float:
        """[rad] angle of a point about the turntable centre from the ring point nearest the
        base, in (-pi, pi] (+ counter-clockwise)."""
        cx, cy = self.turntable_xy
        a = math.atan2(xy[1] - cy, xy[0] - cx) - math.atan2(-cy, -cx)
        return math.remainder(a, 2 * PI)

    def _sighted(self, T_place: np.ndarray) -> np.ndarray:
        """TCP pose of T_place's orientation whose camera axis meets the top face of the block
        just released, TOWER_LOOK_DISTANCE away."""
        R = T_place[:3, :3]
        o = self.offsets
        t_cam = panda.T_EE_CAMERA[:3, 3] + (o.camera_x, o.camera_y, o.camera_z)
        top = T_place[:3, 3] + (0.0, 0.0, self.block / 2)
        T = T_place.copy()
        T[:3, 3] = top - TOWER_LOOK_DISTANCE * R[:, 2] - R @ t_cam
        return T

    def wait_pose(self) -> np.ndarray:
        """TCP pose (top-down) over the ring point nearest the base, where the dynamic phase
        watches the turntable from: the camera (5 cm along TCP x) right above the ring, the
        image's long side along the ring, high enough to see the whole grasp zone."""
        a = self.settings.arena
        cx, cy = self.turntable_xy
        toward_base = math.atan2(-cy, -cx) + WAIT_ANGLE
        r = a.dynamic_radius + self._param("dynamic_watch_inward")
        x, y = cx + r * math.cos(toward_base), cy + r * math.sin(toward_base)
        z = a.turntable_height + self.block / 2 + self._param("dynamic_watch_height")
        return self.top_down((x, y, z), toward_base + PI)  # TCP x toward the centre

    def dynamic(self, bb: Blackboard) -> DynamicPlan | None:
        if not self.go_dynamic(bb):
            return None
        s = self.settings
        T_hover = self.wait_pose()
        return DynamicPlan(
            T_hover, self.seed_for(T_hover), self._param("dynamic_look_wait_s"),
            s.strategy.dynamic_attempts, int(self._param("dynamic_look_frames")),
            self._param("dynamic_look_interval_s"), self._param("dynamic_lead_s"),
            self._param("dynamic_sigma_max"), self._param("dynamic_idle_after_s"),
            self._param("dynamic_idle_wait_s"),
        )  # fmt: skip

    def _family(self) -> str:
        return "top" if self.roll <= 0.0 else "tilted"

    def _dynamic_grasps(self, T_block: np.ndarray) -> list[np.ndarray]:
        """Face-aligned grasp TCPs of a turntable block: fingers across two parallel faces,
        the hand pitched by the lean (self.roll) about the finger axis, leaning back toward the
        base (top-down: all four yaws)."""
        T = grasp.normalize_block_pose(T_block)
        family = self._family()
        out = []
        for k in range(4):
            T_grasp = grasp.grasp_tcp(T, k, family, self.offsets.grasp_depth, tilt=self.roll)
            lean = T_grasp[:2, 2]
            if family == "top" or float(lean @ T[:2, 3]) > 0.0:  # TCP z leans away from the base
                out.append(T_grasp)
        return out

    def intercept(self, bb, names, predict, t_earliest, q_from, ik):
        """Step through time from t_earliest; the first (block, time) inside the grasp zone
        with a reachable face-aligned grasp (pre-grasp, grasp and lift by IK, nearest q_from)."""
        zone = math.radians(self._param("dynamic_zone_deg"))
        step, horizon = self._param("dynamic_step_s"), self._param("dynamic_horizon_s")
        close_lead = self._param("dynamic_close_lead_s")
        pre_h, lift_h = self._param("dynamic_pregrasp_height"), self.dynamic_lift()
        omega = self.settings.arena.turntable_speed
        best = None
        for name in names:
            if name in bb.tower_blocks or bb.attempts.get(name, 0) >= self.max_attempts:
                continue
            t = t_earliest
            while t <= t_earliest + horizon and (best is None or t < best[0]):
                T_block = predict(name, t + close_lead)
                phi = self._ring_angle(T_block[:2, 3])
                if abs(phi) > zone:
                    if phi * omega > 0:  # past the zone: it comes back only after a turn
                        break
                    t += step
                    continue
                found = self._reachable(T_block, pre_h, lift_h, q_from, ik)
                if found is not None:
                    T_pre, T_grasp, T_lift, q_pre = found
                    plan = GraspPlan(name, "dynamic", T_pre, T_grasp, T_lift, q_pre, t_arrive=t)
                    best = (t, plan, q_pre)
                    break
                t += step
        if best is None:
            return None
        if self.contested and best[0] > t_earliest + self._param("dynamic_contested_commit_s"):
            return None  # too far ahead to wait for blind: look again meanwhile
        return best[1], best[2]

    def _reachable(self, T_block, pre_h, lift_h, q_from, ik):
        """(T_pre, T_grasp, T_lift, q_pre) of the reachable grasp nearest q_from, or None."""
        best = None
        for T_grasp in self._dynamic_grasps(T_block):
            T_pre, T_lift = grasp.pick_poses(T_grasp, pre_h, lift_h)
            try:
                q_pre = ik(T_pre, self.seed_for(T_pre))
                q_grasp = ik(T_grasp, q_pre)
                ik(T_lift, q_grasp)
            except PLAN_ERRORS:
                continue
            cost = float(np.max(np.abs(q_pre - q_from)))
            if best is None or cost < best[0]:
                best = (cost, (T_pre, T_grasp, T_lift, q_pre))
        return None if best is None else best[1]
