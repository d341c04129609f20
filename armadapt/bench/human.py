"""Human section: observe over a recorded stream, predict 50 particles x 20 steps."""

from __future__ import annotations

import time

import numpy as np
from filterpy.kalman import KalmanFilter

from ..human.predictor import HumanPredictor
from ..sim.human import PAPER_TASK, HumanParams, SimulatedHuman
from .harness import Section, Timing, measure

GOALS = {"B": [0.88, 0.02, 0.08], "C": [0.80, 0.48, 0.10], "D": [0.70, -0.25, 0.10], "E": [0.62, 0.28, 0.10]}


def run(quick: bool = False) -> Section:
    sec = Section("Human prediction (armadapt.human)")
    human = SimulatedHuman(GOALS, PAPER_TASK, HumanParams(dwell={"B": 1.5}), rng=0)
    times, obs = human.stream(20.0 if quick else 120.0)
    pred = HumanPredictor()
    samples = np.empty(len(times))
    for k, (t, o) in enumerate(zip(times, obs, strict=True)):
        start = time.perf_counter()
        pred.observe(t, o)
        samples[k] = time.perf_counter() - start
    sec.add_timing(f"observe over a recorded {times[-1]:.0f} s stream (learning as it goes, "
                   f"{len(pred.goals)} goals at the end)", Timing(samples), target=150e-6)
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    z = np.zeros((3, 1))
    sec.add_timing("for reference: filterpy KalmanFilter.update alone", measure(lambda: kf.update(z),
                   repeats=500 if quick else 5000))
    sec.add_timing("predict: 50 particles x 20 steps (1 s at 50 ms)",
                   measure(lambda: pred.predict(1.0, 0.05, 50), repeats=100 if quick else 2000), target=1e-3)
    _whole_arm(sec, quick)
    _people(sec, quick)
    return sec


def _people(sec: Section, quick: bool) -> None:
    """Every simulated person type: learn 10 robot-free cycles, score the next minute
    (:func:`armadapt.sim.people.score`), averaged over seeds."""
    from ..sim.people import PERSON_TYPES, score

    seeds = (0,) if quick else (0, 1, 2, 3, 4)
    for kind in PERSON_TYPES:
        rows = [score(kind, seed=s) for s in seeds]
        coverage = [r["coverage"] for r in rows]
        sec.add(f"person '{kind}' ({len(seeds)} seeds): goal error, intention by 40 % of the reach, "
                "0.5 s coverage (worst seed), energy score",
                f"{100 * np.mean([r['goal_error'] for r in rows]):.1f} cm, "
                f"{100 * np.nanmean([r['intention'] for r in rows]):.0f} %, "
                f"{100 * np.mean(coverage):.1f} % ({100 * min(coverage):.1f} %), "
                f"{100 * np.mean([r['energy'] for r in rows]):.1f} cm", "coverage >= 90 % every seed",
                min(coverage) >= 0.9)


def _whole_arm(sec: Section, quick: bool) -> None:
    """Wrist, elbow and shoulder markers of a simulated person with an arm."""
    params = HumanParams(dwell={"B": 1.5}, shoulder=(1.25, 0.18, 0.30))
    human = SimulatedHuman(GOALS, PAPER_TASK, params, rng=0)
    times = human.sample_times(20.0 if quick else 120.0)
    frames = [human.observe_arm(t) for t in times]
    pred = HumanPredictor(shoulder=params.shoulder)
    samples = np.empty(len(times))
    for k, (t, (wrist, elbow, shoulder)) in enumerate(zip(times, frames, strict=True)):
        start = time.perf_counter()
        pred.observe(t, wrist, elbow=elbow, shoulder=shoulder)
        samples[k] = time.perf_counter() - start
    sec.add_timing(f"observe with wrist, elbow and shoulder markers ({times[-1]:.0f} s stream)", Timing(samples),
                   target=200e-6)
    parts = pred.predict(1.0, 0.05, 50).n_parts
    sec.add_timing(f"predict, whole arm: 50 particles x 20 steps x {parts} spheres",
                   measure(lambda: pred.predict(1.0, 0.05, 50), repeats=100 if quick else 2000), target=1.5e-3)
