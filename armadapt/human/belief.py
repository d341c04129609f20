"""The belief tracker: which goal the hand is heading for, and goal transitions.

Bayes over goals (the paper's equations (13)-(14)): from the last position ``o_{t-1}``
the hand is expected to move toward goal ``k`` at the filtered speed ``v_h``::

    o_hat_k = o_{t-1} + (g_k - o_{t-1}) / |g_k - o_{t-1}| * v_h dt     (not past g_k)
    b_{t+1}(k) ∝ N(o_t | o_hat_k, sigma^2 I) b_t(k)

computed in log space and normalised with logsumexp. Each goal has its own noise
(the paper's ``sigma_k``)::

    sigma_k^2 = (v_h dt)^2 (rel^2 + (spread_k / |g_k - o_{t-1}|)^2) + abs^2

the direction counts in proportion to how far the hand moved (noise at low speed says
little), and the direction toward a goal is uncertain by its spatial spread over its
distance (close to a goal, which way the hand turns says nothing about it). The
Gaussians' normalising constants are left out (see ``update``). A floor
keeps every goal possible, so the belief recovers when the person changes their mind.

Transitions ``p(g_k | G)`` given the last ``history`` goals ``G`` (the paper's (15) and
(16)): the n-th observation of ``k`` after ``G`` updates::

    p(k | G) <- p(k | G)(1 - beta_n) + beta_n,   p(j | G) <- p(j | G)(1 - beta_n)

with ``beta_n = max(beta, 1/n)``: the first ``1/beta`` observations give exactly the
counting estimate (15), later ones the exponential decay (16), so the model follows a
person whose habits change once the robot moves. An unseen history backs off to
shorter ones, then to the uniform distribution.
"""

from __future__ import annotations

import math

import numba
import numpy as np


def logsumexp(x: np.ndarray) -> float:
    """log(sum(exp(x))) without overflow (scipy's costs ~0.2 ms a call, too slow here)."""
    m = float(x.max())
    return m + math.log(float(np.exp(x - m).sum()))


class TransitionModel:
    """``p(next goal | last history goals)`` over goal ids, with decay (module docstring)."""

    def __init__(self, history: int = 1, beta: float = 0.1):
        if history < 1:
            raise ValueError("history must be >= 1")
        self.history = int(history)
        self.beta = float(beta)
        self.probs: dict[tuple[int, ...], dict[int, float]] = {}
        self.counts: dict[tuple[int, ...], int] = {}

    def observe(self, past: list[int], goal: int) -> None:
        """Learn that ``goal`` followed the goals ``past`` (oldest first)."""
        for length in range(0, self.history + 1):
            if length > len(past):
                break
            key = tuple(past[len(past) - length:])
            n = self.counts.get(key, 0) + 1
            self.counts[key] = n
            beta = max(self.beta, 1.0 / n)
            table = self.probs.setdefault(key, {})
            for k in table:
                table[k] *= 1.0 - beta
            table[goal] = table.get(goal, 0.0) + beta

    def prior(self, past: list[int], ids: list[int]) -> np.ndarray:
        """Distribution over ``ids`` for the goal after ``past`` (uniform if unknown)."""
        for length in range(min(self.history, len(past)), -1, -1):
            key = tuple(past[len(past) - length:])
            table = self.probs.get(key)
            if table:
                p = np.array([table.get(i, 0.0) for i in ids])
                if p.sum() > 0:
                    return p / p.sum()
        return np.full(len(ids), 1.0 / max(len(ids), 1))

    def forget(self, goal_id: int) -> None:
        """Remove a pruned goal from every table."""
        for key in [k for k in self.probs if goal_id in k]:
            del self.probs[key]
            self.counts.pop(key, None)
        for table in self.probs.values():
            table.pop(goal_id, None)

    def to_dict(self) -> dict:
        return {
            "history": self.history,
            "beta": self.beta,
            "tables": [{"past": list(k), "count": self.counts.get(k, 0),
                        "probs": {str(g): p for g, p in v.items()}} for k, v in self.probs.items()],
        }

    @classmethod
    def from_dict(cls, doc: dict) -> TransitionModel:
        model = cls(int(doc["history"]), float(doc["beta"]))
        for entry in doc["tables"]:
            key = tuple(int(g) for g in entry["past"])
            model.probs[key] = {int(g): float(p) for g, p in entry["probs"].items()}
            model.counts[key] = int(entry["count"])
        return model


