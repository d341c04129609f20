"""The command stream a real arm accepts: the finite differences of what the adapter
sends stay within the velocity, acceleration and jerk limits at 1 kHz and at 100 Hz,
agree with the commanded velocities and accelerations, and a parked hand gives a calm
stop. (A Franka Panda's controller checks exactly these differences, and faults.)"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.output import JerkLimitedOutput
from armadapt.scene import Scene
from armadapt.sim.human import SimulatedHuman
from armadapt.sim.runner import human_params
from armadapt.status import Reason, Word

TOL = 1e-9


@pytest.fixture(scope="module")
def motions():
    return Scene.load("pick_place").load_motions()


def _differences(q, dt):
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    return v, a, j


def assert_stream_ok(robot, cmds, dt):
    """Finite differences within every limit, and consistent with qd and qdd."""
    q = np.array([c.q for c in cmds])
    qd = np.array([c.qd for c in cmds])
    qdd = np.array([c.qdd for c in cmds])
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))
    assert np.all(q >= robot.lower - TOL) and np.all(q <= robot.upper + TOL)
    v, a, j = _differences(q, dt)
    assert np.all(np.abs(v) <= robot.velocity_limit * (1 + 1e-6))
    assert np.all(np.abs(a) <= robot.acceleration_limit * (1 + 1e-6))
    assert np.all(np.abs(j) <= robot.jerk_limit * (1 + 1e-6))
    # what is commanded is what the positions do (to within one cycle of the next derivative)
    assert np.all(np.abs(v - qd[1:]) <= robot.acceleration_limit * dt + 1e-9)
    assert np.all(np.abs(np.diff(qd, axis=0) / dt - qdd[1:]) <= robot.jerk_limit * dt + 1e-9)


def _human_hands(seconds, rate, seed, marker_rate=100.0):
    """A simulated person's wrist marker at ``marker_rate``, None in the cycles between."""
    scene = Scene.load("pick_place")
    human = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=seed)
    every = max(int(round(rate / marker_rate)), 1)
    return [human.observe((k + 1) / rate) if k % every == 0 else None for k in range(int(seconds * rate))]


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(mode=st.sampled_from(["none", "spatial", "temporal", "hybrid"]), rate=st.sampled_from([100.0, 1000.0]),
       seed=st.integers(0, 50), lose=st.floats(0.0, 1.0))
def test_the_command_stream_keeps_every_limit(panda, motions, mode, rate, seed, lose):
    """Random people, random marker losses, 1 kHz or 100 Hz control with markers at 100 Hz:
    hand-overs, stops, hard stops (a lost hand), resumptions and motion changes included."""
    hands = _human_hands(6.0, rate, seed)
    k0 = int(lose * len(hands))
    for k in range(k0, min(k0 + int(0.6 * rate), len(hands))):  # the marker lost for 0.6 s: come to rest
        if hands[k] is not None:
            hands[k] = np.full(3, np.nan)
    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), mode, dwell=0.3,
                         deformer_options={"clock": "modelled"})
    dt = 1.0 / rate
    cmds = [adapter.step((k + 1) * dt, h) for k, h in enumerate(hands)]
    adapter.close()
    assert_stream_ok(panda, cmds, dt)
    assert not any(Reason.LIMITED in c.status.reasons for c in cmds)  # nothing needed correcting


def test_a_stop_for_a_lost_hand_is_within_the_limits_and_comes_to_rest(panda, motions):
    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "spatial", deformer_options={"clock": "modelled"})
    dt = 0.001
    hands = [np.array([1.5, 0.0, 0.3]) if k % 10 == 0 else None for k in range(1500)]
    hands += [None] * 1500  # nothing seen from 1.5 s on
    cmds = [adapter.step((k + 1) * dt, h) for k, h in enumerate(hands)]
    adapter.close()
    assert_stream_ok(panda, cmds, dt)
    assert cmds[1400].rate > 0.2 and np.abs(cmds[1400].qd).max() > 0.05  # moving while seen
    last = cmds[-1]
    assert last.status.word is Word.STOPPED and Reason.HAND_LOST in last.status.reasons
    assert np.abs(last.qd).max() < 1e-6 and np.abs(last.qdd).max() < 1e-3


def test_the_output_tracks_jumps_and_brakes_within_the_limits(panda):
    """Targets that jump (a new plan) and a brake from full speed, straight into Ruckig."""
    out = JerkLimitedOutput(panda, panda.home)
    dt = 0.001
    cmds = []
    target = panda.home + 0.3
    for k in range(600):
        if k == 300:
            target = panda.home - 0.2  # a jump back
        cmds.append(out.track(dt, target, np.zeros(7), np.zeros(7)))
    for _ in range(800):
        cmds.append(out.brake(dt))
    assert_stream_ok(panda, cmds, dt)
    assert np.abs(cmds[-1].qd).max() < 1e-9  # at rest
    assert not any(c.corrected for c in cmds)


