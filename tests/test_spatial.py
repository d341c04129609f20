"""Spatial deformation, checked densely (10x the waypoints) with the mesh model.

Solves run on the modelled clock (deterministic: no test depends on the machine's
speed); "the default budget" is the default 10 ms of modelled time.
"""

import numpy as np
import pytest
from helpers import dense_clearance
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.adapt.reference import solve_slsqp
from armadapt.adapt.spatial import SpatialDeformer
from armadapt.bench.crossing import _reach, crossing_prediction, crossing_scenes
from armadapt.bench.obstacles import obstacle_case, taught_motion

MARGIN = 0.10
SLACK = 1e-3  # the capsules hold the meshes to within this (robot tests)
MODELLED = {"clock": "modelled"}


@pytest.fixture(scope="module")
def promp():
    return aa.ProMP.load("scenes/pick_place/F_to_E.promp.json")


@pytest.fixture(scope="module")
def deformer(panda, promp):
    return SpatialDeformer(panda, promp, margin=MARGIN, **MODELLED)


@pytest.fixture(scope="module")
def free(panda, promp):
    """The paper's free end (no goal kept)."""
    return SpatialDeformer(panda, promp, margin=MARGIN, goal_tolerance=None, **MODELLED)


def _ee_path(panda, promp, n=61):
    return panda.tool_position(promp.mean(np.linspace(0, 1, n)))


def _assert_safe(robot_mesh, promp, d, phase, rate, pred):
    dense = dense_clearance(robot_mesh, promp, d.weights, phase, rate, pred)
    assert d.status == "deformed"
    assert d.min_clearance >= MARGIN - 1e-9
    assert dense.min() >= MARGIN - SLACK
    return dense


def _end_error(promp, d, goal=None):
    goal = promp.mean([1.0])[0] if goal is None else goal
    return np.abs(promp.trajectory(d.weights, [1.0])[0] - goal)


def test_static_sphere_on_the_end_effector_path(panda, panda_mesh, promp, deformer):
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static(_ee_path(panda, promp)[30] + [0, 0, -0.1], 0.08, horizon=3.5, dt=0.05)
    before = dense_clearance(panda_mesh, promp, promp.mu_w, 0.0, rate, pred)
    assert before.min() < MARGIN - 0.05  # the taught motion runs into it
    d = deformer.solve(0.0, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, d, 0.0, rate, pred)
    assert np.all(_end_error(promp, d) <= deformer.goal_tolerances(deformer.mean_goal) + 1e-6)  # and arrives


def test_sphere_near_the_elbow_only_on_the_pick_and_place_motion(panda, panda_mesh, promp, deformer):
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


# (link, seed, largest joint move of the generated motion, tool distance): generated
# elbow cases (the generator turns most candidates down, see armadapt.bench.obstacles)
ELBOWS = {"xarm7": ("link4", 34, 1.8, 0.25), "ur5": ("forearm_link", 76, 1.5, 0.3)}


@pytest.mark.parametrize("arm", sorted(ELBOWS))
def test_an_elbow_only_sphere_is_cleared_in_the_default_budget(robots, arm):
    """A sphere that only the elbow meets (the tool stays 25-30 cm away), on a motion
    generated for the arm, with a detour verified on the mesh model: found in the
    default budget, and safe on the mesh model at every one of 300 phases. (The panda's
    case is the pick-and-place motion's, above.)"""
    link, seed, move, away = ELBOWS[arm]
    robot = robots[arm]
    mesh = robot.with_collision("mesh")
    promp = taught_motion(robot, np.random.default_rng(seed), max_move=move)
    case = obstacle_case(arm, robot, mesh, promp, robot.body_names.index(link), np.random.default_rng(seed),
                         tool_away=away, attempts=80)
    assert case is not None
    centre = case.prediction.hand[0, 0]
    tool = robot.tool_position(promp.mean(np.linspace(0, 1, 100)))
    assert np.linalg.norm(tool - centre, axis=1).min() - case.prediction.radius > away - 0.15  # the tool is far
    rate = 1.0 / promp.duration
    d = SpatialDeformer(robot, promp, **MODELLED).solve(case.phase, promp.mu_w, case.prediction, rate)
    _assert_safe(mesh, promp, d, case.phase, rate, case.prediction)


