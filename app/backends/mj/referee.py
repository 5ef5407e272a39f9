"""The referee over the MuJoCo arena: `app.backends.sim.referee`'s rules (`judge`, a pure
function of poses and contacts) with touching read from MuJoCo's geom distances."""

from __future__ import annotations

import mujoco

from app.backends.mj.world import MjWorld
from app.backends.sim import layout
from app.backends.sim.referee import TOUCH_GAP, Goal, Score, judge


def _geoms(world: MjWorld, mj_body: int) -> list[int]:
    """The colliding geoms of a MuJoCo body."""
    m = world.model
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] == mj_body and m.geom_contype[g]]


def _touch(world: MjWorld, a: list[int], b: list[int]) -> bool:
    m, d = world.model, world.data
    return any(mujoco.mj_geomDistance(m, d, ga, gb, TOUCH_GAP, None) < TOUCH_GAP
               for ga in a for gb in b)


def gripped_blocks(world: MjWorld) -> set[str]:
    """Names of blocks touching any finger of any robot."""
    fingers = [g for arm in world.arms.values() for link in (9, 10)
               for g in _geoms(world, arm.bodies[link])]
    return {b.name for b in world.blocks.values()
            if _touch(world, _geoms(world, b.mj_body), fingers)}


def score(world: MjWorld, team: str) -> Score:
    """Score `team`'s goal platform in the world's current state."""
    a = world.arena
    cx, cy = layout.goal_platform_xy(a, team)
    goal = Goal(float(cx), float(cy), world.goal_top[team], a.platform_size / 2, a.block_size)
    platform = _geoms(world, world.model.body(f"{team}_goal_platform").id)
    geoms = {n: _geoms(world, b.mj_body) for n, b in world.blocks.items()}

    def touches(name: str, other: str | None) -> bool:
        return _touch(world, geoms[name], platform if other is None else geoms[other])

    return judge(team, goal, world.block_poses(), {n: b.kind for n, b in world.blocks.items()},
                 gripped_blocks(world), touches)
