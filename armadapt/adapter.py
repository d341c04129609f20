"""The online loop: what a robot control script calls every cycle.

``Adapter(robot, promp, predictor, mode)`` executes one ProMP, or a sequence of them
with dwell times in between (each next motion is conditioned on where the last one
ended, so there are no gaps or jumps), and adapts it to the person:

- ``"none"``: plain ProMP execution at the nominal rate (the paper's mode N);
- ``"spatial"``: deforms the motion (:class:`~armadapt.adapt.spatial.SpatialDeformer`,
  mode D); if no safe plan is found in time it keeps the best one found and says so;
  every deformed motion still ends where it was taught to (the end of its weights when
  it began: ``adapter.goal``), within the demonstrated spread, unless
  ``deformer_options={"goal_tolerance": None}`` frees the end as in the paper;
- ``"temporal"``: slows and stops along the unchanged path
  (:class:`~armadapt.adapt.temporal.TemporalScaler`, mode T);
- ``"hybrid"``: deforms first; where the deformer finds no safe plan in time, or the
  path ahead is not clear, slows or stops along the current plan; resumes when clear.

``obstacles`` (:class:`~armadapt.Obstacle`: boxes, spheres, cylinders, planes) are the
cell's static shapes: deformations keep every link ``obstacle_margin`` (m) from them and
temporal scaling stops before the plan would come closer.

Real-time structure. ``step(t, hand)`` does only microseconds of work: it feeds a new
marker sample to the predictor, advances the phase, evaluates the plan and passes it
through the jerk-limited output (:class:`~armadapt.output.JerkLimitedOutput`, Ruckig).
Every ``replan_period`` it hands the replanning off (:mod:`armadapt.replan`): a request
for the hand-over one period later (the phase the arm will have then, the plan being
executed, a snapshot of the predictor), whose answer takes over exactly at that
hand-over (a pipeline one period deep). With ``threaded=True`` the replanner runs in a
watched worker process (:mod:`armadapt.worker`): step never waits for it and never
competes with it for the GIL; a worker that fails, dies or answers late is reported in
the status and the arm comes to rest within its limits (``block_on_handover=True``
waits at each hand-over, at most ``handover_timeout`` s, for deterministic replays).
With ``threaded=False`` the replan runs inside the step (simulation and tests).
``worker_cpus`` (Linux) runs the worker on those CPUs only; with the control thread
pinned to another (:func:`armadapt.worker.pin_to_cpus`) the replans neither preempt it
nor evict its caches.

The phase follows the wanted rate under the joint acceleration and jerk limits the path
implies (a one-joint Ruckig in phase), so stops, hard stops and resumptions are within
the limits too; the arm's commands then are too, at any control rate from 100 Hz to
1 kHz (every command is checked before it leaves; ``Reason.LIMITED`` says it was
corrected). ``hand=None`` means no new marker sample this cycle (a 1 kHz loop fed by a
100 Hz motion capture); NaN means the marker is lost.

A slowed-down arm that has stood ``patience`` s for a hand that does not come (the
person waiting for the robot, as the paper's subjects did) goes on under the
speed-and-separation monitor until the hand moves again. In every mode but ``"none"``
a speed-and-separation monitor (:class:`~armadapt.adapt.ssm.SpeedSeparationMonitor`)
caps the speed as a last resort, and a hand that has not been seen for
``lost_timeout`` s makes the arm come to rest.
"""

from __future__ import annotations

import logging
import math
import time as _time
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numba
import numpy as np
import ruckig

from . import checks
from .adapt.path import span
from .adapt.ssm import MinHold, SpeedSeparationMonitor
from .basis import joint_state_at, positions_at
from .clearance import _first_nearer
from .errors import ArmadaptError, InputError
from .human.kalman import HandFilter
from .obstacle import ObstacleSet
from .output import JerkLimitedOutput, kernel_vector
from .promp import ProMP
from .replan import Replanner, ReplanRequest, ReplanResult
from .status import Reason, Status, Word
from .wire import decode_reply, encode_result
from .worker import Failure, InlineWorker, ProcessWorker, checked_cpus

if TYPE_CHECKING:
    from .adapt.temporal import RateSchedule
    from .prediction import Prediction

log = logging.getLogger(__name__)

MODES = ("none", "spatial", "temporal", "hybrid")
_NO_SAFE_DEFORMATION = ("budget", "infeasible")  # the deformer's outcomes that found no safe plan
STOP_FRACTION = 2e-3  # of the nominal rate: below this the arm counts as stopped
MOVE_FRACTION = 5e-2  # of the nominal rate: above this a stopped arm counts as moving again
SLOW_FRACTION = 0.98  # of the nominal rate: below this (and not speeding up) the arm is slowing
# ... and slowing until back above this: a UR5 whose velocity cap hovered at 0.975-0.98 of
# its nominal rate (a plan deformed around a parked hand) said "slowing" and "deformed"
# in turn, five changes in 0.2 s
SLOWED_FRACTION = 0.99
SSM_RESUME = 0.02  # m beyond the margin the person must be before an arm at rest moves again
SSM_HOLD = 0.2  # s: the speed-and-separation cap is the lowest of this long (it follows a marker's noise)
SSM_AHEAD = 8  # phases of the plan the monitor checks over the braking distance ahead
CLOCK_JITTER = 0.05  # of the shortest step: a step this far off its whole multiples is a jittering clock
# s: "no safe deformation" is said for this long after the last replan that found none. A
# UR5 at rest beside a parked hand got "infeasible" and "deformed" in turn from replans
# 50-150 ms apart, and its printed status changed 33 times in 6 s (now 11)
NO_SAFE_HOLD = 0.5
CLOCK_EPS = 1e-9  # s: a hand-over due at a sum of periods is due at the cycle that rounds just below it
HEADROOM = 0.9  # share of the joint limits the phase may use (the joint filter keeps the rest)
# share of the jerk limits the phase's own jerk ``q' r''`` may use when it speeds up:
# the rest of the target's jerk (``q''' r^3 + 3 q'' r r'``) is not bounded by it, and the
# output follows the target exactly only while that keeps the limits
# (output.JerkLimitedOutput._follow). With a hand parked on the path of a UR5, an xArm 7,
# an SO-101 and a Kinova, resuming with 0.9 of the jerk limit left the command 0.03-0.31 rad
# behind the plan in spatial mode; with 0.3, at most 0.09 rad. Braking keeps ``HEADROOM``
# (and the stop decisions its braking distance)
PHASE_JERK = 0.3
# s, samples: the phase rate is capped by what the plan allows over this much of the time
# ahead (its velocity ``|q'| r <= v`` and its curvature ``|q''| r^2 <= a``), so the phase
# slows before a stretch of the plan too tight for the current rate instead of in it. A
# plan made while the arm was slowed allows more curvature than the nominal rate does:
# resuming into one, the target asked a UR10 and a Panda for 0.98-0.99 of an
# acceleration limit (beyond the output's FOLLOW_BAND), and the command fell 0.37-0.63 rad
# behind the plan; with the cap, 0.009 and 0.000 rad
LOOKAHEAD, LOOKAHEAD_SAMPLES = 0.3, 6
# of the phase's acceleration share the plan's curvature may take at the capped rate: the
# rest is for the phase's own ``q' r'``. Over seven arms and two modes with a hand parked
# on the path, the largest lag behind the plan (each time the UR5 in spatial mode, whose
# low jerk limit the target's own jerk uses up) was 0.104 rad with all of it, 0.048 rad
# with 0.95 and 0.025 rad with 0.9; but at 0.9 one of the eight simulated hybrid studies
# spent 2.2 s in the margin instead of 0.3 s (runs are chaotic: the cap changes when the
# arm is where), over all eight 4.3 s against 2.1 s at 0.95 (2.4 s before the cap and
# the output's bounds that the target leaves)
CURVATURE_SHARE = 0.95
REST_CHECK_ROUNDING = 1e-9  # m: the separation's rounding, kept out of the resume check's reuse
_CLOSED = "the adapter is closed: it no longer adapts to the person (make a new one)"
_END = np.ones(1)  # the phase at a motion's end, as the plan's positions are asked for it
_SCHEDULE_WORDS = {"cruise": Word.EXECUTING, "escaping": Word.EXECUTING, "slowing": Word.SLOWING,
                   "stopped": Word.STOPPED, "resuming": Word.RESUMING, "hard_stop": Word.HARD_STOP}