def test_the_last_line_of_defence_never_lets_nan_out(panda):
    out = JerkLimitedOutput(panda, panda.home)
    bad = out.track(0.001, np.full(7, np.nan), np.zeros(7), np.zeros(7))
    assert bad.corrected and np.all(np.isfinite(bad.q)) and np.allclose(bad.q, panda.home)


@pytest.mark.parametrize("headroom", [0.5, 0.98, 1.0])
def test_a_followed_command_is_inside_the_limits_the_last_line_of_defence_holds(robots, headroom):
    """A followed step leaves without the last line of defence's clip, because it was
    checked against the target's bounds: those must lie inside the limits, every joint
    of every shipped arm, at any headroom."""
    for robot in robots.values():
        out = JerkLimitedOutput(robot, robot.home, headroom)
        assert np.all(out._target_lo >= out._limit_lo) and np.all(out._target_hi <= out._limit_hi)
        assert np.all(out._target_lo < out._target_hi)


def _parked(robot, promp, mode, seconds=6.0, rate=100.0):
    """A hand parked on the path of the motion's middle: status changes over the run."""
    hand = robot.tool_position(promp.mean([0.5])[0]) + [0.0, 0.0, -0.05]
    adapter = aa.Adapter(robot, promp, aa.HumanPredictor(), mode, deformer_options={"clock": "modelled"},
                         repeat=False)
    rng = np.random.default_rng(0)
    words = []
    dt = 1.0 / rate
    for k in range(int(seconds * rate)):
        sample = hand + rng.normal(0.0, 0.003, 3)  # a motion-capture marker's noise
        words.append(adapter.step((k + 1) * dt, sample).status.word)
    adapter.close()
    changes = sum(a is not b for a, b in zip(words, words[1:]))
    return changes, words


@pytest.mark.parametrize("mode", ["temporal", "hybrid"])
def test_a_parked_hand_gives_one_stop_not_a_stutter(panda, motions, mode):
    changes, words = _parked(panda, motions[0], mode)
    assert Word.STOPPED in words
    assert changes <= 4, words  # e.g. executing -> slowing -> stopped (-> resuming -> executing)


def test_the_documented_scaler_use_stops_short_of_a_parked_hand(panda, motions):
    """TemporalScaler alone, as documented: update at each replan, phase_rate at each
    cycle, the caller integrating the phase (no sync): it stops short of a parked hand."""
    promp = motions[0]
    scaler = aa.TemporalScaler(panda, promp)
    hand = panda.tool_position(promp.mean([0.6])[0]) + [0.0, 0.0, -0.05]
    mesh = panda.with_collision("mesh")
    phase, dt, closest = 0.0, 0.01, np.inf
    for k in range(600):
        t = k * dt
        if k % 5 == 0:
            scaler.update(phase, promp.mu_w, aa.Prediction.static(hand, 0.08, t0=t, horizon=1.5))
        phase = min(phase + scaler.phase_rate(phase) * dt, 1.0)
        q = promp.mean([phase])[0]
        closest = min(closest, mesh.clearance(q, [hand], 0.06).min)
    assert phase < 0.6
    assert closest > 0.0  # never touches the hand (capsules keep 10 cm; the mesh is inside them)


@pytest.mark.timeout(300)  # a hang fails the test instead of stalling the suite
@pytest.mark.parametrize("fault", ["raise", "hang", "die"])
@pytest.mark.parametrize("block", [False, True])
def test_a_failing_worker_is_reported_and_the_arm_comes_to_rest(panda, motions, fault, block):
    """A real worker process that raises, hangs or dies: step keeps returning (never
    blocks for long), says so, and brings the arm to rest within its limits."""
    import time

    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "hybrid", threaded=True, block_on_handover=block,
                         handover_timeout=0.2)
    try:
        dt = 0.01
        hands = [np.array([1.5, 0.0, 0.3])] * 300
        cmds = [adapter.step((k + 1) * dt, h) for k, h in enumerate(hands[:80])]
        adapter._worker.inject(fault)
        for k in range(80, 300):
            cmds.append(adapter.step((k + 1) * dt, hands[k]))
            if not block:
                time.sleep(0.004)  # a real loop's period leaves the worker time to answer
        flags = Reason.WORKER_FAILED | Reason.WORKER_LATE
        assert any(c.status.reasons & flags for c in cmds[80:])
        assert_stream_ok(panda, cmds, dt)
        assert np.abs(cmds[-1].qd).max() < 1e-6  # at rest
    finally:
        adapter.close()
    assert not adapter._worker.process.is_alive()  # no process outlives the adapter
    adapter.close()  # idempotent


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1.5e308])
def test_a_plan_that_is_not_finite_is_refused_at_the_hand_over(panda, motions, bad):
    """A deformer whose weights are NaN, inf, or finite but overflowing in the plan
    (1.5e308): the adapter keeps its plan, says there is no safe deformation, and every
    command stays finite and inside the limits (NaN weights once came out as NaN
    commands saying "deformed"; overflowing ones as a plan of inf that the output braked
    from, "limited")."""
    import dataclasses

    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "spatial", deformer_options={"clock": "modelled"})
    deformer = adapter._worker.replanner.deformers[0]
    solve = deformer.solve
    deformer.solve = lambda *a, **k: dataclasses.replace(solve(*a, **k), weights=np.full(len(a[1]), bad),
                                                         status="deformed")
    hand = panda.tool_position(motions[0].mean([0.5])[0]) + [0.0, 0.0, -0.05]  # on the path: deformed
    taught = motions[0].mu_w.copy()
    cmds = [adapter.step((k + 1) * 0.01, hand) for k in range(60)]
    adapter.close()
    assert np.array_equal(adapter.weights, taught)  # nothing of the bad plans was kept
    assert all(c.status.reasons & Reason.NO_SAFE_DEFORMATION for c in cmds[10:])
    assert not any(c.status.reasons & Reason.LIMITED for c in cmds)
    assert_stream_ok(panda, cmds, 0.01)


