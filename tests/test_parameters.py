"""Every numeric parameter of the public constructors: a value inside its documented
range is taken, anything else (NaN, inf, out of range, the wrong kind) is an
InputError naming the parameter, at the call that passed it.

The ranges below are the specification, written out independently of the checks in
the code; hypothesis draws values across and at the edges of each."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.adapt.ssm import SpeedSeparationMonitor
from armadapt.checks import integer, number
from armadapt.errors import InputError
from armadapt.human.arm import ArmModel
from armadapt.human.goals import GoalTracker, IncrementalGMM
from armadapt.human.kalman import HandFilter
from armadapt.scene import Scene


@pytest.fixture(scope="module")
def motions():
    return Scene.load("pick_place").load_motions()


def _makers(panda, motions):
    promp = motions[0]
    return {
        "SpatialDeformer": lambda **k: aa.SpatialDeformer(panda, promp, **k),
        "TemporalScaler": lambda **k: aa.TemporalScaler(panda, promp, **k),
        "SSM": lambda **k: SpeedSeparationMonitor(**k),
        "Prediction.static": lambda **k: aa.Prediction.static(**{"center": [0.5, 0.0, 0.5], "radius": 0.05, **k}),
        "RBFBasis": lambda **k: aa.RBFBasis(**{"centers": np.linspace(0.0, 1.0, 7), "width": 0.0072, **k}),
        "HumanPredictor": lambda **k: aa.HumanPredictor(**k),
        "Adapter": lambda **k: aa.Adapter(panda, motions, aa.HumanPredictor(), "none", **k),
        "HandFilter": lambda **k: HandFilter(**k),
        "ArmModel": lambda **k: ArmModel(**k),
        "IncrementalGMM": lambda **k: IncrementalGMM(**k),
        "GoalTracker": lambda **k: GoalTracker(**k),
        "Obstacle": lambda **k: aa.Obstacle.sphere(**{"radius": 0.1, "position": [0.5, 0.0, 0.2], **k}),
    }


# (owner, parameter, kind, low, high, low_open, high_open): the documented ranges
SPEC = [
    ("SpatialDeformer", "margin", float, 0, 100, False, False),
    ("SpatialDeformer", "time_budget", float, 0, 86400, True, False),
    ("SpatialDeformer", "trust_region", float, 0, 1e3, True, False),
    ("SpatialDeformer", "n_waypoints", int, 2, 1000, False, False),
    ("SpatialDeformer", "n_limit_samples", int, 2, 1_000_000, False, False),
    ("SpatialDeformer", "position_tol", float, 0, 1, False, False),
    ("SpatialDeformer", "velocity_tol", float, 0, 1, False, False),
    ("SpatialDeformer", "acceleration_tol", float, 0, 100, False, False),
    ("SpatialDeformer", "max_iterations", int, 1, 1_000_000, False, False),
    ("SpatialDeformer", "rows_per_window", int, 1, 1000, False, False),
    ("SpatialDeformer", "full_reg", float, 0, 1e6, False, False),
    ("SpatialDeformer", "restarts", int, 1, 1000, False, False),
    ("SpatialDeformer", "polish", int, 1, 1000, False, False),
    ("SpatialDeformer", "gain_tolerance", float, 0, 1, False, False),
    ("SpatialDeformer", "hold", float, 0, 86400, False, False),
    ("SpatialDeformer", "goal_tolerance", float, 0, 2 * math.pi, False, False),
    ("SpatialDeformer", "obstacle_margin", float, 0, 100, False, False),
    ("SpatialDeformer", "self_margin", float, 0, 100, False, False),
    ("TemporalScaler", "margin", float, 0, 100, False, False),
    ("TemporalScaler", "gamma_opt", float, 0, 1e6, True, False),
    ("TemporalScaler", "eps_start", float, 0, 1, True, True),
    ("TemporalScaler", "eps_stop", float, 0, 1, True, True),
    ("TemporalScaler", "safety_distance", float, 0, 100, False, False),
    ("TemporalScaler", "n_checks", int, 2, 1_000_000, False, False),
    ("TemporalScaler", "max_rate", float, 0, 1e3, True, False),
    ("TemporalScaler", "stop_threshold", float, 0, 1, False, True),
    ("TemporalScaler", "hold", float, 0, 86400, False, False),
    ("TemporalScaler", "resume_band", float, 0, 100, False, False),
    ("TemporalScaler", "resume_after", float, 0, 86400, False, False),
    ("TemporalScaler", "obstacle_margin", float, 0, 100, False, False),
    ("SSM", "reaction_time", float, 0, 60, False, False),
    ("SSM", "stopping_time", float, 0, 60, False, False),
    ("SSM", "intrusion", float, 0, 100, False, False),
    ("Prediction.static", "radius", float, 0, 100, False, False),
    ("Prediction.static", "t0", float, -1e10, 1e10, False, False),
    ("Prediction.static", "horizon", float, 0.05, 3600, False, False),  # low: the default dt
    ("RBFBasis", "width", float, (1 / 12) ** 2 / 400, 1e6, False, False),  # low: 7 centres must not underflow
    ("HumanPredictor", "seed", int, 0, 2**63 - 1, False, False),
    ("Adapter", "margin", float, 0, 100, False, False),
    ("Adapter", "dwell", float, 0, 86400, False, False),
    ("Adapter", "replan_period", float, 0, 60, True, False),
    ("Adapter", "horizon", float, 0.05, 60, False, False),  # low: the default forecast_dt
    ("Adapter", "forecast_dt", float, 0, 1, True, False),  # high: the default horizon
    ("Adapter", "n_particles", int, 1, 100_000, False, False),
    ("Adapter", "lost_timeout", float, 0, 86400, False, False),
    ("Adapter", "patience", float, 0, 86400, False, False),
    ("Adapter", "late_after", float, 0, 86400, True, False),
    ("Adapter", "handover_timeout", float, 0, 86400, True, False),
    ("Adapter", "prediction_seed", int, 0, 2**63 - 1, False, False),
    ("Adapter", "obstacle_margin", float, 0, 100, False, False),
    ("HandFilter", "measurement_noise", float, 1e-6, 10, False, False),
    ("HandFilter", "accel_density", float, 1e-9, 1e6, False, False),
    ("HandFilter", "gate", float, 0.1, 1e6, False, False),
    ("HandFilter", "max_rejects", int, 0, 10**9, False, False),
    ("HandFilter", "reset_after", float, 1e-3, 86400, False, False),
    ("HandFilter", "initial_speed_std", float, 1e-6, 100, False, False),
    ("ArmModel", "upper", float, 1e-3, 10, False, False),
    ("ArmModel", "forearm", float, 1e-3, 10, False, False),
    ("ArmModel", "upper_radius", float, 1e-3, 1, False, False),
    ("ArmModel", "forearm_radius", float, 1e-3, 1, False, False),
    ("ArmModel", "swivel", float, -2 * math.pi, 2 * math.pi, False, False),
    ("ArmModel", "swivel_std", float, 0, 2 * math.pi, True, False),
    ("ArmModel", "reach", float, 1e-3, 10, False, False),
    ("ArmModel", "n_forearm", int, 1, 100, False, False),
    ("ArmModel", "n_upper", int, 1, 100, False, False),
    ("IncrementalGMM", "init_std", float, 1e-6, 10, False, False),
    ("IncrementalGMM", "min_std", float, 1e-12, 10, False, False),
    ("IncrementalGMM", "new_threshold", float, 1e-3, 1e12, False, False),
    ("IncrementalGMM", "min_support", float, 0, 1e12, False, False),
    ("IncrementalGMM", "lifetime", int, 1, 10**9, False, False),
    ("GoalTracker", "still_radius", float, 0, 100, False, False),
    ("GoalTracker", "min_still", float, 0, 86400, False, False),
    ("GoalTracker", "leave_radius", float, 0, 100, False, False),
    ("Obstacle", "radius", float, 0, 100, True, False),
]


# a horizon shorter than the default step is refused as a step longer than the horizon
# (and an obstacle's radius is one of its sizes)
PARTNERS = {("Prediction.static", "horizon"): "horizon|dt", ("Adapter", "horizon"): "horizon|forecast_dt",
            ("Obstacle", "radius"): "size"}


def inside(value, kind, low, high, low_open, high_open) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return False
    if kind is int and not float(value).is_integer():
        return False
    above = value > low if low_open else value >= low
    below = value < high if high_open else value <= high
    return above and below


def _values(kind, low, high):
    edges = [low, high, -1, 0, 1, 0.5, 2.5, 1e300, -1e300, math.nan, math.inf, -math.inf, 1e-300]
    edges += [x * f for x in (low, high) if math.isfinite(x) for f in (0.999, 1.001, 2.0)]
    finite_edges = [e for e in edges if math.isfinite(e)]
    plain = st.sampled_from(edges) | st.floats(allow_nan=True, allow_infinity=True)
    if kind is int:
        plain = plain | st.integers(int(max(low, -1e6)) - 3, int(min(high, 1e6)) + 3) | st.sampled_from(
            [int(e) for e in finite_edges if abs(e) < 2**63])
    return plain | st.sampled_from(["0.1", None, True, "nan", b"1"])


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(data=st.data())
def test_a_parameter_is_taken_iff_it_is_inside_its_range(panda, motions, data):
    owner, name, kind, low, high, low_open, high_open = data.draw(st.sampled_from(SPEC))
    value = data.draw(_values(kind, low, high))
    make = _makers(panda, motions)[owner]
    none_ok = value is None and name in ("self_margin", "goal_tolerance", "max_rate", "late_after")
    if none_ok or inside(value, kind, low, high, low_open, high_open):
        made = make(**{name: value})
        if hasattr(made, "close"):
            made.close()
    else:
        with pytest.raises(InputError, match=PARTNERS.get((owner, name), name)):
            make(**{name: value})


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(-10, 10), st.floats(-10, 10), st.booleans(),
       st.booleans())
@settings(max_examples=300, derandomize=True)
def test_number_checks_agree_with_the_closed_form(x, a, b, low_open, high_open):
    low, high = min(a, b), max(a, b)
    ok = math.isfinite(x) and (x > low if low_open else x >= low) and (x < high if high_open else x <= high)
    if ok:
        assert number(x, "x", low=low, high=high, low_open=low_open, high_open=high_open) == x
    else:
        with pytest.raises(InputError, match="x must"):
            number(x, "x", low=low, high=high, low_open=low_open, high_open=high_open)


@pytest.mark.parametrize("args, name", [
    (dict(seed=-1), "seed"), (dict(seed=1.5), "seed"), (dict(shared_cycles=0), "shared_cycles"),
    (dict(max_time=math.inf), "max_time"), (dict(max_time=0.0), "max_time"),
    (dict(shared_cycles=math.nan), "shared_cycles"),
])
def test_simulate_refuses_bad_numbers_before_it_starts(args, name):
    with pytest.raises(InputError, match=f"simulate: {name}"):
        aa.simulate("pick_place", "none", **args)


def test_integers_are_integers():
    assert integer(3.0, "n") == 3 and integer(np.int64(4), "n") == 4
    for bad in (2.5, True, "3", math.nan, None, [3]):
        with pytest.raises(InputError, match="n must be an integer"):
            integer(bad, "n")


def test_a_basis_too_narrow_for_its_centres_is_refused_with_the_width_it_needs():
    with pytest.raises(InputError, match=r"too narrow.*need width >= 1.74e-05"):
        aa.RBFBasis(np.linspace(0.0, 1.0, 7), 1e-300)
    with pytest.raises(InputError, match="increasing"):
        aa.RBFBasis(np.array([0.0, 0.5, 0.5, 1.0]), 0.01)
    basis = aa.RBFBasis(np.linspace(0.0, 1.0, 7), 1.8e-5)  # just wide enough: finite everywhere
    z = np.linspace(0.0, 1.0, 2001)
    for derivative in (0, 1, 2):
        assert np.all(np.isfinite(basis(z, derivative)))


def test_a_promp_with_non_finite_numbers_is_refused(motions):
    p = motions[0]
    for field, value in (("mu_w", np.where(np.arange(p.n_weights) == 3, np.nan, p.mu_w)),
                         ("noise", -p.noise), ("duration", 0.0), ("duration", math.inf)):
        with pytest.raises(InputError):
            aa.ProMP(p.joint_names, p.basis, **{**dict(mu_w=p.mu_w, sigma_w=p.sigma_w, noise=p.noise,
                                                     duration=p.duration), field: value})
