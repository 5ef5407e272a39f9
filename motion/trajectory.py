"""Time-optimal, jerk-limited joint trajectories (ruckig), validated before anything runs them.

A `Trajectory` is a sampled joint path: positions, velocities and accelerations at t = i * dt,
i = 0..N-1, the last sample being the end state. Backends stream its samples at the control
rate; planners here produce it; `validate` checks it against the limits and the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    dt: float  # [s] sample period
    q: np.ndarray  # (N, 7) [rad]
    dq: np.ndarray  # (N, 7) [rad/s]
    ddq: np.ndarray  # (N, 7) [rad/s^2]

    @property
    def duration(self) -> float:
        """[s] time from the first to the last sample."""
        return self.dt * (len(self.q) - 1)

    @property
    def end(self) -> np.ndarray:
        return self.q[-1]

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Linearly interpolated (q, dq) at time t [s], clamped to [0, duration]."""
        n = len(self.q)
        s = min(max(t / self.dt, 0.0), n - 1.0)
        i = min(int(s), n - 2) if n > 1 else 0
        f = s - i if n > 1 else 0.0
        j = min(i + 1, n - 1)
        return (1 - f) * self.q[i] + f * self.q[j], (1 - f) * self.dq[i] + f * self.dq[j]
