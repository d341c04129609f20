import pytest

from armadapt.adapt.ssm import SpeedSeparationMonitor
from armadapt.errors import InputError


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
