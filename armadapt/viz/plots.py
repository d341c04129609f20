"""Plots of a study: the paper's Fig. 6(a) per mode, plus how close the arm came."""

from __future__ import annotations

import io

import numpy as np

MODE_LABELS = {"none": "N (none)", "spatial": "D (spatial)", "temporal": "T (temporal)", "hybrid": "H (hybrid)"}
PANELS = (
    ("human_idle", "human idle time [s]"),
    ("robot_idle", "robot idle time [s]"),
    ("path_per_assembly", "hand path per assembly [m]"),
    ("robot_motions", "finished robot motions"),
)


def study_figure(metrics_by_mode: dict, separations_by_mode: dict, margin: float) -> bytes:
    """PNG bytes: bars (mean +- std over seeds) of the Fig. 6(a) quantities per mode, and
    the distribution of the arm-to-hand separation (every control step under 0.6 m)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = list(metrics_by_mode)
    colours = ["tab:gray", "tab:green", "tab:orange", "tab:blue"][: len(modes)]
    fig, axes = plt.subplots(1, len(PANELS) + 1, figsize=(4.0 * (len(PANELS) + 1), 3.6))
    for ax, (key, label) in zip(axes, PANELS, strict=False):
        values = [[m[key] for m in metrics_by_mode[mode]] for mode in modes]
        means = [np.mean(v) for v in values]
        stds = [np.std(v) for v in values]
        ax.bar(range(len(modes)), means, yerr=stds, color=colours, capsize=4)
        ax.set_xticks(range(len(modes)), [MODE_LABELS.get(m, m) for m in modes], rotation=20, fontsize=8)
        ax.set_title(label, fontsize=9)
    ax = axes[-1]
    data = [np.clip(separations_by_mode[m][separations_by_mode[m] < 0.6], -0.05, 0.6) for m in modes]
    parts = ax.violinplot([d if len(d) else np.array([0.6]) for d in data], showmedians=True)
    for body, colour in zip(parts["bodies"], colours, strict=False):
        body.set_facecolor(colour)
    ax.axhline(margin, color="red", lw=1, ls="--", label=f"margin {margin:.2f} m")
    ax.axhline(0.0, color="black", lw=1)
    ax.set_xticks(range(1, len(modes) + 1), [MODE_LABELS.get(m, m) for m in modes], rotation=20, fontsize=8)
    ax.set_title("arm-to-hand separation [m]", fontsize=9)
    ax.legend(fontsize=7)
    fig.suptitle("Simulated shared-workspace study (mean +- std over seeds)", fontsize=10)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    return buffer.getvalue()
