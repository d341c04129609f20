import json

import numpy as np
import pytest
from helpers import smooth_demos
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy import stats

import armadapt as aa
from armadapt.errors import InputError, PrompFileError


def _known_distribution(n_joints=2, n_basis=7, seed=0):
    rng = np.random.default_rng(seed)
    dim = n_joints * n_basis
    mu = rng.standard_normal(dim)
    a = rng.standard_normal((dim, dim)) * 0.3
    sigma = a @ a.T / dim + 0.05 * np.eye(dim)
    return mu, sigma


def _demos_from(mu, sigma, n_demos, n_joints=2, n_samples=80, seed=1, noise=1e-4):
    rng = np.random.default_rng(seed)
    basis = aa.RBFBasis.uniform(len(mu) // n_joints)
    names = [f"j{i}" for i in range(n_joints)]
    weights = rng.multivariate_normal(mu, sigma, size=n_demos)
    demos = []
    for w in weights:
        duration = rng.uniform(1.0, 3.0)
        t = np.linspace(0.0, duration, n_samples)
        q = basis(t / duration) @ w.reshape(n_joints, -1).T + noise * rng.standard_normal((n_samples, n_joints))
        demos.append(aa.Demo(t, q, names))
    return demos


@pytest.fixture(scope="module")
def promp3():
    return aa.ProMP.fit(smooth_demos(n_demos=12, n_joints=3, seed=3))


def test_fit_recovers_known_weight_distribution():
    mu, sigma = _known_distribution()
    n = 3000
    promp = aa.ProMP.fit(_demos_from(mu, sigma, n), ridge=1e-10, cov_reg=0.0)
    se_mu = np.sqrt(np.diag(sigma) / n)
    assert np.all(np.abs(promp.mu_w - mu) < 5 * se_mu + 1e-4)
    # the sample covariance entry (i, j) has variance (S_ij^2 + S_ii S_jj) / n
    se_sigma = np.sqrt((sigma**2 + np.outer(np.diag(sigma), np.diag(sigma))) / n)
    assert np.all(np.abs(promp.sigma_w - sigma) < 5 * se_sigma + 1e-4)
    assert np.allclose(promp.noise, 1e-8, rtol=0.2)
    assert promp.n_weights == 14 and promp.demo_weights.shape == (n, 14)


def test_durations_and_demo_lengths_may_differ():
    demos = smooth_demos(n_demos=5, seed=2)
    durations = [d.duration for d in demos]
    promp = aa.ProMP.fit(demos)
    assert promp.duration == pytest.approx(np.mean(durations))
    short = aa.Demo(np.linspace(0, 1, 40), demos[0].q[::5][:40], demos[0].joint_names)
    assert aa.ProMP.fit([*demos, short]).n_weights == promp.n_weights


def test_mean_and_covariance_match_monte_carlo(promp3):
    z = np.linspace(0, 1, 9)
    samples = promp3.sample(z, n=40000, rng=0)
    mean, cov = promp3.mean_cov(z)
    std = promp3.std(z)
    assert np.all(np.abs(samples.mean(axis=0) - mean) < 5 * std / np.sqrt(40000) + 1e-12)
    mc_cov = np.einsum("mti,mtj->tij", samples - mean, samples - mean) / len(samples)
    scale = np.sqrt(np.einsum("ti,tj->tij", std**2, std**2))
    assert np.all(np.abs(mc_cov - cov) < 6 * scale * np.sqrt(2 / 40000) + 1e-12)
    assert np.allclose(promp3.cov(z), cov) and np.allclose(promp3.mean(z), mean)
    assert np.all(np.linalg.eigvalsh(cov) > -1e-12)
    assert np.allclose(promp3.cov(z, noise=True) - cov, np.diag(promp3.noise))


def test_phase_derivatives_match_finite_differences(promp3):
    z = np.linspace(0.02, 0.98, 25)
    h = 1e-5
    fd_v = (promp3.mean(z + h) - promp3.mean(z - h)) / (2 * h)
    fd_a = (promp3.mean_velocity(z + h) - promp3.mean_velocity(z - h)) / (2 * h)
    assert np.allclose(promp3.mean_velocity(z), fd_v, rtol=1e-6, atol=1e-6)
    assert np.allclose(promp3.mean_acceleration(z), fd_a, rtol=1e-5, atol=1e-4)
    w = promp3.sample_weights(3, rng=1)
    traj = promp3.trajectory(w, z, derivative=1)
    assert traj.shape == (3, len(z), 3)
    assert np.allclose(traj[1], (promp3.trajectory(w[1], z + h) - promp3.trajectory(w[1], z - h)) / (2 * h),
                       atol=1e-6)


def _dense_h(promp, z):
    phi = promp.basis(np.atleast_1d(z))
    d, n = promp.n_joints, promp.n_basis
    h = np.zeros((len(phi), d, d * n))
    for j in range(d):
        h[:, j, j * n:(j + 1) * n] = phi
    return h.reshape(-1, d * n)


@pytest.mark.parametrize("with_cov", [False, True])
def test_conditioning_matches_closed_form(promp3, with_cov):
    z = np.array([0.3, 0.7])
    rng = np.random.default_rng(4)
    q = promp3.mean(z) + 0.2 * rng.standard_normal((2, 3))
    cov = np.diag([1e-3, 2e-3, 3e-3]) if with_cov else None
    cond = promp3.condition(z, q, cov)
    h = _dense_h(promp3, z)
    r = np.kron(np.eye(2), cov) if with_cov else np.zeros((6, 6))
    s = h @ promp3.sigma_w @ h.T + r
    k = promp3.sigma_w @ h.T @ np.linalg.inv(s)
    mu = promp3.mu_w + k @ (q.ravel() - h @ promp3.mu_w)
    sigma = promp3.sigma_w - k @ h @ promp3.sigma_w
    assert np.allclose(cond.mu_w, mu, atol=1e-9)
    assert np.allclose(cond.sigma_w, sigma, atol=1e-8 * np.abs(sigma).max())
    if not with_cov:
        assert np.allclose(cond.mean(z), q, atol=1e-9)
        assert np.all(cond.std(z) < 1e-4 * promp3.std(z))
    assert np.all(np.linalg.eigvalsh(cond.sigma_w) > 0)


@pytest.mark.parametrize("z", [0.0, 0.37, 1.0])
@pytest.mark.parametrize("with_velocity", [False, True])
def test_pass_through_is_the_dense_closed_form(promp3, z, with_velocity):
    """The compiled joint-by-joint solve against ``mu + D E^T (E D E^T)^-1 (e - E mu)``
    with the dense rows and LAPACK, and the motion does pass through the point."""
    rng = np.random.default_rng(11)
    d = promp3.n_joints
    q = promp3.mean([z])[0] + 0.3 * rng.standard_normal(d)
    dq = rng.standard_normal(d) if with_velocity else None
    w = promp3.pass_through(z, q, dq)
    rows = [np.kron(np.eye(d), promp3.basis.reference(np.array([z]), 0))]
    wanted = [q]
    if with_velocity:
        rows.append(np.kron(np.eye(d), promp3.basis.reference(np.array([z]), 1)))
        wanted.append(dq)
    e, target = np.vstack(rows), np.concatenate(wanted)
    var = np.diag(promp3.sigma_w)
    dense = promp3.mu_w + var * (e.T @ np.linalg.solve((e * var) @ e.T, target - e @ promp3.mu_w))
    assert np.allclose(w, dense, rtol=1e-9, atol=1e-12)
    assert np.allclose(promp3.trajectory(w, [z])[0], q, atol=1e-9)
    if with_velocity:
        assert np.allclose(promp3.trajectory(w, [z], derivative=1)[0], dq, atol=1e-8)
    with pytest.raises(InputError, match="dq"):
        promp3.pass_through(z, q, np.full(d, np.nan))
    with pytest.raises(InputError, match="q must be 3"):
        promp3.pass_through(z, ["a", "b", "c"])
    with pytest.raises(InputError, match="phase"):
        promp3.pass_through(np.nan, q)


def test_condition_single_via_point_scalar_phase(promp3):
    q = promp3.mean(0.5)[0] + 0.1
    cond = promp3.condition(0.5, q)
    assert np.allclose(cond.mean(0.5)[0], q, atol=1e-10)
    with pytest.raises(InputError):
        promp3.condition(0.5, np.zeros(2))
    with pytest.raises(InputError):
        promp3.condition(0.5, q, cov=-np.eye(3))
    with pytest.raises(InputError):
        promp3.condition(0.5, np.full(3, np.nan))


def test_log_likelihood_matches_dense_gaussian(promp3):
    z = np.linspace(0, 1, 15)
    q = promp3.sample(z, 1, rng=5)[0]
    h = _dense_h(promp3, z)
    cov = h @ promp3.sigma_w @ h.T + np.kron(np.eye(len(z)), np.diag(promp3.noise))
    # q is stacked (t, joint): build the dense model in the same order
    mean = (h @ promp3.mu_w)
    dense = stats.multivariate_normal(mean, cov).logpdf(q.reshape(-1))
    assert promp3.log_likelihood(q, z) == pytest.approx(dense, rel=1e-8)


def test_long_demos_are_stable():
    rng = np.random.default_rng(6)
    t = np.linspace(0, 5, 1000)
    names = [f"j{i}" for i in range(7)]
    demos = [aa.Demo(t, np.sin(0.5 * t[:, None] * (1 + 0.1 * np.arange(7)) + rng.normal(0, 0.1, 7))
                     + 1e-3 * rng.standard_normal((1000, 7)), names) for _ in range(10)]
    promp = aa.ProMP.fit(demos)
    z = np.linspace(0, 1, 1000)
    cov = promp.cov(z)
    assert np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov) > -1e-12)
    assert np.isfinite(promp.log_likelihood(demos[0].q, demos[0].phase))
    assert np.all(promp.fit_report(demos).rmse < 0.01)


