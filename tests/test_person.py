"""The whole person: the arm model, the whole-arm forecast, the simulated person's arm,
and an arm that lies across a link's path while the hand is far away."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.adapt.ssm import SpeedSeparationMonitor
from armadapt.errors import ArmadaptError
from armadapt.human.arm import ArmModel
from armadapt.prediction import Prediction
from armadapt.scene import Scene
from armadapt.sim.human import SimulatedHuman
from armadapt.sim.runner import human_params, learn_human, predictor_arm

coordinate = st.floats(-0.6, 0.6, allow_nan=False)


@settings(max_examples=80, deadline=None)
@given(x=coordinate, y=coordinate, z=coordinate, swivel=st.floats(-3.0, 3.0))
def test_the_elbow_keeps_both_segment_lengths_and_its_swivel(x, y, z, swivel):
    arm = ArmModel()
    shoulder = np.array([1.2, 0.2, 0.3])
    wrist = shoulder + np.array([x, y, z])
    d = np.linalg.norm(wrist - shoulder)
    if not (abs(arm.upper - arm.forearm) + 0.01 < d < arm.upper + arm.forearm - 0.01):
        return  # out of reach or folded: the lengths cannot both hold
    elbow = arm.elbow(shoulder, wrist, swivel)
    assert np.linalg.norm(elbow - shoulder) == pytest.approx(arm.upper, abs=1e-9)
    assert np.linalg.norm(elbow - wrist) == pytest.approx(arm.forearm, abs=1e-9)
    wrapped = np.angle(np.exp(1j * (arm.swivel_of(shoulder, elbow, wrist) - swivel)))
    assert abs(wrapped) < 1e-6


def test_a_right_elbow_swings_out_to_the_right():
    """The person faces -x; a right arm reaching forward has its elbow to +y of the
    shoulder-wrist line, a left arm's to -y."""
    shoulder, wrist = np.array([1.2, 0.2, 0.3]), np.array([0.8, 0.2, 0.2])
    right = ArmModel(side=1.0).elbow(shoulder, wrist)
    left = ArmModel(side=-1.0).elbow(shoulder, wrist)
    assert right[1] > 0.25 and left[1] < 0.15
    assert right[2] < 0.3 and left[2] < 0.3  # and hang below the shoulder


def test_the_spheres_cover_the_limb_capsules():
    """Dense points of each limb capsule (axis and surface) lie inside some sphere."""
    arm = ArmModel()
    rng = np.random.default_rng(0)
    shoulder, wrist = np.array([1.2, 0.2, 0.3]), np.array([0.85, 0.1, 0.15])
    elbow = arm.elbow(shoulder, wrist)
    chain, radii = arm.chain(shoulder, elbow, wrist), arm.radii(0.0)
    for a, b, r in ((wrist, elbow, arm.forearm_radius), (elbow, shoulder, arm.upper_radius)):
        axis = (b - a) / np.linalg.norm(b - a)
        for t in np.linspace(0.0, 1.0, 101):
            for _ in range(8):
                off = rng.standard_normal(3)
                off -= (off @ axis) * axis
                point = a + t * (b - a) + r * off / np.linalg.norm(off)  # on the cylinder's surface
                assert np.min(np.linalg.norm(chain - point, axis=1) - radii) <= 1e-9


def test_a_whole_arm_prediction_keeps_its_shape_and_a_hand_only_one_still_builds():
    hand = Prediction(0.0, [0.05, 0.1], np.zeros((2, 4, 3)), 0.08)
    assert hand.points.shape == (2, 4, 1, 3) and hand.parts == ("hand",) and hand.hand.shape == (2, 4, 3)
    arm = Prediction(0.0, [0.05, 0.1], np.zeros((2, 4, 7, 3)), np.arange(7) * 0.01, ArmModel().parts)
    centres, radii = arm.spheres(1)
    assert centres.shape == (28, 3) and np.allclose(radii[:7], np.arange(7) * 0.01)
    assert arm.all_radii().shape == (56,) and arm.mean_chain().shape == (2, 7, 3)
    with pytest.raises(ArmadaptError, match="one per sphere"):
        Prediction(0.0, [0.05], np.zeros((1, 2, 7, 3)), [0.1, 0.2])
    with pytest.raises(AttributeError):
        arm.t0 = 3.0


