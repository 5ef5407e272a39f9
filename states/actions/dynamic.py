"""Dynamic's DynamicWait, the dynamic phase's first state: watch the turntable from the hover pose
until a tracked block comes within reach, plan the earliest intercept the arm can make in time
whose predicted pose is sure enough, go to the pre-grasp above where the block will be (straight
down from above it, where that is in reach) and wait there until the timed descent is due
("ok"). A turntable that has stalled is not reached into; the phase ends, to the static blocks
("cleared") or the match ("stop"), where the strategy says so or no block comes within reach.
"""

from __future__ import annotations

import math

import numpy as np

from motion.trajectory import PLAN_ERRORS
from states.actions.context import Context, Cycle, _estimate, _fail, _fits, _place_path
from states.strategy import DynamicPlan, GraspPlan

# [s] DynamicWait hands over to Approach this long before the timed descent must start
# (Approach opens the fingers, already open, which takes a gripper command's time).
DESCENT_SLACK_S = 1.2
INTERCEPT_GUESS_S = 0.6  # [s] first guess of the move to a pre-grasp and of the descent
INTERCEPT_ROUNDS = 3  # [1] rounds of settling an intercept's timing
# [m] a turntable pre-grasp is entered straight down from this much above it: the joint move
# there from the watching pose turns the hand into its lean on the way, and its open fingers
# swept within 9 mm of the block coming to the grasp (red seed 2, charging off) and, on a
# loaded machine, into it (red seeds 2 and 4, the block knocked over at 46-50 s)
PREGRASP_RISE = 0.06
RECENT_S = 2.0  # [s] the turntable's speed is also judged over this last stretch of frames
STALL_RATIO = 0.6  # [1] a turntable measured turning slower than this share of its configured
# speed (and surely so: by 3 sigma) has stalled (something presses on it)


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
    if speed is None:
        return ""
    prior = c.settings.arena.turntable_speed
    limit = STALL_RATIO * abs(prior)
    for what, measured in (("", speed()), (f" over the last {RECENT_S:g} s", _recent(speed))):
        if measured is None:
            continue
        omega, sigma = measured
        if abs(omega) + 3.0 * sigma < limit:
            return (f"turntable stalled: measured {omega:.4f} +/- {sigma:.4f} rad/s{what}, "
                    f"configured {prior:.4f}")
    return ""


def _recent(speed):
    """The speed over the last RECENT_S (None where perception cannot say)."""
    try:
        return speed(recent_s=RECENT_S)
    except TypeError:  # a perception without the recent window
        return None


def _note_stall(c: Context, stall: str) -> None:
    """A stall noticed (once), and the turntable turning again after one."""
    last = next((n for n in reversed(c.skills.notices) if n["what"] == "turntable"), None)
    stalled = last is not None and not last["recovered"]
    if stall and not stalled:
        c.skills.note("turntable", stall)
    elif not stall and stalled and _speed_known(c):
        c.skills.note("turntable", "turning again", recovered=True)


def _speed_known(c: Context) -> bool:
    speed = getattr(c.skills.perception, "turntable_speed", None)
    return speed is not None and speed() is not None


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
        _note_stall(c, stall)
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
