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

Every command is checked before it leaves (the last line of defence): finite, inside
the position limits, with velocity and acceleration inside theirs; anything corrected is
reported (``corrected``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import ruckig

from .errors import InputError

HEADROOM = 0.98  # share of each limit Ruckig may use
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
        self._target_lo = np.concatenate([self.lower, -self.v_max, -self.a_max])
        self._target_hi = np.concatenate([self.upper, self.v_max, self.a_max])
        rob = self.robot
        self._limit_lo = np.concatenate([rob.lower, -rob.velocity_limit, -rob.acceleration_limit])
        self._limit_hi = np.concatenate([rob.upper, rob.velocity_limit, rob.acceleration_limit])
        self.reset(q0)
        # load the compiled per-cycle kernels now, not in the first control cycle
        _target_state(self.q, self.qd, self.qdd, 1.0, 0.0, self._target_lo, self._target_hi, np.empty(3 * self.nq))
        _bounded(self._state.copy(), self._limit_lo, self._limit_hi)

    def reset(self, q, qd=None, qdd=None) -> None:
        """Start from the state ``(q, qd, qdd)`` (default at rest)."""
        n = self.nq
        zero = np.zeros(n)
        self._set(np.concatenate([np.array(q, dtype=float), zero if qd is None else np.array(qd, dtype=float),
                                  zero if qdd is None else np.array(qdd, dtype=float)]))

    def _set(self, state: np.ndarray) -> None:
        """The current state (3 nq,) = (q, qd, qdd); ``q``, ``qd``, ``qdd`` are views of it
        (a new array every cycle: a command handed out never changes)."""
        n = self.nq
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
        target = np.empty(3 * self.nq)
        q, qd, qdd = kernel_vector(q), kernel_vector(qd), kernel_vector(qdd)
        if _target_state(q, qd, qdd, float(rate), float(rate_dot), self._target_lo, self._target_hi, target) < 0:
            cmd = self.brake(dt)
            return Output(cmd.q, cmd.qd, cmd.qdd, corrected=True)
        n = self.nq
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Position
        values = target.tolist()
        inp.target_position, inp.target_velocity, inp.target_acceleration = values[:n], values[n:2 * n], values[2 * n:]
        return self._step(dt)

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
        n = self.nq
        inp = self._inp
        values = self._state.tolist()
        inp.current_position, inp.current_velocity = values[:n], values[n:2 * n]
        inp.current_acceleration = values[2 * n:]
        state = self._solve(dt)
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
