"""The command stream: jerk-limited, continuous, inside every joint limit, at any rate.

A real arm's controller (a Franka Panda at 1 kHz) checks the finite differences of what
it is sent against its velocity, acceleration and jerk limits, and faults on a jump. So
the adapter never sends its plan directly: :class:`JerkLimitedOutput` tracks it with
Ruckig, the online trajectory generator MoveIt 2 and Franka's examples use. Each cycle
of length ``dt`` Ruckig plans a time-optimal trajectory from the current commanded
state ``(q, qd, qdd)`` to the plan's state at the cycle's phase, within

    lower <= q <= upper,  |qd| <= v_max,  |qdd| <= a_max,  |qddd| <= j_max

(each scaled by ``headroom``, so that sampled finite differences keep a little slack),
and the command is that trajectory's state ``dt`` later. Position, velocity and
acceleration are therefore continuous and the jerk bounded at every cycle, across plan
hand-overs, stops and motion changes; ``brake`` brings the arm to rest as fast as the
limits allow (velocity control to zero). Averages of bounded derivatives are bounded,
so the finite differences of the commands stay within the limits too.

Ruckig alone aims at a state that stands still, and behind a moving target it may back
off for a run-up (a UR5's command fell 0.58 rad behind its plan that way). So while the
command can, it *follows* the target: the target plus an error brought to rest by a
second Ruckig within what the target leaves of the limits
(:meth:`JerkLimitedOutput._follow`), every step checked against the limits and the
controller's finite differences (its own and the next cycle's, whatever that does), the
error carried over plan hand-overs (:meth:`JerkLimitedOutput.rebase`). Where that sum
would need more jerk than the limits give (a target whose acceleration steps, as where
the phase ends a braking), the command is the cubic nearest to it within them, checked
the same way; anything else is Ruckig's.

Every command is checked before it leaves (the last line of defence): finite, inside
the position limits, with velocity and acceleration inside theirs; anything corrected is
reported (``corrected``). A followed command is checked by the follow itself, against
the target's bounds, which lie inside those limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import ruckig

from .errors import InputError

HEADROOM = 0.98  # share of each limit Ruckig may use
# share of the jerk headroom the error of a followed command may use to come to rest (its
# velocity and acceleration get what the target leaves of FOLLOW_BAND, each cycle). With
# a symmetric room for all three, a hand parked on a UR5's path left the command 0.44 rad
# behind its plan at 0.08 of the headroom, 0.18 rad at 0.75 and 0.09 rad at 0.5; an
# error that had left that room was given to the plain Ruckig and on a Panda fell
# 0.44 rad behind (0.002 rad with the room the target leaves)
ERROR_SHARE = 0.5
# share of the jerk limit the jerk differences two cycles after a followed step keep
# (JerkLimitedOutput._step; at the limit itself the bound is reached to 3e-13)
AFTER_FOLLOW_JERK = 0.99
_BEYOND_BAND, _ON_TARGET, _OFF_TARGET = 0, 1, 2  # what _error_start finds
CUBIC_ROUNDING = 1e-6  # of the jerk limit a nearest cubic keeps below it (see _nearest_cubic)
FOLLOW_BAND = 0.94  # of each velocity and acceleration limit a followed error brings the command back to
# Tracking (position interface), each joint on its own time-optimal course: synchronised,
# every joint waited for the slowest one's arrival and fell behind its own target (in
# hybrid mode on the UR5 0.09 rad behind, on the SO-101 0.10 rad; on their own 4 and
# 3 mrad). Braking (velocity interface), the joints come to rest together: the slowest
# one sets the time of the stop either way, and together they stop along their direction.
_SYNC = {ruckig.ControlInterface.Position: (ruckig.Synchronization.No, ruckig.Synchronization.Time),
         ruckig.ControlInterface.Velocity: (ruckig.Synchronization.Time, ruckig.Synchronization.No)}


@dataclass(frozen=True)
class Output:
    """One cycle's command: ``q`` (rad), ``qd`` (rad/s), ``qdd`` (rad/s^2); ``corrected``:
    the last line of defence had to change it."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    corrected: bool = False


