"""Loop section: the control loop at 1 kHz (and 100 Hz) in real time, replans running.

The shipped pick-and-place scene in hybrid mode with ``threaded=True`` (the replanner
in its worker process), a simulated person whose wrist marker arrives at 100 Hz
(``hand=None`` in the cycles between), paced against the wall clock: each cycle waits
for its start time, calls ``Adapter.step`` and measures how long the call took. An
overrun is a step that took longer than the period. As a real control script would,
the loop freezes the objects made during set-up out of the garbage collector's way
and turns automatic collection off while it runs (``gc.freeze(); gc.disable()``); the
same loop with the collector on is measured too. Each row says how much of the machine the
hypervisor gave to other guests while it ran (steal).
"""

from __future__ import annotations

import gc
import math
import os
import time

import numba
import numpy as np

from ..adapter import Adapter
from ..human.predictor import HumanPredictor
from ..output import JerkLimitedOutput
from ..robot import Robot
from ..scene import Scene
from ..sim.human import SimulatedHuman
from ..sim.runner import human_params, learn_human
from ..status import Reason
from ..worker import pin_to_cpus
from .harness import Section, StealMeter, Timing, fmt_time


def paced(rate: float, n: int, call, wait: str = "spin", collect: bool = False) -> np.ndarray:
    """Call ``call(k)`` at cycle k of a real-time loop at ``rate`` Hz; its times (s).

    ``wait``: "spin" busy-waits for each cycle's start (a control thread with a core of
    its own); "sleep" sleeps until 0.2 ms before it (the core idles between cycles).
    The collector is frozen and, unless ``collect``, off while the loop runs."""
    period = 1.0 / rate
    steps = np.empty(n)
    gc.collect()
    gc.freeze()
    if not collect:
        gc.disable()
    try:
        start = time.perf_counter()
        for k in range(n):
            due = start + k * period
            while wait == "sleep" and time.perf_counter() < due - 2e-4:
                time.sleep(5e-5)
            while time.perf_counter() < due:
                pass
            tick = time.perf_counter()
            call(k)
            steps[k] = time.perf_counter() - tick
    finally:
        gc.enable()
        gc.unfreeze()
    return steps


