"""Self-collision as a constraint piece: exact capsule-capsule distances (Coal), rows that
match finite differences, and deformations that never fold the arm into itself."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.adapt.self_collision import pair_minimum
from armadapt.adapt.spatial import SpatialDeformer
from armadapt.obstacle import segment_points
from armadapt.prediction import Prediction
from armadapt.scene import Scene

DATA = Path(__file__).parent / "data"
point = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=3, max_size=3).map(np.array)


@settings(max_examples=80, deadline=None)
@given(p1=point, q1=point, p2=point, q2=point)
def test_closest_points_of_two_segments_are_the_dense_minimum(p1, q1, p2, q2):
    s, t = segment_points(p1, q1, p2, q2)
    assert 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0
    found = np.linalg.norm(p1 + s * (q1 - p1) - p2 - t * (q2 - p2))
    grid = np.linspace(0.0, 1.0, 401)
    a = p1 + grid[:, None] * (q1 - p1)
    b = p2 + grid[:, None] * (q2 - p2)
    dense = np.linalg.norm(a[:, None] - b[None], axis=2).min()
    assert found <= dense + 1e-9
    assert found >= dense - 0.01 * (np.linalg.norm(q1 - p1) + np.linalg.norm(q2 - p2)) - 1e-9


@pytest.mark.parametrize("arm", ["panda", "ur5", "xarm7"])
def test_pair_distances_are_coal_s(arm):
    robot = aa.Robot.load(arm)
    pairs = np.asarray(robot.self_pairs).reshape(-1, 2)
    rng = np.random.default_rng(1)
    for q in rng.uniform(np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0), (20, robot.nq)):
        coal = robot._pair_distances(q, robot.self_pairs)
        assert pair_minimum(robot, q[None], pairs) == pytest.approx(coal, abs=1e-9)


@pytest.fixture(scope="module")
def motion():
    return Scene.load("pick_place").load_motions()[0]


FAR_AWAY = Prediction.static([3.0, 3.0, 3.0], 0.08, 0.0, 1.5)


def test_the_self_collision_rows_are_the_distance_derivatives(panda, motion):
    """``dd/dq = -n^T J_a(x_a) + n^T J_b(x_b)`` against central differences of the pair's
    capsule distance at each kept sample, on configurations across the motion."""
    deformer = SpatialDeformer(panda, motion, clock="modelled", self_margin=0.3)  # rows for many pairs
    piece = deformer.problem(0.0, motion.mu_w, FAR_AWAY, 1.0 / motion.duration).self_collision
    state = piece.evaluate(motion.mu_w, jacobian=True)
    q_fine = piece.path.phi_fine @ motion.weight_matrix(motion.mu_w).T
    pairs = piece.pairs.pairs
    rng = np.random.default_rng(0)
    checked = 0
    for j, p in zip(*np.nonzero(np.isfinite(state.slack)), strict=True):
        q = q_fine[state.sample[j, p]]
        dq = rng.standard_normal(panda.nq)
        h = 1e-6
        numeric = (pair_minimum(panda, (q + h * dq)[None], pairs[p:p + 1])[0]
                   - pair_minimum(panda, (q - h * dq)[None], pairs[p:p + 1])[0]) / (2 * h)
        assert numeric == pytest.approx(state.jacobian[j, p] @ dq, abs=2e-5)
        checked += 1
    assert checked >= 30


def test_what_a_pair_must_keep_is_the_margin_or_what_the_demonstrations_keep(panda, motion):
    d = SpatialDeformer(panda, motion, clock="modelled", self_margin=0.3)
    pairs = d.self_pairs
    taught = pair_minimum(panda, motion.mean(np.linspace(0.0, 1.0, 400)), pairs.pairs)
    dense = np.minimum(0.3, taught - 0.01)
    assert np.all(pairs.required <= dense + 1e-12) and np.all(pairs.required >= dense - 0.02)  # window bounds
    assert (pairs.required < 0.3).any() and (pairs.required == 0.3).any()  # some pair is closer in the demonstrations
    problem = d.problem(0.0, motion.mu_w, FAR_AWAY, 1.0 / motion.duration)
    assert problem.evaluate(problem.returned()).states["self_collision"].violation == 0.0  # taught motion is fine
    assert SpatialDeformer(panda, motion, self_margin=None).problem(
        0.0, motion.mu_w, FAR_AWAY, 1.0 / motion.duration).self_collision is None


def test_no_deformation_folds_the_arm_into_itself(panda):
    """A generated case (bench suite, kept as data): a sphere at the base blocks the
    panda's fingers; the deformation that ignores self-collision swings link 6 into
    link 1. With the piece (default), every plan the deformer calls safe keeps each
    pair's requirement densely, and this one is reported as not safe instead."""
    promp = aa.ProMP.load(DATA / "panda_folding_detour.json")
    sphere = Prediction.static([0.5932137378882079, 0.1400399092330899, 0.07613966288152194], 0.0929536281277331,
                               0.0, promp.duration + 1.0, 0.05)
    rate, z = 1.0 / promp.duration, np.linspace(0.0, 1.0, 1000)
    pairs = np.asarray(panda.self_pairs).reshape(-1, 2)
    guarded = SpatialDeformer(panda, promp, clock="modelled")
    required = guarded.self_pairs.required
    blind = SpatialDeformer(panda, promp, clock="modelled", self_margin=None).solve(0.0, promp.mu_w, sphere, rate)
    assert blind.status == "deformed"
    assert (pair_minimum(panda, promp.trajectory(blind.weights, z), pairs) - required).min() < -0.01  # folds in
    kept = guarded.solve(0.0, promp.mu_w, sphere, rate)
    dense = pair_minimum(panda, promp.trajectory(kept.weights, z), pairs)
    assert not kept.safe or (dense - required).min() >= -1e-3


