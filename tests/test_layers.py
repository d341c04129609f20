"""What a replay draws: colours, capsule drawing, nearest link."""

from __future__ import annotations

import meshcat
import numpy as np
import pytest
import umsgpack

from armadapt.capsules import segment_distance
from armadapt.viz.layers import N_BINS, SceneObjects, clearance_bin, clearance_rgb, draw_capsule
from armadapt.viz.recording import RecordingWindow


def test_clearance_colours_run_from_red_through_yellow_to_green():
    margin = 0.1
    assert np.allclose(clearance_rgb(0.0, margin), [1.0, 0.0, 0.1])
    assert np.allclose(clearance_rgb(margin, margin), [1.0, 0.85, 0.1])
    assert np.allclose(clearance_rgb(5 * margin, margin), [0.0, 0.85, 0.1])
    bins = clearance_bin(np.linspace(-0.1, 0.5, 200), margin)
    assert bins[0] == 0 and bins[-1] == N_BINS - 1 and np.all(np.diff(bins) >= 0)


def test_drawn_capsule_spans_its_segment():
    window = RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    a, b = np.array([0.1, -0.2, 0.3]), np.array([0.4, 0.5, -0.1])
    draw_capsule(vis["cap"], a, b, 0.05, None)
    cmds = [umsgpack.unpackb(c) for c in window.commands()]
    pose = {c["path"]: np.array(c["matrix"], dtype=float).reshape(4, 4).T for c in cmds if c["type"] == "set_transform"}
    cyl = pose["/meshcat/cap/cylinder"]
    height = [c for c in cmds if c["path"] == "/meshcat/cap/cylinder" and c["type"] == "set_object"][0]
    height = height["object"]["geometries"][0]["height"]
    # three.js cylinders run along y from -h/2 to h/2
    ends = [cyl[:3, :3] @ [0, s * height / 2, 0] + cyl[:3, 3] for s in (-1, 1)]
    assert np.allclose(sorted(map(tuple, ends)), sorted([tuple(a), tuple(b)]), atol=1e-5)
    assert np.allclose(cyl[:3, :3].T @ cyl[:3, :3], np.eye(3), atol=1e-6)
    assert np.allclose(pose["/meshcat/cap/a"][:3, 3], a, atol=1e-6)
    assert np.allclose(pose["/meshcat/cap/b"][:3, 3], b, atol=1e-6)


def test_nearest_body_matches_closed_form_capsule_distances(panda):
    """Against the segment distance of every capsule in the world, body by body."""
    objects = SceneObjects(panda, collision=True)
    rng = np.random.default_rng(5)
    q = rng.uniform(panda.lower, panda.upper, (40, panda.nq))
    hand = rng.uniform([0.2, -0.6, 0.0], [1.0, 0.6, 0.8], (40, 3))
    hand[7] = np.nan
    body, dist = objects.nearest_body(q, hand)
    cc = panda.capsule_clearance
    owner = cc.primitive_body
    for k in range(len(q)):
        if k == 7:
            assert body[k] == -1 and np.isnan(dist[k])
            continue
        a, b = cc.world_segments(q[k])
        d = np.array([segment_distance(hand[k][None], a[i], b[i])[0] - c.radius - 0.06
                      for i, c in enumerate(cc.capsules)])
        per_body = np.array([d[owner == j].min() for j in range(cc.n_bodies)])
        assert body[k] == np.argmin(per_body)
        assert dist[k] == pytest.approx(per_body.min(), abs=1e-9)


def test_every_robot_body_hangs_under_a_drawn_joint(robots):
    for robot in robots.values():
        objects = SceneObjects(robot)
        assert set(int(j) for j in robot.capsule_clearance.body_joint) <= set(objects.joints)
        assert {int(g.parentJoint) for g in robot.visual_model().geometryObjects} <= set(objects.joints)
