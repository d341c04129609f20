"""Study section: simulated runs per hour with one and with two local worker processes."""

from __future__ import annotations

import time

from ..sim.study import execute, grid
from .harness import Section

TARGET_SPEEDUP = 1.7  # two workers on two cores


def run(quick: bool = False) -> Section:
    sec = Section("Study (armadapt study, local processes)")
    seeds = 2 if quick else 8  # enough runs that starting a worker process (imports, kernels) is paid once each
    jobs = grid("pick_place", seeds, ("temporal",), {"simulation.shared_cycles": [1 if quick else 2]})
    rates = {}
    for workers in (1, 2):
        start = time.perf_counter()
        rows: list = []
        execute(jobs, rows.append, workers=workers)
        rates[workers] = len(rows) / (time.perf_counter() - start) * 3600.0
        sec.add(f"{len(jobs)} temporal runs of the pick-and-place scene ({jobs[0].params[0][1]} shared cycles), "
                f"{workers} worker{'s' if workers > 1 else ''}", f"{rates[workers]:.0f} runs per hour")
    speedup = rates[2] / rates[1]
    sec.add("two workers over one", f"{speedup:.2f}x", f">= {TARGET_SPEEDUP}x", speedup >= TARGET_SPEEDUP)
    return sec
