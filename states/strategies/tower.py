"""`tower`: the seed's phases aimed at the 68,000 ceiling (4 static + 8 dynamic on one tower).

Static: the seed's, onto a tower nearer the base (TOWER_PARAMS "tower_x", "tower_abs_y"),
still well inside the goal platform, where the transit from the turntable to every level's
pre-place passes above the tower for both teams. Dynamic: the seed's watch-and-intercept, with
the lean (the hand pitched back toward the base about the finger axis) chosen per tower level:
the lean that covers most of the turntable ring among those whose place at that level is
reachable (pre-place, place and the look back at the tower). The level is the measured one
when the intercept is chosen; the place uses the lean the held block was grasped with (read
off the grasp pose), so the block lands upright whatever happened in between.

The hand never touches a block: a leaning grasp brings the block's upper edge toward the
hand's underside (at HAND_REACH behind the TCP along its z: 2 mm short of touching at 40
degrees with the TCP at the block centre), so a leaning grasp holds the block shallower, the
TCP short of its centre along the approach, until the edge is "hand_clearance" from the hand.

Head to head ("dynamic_first": "contested", the default) the turntable comes first: its
blocks are shared with the other robot, ours on the static platform wait. The dynamic blocks
then form the tower's bottom, and the static ones go on top as far as a top-down place
reaches (level 7) once the turntable has nothing more to offer.

Tunables: TOWER_PARAMS (and the seed's DYNAMIC_PARAMS), each overridable in
`strategy.params`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from motion import grasp, kinematics
from motion.kinematics import IKError
from states.blackboard import Blackboard, Detection
from states.strategies.seed import DYNAMIC_PARAMS, SeedStrategy
from states.strategy import GraspPlan, PlacePlan

# [m] TCP to the lowest point of the hand's collision mesh along TCP z (the Franka hand mesh
# reaches z = 0.066 in the hand frame; the TCP is at 0.1034)
HAND_REACH = 0.1034 - 0.066
# [m] the hand's collision mesh (PyBullet link 8, panda_hand) bounds in the TCP frame: x, y
# (the finger axis: the hand is 0.2 m long along it), z (the approach axis)
HAND_BOX = ((-0.032, 0.032), (-0.104, 0.101), (-0.130, -0.037))
# [m] the open fingers' collision meshes (links 9 and 10, fingers 80 mm apart) in the TCP frame,
# from PyBullet's AABBs less their collision margin: x, y (one finger; the other mirrored in
# y), z. The fingertips reach 10 mm beyond the TCP along the approach.
FINGER_BOX = ((-0.014, 0.014), (0.036, 0.067), (-0.046, 0.010))
NEIGHBOUR_CLEARANCE = 0.015  # [m] kept between the hand and every other turntable block
# [s] after the grasp time the hand is still down among the turntable blocks: the fingers close,
# the grasp is checked, the lift starts (about 1 s), and a loaded controller takes longer (under
# load red nominal seeds 2, 4 and 7 lifted into the next block upstream, 47 s into the match)
NEIGHBOUR_DWELL_S = 2.0
EDGE_SAMPLES = 9  # [1] points per box edge when measuring box-to-box clearance
PLACE_SLACK = 0.01  # [m] a place must also reach this much above its level's height
# [m] a static block placed on dynamic ones (dynamic first) is backed off to the first of these
# heights above its place that IK reaches: the joint move to the next static block starts above
# the tower top (from 5 cm, red seed 4 head to head swept the block just placed off the tower)
STATIC_TOP_RETREATS = (0.15, 0.12, 0.10)
MAX_LEVELS = 12  # [blocks] 4 static + 8 dynamic
WATCH_STEP_DEG = 5.0  # [deg] steps of the watching point toward the base point, out of reach
DYNAMIC_FIRST_MODES = ("contested", "always", "never")
YAW_SAMPLES = tuple(math.radians(d) for d in (0.0, 22.5, 45.0, 67.5))  # [rad] block yaws
TOWER_PARAMS = {
    "tower_x": 0.50,  # [m] tower centre, base x (goal platform centre at 0.562)
    "tower_abs_y": 0.10,  # [m] |y| of the tower centre (goal platform centre at |y| 0.169)
    "leans_deg": (25.0, 30.0, 35.0, 40.0, 45.0),  # [deg] candidate dynamic leans
    "preplace_heights": (0.10, 0.075, 0.05),  # [m] pre-place heights to try, in order
    "ring_samples": 24,  # [1] ring angles sampled per lean to rank its coverage
    "dynamic_watch_angle_deg": -30.0,  # [deg] watching point on the ring from the point
    # nearest the base (+ counter-clockwise, downstream): upstream, to see blocks coming;
    # nearer the base point in WATCH_STEP_DEG steps while out of reach
    "dynamic_watch_inward": 0.10,  # [m] the seed's, further in (reaches further upstream)
    # [m] pre-grasp back along the approach from the grasp (the seed's 0.06 left the open
    # fingertips about 1 cm above the block's top at a 40 deg lean, and the joint move there
    # dipped into it: blue seed 0's first dynamic block was pushed 2 cm and fell off the tower)
    "dynamic_pregrasp_height": 0.10,
    # [m] straight up with a turntable block before the transit (the retract's 0.10 m: the
    # joint move to the tower then dipped 4 cm and swept the held block into the next block
    # on the ring, off the turntable: red seed 1's missing twelfth block)
    "dynamic_lift_height": 0.16,
    # [m] 1-sigma of a turntable block's predicted position at the grasp, at most, to reach for
    # it (the seed's 15 mm): an open finger clears a centred block by 11 mm, and under the
    # hardware profile the finger contacts came with intercepts of 6-8 mm; at 4 mm, seeds 0-19
    # of both teams had none (blue 67,512, red 68,000; the last block 4 s later)
    "dynamic_sigma_max": 0.004,
    "dynamic_commit_s": 10.0,  # [s] furthest an intercept may lie beyond the earliest time
    # asked; a later one is not waited for (look again: an unseen block may come sooner)
    # [m] camera to a static block's centre for a second look straight down at it before the
    # final descent (the scan sees it from further and at a slant; a neighbour's grasp may
    # have pushed it since); 0: no second look
    "static_look_distance": 0.18,
    # look at a turntable block once more from the pre-grasp, just before the timed descent,
    # and move the grasp by the change to its predicted position (the intercept's track is
    # 3-5 s old by then; hardware red seed 17 came in 11 mm behind it, a finger on its top)
    "dynamic_pregrasp_look": True,
    # [m] a place follows the measured top block when it is this close to the column;
    # further off, the tower leans and building upward stops. Following half the offset, the
    # next block sits at most 12.5 mm off the one below (a quarter of its width), and its
    # weight pulls the stack's centre back toward the column; 15 mm stopped 4 of 20 hardware
    # towers of blue (top 16-24 mm off; 28,000-56,500)
    "top_follow_max": 0.025,
    # [m] kept between a leaning grasp's held block's upper edge and the hand: the TCP stops
    # short of the block's centre along the approach until it is. 12 mm was used up under the
    # hardware profile (the hand's body came down on the target block's top edge, fingers open)
    "hand_clearance": 0.012,
    # when to play the turntable before the static blocks: "contested" (only head to head: the
    # other robot takes turntable blocks too, our static ones wait on our own platform),
    # "always" or "never". The dynamic blocks then form the tower's bottom and the static ones
    # go on top, as far as a top-down place reaches (level 7)
    "dynamic_first": "contested",
    # [s] dynamic first: the static blocks' turn once no turntable block has been in view this
    # long (the turntable emptied: its 8 blocks pass the arc about 15 s apart, and waiting
    # costs little, the static blocks take about 15 s), or once only "static_reserve_s" of
    # the match is left
    "dynamic_first_idle_s": 40.0,
    "static_reserve_s": 60.0,
    "top_follow_gain": 0.5,  # [1] share of the top's offset from the column a place follows:
    # all of it would let a steady in-hand offset (a dynamic grasp closes on a moving block)
    # add up level by level; half keeps the tower within twice that offset of the column
}


def _box_points(lo, hi, n: int = EDGE_SAMPLES) -> np.ndarray:
    """(12 n, 3) points along the 12 edges of the box [lo, hi] (corners included)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    u = np.linspace(0.0, 1.0, n)
    out = []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        for i in (0, 1):
            for j in (0, 1):
                P = np.empty((n, 3))
                P[:, axis] = lo[axis] + u * (hi[axis] - lo[axis])
                P[:, others[0]] = (lo, hi)[i][others[0]]
                P[:, others[1]] = (lo, hi)[j][others[1]]
                out.append(P)
    return np.vstack(out)


