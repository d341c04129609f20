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


@dataclass(frozen=True)
class TeachResult:
    promp: ProMP
    report: FitReport
    demos: list[Demo]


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

    Every check runs before anything is written; both files are written atomically,
    so a failure leaves neither behind.
    """
    check_writable_target(output, "ProMP file")
    if plot is not None:
        check_writable_target(plot, "plot")
    demos = load_demos(paths, robot=robot, topic=topic)
    promp = ProMP.fit(demos, n_basis=n_basis, ridge=ridge)
    report = promp.fit_report(demos)
    log.info("fitted %d demonstrations of %d joints with %d basis functions", len(demos), promp.n_joints,
             promp.n_basis)
    png = render_fit_plot(promp, demos) if plot is not None else None
    promp.save(output)
    if png is not None:
        try:
            with atomic_path(plot, "plot") as tmp:
                tmp.write_bytes(png)
        except BaseException:
            Path(output).unlink(missing_ok=True)
            raise
    return TeachResult(promp, report, demos)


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
