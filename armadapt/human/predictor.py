"""HumanPredictor: hand filter + goal tracker + belief tracker + particle forecast.

``observe(t, p)`` takes the wrist marker stream; ``predict(horizon, dt, n_particles,
rng)`` returns a :class:`~armadapt.prediction.Prediction`. The model learns online and
open-ended; it can be warm-started from a model learned in a robot-free phase
(``save``/``load``, JSON), as in the paper's first mode.

Reach timing is learned too: the duration between leaving one goal and arriving at
the next, as ``T = a + b * distance`` by recursive least squares; the particles'
attractor stiffness is ``omega = omega_scale / T``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import write_text_atomic
from ..errors import ArmadaptError, InputError
from ..prediction import Prediction
from .belief import BeliefTracker, TransitionModel
from .goals import Arrival, Departure, GoalComponent, GoalTracker, IncrementalGMM
from .kalman import HandFilter
from .particles import propagate

FORMAT_NAME = "armadapt.human"
FORMAT_VERSION = 1


@dataclass
class PredictorParams:
    """Forecast parameters (SI units)."""

    hand_radius: float = 0.08  # m: a hand seen as a sphere around the wrist marker
    uncertainty_sigmas: float = 2.0  # radius adds this many position stds of the filter
    omega_scale: float = 5.0  # attractor stiffness * reach duration
    accel_std: float = 1.0  # m/s^2 per forecast step, particle process noise
    dwell_sigma: float = 0.35  # log-sd of dwell times
    default_dwell: float = 0.6  # s, before a goal's dwell time is known
    arrive_radius: float = 0.02  # m
    substeps: int = 5
    velocity_spread: float = 0.3  # m/s per sqrt(s): without goals, random-walk velocity
    moving_speed: float = 0.12  # m/s: faster than this, the hand counts as moving


class HumanPredictor:
    """Learns where the hand goes and forecasts where it will be (see the module docstring)."""

    def __init__(self, filter: HandFilter | None = None, goals: GoalTracker | None = None,
                 belief: BeliefTracker | None = None, transitions: TransitionModel | None = None,
                 params: PredictorParams | None = None, seed: int = 0):
        self.filter = filter or HandFilter()
        self.goal_tracker = goals or GoalTracker()
        self.belief_tracker = belief or BeliefTracker()
        self.transitions = transitions or TransitionModel()
        self.params = params or PredictorParams()
        self.rng = np.random.default_rng(seed)
        self.history: list[int] = []
        self.resting_goal: int | None = None  # id of the goal the hand rests at
        self._ids: list[int] = []
        self._last_t = -math.inf
        self._reach = _ReachTiming()
        self._left_at: tuple[float, np.ndarray] | None = None
        self.n_observations = 0
        self._refresh_goal_cache()

    # ------------------------------------------------------------- properties
    @property
    def goals(self) -> np.ndarray:
        """(K, 3) learned goal means; (0, 3) before any goal is learned."""
        return self.goal_tracker.gmm.means

    @property
    def goal_ids(self) -> list[int]:
        return list(self._ids)

    @property
    def moving(self) -> bool:
        return not self.goal_tracker.resting or self.filter.speed > self.params.moving_speed

    @property
    def belief(self) -> np.ndarray:
        """(K,) probability that goal k is where the hand is going (moving) or resting now."""
        if self.resting_goal is not None and not self.moving and self.resting_goal in self._ids:
            floor = self.belief_tracker.floor
            p = np.full(len(self._ids), floor)
            p[self._ids.index(self.resting_goal)] = 1.0
            return p / p.sum()
        return self.belief_tracker.belief

    @property
    def target_belief(self) -> np.ndarray:
        """(K,) belief over the goal of the current or next reach."""
        return self.belief_tracker.belief

    # ---------------------------------------------------------------- observe
    def observe(self, t: float, p) -> None:
        """Take one wrist sample: time ``t`` (s, strictly increasing) and position ``p``
        (3,) in m; any NaN in ``p`` means the marker was lost for this sample."""
        t = _check_time(t, self._last_t)
        p = _check_point(p)
        self._last_t = t
        self.n_observations += 1
        prev_time = self.filter.time
        if not self.filter.update(t, p) and not self.filter.initialized:
            return
        dt = t - prev_time if math.isfinite(prev_time) else 0.0
        event = self.goal_tracker.update(t, self.filter.position)
        if isinstance(event, Arrival):
            self._on_arrival(event)
        elif isinstance(event, Departure):
            self._on_departure(event)
        if self._ids and self.moving and 0.0 < dt < 0.5:
            pos, vel = self.filter.position, self.filter.velocity
            self.belief_tracker.update(self._goal_means, pos - vel * dt, pos, self.filter.speed, dt, self._spread)

    def _on_arrival(self, event: Arrival) -> None:
        gid = self._ids[event.goal] if event.goal is not None and event.goal < len(self._ids) else None
        self.resting_goal = gid
        if self._left_at is not None and gid is not None:
            t_left, p_left = self._left_at
            self._reach.add(float(np.linalg.norm(event.point - p_left)), event.t - t_left)
        if self._ids:
            self.belief_tracker.reset(self.transitions.prior(self._past_with(gid), self._ids))

    def _past_with(self, goal_id: int | None) -> list[int]:
        """The goal history as it will be once the hand leaves ``goal_id``."""
        if goal_id is None:
            return list(self.history)
        return (self.history + [goal_id])[-self.transitions.history:]

    def _on_departure(self, event: Departure) -> None:
        self._sync_goals()
        self._refresh_goal_cache()
        self.transitions.observe(self.history, event.goal_id)
        self.history = (self.history + [event.goal_id])[-self.transitions.history:]
        self.resting_goal = None
        self._left_at = (event.t, event.point)

    def _sync_goals(self) -> None:
        """Align the belief with the GMM after components were added or pruned."""
        new_ids = self.goal_tracker.gmm.ids
        if new_ids == self._ids:
            return
        for gone in set(self._ids) - set(new_ids):
            self.transitions.forget(gone)
            self.history = [g for g in self.history if g != gone]
        keep = [self._ids.index(i) if i in self._ids else None for i in new_ids]
        self._ids = list(new_ids)
        self.belief_tracker.resize(keep)

    def _refresh_goal_cache(self) -> None:
        """Goal means and spreads (RMS std of each component, >= 1 cm) for ``observe``."""
        comps = self.goal_tracker.gmm.components
        self._goal_means = self.goal_tracker.gmm.means
        self._spread = np.array([max(math.sqrt(np.trace(c.cov) / 3.0), 0.01) for c in comps])

    # ---------------------------------------------------------------- predict
    def predict(self, horizon: float = 1.0, dt: float = 0.05, n_particles: int = 50, rng=None) -> Prediction:
        """Forecast ``round(horizon / dt)`` steps of ``n_particles`` particles from the
        last observation (``t0``); see :class:`~armadapt.prediction.Prediction`."""
        if not (np.isfinite(horizon) and horizon > 0 and np.isfinite(dt) and dt > 0):
            raise InputError(f"horizon and dt must be positive, got horizon={horizon}, dt={dt}")
        if int(n_particles) != n_particles or n_particles < 1:
            raise InputError(f"n_particles must be a positive integer, got {n_particles!r}")
        if not self.filter.initialized:
            raise ArmadaptError("predict needs at least one observation of the hand")
        gen = self.rng if rng is None else np.random.default_rng(rng)
        n_steps = max(int(round(horizon / dt)), 1)
        m = int(n_particles)
        t0 = self._last_t
        times = t0 + dt * np.arange(1, n_steps + 1)
        p0, v0 = self.filter.position, self.filter.velocity
        # the estimate is at the filter's time; bring it to t0 when the marker was lost
        lag = t0 - self.filter.time
        p0 = p0 + v0 * lag
        radius = self.params.hand_radius + self.params.uncertainty_sigmas * self.filter.position_std
        if not self._ids:
            return Prediction(t0, times, self._free_particles(p0, v0, dt, n_steps, m, gen), radius)
        points = np.empty((n_steps, m, 3))
        self._goal_particles(p0, v0, dt, n_steps, m, gen, points)
        return Prediction(t0, times, points, radius)

    def _free_particles(self, p0, v0, dt, n_steps, m, gen) -> np.ndarray:
        """No goal yet: constant filtered velocity with a random walk in velocity."""
        kicks = gen.standard_normal((n_steps, m, 3)) * self.params.velocity_spread * math.sqrt(dt)
        vel = v0 + np.cumsum(kicks, axis=0)
        return p0 + np.cumsum(vel * dt, axis=0)

    def _goal_particles(self, p0, v0, dt, n_steps, m, gen, out) -> None:
        gmm = self.goal_tracker.gmm
        k = len(self._ids)
        goals = gmm.means
        chol = np.array([np.linalg.cholesky(c.cov) for c in gmm.components])
        dwell = np.array([c.dwell_mean if c.dwell_mean is not None else self.params.default_dwell
                          for c in gmm.components])
        next_cdf = np.empty((k, k))
        for i, gid in enumerate(self._ids):
            next_cdf[i] = np.cumsum(self.transitions.prior(self._past_with(gid), self._ids))
        next_cdf[:, -1] = 1.0
        n_legs = 4
        start_mode = np.zeros(m, dtype=np.int64)
        start_goal = np.empty(m, dtype=np.int64)
        start_remaining = np.zeros(m)
        resting = self.resting_goal in self._ids and not self.moving
        if resting:
            g = self._ids.index(self.resting_goal)
            start_mode[:] = 1
            start_goal[:] = g
            elapsed = self._last_t - (self.goal_tracker.stay_start or self._last_t)
            start_remaining[:] = self._residual_dwell(dwell[g], elapsed, m, gen)
        else:
            start_goal[:] = np.minimum(np.searchsorted(np.cumsum(self.belief_tracker.belief), gen.random(m)), k - 1)
        distance = np.linalg.norm(goals[start_goal] - p0, axis=1).mean() if not resting else 0.3
        omega = self.params.omega_scale / self._reach.duration(distance)
        propagate(
            p0, v0, goals, chol, next_cdf, dwell, self.params.dwell_sigma, omega, self.params.accel_std, dt,
            n_steps, self.params.substeps, self.params.arrive_radius, start_mode, start_goal, start_remaining,
            gen.standard_normal((m, n_steps, 3)), gen.random((m, n_legs)), gen.standard_normal((m, n_legs, 3)),
            gen.standard_normal((m, n_legs)), out,
        )

    def _residual_dwell(self, mean: float, elapsed: float, m: int, gen) -> np.ndarray:
        """Remaining dwell times given ``elapsed`` s already spent (log-normal, conditioned).

        A stay that has outlasted its usual length has no sharp end (the person may be
        waiting for something): the longer it has lasted, the longer it may still last,
        ``Exp(0.2 s + 0.5 (elapsed - mean))``."""
        s = self.params.dwell_sigma
        total = mean * np.exp(s * gen.standard_normal(4 * m) - 0.5 * s * s)
        left = total[total > elapsed][:m] - elapsed
        if len(left) < m:
            scale = 0.2 + 0.5 * max(elapsed - mean, 0.0)
            left = np.concatenate([left, gen.exponential(scale, m - len(left))])
        return left

    # ------------------------------------------------------------------- I/O
    def to_dict(self) -> dict:
        gmm = self.goal_tracker.gmm
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "goals": [{"id": c.id, "mean": c.mean.tolist(), "cov": c.cov.tolist(), "support": c.support,
                       "born": c.born, "dwell_total": c.dwell_total, "dwell_count": c.dwell_count}
                      for c in gmm.components],
            "gmm": {"n_points": gmm.n_points, "next_id": gmm._next_id, "init_std": gmm.init_std,
                    "min_std": gmm.min_std, "new_threshold": gmm.new_threshold, "min_support": gmm.min_support,
                    "lifetime": gmm.lifetime},
            "transitions": self.transitions.to_dict(),
            "history": list(self.history),
            "reach_timing": self._reach.to_dict(),
            "filter": self.filter.state_dict(),
        }

    def save(self, path) -> Path:
        """Write the learned model (goals, dwell times, transitions, reach timing) as JSON."""
        return write_text_atomic(path, json.dumps(self.to_dict(), indent=1), "human model")

    @classmethod
    def load(cls, path, **kwargs) -> HumanPredictor:
        """A predictor warm-started from a saved model."""
        path = Path(path)
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ArmadaptError(f"{path}: cannot read human model ({exc.strerror or exc})") from None
        except json.JSONDecodeError as exc:
            raise ArmadaptError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
        try:
            return cls.from_dict(doc, **kwargs)
        except (KeyError, TypeError, ValueError) as exc:
            raise ArmadaptError(f"{path}: broken human model ({type(exc).__name__}: {exc})") from None

    @classmethod
    def from_dict(cls, doc: dict, **kwargs) -> HumanPredictor:
        if doc.get("format") != FORMAT_NAME or doc.get("version") != FORMAT_VERSION:
            raise ValueError(f"not an {FORMAT_NAME} version {FORMAT_VERSION} document")
        g = doc["gmm"]
        gmm = IncrementalGMM(g["init_std"], g["min_std"], g["new_threshold"], g["min_support"], g["lifetime"])
        gmm.n_points, gmm._next_id = int(g["n_points"]), int(g["next_id"])
        for c in doc["goals"]:
            cov = np.array(c["cov"], dtype=float)
            np.linalg.cholesky(cov)  # raises for a broken covariance
            gmm.components.append(GoalComponent(int(c["id"]), np.array(c["mean"], dtype=float), cov,
                                                float(c["support"]), int(c["born"]), float(c["dwell_total"]),
                                                int(c["dwell_count"])))
        pred = cls(filter=HandFilter(**doc["filter"]), goals=GoalTracker(gmm=gmm),
                   transitions=TransitionModel.from_dict(doc["transitions"]), **kwargs)
        pred.history = [int(h) for h in doc["history"]]
        pred._reach = _ReachTiming.from_dict(doc["reach_timing"])
        pred._sync_goals()
        pred._refresh_goal_cache()
        pred.belief_tracker.reset(pred.transitions.prior(pred.history, pred._ids))
        return pred


class _ReachTiming:
    """``T = a + b * distance`` by recursive least squares with a weak prior."""

    def __init__(self, a: float = 0.6, b: float = 1.0, strength: float = 2.0):
        self.info = np.eye(2) * strength  # information matrix of (a, b)
        self.vec = self.info @ np.array([a, b])
        self.n = 0

    def add(self, distance: float, duration: float) -> None:
        if not (0.05 < distance < 2.0 and 0.1 < duration < 5.0):
            return
        x = np.array([1.0, distance])
        self.info += np.outer(x, x)
        self.vec += x * duration
        self.n += 1

    @property
    def coefficients(self) -> np.ndarray:
        return np.linalg.solve(self.info, self.vec)

    def duration(self, distance: float) -> float:
        a, b = self.coefficients
        return float(max(a + b * distance, 0.2))

    def to_dict(self) -> dict:
        return {"info": self.info.tolist(), "vec": self.vec.tolist(), "n": self.n}

    @classmethod
    def from_dict(cls, doc: dict) -> _ReachTiming:
        out = cls()
        out.info = np.array(doc["info"], dtype=float)
        out.vec = np.array(doc["vec"], dtype=float)
        out.n = int(doc["n"])
        return out


def _check_time(t, last: float) -> float:
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise InputError(f"observation time must be a number, got {t!r}") from None
    if not math.isfinite(t):
        raise InputError(f"observation time must be finite, got {t}")
    if t <= last:
        raise InputError(f"observation time {t} s is not after the previous one ({last} s): time must increase")
    return t


def _check_point(p) -> np.ndarray:
    arr = np.asarray(p, dtype=float)
    if arr.shape != (3,):
        raise InputError(f"hand position must have shape (3,), got {arr.shape}")
    return arr