@pytest.mark.parametrize("threaded", [False, True])
def test_a_closed_adapter_refuses_to_step(panda, motions, threaded):
    """After close (the end of a with block), step used to go on commanding the old plan
    as "executing", with nothing adapting it to the person any more."""
    with aa.Adapter(panda, motions, aa.HumanPredictor(), "hybrid", threaded=threaded) as adapter:
        for k in range(5):
            adapter.step((k + 1) * 0.01, np.array([1.5, 0.0, 0.3]))
    for call in (lambda: adapter.step(0.06, np.array([1.5, 0.0, 0.3])), lambda: adapter.step(0.07),
                 lambda: adapter.start(0.08)):
        with pytest.raises(aa.ArmadaptError, match="the adapter is closed"):
            call()
    assert adapter.completed == 0 and adapter.arrivals == []  # what it did stays readable


def test_no_new_marker_is_not_a_lost_marker(panda, motions):
    """hand=None in most cycles (a 1 kHz loop, 100 Hz motion capture) keeps the arm going;
    NaN (lost) for longer than the timeout stops it."""
    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "temporal")
    cmds = [adapter.step((k + 1) * 0.001, np.array([1.5, 0.0, 0.3]) if k % 10 == 0 else None)
            for k in range(2000)]
    assert cmds[-1].rate > 0.2 and Reason.HAND_LOST not in cmds[-1].status.reasons
    assert adapter.predictor.n_observations == 200  # the filter saw the samples only
    adapter.close()


def test_the_status_prints_as_before_and_reads_as_fields(panda, motions):
    with aa.Adapter(panda, motions, aa.HumanPredictor(), "spatial") as adapter:
        cmd = adapter.step(0.01, np.full(3, np.nan))
        for k in range(2, 60):
            cmd = adapter.step(k * 0.01, np.full(3, np.nan))
    assert isinstance(cmd.status, str) and cmd.status.startswith("stopped")
    assert cmd.status == "stopped; hand lost" and cmd.status.word is Word.STOPPED
    assert cmd.status.reasons == Reason.HAND_LOST


def test_limit_ratios_are_the_closed_form_ones_of_a_sinusoid(panda):
    """q = A sin(w t): peak velocity A w, acceleration A w^2, jerk A w^3 (to O(w dt))."""
    from armadapt.output import limit_ratios

    dt, w = 1e-3, 3.0
    amplitude = 0.1 + 0.05 * np.arange(panda.nq)
    t = np.arange(0.0, 2 * np.pi / w, dt)
    ratios = limit_ratios(panda, np.sin(w * t)[:, None] * amplitude, dt)
    assert ratios["velocity"] == pytest.approx(np.max(amplitude * w / panda.velocity_limit), rel=1e-3)
    assert ratios["acceleration"] == pytest.approx(np.max(amplitude * w**2 / panda.acceleration_limit), rel=1e-2)
    assert ratios["jerk"] == pytest.approx(np.max(amplitude * w**3 / panda.jerk_limit), rel=1e-2)
    assert limit_ratios(panda, np.zeros((1, panda.nq)), dt) == {"velocity": 0.0, "acceleration": 0.0, "jerk": 0.0}


def test_a_motion_taught_too_fast_for_the_arm_is_slowed_to_its_limits_and_says_so(panda, motions, caplog):
    """A ProMP of 0.3 s (ten times the taught speed): the adapter runs it at the rate
    the joint limits allow, warns, and its 1 kHz stream keeps every limit (it used to
    come out at 2.9x the jerk limit, the output filter failing on targets it could not
    reach)."""
    import logging

    from armadapt.adapter import feasible_rate
    from armadapt.output import limit_ratios

    m = motions[0]
    fast = aa.ProMP(m.joint_names, m.basis, m.mu_w, m.sigma_w, m.noise, 0.3, m.demo_weights, dict(m.source))
    assert feasible_rate(panda, m) == pytest.approx(1.0 / m.duration)  # the shipped motions are unchanged
    rate = feasible_rate(panda, fast)
    assert rate < 0.2 / 0.3
    with caplog.at_level(logging.WARNING, logger="armadapt"):
        adapter = aa.Adapter(panda, [fast], aa.HumanPredictor(), "none", repeat=False)
    assert any("faster than panda's joint limits allow" in r.getMessage() for r in caplog.records)
    dt, qs = 0.001, []
    for k in range(int(3.0 / rate / dt)):
        qs.append(adapter.step((k + 1) * dt, None).q)
        if adapter.completed:
            break
    assert adapter.completed == 1 and len(qs) * dt == pytest.approx(1.0 / rate, rel=0.1)
    assert max(limit_ratios(panda, np.array(qs), dt).values()) <= 1.0 + 1e-9


