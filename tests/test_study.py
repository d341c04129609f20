"""``armadapt study``: the grid, resuming, a real Dask cluster, reproducible runs, and
the paper's statistics checked against their formulas."""

import csv
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armadapt.cli import main
from armadapt.errors import ArmadaptError
from armadapt.sim.runner import simulate
from armadapt.sim.stats import compare_modes
from armadapt.sim.study import WALL_METRICS, Job, grid, parse_param, read_results, run_job, run_study

QUICK = {"simulation.shared_cycles": [1]}


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_params_parse_and_bad_ones_are_refused_before_anything_runs(tmp_path, capsys):
    assert parse_param("adapter.margin=0.08,0.1") == ("adapter.margin", [0.08, 0.1])
    assert parse_param("simulation.shared_cycles=2") == ("simulation.shared_cycles", [2])
    assert parse_param("adapter.ssm=false") == ("adapter.ssm", [False])
    for bad in ("margin=0.1", "adapter.margin", "adapter.margin=", "adapter.margin=nan"):
        with pytest.raises(ArmadaptError, match="--param"):
            parse_param(bad)
    with pytest.raises(ArmadaptError, match="adapter.nope: unknown key"):
        grid("pick_place", 1, ["none"], {"adapter.nope": [1.0]})
    with pytest.raises(ArmadaptError, match="unknown mode 'fast'"):
        grid("pick_place", 1, ["fast"], {})
    out = tmp_path / "study"
    assert main(["study", "pick_place", "--param", "adapter.margin=-1", "-o", str(out)]) == 2
    assert "adapter.margin must be >= 0" in capsys.readouterr().err
    assert not out.exists()  # refused before any run or file


@settings(max_examples=40, deadline=None)
@given(st.text(max_size=30))
def test_any_param_text_parses_or_is_refused_with_an_armadapt_error(text):
    try:
        key, values = parse_param(text)
    except ArmadaptError:
        return
    assert "." in key and values


