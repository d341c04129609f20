import numpy as np
import pytest

from armadapt.sim.human import PAPER_TASK, HumanParams, SimulatedHuman

GOALS = {"B": [0.88, 0.02, 0.08], "C": [0.80, 0.48, 0.10], "D": [0.70, -0.25, 0.10], "E": [0.62, 0.28, 0.10]}


def test_minimum_jerk_reaches_and_continuity():
    human = SimulatedHuman(GOALS, PAPER_TASK, HumanParams(tremor=0.0), rng=0)
    human.position(30.0)
    for reach in human.reaches()[:5]:
        t = np.linspace(reach.t0, reach.t1, 201)
        pos = np.array([human.position(x) for x in t])
        speed = np.linalg.norm(np.gradient(pos, t, axis=0), axis=1)
        assert speed[0] < 0.02 * speed.max() and speed[-1] < 0.02 * speed.max()
        assert 0.35 < (t[np.argmax(speed)] - reach.t0) / (reach.t1 - reach.t0) < 0.65
        # the chord's peak speed of a minimum-jerk profile is 1.875 * distance / duration
        dist = np.linalg.norm(reach.end - reach.start)
        assert speed.max() == pytest.approx(1.875 * dist / (reach.t1 - reach.t0), rel=0.25)
    steps = np.linspace(0.0, 30.0, 30001)
    jumps = np.linalg.norm(np.diff([human.position(x) for x in steps], axis=0), axis=1)
    assert jumps.max() < 2e-3  # no teleporting between segments


def test_task_order_and_ground_truth():
    human = SimulatedHuman(GOALS, PAPER_TASK, rng=1, start="C")
    human.position(60.0)
    order = [s.goal for s in human.reaches()]
    for i in range(0, len(order) - 4, 4):
        assert set(order[i:i + 2]) == {"D", "E"} and order[i + 2:i + 4] == ["B", "C"]
    reach = human.reaches()[3]
    assert human.target((reach.t0 + reach.t1) / 2) == reach.goal
    assert human.cycles_done >= len(order) // 4


def test_marker_noise_and_dropouts():
    human = SimulatedHuman(GOALS, PAPER_TASK, rng=2)
    t, obs = human.stream(120.0)
    dt = np.diff(t)
    assert 1 / 120 < np.median(dt) < 1 / 100 and np.all(dt > 0)
    lost = np.isnan(obs[:, 0])
    assert 0.01 < lost.mean() < 0.03
    err = obs[~lost] - np.array([human.position(x) for x in t[~lost]])
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) == pytest.approx(0.005, rel=0.05)


def test_a_blocked_person_waits():
    blocked_until = 5.0
    human = SimulatedHuman(GOALS, PAPER_TASK, rng=3, may_reach=lambda goal, t: t >= blocked_until or goal != "B")
    human.position(20.0)
    to_b = [r for r in human.reaches() if r.goal == "B"]
    assert to_b and to_b[0].t0 >= blocked_until
    assert any(s.kind == "wait" for s in human.segments)