def test_fit_rejects_bad_input():
    demos = smooth_demos(n_demos=3)
    with pytest.raises(InputError, match="at least 2"):
        aa.ProMP.fit(demos[:1])
    other = aa.Demo(demos[0].t, demos[0].q, ["a", "b", "c"])
    with pytest.raises(InputError, match="disagree"):
        aa.ProMP.fit([demos[0], other])
    with pytest.raises(InputError):
        aa.ProMP.fit(demos, ridge=-1)


def test_save_load_round_trips_bit_exactly(promp3, tmp_path):
    path = promp3.save(tmp_path / "m.promp.json")
    loaded = aa.ProMP.load(path)
    for name in ("mu_w", "sigma_w", "noise", "demo_weights"):
        assert np.array_equal(getattr(loaded, name), getattr(promp3, name))
    assert np.array_equal(loaded.basis.centers, promp3.basis.centers)
    assert loaded.basis.width == promp3.basis.width and loaded.duration == promp3.duration
    assert loaded.joint_names == promp3.joint_names
    doc = json.loads(path.read_text())
    assert doc["format"] == "armadapt.promp" and doc["version"] == 1
    assert "armadapt_version" in doc["source"] and "date" in doc["source"]
    assert [p.name for p in tmp_path.iterdir()] == ["m.promp.json"]  # no temp file left