def control_loop(rate: float, seconds: float, mode: str = "hybrid", marker_rate: float = 100.0,
                 collect: bool = False, seed: int = 0, wait: str = "spin", pinned: bool = False) -> dict:
    """The adapter in the loop; returns step times (s), the commands' status reasons,
    the replans taken over and the period. ``pinned``: the control thread on the first
    CPU this process may use, the worker on the others (needs two)."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    pinned = pinned and len(cpus) >= 2
    try:
        if pinned:
            pin_to_cpus(cpus[:1])
        return _control_loop(rate, seconds, mode, marker_rate, collect, seed, wait, cpus[1:] if pinned else None)
    finally:
        if pinned:
            pin_to_cpus(cpus)


def _control_loop(rate, seconds, mode, marker_rate, collect, seed, wait, worker_cpus) -> dict:
    scene = Scene.load("pick_place")
    robot = Robot.load(scene.robot)
    predictor = HumanPredictor.from_dict(learn_human(scene, seed).to_dict())
    person = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=seed + 1)
    every = max(int(round(rate / marker_rate)), 1)
    period = 1.0 / rate
    n = int(seconds * rate)
    seen = {"reasons": Reason.NONE}
    with Adapter(robot, scene.load_motions(), predictor, mode, dwell=scene.dwell, threaded=True,
                 worker_cpus=worker_cpus) as adapter:
        for k in range(int(0.5 * rate)):  # warm-up cycles (compiled kernels, caches), not timed
            adapter.step((k + 1) * period, person.observe((k + 1) * period) if k % every == 0 else None)
        t0 = (int(0.5 * rate) + 1) * period
        hands = [person.observe(t0 + k * period) if k % every == 0 else None for k in range(n)]

        def cycle(k: int) -> None:
            seen["reasons"] |= adapter.step(t0 + k * period, hands[k]).status.reasons

        with StealMeter() as steal:
            steps = paced(rate, n, cycle, wait, collect)
        replans = len(adapter.replan_times)
    return {"steps": steps, "reasons": seen["reasons"], "replans": replans, "period": period, "steal": steal.share}


@numba.njit(cache=True)
def _fixed_arithmetic(x, rounds):  # pragma: no cover - compiled
    """``rounds`` passes of sines over ``x``: work with no memory traffic to speak of."""
    acc = 0.0
    for r in range(rounds):
        for i in range(x.shape[0]):
            acc += math.sin(x[i] * r)
    return acc


def probe_loop(rate: float, seconds: float, probe: str) -> dict:
    """The same loop around a fixed piece of work instead of the step, to tell what the
    machine adds: "empty" (a call that does nothing), "arithmetic" (one compiled call of
    fixed arithmetic on 64 numbers, 1920 sines: what the machine does to code that has
    almost nothing in its caches to lose) or "output" (the jerk-limited output filter
    alone, tracking a sinusoid on the Panda: the same work at any rate)."""
    robot = Robot.load(Scene.load("pick_place").robot)
    output = JerkLimitedOutput(robot, robot.home)
    period = 1.0 / rate
    amplitude = 0.2 * np.ones(robot.nq)
    zero = np.zeros(robot.nq)
    numbers = np.linspace(0.0, 1.0, 64)

    def cycle(k: int) -> None:
        if probe == "output":
            t = k * period
            output.track(period, robot.home + amplitude * np.sin(t), amplitude * np.cos(t), zero)
        elif probe == "arithmetic":
            _fixed_arithmetic(numbers, 30)

    for k in range(int(0.5 * rate)):
        cycle(k)
    with StealMeter() as steal:
        steps = paced(rate, int(seconds * rate), cycle)
    return {"steps": steps, "reasons": Reason.NONE, "replans": 0, "period": period, "steal": steal.share}


def _row(sec: Section, label: str, out: dict, target: bool) -> None:
    steps, period = out["steps"], out["period"]
    timing = Timing(steps)
    over = int(np.sum(steps > period))
    extra = f", {out['replans']} replans taken over" if out["replans"] else ""
    if out.get("steal") is not None:
        extra += f", steal {100 * out['steal']:.0f} %"
    sec.add(f"{label}: step median, p99, p99.9, max",
            f"{fmt_time(timing.median)}, {fmt_time(timing.p99)}, {fmt_time(float(np.percentile(steps, 99.9)))}, "
            f"{fmt_time(float(steps.max()))} (n={len(steps)}{extra})",
            "p99 < 0.3 ms, max < 1 ms" if target else "",
            (timing.p99 < 0.3e-3 and steps.max() < 1e-3) if target else None)
    if out["replans"] or target:
        flags = out["reasons"] & (Reason.WORKER_LATE | Reason.WORKER_FAILED | Reason.LIMITED)
        sec.add(f"{label}: overruns (steps longer than the {fmt_time(period)} period); worker or limit flags",
                f"{over}; {flags.name if flags else 'none'}", "0" if target else "", over == 0 if target else None)


def run(quick: bool = False) -> Section:
    sec = Section("Control loop (armadapt.Adapter, threaded=True, hybrid, pick-and-place, markers at 100 Hz)")
    seconds = 4.0 if quick else 30.0
    _row(sec, "1 kHz", control_loop(1000.0, seconds), True)
    _row(sec, "100 Hz", control_loop(100.0, seconds), True)
    for rate in (1000.0, 100.0):
        _row(sec, f"{rate:.0f} Hz, control thread and worker pinned to CPUs of their own",
             control_loop(rate, seconds, pinned=True), False)
    _row(sec, "1 kHz, sleeping between cycles", control_loop(1000.0, seconds, wait="sleep"), False)
    _row(sec, "1 kHz, garbage collector on", control_loop(1000.0, seconds, collect=True), False)
    sec.notes.append("steal: the share of the machine's CPU time (both cores) that the hypervisor gave to other "
                     "guests while the row ran (/proc/stat); a virtual CPU that is not running misses its deadline "
                     "whatever the code does, and its caches come back cold")
    probe_seconds = 2.0 if quick else 10.0
    _row(sec, "probe, 1 kHz: an empty call (what the loop itself costs)", probe_loop(1000.0, probe_seconds, "empty"),
         False)
    for rate in (1000.0, 100.0):
        _row(sec, f"probe, {rate:.0f} Hz: fixed compiled arithmetic (64 numbers; the same work at either rate)",
             probe_loop(rate, probe_seconds, "arithmetic"), False)
    for rate in (1000.0, 100.0):
        _row(sec, f"probe, {rate:.0f} Hz: the output filter alone (the same work at either rate)",
             probe_loop(rate, probe_seconds, "output"), False)
    return sec
