"""What the human side hands the robot side: a particle forecast of the person's arm.

A :class:`Prediction` made at time ``t0`` (the last observation, on the clock of
``HumanPredictor.observe``) holds ``S`` future times ``times[s] = t0 + (s + 1) dt`` and
``M`` particles per time. Each particle is a chain of ``P`` spheres along the arm,
``points`` (S, M, P, 3) in metres in the world frame with radii ``radii`` (P,): the hand
first (part 0), then spheres along the forearm and the upper arm, covering the limb
capsules (a capsule of radius r is inside spheres of radius ``sqrt(r^2 + (d/2)^2)``
spaced d apart on its axis). ``parts`` names them. A hand-only forecast is P = 1 and
may be built as before from (S, M, 3) points and one radius. Anyone may build one by
hand, e.g. :meth:`Prediction.static` for an obstacle that does not move.
"""

from __future__ import annotations

import numpy as np

from . import checks
from .errors import InputError

T0_MAX = 1e10  # s: |t0| of a static prediction (times after it must still be distinct floats)


class Prediction:
    """A forecast: ``points[s, m, p]`` is sphere p of particle m at ``times[s]``.

    ``Prediction(t0, times, points, radius)`` with ``points`` (S, M, 3) (or (S, 3)) and
    one ``radius`` is the hand alone; ``points`` (S, M, P, 3) takes ``radius`` as one
    radius for every sphere or as (P,) radii. Immutable (read-only arrays).
    """

    __slots__ = ("t0", "times", "points", "radii", "parts")
    t0: float
    times: np.ndarray
    points: np.ndarray
    radii: np.ndarray
    parts: tuple[str, ...]

    def __init__(self, t0: float, times, points, radius, parts: tuple[str, ...] | None = None):
        times = np.array(times, dtype=float).reshape(-1)
        points = np.array(points, dtype=float)
        if points.ndim == 2 and points.shape[1] == 3:
            points = points[:, None, None, :]
        elif points.ndim == 3 and points.shape[2] == 3:
            points = points[:, :, None, :]
        if points.ndim != 4 or points.shape[0] != len(times) or points.shape[3] != 3:
            raise InputError(f"prediction points must have shape ({len(times)}, M, 3) or ({len(times)}, M, P, 3), "
                             f"got {np.shape(points)}")
        n_parts = points.shape[2]
        if np.asarray(radius).dtype.kind not in "iuf":
            raise InputError(f"prediction radius must be a number or numbers (m), got {radius!r}")
        try:
            radii = np.broadcast_to(np.asarray(radius, dtype=float), (n_parts,)).copy()
        except ValueError:
            raise InputError(f"prediction radius must be one number or one per sphere ({n_parts}), "
                             f"got shape {np.shape(radius)}") from None
        t0 = float(t0)
        if not (np.isfinite(t0) and np.all(np.isfinite(times)) and np.all(np.isfinite(points))):
            raise InputError("prediction contains NaN or inf")
        if len(times) and (times[0] <= t0 - 1e-12 or np.any(np.diff(times) <= 0)):
            raise InputError("prediction times must increase and come after t0")
        if not (np.all(np.isfinite(radii)) and np.all(radii >= 0) and np.all(radii <= checks.DISTANCE_MAX)):
            raise InputError(f"prediction radius must be in [0, {checks.DISTANCE_MAX:g}] m, got {radii}")
        parts = ("hand",) if parts is None and n_parts == 1 else parts
        parts = tuple(f"sphere{p}" for p in range(n_parts)) if parts is None else tuple(str(p) for p in parts)
        if len(parts) != n_parts:
            raise InputError(f"prediction parts must name its {n_parts} spheres, got {len(parts)} names")
        for a in (times, points, radii):
            a.setflags(write=False)
        for name, value in (("t0", t0), ("times", times), ("points", points), ("radii", radii), ("parts", parts)):
            object.__setattr__(self, name, value)

    def __setattr__(self, name, value):
        raise AttributeError(f"a Prediction is immutable (tried to set {name!r})")

    def __reduce__(self):
        return (Prediction, (self.t0, self.times, self.points, self.radii, self.parts))

    def __repr__(self) -> str:
        return (f"Prediction(t0={self.t0}, {self.n_steps} steps x {self.n_particles} particles x "
                f"{self.n_parts} spheres {self.parts})")

    # ------------------------------------------------------------- shape
    @property
    def n_steps(self) -> int:
        return len(self.times)

    @property
    def n_particles(self) -> int:
        return self.points.shape[1]

    @property
    def n_parts(self) -> int:
        return self.points.shape[2]

    @property
    def radius(self) -> float:
        """The hand's radius (part 0), as in a hand-only forecast."""
        return float(self.radii[0])

    @property
    def hand(self) -> np.ndarray:
        """The hand's particles, (S, M, 3)."""
        return self.points[:, :, 0, :]

    @property
    def horizon(self) -> float:
        """Seconds from ``t0`` to the last forecast time (0 without steps)."""
        return float(self.times[-1] - self.t0) if len(self.times) else 0.0

    @classmethod
    def static(cls, center, radius, t0: float = 0.0, horizon: float = 1.0, dt: float = 0.05) -> Prediction:
        """Spheres that stay where they are: ``center`` (3,), (M, 3) particles or (M, P, 3)."""
        who = "Prediction.static"
        t0 = checks.number(t0, "t0", low=-T0_MAX, high=T0_MAX, owner=who)
        horizon = checks.number(horizon, "horizon", low=0.0, low_open=True, high=3600.0, owner=who)
        dt = checks.number(dt, "dt", low=0.0, low_open=True, high=horizon, owner=who)
        if horizon / dt > checks.COUNT_MAX:
            raise InputError(f"{who}: horizon / dt is {horizon / dt:.3g} steps, more than {checks.COUNT_MAX}")
        c = np.asarray(center, dtype=float)
        c = c.reshape(1, 1, 3) if c.ndim == 1 else (c[:, None, :] if c.ndim == 2 else c)
        n = max(int(round(horizon / dt)), 1)
        times = t0 + dt * np.arange(1, n + 1)
        return cls(t0, times, np.broadcast_to(c, (n, *c.shape)), radius)

    # -------------------------------------------------------------- use
    def step_window(self, t_start: float, t_end: float) -> slice:
        """The steps whose sampling intervals ``[t_s - dt/2, t_s + dt/2]`` meet
        ``[t_start, t_end]`` (the steps that describe the person during that time); the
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

    def spheres(self, steps=slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Centres (n, 3) and radii (n,) of every sphere of every particle at ``steps``."""
        pts = self.points[steps]
        n = pts.shape[0] * pts.shape[1] if pts.ndim == 4 else pts.shape[0]
        centres = pts.reshape(-1, 3)
        return centres, np.tile(self.radii, n)

    def all_points(self) -> np.ndarray:
        """Every sphere of every particle at every time, (S * M * P, 3)."""
        return self.points.reshape(-1, 3)

    def all_radii(self) -> np.ndarray:
        """The radius of each of :meth:`all_points`, (S * M * P,)."""
        return np.tile(self.radii, self.n_steps * self.n_particles)

    def mean_chain(self) -> np.ndarray:
        """The particles' mean of each sphere at each time, (S, P, 3)."""
        return self.points.mean(axis=1)