def test_starts_the_ranking_calls_alike_are_tried_far_apart(panda, panda_mesh):
    """A case of the obstacle bench (a sphere on the Panda's hand path, 8 demonstrations):
    the starts the ranking puts first are demonstrations it ranks within 2 cm of each
    other, and the first two stall in one place (the SQP taking them in rank order
    called it "infeasible"), where others clear it in a few iterations. After a stalled
    run the next start is the one farthest from where the runs ended: cleared, safe at
    every one of 300 phases on the mesh model."""
    from pathlib import Path

    promp = aa.ProMP.load(Path(__file__).parent / "data" / "panda_stalling_demos.json")
    centre = [-0.006796144551877112, 0.5120708770027768, 0.7007014341077752]
    pred = aa.Prediction.static(centre, 0.05555558055502725, 0.0, promp.duration + 1.0, 0.05)
    rate = 1.0 / promp.duration
    d = SpatialDeformer(panda, promp, **MODELLED).solve(0.0, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, d, 0.0, rate, pred)


def test_particle_cloud_crossing_over_time(panda, panda_mesh, promp, free):
    rate = 1.0 / promp.duration
    path = crossing_scenes(promp, panda, 3, seed=5)[1]
    rng = np.random.default_rng(7)
    t0 = 0.4  # the hand is forecast to reach across the path about a second from now
    phase = t0 * rate
    pred = crossing_prediction(t0, path, rng)  # 50 particles x 20 steps
    assert pred.hand.shape == (20, 50, 3)
    before = dense_clearance(panda, promp, promp.mu_w, phase, rate, pred)  # the model the deformer keeps
    assert before.min() < MARGIN
    d = free.solve(phase, promp.mu_w, pred, rate)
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
    assert d.status == "clear" and d.iterations == 0
    frozen = aa.Prediction(pred.t0, pred.times, np.broadcast_to(pred.all_points(), (20, 1000, 3)), pred.radius)
    assert deformer.problem(phase, promp.mu_w, frozen, rate).evaluate(promp.mu_w).violation > 0.05


def test_continuity_and_limits_hold_everywhere(panda, promp, free):
    rate = 1.0 / promp.duration
    phase = 0.3
    pred = aa.Prediction.static(_ee_path(panda, promp)[36] + [0.0, 0.0, -0.08], 0.08, t0=1.0, horizon=3.0)
    d = free.solve(phase, promp.mu_w, pred, rate)
    assert d.status == "deformed"
    assert np.abs(promp.trajectory(d.weights, [phase]) - promp.mean([phase])).max() <= 1e-4 + 1e-6
    assert (np.abs(promp.trajectory(d.weights, [phase], 1) - promp.mean_velocity([phase])).max() * rate
            <= 1e-3 + 1e-6)
    z = np.linspace(phase, 1.0, 1000)
    q = promp.trajectory(d.weights, z)
    qd = promp.trajectory(d.weights, z, 1) * rate
    assert np.all(q >= panda.lower) and np.all(q <= panda.upper)
    assert np.all(np.abs(qd) <= panda.velocity_limit)


