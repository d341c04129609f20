"""A family of simulated people, and how well the predictor does on each.

The default person moves like the predictor expects (minimum jerk, a gentle bend, the
marker on the wrist joint, short dropouts, waits for the robot). The others break one
assumption each, as people do:

- ``asymmetric``: peak speed early and a slow landing (reach profile ``s(tau^0.7)``),
  quicker on short reaches and slower per metre than the default (0.45 + 1.35 d s);
- ``curved``: paths bent up to three times as much, with an S-shaped second harmonic
  (through off-chord via points);
- ``offset_marker``: the marker sits 4 cm off the wrist joint (on the back of the hand);
- ``occluded``: the marker is lost 10 % of the time in bursts of about 25 samples;
- ``hesitant``: a third of the reaches stop part-way for about 0.35 s;
- ``impatient``: never waits for the robot;
- ``evasive``: pulls the hand back toward the body when the robot is in the way.

:func:`score` learns one person over robot-free task cycles and scores the forecast on
the next minute of the task, as the paper's evaluation does (goal error, intention by
40 % of each reach, 0.5 s coverage, energy score).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import InputError
from .human import PAPER_TASK, HumanParams, SimulatedHuman

PERSON_TYPES = {
    "default": {},
    "asymmetric": {"speed_skew": 0.7, "reach_base": 0.45, "reach_per_metre": 1.35, "reach_sigma": 0.2},
    "curved": {"curvature": (0.1, 0.45), "wiggle": 0.12},
    "offset_marker": {"marker_offset": (0.02, -0.03, 0.02)},
    "occluded": {"dropout": 0.10, "dropout_burst": 25.0},
    "hesitant": {"hesitation": 0.33},
    "impatient": {"reaction": "ignore"},
    "evasive": {"reaction": "evade"},
}
GOALS = {"B": [0.88, 0.02, 0.08], "C": [0.80, 0.48, 0.10], "D": [0.70, -0.25, 0.10], "E": [0.62, 0.28, 0.10]}


def person_params(kind: str, base: HumanParams | None = None) -> HumanParams:
    """``base`` (default: the default person) changed into person type ``kind``."""
    if kind not in PERSON_TYPES:
        raise InputError(f"person type must be one of {', '.join(PERSON_TYPES)}, got {kind!r}")
    return replace(base or HumanParams(), **PERSON_TYPES[kind])


def robot_at_e(goal: str, t: float) -> bool:
    """A stand-in robot that occupies box E for 2.5 s of every 8 s (for people who react)."""
    return not (goal == "E" and (t % 8.0) < 2.5)


def score(kind: str, seed: int = 0, learn_cycles: int = 10, duration: float = 60.0, horizon: float = 0.5,
          predictor_params=None) -> dict:
    """Learn person ``kind`` for ``learn_cycles`` task cycles, then over ``duration`` s:
    ``goal_error`` (m, the worst true goal's distance to its learned one), ``intention``
    (share of reaches whose goal is the most likely one from 40 % of the reach on),
    ``coverage`` (share of ``horizon`` s forecasts with a particle's hand sphere around
    the true marker) and ``energy`` (m, the energy score of those forecasts)."""
    from ..human.predictor import HumanPredictor

    params = person_params(kind, HumanParams(dwell={"B": 1.5}))
    human = SimulatedHuman(GOALS, PAPER_TASK, params, rng=seed, may_reach=robot_at_e)
    pred = HumanPredictor(seed=seed, params=predictor_params)
    while human.cycles_done < learn_cycles:
        _feed(pred, human, 1.0)
    learned = pred.goals.copy()
    t_start = human.next_sample_time
    record, forecasts, last = [], [], [-1.0]

    def each(t):
        belief = pred.target_belief if pred.moving else pred.belief
        record.append((t, pred.goals[int(np.argmax(belief))].copy() if len(pred.goals) else np.full(3, np.nan)))
        if t - last[0] >= 0.1:
            last[0] = t
            p = pred.predict(horizon=horizon, dt=0.05, n_particles=50)
            forecasts.append((p, human.marker(p.times[-1])))

    _feed(pred, human, duration, each)
    true = np.array(list(GOALS.values()))
    goal_error = np.inf
    if len(learned):
        goal_error = float(np.linalg.norm(learned[:, None] - true[None], axis=2).min(axis=0).max())
    covered = [np.min(np.linalg.norm(p.hand[-1] - y, axis=1)) <= p.radius for p, y in forecasts]
    energy = [_energy(p.hand[-1], y) for p, y in forecasts]
    return {"person": kind, "goals": int(len(learned)), "goal_error": goal_error,
            "intention": _intention(human, record, t_start), "coverage": float(np.mean(covered)),
            "energy": float(np.mean(energy))}


def _feed(pred, human, duration, each=None) -> None:
    t, obs = human.stream(duration)
    for ti, o in zip(t, obs, strict=True):
        pred.observe(ti, o)
        if each is not None:
            each(ti)


def _energy(x, y) -> float:
    return float(np.mean(np.linalg.norm(x - y, axis=1)) - 0.5 * np.mean(np.linalg.norm(x[:, None] - x[None], axis=2)))


def _intention(human, record, t_start) -> float:
    times = np.array([r[0] for r in record])
    names = np.array([min(GOALS, key=lambda k: np.linalg.norm(np.array(GOALS[k]) - g)) if np.all(np.isfinite(g))
                      else "" for _, g in record])
    ok = []
    for reach in human.reaches():
        if reach.partial or reach.t0 < t_start + 0.5 or reach.t1 > times[-1]:
            continue
        inside = (times >= reach.t0) & (times <= reach.t1)
        if not inside.any():
            continue
        wrong = np.flatnonzero(names[inside] != reach.goal)
        tt = times[inside]
        settled = tt[0] if not len(wrong) else (tt[wrong[-1] + 1] if wrong[-1] + 1 < len(tt) else np.inf)
        ok.append((settled - reach.t0) / (reach.t1 - reach.t0) <= 0.4)
    return float(np.mean(ok)) if ok else float("nan")
