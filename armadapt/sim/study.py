"""``armadapt study``: a grid of simulated runs (seeds x modes x parameter values) on
all local cores or on an existing Dask cluster, one results table, and the report.

A parameter is a scene key ``section.field`` (``adapter.margin``, ``human.reach_base``,
``simulation.shared_cycles``, ...) with the values to try; every combination of values
is run in every mode for every seed. Each value is set in the scene's TOML document,
which is then validated as a scene file would be, so a typo or a value out of range is
refused before anything runs.

Runs are deterministic (solve budgets on the modelled clock, seeded people), so where a
run executes (this machine, a cluster's worker) does not change its result; the wall
time of its replans (``replan_median``, ``replan_p99``, ``replan_overruns``) is
reported but is the machine's. ``results.csv`` in the output folder gets one row per
finished run as soon as it finishes (scene, mode, seed, the parameters, every metric);
a study run again with the same folder skips the runs already there (a half-written
last line of a killed study is ignored).
"""

from __future__ import annotations

import csv
import itertools
import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

from .._io import read_toml
from ..errors import ArmadaptError, InputError, SceneError
from .runner import MODES

logger = logging.getLogger(__name__)

WALL_METRICS = ("replan_median", "replan_p99", "replan_overruns")  # the machine's, not the run's
KEY_COLUMNS = ("scene", "mode", "seed", "params")


@dataclass(frozen=True)
class Job:
    """One run: a scene file, a mode, a seed and the parameter values ({key: value})."""

    scene: str
    mode: str
    seed: int
    params: tuple  # sorted (key, value) pairs

    @property
    def key(self) -> tuple:
        return (self.scene, self.mode, str(self.seed), params_text(self.params))


def params_text(params) -> str:
    """The parameters as one canonical JSON object (a results row's ``params``)."""
    return json.dumps(dict(params), sort_keys=True)


def parse_param(text: str) -> tuple[str, list]:
    """``"section.field=v1,v2"`` -> (key, [values]): numbers where they parse, else text."""
    key, sep, values = str(text).partition("=")
    key = key.strip()
    if not sep or "." not in key or not values.strip():
        raise InputError(f"--param {text!r}: expected section.field=value[,value...], e.g. adapter.margin=0.08,0.1")
    return key, [_value(v.strip()) for v in values.split(",")]


def _value(text: str):
    for kind in (int, float):
        try:
            value = kind(text)
        except ValueError:
            continue
        if kind is float and not math.isfinite(value):
            raise InputError(f"--param: {text!r} is not a finite number")
        return value
    if text in ("true", "false"):
        return text == "true"
    return text


def scene_with(scene_path, params) -> object:
    """The scene at ``scene_path`` with each ``(section.field, value)`` of ``params`` set,
    validated as a scene file."""
    from ..scene import Scene

    path = Scene.load(scene_path).path  # a shipped name resolves to its file
    doc = read_toml(path, SceneError, "scene")
    for key, value in params:
        section, _, field = key.partition(".")
        table = doc.setdefault(section, {})
        if not isinstance(table, dict):
            raise SceneError(f"{path}: --param {key}: [{section}] is not a table")
        table[field] = value
    return Scene.from_dict(doc, path)


def grid(scene, seeds: int, modes, params: dict) -> list[Job]:
    """Every (parameter combination, mode, seed), checked: unknown modes and parameter
    values the scene refuses are errors here, before any run."""
    if seeds < 1:
        raise InputError(f"--seeds must be at least 1, got {seeds}")
    for mode in modes:
        if mode not in MODES:
            raise InputError(f"--modes: unknown mode {mode!r} (modes: {', '.join(MODES)})")
    keys = sorted(params)
    combos = [tuple(zip(keys, values, strict=True)) for values in itertools.product(*(params[k] for k in keys))]
    for combo in combos:
        scene_with(scene, combo)  # raises SceneError naming the key
    return [Job(str(scene), mode, seed, combo) for combo in combos for mode in modes for seed in range(seeds)]


def run_job(job: Job) -> dict:
    """Simulate one job; its results row (module docstring)."""
    from .runner import simulate

    run = simulate(scene_with(job.scene, job.params), job.mode, job.seed)
    row = {"scene": job.scene, "mode": job.mode, "seed": job.seed, "params": params_text(job.params)}
    row.update({k: v for k, v in dict(job.params).items()})
    row.update({k: float(v) for k, v in run.metrics.items() if isinstance(v, int | float)})
    return row


# -------------------------------------------------------------- results
def read_results(path: Path) -> list[dict]:
    """The rows of ``results.csv`` (numbers as floats); a torn last line is ignored."""
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as f:
        lines = f.read().splitlines()
    if not lines:
        return []
    rows = []
    reader = csv.DictReader(lines)
    for row in reader:
        if None in row or any(v is None for v in row.values()):  # a line cut short by a killed writer
            continue
        rows.append({k: _cell(k, v) for k, v in row.items()})
    return rows