def _person(markers, seed=5):
    scene = Scene.load("pick_place")
    human = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=seed)
    predictor = aa.HumanPredictor(arm=predictor_arm(scene), shoulder=scene.human.shoulder)
    errors, covered = [], []
    for k in range(2500):
        t = (k + 1) * 0.01
        wrist, elbow, shoulder = human.observe_arm(t)
        predictor.observe(t, wrist, elbow=elbow if "elbow" in markers else None,
                          shoulder=shoulder if "shoulder" in markers else None)
        if k < 100:
            continue
        s, e, w, err = predictor.arm_now()
        true_s, true_e, true_w = human.arm(t)
        errors.append(np.linalg.norm(e - true_e))
        chain, radii = predictor.arm.chain(s, e, w), predictor.arm.radii(0.0, err)
        axis = np.concatenate([true_w + np.linspace(0, 1, 20)[:, None] * (true_e - true_w),
                               true_e + np.linspace(0, 1, 20)[:, None] * (true_s - true_e)])
        covered.append(np.all((np.linalg.norm(axis[:, None] - chain[None], axis=2) - radii).min(axis=1) <= 0))
    return np.array(errors), np.mean(covered)


def test_the_wrist_and_the_seat_place_the_arm_within_its_stated_error():
    """Wrist marker only, the shoulder where the person sits: the predictor's elbow is
    within 10 cm of the simulated person's (another arm model, other lengths), 7 cm
    typically, and the true limbs' axes lie inside the widened spheres most of the time."""
    errors, covered = _person(("wrist",))
    assert np.median(errors) < 0.07 and errors.max() < 0.10
    assert covered > 0.6


def test_elbow_and_shoulder_markers_place_the_arm_to_a_few_centimetres():
    errors, covered = _person(("wrist", "elbow", "shoulder"))
    assert np.median(errors) < 0.02 and errors.max() < 0.035
    assert covered == 1.0


def test_the_forecast_carries_the_arm_and_follows_the_shoulder_marker():
    predictor = aa.HumanPredictor(shoulder=[1.25, 0.18, 0.30])
    for k in range(30):
        predictor.observe(k * 0.01, [0.9, 0.1, 0.12], elbow=[1.05, 0.30, 0.02], shoulder=[1.20, 0.20, 0.33])
    pred = predictor.predict(1.0, 0.05, 20, rng=0)
    assert pred.points.shape == (20, 20, 7, 3) and pred.parts[0] == "hand"
    shoulder_side = pred.points[:, :, -1]  # the upper-arm piece nearest the shoulder
    assert np.linalg.norm(shoulder_side.mean(axis=(0, 1)) - [1.20, 0.20, 0.33]) < 0.12
    hand_only = aa.HumanPredictor()
    hand_only.observe(0.0, [0.9, 0.1, 0.12])
    assert hand_only.predict(1.0, 0.05, 20, rng=0).n_parts == 1  # no shoulder known: the hand alone
    saved = aa.HumanPredictor.from_dict(predictor.to_dict())
    assert np.allclose(saved.seat_shoulder, [1.25, 0.18, 0.30]) and saved.arm == predictor.arm


