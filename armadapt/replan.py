"""One replan, as a pure request -> result: the work the control loop hands off.

The control loop (:class:`~armadapt.Adapter`) sends a :class:`ReplanRequest` (immutable
snapshots: the plan being executed, where the arm will be at the hand-over, and the
predictor's :class:`~armadapt.human.forecast.ForecastState`); a :class:`Replanner`
forecasts the person, deforms the plan (:class:`~armadapt.SpatialDeformer`) and/or
plans the phase rate (:class:`~armadapt.TemporalScaler`), and answers with a
:class:`ReplanResult` for that hand-over. The replanner runs in a worker process
(:mod:`armadapt.worker`) or, for simulation and tests, inline.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from .adapt.spatial import SpatialDeformer
from .adapt.temporal import RateSchedule, TemporalScaler
from .human.forecast import ForecastState, forecast
from .obstacle import ObstacleSet
from .prediction import Prediction

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class ReplanRequest:
    """Plan for the hand-over at ``time`` (s), when the arm will be at ``phase`` of motion
    ``motion`` moving at ``rate`` (1/s). ``epoch`` counts motion starts (a new one resets
    the rate planning). ``weights``: the plan being executed; ``goal``: where the motion
    must end (rad)."""

    id: int
    epoch: int
    motion: int
    phase: float
    rate: float
    time: float
    nominal: float
    weights: np.ndarray
    goal: np.ndarray
    forecast: ForecastState | None  # None: the worker makes it from its own predictor
    horizon: float
    forecast_dt: float
    n_particles: int
    observed: int = -1  # with forecast None: the marker samples (counted from the start) to forecast from


@dataclass(frozen=True, eq=False)
class ReplanResult:
    """The answer to request ``request_id``: new ``weights`` (None: keep the plan) with the
    deformer's ``status`` and ``min_clearance`` (m), the rate ``schedule`` (None without
    temporal scaling), the ``prediction`` it was planned against, the seconds it took, and
    whether the plan is the taught motion from here (``taught``; False: a deformation is in
    force, also when the deformer kept it unchanged, status "clear")."""

    request_id: int
    motion: int
    weights: np.ndarray | None
    status: str | None
    min_clearance: float
    schedule: RateSchedule | None
    prediction: Prediction | None
    seconds: float
    taught: bool = True


class Replanner:
    """Deformers and scalers of every motion of a task, one replan at a time."""

    def __init__(self, robot, motions, dwells, mode: str, margin: float, deformer_options=None,
                 scaler_options=None, seed: int = 0, obstacles=(), obstacle_margin: float = 0.02):
        spatial = mode in ("spatial", "hybrid")
        temporal = mode in ("temporal", "hybrid")
        cell = ObstacleSet(obstacles)
        # each motion's end is kept clear for the dwell that follows it (a grasp or a release)
        self.deformers = [SpatialDeformer(robot, p, margin=margin, hold=d, obstacles=cell,
                                          obstacle_margin=obstacle_margin, **(deformer_options or {}))
                          for p, d in zip(motions, dwells, strict=True)] if spatial else None
        self.scalers = [TemporalScaler(robot, p, margin=margin, hold=d, obstacles=cell,
                                       obstacle_margin=obstacle_margin, **(scaler_options or {}))
                        for p, d in zip(motions, dwells, strict=True)] if temporal else None
        self.rng = np.random.default_rng(seed)
        self._epoch = -1

    def warm_up(self) -> None:
        """Replans of the first motion against a person far away and one on its path,
        then forget them: the compiled kernels (forecast, link clearance, obstacles,
        self-collision, rows, starts, the scaler's check) are compiled or loaded before
        the first real request instead of during it. Leaves no state: the deformer's
        previous plan and the scaler's profile are reset."""
        far = Prediction.static([1e3, 1e3, 1e3], 0.05, 0.0, 1.0)
        _warm_forecast()
        if self.deformers is not None:
            deformer = self.deformers[0]
            promp, clock = deformer.promp, deformer.clock
            near = Prediction.static(deformer.robot.tool_position(promp.mean([0.5])[0]), 0.05, 0.0, promp.duration)
            deformer.clock = "modelled"  # the same work however long the compiling takes
            try:
                for person in (far, near):  # a clear plan, then one to deform (rows, QP, starts)
                    deformer.solve(0.0, promp.mu_w, person, 1.0 / promp.duration)
                    deformer.previous = None
            finally:
                deformer.clock = clock
        if self.scalers is not None:
            scaler = self.scalers[0]
            promp = scaler.promp
            near = Prediction.static(scaler.robot.tool_position(promp.mean([0.5])[0]), 0.05, 0.0, promp.duration)
            for person in (far, near):
                scaler.update(0.0, promp.mu_w, person)
                scaler.reset()

    def run(self, req: ReplanRequest) -> ReplanResult:
        start = time.perf_counter()
        pred = forecast(req.forecast, req.horizon, req.forecast_dt, req.n_particles, self.rng)
        weights, status, clearance, schedule, taught = None, None, float("nan"), None, True
        plan = req.weights
        if self.deformers is not None:
            d = self.deformers[req.motion].solve(req.phase, req.weights, pred, req.nominal, goal=req.goal)
            weights, status, clearance, taught = np.array(d.weights), d.status, d.min_clearance, d.taught
            plan = weights
        if self.scalers is not None:
            scaler = self.scalers[req.motion]
            if req.epoch != self._epoch:  # a new motion: plan its rate from scratch
                scaler.reset(req.phase, req.rate, req.time)
            scaler.sync(req.phase, req.rate, req.time)
            scaler.update(req.phase, plan, pred)
            schedule = scaler.schedule()
        self._epoch = req.epoch
        log.debug("replan %d: motion %d at phase %.3f: %s (%.2f ms)", req.id, req.motion, req.phase,
                  status or "scaled", 1e3 * (time.perf_counter() - start))
        return ReplanResult(req.id, req.motion, weights, status, clearance, schedule, pred,
                            time.perf_counter() - start, taught)


def _warm_forecast() -> None:
    """Small forecasts of a person seen once (no goals yet), of one with two learned
    goals and of one whose shoulder (and elbow) markers are seen, thrown away: loads the
    compiled kernels of each (filter, belief, particles, the arm's chain; numba compiles
    each argument type, and a person without goals passes other arrays)."""
    from .human.predictor import HumanPredictor

    newcomer = HumanPredictor()
    newcomer.observe(0.0, np.array([0.5, 0.0, 0.2]))
    forecast(newcomer.forecast_state(), 0.5, 0.05, 4, np.random.default_rng(0))
    person = HumanPredictor()
    for k, point in enumerate(([0.5, 0.3, 0.2], [0.5, -0.3, 0.2], [0.5, 0.3, 0.2])):
        for j in range(40):  # rest at each goal, then move on
            person.observe(k * 2.0 + j * 0.01, np.asarray(point, dtype=float))
        for j in range(40):
            person.observe(k * 2.0 + 0.4 + j * 0.01, np.asarray(point, dtype=float) + [0.0, 0.0, 0.005 * j])
    forecast(person.forecast_state(), 0.5, 0.05, 4, np.random.default_rng(0))
    shoulder, elbow = np.array([0.9, 0.3, 0.6]), np.array([0.7, 0.2, 0.3])
    for markers in ({"shoulder": shoulder}, {"shoulder": shoulder, "elbow": elbow}):  # the whole arm seen
        seen = HumanPredictor()
        for j in range(3):
            seen.observe(j * 0.01, np.array([0.5, 0.0, 0.2 + 0.001 * j]), **markers)
        forecast(seen.forecast_state(), 0.5, 0.05, 4, np.random.default_rng(0))
