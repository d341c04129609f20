"""Temporal scaling: slow down and stop on the unchanged path, then resume."""

import numpy as np
import pytest

import armadapt as aa
from armadapt.adapt.temporal import Deceleration, TemporalScaler, logistic_sigma, slope

MARGIN = 0.10
DT = 0.01


@pytest.fixture(scope="module")
def promp():
    return aa.ProMP.load("scenes/pick_place/F_to_E.promp.json")


@pytest.mark.parametrize("gamma", [2.0, 10.0, 15.0, 40.0])
@pytest.mark.parametrize("eps_start, eps_stop", [(0.1, 0.1), (0.05, 0.2), (0.2, 0.02)])
def test_profile_parameters_of_equations_5_to_10(gamma, eps_start, eps_stop):
    for z_stop in (0.3, 0.7, 0.95):
        z_bar_c = 100 * z_stop - gamma
        m = slope(gamma, eps_start, eps_stop)
        assert logistic_sigma(z_bar_c, z_bar_c, m, eps_start) == pytest.approx(1 / (1 + eps_start), rel=1e-12)
        assert logistic_sigma(100 * z_stop, z_bar_c, m, eps_start) == pytest.approx(eps_stop, rel=1e-9)
        # and the commanded rate really reaches zero at the stop, starting from r0 without a jump
        prof = Deceleration(z_stop - gamma / 100 - 0.05, z_stop, 0.3, gamma, m, eps_start, eps_stop)
        assert prof.rate(prof.z0) == pytest.approx(0.3)
        assert prof.rate(z_stop) == 0.0 and prof.rate(z_stop - 1e-9) < 1e-6
        z = np.linspace(prof.z0, z_stop, 200)
        assert np.all(np.diff(prof.rate(z)) <= 1e-15)
        h = 1e-6
        assert prof.rate_slope(z[50]) == pytest.approx((prof.rate(z[50] + h) - prof.rate(z[50] - h)) / (2 * h),
                                                       rel=1e-5)


def run(scaler, promp, obstacle, until, duration=8.0, replan=5, radius=0.08):
    """Drive the scaler at 100 Hz, replanning every ``replan`` steps; the obstacle is
    there while ``t < until``. Returns times, phases, rates and the statuses seen."""
    scaler.reset()
    t, out, statuses, plans = 0.0, [], [], []
    for k in range(int(duration / DT)):
        centre = obstacle if t < until else [5.0, 5.0, 5.0]
        if k % replan == 0:
            plans.append(scaler.update(scaler.phase, promp.mu_w, aa.Prediction.static(centre, radius, t0=t,
                                                                                        horizon=1.0)))
            statuses.append(scaler.status)
        phase, rate, _ = scaler.advance(DT)
        t += DT
        out.append((t, phase, rate))
    return np.array(out), statuses, plans


def test_static_obstacle_stops_before_the_margin_then_resumes(panda, panda_mesh, promp):
    scaler = TemporalScaler(panda, promp, margin=MARGIN)
    ee = panda.tool_position(promp.mean(np.linspace(0, 1, 61)))
    obstacle = ee[40] + [0.0, 0.0, -0.05]
    traj, statuses, plans = run(scaler, promp, obstacle, until=4.0)
    t, phase, rate = traj.T
    assert np.all(np.diff(phase) >= 0)  # never backwards
    present = t < 4.0
    q = promp.trajectory(promp.mu_w, phase[present])
    clearance = panda_mesh.clearance_batch(q, [obstacle], 0.08).per_configuration()
    assert clearance.min() >= MARGIN - 1e-3  # checked densely on the mesh model
    assert "slowing" in statuses and "stopped" in statuses and "resuming" in statuses
    assert rate[present][-1] == 0.0  # really at rest, not creeping
    stops = [p.z_stop for p in plans if p.z_stop is not None]
    assert phase[present].max() <= min(stops) + 1e-12  # never crosses the stop
    assert phase[-1] == 1.0  # the motion finishes once the obstacle has gone
    # the undisturbed motion would have come inside the margin
    q_all = promp.mean(np.linspace(0, 1, 300))
    assert panda_mesh.clearance_batch(q_all, [obstacle], 0.08).min < MARGIN


