"""Spatial section: generated obstacle cases on four arms, and replans along an executing
motion while a hand reaches across it."""

from __future__ import annotations

import gc
import time

import numpy as np

from ..adapt.qp import StepQP
from ..adapt.reference import solve_slsqp
from ..adapt.spatial import SpatialDeformer
from ..robot import Robot
from .crossing import crossing_prediction, crossing_scenes, load_motion
from .harness import Section, Timing, fmt_time
from .obstacles import DENSE, case_suite

REPLAN_PERIOD = 0.05  # s
URDF_ONLY = ("ur10", "package://example-robot-data/robots/ur_description/urdf/ur10_robot.urdf")


def replans(deformer, promp, scenes, rng):
    """Run each scene: replan every 50 ms along the motion, executing what comes back.
    A scene is a hand path, or a (hand path, shoulder) pair for the whole arm.

    Returns per replan: (solve time, status, iterations, min clearance, problem inputs).
    """
    rate = 1.0 / promp.duration
    out = []
    for scene in scenes:
        path, shoulder = scene if isinstance(scene, tuple) else (scene, None)
        weights, t = promp.mu_w.copy(), 0.0
        deformer.previous = None
        while t * rate < 1.0:
            pred = crossing_prediction(t, path, rng, shoulder=shoulder)
            d = deformer.solve(t * rate, weights, pred, rate)
            out.append((d.solve_time, d.status, d.iterations, d.min_clearance, (t * rate, weights, pred, rate)))
            weights = np.array(d.weights)  # the best plan found is the plan executed
            t += REPLAN_PERIOD
    return out


def _quiet(fn):
    enabled = gc.isenabled()
    gc.disable()
    try:
        return fn()
    finally:
        if enabled:
            gc.enable()


def arms() -> dict:
    """The three shipped arms and one loaded from its URDF alone: {name: (robot, mesh robot)}."""
    out = {}
    for name in ("panda", "ur5", "xarm7"):
        robot = Robot.load(name)
        out[name] = (robot, robot.with_collision("mesh"))
    robot = Robot.from_urdf(URDF_ONLY[1], name=URDF_ONLY[0])
    out[URDF_ONLY[0]] = (robot, robot.with_collision("mesh"))
    return out


def _obstacle_suite(sec: Section, quick: bool) -> None:
    robots = arms()
    start = time.perf_counter()
    tally: dict = {}
    cases = case_suite(robots, 12 if quick else 120, seed=0, tally=tally)
    build = time.perf_counter() - start
    results = []
    for case in cases:
        robot, mesh = robots[case.arm]
        deformer = SpatialDeformer(robot, case.promp)
        rate = 1.0 / case.promp.duration
        deformer.solve(case.phase, case.promp.mu_w, case.prediction, rate)  # warm-up (kernels, caches)
        deformer.previous = None
        d = _quiet(lambda: deformer.solve(case.phase, case.promp.mu_w, case.prediction, rate))
        z = np.linspace(case.phase, 1.0, DENSE)
        centres, radii = case.prediction.spheres(0)
        true = mesh.clearance_batch(case.promp.trajectory(d.weights, z), centres, radii, activation=0.5).min
        results.append((case.arm, d.status == "deformed" and true >= deformer.margin - 1e-3, d.solve_time, d.status))
    cleared = sum(r[1] for r in results)
    share = cleared / max(len(results), 1)
    per_arm = ", ".join(f"{arm} {sum(r[1] for r in results if r[0] == arm)}/{sum(r[0] == arm for r in results)}"
                        for arm in robots)
    sec.add(f"generated obstacle cases (4 arms, every link that a detour can move; built and verified in "
            f"{build:.0f} s)", f"{len(results)} cases: {per_arm}")
    sec.add("cleared in the default 10 ms budget (status deformed, mesh model >= margin at "
            f"{DENSE} phases)", f"{cleared}/{len(results)} ({100 * share:.0f} %)", ">= 95 %", share >= 0.95)
    sec.add_timing("solve time of those cases", Timing(np.array([r[2] for r in results])))
    failed = [r[3] for r in results if not r[1]]
    if failed:
        sec.notes.append("cases not cleared end with status: " + ", ".join(
            f"{s} {failed.count(s)}" for s in sorted(set(failed))))
    turned_down = sorted(tally.items(), key=lambda kv: -kv[1])[:4]
    sec.notes.append("the generator turned down candidates because: " + "; ".join(f"{k} ({v})" for k, v in turned_down))


def run(quick: bool = False) -> Section:
    sec = Section("Spatial deformation (armadapt.adapt.spatial)")
    _obstacle_suite(sec, quick)
    robot, promp = load_motion()
    deformer = SpatialDeformer(robot, promp)
    scenes = crossing_scenes(promp, robot, 1 if quick else 4, seed=0)
    replans(deformer, promp, scenes[:1], np.random.default_rng(1))  # warm-up (compiled kernels, caches)
    results = _quiet(lambda: replans(deformer, promp, scenes, np.random.default_rng(0)))
    times = Timing(np.array([r[0] for r in results]))
    statuses = {s: sum(1 for r in results if r[1] == s) for s in ("clear", "deformed", "budget", "infeasible")}
    sec.add("panda, F->E motion, replans every 50 ms while a hand (50 particles x 20 steps) reaches across it",
            f"{len(results)} replans: " + ", ".join(f"{k} {v}" for k, v in statuses.items()))
    sec.add_timing("solve time (all replans)", times, target=8e-3, stat="p99")
    worked = [r for r in results if r[1] != "clear"]
    if worked:
        timing = Timing(np.array([r[0] for r in worked]))
        sec.add_timing("solve time (replans that had to deform or return)", timing, target=2e-3)
        sec.add("  their p99", fmt_time(timing.p99), "p99 < 8 ms", timing.p99 < 8e-3)
        sec.add("SQP iterations when deforming", f"median {np.median([r[2] for r in worked]):.0f}, "
                f"max {max(r[2] for r in worked)}")
    _slsqp(sec, deformer, worked, quick)
    _engines(sec, deformer, worked[:20])
    _free_end(sec, robot, promp, scenes)
    _whole_arm(sec, deformer, robot, promp, quick)
    return sec