def test_the_grid_runs_once_resumes_and_reports(tmp_path):
    out = tmp_path / "study"
    params = {**QUICK, "adapter.margin": [0.08, 0.12]}
    first = run_study("pick_place", out, 2, ("none", "temporal"), params, workers=2, log=lambda *_: None)
    assert first["ran"] == 8
    rows = _rows(out / "results.csv")
    assert len(rows) == 8
    assert {(r["mode"], r["seed"], r["adapter.margin"]) for r in rows} == {
        (m, str(s), str(v)) for m in ("none", "temporal") for s in (0, 1) for v in (0.08, 0.12)}
    assert all(float(r["contacts"]) >= 0 and "time_in_margin" in r for r in rows)
    for name in ("table.txt", "metrics.json", "study.png"):
        assert (out / name).stat().st_size > 0
    _stored_p_values_are_kruskal_s(out)
    again = run_study("pick_place", out, 2, ("none", "temporal"), params, workers=2, log=lambda *_: None)
    assert again["ran"] == 0 and len(again["rows"]) == 8  # finished runs are not run again
    # a study killed while writing: one row lost, the last line torn
    lines = (out / "results.csv").read_text().splitlines()
    (out / "results.csv").write_text("\n".join(lines[:-2]) + "\n" + lines[-1][: len(lines[-1]) // 3])
    resumed = run_study("pick_place", out, 2, ("none", "temporal"), params, workers=2, log=lambda *_: None)
    assert resumed["ran"] == 2 and len(_rows(out / "results.csv")) == 8


def _stored_p_values_are_kruskal_s(out):
    """The p-values in metrics.json are scipy.stats.kruskal's over the per-seed values
    in results.csv."""
    import json

    from scipy import stats

    statistics = json.loads((out / "metrics.json").read_text())["statistics"]
    rows = read_results(out / "results.csv")
    checked = 0
    for combo, per_metric in statistics.items():
        for metric, result in per_metric.items():
            groups = [[r[metric] for r in rows if r["params"] == combo and r["mode"] == m]
                      for m in ("none", "temporal")]
            if result["kruskal"]["p"] is None:
                assert len(set(groups[0] + groups[1])) == 1
                continue
            assert result["kruskal"]["p"] == pytest.approx(stats.kruskal(*groups).pvalue)
            checked += 1
    assert checked >= 4


def test_a_dask_cluster_gives_the_same_rows_as_local_processes(tmp_path):
    """A real local Dask cluster (scheduler and two worker processes on 127.0.0.1):
    the rows equal those of this process, bit for bit, but for the replan wall times."""
    from distributed import LocalCluster

    jobs = grid("pick_place", 2, ["hybrid"], QUICK)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        run_study("pick_place", tmp_path / "dask", 2, ("hybrid",), QUICK, cluster=cluster.scheduler_address,
                  log=lambda *_: None)
    remote = {r["seed"]: r for r in read_results(tmp_path / "dask" / "results.csv")}
    for job in jobs:
        here = run_job(job)
        there = remote[job.seed]
        for key, value in here.items():
            if key not in WALL_METRICS and key not in ("scene", "mode", "seed", "params"):
                assert there[key] == float(value), key


def test_a_run_is_the_same_under_load(tmp_path):
    """The solve budgets are counted on the modelled clock: a hybrid run repeated while
    both cores are busy is identical, array for array."""
    job = Job("pick_place", "hybrid", 3, (("simulation.shared_cycles", 1),))
    from armadapt.sim.study import scene_with

    first = simulate(scene_with(job.scene, job.params), job.mode, job.seed)
    burn = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        second = simulate(scene_with(job.scene, job.params), job.mode, job.seed)
    finally:
        for p in burn:
            p.kill()
            p.wait()
    assert set(first.arrays) == set(second.arrays)
    for name in first.arrays:
        assert np.array_equal(first[name], second[name], equal_nan=first[name].dtype.kind == "f"), name
    assert {k: v for k, v in first.metrics.items() if k not in WALL_METRICS} == {
        k: v for k, v in second.metrics.items() if k not in WALL_METRICS}


def _conover_holm(groups):
    """Conover-Iman post hoc after Kruskal-Wallis, written out (Conover 1999, 5.2) with
    Holm's step-down adjustment: the independent check of the library's numbers."""
    from scipy import stats

    values = np.concatenate(groups)
    n, k = len(values), len(groups)
    ranks = stats.rankdata(values)
    split = np.split(ranks, np.cumsum([len(g) for g in groups])[:-1])
    h = stats.kruskal(*groups).statistic
    s2 = (np.sum(ranks**2) - n * (n + 1) ** 2 / 4.0) / (n - 1)
    raw = {}
    for i in range(k):
        for j in range(i + 1, k):
            diff = abs(split[i].mean() - split[j].mean())
            se = np.sqrt(s2 * (n - 1 - h) / (n - k) * (1 / len(groups[i]) + 1 / len(groups[j])))
            raw[(i, j)] = 2 * stats.t.sf(diff / se, n - k)
    order = sorted(raw, key=raw.get)
    adjusted, running = {}, 0.0
    for rank, pair in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * raw[pair]))
        adjusted[pair] = running
    return adjusted


def test_the_statistics_are_kruskal_wallis_and_conover_s_test():
    from scipy import stats

    rng = np.random.default_rng(5)
    groups = [rng.normal(m, 1.0, 6) for m in (0.0, 0.3, 2.0, 2.2)]
    modes = ["none", "spatial", "temporal", "hybrid"]
    by_mode = {m: [{"robot_idle": float(v), "contacts": 0.0} for v in g] for m, g in zip(modes, groups, strict=True)}
    result = compare_modes(by_mode, ("robot_idle", "contacts"))
    assert result["robot_idle"]["kruskal"]["p"] == pytest.approx(stats.kruskal(*groups).pvalue)
    for (i, j), p in _conover_holm(groups).items():
        assert result["robot_idle"]["conover"][modes[i]][modes[j]] == pytest.approx(p, rel=1e-6)
        assert result["robot_idle"]["conover"][modes[j]][modes[i]] == pytest.approx(p, rel=1e-6)
    assert result["contacts"]["kruskal"]["p"] is None  # the same in every run: nothing to test
