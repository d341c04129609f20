import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from armadapt.human.goals import Arrival, Departure, GoalTracker, IncrementalGMM


def test_single_component_matches_the_closed_form_weighted_estimate():
    rng = np.random.default_rng(0)
    gmm = IncrementalGMM(init_std=0.03, min_std=1e-9, new_threshold=1e9)
    pts = rng.normal(0, 0.02, (30, 3))
    for p in pts:
        gmm.update(p)
    (c,) = gmm.components
    mu = pts.mean(axis=0)
    # the prior covariance counts as the first point's: C_n = (C_init + sum (p - mu)(p - mu)^T) / n
    expected = (0.03**2 * np.eye(3) + (pts - mu).T @ (pts - mu)) / len(pts)
    assert np.allclose(c.mean, mu, atol=1e-15) and np.allclose(c.cov, expected, atol=1e-15)
    assert c.support == 30


def test_new_components_and_pruning():
    rng = np.random.default_rng(1)
    gmm = IncrementalGMM(lifetime=8, min_support=2.5)
    goals = np.array([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [0.0, 0.4, 0.0]])
    gmm.update([1.0, 1.0, 1.0])  # a spurious stop, never seen again
    for i in range(30):
        gmm.update(goals[i % 3] + rng.normal(0, 0.008, 3))
    assert len(gmm) == 3
    assert np.all(np.min(np.linalg.norm(gmm.means[:, None] - goals[None], axis=2), axis=0) < 0.01)
    assert gmm.match(np.array([0.4, 0.01, 0.0])) == int(np.argmin(np.linalg.norm(gmm.means - goals[1], axis=1)))
    assert gmm.match(np.array([2.0, 2.0, 2.0])) is None


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)), min_size=1, max_size=40),
       st.floats(0.001, 0.1))
def test_covariances_stay_positive_definite(points, init_std):
    gmm = IncrementalGMM(init_std=init_std, min_std=1e-4)
    for p in points:
        gmm.update(np.array(p))
        for c in gmm.components:
            assert np.allclose(c.cov, c.cov.T)
            assert np.linalg.eigvalsh(c.cov).min() >= 1e-8 * 0.99


def test_tracker_events_and_dwell_times():
    tracker = GoalTracker()
    events = []
    t = 0.0
    for goal, dwell in [((0.0, 0.0, 0.0), 0.5), ((0.4, 0.0, 0.0), 1.0), ((0.0, 0.0, 0.0), 0.5)]:
        for _ in range(int(dwell * 100)):
            t += 0.01
            events.append(tracker.update(t, np.array(goal)))
        for k in range(30):  # a quick move to the next place
            t += 0.01
            events.append(tracker.update(t, np.array(goal) + [0.0, 0.0, 0.2 + 0.01 * k]))
    arrivals = [e for e in events if isinstance(e, Arrival)]
    departures = [e for e in events if isinstance(e, Departure)]
    assert len(arrivals) == 3 and len(departures) == 3
    assert departures[0].goal_id == departures[2].goal_id != departures[1].goal_id
    assert arrivals[2].goal is not None  # recognised on arrival, the second time
    comp = tracker.gmm.components[tracker.gmm.index_of(departures[1].goal_id)]
    assert abs(comp.dwell_mean - 1.0) < 0.05
