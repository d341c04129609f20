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
