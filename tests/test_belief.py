import numpy as np
import pytest

from armadapt.human.belief import BeliefTracker, TransitionModel, logsumexp


def test_transition_counts_then_exponential_decay():
    model = TransitionModel(history=1, beta=0.25)
    seq = [1, 1, 2, 1]  # four observations after goal 0: counting (beta_n = 1/n) for n <= 4
    for g in seq:
        model.observe([0], g)
    p = model.prior([0], [1, 2])
    assert p == pytest.approx([0.75, 0.25])
    model.observe([0], 2)  # fifth: decay with beta = 0.25 (eq. 16)
    assert model.prior([0], [1, 2]) == pytest.approx([0.75 * 0.75, 0.25 * 0.75 + 0.25])
    assert model.prior([7], [1, 2]) == pytest.approx(model.prior([], [1, 2]))  # unseen history backs off
    assert TransitionModel().prior([], [4, 5, 6]) == pytest.approx([1 / 3] * 3)


def test_longer_history_resolves_what_one_goal_cannot():
    b, c, d, e = 0, 1, 2, 3
    model = TransitionModel(history=2, beta=0.05)
    for _ in range(10):  # D then E then B, or E then D then B
        model.observe([c, d], e)
        model.observe([d, e], b)
        model.observe([c, e], d)
        model.observe([e, d], b)
    assert model.prior([c, d], [b, e]) == pytest.approx([0.0, 1.0])
    assert model.prior([e, d], [b, e]) == pytest.approx([1.0, 0.0])
    assert model.prior([d], [b, e]) == pytest.approx([0.5, 0.5])  # one goal of history cannot tell
    restored = TransitionModel.from_dict(model.to_dict())
    for past in ([c, d], [e, d], [d], []):
        assert np.array_equal(restored.prior(past, [b, c, d, e]), model.prior(past, [b, c, d, e]))


def test_belief_follows_the_motion_and_recovers_from_a_change_of_mind():
    goals = np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0]])
    tracker = BeliefTracker()
    tracker.reset(np.array([0.5, 0.5]))
    pos = np.zeros(3)
    dt, speed = 0.01, 0.5
    for _ in range(20):  # heading for goal 0
        new = pos + np.array([1.0, 0.0, 0.0]) * speed * dt
        tracker.update(goals, pos, new, speed, dt)
        pos = new
    assert tracker.belief[0] > 0.99
    for _ in range(20):  # changes its mind: heading for goal 1
        direction = (goals[1] - pos) / np.linalg.norm(goals[1] - pos)
        new = pos + direction * speed * dt
        tracker.update(goals, pos, new, speed, dt)
        pos = new
    assert tracker.belief[1] > 0.99
    assert tracker.belief.min() >= tracker.floor * 0.99


def test_logsumexp():
    x = np.array([1000.0, 1000.0, -5.0])
    assert logsumexp(x) == pytest.approx(1000.0 + np.log(2.0 + np.exp(-1005.0)))
