"""Structured fuzz of the file formats: a good file with one field replaced by a drawn
value (NaN, inf, huge, tiny, negative, the wrong kind) either loads into something that
works (finite forecasts, finite means, limits that hold) or is refused with one
ArmadaptError naming the file: never a traceback, never a silently broken model."""

from __future__ import annotations

import copy
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.errors import ArmadaptError
from armadapt.scene import Scene

ROOT = Path(__file__).parents[1]
VALUES = st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, 1e-300, 1e300, -1e300, 3, -2, 2**70, True,
                          False, None, "x", "", [], [1.0], {}, {"a": 1}]) | st.floats() | st.integers(-10, 10**6)


def _leaves(doc, path=()):
    """Paths of every value in a JSON/TOML document (lists: every element, and the list)."""
    if isinstance(doc, dict):
        for key, value in doc.items():
            yield from _leaves(value, path + (key,))
    elif isinstance(doc, list) and doc:
        yield path
        for k, value in enumerate(doc[:3]):  # the first few of long arrays (matrices)
            yield from _leaves(value, path + (k,))
    else:
        yield path


def _replaced(doc, path, value):
    out = copy.deepcopy(doc)
    node = out
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return out


def _edited(doc, data, *, toml: bool = False):
    """``doc`` with one drawn field replaced by a drawn value; in TOML, which has no
    null, None leaves the key out instead."""
    path = data.draw(st.sampled_from(sorted(_leaves(doc), key=str)))
    value = data.draw(VALUES)
    changed = _replaced(doc, path, value)
    if toml and value is None:
        node = changed
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return changed


def _write_toml(file: Path, doc) -> bool:
    try:
        file.write_text(tomli_w.dumps(doc))
    except (TypeError, ValueError):  # not expressible in TOML (e.g. a list of mixed kinds)
        return False
    return True


def _toml_edited_and_loaded(source: Path, file: Path, data, load):
    """``source`` (a TOML file) with one drawn field changed, written to ``file`` and
    given to ``load``: what it loads into, or None (not expressible in TOML, or refused
    with an error naming the file)."""
    import tomllib

    if not _write_toml(file, _edited(tomllib.loads(source.read_text()), data, toml=True)):
        return None
    return _loaded_or_refused(load, file)


def _loaded_or_refused(load, file: Path):
    """What ``load(file)`` gives, or None when it refuses with an error naming the file."""
    try:
        return load(file)
    except ArmadaptError as exc:
        assert file.name in str(exc)
        return None


@pytest.fixture(scope="module")
def human_doc():
    p = aa.HumanPredictor()
    rng = np.random.default_rng(0)
    t = 0.0
    for goal in ([0.8, 0.1, 0.2], [0.6, -0.2, 0.1]) * 3:  # reaches between two goals, with pauses
        for _ in range(60):
            t += 0.01
            p.observe(t, np.array(goal) + 0.002 * rng.standard_normal(3))
    return p.to_dict()


def _promp_works(promp: aa.ProMP) -> None:
    z = np.linspace(0.0, 1.0, 50)
    assert np.all(np.isfinite(promp.mean(z))) and np.all(np.isfinite(promp.std(z)))
    assert promp.duration > 0


def _human_works(pred: aa.HumanPredictor) -> None:
    pred.observe(pred.last_time + 0.01 if math.isfinite(pred.last_time) else 100.0, np.array([0.7, 0.0, 0.2]))
    forecast = pred.predict(1.0, 0.05, 20, rng=np.random.default_rng(0))
    assert np.all(np.isfinite(forecast.points)) and np.all(np.isfinite(forecast.radii))


