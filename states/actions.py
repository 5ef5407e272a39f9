"""What each state does: one function per state (by its name inside its phase) that acts through
the skills, updates the blackboard and returns the outcome (the trigger to fire next).

Static and Dynamic share the Grasp, Retract and Place actions; the grasp plan's `kind` tells
them apart where they differ. Planning errors (IKError, TrajectoryError) in a grasp skip the
block; anything else raises and reaches Recover through the machine's on_exception.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from motion import kinematics
from motion.trajectory import PLAN_ERRORS
from settings.model import Settings
from states import calibration
from states.blackboard import Blackboard
from states.skills import LateError, Skills
from states.strategy import STATIC_BLOCKS, DynamicPlan, GraspPlan, PlacePlan, Strategy

# [s] DynamicWait hands over to Approach this long before the timed descent must start
# (Approach opens the fingers, already open, which takes a gripper command's time).
DESCENT_SLACK_S = 1.2
# [m] a look from the pre-grasp may move a turntable grasp this far (the open fingers clear a
# centred block by 11 mm); further, the look and the track disagree: the intercept is skipped
PREGRASP_SHIFT_MAX = 0.015
# [s] the look from the pre-grasp waits until this long before the timed descent starts. The
# wrist camera sits 5 cm off the TCP axis, so from the pre-grasp a block at its grasp point
# shows 146 px below the image centre (v 370 of 448). A look at the handover, 1-1.5 s
# earlier, saw it 15-20 mm upstream, and where the ring runs toward the hand side that is the
# image's lower edge (predicted at v 414-445: unseen, 1 look in 8; seen up to v 407). Later,
# it is half as far upstream, and the track's prediction is for a shorter horizon.
PREGRASP_LOOK_LEAD_S = 0.35
INTERCEPT_GUESS_S = 0.6  # [s] first guess of the move to a pre-grasp and of the descent
INTERCEPT_ROUNDS = 3  # [1] rounds of settling an intercept's timing
# [m] a turntable pre-grasp is entered straight down from this much above it: the joint move
# there from the watching pose turns the hand into its lean on the way, and its open fingers
# swept within 9 mm of the block coming to the grasp (red seed 2, charging off) and, on a
# loaded machine, into it (red seeds 2 and 4, the block knocked over at 46-50 s)
PREGRASP_RISE = 0.06
RECOVER_LIFT = 0.05  # [m] Recover first backs straight up this much, when it can
LOOK_AGAIN_RAISES = (0.05, 0.10)  # [m] higher looks when the block just placed is not seen
RISE_STEP = 0.05  # [m] a rise before the transit out of reach is tried this much lower
MAX_HELD_RECOVERIES = 2  # [1] Recover tries to place a held block this often before setting it down
CLOSE_LOOK_FRAMES = 2  # [frames] of a static block's second look, before its final descent
STALL_RATIO = 0.6  # [1] a turntable measured turning slower than this share of its configured
# speed (and surely so: by 3 sigma) has stalled (something presses on it)


class TrackMismatch(RuntimeError):
    """A turntable block's look from the pre-grasp disagrees with its track."""


@dataclass
class Cycle:
    """The plans of one pick-and-place cycle, made when it starts."""

    grasp: GraspPlan
    q_pregrasp: np.ndarray  # (7,) [rad] IK of the pre-grasp (seeds the approach)
    estimate_s: float  # [s] planned duration with margins
    place: PlacePlan | None = None  # made at Transit, from the tower height measured then


class Context(Protocol):
    """What an action works on: the controller's state (states.controller.Controller is one).

    Declared here, not imported, so that the actions and the controller that runs them do not
    import each other."""

    skills: Skills
    strategy: Strategy
    settings: Settings
    bb: Blackboard
    model: Any  # the state machine's model: .state is the current state's name
    cycle: Cycle | None  # the current pick-and-place cycle's plans
    phase: str  # the last phase entered ("Static" or "Dynamic")
    deadline: float  # [s] backend time the current state must be done by
    placed: tuple[str, str] | None  # (name, kind) of the block just released
    held_recoveries: int  # [1] Recover entries with a block held since the last place
    leave_level: bool  # a place on a tall tower retreated: the next move away starts level


# -- helpers ------------------------------------------------------------------------------
def _state(c: Context) -> str:
    return c.model.state


def _fail(c: Context, reason: str) -> None:
    """Record a failure at the current backend time in the current state."""
    c.bb.now = c.skills.time()
    c.bb.fail(c.model.state, reason)


def _forget(c: Context, name: str) -> None:
    forget = getattr(c.skills.perception, "forget", None)
    if forget is not None:
        forget(name)


