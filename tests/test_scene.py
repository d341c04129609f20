import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt._io import data_dir
from armadapt.errors import SceneError
from armadapt.scene import Scene


def test_shipped_scene():
    scene = Scene.load("pick_place")
    assert scene.robot == "panda" and scene.sequence == ("F_to_E", "E_to_F")
    assert set(scene.goals()) == {"B", "C", "D", "E"}
    assert np.allclose(scene.goals()["E"], [0.62, 0.28, 0.10])
    motions = scene.load_motions()
    assert all(isinstance(m, aa.ProMP) for m in motions) and scene.dwell == (1.0, 0.8)
    assert scene.human.dwell["B"] == 1.5 and scene.adapter.margin == 0.10
    assert Scene.load(SCENES / "pick_place.toml").name == "pick_place"


def test_base_pose_moves_world_points_into_the_robot_frame(tmp_path):
    path = _copy(tmp_path)
    text = path.read_text().replace("position = [0.0, 0.0, 0.0]", "position = [1.0, 2.0, 0.0]").replace(
        "yaw = 0.0 ", "yaw = 1.5707963267948966 ")
    path.write_text(text)
    scene = Scene.load(path)
    assert np.allclose(scene.to_robot_frame([1.0, 3.0, 0.5]), [1.0, 0.0, 0.5])


SCENES = data_dir("scenes")


def _copy(tmp_path):
    shutil.copytree(SCENES / "pick_place", tmp_path / "pick_place", dirs_exist_ok=True)
    path = tmp_path / "scene.toml"
    shutil.copy(SCENES / "pick_place.toml", path)
    return path


@pytest.mark.parametrize(
    "old, new, message",
    [
        ('robot = "panda"', 'robut = "panda"', "unknown key 'robut'"),
        ("E = [0.62, 0.28, 0.10]       # the box", "E = [0.62, 0.28]       # the box", "stations.E must be"),
        ('task = [["D", "E"], ["B"], ["C"]]', 'task = [["D", "X"], ["B"], ["C"]]', "unknown station 'X'"),
        ('sequence = ["F_to_E", "E_to_F"]', 'sequence = ["F_to_E", "E_to_G"]', "unknown motion 'E_to_G'"),
        ("dwell = [1.0, 0.8]", "dwell = [1.0]", "one dwell time per motion"),
        ('F_to_E = "pick_place/F_to_E.promp.json"', 'F_to_E = "nope.json"', "ProMP file nope.json not found"),
        ("margin = 0.10", "margin = -0.10", "adapter.margin must be >= 0.0"),
        ("n_particles = 50", "n_particles = 50.5", "adapter.n_particles must be a whole number"),
        ("n_particles = 50", "n_particles = 0", "adapter.n_particles must be a whole number >= 1"),
        ("ssm = true", "ssm = 1", "adapter.ssm must be true or false"),
        ('goal_tolerance = "demonstrated"', "goal_tolerance = -0.01", "adapter.goal_tolerance must be >= 0.0"),
        ('goal_tolerance = "demonstrated"', 'goal_tolerance = "loose"',
         'adapter.goal_tolerance must be "demonstrated"'),
        ("dropout = 0.02", "dropout = 1.5", "human.dropout must be in [0, 1)"),
        ("shared_cycles = 6", "shared_cycles = 6\nwarp = 9", "simulation.warp: unknown key"),
    ],
)
def test_scene_errors_name_file_and_field(tmp_path, old, new, message):
    path = _copy(tmp_path)
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))
    with pytest.raises(SceneError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")) as info:
        Scene.load(path)
    assert str(path) in str(info.value)


def test_motions_arrive_unless_the_scene_frees_them(tmp_path):
    assert Scene.load("pick_place").adapter.goal_tolerance == "demonstrated"
    for text, expected in (("0.01", 0.01), ('"free"', "free"), ('"demonstrated"', "demonstrated")):
        path = _copy(tmp_path)
        path.write_text(path.read_text().replace('goal_tolerance = "demonstrated"', f"goal_tolerance = {text}"))
        assert Scene.load(path).adapter.goal_tolerance == expected


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(SceneError, match="scene file not found"):
        Scene.load(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    with pytest.raises(SceneError, match="not valid TOML"):
        Scene.load(bad)


def test_a_robot_file_is_found_next_to_its_scene_from_any_folder(tmp_path, monkeypatch):
    """A robot TOML named by a scene is relative to the scene file, as its motions are (it
    was looked for in the current folder: ``armadapt simulate cell/scene.toml`` run from
    elsewhere said "robot file not found")."""
    from armadapt.cli import main
    from armadapt.robot import default_package_dirs, resolve_path

    path = _copy(tmp_path)
    robot_file = tmp_path / "robots" / "my_panda.toml"
    robot_file.parent.mkdir()
    robot_file.write_text((data_dir("robots") / "panda.toml").read_text())
    path.write_text(path.read_text().replace('robot = "panda"', 'robot = "robots/my_panda.toml"'))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    scene = Scene.load(path)
    assert scene.robot == str(robot_file.resolve())
    robot = aa.Robot.load(scene.robot)
    assert robot.joint_names == aa.Robot.load("panda").joint_names
    path.write_text(path.read_text().replace("robots/my_panda.toml", "robots/nobody.toml"))
    with pytest.raises(SceneError, match=r"robot file robots/nobody.toml not found \(looked in"):
        Scene.load(path)
    assert main(["simulate", str(path), "-o", str(elsewhere / "run.npz")]) == 2
    assert not (elsewhere / "run.npz").exists()
    # a URDF, next to the scene or by package:// URI
    ur10 = "package://example-robot-data/robots/ur_description/urdf/ur10_robot.urdf"
    urdf = tmp_path / "robots" / "ur10.urdf"
    urdf.write_bytes(resolve_path(ur10, default_package_dirs()).read_bytes())
    path.write_text(path.read_text().replace("robots/nobody.toml", "robots/ur10.urdf"))
    assert Scene.load(path).robot == str(urdf.resolve())
    assert aa.Robot.load(Scene.load(path).robot).nq == 6
    path.write_text(path.read_text().replace("robots/ur10.urdf", ur10))
    assert Scene.load(path).robot == ur10


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["margin", "replan_period", "horizon", "n_particles", "time_budget", "rate",
                            "pause_distance", "learning_cycles", "control_rate"]),
       value=st.one_of(st.integers(-5, 5), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3),
                       st.booleans()))
def test_any_broken_number_is_a_scene_error(tmp_path, key, value):
    path = _copy(tmp_path)
    lines = path.read_text().splitlines()
    literal = {True: "true", False: "false"}.get(value, None) if isinstance(value, bool) else None
    if literal is None:
        literal = repr(value) if not isinstance(value, str) else '"' + value.replace('"', "").replace("\\", "") + '"'
        literal = {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(literal, literal)
    out = [f"{key} = {literal}" if line.split("=")[0].strip() == key else line for line in lines]
    path.write_text("\n".join(out) + "\n")
    try:
        scene = Scene.load(path)
    except SceneError as exc:
        assert str(path) in str(exc)
    else:
        spec = {**vars(scene.adapter), **vars(scene.human), **vars(scene.simulation)}
        assert spec[key] == value and (value > 0 or (key == "learning_cycles" and value == 0))
