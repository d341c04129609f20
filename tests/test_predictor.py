"""The predictor scored against the simulated person on the paper's four-goal task."""

import numpy as np
import pytest

import armadapt as aa
from armadapt.errors import ArmadaptError, InputError
from armadapt.sim.human import PAPER_TASK, HumanParams, SimulatedHuman

GOALS = {"B": [0.88, 0.02, 0.08], "C": [0.80, 0.48, 0.10], "D": [0.70, -0.25, 0.10], "E": [0.62, 0.28, 0.10]}
PARAMS = HumanParams(marker_noise=0.005, dropout=0.02, dwell={"B": 1.5})


def feed(pred, human, duration, each=None):
    t, obs = human.stream(duration)
    for ti, o in zip(t, obs):
        pred.observe(ti, o)
        if each is not None:
            each(ti)


def energy_score(x, y):
    return np.mean(np.linalg.norm(x - y, axis=1)) - 0.5 * np.mean(np.linalg.norm(x[:, None] - x[None], axis=2))


@pytest.fixture(scope="module")
def scored():
    """Learn over 10 task repetitions, then score 60 s of the task."""
    human = SimulatedHuman(GOALS, PAPER_TASK, PARAMS, rng=11)
    pred = aa.HumanPredictor()
    while human.cycles_done < 10:
        feed(pred, human, 1.0)
    learned = pred.goals.copy()
    t_start = human._next_sample
    record, forecasts = [], []
    last = [-1.0]

    def each(t):
        belief = pred.target_belief if pred.moving else pred.belief
        record.append((t, pred.goals[int(np.argmax(belief))].copy()))
        if t - last[0] >= 0.1:
            last[0] = t
            p = pred.predict(horizon=0.5, dt=0.05, n_particles=50)
            forecasts.append((p, human.position(p.times[-1])))

    feed(pred, human, 60.0, each)
    return human, pred, learned, t_start, record, forecasts


def test_goal_learning_within_2cm_and_no_spurious_goals(scored):
    human, pred, learned, *_ = scored
    true = np.array(list(GOALS.values()))
    assert len(learned) == 4
    err = np.linalg.norm(learned[:, None] - true[None], axis=2)
    assert np.all(err.min(axis=0) < 0.02)  # every true goal has a learned one within 2 cm
    assert np.all(err.min(axis=1) < 0.02)  # and every learned goal is a true one
    assert all(c.dwell_mean is not None for c in pred.goal_tracker.gmm.components)
    b = pred.goal_tracker.gmm.components[int(np.argmin(np.linalg.norm(learned - true[0], axis=1)))]
    assert 1.0 < b.dwell_mean < 2.2  # B is where the person assembles (1.5 s mean)


def test_intention_before_40_percent_of_each_reach(scored):
    human, pred, _, t_start, record, _ = scored
    times = np.array([r[0] for r in record])
    names = np.array([min(GOALS, key=lambda k: np.linalg.norm(np.array(GOALS[k]) - g)) for _, g in record])
    ok = []
    for reach in human.reaches():
        if reach.t0 < t_start + 0.5 or reach.t1 > times[-1]:
            continue
        inside = (times >= reach.t0) & (times <= reach.t1)
        wrong = np.flatnonzero(names[inside] != reach.goal)
        tt = times[inside]
        settled = tt[0] if not len(wrong) else (tt[wrong[-1] + 1] if wrong[-1] + 1 < len(tt) else np.inf)
        ok.append((settled - reach.t0) / (reach.t1 - reach.t0) <= 0.4)
    assert len(ok) >= 25
    assert np.mean(ok) >= 0.9


