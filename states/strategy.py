"""The strategy interface: the choices of a match, apart from the machine that carries them out.

A strategy decides which block next, which grasp, where to place, where and how to wait for
dynamic blocks, how long each state may take and when to stop. The machine and the controller
never change for a new strategy; register it in `states.strategies` and pick it by name.
Poses are TCP poses in the robot base frame, (4, 4); joint configurations are (7,) [rad].
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np

from motion import grasp

from settings.model import Settings
from states.blackboard import Blackboard, Detection


@dataclass(frozen=True)
class GraspPlan:
    """How to take one block: above it, down to it, up with it."""

    name: str  # block name ("cube2_static"; dynamic blocks get a running name)
    kind: str  # "static" or "dynamic"
    T_pregrasp: np.ndarray  # (4, 4) TCP before descending
    T_grasp: np.ndarray  # (4, 4) TCP when closing
    T_lift: np.ndarray  # (4, 4) TCP after the straight retract
    q_seed: np.ndarray  # (7,) [rad] IK seed for the pre-grasp
    # [s] backend time the descent must end at T_grasp (a moving block); None: right away
    t_arrive: float | None = None


@dataclass(frozen=True)
class PlacePlan:
    """How to put the held block on the tower."""

    tower_xy: tuple[float, float]  # [m] tower centre, base frame (where to look for it)
    T_preplace: np.ndarray  # (4, 4) TCP above the place pose
    T_place: np.ndarray  # (4, 4) TCP when opening
    T_retreat: np.ndarray  # (4, 4) TCP after backing off (the tower is looked at from here)
    q_seed: np.ndarray  # (7,) [rad] IK seed for the pre-place
    # [m] base z the TCP first rises to, straight up, before the joint move to the pre-place
    # (a tall tower the joint move would sweep through from below); None: no rise
    rise_to: float | None = None


@dataclass(frozen=True)
class DynamicPlan:
    """Where to watch the turntable from and how, before `Strategy.intercept` picks a grasp."""

    T_hover: np.ndarray  # (4, 4) TCP above the turntable: the camera sees the grasp zone
    q_seed: np.ndarray  # (7,) [rad] IK seed for the hover pose
    wait_s: float  # [s] between looks while no block is coming within reach
    attempts: int  # [1] closes before resetting (forget the tracks, look afresh)
    look_frames: int = 3  # [frames] per look from the hover pose
    look_interval_s: float = 0.25  # [s] between those frames
    lead_s: float = 1.0  # [s] margin on top of the planned move and descent to an intercept
    # [m] 1-sigma of a turntable block's predicted position at the grasp, at most, to reach for it
    sigma_max: float = 0.015
    # [s] with no turntable block in view for this long (the turntable emptied, or the other
    # robot took what was left), watch lazily: one frame every idle_wait_s [s], until one is
    idle_after_s: float = 30.0
    idle_wait_s: float = 4.0


STATIC_BLOCKS = 4  # [blocks] per team on its static platform (DESIGN section 1: a 2 x 2 grid)

# (name, t) -> T_base_block: a turntable block's predicted pose at backend time t [s]
Predictor = Callable[[str, float], np.ndarray]


# [s] default time each state may take (from entering it) before it is abandoned to Recover.
DEFAULT_BUDGET_S = {
    "Calibrate": 60.0,  # settings.calibration.budget_s bounds the views within it
    "Scan": 25.0,
    "Grasp_Approach": 10.0,
    "Grasp_Descend": 6.0,
    "Grasp_Close": 4.0,
    "Grasp_Verify": 6.0,
    "Retract": 6.0,
    "Place_Transit": 10.0,
    "Place_Lower": 6.0,
    "Place_Release": 4.0,
    "Place_Retreat": 10.0,
    "DynamicWait": 130.0,  # one turn of the turntable (120 s) and some: a block must come
    "Recover": 20.0,
}


class UnknownStrategyError(KeyError):
    """A strategy name that is not registered."""

    def __init__(self, name: str, known):
        super().__init__(f"unknown strategy {name!r}; known strategies: {', '.join(sorted(known))}")


class Strategy(ABC):
    """The choices of a match. Subclasses implement the abstract methods; the rest has defaults.

    Constructed from the match's Settings; reads only those (and the blackboard it is given).
    """

    name: ClassVar[str] = "abstract"
    # The free parameters `settings.strategy.params` may set, with their defaults (what
    # `python -m app tune` may search over).
    PARAMS: ClassVar[dict[str, object]] = {}
    max_recoveries: int = 6  # [1] Recover entries before the match is given up
    overtime_s: float = 20.0  # [s] after the match end, to finish placing a held block
    cycle_margin: float = 1.25  # [1] factor on a cycle's planned duration before starting it
    cycle_margin_s: float = 3.0  # [s] added to that (gripper settling, camera, planning)
    scan_frames: int = 2  # [frames] per scan pose (perception confirms a block over 2 frames)
    # [scans] more scans while one of the team's STATIC_BLOCKS is neither seen, on the tower
    # nor given up (a tag missed in one of a scan's two frames leaves its block
    # unconfirmed, and a block never seen is never taken). By default none: the course's scan.
    scan_retries: int = 0
    tower_frames: int = 1  # [frames] looking at the tower after a place

    def __init__(self, settings: Settings):
        self.settings = settings
        self.team = settings.team
        self.mirror = settings.arena.mirror_y(settings.team)  # +1 blue, -1 red
        self.budget_s = dict(DEFAULT_BUDGET_S)

    # -- where to look, where to be safe ---------------------------------------------------
    @abstractmethod
    def scan_poses(self) -> list[np.ndarray]:
        """Joint configurations to take camera frames from when scanning the static blocks."""

    @abstractmethod
    def safe_pose(self) -> np.ndarray:
        """A joint configuration clear of everything (Recover goes there)."""

    # -- which block, which grasp, where to place ------------------------------------------
    @abstractmethod
    def choose_target(self, bb: Blackboard) -> str | None:
        """The static block to take next (a key of bb.detections), or None when none is left."""

    @abstractmethod
    def grasp(self, bb: Blackboard, detection: Detection) -> GraspPlan:
        """The grasp for a detected block."""

    @abstractmethod
    def place(self, bb: Blackboard, kind: str) -> PlacePlan:
        """Where the held block of `kind` goes, from the measured tower height."""

    # -- dynamic blocks --------------------------------------------------------------------
    @abstractmethod
    def dynamic(self, bb: Blackboard) -> DynamicPlan | None:
        """Where and how to wait for the next dynamic block, or None to stop."""

    def intercept(
        self, bb: Blackboard, names: list[str], predict: Predictor, t_earliest: float,
        q_from: np.ndarray, ik: Callable[[np.ndarray, np.ndarray], np.ndarray],
    ) -> tuple[GraspPlan, np.ndarray] | None:
        """The earliest grasp of a turntable block (one of `names`) whose descent ends at or
        after t_earliest [s], with the IK of its pre-grasp: (plan with t_arrive, q_pregrasp);
        None when no block comes within reach. `ik(T, seed)` raises on unreachable poses."""
        return None

    def close_look(self, bb: Blackboard, plan: GraspPlan) -> float | None:
        """[m] camera-to-block distance from which to look at a static block once more,
        straight down at it, before the final descent (the grasp is then planned from that
        look); None: no second look, the grasp trusts the scan."""
        return None

    def pregrasp_look(self, bb: Blackboard, plan: GraspPlan) -> bool:
        """Whether to look at a turntable block once more from the pre-grasp, just before the
        timed descent (the grasp then moves with the look's change to the block's predicted
        position); False: the intercept trusts the track it was planned from."""
        return False

    def go_dynamic(self, bb: Blackboard) -> bool:
        """Whether to turn to the turntable once no static block is left."""
        s = self.settings
        return not s.strategy.static_only and s.arena.dynamic_count > 0

    def dynamic_first(self, bb: Blackboard) -> bool:
        """Whether Scan turns to the turntable before taking any static block (they wait on
        our own platform; the turntable's blocks are shared with the other robot). By
        default never."""
        return False

    def turn_static(self, bb: Blackboard, idle_s: float) -> str:
        """A reason for DynamicWait to leave the dynamic phase for the static blocks now, or ""
        to stay: asked only while the dynamic phase came first, after each look (`idle_s` [s]:
        how long no turntable block has been in view) and where it would end the match
        (idle_s infinite). By default never."""
        return ""

    # -- time and stopping -----------------------------------------------------------------
    def budget(self, state: str) -> float:
        """[s] the deadline of a state (its name inside its phase), from entering it."""
        return self.budget_s.get(state, 10.0)

    def should_stop(self, bb: Blackboard) -> str:
        """A reason to end the match now, or "" to go on: by default, once this robot has
        carried every one of the arena's turntable blocks off the turntable (nothing can
        come round any more; watching an empty turntable to the end of the match scores
        nothing)."""
        count = self.settings.arena.dynamic_count
        if count > 0 and len(bb.carried_off) >= count:
            return f"all {count} turntable blocks are carried off"
        return ""

    # -- helpers for subclasses ------------------------------------------------------------
    def seed_for(self, T_base_tcp: np.ndarray) -> np.ndarray:
        """An IK seed for a TCP pose: the safe pose turned to face it (q1) with the hand turned
        to its yaw (q7), so the solver starts on the natural elbow-up branch."""
        q = np.array(self.safe_pose(), dtype=float)
        x, y = T_base_tcp[0, 3], T_base_tcp[1, 3]
        q1 = math.atan2(y, x)
        yaw = math.atan2(T_base_tcp[1, 0], T_base_tcp[0, 0])
        q[0] = min(max(q1, -2.8), 2.8)
        q7 = q[6] + q1 - yaw
        q7 = (q7 + math.pi) % (2 * math.pi) - math.pi
        q[6] = min(max(q7, -2.8), 2.8)
        return q

    def top_down(self, xyz, yaw: float = 0.0) -> np.ndarray:
        """TCP pose at xyz with the fingers' approach along world -z, the hand turned by yaw
        about world z (motion.grasp's top-down grasp of a block at that pose)."""
        T_block = np.eye(4)
        T_block[:3, :3] = grasp.rot_z(yaw)
        T_block[:3, 3] = xyz
        return grasp.grasp_tcp(T_block, 0, "top")
