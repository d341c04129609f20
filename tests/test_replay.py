"""Replays of run files: every drawn object, every recorded step, checked against the run."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import umsgpack
from helpers import synthetic_run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_recording import network_urls

from armadapt import ProMP
from armadapt.capsules import segment_distance
from armadapt.cli import main
from armadapt.errors import ArmadaptError, RunFileError
from armadapt.viz.layers import TRAIL, TRAIL_SPACING, SceneObjects, clearance_bin
from armadapt.viz.recording import decode_payload
from armadapt.viz.replay import FORECAST_STEPS, PLAN_SAMPLES, build_recording, motion_files, write_html

ROOT = "/meshcat/"


@pytest.fixture(scope="module")
def run(panda):
    return synthetic_run(panda)


@pytest.fixture(scope="module")
def built(run):
    window, timeline = build_recording(run)
    commands = [umsgpack.unpackb(c) for c in window.commands()]
    clips = {a["path"][len(ROOT):]: {t["name"]: t for t in a["clip"]["tracks"]}
             for a in commands[-1]["animations"]}
    return window, commands, clips


def floats(ext, width=None):
    a = np.frombuffer(ext.data, np.float32).astype(float)
    return a if width is None else a.reshape(-1, width)


def held(track, times):
    """Value of a held (boolean) track at ``times``."""
    keys = floats(track["times"])
    idx = np.searchsorted(keys, times + 1e-6, side="right") - 1
    return np.array(track["values"])[np.maximum(idx, 0)] & (idx >= 0)


def frame_times(run):
    return np.asarray(run["t"]) - run["t"][0]


def test_the_animation_is_the_last_command_and_binds_to_drawn_nodes(built):
    _, commands, clips = built
    assert commands[-1]["type"] == "set_animation"
    drawn = {c["path"][len(ROOT):] for c in commands if c["type"] in ("set_object", "set_transform")}
    for path in clips:
        assert any(d == path or d.startswith(path + "/") for d in drawn), path


def test_robot_hand_and_trail_have_one_key_per_recorded_step(run, built, panda):
    _, _, clips = built
    n = len(run["t"])
    objects = SceneObjects(panda)
    paths = [objects.joint_path(j) for j in objects.joints] + [SceneObjects.HAND]
    paths += [SceneObjects.trail_path(k) for k in range(TRAIL)]
    for path in paths:
        times = floats(clips[path][".position"]["times"])
        assert len(times) == n, path
        assert np.allclose(times, frame_times(run), atol=1e-5)
    for j in objects.joints:
        assert len(floats(clips[objects.joint_path(j)][".quaternion"]["values"], 4)) == n


def test_joint_tracks_are_pinocchio_joint_placements(run, built, panda):
    _, _, clips = built
    data = panda.model.createData()
    for f in range(0, len(run["t"]), 7):
        pin.forwardKinematics(panda.model, data, run["q"][f])
        for j in SceneObjects(panda).joints:
            track = clips[SceneObjects.joint_path(j)]
            pos = floats(track[".position"]["values"], 3)[f]
            x, y, z, w = floats(track[".quaternion"]["values"], 4)[f]
            assert np.allclose(pos, data.oMi[j].translation, atol=1e-5)
            assert np.allclose(pin.Quaternion(w, x, y, z).toRotationMatrix(), data.oMi[j].rotation, atol=1e-5)


def test_hand_is_drawn_where_seen_and_its_trail_lags_behind(run, built):
    _, _, clips = built
    t = np.asarray(run["t"])
    hand = np.asarray(run["hand"])
    seen = np.all(np.isfinite(hand), axis=1)
    track = clips[SceneObjects.HAND]
    assert np.array_equal(held(track[".visible"], frame_times(run)), seen)
    assert np.allclose(floats(track[".position"]["values"], 3)[seen], hand[seen], atol=1e-6)
    for k in range(TRAIL):
        drawn = floats(clips[SceneObjects.trail_path(k)][".position"]["values"], 3)
        for f in range(len(t)):
            target = t[f] - (k + 1) * TRAIL_SPACING
            i = next((i for i in range(len(t)) if t[i] >= target - 1e-12), len(t) - 1)
            i = max(j for j in range(i + 1) if seen[j]) if any(seen[: i + 1]) else int(np.argmax(seen))
            assert np.allclose(drawn[f], hand[i], atol=1e-6), (k, f)


def test_exactly_the_nearest_link_is_highlighted_in_the_colour_of_the_separation(run, built, panda):
    _, _, clips = built
    objects = SceneObjects(panda)
    halos = {p: tr[".visible"] for p, tr in clips.items() if "/halo/" in p}
    cc = panda.capsule_clearance
    hand = np.asarray(run["hand"])
    for f, tf in enumerate(frame_times(run)):
        lit = [p for p, track in halos.items() if held(track, np.array([tf]))[0]]
        if not np.all(np.isfinite(hand[f])):
            assert lit == []
            continue
        a, b = cc.world_segments(run["q"][f])
        d = [segment_distance(hand[f][None], a[i], b[i])[0] - c.radius for i, c in enumerate(cc.capsules)]
        body = int(cc.primitive_body[int(np.argmin(d))])
        colour = int(clearance_bin(run["separation"][f], 0.1))
        assert lit == [objects.halo_path(body, colour)], f


def test_forecast_and_plan_show_from_each_replan_until_the_next(run, built, panda):
    _, commands, clips = built
    times = frame_times(run)
    starts = np.asarray(run["replan_t"]) - run["t"][0]
    objects = {c["path"][len(ROOT):]: c for c in commands if c["type"] == "set_object"}
    motion = ProMP.load(motion_files(run)[0])
    for i, start in enumerate(starts):
        end = starts[i + 1] if i + 1 < len(starts) else start + 2.5 * np.median(np.diff(starts))
        expected = (times >= start - 1e-9) & (times < end - 1e-9)
        plan = SceneObjects.plan_path(i)
        assert np.array_equal(held(clips[plan][".visible"], times), expected), i
        f = int(np.searchsorted(run["t"], run["replan_t"][i]))
        tool = panda.tool_position(motion.trajectory(run["plan_weights"][i],
                                                     np.linspace(run["phase"][f], 1, PLAN_SAMPLES)))
        geometry = objects[f"{plan}/line"]["object"]["geometries"][0]
        assert np.allclose(floats(geometry["data"]["attributes"]["position"]["array"], 3), tool, atol=1e-5)
        pts = np.asarray(run["prediction_points"][i], dtype=float)  # (steps, particles, 3)
        cloud = SceneObjects.prediction_path(i)
        if not np.all(np.isfinite(pts)):
            assert cloud not in clips  # an unseen hand has no forecast to draw
            continue
        assert np.array_equal(held(clips[cloud][".visible"], times), expected)
        geometry = objects[cloud]["object"]["geometries"][0]
        steps = np.unique(np.rint(np.linspace(0, len(pts) - 1, FORECAST_STEPS)).astype(int))
        assert steps[0] == 0 and steps[-1] == len(pts) - 1  # first and last forecast time kept
        drawn = floats(geometry["data"]["attributes"]["position"]["array"], 3)
        assert np.allclose(drawn, pts[steps].reshape(-1, 3), atol=1e-6)


def test_the_taught_path_shows_while_its_motion_runs(run, built):
    _, _, clips = built
    running = np.asarray(run["status"]) == 0
    assert np.array_equal(held(clips[SceneObjects.nominal_path(0)][".visible"], frame_times(run)), running)


def test_collision_view_draws_the_capsules_and_no_meshes(run, panda):
    window, _ = build_recording(run, collision=True)
    paths = [umsgpack.unpackb(c)["path"] for c in window.commands()]
    for i, cap in enumerate(panda.capsule_clearance.capsules):
        assert f"{ROOT}{SceneObjects.joint_path(cap.joint)}/capsules/{i}/a" in paths
    assert not [p for p in paths if "/visual/" in p]


def test_html_replay_is_one_self_contained_file(run, tmp_path):
    out = write_html(run, tmp_path / "replay.html", stride=2)
    page = out.read_text()
    assert not network_urls(page)
    commands = decode_payload(page)
    assert commands[-1]["type"] == "set_animation"
    for c in commands:
        if c["type"] == "set_object" and c["object"]["object"].get("type") == "_meshfile_object":
            assert not network_urls(c["object"]["object"]["data"])  # the Collada meshes are inlined too
            assert all(not r or r.startswith("data:") for r in c["object"]["object"]["resources"].values())
    hand = [a for a in commands[-1]["animations"] if a["path"].endswith("armadapt/hand")][0]
    assert len(floats(hand["clip"]["tracks"][0]["times"])) == len(run["t"][::2])
    assert list(tmp_path.iterdir()) == [out]


def test_a_run_whose_motion_files_moved_uses_the_shipped_scene(run, tmp_path):
    moved = type(run)(dict(run.header, motion_files=[str(tmp_path / "gone" / "F_to_E.promp.json")]), run.arrays)
    assert motion_files(moved)[0].name == "F_to_E.promp.json" and motion_files(moved)[0].is_file()
    lost = type(run)(dict(run.header, motion_files=[str(tmp_path / "nowhere.promp.json")]), run.arrays)
    with pytest.raises(RunFileError, match="nowhere.promp.json"):
        build_recording(lost)


def test_play_command_writes_html_and_refuses_bad_input(run, tmp_path, capsys):
    path = tmp_path / "run.npz"
    run.save(path)
    assert main(["play", str(path), "--html", str(tmp_path / "r.html")]) == 0
    assert (tmp_path / "r.html").stat().st_size > 1e5
    assert main(["play", str(tmp_path / "missing.npz"), "--html", str(tmp_path / "x.html")]) == 2
    assert "run file not found" in capsys.readouterr().err
    assert main(["play", str(path), "--html", str(tmp_path / "no" / "dir" / "x.html")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["play", str(path), "--screenshot", str(tmp_path / "x.png")]) == 2
    assert "need --html" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.html", "run.npz"]
    with pytest.raises(SystemExit) as exc:
        main(["play", str(path), "--speed", "-1"])
    assert exc.value.code == 2


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=300))
def test_garbage_run_files_fail_cleanly_and_write_nothing(tmp_path_factory, blob):
    folder = tmp_path_factory.mktemp("garbage")
    bad = folder / "run.npz"
    bad.write_bytes(blob)
    with pytest.raises(ArmadaptError):
        write_html(bad, folder / "out.html")
    assert sorted(p.name for p in folder.iterdir()) == ["run.npz"]


def test_a_run_without_steps_is_refused(run, tmp_path):
    empty = type(run)(run.header, {k: v[:0] for k, v in run.arrays.items()})
    with pytest.raises(RunFileError, match="no recorded steps"):
        write_html(empty, tmp_path / "out.html")
    assert not (tmp_path / "out.html").exists()


def test_a_run_of_another_robot_is_refused_by_name(run, tmp_path):
    wrong = type(run)(run.header, dict(run.arrays, q=run["q"][:, :6]))
    with pytest.raises(RunFileError, match=r"run q has shape \(60, 6\), robot panda needs \(60, 7\)"):
        write_html(wrong, tmp_path / "out.html")


def test_the_persons_arm_is_drawn_along_the_recorded_elbow_and_shoulder(panda):
    """A run with an arm: forearm and upper-arm capsules whose frames start at the wrist
    and the elbow and whose y axes point to the elbow and the shoulder, every step."""
    from armadapt.scene import Scene
    from armadapt.sim.human import HumanParams, SimulatedHuman

    run = synthetic_run(panda)
    human = SimulatedHuman(Scene.load("pick_place").goals(), [["B"], ["C"]], HumanParams(shoulder=(1.25, 0.18, 0.3)),
                           rng=2)
    arms = np.array([human.arm(t) for t in run["t"]])  # (F, 3, 3): shoulder, elbow, wrist
    run.arrays.update(hand=arms[:, 2], elbow=arms[:, 1], shoulder=arms[:, 0])
    window, _ = build_recording(run)
    commands = [umsgpack.unpackb(c) for c in window.commands()]
    clips = {a["path"][len(ROOT):]: {t["name"]: t for t in a["clip"]["tracks"]} for a in commands[-1]["animations"]}
    for name, start, end in (("forearm", arms[:, 2], arms[:, 1]), ("upper_arm", arms[:, 1], arms[:, 0])):
        track = clips[SceneObjects.limb_path(name)]
        assert np.allclose(floats(track[".position"]["values"], 3), start, atol=1e-5)
        for f in range(0, len(start), 9):
            x, y, z, w = floats(track[".quaternion"]["values"], 4)[f]
            axis = pin.Quaternion(w, x, y, z).toRotationMatrix()[:, 1]
            along = (end[f] - start[f]) / np.linalg.norm(end[f] - start[f])
            assert np.allclose(axis, along, atol=1e-4)
    drawn = {c["path"][len(ROOT):] for c in commands if c["type"] == "set_object"}
    assert any(p.startswith(SceneObjects.limb_path("forearm") + "/") for p in drawn)


def test_the_cell_s_obstacles_and_the_seated_body_are_drawn_where_they_are(panda):
    """Obstacles recorded in a run's header (a box of the cell, the person's torso and
    head) are drawn at their poses: the capsule as a cylinder and two balls."""
    from armadapt.obstacle import Obstacle
    from armadapt.scene import Scene

    run = synthetic_run(panda)
    shelf = Obstacle.box((0.3, 0.2, 0.1), [0.4, -0.3, 0.05], [0.0, 0.0, 0.4], "shelf")
    run.header["obstacles"] = [shelf.record()] + [o.record() for o in Scene.load("pick_place").person_obstacles()]
    window, _ = build_recording(run)
    commands = [umsgpack.unpackb(c) for c in window.commands()]
    poses = {c["path"][len(ROOT):]: np.array(c["matrix"], dtype=float).reshape(4, 4).T
             for c in commands if c["type"] == "set_transform"}
    drawn = {c["path"][len(ROOT):] for c in commands if c["type"] == "set_object"}
    for k, record in enumerate(run.header["obstacles"]):
        node = f"{SceneObjects.OBSTACLES}/{k}"
        assert np.allclose(poses[node][:3, 3], record["position"]) and np.allclose(poses[node][:3, :3],
                                                                                   record["rotation"])
    torso = f"{SceneObjects.OBSTACLES}/1/shape"
    assert {torso + "/a", torso + "/b", torso + "/cylinder", f"{SceneObjects.OBSTACLES}/0/shape"} <= drawn
