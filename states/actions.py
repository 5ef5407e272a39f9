"""What each state does: one function per state (by its name inside its phase) that acts through
the skills, updates the blackboard and returns the outcome (the trigger to fire next).

Static and Dynamic share the Grasp, Retract and Place actions; the grasp plan's `kind` tells
them apart where they differ. Planning errors (IKError, TrajectoryError) in a grasp skip the
block; anything else raises and reaches Recover through the machine's on_exception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from motion.kinematics import IKError
from motion.trajectory import TrajectoryError
from states.strategy import GraspPlan, PlacePlan

if TYPE_CHECKING:
    from states.controller import Controller

PLAN_ERRORS = (IKError, TrajectoryError)
NEAR_WAIT_POSE = 0.05  # [rad] closer than this to the waiting pose: no detour via the hover pose
RECOVER_LIFT = 0.05  # [m] Recover first backs straight up this much, when it can
MAX_HELD_RECOVERIES = 2  # [1] Recover tries to place a held block this often before setting it down


@dataclass
class Cycle:
    """The plans of one pick-and-place cycle, made when it starts."""

    grasp: GraspPlan
    q_pregrasp: np.ndarray  # (7,) [rad] IK of the pre-grasp (seeds the approach)
    estimate_s: float  # [s] planned duration with margins
    place: PlacePlan | None = None  # made at Transit, from the tower height measured then


# -- helpers ------------------------------------------------------------------------------
def _state(c: Controller) -> str:
    return c.model.state


def _fail(c: Controller, reason: str) -> None:
    """Record a failure at the current backend time in the current state."""
    c.bb.now = c.skills.time()
    c.bb.fail(c.model.state, reason)


def _forget(c: Controller, name: str) -> None:
    forget = getattr(c.skills.perception, "forget", None)
    if forget is not None:
        forget(name)


def _estimate(c: Controller, path: list[np.ndarray], grippers: int, extra_s: float) -> float:
    """[s] a cycle's duration: joint moves along `path`, gripper actions, extra, with margins."""
    sk, st = c.skills, c.strategy
    moves = sum(sk.joint_duration(a, b) for a, b in zip(path[:-1], path[1:]))
    planned = moves + grippers * sk.gripper_duration() + extra_s
    return st.cycle_margin * planned + st.cycle_margin_s


def _held_kind(c: Controller) -> str:
    """The kind of the block in hand: the cycle's, else the phase's."""
    if c.cycle is not None:
        return c.cycle.grasp.kind
    return "dynamic" if c.phase == "Dynamic" else "static"


def _place_path(c: Controller, kind: str, q_from: np.ndarray) -> list[np.ndarray]:
    place = c.strategy.place(c.bb, kind)
    q_pre = c.skills.ik(place.T_preplace, place.q_seed)
    q_place = c.skills.ik(place.T_place, q_pre)
    return [q_from, q_pre, q_place, q_pre]


def _fits(c: Controller, estimate_s: float, what: str) -> bool:
    left = c.bb.match_end - c.skills.time()
    if estimate_s <= left:
        return True
    c.bb.stop_reason = f"no time for {what}: needs {estimate_s:.1f} s, {left:.1f} s left"
    return False


def _best_effort(c: Controller, what: str, act: Callable[[], object]) -> bool:
    """Run a safety step; a failure is recorded, not raised (Recover must not fail)."""
    try:
        act()
        return True
    except Exception as err:  # noqa: BLE001 - recorded and carried on: Recover's last resort
        _fail(c, f"{what} failed: {type(err).__name__}: {err}")
        return False


# -- Static -------------------------------------------------------------------------------
def scan(c: Controller) -> str:
    bb, st, sk = c.bb, c.strategy, c.skills
    reason = st.should_stop(bb)
    if reason:
        bb.stop_reason = reason
        return "stop"
    if bb.rescan or not bb.detections:
        known = {n for n, d in bb.detections.items() if d.kind == "static"}
        bb.detections = dict(sk.scan(st.scan_poses(), st.scan_frames, c.deadline))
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


# -- Grasp (both phases) ------------------------------------------------------------------
def _skip(c: Controller, err: Exception) -> str:
    g = c.cycle.grasp
    if g.kind == "static":
        c.bb.skipped.add(g.name)
    _fail(c, f"{g.name} skipped: {type(err).__name__}: {err}")
    return "skip"


def approach(c: Controller) -> str:
    bb, sk, g = c.bb, c.skills, c.cycle.grasp
    if g.kind == "static" and g.name not in sk.perception.blocks(sk.time()):
        _fail(c, f"{g.name} went missing before the approach")
        bb.rescan = True
        return "lost"
    sk.open(c.deadline)
    try:
        sk.move_joints(sk.ik(g.T_pregrasp, c.cycle.q_pregrasp), c.deadline, "approach")
    except PLAN_ERRORS as err:
        return _skip(c, err)
    return "ok"


def descend(c: Controller) -> str:
    try:
        c.skills.move_line(c.cycle.grasp.T_grasp, c.deadline, "descend")
    except PLAN_ERRORS as err:
        return _skip(c, err)
    return "ok"


