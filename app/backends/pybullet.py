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
from typing import Any, Callable, Iterator

from app.backends.base import RobotParts
from app.backends.sim import SimRobot, SimWorld, layout, realism
from app.backends.sim.faults import FaultInjector
from app.backends.sim.lockstep import Lockstep
from app.backends.sim.referee import Score, score
from settings.model import Settings


def robot_parts(world: SimWorld, sim: SimRobot) -> RobotParts:
    """What a controller gets of one simulated robot (also the franka-sim plant's truth)."""
    team = sim.team
    return RobotParts(
        robot=sim,
        T_ee_camera=None,  # frames come with the nominal mount plus the settings' offsets
        truth=lambda: world.block_poses_local(team),
        T_ee_camera_true=sim.T_ee_camera_true,
        safety=sim.safety_report,
        charged_s=lambda: sim.charged_s,
        uncharged=sim.uncharged,
    )


class PyBulletSession:
    """One simulated world with our robot and, head to head, theirs."""

    has_referee = True

    def __init__(self, world: SimWorld, teams: list[Settings]):
        self.world = world
        self.lockstep = None if len(teams) == 1 else Lockstep(world.step)
        self.sims: dict[str, SimRobot] = {}
        for s in sorted(teams, key=lambda s: layout.TEAMS.index(s.team)):  # fixed turn order
            clock = None if self.lockstep is None else self.lockstep.add(s.team)
            self.sims[s.team] = SimRobot(world, s, clock)
        self.robots = {team: robot_parts(world, sim) for team, sim in self.sims.items()}
        ours = teams[0]
        self.faults = None  # our scheduled faults (settings.faults), injected into the world
        if ours.faults:
            sim = self.sims[ours.team]
            self.faults = FaultInjector(world, ours.team, ours.faults, ours.seed, sim._now)
            sim.faults = self.faults

    def start(self) -> None:
        for sim in self.sims.values():
            sim.start()  # the controllers compute nothing before this

    def run(self, plays: dict[str, Callable[[], Any]]) -> None:
        if self.lockstep is None:
            (play,) = plays.values()
            play()
            return
        self.lockstep.run(plays)

    def score(self, team: str) -> Score:
        """The referee's score now (called inside the caller's robot's `uncharged()`)."""
        return score(self.world, team)

    def report(self, team: str) -> dict[str, Any]:
        sim = self.sims[team]
        out = {"charged_compute_s": round(sim.charged_s, 2),
               "realism": realism.report(self.world.realism, sim.realism)}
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
