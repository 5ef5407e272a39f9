"""What every simulated engine's session shares (`pybullet`, `mujoco`): one world, our robot
and, head to head, theirs on one match clock (`Lockstep`), each robot's parts for its
controller, the start signal and the report's common section."""

from __future__ import annotations

from typing import Any, Callable

from app.backends.base import RobotParts
from app.backends.sim import layout, realism
from app.backends.sim.lockstep import Lockstep
from app.backends.sim.robot import SimRobot
from settings.model import Settings


def robot_parts(world, sim) -> RobotParts:
    """What a controller gets of one simulated robot (also the franka-sim plant's truth, and
    the MuJoCo arena's: any world with block_poses_local and robot with SimRobot's parts)."""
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


class SimulatedSession:
    """One simulated world with our robot and, head to head, theirs, on one match clock (the
    robots of `ROBOT`, built as `ROBOT(world, settings, clock)`); the engines' common part."""

    has_referee = True
    ROBOT: type = SimRobot

    def __init__(self, world, teams: list[Settings]):
        self.world = world
        self.lockstep = None if len(teams) == 1 else Lockstep(world.step)
        self.sims: dict[str, Any] = {}
        for s in sorted(teams, key=lambda s: layout.TEAMS.index(s.team)):  # fixed turn order
            clock = None if self.lockstep is None else self.lockstep.add(s.team)
            self.sims[s.team] = self.ROBOT(world, s, clock)
        self.robots = {team: robot_parts(world, sim) for team, sim in self.sims.items()}

    def start(self) -> None:
        for sim in self.sims.values():
            sim.start()  # the controllers compute nothing before this

    def run(self, plays: dict[str, Callable[[], Any]]) -> None:
        if self.lockstep is None:
            (play,) = plays.values()
            play()
            return
        self.lockstep.run(plays)

    def report(self, team: str) -> dict[str, Any]:
        sim = self.sims[team]
        return {"charged_compute_s": round(sim.charged_s, 2),
                "realism": realism.report(self.world.realism, sim.realism)}


