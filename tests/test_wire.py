"""What crosses between the control loop and its replanning worker: flat encodings of
requests and results, the shared-memory mailbox, the marker sample ring, and the
predictor that learns in the worker."""

import multiprocessing as mp

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.adapt.temporal import Acceleration, Deceleration, RateSchedule
from armadapt.errors import ArmadaptError
from armadapt.human.forecast import ForecastState
from armadapt.mailbox import Mailbox, SampleRing
from armadapt.replan import ReplanRequest, ReplanResult
from armadapt.scene import Scene
from armadapt.sim.human import SimulatedHuman
from armadapt.sim.runner import human_params
from armadapt.wire import (
    DEFORMER_STATUSES,
    SCHEDULE_STATUSES,
    decode_reply,
    decode_request,
    encode_error,
    encode_request,
    encode_result,
)
from armadapt.worker import Failure

finite = st.floats(-1e3, 1e3, allow_nan=False)


def _forecast(rng, k, resting):
    a = rng.normal(size=(k, 3, 3))
    return ForecastState(float(rng.random()), rng.normal(size=3), rng.normal(size=3), 0.1, rng.normal(size=(k, 3)),
                         a, rng.random(k), np.cumsum(rng.random((k, k)), axis=1), rng.random(k),
                         None if resting is None or k == 0 else resting % k, 0.3, 2.0, 1.0, 0.35, 0.3, 0.02, 5)


@settings(max_examples=60, deadline=None)
@given(k=st.integers(0, 7), seed=st.integers(0, 10_000), resting=st.one_of(st.none(), st.integers(0, 6)),
       has_forecast=st.booleans(), phase=finite, rate=finite)
def test_a_request_comes_out_as_it_went_in(k, seed, resting, has_forecast, phase, rate):
    rng = np.random.default_rng(seed)
    req = ReplanRequest(7, 2, 1, phase, rate, 12.5, 0.25, rng.normal(size=70), rng.normal(size=7),
                        _forecast(rng, k, resting) if has_forecast else None, 1.0, 0.05, 50)
    out = decode_request(encode_request(req))
    for name in ("id", "epoch", "motion", "phase", "rate", "time", "nominal", "horizon", "forecast_dt", "n_particles"):
        assert getattr(out, name) == getattr(req, name)
        assert type(getattr(out, name)) is type(getattr(req, name))
    np.testing.assert_array_equal(out.weights, req.weights)
    np.testing.assert_array_equal(out.goal, req.goal)
    # writable like the control process's arrays: a read-only one is another type to the
    # compiled kernels, which the worker would compile again during its first replans
    assert out.weights.flags.writeable and out.goal.flags.writeable
    if not has_forecast:
        assert out.forecast is None
        return
    for name, value in vars(req.forecast).items():
        got = getattr(out.forecast, name)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(got, value)
            assert got.shape == value.shape and got.flags.writeable
        else:
            assert got == value


def _schedule(kind, status, z_stop, table, blocked=False):
    profile = {None: None, "decel": Deceleration(0.2, 0.6, 0.3, 25.0, 0.4, 0.1, 0.01),
               "accel": Acceleration(1.5, 0.01, 0.3, 1.2, 0.1)}[kind]
    tab = (np.linspace(0.2, 1.0, 256), np.linspace(0.0, 0.3, 256)) if table else None
    return RateSchedule(profile, tab, 0.12, 0.3, status, z_stop, blocked)


@settings(max_examples=60, deadline=None)
@given(kind=st.sampled_from([None, "decel", "accel"]), status=st.sampled_from(SCHEDULE_STATUSES),
       z_stop=st.one_of(st.none(), st.floats(0, 1)), table=st.booleans(), with_schedule=st.booleans(),
       deformer=st.sampled_from((None,) + DEFORMER_STATUSES), weights=st.booleans(), blocked=st.booleans(),
       taught=st.booleans())
def test_a_result_comes_out_as_it_went_in(kind, status, z_stop, table, with_schedule, deformer, weights, blocked,
                                          taught):
    schedule = _schedule(kind, status, z_stop, table, blocked) if with_schedule else None
    res = ReplanResult(11, 2, np.arange(70.0) if weights else None, deformer, 0.07, schedule, None, 0.004, taught)
    kind_out, out = decode_reply(encode_result(res))
    assert kind_out == "result"
    assert (out.request_id, out.motion, out.status, out.min_clearance, out.seconds, out.taught) == (
        11, 2, deformer, 0.07, 0.004, taught)
    assert (out.weights is None) == (not weights)
    if weights:
        np.testing.assert_array_equal(out.weights, res.weights)
    if schedule is None:
        assert out.schedule is None
        return
    s = out.schedule
    assert (s.rate, s.max_rate, s.status, s.z_stop, s.blocked) == (schedule.rate, schedule.max_rate, status, z_stop,
                                                                   blocked)
    assert s.profile == schedule.profile
    for phase in np.linspace(0.0, 1.0, 11):  # and it hands out the same rates
        assert s.rate_at(phase, 2.0) == schedule.rate_at(phase, 2.0)


