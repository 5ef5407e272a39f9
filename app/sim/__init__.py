"""The PyBullet backend: the arena of DESIGN section 1, our Panda behind `app.robot.Robot`,
the wrist camera, the safety monitor and the referee."""

from app.sim.referee import Score, ScoredBlock, score
from app.sim.robot import SimRobot
from app.sim.world import SimWorld

__all__ = ["SimWorld", "SimRobot", "Score", "ScoredBlock", "score"]
