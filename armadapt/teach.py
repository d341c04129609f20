"""The teaching tool: recorded joint trajectories in, a ProMP file (and a plot) out."""

from __future__ import annotations

import io
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._io import atomic_path, check_writable_target
from .demos import Demo, load_demos
from .promp import FitReport, ProMP

log = logging.getLogger(__name__)


MIXED_RATIO = 5.0  # two groups this many times farther apart than their own spread are two motions
MIXED_FLOOR = 0.05  # rad: a spread below this counts as this much


@dataclass(frozen=True)
class TeachResult:
    promp: ProMP
    report: FitReport
    demos: list[Demo]
    warnings: tuple[str, ...] = ()


def mixed_motions(demos: Sequence[Demo]) -> str | None:
    """A warning when the demonstrations look like two different motions, else None.

    Each demo is its (start, end) joint poses. Seeded by the first demo and the one
    farthest from it, every demo joins the nearer seed; when the two seeds are more than
    ``MIXED_RATIO`` times farther apart than the larger distance of a demo to its own
    seed (at least ``MIXED_FLOOR`` rad), the groups are different motions (e.g. F->E and
    E->F fitted into one ProMP)."""
    if len(demos) < 2:
        return None
    ends = np.array([np.concatenate([d.q[0], d.q[-1]]) for d in demos])
    far = int(np.argmax(np.linalg.norm(ends - ends[0], axis=1)))
    to_a, to_b = np.linalg.norm(ends - ends[0], axis=1), np.linalg.norm(ends - ends[far], axis=1)
    group = to_b < to_a
    spread = max(float(np.max(np.minimum(to_a, to_b))), MIXED_FLOOR)
    apart = float(to_a[far])
    if not group.any() or group.all() or apart <= MIXED_RATIO * spread:
        return None
    names = [d.source for d, g in zip(demos, group, strict=True) if g]
    return (f"the demonstrations look like two different motions: {len(names)} of {len(demos)} start or end "
            f"{apart:.2f} rad away from the others (spread within each {spread:.2f} rad), e.g. "
            f"{', '.join(names[:3])}; teach each motion into its own ProMP")


def teach(
    paths: Sequence[str | Path],
    robot,
    output: str | Path,
    n_basis: int = 7,
    ridge: float = 1e-6,
    plot: str | Path | None = None,
    topic: str | None = None,
) -> TeachResult:
    """Fit a ProMP to demonstration files and write it (and optionally a PNG plot).

    Every check runs before anything is written; both files are written to temporary
    files first and renamed only when both are complete, so a failure leaves the
    previous files (if any) as they were and no new half.
    """
    check_writable_target(output, "ProMP file")
    if plot is not None:
        check_writable_target(plot, "plot")
    demos = load_demos(paths, robot=robot, topic=topic)
    warnings = tuple(w for w in (mixed_motions(demos),) if w is not None)
    for w in warnings:
        log.warning(w)
    promp = ProMP.fit(demos, n_basis=n_basis, ridge=ridge)
    report = promp.fit_report(demos)
    log.info("fitted %d demonstrations of %d joints with %d basis functions", len(demos), promp.n_joints,
             promp.n_basis)
    png = render_fit_plot(promp, demos) if plot is not None else None
    with atomic_path(output, "ProMP file") as tmp_promp:
        tmp_promp.write_text(promp.dumps(), encoding="utf-8")
        if png is not None:
            with atomic_path(plot, "plot") as tmp_plot:
                tmp_plot.write_bytes(png)
    return TeachResult(promp, report, demos, warnings)


def format_report(result: TeachResult, output) -> str:
    """The short fit report printed by ``armadapt teach``."""
    r = result.report
    durations = [d.duration for d in result.demos]
    lines = [
        f"ProMP written to {output}",
        f"  demos used      : {r.n_demos} ({sum(len(d.t) for d in result.demos)} samples)",
        f"  duration        : {r.duration:.3f} s mean (min {min(durations):.3f}, max {max(durations):.3f})",
        f"  basis functions : {result.promp.n_basis} per joint, {result.promp.n_weights} weights",
        f"  {'joint':<22} {'RMSE [rad]':>11} {'inside 2 sigma':>15}",
    ]
    for name, rmse, inside in zip(result.promp.joint_names, r.rmse, r.inside_2sigma, strict=True):
        lines.append(f"  {name:<22} {rmse:>11.5f} {100 * inside:>14.1f}%")
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)


def render_fit_plot(promp: ProMP, demos: Sequence[Demo]) -> bytes:
    """PNG bytes: per joint, the demos, the mean and the 2-sigma band over the phase."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = promp.n_joints
    cols = 2 if d > 3 else 1
    rows = int(np.ceil(d / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 2.2 * rows), squeeze=False, sharex=True)
    z = np.linspace(0.0, 1.0, 200)
    mean, std = promp.mean(z), promp.std(z, noise=True)
    for j in range(rows * cols):
        ax = axes[j // cols, j % cols]
        if j >= d:
            ax.axis("off")
            continue
        for demo in demos:
            ax.plot(demo.phase, demo.q[:, j], color="0.6", lw=0.7)
        ax.fill_between(z, mean[:, j] - 2 * std[:, j], mean[:, j] + 2 * std[:, j], color="tab:blue", alpha=0.25,
                        label="mean +- 2 sigma")
        ax.plot(z, mean[:, j], color="tab:blue", lw=2, label="mean")
        ax.set_ylabel(f"{promp.joint_names[j]} [rad]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("phase z")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"ProMP fit: {len(demos)} demos, {promp.n_basis} basis functions, {promp.duration:.2f} s")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    return buffer.getvalue()
