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


def study_figure(metrics_by_mode: dict, separations_by_mode: dict | None, margin: float | None,
                 statistics: dict | None = None) -> bytes:
    """PNG bytes: box plots over seeds of the Fig. 6(a) quantities per mode (with the
    Kruskal-Wallis p of :func:`armadapt.sim.stats.compare_modes` when given), and the
    distribution of the arm-to-person separation (every control step under 0.6 m; left
    out without ``separations_by_mode``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = list(metrics_by_mode)
    colours = ["tab:gray", "tab:green", "tab:orange", "tab:blue"][: len(modes)]
    panels = len(PANELS) + (separations_by_mode is not None)
    fig, axes = plt.subplots(1, panels, figsize=(4.0 * panels, 3.6))
    for ax, (key, label) in zip(axes, PANELS, strict=False):
        values = [[m[key] for m in metrics_by_mode[mode]] for mode in modes]
        boxes = ax.boxplot(values, patch_artist=True, widths=0.6)
        for box, colour in zip(boxes["boxes"], colours, strict=False):
            box.set_facecolor(colour)
            box.set_alpha(0.7)
        ax.set_xticks(range(1, len(modes) + 1), [MODE_LABELS.get(m, m) for m in modes], rotation=20, fontsize=8)
        p = ((statistics or {}).get(key) or {}).get("kruskal", {}).get("p")
        ax.set_title(label + (f"\nKruskal-Wallis p = {p:.2g}" if p is not None else ""), fontsize=9)
    if separations_by_mode is None:
        return _png(fig, plt, "Simulated shared-workspace study (box plots over seeds)")
    ax = axes[-1]
    data = [np.clip(separations_by_mode[m][separations_by_mode[m] < 0.6], -0.05, 0.6) for m in modes]
    parts = ax.violinplot([d if len(d) else np.array([0.6]) for d in data], showmedians=True)
    for body, colour in zip(parts["bodies"], colours, strict=False):
        body.set_facecolor(colour)
    ax.axhline(margin, color="red", lw=1, ls="--", label=f"margin {margin:.2f} m")
    ax.axhline(0.0, color="black", lw=1)
    ax.set_xticks(range(1, len(modes) + 1), [MODE_LABELS.get(m, m) for m in modes], rotation=20, fontsize=8)
    ax.set_title("arm-to-person separation [m]", fontsize=9)
    ax.legend(fontsize=7)
    return _png(fig, plt, "Simulated shared-workspace study (box plots over seeds)")


def _png(fig, plt, title: str) -> bytes:
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    return buffer.getvalue()
