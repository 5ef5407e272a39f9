"""What the state machine knows: detections, the tower, time left (plain values, no I/O)."""

from __future__ import annotations

from dataclasses import dataclass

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