def _to_box(P: np.ndarray, lo, hi) -> np.ndarray:
    """[m] distance of each point (N, 3) to the box [lo, hi] (0 inside)."""
    d = np.maximum(np.maximum(np.asarray(lo) - P, P - np.asarray(hi)), 0.0)
    return np.sqrt(np.sum(d * d, axis=1))


def _solid(box) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, edge points) of a box given as ((x0, x1), (y0, y1), (z0, z1))."""
    lo, hi = np.array([b[0] for b in box]), np.array([b[1] for b in box])
    return lo, hi, _box_points(lo, hi)


def _mirrored_y(box):
    """The box mirrored in the TCP's y (the other finger)."""
    x, (y0, y1), z = box
    return x, (-y1, -y0), z


_HAND = _solid(HAND_BOX)
_HAND_RADIUS = float(np.max(np.linalg.norm(_HAND[2], axis=1)))  # [m] from the TCP
_OPEN_HAND = (_HAND, _solid(FINGER_BOX), _solid(_mirrored_y(FINGER_BOX)))  # fingers at +-y
_CUBES: dict[float, np.ndarray] = {}


def _cube_points(block: float) -> np.ndarray:
    if block not in _CUBES:
        h = block / 2
        _CUBES[block] = _box_points((-h, -h, -h), (h, h, h))
    return _CUBES[block]


