"""CLI section: what a user waits for before anything runs, in fresh processes.

Each measurement starts a new interpreter (``sys.executable``) and times it from the
outside: a bare interpreter (``python -c pass``, the floor), ``import armadapt``,
``armadapt --help`` (through the same entry point as the console script), and a script
that loads the panda and makes its first clearance call, timed inside that process:
with a cold cache of compiled kernels (an empty ``NUMBA_CACHE_DIR``: what a fresh
install pays) and again with that cache filled (every later run).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from .harness import Section, fmt_time

FIRST_CALL = """
import time, numpy as np
import armadapt as aa
robot = aa.Robot.load("panda")
start = time.perf_counter()
robot.clearance(robot.home, [[0.5, 0.0, 0.5]], 0.08)
print(time.perf_counter() - start)
"""


FIRST_CYCLES = """
import sys, time, numpy as np
import armadapt as aa
from armadapt.status import Reason
scene = aa.Scene.load("pick_place")
robot = aa.Robot.load(scene.robot)
start = time.perf_counter()
adapter = aa.Adapter(robot, scene.load_motions(), aa.HumanPredictor(), "hybrid", dwell=scene.dwell,
                     threaded=sys.argv[1] == "threaded")
built = time.perf_counter()
steps, late, t0 = [], False, time.perf_counter()
for k in range(2000):  # 2 s at 1 kHz in real time, a marker every 10 cycles
    while time.perf_counter() < t0 + k * 1e-3:
        pass
    tick = time.perf_counter()
    cmd = adapter.step((k + 1) * 1e-3, np.array([1.5, 0.0, 0.3]) if k % 10 == 0 else None)
    steps.append(time.perf_counter() - tick)
    late |= bool(cmd.status.reasons & (Reason.WORKER_LATE | Reason.WORKER_FAILED))
adapter.close()
print(built - start, steps[0], max(steps), float(late))
"""


def _wall(args, env=None, runs: int = 5) -> np.ndarray:
    """Wall-clock seconds of ``runs`` fresh processes running ``args``."""
    out = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(args, check=True, capture_output=True, env=env)
        out.append(time.perf_counter() - start)
    return np.array(out)


def _script(code: str, env) -> list[float]:
    """The numbers a script prints on its last line (s)."""
    done = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env)
    return [float(v) for v in done.stdout.strip().splitlines()[-1].split()]


def run(quick: bool = False) -> Section:
    sec = Section("Command line and start-up (fresh processes)")
    runs = 2 if quick else 7
    floor = float(np.median(_wall([sys.executable, "-c", "pass"], runs=runs)))
    imported = float(np.median(_wall([sys.executable, "-c", "import armadapt"], runs=runs))) - floor
    helped = float(np.median(_wall([sys.executable, "-c", "import sys; from armadapt.cli import main; "
                                    "sys.argv = ['armadapt', '--help']; main()"], runs=runs))) - floor
    sec.add("a bare interpreter (python -c pass), subtracted below", fmt_time(floor))
    sec.add("import armadapt", fmt_time(imported), "< 0.5 s", imported < 0.5)
    sec.add("armadapt --help", fmt_time(helped), "< 0.3 s", helped < 0.3)
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold = _script(FIRST_CALL, env)[0]
        warm = [_script(FIRST_CALL, env)[0] for _ in range(1 if quick else 3)]
    sec.add("first clearance call, empty kernel cache (a fresh install)", fmt_time(cold))
    sec.add("first clearance call, kernels cached (every later process)", fmt_time(float(np.median(warm))))
    for kind in ("inline", "threaded"):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            built, first, slowest, late = _script(FIRST_CYCLES.replace("sys.argv[1]", repr(kind)), env)
        sec.add(f"fresh install, hybrid Adapter ({kind}): construction (compiles the kernels), first step, "
                "slowest of the first 2000 steps at 1 kHz; a late or failed worker",
                f"{fmt_time(built)}, {fmt_time(first)}, {fmt_time(slowest)}; {'yes' if late else 'no'}",
                "first step < 1 ms" + (", no late worker" if kind == "threaded" else ""),
                first < 1e-3 and not (kind == "threaded" and late))
    sec.notes.append("the compiled kernels are cached on disk (numba cache=True) at their first use; the "
                     "Adapter compiles the ones of the control cycle while it is built (and a threaded one's "
                     "worker its own before it says ready), so the first control cycle does not pay for them")
    return sec
