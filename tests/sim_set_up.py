"""Set-up shared by the simulation tests (not the code under test)."""

from __future__ import annotations

import numpy as np
import pybullet as pb

from app.backends.sim.world import ARM_FORCES, ARM_JOINTS


def set_arm(world, team: str, q: np.ndarray) -> None:
    """Test set-up only: put a team's arm at q and hold it there."""
    body = world.robots[team]
    for j, v in zip(ARM_JOINTS, q):
        world.p.resetJointState(body, j, float(v))
    world.p.setJointMotorControlArray(body, ARM_JOINTS, pb.POSITION_CONTROL,
                                      targetPositions=list(map(float, q)),
                                      forces=ARM_FORCES.tolist())


AGAINST_BASE = 0.01  # [m] a block put this far into the base's (padded) box: it rests touching
BASE_SETTLE_STEPS = 60  # physics steps for the block to come to rest against the base


def block_against_base(world, team: str, name: str) -> None:
    """Test set-up only: rest block `name` on the table against `team`'s robot base (link 0),
    in front of it: one lasting contact of that robot with a block, from the start on."""
    lo, hi = world.p.getAABB(world.robots[team], -1)
    T = np.eye(4)
    T[:3, 3] = (hi[0] + world.arena.block_size / 2 - AGAINST_BASE, (lo[1] + hi[1]) / 2,
                world.arena.block_size / 2)
    world.place_block(name, T)
    world.step(BASE_SETTLE_STEPS)
    world.steps = 0  # the match clock starts after set-up


def touching_bases(monkeypatch, blocks: dict[str, str]) -> None:
    """Every world the PyBullet backend builds from now on has a block resting against each
    team's robot base (`blocks`: team -> block name)."""
    import app.backends.pybullet as backend

    class TouchedWorld(backend.SimWorld):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            for team, name in blocks.items():
                block_against_base(self, team, name)

    monkeypatch.setattr(backend, "SimWorld", TouchedWorld)
