"""The `mujoco` backend: the arena of DESIGN section 1 in MuJoCo (`app.backends.mj`), the peer
of `pybullet` behind the same seam and robot interface: our Panda and, head to head, the other
team's, with the referee, the safety monitor and the world's truth for the report.

MuJoCo is the optional extra `[mujoco]`; without it, importing this module raises
`BackendUnavailable` (the command line prints its one line and exits 2). Not here yet: the
scheduled faults (`--fault`) and motion blur, both written over PyBullet's world.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

from app.backends.base import BackendUnavailable
from app.backends.mj import params  # noqa: F401  (raises BackendUnavailable without MuJoCo)
from app.backends.mj.referee import score
from app.backends.mj.robot import MjRobot
from app.backends.mj.world import MjWorld
from app.backends.sim.referee import Score
from app.backends.sim.session import SimulatedSession
from settings.model import Settings


class MuJoCoSession(SimulatedSession):
    """One MuJoCo world with our robot and, head to head, theirs (the pybullet backend's
    session, its robots MjRobot)."""

    ROBOT = MjRobot

    def score(self, team: str) -> Score:
        return score(self.world, team)

    def report(self, team: str) -> dict[str, Any]:
        return {**super().report(team),
                "engine": {"name": "mujoco", "version": _version(), "timestep_s": self.world.dt}}

    def close(self) -> None:
        for sim in self.sims.values():
            sim.renderer.close()


def _version() -> str:
    import mujoco

    return mujoco.__version__


class MuJoCoBackend:
    name = "mujoco"
    head_to_head = True
    observable = False  # app.viz's video and Rerun observers render through PyBullet

    @contextlib.contextmanager
    def open(self, settings: Settings, opponent: Settings | None = None
             ) -> Iterator[MuJoCoSession]:
        if settings.faults:
            raise BackendUnavailable("the mujoco backend has no scheduled faults (--fault): "
                                     "use --backend pybullet for those")
        present = settings.opponent.strategy != "absent"
        with MjWorld(settings, opponent=present, opponent_plays=opponent is not None) as world:
            teams = [settings] if opponent is None else [settings, opponent]
            session = MuJoCoSession(world, teams)
            try:
                yield session
            finally:
                session.close()


BACKEND = MuJoCoBackend()