def test_forecast_is_calibrated_and_sharp(scored):
    *_, forecasts = scored
    covered = [np.min(np.linalg.norm(p.hand[-1] - y, axis=1)) <= p.radius for p, y in forecasts]
    scores = [energy_score(p.hand[-1], y) for p, y in forecasts]
    assert np.mean(covered) >= 0.9
    assert np.mean(scores) <= 0.08
    # a fan of particles toward every goal covers everything but is not sharp
    fan = []
    for p, y in forecasts[::5]:
        start = p.hand[0].mean(axis=0)
        pts = np.array([start + a * (g - start) for g in np.array(list(GOALS.values())) for a in np.linspace(0, 1, 13)])
        fan.append(energy_score(pts, y))
    assert np.mean(fan) > 0.09 > np.mean(scores)


def test_prediction_shapes_and_clock():
    human = SimulatedHuman(GOALS, PAPER_TASK, PARAMS, rng=5)
    pred = aa.HumanPredictor()
    feed(pred, human, 0.5)
    p = pred.predict(horizon=1.0, dt=0.05, n_particles=30, rng=1)
    assert p.hand.shape == (20, 30, 3)
    assert p.t0 == pred._last_t and np.allclose(p.times, p.t0 + 0.05 * np.arange(1, 21))
    assert pred.goals.shape == (0, 3) and pred.belief.shape == (0,)
    # no goal yet: particles follow the filtered velocity and spread out with time
    spread = p.hand.std(axis=1).mean(axis=1)
    assert spread[-1] > 3 * spread[0]
    many = pred.predict(horizon=1.0, dt=0.05, n_particles=2000, rng=2)
    lag = many.t0 - pred.filter.time
    expected = pred.filter.position + pred.filter.velocity * (1.0 + lag)
    assert np.allclose(many.hand.mean(axis=1)[-1], expected, atol=0.02)  # 5 standard errors
    again = pred.predict(horizon=1.0, dt=0.05, n_particles=30, rng=1)
    assert np.array_equal(again.points, p.points)


def test_save_load_warm_start(tmp_path):
    human = SimulatedHuman(GOALS, PAPER_TASK, PARAMS, rng=6)
    pred = aa.HumanPredictor()
    while human.cycles_done < 5:
        feed(pred, human, 1.0)
    path = pred.save(tmp_path / "human.json")
    warm = aa.HumanPredictor.load(path)
    assert np.array_equal(warm.goals, pred.goals)
    assert np.allclose(warm.belief_tracker.belief.sum(), 1.0)
    t, obs = human.stream(3.0)
    for ti, o in zip(t, obs):
        pred.observe(ti, o)
        warm.observe(ti, o)
    assert np.allclose(warm.goals, pred.goals, atol=1e-3)  # the filter restarts from the saved goals: mm apart
    a = pred.predict(0.5, 0.05, 20, rng=3)
    b = warm.predict(0.5, 0.05, 20, rng=3)
    assert a.points.shape == b.points.shape
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ArmadaptError, match="not valid JSON"):
        aa.HumanPredictor.load(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text('{"format": "x"}')
    with pytest.raises(ArmadaptError, match="broken human model"):
        aa.HumanPredictor.load(tmp_path / "other.json")


def test_bad_input():
    pred = aa.HumanPredictor()
    with pytest.raises(ArmadaptError, match="at least one observation"):
        pred.predict()
    pred.observe(1.0, [0.5, 0.0, 0.1])
    with pytest.raises(InputError, match="not after the previous"):
        pred.observe(1.0, [0.5, 0.0, 0.1])
    with pytest.raises(InputError, match="not after the previous"):
        pred.observe(0.5, [0.5, 0.0, 0.1])
    with pytest.raises(InputError, match="finite"):
        pred.observe(float("nan"), [0.5, 0.0, 0.1])
    with pytest.raises(InputError, match="shape"):
        pred.observe(2.0, [0.5, 0.0])
    with pytest.raises(InputError, match="number"):
        pred.observe("later", [0.5, 0.0, 0.1])
    pred.observe(2.0, [np.nan, 0.0, 0.1])  # a lost marker is fine
    with pytest.raises(InputError):
        pred.predict(horizon=-1.0)
    with pytest.raises(InputError):
        pred.predict(n_particles=0)
