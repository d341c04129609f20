"""ROS 2 bags of runs and JointState commands: written with rosbags, read back with it."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from helpers import synthetic_run
from hypothesis import given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.adapter import feasible_rate
from armadapt.cli import main
from armadapt.errors import ArmadaptError, InputError
from armadapt.ros import (
    FORECAST_STEPS,
    PLAN_POINTS,
    TOPIC_FORECAST,
    TOPIC_HAND,
    TOPIC_HAND_TRUE,
    TOPIC_JOINT_STATES,
    TOPIC_PLAN,
    TOPIC_TYPES,
    export_run,
    joint_state,
    read_bag,
    typestore,
)
from armadapt.status import Status, Word


def seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


@pytest.fixture(scope="module")
def run(panda):
    return synthetic_run(panda)


@pytest.fixture(scope="module")
def bag(run, tmp_path_factory):
    path = export_run(run, tmp_path_factory.mktemp("bag") / "run.mcap")
    return path, read_bag(path)


def test_every_topic_has_its_type_and_one_message_per_recorded_thing(bag, run):
    path, topics = bag
    assert path.is_file() and set(topics) == set(TOPIC_TYPES)
    for topic, messages in topics.items():
        assert all(m.__msgtype__ == TOPIC_TYPES[topic] for _, m in messages)
    seen = np.all(np.isfinite(run["hand_obs"]), axis=1)
    assert len(topics[TOPIC_JOINT_STATES]) == len(run["t"])
    assert len(topics[TOPIC_HAND]) == seen.sum() < len(run["t"])  # the unseen steps have no marker message
    assert len(topics[TOPIC_HAND_TRUE]) == seen.sum()  # the synthetic person is unseen where it is not known
    assert len(topics[TOPIC_PLAN]) == len(topics[TOPIC_FORECAST]) == len(run["replan_t"])


def test_joint_states_hold_the_commands_under_the_robots_names_at_the_runs_clock(bag, run, panda):
    _, topics = bag
    messages = topics[TOPIC_JOINT_STATES]
    bag_times = np.array([t for t, _ in messages]) * 1e-9
    stamps = np.array([seconds(m.header.stamp) for _, m in messages])
    np.testing.assert_allclose(stamps, run["t"], atol=1e-9)
    np.testing.assert_allclose(bag_times, run["t"], atol=1e-9)
    assert all(list(m.name) == list(panda.joint_names) for _, m in messages)
    np.testing.assert_array_equal(np.array([m.position for _, m in messages]), run["q"])
    np.testing.assert_array_equal(np.array([m.velocity for _, m in messages]), run["qd"])
    assert all(len(m.effort) == 0 for _, m in messages)


def test_hand_points_are_the_observed_markers_in_the_world_frame(bag, run):
    _, topics = bag
    seen = np.flatnonzero(np.all(np.isfinite(run["hand_obs"]), axis=1))
    got = np.array([[m.point.x, m.point.y, m.point.z] for _, m in topics[TOPIC_HAND]])
    np.testing.assert_array_equal(got, run["hand_obs"][seen])
    np.testing.assert_allclose([seconds(m.header.stamp) for _, m in topics[TOPIC_HAND]], run["t"][seen], atol=1e-9)
    assert {m.header.frame_id for _, m in topics[TOPIC_HAND]} == {"world"}


def test_plans_run_from_the_phase_of_their_replan_to_the_end_at_the_nominal_rate(bag, run, panda):
    _, topics = bag
    motion = aa.ProMP.load(run.header["motion_files"][0])
    rate = feasible_rate(panda, motion)
    for j, (_, msg) in enumerate(topics[TOPIC_PLAN]):
        assert seconds(msg.header.stamp) == pytest.approx(run["replan_t"][j], abs=1e-9)
        assert list(msg.joint_names) == list(panda.joint_names) and len(msg.points) == PLAN_POINTS
        f = int(np.searchsorted(run["t"], run["replan_t"][j]))
        z = run["phase"][f] + rate * np.array([seconds(p.time_from_start) for p in msg.points])
        assert z[0] == pytest.approx(run["phase"][f]) and z[-1] == pytest.approx(1.0, abs=1e-8)
        q = np.array([p.positions for p in msg.points])
        np.testing.assert_allclose(q, motion.trajectory(run["plan_weights"][j], z), atol=1e-8)
        # velocities against the positions' own finite differences in time
        times = np.array([seconds(p.time_from_start) for p in msg.points])
        h = 1e-5  # s
        w, z0 = run["plan_weights"][j], run["phase"][f]
        ahead, behind = motion.trajectory(w, z0 + rate * (times + h)), motion.trajectory(w, z0 + rate * (times - h))
        dq_fd = (ahead - behind) / (2 * h)
        np.testing.assert_allclose(np.array([p.velocities for p in msg.points])[1:-1], dq_fd[1:-1], atol=1e-6)


def test_forecasts_replace_the_last_one_and_hold_its_particles_per_sphere(bag, run):
    _, topics = bag
    marker = typestore().types["visualization_msgs/msg/Marker"]
    replan_t, points = run["replan_t"], run["prediction_points"]
    steps = np.unique(np.rint(np.linspace(0, points.shape[1] - 1, FORECAST_STEPS)).astype(int))
    for j, (_, msg) in enumerate(topics[TOPIC_FORECAST]):
        first, spheres = msg.markers[0], msg.markers[1:]
        assert first.action == marker.DELETEALL
        want = points[j][steps].reshape(-1, 3)
        want = want[np.all(np.isfinite(want), axis=1)]
        if not len(want):  # a replan while the hand was unseen: the old forecast is only cleared
            assert not spheres
            continue
        assert len(spheres) == 1 and spheres[0].type == marker.SPHERE_LIST  # the synthetic forecast: hand only
        got = np.array([[p.x, p.y, p.z] for p in spheres[0].points])
        np.testing.assert_allclose(got, want, atol=1e-6)
        assert len(spheres[0].colors) == len(got)
        assert spheres[0].scale.x == pytest.approx(2 * 0.05)  # no recorded radii: the default
        if j + 1 < len(replan_t):
            assert seconds(spheres[0].lifetime) == pytest.approx(replan_t[j + 1] - replan_t[j], abs=1e-9)


def test_a_folder_name_writes_a_rosbag2_folder_that_ros_tools_read(run, tmp_path):
    out = export_run(run, tmp_path / "run_bag", joint_names=[f"fr3_joint{i}" for i in range(1, 8)])
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert {t["topic_metadata"]["name"] for t in meta["topics_with_message_count"]} == set(TOPIC_TYPES)
    topics = read_bag(out)
    assert list(topics[TOPIC_JOINT_STATES][0][1].name) == [f"fr3_joint{i}" for i in range(1, 8)]
    with pytest.raises(InputError, match="exists already"):
        export_run(run, out)


def test_a_failed_export_leaves_nothing_behind(run, tmp_path):
    broken = aa.Run(dict(run.header), dict(run.arrays))
    broken.arrays["plan_weights"] = broken.arrays["plan_weights"][:, :-1]  # fails after the joint states
    with pytest.raises(ArmadaptError):
        export_run(broken, tmp_path / "run.mcap")
    with pytest.raises(InputError, match="6 joint names for 7 joints"):
        export_run(run, tmp_path / "run.mcap", joint_names=["a", "b", "c", "d", "e", "f"])
    (tmp_path / "keep.mcap").write_bytes(b"old")
    with pytest.raises(ArmadaptError):
        export_run(broken, tmp_path / "keep.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.mcap"]
    assert (tmp_path / "keep.mcap").read_bytes() == b"old"


def test_the_cli_exports_a_simulated_run_that_teach_reads_back(tmp_path, capsys):
    run = aa.simulate("pick_place", "hybrid", 0, shared_cycles=1)
    run.save(tmp_path / "run.npz")
    assert main(["export", str(tmp_path / "run.npz"), "-o", str(tmp_path / "run.mcap")]) == 0
    assert "ROS 2 bag written" in capsys.readouterr().out
    topics = read_bag(tmp_path / "run.mcap")
    forecast = topics[TOPIC_FORECAST][len(topics[TOPIC_FORECAST]) // 2][1]
    radii = run.header["forecast_radii"]
    assert len(forecast.markers) - 1 == len(radii) > 1  # the whole arm: a list per sphere, its size
    assert [m.scale.x for m in forecast.markers[1:]] == pytest.approx([2 * r for r in radii])
    (demo,) = aa.load_demos([tmp_path / "run.mcap"])  # the same reader `teach` uses
    np.testing.assert_array_equal(demo.q, run["q"])
    np.testing.assert_allclose(demo.t, run["t"], atol=1e-9)
    assert main(["export", str(tmp_path / "run.npz"), "-o", str(tmp_path / "run.npz")]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "run.npz"), "-o", str(tmp_path / "x.mcap"), "--joint-names", "a,b"]) == 2
    assert not (tmp_path / "x.mcap").exists()


def test_a_command_becomes_a_joint_state_that_serialises(panda):
    cmd = aa.Command(q=panda.home.copy(), qd=np.linspace(-0.1, 0.1, panda.nq), qdd=np.zeros(panda.nq),
                     phase=0.3, status=Status(Word.EXECUTING))
    msg = cmd.to_joint_state(panda, stamp=12.25, frame_id="base")
    store = typestore()
    back = store.deserialize_cdr(store.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__)
    assert list(back.name) == list(panda.joint_names) and back.header.frame_id == "base"
    np.testing.assert_array_equal(back.position, cmd.q)
    np.testing.assert_array_equal(back.velocity, cmd.qd)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (12, 250_000_000)
    controller = [f"arm_{i}" for i in range(panda.nq)]
    assert list(joint_state(cmd, controller).name) == controller
    for bad, match in ((controller[:-1], "6 joint names"), ("arm", "sequence"), (controller[:-1] + ["arm_0"],
                                                                                  "repeat")):
        with pytest.raises(InputError, match=match):
            joint_state(cmd, bad)
    with pytest.raises(InputError, match="stamp"):
        joint_state(cmd, panda, stamp=-1.0)


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=0.0, max_value=4e9, allow_nan=False))
def test_stamps_split_into_seconds_and_nanoseconds_exactly(t):
    from armadapt.ros import _stamp

    stamp = _stamp(typestore().types, t)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert stamp.sec * 1_000_000_000 + stamp.nanosec == int(round(t * 1e9))