def _cell(key: str, text: str):
    if key in KEY_COLUMNS:
        return int(text) if key == "seed" else text
    try:
        return float(text)
    except ValueError:
        return text


class ResultsFile:
    """``results.csv``: rows appended one by one and flushed, with one header."""

    def __init__(self, path: Path, done: list[dict]):
        self.path = path
        self.columns: list[str] | None = list(done[0]) if done else None
        if done:
            self._rewrite(done)  # drops a torn last line before appending

    def _rewrite(self, rows) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, self.columns, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)

    def append(self, row: dict) -> None:
        if self.columns is None:
            self.columns = list(row)
            with open(self.path, "w", newline="", encoding="utf-8") as f:
                csv.DictWriter(f, self.columns).writeheader()
        missing = [c for c in row if c not in self.columns]
        if missing:
            raise ArmadaptError(f"{self.path}: a run has columns the table does not ({missing}); use a new -o folder")
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            csv.DictWriter(f, self.columns, extrasaction="ignore").writerow(row)
            f.flush()
            os.fsync(f.fileno())


# -------------------------------------------------------------- engines
def execute(jobs: list[Job], on_row, workers: int | None = None, cluster: str | None = None) -> None:
    """Run ``jobs``, calling ``on_row(row)`` as each finishes: in ``workers`` local
    processes (default: every core), or on the Dask cluster whose scheduler is at
    ``cluster`` (``tcp://host:port``; its workers need armadapt installed)."""
    if not jobs:
        return
    if cluster:
        _on_dask(jobs, on_row, cluster)
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed

    workers = workers or os.cpu_count() or 1
    with ProcessPoolExecutor(max(1, min(int(workers), len(jobs)))) as pool:
        futures = [pool.submit(run_job, job) for job in jobs]
        for future in as_completed(futures):
            on_row(future.result())


def _on_dask(jobs, on_row, address: str) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - an install without the study extra
        raise ArmadaptError("--cluster needs Dask's distributed: pip install 'armadapt[study]'") from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ArmadaptError(f"--cluster {address}: no Dask scheduler answered ({exc})") from None
    try:
        futures = [client.submit(run_job, job, pure=False) for job in jobs]
        for future in as_completed(futures):
            on_row(future.result())
    finally:
        client.close()


# -------------------------------------------------------------- the command
def run_study(scene, output, seeds: int, modes=MODES, params: dict | None = None, workers: int | None = None,
              cluster: str | None = None, log=print) -> dict:
    """The whole command: the grid, the runs not yet in ``output/results.csv``, the
    report (``table.txt``, ``metrics.json`` with the statistics, ``study.png``).
    Returns {"ran": count, "rows": the grid's rows}."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    out = Path(output)
    if out.exists() and not out.is_dir():
        raise ArmadaptError(f"{out}: exists and is not a folder")
    jobs = grid(scene, int(seeds), tuple(modes), dict(params or {}))
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.csv"
    done = read_results(path)
    have = {(r["scene"], r["mode"], str(r["seed"]), r["params"]) for r in done}
    todo = [j for j in jobs if j.key not in have]
    where = cluster or f"{workers or os.cpu_count()} local processes"
    log(f"armadapt study: {len(jobs)} runs ({len(jobs) - len(todo)} already in {path}), on {where}")
    table = ResultsFile(path, done)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()) as bar:
        task = bar.add_task("simulating", total=len(todo))

        def finished(row: dict) -> None:
            logger.info("finished %s seed %d %s", row["mode"], row["seed"], row["params"])
            table.append(row)
            done.append(row)
            bar.advance(task)

        execute(todo, finished, workers, cluster)
    wanted = {j.key for j in jobs}
    rows = [r for r in done if (r["scene"], r["mode"], str(r["seed"]), r["params"]) in wanted]
    _report(out, rows, tuple(modes), log)
    return {"ran": len(todo), "rows": rows}


def _report(out: Path, rows: list[dict], modes, log) -> None:
    from .._io import write_bytes_atomic, write_text_atomic
    from ..viz.plots import study_figure
    from .stats import compare_modes, stats_table
    from .tables import metrics_table

    combos = sorted({r["params"] for r in rows})
    text, statistics, figure = [], {}, None
    for combo in combos:
        by_mode = {m: sorted((r for r in rows if r["params"] == combo and r["mode"] == m), key=lambda r: r["seed"])
                   for m in modes}
        statistics[combo] = compare_modes(by_mode)
        text += [f"parameters {combo}:", metrics_table(by_mode, runs_column=True), stats_table(statistics[combo]), ""]
        if figure is None:
            figure = study_figure(by_mode, None, None, statistics[combo])
    report = "\n".join(text)
    log(report)
    write_text_atomic(out / "table.txt", report + "\n", "table")
    write_text_atomic(out / "metrics.json", json.dumps({"runs": len(rows), "statistics": statistics}, indent=1),
                      "metrics file")
    if figure is not None:
        write_bytes_atomic(out / "study.png", figure, "figure")
    log(f"report written to {out}/: results.csv, table.txt, metrics.json, study.png")
