"""The online loop: limits, continuity, a lost hand, threads."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.scene import Scene
from armadapt.sim.human import SimulatedHuman
from armadapt.sim.runner import human_params
from armadapt.status import Reason, Word

DT = 0.01


@pytest.fixture(scope="module")
def motions():
    return Scene.load("pick_place").load_motions()


def _run(adapter, hands, t0=0.0):
    cmds = []
    for k, hand in enumerate(hands):
        cmds.append(adapter.step(t0 + (k + 1) * DT, hand))
    return cmds


points = st.tuples(st.floats(-0.2, 1.2), st.floats(-0.8, 0.8), st.floats(-0.1, 1.0))
hand_streams = st.lists(st.one_of(points, st.just((np.nan, np.nan, np.nan))), min_size=20, max_size=80)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(mode=st.sampled_from(["none", "spatial", "temporal", "hybrid"]), hands=hand_streams,
       start=st.sampled_from([0.0, 2.9, 3.2]))  # start, near the end, in the dwell
def test_commands_stay_within_limits_under_any_hand_stream(panda, motions, mode, hands, start):
    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), mode, dwell=0.3)
    # skip into the motion sequence so that switches and dwells are exercised too
    for k in range(int(start / DT)):
        adapter.step((k + 1) * DT, [2.0, 2.0, 2.0])
    cmds = _run(adapter, [np.array(h) for h in hands], t0=int(start / DT) * DT)
    for cmd in cmds:
        assert np.all(cmd.q >= panda.lower) and np.all(cmd.q <= panda.upper)
        assert np.all(np.abs(cmd.qd) <= panda.velocity_limit)
        assert 0.0 <= cmd.phase <= 1.0 and cmd.rate >= 0.0
        assert np.all(np.isfinite(cmd.qdd))
    adapter.close()


def _human_stream(seconds, seed=0):
    scene = Scene.load("pick_place")
    human = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=seed)
    times = DT * np.arange(1, int(seconds / DT) + 1)
    return np.array([human.observe(t) for t in times])


@pytest.mark.parametrize("mode", ["spatial", "temporal", "hybrid"])
def test_motion_is_continuous_across_replans_and_motion_switches(panda, motions, mode):
    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), mode, dwell=[0.5, 0.3])
    cmds = _run(adapter, _human_stream(16.0))
    q = np.array([c.q for c in cmds])
    steps = np.abs(np.diff(q, axis=0))
    assert np.all(steps <= panda.velocity_limit * DT * 1.01 + 1e-9)  # no jumps, ever
    switches = [k for k in range(1, len(cmds)) if cmds[k].motion != cmds[k - 1].motion]
    assert switches, "the run must pass from one motion to the next"
    for k in switches:
        assert np.abs(q[k] - q[k - 1]).max() < 1e-3
    for a, b in zip(cmds, cmds[1:]):  # the phase never goes back within a motion
        if a.motion == b.motion:
            assert b.phase >= a.phase


def _motion_ends(adapter, hands):
    """(motion, largest joint error from the adapter's goal for it) at each motion's end."""
    ends, before = [], None
    for k, hand in enumerate(hands):
        goal, motion = adapter.goal.copy(), adapter.motion
        cmd = adapter.step((k + 1) * DT, hand)
        if before is not None and before.phase < 1.0 <= cmd.phase:
            ends.append((motion, float(np.abs(cmd.q - goal).max())))
        before = cmd
    adapter.close()
    return ends


def test_deformed_motions_arrive_by_default(panda, motions):
    """The person works at box E, where the F->E motion ends: the paper's free
    deformation ends it elsewhere; by default every motion ends at its taught pose,
    within the demonstrated spread (at most 1 cm at the tool)."""
    hands = _human_stream(16.0)
    options = {"clock": "modelled"}
    free = _motion_ends(aa.Adapter(panda, motions, aa.HumanPredictor(), "spatial", dwell=[0.5, 0.3],
                                   deformer_options={**options, "goal_tolerance": None}), hands)
    assert max(err for _, err in free) > 0.05  # the scene really moves the end
    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "spatial", dwell=[0.5, 0.3], deformer_options=options)
    tolerance = max(d.goal_tolerances(d.mean_goal).max() for d in adapter.deformers)
    arrived = _motion_ends(adapter, hands)
    assert len(arrived) >= 2
    assert max(err for _, err in arrived) <= tolerance + 1e-4


def test_a_lost_hand_slows_the_robot_to_a_stop(panda, motions):
    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "spatial")
    far = [np.array([1.5, 0.0, 0.3])] * 80
    lost = [np.full(3, np.nan)] * 200
    cmds = _run(adapter, far + lost)
    rates = np.array([c.rate for c in cmds])
    assert rates[79] > 0.2  # moving while the hand is seen
    k_lost = 80 + int(0.3 / DT)  # the timeout
    assert rates[-1] == 0.0 and cmds[-1].status.startswith("stopped") and "hand lost" in cmds[-1].status
    assert np.all(np.diff(rates[k_lost:]) <= 1e-12)  # slowing, not jumping back up
    # a gentle stop: no joint acceleration beyond the limits on the way
    qd = np.array([c.qd for c in cmds[k_lost - 5:]])
    assert np.all(np.abs(np.diff(qd, axis=0)) / DT <= panda.acceleration_limit * 1.05)
    more = _run(adapter, [np.array([1.5, 0.0, 0.3])] * 150, t0=len(cmds) * DT)
    assert more[-1].rate > 0.0  # and goes on when the hand is back


def _arm_stream(seconds, seed=0):
    """(wrist, elbow, shoulder) frames of the simulated person: the three markers for the
    first half, the wrist alone after (elbow and shoulder None: they stopped coming)."""
    scene = Scene.load("pick_place")
    human = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=seed)
    times = DT * np.arange(1, int(seconds / DT) + 1)
    frames = [human.observe_arm(t) for t in times]
    half = len(frames) // 2
    return [(w, e, s) if k < half else (w, None, None) for k, (w, e, s) in enumerate(frames)]


@pytest.mark.parametrize("markers", ["wrist", "arm, then wrist"])
def test_threaded_mode_gives_the_same_commands_as_synchronous(panda, motions, markers):
    """Also with the elbow and shoulder markers, which stop coming half-way: the control
    thread's own person model must let them go stale as the inline predictor does."""
    frames = [(h, None, None) for h in _human_stream(4.0, seed=3)] if markers == "wrist" else _arm_stream(4.0, 3)
    seat = Scene.load("pick_place").human.shoulder
    options = {"time_budget": 10.0, "max_iterations": 6}  # iteration-bound: deterministic
    runs, persons = [], []
    for threaded in (False, True):
        # block for every hand-over however long a cold worker takes (its first solves load
        # the compiled kernels): this test is about equality, not timing
        adapter = aa.Adapter(panda, motions, aa.HumanPredictor(shoulder=seat if markers != "wrist" else None),
                             "hybrid", deformer_options=options, threaded=threaded, block_on_handover=True,
                             handover_timeout=120.0)
        cmds, people = [], []
        for k, (h, e, s) in enumerate(frames):
            cmds.append(adapter.step((k + 1) * DT, h, elbow=e, shoulder=s))
            people.append(adapter.predictor.spheres_now())  # the person the cycle keeps clear of
        runs.append(cmds)
        persons.append(people)
        adapter.close()
    for a, b in zip(*persons, strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            assert np.allclose(a[0], b[0], rtol=0, atol=1e-12) and np.allclose(a[1], b[1], rtol=0, atol=1e-12)
    sync, thread = runs
    assert any(c.status.split(";")[0] != "executing" for c in sync)  # something was adapted
    for a, b in zip(sync, thread, strict=True):  # equal up to floating-point round-off
        assert np.allclose(a.q, b.q, rtol=0, atol=1e-12) and a.status == b.status
        assert a.phase == pytest.approx(b.phase, abs=1e-12)


def test_bad_steps(panda, motions):
    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "spatial")
    adapter.step(0.01, [1.0, 0.0, 0.3])
    with pytest.raises(aa.ArmadaptError):
        adapter.step(0.01, [1.0, 0.0, 0.3])
    with pytest.raises(aa.ArmadaptError):
        adapter.step(0.02, [1.0, 0.0])
    with pytest.raises(aa.ArmadaptError):
        aa.Adapter(panda, motions, aa.HumanPredictor(), "dancing")
    with pytest.raises(aa.ArmadaptError):
        aa.Adapter(panda, motions, aa.HumanPredictor(), "none", dwell=[1.0])


FRESH_KERNELS = """
import gc, sys, numpy as np
import armadapt as aa
from numba.core.registry import CPUDispatcher
from armadapt.scene import Scene
from armadapt.sim.human import SimulatedHuman
from armadapt.sim.runner import human_params
from armadapt.status import Reason, Word
from armadapt.worker import grown_kernels, kernel_specialisations
if __name__ == "__main__":
    scene = Scene.load("pick_place")
    robot, motions = aa.Robot.load("panda"), scene.load_motions()
    adapter = aa.Adapter(robot, motions, aa.HumanPredictor(), "hybrid", threaded=THREADED,
                         block_on_handover=True)
    built = kernel_specialisations()
    person = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=1)
    parked = robot.tool_position(motions[0].mean([0.55])[0])  # on the path ahead
    parked = np.repeat(parked, 2)[::2]  # strided and read-only, as a driver's buffer may be
    parked.setflags(write=False)
    for k in range(1000):  # 10 s at 100 Hz: the shipped scene's person (deformations around
        t = (k + 1) * 0.01  # them), moving, parked on the path (stop, resume checks), gone
        hand = (person.observe(t) if k < 300 else np.array([0.5, 0.15 * np.sin(k / 30.0), 0.35]) if k < 450
                else parked if k < 850 else np.array([1.3, 0.0, 0.4]))
        adapter.step(t, hand, shoulder=np.array([0.9, 0.3, 0.6]))
    print("control:", " ".join(grown_kernels(built)) or "none")
    if THREADED:
        print("worker:", " ".join(adapter._worker.kernels_compiled_since_start()) or "none")
    adapter.close()
"""


@pytest.mark.parametrize("threaded", [False, True])
def test_no_kernel_is_compiled_or_loaded_after_the_adapter_is_built(threaded, tmp_path):
    """Everything the control cycle, and the replanner inline or in its worker process
    after the worker's warm-up, runs is compiled (or loaded from the cache) before the
    first step, in a fresh interpreter where nothing else ran first: the shipped scene's
    person (deformations around them), a moving hand with a shoulder marker, then parked
    on the path (the stop, the resume checks of the rest of the path), then gone, adds no
    specialisation to any numba kernel (a read-only array is another type to numba; one
    compiled inside step stalled it for seconds, the resume check's first call loaded two
    kernels from the cache inside a step: 11 ms, and a read-only plan compiled two
    kernels again in the worker, 0.9 s into a replan: the worker was reported late)."""
    import subprocess
    import sys

    script = tmp_path / "fresh_kernels.py"  # a file: the worker process imports it again
    script.write_text(FRESH_KERNELS.replace("THREADED", repr(threaded)))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    assert lines[-2 if threaded else -1] == "control: none", lines
    if threaded:
        assert lines[-1] == "worker: none", lines


def test_a_rate_hovering_below_nominal_says_slowing_once(panda, motions):
    """A plan re-deformed at every replan can cap the rate just below the slowing
    threshold, a little up and down: the word goes to "slowing" once and back once the
    rate is clearly up again, not in turn with "deformed" at every wobble (a UR5 said
    each five times in 0.2 s)."""
    from armadapt.adapter import SLOW_FRACTION, SLOWED_FRACTION
    from armadapt.status import Word

    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "spatial")
    adapter.step(DT, [2.0, 2.0, 2.0])
    nominal = adapter._nominal()
    rng = np.random.default_rng(3)
    wobble = SLOW_FRACTION + rng.uniform(-0.004, 0.004, 200)  # around the threshold
    rates = np.concatenate([np.ones(5), wobble, np.full(5, SLOWED_FRACTION + 0.002)]) * nominal
    words = []
    for before, rate in zip(np.concatenate([[rates[0]], rates[:-1]]), rates, strict=True):
        adapter.rate, adapter.rate_dot = rate, (rate - before) / DT
        words.append(adapter._word(Word.DEFORMED))
    changes = [b for a, b in zip(words, words[1:], strict=False) if a is not b]
    assert changes == [Word.SLOWING, Word.DEFORMED], changes


