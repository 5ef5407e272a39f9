"""The `pybullet` backend: the arena of DESIGN section 1 simulated (`app.backends.sim`), our
Panda and, head to head, the other team's, with the referee, the safety monitor and the
world's truth for the report.

Alone, our robot runs on a `SoloClock` (each backend call steps the world itself). Head to
head (`--opponent NAME`), both robots share one world on one match clock
(`app.backends.sim.lockstep.Lockstep`), each charged for its own compute as if on its own
computer; nothing of one side is reachable from the other but the world.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

from app.backends.sim import SimWorld
from app.backends.sim.faults import FaultInjector
from app.backends.sim.session import SimulatedSession, robot_parts  # noqa: F401 (the API)
from app.backends.sim.referee import Score, score
from settings.model import Settings


class PyBulletSession(SimulatedSession):
    """The PyBullet arena's session, with our scheduled faults injected into it."""

    def __init__(self, world: SimWorld, teams: list[Settings]):
        super().__init__(world, teams)
        ours = teams[0]
        self.faults = None  # our scheduled faults (settings.faults), injected into the world
        if ours.faults:
            sim = self.sims[ours.team]
            self.faults = FaultInjector(world, ours.team, ours.faults, ours.seed, sim._now)
            sim.faults = self.faults

    def score(self, team: str) -> Score:
        """The referee's score now (called inside the caller's robot's `uncharged()`)."""
        return score(self.world, team)

    def report(self, team: str) -> dict[str, Any]:
        sim = self.sims[team]
        out = super().report(team)
        if sim.faults is not None:
            out["faults"] = sim.faults.report()  # as injected; app.match.faults adds the rest
        return out


class PyBulletBackend:
    name = "pybullet"
    head_to_head = True
    observable = True

    @contextlib.contextmanager
    def open(self, settings: Settings, opponent: Settings | None = None
             ) -> Iterator[PyBulletSession]:
        present = settings.opponent.strategy != "absent"  # the other Panda stands there
        with SimWorld(settings, opponent=present, opponent_plays=opponent is not None) as world:
            teams = [settings] if opponent is None else [settings, opponent]
            yield PyBulletSession(world, teams)


BACKEND = PyBulletBackend()