def _estimate(c: Context, path: list[np.ndarray], grippers: int, extra_s: float) -> float:
    """[s] a cycle's duration: joint moves along `path`, gripper actions, extra, with margins."""
    sk, st = c.skills, c.strategy
    moves = sum(sk.joint_duration(a, b) for a, b in zip(path[:-1], path[1:]))
    planned = moves + grippers * sk.gripper_duration() + extra_s
    return st.cycle_margin * planned + st.cycle_margin_s


def _held_kind(c: Context) -> str:
    """The kind of the block in hand: the cycle's, else the phase's."""
    if c.cycle is not None:
        return c.cycle.grasp.kind
    return "dynamic" if c.phase == "Dynamic" else "static"


def _place_path(c: Context, kind: str, q_from: np.ndarray) -> list[np.ndarray]:
    place = c.strategy.place(c.bb, kind)
    q_pre = c.skills.ik(place.T_preplace, place.q_seed)
    q_place = c.skills.ik(place.T_place, q_pre)
    return [q_from, q_pre, q_place, q_pre]


def _fits(c: Context, estimate_s: float, what: str) -> bool:
    left = c.bb.match_end - c.skills.time()
    if estimate_s <= left:
        return True
    c.bb.stop_reason = f"no time for {what}: needs {estimate_s:.1f} s, {left:.1f} s left"
    return False


def _best_effort(c: Context, what: str, act: Callable[[], object]) -> None:
    """Run a safety step; a failure is recorded, not raised (Recover must not fail)."""
    try:
        act()
    except Exception as err:  # noqa: BLE001 - recorded and carried on: Recover's last resort
        _fail(c, f"{what} failed: {type(err).__name__}: {err}")


def _leave_tower(c: Context, T_goal: np.ndarray) -> bool:
    """After a place that rose to its pre-place height (a static block on the dynamic ones: a
    tall tower), the hand leaves level: a straight TCP line at the retreat height to above
    T_goal, turned as T_goal, or where that is out of reach, sideways only (to T_goal's y,
    keeping x). A joint move from the retreat straight to a low goal swept the forearm down
    across the tower's top (head to head, red seeds 0, 15 and 18: link 4 on the top block,
    the tower down to one block). True when it moved; once per place."""
    if not c.leave_level:
        return False
    c.leave_level = False
    # where the retreat left the hand (nothing has moved since: Scan and the look only plan)
    here = kinematics.forward(c.skills.q())
    T = np.array(T_goal, dtype=float)
    T[2, 3] = max(here[2, 3], T[2, 3])
    aside = T.copy()  # only sideways: above a far goal the retreat height is out of reach
    aside[0, 3] = here[0, 3]  # (red seed 18: x 0.59 m at 0.68 m)
    # out of reach level, both: the joint move, gated like any other
    return _line_to_first(c, (T, aside), "away from the tower, level")


def _line_to_first(c: Context, poses, what: str) -> bool:
    """A straight TCP line to the first of the poses that can be planned; False (nothing
    moved) when none can."""
    for T in poses:
        try:
            c.skills.move_line(T, c.deadline, what)
            return True
        except PLAN_ERRORS:
            continue
    return False


# -- Static -------------------------------------------------------------------------------
def scan(c: Context) -> str:
    bb, st, sk = c.bb, c.strategy, c.skills
    reason = st.should_stop(bb)
    if reason:
        bb.stop_reason = reason
        return "stop"
    if st.dynamic_first(bb) and st.go_dynamic(bb):  # the static blocks wait; later, scanned
        return "cleared"
    if bb.rescan or not bb.detections:
        known = {n for n, d in bb.detections.items() if d.kind == "static"}
        poses = st.scan_poses()
        if poses:
            _leave_tower(c, kinematics.forward(poses[0]))
        bb.detections = dict(sk.scan(poses, st.scan_frames, c.deadline))
        for _ in range(st.scan_retries):
            accounted = _static_accounted(c)
            if accounted >= STATIC_BLOCKS:
                break
            _fail(c, f"scanning again: {accounted} of the {STATIC_BLOCKS} static blocks seen")
            bb.detections = dict(sk.scan(poses, st.scan_frames, c.deadline))
        bb.now = sk.time()
        bb.rescan = False
        for name in sorted(known - set(bb.detections) - set(bb.tower_blocks) - bb.skipped):
            _fail(c, f"{name} went missing")
    while True:
        name = st.choose_target(bb)
        if name is None:
            if st.go_dynamic(bb):
                return "cleared"
            bb.stop_reason = "no static block left"
            return "stop"
        grasp = st.grasp(bb, bb.detections[name])
        try:
            q_pre = sk.ik(grasp.T_pregrasp, grasp.q_seed)
            q_grasp = sk.ik(grasp.T_grasp, q_pre)
            q_lift = sk.ik(grasp.T_lift, q_grasp)
            path = [sk.q(), q_pre, q_grasp, q_lift] + _place_path(c, "static", q_lift)[1:]
        except PLAN_ERRORS as err:
            bb.skipped.add(name)
            _fail(c, f"{name} skipped: {type(err).__name__}: {err}")
            continue
        estimate = _estimate(c, path, grippers=3, extra_s=0.0)
        if not _fits(c, estimate, f"a cycle on {name}"):
            return "stop"
        c.cycle = Cycle(grasp, q_pre, estimate)
        bb.target, bb.grasp, bb.cycle_estimate_s = name, grasp, estimate
        return "found"


