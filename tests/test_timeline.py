"""Keyframe tracks: quaternions against Pinocchio, held tracks, the lowered command."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armadapt.viz.timeline import Timeline, change_keys, quaternions_xyzw


def _rotation(axis, angle):
    return pin.exp3(np.asarray(axis, dtype=float) / np.linalg.norm(axis) * angle)


def test_quaternions_match_pinocchio_on_random_rotations():
    rng = np.random.default_rng(3)
    rots = np.array([pin.exp3(rng.normal(size=3) * rng.uniform(0, 3)) for _ in range(200)])
    q = quaternions_xyzw(rots)
    for r, mine in zip(rots, q, strict=True):
        ref = pin.Quaternion(r).coeffs()  # x, y, z, w
        ref = ref if ref[3] >= 0 else -ref
        assert np.allclose(mine, ref, atol=1e-12)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -2, 3)])
def test_half_turns_take_every_branch(axis):
    """At 180 degrees w = 0 and the largest component is x, y or z."""
    r = _rotation(axis, np.pi)
    q = quaternions_xyzw(r[None])[0]
    assert np.allclose(pin.Quaternion(q[3], q[0], q[1], q[2]).toRotationMatrix(), r, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-10, 10), min_size=3, max_size=3), st.floats(0, 2 * np.pi))
def test_quaternion_gives_back_its_rotation(axis, angle):
    if np.linalg.norm(axis) < 1e-6:
        axis = [0.0, 0.0, 1.0]
    r = _rotation(axis, angle)
    q = quaternions_xyzw(r[None])[0]
    assert abs(np.linalg.norm(q) - 1) < 1e-12 and q[3] >= 0
    assert np.allclose(pin.Quaternion(q[3], q[0], q[1], q[2]).toRotationMatrix(), r, atol=1e-9)


def test_change_keys_keep_the_first_sample_and_every_change():
    times = np.arange(8) * 0.1
    flags = [False, False, True, True, False, True, True, True]
    keys, values = change_keys(times, flags)
    assert np.allclose(keys, [0.0, 0.2, 0.4, 0.5])
    assert values == [False, True, False, True]
    held = np.array(values)[np.searchsorted(keys, times, side="right") - 1]
    assert held.tolist() == flags


def test_lowered_tracks_are_float32_arrays_with_one_key_per_time():
    times = np.linspace(0, 1, 11)
    line = Timeline(times, root="/meshcat")
    positions = np.column_stack([times, 2 * times, np.zeros(11)])
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (11, 1))
    line.transform("a/b", positions, quats)
    line.visible("a/c", times > 0.5)
    cmd = line.lower()
    assert cmd["type"] == "set_animation"
    clips = {a["path"]: a["clip"] for a in cmd["animations"]}
    assert set(clips) == {"/meshcat/a/b", "/meshcat/a/c"}
    assert len({c["uuid"] for c in clips.values()}) == 2  # three.js shares bindings between equal uuids
    pos, quat = clips["/meshcat/a/b"]["tracks"]
    assert pos["name"] == ".position" and quat["name"] == ".quaternion"
    assert np.allclose(np.frombuffer(pos["times"].data, np.float32), times)
    assert np.allclose(np.frombuffer(pos["values"].data, np.float32).reshape(-1, 3), positions)
    assert np.frombuffer(quat["values"].data, np.float32).reshape(-1, 4).shape == (11, 4)
    vis = clips["/meshcat/a/c"]["tracks"][0]
    assert vis["type"] == "boolean" and vis["values"] == [False, True]


def test_transform_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="positions must be"):
        Timeline(np.arange(3)).transform("x", np.zeros((2, 3)))