def test_the_resume_check_reuses_its_distance_only_where_the_answer_stays(panda, motions):
    """The rest of the path against a slowly moving person: the answer is the dense
    one's at every frame (the distance from ``samples`` plan phases to the spheres,
    against the threshold), while the distance is computed again only at some frames."""
    from armadapt.adapt.path import span

    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "none")
    adapter.time, adapter.phase = 1.0, 0.4
    promp = motions[adapter.motion]
    rest = promp.trajectory(adapter.weights, span(0.4, 16))
    tool = panda.tool_position(promp.mean([0.6])[0])
    computed = []
    separation = panda.capsule_clearance.separation

    def counted(*args):
        computed.append(1)
        return separation(*args)

    panda.capsule_clearance.separation = counted
    try:
        rng = np.random.default_rng(7)
        away = np.array([1.0, 0.0, 0.0])  # the path's clearance grows from 0.03 to 0.45 m
        answers, frames = [], 0
        for height in np.concatenate([np.linspace(0.1, 0.55, 300), np.linspace(0.55, 0.1, 300)]):
            centres = (tool + height * away + rng.normal(0.0, 3e-4, 3))[None] + np.array([[0, 0, 0], [0.1, 0, 0.1]])
            radii = np.array([0.0, 0.06]) + rng.uniform(0.0, 1e-3, 2)
            adapter._person = (centres, radii, np.ones(2))
            answers.append((adapter._rest_of_path_clear(0.2), separation(rest, centres, radii) > 0.2))
            frames += 1
    finally:
        del panda.capsule_clearance.separation
    got, dense = zip(*answers, strict=True)
    assert got == dense
    assert True in dense and False in dense  # the answer changed on the way
    assert len(computed) < frames / 2


