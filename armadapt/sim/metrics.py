"""The numbers a run is judged by (the paper's Fig. 6(a), plus safety and timing)."""

from __future__ import annotations

import numpy as np

STILL = 1e-3  # rad/s: a robot whose every joint is slower than this is idle
DELIVERY_TOLERANCE = 0.015  # m: a motion that ends with the tool this close to its taught end delivered its part


def run_metrics(t, qd, separation, hand, margin, completed, human_wait, assemblies, replan_times,
                replan_period, deviation_rms, deviation_ee, arrivals=()) -> dict:
    """Metrics of one run (SI units).

    ``min_separation``: smallest distance between any robot link (mesh model) and the
    person (the hand sphere and, for a person with an arm, the forearm and upper arm).
    ``time_in_margin``: time spent closer than ``margin``. ``contacts``: how often that
    separation dropped to zero or below. ``robot_motions``: completed
    motions; ``delivered``: those that ended with the tool within ``DELIVERY_TOLERANCE``
    of where they were taught to end (``arrivals``: :class:`~armadapt.adapter.Arrival`),
    ``end_error_max``: the largest such tool error (m). ``robot_idle``/``human_idle``:
    time the robot stood still (dwells
    included) / the person waited for the robot. ``path_per_assembly``: hand path
    length per completed task cycle. ``deviation_rms``/``deviation_ee_max``: how far the
    executed motion left the ProMP mean (rad RMS over moving samples; m, tool).
    ``replan_median``/``replan_p99``/``replan_overruns``: replan times and how many
    exceeded the replan period.
    """
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.0))
    inside = separation < margin
    touching = separation <= 0.0
    contacts = int(np.sum(touching[1:] & ~touching[:-1]) + (touching[0] if len(touching) else 0))
    idle = np.max(np.abs(qd), axis=1) < STILL
    steps = np.linalg.norm(np.diff(hand, axis=0), axis=1)
    replans = np.asarray(replan_times, dtype=float)
    return {
        "duration": float(t[-1] - t[0]) if len(t) else 0.0,
        "min_separation": float(separation.min()),
        "time_in_margin": float(np.sum(dt[inside])),
        "contacts": contacts,
        "robot_motions": int(completed),
        "delivered": int(sum(a.tool_error <= DELIVERY_TOLERANCE for a in arrivals)),
        "end_error_max": float(max((a.tool_error for a in arrivals), default=0.0)),
        "robot_idle": float(np.sum(dt[idle])),
        "human_idle": float(human_wait),
        "assemblies": int(assemblies),
        "path_per_assembly": float(steps.sum() / max(assemblies, 1)),
        "deviation_rms": float(deviation_rms),
        "deviation_ee_max": float(deviation_ee),
        "replan_median": float(np.median(replans)) if len(replans) else 0.0,
        "replan_p99": float(np.percentile(replans, 99)) if len(replans) else 0.0,
        "replan_overruns": int(np.sum(replans > replan_period)),
        "replans": int(len(replans)),
    }
