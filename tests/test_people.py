"""The family of simulated people: each type breaks the assumption it names, and the
forecast, calibrating itself online, covers every one of them."""

import numpy as np
import pytest

import armadapt as aa
from armadapt.errors import ArmadaptError
from armadapt.human.calibration import ForecastCalibration
from armadapt.scene import Scene
from armadapt.sim.human import PAPER_TASK, HumanParams, SimulatedHuman
from armadapt.sim.people import GOALS, PERSON_TYPES, person_params, robot_at_e, score
from armadapt.sim.runner import human_params


def _person(kind, seed=1, may_reach=robot_at_e):
    return SimulatedHuman(GOALS, PAPER_TASK, person_params(kind, HumanParams(dwell={"B": 1.5})), rng=seed,
                          may_reach=may_reach)


def _reaches(human, until=120.0):
    human.position(until)
    return [s for s in human.segments if s.kind == "reach" and not s.partial and s.t1 < until]


def _peak_share(seg) -> float:
    """Where in the reach (share of its time) the hand is fastest."""
    t = np.linspace(seg.t0, seg.t1, 201)
    x = np.array([seg.position(ti) for ti in t])
    return float(np.argmax(np.linalg.norm(np.diff(x, axis=0), axis=1)) / 200)


def test_an_asymmetric_person_peaks_early():
    plain = np.median([_peak_share(s) for s in _reaches(_person("default"))])
    early = np.median([_peak_share(s) for s in _reaches(_person("asymmetric"))])
    assert plain == pytest.approx(0.5, abs=0.03) and early < 0.42


def test_a_curved_person_leaves_the_chord_further():
    def bend(kind):
        out = []
        for s in _reaches(_person(kind)):
            chord = s.end - s.start
            u = chord / np.linalg.norm(chord)
            pts = np.array([s.position(t) for t in np.linspace(s.t0, s.t1, 50)]) - s.start
            out.append(np.max(np.linalg.norm(pts - np.outer(pts @ u, u), axis=1)) / np.linalg.norm(chord))
        return np.median(out)

    assert bend("curved") > 2.0 * bend("default")


def test_an_offset_marker_sits_off_the_wrist():
    human = _person("offset_marker")
    assert human.marker(3.0) - human.position(3.0) == pytest.approx([0.02, -0.03, 0.02])


def test_an_occluded_marker_is_lost_in_long_bursts():
    human = _person("occluded")
    _, obs = human.stream(120.0)
    lost = np.isnan(obs[:, 0])
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(int), [0]]))))[::2]
    assert 0.06 < lost.mean() < 0.15 and np.mean(runs) > 10


def test_a_hesitant_person_stops_part_way_and_goes_on():
    human = _person("hesitant")
    human.position(120.0)
    stops = [s for s in human.segments if s.kind == "hesitate"]
    assert len(stops) >= 5
    for stop in stops[:5]:
        assert np.min(np.linalg.norm(np.array(list(GOALS.values())) - stop.end, axis=1)) > 0.05  # not at a goal
        after = human.segments[human.segments.index(stop) + 1]
        assert after.kind == "reach" and after.goal == stop.goal


@pytest.mark.parametrize("kind, waits, evades", [("default", True, False), ("impatient", False, False),
                                                 ("evasive", True, True)])
def test_how_each_person_reacts_to_a_robot_in_the_way(kind, waits, evades):
    human = _person(kind, may_reach=lambda goal, t: goal != "E" or t > 30.0)  # E blocked for 30 s
    human.position(40.0)
    kinds = {s.kind for s in human.segments if s.t0 < 30.0}
    assert ("wait" in kinds) == waits and ("evade" in kinds) == evades
    if evades:
        pulled = [s for s in human.segments if s.kind == "evade"][0]
        assert pulled.end[0] > pulled.start[0] + 0.1  # back toward the body (+x)


@pytest.mark.parametrize("kind", sorted(PERSON_TYPES))
def test_the_forecast_covers_every_person_type(kind):
    """Learned over 10 robot-free cycles, scored on the next minute: 0.5 s coverage at
    least 90 % for every type (seeded; the predictor never sees the type)."""
    result = score(kind, seed=2)
    assert result["coverage"] >= 0.9
    assert result["goals"] >= 4 and result["goal_error"] < (0.06 if kind == "offset_marker" else 0.03)


def test_the_calibration_widens_only_for_people_the_model_does_not_fit():
    def margin(kind):
        pred = aa.HumanPredictor(seed=0)
        human = _person(kind, seed=3)
        t, obs = human.stream(150.0)
        for ti, o in zip(t, obs, strict=True):
            pred.observe(ti, o)
        return pred.calibration.margin

    assert margin("default") < 0.01 < margin("curved")


def test_calibration_misses_are_the_conformal_quantile_and_survive_a_save(tmp_path):
    cal = ForecastCalibration(target=0.9, window=100)
    rng = np.random.default_rng(0)
    for k in range(100):  # probes whose single particle misses by a known amount
        miss = rng.uniform(-0.05, 0.05)
        cal.pending.append((float(k), np.array([[0.1 + miss, 0.0, 0.0]]), 0.1))
        cal.mature(float(k), np.zeros(3))
    misses = np.sort(np.array(cal.misses))
    assert cal.margin == pytest.approx(max(0.0, misses[int(np.ceil(101 * 0.9)) - 1]))
    pred = aa.HumanPredictor()
    pred.calibration = cal
    back = aa.HumanPredictor.from_dict(pred.to_dict())
    assert back.calibration.margin == cal.margin and list(back.calibration.misses) == list(cal.misses)


def test_a_scene_names_its_person_type(tmp_path):
    text = Scene.load("pick_place").path.read_text()
    base = Scene.load("pick_place").path.parent
    path = tmp_path / "s.toml"
    path.write_text(text.replace('side = "right"', 'side = "right"\nperson = "hesitant"')
                    .replace('"pick_place/', f'"{base}/pick_place/'))
    scene = Scene.load(path)
    assert scene.human.person == "hesitant" and human_params(scene).hesitation > 0
    path.write_text(path.read_text().replace('person = "hesitant"', 'person = "hesitent"'))
    with pytest.raises(ArmadaptError, match="did you mean 'hesitant'"):
        Scene.load(path)