def test_a_plan_returns_to_the_taught_motion_once_the_person_has_gone(panda, promp, deformer):
    """Deformed around a hand at the start; the hand goes; over the replans that follow
    (every 50 ms, each executing what the last returned) the rest of the motion comes
    back to the taught one and still arrives."""
    rate = 1.0 / promp.duration
    hand = aa.Prediction.static(_ee_path(panda, promp)[30] + [0, 0, -0.1], 0.08, horizon=1.2, dt=0.05)
    d = deformer.solve(0.0, promp.mu_w, hand, rate)
    assert d.status == "deformed"
    z_check = np.linspace(0.3, 1.0, 50)
    taught = panda.tool_position(promp.mean(z_check))
    away = np.linalg.norm(panda.tool_position(promp.trajectory(d.weights, z_check)) - taught, axis=1).max()
    assert away > 0.03  # the deformation is real
    weights, t = np.array(d.weights), 0.0
    statuses = []
    while t * rate < 0.3:
        t += 0.05
        nobody = aa.Prediction.static([3.0, 3.0, 3.0], 0.08, t0=t, horizon=1.0)
        r = deformer.solve(t * rate, weights, nobody, rate)
        statuses.append(r.status)
        weights = np.array(r.weights)
    assert statuses[0] == "deformed"  # back toward the taught motion at once
    assert "clear" in statuses  # and left alone once it is that motion (within 1 mrad)
    z_rest = np.linspace(t * rate, 1.0, 60)
    gap = np.linalg.norm(panda.tool_position(promp.trajectory(weights, z_rest)) - panda.tool_position(
        promp.mean(z_rest)), axis=1)
    assert gap.max() <= 0.01
    end = promp.trajectory(weights, [1.0])[0] - promp.mean([1.0])[0]
    assert np.all(np.abs(end) <= deformer.goal_tolerances(deformer.mean_goal) + 1e-6)


def test_diag_deviates_less_than_full_away_from_the_obstacle(panda, promp):
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static(_ee_path(panda, promp)[30] + [0, 0, -0.1], 0.08, horizon=3.5, dt=0.05)
    results = {}
    for cov in ("diag", "full"):
        d = SpatialDeformer(panda, promp, covariance=cov, init_from_demos=False, goal_tolerance=None,
                            time_budget=0.05, **MODELLED).solve(0.0, promp.mu_w, pred, rate)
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
    # a lower bound: exact within the activation distance (0.3 m), that distance beyond it
    assert np.array_equal(d.weights, promp.mu_w) and d.min_clearance > 0.2
    hand = panda.tool_position(promp.mean([0.2])[0])
    inside = aa.Prediction.static(hand, 0.15, t0=0.0, horizon=3.0)
    d = deformer.solve(0.2, promp.mu_w, inside, rate)
    assert d.status == "infeasible"
    assert d.min_clearance < 0  # honest: the arm is inside the sphere
    q = promp.trajectory(d.weights, [0.2])[0]
    assert d.min_clearance <= panda.clearance(q, [hand], 0.15).min + 1e-9  # a lower bound, not a guess


@pytest.mark.parametrize("offset", [(0.0, 0.0, -0.1), (0.0, 0.06, -0.08)])
def test_slsqp_reference_reaches_no_better_objective(panda, promp, offset):
    """SciPy's SLSQP on the same pieces, given all the time it wants and started from the
    deformer's answer, finds no objective more than 5 % lower on the problem the SQP
    linearises there (samples, spheres and motion bounds held): the answer is a local
    optimum of it (the problem is not convex; another start may find another one)."""
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static(_ee_path(panda, promp)[30] + np.array(offset), 0.08, horizon=2.0, dt=0.05)
    deformer = SpatialDeformer(panda, promp, polish=40, gain_tolerance=1e-4, time_budget=0.5, **MODELLED)
    d = deformer.solve(0.0, promp.mu_w, pred, rate)
    assert d.status == "deformed"
    ref = solve_slsqp(deformer.problem(0.0, promp.mu_w, pred, rate), w0=d.weights, outer=1, maxiter=150)
    if ref.feasible:
        assert d.objective <= 1.05 * ref.objective
    assert d.min_clearance >= min(ref.min_clearance, MARGIN) - 1e-3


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
    for bad in ({"time_budget": 0.0}, {"trust_region": -1.0}, {"clock": "sundial"}, {"margin": float("nan")}):
        with pytest.raises(aa.ArmadaptError):
            SpatialDeformer(panda, promp, **bad)