_WAITING_WORDS = (Word.STOPPED, Word.SLOWING, Word.HARD_STOP)  # what a standoff's patience overrides


@dataclass(frozen=True)
class Command:
    """Joint position (rad), velocity (rad/s) and acceleration (rad/s^2) for time t.

    ``phase`` of the running motion ``motion`` (index into the sequence), its phase
    ``rate`` (1/s), and ``status`` (:class:`~armadapt.status.Status`: a ``str`` like
    ``"stopped; hand lost"`` with ``.word`` and ``.reasons``).
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    phase: float
    status: Status
    motion: int = 0
    rate: float = 0.0

    def to_joint_state(self, joint_names, stamp: float = 0.0, frame_id: str = ""):
        """This command as a ``sensor_msgs/msg/JointState`` message (rosbags; the fields
        of rclpy's): ``joint_names`` a Robot or the controller's names in the robot's
        joint order, ``stamp`` in seconds. See :func:`armadapt.ros.joint_state`."""
        from .ros import joint_state

        return joint_state(self, joint_names, stamp, frame_id)


@dataclass(frozen=True)
class Arrival:
    """A finished motion: which one, when (s), and how far it ended from where it was
    taught to end: largest joint error (rad) and tool position error (m)."""

    motion: int
    time: float
    joint_error: float
    tool_error: float


def _marker(value, name: str) -> np.ndarray:
    # a copy: a read-only or strided marker array would be another type to the kernels
    arr = np.array(value, dtype=float)
    if arr.shape != (3,):
        raise InputError(f"{name} must have shape (3,) or be None, got {arr.shape}")
    return arr


RATE_HEADROOM = 0.9  # of the joint limits a motion's taught mean may use at its nominal rate


def feasible_rate(robot, promp, samples: int = 400) -> float:
    """The motion's nominal phase rate (1/s): ``1 / duration``, or lower where the taught
    mean would need more than ``RATE_HEADROOM`` of a joint's velocity limit
    (``|dq/dz| r``) or acceleration limit (``|d2q/dz2| r^2``) at that rate."""
    z = np.linspace(0.0, 1.0, samples)
    speed = np.abs(promp.mean_velocity(z)).max(axis=0)  # rad per unit phase
    bend = np.abs(promp.mean_acceleration(z)).max(axis=0)
    with np.errstate(divide="ignore"):
        by_velocity = np.min(RATE_HEADROOM * robot.velocity_limit / speed)
        by_acceleration = np.sqrt(np.min(RATE_HEADROOM * robot.acceleration_limit / bend))
    return float(min(1.0 / promp.duration, by_velocity, by_acceleration))


WHO = "Adapter"  # the owner named in its parameter errors
LIMIT_SLACK = 0.01  # rad or m a taught mean may pass a position limit by (the output clamps it)


def _check_within_limits(robot, promp, k: int, samples: int = 400) -> None:
    """Refuse a motion whose taught mean leaves the robot's position limits by more than
    ``LIMIT_SLACK`` anywhere on ``samples`` phases (the arm could not follow it)."""
    z = np.linspace(0.0, 1.0, samples)
    q = promp.mean(z)
    over = np.maximum(robot.lower - q, q - robot.upper)  # > 0: outside
    worst = np.unravel_index(np.argmax(over), over.shape)
    if over[worst] > LIMIT_SLACK:
        i, j = int(worst[0]), int(worst[1])
        raise InputError(f"motion {k}: its taught mean leaves the position limits of joint "
                         f"{robot.joint_names[j]} at phase {z[i]:.3f} ({q[i, j]:.4g} outside "
                         f"[{robot.lower[j]:.4g}, {robot.upper[j]:.4g}])")


class Adapter:
    """See the module docstring."""

    def __init__(self, robot, promp, predictor, mode: str = "spatial", *, dwell=0.0, margin: float = 0.10,
                 replan_period: float = 0.05, horizon: float = 1.0, forecast_dt: float = 0.05,
                 n_particles: int = 50, deformer_options: dict | None = None, scaler_options: dict | None = None,
                 ssm: SpeedSeparationMonitor | None = SpeedSeparationMonitor(), threaded: bool = False,
                 block_on_handover: bool = False, lost_timeout: float = 0.3, repeat: bool = True,
                 patience: float = 2.0, prediction_seed: int = 0, late_after: float | None = None,
                 handover_timeout: float = 1.0, obstacles=(), obstacle_margin: float = 0.02,
                 worker_cpus=None):
        if mode not in MODES:
            raise InputError(f"mode must be one of {MODES}, got {mode!r}")
        motions = [promp] if isinstance(promp, ProMP) else list(promp)
        if not motions or not all(isinstance(p, ProMP) for p in motions):
            raise InputError("promp must be a ProMP or a non-empty sequence of ProMPs")
        for p in motions:
            if tuple(p.joint_names) != tuple(robot.joint_names):
                raise InputError(f"the ProMP's joints {list(p.joint_names)} are not the robot's "
                                 f"{list(robot.joint_names)}")
        for k, p in enumerate(motions):
            _check_within_limits(robot, p, k)
        dwells = [dwell] * len(motions) if np.ndim(dwell) == 0 else list(dwell)
        if len(dwells) != len(motions):
            raise InputError(f"dwell must be a number >= 0 or one per motion ({len(motions)}), got {dwell!r}")
        self.dwells = [checks.duration(d, "dwell", owner=WHO) for d in dwells]
        self.robot, self.predictor, self.mode = robot, predictor, mode
        self.motions, self.repeat = motions, bool(repeat)
        self._rates = [feasible_rate(robot, p) for p in motions]  # nominal phase rates (1/s)
        for k, (p, rate) in enumerate(zip(motions, self._rates, strict=True)):
            if rate < 1.0 / p.duration:
                log.warning("motion %d was taught in %.2f s, faster than %s's joint limits allow: it runs in %.2f s",
                            k, p.duration, robot.name, 1.0 / rate)
        self.margin = checks.distance(margin, "margin", owner=WHO)
        self.replan_period = checks.number(replan_period, "replan_period", low=0.0, low_open=True, high=60.0,
                                           owner=WHO)
        self.horizon = checks.number(horizon, "horizon", low=0.0, low_open=True, high=60.0, owner=WHO)
        self.forecast_dt = checks.number(forecast_dt, "forecast_dt", low=0.0, low_open=True, high=self.horizon,
                                         owner=WHO)
        self.n_particles = checks.integer(n_particles, "n_particles", low=1, high=100_000, owner=WHO)
        self.ssm = ssm if mode != "none" else None
        self.lost_timeout = checks.duration(lost_timeout, "lost_timeout", owner=WHO)
        self.patience = checks.duration(patience, "patience", owner=WHO)
        self.late_after = 3.0 * self.replan_period if late_after is None else checks.duration(
            late_after, "late_after", positive=True, owner=WHO)
        self.handover_timeout = checks.duration(handover_timeout, "handover_timeout", positive=True, owner=WHO)
        prediction_seed = checks.integer(prediction_seed, "prediction_seed", low=0, high=2**63 - 1, owner=WHO)
        obstacle_margin = checks.distance(obstacle_margin, "obstacle_margin", owner=WHO)
        self.threaded, self.block_on_handover = bool(threaded), bool(block_on_handover)
        self.replan_times: list[float] = []
        self._last_prediction: Prediction | None = None
        self._finished: list[tuple[int, float, np.ndarray, np.ndarray]] = []  # (motion, t, end, taught end)
        self._rest_state = np.zeros((3, robot.nq))  # the finished motion's end at rest (see _finish_motion)
        self._arrivals: list[Arrival] = []
        self.completed = 0
        self._worker: ProcessWorker | InlineWorker | None = None
        self.obstacles = tuple(ObstacleSet(obstacles).obstacles)  # checked here, before a worker starts
        if mode != "none":
            args = dict(robot=robot, motions=motions, dwells=self.dwells, mode=mode, margin=self.margin,
                        deformer_options=dict(deformer_options or {}), scaler_options=dict(scaler_options or {}),
                        seed=int(prediction_seed), obstacles=self.obstacles,
                        obstacle_margin=obstacle_margin)
            if self.threaded:  # room for a result: its forecast's points, twice over, and the rest
                points = 8 * 3 * self.n_particles * max(int(round(self.horizon / self.forecast_dt)), 1)
                cpus = None if worker_cpus is None else checked_cpus(worker_cpus, "worker_cpus")
                self._worker = ProcessWorker(args, result_capacity=2 * points + (1 << 20), predictor=predictor,
                                             cpus=cpus)
            else:
                self._worker = InlineWorker(lambda: Replanner(**args))
                self._worker.replanner.warm_up()  # the first replan should not compile the kernels
        inline = self._worker.replanner if isinstance(self._worker, InlineWorker) else None
        self.deformers = inline.deformers if inline is not None else None  # the inline replanner's (None threaded)
        self.output = JerkLimitedOutput(robot, motions[0].mean([0.0])[0])
        self._v_lim = HEADROOM * np.asarray(robot.velocity_limit, dtype=float)
        self._a_lim = HEADROOM * np.asarray(robot.acceleration_limit, dtype=float)
        self._j_lim = HEADROOM * np.asarray(robot.jerk_limit, dtype=float)
        self._displacement = np.ascontiguousarray(robot.displacement_bound, dtype=float)
        self._lever = np.ascontiguousarray(self._displacement.max(axis=0))  # m per rad, any point of the arm
        self._ahead_steps = np.arange(1, SSM_AHEAD + 1) / SSM_AHEAD
        n_frames = robot.capsule_clearance.chain.n_joints
        self._ahead_scratch = (np.empty(SSM_AHEAD), np.empty((SSM_AHEAD, robot.nq)), np.empty((n_frames, 3, 3)),
                               np.empty((n_frames, 3)))  # phases, configurations, the chain's frames
        self._phase_otg = ruckig.Ruckig(1, 1e-3)  # each cycle sets its own period
        self._phase_in, self._phase_out = ruckig.InputParameter(1), ruckig.OutputParameter(1)
        self._phase_in.control_interface = ruckig.ControlInterface.Velocity
        self._phase_in.target_acceleration, self._phase_in.max_velocity = [0.0], [1e6]
        # state
        self.motion, self.phase, self.rate, self.rate_dot = 0, 0.0, 0.0, 0.0
        self.weights = motions[0].mu_w.copy()
        self.goal = motions[0].trajectory(self.weights, [1.0])[0]
        self.time: float | None = None
        self.dwell_until: float | None = None
        self.done = False
        self.last_seen = -math.inf
        self.next_replan = -math.inf
        self.plan_status = "clear"
        self._no_safe_at = -math.inf  # when a replan last found no safe deformation (s)
        self.plan_taught = True  # the plan is the taught motion (no deformation in force)
        self.schedule: RateSchedule | None = None
        self._epoch = 0
        self._asked: int | None = None
        self._ask_next = False
        self._request_id = 0
        self._fault = Reason.NONE
        self._word_state = Word.EXECUTING
        self._stopped_since: float | None = None
        self._going_on = False
        self._going_on_basis = np.zeros((0, 3))  # the person's spheres the standoff was answered for
        self._going_on_seen: tuple | None = None  # the person's spheres last compared with it
        self._now: _PlanNow | None = None
        self._closed = False
        self._person: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._rest_clearance: _RestClearance | None = None
        self._ahead: tuple | None = None  # the monitor's look-ahead (_first_unsafe_phase)
        self._shortest_step, self._clock_warned = math.inf, False  # _watch_clock
        self._ssm_hold = MinHold(SSM_HOLD)
        self._warm_up()

    def _warm_up(self) -> None:
        """Run the compiled per-cycle kernels and the result decoding once now, so that
        the first control cycles do not pay for loading them (milliseconds each)."""
        promp = self.motions[0]
        now = _plan_state(self.weights, promp.n_joints, promp.basis.centers, float(promp.basis.width), 0.5, 0.1,
                          self._v_lim, self._a_lim, self._j_lim, self._displacement)
        self.robot.capsule_clearance.approach(now[0][0], now[0][1], np.zeros((1, 3)), np.zeros(1))
        # the rest of the path against a person who stopped (the resume check; its first
        # call loaded two kernels inside a step: 11 ms)
        rest = self._plan_positions(span(0.5, 16))
        self.robot.capsule_clearance.separation(rest, np.full((1, 3), 1e3), np.full(1, 0.05))
        self._plan_nearer(0.5, 0.1, np.ascontiguousarray(rest[0]), 0.0, 1.0, np.zeros((1, 3)),
                          np.zeros(1))  # the monitor's look-ahead
        promp.pass_through(0.0, rest[-1], np.zeros(promp.n_joints))  # a motion joined to where the last ended
        checks.all_finite(self.weights)  # a plan handed over
        warm = HandFilter()  # its first sample starts it, the second runs the filter's step
        warm.update(0.0, np.zeros(3))
        warm.update(0.01, np.zeros(3))
        # the person's arm at a marker frame (compiled single-arm spheres, and the elbow's error)
        shoulder, wrist = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 0.8])
        self.predictor.arm.spheres_one(shoulder, wrist, 0.5, 0.25)
        self.predictor.arm.elbow_error(shoulder, wrist)
        if isinstance(self._worker, ProcessWorker):
            decode_reply(encode_result(ReplanResult(0, 0, self.weights, "clear", 0.0, None, None, 0.0)))

    @property
    def last_prediction(self):
        """The forecast the newest plan was made against (None before the first); with
        ``threaded=True`` it is fetched from the worker on access, off the control cycle."""
        if isinstance(self._worker, ProcessWorker):
            return self._worker.latest_prediction()
        return self._last_prediction

    # ------------------------------------------------------------ lifetime
    def __enter__(self) -> Adapter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the replanning worker (idempotent; no process or thread outlives it).
        Threaded, ``adapter.predictor`` is first brought up to date with what the worker's
        copy learned (it learns there, off the control loop). A closed adapter refuses to
        ``step`` or ``start`` (nothing would adapt its plan to the person any more)."""
        if not self._closed:
            self._closed = True
            if isinstance(self._worker, ProcessWorker):
                learned = self._worker.learned_predictor()
                if learned is not None:
                    self.predictor.update_from(learned)
            if self._worker is not None:
                self._worker.close()

    # ------------------------------------------------------------- control
    def start(self, t: float, q=None) -> None:
        """Start the first motion at time ``t``; ``q`` (default its mean start) is where
        the arm is now, at rest."""
        if self._closed:
            raise ArmadaptError(_CLOSED)
        self.time = float(t)
        self._begin(0, q)
        if q is not None:
            self.output.reset(self.robot.check_q(q, "start q"))
        else:
            self.output.reset(self.motions[0].trajectory(self.weights, [0.0])[0])
        self.next_replan = self.time

    def step(self, t: float, hand=None, *, elbow=None, shoulder=None) -> Command:
        """One control cycle at time ``t`` (s): ``hand`` (3,) is a new wrist marker sample
        (NaN: lost; None: no new sample this cycle), ``elbow`` and ``shoulder`` the same
        arm's markers of that motion-capture frame where they are tracked; returns the
        command for time ``t``.

        ``t`` is the controller's clock, the time the robot executes the command at (the
        cycle count times the period, or libfranka's summed ``period``), not the wall
        clock of the loop: the command stream keeps its limits in the times it is given,
        and a controller that differences what it receives at its own fixed period sees a
        clock's jitter as steps (a ±10 % wall-clock jitter at 1 kHz: 38 times the Panda's
        acceleration limit). Steps that are not whole multiples of the shortest one are
        logged as a warning, once."""
        if self._closed:
            raise ArmadaptError(_CLOSED)
        t = self._check_time(t)
        if hand is not None:
            self._observe(t, hand, elbow, shoulder)
        elif elbow is not None or shoulder is not None:
            raise InputError("elbow and shoulder samples come with the wrist's (one motion-capture frame); "
                             "pass hand=NaN if the wrist marker is lost")
        if self.time is None:
            self.start(t)
        if self._worker is not None:
            self._worker.poll()
        dt = t - self._t
        self.time = t
        self._watch_clock(dt)
        if self.done:
            return self._emit(dt, Word.DONE, Reason.NONE)
        if self.dwell_until is not None:
            if t < self.dwell_until:
                return self._emit(dt, Word.DWELL, Reason.NONE)
            self._next_motion()
            if self.done:
                return self._emit(dt, Word.DONE, Reason.NONE)
        ask = t >= self.next_replan - CLOCK_EPS
        if ask:
            self._take_over()
            self.next_replan = max(self.next_replan + self.replan_period, t)
            ask, self._ask_next = False, True  # spread the hand-off over two cycles: take over now, ask next
        elif self._ask_next:
            ask, self._ask_next = True, False
        desired, word, reasons = self._desired_rate()
        if ask:
            self._ask(desired, dt)  # the arm heads for this rate: the hand-over state follows from it
        self._advance(desired, dt)
        if self.phase >= 1.0:
            self._finish_motion(t)
            return self._emit(dt, Word.DWELL, reasons)
        return self._emit(dt, word, reasons)

    def _observe(self, t: float, hand, elbow, shoulder) -> None:
        """A new motion-capture frame. Threaded, only the hand filter and the arm markers
        are kept here and the learning runs in the worker (its copy of the predictor gets
        every frame through shared memory); inline, the predictor observes it."""
        hand = _marker(hand, "hand")
        elbow = None if elbow is None else _marker(elbow, "elbow")
        shoulder = None if shoulder is None else _marker(shoulder, "shoulder")
        if isinstance(self._worker, ProcessWorker):
            self.predictor.filter.update(t, hand)
            self.predictor.observe_arm(t, hand, elbow, shoulder)
            self._worker.observe(t, hand, elbow, shoulder)
        else:
            self.predictor.observe(t, hand, elbow=elbow, shoulder=shoulder)
        if math.isfinite(hand[0]) and math.isfinite(hand[1]) and math.isfinite(hand[2]):
            self.last_seen = t
        self._person = None  # the person's spheres now: recomputed on first use

    @property
    def _t(self) -> float:
        """The time of the current cycle (s), once started."""
        if self.time is None:
            raise ArmadaptError("the adapter has not started: call step or start first")
        return self.time

    def _watch_clock(self, dt: float) -> None:
        """Warn once if the times given to :meth:`step` jitter: a step that is not within
        ``CLOCK_JITTER`` of a whole multiple of the shortest step so far (a lost packet's
        double period is no jitter)."""
        if self._clock_warned or dt <= 0.0:
            return
        shortest = self._shortest_step = min(self._shortest_step, dt)
        multiple = dt / shortest
        if abs(multiple - round(multiple)) > CLOCK_JITTER:
            self._clock_warned = True
            log.warning("the times given to step jitter (a step of %.3f ms after one of %.3f ms): pass the "
                        "controller's clock (cycles times the period), not the loop's wall clock; a controller "
                        "that differences the commands at a fixed period sees the jitter as steps", 1e3 * dt,
                        1e3 * shortest)

    def _check_time(self, t) -> float:
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise InputError(f"time must be a number, got {t!r}") from None
        if not math.isfinite(t):
            raise InputError(f"time must be finite, got {t}")
        if self.time is not None and t <= self.time:
            raise InputError(f"time {t} s is not after the previous step's {self.time} s")
        return t

    # ------------------------------------------------------------- motions
    def _begin(self, index: int, q=None) -> None:
        promp = self.motions[index]
        self.motion, self.phase = index, 0.0
        self.weights = promp.mu_w.copy() if q is None else promp.pass_through(0.0, q, np.zeros(promp.n_joints))
        self.goal = self._plan_positions(_END)[0]  # the taught end, from where this motion starts
        self.rate, self.rate_dot = 0.0, 0.0  # demonstrations start at rest; the phase speeds up within the limits
        self.schedule = None
        self._epoch += 1
        self._asked = None
        self.plan_status = "clear"
        self._no_safe_at = -math.inf  # when a replan last found no safe deformation (s)
        self.plan_taught = True  # the plan is the taught motion (no deformation in force)
        self._stopped_since, self._going_on = None, False
        self._ssm_hold.reset()  # the cap belongs to the path: a new motion starts without it

    def _next_motion(self) -> None:
        self.dwell_until = None
        nxt = self.motion + 1
        if nxt >= len(self.motions):
            if not self.repeat:
                self.done = True
                return
            nxt = 0
        self._begin(nxt, self._rest_state[0])

    def _finish_motion(self, t: float) -> None:
        self.phase, self.completed = 1.0, self.completed + 1
        self.rate = self.rate_dot = 0.0
        # the plan's end at rest: the target of the dwell, and where the next motion starts
        self._rest_state = np.zeros((3, self.robot.nq))
        self._rest_state[0] = self._plan_positions(_END)[0]
        self._finished.append((self.motion, t, self._rest_state[0], self.goal))
        # the target stops at the end: the command's offset from it carries over, as at a
        # plan's hand-over, and is brought to rest by the follower (a target whose velocity
        # steps is not followed, and the plain Ruckig's first solve of it, in a code path
        # the cycle seldom runs, was 0.1 ms of the cycle)
        self.output.rebase_plan(self._rest_state, 1.0, 0.0)
        if log.isEnabledFor(logging.INFO):
            log.info("t=%.2f s: motion %d finished, %.1f mm from its taught end at the tool", t, self.motion,
                     1e3 * self.arrivals[-1].tool_error)
        self.dwell_until = t + self.dwells[self.motion]

    @property
    def arrivals(self) -> list[Arrival]:
        """Every finished motion (:class:`Arrival`), in order. Their tool errors are
        measured here, on access (forward kinematics at a motion's end was 0.2 ms of its
        control cycle)."""
        while len(self._arrivals) < len(self._finished):
            motion, t, end, goal = self._finished[len(self._arrivals)]
            tool = float(np.linalg.norm(self.robot.tool_position(end) - self.robot.tool_position(goal)))
            self._arrivals.append(Arrival(motion, t, float(np.abs(end - goal).max()), tool))
        return self._arrivals

    def _nominal(self) -> float:
        return self._rates[self.motion]

    # ------------------------------------------------------------- replan
    def _take_over(self) -> None:
        """Take over what was planned for now and watch the worker."""
        if self._worker is None or not self.predictor.filter.initialized:
            return  # nothing to adapt to yet (a hand never seen also stops the arm: hand lost)
        if self._asked is not None:
            result = self._worker.take(self._asked, self.block_on_handover, self.handover_timeout)
            if isinstance(result, Failure):
                self._fault = Reason.WORKER_FAILED
            elif result is not None:
                self._handover(result)
                self._fault = Reason.NONE

    def _watch(self) -> None:
        """Is the worker alive, did its last answer fail, is an answer late? (In the cycle
        after the take-over, with the next request.)"""
        if self._worker is None:
            return
        health = self._worker.health(_time.perf_counter(), self.late_after)
        if not health.alive or (health.failed and self._fault is Reason.NONE):
            self._fault = Reason.WORKER_FAILED
        elif health.late and self._fault is Reason.NONE:
            self._fault = Reason.WORKER_LATE

    def _ask(self, desired: float, dt: float) -> None:
        """Ask for the plan of the next hand-over, one period from now, for the arm as it
        will be then: its rate heading for ``desired`` within the phase's limits. The
        phase has not yet moved over this cycle's ``dt``: the hand-over's phase is
        ``period + dt`` ahead of it (one cycle short, the new plan continued the old one
        at a phase the arm had already passed, and the hand-over jumped by up to
        0.07 rad/s on a UR5)."""
        if self._worker is None or not self.predictor.filter.initialized:
            return
        self._watch()
        self._request_id += 1
        period = self.next_replan - self._t  # to the hand-over
        ahead = period + max(dt, 0.0)  # from the phase's time to the hand-over's
        a_z, _ = self._phase_limits()
        rate = min(max(desired, self.rate - a_z * ahead), self.rate + a_z * ahead)
        request = ReplanRequest(
            self._request_id, self._epoch, self.motion, min(self.phase + 0.5 * (self.rate + rate) * ahead, 1.0),
            rate, self._t + period, self._nominal(), self.weights.copy(), self.goal,
            None if isinstance(self._worker, ProcessWorker) else self.predictor.forecast_state(),
            self.horizon, self.forecast_dt, self.n_particles,
            self._worker.observed if isinstance(self._worker, ProcessWorker) else -1)
        self._worker.submit(request, _time.perf_counter())
        self._asked = request.id

    def _handover(self, result: ReplanResult) -> None:
        """Take over the plan and the rate schedule solved for this tick (same motion only)."""
        if result.prediction is not None:
            self._last_prediction = result.prediction
        self.replan_times.append(result.seconds)
        if result.motion != self.motion:
            return
        weights = None if result.weights is None else kernel_vector(result.weights)  # a decoded plan: its own
        if weights is not None and checks.all_finite(weights):  # NaN or inf: refused
            kept = self.weights
            self.weights = weights
            # the phase has not moved yet this cycle: the new plan where last cycle's target was
            state = self._plan_now().state
            if checks.all_finite(state.ravel()):  # (3, nq) C: a 1-D view of it
                self.plan_status = result.status or self.plan_status
                self.plan_taught = result.taught
                self.output.rebase_plan(state, self.rate, self.rate_dot)
            else:  # finite weights whose plan overflows (1e308 and more): refused as NaN is
                self.weights, self.plan_status = kept, "infeasible"
        elif result.weights is not None:  # a solver that returns NaN keeps nothing of it
            self.plan_status = "infeasible"
        if result.schedule is not None:
            self.schedule = result.schedule
        if self.plan_status in _NO_SAFE_DEFORMATION:
            self._no_safe_at = self._t

    # --------------------------------------------------------------- rate
    def _desired_rate(self) -> tuple[float, Word, Reason]:
        """Phase rate wanted now, the main word and the reasons."""
        nominal = self._nominal()
        word, reasons, desired = Word.EXECUTING, Reason.NONE, nominal
        if self.schedule is not None:
            desired = self.schedule.rate_at(self.phase, self._t)
            word = _SCHEDULE_WORDS.get(self.schedule.status, Word.EXECUTING)
            if word is Word.STOPPED or (word in _WAITING_WORDS and self.rate < MOVE_FRACTION * nominal):
                # nearly at rest, a slow-down or hard stop comes to rest: following its
                # profile, a Panda crept on at 1.2 % of its rate for 2 s after a hard stop
                # (each replan put the stop phase at the hand-over's, a little ahead), and
                # its patience with a hand that did not come only began after that
                desired = 0.0
            if self.schedule.z_stop is not None and word in _WAITING_WORDS:
                # slowing never speeds the arm up (the plan assumed it faster than it is), and
                # the phase comes to rest by the stop phase, whatever else caps it
                desired = min(desired, self.rate, self._stop_cap(self.schedule.z_stop))
            if self.schedule.status == "escaping":
                reasons |= Reason.MAKING_ROOM
            if self.schedule.blocked:
                reasons |= Reason.OBSTACLE  # nobody will move it: the arm waits, whatever the patience
            elif self._waited_enough(word) and word in _WAITING_WORDS:
                # said only while it overrides a wait: once a replan no longer asks the arm
                # to wait, it is not going on because it waited (the five arms of the parked-
                # hand test said "waited, going on" for the 2.3-3.4 s after the person left)
                desired, word = nominal, Word.EXECUTING
                reasons |= Reason.WAITED
        if word is Word.EXECUTING and not self.plan_taught:
            # a deformation in force, whether this replan changed it, kept it, or found no
            # safe one and hands over the best it found (then with its reason)
            word = Word.DEFORMED
        if self.plan_status in _NO_SAFE_DEFORMATION or self._t - self._no_safe_at < NO_SAFE_HOLD:
            reasons |= Reason.NO_SAFE_DEFORMATION
        if self.mode != "none":
            if self._t - self.last_seen > self.lost_timeout:
                reasons |= Reason.HAND_LOST
                desired = 0.0
            elif self.ssm is not None:
                cap = self._ssm_cap()
                if cap < desired:
                    desired = cap
                    reasons |= Reason.SPEED_SEPARATION
            if self._fault is not Reason.NONE:
                reasons |= self._fault
                desired = 0.0
        desired = min(desired, self._velocity_cap())
        # a profile that only tends to rest is at rest; an arm at rest does not creep
        if desired < (MOVE_FRACTION if self._word_state is Word.STOPPED else STOP_FRACTION) * nominal:
            desired = 0.0
        return desired, word, reasons

    def _stop_cap(self, z_stop: float) -> float:
        """The largest phase rate from which the phase still comes to rest by ``z_stop``
        under its acceleration and jerk limits: ``v^2 / (2 a) + v a / (2 j) <= d``."""
        room = max(z_stop - self.phase, 0.0)
        a, j = self._phase_limits()
        return 0.5 * (-a * a / j + math.sqrt(a**4 / j**2 + 8.0 * a * room))

    def _waited_enough(self, word: Word) -> bool:
        """Break a standoff: after ``patience`` s at rest for a hand that does not come
        (slow, and more than two margins away from the rest of the path, the person as
        they are now) the arm goes on, under the speed-and-separation monitor, until the
        hand moves fast again, the rest of the path is no longer clear of the person (asked
        again for each half margin the person moved since the last answer) or the motion
        ends, past every replan that asks it to wait (``Reason.WAITED`` says so). A hand
        resting on the path, or at the goal, is waited for. (Asked once only, a Panda went
        on with "waited" while the hand slid slowly onto the rest of its path.)"""
        filt = self.predictor.filter
        if self._going_on:
            if filt.speed > 0.3:
                self._going_on = False
            elif self._going_on_changed():
                self._going_on = self._standoff_broken()
            return self._going_on
        if self.rate > STOP_FRACTION * self._nominal() or word not in _WAITING_WORDS:
            self._stopped_since = None
            return False
        if self._stopped_since is None:
            self._stopped_since = self.time
            return False
        if self._t - self._stopped_since < self.patience or not filt.initialized or filt.speed > 0.15:
            return False
        self._going_on = self._standoff_broken()
        return self._going_on

    def _standoff_broken(self) -> bool:
        """Whether the rest of the path is two margins clear of the person as they are
        now; remembers where they were for :meth:`_going_on_changed`."""
        self._going_on_basis = self._person_spheres()[0].copy()
        return self._rest_of_path_clear(2.0 * self.margin)

    def _going_on_changed(self) -> bool:
        """Whether the person moved since the standoff's answer: a sphere of them by more
        than half a margin (looked at once per motion-capture frame). A new plan alone
        does not ask again: a deformation keeps the margin on its own, and asked for each
        one, a UR10 in hybrid mode beside a parked hand went on, stopped and went on as
        the replans' deformations passed nearer and farther than two margins."""
        centres = self._going_on_basis
        person = self._person_spheres()
        if person is self._going_on_seen:
            return False
        self._going_on_seen = person
        now = person[0]
        return now.shape != centres.shape or float(np.max(np.sum((now - centres) ** 2, axis=1))) > (
            0.5 * self.margin) ** 2

    def _rest_of_path_clear(self, threshold: float, samples: int = 16) -> bool:
        """Whether the rest of the plan (``samples`` phases up to its end) is farther than
        ``threshold`` (m) from the person held where they are now.

        The distance is computed again only where the answer could have changed: for the
        same plan and phase, a person whose spheres each moved by at most ``s`` (centre
        shift plus radius change, m) changes it by at most ``s``. (Computed at every
        motion-capture frame while the arm waited, it was up to 84 us of a 100 Hz cycle,
        for a hand that moves at most 1.5 mm a frame.)"""
        centres, radii, _ = self._person_spheres()
        last = self._rest_clearance
        if (last is not None and last.phase == self.phase and last.weights is self.weights
                and last.centres.shape == centres.shape):
            shift = float(np.max(np.sqrt(np.sum((centres - last.centres) ** 2, axis=1)) + np.abs(radii - last.radii)))
            shift += REST_CHECK_ROUNDING
            if last.clearance - shift > threshold or last.clearance + shift <= threshold:
                return last.clearance > threshold
        q = self._plan_positions(span(self.phase, samples))
        clearance = self.robot.capsule_clearance.separation(q, centres, radii)
        self._rest_clearance = _RestClearance(self.phase, self.weights, centres, radii, clearance)
        return clearance > threshold

    def _ssm_cap(self) -> float:
        """The speed-and-separation cap on the phase rate, by approach speeds along the
        line between the arm's and the person's closest points (ISO/TS 15066; see
        :class:`~armadapt.adapt.ssm.SpeedSeparationMonitor`), held at its lowest of the
        last ``SSM_HOLD`` s (:class:`~armadapt.adapt.ssm.MinHold`): the marker's noise in
        the hand's velocity moves the cap up and down every cycle, and the arm would
        follow it."""
        return self._ssm_hold(self._t, self._ssm_cap_now())

    def _ssm_cap_now(self) -> float:
        """The cap from this cycle's separation and approach speeds alone."""
        if not self.predictor.filter.initialized:
            return math.inf
        now = self._plan_now()
        self._separation_now()
        centres, radii, share = self._person_spheres()
        human = -self.predictor.filter.velocity_along(now.normal) * float(share[now.sphere])
        if self.ssm is None or now.separation is None:
            return math.inf
        # an arm at rest moves again only once the person is SSM_RESUME beyond what stopped
        # it: a marker's noise around the margin is no reason to go, stop and go again
        keep = self.margin + (SSM_RESUME if self._word_state is Word.STOPPED else 0.0)
        cap = self.ssm.approach_rate_cap(now.separation, human, now.approach, now.a_z, now.j_z, keep)
        if cap > 0.0:
            cap = min(cap, self._ssm_ahead_cap(now, max(keep, self.ssm.intrusion), human, self.ssm.reaction_time))
        return cap

    def _ssm_ahead_cap(self, now: _PlanNow, keep: float, human: float, t_r: float) -> float:
        """The monitor's cap from the plan ahead: the largest phase rate ``r`` from which
        the phase, braking as hard as its limits allow after the reaction time ``T_r``,
        comes to rest before ``z_u``, the first of ``SSM_AHEAD`` phases over the braking
        distance from the nominal rate where the plan comes nearer the person (held where
        they are now) than ``keep`` plus what they cover toward the arm during the stop,
        and nearer than it is now::

            r T_r + r^2 / (2 a) + r a / (2 j) <= z_u - z

        The approach cap takes the path's approach at the current phase as constant over
        the stop; a path that turns toward the person does not keep it (an SO-101's grew
        twentyfold within 0.06 of phase, and it stopped 5.4 cm inside its margin)."""
        a, j = now.a_z, now.j_z
        b = t_r + a / (2.0 * j)
        z_u = self._first_unsafe_phase(now, a, b, keep + max(human, 0.0) * (t_r + self.rate / a + a / j))
        if z_u is None:
            return math.inf
        room = max(z_u - self.phase, 0.0)
        return a * (-b + math.sqrt(b * b + 2.0 * room / a))

    def _first_unsafe_phase(self, now: _PlanNow, a: float, b: float, threshold: float) -> float | None:
        """``z_u`` of :meth:`_ssm_ahead_cap` (None: none ahead), found once per plan, motion
        and motion-capture frame; configurations that the lever arms prove far enough are
        not computed (:meth:`CapsuleClearance.first_nearer`)."""
        person = self._person_spheres()
        last = self._ahead
        if last is not None and last[0] is self.weights and last[1] is person and last[2] == self.motion:
            return last[3]
        nominal = self._nominal()
        reach = nominal * b + nominal * nominal / (2.0 * a)  # the braking distance from the nominal rate
        centres, radii, _ = person
        assert now.separation is not None  # the monitor measured it before asking
        found = self._plan_nearer(self.phase, reach, now.state[0], now.separation, threshold, centres, radii)
        z_u = found if found >= 0.0 else None
        self._ahead = (self.weights, person, self.motion, z_u)
        return z_u

    def _plan_nearer(self, phase: float, reach: float, q_now: np.ndarray, separation: float, threshold: float,
                     centres: np.ndarray, radii: np.ndarray) -> float:
        """:func:`_first_unsafe` of the current plan over ``SSM_AHEAD`` phases of ``reach``
        ahead of ``phase``, with the arm's chain and this adapter's scratch arrays."""
        promp, cc = self.motions[self.motion], self.robot.capsule_clearance
        ch = cc.chain
        phases, qs, rots, origins = self._ahead_scratch
        return _first_unsafe(self.weights.reshape(promp.n_joints, promp.n_basis), promp.basis.centers,
                             float(promp.basis.width), phase, reach, self._ahead_steps, q_now, self._lever,
                             separation, threshold, ch.parent, ch.rot, ch.trans, ch.axis, ch.kind, ch.q_index,
                             cc.prim_a, cc.prim_b, cc.prim_r, cc.prim_joint, centres, radii, phases, qs, rots, origins)

    def _person_spheres(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The person now as spheres (centres (n, 3), radii (n,)) and the share of the
        hand's velocity each one moves with: the filtered wrist (a point), and with a
        shoulder known the forearm and upper arm (their covering radii, grown by the
        elbow's uncertainty); the elbow taken to move at half the wrist's speed and the
        shoulder to stay. Computed once per motion-capture frame."""
        if self._person is None:
            arm = self.predictor.spheres_now()
            if arm is None:
                self._person = (self.predictor.filter.position[None], np.zeros(1), np.ones(1))
            else:
                self._person = (arm[0], arm[1], self.predictor.arm.speed_shares)
        return self._person

    def _plan_now(self) -> _PlanNow:
        """The plan at the current phase and rate, in one compiled call: computed where
        the phase moves (or the rate, the plan or the motion changes), so the state a cycle
        commands serves the next cycle's decisions too."""
        now = self._now
        if (now is None or now.phase != self.phase or now.rate != self.rate or now.weights is not self.weights
                or now.motion != self.motion):
            promp = self.motions[self.motion]
            now = self._now = _PlanNow(self.motion, self.phase, self.rate, self.weights)
            now.state, caps = _plan_state(self.weights, promp.n_joints, promp.basis.centers,
                                          float(promp.basis.width), self.phase, self.rate, self._v_lim,
                                          self._a_lim, self._j_lim, self._displacement)
            now.v_cap, now.a_z, now.j_z, now.path_speed = caps
        return now

    def _plan_positions(self, phases: np.ndarray) -> np.ndarray:
        """Joint positions (rad), (len(phases), nq), of the current plan at ``phases``
        (a float array), in one compiled call: the control cycle's few phases of its plan
        (``ProMP.trajectory`` validates its inputs and multiplies through BLAS: 20 us for
        16 phases in a tight loop)."""
        promp = self.motions[self.motion]
        out = np.empty((len(phases), promp.n_joints))
        positions_at(self.weights.reshape(promp.n_joints, promp.n_basis), promp.basis.centers,
                     float(promp.basis.width), phases, out)
        return out

    def _separation_now(self) -> float:
        """Distance (m) from the arm to the person now, with the closest pair's approach
        (m per unit phase), sphere and normal, computed once per plan state and
        motion-capture frame."""
        now = self._plan_now()
        person = self._person_spheres()
        if now.separation is None or now.person is not person:
            now.person = person
            centres, radii, _ = person
            now.separation, now.approach, now.sphere, now.normal = self.robot.capsule_clearance.approach(
                now.state[0], now.state[1], centres, radii, copy=False)  # the plan's rows, the person's own arrays
        return now.separation

    def _velocity_cap(self) -> float:
        return self._plan_now().v_cap

    def _phase_limits(self) -> tuple[float, float]:
        """Phase acceleration (1/s^2) and jerk (1/s^3) the joint limits allow here:
        ``q_i'' r^2 + q_i' r'`` within ``a_max_i`` and ``q_i' r''`` within ``j_max_i`` (the
        rest of the joint jerk is the output filter's)."""
        now = self._plan_now()
        return now.a_z, now.j_z

    def _advance(self, desired: float, dt: float) -> None:
        """Move the phase over ``dt`` toward the rate ``desired``, with the phase's
        acceleration and jerk inside what the joint limits allow (a one-joint Ruckig in
        velocity control): speeding up, slowing down and stopping alike."""
        if dt <= 0:
            return
        if desired == self.rate and self.rate_dot == 0.0:  # cruising or at rest: the exact answer, no solve
            self.phase = min(self.phase + self.rate * dt, 1.0)
            return
        a_z, j_z = self._phase_limits()
        inp, out = self._phase_in, self._phase_out
        inp.current_position, inp.current_velocity = [self.phase], [self.rate]
        inp.current_acceleration = [min(max(self.rate_dot, -a_z), a_z)]
        inp.target_velocity = [desired]
        if desired > self.rate:  # speeding up: gently (see PHASE_JERK); braking: as hard as allowed
            j_z *= PHASE_JERK / HEADROOM
        inp.max_acceleration, inp.max_jerk = [a_z], [j_z]
        otg = self._phase_otg
        otg.delta_time = dt  # a real clock's periods differ by a little every cycle
        if otg.update(inp, out) in (ruckig.Result.Working, ruckig.Result.Finished):
            phase, rate, rate_dot = out.new_position[0], out.new_velocity[0], out.new_acceleration[0]
        else:  # refused: hold the rate
            phase, rate, rate_dot = self.phase + self.rate * dt, self.rate, 0.0
        if rate < 0.0:  # never backwards along the path
            rate, rate_dot = 0.0, max(rate_dot, 0.0)
        self.phase, self.rate, self.rate_dot = min(max(phase, self.phase), 1.0), rate, rate_dot

    # ------------------------------------------------------------ commands
    def _word(self, word: Word) -> Word:
        """The word, with hysteresis on stopping: at rest below ``STOP_FRACTION`` of the
        nominal rate, moving again only above ``MOVE_FRACTION``; and on slowing: below
        ``SLOW_FRACTION`` of it and not speeding up, slowing until the rate is back above
        ``SLOWED_FRACTION`` (a speed-and-separation cap that follows a marker's noise
        moves the rate up and down by a little, and so does the velocity cap of a plan
        re-deformed at every replan: one slow-down, not a stutter of slowing and
        executing). A hard stop the schedule asks of an arm already slowing or stopped
        below ``MOVE_FRACTION`` of the nominal rate keeps that word: there is nothing left
        to brake hard (a schedule re-solved at each replan near the stop says "hard_stop"
        and "slowing" in turn)."""
        nominal = self._nominal()
        moving_words = (Word.EXECUTING, Word.DEFORMED, Word.SLOWING, Word.RESUMING)
        if word is Word.HARD_STOP and self._word_state in (Word.SLOWING, Word.STOPPED) \
                and self.rate < MOVE_FRACTION * nominal:
            word = self._word_state  # nearly at rest already: nothing left to brake hard
        if word in moving_words:
            stopped = self._word_state is Word.STOPPED
            if self.rate < STOP_FRACTION * nominal or (stopped and self.rate < MOVE_FRACTION * nominal):
                word = Word.STOPPED
            elif word in (Word.EXECUTING, Word.DEFORMED) and (
                    (self.rate < SLOW_FRACTION * nominal and self.rate_dot <= 0)
                    or (self.rate < SLOWED_FRACTION * nominal and self._word_state is Word.SLOWING)):
                word = Word.SLOWING
        self._word_state = word
        return word

    def _emit(self, dt: float, word: Word, reasons: Reason) -> Command:
        if word in (Word.DWELL, Word.DONE):  # at rest at the plan's end (set when the motion finished)
            out = self.output.track_plan(dt, self._rest_state, 1.0, 0.0) if dt > 0 else self.output.hold()
        else:
            # the target moves with the phase: q' r, q'' r^2 + q' r'
            out = self.output.track_plan(dt, self._plan_now().state, self.rate, self.rate_dot) if dt > 0 \
                else self.output.hold()
            word = self._word(word)
        if out.corrected:
            reasons |= Reason.LIMITED
        return Command(out.q, out.qd, out.qdd, float(self.phase), Status(word, reasons), self.motion,
                       float(self.rate))


class _RestClearance(NamedTuple):
    """The rest of a plan's distance (m) to the person's spheres (centres (n, 3), radii
    (n,)) it was computed against, at ``phase`` of the plan ``weights``."""

    phase: float
    weights: np.ndarray
    centres: np.ndarray
    radii: np.ndarray
    clearance: float


class _PlanNow:
    """The plan at one phase and rate: ``state`` (3, D) = q, dq/dz, d2q/dz2; the caps the joint
    limits put on the phase (``v_cap`` 1/s, ``a_z`` 1/s^2, ``j_z`` 1/s^3); ``path_speed``
    (m per unit phase, the fastest point of the arm); on first use, the separation to the
    person (m), how fast the closest point approaches it (m per unit phase), which of the
    person's spheres it is and the unit normal toward it, for the person's spheres
    ``person`` (those of one motion-capture frame)."""

    __slots__ = ("motion", "phase", "rate", "weights", "state", "v_cap", "a_z", "j_z", "path_speed",
                 "separation", "approach", "sphere", "normal", "person")
    state: np.ndarray
    v_cap: float
    a_z: float
    j_z: float
    path_speed: float
    separation: float | None
    approach: float
    sphere: int
    normal: np.ndarray
    person: tuple[np.ndarray, np.ndarray, np.ndarray] | None

    def __init__(self, motion: int, phase: float, rate: float, weights: np.ndarray):
        self.motion, self.phase, self.rate, self.weights = motion, phase, rate, weights
        self.separation, self.person = None, None


@numba.njit(cache=True, nogil=True)
def _plan_state(weights, n_joints, centers, h, z, rate, v_lim, a_lim, j_lim,
                displacement):  # pragma: no cover - compiled
    """``(state, (v_cap, a_z, j_z, path_speed))`` of the weights (D*N,) at phase ``z``:
    ``state[k] = W phi^(k)(z)`` and the caps of :func:`_phase_caps` for ``|q'|``, ``|q''|``;
    ``path_speed = max(displacement @ |q'|)``. ``v_cap`` is also the least over the
    phases the current rate reaches within ``LOOKAHEAD`` of ``|q'| r <= v`` and
    ``|q''| r^2 <= CURVATURE_SHARE a``."""
    wm = weights.reshape(n_joints, centers.shape[0])
    state = np.empty((3, n_joints))
    joint_state_at(wm, centers, h, z, state)
    dq, ddq = np.abs(state[1]), np.abs(state[2])
    v_cap, a_z, j_z = _phase_caps(dq, ddq, rate, v_lim, a_lim, j_lim)
    ahead = state.copy()  # the plan here, then at each phase ahead
    for k in range(LOOKAHEAD_SAMPLES + 1):
        if k:
            joint_state_at(wm, centers, h, min(z + rate * LOOKAHEAD * k / LOOKAHEAD_SAMPLES, 1.0), ahead)
        for i in range(n_joints):
            v_cap = min(v_cap, v_lim[i] / max(abs(ahead[1, i]), 1e-12),
                        np.sqrt(CURVATURE_SHARE * a_lim[i] / max(abs(ahead[2, i]), 1e-12)))
    path_speed = 0.0  # in loops, not ``displacement @ dq``: no BLAS call in the control cycle
    for p in range(displacement.shape[0]):
        acc = 0.0
        for i in range(n_joints):
            acc += displacement[p, i] * dq[i]
        path_speed = max(path_speed, acc)
    return state, (v_cap, a_z, j_z, path_speed)


@numba.njit(cache=True, nogil=True)
def _first_unsafe(wm, centers, h, phase, reach, steps, q_now, lever, separation, threshold, parent, rot, trans,
                  axis, kind, q_index, prim_a, prim_b, prim_r, prim_joint, centres, radii, phases, qs, rots,
                  origins):  # pragma: no cover - compiled
    """The first of the phases ``phase + reach * steps`` (at most 1) where the plan ``wm``
    comes nearer the spheres than ``threshold`` and ``separation`` (-1.0: none), in one
    call (:meth:`CapsuleClearance.first_nearer` of the plan's configurations there)."""
    for k in range(steps.shape[0]):
        phases[k] = min(phase + reach * steps[k], 1.0)
    positions_at(wm, centers, h, phases, qs)
    k = _first_nearer(qs, q_now, lever, separation, threshold, parent, rot, trans, axis, kind, q_index, prim_a,
                      prim_b, prim_r, prim_joint, centres, radii, rots, origins)
    return phases[k] if k >= 0 else -1.0


@numba.njit(cache=True, nogil=True)
def _phase_caps(dq, ddq, rate, v_lim, a_lim, j_lim):  # pragma: no cover - compiled
    """(largest phase rate, phase acceleration, phase jerk) the joint limits allow where the
    path has ``|q'|`` = ``dq`` and ``|q''|`` = ``ddq``: ``|q'| r <= v``, ``q'' r^2 + q' r' <= a``
    (at least 5 % of it for the phase), ``q' r'' <= j``."""
    v_cap, a_z, j_z = np.inf, np.inf, np.inf
    for i in range(dq.shape[0]):
        d = max(dq[i], 1e-12)
        v_cap = min(v_cap, v_lim[i] / d)
        d = max(dq[i], 1e-9)
        a_z = min(a_z, max(a_lim[i] - ddq[i] * rate * rate, 0.05 * a_lim[i] / 0.9) / d)
        j_z = min(j_z, j_lim[i] / d)
    return v_cap, a_z, j_z
