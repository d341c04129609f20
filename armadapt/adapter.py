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

``step(t, hand)`` feeds one hand sample to the predictor, replans every
``replan_period`` and returns the :class:`Command` for time ``t``. New weights are
solved for the phase the arm will have at the next replan tick and take over exactly
then (a pipeline one period deep), so a solve never has to finish within the cycle
that started it: with ``threaded=True`` it runs in a background thread and ``step``
never waits (``block_on_handover=True`` waits at the hand-over, for deterministic
replays). The worker only sees immutable snapshots (copied weights, a frozen
Prediction) and hands back a result under a lock; the deformers are used by the
worker alone; the compiled kernels touch no Python state.

A slowed-down arm that has stood ``patience`` s for a hand that does not come (the
person waiting for the robot, as the paper's subjects did) goes on under the
speed-and-separation monitor until the hand moves again.

In every mode but ``"none"``: a speed-and-separation monitor
(:class:`~armadapt.adapt.ssm.SpeedSeparationMonitor`) caps the speed as a last resort,
and a hand that has not been seen for ``lost_timeout`` s makes the arm slow to a stop.
Commands never leave the joint position or velocity limits.
"""

from __future__ import annotations

import math
import threading
import time as _time
from dataclasses import dataclass

import numpy as np

from .adapt.spatial import SpatialDeformer
from .adapt.ssm import SpeedSeparationMonitor
from .adapt.temporal import TemporalScaler
from .errors import InputError
from .promp import ProMP

MODES = ("none", "spatial", "temporal", "hybrid")
STOP_FRACTION = 2e-3  # of the nominal rate: below this the arm counts as stopped


@dataclass(frozen=True)
class Command:
    """Joint position (rad), velocity (rad/s) and acceleration (rad/s^2) for time t.

    ``phase`` of the running motion ``motion`` (index into the sequence), its phase
    ``rate`` (1/s), and ``status``: what the adapter is doing ("executing",
    "deformed", "slowing", "stopped", "resuming", "hard_stop", "dwell", "done"),
    followed by reasons after a ";" (e.g. "stopped; hand lost").
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    phase: float
    status: str
    motion: int = 0
    rate: float = 0.0


@dataclass(frozen=True)
class Arrival:
    """A finished motion: which one, when (s), and how far it ended from where it was
    taught to end: largest joint error (rad) and tool position error (m)."""

    motion: int
    time: float
    joint_error: float
    tool_error: float


@dataclass(frozen=True)
class _Request:
    id: int
    motion: int
    phase: float
    weights: np.ndarray
    prediction: object
    rate: float
    goal: np.ndarray  # where the motion must end (joint positions), if the deformer keeps a goal


@dataclass(frozen=True)
class _Result:
    request: _Request
    weights: np.ndarray
    status: str
    min_clearance: float
    seconds: float


class Adapter:
    """See the module docstring."""

    def __init__(self, robot, promp, predictor, mode: str = "spatial", *, dwell=0.0, margin: float = 0.10,
                 replan_period: float = 0.05, horizon: float = 1.0, forecast_dt: float = 0.05,
                 n_particles: int = 50, deformer_options: dict | None = None, scaler_options: dict | None = None,
                 ssm: SpeedSeparationMonitor | None = SpeedSeparationMonitor(), threaded: bool = False,
                 block_on_handover: bool = False, lost_timeout: float = 0.3, repeat: bool = True,
                 patience: float = 2.0, prediction_seed: int = 0):
        if mode not in MODES:
            raise InputError(f"mode must be one of {MODES}, got {mode!r}")
        motions = [promp] if isinstance(promp, ProMP) else list(promp)
        if not motions or not all(isinstance(p, ProMP) for p in motions):
            raise InputError("promp must be a ProMP or a non-empty sequence of ProMPs")
        dwells = [float(dwell)] * len(motions) if np.ndim(dwell) == 0 else [float(d) for d in dwell]
        if len(dwells) != len(motions) or any(not (d >= 0 and math.isfinite(d)) for d in dwells):
            raise InputError(f"dwell must be a number >= 0 or one per motion ({len(motions)}), got {dwell!r}")
        if not (replan_period > 0 and horizon > 0 and forecast_dt > 0):
            raise InputError("replan_period, horizon and forecast_dt must be positive")
        self.robot, self.predictor, self.mode = robot, predictor, mode
        self.motions, self.dwells, self.repeat = motions, dwells, bool(repeat)
        self.margin = float(margin)
        self.replan_period, self.horizon, self.forecast_dt = float(replan_period), float(horizon), float(forecast_dt)
        self.n_particles = int(n_particles)
        self.ssm = ssm if mode != "none" else None
        self.lost_timeout = float(lost_timeout)
        self.patience = float(patience)
        self._stopped_since: float | None = None
        self._going_on = False
        self.threaded, self.block_on_handover = bool(threaded), bool(block_on_handover)
        # each motion's end is kept clear for the dwell that follows it (a grasp or release)
        self.deformers = [SpatialDeformer(robot, p, margin=margin, hold=d, **(deformer_options or {}))
                          for p, d in zip(motions, dwells, strict=True)] if mode in ("spatial", "hybrid") else None
        self.scalers = [TemporalScaler(robot, p, margin=margin, hold=d, **(scaler_options or {}))
                        for p, d in zip(motions, dwells, strict=True)] if mode in ("temporal", "hybrid") else None
        self.prediction_rng = np.random.default_rng(prediction_seed)
        # state
        self.motion, self.phase, self.rate = 0, 0.0, 0.0
        self.weights = motions[0].mu_w.copy()
        self.goal = motions[0].trajectory(self.weights, [1.0])[0]
        self.time = None
        self.dwell_until: float | None = None
        self.done = False
        self.completed = 0
        self.arrivals: list[Arrival] = []
        self.last_seen = -math.inf
        self.next_replan = -math.inf
        self.plan_status = "executing"
        self.replan_times: list[float] = []
        self.last_prediction = None
        self._pending: _Result | None = None
        self._now: dict | None = None  # see _plan_now
        self._request_id = 0
        self._worker = _Worker(self) if self.threaded and self.deformers else None

    # ------------------------------------------------------------- control
    def start(self, t: float, q=None) -> None:
        """Start the first motion at time ``t``; ``q`` (default its mean start) is where
        the arm is now."""
        self.time = float(t)
        self._begin(0, q)
        self.next_replan = self.time

    def close(self) -> None:
        """Stop the background thread (threaded mode)."""
        if self._worker is not None:
            self._worker.stop()
            self._worker = None

    def step(self, t: float, hand) -> Command:
        """One control cycle: observe ``hand`` (3,) at time ``t`` (s), replan when due,
        advance the motion, return the command. ``hand`` may be NaN (marker lost)."""
        t = float(t)
        if not math.isfinite(t):
            raise InputError(f"time must be finite, got {t}")
        if self.time is not None and t <= self.time:
            raise InputError(f"time {t} s is not after the previous step's {self.time} s")
        hand = np.asarray(hand, dtype=float)
        if hand.shape != (3,):
            raise InputError(f"hand must have shape (3,), got {hand.shape}")
        self.predictor.observe(t, hand)
        if np.all(np.isfinite(hand)):
            self.last_seen = t
        if self.time is None:
            self.start(t)
        dt = t - self.time
        self.time = t
        if self.done:
            return self._command(0.0, 0.0, "done")
        if self.dwell_until is not None:
            if t < self.dwell_until:
                return self._command(0.0, 0.0, "dwell")
            self._next_motion()
        reasons = []
        if t >= self.next_replan:
            self._replan(reasons)
            self.next_replan = max(self.next_replan + self.replan_period, t)
        rate_before = self.rate
        desired, status = self._desired_rate(reasons)
        self._advance(desired, dt, smooth="hand lost" in reasons)
        rate_dot = (self.rate - rate_before) / dt if dt > 0 else 0.0
        if self.phase >= 1.0:
            return self._finish_motion(t)
        return self._command(self.rate, rate_dot, self._status(status, reasons))

    # ------------------------------------------------------------- motions
    def _begin(self, index: int, q=None) -> None:
        promp = self.motions[index]
        self.motion, self.phase = index, 0.0
        self.weights = promp.mu_w.copy() if q is None else promp.pass_through(0.0, q, np.zeros(promp.n_joints))
        self.goal = promp.trajectory(self.weights, [1.0])[0]  # the taught end, from where this motion starts
        self.rate = self._nominal()  # demonstrations start at rest: q'(0) = 0, no velocity jump
        self._pending = None
        if self.scalers is not None:
            self.scalers[index].reset(0.0, self.rate, self.time)
        self.plan_status = "executing"
        self._stopped_since, self._going_on = None, False

    def _next_motion(self) -> None:
        self.dwell_until = None
        nxt = self.motion + 1
        if nxt >= len(self.motions):
            if not self.repeat:
                self.done = True
                return
            nxt = 0
        q_end = self.motions[self.motion].trajectory(self.weights, [1.0])[0]
        self._begin(nxt, q_end)

    def _finish_motion(self, t: float) -> Command:
        self.phase, self.completed = 1.0, self.completed + 1
        end = self.motions[self.motion].trajectory(self.weights, [1.0])[0]
        tool = float(np.linalg.norm(self.robot.tool_position(end) - self.robot.tool_position(self.goal)))
        self.arrivals.append(Arrival(self.motion, t, float(np.abs(end - self.goal).max()), tool))
        cmd = self._command(0.0, 0.0, "dwell")
        self.dwell_until = t + self.dwells[self.motion]
        if self.dwells[self.motion] <= 0.0:
            self._next_motion()
        return cmd

    def _nominal(self) -> float:
        return 1.0 / self.motions[self.motion].duration

    # ------------------------------------------------------------- replan
    def _replan(self, reasons: list) -> None:
        if self.mode == "none" or not self.predictor.filter.initialized:
            return  # nothing to adapt to yet (a hand never seen also stops the arm: hand lost)
        start = _time.perf_counter()
        pred = self.predictor.predict(self.horizon, self.forecast_dt, self.n_particles, self.prediction_rng)
        self.last_prediction = pred
        if self.deformers is not None:
            self._handover()
            handover_phase = min(self.phase + self.rate * self.replan_period, 1.0)
            self._request_id += 1
            request = _Request(self._request_id, self.motion, handover_phase, self.weights.copy(), pred,
                               self._nominal(), self.goal)
            if self._worker is not None:
                self._worker.submit(request)
            else:
                self._pending = self._solve(request)
        if self.scalers is not None:
            scaler = self.scalers[self.motion]
            scaler.sync(self.phase, self.rate, self.time)
            scaler.update(self.phase, self.weights, pred)
        if self._worker is None:
            self.replan_times.append(_time.perf_counter() - start)

    def _solve(self, request: _Request) -> _Result:
        start = _time.perf_counter()
        d = self.deformers[request.motion].solve(request.phase, request.weights, request.prediction, request.rate,
                                                 goal=request.goal)
        return _Result(request, np.array(d.weights), d.status, d.min_clearance, _time.perf_counter() - start)

    def _handover(self) -> None:
        """Take over the weights solved for this tick's phase (if any, and if they still fit)."""
        result = self._pending
        if self._worker is not None:
            result = self._worker.take(self._request_id, self.block_on_handover)
        self._pending = None
        if result is None or result.request.motion != self.motion:
            return
        self.weights = result.weights
        self.plan_status = {"clear": "executing", "deformed": "deformed"}.get(result.status, result.status)

    # --------------------------------------------------------------- rate
    def _desired_rate(self, reasons: list) -> tuple[float, str]:
        """Phase rate wanted now and the main status word."""
        nominal = self._nominal()
        status = "executing"
        if self.scalers is not None:
            scaler = self.scalers[self.motion]
            desired = scaler.rate_at(self.phase, self.time)
            status = scaler.status if scaler.status not in ("cruise", "escaping") else "executing"
            if scaler.status == "escaping":
                reasons.append("making room")
            if self._waited_enough(status):
                desired, status = nominal, "executing"
                reasons.append("waited, going on")
        else:
            desired = nominal
        if self.deformers is not None:
            if self.plan_status == "deformed" and status == "executing":
                status = "deformed"
            elif self.plan_status in ("budget", "infeasible"):
                reasons.append(f"no safe deformation ({self.plan_status})")
        if self.mode != "none":
            if self.time - self.last_seen > self.lost_timeout:
                reasons.append("hand lost")
                desired = 0.0
            elif self.ssm is not None:
                cap = self._ssm_cap()
                if cap < desired:
                    desired = cap
                    reasons.append("speed and separation")
        desired = min(desired, self._velocity_cap())
        if desired < STOP_FRACTION * nominal:  # a profile that only tends to rest is at rest
            desired = 0.0
        return desired, status

    def _waited_enough(self, status: str) -> bool:
        """Break a standoff: after ``patience`` s at rest for a hand that does not come
        (slow, and more than two margins away) the arm goes on, under the
        speed-and-separation monitor, until the hand moves again or the motion ends."""
        filt = self.predictor.filter
        if self._going_on:
            if filt.speed > 0.3:
                self._going_on = False
            return self._going_on
        if self.rate > 0.0 or status not in ("stopped", "slowing", "hard_stop"):
            self._stopped_since = None
            return False
        if self._stopped_since is None:
            self._stopped_since = self.time
            return False
        if self.time - self._stopped_since < self.patience or not filt.initialized or filt.speed > 0.15:
            return False
        self._going_on = self._separation_now() > 2.0 * self.margin
        return self._going_on

    def _ssm_cap(self) -> float:
        filt = self.predictor.filter
        if not filt.initialized:
            return math.inf
        speed = self._point_speed_per_phase()
        return self.ssm.rate_cap(self._separation_now(), filt.speed, speed)

    def _plan_now(self) -> dict:
        """The plan at the current phase: ``q`` and ``|dq/dz|``, and (on first use) the
        capsule separation to the filtered hand. Computed once per (time, motion, phase,
        weights): the caps and the stand-off check of a cycle all read it."""
        now = self._now
        if (now is None or now["time"] != self.time or now["motion"] != self.motion or now["phase"] != self.phase
                or now["weights"] is not self.weights):
            promp = self.motions[self.motion]
            now = self._now = {"time": self.time, "motion": self.motion, "phase": self.phase, "weights": self.weights,
                               "q": promp.trajectory(self.weights, [self.phase])[0],
                               "dq": np.abs(promp.trajectory(self.weights, [self.phase], 1)[0])}
        return now

    def _separation_now(self) -> float:
        now = self._plan_now()
        if "separation" not in now:
            hand = self.predictor.filter.position
            now["separation"] = self.robot.capsule_clearance.nearest(now["q"][None], hand[None], 0.0, 1, False).min
        return now["separation"]

    def _point_speed_per_phase(self) -> float:
        return float(np.max(self.robot.displacement_bound @ self._plan_now()["dq"]))

    def _velocity_cap(self) -> float:
        return float(np.min(self.robot.velocity_limit / np.maximum(self._plan_now()["dq"], 1e-12)))

    def _phase_accel(self) -> float:
        """Phase acceleration (1/s^2) the joint acceleration limits allow here."""
        return float(np.min(self.robot.acceleration_limit / np.maximum(self._plan_now()["dq"], 1e-12)))

    def _advance(self, desired: float, dt: float, smooth: bool = False) -> None:
        """Move the phase over ``dt`` toward ``desired``: speeding up within the joint
        acceleration limits; slowing down as fast as asked (a stop for the hand is a
        stop), or within the limits too when ``smooth`` (a lost hand: slow to a stop)."""
        if dt <= 0:
            return
        a_z = self._phase_accel()
        new = min(desired, self.rate + a_z * dt)
        if smooth:
            new = max(new, self.rate - a_z * dt)
        new = max(new, 0.0)
        self.phase = min(self.phase + 0.5 * (self.rate + new) * dt, 1.0)
        self.rate = new

    # ------------------------------------------------------------ commands
    def _status(self, status: str, reasons: list) -> str:
        if self.rate == 0.0 and status in ("executing", "deformed", "slowing", "resuming"):
            status = "stopped"
        elif reasons and status in ("executing", "deformed"):
            status = "slowing"
        return status + ("; " + ", ".join(reasons) if reasons else "")

    def _command(self, rate: float, rate_dot: float, status: str) -> Command:
        promp = self.motions[self.motion]
        z = [self.phase]
        q = promp.trajectory(self.weights, z)[0]
        dq = promp.trajectory(self.weights, z, 1)[0]
        ddq = promp.trajectory(self.weights, z, 2)[0]
        qd = dq * rate
        qdd = ddq * rate * rate + dq * rate_dot
        rob = self.robot
        q = np.clip(q, rob.lower, rob.upper)
        qd = np.clip(qd, -rob.velocity_limit, rob.velocity_limit)
        return Command(q, qd, qdd, float(self.phase), status, self.motion, float(rate))


class _Worker:
    """One background thread solving deformation requests, latest request wins."""

    def __init__(self, adapter: Adapter):
        self.adapter = adapter
        self.cond = threading.Condition()
        self.request: _Request | None = None
        self.result: _Result | None = None
        self.running = True
        self.thread = threading.Thread(target=self._loop, name="armadapt-replan", daemon=True)
        self.thread.start()

    def submit(self, request: _Request) -> None:
        with self.cond:
            self.request = request
            self.cond.notify_all()

    def take(self, request_id: int, block: bool) -> _Result | None:
        """The result of request ``request_id`` (the one made at the previous tick)."""
        if request_id < 1:
            return None  # nothing was asked yet
        with self.cond:
            if block:
                while self.running and (self.result is None or self.result.request.id < request_id):
                    self.cond.wait()
            result = self.result
            if result is None or result.request.id != request_id:
                return None
            self.result = None
            return result

    def _loop(self) -> None:
        while True:
            with self.cond:
                while self.running and self.request is None:
                    self.cond.wait()
                if not self.running:
                    return
                request, self.request = self.request, None
            result = self.adapter._solve(request)
            with self.cond:
                self.result = result
                self.adapter.replan_times.append(result.seconds)
                self.cond.notify_all()

    def stop(self) -> None:
        with self.cond:
            self.running = False
            self.cond.notify_all()
        self.thread.join(timeout=5.0)