def _static_accounted(c: Context) -> int:
    """[blocks] of the team's static blocks seen by the scan, on the tower or given up (names
    as the course gives them: cube{N}_static)."""
    bb = c.bb
    seen = {n for n, d in bb.detections.items() if d.kind == "static"}
    placed = {n for n in bb.tower_blocks if n.endswith("_static")}
    return len(seen | placed | bb.skipped)


# -- Grasp (both phases) ------------------------------------------------------------------
def _skip(c: Context, err: Exception) -> str:
    g = c.cycle.grasp
    if g.kind == "static":
        c.bb.skipped.add(g.name)
    _fail(c, f"{g.name} skipped: {type(err).__name__}: {err}")
    return "skip"


def _look_close(c: Context) -> bool:
    """A static block seen once more, from close range straight above it (where the strategy
    asks for it): the grasp is planned again from that look, and the cycle's plans replaced.
    Nothing changes when the look cannot be reached or does not see the block. True when the
    arm moved to the look."""
    bb, sk, g = c.bb, c.skills, c.cycle.grasp
    distance = c.strategy.close_look(bb, g)
    T_ee_camera = getattr(sk.perception, "T_ee_camera", None)  # the mount perception uses
    seen_before = bb.detections.get(g.name)
    if not distance or T_ee_camera is None or seen_before is None:
        return False
    yaw = math.atan2(g.T_grasp[1, 0], g.T_grasp[0, 0])  # the hand turned as it will grasp
    T_view = calibration.view_pose(seen_before.T_base_block[:3, 3], distance, yaw, 0.0, 0.0,
                                   T_ee_camera)
    try:
        q_view = sk.ik(T_view, c.cycle.q_pregrasp)
    except PLAN_ERRORS:
        return False  # the scan's estimate it is
    down = _leave_tower(c, T_view)
    if down:  # above the look (or level with it, aside): a straight line down to it
        try:
            sk.move_line(T_view, c.deadline, "down to the close look")
        except PLAN_ERRORS:
            down = False
    if not down:
        sk.move_joints(q_view, c.deadline, "close look")
    sk.wait(calibration.SETTLE_S, c.deadline)
    seen = [d for _ in range(CLOSE_LOOK_FRAMES) for d in sk.look() if d.name == g.name]
    record = {"block": g.name, "t": round(sk.time(), 3), "seen": bool(seen)}
    bb.close_looks.append(record)
    if not seen:
        return True
    T = seen[-1].T_base_block.copy()
    T[:3, 3] = np.mean([d.T_base_block[:3, 3] for d in seen], axis=0)
    bb.detections[g.name] = detection = dataclasses.replace(seen[-1], T_base_block=T)
    new = c.strategy.grasp(bb, detection)
    record["shift_mm"] = round(1000 * float(np.linalg.norm(new.T_grasp[:3, 3]
                                                           - g.T_grasp[:3, 3])), 2)
    c.cycle = dataclasses.replace(c.cycle, grasp=new, q_pregrasp=sk.ik(new.T_pregrasp, q_view))
    bb.grasp = new
    return True


def approach(c: Context) -> str:
    bb, sk, g = c.bb, c.skills, c.cycle.grasp
    if g.kind == "static" and g.name not in sk.perception.blocks(sk.time()):
        _fail(c, f"{g.name} went missing before the approach")
        bb.rescan = True
        return "lost"
    sk.open(c.deadline)
    try:
        looked = g.kind == "static" and _look_close(c)
        g = c.cycle.grasp
        if looked:  # straight down from the look: the pre-grasp's IK may lie on another
            try:  # branch, and the joint move there swing the fingertips under the floor
                sk.move_line(g.T_pregrasp, c.deadline, "approach from the close look")
                return "ok"
            except PLAN_ERRORS:
                pass  # the line leaves reach: the joint move, gated like any other
        _leave_tower(c, g.T_pregrasp)  # no close look after a tall tower's place: level first
        sk.move_joints(sk.ik(g.T_pregrasp, c.cycle.q_pregrasp), c.deadline, "approach")
    except PLAN_ERRORS as err:
        return _skip(c, err)
    return "ok"