@pytest.mark.parametrize("arm", ["ur5", "xarm7"])
def test_deformations_on_other_arms_keep_their_pairs_apart(arm):
    """Generated obstacle cases (the bench's generator, detours verified on the mesh
    model) on arms beyond the panda: every safe result keeps each pair's requirement at
    1000 phases."""
    from armadapt.bench.obstacles import case_suite

    robot = aa.Robot.load(arm)
    cases = case_suite({arm: (robot, robot.with_collision("mesh"))}, 4, seed=12)
    assert len(cases) == 4
    pairs = np.asarray(robot.self_pairs).reshape(-1, 2)
    for case in cases:
        d = SpatialDeformer(robot, case.promp, clock="modelled")
        result = d.solve(case.phase, case.promp.mu_w, case.prediction, 1.0 / case.promp.duration)
        z = np.linspace(case.phase, 1.0, 1000)
        dense = pair_minimum(robot, case.promp.trajectory(result.weights, z), pairs)
        assert result.safe and (dense - d.self_pairs.required).min() >= -1e-3


@pytest.mark.parametrize("trust", [0.02, 0.2, 2.0])
def test_the_self_collision_rows_are_the_tightest_pairs_per_window(panda, motion, trust):
    """The piece's rows, chosen by the compiled window kernel, against their definition:
    per window after the first, the ``rows_per_window`` pairs of least slack among those
    a step inside the trust region can reach, each ``dd/dq (x) Psi(z)`` at its sample."""
    deformer = SpatialDeformer(panda, motion, clock="modelled", self_margin=0.3)  # many pairs near
    piece = deformer.problem(0.0, motion.mu_w, FAR_AWAY, 1.0 / motion.duration).self_collision
    state = piece.evaluate(motion.mu_w, jacobian=True)
    step = np.full(panda.nq, trust)
    rows = piece.rows(state, np.full(motion.n_weights, trust))
    expected_a, expected_lo = [], []
    for j in range(1, len(piece.path.z)):
        need, grad = state.slack[j], state.jacobian[j]
        reachable = np.flatnonzero(np.isfinite(need) & (need < np.abs(grad) @ step + 1e-3))
        for p in reachable[np.argsort(need[reachable], kind="stable")][: piece.rows_per_window]:
            expected_a.append(np.outer(grad[p], piece.path.phi_fine[state.sample[j, p]]).ravel())
            expected_lo.append(-need[p])
    assert len(rows) == len(expected_lo) > 0
    assert np.allclose(rows.A, expected_a, rtol=0, atol=1e-14)
    assert np.allclose(rows.lo, expected_lo, rtol=0, atol=1e-14) and np.all(rows.hi == np.inf)
