"""``armadapt demo``: every mode on the default scene for several seeds, a table, a
figure and the run files (and the HTML replays) in a report folder."""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .._io import write_bytes_atomic, write_text_atomic
from ..errors import ArmadaptError
from ..scene import Scene
from .runner import MODES, simulate
from .stats import compare_modes, stats_table
from .tables import metrics_table

DEMO_SEEDS = 3  # per mode: the quick main job (``--seeds`` for a larger study)

def _one(args) -> tuple[str, int, dict, np.ndarray, str]:
    scene_path, mode, seed, out_dir = args
    run = simulate(scene_path, mode, seed)
    path = Path(out_dir) / "runs" / f"{mode}_seed{seed}.npz"
    run.save(path)
    return mode, seed, run.metrics, run["separation"].astype(np.float32), str(path)


def simulate_modes(scene_path, out_dir, seeds: int = DEMO_SEEDS, modes=MODES, workers: int | None = None,
                   progress=None) -> dict:
    """Simulate ``modes`` x ``seeds`` in parallel; returns {mode: [(seed, metrics, separation, run path)]}."""
    out_dir = Path(out_dir)
    (out_dir / "runs").mkdir(parents=True, exist_ok=True)
    jobs = [(str(scene_path), mode, seed, str(out_dir)) for seed in range(seeds) for mode in modes]
    workers = workers or max(1, min(os.cpu_count() or 1, 4))
    results: dict = {mode: [] for mode in modes}
    with ProcessPoolExecutor(workers) as pool:
        for mode, seed, metrics, separation, path in pool.map(_one, jobs):
            results[mode].append((seed, metrics, separation, path))
            if progress is not None:
                progress(mode, seed)
    return results


def summary_table(results: dict) -> str:
    """The metrics table: mean +- std over seeds per mode (plain text)."""
    return metrics_table({mode: [m for _, m, _, _ in runs] for mode, runs in results.items()})


def limits_table(results: dict, rate: float) -> str:
    """Per mode, the largest velocity, acceleration and jerk of its command streams over
    the robot's limits (finite differences at the control rate; a real arm takes <= 1)."""
    lines = [f"largest ratio to the joint limits of the command streams (finite differences at {rate:.0f} Hz):"]
    for mode, runs in results.items():
        worst = {k: max(m[f"{k}_ratio"] for _, m, _, _ in runs) for k in ("velocity", "acceleration", "jerk")}
        verdict = "within the limits" if max(worst.values()) <= 1.0 + 1e-9 else "OVER THE LIMITS"
        lines.append(f"  {mode:9s} velocity {worst['velocity']:.2f}  acceleration {worst['acceleration']:.2f}  "
                     f"jerk {worst['jerk']:.2f}  ({verdict})")
    return "\n".join(lines)


def run_demo(output="armadapt-demo", seeds: int | None = None, scene="pick_place", html: bool = True) -> int:
    """The main job (see the module docstring); prints a table, writes the report."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..viz.plots import study_figure

    scene = Scene.load(scene)
    seeds = DEMO_SEEDS if seeds is None else int(seeds)
    if seeds < 1:
        raise ArmadaptError(f"--seeds must be at least 1, got {seeds}")
    out = Path(output)
    if out.exists() and not out.is_dir():
        raise ArmadaptError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    total = seeds * len(MODES)
    print(f"armadapt demo: scene {scene.name!r}, modes {', '.join(MODES)}, {seeds} seeds each "
          f"({scene.simulation.learning_cycles} robot-free task cycles to learn from, then "
          f"{scene.simulation.shared_cycles} shared ones)")
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()) as bar:
        task = bar.add_task("simulating", total=total)
        results = simulate_modes(scene.path, out, seeds, progress=lambda mode, seed: bar.advance(task))
    statistics = compare_modes({m: [r[1] for r in runs] for m, runs in results.items()})
    table = (summary_table(results) + "\n\n" + stats_table(statistics) + "\n\n"
             + limits_table(results, scene.simulation.control_rate))
    print(table)
    metrics = {mode: [{"seed": s, **m, "run": p} for s, m, _, p in runs] for mode, runs in results.items()}
    write_text_atomic(out / "metrics.json", json.dumps({"scene": str(scene.path), "seeds": seeds, "runs": metrics,
                                                         "statistics": statistics}, indent=1), "metrics file")
    write_text_atomic(out / "table.txt", table + "\n", "table")
    figure = study_figure({m: [r[1] for r in runs] for m, runs in results.items()},
                          {m: np.concatenate([r[2] for r in runs]) for m, runs in results.items()},
                          scene.adapter.margin, statistics)
    write_bytes_atomic(out / "study.png", figure, "figure")
    written = [out / "metrics.json", out / "table.txt", out / "study.png", out / "runs"]
    if html:
        written += _replays(out, results)
    print(f"report written to {out}/ in {time.perf_counter() - start:.0f} s: " + ", ".join(
        p.name + ("/" if p.is_dir() else "") for p in written))
    return 0


def _replays(out: Path, results: dict) -> list[Path]:
    """One HTML replay per mode (the first seed)."""
    from ..viz.replay import write_html

    folder = out / "replays"
    folder.mkdir(exist_ok=True)
    for mode, runs in results.items():
        seed, _, _, path = runs[0]
        write_html(path, folder / f"{mode}_seed{seed}.html")
    return [folder]
