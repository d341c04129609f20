"""The hand forecast as a pure function of a small snapshot of the predictor.

:meth:`HumanPredictor.forecast_state` copies what a forecast needs (the filtered hand,
the learned goals, their dwell times, the belief and the transition model as a matrix)
into a :class:`ForecastState` of a few hundred numbers; :func:`forecast` turns it into a
:class:`~armadapt.prediction.Prediction`. ``HumanPredictor.predict`` is the two in one
call; the adapter sends the snapshot to its replanning worker instead, so that the
particle forecast runs there, off the control loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..prediction import Prediction
from .arm import ArmModel
from .particles import propagate

N_LEGS = 4  # goals a particle may visit within one forecast


@dataclass(frozen=True, eq=False)
class ForecastState:
    """A predictor at one instant, as the forecast needs it (SI units).

    ``t0``: time of the last observation; ``p0``/``v0``: the filtered hand brought to
    ``t0``; ``radius``: hand size plus the filter's uncertainty. With ``goals`` (K, 3)
    learned: their Cholesky factors ``chol`` (K, 3, 3), mean dwells ``dwell`` (K,), the
    cumulative next-goal distribution from each goal ``next_cdf`` (K, K), the belief
    ``belief`` (K,) over the goal of the current reach, and, when the hand rests at a
    goal, its index ``resting`` and the time ``elapsed`` it has rested there. With an
    ``arm`` and a ``shoulder`` the forecast carries the forearm and upper arm too.
    """

    t0: float
    p0: np.ndarray
    v0: np.ndarray
    radius: float
    goals: np.ndarray
    chol: np.ndarray
    dwell: np.ndarray
    next_cdf: np.ndarray
    belief: np.ndarray
    resting: int | None
    elapsed: float
    omega: float  # 1/s, the particles' attractor stiffness
    accel_std: float
    dwell_sigma: float
    velocity_spread: float
    arrive_radius: float
    substeps: int
    arm: ArmModel | None = None  # with a shoulder: the forecast carries the whole arm
    shoulder: np.ndarray | None = None  # m, where the shoulder is (marker or seat)
    swivel: float = 0.0  # rad, the elbow's swivel (measured or natural)
    elbow_error: float = 0.0  # m, how far the elbow may be off (widens the arm's spheres)


def forecast(state: ForecastState, horizon: float, dt: float, n_particles: int, gen) -> Prediction:
    """``round(horizon / dt)`` steps of ``n_particles`` particles from ``state``."""
    n_steps = max(int(round(horizon / dt)), 1)
    times = state.t0 + dt * np.arange(1, n_steps + 1)
    if not len(state.goals):
        return _with_arm(state, times, _free(state, dt, n_steps, n_particles, gen))
    m, k = int(n_particles), len(state.goals)
    start_mode = np.zeros(m, dtype=np.int64)
    start_goal = np.empty(m, dtype=np.int64)
    start_remaining = np.zeros(m)
    if state.resting is not None:
        start_mode[:] = 1
        start_goal[:] = state.resting
        start_remaining[:] = residual_dwell(state.dwell[state.resting], state.elapsed, state.dwell_sigma, m, gen)
    else:
        start_goal[:] = np.minimum(np.searchsorted(np.cumsum(state.belief), gen.random(m)), k - 1)
    points = np.empty((n_steps, m, 3))
    propagate(
        state.p0, state.v0, state.goals, state.chol, state.next_cdf, state.dwell, state.dwell_sigma, state.omega,
        state.accel_std, dt, n_steps, state.substeps, state.arrive_radius, start_mode, start_goal, start_remaining,
        gen.standard_normal((m, n_steps, 3)), gen.random((m, N_LEGS)), gen.standard_normal((m, N_LEGS, 3)),
        gen.standard_normal((m, N_LEGS)), points,
    )
    return _with_arm(state, times, points)


def _with_arm(state: ForecastState, times, hands) -> Prediction:
    """The hands (S, M, 3) as they are, or with each particle's forearm and upper arm
    from the arm model, the shoulder leaning after a hand out of reach."""
    if state.arm is None or state.shoulder is None:
        return Prediction(state.t0, times, hands, state.radius)
    arm = state.arm
    shoulders = arm.shoulder_for(state.shoulder, hands)
    chain = arm.chain(shoulders, arm.elbow(shoulders, hands, state.swivel), hands)
    return Prediction(state.t0, times, chain, arm.radii(state.radius, state.elbow_error), arm.parts)


def _free(state: ForecastState, dt: float, n_steps: int, m: int, gen) -> np.ndarray:
    """No goal yet: constant filtered velocity with a random walk in velocity."""
    kicks = gen.standard_normal((n_steps, m, 3)) * state.velocity_spread * math.sqrt(dt)
    vel = state.v0 + np.cumsum(kicks, axis=0)
    return state.p0 + np.cumsum(vel * dt, axis=0)


def residual_dwell(mean: float, elapsed: float, sigma: float, m: int, gen) -> np.ndarray:
    """Remaining dwell times given ``elapsed`` s already spent (log-normal, conditioned).

    A stay that has outlasted its usual length has no sharp end (the person may be
    waiting for something): the longer it has lasted, the longer it may still last,
    ``Exp(0.2 s + 0.5 (elapsed - mean))``."""
    total = mean * np.exp(sigma * gen.standard_normal(4 * m) - 0.5 * sigma * sigma)
    left = total[total > elapsed][:m] - elapsed
    if len(left) < m:
        scale = 0.2 + 0.5 * max(elapsed - mean, 0.0)
        left = np.concatenate([left, gen.exponential(scale, m - len(left))])
    return left
