import numpy as np
import pytest

from armadapt.human.kalman import HandFilter

NOISE = 0.005 / np.sqrt(3)  # 5 mm RMS 3-D marker error


def min_jerk_reach(distance=0.4, duration=1.0, rate=110.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(-0.5, duration + 0.5, 1 / rate)
    tau = np.clip(t / duration, 0, 1)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    sd = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    direction = np.array([1.0, 0.5, 0.2]) / np.linalg.norm([1.0, 0.5, 0.2])
    pos = np.outer(distance * s, direction) + [0.6, 0.0, 0.1]
    vel = np.outer(distance * sd, direction)
    return t, pos, vel, pos + rng.normal(0, NOISE, pos.shape)


def test_velocity_error_on_a_minimum_jerk_reach():
    errors = []
    for seed in range(5):
        t, pos, vel, obs = min_jerk_reach(seed=seed)
        f = HandFilter()
        for k in range(len(t)):
            f.update(t[k], obs[k])
            if 0.0 <= t[k] <= 1.0:
                errors.append(np.linalg.norm(f.velocity - vel[k]))
    assert np.sqrt(np.mean(np.square(errors))) < 0.1


def test_dropouts_and_outliers_do_not_derail_it():
    t, pos, vel, obs = min_jerk_reach(seed=1)
    obs = obs.copy()
    gap = (t > 0.3) & (t < 0.6)  # 0.3 s marker loss in the middle of the reach
    obs[gap] = np.nan
    outliers = np.flatnonzero(t > 0.7)[:: 9][:5]
    obs[outliers] += [0.5, 0.0, 0.0]  # 0.5 m jumps
    f = HandFilter()
    worst_after = 0.0
    used = []
    for k in range(len(t)):
        used.append(f.update(t[k], obs[k]))
        if t[k] > 0.7:
            worst_after = max(worst_after, np.linalg.norm(f.position - pos[k]))
    assert not any(used[k] for k in outliers)
    assert f.rejected_total == len(outliers)
    assert worst_after < 0.03
    assert np.linalg.norm(f.velocity - vel[-1]) < 0.1


@pytest.mark.parametrize("distance, duration", [(0.5, 0.4), (0.6, 0.3), (0.4, 0.2)])
def test_a_fast_reach_is_followed_not_thrown_away(distance, duration):
    """Reaches at 2.3-3.7 m/s at their peak, at 100 Hz with marker noise: the gate used
    to throw 14 samples of each away as outliers and the filter fell 9-20 cm behind the
    hand (a person who moves faster than the simulated one)."""
    t, pos, vel, obs = min_jerk_reach(distance, duration, rate=100.0)
    f = HandFilter()
    worst = 0.0
    for k in range(len(t)):
        f.update(t[k], obs[k])
        worst = max(worst, float(np.linalg.norm(f.position - pos[k])))
    assert np.linalg.norm(vel, axis=1).max() > 2.0  # fast indeed
    assert worst < 0.04, worst  # 3.1 cm at most (it was 9-20 cm)
    assert f.rejected_total <= 6


def test_outliers_that_disagree_stay_outliers_and_a_jump_that_stays_is_followed():
    """Two outliers in a row, far apart, are both thrown away; a marker that jumps and
    stays there (a relabelled marker, or a hand that really is there) is followed from
    the second sample on, at rest."""
    f = HandFilter()
    for k in range(50):
        f.update(k * 0.01, np.array([0.5, 0.0, 0.1]))
    assert not f.update(0.50, np.array([1.0, 0.0, 0.1]))
    assert not f.update(0.51, np.array([0.5, 0.5, 0.1]))  # 0.7 m from the last one in 10 ms
    assert np.linalg.norm(f.position - [0.5, 0.0, 0.1]) < 1e-3
    assert f.update(0.52, np.array([0.5, 0.0, 0.1]))
    assert not f.update(0.53, np.array([0.8, 0.0, 0.1]))
    assert f.update(0.54, np.array([0.8, 0.0, 0.1]))  # the same place again: the hand is there
    assert np.allclose(f.position, [0.8, 0.0, 0.1]) and np.allclose(f.velocity, 0.0)


def test_lost_marker_predicts_and_irregular_rates():
    f = HandFilter()
    f.update(0.0, np.zeros(3))
    for k in range(1, 50):
        f.update(k * 0.01, np.array([0.5 * k * 0.01, 0.0, 0.0]))
    before = f.position
    assert not f.update(0.55, np.full(3, np.nan))
    assert f.position[0] > before[0]  # predicted forward with the velocity
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.uniform(0.004, 0.02, 200))
    g = HandFilter()
    for tt in times:
        g.update(tt, np.array([0.3 * tt, 0.0, 0.0]))
    assert g.velocity[0] == pytest.approx(0.3, abs=0.02)


def test_the_compiled_cycle_is_filterpys_predict_and_update():
    """cv_step against filterpy's KalmanFilter.predict/update on the same model, over a
    noisy stream with irregular steps (the reference it replaces)."""
    import math

    from filterpy.kalman import KalmanFilter

    from armadapt.human.kalman import cv_step

    rng = np.random.default_rng(0)
    q, r = 0.15, 0.003
    ref = KalmanFilter(dim_x=6, dim_z=3)
    ref.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    ref.R = np.eye(3) * r**2
    ref.x = np.zeros((6, 1))
    ref.P = np.diag([r**2] * 3 + [1.0] * 3)
    x, P = ref.x.copy(), ref.P.copy()
    for k in range(300):
        dt = 0.01 * (1.0 + 0.2 * rng.uniform(-1, 1))
        f = np.eye(6)
        f[0, 3] = f[1, 4] = f[2, 5] = dt
        qm = np.zeros((6, 6))
        for i in range(3):
            qm[i, i], qm[i, i + 3], qm[i + 3, i], qm[i + 3, i + 3] = q * dt**3 / 3, q * dt**2 / 2, q * dt**2 / 2, q * dt
        ref.predict(F=f, Q=qm)
        z = np.array([math.sin(k * 0.05), 0.3 * k * 0.01, 0.1]) + rng.normal(0, r, 3)
        measure = k % 7 != 3  # some samples lost
        if measure:
            ref.update(z.reshape(3, 1))
        assert cv_step(x, P, dt, q, r**2, z, 1e9, measure) == measure
        assert np.allclose(x, ref.x, rtol=0, atol=1e-12) and np.allclose(P, ref.P, rtol=0, atol=1e-14)


def test_the_velocity_along_a_direction_is_the_velocity_s_component():
    """The control cycle's approach speed of the hand, against ``velocity @ direction``."""
    t, pos, vel, obs = min_jerk_reach(seed=2)
    f = HandFilter()
    rng = np.random.default_rng(5)
    for k in range(len(t)):
        f.update(t[k], obs[k])
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        assert f.velocity_along(direction) == pytest.approx(float(f.velocity @ direction), abs=1e-14)
    assert abs(f.velocity_along(f.velocity / np.linalg.norm(f.velocity))) == pytest.approx(f.speed, rel=1e-12)