def _box_gap(T_tcp_block: np.ndarray, lo, hi, edges: np.ndarray, block: float) -> float:
    """[m] gap between the box [lo, hi] of the TCP frame (edge points `edges`) and a cube of
    side `block` at T_tcp_block: the least distance of either box's edge points to the other
    box (0 when they overlap)."""
    h = block / 2
    in_tcp = _cube_points(block) @ T_tcp_block[:3, :3].T + T_tcp_block[:3, 3]
    T_block_tcp = np.linalg.inv(T_tcp_block)
    in_block = edges @ T_block_tcp[:3, :3].T + T_block_tcp[:3, 3]
    return float(min(_to_box(in_tcp, lo, hi).min(),
                     _to_box(in_block, (-h, -h, -h), (h, h, h)).min()))


def hand_clearance(T_tcp: np.ndarray, T_block: np.ndarray, block: float) -> float:
    """[m] gap between the hand (HAND_BOX at TCP pose T_tcp) and a cube of side `block` at
    T_block (0 when they overlap)."""
    return _box_gap(np.linalg.inv(T_tcp) @ T_block, *_HAND, block)


def open_hand_clearance(T_tcp: np.ndarray, T_block: np.ndarray, block: float) -> float:
    """[m] gap between the hand with its fingers open (HAND_BOX and both FINGER_BOXes at TCP
    pose T_tcp) and a cube of side `block` at T_block (0 when they overlap)."""
    T_tcp_block = np.linalg.inv(T_tcp) @ T_block
    return min(_box_gap(T_tcp_block, *solid, block) for solid in _OPEN_HAND)


def corner_reach(lean: float, block: float) -> float:
    """[m] how far a block held centred at a lean [rad] reaches back toward the hand along
    the TCP z (its upper edge in the plane of the lean)."""
    return block / 2 * (math.cos(lean) + math.sin(lean))


def lean_depth(lean: float, block: float, depth: float = 0.0,
               clearance: float = TOWER_PARAMS["hand_clearance"]) -> float:
    """[m] grasp depth (TCP beyond the block centre along the approach, + deeper) that keeps a
    block held at `lean` [rad] `clearance` [m] from the hand: `depth` or shallower."""
    return min(depth, HAND_REACH - clearance - corner_reach(lean, block))