def close(c: Controller) -> str:
    g = c.cycle.grasp
    if g.kind == "static":
        c.bb.attempts[g.name] = c.bb.attempts.get(g.name, 0) + 1
    else:
        c.bb.dynamic_attempts += 1
    c.skills.close(c.deadline)
    return "ok"


def verify(c: Controller) -> str:
    bb, sk, g = c.bb, c.skills, c.cycle.grasp
    state = sk.robot.gripper_state()
    if sk.holding(state):
        bb.holding = g.name
        if g.kind == "static":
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
    return "missed"


# -- Retract and Place (both phases) ------------------------------------------------------
def retract(c: Controller) -> str:
    sk = c.skills
    sk.move_line(c.cycle.grasp.T_lift, c.deadline, "retract")
    if not sk.holding():
        _fail(c, f"{c.bb.holding} slipped out during the retract")
        c.bb.holding = None
        c.bb.rescan = True
        return "fail"
    return "ok"


def transit(c: Controller) -> str:
    kind = _held_kind(c)
    place = c.strategy.place(c.bb, kind)
    if c.cycle is not None:
        c.cycle.place = place
    else:  # Recover sent a held block here without a cycle
        T = place.T_preplace
        grasp = GraspPlan(c.bb.holding or "unknown", kind, T, T, T, place.q_seed)
        c.cycle = Cycle(grasp, place.q_seed, 0.0, place)
    c.skills.move_joints(c.skills.ik(place.T_preplace, place.q_seed), c.deadline, "transit")
    return "ok"


def lower(c: Controller) -> str:
    c.skills.move_line(c.cycle.place.T_place, c.deadline, "lower")
    return "ok"


def release(c: Controller) -> str:
    state = c.skills.open(c.deadline)
    if not c.skills.released(state):
        _fail(c, f"fingers did not open: {1000 * state.width:.1f} mm")
        return "stuck"
    c.placed = (c.bb.holding or c.cycle.grasp.name, c.cycle.grasp.kind)
    c.bb.holding = None
    c.held_recoveries = 0
    return "ok"


def measure_tower(c: Controller, detections, place: PlacePlan, name: str, kind: str) -> None:
    """Set the tower height from this look's detections near the tower; count the block."""
    bb, arena = c.bb, c.settings.arena
    size = arena.block_size
    before = bb.tower_count(size)
    tx, ty = place.tower_xy
    near = [d.T_base_block[2, 3] for d in detections
            if math.hypot(d.T_base_block[0, 3] - tx, d.T_base_block[1, 3] - ty) < size]  # fmt: skip
    if near:
        bb.tower_height = max(0.0, max(near) + size / 2 - arena.platform_height)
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


def retreat(c: Controller) -> str:
    place = c.cycle.place
    c.skills.move_line(place.T_retreat, c.deadline, "retreat")
    seen = []
    for _ in range(c.strategy.tower_frames):
        seen.extend(c.skills.look())
    name, kind = c.placed or (c.cycle.grasp.name, c.cycle.grasp.kind)
    measure_tower(c, seen, place, name, kind)
    c.cycle = None
    return "ok"


# -- Dynamic ------------------------------------------------------------------------------
def dynamic_wait(c: Controller) -> str:
    bb, st, sk = c.bb, c.strategy, c.skills
    reason = st.should_stop(bb)
    plan = None if reason else st.dynamic(bb)
    if plan is None:
        bb.stop_reason = reason or "the strategy ends the dynamic phase"
        return "stop"
    try:
        q_hover = sk.ik(plan.T_hover, plan.q_seed)
        q_wait = sk.ik(plan.grasp.T_grasp, q_hover)
        q_lift = sk.ik(plan.grasp.T_lift, q_wait)
        path = [sk.q(), q_hover, q_wait, q_lift] + _place_path(c, "dynamic", q_lift)[1:]
    except PLAN_ERRORS as err:
        bb.stop_reason = f"dynamic waiting pose unreachable: {type(err).__name__}: {err}"
        return "stop"
    estimate = _estimate(c, path, grippers=3, extra_s=plan.wait_s)
    if not _fits(c, estimate, "a dynamic cycle"):
        return "stop"
    if bb.dynamic_attempts >= plan.attempts:  # reset above the table and start again
        bb.dynamic_attempts = 0
        sk.open(c.deadline)
        sk.move_joints(q_hover, c.deadline, "dynamic reset")
    sk.open(c.deadline)
    if np.max(np.abs(sk.q() - q_wait)) > NEAR_WAIT_POSE:
        sk.move_joints(q_hover, c.deadline, "to the hover pose")
        sk.move_joints(q_wait, c.deadline, "to the waiting pose")
    sk.wait(plan.wait_s, c.deadline)
    c.cycle = Cycle(plan.grasp, q_wait, estimate)
    bb.target, bb.grasp, bb.cycle_estimate_s = plan.grasp.name, plan.grasp, estimate
    return "ok"


# -- Recover ------------------------------------------------------------------------------
def recover(c: Controller) -> str:
    bb, st, sk = c.bb, c.strategy, c.skills
    bb.recoveries += 1
    holding = sk.holding()
    if not holding:
        bb.holding = None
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


ACTIONS: dict[str, Callable[[Controller], str]] = {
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
