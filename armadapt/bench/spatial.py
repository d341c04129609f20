"""Spatial section: replans along an executing motion while a hand reaches across it."""

from __future__ import annotations

import gc

import numpy as np

from ..adapt.reference import solve_slsqp
from ..adapt.spatial import SpatialDeformer
from .crossing import crossing_prediction, crossing_scenes, load_motion
from .harness import Section, Timing, fmt_time

REPLAN_PERIOD = 0.05  # s


def replans(deformer, promp, scenes, rng):
    """Run each scene: replan every 50 ms along the motion, executing what comes back.

    Returns per replan: (solve time, status, iterations, min clearance, problem inputs).
    """
    rate = 1.0 / promp.duration
    out = []
    for path in scenes:
        weights, t = promp.mu_w.copy(), 0.0
        while t * rate < 1.0:
            pred = crossing_prediction(t, path, rng)
            d = deformer.solve(t * rate, weights, pred, rate)
            out.append((d.solve_time, d.status, d.iterations, d.min_clearance, (t * rate, weights, pred, rate)))
            weights = np.array(d.weights)  # the best plan found is the plan executed
            t += REPLAN_PERIOD
    return out


def run(quick: bool = False) -> Section:
    sec = Section("Spatial deformation (armadapt.adapt.spatial, panda capsules)")
    robot, promp = load_motion()
    deformer = SpatialDeformer(robot, promp)
    scenes = crossing_scenes(promp, robot, 1 if quick else 4, seed=0)
    rng = np.random.default_rng(0)
    replans(deformer, promp, scenes[:1], np.random.default_rng(1))  # warm-up (compiled kernels, caches)
    enabled = gc.isenabled()
    gc.disable()
    try:
        results = replans(deformer, promp, scenes, rng)
    finally:
        if enabled:
            gc.enable()
    times = Timing(np.array([r[0] for r in results]))
    statuses = {s: sum(1 for r in results if r[1] == s) for s in ("clear", "deformed", "budget", "infeasible")}
    sec.add("replans along the F->E motion, 50 particles x 20 steps reaching across it", f"{len(results)} "
            f"replans: " + ", ".join(f"{k} {v}" for k, v in statuses.items()))
    sec.add_timing("solve time (all replans)", times, target=5e-3)
    sec.add("solve time p99", fmt_time(times.p99), "p99 < 15 ms", times.p99 < 15e-3)
    worked = [r for r in results if r[1] != "clear"]
    if worked:
        sec.add_timing("solve time (replans that had to deform)", Timing(np.array([r[0] for r in worked])))
        sec.add("SQP iterations when deforming", f"median {np.median([r[2] for r in worked]):.0f}, "
                f"max {max(r[2] for r in worked)}")
    # the same problems, solved by SciPy SLSQP
    pick = worked[:: max(1, len(worked) // (3 if quick else 10))][: 3 if quick else 10]
    ours_t, ref_t, ours_c, ref_c = [], [], [], []
    for r in pick:
        phase, weights, pred, rate = r[4]
        prob = deformer.problem(phase, weights, pred, rate)
        ref = solve_slsqp(prob, outer=2, maxiter=150)
        ours_t.append(r[0])
        ref_t.append(ref.solve_time)
        ours_c.append(r[3])
        ref_c.append(ref.min_clearance)
    if pick:
        ratio = float(np.median(ref_t) / np.median(ours_t))
        sec.add(f"SciPy SLSQP on {len(pick)} of those problems", f"median {fmt_time(float(np.median(ref_t)))}")
        sec.add("speed-up over SLSQP", f"{ratio:.0f}x", ">= 20x", ratio >= 20)
        better = int(np.sum(np.array(ours_c) >= np.array(ref_c) - 1e-3))
        sec.add("clearance ours vs SLSQP (min over the plan, m)",
                f"ours median {np.median(ours_c):.3f}, SLSQP median {np.median(ref_c):.3f}; ours >= SLSQP - 1 mm "
                f"in {better}/{len(pick)}", "equal or better", better == len(pick))
    _pinned(sec, robot, promp, scenes)
    return sec


def _pinned(sec: Section, robot, promp, scenes) -> None:
    """The same replans with the end of the motion held within 0.01 rad of its goal."""
    deformer = SpatialDeformer(robot, promp, goal_tolerance=0.01)
    replans(deformer, promp, scenes[:1], np.random.default_rng(1))
    enabled = gc.isenabled()
    gc.disable()
    try:
        results = replans(deformer, promp, scenes, np.random.default_rng(0))
    finally:
        if enabled:
            gc.enable()
    statuses = {s: sum(1 for r in results if r[1] == s) for s in ("clear", "deformed", "budget", "infeasible")}
    sec.add_timing("with goal_tolerance 0.01 rad: solve time (all replans; " +
                   ", ".join(f"{k} {v}" for k, v in statuses.items()) + ")", Timing(np.array([r[0] for r in results])))
