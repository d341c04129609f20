"""Plain-text tables of a study: the per-mode metrics (mean +- std over seeds) that
``armadapt demo`` and ``armadapt study`` print, and the column layout they share."""

from __future__ import annotations

import numpy as np

# (metric, column label, format); replan_p99 is shown in ms
TABLE = (
    ("min_separation", "min sep person [m]", "{:.3f}"),
    ("min_separation_hand", "min sep hand [m]", "{:.3f}"),
    ("time_in_margin", "in margin [s]", "{:.2f}"),
    ("contacts", "contacts", "{:.1f}"),
    ("robot_motions", "motions", "{:.1f}"),
    ("delivered", "delivered", "{:.1f}"),
    ("robot_idle", "robot idle [s]", "{:.1f}"),
    ("human_idle", "human idle [s]", "{:.1f}"),
    ("path_per_assembly", "path/assembly [m]", "{:.2f}"),
    ("deviation_ee_max", "max tool dev [m]", "{:.3f}"),
    ("replan_p99", "replan p99 [ms]", "{:.1f}"),
)


def text_table(rows: list[list[str]]) -> str:
    """``rows`` (the first is the header) as aligned columns: the first left-aligned,
    the others right-aligned, a rule under the header."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
             for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def metrics_table(metrics_by_mode: dict, runs_column: bool = False) -> str:
    """Mean +- std over seeds of the ``TABLE`` columns per mode, from ``{mode: [metrics
    dict per run]}``; a metric no run has is shown as "-"."""
    header = ["mode"] + (["runs"] if runs_column else []) + [label for _, label, _ in TABLE]
    rows = [header]
    for mode, runs in metrics_by_mode.items():
        row = [mode] + ([str(len(runs))] if runs_column else [])
        for key, _, fmt in TABLE:
            values = np.array([float(r[key]) for r in runs if key in r]) * (1e3 if key == "replan_p99" else 1.0)
            row.append(f"{fmt.format(values.mean())} +- {fmt.format(values.std())}" if len(values) else "-")
        rows.append(row)
    return text_table(rows)