@pytest.mark.timeout(300)
def test_the_worker_runs_on_the_cpus_it_is_given(panda, motions):
    """``worker_cpus`` pins the replanning process (Linux); the control thread can be
    pinned apart with ``pin_to_cpus``; bad sets are refused before a worker starts."""
    import os

    from armadapt.errors import InputError
    from armadapt.worker import checked_cpus, pin_to_cpus

    allowed = sorted(os.sched_getaffinity(0))
    with pytest.raises(InputError, match="worker_cpus must be a non-empty set"):
        aa.Adapter(panda, motions, aa.HumanPredictor(), "hybrid", threaded=True,
                   worker_cpus={(os.cpu_count() or 1) + 1})
    with pytest.raises(InputError, match="set of CPU numbers"):
        checked_cpus("all", "cpus")
    with pytest.raises(InputError, match="non-empty"):
        checked_cpus(set(), "cpus")
    mine = {allowed[-1]}
    with aa.Adapter(panda, motions, aa.HumanPredictor(), "hybrid", threaded=True, worker_cpus=mine) as adapter:
        assert os.sched_getaffinity(adapter._worker.process.pid) == mine
        cmds = [adapter.step((k + 1) * 0.01, np.array([1.5, 0.0, 0.3])) for k in range(30)]
        assert_stream_ok(panda, cmds, 0.01)
    try:
        assert pin_to_cpus(allowed[:1]) == frozenset(allowed[:1])
        assert os.sched_getaffinity(0) == set(allowed[:1])
    finally:
        pin_to_cpus(allowed)


@pytest.mark.parametrize("rate_share", [0.0, 0.5, 1.0])
def test_a_cruising_phase_advances_as_the_phase_ruckig_would(panda, motions, rate_share):
    """At its wanted rate with no acceleration (cruising, or at rest) the phase advances by
    ``rate dt`` without a solve: what the one-joint Ruckig gives for the same state."""
    import ruckig

    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "none")
    adapter.start(0.0)
    rate = rate_share * adapter._nominal()
    adapter.phase, adapter.rate, adapter.rate_dot = 0.3, rate, 0.0
    a_z, j_z = adapter._phase_limits()
    inp, out = ruckig.InputParameter(1), ruckig.OutputParameter(1)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.3], [rate], [0.0]
    inp.target_velocity, inp.target_acceleration = [rate], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1e6], [a_z], [j_z]
    for dt in (1e-3, 1e-2):
        assert ruckig.Ruckig(1, dt).update(inp, out) in (ruckig.Result.Working, ruckig.Result.Finished)
        adapter.phase, adapter.rate, adapter.rate_dot = 0.3, rate, 0.0
        adapter._advance(rate, dt)
        assert adapter.phase == pytest.approx(out.new_position[0], abs=1e-12)
        assert adapter.rate == pytest.approx(out.new_velocity[0], abs=1e-12) and adapter.rate_dot == 0.0
        assert abs(out.new_acceleration[0]) < 1e-12


