"""Test helpers shared by several test modules."""

from __future__ import annotations

import numpy as np

import armadapt as aa


def smooth_demos(n_demos=10, n_samples=200, n_joints=3, seed=0):
    """Demos whose weights are known: q = Psi w + small noise, on a 7-RBF basis."""
    rng = np.random.default_rng(seed)
    basis = aa.RBFBasis.uniform(7)
    names = [f"j{i}" for i in range(n_joints)]
    demos = []
    for _ in range(n_demos):
        t = np.sort(rng.uniform(0, 1, n_samples))
        t = np.concatenate([[0.0], t, [1.0]]) * rng.uniform(2, 4)
        w = rng.standard_normal((n_joints, 7))
        q = (basis((t - t[0]) / (t[-1] - t[0])) @ w.T) + 1e-4 * rng.standard_normal((len(t), n_joints))
        demos.append(aa.Demo(t, q, names))
    return demos


def hand_at(prediction, t):
    """Every sphere of every particle (M * P, 3) at time ``t``, linearly between forecast
    steps (the hand alone for a hand-only forecast)."""
    times, pts = prediction.times, prediction.points
    if t <= times[0]:
        return pts[0].reshape(-1, 3)
    if t >= times[-1]:
        return pts[-1].reshape(-1, 3)
    s = int(np.searchsorted(times, t)) - 1
    a = (t - times[s]) / (times[s + 1] - times[s])
    return ((1 - a) * pts[s] + a * pts[s + 1]).reshape(-1, 3)


def dense_clearance(robot, promp, weights, phase, phase_rate, prediction, n=300):
    """Smallest distance of ``robot`` (its own collision model) to the forecast hand
    along the plan, at ``n`` phases from ``phase`` to 1 within the forecast horizon,
    the hand placed where the forecast has it at the time the arm gets there."""
    z = np.linspace(phase, 1.0, n)
    t = prediction.t0 + (z - phase) / phase_rate
    keep = t <= prediction.times[-1]
    q = promp.trajectory(weights, z[keep])
    centres = np.array([hand_at(prediction, tt) for tt in t[keep]])
    clr = robot.clearance_batch(q, centres, np.tile(prediction.radii, prediction.n_particles), activation=0.3)
    return clr.per_configuration()


def synthetic_run(robot, n=60, dt=0.01, replan_every=5, unseen=(20, 24), dwell_from=50, seed=0):
    """A short, fully known run of the shipped pick_place scene: the first motion's mean
    at phases 0..0.8, then dwelling; a hand moving in from the person's side (unseen on
    steps ``unseen``); a replan every ``replan_every`` steps with random particles."""
    from armadapt.scene import Scene
    from armadapt.sim.run import FORMAT_NAME, FORMAT_VERSION, Run

    rng = np.random.default_rng(seed)
    scene = Scene.load("pick_place")
    files = [scene.motion_files[name] for name in scene.sequence]
    motion = aa.ProMP.load(files[0])
    t = dt * (1 + np.arange(n))
    phase = np.minimum(np.linspace(0.0, 0.8 * n / dwell_from, n), 0.8)
    q = motion.mean(phase)
    hand = np.linspace([1.0, 0.1, 0.35], [0.55, 0.25, 0.2], n)
    hand[unseen[0]:unseen[1]] = np.nan
    separation = np.full(n, np.nan)
    ok = np.all(np.isfinite(hand), axis=1)
    separation[ok] = robot.capsule_clearance.evaluate(q[ok], hand[ok][:, None], 0.06).distance.min(axis=(1, 2))
    status = np.where(np.arange(n) >= dwell_from, 1, 0).astype(np.int16)
    replan_t = t[:dwell_from:replan_every]
    points = (hand[np.searchsorted(t, replan_t)][:, None, None, :] + 0.03 * rng.standard_normal(
        (len(replan_t), 6, 5, 3))).astype(np.float32)
    arrays = {
        "t": t, "q": q, "qd": np.gradient(q, dt, axis=0), "phase": phase, "motion": np.zeros(n, np.int16),
        "status": status, "hand": hand, "hand_obs": hand, "separation": separation,
        "replan_t": replan_t, "prediction_points": points,
        "plan_weights": np.tile(motion.mu_w, (len(replan_t), 1)), "plan_motion": np.zeros(len(replan_t), np.int16),
        "goals": np.array([[0.62, 0.28, 0.1], [0.88, 0.02, 0.08]]),
    }
    header = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "scene": str(scene.path), "scene_name": "pick_place",
              "mode": "spatial", "seed": seed, "robot": "panda", "motion_files": [str(f) for f in files],
              "margin": 0.1, "hand_radius": 0.06, "status_names": ["executing", "dwell"],
              "metrics": {"min_separation": float(np.nanmin(separation)), "time_in_margin": 0.0, "contacts": 0,
                          "robot_motions": 1}}
    return Run(header, arrays)
