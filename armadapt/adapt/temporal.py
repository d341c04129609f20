"""Online temporal scaling: slow down and stop on the path, then resume (eqs. (5)-(10)).

The path ``q(z)`` never changes; only the phase velocity does. With ``z_bar = 100 z``
the paper's generalised logistic is

    sigma(z_bar) = dz_0 + (dz_N - dz_0) / (1 + (1/eps_start) exp(m (z_bar_c - z_bar)))   (5)

and for a stop at ``z_bar_stop`` (``dz_0 = 1``, ``dz_N = 0``): the slow-down length
``gamma`` solves (8), ``min (gamma - gamma_opt)^2 s.t. z_bar_stop - gamma > z_bar_n``,
i.e. ``gamma_opt`` clipped to the room left (and, here, grown up to that room when the
joint accelerations need it); ``z_bar_c = z_bar_stop - gamma`` and

    m = log(eps_stop eps_start / (1 - eps_stop)) / (-gamma)                               (10)

so that ``sigma(z_bar_c) = 1 / (1 + eps_start)`` and ``sigma(z_bar_stop) = eps_stop``.

A logistic only tends to zero: at ``z_bar_stop`` it still has ``eps_stop`` (10 %) of the
rate and the arm would creep on. So the commanded phase rate subtracts that floor and
starts from the current rate ``r_0`` (no jump)::

    r(z) = r_0 (sigma(z_bar) - eps_stop) / (sigma(z_bar_n) - eps_stop)    for z < z_stop

which is exactly zero at ``z_stop``: the phase approaches it and never crosses it (and
the arm counts as stopped once the rate falls below a threshold). Joint accelerations
are ``q'' r^2 + q' r' r`` (``'`` = d/dz).

Resuming uses the same family in time (a phase-indexed profile cannot leave rest):
``r(t) = r_0 + (r_max - r_0) (s(t) - s(t_0)) / (1 - s(t_0))`` with
``s(t) = 1 / (1 + (1/eps_start) exp(-m_t (t - t_0)))``, long enough for the joint
acceleration limits.

The stop phase comes from a check of the remaining path of the whole arm
(:class:`~armadapt.adapt.path.PathCheck`, safe between waypoints too) against the
forecast: ``"time-indexed"`` (the arm at phase z meets the hand the forecast has there
at the time the arm would get there, resuming or cruising) or ``"conservative"`` (any
forecast position at any time). ``z_stop`` is where the first unsafe window starts,
backed off by ``safety_distance`` of arm motion along the path. Stopping is not always
the safer choice: when the forecast hand is on its way into the margin of the arm
held where it is (the person reaching for the very spot the arm is leaving), the arm
goes on ("escaping").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import checks
from ..errors import InputError
from ..obstacle import ObstacleSet
from ..prediction import Prediction
from .obstacles import exempt_pairs, path_obstacle_slack
from .path import PathCheck

CHECKS = ("time-indexed", "conservative")


def braking_phase(robot, dq, rate: float) -> float:
    """Phase the arm travels coming to rest from phase rate ``rate`` (1/s) along a path
    with phase derivative ``dq`` (|q'|, rad per unit phase) as fast as the joint
    acceleration and jerk limits allow (see :meth:`TemporalScaler._braking_distance`)."""
    dq = np.maximum(np.abs(dq), 1e-9)
    v = dq * rate
    a, j = robot.acceleration_limit, robot.jerk_limit
    return max(float(np.max((v * v / (2.0 * a) + v * a / (2.0 * j)) / dq)), 1e-6)


def logistic_sigma(z_bar, z_bar_c: float, m: float, eps_start: float, start: float = 1.0, end: float = 0.0):
    """Equation (5): the generalised logistic over the scaled phase ``z_bar``."""
    return start + (end - start) / (1.0 + (1.0 / eps_start) * np.exp(m * (z_bar_c - np.asarray(z_bar))))


def slope(gamma: float, eps_start: float, eps_stop: float) -> float:
    """Equation (10): the slope ``m`` for a slow-down of length ``gamma`` (z_bar units)."""
    return math.log(eps_stop * eps_start / (1.0 - eps_stop)) / (-gamma)


@dataclass(frozen=True)
class Deceleration:
    """A phase-indexed slow-down to rest at ``z_stop`` from ``r0`` at ``z0`` (phases)."""

    z0: float
    z_stop: float
    r0: float
    gamma: float  # z_bar units
    m: float
    eps_start: float
    eps_stop: float
    z_bar_c: float = field(init=False, repr=False)  # constants of the profile (set below)
    _norm: float = field(init=False, repr=False)

    def __post_init__(self):
        # constants of the profile, kept so that evaluating it stays cheap
        object.__setattr__(self, "z_bar_c", 100.0 * self.z_stop - self.gamma)
        object.__setattr__(self, "_norm", float(self._sigma(self.z0)) - self.eps_stop)

    def _sigma(self, z) -> np.ndarray:
        return logistic_sigma(100.0 * np.asarray(z, dtype=float), self.z_bar_c, self.m, self.eps_start)

    def rate(self, z):
        """Commanded phase rate (1/s) at phases ``z``; 0 from ``z_stop`` on."""
        z = np.asarray(z, dtype=float)
        r = self.r0 * (self._sigma(z) - self.eps_stop) / self._norm
        return np.where(z >= self.z_stop, 0.0, np.maximum(r, 0.0))

    def rate_slope(self, z):
        """d rate / d z (1/s per unit phase)."""
        z = np.asarray(z, dtype=float)
        u = (1.0 / self.eps_start) * np.exp(self.m * (self.z_bar_c - 100.0 * z))
        dsigma = -self.m * u / (1.0 + u) ** 2 * 100.0
        return np.where(z >= self.z_stop, 0.0, self.r0 * dsigma / self._norm)


@dataclass(frozen=True)
class Acceleration:
    """A time-indexed return from ``r0`` at time ``t0`` to ``r_max`` (1/s)."""

    t0: float
    r0: float
    r_max: float
    m_t: float  # 1/s
    eps_start: float

    def _s(self, t):
        return 1.0 / (1.0 + (1.0 / self.eps_start) * np.exp(-self.m_t * (np.asarray(t, dtype=float) - self.t0)))

    @property
    def _s0(self) -> float:
        return self.eps_start / (1.0 + self.eps_start)

    def rate(self, t):
        return self.r0 + (self.r_max - self.r0) * (self._s(t) - self._s0) / (1.0 - self._s0)

    def rate_dot(self, t):
        s = self._s(t)
        return (self.r_max - self.r0) * self.m_t * s * (1.0 - s) / (1.0 - self._s0)


@dataclass(frozen=True)
class TemporalPlan:
    """What :meth:`TemporalScaler.update` decided.

    ``status``: "cruise", "slowing", "stopped", "resuming", "hard_stop" (no room to
    slow down smoothly) or "escaping" (the forecast brings the hand to where the arm
    is, so stopping would be worse than going on). ``z_stop``: the stop phase (None without a conflict).
    ``accel_ratio``: the largest joint acceleration of the plan over its limit (> 1
    means a hard stop exceeds the limits).
    """

    status: str
    z_stop: float | None
    gamma: float | None
    accel_ratio: float
    conflict_phase: float | None = None


@dataclass(frozen=True, eq=False)
class RateSchedule:
    """The phase rate a :class:`TemporalScaler` hands out, frozen at one update: what a
    control loop evaluates every cycle while the next update is being planned elsewhere.

    ``profile``: a :class:`Deceleration` (indexed by phase), an :class:`Acceleration`
    (by time; ``table`` maps phases to its rates for callers that only know the phase),
    or None (a constant ``rate``). ``status`` and ``z_stop`` as in :class:`TemporalPlan`.
    """

    profile: Deceleration | Acceleration | None
    table: tuple[np.ndarray, np.ndarray] | None  # (phases, rates), increasing phases
    rate: float
    max_rate: float
    status: str
    z_stop: float | None
    blocked: bool = False  # a static obstacle is what the arm stops for (it will not leave)

    def phase_rate(self, phase: float) -> float:
        """Phase velocity (1/s, >= 0) at ``phase``."""
        profile = self.profile
        if phase >= 1.0:
            return 0.0
        if profile is None:
            return self.rate
        if type(profile) is Deceleration:
            if phase >= profile.z_stop:
                return 0.0
            if phase <= profile.z0:  # not there yet (the plan was made for a little later)
                return profile.r0
            # u / (1 + u) with u = exp(x) / eps_start, without overflow
            x = profile.m * (profile.z_bar_c - 100.0 * phase)
            share = 1.0 / (1.0 + profile.eps_start * math.exp(-x)) if x > -700.0 else 0.0
            return max(profile.r0 * (share - profile.eps_stop) / profile._norm, 0.0)
        if self.table is None:
            return self.max_rate
        zs, rs = self.table
        return float(np.interp(phase, zs, rs, right=self.max_rate))

    def rate_at(self, phase: float, time: float) -> float:
        """Phase velocity (1/s) at ``phase`` and ``time``: a slow-down is indexed by phase,
        a return to speed by time (it starts from rest)."""
        if type(self.profile) is Acceleration and phase < 1.0:
            return float(min(self.profile.rate(time), self.max_rate))
        return self.phase_rate(phase)


class TemporalScaler:
    """Slows the ProMP along its unchanged path to keep every link ``margin`` (m) clear.

    ``gamma_opt``: desired slow-down length in ``z_bar`` units (100 = the whole motion).
    ``max_rate``: nominal phase rate (default ``1 / promp.duration``).
    ``check``: "time-indexed" or "conservative" (module docstring).
    ``safety_distance``: m of arm motion kept between the stop and the first unsafe window.
    Hysteresis: once slowing or stopped, the arm resumes only after the whole path has
    been clear by ``margin + resume_band`` (m) for ``resume_after`` (s), so that a hand
    parked at the margin gives one stop and one resume, not a stutter.

    Used alone, :meth:`update` at each replan and :meth:`phase_rate` at each cycle (the
    caller integrating the phase) are safe: the scaler assumes the arm moves at the rate
    it last handed out; :meth:`sync` tells it otherwise.
    """

    def __init__(self, robot, promp, margin: float = 0.10, gamma_opt: float = 15.0, eps_start: float = 0.1,
                 eps_stop: float = 0.1, check: str = "time-indexed", safety_distance: float = 0.03,
                 n_checks: int = 30, max_rate: float | None = None, stop_threshold: float = 2e-3,
                 hold: float = 0.0, resume_band: float = 0.03, resume_after: float = 0.3, obstacles=(),
                 obstacle_margin: float = 0.02):
        if check not in CHECKS:
            raise InputError(f"check must be one of {CHECKS}, got {check!r}")
        who = "TemporalScaler"
        eps_start = checks.number(eps_start, "eps_start", low=0.0, high=1.0, low_open=True, high_open=True, owner=who)
        eps_stop = checks.number(eps_stop, "eps_stop", low=0.0, high=1.0, low_open=True, high_open=True, owner=who)
        gamma_opt = checks.number(gamma_opt, "gamma_opt", low=0.0, low_open=True, high=1e6, owner=who)
        margin = checks.distance(margin, "margin", owner=who)
        safety_distance = checks.distance(safety_distance, "safety_distance", owner=who)
        n_checks = checks.integer(n_checks, "n_checks", low=2, owner=who)
        if max_rate is not None:
            max_rate = checks.number(max_rate, "max_rate (1/s)", low=0.0, low_open=True, high=1e3, owner=who)
        stop_threshold = checks.number(stop_threshold, "stop_threshold", low=0.0, high=1.0, high_open=True,
                                       owner=who)
        hold = checks.duration(hold, "hold", owner=who)
        resume_band = checks.distance(resume_band, "resume_band", owner=who)
        resume_after = checks.duration(resume_after, "resume_after", owner=who)
        obstacle_margin = checks.distance(obstacle_margin, "obstacle_margin", owner=who)
        if tuple(promp.joint_names) != tuple(robot.joint_names):
            raise InputError("the ProMP's joints are not the robot's")
        self.robot, self.promp, self.margin = robot, promp, float(margin)
        self.gamma_opt, self.eps_start, self.eps_stop = float(gamma_opt), float(eps_start), float(eps_stop)
        self.check = check
        self.safety_distance = float(safety_distance)
        self.n_checks = int(n_checks)
        self.max_rate = float(max_rate) if max_rate is not None else 1.0 / promp.duration
        self.stop_threshold = float(stop_threshold)
        self.hold = float(hold)  # s the arm rests at the end of the motion (kept clear too)
        # static obstacles: slowing cannot go around them, but the arm stops before one
        self.obstacles = obstacles if isinstance(obstacles, ObstacleSet) else ObstacleSet(obstacles)
        self.obstacle_margin = float(obstacle_margin)
        self.exempt = exempt_pairs(robot, promp, self.obstacles, self.obstacle_margin)
        self.blocked = False  # the first conflict of the last check is a static obstacle
        self.resume_band, self.resume_after = float(resume_band), float(resume_after)
        self.reset()

    # ------------------------------------------------------------- state
    def reset(self, phase: float = 0.0, rate: float | None = None, time: float = 0.0) -> None:
        """Start (or restart) a motion at ``phase`` moving at ``rate`` (default nominal)."""
        self.phase = float(phase)
        self.rate = self.max_rate if rate is None else float(rate)
        self.time = float(time)
        self.status = "cruise" if self.rate >= self.max_rate else ("stopped" if self.rate == 0 else "resuming")
        self._profile: Deceleration | Acceleration | None = None
        self._table: tuple[np.ndarray, np.ndarray] | None = None
        self._clear_since: float | None = None  # when the path was first seen clear by the band
        self.last_plan = TemporalPlan(self.status, None, None, 0.0)

    def sync(self, phase: float, rate: float, time: float) -> None:
        """Tell the scaler where the arm really is (when a caller integrates the phase
        itself, e.g. under an extra speed cap); the profile is kept."""
        self.phase = max(self.phase, float(phase))
        self.rate = float(rate)
        self.time = max(self.time, float(time))

    # -------------------------------------------------------------- plan
    def update(self, phase: float, weights, prediction: Prediction) -> TemporalPlan:
        """Replan the velocity profile from the forecast (see the module docstring)."""
        if not (np.isfinite(phase) and 0.0 <= phase <= 1.0):
            raise InputError(f"phase must be in [0, 1], got {phase}")
        self.phase = max(self.phase, float(phase))  # the phase never goes backwards
        self.time = max(self.time, prediction.t0)  # the scaler's clock: when the arm is at phase
        weights = np.asarray(weights, dtype=float)
        conflict, slack = self._check_path(self.phase, weights, prediction)
        if conflict is None and self.status in ("slowing", "stopped", "hard_stop"):
            # hysteresis: stay on the stop until the path is clear by the band, for a while
            self._clear_since = self._clear_since if slack >= self.resume_band else None
            if slack >= self.resume_band and self._clear_since is None:
                self._clear_since = self.time
            if self._clear_since is None or self.time - self._clear_since < self.resume_after:
                conflict = self.last_plan.z_stop if self.last_plan.z_stop is not None else self.phase
        else:
            self._clear_since = None
        moving = self.rate > 0.5 * self.max_rate
        if conflict is not None and not self.blocked and moving and self._hand_coming(weights, prediction):
            # the hand is coming to where the arm is: stopping here is worse than going on
            # (a decision for an arm still under way; one at rest stays put)
            plan = self._plan_resume(weights)
            plan = TemporalPlan("escaping", None, None, plan.accel_ratio, conflict)
        elif conflict is None:
            plan = self._plan_resume(weights)
        else:
            z_stop = self.stop_phase(conflict, weights)
            held = self.last_plan.z_stop
            if held is not None and self.status in ("slowing", "stopped", "hard_stop"):
                # while the conflict lasts the stop only moves closer: a finer check near
                # the arm must not eat up the safety distance
                z_stop = min(z_stop, held)
            # but no closer than the arm can stop (its braking distance at the limits)
            z_stop = max(z_stop, self.phase + (self._braking_distance(weights) if self.rate > 0.0 else 0.0))
            plan = self._plan_stop(weights, z_stop)
            plan = TemporalPlan(plan.status, plan.z_stop, plan.gamma, plan.accel_ratio, conflict)
        self.last_plan = plan
        self.status = plan.status
        return plan

    def _hand_coming(self, weights, prediction: Prediction, approach: float = 0.05) -> bool:
        """Whether the forecast brings the hand into the margin of the arm held where it
        is, coming at least ``approach`` m closer than it is now (a hand already there
        and staying is a reason to stop, one on its way to this very spot is not). The
        forecast's mean path is what counts: a cloud that only spreads (a hand at rest,
        or one whose goals are not learned yet) is not a hand on its way."""
        if prediction.n_steps == 0:
            return False
        q = self.promp.trajectory(weights, [self.phase])
        caps = self.robot.capsule_clearance
        mean = prediction.mean_chain()  # (S, P, 3): the mean of each sphere along the arm
        radii = np.tile(prediction.radii, prediction.n_steps)
        later = caps.nearest(q, mean.reshape(-1, 3), radii, 1, False).min
        now = caps.nearest(q, mean[0], prediction.radii, 1, False).min
        return later < self.margin and later < now - approach

    def _check_path(self, phase: float, weights, prediction: Prediction) -> tuple[float | None, float]:
        """(first unsafe window start or None, smallest slack of the remaining path)."""
        if phase >= 1.0:
            return None, float("inf")
        if self.check == "conservative":
            chains = prediction.points.reshape(-1, prediction.n_parts, 3)  # every particle's arm at any time
            remaining = (1.0 - phase) / self.max_rate + 1.0
            prediction = Prediction.static(chains, prediction.radii, prediction.t0, horizon=remaining,
                                           dt=max(remaining / 10, 0.05))
            timing = self.max_rate
        else:
            timing = self._arrival(phase, self.time)
        check = PathCheck(self.robot, self.promp, self.margin, phase, prediction, timing, self.n_checks,
                          hold=self.hold)
        slack = check.clearance(weights, nearest=1).slack
        worst = slack.min(axis=1)
        bad = np.flatnonzero(worst < 0.0)
        conflict = float(check.window[bad[0], 0]) if len(bad) else None
        hit, spare = path_obstacle_slack(self.robot, self.promp, weights, phase, self.obstacles,
                                         self.obstacle_margin, self.exempt)
        self.blocked = hit is not None and (conflict is None or hit <= conflict)  # a static obstacle comes first
        if self.blocked:
            conflict = hit
        return conflict, float(min(worst.min(), spare))

    def stop_phase(self, conflict: float, weights) -> float:
        """``conflict`` backed off by ``safety_distance`` of arm motion along the path."""
        dq = np.abs(self.promp.trajectory(weights, [conflict], 1)[0])  # rad per unit phase
        speed = float(np.max(self.robot.displacement_bound @ dq))  # m per unit phase, any point
        back = self.safety_distance / max(speed, 1e-6)
        return max(conflict - back, self.phase)

    def _plan_stop(self, weights, z_stop: float) -> TemporalPlan:
        """A slow-down to rest at ``z_stop`` (no closer than the braking distance)."""
        if self.rate <= self.stop_threshold * self.max_rate:
            self._set(None, 0.0)
            return TemporalPlan("stopped", z_stop, None, 0.0)
        room = max(100.0 * (z_stop - self.phase), 1e-6)
        gamma = min(self.gamma_opt, room * (1.0 - 1e-9))
        ratio = self._decel_ratio(weights, z_stop, gamma)
        while ratio > 1.0 and gamma < room * 0.999:  # gentler where there is room for it
            gamma = min(gamma * 1.5, room * (1.0 - 1e-9))
            ratio = self._decel_ratio(weights, z_stop, gamma)
        self._set(self._deceleration(z_stop, gamma), self.rate)
        hard = ratio > 1.0 or z_stop - self.phase <= 1.05 * self._braking_distance(weights)
        return TemporalPlan("hard_stop" if hard else "slowing", z_stop, gamma, ratio)

    def _braking_distance(self, weights) -> float:
        """Phase travelled braking as hard as the joint limits allow: for each joint,
        moving at ``v = |q_i'| r`` with acceleration and jerk limits ``a``, ``j``, the stop
        takes at most ``v^2 / (2 a) + v a / (2 j)`` rad (the deceleration has to build up),
        i.e. that over ``|q_i'|`` in phase; the largest over the joints."""
        return braking_phase(self.robot, np.abs(self.promp.trajectory(weights, [self.phase], 1)[0]), self.rate)

    def _deceleration(self, z_stop: float, gamma: float) -> Deceleration:
        return Deceleration(self.phase, z_stop, self.rate, gamma, slope(gamma, self.eps_start, self.eps_stop),
                            self.eps_start, self.eps_stop)

    def _decel_ratio(self, weights, z_stop: float, gamma: float) -> float:
        """Largest |joint acceleration| / limit along the slow-down."""
        profile = self._deceleration(z_stop, gamma)
        z = np.linspace(self.phase, z_stop, 40, endpoint=False)
        r, dr = profile.rate(z), profile.rate_slope(z)
        q1 = self.promp.trajectory(weights, z, 1)
        q2 = self.promp.trajectory(weights, z, 2)
        qdd = q2 * (r * r)[:, None] + q1 * (dr * r)[:, None]
        return float(np.max(np.abs(qdd) / self.robot.acceleration_limit))

    def _plan_resume(self, weights) -> TemporalPlan:
        if self.rate >= self.max_rate * (1.0 - 1e-6):
            self._set(None, self.max_rate)
            return TemporalPlan("cruise", None, None, 0.0)
        if isinstance(self._profile, Acceleration):
            return TemporalPlan("resuming", None, None, self.last_plan.accel_ratio)
        profile, ratio = self._acceleration(weights)
        self._set(profile, self.rate)
        return TemporalPlan("resuming", None, None, ratio)

    def _acceleration(self, weights) -> tuple[Acceleration, float]:
        """The resume profile: ``gamma_opt`` long at the nominal rate, longer if the
        joint accelerations need it (peak phase acceleration is ``(r_max - r0) m_t / 4``)."""
        z = np.linspace(self.phase, 1.0, 30)
        q1 = np.abs(self.promp.trajectory(weights, z, 1)).max(axis=0)
        q2 = np.abs(self.promp.trajectory(weights, z, 2)).max(axis=0)
        a_max = self.robot.acceleration_limit
        spare = np.maximum(a_max - q2 * self.max_rate**2, 0.05 * a_max)
        rdot_max = float(np.min(spare / np.maximum(q1, 1e-9)))
        growth = math.log((1.0 - self.eps_stop) / (self.eps_start * self.eps_stop))
        duration = max((self.gamma_opt / 100.0) / self.max_rate, 1e-3)
        s0 = self.eps_start / (1.0 + self.eps_start)
        dr = self.max_rate - self.rate
        m_t = growth / duration
        if dr * m_t / 4.0 / (1.0 - s0) > rdot_max:
            m_t = rdot_max * 4.0 * (1.0 - s0) / max(dr, 1e-12)
        profile = Acceleration(self.time, self.rate, self.max_rate, m_t, self.eps_start)
        peak = dr * m_t / 4.0 / (1.0 - s0)
        ratio = float(np.max((q2 * self.max_rate**2 + q1 * peak) / a_max))
        return profile, ratio

    def _arrival(self, phase: float, t0: float):
        """When the arm reaches later phases if it resumes or cruises from now."""
        if self.rate >= self.max_rate * (1.0 - 1e-6):
            return lambda z: t0 + (np.asarray(z) - phase) / self.max_rate
        profile = self._profile if isinstance(self._profile, Acceleration) else None
        if profile is None:
            profile = Acceleration(t0, self.rate, self.max_rate, math.log((1 - self.eps_stop) / (
                self.eps_start * self.eps_stop)) / max((self.gamma_opt / 100.0) / self.max_rate, 1e-3),
                self.eps_start)
        t = t0 + np.linspace(0.0, 3.0 / max(profile.m_t, 1e-3) + (1.0 - phase) / self.max_rate, 200)
        r = profile.rate(t)
        z = phase + np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))])
        return lambda zz: np.interp(np.asarray(zz), z, t, right=t[-1] + 1.0)

    def _set(self, profile, rate: float) -> None:
        self._profile = profile
        self.rate = float(rate)
        self._table = None
        if isinstance(profile, Acceleration):
            t = self.time + np.linspace(0.0, 8.0 / max(profile.m_t, 1e-3), 256)
            r = profile.rate(t)
            z = self.phase + np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))])
            z.flags.writeable = r.flags.writeable = False  # shared by the schedules handed out
            self._table = (z, r)

    # ------------------------------------------------------------ motion
    def schedule(self) -> RateSchedule:
        """The current profile, frozen (for a control loop that evaluates it elsewhere)."""
        return RateSchedule(self._profile, self._table, self.rate, self.max_rate, self.status,
                            self.last_plan.z_stop, self.blocked)

    def phase_rate(self, phase: float) -> float:
        """Phase velocity (1/s, >= 0) at ``phase`` under the current profile; the scaler
        takes it that the arm is there and moves at this rate from now on."""
        rate = self.schedule().phase_rate(phase)
        self.phase, self.rate = max(self.phase, float(phase)), rate
        return rate

    def rate_at(self, phase: float, time: float) -> float:
        """Phase velocity (1/s) at ``phase`` and ``time``: the slow-down is indexed by
        phase, the return to speed by time (it starts from rest); as :meth:`phase_rate`,
        the scaler takes it that the arm moves at this rate from here."""
        rate = self.schedule().rate_at(phase, time)
        self.phase, self.rate = max(self.phase, float(phase)), rate
        self.time = max(self.time, float(time))
        return rate

    def advance(self, dt: float) -> tuple[float, float, float]:
        """Move ``dt`` seconds along the profile; returns (phase, rate, d rate / dt)."""
        if dt <= 0:
            return self.phase, self.rate, 0.0
        profile = self._profile
        if isinstance(profile, Acceleration):
            t0, t1 = self.time, self.time + dt
            r0, r1, rm = profile.rate(t0), profile.rate(t1), profile.rate(0.5 * (t0 + t1))
            self.phase = min(self.phase + dt * (r0 + 4.0 * rm + r1) / 6.0, 1.0)
            self.time = t1
            self.rate = float(r1)
            rate_dot = float(profile.rate_dot(t1))
            if self.rate >= self.max_rate * (1.0 - 1e-4):
                self._set(None, self.max_rate)
                self.status = "cruise"
        elif isinstance(profile, Deceleration):
            self.phase = self._rk4_phase(profile, dt)
            self.time += dt
            self.rate = float(profile.rate(self.phase))
            rate_dot = float(profile.rate_slope(self.phase) * self.rate)
            if self.rate < self.stop_threshold * self.max_rate:
                self._set(None, 0.0)
                self.status = "stopped"
                rate_dot = 0.0
        else:
            self.phase = min(self.phase + dt * self.rate, 1.0)
            self.time += dt
            rate_dot = 0.0
        if self.phase >= 1.0:
            self._set(None, 0.0)
            rate_dot = 0.0
        return self.phase, self.rate, rate_dot

    def _rk4_phase(self, profile: Deceleration, dt: float, substeps: int = 4) -> float:
        z = self.phase
        h = dt / substeps
        for _ in range(substeps):
            k1 = float(profile.rate(z))
            k2 = float(profile.rate(z + 0.5 * h * k1))
            k3 = float(profile.rate(z + 0.5 * h * k2))
            k4 = float(profile.rate(z + h * k3))
            z = min(z + h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0, profile.z_stop)
        return z
