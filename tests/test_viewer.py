"""The live viewer: a real meshcat server, started and stopped inside the test."""

from __future__ import annotations

import base64
import re
import urllib.error
import urllib.request

import numpy as np
import pytest
import umsgpack
from helpers import synthetic_run

from armadapt import Prediction
from armadapt.errors import ArmadaptError
from armadapt.viz.layers import SceneObjects
from armadapt.viz.replay import play
from armadapt.viz.viewer import Viewer


def server_scene(viewer) -> list[dict]:
    """What the meshcat server holds, decoded from its static page."""
    page = viewer.vis.static_html()
    return [umsgpack.unpackb(base64.b64decode(b)) for b in re.findall(r"base64,([A-Za-z0-9+/=]+)\"", page)]


def transform_of(scene, path):
    matrix = [c["matrix"] for c in scene if c["type"] == "set_transform" and c["path"] == f"/meshcat/{path}"]
    return np.array(matrix[-1], dtype=float).reshape(4, 4).T


def visible(scene, path) -> bool | None:
    flags = [c["value"] for c in scene if c["type"] == "set_property" and c["path"] == f"/meshcat/{path}"
             and c["property"] == "visible"]
    return flags[-1] if flags else None


@pytest.fixture(scope="module")
def viewer(panda):
    v = Viewer(panda, goals=np.array([[0.6, 0.3, 0.1]]))
    yield v
    v.close()


def test_the_server_serves_the_viewer_page(viewer):
    assert viewer.server_process.poll() is None
    with urllib.request.urlopen(viewer.url, timeout=10) as page:
        assert b"MeshCat" in page.read()


def test_show_places_joints_hand_and_the_nearest_links_halo(viewer, panda):
    q = panda.home
    hand = panda.tool_position(q[None])[0] + [0.0, 0.0, -0.12]
    viewer.show(q, hand=hand, t=0.0)
    scene = server_scene(viewer)
    for j in viewer.objects.joints:
        pose = transform_of(scene, SceneObjects.joint_path(j))
        rots, origins = panda.chain.forward(q)
        assert np.allclose(pose[:3, 3], origins[0, j], atol=1e-5)
        assert np.allclose(pose[:3, :3], rots[0, j], atol=1e-5)
    assert np.allclose(transform_of(scene, SceneObjects.HAND)[:3, 3], hand, atol=1e-5)
    body, _ = viewer.objects.nearest_body(q[None], hand[None])
    lit = [c["path"] for c in scene if c["type"] == "set_property" and "/halo/" in c["path"] and c["value"]]
    assert lit and all(f"/halo/{panda.capsule_clearance.body_names[body[0]]}/" in p for p in lit)


def test_an_unseen_hand_hides_it_and_every_halo(viewer, panda):
    viewer.show(panda.home, hand=None, t=1.0)
    scene = server_scene(viewer)
    assert visible(scene, SceneObjects.HAND) is False
    assert viewer._halo is None


def test_prediction_and_plan_are_drawn_and_hidden(viewer, panda):
    rng = np.random.default_rng(0)
    pred = Prediction(0.0, np.array([0.0, 0.5]), rng.normal([0.7, 0.2, 0.3], 0.05, (2, 30, 3)), 0.08)
    plan = np.linspace(panda.home, panda.home + 0.2, 10)
    viewer.show(panda.home, hand=[0.7, 0.2, 0.3], prediction=pred, plan=plan, t=2.0)
    scene = server_scene(viewer)
    cloud = [c for c in scene if c["type"] == "set_object" and c["path"] == "/meshcat/armadapt/prediction/current"]
    position = cloud[-1]["object"]["geometries"][0]["data"]["attributes"]["position"]["array"]
    assert np.frombuffer(position.data, np.float32).size == 2 * 30 * 3
    line = [c for c in scene if c["path"] == "/meshcat/armadapt/plan/current/line" and c["type"] == "set_object"]
    drawn = np.frombuffer(line[-1]["object"]["geometries"][0]["data"]["attributes"]["position"]["array"].data,
                          np.float32).reshape(-1, 3)
    assert np.allclose(drawn, panda.tool_position(plan), atol=1e-5)
    viewer.show(panda.home, hand=[0.7, 0.2, 0.3], t=2.1)
    scene = server_scene(viewer)
    assert visible(scene, "armadapt/prediction/current") is False
    assert visible(scene, "armadapt/plan/current") is False


def test_bad_input_is_named(viewer):
    with pytest.raises(ArmadaptError, match="q must have 7 entries"):
        viewer.show(np.zeros(6))
    with pytest.raises(ArmadaptError, match="prediction points"):
        viewer.show(np.zeros(7), hand=[0.5, 0, 0.3], prediction=np.zeros((4, 2)))


def test_close_stops_the_server(panda):
    v = Viewer(panda)
    proc, url = v.server_process, v.url
    v.show(panda.home, hand=[0.6, 0.0, 0.3])
    v.close()
    assert proc.poll() is not None
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(url, timeout=2)
    v.close()  # idempotent
    with pytest.raises(ArmadaptError, match="closed"):
        v.show(panda.home)


def test_play_streams_a_run_into_a_viewer(viewer, panda):
    run = synthetic_run(panda)
    lines = []
    play(run, speed=20.0, viewer=viewer, wait_for_browser=False, log=lines.append)
    assert viewer.server_process.poll() is None  # a viewer passed in stays open
    scene = server_scene(viewer)
    assert np.allclose(transform_of(scene, SceneObjects.HAND)[:3, 3], run["hand"][-1], atol=1e-5)
    rots, origins = panda.chain.forward(run["q"][-1])
    assert np.allclose(transform_of(scene, SceneObjects.joint_path(7))[:3, 3], origins[0, 7], atol=1e-5)
    assert lines and "played 0.6 s of spatial at speed 20" in lines[-1]