def descend(c: Context) -> str:
    g = c.cycle.grasp
    try:
        if g.t_arrive is None:
            c.skills.move_line(g.T_grasp, c.deadline, "descend")
        else:  # a moving block: the fingers must surround it at t_arrive
            if c.strategy.pregrasp_look(c.bb, g):
                g = _look_from_pregrasp(c, g)
            c.skills.move_line_at(g.T_grasp, g.t_arrive, c.deadline, "timed descent")
    except (*PLAN_ERRORS, LateError, TrackMismatch) as err:
        return _skip(c, err)
    return "ok"


def _look_from_pregrasp(c: Context, g: GraspPlan) -> GraspPlan:
    """A turntable block seen once more from the pre-grasp, just before the timed descent:
    the grasp moves (horizontally) from the track's predicted position at the grasp time to
    this frame's own, turned on to the grasp time (perception.predict_from). The track takes
    the one new frame in among a dozen seconds of them, or drops it as an outlier: hardware
    red seed 10's block, 12 mm off, moved its prediction by 2.75 mm, and the hand came down
    on it.

    The lift stays: the intercept found it reachable, and at the edge of reach a lift moved
    by 1.3 mm was not (red seed 17, hardware). The intercept was planned from the watching
    pose's track, 3-5 s ahead; the table's speed varies, and under the hardware profile the
    block came in up to 11 mm behind that prediction, a finger onto its top edge (red seed
    17: an open finger clears a centred block by 11 mm). The frame is taken
    PREGRASP_LOOK_LEAD_S before the descent starts, not at once (see there).

    Unchanged when the look does not see the block; a change over PREGRASP_SHIFT_MAX, where
    the look and the track disagree by more than the fingers' clearance, raises
    TrackMismatch (the intercept is skipped). The record goes to the close looks."""
    bb, sk = c.bb, c.skills
    try:
        before = sk.perception.predict(g.name, g.t_arrive)[0][:2, 3]
    except (KeyError, ValueError):
        return g
    t_descent = g.t_arrive - sk.line_duration(sk.q(), g.T_grasp)
    sk.wait_until(t_descent - PREGRASP_LOOK_LEAD_S, c.deadline)
    seen = next((d for d in sk.look() if d.name == g.name), None)
    record = {"block": g.name, "t": round(sk.time(), 3), "seen": seen is not None,
              "from": "pre-grasp"}
    bb.close_looks.append(record)
    if seen is None:
        return g
    d = sk.perception.predict_from(seen, g.t_arrive)[:2, 3] - before
    shift = float(np.hypot(*d))  # [m]
    record["shift_mm"] = round(1000 * shift, 2)
    if shift > PREGRASP_SHIFT_MAX:
        raise TrackMismatch(f"the look from the pre-grasp puts {g.name} "
                            f"{1000 * shift:.0f} mm from its track")
    T_grasp = g.T_grasp.copy()
    T_grasp[:2, 3] += d
    g = dataclasses.replace(g, T_grasp=T_grasp)
    c.cycle = dataclasses.replace(c.cycle, grasp=g)
    bb.grasp = g
    return g


def close(c: Context) -> str:
    g = c.cycle.grasp
    if g.kind == "static":
        c.bb.attempts[g.name] = c.bb.attempts.get(g.name, 0) + 1
    else:
        c.bb.dynamic_attempts += 1
        c.bb.attempts[g.name] = c.bb.attempts.get(g.name, 0) + 1
    c.skills.close(c.deadline)
    return "ok"


def verify(c: Context) -> str:
    bb, sk, g = c.bb, c.skills, c.cycle.grasp
    state = sk.robot.gripper_state()
    if sk.holding(state):
        bb.holding = g.name
        _forget(c, g.name)  # it leaves its place; the tower look finds it again
        return "held"
    tol = sk.tol
    _fail(
        c,
        f"grasp of {g.name} missed: fingers at {1000 * state.width:.1f} mm "
        f"(a block reads {1000 * tol.grasp_width_min:.0f}-{1000 * tol.grasp_width_max:.0f} mm)",
    )
    sk.open(c.deadline)
    if g.kind == "static":
        sk.move_line(g.T_pregrasp, c.deadline, "back to pre-grasp")
        _forget(c, g.name)  # it may have been pushed: look again
        bb.rescan = True
        if bb.attempts.get(g.name, 0) >= c.settings.strategy.max_grasp_attempts:
            bb.skipped.add(g.name)
    else:  # straight up, clear of the turntable and its blocks
        sk.move_line(g.T_lift, c.deadline, "up from the turntable")
        _forget(c, g.name)  # the fingers may have pushed it: its track is stale, watch anew
    return "missed"