def test_by_default_a_deformed_motion_arrives_and_free_is_an_option(panda, panda_mesh, promp, deformer, free):
    """A sphere near the end of the path: free deformation (the paper's) moves the place
    pose; by default the plan still goes around the sphere but ends where it was taught,
    within the demonstrated spread, and at rest."""
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static(_ee_path(panda, promp)[32] + [0.1, 0, 0], 0.08, horizon=2.5, dt=0.05)
    tolerance = deformer.goal_tolerances(deformer.mean_goal)
    loose = free.solve(0.0, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, loose, 0.0, rate, pred)
    assert np.any(_end_error(promp, loose) > tolerance)
    d = deformer.solve(0.0, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, d, 0.0, rate, pred)
    assert np.all(_end_error(promp, d) <= tolerance + 1e-6)
    taught_end = np.abs(promp.mean_velocity([1.0])[0])
    assert np.all(np.abs(promp.trajectory(d.weights, [1.0], 1)[0]) <= taught_end + 0.02 / rate + 1e-6)  # at rest
    fixed = SpatialDeformer(panda, promp, goal_tolerance=0.01, **MODELLED).solve(0.0, promp.mu_w, pred, rate)
    _assert_safe(panda_mesh, promp, fixed, 0.0, rate, pred)
    assert np.all(_end_error(promp, fixed) <= 0.01 + 1e-6)


def test_a_person_at_the_goal_cannot_be_deformed_around(panda, promp, deformer):
    """The hand over the place pose: no plan that arrives keeps the margin, and the
    result says so with its true clearance, without spending the budget."""
    rate = 1.0 / promp.duration
    end = _ee_path(panda, promp)[-1]
    pred = aa.Prediction.static(end + [0, 0, 0.12], 0.06, horizon=3.5, dt=0.05)
    d = deformer.solve(0.0, promp.mu_w, pred, rate)
    assert d.status == "infeasible" and d.iterations == 0
    assert d.min_clearance < MARGIN
    z = np.linspace(0, 1, 200)
    true = panda.clearance_batch(promp.trajectory(d.weights, z), *pred.spheres(0)).min
    assert d.min_clearance <= true + 1e-9  # honest: a bound, never better than the truth


def test_a_given_goal_overrides_the_mean_end(panda, promp, deformer):
    """Nobody near: the taught plan is clear of people but ends 0.05 rad off the goal
    given, so it is moved to end within the tolerance of that goal."""
    rate = 1.0 / promp.duration
    pred = aa.Prediction.static([2.0, 2.0, 2.0], 0.06, horizon=3.5, dt=0.05)
    goal = promp.mean(np.array([1.0]))[0] + 0.05
    d = deformer.solve(0.0, promp.mu_w, pred, rate, goal=goal)
    assert d.status == "deformed"
    assert np.all(_end_error(promp, d, goal) <= deformer.goal_tolerances(goal) + 1e-6)
    assert np.abs(promp.trajectory(d.weights, [0.0])[0] - promp.mean(np.array([0.0]))[0]).max() <= 1e-4 + 1e-6


def test_goal_tolerance_is_checked(panda, promp):
    with pytest.raises(aa.ArmadaptError, match="goal_tolerance"):
        SpatialDeformer(panda, promp, goal_tolerance=-0.1)
    with pytest.raises(aa.ArmadaptError, match="goal_tolerance"):
        SpatialDeformer(panda, promp, goal_tolerance="somewhere")
    pinned = SpatialDeformer(panda, promp, goal_tolerance=0.01)
    pred = aa.Prediction.static([2.0, 2.0, 2.0], 0.06, horizon=1.0, dt=0.05)
    with pytest.raises(aa.ArmadaptError, match="goal"):
        pinned.solve(0.0, promp.mu_w, pred, 1.0 / promp.duration, goal=[0.0, 1.0])


spheres = st.tuples(st.integers(10, 50), st.floats(-0.12, 0.12), st.floats(-0.12, 0.12), st.floats(-0.15, 0.05),
                    st.floats(0.04, 0.12))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sphere=spheres, phase=st.sampled_from([0.0, 0.1, 0.25]), free_end=st.booleans())
