"""The paper's statistics over a study's per-seed metrics.

Koert et al. (2019) compare the modes with a Kruskal-Wallis test and Conover's post-hoc
test. Per metric, over the runs of every mode (one value per seed):

- Kruskal-Wallis H and its p-value (``scipy.stats.kruskal``, tie-corrected): do the
  modes' distributions differ at all?
- Conover-Iman pairwise p-values (``scikit_posthocs.posthoc_conover``), Holm-adjusted
  for the number of pairs: which modes differ from which.

A metric that is the same in every run (e.g. no contacts anywhere) has no test: its
p-values are reported as None.
"""

from __future__ import annotations

import math

import numpy as np

from .tables import text_table

# the metrics the paper tests (Fig. 6) and the safety ones
TESTED = ("human_idle", "robot_idle", "path_per_assembly", "robot_motions", "delivered", "time_in_margin",
          "min_separation")
P_ADJUST = "holm"


def compare_modes(metrics_by_mode: dict, keys=TESTED) -> dict:
    """``{metric: {"kruskal": {"H", "p"}, "conover": {mode: {mode: p}}}}`` from
    ``{mode: [metrics dict per seed]}`` (module docstring); modes with fewer than two
    runs are left out of the test."""
    modes = [m for m, runs in metrics_by_mode.items() if len(runs) >= 2]
    out = {}
    for key in keys:
        groups = [np.array([float(r[key]) for r in metrics_by_mode[m] if key in r]) for m in modes]
        if len(groups) < 2 or any(len(g) < 2 for g in groups):
            continue
        out[key] = _test(modes, groups)
    return out


def _test(modes, groups) -> dict:
    from scipy import stats

    values = np.concatenate(groups)
    if np.all(values == values[0]):
        return {"kruskal": {"H": None, "p": None}, "conover": {m: {n: None for n in modes} for m in modes}}
    h, p = stats.kruskal(*groups)
    import scikit_posthocs as sp

    table = sp.posthoc_conover([list(g) for g in groups], p_adjust=P_ADJUST)
    matrix = table.to_numpy(dtype=float)  # rows and columns in the order of ``groups``
    conover = {m: {n: _number(matrix[i, j]) for j, n in enumerate(modes)} for i, m in enumerate(modes)}
    return {"kruskal": {"H": _number(h), "p": _number(p)}, "conover": conover}


def _number(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def stats_table(statistics: dict, reference: str = "none") -> str:
    """Plain text: per metric the Kruskal-Wallis p and Conover's p of each mode against
    ``reference`` (and of spatial against temporal, the paper's D vs T)."""
    if not statistics:
        return "statistics: too few runs per mode for the Kruskal-Wallis test"
    modes = list(next(iter(statistics.values()))["conover"])
    pairs = [(m, reference) for m in modes if m != reference and reference in modes]
    if "spatial" in modes and "temporal" in modes:
        pairs.append(("spatial", "temporal"))
    header = ["metric", "Kruskal-Wallis p"] + [f"{a} vs {b}" for a, b in pairs]
    rows = [header]
    for key, result in statistics.items():
        row = [key, _p(result["kruskal"]["p"])]
        row += [_p(result["conover"][a][b]) for a, b in pairs]
        rows.append(row)
    return (f"statistics over seeds (Kruskal-Wallis; Conover post hoc, {P_ADJUST}-adjusted p; "
            "-: the same in every run)\n" + text_table(rows))


def _p(p) -> str:
    if p is None:
        return "-"
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"
