"""ProMP section: fitting against movement_primitives, evaluation, conditioning."""

from __future__ import annotations

import time

import numpy as np

from ..demos import Demo
from ..promp import ProMP
from .harness import Section, fmt_time, measure


def synthetic_demos(n_demos: int, n_samples: int, n_joints: int = 7, seed: int = 0) -> list[Demo]:
    """Smooth joint trajectories with demo-to-demo variability and 1 mrad noise."""
    rng = np.random.default_rng(seed)
    names = [f"joint{j + 1}" for j in range(n_joints)]
    demos = []
    for _ in range(n_demos):
        duration = rng.uniform(2.5, 3.5)
        t = np.linspace(0.0, duration, n_samples)
        z = t / duration
        amp = 0.5 + 0.1 * rng.standard_normal(n_joints)
        phase = 0.2 * rng.standard_normal(n_joints)
        q = amp * np.sin(np.pi * z[:, None] * (1 + 0.1 * np.arange(n_joints)) + phase)
        q += 0.2 * rng.standard_normal(n_joints) * z[:, None] + 1e-3 * rng.standard_normal(q.shape)
        demos.append(Demo(t, q, names, "synthetic"))
    return demos


def _reconstruction_rmse(trajectories: list[np.ndarray], demos: list[Demo]) -> float:
    err = np.concatenate([(traj - d.q).ravel() for traj, d in zip(trajectories, demos, strict=True)])
    return float(np.sqrt(np.mean(err * err)))


def _mean_rmse(mean: np.ndarray, demos: list[Demo]) -> float:
    target = np.mean([d.q for d in demos], axis=0)
    return float(np.sqrt(np.mean((mean - target) ** 2)))


def run(quick: bool = False) -> Section:
    sec = Section("ProMP (armadapt.promp)")
    demos = synthetic_demos(10, 300)
    z = demos[0].phase
    fit = measure(lambda: ProMP.fit(demos), repeats=5 if quick else 50)
    ours = ProMP.fit(demos)
    ours_recon = _reconstruction_rmse([ours.trajectory(w, d.phase) for w, d in zip(ours.demo_weights, demos,
                                                                                  strict=True)], demos)
    ours_mean = _mean_rmse(ours.mean(z), demos)
    sec.add_timing("fit 10 demos x 7 joints x 300 samples", fit)
    try:
        from movement_primitives.promp import ProMP as PeerProMP
    except ImportError:
        sec.notes.append("movement_primitives is not installed (pip install '.[bench]'): no peer comparison")
        peer = None
    else:
        peer = PeerProMP(n_dims=7, n_weights_per_dim=ours.n_basis)
        ts = np.array([d.phase.copy() for d in demos])
        ys = np.array([d.q for d in demos])
        runs = []
        for _ in range(1 if quick else 3):
            model = PeerProMP(n_dims=7, n_weights_per_dim=ours.n_basis)
            start = time.perf_counter()
            model.imitate(ts.copy(), ys)  # copies: it rescales the time array in place
            runs.append(time.perf_counter() - start)
            peer = model
        peer_time = float(np.median(runs))
        peer_recon = _reconstruction_rmse(
            [peer.trajectory_from_weights(d.phase.copy(), peer.weights(d.phase.copy(), d.q)) for d in demos], demos)
        peer_mean = _mean_rmse(peer.mean_trajectory(z.copy()), demos)
        ratio = peer_time / fit.median
        sec.add("movement_primitives EM imitate, same demos and basis", f"median {fmt_time(peer_time)} "
                f"(n={len(runs)})")
        sec.add("speed-up over movement_primitives", f"{ratio:.0f}x", ">= 20x", ratio >= 20)
        sec.add("demo reconstruction RMSE (ours / peer)", f"{ours_recon:.2e} / {peer_recon:.2e} rad",
                "ours <= peer", ours_recon <= peer_recon * (1 + 1e-9))
        sec.add("mean-trajectory RMSE vs demo average (ours / peer)", f"{ours_mean:.2e} / {peer_mean:.2e} rad")
    long_demos = synthetic_demos(10, 1000, seed=1)
    sec.add_timing("fit 10 demos x 7 joints x 1000 samples (armadapt alone)",
                   measure(lambda: ProMP.fit(long_demos), repeats=5 if quick else 30))
    phases = np.linspace(0.0, 1.0, 100)
    sec.add_timing("mean + cov at 100 phases (mean_cov)", measure(lambda: ours.mean_cov(phases),
                   repeats=200 if quick else 5000), target=1e-4)
    via = ours.mean(0.4)[0] + 0.05
    sec.add_timing("condition on one via point", measure(lambda: ours.condition(0.4, via),
                   repeats=200 if quick else 5000), target=2e-4)
    if peer is not None:
        sec.notes.append("movement_primitives' EM builds dense (D*T)^2 matrices per demo (7000 x 7000 doubles, "
                         "392 MB each, at 1000 samples x 7 joints), so only armadapt is timed at 1000 samples")
    return sec
