"""Retract and Place, in both phases: the line up out of the grasp (Retract), the joint move to
the pre-place (Transit; first straight up, as high as it reaches, over a tall tower), the line
down (Lower), the release (Release) and the way back (Retreat), which looks at the tower (again
from higher while the block just placed is not seen), measures its height and counts the block.
"""

from __future__ import annotations

import math

from motion import kinematics
from motion.trajectory import PLAN_ERRORS
from states.actions.context import Context, Cycle, _fail, _held_kind, _line_to_first
from states.strategy import GraspPlan, PlacePlan

LOOK_AGAIN_RAISES = (0.05, 0.10)  # [m] higher looks when the block just placed is not seen
RISE_STEP = 0.05  # [m] a rise before the transit out of reach is tried this much lower


def retract(c: Context) -> str:
    sk = c.skills
    sk.move_line(c.cycle.grasp.T_lift, c.deadline, "retract")
    if not sk.holding():
        _fail(c, f"{c.bb.holding} slipped out during the retract")
        sk.note("grasp", f"{c.bb.holding} slipped out during the retract")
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
        if height < bb.tower_height + size / 2 and any(d.name == name for d in detections):
            # the block just placed is seen, but the tower did not grow: blocks were lost
            c.skills.note("tower", f"{1000 * (bb.tower_height + size - height):.0f} mm lower "
                                   f"than believed with {name} on it")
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
        seen.extend(c.skills.look(c.deadline))
    for raise_z in LOOK_AGAIN_RAISES:  # a scene that stands still renders the same: move first
        if _new_top_seen(c, seen, place):
            break
        T_up = place.T_retreat.copy()
        T_up[2, 3] += raise_z
        try:
            c.skills.move_line(T_up, c.deadline, "look at the tower again, higher")
        except PLAN_ERRORS:
            break
        seen.extend(c.skills.look(c.deadline))
    name, kind = c.placed or (c.cycle.grasp.name, c.cycle.grasp.kind)
    measure_tower(c, seen, place, name, kind)
    c.cycle, c.placed = None, None
    c.leave_level = place.rise_to is not None
    return "ok"
