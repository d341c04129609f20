"""Spatial deformation, checked densely (10x the waypoints) with the mesh model."""

import numpy as np
import pytest

import armadapt as aa
from armadapt.adapt.reference import solve_slsqp
from armadapt.adapt.spatial import SpatialDeformer
from armadapt.bench.crossing import _reach, crossing_prediction, crossing_scenes
from helpers import dense_clearance

MARGIN = 0.10
SLACK = 1e-3  # the capsules hold the meshes to within this (robot tests)


@pytest.fixture(scope="module")
def promp():
    return aa.ProMP.load("scenes/pick_place/F_to_E.promp.json")


@pytest.fixture(scope="module")
def deformer(panda, promp):
    # a generous budget: tests check results, not speed (the bench does)
    return SpatialDeformer(panda, promp, margin=MARGIN, time_budget=5.0, max_iterations=40)


def _ee_path(panda, promp, n=61):
    return panda.tool_position(promp.mean(np.linspace(0, 1, n)))


def _assert_safe(panda_mesh, promp, d, phase, rate, pred):
    dense = dense_clearance(panda_mesh, promp, d.weights, phase, rate, pred)
    assert d.status == "deformed"
    assert d.min_clearance >= MARGIN - 1e-9
    assert dense.min() >= MARGIN - SLACK
    return dense


def test_static_sphere_on_the_end_effector_path(panda, panda_mesh, promp, deformer):
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static(_ee_path(panda, promp)[30] + [0, 0, -0.1], 0.08, horizon=3.5, dt=0.05)
    before = dense_clearance(panda_mesh, promp, promp.mu_w, 0.0, rate, pred)
    assert before.min() < MARGIN - 0.05  # the taught motion runs into it
    d = deformer.solve(0.0, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, d, 0.0, rate, pred)


def test_sphere_near_the_elbow_only(panda, panda_mesh, promp, deformer):
    rate = 1.0 / promp.duration
    centre = np.array([-0.2, 0.06, 0.74])  # behind the elbow as it swings over the base
    assert np.linalg.norm(_ee_path(panda, promp) - centre, axis=1).min() > 0.6
    pred = aa.Prediction.static(centre, 0.06, horizon=3.5, dt=0.05)
    before = panda.clearance_batch(promp.mean(np.linspace(0, 1, 61)), [centre], 0.06)
    worst = np.unravel_index(np.argmin(before.distance), before.distance.shape)
    assert before.min < MARGIN and panda.body_names[worst[1]] not in ("panda_hand", "panda_leftfinger",
                                                                      "panda_rightfinger", "panda_link7")
    d = deformer.solve(0.0, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, d, 0.0, rate, pred)


def test_particle_cloud_crossing_over_time(panda, panda_mesh, promp, deformer):
    rate = 1.0 / promp.duration
    path = crossing_scenes(promp, panda, 3, seed=5)[1]
    rng = np.random.default_rng(7)
    t0 = 0.4  # the hand is forecast to reach across the path about a second from now
    phase = t0 * rate
    pred = crossing_prediction(t0, path, rng)  # 50 particles x 20 steps
    assert pred.points.shape == (20, 50, 3)
    before = dense_clearance(panda, promp, promp.mu_w, phase, rate, pred)  # the model the deformer keeps
    assert before.min() < MARGIN
    d = deformer.solve(phase, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, d, phase, rate, pred)


def test_constraints_are_time_indexed(panda, promp, deformer):
    """A hand reaching into the path now, where the arm will only be a second later, needs
    no change; the same particles held for the whole horizon would."""
    rate = 1.0 / promp.duration
    z = np.linspace(0, 1, 60)
    ee = panda.tool_position(promp.mean(z))
    tangent = ee[49] - ee[47]
    across = -np.abs([tangent[1], -tangent[0], 0.0]) * np.sign(tangent[1])
    across /= np.linalg.norm(across)
    point = ee[48] - [0.0, 0.0, 0.07]
    phase = 0.45
    t0 = phase * promp.duration
    pred = crossing_prediction(t0, lambda t: point + across * _reach(t - t0), np.random.default_rng(7))
    d = deformer.solve(phase, promp.mu_w, pred, rate)
    assert d.status == "clear"
    frozen = aa.Prediction(pred.t0, pred.times, np.broadcast_to(pred.all_points(), (20, 1000, 3)), pred.radius)
    assert deformer.problem(phase, promp.mu_w, frozen, rate).evaluate(promp.mu_w).violation > 0.05