def test_arrivals_are_measured_on_access_and_the_command_rests_at_each_end(panda, motions):
    """A motion's end is bookkept without forward kinematics in the control cycle: the
    arrivals read afterwards hold what an eager measurement gives (the plan's end
    against the taught one, joint-wise and at the tool), and the command, whose offset
    from the stopping target is brought to rest by the follower, comes to rest exactly
    at the plan's end within the dwell."""
    from armadapt.status import Word

    adapter = aa.Adapter(panda, motions, aa.HumanPredictor(), "none", dwell=0.4)
    expected, last_dwell = [], {}
    before = None
    for k in range(int(7.0 / DT)):
        t = (k + 1) * DT
        goal, motion = adapter.goal.copy(), adapter.motion
        cmd = adapter.step(t, [2.0, 2.0, 2.0])
        if before is not None and before.phase < 1.0 <= cmd.phase:
            end = motions[motion].trajectory(adapter.weights, [1.0])[0]
            tool = float(np.linalg.norm(panda.tool_position(end) - panda.tool_position(goal)))
            expected.append((motion, t, float(np.abs(end - goal).max()), tool, end))
        if cmd.status.word is Word.DWELL:
            last_dwell[len(expected)] = cmd
        before = cmd
    assert len(expected) >= 2 and len(adapter._arrivals) == 0  # nothing measured in the cycles
    got = adapter.arrivals
    assert [(a.motion, a.time) for a in got] == [(m, t) for m, t, *_ in expected]
    for a, (_, _, joint, tool, _) in zip(got, expected, strict=True):
        assert a.joint_error == pytest.approx(joint, abs=1e-12) and a.tool_error == pytest.approx(tool, abs=1e-12)
    for n, (*_, end) in enumerate(expected, start=1):
        rest = last_dwell[n]
        assert np.allclose(rest.q, end, atol=1e-9) and np.abs(rest.qd).max() < 1e-9