class BeliefTracker:
    """Bayes filter over goals (module docstring); ``belief`` is aligned with the goals."""

    def __init__(self, sigma_rel: float = 0.6, sigma_abs: float = 0.0015, floor: float = 1e-3):
        self.sigma_rel = float(sigma_rel)
        self.sigma_abs = float(sigma_abs)
        self.floor = float(floor)
        self.log_belief = np.zeros(0)

    @property
    def belief(self) -> np.ndarray:
        if len(self.log_belief) == 0:
            return np.zeros(0)
        return np.exp(self.log_belief - logsumexp(self.log_belief))

    def reset(self, prior: np.ndarray) -> None:
        """Start over from ``prior`` (e.g. the transition model when the hand arrives)."""
        p = np.asarray(prior, dtype=float)
        if len(p) == 0:  # no goals learned yet: nothing to believe
            self.log_belief = np.zeros(0)
            return
        self.log_belief = np.log(self._floored(p / p.sum() if p.sum() > 0 else np.full(len(p), 1.0 / len(p))))

    def resize(self, keep: list[int | None]) -> None:
        """Follow goals being added or pruned: ``keep[i]`` is the old index of new goal i
        (None for a new goal, which starts at the floor)."""
        old = self.belief
        p = np.array([old[j] if j is not None and j < len(old) else self.floor for j in keep])
        if len(p):
            self.reset(p)
        else:
            self.log_belief = np.zeros(0)

    def update(self, goals: np.ndarray, previous: np.ndarray, current: np.ndarray, speed: float, dt: float,
               spread: np.ndarray | float = 0.02) -> None:
        """One Bayes step of equations (13)-(14) from ``previous`` to ``current`` position;
        ``spread`` (K,) or scalar: each goal's spatial spread (m)."""
        if len(goals) == 0 or dt <= 0:
            return
        spread = np.broadcast_to(np.asarray(spread, dtype=float), (len(goals),))
        self.log_belief = _bayes_step(self.log_belief, np.asarray(goals, dtype=float),
                                      np.asarray(previous, dtype=float), np.asarray(current, dtype=float),
                                      float(speed) * float(dt), spread, self.sigma_rel, self.sigma_abs,
                                      math.log(self.floor))

    def _floored(self, p: np.ndarray) -> np.ndarray:
        p = np.maximum(p, self.floor)
        return p / p.sum()


@numba.njit(cache=True, nogil=True)
def _bayes_step(log_belief, goals, previous, current, step, spread, sigma_rel, sigma_abs,
                log_floor):  # pragma: no cover - compiled
    """Equations (13)-(14) for one step of length ``step`` (m): goal k expects the hand at
    ``previous + min(step / d_k, 1) (g_k - previous)``; the error to ``current`` is scored
    by ``N(0, sigma_k^2)`` with ``sigma_k^2 = step^2 (sigma_rel^2 + (spread_k / d_k)^2) +
    sigma_abs^2``. No normalising constant: ``-3/2 log sigma_k^2`` would favour goals for
    being far away, not for agreeing with the motion. Floored at ``log_floor``, normalised."""
    k = goals.shape[0]
    post = np.empty(k)
    for i in range(k):
        d2, e2 = 0.0, 0.0
        for c in range(3):
            d2 += (goals[i, c] - previous[c]) ** 2
        dist = max(math.sqrt(d2), 1e-9)
        scale = min(step / dist, 1.0)
        for c in range(3):
            e = current[c] - (previous[c] + (goals[i, c] - previous[c]) * scale)
            e2 += e * e
        sigma2 = step * step * (sigma_rel * sigma_rel + (spread[i] / dist) ** 2) + sigma_abs * sigma_abs
        post[i] = log_belief[i] - 0.5 * e2 / sigma2
    post = _normalised(post)
    if post.min() < log_floor:
        post = _normalised(np.maximum(post, log_floor))
    return post


@numba.njit(cache=True, nogil=True)
def _normalised(log_p):  # pragma: no cover - compiled
    """``log_p - logsumexp(log_p)``."""
    top = log_p.max()
    total = 0.0
    for value in log_p:
        total += math.exp(value - top)
    return log_p - (top + math.log(total))
