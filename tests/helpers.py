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
    """Particle positions (M, 3) at time ``t``, linearly between forecast steps."""
    times, pts = prediction.times, prediction.points
    if t <= times[0]:
        return pts[0]
    if t >= times[-1]:
        return pts[-1]
    s = int(np.searchsorted(times, t)) - 1
    a = (t - times[s]) / (times[s + 1] - times[s])
    return (1 - a) * pts[s] + a * pts[s + 1]


def dense_clearance(robot, promp, weights, phase, phase_rate, prediction, n=300):
    """Smallest distance of ``robot`` (its own collision model) to the forecast hand
    along the plan, at ``n`` phases from ``phase`` to 1 within the forecast horizon,
    the hand placed where the forecast has it at the time the arm gets there."""
    z = np.linspace(phase, 1.0, n)
    t = prediction.t0 + (z - phase) / phase_rate
    keep = t <= prediction.times[-1]
    q = promp.trajectory(weights, z[keep])
    centres = np.array([hand_at(prediction, tt) for tt in t[keep]])
    clr = robot.clearance_batch(q, centres, prediction.radius, activation=0.3)
    return clr.per_configuration()
