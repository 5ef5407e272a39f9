"""Turntable tracking: block angles about the centre, the angular velocity, future poses.

Every block on the turntable turns at the same angular velocity omega: its angle about the
centre is theta_i(t) = phi_i + omega (t - t0). Time-stamped block positions over a sliding
window give omega and every phi_i by one linear least-squares fit (angles unwrapped along each
block's history, using the current omega to bridge long gaps). `predict(name, t)` turns the
block's last seen pose by the fitted angle and gives a 1-sigma position uncertainty from the
fit's covariance.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from app.perception.fuse import rotate_about

WINDOW_S = 12.0  # [s] samples older than this (before the newest) are not fitted
MIN_SPAN_S = 0.5  # [s] a block contributes to omega once its samples span this long
ANGLE_NOISE_FLOOR = 0.0005  # [m] assumed least position noise (turns into angle noise / r)
RADIUS_NOISE_FLOOR = 0.0005  # [m] least radial uncertainty of a prediction
OUTLIER_SIGMAS = 4.0  # [1] residuals beyond this many sigmas are dropped (one pass)
MAX_SAMPLES = 400  # [samples] kept per block


class TurntableError(KeyError):
    """Asked about a block the tracker has no samples of."""


@dataclass(frozen=True)
class _Sample:
    t: float  # [s]
    angle: float  # [rad] unwrapped
    radius: float  # [m]
    T_base_block: np.ndarray


class TurntableTracker:
    """Least-squares turntable model from block positions (robot-local base frame)."""

    def __init__(self, centre_xy, omega_prior: float = 0.0523, window_s: float = WINDOW_S):
        if window_s <= 0:
            raise ValueError(f"window_s must be > 0, not {window_s}")
        self.centre = np.array(centre_xy[:2], dtype=float)
        self.omega_prior = float(omega_prior)
        self.window_s = float(window_s)
        self._samples: dict[str, deque[_Sample]] = {}
        self._fit = None  # (t0, omega, phis{name}, cov, sigma_angle_m, names)
        self._omega_unwrap = self.omega_prior  # [rad/s] the last fit's omega, for unwrapping

    # --- data in -----------------------------------------------------------------------------
    def add(self, name: str, t: float, T_base_block: np.ndarray) -> None:
        """Record a block's pose at time t [s] (samples must come in time order per block)."""
        dx, dy = T_base_block[0, 3] - self.centre[0], T_base_block[1, 3] - self.centre[1]
        a = math.atan2(dy, dx)
        q = self._samples.setdefault(name, deque(maxlen=MAX_SAMPLES))
        if q:
            last = q[-1]
            if t < last.t:
                raise ValueError(f"{name}: sample at t={t} older than the last ({last.t})")
            pred = last.angle + self._omega_unwrap * (t - last.t)
            a += 2 * math.pi * round((pred - a) / (2 * math.pi))
        q.append(_Sample(float(t), a, math.hypot(dx, dy), np.array(T_base_block, float)))
        self._fit = None

    def forget(self, name: str) -> None:
        self._samples.pop(name, None)
        self._fit = None

    @property
    def names(self) -> list[str]:
        return sorted(self._samples)

    # --- the fit -----------------------------------------------------------------------------
    def _window(self):
        if not self._samples:
            return []
        t_new = max(q[-1].t for q in self._samples.values())
        rows = []
        for name, q in self._samples.items():
            for s in q:
                if s.t >= t_new - self.window_s:
                    rows.append((name, s))
        return rows

    def _solve(self, rows):
        names = sorted({n for n, _ in rows})
        col = {n: i + 1 for i, n in enumerate(names)}
        t0 = float(np.mean([s.t for _, s in rows]))
        A = np.zeros((len(rows), len(names) + 1))
        b = np.zeros(len(rows))
        w = np.zeros(len(rows))
        for k, (n, s) in enumerate(rows):
            A[k, 0] = s.t - t0
            A[k, col[n]] = 1.0
            b[k] = s.angle
            w[k] = max(s.radius, 1e-3)  # angle noise ~ position noise / r: weight by r
        Aw, bw = A * w[:, None], b * w
        x, *_ = np.linalg.lstsq(Aw, bw, rcond=None)
        res_m = (bw - Aw @ x)
        dof = max(len(rows) - len(names) - 1, 1)
        sigma_m = max(math.sqrt(float(res_m @ res_m) / dof), ANGLE_NOISE_FLOOR)
        cov = sigma_m**2 * np.linalg.pinv(Aw.T @ Aw)
        return t0, x, cov, sigma_m, names, res_m

    def _fitted(self):
        if self._fit is not None:
            return self._fit
        rows = self._window()
        spans = {}
        for n, s in rows:
            lo, hi = spans.get(n, (s.t, s.t))
            spans[n] = (min(lo, s.t), max(hi, s.t))
        if not any(hi - lo >= MIN_SPAN_S for lo, hi in spans.values()):
            return None
        t0, x, cov, sigma_m, names, res_m = self._solve(rows)
        keep = [r for r, e in zip(rows, res_m) if abs(e) <= OUTLIER_SIGMAS * sigma_m]
        if len(keep) < len(rows) and len(keep) >= 3:
            t0, x, cov, sigma_m, names, _ = self._solve(keep)
        self._fit = (t0, float(x[0]), dict(zip(names, x[1:])), cov, sigma_m, names)
        self._omega_unwrap = self._fit[1]
        return self._fit

    def recent_omega(self, window_s: float) -> tuple[float, float] | None:
        """([rad/s] angular velocity over the last window_s of samples only, its 1-sigma), or
        None when no block's samples span MIN_SPAN_S in it: a change of speed (a stall) shows
        here within window_s, where the full window's fit lags behind."""
        if not self._samples:
            return None
        t_new = max(q[-1].t for q in self._samples.values())
        rows = [(n, s) for n, q in self._samples.items() for s in q if s.t >= t_new - window_s]
        spans: dict[str, list[float]] = {}
        for n, s in rows:
            spans.setdefault(n, []).append(s.t)
        if not any(max(ts) - min(ts) >= MIN_SPAN_S for ts in spans.values()):
            return None
        _, x, cov, _, _, _ = self._solve(rows)
        return float(x[0]), math.sqrt(max(float(cov[0, 0]), 0.0))

    @property
    def fitted(self) -> bool:
        """True once some block's samples span MIN_SPAN_S within the window."""
        return self._fitted() is not None

    @property
    def omega(self) -> float:
        """[rad/s] fitted angular velocity about +z (the prior until there is a fit)."""
        f = self._fitted() if self._samples else None
        return self.omega_prior if f is None else f[1]

    @property
    def omega_sigma(self) -> float:
        """[rad/s] 1-sigma uncertainty of omega (inf before a fit)."""
        f = self._fitted() if self._samples else None
        return math.inf if f is None else math.sqrt(max(f[3][0, 0], 0.0))

    def _angle_var(self, name: str, t: float) -> tuple[float, float]:
        """(angle [rad], variance [rad^2]) of a block at time t."""
        q = self._samples.get(name)
        if not q:
            raise TurntableError(f"no samples of {name!r}; known: {self.names}")
        f = self._fitted()
        if f is None or name not in f[2]:
            last = q[-1]
            om = self.omega if f is not None else self.omega_prior
            var_om = f[3][0, 0] if f is not None else (0.1 * self.omega_prior) ** 2
            dt = t - last.t
            var = (ANGLE_NOISE_FLOOR / max(last.radius, 1e-3)) ** 2 + dt * dt * var_om
            return last.angle + om * dt, var
        t0, om, phis, cov, _, names = f
        i = names.index(name) + 1
        g = np.zeros(len(names) + 1)
        g[0], g[i] = t - t0, 1.0
        return phis[name] + om * (t - t0), float(g @ cov @ g)

    def angle(self, name: str, t: float) -> float:
        """[rad] the block's fitted angle about the centre at time t (unwrapped)."""
        return self._angle_var(name, t)[0]

    def phase(self, name: str) -> float:
        """[rad] the block's fitted angle at backend time 0, wrapped to (-pi, pi]."""
        a = self.angle(name, 0.0)
        return math.atan2(math.sin(a), math.cos(a))

    def radius(self, name: str) -> float:
        """[m] the block's mean distance from the centre over its kept samples (up to
        MAX_SAMPLES, older than the fit's window too: the radius does not change)."""
        q = self._samples.get(name)
        if not q:
            raise TurntableError(f"no samples of {name!r}; known: {self.names}")
        return float(np.mean([s.radius for s in q]))

    def predict(self, name: str, t: float) -> tuple[np.ndarray, float]:
        """(T_base_block at time t, 1-sigma position uncertainty [m])."""
        theta, var = self._angle_var(name, t)
        q = self._samples[name]
        last = q[-1]
        T = rotate_about(last.T_base_block, self.centre, theta - last.angle)
        r = self.radius(name)
        c, s = math.cos(theta), math.sin(theta)
        T[0, 3], T[1, 3] = self.centre[0] + r * c, self.centre[1] + r * s
        radii = np.array([s_.radius for s_ in q])
        sigma_r = max(float(radii.std()) if len(radii) > 1 else 0.0, RADIUS_NOISE_FLOOR)
        return T, math.sqrt(sigma_r**2 + r * r * var)