class JerkLimitedOutput:
    """Tracks a moving target state under the robot's limits (module docstring)."""

    def __init__(self, robot, q0, headroom: float = HEADROOM):
        if not 0.0 < headroom <= 1.0:
            raise InputError(f"headroom must be in (0, 1], got {headroom}")
        self.robot = robot
        self.nq = robot.nq
        self.v_max = robot.velocity_limit * headroom
        self.a_max = robot.acceleration_limit * headroom
        self.j_max = robot.jerk_limit * headroom
        self.lower, self.upper = np.asarray(robot.lower), np.asarray(robot.upper)
        self._otg = ruckig.Ruckig(self.nq, 1e-3)  # one generator: each cycle sets its own period
        self._inp = ruckig.InputParameter(self.nq)
        self._out = ruckig.OutputParameter(self.nq)
        self._inp.max_velocity = self.v_max.tolist()
        self._inp.max_acceleration = self.a_max.tolist()
        self._inp.max_jerk = self.j_max.tolist()
        self._inp.max_position = self.upper.tolist()
        self._inp.min_position = self.lower.tolist()
        # the error generator: its velocity and acceleration bounds are what the target
        # leaves of the band each cycle (_error_bounds), its jerk a share of the limit
        self._err_otg = ruckig.Ruckig(self.nq, 1e-3)
        self._err_inp = ruckig.InputParameter(self.nq)
        self._err_out = ruckig.OutputParameter(self.nq)
        self._err_inp.max_jerk = (robot.jerk_limit * ERROR_SHARE * headroom).tolist()
        self._err_bounds = np.empty((4, self.nq))
        self._offset = np.empty(3 * self.nq)  # the command's offset from last cycle's target
        self._residual = np.empty(self.nq)  # of the last followed step (see _step)
        self._err_inp.synchronization = ruckig.Synchronization.No
        zero = [0.0] * self.nq
        self._err_inp.target_position, self._err_inp.target_velocity = zero, zero
        self._err_inp.target_acceleration = zero
        self._last_target: np.ndarray | None = None  # the target state followed last cycle
        self.following = 0  # cycles given by following the target (the rest: Ruckig toward it)
        self._target_lo = np.concatenate([self.lower, -self.v_max, -self.a_max])
        self._target_hi = np.concatenate([self.upper, self.v_max, self.a_max])
        # the error comes to rest where the target keeps FOLLOW_BAND of the limits
        band = FOLLOW_BAND / headroom
        self._band = np.concatenate([self.v_max * band, self.a_max * band])
        # after a followed step, what it leaves the next two steps' jerk (see _step)
        self._after_follow: tuple[np.ndarray, int] | None = None
        rob = self.robot
        self._limit_lo = np.concatenate([rob.lower, -rob.velocity_limit, -rob.acceleration_limit])
        self._limit_hi = np.concatenate([rob.upper, rob.velocity_limit, rob.acceleration_limit])
        self.reset(q0)
        # load the compiled per-cycle kernels now, not in the first control cycle
        _target_state(self.q, self.qd, self.qdd, 1.0, 0.0, self._target_lo, self._target_hi, np.empty(3 * self.nq))
        _bounded(self._state.copy(), self._limit_lo, self._limit_hi)
        _error_start(self._state, self._state, self._state, self._band, self._offset, self._err_bounds, self.nq)
        _accept_followed(self._state.copy(), self._state, self._state, self._history, self._target_lo,
                         self._target_hi, self.v_max, self.a_max, self.j_max, 1e-3, self.nq, self._residual)

    def reset(self, q, qd=None, qdd=None) -> None:
        """Start from the state ``(q, qd, qdd)`` (default at rest)."""
        n = self.nq
        zero = np.zeros(n)
        self._last_target = None
        self._after_follow = None
        self._state = None
        self._set(np.concatenate([np.array(q, dtype=float), zero if qd is None else np.array(qd, dtype=float),
                                  zero if qdd is None else np.array(qdd, dtype=float)]))

    def _set(self, state: np.ndarray) -> None:
        """The current state (3 nq,) = (q, qd, qdd); ``q``, ``qd``, ``qdd`` are views of it
        (a new array every cycle: a command handed out never changes)."""
        n = self.nq
        previous = self._state
        if previous is None:
            self._history = np.tile(state[:n], (2, 1))  # (the last command, the one before)
        else:
            self._history[1] = self._history[0]
            self._history[0] = previous[:n]
        self._state = state
        self.q, self.qd, self.qdd = state[:n], state[n:2 * n], state[2 * n:]

    @property
    def at_rest(self) -> bool:
        return bool(np.all(np.abs(self.qd) < 1e-6) and np.all(np.abs(self.qdd) < 1e-4))

    def track(self, dt: float, q, qd, qdd, rate: float = 1.0, rate_dot: float = 0.0) -> Output:
        """Move ``dt`` s toward the target state ``(q, qd, qdd)`` (clipped into the limits);
        a target that is not finite is never followed: the arm brakes, and says so.

        With ``rate`` and ``rate_dot`` the target is a path's state at a moving phase:
        ``qd`` and ``qdd`` are then ``dq/dz`` and ``d2q/dz2``, and the target velocity and
        acceleration ``q' r`` and ``q'' r^2 + q' r'`` (formed in the same compiled call)."""
        return self._track(dt, kernel_vector(q), kernel_vector(qd), kernel_vector(qdd), float(rate), float(rate_dot))

    def track_plan(self, dt: float, state: np.ndarray, rate: float, rate_dot: float) -> Output:
        """:meth:`track` of a path's state ``state`` (3, nq) = ``q, dq/dz, d2q/dz2``, a
        float C array as the adapter's compiled plan evaluation makes it (the control
        cycle's call: no conversion of its rows)."""
        return self._track(dt, state[0], state[1], state[2], float(rate), float(rate_dot))

    def _track(self, dt: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, rate: float,
               rate_dot: float) -> Output:
        target = np.empty(3 * self.nq)
        clipped = _target_state(q, qd, qdd, rate, rate_dot, self._target_lo, self._target_hi, target)
        if clipped < 0:
            self._last_target = None
            cmd = self.brake(dt)
            return Output(cmd.q, cmd.qd, cmd.qdd, corrected=True)
        # a target clipped into the limits is no longer a trajectory (its position moves
        # faster than its velocity says): it is not followed exactly
        followed = self._follow(dt, target) if clipped == 0 else None
        self._last_target = target if clipped == 0 else None
        if followed is not None:
            self.following += 1
            self._after_follow = (self._residual, 0)  # filled by _accept_followed
            self._set(followed)
            # checked already: _accept_followed keeps it finite and inside the target's
            # bounds, which lie inside the limits the last line of defence holds
            return Output(self.q, self.qd, self.qdd)
        n = self.nq
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Position
        values = target.tolist()
        inp.target_position, inp.target_velocity, inp.target_acceleration = values[:n], values[n:2 * n], values[2 * n:]
        return self._step(dt)

    def rebase(self, q, qd, qdd, rate: float = 1.0, rate_dot: float = 0.0) -> None:
        """The plan under the target changed: ``(q, qd, qdd)`` (as for :meth:`track`) is
        the new plan's state where last cycle's target was (its phase, rate and rate
        change), so that the command's offset from the target carries over the hand-over
        and no step of the new plan reaches the command."""
        self._rebase(kernel_vector(q), kernel_vector(qd), kernel_vector(qdd), float(rate), float(rate_dot))

    def rebase_plan(self, state: np.ndarray, rate: float, rate_dot: float) -> None:
        """:meth:`rebase` to a path's state ``state`` (3, nq), as :meth:`track_plan` takes it."""
        self._rebase(state[0], state[1], state[2], float(rate), float(rate_dot))

    def _rebase(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, rate: float, rate_dot: float) -> None:
        target = np.empty(3 * self.nq)
        ok = _target_state(q, qd, qdd, rate, rate_dot, self._target_lo, self._target_hi, target) >= 0
        self._last_target = target if ok else None

    def _follow(self, dt: float, target: np.ndarray) -> np.ndarray | None:
        """The command as the target plus an error brought to rest at zero (the new state,
        3 nq), or None where that would leave a limit.

        Ruckig aims at a state that stands still. Behind a target that moves, it plans to
        arrive where the target is now with the target's velocity, and where that is too
        close, it first backs off for a run-up: on a UR5 in hybrid mode the command
        accelerated at its limit against the target's acceleration for 0.3 s and fell
        0.58 rad behind the plan. So the command is ``target + e``: the error ``e`` (the
        offset from last cycle's target, carried over hand-overs by :meth:`rebase`) is
        brought to rest at zero by a second Ruckig whose velocity and acceleration keep
        the sum inside ``FOLLOW_BAND`` of the limits (or no further out than it is;
        :func:`_error_bounds`; the error's jerk keeps ``ERROR_SHARE`` of the limit), while
        the target keeps inside the band. The sum is kept only if it is inside the
        limits, its step keeps the jerk limits, and its finite differences and the next
        cycle's (whichever step within the limits follows) keep what the controller
        checks (:func:`_within`); else the plain Ruckig toward the target decides this
        cycle (a target beyond the band, one that switched, as at a motion's end, or a
        first cycle)."""
        if self._last_target is None:
            return None
        n = self.nq
        offset, bounds = self._offset, self._err_bounds
        start = _error_start(self._state, self._last_target, target, self._band, offset, bounds, n)
        if start == _BEYOND_BAND:
            return None
        if start == _ON_TARGET:  # an error at rest at zero stays there: Ruckig would answer zeros
            self._err_otg.reset()  # (and compute afresh next time, as after a call with zeros)
            state = np.zeros(3 * n)
        else:
            state = self._error_step(dt, offset, bounds)
            if state is None:
                return None
        if _accept_followed(state, target, self._state, self._history, self._target_lo, self._target_hi, self.v_max,
                            self.a_max, self.j_max, dt, n, self._residual):
            return state
        return None

    def _error_step(self, dt: float, offset: np.ndarray, bounds: np.ndarray) -> np.ndarray | None:
        """The error (3 nq,) ``dt`` after ``offset``, brought toward rest at zero within
        ``bounds`` by the error's Ruckig; None where it has no answer."""
        n = self.nq
        err = offset.tolist()
        inp, out = self._err_inp, self._err_out
        v_lo, v_hi, a_lo, a_hi = bounds.tolist()
        inp.min_velocity, inp.max_velocity, inp.min_acceleration, inp.max_acceleration = v_lo, v_hi, a_lo, a_hi
        inp.current_position, inp.current_velocity, inp.current_acceleration = err[:n], err[n:2 * n], err[2 * n:]
        self._err_otg.delta_time = dt
        try:
            result = self._err_otg.update(inp, out)
        except ruckig.RuckigError:
            return None
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            return None
        return np.array(out.new_position + out.new_velocity + out.new_acceleration)

    def brake(self, dt: float) -> Output:
        """Move ``dt`` s of coming to rest as fast as the limits allow."""
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.target_velocity = [0.0] * self.nq
        inp.target_acceleration = [0.0] * self.nq
        return self._step(dt)

    def hold(self) -> Output:
        """The current state, unchanged (an arm at rest stays at rest)."""
        return Output(self.q.copy(), self.qd.copy(), self.qdd.copy())

    def _step(self, dt: float) -> Output:
        """One Ruckig step from the current state (tracking or braking).

        The controller's jerk difference two cycles after a followed step,
        ``q_3 - 3 q_2 + 3 q_1 - q_0`` (``q_1`` the followed command), is

            c + int_0^{2 dt} w(t) j(t) dt,   c = q_1 - q_0 - v_1 dt + a_1 dt^2 / 2,
            w(t) >= 0,  int_0^dt w = 2/3 dt^3,  int_dt^{2 dt} w = 1/6 dt^3,

        for the jerk ``j`` of the next two steps: a followed step need not be one cubic,
        so ``c`` may be up to its whole share. Those two steps therefore keep their jerk
        within ``6/5 (J - |c| / dt^3)`` (``J``: ``AFTER_FOLLOW_JERK`` of the limit), which
        holds that difference within ``J`` whatever they do (without it a UR5's 100 Hz
        stream came to 1.003 times its jerk limit where two Ruckig steps followed
        followed ones; refusing to follow such steps left the command 0.26 rad behind
        its plan)."""
        n = self.nq
        inp = self._inp
        values = self._state.tolist()
        inp.current_position, inp.current_velocity = values[:n], values[n:2 * n]
        inp.current_acceleration = values[2 * n:]
        capped = self._after_follow is not None
        if capped:
            residual, steps = self._after_follow
            cap = np.clip(1.2 * (AFTER_FOLLOW_JERK * self.robot.jerk_limit - residual), 0.05 * self.j_max, self.j_max)
            inp.max_jerk = cap.tolist()
            self._after_follow = (residual, steps + 1) if steps < 1 else None
        state = self._solve(dt)
        if capped:
            inp.max_jerk = self.j_max.tolist()
        if state is None:  # Ruckig failed even without synchronisation: brake each joint on its own
            state = np.concatenate(self._fallback_brake(dt))
        cmd = self._checked(state)
        self._set(state)
        return cmd

    def _solve(self, dt: float) -> np.ndarray | None:
        """One Ruckig step, the new state (3 nq,), with the interface's synchronisation
        first and the other if that has no numerical solution (see ``_SYNC``)."""
        inp, out = self._inp, self._out
        self._otg.delta_time = dt  # a real clock's periods differ by a little every cycle
        for sync in _SYNC[inp.control_interface]:
            inp.synchronization = sync
            try:
                result = self._otg.update(inp, out)
            except ruckig.RuckigError:  # raised on rare numerical corner cases
                continue
            if result in (ruckig.Result.Working, ruckig.Result.Finished):
                return np.array(out.new_position + out.new_velocity + out.new_acceleration)
        return None

    def _fallback_brake(self, dt: float):
        """Each joint's acceleration driven toward braking (or to zero at rest) within the
        jerk limit, integrated exactly over ``dt`` (piecewise constant jerk)."""
        want = np.where(np.abs(self.qd) > 1e-9, -np.sign(self.qd) * self.a_max, 0.0)
        jerk = np.clip((want - self.qdd) / dt, -self.j_max, self.j_max)
        qdd = self.qdd + jerk * dt
        qd = self.qd + self.qdd * dt + 0.5 * jerk * dt * dt
        crossed = np.sign(qd) != np.sign(self.qd)  # do not brake through zero into reverse
        qd = np.where(crossed & (np.abs(self.qd) > 0), 0.0, qd)
        qdd = np.where(crossed, 0.0, qdd)
        q = self.q + self.qd * dt + 0.5 * self.qdd * dt * dt + jerk * dt**3 / 6.0
        return q, qd, qdd

    def _checked(self, state: np.ndarray) -> Output:
        """The last line of defence, in place on ``state`` (3 nq,): finite and inside every
        limit, or corrected and said so."""
        n = self.nq
        found = _bounded(state, self._limit_lo, self._limit_hi)
        if found < 0:  # never send NaN: hold the last good position, at rest
            state[:] = 0.0
            state[:n] = self.q
        return Output(state[:n], state[n:2 * n], state[2 * n:], corrected=found != 0)