def test_continuity_and_limits_hold_everywhere(panda, promp, deformer):
    rate = 1.0 / promp.duration
    phase = 0.3
    pred = aa.Prediction.static(_ee_path(panda, promp)[36] + [0.0, 0.0, -0.08], 0.08, t0=1.0, horizon=3.0)
    d = deformer.solve(phase, promp.mu_w, pred, rate)
    assert d.status == "deformed"
    wm = promp.weight_matrix(d.weights)
    assert np.abs(promp.trajectory(d.weights, [phase]) - promp.mean([phase])).max() <= 1e-3 + 1e-6
    assert (np.abs(promp.trajectory(d.weights, [phase], 1) - promp.mean_velocity([phase])).max() * rate
            <= 1e-2 + 1e-6)
    z = np.linspace(phase, 1.0, 1000)
    q = promp.trajectory(d.weights, z)
    qd = promp.trajectory(d.weights, z, 1) * rate
    assert np.all(q >= panda.lower) and np.all(q <= panda.upper)
    assert np.all(np.abs(qd) <= panda.velocity_limit)
    assert wm.shape == (7, 7)


def test_diag_deviates_less_than_full_away_from_the_obstacle(panda, promp):
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static(_ee_path(panda, promp)[30] + [0, 0, -0.1], 0.08, horizon=3.5, dt=0.05)
    results = {}
    for cov in ("diag", "full"):
        d = SpatialDeformer(panda, promp, covariance=cov, time_budget=5.0, max_iterations=40,
                            init_from_demos=False).solve(0.0, promp.mu_w, pred, rate)
        assert d.status == "deformed"
        results[cov] = d
    # deviation in joint space where the obstacle is far: the first and last fifth of the motion
    z = np.concatenate([np.linspace(0, 0.2, 40), np.linspace(0.8, 1.0, 40)])
    dev = {c: np.abs(promp.trajectory(r.weights, z) - promp.mean(z)).max() for c, r in results.items()}
    assert dev["diag"] < dev["full"]


def test_far_obstacle_is_clear_and_swallowed_arm_is_infeasible(panda, promp, deformer):
    rate = 1.0 / promp.duration
    far = aa.Prediction.static([2.0, 2.0, 2.0], 0.1, horizon=3.0)
    d = deformer.solve(0.2, promp.mu_w, far, rate)
    assert d.status == "clear" and d.iterations == 0
    assert np.array_equal(d.weights, promp.mu_w) and d.min_clearance > 1.0
    hand = panda.tool_position(promp.mean([0.2])[0])
    inside = aa.Prediction.static(hand, 0.15, t0=0.0, horizon=3.0)
    d = deformer.solve(0.2, promp.mu_w, inside, rate)
    assert d.status == "infeasible"
    assert d.min_clearance < 0  # honest: the arm is inside the sphere
    q = promp.trajectory(d.weights, [0.2])[0]
    assert d.min_clearance <= panda.clearance(q, [hand], 0.15).min + 1e-9  # a lower bound, not a guess


@pytest.mark.parametrize("offset", [(0.0, 0.0, -0.1), (0.0, 0.06, -0.08)])
def test_slsqp_reference_reaches_no_better_objective(panda, promp, offset):
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static(_ee_path(panda, promp)[30] + np.array(offset), 0.08, horizon=3.5, dt=0.05)
    deformer = SpatialDeformer(panda, promp, time_budget=5.0, max_iterations=40)
    d = deformer.solve(0.0, promp.mu_w, pred, rate)
    ref = solve_slsqp(deformer.problem(0.0, promp.mu_w, pred, rate), outer=2, maxiter=150)
    assert d.status == "deformed"
    if ref.feasible:
        assert d.objective <= 1.05 * ref.objective
    assert d.min_clearance >= ref.min_clearance - 1e-3


