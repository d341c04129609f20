"""Temporal section: replanning the velocity profile, and evaluating it."""

from __future__ import annotations

import numpy as np

from ..adapt.temporal import TemporalScaler
from .crossing import crossing_prediction, crossing_scenes, load_motion
from .harness import Section, measure


def run(quick: bool = False) -> Section:
    sec = Section("Temporal scaling (armadapt.adapt.temporal, panda capsules)")
    robot, promp = load_motion()
    scaler = TemporalScaler(robot, promp)
    path = crossing_scenes(promp, robot, 1, seed=3)[0]
    rng = np.random.default_rng(0)
    rate = 1.0 / promp.duration
    # forecasts of a hand reaching across the path, at replan times along the motion
    cases = [(t * rate, crossing_prediction(t, path, rng)) for t in np.arange(0.0, promp.duration, 0.05)]
    index = [0]

    def update():
        phase, pred = cases[index[0] % len(cases)]
        index[0] += 1
        scaler.reset(phase=phase, time=pred.t0)
        scaler.update(phase, promp.mu_w, pred)

    timing = measure(update, repeats=len(cases) * (1 if quick else 5))
    sec.add_timing(f"update: 30-window check of the whole arm vs 50 particles x 20 steps ({len(cases)} "
                   "forecasts along the motion)", timing, target=2e-3)
    path, shoulder = crossing_scenes(promp, robot, 1, seed=3, shoulders=True)[0]
    arm_cases = [(t * rate, crossing_prediction(t, path, rng, shoulder=shoulder))
                 for t in np.arange(0.0, promp.duration, 0.05)]
    arm_index = [0]

    def update_arm():
        phase, pred = arm_cases[arm_index[0] % len(arm_cases)]
        arm_index[0] += 1
        scaler.reset(phase=phase, time=pred.t0)
        scaler.update(phase, promp.mu_w, pred)

    parts = arm_cases[0][1].n_parts
    sec.add_timing(f"update, whole arm: the same check vs 50 particles x 20 steps x {parts} spheres",
                   measure(update_arm, repeats=len(arm_cases) * (1 if quick else 5)), target=2e-3)
    scaler.reset(phase=0.2)
    scaler.update(0.2, promp.mu_w, cases[len(cases) // 2][1])
    sec.add_timing(f"phase_rate (profile: {scaler.status})", measure(lambda: scaler.phase_rate(0.3),
                   repeats=1000 if quick else 20000), target=5e-6)
    return sec
