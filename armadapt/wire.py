"""Flat encodings of replan requests and results for the shared-memory mailboxes.

Pickle spends most of its time, in a control loop whose caches are cold, resolving
classes and rebuilding small numpy arrays one by one (~0.1 ms a message on a busy
2-core machine). A :class:`~armadapt.replan.ReplanRequest` and a
:class:`~armadapt.replan.ReplanResult` are only numbers, so they travel as one float64
array each: a tag, then their fields in a fixed order, every array preceded by its
length. Decoding copies the received bytes once and slices its arrays out of that
copy (writable: numba treats read-only arrays as another type) in a few microseconds.
Strings come from small fixed vocabularies and travel as their index; None as NaN or
as a length of -1.

A result's forecast does not travel here (the worker publishes it separately, see
:meth:`~armadapt.worker.ProcessWorker.latest_prediction`); errors travel pickled,
behind their own tag (they are rare and carry text).
"""

from __future__ import annotations

import math
import pickle
from array import array

import numpy as np

from .adapt.temporal import Acceleration, Deceleration, RateSchedule
from .errors import ArmadaptError
from .human.arm import ArmModel
from .human.forecast import ForecastState
from .replan import ReplanRequest, ReplanResult

REQUEST, RESULT, ERROR = 1.0, 2.0, 3.0
DEFORMER_STATUSES = ("clear", "deformed", "budget", "infeasible")
SCHEDULE_STATUSES = ("cruise", "escaping", "slowing", "stopped", "resuming", "hard_stop")
_DECELERATION = ("z0", "z_stop", "r0", "gamma", "m", "eps_start", "eps_stop")
_ACCELERATION = ("t0", "r0", "r_max", "m_t", "eps_start")
_ARM = tuple(ArmModel.__dataclass_fields__)


class _Writer:
    """Collects numbers and arrays into one float64 array (as one list of Python floats,
    packed once: no numpy call per field)."""

    def __init__(self, tag: float):
        self.values: list[float] = [tag]

    def num(self, *values: float) -> None:
        self.values.extend(values)

    def arr(self, a) -> None:
        """An array (flattened) after its length; None as length -1."""
        if a is None:
            self.values.append(-1.0)
            return
        flat = np.asarray(a, dtype=float).ravel().tolist()
        self.values.append(float(len(flat)))
        self.values.extend(flat)

    def bytes(self) -> bytes:
        return array("d", self.values).tobytes()


class _Reader:
    """Reads back what :class:`_Writer` wrote, as views of one writable copy: the
    compiled kernels see the same array types as in the control process (a read-only
    array is another type to numba, which would compile it again in the worker, during
    its first real replans)."""

    def __init__(self, payload, tag: float):
        self.data = np.frombuffer(payload, dtype=np.float64).copy()
        if not len(self.data) or self.data.item(0) != tag:
            raise ArmadaptError(f"a mailbox message is not what was expected (tag {tag})")
        self.at = 1

    def num(self) -> float:
        value = self.data.item(self.at)  # a Python float
        self.at += 1
        return value

    def nums(self, count: int) -> list[float]:
        """The next ``count`` numbers as Python floats, in one conversion (the arrays in
        between are not converted: a result's rate table is 512 numbers)."""
        values = self.data[self.at:self.at + count].tolist()
        if len(values) != count:
            raise ArmadaptError("a mailbox message ended early")
        self.at += count
        return values

    def int(self) -> int:
        return int(self.num())

    def arr(self, shape=None):
        n = self.int()
        if n < 0:
            return None
        out = self.data[self.at:self.at + n]
        self.at += n
        return out if shape is None else out.reshape(shape)


