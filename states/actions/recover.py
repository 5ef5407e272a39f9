"""Recover, where the failures lead: back straight up, then send a block still held to be placed
again (MAX_HELD_RECOVERIES times while the match time allows; after that it is set down where it
is). Else the fingers open (a block released on the tower whose retreat never looked counts one
block higher), the arm goes to the safe pose and the phase starts again (Static re-scans,
Dynamic waits), unless the match time is up or too many recoveries were made ("stop"). Every
safety step is best effort: a failure is recorded, not raised (Recover must not fail).
"""

from __future__ import annotations

from collections.abc import Callable

from states.actions.context import Context, _fail, _held_kind
from states.actions.place import _carried_off, _over_tower, measure_tower

RECOVER_LIFT = 0.05  # [m] Recover first backs straight up this much, when it can
MAX_HELD_RECOVERIES = 2  # [1] Recover tries to place a held block this often before setting it down


def _best_effort(c: Context, what: str, act: Callable[[], object]) -> None:
    """Run a safety step; a failure is recorded, not raised (Recover must not fail)."""
    try:
        act()
    except Exception as err:  # noqa: BLE001 - recorded and carried on: Recover's last resort
        _fail(c, f"{what} failed: {type(err).__name__}: {err}")


def recover(c: Context) -> str:
    bb, st, sk = c.bb, c.strategy, c.skills
    bb.recoveries += 1
    c.leave_level = False  # Recover backs up and goes to the safe pose its own way
    if sk.arm_stopped and not sk.wait_for_arm(c.deadline):  # a stop that outlasts Recover
        _fail(c, "the arm did not move again after its stop")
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