@pytest.mark.parametrize("threaded", [False, True])
def test_an_arm_marker_that_stops_coming_goes_stale_in_the_control_cycle(panda, threaded):
    """The person the control cycle keeps clear of follows the shoulder and elbow markers
    while they come and goes back to the seated shoulder and the model's swivel
    ``MARKER_STALE`` s after they stop, threaded as inline (threaded, the cycle's own
    predictor used to keep the last markers for ever: its clock never moved)."""
    from armadapt.human.predictor import MARKER_STALE

    seat = np.array([1.25, 0.18, 0.30])
    shoulder, elbow, wrist = np.array([1.05, 0.40, 0.45]), np.array([0.95, 0.25, 0.25]), np.array([0.9, 0.1, 0.12])
    motions = Scene.load("pick_place").load_motions()
    with aa.Adapter(panda, motions, aa.HumanPredictor(shoulder=seat), "hybrid", threaded=threaded,
                    deformer_options={"clock": "modelled"}) as adapter:
        t, dt = 0.0, 0.01
        for _ in range(50):
            t += dt
            adapter.step(t, wrist, elbow=elbow, shoulder=shoulder)
        pred = adapter.predictor
        assert np.allclose(pred.shoulder_now(), shoulder)  # a marker that stays put: its filter is there
        tracked = pred.spheres_now()
        for _ in range(int(round(0.5 * MARKER_STALE / dt))):
            t += dt
            adapter.step(t, wrist)
        assert np.allclose(pred.shoulder_now(), shoulder)  # not stale yet
        for _ in range(int(round(0.6 * MARKER_STALE / dt))):
            t += dt
            adapter.step(t, wrist)
        assert pred.last_time == t
        assert np.array_equal(pred.shoulder_now(), seat)
        centres, radii = pred.spheres_now()
        expected = pred.arm.spheres_one(seat, pred.filter.position, pred.arm.swivel, pred.arm.swivel_std)
        assert np.array_equal(centres, expected[0]) and np.array_equal(radii, expected[1])
        assert not np.allclose(centres, tracked[0], atol=0.05)  # the seated arm is not the tracked one


def test_observe_arm_alone_moves_the_clock_on_and_checks_its_markers():
    predictor = aa.HumanPredictor(shoulder=[1.25, 0.18, 0.30])
    predictor.observe_arm(0.1, [0.9, 0.1, 0.12], elbow=[0.95, 0.25, 0.25], shoulder=[1.05, 0.40, 0.45])
    assert predictor.last_time == 0.1 and np.allclose(predictor.shoulder_now(), [1.05, 0.40, 0.45])
    with pytest.raises(ArmadaptError, match="not after"):
        predictor.observe_arm(0.1, [0.9, 0.1, 0.12])
    with pytest.raises(ArmadaptError, match="shoulder"):
        predictor.observe_arm(0.2, [0.9, 0.1, 0.12], shoulder=[1.0, 0.4])
    predictor.observe_arm(0.2 + 0.6, [0.9, 0.1, 0.12])  # more than MARKER_STALE later
    assert np.allclose(predictor.shoulder_now(), [1.25, 0.18, 0.30])


def test_bad_arm_markers_are_refused(panda):
    predictor = aa.HumanPredictor()
    with pytest.raises(ArmadaptError, match="elbow"):
        predictor.observe(0.0, [1.0, 0.0, 0.3], elbow=[1.0, 0.0])
    adapter = aa.Adapter(panda, Scene.load("pick_place").load_motions(), aa.HumanPredictor(), "temporal")
    with pytest.raises(ArmadaptError, match="motion-capture frame"):
        adapter.step(0.01, None, elbow=[1.0, 0.0, 0.3])
    with pytest.raises(ArmadaptError, match="side"):
        ArmModel(side=0.5)


# ------------------------------------------------ an arm across a link's path
def _arm_across(robot, promp):
    """Shoulder, elbow and wrist of a person whose upper arm lies across the path of the
    panda's wrist link (link7) part-way through the motion (the link's origin passes
    through the middle of the upper arm), the arm bent within the model's reach, and
    the hand at least 20 cm from every link over the whole motion (more than the hand's
    radius and the margin): a hand-only view of the person sees nothing to avoid."""
    q = promp.mean(np.linspace(0.0, 1.0, 201))
    caps = robot.capsule_clearance
    rng = np.random.default_rng(0)
    best = (0.0, None)
    for phase in (0.3, 0.45, 0.6):
        x = robot.frame_placement(promp.mean([phase])[0], "panda_link7")[:3, 3]
        ahead = robot.frame_placement(promp.mean([phase + 0.02])[0], "panda_link7")[:3, 3] - x
        for _ in range(1500):
            across = rng.standard_normal(3)
            across -= (across @ ahead) / (ahead @ ahead) * ahead
            across /= np.linalg.norm(across)
            shoulder, elbow = x - 0.15 * across, x + 0.16 * across
            fore = rng.standard_normal(3)
            wrist = elbow + 0.27 * fore / np.linalg.norm(fore)
            if not 0.2 < np.linalg.norm(wrist - shoulder) < 0.53:
                continue
            gap = caps.nearest(q, wrist[None], 0.0, 1, False).min
            if gap > best[0]:
                best = (gap, (shoulder, elbow, wrist))
    assert best[0] > 0.20
    return best[1]