def _optional(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _back(value: float) -> float | None:
    return None if math.isnan(value) else value


def _code(word: str | None, vocabulary: tuple[str, ...]) -> float:
    if word is None:
        return -1.0
    try:
        return float(vocabulary.index(word))
    except ValueError:
        raise ArmadaptError(f"status {word!r} has no wire code (known: {vocabulary})") from None


def _word(code: float, vocabulary: tuple[str, ...]) -> str | None:
    return None if code < 0 else vocabulary[int(code)]


# ---------------------------------------------------------------- requests
def encode_request(req: ReplanRequest) -> bytes:
    w = _Writer(REQUEST)
    w.num(req.id, req.epoch, req.motion, req.phase, req.rate, req.time, req.nominal, req.horizon, req.forecast_dt,
          req.n_particles, req.observed)
    w.arr(req.weights)
    w.arr(req.goal)
    f = req.forecast
    w.num(-1.0 if f is None else 1.0)
    if f is None:  # the worker makes it from its own predictor
        return w.bytes()
    w.num(f.t0, f.radius, -1.0 if f.resting is None else f.resting, f.elapsed, f.omega, f.accel_std, f.dwell_sigma,
          f.velocity_spread, f.arrive_radius, f.substeps)
    for a in (f.p0, f.v0, f.goals, f.chol, f.dwell, f.next_cdf, f.belief):
        w.arr(a)
    if f.arm is None or f.shoulder is None:
        w.num(-1.0)
        return w.bytes()
    w.num(1.0, f.swivel, f.elbow_error, *(float(getattr(f.arm, name)) for name in _ARM))
    w.arr(f.shoulder)
    return w.bytes()


def decode_request(payload) -> ReplanRequest:
    r = _Reader(payload, REQUEST)
    head = r.nums(11)
    weights, goal = r.arr(), r.arr()
    state = None if r.num() < 0 else _forecast_state(r)
    return ReplanRequest(int(head[0]), int(head[1]), int(head[2]), head[3], head[4], head[5], head[6], weights, goal,
                         state, head[7], head[8], int(head[9]), int(head[10]))


def _forecast_state(r: _Reader) -> ForecastState:
    t0, radius, resting, elapsed, omega, accel_std, dwell_sigma, spread, arrive, substeps = r.nums(10)
    p0, v0 = r.arr(), r.arr()
    goals = r.arr((-1, 3))
    k = len(goals)
    chol, dwell, next_cdf, belief = r.arr((k, 3, 3)), r.arr(), r.arr((k, k)), r.arr()
    arm, shoulder, swivel, elbow_error = None, None, 0.0, 0.0
    if r.num() > 0:
        swivel, elbow_error = r.num(), r.num()
        values = {name: r.num() for name in _ARM}
        values.update(n_forearm=int(values["n_forearm"]), n_upper=int(values["n_upper"]))
        arm, shoulder = ArmModel(**values), r.arr()
    return ForecastState(t0, p0, v0, radius, goals, chol, dwell, next_cdf, belief,
                         None if resting < 0 else int(resting), elapsed, omega, accel_std, dwell_sigma, spread,
                         arrive, int(substeps), arm, shoulder, swivel, elbow_error)


# ----------------------------------------------------------------- results
def encode_result(res: ReplanResult) -> bytes:
    """The result without its forecast (see the module docstring)."""
    w = _Writer(RESULT)
    w.num(res.request_id, res.motion, _code(res.status, DEFORMER_STATUSES), _optional(res.min_clearance), res.seconds,
          float(res.taught))
    w.arr(res.weights)
    s = res.schedule
    if s is None:
        w.num(-1.0)
        return w.bytes()
    kind = 0.0 if s.profile is None else (1.0 if type(s.profile) is Deceleration else 2.0)
    w.num(kind, s.rate, s.max_rate, _code(s.status, SCHEDULE_STATUSES), _optional(s.z_stop), float(s.blocked))
    if kind == 1.0:
        w.num(*(getattr(s.profile, name) for name in _DECELERATION))
    elif kind == 2.0:
        w.num(*(getattr(s.profile, name) for name in _ACCELERATION))
    w.arr(None if s.table is None else s.table[0])
    w.arr(None if s.table is None else s.table[1])
    return w.bytes()


def decode_result(payload) -> ReplanResult:
    r = _Reader(payload, RESULT)
    request_id, motion, status, clearance, seconds, taught = r.nums(6)
    weights = r.arr()
    kind = r.num()
    schedule = None
    if kind >= 0:
        rate, max_rate, word, z_stop, blocked = r.nums(5)
        profile = None
        if kind == 1.0:
            profile = Deceleration(*r.nums(len(_DECELERATION)))
        elif kind == 2.0:
            profile = Acceleration(*r.nums(len(_ACCELERATION)))
        zs, rs = r.arr(), r.arr()
        schedule = RateSchedule(profile, None if zs is None else (zs, rs), rate, max_rate,
                                _word(word, SCHEDULE_STATUSES), _back(z_stop), blocked > 0.0)
    return ReplanResult(int(request_id), int(motion), weights, _word(status, DEFORMER_STATUSES), clearance, schedule,
                        None, seconds, taught > 0.0)


# ------------------------------------------------------------------ errors
def encode_error(failure) -> bytes:
    return np.array([ERROR]).tobytes() + pickle.dumps(failure, protocol=pickle.HIGHEST_PROTOCOL)


def decode_reply(payload):
    """``("result", ReplanResult)`` or ``("error", Failure)``."""
    tag = float(np.frombuffer(payload, dtype=np.float64, count=1)[0])
    if tag == ERROR:
        return "error", pickle.loads(payload[8:])
    return "result", decode_result(payload)
