"""What the human side hands the robot side: a particle forecast of the hand.

A :class:`Prediction` made at time ``t0`` (the last observation, on the clock of
``HumanPredictor.observe``) holds ``S`` future times ``times[s] = t0 + (s + 1) dt`` and
``M`` particles per time, ``points`` (S, M, 3) in metres in the world frame. Each
particle stands for a sphere of ``radius`` (hand size plus tracking uncertainty).
Anyone may build one by hand, e.g. :meth:`Prediction.static` for an obstacle that
does not move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError


@dataclass(frozen=True, eq=False)
class Prediction:
    """A forecast of the hand: ``points[s, m]`` is particle m at ``times[s]`` (s, m, 3)."""

    t0: float
    times: np.ndarray
    points: np.ndarray
    radius: float

    def __post_init__(self):
        times = np.array(self.times, dtype=float).reshape(-1)
        points = np.array(self.points, dtype=float)
        if points.ndim == 2 and points.shape[1] == 3:
            points = points[:, None, :]
        if points.ndim != 3 or points.shape[0] != len(times) or points.shape[2] != 3:
            raise InputError(f"prediction points must have shape ({len(times)}, M, 3), got {np.shape(self.points)}")
        if not (np.isfinite(self.t0) and np.all(np.isfinite(times)) and np.all(np.isfinite(points))):
            raise InputError("prediction contains NaN or inf")
        if len(times) and (times[0] <= self.t0 - 1e-12 or np.any(np.diff(times) <= 0)):
            raise InputError("prediction times must increase and come after t0")
        if not (np.isfinite(self.radius) and self.radius >= 0):
            raise InputError(f"prediction radius must be finite and >= 0, got {self.radius}")
        times.setflags(write=False)
        points.setflags(write=False)
        object.__setattr__(self, "t0", float(self.t0))
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "radius", float(self.radius))

    @property
    def n_steps(self) -> int:
        return len(self.times)

    @property
    def n_particles(self) -> int:
        return self.points.shape[1]

    @property
    def horizon(self) -> float:
        """Seconds from ``t0`` to the last forecast time (0 without steps)."""
        return float(self.times[-1] - self.t0) if len(self.times) else 0.0

    @classmethod
    def static(cls, center, radius: float, t0: float = 0.0, horizon: float = 1.0, dt: float = 0.05) -> Prediction:
        """A sphere (or several: ``center`` (M, 3)) that stays where it is."""
        c = np.atleast_2d(np.asarray(center, dtype=float))
        n = max(int(round(horizon / dt)), 1)
        times = t0 + dt * np.arange(1, n + 1)
        return cls(t0, times, np.broadcast_to(c, (n, *c.shape)), radius)

    def step_window(self, t_start: float, t_end: float) -> slice:
        """The steps whose sampling intervals ``[t_s - dt/2, t_s + dt/2]`` meet
        ``[t_start, t_end]`` (the steps that describe the hand during that time); the
        first step also stands for the time from ``t0`` to it."""
        lo, hi = self.step_windows(np.array([t_start]), np.array([t_end]))
        return slice(int(lo[0]), int(hi[0]))

    def step_windows(self, t_start: np.ndarray, t_end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step_window` for many time intervals at once: arrays ``lo``, ``hi``."""
        n = self.n_steps
        if n == 0:
            zeros = np.zeros(len(t_start), dtype=np.int64)
            return zeros, zeros
        dt = self.times[1] - self.times[0] if n > 1 else self.times[0] - self.t0
        lower = self.times - 0.5 * dt
        lower[0] = min(lower[0], self.t0)
        lo = np.minimum(np.searchsorted(self.times + 0.5 * dt, t_start, side="left"), n)
        hi = np.minimum(np.searchsorted(lower, t_end, side="right"), n)
        return lo, np.maximum(hi, lo)

    def all_points(self) -> np.ndarray:
        """Every particle at every time, (S * M, 3)."""
        return self.points.reshape(-1, 3)