@pytest.mark.timeout(300)
def test_a_script_without_its_main_guard_is_told_so_and_does_not_hang(tmp_path):
    """A script that makes a threaded Adapter at module level: the worker is started with
    'spawn', imports the script again and dies there. It used to leave the control
    process blocked for ever, writing the worker's arguments (over 64 kB) into a pipe
    nobody would read; now the script ends with the error that says what to do."""
    import subprocess
    import sys

    script = tmp_path / "unguarded.py"
    script.write_text(
        "import armadapt as aa\n"
        "from armadapt.scene import Scene\n"
        "scene = Scene.load('pick_place')\n"
        "robot = aa.Robot.load(scene.robot)\n"
        "adapter = aa.Adapter(robot, scene.load_motions(), aa.HumanPredictor(), 'hybrid', threaded=True)\n"
        "adapter.close()\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=240)
    assert done.returncode != 0
    assert "if __name__ == \"__main__\":" in done.stderr and "ArmadaptError" in done.stderr


ERD = "package://example-robot-data/robots/"
OTHER_ARMS = {"ur5": lambda: aa.Robot.load("ur5"), "xarm7": lambda: aa.Robot.load("xarm7"),
              "kinova": lambda: aa.Robot.from_urdf(ERD + "kinova_description/robots/kinova.urdf"),
              "ur10": lambda: aa.Robot.from_urdf(ERD + "ur_description/urdf/ur10_robot.urdf"),
              "panda": lambda: aa.Robot.load("panda")}  # (with a motion it was not shipped with)


@pytest.mark.parametrize("arm", sorted(OTHER_ARMS))
@pytest.mark.parametrize("mode", ["temporal", "hybrid", "spatial"])
def test_other_arms_stop_once_for_a_parked_hand_and_go_on_when_it_leaves(arm, mode):
    """Arms we ship no motions for (a motion taught for each; the Kinova loaded from its
    URDF alone), a hand parked on the path for 6 s, then gone: the arm comes to rest at
    most once (it used to stop and go at the margin with the marker's noise, 6 times on
    the Kinova), goes on and finishes, never touches the hand (mesh model), and its
    command stream keeps every limit. The status changes stay few: a deformation kept
    unchanged by a replan is still "deformed", not "executing" (UR5: 22 changes before),
    and the speed-and-separation cap is held at its lowest of 0.2 s (it followed the
    marker's noise). The command stays near the plan it follows. The printed status
    changes at most 15 times while the hand is parked: a replan that found no safe
    deformation is said for 0.5 s (the UR5 in hybrid mode said "no safe deformation" and
    did not 33 times in 6 s, the Panda in spatial 21; now 11 and 8). Once the person has
    left, the status no longer says the arm goes on because it waited."""
    from armadapt.bench.obstacles import taught_motion
    from armadapt.output import limit_ratios

    robot = OTHER_ARMS[arm]()
    mesh = robot.with_collision("mesh")
    promp = taught_motion(robot, np.random.default_rng(5))
    hand = robot.tool_position(promp.mean([0.5])[0]) + [0.0, 0.0, -0.05]
    adapter = aa.Adapter(robot, promp, aa.HumanPredictor(), mode, deformer_options={"clock": "modelled"},
                         repeat=False)
    rng = np.random.default_rng(0)
    words, printed, qs, closest, behind, waited = [], [], [], np.inf, 0.0, []
    for k in range(1000):
        t = (k + 1) * 0.01
        parked = t < 6.0
        sample = hand + rng.normal(0.0, 0.003, 3) if parked else hand + [0.0, 2.5, 0.8]
        cmd = adapter.step(t, sample)
        words.append(cmd.status.word)
        printed.append(str(cmd.status))
        if Reason.WAITED in cmd.status.reasons:
            waited.append(t)
        qs.append(cmd.q)
        planned = adapter.motions[adapter.motion].trajectory(adapter.weights, [cmd.phase])[0]
        behind = max(behind, float(np.abs(cmd.q - planned).max()))
        if parked and k % 5 == 0:
            closest = min(closest, mesh.clearance(cmd.q, [hand], 0.0).min)
    adapter.close()
    # the command follows the plan that was checked for clearance: hybrid on the UR5 was
    # 0.35 rad behind it (joints synchronised, hand-overs that stepped the acceleration);
    # spatial up to 0.2 rad (the output aimed at where its moving target was, not at
    # following it); following it, 0.37-0.63 rad on the UR10 and 0.44 rad on the Panda,
    # where the phase sped up into a plan too curved for the nominal rate (now capped
    # ahead) or the error had left a fixed room (now what the target leaves): measured at
    # most 0.048 rad (the UR5, whose low jerk limit the target's own jerk uses up)
    assert behind <= (0.1 if mode == "spatial" else 0.02), behind
    during = words[:600]
    stops = sum(1 for a, b in zip(during, during[1:]) if b is Word.STOPPED and a is not Word.STOPPED)
    changes = sum(a is not b for a, b in zip(during, during[1:]))
    assert stops <= 1 and changes <= 10, during  # without the held cap: UR5 spatial and Kinova hybrid more
    assert sum(a != b for a, b in zip(printed[:600], printed[1:600])) <= 15, printed[:600]
    assert adapter.completed == 1
    # "waited, going on" only while it overrides a wait: the replans ask for one until the
    # path has been clear for the scaler's resume_after (0.3 s; 0.4 s measured), and the
    # status said it to the motion's end (2.3-3.4 s after the person left on the five arms)
    assert not [t for t in waited if t > 6.5], waited
    assert closest > 0.02
    assert max(limit_ratios(robot, np.array(qs), 0.01).values()) <= 1.0


def test_a_cubic_clipped_to_the_jerk_limit_passes_its_own_check_at_1khz():
    """The nearest cubic of a step that asks for ten times the jerk limit is clipped to
    it; the check that follows recomputes its jerk from positions of up to 3 rad, whose
    rounding at 1 kHz used to put every one of 2000 such cubics over the limit by a hair
    (the follow was refused and the plain Ruckig left a UR10 0.36 rad behind its plan)."""
    from armadapt.output import _nearest_cubic

    rng = np.random.default_rng(0)
    n, dt = 6, 1e-3
    j_max = np.full(n, 160.0 * 0.98)
    for _ in range(2000):
        before = np.concatenate([rng.uniform(-3, 3, n), rng.uniform(-1, 1, n), rng.uniform(-5, 5, n)])
        q0, v0, a0 = before[:n], before[n:2 * n], before[2 * n:]
        sign = rng.choice([-1.0, 1.0], (3, n))
        want = np.concatenate([q0 + v0 * dt + 0.5 * a0 * dt**2 + sign[0] * 10 * j_max * dt**3 / 6,
                               v0 + a0 * dt + sign[1] * 10 * j_max * dt**2 / 2, a0 + sign[2] * 10 * j_max * dt])
        near = _nearest_cubic(want, before, j_max, dt, n)
        by_q = 6 * (near[:n] - q0 - v0 * dt - 0.5 * a0 * dt**2) / dt**3
        by_v = 2 * (near[n:2 * n] - v0 - a0 * dt) / dt**2
        by_a = (near[2 * n:] - a0) / dt
        for implied in (by_q, by_v, by_a):
            assert np.all(np.abs(implied) <= j_max)
        assert np.all(np.abs(by_a) > 0.99 * j_max)  # at the limit, not far inside it


@pytest.mark.parametrize("arm, mode", [("ur10", "hybrid"), ("ur5", "spatial")])
def test_at_1khz_the_command_follows_its_plan_past_a_parked_hand(arm, mode):
    """The parked hand of the test above (for 3 s) at 1 kHz, markers at 100 Hz: the command stays
    near the plan that was checked for clearance (it fell 0.36 rad behind on the UR10 in
    hybrid mode and 0.15 rad on the UR5 in spatial, where follows were refused by
    rounding) and the stream keeps every limit."""
    from armadapt.bench.obstacles import taught_motion
    from armadapt.output import limit_ratios

    robot = OTHER_ARMS[arm]()
    promp = taught_motion(robot, np.random.default_rng(5))
    hand = robot.tool_position(promp.mean([0.5])[0]) + [0.0, 0.0, -0.05]
    adapter = aa.Adapter(robot, promp, aa.HumanPredictor(), mode, deformer_options={"clock": "modelled"},
                         repeat=False)
    rng = np.random.default_rng(0)
    qs, behind = [], 0.0
    for k in range(6000):
        t = (k + 1) * 1e-3
        sample = None
        if k % 10 == 0:
            sample = hand + rng.normal(0.0, 0.003, 3) if t < 3.0 else hand + [0.0, 2.5, 0.8]
        cmd = adapter.step(t, sample)
        qs.append(cmd.q)
        planned = adapter.motions[adapter.motion].trajectory(adapter.weights, [cmd.phase])[0]
        behind = max(behind, float(np.abs(cmd.q - planned).max()))
    adapter.close()
    assert behind <= 0.02, behind  # measured 0.007 (UR10) and 0.003 rad (UR5)
    assert adapter.completed == 1
    assert max(limit_ratios(robot, np.array(qs), 1e-3).values()) <= 1.0


def test_a_sharp_detour_on_an_so101_keeps_the_command_inside_its_limits():
    """An SO-101 (URDF alone, the default limits 10 rad/s^2 and 200 rad/s^3) deforming
    around a parked hand: its detours once asked for 2.5 times its acceleration limit at
    the nominal rate (no acceleration rows in the deformation), the output overshot the
    plan by up to 1.6 rad and met a position limit at 4 rad/s (126 times the jerk limit). The
    command stream keeps every limit and is never corrected, and the arm finishes."""
    from armadapt.bench.obstacles import taught_motion
    from armadapt.output import limit_ratios

    robot = aa.Robot.from_urdf(ERD + "so_arm_description/urdf/so101.urdf")
    promp = taught_motion(robot, np.random.default_rng(5))
    hand = robot.tool_position(promp.mean([0.5])[0]) + [0.0, 0.0, -0.05]
    adapter = aa.Adapter(robot, promp, aa.HumanPredictor(), "spatial", deformer_options={"clock": "modelled"},
                         repeat=False)
    rng = np.random.default_rng(0)
    qs, limited = [], 0
    for k in range(1000):
        t = (k + 1) * 0.01
        cmd = adapter.step(t, hand + rng.normal(0.0, 0.003, 3) if t < 6.0 else hand + [0.0, 2.5, 0.8])
        qs.append(cmd.q)
        limited += bool(cmd.status.reasons & Reason.LIMITED)
    adapter.close()
    assert limited == 0
    assert max(limit_ratios(robot, np.array(qs), 0.01).values()) <= 1.0
    assert adapter.completed == 1


@pytest.mark.parametrize("rate", [100.0, 1000.0])
def test_the_monitor_stops_before_the_margin_on_a_path_that_turns_toward_the_hand(rate):
    """An SO-101 (40 cm of reach) beside a parked hand, in spatial mode with no safe
    deformation: only the speed-and-separation monitor keeps the margin. Where the path
    turns toward the hand, the approach per unit phase grows twentyfold within 0.06 of
    phase; a monitor that took the approach as it is now stopped the arm 5.4 cm inside
    its 10 cm margin at 1 kHz. Checking the plan over the braking distance ahead, it
    stops at the margin (capsule model, against the true hand; the marker is noisy)."""
    from armadapt.bench.obstacles import taught_motion

    robot = aa.Robot.from_urdf(ERD + "so_arm_description/urdf/so101.urdf")
    promp = taught_motion(robot, np.random.default_rng(5))
    hand = robot.tool_position(promp.mean([0.5])[0]) + [0.0, 0.0, -0.05]
    adapter = aa.Adapter(robot, promp, aa.HumanPredictor(), "spatial", deformer_options={"clock": "modelled"},
                         repeat=False)
    rng, every, closest, moved = np.random.default_rng(0), int(round(rate / 100.0)), np.inf, 0.0
    for k in range(int(6.0 * rate)):
        sample = hand + rng.normal(0.0, 0.003, 3) if k % every == 0 else None
        cmd = adapter.step((k + 1) / rate, sample)
        closest = min(closest, robot.capsule_clearance.separation(cmd.q, hand[None], np.zeros(1)))
        moved = max(moved, cmd.phase)
    adapter.close()
    assert moved > 0.3  # it went on where it could
    assert closest > adapter.margin - 0.005, closest


@pytest.mark.parametrize("rate", [100.0, 1000.0])
def test_a_command_behind_a_moving_target_closes_in_without_backing_off(panda, rate):
    """A target swinging at 60 % of the velocity limits or 40 % of the acceleration
    limits (whichever is less), the command starting 2 mrad behind it, and a plan
    hand-over every 50 ms that moves the plan by 0.1 mrad (what continuity allows): the
    command closes in and stays on the target, never further off than it started (Ruckig
    alone, aiming at where the target is, backed off for a run-up: on a UR5 it fell
    0.58 rad behind its plan), and every cycle keeps the limits as the arm's controller
    checks them."""
    dt, omega = 1.0 / rate, 2.0  # s, rad/s
    amplitude = np.minimum(0.6 * panda.velocity_limit / omega, 0.4 * panda.acceleration_limit / omega**2)

    def target(t, shift):
        s, c = np.sin(omega * t), np.cos(omega * t)
        return panda.home + amplitude * s + shift, amplitude * omega * c, -amplitude * omega**2 * s

    out = JerkLimitedOutput(panda, panda.home)
    q0, v0, a0 = target(0.0, 0.0)
    out.reset(q0 - 2e-3, v0, a0)
    shift, cmds, gaps, settled = 0.0, [], [], []
    every = int(0.05 * rate)
    for k in range(1, int(3.0 * rate) + 1):
        t = k * dt
        if k % every == 0:  # a hand-over: the plan moves a little
            settled.append(gaps[-1])
            shift += 1e-4
            out.rebase(*target(t - dt, shift))
        q, v, a = target(t, shift)
        cmds.append(out.track(dt, q, v, a))
        gaps.append(float(np.abs(cmds[-1].q - q).max()))
    assert max(gaps) <= 2e-3 + 1e-9
    assert max(gaps[int(1.0 * rate):]) <= 1e-4 + 1e-9  # after the first second: one hand-over's step at most
    assert max(settled[int(1.0 / 0.05):]) < 1e-7  # and on the target before the next
    assert_stream_ok(panda, cmds, dt)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 7), st.integers(0, 2**32 - 1))
