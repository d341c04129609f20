import numpy as np
import pytest

import armadapt as aa
from armadapt.errors import InputError


def test_static_prediction_and_windows():
    pred = aa.Prediction.static([0.5, 0.0, 0.3], 0.1, t0=2.0, horizon=1.0, dt=0.05)
    assert pred.n_steps == 20 and pred.n_particles == 1
    assert np.allclose(pred.times, 2.0 + 0.05 * np.arange(1, 21))
    assert pred.horizon == pytest.approx(1.0)
    # step s describes [t_s - dt/2, t_s + dt/2]
    assert np.allclose(pred.times[pred.step_window(2.10, 2.20)], [2.10, 2.15, 2.20])
    assert np.allclose(pred.times[pred.step_window(2.11, 2.12)], [2.10])
    assert np.allclose(pred.times[pred.step_window(2.126, 2.13)], [2.15])
    assert pred.step_window(5.0, 6.0) == slice(20, 20)
    assert pred.all_points().shape == (20, 3)


def test_bad_predictions():
    with pytest.raises(InputError):
        aa.Prediction(0.0, [0.1, 0.2], np.zeros((3, 5, 3)), 0.1)
    with pytest.raises(InputError):
        aa.Prediction(0.0, [0.2, 0.1], np.zeros((2, 5, 3)), 0.1)
    with pytest.raises(InputError):
        aa.Prediction(0.0, [0.1, 0.2], np.full((2, 5, 3), np.nan), 0.1)
    with pytest.raises(InputError):
        aa.Prediction(0.0, [0.1, 0.2], np.zeros((2, 5, 3)), -1.0)
