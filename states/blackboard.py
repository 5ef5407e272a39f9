"""What the state machine knows: detections, the tower, time left (plain values, no I/O)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Detection:
    """A block as perception believes it is (the course's ObjectDetector.get_detections())."""

    name: str  # the course's name: "cube3_static", "cube9_dynamic"
    block: int  # block number (tag id // 6)
    kind: str  # "static" or "dynamic"
    T_base_block: np.ndarray  # (4, 4) block pose in the robot base frame
    t: float  # [s] backend time of the newest frame behind it
    tags: int  # [1] tags behind the estimate
    frames: int  # [1] frames behind the estimate
    confidence: float  # [0, 1]


@dataclass(frozen=True)
class Failure:
    """Something that went wrong, as the run report lists it."""

    t: float  # [s] backend time
    state: str  # the state it happened in
    reason: str

    def as_dict(self) -> dict:
        return {"t": round(self.t, 3), "state": self.state, "reason": self.reason}


@dataclass
class Blackboard:
    """What the machine believes; written by the controller's actions, read by the strategy.

    The tower height is measured (look at the tower after each place), not counted: it sets the
    next place pose. `tower_measured` is False when the last look found no block on the tower
    and the height is the expected one instead.
    """

    team: str
    match_end: float  # [s] backend time the match ends
    now: float = 0.0  # [s] backend time of the last update
    detections: dict[str, Detection] = field(default_factory=dict)
    target: str | None = None  # block chosen for the current cycle
    grasp: Any = None  # the strategy's grasp plan for the target (states.strategy.GraspPlan)
    holding: str | None = None  # block believed to be between the fingers
    tower_height: float = 0.0  # [m] top of the tower above the goal platform surface
    tower_measured: bool = True
    tower_top_xy: tuple[float, float] | None = None  # [m] the top block's centre, as last seen
    tower_blocks: list[str] = field(default_factory=list)  # names placed on the tower, in order
    # dynamic blocks this robot carried off the turntable to its tower (released there, or set
    # down there by Recover): none of them can come round again
    carried_off: set[str] = field(default_factory=set)
    stacked: dict[str, int] = field(default_factory=lambda: {"static": 0, "dynamic": 0})
    failures: list[Failure] = field(default_factory=list)
    attempts: dict[str, int] = field(default_factory=dict)  # [1] grasp closes per block
    skipped: set[str] = field(default_factory=set)  # blocks given up (unreachable, too many misses)
    rescan: bool = True  # the detections are stale: look again before choosing
    dynamic_attempts: int = 0  # [1] dynamic closes since the last reset
    recoveries: int = 0  # [1] times in Recover
    cycle_estimate_s: float = 0.0  # [s] planned duration (with margins) of the last cycle started
    stop_reason: str = ""
    calibration: dict | None = None  # the camera mount's self-calibration, once it ran
    # each static block's second look from close range before its final descent:
    # {"block", "t" [s], "seen", "shift_mm": how far it moved the grasp point}
    close_looks: list[dict] = field(default_factory=list)
    turntable_seen_t: float | None = None  # [s] a turntable block last in view (from the watch)
    static_turn: str = ""  # why a dynamic phase that came first gave way to the static blocks

    @property
    def time_left(self) -> float:
        """[s] match time left at `now` (negative after the end)."""
        return self.match_end - self.now

    def fail(self, state: str, reason: str) -> None:
        self.failures.append(Failure(self.now, state, reason))

    def tower_count(self, block_size: float) -> int:
        """[blocks] on the tower, from its measured height."""
        return int(round(self.tower_height / block_size))

    def beliefs(self) -> dict:
        """The final beliefs as plain values (for the run report)."""
        return {
            "tower_height_m": round(self.tower_height, 4),
            "tower_measured": self.tower_measured,
            "tower_top_xy": None if self.tower_top_xy is None
            else [round(v, 4) for v in self.tower_top_xy],
            "tower_blocks": list(self.tower_blocks),
            "carried_off": sorted(self.carried_off),
            "stacked": dict(self.stacked),
            "attempts": dict(self.attempts),
            "skipped": sorted(self.skipped),
            "holding": self.holding,
            "stop_reason": self.stop_reason,
            "recoveries": self.recoveries,
            "static_turn": self.static_turn,
            "calibration": self.calibration,
            "close_looks": list(self.close_looks),
            "detections": {
                name: {
                    "xyz": [round(float(v), 4) for v in d.T_base_block[:3, 3]],
                    "t": round(d.t, 3),
                    "confidence": round(d.confidence, 3),
                }
                for name, d in sorted(self.detections.items())
            },
        }