def _upper_arm_clearance(mesh, qs, shoulder, elbow, radius=0.055):
    return min(mesh.capsule_distance(q, elbow, shoulder, radius) for q in qs)


@pytest.mark.parametrize("mode", ["none", "spatial", "temporal", "hybrid"])
def test_a_link_that_would_cross_the_upper_arm_is_kept_clear(panda, panda_mesh, mode):
    """Wrist, elbow and shoulder markers; the hand 20+ cm from every link all along the
    motion, the upper arm across the wrist link's path: the adaptive modes keep the
    upper arm clear (mesh model, every command), mode none goes through it."""
    motions = Scene.load("pick_place").load_motions()
    promp = motions[0]
    shoulder, elbow, wrist = _arm_across(panda, promp)
    adapter = aa.Adapter(panda, [promp], aa.HumanPredictor(shoulder=shoulder), mode, repeat=False,
                         deformer_options={"clock": "modelled"})
    qs = []
    dt = 0.01
    for k in range(int(1.6 * promp.duration / dt)):
        cmd = adapter.step((k + 1) * dt, wrist, elbow=elbow, shoulder=shoulder)
        qs.append(cmd.q)
    adapter.close()
    clearance = _upper_arm_clearance(panda_mesh, qs[::2], shoulder, elbow)
    if mode == "none":
        assert clearance < 0.0  # it drives the link into the person's arm
    else:
        assert clearance > 0.02, clearance


def test_the_monitor_does_not_slow_an_arm_moving_away():
    ssm = SpeedSeparationMonitor()
    assert ssm.approach_rate_cap(0.12, 0.5, -0.3, 5.0, 100.0, keep=0.1) == np.inf
    cap = ssm.approach_rate_cap(0.40, 0.2, 0.6, 5.0, 100.0, keep=0.1)
    assert 0.0 < cap < np.inf
    # at the cap the protective distance is exactly the separation (ISO/TS 15066 with the
    # stop the limits allow): v_h (T_r + T_s) + s r T_r + s B + keep = d
    a, j, s, v_h, t_r = 5.0, 100.0, 0.6, 0.2, ssm.reaction_time
    stop_time, stop_phase = cap / a + a / j, cap**2 / (2 * a) + cap * a / (2 * j)
    assert v_h * (t_r + stop_time) + s * cap * t_r + s * stop_phase + 0.1 == pytest.approx(0.40, abs=1e-9)
    assert ssm.approach_rate_cap(0.40, 0.2, 0.6, 5.0, 100.0, keep=0.45) == 0.0  # already too close


def test_the_approach_speed_is_the_distance_derivative(panda):
    """-d(distance)/d(phase) along dq, by finite differences, for random poses."""
    rng = np.random.default_rng(4)
    caps = panda.capsule_clearance
    for _ in range(20):
        q = rng.uniform(panda.lower, panda.upper)
        dq = rng.standard_normal(panda.nq)
        centres, radii = rng.uniform([-0.8, -0.8, -0.2], [0.8, 0.8, 1.0], (5, 3)), rng.uniform(0.0, 0.1, 5)
        d, speed, _, _ = caps.approach(q, dq, centres, radii)
        h = 1e-6
        later = caps.nearest((q + h * dq)[None], centres, radii, 1, False).min
        assert (later - d) / h == pytest.approx(-speed, abs=1e-3 * max(1.0, abs(speed)))


