import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armadapt.adapt.ssm import MinHold, SpeedSeparationMonitor
from armadapt.errors import ArmadaptError, InputError


def test_protective_distance_closed_form():
    ssm = SpeedSeparationMonitor(reaction_time=0.1, stopping_time=0.3, intrusion=0.05)
    # S_p = v_h (T_r + T_s) + v_r T_r + v_r T_s / 2 + C
    assert ssm.protective_distance(0.5, 1.0) == pytest.approx(1.0 * 0.4 + 0.5 * 0.1 + 0.5 * 0.15 + 0.05)
    v = ssm.max_robot_speed(0.6, 1.0)
    assert ssm.protective_distance(v, 1.0) == pytest.approx(0.6)  # exactly at the limit
    assert ssm.max_robot_speed(0.3, 1.0) == 0.0  # too close for a person that fast: stop
    assert ssm.rate_cap(0.6, 1.0, 2.0) == pytest.approx(v / 2.0)


def test_bad_parameters():
    with pytest.raises(InputError):
        SpeedSeparationMonitor(reaction_time=-0.1)


@settings(max_examples=60, deadline=None)
@given(steps=st.lists(st.tuples(st.floats(1e-3, 0.1), st.floats(-5.0, 5.0)), min_size=1, max_size=80),
       window=st.floats(0.0, 0.5))
def test_the_held_minimum_is_the_smallest_value_of_its_window(steps, window):
    """Against the brute force: at each time, the least value given in the last
    ``window`` seconds (the current one included)."""
    hold, seen, t = MinHold(window), [], 0.0
    for dt, value in steps:
        t += dt
        seen.append((t, value))
        assert hold(t, value) == min(v for s, v in seen if s >= t - window)
    hold.reset()
    assert hold(t + 1.0, 7.0) == 7.0  # nothing of before the reset is kept


def test_a_held_minimum_needs_a_duration():
    with pytest.raises(ArmadaptError, match="window"):
        MinHold(-0.1)