def test_the_path_is_unchanged(panda, promp):
    """The scaler only moves the phase: every commanded configuration is on the ProMP path."""
    scaler = TemporalScaler(panda, promp, margin=MARGIN)
    ee = panda.tool_position(promp.mean(np.linspace(0, 1, 61)))
    traj, _, _ = run(scaler, promp, ee[40] + [0.0, 0.0, -0.05], until=2.0, duration=6.0)
    dense = promp.mean(np.linspace(0, 1, 20001))
    q = promp.mean(traj[:, 1])
    gap = np.min(np.linalg.norm(q[:, None, :] - dense[None, ::20, :], axis=2), axis=1)
    assert gap.max() < np.linalg.norm(np.diff(dense[::20], axis=0), axis=1).max()


def test_obstacle_near_the_elbow_only_stops_the_arm(panda, panda_mesh, promp):
    scaler = TemporalScaler(panda, promp, margin=MARGIN)
    centre = np.array([-0.2, 0.06, 0.74])  # behind the elbow; the hand never comes near
    ee = panda.tool_position(promp.mean(np.linspace(0, 1, 200)))
    assert np.linalg.norm(ee - centre, axis=1).min() > 0.6
    traj, statuses, _ = run(scaler, promp, centre, until=10.0, duration=5.0, radius=0.06)
    q = promp.trajectory(promp.mu_w, traj[:, 1])
    assert "stopped" in statuses
    assert traj[-1, 1] < 1.0
    assert panda_mesh.clearance_batch(q, [centre], 0.06).per_configuration().min() >= MARGIN - 1e-3


def test_smooth_slow_down_keeps_joint_accelerations_within_limits(panda, promp):
    scaler = TemporalScaler(panda, promp, margin=MARGIN)
    ee = panda.tool_position(promp.mean(np.linspace(0, 1, 61)))
    traj, statuses, plans = run(scaler, promp, ee[45] + [0.0, 0.0, -0.05], until=3.0, duration=6.0, replan=1)
    assert "hard_stop" not in statuses
    assert max(p.accel_ratio for p in plans) <= 1.0
    t, phase, _ = traj.T
    q = promp.trajectory(promp.mu_w, phase)
    qdd = np.diff(q, 2, axis=0) / DT**2
    assert np.all(np.abs(qdd) <= panda.acceleration_limit * 1.05)  # 5 %: finite differences at 100 Hz


def test_sudden_intrusion_is_a_hard_stop(panda, promp):
    scaler = TemporalScaler(panda, promp, margin=MARGIN)
    scaler.reset(phase=0.45)
    q_now = promp.mean([0.47])[0]
    hand = panda.tool_position(q_now)
    plan = scaler.update(0.45, promp.mu_w, aa.Prediction.static(hand + [0.0, 0.0, -0.1], 0.08, t0=0.0))
    assert plan.status == "hard_stop"
    assert plan.accel_ratio > 1.0  # and it says the stop breaks the acceleration limits
    for _ in range(100):
        scaler.advance(DT)
    assert scaler.rate == 0.0 and scaler.status == "stopped"


def test_conservative_check_stops_earlier(panda, promp):
    """Any forecast position at any time: a hand that will have left still stops the arm."""
    ee = panda.tool_position(promp.mean(np.linspace(0, 1, 61)))
    times = 0.05 * np.arange(1, 21)
    leaving = np.array([ee[50] + [0.0, 0.0, -0.05] + [0.4 * min(tt, 1.0), 0.0, 0.0] for tt in times])[:, None]
    pred = aa.Prediction(0.0, times, leaving, 0.08)
    plans = {}
    for check in ("time-indexed", "conservative"):
        scaler = TemporalScaler(panda, promp, margin=MARGIN, check=check)
        scaler.reset(phase=0.3)
        plans[check] = scaler.update(0.3, promp.mu_w, pred)
    assert plans["time-indexed"].status == "cruise"
    assert plans["conservative"].status == "slowing"


def test_bad_options(panda, promp):
    with pytest.raises(aa.ArmadaptError):
        TemporalScaler(panda, promp, check="psychic")
    with pytest.raises(aa.ArmadaptError):
        TemporalScaler(panda, promp, eps_stop=1.5)
    with pytest.raises(aa.ArmadaptError):
        TemporalScaler(panda, promp).update(2.0, promp.mu_w, aa.Prediction.static([0, 0, 0], 0.1))