# -- Retract and Place (both phases) ------------------------------------------------------
def retract(c: Context) -> str:
    sk = c.skills
    sk.move_line(c.cycle.grasp.T_lift, c.deadline, "retract")
    if not sk.holding():
        _fail(c, f"{c.bb.holding} slipped out during the retract")
        c.bb.holding = None
        c.bb.rescan = True
        return "fail"
    return "ok"


def transit(c: Context) -> str:
    kind = _held_kind(c)
    place = c.strategy.place(c.bb, kind)
    if c.cycle is not None:
        c.cycle.place = place
    else:  # Recover sent a held block here without a cycle
        T = place.T_preplace
        grasp = GraspPlan(c.bb.holding or "unknown", kind, T, T, T, place.q_seed)
        c.cycle = Cycle(grasp, place.q_seed, 0.0, place)
    if place.rise_to is not None:  # as high as it reaches straight up (else no rise)
        T = kinematics.forward(c.skills.q())
        raised = []
        for z in rise_heights(float(T[2, 3]), place.rise_to):
            T = T.copy()
            T[2, 3] = z
            raised.append(T)
        _line_to_first(c, raised, "up before the transit")
    c.skills.move_joints(c.skills.ik(place.T_preplace, place.q_seed), c.deadline, "transit")
    return "ok"


def rise_heights(z_from: float, z_to: float) -> list[float]:
    """[m] the heights a rise before the transit tries, highest first: z_to, then RISE_STEP
    lower each time, while still RISE_STEP / 2 above z_from. A block lifted at the static
    platform's far edge reaches only 0.55 m straight up (top-down, blue x 0.635 m); from its
    lift height (0.33 m) the joint move to a pre-place over a 7-8 block tower starts below
    the tower's top."""
    out, z = [], z_to
    while z > z_from + RISE_STEP / 2:
        out.append(z)
        z -= RISE_STEP
    return out


def lower(c: Context) -> str:
    c.skills.move_line(c.cycle.place.T_place, c.deadline, "lower")
    return "ok"


def release(c: Context) -> str:
    state = c.skills.open(c.deadline)
    if not c.skills.released(state):
        _fail(c, f"fingers did not open: {1000 * state.width:.1f} mm")
        return "stuck"
    c.placed = (c.bb.holding or c.cycle.grasp.name, c.cycle.grasp.kind)
    _carried_off(c, c.placed[0])
    c.bb.holding = None
    c.held_recoveries = 0
    return "ok"


def _carried_off(c: Context, name: str | None) -> None:
    """Note a dynamic block let go of at the tower: it cannot come round on the turntable."""
    if name is not None and name.endswith("_dynamic"):
        c.bb.carried_off.add(name)


def _over_tower(c: Context, place: PlacePlan) -> bool:
    """Whether the TCP is within a block's length of the tower column (horizontally)."""
    T = kinematics.forward(c.skills.q())
    tx, ty = place.tower_xy
    return math.hypot(T[0, 3] - tx, T[1, 3] - ty) < c.settings.arena.block_size


def _on_tower(c: Context, detections, place: PlacePlan) -> list:
    """The detected blocks standing on the tower's footprint."""
    size = c.settings.arena.block_size
    tx, ty = place.tower_xy
    return [d for d in detections
            if math.hypot(d.T_base_block[0, 3] - tx, d.T_base_block[1, 3] - ty) < size]


def _tower_tops(c: Context, detections, place: PlacePlan) -> list[float]:
    """[m] centre heights of the detected blocks standing on the tower's footprint."""
    return [d.T_base_block[2, 3] for d in _on_tower(c, detections, place)]


def _new_top_seen(c: Context, detections, place: PlacePlan) -> bool:
    """Whether this look shows a block where the one just placed should be (or higher)."""
    arena = c.settings.arena
    expected = arena.platform_height + c.bb.tower_height + arena.block_size / 2  # its centre
    return any(z > expected - arena.block_size / 2 for z in _tower_tops(c, detections, place))


def measure_tower(c: Context, detections, place: PlacePlan, name: str, kind: str) -> None:
    """Set the tower height from this look's detections near the tower (one block higher,
    unmeasured, when they show nothing, or only the old top and the block nowhere); count the
    block."""
    bb, arena = c.bb, c.settings.arena
    size = arena.block_size
    before = bb.tower_count(size)
    near = _on_tower(c, detections, place)
    top = max(near, key=lambda d: d.T_base_block[2, 3]) if near else None
    height = None if top is None else top.T_base_block[2, 3] + size / 2 - arena.platform_height
    if top is not None and _hidden_on_top(c, detections, height, name):
        bb.tower_height += size
        bb.tower_measured = False
        _fail(c, f"{name} not seen on the tower (the block below it is): height assumed one "
                 "block higher")
    elif top is not None:
        bb.tower_height = max(0.0, height)
        bb.tower_top_xy = (float(top.T_base_block[0, 3]), float(top.T_base_block[1, 3]))
        bb.tower_measured = True
    else:
        bb.tower_height += size
        bb.tower_measured = False
        _fail(c, f"tower not seen after placing {name}: height assumed one block higher")
    if bb.tower_count(size) > before:
        bb.stacked[kind] += 1
        bb.tower_blocks.append(name)
    else:
        _fail(c, f"{name} not on the tower: measured height {1000 * bb.tower_height:.0f} mm")


