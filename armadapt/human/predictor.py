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
from typing import Any

import numpy as np

from .. import checks
from .._io import parse_json, read_text, write_text_atomic
from ..errors import ArmadaptError, InputError
from ..prediction import Prediction
from . import schema
from .arm import ArmModel
from .belief import BeliefTracker, TransitionModel
from .calibration import ForecastCalibration
from .forecast import ForecastState, forecast
from .goals import Arrival, Departure, GoalComponent, GoalTracker, IncrementalGMM
from .kalman import HandFilter

MARKER_STALE = 0.5  # s: an elbow or shoulder marker older than this is not used
SHOULDER_SMOOTHING = 0.3  # share of a new shoulder sample in its low-pass filter
TRACKED_SWIVEL_STD = 0.08  # rad: how far the swivel may drift over a forecast once measured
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
                 params: PredictorParams | None = None, seed: int = 0, *, arm: ArmModel | None = None,
                 shoulder=None):
        seed = checks.integer(seed, "seed", low=0, high=2**63 - 1, owner="HumanPredictor")
        self.filter = filter or HandFilter()
        self.arm = arm if arm is not None else ArmModel()
        if not isinstance(self.arm, ArmModel):
            raise InputError(f"arm must be an armadapt ArmModel, got {type(arm).__name__}")
        self.seat_shoulder = None if shoulder is None else _check_marker(shoulder, "shoulder")
        if self.seat_shoulder is not None and not np.all(np.isfinite(self.seat_shoulder)):
            raise InputError(f"the seated shoulder must be finite, got {shoulder!r}")
        self._shoulder_seen: tuple[float, np.ndarray] | None = None  # (time, filtered shoulder marker)
        self._swivel_seen: tuple[float, float] | None = None  # (time, swivel measured from the elbow marker)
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
        self.calibration = ForecastCalibration(seed=seed)
        self._left_at: tuple[float, np.ndarray] | None = None
        self.n_observations = 0
        self._refresh_goal_cache()

    # ------------------------------------------------------------- properties
    @property
    def goals(self) -> np.ndarray:
        """(K, 3) learned goal means; (0, 3) before any goal is learned."""
        return self.goal_tracker.gmm.means

    @property
    def last_time(self) -> float:
        """Time of the last observation (s; -inf before any)."""
        return self._last_t

    def update_from(self, other: HumanPredictor) -> None:
        """Take over everything ``other`` has learned and its filter state (how a threaded
        adapter brings its caller's predictor up to date from its worker's copy)."""
        if not isinstance(other, HumanPredictor):
            raise InputError(f"update_from needs a HumanPredictor, got {type(other).__name__}")
        self.__dict__.update(other.__dict__)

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
    def observe(self, t: float, p, *, elbow=None, shoulder=None) -> None:
        """Take one wrist sample: time ``t`` (s, strictly increasing) and position ``p``
        (3,) in m; any NaN in ``p`` means the marker was lost for this sample. ``elbow``
        and ``shoulder`` (3,) are the same arm's other markers where they are tracked
        (None: not tracked or no new sample; NaN: lost)."""
        t = _check_time(t, self._last_t)
        p = _check_point(p)
        elbow = None if elbow is None else _check_marker(elbow, "elbow")
        shoulder = None if shoulder is None else _check_marker(shoulder, "shoulder")
        self._last_t = t
        self._observe_arm(t, p, elbow, shoulder)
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
        self._calibrate(t, p)

    def _calibrate(self, t: float, p) -> None:
        """Score due probes against a seen hand; make a new probe when one is due and the
        predictor knows goals (:mod:`armadapt.human.calibration`)."""
        cal = self.calibration
        if np.all(np.isfinite(p)):
            cal.mature(t, self.filter.position)
        if self._ids and cal.due(t):
            cal.probe(t, self.forecast_state(calibrated=False), forecast)

    def observe_arm(self, t: float, wrist, elbow=None, shoulder=None) -> None:
        """Keep the shoulder marker (low-pass filtered) and the swivel the elbow marker
        shows, of the frame at time ``t`` (s, strictly increasing): part of
        :meth:`observe`; alone, what a control loop whose predictor learns elsewhere calls
        at every frame. It moves the predictor's clock on, by which a marker that stopped
        coming goes stale after ``MARKER_STALE`` s (None: no sample of that marker in this
        frame; NaN: lost)."""
        t = _check_time(t, self._last_t)
        if elbow is not None:
            elbow, wrist = _check_marker(elbow, "elbow"), _check_marker(wrist, "wrist")
        if shoulder is not None:
            shoulder = _check_marker(shoulder, "shoulder")
        self._last_t = t
        self._observe_arm(t, wrist, elbow, shoulder)

    def _observe_arm(self, t: float, wrist, elbow, shoulder) -> None:
        if shoulder is not None and np.all(np.isfinite(shoulder)):
            if self._shoulder_seen is None or t - self._shoulder_seen[0] > MARKER_STALE:
                self._shoulder_seen = (t, shoulder.copy())
            else:
                self._shoulder_seen = (t, self._shoulder_seen[1] + SHOULDER_SMOOTHING * (shoulder
                                                                                         - self._shoulder_seen[1]))
        base = self.shoulder_now(t)
        if elbow is not None and base is not None and np.all(np.isfinite(elbow)) and np.all(np.isfinite(wrist)):
            self._swivel_seen = (t, self.arm.swivel_of(self.arm.shoulder_for(base, wrist), elbow, wrist))

    def shoulder_now(self, t: float | None = None) -> np.ndarray | None:
        """The shoulder (3,): its marker if seen within ``MARKER_STALE`` s, else the seated
        one; None when neither is known (the forecast is then the hand alone)."""
        t = self._last_t if t is None else t
        if self._shoulder_seen is not None and t - self._shoulder_seen[0] <= MARKER_STALE:
            return self._shoulder_seen[1]
        return self.seat_shoulder

    def arm_now(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
        """(shoulder, elbow, wrist, elbow error in m) of the filtered arm now, or None
        without a shoulder. The elbow uses the swivel its marker showed (if recent)."""
        shoulder = self.shoulder_now()
        if shoulder is None or not self.filter.initialized:
            return None
        wrist = self.filter.position
        swivel, error = self._swivel(self._last_t, shoulder, wrist)
        shoulder = self.arm.shoulder_for(shoulder, wrist)
        return shoulder, self.arm.elbow(shoulder, wrist, swivel), wrist, error

    def spheres_now(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The filtered arm now as sphere centres (P, 3) and radii (P,) (the hand's radius
        0: a point), in one compiled call (:meth:`ArmModel.spheres_one`): what
        :meth:`arm_now` gives, chained and covered; None without a shoulder."""
        shoulder = self.shoulder_now()
        if shoulder is None or not self.filter.initialized:
            return None
        swivel, std = self._swivel_spread(self._last_t)
        return self.arm.spheres_one(shoulder, self.filter.position, swivel, std)

    def _swivel(self, t: float, shoulder, wrist) -> tuple[float, float]:
        """(swivel in rad, elbow error in m): measured if the elbow was seen lately, else
        the model's natural swivel with its spread."""
        swivel, std = self._swivel_spread(t)
        return swivel, self.arm.elbow_error(shoulder, wrist, std)

    def _swivel_spread(self, t: float) -> tuple[float, float]:
        """(swivel, its spread) in rad: measured if the elbow was seen lately (spread
        ``TRACKED_SWIVEL_STD``), else the model's natural swivel and spread."""
        if self._swivel_seen is not None and t - self._swivel_seen[0] <= MARKER_STALE:
            return self._swivel_seen[1], TRACKED_SWIVEL_STD
        return self.arm.swivel, self.arm.swivel_std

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
        # recomputed on the next forecast (goals change only on a departure)
        self._forecast_goals: tuple[np.ndarray, ...] | None = None

    def _goal_snapshot(self) -> tuple:
        """(goals, Cholesky factors, mean dwells, next-goal CDFs) for the forecast; they
        change only when the hand leaves a goal, so they are computed once per change."""
        if self._forecast_goals is None:
            gmm, par = self.goal_tracker.gmm, self.params
            chol = np.array([np.linalg.cholesky(c.cov) for c in gmm.components])
            dwell = np.array([c.dwell_mean if c.dwell_mean is not None else par.default_dwell
                              for c in gmm.components])
            next_cdf = np.empty((len(self._ids), len(self._ids)))
            for i, gid in enumerate(self._ids):
                next_cdf[i] = np.cumsum(self.transitions.prior(self._past_with(gid), self._ids))
            next_cdf[:, -1] = 1.0
            goals = gmm.means
            for a in (goals, chol, dwell, next_cdf):
                a.flags.writeable = False  # shared by every snapshot until the next change
            self._forecast_goals = (goals, chol, dwell, next_cdf)
        return self._forecast_goals

    # ---------------------------------------------------------------- predict
    def predict(self, horizon: float = 1.0, dt: float = 0.05, n_particles: int = 50, rng=None) -> Prediction:
        """Forecast ``round(horizon / dt)`` steps of ``n_particles`` particles from the
        last observation (``t0``); see :class:`~armadapt.prediction.Prediction`."""
        check_forecast_options(horizon, dt, n_particles)
        gen = self.rng if rng is None else np.random.default_rng(rng)
        return forecast(self.forecast_state(), horizon, dt, int(n_particles), gen)

    def forecast_state(self, calibrated: bool = True) -> ForecastState:
        """What a forecast needs, now (see :mod:`armadapt.human.forecast`); the hand's
        radius includes the learned calibration margin unless ``calibrated`` is False."""
        if not self.filter.initialized:
            raise ArmadaptError("predict needs at least one observation of the hand")
        t0 = self._last_t
        p0, v0 = self.filter.position, self.filter.velocity
        p0 = p0 + v0 * (t0 - self.filter.time)  # the estimate is at the filter's time; bring it to t0
        radius = self.params.hand_radius + self.params.uncertainty_sigmas * self.filter.position_std
        if calibrated:
            radius += self.calibration.margin
        par = self.params
        common: dict[str, Any] = dict(omega=0.0, accel_std=par.accel_std, dwell_sigma=par.dwell_sigma,
                                      velocity_spread=par.velocity_spread, arrive_radius=par.arrive_radius,
                                      substeps=par.substeps)
        shoulder = self.shoulder_now(t0)
        if shoulder is not None:
            swivel, error = self._swivel(t0, shoulder, p0)
            common.update(arm=self.arm, shoulder=np.array(shoulder), swivel=swivel, elbow_error=error)
        if not self._ids:
            empty = np.zeros((0, 3))
            return ForecastState(t0, p0, v0, radius, empty, np.zeros((0, 3, 3)), np.zeros(0), np.zeros((0, 0)),
                                 np.zeros(0), None, 0.0, **common)
        goals, chol, dwell, next_cdf = self._goal_snapshot()
        resting, elapsed = None, 0.0
        if self.resting_goal in self._ids and not self.moving:
            resting = self._ids.index(self.resting_goal)
            elapsed = t0 - (self.goal_tracker.stay_start or t0)
            distance = 0.3
        else:
            distance = float(np.linalg.norm(goals - p0, axis=1) @ self.belief_tracker.belief)
        common["omega"] = par.omega_scale / self._reach.duration(distance)
        return ForecastState(t0, p0, v0, radius, goals, chol, dwell, next_cdf, self.belief_tracker.belief.copy(),
                             resting, elapsed, **common)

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
            "arm": self.arm.to_dict(),
            "shoulder": None if self.seat_shoulder is None else self.seat_shoulder.tolist(),
            "history": list(self.history),
            "reach_timing": self._reach.to_dict(),
            "filter": self.filter.state_dict(),
            "calibration": self.calibration.to_dict(),
        }

    def save(self, path) -> Path:
        """Write the learned model (goals, dwell times, transitions, reach timing) as JSON."""
        return write_text_atomic(path, json.dumps(self.to_dict(), indent=1), "human model")

    @classmethod
    def load(cls, path, **kwargs) -> HumanPredictor:
        """A predictor warm-started from a saved model."""
        path = Path(path)
        doc = parse_json(read_text(path, ArmadaptError, "human model"), path, ArmadaptError)
        if not isinstance(doc, dict):
            raise ArmadaptError(f"{path}: a human model is a JSON object, got {type(doc).__name__}")
        try:
            return cls.from_dict(doc, **kwargs)
        except InputError as exc:
            raise ArmadaptError(f"{path}: {exc}") from None
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise ArmadaptError(f"{path}: broken human model ({type(exc).__name__}: {exc})") from None

    @classmethod
    def from_dict(cls, doc: dict, **kwargs) -> HumanPredictor:
        if doc.get("format") != FORMAT_NAME or doc.get("version") != FORMAT_VERSION:
            raise ValueError(f"not an {FORMAT_NAME} version {FORMAT_VERSION} document")
        found = schema.problems(doc)
        if found:
            raise InputError(f"human model: {found}")
        g = doc["gmm"]
        gmm = IncrementalGMM(g["init_std"], g["min_std"], g["new_threshold"], g["min_support"], g["lifetime"])
        gmm.n_points, gmm._next_id = int(g["n_points"]), int(g["next_id"])
        for c in doc["goals"]:
            cov = np.array(c["cov"], dtype=float)
            np.linalg.cholesky(cov)  # raises for a broken covariance
            gmm.components.append(GoalComponent(int(c["id"]), np.array(c["mean"], dtype=float), cov,
                                                float(c["support"]), int(c["born"]), float(c["dwell_total"]),
                                                int(c["dwell_count"])))
        kwargs.setdefault("arm", ArmModel.from_dict(doc["arm"]) if "arm" in doc else None)
        kwargs.setdefault("shoulder", doc.get("shoulder"))  # models saved before the arm have neither
        pred = cls(filter=HandFilter(**doc["filter"]), goals=GoalTracker(gmm=gmm),
                   transitions=TransitionModel.from_dict(doc["transitions"]), **kwargs)
        pred.history = [int(h) for h in doc["history"]]
        pred._reach = _ReachTiming.from_dict(doc["reach_timing"])
        if "calibration" in doc:  # models saved before the calibration start without one
            pred.calibration = ForecastCalibration.from_dict(doc["calibration"], kwargs.get("seed", 0))
        pred._sync_goals()
        pred._refresh_goal_cache()
        pred.belief_tracker.reset(pred.transitions.prior(pred.history, pred._ids))
        return pred


class _ReachTiming:
    """``T = a + b * distance`` by recursive least squares with a weak prior (worth two
    reaches: 0.8 s + 0.8 s/m, about the 0.7-1.1 s seated reaches of 0.3-0.4 m take; it
    is replaced by what the person does within a few reaches, never set from the
    simulator, whose people use 0.45-0.55 s + 1.0-1.35 s/m)."""

    def __init__(self, a: float = 0.8, b: float = 0.8, strength: float = 2.0):
        self.info = np.eye(2) * strength  # information matrix of (a, b)
        self.vec = self.info @ np.array([a, b])
        self.n = 0
        self._solved: np.ndarray | None = None

    def add(self, distance: float, duration: float) -> None:
        if not (0.05 < distance < 2.0 and 0.1 < duration < 5.0):
            return
        x = np.array([1.0, distance])
        self.info += np.outer(x, x)
        self.vec += x * duration
        self.n += 1
        self._solved = None

    @property
    def coefficients(self) -> np.ndarray:
        """(a, b) solving ``info (a, b) = vec`` (cached until the next reach is added)."""
        if self._solved is None:
            self._solved = np.linalg.solve(self.info, self.vec)
        return self._solved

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
        out._solved = None
        return out


def check_forecast_options(horizon, dt, n_particles) -> None:
    """Forecast options are positive: a horizon and a step (s) and a whole number of particles."""
    if not (np.isfinite(horizon) and horizon > 0 and np.isfinite(dt) and dt > 0):
        raise InputError(f"horizon and dt must be positive, got horizon={horizon}, dt={dt}")
    if int(n_particles) != n_particles or n_particles < 1:
        raise InputError(f"n_particles must be a positive integer, got {n_particles!r}")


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


def _check_marker(p, name: str) -> np.ndarray:
    arr = np.asarray(p, dtype=float)
    if arr.shape != (3,):
        raise InputError(f"{name} position must have shape (3,), got {arr.shape}")
    return arr


def _check_point(p) -> np.ndarray:
    arr = np.asarray(p, dtype=float)
    if arr.shape != (3,):
        raise InputError(f"hand position must have shape (3,), got {arr.shape}")
    return arr