def test_returned_plans_keep_the_limits_densely(panda, promp, deformer, free, sphere, phase, free_end):
    """Whatever the deformer returns keeps the joint position, velocity and acceleration
    limits (at the rate it was planned for) at 1000 phases along the rest of the motion,
    and continues the executed plan."""
    k, dx, dy, dz, radius = sphere
    rate = 1.0 / promp.duration
    centre = _ee_path(panda, promp)[k] + [dx, dy, dz]
    pred = aa.Prediction.static(centre, radius, t0=phase * promp.duration, horizon=2.0)
    d = (free if free_end else deformer).solve(phase, promp.mu_w, pred, rate)
    z = np.linspace(phase, 1.0, 1000)
    q = promp.trajectory(d.weights, z)
    qd = promp.trajectory(d.weights, z, 1) * rate
    assert np.all(q >= panda.lower) and np.all(q <= panda.upper)
    assert np.all(np.abs(qd) <= panda.velocity_limit)
    assert np.all(np.abs(promp.trajectory(d.weights, z, 2)) * rate**2 <= panda.acceleration_limit)
    assert np.abs(q[0] - promp.mean([phase])[0]).max() <= 1e-4 + 1e-6


def _evaluation(clearance=0.0, goal=0.0, limits=0.0, objective=1.0):
    """An Evaluation with the given violations (m, rad), for the plan-comparison rules."""
    from types import SimpleNamespace

    from armadapt.adapt.problem import Evaluation

    states = {"limits": SimpleNamespace(violation=limits), "continuity": SimpleNamespace(violation=0.0),
              "goal": SimpleNamespace(violation=goal),
              "clearance": SimpleNamespace(violation=clearance, inside_now=False, min_clearance=0.1 - clearance)}
    return Evaluation(np.zeros(3), states, objective)


def test_a_plan_that_breaks_the_goal_is_never_the_better_answer():
    """Plans are compared on the limits, continuity and goal first: a plan that gains
    clearance by not arriving (0.2 rad off the goal to save 10 cm) is worse, and so is a
    step to it; among plans that keep them, less violation, then less objective."""
    from armadapt.adapt.spatial import _accept, _better

    arrives, strays = _evaluation(clearance=0.15), _evaluation(clearance=0.05, goal=0.2)
    assert not _better(strays, arrives) and _better(arrives, strays)
    assert not _accept(strays, arrives) and _accept(arrives, strays)
    assert _better(_evaluation(clearance=0.01), arrives)
    assert _better(_evaluation(objective=0.5), _evaluation(objective=1.0))
    assert not _accept(_evaluation(clearance=0.02), _evaluation())  # a safe plan is not given up


def test_a_step_the_linearisation_itself_cannot_improve_is_a_stall():
    from armadapt.adapt.qp import Step
    from armadapt.adapt.spatial import _stationary

    trust = np.full(3, 0.3)
    unsafe = _evaluation(clearance=0.02)
    assert _stationary(unsafe, Step(np.full(3, 0.05), 0.0195, 3), trust)  # inside the box, keeps 97 %
    assert not _stationary(unsafe, Step(np.full(3, 0.05), 0.01, 3), trust)  # predicts progress
    assert not _stationary(unsafe, Step(np.full(3, 0.3), 0.0195, 3), trust)  # held back by the box
    assert not _stationary(_evaluation(), Step(np.zeros(3), 0.0, 3), trust)  # safe
    assert not _stationary(_evaluation(clearance=0.02, limits=0.05), Step(np.zeros(3), 0.02, 3), trust)


