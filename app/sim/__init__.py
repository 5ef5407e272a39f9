"""The PyBullet backend: the arena of DESIGN section 1, our Panda behind `app.robot.Robot`,
the wrist camera, the safety monitor and the referee."""

from app.sim.referee import Score, ScoredBlock, score
from app.sim.robot import SimRobot
from app.sim.world import SimWorld
from app.sim import camera, layout  # noqa: F401  (re-exported for users of the package)

__all__ = ["SimWorld", "SimRobot", "Score", "ScoredBlock", "score"]