class TowerStrategy(SeedStrategy):
    """The seed's choices with a per-level lean, a hand-safe grasp depth and a nearer tower."""

    name = "tower"
    PARAMS = {**DYNAMIC_PARAMS, **TOWER_PARAMS}
    # a static block never seen is never taken, and every block above its level stands one
    # block lower (red aa5cdcd seed 35, hardware: 3 static blocks, 58,250)
    scan_retries = 2

    def __init__(self, settings):
        super().__init__(settings)
        self.tower_xy = (self._tparam("tower_x"), -self._tparam("tower_abs_y") * self.mirror)
        self.leans = [math.radians(float(d)) for d in self._tparam("leans_deg")]
        self.preplace_heights = [float(h) for h in self._tparam("preplace_heights")]
        self._plans: dict[int, tuple[float, float] | None] = {}  # level -> (lean, pre-place)
        self._coverage: dict[float, float] = {}  # lean -> ring coverage
        self._q_hover: np.ndarray | None = None  # IK of the watching pose, once dynamic
        self._neighbours = None  # () -> other turntable blocks' poses, during an intercept
        mode = str(self._tparam("dynamic_first"))
        if mode not in DYNAMIC_FIRST_MODES:
            raise ValueError(f"strategy.params.dynamic_first: {mode!r} is not one of "
                             f"{', '.join(DYNAMIC_FIRST_MODES)}")
        # the turntable before the static blocks; then done, once that dynamic phase ended
        self._dynamic_first = mode == "always" or (mode == "contested"
                                                   and settings.opponent.plays)
        self._dynamic_done = False

    TOWER_DEFAULTS: dict = TOWER_PARAMS  # this strategy's parameter defaults
    SEED_DEFAULTS: dict = DYNAMIC_PARAMS  # the seed's, under them

    def _tparam(self, key: str):
        return self.settings.strategy.params.get(key, self.TOWER_DEFAULTS[key])

    def _param(self, key: str) -> float:
        """A dynamic-phase parameter: the settings', else this strategy's, else the seed's."""
        default = self.TOWER_DEFAULTS.get(key, self.SEED_DEFAULTS.get(key))
        return float(self.settings.strategy.params.get(key, default))

    # -- lean and depth --------------------------------------------------------------------
    def depth(self, lean: float) -> float:
        """[m] grasp depth for a dynamic grasp at `lean` [rad]."""
        return lean_depth(lean, self.block, self.offsets.grasp_depth,
                          self._param("hand_clearance"))

    def _place_poses(self, level: int, lean: float, preplace: float):
        """(T_pre, T_place, T_back) placing a block held at `lean` [rad] on level `level`."""
        a = self.settings.arena
        z = a.platform_height + level * self.block + self.block / 2 + self.offsets.place_clearance
        T_up = np.eye(4)
        T_up[:3, 3] = (*self.tower_xy, z)
        T_place = grasp.grasp_tcp(T_up, 0, "tilted", self.depth(lean), tilt=lean)
        T_pre = T_place.copy()
        T_pre[2, 3] += preplace
        return T_pre, T_place, self._sighted(T_place)

    def _place_reachable(self, level: int, lean: float, preplace: float) -> bool:
        """Whether IK reaches the place's poses in turn, as Transit, Lower and Retreat do, with
        the tower at its level's height and PLACE_SLACK higher (a measured top varies)."""
        for dz in (0.0, PLACE_SLACK):
            seed = None
            for T in self._place_poses(level, lean, preplace):
                T[2, 3] += dz
                try:
                    seed = kinematics.inverse(T, self.seed_for(T) if seed is None else seed,
                                              margin=self.settings.safety.joint_margin)
                except IKError:
                    return False
        return True

    def ring_coverage(self, lean: float) -> float:
        """[0, 1] share of sampled ring points (angles across the grasp zone about the point
        nearest the base, nominal radius, yaws over a quarter turn) with a reachable grasp at
        `lean` [rad]."""
        if lean in self._coverage:
            return self._coverage[lean]
        a = self.settings.arena
        n = int(self._tparam("ring_samples"))
        zone = math.radians(self._param("dynamic_zone_deg"))
        cx, cy = self.turntable_xy
        toward = math.atan2(-cy, -cx)
        pre_h, lift_h = self._param("dynamic_pregrasp_height"), self.dynamic_lift()
        margin = self.settings.safety.joint_margin
        ik = lambda T, seed: kinematics.inverse(T, seed, margin=margin)  # noqa: E731
        saved, self.roll = self.roll, lean
        ok = total = 0
        try:
            for i in range(n):
                phi = -zone + 2 * zone * (i + 0.5) / n
                for yaw in YAW_SAMPLES:
                    T = np.eye(4)
                    T[:3, :3] = grasp.rot_z(yaw + phi)
                    T[:3, 3] = (cx + a.dynamic_radius * math.cos(toward + phi),
                                cy + a.dynamic_radius * math.sin(toward + phi),
                                a.turntable_height + self.block / 2)
                    total += 1
                    ok += self._reachable(T, pre_h, lift_h, self.seed_for(T), ik) is not None
        finally:
            self.roll = saved
        self._coverage[lean] = ok / total
        return self._coverage[lean]

    def level_plan(self, level: int) -> tuple[float, float] | None:
        """(lean [rad], pre-place height [m]) for a dynamic block on level `level`: of the
        leans whose place there is reachable, the one covering most of the ring, then the one
        with the higher pre-place (the transit to it stays higher above the tower); None when
        none is."""
        if level not in self._plans:
            best = None
            for lean in self.leans:
                h = next((h for h in self.preplace_heights
                          if self._place_reachable(level, lean, h)), None)
                if h is None:
                    continue
                score = (round(self.ring_coverage(lean), 6), h)  # then the higher pre-place
                if best is None or score > best[0]:
                    best = (score, lean, h)
            self._plans[level] = None if best is None else (best[1], best[2])
        return self._plans[level]

    def _held_lean(self, bb: Blackboard) -> float:
        """[rad] the lean of the grasp the held block was taken with (0 for top-down); before
        a grasp (DynamicWait plans the whole cycle) the lean the intercept chose."""
        g = bb.grasp
        if g is None or bb.holding is None or g.name != bb.holding:
            return self.roll
        return math.acos(max(-1.0, min(1.0, -float(g.T_grasp[2, 2]))))

    # -- the seed's hooks ------------------------------------------------------------------
    def _family(self) -> str:
        return "tilted"

    def _dynamic_grasps(self, T_block: np.ndarray) -> list[np.ndarray]:
        """Face-aligned grasps at the current lean (self.roll), held at its hand-safe depth;
        during an intercept, only those whose hand clears the other turntable blocks."""
        T = grasp.normalize_block_pose(T_block)
        out = []
        for k in range(4):
            T_grasp = grasp.grasp_tcp(T, k, "tilted", self.depth(self.roll), tilt=self.roll)
            if self.roll <= 0.0 or float(T_grasp[:2, 2] @ T[:2, 3]) > 0.0:  # leans away from base
                out.append(T_grasp)
        neighbours = self._neighbours() if self._neighbours is not None else []
        return [g for g in out if self.clears(g, neighbours)]

    def dynamic_lift(self) -> float:
        return self._param("dynamic_lift_height")

    def clears(self, T_grasp: np.ndarray, neighbours: list[np.ndarray],
               heights: tuple[float, float] | None = None) -> bool:
        """Whether the hand, its fingers open, keeps NEIGHBOUR_CLEARANCE from every neighbour
        (block poses) at the grasp's pre-grasp, grasp and lift poses (`heights`: the
        pre-grasp's and the lift's above the grasp; default the turntable's)."""
        if not neighbours:
            return True
        if heights is None:
            heights = (self._param("dynamic_pregrasp_height"), self.dynamic_lift())
        T_pre, T_lift = grasp.pick_poses(T_grasp, *heights)
        reach = _HAND_RADIUS + math.sqrt(3) * self.block / 2 + NEIGHBOUR_CLEARANCE
        return all(open_hand_clearance(T, N, self.block) >= NEIGHBOUR_CLEARANCE
                   for T in (T_pre, T_grasp, T_lift) for N in neighbours
                   if np.linalg.norm(N[:3, 3] - T[:3, 3]) < reach)  # nearer ones only

    def grasp(self, bb: Blackboard, detection: Detection) -> GraspPlan:
        """The top-down grasp along the block's faces, turned a quarter turn when its open
        fingers would come within NEIGHBOUR_CLEARANCE of another static block there (blocks
        crowded, or one nudged next to another): measured, a finger brushed the neighbour 64
        mm from the grasped block's centre."""
        plan = super().grasp(bb, detection)
        neighbours = [d.T_base_block for n, d in bb.detections.items()
                      if n != detection.name and d.kind == "static" and n not in bb.tower_blocks]
        heights = (self.offsets.pregrasp_height, self.offsets.retract_height)
        if self.clears(plan.T_grasp, neighbours, heights):
            return plan
        quarter = np.eye(4)
        quarter[:3, :3] = grasp.rot_z(math.pi / 2)
        turned = plan.T_grasp @ quarter  # about the TCP's z, pointing down
        if not self.clears(turned, neighbours, heights):
            return plan  # neither clears: the faces' own
        T_pre, T_lift = grasp.pick_poses(turned, *heights)
        return dataclasses.replace(plan, T_pregrasp=T_pre, T_grasp=turned, T_lift=T_lift,
                                   q_seed=self.seed_for(T_pre))

    def safe_pose(self) -> np.ndarray:
        """The seed's safe pose in the static phase; once dynamic, the turntable watching pose.
        (The seed's puts the hand 0.1 m beside the tower centre at z 0.56-0.65 m, inside a
        tower of 8 or more blocks, and the way there from the turntable crosses the tower.)"""
        return super().safe_pose() if self._q_hover is None else self._q_hover.copy()

    def seed_for(self, T_base_tcp: np.ndarray) -> np.ndarray:
        """The seed's IK seeds, from the seed's safe pose in both phases (same IK branches)."""
        q_hover, self._q_hover = self._q_hover, None
        try:
            return super().seed_for(T_base_tcp)
        finally:
            self._q_hover = q_hover

    # -- the order of the phases -----------------------------------------------------------
    def dynamic_first(self, bb: Blackboard) -> bool:
        """Head to head (by default): the turntable before the static blocks, once."""
        return self._dynamic_first and not self._dynamic_done

    def go_dynamic(self, bb: Blackboard) -> bool:
        """The seed's, but never again after a dynamic phase that came first."""
        return super().go_dynamic(bb) and not self._dynamic_done

    def turn_static(self, bb: Blackboard, idle_s: float) -> str:
        """Dynamic first: leave the turntable for the static blocks when it can offer nothing
        more (`idle_s` infinite), when no turntable block has been in view for
        "dynamic_first_idle_s", or when only "static_reserve_s" of the match is left; "" to
        stay (and always when the dynamic phase did not come first)."""
        if not self.dynamic_first(bb):
            return ""
        idle_max, reserve = self._param("dynamic_first_idle_s"), self._param("static_reserve_s")
        if math.isinf(idle_s):
            reason = "the dynamic phase ends"
        elif idle_s >= idle_max:
            reason = f"no turntable block in view for {idle_s:.0f} s"
        elif bb.time_left <= reserve:
            reason = f"{reserve:.0f} s of the match kept for the static blocks"
        else:
            return ""
        self._dynamic_done = True
        return reason

    def dynamic(self, bb: Blackboard):
        if self.level_plan(bb.tower_count(self.block)) is None:
            return None
        plan = super().dynamic(bb)
        if plan is not None and self._q_hover is None:
            try:
                self._q_hover = kinematics.inverse(plan.T_hover, plan.q_seed,
                                                   margin=self.settings.safety.joint_margin)
            except IKError:
                pass
        return plan

    def wait_pose(self) -> np.ndarray:
        """TCP pose (top-down) watching the turntable: the seed's, moved upstream along the
        ring by "dynamic_watch_angle_deg", or as far toward it as IK reaches."""
        a = self.settings.arena
        cx, cy = self.turntable_xy
        r = a.dynamic_radius + self._param("dynamic_watch_inward")
        z = a.turntable_height + self.block / 2 + self._param("dynamic_watch_height")
        angle = self._param("dynamic_watch_angle_deg")
        steps = int(abs(angle) // WATCH_STEP_DEG)
        poses = []
        for i in range(steps + 1):
            toward = math.atan2(-cy, -cx) + math.radians(angle * (1 - i / max(steps, 1)))
            x, y = cx + r * math.cos(toward), cy + r * math.sin(toward)
            poses.append(self.top_down((x, y, z), toward + math.pi))  # TCP x toward the centre
        return self._first_reachable(poses, poses[-1])

    def _first_reachable(self, poses, otherwise: np.ndarray) -> np.ndarray:
        """The first of the TCP poses IK reaches from the seed's IK seeds, else `otherwise`."""
        for T in poses:
            try:
                kinematics.inverse(T, self.seed_for(T), margin=self.settings.safety.joint_margin)
                return T
            except IKError:
                continue
        return otherwise

    def intercept(self, bb, names, predict, t_earliest, q_from, ik):
        """The seed's intercept with the lean chosen for the level the block will go on, and
        only grasps whose hand keeps NEIGHBOUR_CLEARANCE from every other tracked turntable
        block (at a high lean the 0.2 m hand reaches down to a close neighbour's top); None
        when the earliest lies more than "dynamic_commit_s" beyond t_earliest [s]."""
        plan = self.level_plan(bb.tower_count(self.block))
        if plan is None:
            return None
        self.roll = plan[0]
        asked: list[tuple[str, float]] = []

        def recorded(name: str, t: float) -> np.ndarray:
            asked.append((name, t))
            return predict(name, t)

        self._neighbours = lambda: [  # the others where they are when this block is asked
            # for, and NEIGHBOUR_DWELL_S later (the hand is still down among them)
            predict(other, asked[-1][1] + dt)
            for other in names for dt in (0.0, NEIGHBOUR_DWELL_S)
            if asked and other != asked[-1][0] and other not in bb.tower_blocks]
        try:
            found = super().intercept(bb, names, recorded, t_earliest, q_from, ik)
        finally:
            self._neighbours = None
        if found is None or found[0].t_arrive > t_earliest + self._param("dynamic_commit_s"):
            return None
        return found

    def top_offset(self, bb: Blackboard) -> np.ndarray:
        """(2,) [m] the measured top block's centre from the tower column (0 before one)."""
        if bb.tower_top_xy is None or bb.tower_height < self.block / 2:
            return np.zeros(2)
        return np.subtract(bb.tower_top_xy, self.tower_xy)

    def _over_top(self, bb: Blackboard, plan: PlacePlan) -> PlacePlan:
        """The plan moved toward the measured top block (from the nominal column) by
        "top_follow_gain" of its offset."""
        d = self.top_offset(bb)
        if not d.any() or float(np.hypot(*d)) > self._tparam("top_follow_max"):
            return plan
        d = d * float(self._tparam("top_follow_gain"))
        poses = []
        for T in (plan.T_preplace, plan.T_place, plan.T_retreat):
            T = T.copy()
            T[:2, 3] += d
            poses.append(T)
        return dataclasses.replace(plan, T_preplace=poses[0], T_place=poses[1],
                                   T_retreat=poses[2], q_seed=self.seed_for(poses[0]))

    def close_look(self, bb: Blackboard, plan: GraspPlan) -> float | None:
        d = float(self._tparam("static_look_distance"))
        return d if d > 0 else None

    def pregrasp_look(self, bb: Blackboard, plan: GraspPlan) -> bool:
        return bool(self._tparam("dynamic_pregrasp_look"))

    def place(self, bb: Blackboard, kind: str) -> PlacePlan:
        """The place over the measured top; a static block on dynamic ones (dynamic first: a
        tall tower) rises straight up to its pre-place height before the transit (head to
        head, blue seeds 0 and 9, the hand touched a dynamic block of the tower during the
        joint move there from the static platform's lift height) and backs off higher after
        the release (STATIC_TOP_RETREATS)."""
        plan = self._over_top(bb, self._place(bb, kind))
        if kind == "static" and bb.stacked.get("dynamic", 0) > 0:
            plan = dataclasses.replace(plan, rise_to=float(plan.T_preplace[2, 3]),
                                       T_retreat=self._high_retreat(plan))
        return plan

    def _high_retreat(self, plan: PlacePlan) -> np.ndarray:
        """The place's pose raised by the first of STATIC_TOP_RETREATS that IK reaches (else
        the plan's own retreat)."""
        raised = []
        for dz in STATIC_TOP_RETREATS:
            T = plan.T_place.copy()
            T[2, 3] += dz
            raised.append(T)
        return self._first_reachable(raised, plan.T_retreat)

    def _place(self, bb: Blackboard, kind: str) -> PlacePlan:
        if kind != "dynamic":
            return super().place(bb, kind)
        level = bb.tower_count(self.block)
        lean = self._held_lean(bb)
        plan = self.level_plan(level)
        preplace = plan[1] if plan is not None else self.preplace_heights[-1]
        T_pre, T_place, T_back = self._place_poses(level, lean, preplace)
        # the measured top may sit between levels: place on it, not on the level's height
        dz = bb.tower_height - level * self.block
        for T in (T_pre, T_place, T_back):
            T[2, 3] += dz
        return PlacePlan(self.tower_xy, T_pre, T_place, T_back, self.seed_for(T_pre))

    def should_stop(self, bb: Blackboard) -> str:
        reason = super().should_stop(bb)
        if reason:
            return reason
        if bb.tower_count(self.block) >= MAX_LEVELS:
            return f"the tower has {MAX_LEVELS} blocks"
        off = float(np.hypot(*self.top_offset(bb)))
        if off > self._tparam("top_follow_max"):
            return f"the tower leans: its top is {1000 * off:.0f} mm off the column"
        return ""



# `tower` as it stood when it first won every solo seed and lost the head-to-head margins
# (issue 30): its parameters frozen here, so that every change to `tower` is measured against it
# in one tournament. Only the defaults are frozen; the code is `tower`'s.
CLASSIC_PARAMS = {
    "tower_x": 0.5, "tower_abs_y": 0.1, "leans_deg": (25.0, 30.0, 35.0, 40.0, 45.0),
    "preplace_heights": (0.1, 0.075, 0.05), "ring_samples": 24,
    "dynamic_watch_angle_deg": -30.0, "dynamic_watch_inward": 0.1,
    "dynamic_pregrasp_height": 0.1, "dynamic_lift_height": 0.16, "dynamic_sigma_max": 0.004,
    "dynamic_commit_s": 10.0, "static_look_distance": 0.18, "dynamic_pregrasp_look": True,
    "top_follow_max": 0.025, "hand_clearance": 0.012, "dynamic_first": "contested",
    "dynamic_first_idle_s": 40.0, "static_reserve_s": 60.0, "top_follow_gain": 0.5,
}
CLASSIC_SEED_PARAMS = {
    "dynamic_watch_height": 0.25, "dynamic_watch_inward": 0.05, "dynamic_look_frames": 3,
    "dynamic_look_interval_s": 0.25, "dynamic_look_wait_s": 1.0, "dynamic_idle_after_s": 30.0,
    "dynamic_idle_wait_s": 4.0, "dynamic_lead_s": 1.0, "dynamic_zone_deg": 60.0,
    "dynamic_step_s": 0.25, "dynamic_horizon_s": 40.0, "dynamic_close_lead_s": 0.15,
    "dynamic_pregrasp_height": 0.06, "dynamic_sigma_max": 0.015,
    "dynamic_contested_commit_s": 10.0,
}


class TowerClassicStrategy(TowerStrategy):
    """`tower` with the parameter defaults of 5e58a81, frozen (the reference of issue 30)."""

    name = "tower-classic"
    PARAMS = {**CLASSIC_SEED_PARAMS, **CLASSIC_PARAMS}  # the tunables (app.commands.tune)
    TOWER_DEFAULTS = CLASSIC_PARAMS
    SEED_DEFAULTS = CLASSIC_SEED_PARAMS