def _hidden_on_top(c: Context, detections, height: float, name: str) -> bool:
    """Whether a look shows the tower's top (its top face `height` [m] above the platform)
    where it was before the place and the block just placed nowhere: that block is then taken
    to stand on it unseen. Traced looks from the high
    retreat over a 7-8 block tower show the block below the new top by a side tag, and the
    top's tag does not always read from there. Head to head, blue seeds 4 and 17 (one match
    each in 20) measured their level-8 block "not on the tower" at the level-7 height; the
    next block went to level 8 again, pressed on something and the tower fell: the unseen
    block, as far as those rows tell. A block that fell off shows elsewhere, or the top lower
    than before."""
    return (abs(height - c.bb.tower_height) < c.settings.arena.block_size / 2
            and not any(d.name == name for d in detections))


def retreat(c: Context) -> str:
    place = c.cycle.place
    try:
        c.skills.move_line(place.T_retreat, c.deadline, "retreat")
    except PLAN_ERRORS as err:  # straight back up the way it came down, then
        _fail(c, f"retreat unplannable, backing straight up: {type(err).__name__}: {err}")
        c.skills.move_line(place.T_preplace, c.deadline, "retreat up")
    seen = []
    for _ in range(c.strategy.tower_frames):
        seen.extend(c.skills.look())
    for raise_z in LOOK_AGAIN_RAISES:  # a scene that stands still renders the same: move first
        if _new_top_seen(c, seen, place):
            break
        T_up = place.T_retreat.copy()
        T_up[2, 3] += raise_z
        try:
            c.skills.move_line(T_up, c.deadline, "look at the tower again, higher")
        except PLAN_ERRORS:
            break
        seen.extend(c.skills.look())
    name, kind = c.placed or (c.cycle.grasp.name, c.cycle.grasp.kind)
    measure_tower(c, seen, place, name, kind)
    c.cycle, c.placed = None, None
    c.leave_level = place.rise_to is not None
    return "ok"


# -- Dynamic ------------------------------------------------------------------------------
def _predictor(c: Context):
    """(name, t) -> the turntable block's predicted pose, from perception's tracker."""
    predict = c.skills.perception.predict
    return lambda name, t: predict(name, t)[0]


def _trackable(c: Context, seen: dict, now: float) -> list[str]:
    """The dynamic blocks seen that the turntable tracker can predict."""
    names = []
    for name, d in sorted(seen.items()):
        if d.kind != "dynamic" or name in c.bb.tower_blocks:
            continue
        try:
            c.skills.perception.predict(name, now)
        except (KeyError, ValueError, AttributeError):
            continue
        names.append(name)
    return names


def turntable_stalled(c: Context) -> str:
    """Why the turntable is taken to have stalled (measured speed well below the configured
    one), or "" (also while its speed is not measured yet)."""
    speed = getattr(c.skills.perception, "turntable_speed", None)
    measured = speed() if speed is not None else None
    if measured is None:
        return ""
    omega, sigma = measured
    prior = c.settings.arena.turntable_speed
    limit = STALL_RATIO * abs(prior)
    if abs(omega) + 3.0 * sigma < limit:
        return (f"turntable stalled: measured {omega:.4f} +/- {sigma:.4f} rad/s, "
                f"configured {prior:.4f}")
    return ""


def _intercept(c: Context, plan: DynamicPlan, names: list[str]):
    """(grasp, q_pregrasp, q_above) of the earliest intercept the arm can make in time whose block's
    predicted pose at the grasp is certain to the plan's `sigma_max` (1-sigma), or None.

    A block predicted less surely (a short track extrapolated far ahead, or one not seen for a
    turn of the table) is not reached for: the hand would come down on it rather than around
    it. It is watched on until its track is good enough."""
    names = list(names)
    while names:
        found = _earliest_intercept(c, plan, names)
        if found is None:
            return None
        g = found[0]
        try:
            _, sigma = c.skills.perception.predict(g.name, g.t_arrive)
        except (KeyError, ValueError):
            sigma = math.inf
        if sigma <= plan.sigma_max:
            return found
        names.remove(g.name)
    return None