def test_an_unknown_status_is_refused_not_garbled():
    res = ReplanResult(1, 0, None, "sideways", 0.0, None, None, 0.0)
    with pytest.raises(ArmadaptError, match="sideways"):
        encode_result(res)


def test_an_error_travels_with_its_message():
    kind, failure = decode_reply(encode_error(Failure(4, "RuntimeError: boom")))
    assert kind == "error" and failure == Failure(4, "RuntimeError: boom")


def test_the_mailbox_hands_out_the_newest_message_once():
    box = Mailbox.create(1024)
    reader = Mailbox.attach(box.name)
    try:
        assert reader.get() is None
        box.put(b"first")
        box.put(b"second")  # unread: replaced
        assert reader.get() == b"second"
        assert reader.get() is None  # once
        box.put(b"")
        assert reader.get() == b""
        with pytest.raises(ArmadaptError, match="does not fit"):
            box.put(bytes(2000))
    finally:
        reader.close()
        box.close()
        box.close()  # idempotent


def test_a_torn_message_is_not_read():
    box = Mailbox.create(64)
    reader = Mailbox.attach(box.name)
    try:
        box.put(b"hello world")
        box._buf[24] ^= 0xFF  # as if the writer were half-way through the next message
        assert reader.get() is None
        box.put(b"whole again")
        assert reader.get() == b"whole again"
    finally:
        reader.close()
        box.close()



def test_a_reader_between_any_two_of_the_writers_stores_sees_nothing_or_the_whole(monkeypatch):
    """The sequence number is published last, in a store of its own: a reader that looks
    after each of the writer's stores gets nothing or the whole message, never a length
    and checksum of the block before (the first message's even number beside the empty
    block's zero length and zero CRC once came out as an empty message)."""
    import struct

    from armadapt import mailbox

    box = Mailbox.create(64)
    reader = Mailbox.attach(box.name)
    seen = []
    pack_into = struct.pack_into

    def looking(fmt, buf, offset, *values):
        pack_into(fmt, buf, offset, *values)
        seen.append(reader.get())

    monkeypatch.setattr(mailbox.struct, "pack_into", looking)
    try:
        for message in (b"first", b"second message"):
            seen.clear()
            box.put(message)
            assert [m for m in seen if m is not None] == [message]
    finally:
        reader.close()
        box.close()

def _write_samples(name, n):
    ring = SampleRing.attach(name)
    for k in range(n):
        ring.append(float(k), (k, -k, 0.5 * k))
    ring.close()


def test_samples_cross_to_another_process_in_order():
    ring = SampleRing.create(64)
    try:
        proc = mp.get_context("spawn").Process(target=_write_samples, args=(ring.name, 50))
        proc.start()
        proc.join(60)
        rows, lost = ring.take()  # the reader side here, the writer there
        assert lost == 0
        np.testing.assert_array_equal(rows[:, 0], np.arange(50.0))
        np.testing.assert_array_equal(rows[:, 1:4], np.column_stack([np.arange(50.0), -np.arange(50.0),
                                                                     0.5 * np.arange(50.0)]))
        assert np.isposinf(rows[:, 4:]).all()  # no elbow or shoulder given
    finally:
        ring.close()


def test_a_reader_that_fell_a_lap_behind_knows_what_it_lost():
    ring = SampleRing.create(16)
    reader = SampleRing.attach(ring.name)
    try:
        for k in range(40):
            ring.append(float(k), (np.nan, np.nan, np.nan) if k == 39 else (k, 0, 0))
        rows, lost = reader.take()
        assert lost == 24 and len(rows) == 16
        np.testing.assert_array_equal(rows[:, 0], np.arange(24.0, 40.0))
        assert np.isnan(rows[-1, 1:4]).all()  # a lost marker travels as NaN
        ring.append(40.0, (1, 2, 3), elbow=(4, 5, 6), shoulder=(np.nan, np.nan, np.nan))
        rows, lost = reader.take()
        assert lost == 0 and rows[0, :7].tolist() == [40.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        assert np.isnan(rows[0, 7:]).all()  # a lost shoulder marker
    finally:
        reader.close()
        ring.close()


def test_a_threaded_adapter_learns_in_its_worker_what_an_inline_one_learns(panda):
    """The worker's copy of the predictor sees every marker sample; on close the caller's
    predictor holds what it learned: the same as an inline adapter's."""
    scene = Scene.load("pick_place")
    motions = scene.load_motions()
    person = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=3)
    hands = [person.observe((k + 1) * 0.01) for k in range(1200)]
    learned = {}
    for threaded in (False, True):
        predictor = aa.HumanPredictor()
        with aa.Adapter(panda, motions, predictor, "temporal", threaded=threaded) as adapter:
            for k, hand in enumerate(hands):
                adapter.step((k + 1) * 0.01, hand)
        learned[threaded] = predictor
    inline, threaded = learned[False], learned[True]
    assert len(inline.goals) >= 2  # it learned something
    assert threaded.n_observations == inline.n_observations == len(hands)
    np.testing.assert_allclose(threaded.goals, inline.goals, atol=1e-12)
    np.testing.assert_allclose(threaded.filter.position, inline.filter.position, atol=1e-12)
    assert threaded.history == inline.history

