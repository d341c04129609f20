"""The goal tracker: zero-velocity points learned into goals by an incremental GMM.

Zero-velocity points (the paper's goal candidates) are places where the filtered wrist
position stays within ``still_radius`` for at least ``min_still`` seconds. When the
hand leaves again, the mean position of its stay becomes a point ``p`` for the
incremental Gaussian mixture of Engel & Heinen (the paper's Section III-D.1), with
uniform priors ``alpha_k = 1/K``:

    responsibilities  r_k = N(p | mu_k, C_k) / sum_j N(p | mu_j, C_j)   (log space)
    support           s_k <- s_k + r_k,      update weight  v_k = r_k / s_k
    mean              mu_k <- mu_k + v_k e,  e = p - mu_k(old)
    covariance        C_k <- (1 - v_k)(C_k + v_k e e^T)

The covariance update is the exact weighted form (the one printed in the paper can
lose positive definiteness); it is symmetrised and its eigenvalues are floored at
``min_std^2``. A point whose squared Mahalanobis distance to every component exceeds
``new_threshold`` (chi-square, 3 dof) starts a new component ``(p, init_std^2 I, s=1)``.
A component that has not reached ``min_support`` within ``lifetime`` points is pruned.
Each component also learns the mean time the hand dwells there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import checks
from .belief import logsumexp


@dataclass
class GoalComponent:
    """One learned goal: a Gaussian over stop points, its support and dwell statistics."""

    id: int
    mean: np.ndarray
    cov: np.ndarray
    support: float = 1.0
    born: int = 0  # index of the point that created it
    dwell_total: float = 0.0  # s
    dwell_count: int = 0

    @property
    def dwell_mean(self) -> float | None:
        return self.dwell_total / self.dwell_count if self.dwell_count else None


class IncrementalGMM:
    """Engel & Heinen's incremental GMM over 3-D points (see the module docstring)."""

    # (a min_std of 1e-12 m turns the floor off, as the closed-form test does)
    RANGES = {"init_std": checks.Num(1e-6, 10.0), "min_std": checks.Num(1e-12, 10.0),
              "new_threshold": checks.Num(1e-3, 1e12), "min_support": checks.Num(0.0, 1e12),
              "lifetime": checks.Int(1)}

    def __init__(self, init_std: float = 0.03, min_std: float = 0.005, new_threshold: float = 16.27,
                 min_support: float = 2.5, lifetime: int = 12):
        self.init_std, self.min_std = init_std, min_std
        self.new_threshold = new_threshold  # chi2(3 dof) 99.9 %
        self.min_support, self.lifetime = min_support, lifetime
        checks.fields(self, self.RANGES, "goal mixture")
        self.components: list[GoalComponent] = []
        self.n_points = 0
        self._next_id = 0

    def __len__(self) -> int:
        return len(self.components)

    @property
    def means(self) -> np.ndarray:
        return np.array([c.mean for c in self.components]).reshape(-1, 3)

    @property
    def ids(self) -> list[int]:
        return [c.id for c in self.components]

    def index_of(self, goal_id: int) -> int | None:
        for i, c in enumerate(self.components):
            if c.id == goal_id:
                return i
        return None

    def log_likelihoods(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """log N(p | mu_k, C_k) and squared Mahalanobis distances, per component."""
        logs, maha = [], []
        for c in self.components:
            chol = np.linalg.cholesky(c.cov)
            y = np.linalg.solve(chol, p - c.mean)
            m2 = float(y @ y)
            maha.append(m2)
            logs.append(-0.5 * m2 - float(np.sum(np.log(np.diag(chol)))) - 1.5 * math.log(2 * math.pi))
        return np.array(logs), np.array(maha)

    def match(self, p: np.ndarray) -> int | None:
        """Index of the component that explains ``p`` best, None if none does (new goal)."""
        if not self.components:
            return None
        logs, maha = self.log_likelihoods(p)
        if maha.min() > self.new_threshold:
            return None
        return int(np.argmax(logs))

    def update(self, p) -> int:
        """Learn from one point; returns the id of the component that took it."""
        p = np.asarray(p, dtype=float)
        self.n_points += 1
        if not self.components or self.log_likelihoods(p)[1].min() > self.new_threshold:
            comp = GoalComponent(self._next_id, p.copy(), np.eye(3) * self.init_std**2, 1.0, self.n_points)
            self._next_id += 1
            self.components.append(comp)
            self.prune()
            return comp.id
        logs, _ = self.log_likelihoods(p)
        resp = np.exp(logs - logsumexp(logs))
        for c, r in zip(self.components, resp, strict=True):
            c.support += r
            v = r / c.support
            e = p - c.mean
            c.mean = c.mean + v * e
            cov = (1.0 - v) * (c.cov + v * np.outer(e, e))
            c.cov = self._floored(0.5 * (cov + cov.T))
        best = self.components[int(np.argmax(resp))].id
        self.prune()
        return best

    def _floored(self, cov: np.ndarray) -> np.ndarray:
        vals, vecs = np.linalg.eigh(cov)
        vals = np.maximum(vals, self.min_std**2)
        return (vecs * vals) @ vecs.T

    def prune(self) -> list[int]:
        """Drop components older than ``lifetime`` points whose support stayed small."""
        dead = [c.id for c in self.components
                if self.n_points - c.born >= self.lifetime and c.support < self.min_support]
        self.components = [c for c in self.components if c.id not in dead]
        return dead


@dataclass(frozen=True)
class Arrival:
    """The hand came to rest (``goal``: index of the matching goal, None if unknown)."""

    t: float
    point: np.ndarray
    goal: int | None


@dataclass(frozen=True)
class Departure:
    """The hand left a stay of ``dwell`` s at ``point``; ``goal_id`` is the goal it taught."""

    t: float
    point: np.ndarray
    dwell: float
    goal_id: int


@dataclass
class _Stay:
    start: float
    anchor: np.ndarray
    total: np.ndarray = field(default_factory=lambda: np.zeros(3))
    n: int = 0
    arrived: bool = False

    @property
    def mean(self) -> np.ndarray:
        return self.total / max(self.n, 1)


class GoalTracker:
    """Finds zero-velocity points in the filtered stream and learns goals from them."""

    def __init__(self, still_radius: float = 0.015, min_still: float = 0.15, leave_radius: float = 0.03,
                 gmm: IncrementalGMM | None = None):
        self.still_radius = checks.distance(still_radius, "still_radius", owner="goal tracker")
        self.min_still = checks.duration(min_still, "min_still", owner="goal tracker")
        self.leave_radius = checks.distance(leave_radius, "leave_radius", owner="goal tracker")
        self.gmm = gmm or IncrementalGMM()
        self._stay: _Stay | None = None

    @property
    def resting(self) -> bool:
        """True while the hand stays at a zero-velocity point."""
        return self._stay is not None and self._stay.arrived

    @property
    def stay_start(self) -> float | None:
        return self._stay.start if self.resting else None

    def update(self, t: float, position: np.ndarray) -> Arrival | Departure | None:
        """Feed one filtered position; returns an event when the hand arrives or leaves."""
        stay = self._stay
        if stay is None:
            self._stay = _Stay(t, position.copy(), position.copy(), 1)
            return None
        radius = self.leave_radius if stay.arrived else self.still_radius
        centre = stay.mean if stay.arrived else stay.anchor
        if float(np.linalg.norm(position - centre)) > radius:
            event = None
            if stay.arrived:
                dwell = t - stay.start
                goal_id = self.gmm.update(stay.mean)
                comp = self.gmm.components[self.gmm.index_of(goal_id)] if self.gmm.index_of(goal_id) is not None \
                    else None
                if comp is not None:
                    comp.dwell_total += dwell
                    comp.dwell_count += 1
                event = Departure(t, stay.mean, dwell, goal_id)
            self._stay = _Stay(t, position.copy(), position.copy(), 1)
            return event
        stay.total += position
        stay.n += 1
        if not stay.arrived and t - stay.start >= self.min_still:
            stay.arrived = True
            return Arrival(t, stay.mean, self.gmm.match(stay.mean))
        return None