def test_stalled_runs_agree_on_one_obstruction():
    """Two stalled runs agree when, in the same or the next window, one body of the arm
    or one part of the person is where they are stuck, as deep within ``AGREE`` (a
    share) of each other. Entries: (window, body, part of the person, slack)."""
    from armadapt.adapt.spatial import AGREE, _agree

    assert _agree([(12, 8, 0, -0.20), (13, 8, 1, -0.21)])  # one body
    assert _agree([(12, 8, 2, -0.20), (12, 6, 2, -0.21)])  # one part of the person
    assert _agree([(5, 1, 0, -0.05), (20, 8, 0, -0.3), (5, 1, 0, -0.05 * (1 - 0.9 * AGREE))])
    assert not _agree([(12, 8, 0, -0.20), (12, 7, 1, -0.20)])  # another body and part
    assert not _agree([(12, 8, -1, -0.20), (12, 7, -1, -0.20)])  # another body, parts unknown
    assert not _agree([(12, 8, 0, -0.20), (14, 8, 0, -0.20)])  # two windows apart
    assert not _agree([(12, 8, 0, -0.20), (12, 8, 0, -0.20 * (1 - 1.1 * AGREE))])  # not as deep
    assert not _agree([(12, 8, 0, -0.20)])


def test_the_stuck_part_of_the_person_is_the_nearest_spheres(panda, promp):
    """``_stuck_at`` names the part of the person whose sphere is nearest the deepest
    violation: a forecast of two parts (a hand on the path, an elbow far off it) is
    stuck at the hand."""
    from armadapt.adapt.spatial import _stuck_at

    rate = 1.0 / promp.duration
    tool = panda.tool_position(promp.mean([0.6])[0])
    jitter = 0.01 * np.random.default_rng(0).standard_normal((5, 1, 3))
    points = np.stack([tool, tool + [0.0, 0.0, 2.0]])[None] + jitter  # (particles, parts, 3): hand, far
    for hand_first in (True, False):
        spheres = points if hand_first else points[:, ::-1]
        pred = aa.Prediction.static(spheres, np.array([0.06, 0.06]), horizon=10.0)
        deformer = SpatialDeformer(panda, promp, **MODELLED)
        prob = deformer.problem(0.3, promp.mu_w, pred, rate)
        window, body, part, slack = _stuck_at(prob, prob.evaluate(promp.mu_w))
        assert slack < 0.0 and part == (0 if hand_first else 1)


def test_a_search_ended_by_agreeing_stalls_had_nothing_left_to_find(monkeypatch):
    """On the crossing bench's replans (the shipped motion, hands reaching across it),
    every search that two stalled starts ended early (34 of 248) finds no safe plan either
    when all its starts (the same previous plan among them) are run, with twenty times
    the budget: the rule saves time and loses nothing the search could have found. (With
    five times as many starts, one of the 34 would have been found after 128 iterations:
    far outside any budget.)"""
    from armadapt.adapt import spatial
    from armadapt.bench.crossing import load_motion
    from armadapt.bench.spatial import replans

    robot, promp = load_motion()
    ended = []
    agree = spatial._agree

    def recording(stuck):
        found = agree(stuck)
        ended.append(found)
        return found

    monkeypatch.setattr(spatial, "_agree", recording)
    deformer = SpatialDeformer(robot, promp, **MODELLED)
    stopped = []
    solve = deformer.solve

    def watched(phase, weights, prediction, rate):
        ended.clear()
        previous = deformer.previous
        result = solve(phase, weights, prediction, rate)
        if any(ended):
            stopped.append((result.status, previous, (phase, np.array(weights), prediction, rate)))
        return result

    deformer.solve = watched
    replans(deformer, promp, crossing_scenes(promp, robot, 4, seed=0), np.random.default_rng(0))
    assert len(stopped) >= 20 and all(status == "infeasible" for status, _, _ in stopped)
    monkeypatch.setattr(spatial, "_agree", lambda stuck: False)
    patient = SpatialDeformer(robot, promp, time_budget=0.2, **MODELLED)
    for _, previous, (phase, weights, prediction, rate) in stopped:
        patient.previous = previous  # the same starts as the search that stopped
        assert patient.solve(phase, weights, prediction, rate).status != "deformed"