def kernel_vector(x) -> np.ndarray:
    """``x`` as the one vector type the compiled kernels are loaded for (float, 1-D,
    contiguous, writable): ``x`` itself if it is one already, else a copy (another type
    would be compiled in the control cycle)."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.ndim == 1 and x.flags.c_contiguous \
            and x.flags.writeable:
        return x
    return np.array(x, dtype=float).ravel()


@numba.njit(cache=True, nogil=True)
def _bounded(state, lo, hi):  # pragma: no cover - compiled
    """-1 if ``state`` holds a value that is not finite (then unchanged); else 1 if it had
    to be clipped into ``[lo, hi]`` (in place), 0 if it was inside."""
    for i in range(state.shape[0]):
        if not np.isfinite(state[i]):
            return -1
    found = 0
    for i in range(state.shape[0]):
        if state[i] < lo[i]:
            state[i], found = lo[i], 1
        elif state[i] > hi[i]:
            state[i], found = hi[i], 1
    return found


@numba.njit(cache=True, nogil=True)
def _target_state(q, dq, ddq, rate, rate_dot, lo, hi, out):  # pragma: no cover - compiled
    """``out`` (3 nq,) = ``(q, dq r, ddq r^2 + dq r')`` clipped into ``[lo, hi]``; -1 if any
    of it is not finite (see :meth:`JerkLimitedOutput.track`)."""
    n = q.shape[0]
    for i in range(n):
        out[i] = q[i]
        out[n + i] = dq[i] * rate
        out[2 * n + i] = ddq[i] * rate * rate + dq[i] * rate_dot
    return _bounded(out, lo, hi)


@numba.njit(cache=True, nogil=True)
def _cubic_residual(state, before, dt, n):  # pragma: no cover - compiled
    """``|q1 - q0 - v1 dt + a1 dt^2 / 2| / dt^3`` (n,) of the step from ``before`` to
    ``state`` (3 n,): how far its positions are from one cubic through its end state, in
    units of jerk (see :meth:`JerkLimitedOutput._step`)."""
    out = np.empty(n)
    for i in range(n):
        out[i] = abs(state[i] - before[i] - state[n + i] * dt + 0.5 * state[2 * n + i] * dt * dt) / (dt * dt * dt)
    return out


@numba.njit(cache=True, nogil=True)
def _error_bounds(offset, target, band, out, n):  # pragma: no cover - compiled
    """The error's velocity and acceleration bounds that keep ``target + error`` inside
    ``band`` (2 n,: velocity, acceleration), ``-band - target <= error <= band - target``,
    widened to hold the error ``offset`` (3 n,) as it is (a command that came to its
    target by the plain Ruckig may be outside them: it comes back in), into ``out``
    (4, n: velocity low and high, acceleration low and high). False where the target
    itself is not inside the band (no error at rest keeps the sum inside it)."""
    for i in range(n):
        for k in range(2):
            b, t, e = band[k * n + i], target[(k + 1) * n + i], offset[(k + 1) * n + i]
            if abs(t) >= b:
                return False
            out[2 * k, i], out[2 * k + 1, i] = min(-b - t, e), max(b - t, e)
    return True


@numba.njit(cache=True, nogil=True)
def _error_start(state, last_target, target, band, offset, bounds, n):  # pragma: no cover - compiled
    """``offset`` (3 n,) = ``state - last_target``, the command's offset from last cycle's
    target, and ``bounds`` from it as :func:`_error_bounds`: ``_BEYOND_BAND`` where that
    says no, else ``_ON_TARGET`` where the offset is zero, else ``_OFF_TARGET``."""
    zero = True
    for i in range(3 * n):
        offset[i] = state[i] - last_target[i]
        zero = zero and offset[i] == 0.0
    if not _error_bounds(offset, target, band, bounds, n):
        return _BEYOND_BAND
    return _ON_TARGET if zero else _OFF_TARGET


@numba.njit(cache=True, nogil=True)
def _accept_followed(error, target, before, history, lo, hi, v_max, a_max, j_max, dt, n,
                     residual):  # pragma: no cover - compiled
    """The followed step from ``before``: ``error`` (3 n,) becomes ``target + error`` in
    place if that is :func:`_within` the limits, else the cubic nearest to it
    (:func:`_nearest_cubic`: the sum asks for more jerk than the limits give, as where a
    target's acceleration steps at the end of a braking) if that is; ``residual`` (n,)
    is then the step's :func:`_cubic_residual`. False (and ``residual`` untouched) where
    neither is within."""
    for i in range(3 * n):
        error[i] += target[i]
    if not _within(error, before, history, lo, hi, v_max, a_max, j_max, dt, n):
        nearest = _nearest_cubic(error, before, j_max, dt, n)
        if not _within(nearest, before, history, lo, hi, v_max, a_max, j_max, dt, n):
            return False
        error[:] = nearest
    residual[:] = _cubic_residual(error, before, dt, n)
    return True


@numba.njit(cache=True, nogil=True)
def _nearest_cubic(state, before, j_max, dt, n):  # pragma: no cover - compiled
    """The state reached from ``before`` over ``dt`` with one constant jerk per joint,
    the mean of the three jerks that reaching ``state`` (3 n,) implies (of its position,
    velocity and acceleration; see :func:`_within`), clipped to ``j_max``."""
    out = np.empty(3 * n)
    for i in range(n):
        q0, v0, a0 = before[i], before[n + i], before[2 * n + i]
        by_q = 6.0 * (state[i] - q0 - v0 * dt - 0.5 * a0 * dt * dt) / (dt * dt * dt)
        by_v = 2.0 * (state[n + i] - v0 - a0 * dt) / (dt * dt)
        by_a = (state[2 * n + i] - a0) / dt
        # clipped a hair inside the limit: the check that follows (_within) recomputes
        # this jerk from the positions, whose rounding at 1 kHz (6 eps |q| / dt^3, up to
        # 3e-8 of a UR10's limit) put a joint of every cubic clipped to the limit itself
        # over it (2000 of 2000 in a test), and the plain Ruckig took over
        jm = j_max[i] * (1.0 - CUBIC_ROUNDING)
        j = min(max((by_q + by_v + by_a) / 3.0, -jm), jm)
        out[i] = q0 + v0 * dt + 0.5 * a0 * dt * dt + j * dt * dt * dt / 6.0
        out[n + i] = v0 + a0 * dt + 0.5 * j * dt * dt
        out[2 * n + i] = a0 + j * dt
    return out


@numba.njit(cache=True, nogil=True)
def _within(state, before, history, lo, hi, v_max, a_max, j_max, dt, n):  # pragma: no cover - compiled
    """Whether ``state`` (3 n,) is inside ``[lo, hi]`` and reached from ``before`` over
    ``dt`` as a cubic within the jerk limits ``j_max`` (n,) would: the mean jerk that the
    change of position, of velocity and of acceleration each imply,

        6 (q1 - q0 - v0 dt - a0 dt^2 / 2) / dt^3,   2 (v1 - v0 - a0 dt) / dt^2,   (a1 - a0) / dt,

    all within ``j_max``; and the positions' finite differences with the two commands
    before it (``history`` (2, n): the last and the one before) within ``v_max``,
    ``a_max`` and ``j_max``: what the arm's controller checks (a period of ``dt``). The same holds
    for the next cycle's finite differences, whatever step within ``a_max`` and ``j_max``
    follows (this one's or Ruckig's): from ``(q1, v1, a1)`` such a step moves to

        q1 + v1 dt + x dt^2,   max(-a_max / 2, a1 / 2 - j_max dt / 6) <= x <= min(a_max / 2, a1 / 2 + j_max dt / 6),

    and the next differences are linear in ``x``, so both ends of that range are checked.
    (The jerk differences two cycles on are the next two steps' to keep:
    :meth:`JerkLimitedOutput._step`.)
    A step that met only its own differences could leave the next one none to meet: at
    100 Hz an error swinging inside its cycle made the following Ruckig step's
    acceleration 1.05 times the limit."""
    for i in range(state.shape[0]):
        if not (lo[i] <= state[i] <= hi[i]):
            return False
    for i in range(n):
        q0, v0, a0 = before[i], before[n + i], before[2 * n + i]
        q1, v1, a1 = state[i], state[n + i], state[2 * n + i]
        by_q = 6.0 * (q1 - q0 - v0 * dt - 0.5 * a0 * dt * dt) / (dt * dt * dt)
        by_v = 2.0 * (v1 - v0 - a0 * dt) / (dt * dt)
        by_a = (a1 - a0) / dt
        if abs(by_q) > j_max[i] or abs(by_v) > j_max[i] or abs(by_a) > j_max[i]:
            return False
        q_1, q_2 = history[0, i], history[1, i]
        if abs(q1 - q0) > v_max[i] * dt or abs(q1 - 2.0 * q0 + q_1) > a_max[i] * dt * dt \
                or abs(q1 - 3.0 * q0 + 3.0 * q_1 - q_2) > j_max[i] * dt * dt * dt:
            return False
        x_lo = max(-0.5 * a_max[i], 0.5 * a1 - j_max[i] * dt / 6.0)
        x_hi = min(0.5 * a_max[i], 0.5 * a1 + j_max[i] * dt / 6.0)
        for x in (x_lo, x_hi):
            step = v1 * dt + x * dt * dt  # q_next - q1
            if abs(step) > v_max[i] * dt or abs(step - q1 + q0) > a_max[i] * dt * dt \
                    or abs(step - 2.0 * q1 + 3.0 * q0 - q_1) > j_max[i] * dt * dt * dt:
                return False
    return True


def limit_ratios(robot, q, dt: float) -> dict[str, float]:
    """How close a command stream came to the robot's limits, as a controller that checks
    finite differences sees it: the largest ``|dq/dt|``, ``|d2q/dt2|`` and ``|d3q/dt3|`` of
    the positions ``q`` (T, D) sent every ``dt`` s, each over its joint's limit (at most 1
    is what a real arm accepts); 0 for a stream too short to tell."""
    q = np.asarray(q, dtype=float)
    out = {}
    limits = (("velocity", robot.velocity_limit), ("acceleration", robot.acceleration_limit),
              ("jerk", robot.jerk_limit))
    d = q
    for name, limit in limits:
        d = np.diff(d, axis=0) / dt
        out[name] = float(np.max(np.abs(d) / np.asarray(limit, dtype=float))) if len(d) else 0.0
    return out