def test_the_error_bounds_keep_the_followed_sum_inside_the_band(n, seed):
    """The error of a followed command may move only where target + error stays inside
    the band (velocity and acceleration), ``-band - target <= error <= band - target``,
    or no further out than it is; a target outside the band is not followed."""
    from armadapt.output import _error_bounds

    rng = np.random.default_rng(seed)
    band = rng.uniform(0.1, 10.0, 2 * n)
    target = np.concatenate([rng.normal(size=n), band * rng.uniform(-1.2, 1.2, 2 * n)])
    offset = np.concatenate([rng.normal(size=n), band * rng.uniform(-2.0, 2.0, 2 * n)])
    out = np.full((4, n), np.nan)
    ok = _error_bounds(offset, target, band, out, n)
    t, e, b = target[n:].reshape(2, n), offset[n:].reshape(2, n), band.reshape(2, n)
    assert ok == bool(np.all(np.abs(t) < b))
    if ok:
        lo, hi = out[[0, 2]], out[[1, 3]]
        assert np.all(lo < 0.0) and np.all(hi > 0.0)  # at rest (the error's aim) is inside
        assert np.all(lo <= e) and np.all(e <= hi)
        assert np.all(t + lo >= np.minimum(-b, t + e) - 1e-12) and np.all(t + hi <= np.maximum(b, t + e) + 1e-12)
        inside = np.abs(t + e) <= b
        assert np.allclose(np.where(inside, t + lo, -b), -b) and np.allclose(np.where(inside, t + hi, b), b)


