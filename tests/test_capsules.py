import numpy as np
import pytest

from armadapt.capsules import Capsule, capsules_from_primitives, fit_capsule, segment_distance


@pytest.mark.parametrize("seed", range(5))
def test_fitted_capsule_encloses_points_and_is_tight(seed):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    # points inside a known capsule of radius 0.05 and length 0.4 (plus noise in shape)
    t = rng.uniform(-0.2, 0.2, 2000)
    perp = rng.normal(size=(2000, 3))
    perp -= (perp @ axis)[:, None] * axis
    perp *= (rng.uniform(0, 0.05, 2000) / np.linalg.norm(perp, axis=1))[:, None]
    pts = t[:, None] * axis + perp + rng.normal(size=3)
    a, b, r = fit_capsule(pts)
    assert np.all(segment_distance(pts, a, b) <= r)
    assert r < 0.06 and np.linalg.norm(b - a) < 0.45
    assert abs(abs((b - a) @ axis) / np.linalg.norm(b - a)) > 0.99


def test_blob_gets_a_sphere_like_capsule():
    rng = np.random.default_rng(9)
    pts = rng.normal(size=(500, 3))
    pts /= np.linalg.norm(pts, axis=1)[:, None]
    a, b, r = fit_capsule(0.1 * pts)
    assert np.all(segment_distance(0.1 * pts, a, b) <= r)
    assert r < 0.105 and np.linalg.norm(b - a) < 0.03


def test_cylinder_with_end_spheres_becomes_one_capsule():
    pose = np.eye(4)
    pose[:3, 3] = [0, 0, -0.1915]
    s1, s2 = np.eye(4), np.eye(4)
    s1[:3, 3] = [0, 0, -0.05]
    s2[:3, 3] = [0, 0, -0.333]
    caps = capsules_from_primitives("link1", 1, [("cylinder", pose, (0.09, 0.283)), ("sphere", s1, (0.09,)),
                                                 ("sphere", s2, (0.09,))])
    assert len(caps) == 1
    cap = caps[0]
    assert cap.radius == pytest.approx(0.09) and np.linalg.norm(cap.b - cap.a) == pytest.approx(0.283)
    lone = capsules_from_primitives("x", 1, [("sphere", s1, (0.05,))])
    assert len(lone) == 1 and np.array_equal(lone[0].a, lone[0].b)


def test_capsule_distance_to_points():
    cap = Capsule("b", 0, np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.1)
    d = cap.distance_to_points(np.array([[0.3, 0, 0.5], [0, 0, 1.5], [0, 0, 0.5]]))
    assert np.allclose(d, [0.2, 0.4, -0.1])