def test_bad_inputs(panda, promp, deformer):
    pred = aa.Prediction.static([2.0, 2.0, 2.0], 0.1)
    with pytest.raises(aa.ArmadaptError):
        deformer.solve(1.5, promp.mu_w, pred, 0.3)
    with pytest.raises(aa.ArmadaptError):
        deformer.solve(0.5, promp.mu_w, pred, 0.0)
    with pytest.raises(aa.ArmadaptError):
        deformer.solve(0.5, promp.mu_w[:-1], pred, 0.3)
    with pytest.raises(aa.ArmadaptError):
        SpatialDeformer(aa.Robot.load("ur5"), promp)


GOAL_TOL = 0.01  # rad


def test_a_goal_tolerance_keeps_the_end_of_the_motion(panda, panda_mesh, promp, deformer):
    """A sphere near the end of the path: free deformation moves the place pose; with a
    goal tolerance the plan still goes around the sphere but ends where it was taught."""
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static(_ee_path(panda, promp)[32] + [0.1, 0, 0], 0.08, horizon=3.5, dt=0.05)
    goal = promp.mean(np.array([1.0]))[0]
    free = deformer.solve(0.0, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, free, 0.0, rate, pred)
    assert np.abs(promp.trajectory(free.weights, [1.0])[0] - goal).max() > GOAL_TOL
    pinned = SpatialDeformer(panda, promp, margin=MARGIN, time_budget=5.0, max_iterations=40,
                             goal_tolerance=GOAL_TOL)
    d = pinned.solve(0.0, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, d, 0.0, rate, pred)
    assert np.abs(promp.trajectory(d.weights, [1.0])[0] - goal).max() <= GOAL_TOL + 1e-6


def test_a_person_at_the_goal_cannot_be_deformed_around(panda, promp):
    """The hand over the place pose: no plan that arrives keeps the margin, and the
    result says so with its true clearance."""
    rate = 1.0 / promp.duration
    end = _ee_path(panda, promp)[-1]
    pred = aa.Prediction.static(end + [0, 0, 0.12], 0.06, horizon=3.5, dt=0.05)
    pinned = SpatialDeformer(panda, promp, margin=MARGIN, time_budget=5.0, max_iterations=40,
                             goal_tolerance=GOAL_TOL)
    d = pinned.solve(0.0, promp.mu_w, pred, rate)
    assert d.status in ("infeasible", "budget")
    assert d.min_clearance < MARGIN
    z = np.linspace(0, 1, 200)
    true = panda.clearance_batch(promp.trajectory(d.weights, z), pred.points[0], pred.radius).min
    assert d.min_clearance <= true + 1e-9  # honest: a bound, never better than the truth


def test_a_given_goal_overrides_the_mean_end(panda, promp):
    """Nobody near: the taught plan is clear of people but ends 0.05 rad off the goal
    given, so it is moved to end within the tolerance of that goal."""
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static([2.0, 2.0, 2.0], 0.06, horizon=3.5, dt=0.05)
    goal = promp.mean(np.array([1.0]))[0] + 0.05
    pinned = SpatialDeformer(panda, promp, margin=MARGIN, time_budget=5.0, max_iterations=40,
                             goal_tolerance=GOAL_TOL)
    d = pinned.solve(0.0, promp.mu_w, pred, rate, goal=goal)
    assert d.status == "deformed"
    assert np.abs(promp.trajectory(d.weights, [1.0])[0] - goal).max() <= GOAL_TOL + 1e-6
    assert np.abs(promp.trajectory(d.weights, [0.0])[0] - promp.mean(np.array([0.0]))[0]).max() <= 1e-3 + 1e-6


def test_goal_tolerance_is_checked(panda, promp):
    with pytest.raises(aa.ArmadaptError, match="goal_tolerance"):
        SpatialDeformer(panda, promp, goal_tolerance=-0.1)
    pinned = SpatialDeformer(panda, promp, goal_tolerance=GOAL_TOL)
    pred = aa.Prediction.static([2.0, 2.0, 2.0], 0.06, horizon=1.0, dt=0.05)
    with pytest.raises(aa.ArmadaptError, match="goal"):
        pinned.solve(0.0, promp.mu_w, pred, 1.0 / promp.duration, goal=[0.0, 1.0])