def _beside_the_path(robot, promp, phase, offset):
    """The tool at ``phase`` of the taught motion, and the point ``offset`` m beside it,
    horizontally across the line from the motion's start to its end."""
    on_path = robot.tool_position(promp.mean([phase])[0])
    start, end = promp.mean([0.0, 1.0])
    side = np.cross(robot.tool_position(end) - robot.tool_position(start), [0.0, 0.0, 1.0])
    return on_path, on_path + offset * side / np.linalg.norm(side)


def _person_between(near, far, seed=0, rounds=4):
    """A predictor that has watched a person go back and forth between ``far`` and
    ``near`` (resting 0.6 s at each, 0.5 s smooth reaches), ending at ``far``."""
    person, t, rng = aa.HumanPredictor(), 0.0, np.random.default_rng(seed)
    for _ in range(rounds):
        for goal, nxt in ((far, near), (near, far)):
            for _ in range(60):
                t += 0.01
                person.observe(t, goal + rng.normal(0.0, 0.002, 3))
            for j in range(50):
                t += 0.01
                s = (j + 1) / 50
                person.observe(t, goal + (nxt - goal) * (3 * s * s - 2 * s**3))
    for _ in range(30):
        t += 0.01
        person.observe(t, far)
    return person, t


@pytest.mark.parametrize("arm", ["panda", "ur5"])
@pytest.mark.parametrize("mode", ["temporal", "hybrid"])
def test_a_standoff_with_a_hand_that_does_not_come_is_broken_a_hand_on_the_path_is_waited_for(arm, mode, panda):
    """The person has gone back and forth between a spot on the arm's path and one beside
    it (at least 0.25 m from the whole arm's path); now the hand rests beside it. The
    forecast says it will come (its learned dwell is over), so the arm stops; it does
    not come, and after its ``patience`` the arm goes on, saying so, finishes and keeps
    its margin from the hand. The same hand resting on the path is waited for in
    temporal mode: the arm never says it goes on, nor finishes; in hybrid mode it may
    pass along a deformation whose rest keeps two margins from the hand (the UR5 does),
    and keeps its margin."""
    from armadapt.bench.obstacles import taught_motion

    robot = panda if arm == "panda" else aa.Robot.load(arm)
    promp = (aa.ProMP.load("scenes/pick_place/F_to_E.promp.json") if arm == "panda"
             else taught_motion(robot, np.random.default_rng(5)))
    mesh = robot.with_collision("mesh")
    path = promp.mean(np.linspace(0.0, 1.0, 50))
    for off in np.arange(0.3, 0.8, 0.05):  # far enough beside the whole arm's path (mesh)
        on_path, beside = _beside_the_path(robot, promp, 0.5, off)
        if min(mesh.clearance(q, [beside], 0.0).min for q in path) > 0.25:
            break
    for rest, comes in ((beside, False), (on_path, True)):
        person, t0 = _person_between(on_path, beside)
        adapter = aa.Adapter(robot, promp, person, mode, deformer_options={"clock": "modelled"}, repeat=False)
        rng = np.random.default_rng(1)
        words, waited, closest = [], False, np.inf
        for k in range(1200):
            cmd = adapter.step(t0 + (k + 1) * 0.01, rest + rng.normal(0.0, 0.002, 3))
            words.append(cmd.status.word)
            waited |= Reason.WAITED in cmd.status.reasons
            if k % 5 == 0:
                closest = min(closest, mesh.clearance(cmd.q, [rest], 0.0).min)
            if adapter.completed:
                break
        adapter.close()
        assert Word.STOPPED in words or Word.HARD_STOP in words, (rest, words[::20])
        assert closest > adapter.margin, closest
        if comes and mode == "temporal":  # its path cannot leave the hand
            assert not waited and adapter.completed == 0, words[::20]
        elif not comes:
            assert waited and adapter.completed == 1, words[::20]