def test_a_previous_plan_that_is_the_executed_one_is_not_a_second_start(panda, promp):
    """The previous replan's plan is most often the plan being executed; matched to the
    goal it differs only within the goal's tolerance and runs where the executed plan's
    run goes, so it is no second start (two such runs once "agreed" that nothing could be
    found). A previous plan that differs is a start of its own."""
    from armadapt.adapt.starts import candidates

    rate = 1.0 / promp.duration
    tool = panda.tool_position(promp.mean([0.6])[0])
    pred = aa.Prediction.static(tool, 0.08, horizon=10.0)
    executed = promp.mu_w + 0.02  # ends off the goal by a little: matching moves it
    prob = SpatialDeformer(panda, promp, **MODELLED).problem(0.3, executed, pred, rate)
    ev = prob.evaluate(executed, jacobian=True)
    names = [name for name, _ in candidates(prob, ev, previous=executed.copy())]
    assert names[0] == "given" and "previous" not in names and "returned" in names
    other = promp.demo_weights[0]
    assert "previous" in [name for name, _ in candidates(prob, ev, previous=other)]


def test_a_result_says_whether_its_plan_is_the_taught_motion(panda, promp):
    """``Deformation.taught``: the taught motion from here, kept ("clear") or returned to,
    is taught; a deformation around a hand is not, and neither is that deformation kept
    unchanged by the next replan ("clear" too: the adapter's word stays "deformed")."""
    rate = 1.0 / promp.duration
    deformer = SpatialDeformer(panda, promp, **MODELLED)
    far = aa.Prediction.static([3.0, 3.0, 3.0], 0.05, horizon=4.0)
    home = deformer.solve(0.2, promp.mu_w, far, rate)
    assert home.status == "clear" and home.taught
    hand = aa.Prediction.static(panda.tool_position(promp.mean([0.5])[0]) + [0.0, 0.0, -0.12], 0.06, horizon=4.0)
    around = deformer.solve(0.2, promp.mu_w, hand, rate)
    assert around.status == "deformed" and not around.taught
    kept = SpatialDeformer(panda, promp, gain_tolerance=1.0, **MODELLED).solve(0.2, around.weights, hand,
                                                                                       rate)
    assert kept.status == "clear" and np.array_equal(kept.weights, around.weights) and not kept.taught


@pytest.mark.parametrize("arm", ["ur5", "xarm7", "panda"])
def test_once_the_person_has_gone_the_plan_stays_the_taught_motion(arm, panda, promp):
    """A plan deformed around a hand on the path; then the hand is gone and the arm
    executes what each replan returns, every 50 ms to the motion's end. Once returned,
    the plan stays the taught motion from here: that motion moves with the phase, and a
    plan kept unchanged drifted from it until it was "deformed" again and pulled part of
    the way back (the UR5 and the xArm 7 flipped 7 times each; the shipped Panda motion
    never did). In the adapter, a Kinova's status went executing, deformed, executing
    11 times in the 3.4 s after the person left (now 6 changes: its reasons, slowing for
    its plan's velocity cap and back, one return, and the end)."""
    if arm == "panda":
        robot, motion = panda, promp
    else:
        robot = aa.Robot.load(arm)
        motion = taught_motion(robot, np.random.default_rng(5))
    rate = 1.0 / motion.duration
    deformer = SpatialDeformer(robot, motion, margin=MARGIN, **MODELLED)
    hand = robot.tool_position(motion.mean([0.5])[0]) + [0.0, 0.0, -0.05]
    near = aa.Prediction.static(hand, 0.05, horizon=5.0)
    far = aa.Prediction.static(hand + [0.0, 2.5, 0.8], 0.05, horizon=5.0)
    weights = motion.mu_w
    for _ in range(10):
        weights = deformer.solve(0.0, weights, near, rate).weights
    assert not np.allclose(weights, motion.mu_w)  # deformed indeed
    phase, taught = 0.0, []
    while phase < 0.95:
        result = deformer.solve(phase, weights, far, rate)
        assert result.status in ("clear", "deformed") and result.min_clearance > MARGIN
        taught.append(result.taught)
        weights, phase = result.weights, phase + 0.05 * rate
    first = taught.index(True)
    assert first <= 30 and all(taught[first:]), taught