def test_seen_as_a_hand_alone_the_same_arm_is_driven_into(panda, panda_mesh):
    """The same person with no shoulder known (the hand alone, as before): slowing along
    the path does not see the upper arm and the link goes into it."""
    promp = Scene.load("pick_place").load_motions()[0]
    shoulder, elbow, wrist = _arm_across(panda, promp)
    with aa.Adapter(panda, [promp], aa.HumanPredictor(), "temporal", repeat=False) as adapter:
        qs = [adapter.step((k + 1) * 0.01, wrist).q for k in range(int(1.6 * promp.duration / 0.01))]
    assert _upper_arm_clearance(panda_mesh, qs[::2], shoulder, elbow) < 0.0


# ------------------------------------------------------------ the seated body
def _scene_with(tmp_path, old: str, new: str) -> Scene:
    text = Scene.load("pick_place").path.read_text()
    assert old in text
    path = tmp_path / "scene.toml"
    base = Scene.load("pick_place").path.parent
    path.write_text(text.replace(old, new).replace('"pick_place/', f'"{base}/pick_place/'))
    return Scene.load(path)


def test_the_seated_body_sits_beside_the_working_shoulder(tmp_path):
    scene = Scene.load("pick_place")
    body = scene.person_body()
    shoulder = np.array(scene.human.shoulder)
    bottom, top = body["torso"]
    assert np.linalg.norm((top - shoulder)[:2]) == pytest.approx(0.18)  # half the shoulder width, inwards
    assert top[2] == pytest.approx(shoulder[2]) and bottom[2] == pytest.approx(shoulder[2] - 0.45)
    assert top[1] < shoulder[1]  # a right arm: the body's middle lies to its left (toward -y, facing the robot)
    assert body["head"] == pytest.approx(top + [0.0, 0.0, 0.25])
    torso, head = scene.person_obstacles()
    assert torso.kind == "capsule" and torso.margin == scene.adapter.margin and head.kind == "sphere"
    assert torso.distance(top, top, 0.0) == pytest.approx(-0.16)  # its axis ends at the neck
    left = _scene_with(tmp_path, 'side = "right"', 'side = "left"').person_body()
    assert left["torso"][1][1] > shoulder[1]
    assert _scene_with(tmp_path, 'side = "right"', 'side = "right"\nbody = false').person_obstacles() == ()


def test_a_link_keeps_the_person_margin_from_the_torso_not_the_cell_s(panda):
    """A torso-like capsule with its own 10 cm margin and no exemption, standing up into
    the tool's path: the deformation keeps 10 cm from it (dense, capsules), not the 2 cm
    of the cell's obstacles."""
    from armadapt.adapt.spatial import SpatialDeformer
    from armadapt.obstacle import Obstacle

    motion = Scene.load("pick_place").load_motions()[0]
    tool = panda.tool_position(motion.mean([0.5])[0])
    torso = Obstacle.capsule_between(tool - [0.0, 0.0, 0.25], tool - [0.0, 0.0, 0.05], 0.06, "torso", margin=0.1)
    torso = torso.with_margin(0.1, exempt_at_ends=False)
    far = Prediction.static([3.0, 3.0, 3.0], 0.08, 0.0, 1.5)
    d = SpatialDeformer(panda, motion, obstacles=[torso], clock="modelled", time_budget=0.05)
    result = d.solve(0.0, motion.mu_w, far, 1.0 / motion.duration)
    caps = panda.capsule_clearance
    qs = motion.trajectory(result.weights, np.linspace(0.0, 1.0, 400))
    closest = min(torso.distance(a, b, r) for q in qs for a, b, r in zip(*caps.world_segments(q), caps.prim_r))
    assert result.status == "deformed" and closest >= 0.1 - 1e-3