def test_a_stop_comes_to_rest_instead_of_creeping(panda):
    """The standoff's Panda, the hand resting 0.4 m beside the path: a hard stop once
    left the arm creeping at 1.2 % of its rate for 2 s (each replan put the stop phase at
    the hand-over's, a little ahead, and the profile held the rate it had), saying
    "hard_stop", and its patience began only after that. Nearly at rest, it comes to
    rest: no 0.3 s of slowing or stopping hard between rest and 5 % of the rate."""
    from armadapt.adapter import MOVE_FRACTION, STOP_FRACTION

    promp = aa.ProMP.load("scenes/pick_place/F_to_E.promp.json")
    on_path, beside = _beside_the_path(panda, promp, 0.5, 0.4)
    person, t0 = _person_between(on_path, beside)
    adapter = aa.Adapter(panda, promp, person, "temporal", repeat=False)
    nominal = 1.0 / promp.duration
    rng, creeping, longest, stopped = np.random.default_rng(1), 0, 0, False
    for k in range(800):
        cmd = adapter.step(t0 + (k + 1) * 0.01, beside + rng.normal(0.0, 0.002, 3))
        braking = cmd.status.word in (Word.HARD_STOP, Word.SLOWING)
        creeping = creeping + 1 if braking and STOP_FRACTION * nominal < adapter.rate < MOVE_FRACTION * nominal else 0
        longest = max(longest, creeping)
        stopped |= cmd.status.word is Word.STOPPED
    adapter.close()
    assert stopped and longest < 30, longest