def _above_pregrasp(c: Context, g: GraspPlan, q_pre: np.ndarray) -> np.ndarray | None:
    """IK of the pose PREGRASP_RISE straight above a turntable grasp's pre-grasp, or None
    where it is out of reach (the joint move then goes to the pre-grasp itself)."""
    T = g.T_pregrasp.copy()
    T[2, 3] += PREGRASP_RISE
    try:
        return c.skills.ik(T, q_pre)
    except PLAN_ERRORS:
        return None


def _pregrasp_duration(c: Context, g: GraspPlan, q_pre, q_above) -> float:
    """[s] from the measured pose to the pre-grasp, by way of q_above unless it is None."""
    sk = c.skills
    if q_above is None:
        return sk.joint_duration(sk.q(), q_pre)
    return sk.joint_duration(sk.q(), q_above) + sk.line_duration(q_above, g.T_pregrasp)


def _to_pregrasp(c: Context, g: GraspPlan, q_pre, q_above) -> None:
    sk = c.skills
    if q_above is None:
        sk.move_joints(q_pre, c.deadline, "to the pre-grasp")
        return
    sk.move_joints(q_above, c.deadline, "above the pre-grasp")
    sk.move_line(g.T_pregrasp, c.deadline, "to the pre-grasp")


def _earliest_intercept(c: Context, plan: DynamicPlan, names: list[str]):
    """(grasp, q_pregrasp, q_above) of the earliest intercept the arm can make in time, or
    None; q_above: IK of the pose the pre-grasp is entered from (None: entered directly).

    The earliest time asked of the strategy is now + the move to the pre-grasp + the descent
    + the hand-over slack + the plan's lead; the move and descent durations are those of the
    last candidate (a first guess before that), so a few rounds settle it.
    """
    sk, st = c.skills, c.strategy
    move_s, descent_s = INTERCEPT_GUESS_S, INTERCEPT_GUESS_S
    for _ in range(INTERCEPT_ROUNDS):
        now = sk.time()
        t_earliest = now + move_s + descent_s + DESCENT_SLACK_S + plan.lead_s
        found = st.intercept(c.bb, names, _predictor(c), t_earliest, sk.q(), sk.ik)
        if found is None:
            return None
        g, q_pre = found
        q_above = _above_pregrasp(c, g, q_pre)
        try:
            move_s = _pregrasp_duration(c, g, q_pre, q_above)
            descent_s = sk.line_duration(q_pre, g.T_grasp)
        except PLAN_ERRORS as err:
            _fail(c, f"intercept of {g.name} unplannable: {type(err).__name__}: {err}")
            return None
        need = sk.time() + move_s + descent_s + DESCENT_SLACK_S + plan.lead_s / 2
        if g.t_arrive >= need:
            return g, q_pre, q_above
    return None


def _end_dynamic(c: Context, reason: str) -> str:
    """Where the dynamic phase ends, for `reason`: to the static blocks when it came first and
    the strategy turns to them ("cleared"), else the match ("stop", for `reason`)."""
    turn = c.strategy.turn_static(c.bb, math.inf)
    if turn:
        c.bb.stop_reason, c.bb.static_turn = "", f"{turn} ({reason})"
        return "cleared"
    c.bb.stop_reason = reason
    return "stop"


