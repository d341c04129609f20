"""Clearance section: capsule and mesh pair distances, trajectory queries, Coal peer."""

from __future__ import annotations

import coal
import numpy as np

from ..robot import Robot, capsule_shape
from .harness import Section, fmt_time, measure


def trajectory_and_spheres(robot: Robot, n_conf: int = 30, n_spheres: int = 50, seed: int = 0):
    """A smooth 30-configuration trajectory and, per configuration, 50 spheres of a
    particle cloud that crosses the arm (half of them within 0.3 m of its tool)."""
    rng = np.random.default_rng(seed)
    start = robot.home
    goal = np.clip(robot.home + rng.uniform(-0.8, 0.8, robot.nq), robot.lower, robot.upper)
    s = np.linspace(0.0, 1.0, n_conf)[:, None]
    q = start + (goal - start) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    tool = robot.tool_position(q)
    centres = tool[:, None, :] + rng.normal(0.0, 0.25, (n_conf, n_spheres, 3))
    return q, centres, 0.08


def run(quick: bool = False) -> Section:
    sec = Section("Clearance (armadapt.clearance, panda)")
    robot = Robot.load("panda")
    mesh = robot.with_collision("mesh")
    q, centres, radius = trajectory_and_spheres(robot)
    n_pairs = q.shape[0] * len(robot.body_names) * centres.shape[1]
    n_prims = q.shape[0] * len(robot.capsules) * centres.shape[1]
    reps = 50 if quick else 2000
    t_caps = measure(lambda: robot.clearance_batch(q, centres, radius), repeats=reps)
    rate = n_pairs / t_caps.median
    sec.add("capsule body-sphere distances per second (30 conf x 11 bodies x 50 spheres, no Jacobian)",
            f"{rate / 1e6:.1f} M/s ({n_prims / t_caps.median / 1e6:.1f} M capsule-sphere/s)", ">= 5 M/s",
            rate >= 5e6)
    t_mesh = measure(lambda: mesh.clearance_batch(q[:3], centres[:3], radius), repeats=3 if quick else 10, warmup=1)
    mesh_rate = 3 * len(mesh.body_names) * centres.shape[1] / t_mesh.median
    sec.add("mesh (Coal BVH) body-sphere distances per second", f"{mesh_rate / 1e3:.1f} k/s")
    t_jac = measure(lambda: robot.clearance_batch(q, centres, radius, jacobian=True, activation=0.3), repeats=reps)
    sec.add_timing("30 conf x 11 bodies x 50 spheres, Jacobians of active pairs (activation 0.3 m)", t_jac,
                   target=2e-3)
    active = robot.clearance_batch(q, centres, radius, jacobian=True, activation=0.3).active.mean()
    sec.notes.append(f"{100 * active:.0f} % of the body-sphere pairs were within the activation distance")
    t_full = measure(lambda: robot.clearance_batch(q, centres, radius, jacobian=True), repeats=reps)
    sec.add_timing("same query, every pair with its Jacobian", t_full)
    per_pair = _coal_pair_by_pair(robot, q[:5], centres[:5], radius, quick)
    ours_per_pair = t_caps.median / n_prims
    ratio = per_pair / ours_per_pair
    sec.add("coal.distance capsule-sphere pair by pair from Python", f"{fmt_time(per_pair)} per pair")
    sec.add("speed-up of the compiled kernel over pair-by-pair Coal", f"{ratio:.0f}x", ">= 10x", ratio >= 10)
    return sec


def _coal_pair_by_pair(robot: Robot, q, centres, radius, quick: bool) -> float:
    """Seconds per capsule-sphere pair when each pair is one coal.distance call."""
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    req.enable_signed_distance = True
    sphere = coal.Sphere(radius)
    poses = []
    for qk in q:
        a, b = robot.capsule_clearance.world_segments(qk)
        poses.append([capsule_shape(a[p], b[p], c.radius) for p, c in enumerate(robot.capsules)])
    tfs = [[coal.Transform3s(np.eye(3), c) for c in cs] for cs in centres]

    def loop():
        for k in range(len(q)):
            for shape, tf in poses[k]:
                for tf_s in tfs[k]:
                    res.clear()
                    coal.distance(shape, tf, sphere, tf_s, req, res)

    timing = measure(loop, repeats=2 if quick else 5, warmup=1)
    return timing.median / (len(q) * len(robot.capsules) * centres.shape[1])
