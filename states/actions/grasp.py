"""Grasp, in both phases: Approach (a static block first seen once more from close range, where
the strategy asks for it), Descend (onto a turntable block a timed descent, after a last look
from the pre-grasp), Close and Verify. The grasp plan's `kind` tells the phases apart where they
differ. Planning errors (IKError, TrajectoryError), a descent that starts too late and a look
that disagrees with the block's track skip the block; anything else raises and reaches Recover
through the machine's on_exception.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from motion.trajectory import PLAN_ERRORS
from states import calibration
from states.actions.context import Context, _fail, _leave_tower
from states.skills import CameraStale, LateError
from states.strategy import GraspPlan

MOVED_NOTICE_MM = 10.0  # [mm] a close look this far from the scan's estimate: the block moved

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
CLOSE_LOOK_FRAMES = 2  # [frames] of a static block's second look, before its final descent


class TrackMismatch(RuntimeError):
    """A turntable block's look from the pre-grasp disagrees with its track."""


def _skip(c: Context, err: Exception) -> str:
    g = c.cycle.grasp
    if g.kind == "static":
        c.bb.skipped.add(g.name)
    _fail(c, f"{g.name} skipped: {type(err).__name__}: {err}")
    return "skip"


def _forget(c: Context, name: str) -> None:
    forget = getattr(c.skills.perception, "forget", None)
    if forget is not None:
        forget(name)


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
    seen = [d for _ in range(CLOSE_LOOK_FRAMES) for d in sk.look(c.deadline) if d.name == g.name]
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
    if record["shift_mm"] > MOVED_NOTICE_MM:
        sk.note("block", f"{g.name} {record['shift_mm']:.0f} mm from where the scan saw it")
    c.cycle = dataclasses.replace(c.cycle, grasp=new, q_pregrasp=sk.ik(new.T_pregrasp, q_view))
    bb.grasp = new
    return True


def approach(c: Context) -> str:
    bb, sk, g = c.bb, c.skills, c.cycle.grasp
    if g.kind == "static" and g.name not in sk.perception.blocks(sk.time()):
        _fail(c, f"{g.name} went missing before the approach")
        sk.note("block", f"{g.name} went missing before the approach")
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
    try:  # no time to wait for the camera here: a stale frame is a look that saw nothing
        seen = next((d for d in sk.look(sk.time()) if d.name == g.name), None)
    except CameraStale:
        seen = None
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