def test_an_arm_that_went_on_stops_waiting_it_out_once_the_hand_comes_near_its_path(panda):
    """A standoff broken (the hand rested 0.4 m beside the path at 70 % of it, the arm
    went on), then the hand slides at 0.2 m/s toward the path ahead. Once it is within two
    margins of the rest of the path the standoff's answer no longer holds, and the replans'
    stops are obeyed again: "waited, going on" is never said with the hand nearer the rest
    of the path than 1.5 margins (the answer is asked again for every half margin the
    person moves). Asked once only, a Panda went on past a hard stop with the hand 0.13 m
    from its path, saying "waited", and stopped only for the monitor, 0.16 of phase later."""
    promp = aa.ProMP.load("scenes/pick_place/F_to_E.promp.json")
    on_path, hand = _beside_the_path(panda, promp, 0.7, 0.4)
    person, t0 = _person_between(on_path, hand)
    adapter = aa.Adapter(panda, promp, person, "temporal", repeat=False)
    rng, target, near_and_waited, went_on = np.random.default_rng(1), None, [], False
    for k in range(700):
        cmd = adapter.step(t0 + (k + 1) * 0.01, hand + rng.normal(0.0, 0.002, 3))
        waited = Reason.WAITED in cmd.status.reasons
        if target is None and waited:  # gone on: slide toward the path ahead
            went_on = True
            target = panda.tool_position(promp.trajectory(adapter.weights, [min(cmd.phase + 0.15, 1.0)])[0])
        rest = promp.trajectory(adapter.weights, np.linspace(cmd.phase, 1.0, 16))
        near = panda.capsule_clearance.separation(rest, hand[None], np.zeros(1))
        if waited and near < 1.5 * adapter.margin:
            near_and_waited.append(round(near, 3))
        if target is not None:
            gap = target - hand
            hand = hand + gap * min(0.2 * 0.01 / max(np.linalg.norm(gap), 1e-9), 1.0)
    adapter.close()
    assert went_on and not near_and_waited, near_and_waited