@settings(max_examples=700, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(data=st.data())
def test_a_promp_file_with_one_field_changed_loads_into_a_working_promp_or_is_refused(tmp_path, data):
    doc = json.loads((ROOT / "scenes/pick_place/F_to_E.promp.json").read_text())
    file = tmp_path / "m.promp.json"
    file.write_text(json.dumps(_edited(doc, data)))
    promp = _loaded_or_refused(aa.ProMP.load, file)
    if promp is not None:
        _promp_works(promp)


@settings(max_examples=700, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(data=st.data())
def test_a_human_model_with_one_field_changed_forecasts_or_is_refused(tmp_path, human_doc, data):
    file = tmp_path / "human.json"
    file.write_text(json.dumps(_edited(human_doc, data)))
    pred = _loaded_or_refused(aa.HumanPredictor.load, file)
    if pred is not None:
        _human_works(pred)


@pytest.fixture(scope="module")
def scene_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene")
    shutil.copytree(ROOT / "scenes/pick_place", folder / "pick_place")
    return folder


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(data=st.data())
def test_a_scene_with_one_field_changed_is_sound_or_refused(scene_folder, data):
    scene = _toml_edited_and_loaded(ROOT / "scenes/pick_place.toml", scene_folder / "s.toml", data, Scene.load)
    if scene is None:
        return
    numbers = [scene.base_yaw, *scene.base_position, *scene.dwell, *np.ravel(list(scene.stations.values()))]
    numbers += [v for v in vars(scene.human).values() if isinstance(v, float)]
    numbers += [v for v in vars(scene.adapter).values() if isinstance(v, float)]
    assert all(math.isfinite(v) and abs(v) <= 1e5 for v in numbers)
    assert all(d >= 0 for d in scene.dwell) and scene.adapter.margin >= 0 and scene.simulation.control_rate > 0


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(data=st.data())
def test_a_robot_file_with_one_field_changed_is_a_sound_robot_or_refused(tmp_path, data):
    robot = _toml_edited_and_loaded(ROOT / "robots/panda.toml", tmp_path / "r.toml", data,
                                    lambda f: aa.Robot.load(str(f)))
    if robot is None:
        return
    for limit in (robot.velocity_limit, robot.acceleration_limit, robot.jerk_limit):
        assert np.all(np.isfinite(limit)) and np.all(limit > 0)
    assert np.all(robot.lower < robot.upper) and robot.within_limits(robot.home)


def _run_variant(array: np.ndarray, kind: str, rng) -> np.ndarray:
    a = np.array(array)
    if kind == "strings":
        return a.astype(str)
    if kind == "shape":
        return a.reshape(-1)[: max(a.size - 1, 0)]
    if kind == "reversed":
        return a[::-1].copy()
    if kind == "empty":
        return a[:0]
    b = a.astype(float)
    if b.size:
        b.flat[int(rng.integers(b.size))] = {"nan": np.nan, "inf": np.inf, "huge": 1e300, "negative": -1.0}[kind]
    return b


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(key=st.sampled_from(["t", "q", "qd", "phase", "motion", "status", "hand", "hand_obs", "separation",
                            "replan_t", "prediction_points", "plan_weights", "plan_motion"]),
       kind=st.sampled_from(["nan", "inf", "huge", "negative", "strings", "shape", "reversed", "empty"]),
       seed=st.integers(0, 1000))
def test_a_run_file_with_one_array_changed_exports_or_is_refused(tmp_path, panda, key, kind, seed):
    from helpers import synthetic_run

    from armadapt.ros import export_run
    from armadapt.sim.run import Run

    run = synthetic_run(panda)
    run.arrays[key] = _run_variant(run.arrays[key], kind, np.random.default_rng(seed))
    file = tmp_path / "run.npz"
    run.save(file)
    (tmp_path / "run.mcap").unlink(missing_ok=True)  # the folder is shared by the examples
    try:
        loaded = Run.load(file)
        export_run(loaded, tmp_path / "run.mcap")  # a run that loads can be used
    except ArmadaptError as exc:
        assert file.name in str(exc) or "run " in str(exc)
        assert not (tmp_path / "run.mcap").exists()


def test_a_robot_file_whose_srdf_is_not_a_path_is_refused(tmp_path):
    """Found by the structured fuzz: ``srdf = nan`` was an AttributeError."""
    import tomllib

    doc = tomllib.loads((ROOT / "robots/panda.toml").read_text())
    file = tmp_path / "r.toml"
    assert _write_toml(file, {**doc, "srdf": math.nan})
    with pytest.raises(ArmadaptError, match="r.toml: 'srdf' must be a path"):
        aa.Robot.load(str(file))