@pytest.mark.parametrize("rate", [100.0, 1000.0])
def test_a_target_whose_acceleration_steps_is_followed_within_the_jerk_limits(rate):
    """A UR5 (jerk limit 160 rad/s^3) behind a target that cruises, brakes at 40 % of
    the acceleration limits and stops braking at once, twice (a phase whose braking
    ends: the target's acceleration ``q' r'`` steps; no step of a cubic within the jerk
    limit follows it). The command stays within 5 mrad of the target (the error comes
    back with half the jerk limit: 4.1 mrad at 1 kHz, 0.75 mrad at 100 Hz) and keeps
    every limit as the controller checks them: where following would break the jerk
    limit it takes the cubic nearest to following, not the plain Ruckig, which aimed at
    where the target was (12.7 mrad behind here at 100 Hz; 0.17 rad behind a UR5's plan
    in hybrid mode)."""
    robot = aa.Robot.load("ur5")
    dt = 1.0 / rate
    v0 = 0.5 * robot.velocity_limit
    brake = -0.4 * robot.acceleration_limit

    def acceleration(t):
        return brake if (0.3 <= t < 0.6) or (1.0 <= t < 1.2) else np.zeros(robot.nq)

    out = JerkLimitedOutput(robot, robot.home)
    q, v = robot.home.copy(), v0.copy()
    out.reset(q, v, np.zeros(robot.nq))
    cmds, gaps = [], []
    for k in range(1, int(1.6 * rate) + 1):
        a = acceleration((k - 1) * dt)
        q, v = q + v * dt + 0.5 * a * dt * dt, v + a * dt  # exact: piecewise constant acceleration
        cmds.append(out.track(dt, q, v, acceleration(k * dt)))
        gaps.append(float(np.abs(cmds[-1].q - q).max()))
    assert max(gaps) <= 5e-3, max(gaps)
    assert_stream_ok(robot, cmds, dt)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(arm=st.sampled_from(["ur5", "xarm7", "kinova", "ur10"]),
       mode=st.sampled_from(["spatial", "temporal", "hybrid"]), rate=st.sampled_from([100.0, 1000.0]),
       seed=st.integers(0, 50), lose=st.floats(0.0, 1.0))