def dynamic_wait(c: Context) -> str:
    """Watch the turntable from the hover pose until a block comes within reach; go to the
    pre-grasp above where it will be and wait there until the timed descent is due."""
    bb, st, sk = c.bb, c.strategy, c.skills
    c.leave_level = False  # the turntable: away from the tower by the watching pose's move
    reason = st.should_stop(bb)
    plan = None if reason else st.dynamic(bb)
    if plan is None:
        return _end_dynamic(c, reason or "the strategy ends the dynamic phase")
    try:
        q_hover = sk.ik(plan.T_hover, plan.q_seed)
    except PLAN_ERRORS as err:
        return _end_dynamic(c, f"turntable watching pose unreachable: {type(err).__name__}: "
                               f"{err}")
    if bb.dynamic_attempts >= plan.attempts:  # reset: every turntable block may be tried again
        bb.dynamic_attempts = 0
        for name in [n for n in bb.attempts if n.endswith("_dynamic")]:
            del bb.attempts[name]
    sk.open(c.deadline)
    sk.move_joints(q_hover, c.deadline, "to the turntable watching pose")
    if bb.turntable_seen_t is None:
        bb.turntable_seen_t = sk.time()
    frames, wait_s = plan.look_frames, plan.wait_s
    while True:
        look_t, lazy = sk.time(), frames < plan.look_frames
        seen = sk.watch(frames, plan.look_interval_s, c.deadline)
        in_view = any(d.kind == "dynamic" and d.t >= look_t and n not in bb.tower_blocks
                      for n, d in seen.items())
        if in_view:
            bb.turntable_seen_t = sk.time()
        bb.now = sk.time()
        idle_s = bb.now - bb.turntable_seen_t
        turn = st.turn_static(bb, idle_s)
        if turn:
            bb.static_turn = turn
            return "cleared"
        idle = idle_s >= plan.idle_after_s
        frames, wait_s = (1, plan.idle_wait_s) if idle else (plan.look_frames, plan.wait_s)
        if lazy and in_view:  # one frame is no track to reach for: look again, fully, now
            continue
        stall = turntable_stalled(c)
        if stall:  # nothing of ours should touch it: stay back at the hover, watch afresh
            _fail(c, f"{stall}: holding back at the watching pose, tracks forgotten")
            sk.perception.forget_turntable()
            found = None
        else:
            found = _intercept(c, plan, _trackable(c, seen, sk.time()))
        if found is not None:
            break
        next_look = sk.time() + wait_s + frames * plan.look_interval_s
        if next_look >= min(c.deadline, bb.match_end):
            return _end_dynamic(c, "no dynamic block comes within reach")
        sk.wait(wait_s, c.deadline)
    grasp, q_pre, q_above = found
    try:
        q_grasp = sk.ik(grasp.T_grasp, q_pre)
        q_lift = sk.ik(grasp.T_lift, q_grasp)
        path = ([sk.q()] + ([] if q_above is None else [q_above]) + [q_pre, q_grasp, q_lift]
                + _place_path(c, "dynamic", q_lift)[1:])
    except PLAN_ERRORS as err:
        return _end_dynamic(c, f"dynamic cycle unreachable: {type(err).__name__}: {err}")
    estimate = _estimate(c, path, grippers=3, extra_s=max(0.0, grasp.t_arrive - sk.time()))
    if not _fits(c, estimate, f"a dynamic cycle on {grasp.name}"):
        return _end_dynamic(c, bb.stop_reason)
    _to_pregrasp(c, grasp, q_pre, q_above)
    descent_s = sk.line_duration(sk.q(), grasp.T_grasp)
    sk.wait_until(grasp.t_arrive - descent_s - DESCENT_SLACK_S, c.deadline)
    c.cycle = Cycle(grasp, sk.q(), estimate)  # where the line down left the arm
    bb.target, bb.grasp, bb.cycle_estimate_s = grasp.name, grasp, estimate
    return "ok"


# -- Recover ------------------------------------------------------------------------------
def recover(c: Context) -> str:
    bb, st, sk = c.bb, c.strategy, c.skills
    bb.recoveries += 1
    c.leave_level = False  # Recover backs up and goes to the safe pose its own way
    holding = sk.holding()
    if not holding:
        bb.holding = None
        if c.placed is not None and c.cycle is not None and c.cycle.place is not None:
            # released on the tower, but its Retreat never looked: count it at one block
            # higher, so that the next place comes down on top of it, not into it
            measure_tower(c, [], c.cycle.place, *c.placed)
            c.placed = None
    elif bb.holding is None:
        bb.holding = c.cycle.grasp.name if c.cycle is not None else "unknown"
    _best_effort(c, "backing up", lambda: sk.lift(RECOVER_LIFT, c.deadline))
    if holding:
        c.held_recoveries += 1
        kind = _held_kind(c)
        in_time = sk.time() < bb.match_end + st.overtime_s - st.cycle_margin_s
        if c.held_recoveries <= MAX_HELD_RECOVERIES and in_time:
            return "placedynamic" if kind == "dynamic" else "placestatic"
        _fail(c, f"set {bb.holding} down where it was (could not place it)")
        _best_effort(c, "setting down", lambda: sk.open(c.deadline))
        if c.cycle is not None and c.cycle.place is not None and _over_tower(c, c.cycle.place):
            _carried_off(c, bb.holding)
        bb.holding = None
    else:
        _best_effort(c, "opening", lambda: sk.open(c.deadline))
    c.cycle = None
    _best_effort(c, "to the safe pose", lambda: sk.move_joints(st.safe_pose(), c.deadline, "safe"))
    if sk.time() >= bb.match_end:
        bb.stop_reason = bb.stop_reason or "match time is up"
        return "stop"
    if bb.recoveries > st.max_recoveries:
        bb.stop_reason = f"gave up after {bb.recoveries} recoveries"
        return "stop"
    bb.rescan = True
    return "rescan" if c.phase == "Static" else "wait"


ACTIONS: dict[str, Callable[[Context], str]] = {
    "Calibrate": calibration.calibrate,
    "Scan": scan,
    "Grasp_Approach": approach,
    "Grasp_Descend": descend,
    "Grasp_Close": close,
    "Grasp_Verify": verify,
    "Retract": retract,
    "Place_Transit": transit,
    "Place_Lower": lower,
    "Place_Release": release,
    "Place_Retreat": retreat,
    "DynamicWait": dynamic_wait,
    "Recover": recover,
}
