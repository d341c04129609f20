"""Replay section: writing the offline HTML replay of a run, drawing live in meshcat,
and the headless-Chromium screenshot. No issue sets a target here; the numbers say
what a demo operator waits for and what a display loop costs a control script."""

from __future__ import annotations

import contextlib
import io
import tempfile
import time
from pathlib import Path

import numpy as np

from ..sim.runner import simulate
from .harness import Section, Timing, measure


def run(quick: bool = False) -> Section:
    sec = Section("Replays (armadapt.viz, panda, one simulated spatial run)")
    recorded = simulate("pick_place", "spatial", seed=0, shared_cycles=1 if quick else None)
    seconds = float(recorded["t"][-1] - recorded["t"][0])
    steps = len(recorded["t"])
    with tempfile.TemporaryDirectory(prefix="armadapt-bench-") as work:
        page = _html(sec, recorded, Path(work), seconds, steps, quick)
        _screenshot(sec, page, Path(work), quick)
        _export(sec, recorded, Path(work), seconds, steps, quick)
    _viewer(sec, recorded, quick)
    return sec


def _html(sec: Section, recorded, work: Path, seconds: float, steps: int, quick: bool) -> Path:
    from ..viz.replay import write_html

    for collision in (False, True):
        out = work / f"replay{'_capsules' if collision else ''}.html"
        timing = _wall(lambda out=out, collision=collision: write_html(recorded, out, collision=collision),
                       1 if quick else 3)
        model = "capsules" if collision else "meshes"
        sec.add(f"write_html, {seconds:.0f} s run ({steps} steps, {len(recorded['replan_t'])} replans), {model}",
                f"median {timing.median:.2f} s (n={timing.n}), {out.stat().st_size / 1e6:.1f} MB")
    return work / "replay.html"


def _export(sec: Section, recorded, work: Path, seconds: float, steps: int, quick: bool) -> None:
    from ..ros import export_run

    out = work / "run.mcap"

    def once():
        out.unlink(missing_ok=True)
        export_run(recorded, out)

    timing = _wall(once, 1 if quick else 3)
    sec.add(f"export_run (ROS 2 bag, MCAP), {seconds:.0f} s run ({steps} steps, {len(recorded['replan_t'])} replans)",
            f"median {timing.median:.2f} s (n={timing.n}), {out.stat().st_size / 1e6:.1f} MB")


def _screenshot(sec: Section, page: Path, work: Path, quick: bool) -> None:
    from ..viz.browser import find_chromium, screenshot

    if find_chromium() is None:
        sec.notes.append("no Chromium on this machine: screenshot not measured")
        return
    timing = _wall(lambda: screenshot(page, work / "shot.png", size=(1200, 800), wait=1.0), 1 if quick else 3)
    sec.add("screenshot 1 s after loading, 1200 x 800, headless Chromium (start to PNG)",
            f"median {timing.median:.2f} s (n={timing.n})")


def _viewer(sec: Section, recorded, quick: bool) -> None:
    from ..robot import Robot
    from ..viz.viewer import Viewer

    robot = Robot.load(recorded.header.get("robot", "panda"))
    began = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL
        viewer = Viewer(robot, goals=recorded["goals"])
    started = time.perf_counter() - began
    try:
        q, hand = np.asarray(recorded["q"]), np.asarray(recorded["hand"])
        frames = np.arange(0, len(q), 3)[: 100 if quick else 1000]  # every 3rd step: the arm really moves
        index = [0]

        def moving():
            f = frames[index[0] % len(frames)]
            index[0] += 1
            viewer.show(q[f], hand=hand[f] if np.all(np.isfinite(hand[f])) else None)

        sec.add("Viewer start (meshcat server, robot meshes loaded)", f"{started:.2f} s")
        sec.add_timing("Viewer.show, arm and hand moving", measure(moving, repeats=len(frames)))
        still = frames[len(frames) // 2]
        sec.add_timing("Viewer.show, nothing changed", measure(
            lambda: viewer.show(q[still], hand=hand[still] if np.all(np.isfinite(hand[still])) else None),
            repeats=200 if quick else 2000))
    finally:
        began = time.perf_counter()
        viewer.close()
        sec.add("Viewer close (server stopped)", f"{time.perf_counter() - began:.2f} s")


def _wall(fn, repeats: int) -> Timing:
    samples = []
    for _ in range(repeats):
        began = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - began)
    return Timing(np.array(samples))