def test_other_arms_command_streams_keep_every_limit(arm, mode, rate, seed, lose):
    """The property test above on arms we ship no motions for (a motion taught for each),
    with a person who wanders across the middle of the arm's path (up to 0.3 m each way
    at up to 1.2 m/s), markers at 100 Hz, and the marker lost for 0.6 s somewhere."""
    from armadapt.bench.obstacles import taught_motion

    robot = OTHER_ARMS[arm]()
    promp = taught_motion(robot, np.random.default_rng(5))
    rng = np.random.default_rng(seed)
    middle = robot.tool_position(promp.mean([0.5])[0])
    amplitude, omega, offset = rng.uniform(0.0, 0.3, 3), rng.uniform(0.5, 4.0, 3), rng.uniform(0, 2 * np.pi, 3)
    adapter = aa.Adapter(robot, promp, aa.HumanPredictor(), mode, deformer_options={"clock": "modelled"},
                         repeat=False)
    dt, every = 1.0 / rate, int(round(rate / 100.0))
    n = int(6.0 * rate)
    lost = range(int(lose * n), int(lose * n) + int(0.6 * rate))
    cmds = []
    for k in range(n):
        t = (k + 1) * dt
        hand = None
        if k % every == 0:
            hand = np.full(3, np.nan) if k in lost else middle + amplitude * np.sin(omega * t + offset)
        cmds.append(adapter.step(t, hand))
    adapter.close()
    assert_stream_ok(robot, cmds, dt)
    assert not any(Reason.LIMITED in c.status.reasons for c in cmds)


def test_a_jittering_clock_is_warned_of_a_lost_packet_is_not(panda, motions, caplog):
    """The command stream keeps its limits in the times step is given; a controller that
    differences at its own fixed period sees a wall clock's jitter as steps (±10 % at
    1 kHz: 38 times the Panda's acceleration limit by 1 ms differences, measured). Such
    times are warned of, once; a controller clock that skips a cycle (libfranka's period
    of 2 ms after a lost packet) is not."""
    def run(times):
        adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "temporal")
        with caplog.at_level("WARNING", logger="armadapt.adapter"):
            caplog.clear()
            for k, t in enumerate(times):
                adapter.step(t, [1.5, 0.0, 0.4] if k % 10 == 0 else None)
        adapter.close()
        return [r for r in caplog.records if "jitter" in r.getMessage()]

    steps = np.full(600, 1e-3)
    steps[[100, 250, 251, 400]] = [2e-3, 2e-3, 3e-3, 2e-3]  # lost packets
    assert run(np.cumsum(steps)) == []
    jitter = 1e-3 * (1.0 + 0.1 * np.random.default_rng(0).uniform(-1.0, 1.0, 600))
    warned = run(np.cumsum(jitter))
    assert len(warned) == 1 and "controller's clock" in warned[0].getMessage()