def test_the_simulated_torso_leans_with_the_shoulder_and_counts_in_the_separation(panda):
    from armadapt.sim.runner import _body_separation

    scene = Scene.load("pick_place")
    goals = scene.goals()
    human = SimulatedHuman(goals, scene.human.task, human_params(scene), rng=3)
    seat = np.array(scene.human.shoulder)
    times = np.arange(0.0, 20.0, 0.05)
    leans = [np.linalg.norm(human.arm(t)[0] - seat) for t in times]
    t = times[int(np.argmax(leans))]
    (bottom, top, _), (head, _) = human.body(t)
    assert max(leans) > 0.01 and np.linalg.norm(top - seat) > np.linalg.norm(bottom - (seat - [0, 0.18, 0.45]))
    assert head == pytest.approx(top + [0.0, 0.0, 0.25])
    q = panda.home
    tool = panda.tool_position(q)
    inside = ((tool - [0, 0, 0.2], tool + [0, 0, 0.2], 0.1), (tool + [0, 0, 0.5], 0.05))
    assert _body_separation(panda, panda, q, inside) < 0.0  # a torso around the tool: contact
    assert _body_separation(panda, panda, q, None) == np.inf


def test_one_arm_is_computed_as_many_arms_are():
    """The compiled single-arm elbow (the control cycle's) is the vectorised one, for
    either side, any swivel and wrists near, far and straight above or below."""
    rng = np.random.default_rng(4)
    for model in (ArmModel(), ArmModel(side=-1.0, upper=0.33, forearm=0.25)):
        for k in range(500):
            s = rng.uniform(-1, 1, 3)
            w = s + rng.standard_normal(3) * rng.choice([0.01, 0.3, 1.0])
            if k % 50 == 0:
                w = s + np.array([0.0, 0.0, rng.choice([-0.4, 0.4])])
            swivel = rng.uniform(-1.5, 1.5)
            assert np.allclose(model.elbow(s, w, swivel), model.elbow(s[None], w[None], swivel)[0], atol=1e-12)
            rho = model._circle(s[None], w[None])[2][0]
            assert model.elbow_error(s, w) == pytest.approx(rho * model.swivel_std, abs=1e-12)


def test_one_arm_s_spheres_are_its_chain_and_radii():
    """The compiled spheres of one arm (the control cycle's, every motion-capture frame)
    are the vectorised chain and radii of the leaning shoulder, its elbow and the wrist,
    with the elbow error taken at the shoulder as given: wrists near, far out of reach,
    straight above, either side, any swivel and spread."""
    rng = np.random.default_rng(5)
    for model in (ArmModel(), ArmModel(side=-1.0, upper=0.33, forearm=0.25, n_forearm=2, n_upper=4)):
        for k in range(300):
            s = rng.uniform(-1, 1, 3)
            w = s + rng.standard_normal(3) * rng.choice([0.01, 0.3, 1.0])
            if k % 50 == 0:
                w = s + np.array([0.0, 0.0, 0.4])
            swivel, std, hand = rng.uniform(-1.5, 1.5), rng.uniform(0.0, 0.5), rng.uniform(0.0, 0.1)
            leaned = model.shoulder_for(s[None], w[None])[0]
            elbow = model.elbow(leaned[None], w[None], swivel)[0]
            centres, radii = model.spheres_one(s, w, swivel, std, hand)
            assert np.allclose(centres, model.chain(leaned, elbow, w), rtol=0, atol=1e-12)
            assert np.allclose(radii, model.radii(hand, model.elbow_error(s, w, std)), rtol=0, atol=1e-12)
    with pytest.raises(ArmadaptError, match=r"shape \(2,\)"):
        ArmModel().spheres_one([0.0, 0.0], [0.0, 0.0, 1.0], 0.0, 0.1)


def test_the_predictor_s_spheres_now_are_its_arm_now():
    """``spheres_now`` is ``arm_now`` chained and covered, tracked elbow or not."""
    scene = Scene.load("pick_place")
    predictor = learn_human(scene, 0)
    model = predictor.arm
    wrist = np.array([0.45, 0.25, 0.25])
    for t, elbow in ((100.0, None), (100.01, wrist + [0.1, 0.2, -0.1])):
        predictor.observe(t, wrist, elbow=elbow, shoulder=None if elbow is None else wrist + [0.3, 0.1, 0.2])
        shoulder, elbow_now, wrist_now, error = predictor.arm_now()
        centres, radii = predictor.spheres_now()
        assert np.allclose(centres, model.chain(shoulder, elbow_now, wrist_now), atol=1e-12)
        assert np.allclose(radii, model.radii(0.0, error), atol=1e-12)