def _doc(promp):
    return json.loads(json.dumps(promp.to_dict()))


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.update(format="other"), "format"),
        (lambda d: d.update(version=99), "version"),
        (lambda d: d.pop("mu_w"), "mu_w"),
        (lambda d: d.update(mu_w=d["mu_w"][:-1]), "mu_w"),
        (lambda d: d.update(noise=[1.0]), "noise"),
        (lambda d: d["sigma_w"][0].__setitem__(1, d["sigma_w"][0][1] + 1.0), "symmetric"),
        (lambda d: d.update(sigma_w=(-np.eye(len(d["mu_w"]))).tolist()), "positive definite"),
        (lambda d: d.update(joint_names=["a"] * len(d["joint_names"])), "duplicates"),
        (lambda d: d.update(duration=-1.0), "duration"),
        (lambda d: d["basis"].update(width=0.0), "width"),
        (lambda d: d.update(mu_w=["x"] * len(d["mu_w"])), "mu_w"),
    ],
)
def test_load_says_what_is_wrong(promp3, tmp_path, mutate, message):
    doc = _doc(promp3)
    mutate(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(PrompFileError, match=message) as info:
        aa.ProMP.load(path)
    assert str(path) in str(info.value)


def test_load_missing_and_invalid_json(tmp_path):
    with pytest.raises(PrompFileError, match="ProMP file not found"):
        aa.ProMP.load(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(PrompFileError, match="line 1"):
        aa.ProMP.load(bad)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["joint_names", "basis", "duration", "mu_w", "sigma_w", "noise", "format", "version"]),
       value=st.one_of(st.none(), st.integers(), st.floats(allow_nan=True), st.text(max_size=5),
                       st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4)))
