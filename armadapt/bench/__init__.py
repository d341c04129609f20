"""``armadapt bench``: the measurements behind BENCHMARKS.md.

Each section is a module with a ``run(quick) -> Section`` function. Times are medians
and 99th percentiles over many runs on this machine; where an issue names a peer
(movement_primitives, Coal pair by pair, SciPy SLSQP) the peer runs in the same
process on the same inputs and the ratio is printed.
"""

from __future__ import annotations

import importlib
import os
import platform

SECTIONS = ("promp", "clearance", "human", "spatial", "temporal", "loop", "replay", "study", "cli")


def machine() -> str:
    """One line describing this machine (CPU model, cores, Python, numpy)."""
    import numpy as np

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def run_bench(sections=(), quick: bool = False) -> int:
    from ..errors import ArmadaptError

    names = list(sections) or list(SECTIONS)
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise ArmadaptError(f"unknown bench section {unknown[0]!r} (sections: {', '.join(SECTIONS)})")
    print(f"# armadapt bench{' (quick: not a measurement)' if quick else ''}\n\nMachine: {machine()}\n")
    for name in names:
        module = importlib.import_module(f".{name}", __name__)
        section = module.run(quick)  # a harness.Section
        print(section.markdown())
        print()
    return 0
