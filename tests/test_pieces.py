"""Constraint pieces of the deformation QP, checked against independent truth: finite
differences for their rows, dense sampling for the bounds between samples, and the two
QP engines against each other."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.adapt.continuity import Continuity
from armadapt.adapt.goal import Goal, demonstrated_tolerance
from armadapt.adapt.limits import JointLimits
from armadapt.adapt.path import PathCheck
from armadapt.adapt.qp import StepQP, _constraint_matrix
from armadapt.adapt.rows import JointRows, Rows
from armadapt.adapt.spatial import SpatialDeformer

STEP = 1e-6  # rad, finite-difference step


@pytest.fixture(scope="module")
def promp():
    return aa.ProMP.load("scenes/pick_place/F_to_E.promp.json")


def _perturbed(promp, seed, size=0.05):
    return promp.mu_w + size * np.random.default_rng(seed).standard_normal(promp.n_weights)


def _fd_rows(function, w):
    """Jacobian of ``function(w)`` (vector) by central differences."""
    cols = []
    for i in range(len(w)):
        e = np.zeros(len(w))
        e[i] = STEP
        cols.append((function(w + e) - function(w - e)) / (2 * STEP))
    return np.array(cols).T


def test_limit_rows_match_finite_differences(panda, promp):
    piece = JointLimits(panda, promp, 0.2, 1.0 / promp.duration, n_samples=32)
    w = _perturbed(promp, 0)
    state = piece.evaluate(w)
    rows = piece.rows(state, np.full(len(w), 10.0))  # a trust region that reaches every row
    n = 32 * promp.n_joints
    assert len(rows) == 3 * n  # positions, velocities, accelerations
    # each row is d(q, dq or ddq at a sample)/dw: its value at w + e equals row @ e (exactly linear)
    def values(x):
        s = piece.evaluate(x)
        return np.concatenate([s.q.T.ravel(), s.dq.T.ravel(), s.ddq.T.ravel()])
    fd = _fd_rows(values, w)
    k, i = np.meshgrid(np.arange(32), np.arange(promp.n_joints), indexing="ij")
    sample_major = i.ravel() * 32 + k.ravel()
    order = np.concatenate([sample_major, n + sample_major, 2 * n + sample_major])
    assert np.allclose(rows.A, fd[order], atol=1e-6 * np.abs(fd).max())


def test_limits_hold_between_the_samples(panda, promp):
    """A plan the piece calls feasible keeps its limits at 4000 phases, not only at its 32
    samples: the pads bound what happens in between."""
    piece = JointLimits(panda, promp, 0.0, 1.0 / promp.duration, n_samples=32)
    w = promp.mu_w.copy()
    state = piece.evaluate(w)
    z = np.linspace(0.0, 1.0, 4000)
    q, dq, ddq = promp.trajectory(w, z), promp.trajectory(w, z, 1), promp.trajectory(w, z, 2)
    for i in range(promp.n_joints):
        # between samples q never exceeds the chord by more than the pad
        chord = np.interp(z, piece.z, state.q[:, i])
        assert np.all(np.abs(q[:, i] - chord) <= state.pad_q[i] + 1e-12)
        chord_v = np.interp(z, piece.z, state.dq[:, i])
        assert np.all(np.abs(dq[:, i] - chord_v) <= state.pad_v[i] + 1e-12)
        chord_a = np.interp(z, piece.z, state.ddq[:, i])
        assert np.all(np.abs(ddq[:, i] - chord_a) <= state.pad_a[i] + 1e-12)



def test_a_read_only_plan_compiles_no_second_kernel(panda, promp):
    """Plans are read-only once handed out (the taught motion, a deformation's weights);
    numba compiles a read-only argument as another type, and a replan that compiled a
    kernel again took 0.9 s in the worker on the first run after an install (reported
    late, the arm came to rest). Every kernel that takes a plan gets a writable copy."""
    from armadapt.adapt.limits import _limit_state, _limit_violations
    from armadapt.adapt.path import _curvature

    frozen = promp.mu_w  # read-only
    assert not frozen.flags.writeable
    limits = JointLimits(panda, promp, 0.2, 1.0 / promp.duration, n_samples=32)
    check = PathCheck(panda, promp, 0.1, 0.0, aa.Prediction.static([3.0, 3.0, 3.0], 0.1), 1.0 / promp.duration)
    for w in (frozen, frozen.copy()):
        limits.evaluate(w)
        limits.violations(np.stack([w, w]))
        check.profile(w)
        check.curvature(w)
    for kernel, argument in ((_limit_state, 3), (_limit_violations, 3), (_curvature, 0)):
        assert kernel.signatures, kernel
        assert all(sig[argument].mutable for sig in kernel.signatures), kernel

def test_basis_derivative_bounds_hold_densely(promp):
    z = np.linspace(0.0, 1.0, 20001)
    basis = promp.basis
    for order in (0, 1, 2):
        assert np.all(np.abs(basis(z, order)) <= basis.derivative_bound(order)[None, :])
    third = np.gradient(basis(z, 2), z, axis=0)
    assert np.all(np.abs(third[5:-5]) <= basis.derivative_bound(3)[None, :])
    fourth = np.gradient(third, z, axis=0)
    assert np.all(np.abs(fourth[5:-5]) <= basis.derivative_bound(4)[None, :])


def test_continuity_rows_match_finite_differences(promp):
    piece = Continuity(promp, 0.35, promp.mu_w, 1.0 / promp.duration)
    w = _perturbed(promp, 1)
    rows = piece.rows(piece.evaluate(w), np.ones(len(w)))
    def errors(x):
        s = piece.evaluate(x)
        return np.concatenate([s.position_error, s.velocity_error, s.acceleration_error])
    fd = _fd_rows(errors, w)
    assert len(rows) == 3 * promp.n_joints  # positions, velocities, accelerations
    assert np.allclose(rows.A, fd, atol=1e-6 * np.abs(fd).max())
    state = piece.evaluate(w)
    err = np.concatenate([state.position_error, state.velocity_error, state.acceleration_error])
    assert np.allclose(rows.lo, -piece.tol - err) and np.allclose(rows.hi, piece.tol - err)


def test_goal_rows_match_finite_differences_and_the_tolerance_bounds_the_tool(panda, promp):
    goal = promp.mean([1.0])[0]
    tol = demonstrated_tolerance(panda, promp, goal)
    assert np.all(tol > 0) and np.all(tol <= 2 * promp.std([1.0])[0] + 1e-12)
    # the worst corner of the tolerance box moves the tool about 1 cm at most
    rng = np.random.default_rng(2)
    corners = goal + tol * rng.choice([-1.0, 1.0], (200, promp.n_joints))
    moved = np.linalg.norm(panda.tool_position(corners) - panda.tool_position(goal), axis=1)
    assert moved.max() <= 0.0105
    piece = Goal(promp, goal, tol, 0.05)
    w = _perturbed(promp, 3)
    rows = piece.rows(piece.evaluate(w), np.ones(len(w)))
    fd = _fd_rows(lambda x: np.concatenate([piece.evaluate(x).position_error, piece.evaluate(x).end_velocity]), w)
    assert np.allclose(rows.A, fd, atol=1e-7)


def test_clearance_rows_match_finite_differences(panda, promp):
    """Each row is the gradient of its sample's distance to its sphere, in the weights."""
    z_mid = promp.mean([0.5])[0]
    centre = panda.tool_position(z_mid) + [0.0, 0.0, -0.12]
    pred = aa.Prediction.static(centre, 0.06, horizon=4.0)
    deformer = SpatialDeformer(panda, promp, goal_tolerance=None)
    prob = deformer.problem(0.1, promp.mu_w, pred, 1.0 / promp.duration)
    w = _perturbed(promp, 4, 0.01)
    state = prob.link_clearance.evaluate(w, jacobian=True)
    rows = prob.link_clearance.rows(state, np.full(len(w), 0.5))
    assert len(rows) > 3
    pc = state.path
    caps = panda.capsule_clearance
    checked = 0
    for r in range(len(rows)):
        # find the (window, body, sphere) this row came from by its right-hand side
        need = pc.distance - pc.inflation[:, :, None] - prob.margin - prob.link_clearance.target_slack
        j, b, k = np.argwhere(np.isclose(-need, rows.lo[r], rtol=0, atol=1e-12))[0]
        sample, sphere = pc.sample[j, b], pc.sphere[j, b, k]
        phi = prob.path.phi_fine[sample]
        centre_s, radius_s = prob.path.centers[j, sphere], prob.path.radii[j, sphere]

        def distance(x, phi=phi, b=b, c=centre_s, rad=radius_s):
            q = phi @ promp.weight_matrix(x).T
            return np.array([caps.evaluate(q[None], c[None], rad).distance[0, b, 0]])
        fd = _fd_rows(distance, w)[0]
        assert np.allclose(rows.A[r], fd, atol=1e-5), (j, b, k)
        checked += 1
    assert checked == len(rows)


spheres = st.tuples(st.floats(0.2, 0.8), st.floats(-0.4, 0.4), st.floats(-0.3, 0.4), st.floats(0.03, 0.1))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sphere=spheres, phase=st.floats(0.0, 0.9), seed=st.integers(0, 1000))
def test_path_slack_is_a_lower_bound_between_samples(panda, promp, sphere, phase, seed):
    """The path check's slack per window bounds the true capsule distance at every phase
    of the window (checked at 8 times the fine resolution) for random plans."""
    x, y, zc, r = sphere
    pred = aa.Prediction.static([x, y, zc], r, horizon=5.0)
    w = _perturbed(promp, seed, 0.1)
    check = PathCheck(panda, promp, 0.1, phase, pred, 1.0 / promp.duration)
    pc = check.clearance(w, nearest=1)
    z = np.linspace(phase, 1.0, 8 * len(check.z_fine))
    d = panda.clearance_batch(promp.trajectory(w, z), [[x, y, zc]], r).distance[:, :, 0]  # (Z, B)
    for j, (lo, hi) in enumerate(check.window):
        inside = (z >= lo - 1e-12) & (z <= hi + 1e-12)
        assert np.all(d[inside].min(axis=0) >= pc.slack[j] + check.margin - 1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_the_curvature_bound_holds_for_every_body_point(panda, promp, seed):
    """|x''| of capsule end points along a random plan (finite differences at 20000
    phases) never exceeds the bound the path check uses."""
    w = _perturbed(promp, seed, 0.2)
    check = PathCheck(panda, promp, 0.1, 0.0, aa.Prediction.static([3.0, 3.0, 3.0], 0.1), 1.0 / promp.duration)
    bound = check.curvature(w)
    z = np.linspace(0.0, 1.0, 20001)
    a, b = panda.capsule_clearance.world_segments_batch(promp.trajectory(w, z))
    h = z[1] - z[0]
    body = panda.capsule_clearance.primitive_body
    for ends in (a, b):
        second = np.linalg.norm(ends[2:] - 2 * ends[1:-1] + ends[:-2], axis=2) / h**2  # (Z-2, P)
        assert np.all(second.max(axis=0) <= bound[body] * 1.001 + 1e-6)


def _random_qp(seed, n=12, m=20):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((m, n))
    soft = Rows(a[: m // 2], rng.uniform(-0.3, 0.5, m // 2), np.full(m // 2, np.inf), "soft")
    hard = Rows(a[m // 2:], rng.uniform(-1.0, -0.1, m - m // 2), rng.uniform(0.1, 1.0, m - m // 2), "hard")
    return rng.standard_normal(n), [soft, hard]


@pytest.mark.parametrize("seed", range(8))
def test_the_two_qp_engines_agree(seed):
    grad, rows = _random_qp(seed)
    n = len(grad)
    scale = np.full(n, 0.5)
    h = 2.0 * np.eye(n)
    trust, active = np.full(n, 0.8), np.ones(n, dtype=bool)
    steps = [StepQP(h, scale, engine=engine).solve(grad, rows, trust, active, 1.0) for engine in ("daqp", "proxqp")]
    assert all(s is not None for s in steps)
    assert np.allclose(steps[0].dw, steps[1].dw, atol=2e-4)
    assert steps[0].tau == pytest.approx(steps[1].tau, abs=2e-5)
    assert np.all(np.abs(steps[0].dw) <= trust + 1e-9)


def test_qp_engine_is_checked():
    with pytest.raises(aa.ArmadaptError, match="engine"):
        StepQP(np.eye(2), np.ones(2), engine="cplex")


def test_windows_no_forecast_step_reaches_keep_the_activation_distance(panda, promp):
    """A forecast that ends before the motion: the windows after its horizon have no
    sphere, keep the activation distance whatever the plan, and give no rows; the
    windows it reaches are checked as before (the same slack as a longer forecast's)."""
    rate = 1.0 / promp.duration
    point = panda.tool_position(promp.mean([0.1])[0]) + [0.0, 0.0, -0.12]
    short = aa.Prediction.static(point, 0.05, horizon=0.6, dt=0.05)
    check = PathCheck(panda, promp, 0.1, 0.0, short, rate)
    assert check.empty.any() and not check.empty.all()
    w = _perturbed(promp, 5)
    pc = check.clearance(w, jacobian=True)
    assert np.all(pc.slack[check.empty] == check.activation - check.margin)
    assert np.all(pc.sphere[check.empty] == -1)
    reached = ~check.empty
    assert np.all(pc.slack[reached] <= check.activation - check.margin + 1e-12)
    assert pc.slack[reached].min() < 0.2  # the sphere is near the path: the reached windows see it


@settings(max_examples=50, deadline=None)
@given(start=st.floats(0.0, 0.999), count=st.integers(2, 400))
def test_replan_grids_are_linspace(start, count):
    from armadapt.adapt.path import span

    z = span(start, count)
    assert z[0] == start and z[-1] == 1.0
    assert np.allclose(z, np.linspace(start, 1.0, count), rtol=0, atol=1e-14)


def test_goal_violations_of_many_plans_are_each_plans_own(panda, promp):
    goal = promp.mean([1.0])[0]
    rest = np.abs(promp.mean_velocity([1.0])[0]) + 0.05  # the taught end speed is at rest
    piece = Goal(promp, goal, demonstrated_tolerance(panda, promp, goal), rest)
    plans = np.array([_perturbed(promp, s, 0.02 * s) for s in range(8)])
    many = piece.violations(plans)
    assert np.allclose(many, [piece.evaluate(w).violation for w in plans], rtol=0, atol=1e-12)
    assert many[0] == 0.0 and many[-1] > 0.0


@pytest.mark.parametrize("phase", [0.0, 0.4, 0.85])
def test_the_taught_motion_from_here_has_the_least_objective(panda, promp, phase):
    """``P(mu_w)`` minimises eq. (2) over the plans that continue the executed one and
    end at the goal: every other such plan (random plans projected onto them) costs at
    least as much, so ``reducible`` is what any step could still gain."""
    deformer = SpatialDeformer(panda, promp, clock="modelled")
    far = aa.Prediction.static([3.0, 3.0, 3.0], 0.05, horizon=1.0)
    given = _perturbed(promp, 7)
    prob = deformer.problem(phase, given, far, 1.0 / promp.duration)
    home = prob.returned()
    e, target, _ = prob._projector
    floor = prob.objective(home)
    rng = np.random.default_rng(11)
    for _ in range(20):
        other = prob.matched(promp.mu_w + 0.1 * rng.standard_normal(promp.n_weights))
        assert np.allclose(e @ other, target, atol=1e-9)
        assert prob.objective(other) >= floor - 1e-9
    assert prob.reducible(prob.objective(given)) == pytest.approx(max(prob.objective(given) - floor, 0.0))



@pytest.mark.parametrize("phase", [0.0, 0.3, 0.6])
def test_starts_continue_the_executed_acceleration(panda, promp, phase):
    """Where the system is well posed, a matched start (a demonstration or the taught
    motion moved to continue the executed plan) keeps the executed plan's acceleration
    too, not only its position and velocity: a start that stepped it by 1-4.5 rad/s^2
    ran 14 refused QPs on the crossing bench. Its continuity violation is nil."""
    deformer = SpatialDeformer(panda, promp, clock="modelled")
    far = aa.Prediction.static([3.0, 3.0, 3.0], 0.05, horizon=1.0)
    prob = deformer.problem(phase, _perturbed(promp, 3), far, 1.0 / promp.duration)
    assert prob._projector[0].shape[0] == 4 * promp.n_joints  # position, velocity, acceleration, goal
    for w in [promp.mu_w, *promp.demo_weights]:
        state = prob.continuity.evaluate(prob.matched(w))
        rate = prob.phase_rate
        assert np.abs(state.acceleration_error).max() * rate**2 < 1e-6  # rad/s^2
        assert state.violation == 0.0


def test_near_the_end_the_projection_leaves_the_acceleration_to_its_row(panda, promp):
    """At phase 0.9 the acceleration, the velocity, the position and the goal ask more of
    the few basis functions left than they can give together (the Gram matrix is
    singular): the projection keeps position, velocity and goal, and moves no weight by
    more than a few radians (3 on this plan; with the acceleration rows, 1244)."""
    deformer = SpatialDeformer(panda, promp, clock="modelled")
    far = aa.Prediction.static([3.0, 3.0, 3.0], 0.05, horizon=1.0)
    prob = deformer.problem(0.9, _perturbed(promp, 3), far, 1.0 / promp.duration)
    assert prob._projector[0].shape[0] == 3 * promp.n_joints  # position, velocity, goal
    for w in [promp.mu_w, *promp.demo_weights]:
        moved = prob.matched(w)
        state = prob.continuity.evaluate(moved)
        assert np.abs(state.position_error).max() < 1e-8 and np.abs(state.velocity_error).max() < 1e-6
        assert np.abs(moved - w).max() < 5.0


def test_the_limit_rows_aim_inside_after_the_executed_sample(panda, promp):
    """Every limit row after the first sample asks for ``aim`` of room (rad; rad/s for
    velocities, so ``aim / rate`` in phase units), the first (the executed plan's, which
    continuity pins) for none: the pads move with the weights, and a step onto the
    boundary found the next iterate a few micro-radians over it (an SQP run of the
    crossing bench stalled that way, 4e-6 rad short of feasible, until its budget ran out)."""
    rate = 1.0 / promp.duration
    w = promp.mu_w.copy()
    n = promp.n_basis
    plain = JointLimits(panda, promp, 0.2, rate, n_samples=32, aim=0.0)
    w[3 * n:4 * n] += panda.upper[3] - plain.evaluate(w).q[:, 3].max() - 1e-3  # joint 4 near its top
    aimed = JointLimits(panda, promp, 0.2, rate, n_samples=32, aim=1e-5)
    trust = np.full(len(w), 10.0)  # every row
    a, b = plain.rows(plain.evaluate(w), trust), aimed.rows(aimed.evaluate(w), trust)
    assert np.array_equal(a.A, b.A)
    n_q = 32 * promp.n_joints  # position rows first, sample-major, then velocity and acceleration rows
    sample = np.tile(np.repeat(np.arange(32), promp.n_joints), 3)
    row = np.arange(len(a.lo))
    room = np.where(row < n_q, 1e-5, np.where(row < 2 * n_q, 1e-5 / rate, 1e-5 / rate**2)) * (sample > 0)
    assert np.allclose(b.lo - a.lo, room, rtol=0, atol=1e-11)
    assert np.allclose(a.hi - b.hi, room, rtol=0, atol=1e-11)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("exact", [False, True])
def test_compact_joint_rows_give_the_qp_of_their_dense_rows(seed, exact):
    """The QP built from :class:`JointRows` (the limits', continuity's and goal's
    compact form) is the one built from their dense rows: same matrix, bounds and
    step, with inactive weights, soft rows beside them and bounds the iterate breaks."""
    rng = np.random.default_rng(seed)
    n_joints, n_basis = 3, 5
    n = n_joints * n_basis
    compact = JointRows(rng.standard_normal((9, n_basis)), rng.integers(0, n_joints, 9), n_joints,
                        rng.uniform(-1.0, 0.3, 9), rng.uniform(-0.2, 1.0, 9))
    dense = Rows(compact.A, compact.lo, compact.hi, "hard")
    assert np.count_nonzero(compact.A) == 9 * n_basis
    soft = Rows(rng.standard_normal((4, n)), rng.uniform(-0.3, 0.5, 4), np.full(4, np.inf), "soft")
    grad, trust = rng.standard_normal(n), rng.uniform(0.2, 0.8, n)
    active = rng.uniform(size=n) > 0.2
    qp = StepQP(2.0 * np.eye(n), np.full(n, 0.5))
    steps = [qp.solve(grad, [piece, soft], trust, active, 1.0, exact=exact) for piece in (compact, dense)]
    assert (steps[0] is None) == (steps[1] is None)
    if steps[0] is not None:
        assert np.allclose(steps[0].dw, steps[1].dw, rtol=0, atol=1e-12)
        assert steps[0].tau == pytest.approx(steps[1].tau, abs=1e-12)
        assert np.all(steps[0].dw[~active] == 0.0)
    cols = np.flatnonzero(active)
    built = [_constraint_matrix([soft, piece], cols, n, np.full(len(cols), 0.5)) for piece in (compact, dense)]
    for a, b in zip(*built):
        assert np.array_equal(a, b)


def test_the_continuity_and_goal_rows_are_compact_and_match_their_constraints(panda, promp):
    """The pieces linear in ``w`` emit :class:`JointRows` whose dense form is the
    gradient of their own ``constraint`` (the rows the SLSQP reference uses)."""
    rate = 1.0 / promp.duration
    w = _perturbed(promp, 3)
    goal = promp.mean([1.0])[0]
    pieces = [Continuity(promp, 0.3, w, rate),
              Goal(promp, goal, demonstrated_tolerance(panda, promp, goal), np.full(promp.n_joints, 0.05))]
    for piece in pieces:
        rows = piece.rows(piece.evaluate(w), np.full(len(w), 1.0))
        assert isinstance(rows, JointRows)
        _, gradient = piece.constraint(w)
        assert np.array_equal(rows.A, -gradient[: len(rows)])  # g = tol - (A w - e): its rows are -A


@pytest.mark.parametrize("seed", range(5))
def test_the_compiled_limit_state_and_rows_are_the_definitions(panda, promp, seed):
    """:meth:`JointLimits.evaluate` and ``rows`` (compiled) against the definitions in
    numpy: positions and velocities on the grid from :meth:`ProMP.trajectory`, the
    violation from the batched ``violations``, and each row's selection and bounds."""
    rate = 1.0 / promp.duration
    piece = JointLimits(panda, promp, 0.1 * seed, rate, n_samples=40)
    w = _perturbed(promp, seed, 0.6)  # far enough out to break some limits
    state = piece.evaluate(w)
    assert np.allclose(state.q, promp.trajectory(w, piece.z), rtol=0, atol=1e-12)
    assert np.allclose(state.dq, promp.trajectory(w, piece.z, 1), rtol=0, atol=1e-12)
    assert np.allclose(state.ddq, promp.trajectory(w, piece.z, 2), rtol=0, atol=1e-9)
    middle = 0.5 * (w.reshape(promp.n_joints, -1).max(axis=1) + w.reshape(promp.n_joints, -1).min(axis=1))
    spread = np.abs(w.reshape(promp.n_joints, -1) - middle[:, None])
    pad = piece.h**2 / 8.0 * spread @ promp.basis.derivative_bound(2)
    pad_v = piece.h**2 / 8.0 * spread @ promp.basis.derivative_bound(3)
    pad_a = piece.h**2 / 8.0 * spread @ promp.basis.derivative_bound(4)
    assert np.allclose(state.pad_q, pad, rtol=0, atol=1e-15) and np.allclose(state.pad_v, pad_v, rtol=0, atol=1e-15)
    assert np.allclose(state.pad_a, pad_a, rtol=1e-12, atol=0)
    over = max(np.max(piece.lower + pad - state.q), np.max(state.q - piece.upper + pad),
               np.max((np.abs(state.dq) - piece.v_max + pad_v) * rate),
               np.max((np.abs(state.ddq) - piece.a_max + pad_a) * rate**2))
    assert state.violation == pytest.approx(max(over - piece.tolerance, 0.0), abs=1e-12)
    others = np.array([_perturbed(promp, seed + k, 0.6) for k in range(4)])
    assert np.array_equal(piece.violations(others), [piece.evaluate(x).violation for x in others])
    assert piece.violations(others).max() > 0.0  # plans that break a limit are among them
    trust = np.random.default_rng(seed).uniform(0.0, 0.3, len(w))
    rows = piece.rows(state, trust)
    step = trust.reshape(promp.n_joints, -1).max(axis=1)
    below, above = state.q - (piece.lower + state.pad_q), (piece.upper - state.pad_q) - state.q
    v, a = piece.v_max - state.pad_v, piece.a_max - state.pad_a
    near = np.flatnonzero((below < step) | (above < step))
    fast = np.flatnonzero(np.abs(state.dq) + np.abs(piece.dphi).sum(axis=1)[:, None] * step > v)
    bent = np.flatnonzero(np.abs(state.ddq) + np.abs(piece.ddphi).sum(axis=1)[:, None] * step > a)
    assert len(rows) == len(near) + len(fast) + len(bent) > 0
    chosen = np.concatenate([near, fast, bent])
    k, i = chosen // promp.n_joints, chosen % promp.n_joints
    family = np.repeat([0, 1, 2], [len(near), len(fast), len(bent)])  # position, velocity, acceleration
    assert np.array_equal(rows.joints, i)
    assert np.array_equal(rows.basis, np.choose(family[:, None], [piece.phi[k], piece.dphi[k], piece.ddphi[k]]))
    aim = np.where(k > 0, 1e-5, 0.0)
    value = np.choose(family, [state.q[k, i], state.dq[k, i], state.ddq[k, i]])
    lo = np.choose(family, [piece.lower[i] + state.pad_q[i] + aim, -v[i] + aim / rate, -a[i] + aim / rate**2])
    hi = np.choose(family, [piece.upper[i] - state.pad_q[i] - aim, v[i] - aim / rate, a[i] - aim / rate**2])
    assert np.allclose(rows.lo, lo - value, rtol=0, atol=1e-12)
    assert np.allclose(rows.hi, hi - value, rtol=0, atol=1e-12)


def _clearance_rows_reference(piece, state, trust):
    """:meth:`LinkClearance.rows` by its definition, in numpy and plain Python."""
    pc, nq = state.path, piece.nq
    target = piece.target_slack if state.violation > 0.0 else 0.1 * piece.target_slack
    n_body, n_keep = pc.distance.shape[1:]
    need = (pc.distance[1:] - pc.inflation[1:, :, None] - (piece.margin + target)).reshape(-1)
    grad = pc.jacobian[1:].reshape(-1, nq)
    reach = np.abs(grad) @ trust.reshape(nq, -1).max(axis=1)
    kept = np.flatnonzero(need < reach + 1e-3)
    window = kept // (n_body * n_keep)
    rows, lows = [], []
    for k in kept[np.lexsort((need[kept], window))]:
        j, b = k // (n_body * n_keep), (k // n_keep) % n_body
        mine = [g for jj, g in rows if jj == j]
        norm = np.linalg.norm(grad[k])
        if len(mine) >= piece.rows_per_window or norm ** 2 < 1e-12:
            continue
        if any(abs(grad[k] @ g) >= 0.95 * norm * np.linalg.norm(g) for g in mine):
            continue
        rows.append((j, grad[k]))
        phi = piece.path.phi_fine[pc.sample[1:][j, b]]
        lows.append((np.outer(grad[k], phi).ravel(), -need[k]))
    return np.array([a for a, _ in lows]).reshape(-1, nq * piece.n_basis), np.array([lo for _, lo in lows])


@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_clearance_rows_are_their_definition(panda, promp, seed):
    """The compiled selection of clearance rows (per window the tightest pairs a step
    can reach, not nearly parallel) against the definition in plain Python, on hands
    across the path near several links at once and trust regions small to large."""
    rng = np.random.default_rng(seed)
    rate = 1.0 / promp.duration
    z = rng.uniform(0.3, 0.8)
    near = panda.tool_position(promp.mean([z])[0]) + rng.normal(0.0, 0.05, 3)
    points = near + rng.normal(0.0, 0.02, (20, 3))
    pred = aa.Prediction.static(points, rng.uniform(0.05, 0.12), horizon=6.0)
    prob = SpatialDeformer(panda, promp, **{"clock": "modelled"}).problem(rng.uniform(0.0, 0.3), promp.mu_w,
                                                                        pred, rate)
    piece = prob.link_clearance
    w = _perturbed(promp, seed, 0.05)
    state = piece.evaluate(w, jacobian=True)
    for trust in (0.01, 0.1, 1.0):
        rows = piece.rows(state, np.full(len(w), trust))
        a, lo = _clearance_rows_reference(piece, state, np.full(len(w), trust))
        assert rows.A.shape == a.shape
        assert np.allclose(rows.A, a, rtol=0, atol=1e-14) and np.allclose(rows.lo, lo, rtol=0, atol=1e-14)
    assert len(piece.rows(state, np.full(len(w), 1.0))) > 2