@example(key="noise", value=[0.0, 0.0, 0.0])  # a valid file (found by a clean-clone CI run)
def test_any_corrupted_field_is_a_clear_error(promp3, tmp_path, key, value):
    """A corrupted field either still makes a valid file or is a PrompFileError, never a crash."""
    doc = _doc(promp3)
    doc[key] = value
    path = tmp_path / "fuzz.json"
    path.write_text(json.dumps(doc))
    try:
        loaded = aa.ProMP.load(path)
    except PrompFileError as exc:
        assert str(path) in str(exc)
    else:  # still valid: a positive duration, or one non-negative noise variance per joint
        if key == "noise":
            assert isinstance(value, list) and len(value) == promp3.n_joints
            assert np.array_equal(loaded.noise, value) and np.all(loaded.noise >= 0)
        else:
            assert key == "duration" and isinstance(value, int | float) and value > 0
            assert loaded.duration == value


def test_a_promp_goes_to_movement_primitives_and_back_unchanged():
    """The same basis both ways: movement_primitives' mean and variance trajectories of
    the converted ProMP are ours (time = phase), and converting back gives our weight
    distribution; a basis that is not movement_primitives' is refused with the reason."""
    mp = pytest.importorskip("movement_primitives.promp")
    from armadapt.basis import RBFBasis

    promp = aa.ProMP.load("scenes/pick_place/F_to_E.promp.json")
    theirs = promp.to_movement_primitives()
    assert isinstance(theirs, mp.ProMP)
    z = np.linspace(0.0, 1.0, 37)
    assert np.allclose(theirs.mean_trajectory(z), promp.mean(z), atol=1e-12)
    ours_var = np.array([np.diag(c) for c in promp.mean_cov(z)[1]])  # without the observation noise
    assert np.allclose(theirs.var_trajectory(z), ours_var, rtol=1e-9, atol=1e-12)
    back = aa.ProMP.from_movement_primitives(theirs, promp.joint_names, promp.duration, promp.noise)
    assert np.array_equal(back.mu_w, promp.mu_w) and np.allclose(back.sigma_w, promp.sigma_w, atol=0)
    assert back.duration == promp.duration and back.joint_names == promp.joint_names
    assert np.allclose(back.mean(z), promp.mean(z), atol=1e-12)
    # learnt by movement_primitives itself, read by armadapt
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 50)
    demos = np.stack([np.column_stack([np.sin(3 * t + a), np.cos(2 * t - a)]) for a in 0.1 * rng.standard_normal(5)])
    learnt = mp.ProMP(2, 8)
    learnt.imitate(np.tile(t, (5, 1)), demos)
    read = aa.ProMP.from_movement_primitives(learnt, ["a", "b"], 2.0)
    assert np.allclose(read.mean(t), learnt.mean_trajectory(t.copy()), atol=1e-12)
    with pytest.raises(InputError, match="fixes the basis width"):
        aa.ProMP(promp.joint_names, RBFBasis.uniform(promp.n_basis, 0.01), promp.mu_w, promp.sigma_w,
                 promp.noise, promp.duration).to_movement_primitives()
    with pytest.raises(InputError, match="dimensions"):
        aa.ProMP.from_movement_primitives(learnt, ["a"], 2.0)