def _whole_arm(sec: Section, deformer, robot, promp, quick: bool) -> None:
    """The crossing replans with the person's whole arm forecast (7 spheres a particle:
    hand, three on the forearm, three on the upper arm, the elbow estimated), checked
    on the mesh model against the true (forecast) spheres."""
    scenes = crossing_scenes(promp, robot, 1 if quick else 4, seed=0, shoulders=True)
    replans(deformer, promp, scenes[:1], np.random.default_rng(1))
    results = _quiet(lambda: replans(deformer, promp, scenes, np.random.default_rng(0)))
    statuses = {s: sum(1 for r in results if r[1] == s) for s in ("clear", "deformed", "budget", "infeasible")}
    pred = results[0][4][2]
    sec.add(f"whole arm: the same crossings, {pred.n_particles} particles x {pred.n_steps} steps x {pred.n_parts} "
            "spheres (hand, forearm, upper arm)", f"{len(results)} replans: " +
            ", ".join(f"{k} {v}" for k, v in statuses.items()))
    worked = [r for r in results if r[1] != "clear"]
    if worked:
        timing = Timing(np.array([r[0] for r in worked]))
        sec.add_timing("whole arm: solve time (replans that had to deform or return)", timing, target=3e-3)
        sec.add("  their p99", fmt_time(timing.p99), "p99 < 10 ms", timing.p99 < 10e-3)


def _slsqp(sec: Section, deformer, worked, quick: bool) -> None:
    """The same problems, solved by SciPy SLSQP from the executed plan."""
    deforming = [r for r in worked if r[1] != "clear" and r[2] > 0]
    pick = deforming[:: max(1, len(deforming) // (3 if quick else 10))][: 3 if quick else 10]
    ours_t, ref_t, ours_c, ref_c = [], [], [], []
    for r in pick:
        phase, weights, pred, rate = r[4]
        ref = solve_slsqp(deformer.problem(phase, weights, pred, rate), outer=2, maxiter=150)
        ours_t.append(r[0])
        ref_t.append(ref.solve_time)
        ours_c.append(r[3])
        ref_c.append(ref.min_clearance)
    if not pick:
        return
    ratio = float(np.median(ref_t) / np.median(ours_t))
    sec.add(f"SciPy SLSQP on {len(pick)} of those problems", f"median {fmt_time(float(np.median(ref_t)))}")
    sec.add("speed-up over SLSQP", f"{ratio:.0f}x", ">= 20x", ratio >= 20)
    better = int(np.sum(np.array(ours_c) >= np.minimum(np.array(ref_c), deformer.margin) - 1e-3))
    sec.add("clearance ours vs SLSQP (min over the plan, m)",
            f"ours median {np.median(ours_c):.3f}, SLSQP median {np.median(ref_c):.3f}; ours >= min(SLSQP, margin) "
            f"- 1 mm in {better}/{len(pick)}", "equal or better", better == len(pick))


def _engines(sec: Section, deformer, worked) -> None:
    """The QPs of real replans solved by DAQP (the default) and by ProxSuite's ProxQP."""
    captured = []
    solve = deformer.qp.solve

    def capture(grad, rows, trust, active, tau_max):
        captured.append((grad, rows, trust, active, tau_max))
        return solve(grad, rows, trust, active, tau_max)

    deformer.qp.solve = capture
    try:
        for r in worked:
            deformer.previous = None
            deformer.solve(*r[4])
    finally:
        deformer.qp.solve = solve
    if not captured:
        return
    times, gaps = {}, []
    for engine in ("daqp", "proxqp"):
        qp = StepQP(deformer.qp.h_scaled, deformer.qp.scale, engine=engine)
        samples, steps = [], []
        for args in captured:
            t0 = time.perf_counter()
            steps.append(qp.solve(*args))
            samples.append(time.perf_counter() - t0)
        times[engine] = (Timing(np.array(samples)), steps)
    for a, b in zip(times["daqp"][1], times["proxqp"][1], strict=True):
        if a is not None and b is not None:
            gaps.append(float(np.abs(a.dw - b.dw).max()))
    daqp, prox = times["daqp"][0], times["proxqp"][0]
    sec.add_timing(f"one SQP step's QP with DAQP ({len(captured)} QPs of those replans)", daqp)
    sec.add_timing("the same QPs with ProxSuite ProxQP (dense, warm-started)", prox)
    sec.add("DAQP speed-up over ProxQP; largest step difference", f"{prox.median / daqp.median:.0f}x; "
            f"{max(gaps, default=0.0):.1e} rad")


def _free_end(sec: Section, robot, promp, scenes) -> None:
    """The same replans with the paper's free end (no goal kept)."""
    deformer = SpatialDeformer(robot, promp, goal_tolerance=None)
    replans(deformer, promp, scenes[:1], np.random.default_rng(1))
    results = _quiet(lambda: replans(deformer, promp, scenes, np.random.default_rng(0)))
    statuses = {s: sum(1 for r in results if r[1] == s) for s in ("clear", "deformed", "budget", "infeasible")}
    sec.add_timing("free end (goal_tolerance=None): solve time (all replans; " +
                   ", ".join(f"{k} {v}" for k, v in statuses.items()) + ")", Timing(np.array([r[0] for r in results])))
