"""Where blocks may rest in the arena, robot-local: the platforms and the turntable.

A block estimate outside every region is a ghost (or in the gripper): it is not acted on.
Inside a region, the resting heights are known, which `refine` uses to pin the block down.
Positions come from ArenaSettings (blue robot-local; red mirrors y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from settings.model import ArenaSettings

REGION_MARGIN = 0.02  # [m] a block centre may lie this far outside a region's footprint
MAX_STACK = 12  # [blocks] resting levels considered on the goal platform


@dataclass(frozen=True)
class Region:
    name: str  # "static", "goal", "turntable"
    centre: tuple[float, float]  # [m] robot-local xy
    half_size: float  # [m] half side (square) or radius (disk)
    disk: bool
    surface_z: float  # [m] top surface
    levels: int  # [blocks] resting levels: 1 (on the surface) or a stack

    def contains_xy(self, x: float, y: float, margin: float = REGION_MARGIN) -> bool:
        dx, dy = x - self.centre[0], y - self.centre[1]
        if self.disk:
            return math.hypot(dx, dy) <= self.half_size + margin
        return max(abs(dx), abs(dy)) <= self.half_size + margin


class Regions:
    """The team's three regions in its base frame."""

    def __init__(self, arena: ArenaSettings, team: str):
        if team not in ("red", "blue"):
            raise ValueError(f"team must be 'red' or 'blue', not {team!r}")
        m = arena.mirror_y(team)
        self.block_size = arena.block_size
        self.turntable_centre = np.array([0.0, -arena.base_world_y * m])
        self.all = (
            Region("static", (arena.static_platform_xy[0], arena.static_platform_xy[1] * m),
                   arena.platform_size / 2, False, arena.platform_height, 1),
            Region("goal", (arena.goal_platform_xy[0], arena.goal_platform_xy[1] * m),
                   arena.platform_size / 2, False, arena.platform_height, MAX_STACK),
            Region("turntable", (0.0, float(self.turntable_centre[1])),
                   arena.turntable_radius, True, arena.turntable_height, 1),
        )

        # The other team's platforms: blocks rest there too (a known height to refine with),
        # but they are not ours to act on. Their y, robot-local: -m (y_blue + 2 base_world_y).
        far = lambda y: -m * (y + 2 * arena.base_world_y)  # noqa: E731
        self.opponent = (
            Region("opponent_static",
                   (arena.static_platform_xy[0], far(arena.static_platform_xy[1])),
                   arena.platform_size / 2, False, arena.platform_height, 1),
            Region("opponent_goal", (arena.goal_platform_xy[0], far(arena.goal_platform_xy[1])),
                   arena.platform_size / 2, False, arena.platform_height, MAX_STACK),
        )

    def locate(self, p, z_tol: float = 0.5, regions=None) -> Region | None:
        """The region (of ours, unless `regions` says otherwise) whose footprint holds p (xy)
        with p's z above its surface (within z_tol of the lowest resting centre or higher)."""
        for r in self.all if regions is None else regions:
            if r.contains_xy(p[0], p[1]):
                lowest = r.surface_z + self.block_size / 2
                if lowest - z_tol <= p[2] <= lowest + r.levels * self.block_size + z_tol:
                    return r
        return None

    def resting_z(self, p, tol: float) -> float | None:
        """[m] the known block-centre height nearest p's z, if within tol and p is over a
        surface (ours or the opponent's)."""
        r = self.locate(p, z_tol=tol, regions=self.all + self.opponent)
        if r is None:
            return None
        lowest = r.surface_z + self.block_size / 2
        k = round((p[2] - lowest) / self.block_size)
        if not 0 <= k < r.levels:
            return None
        z = lowest + k * self.block_size
        return z if abs(p[2] - z) <= tol else None

    def on_turntable(self, p) -> bool:
        r = self.locate(p, z_tol=0.05)
        return r is not None and r.name == "turntable"
