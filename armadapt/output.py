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

import numpy as np
import ruckig

from .errors import InputError

HEADROOM = 0.98  # share of each limit Ruckig may use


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
        self._otg: dict[float, ruckig.Ruckig] = {}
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

    def reset(self, q, qd=None, qdd=None) -> None:
        """Start from the state ``(q, qd, qdd)`` (default at rest)."""
        self.q = np.array(q, dtype=float)
        self.qd = np.zeros(self.nq) if qd is None else np.array(qd, dtype=float)
        self.qdd = np.zeros(self.nq) if qdd is None else np.array(qdd, dtype=float)

    @property
    def at_rest(self) -> bool:
        return bool(np.all(np.abs(self.qd) < 1e-6) and np.all(np.abs(self.qdd) < 1e-4))

    def _generator(self, dt: float) -> ruckig.Ruckig:
        key = round(dt, 9)
        otg = self._otg.get(key)
        if otg is None:
            if len(self._otg) > 16:  # a loop whose period keeps changing: keep the cache small
                self._otg.clear()
            otg = self._otg[key] = ruckig.Ruckig(self.nq, key)
        return otg

    def track(self, dt: float, q, qd, qdd) -> Output:
        """Move ``dt`` s toward the target state ``(q, qd, qdd)`` (clipped into the limits);
        a target that is not finite is never followed: the arm brakes, and says so."""
        target = np.concatenate([q, qd, qdd])
        if not np.isfinite(target.sum()):
            cmd = self.brake(dt)
            return Output(cmd.q, cmd.qd, cmd.qdd, corrected=True)
        np.clip(target, self._target_lo, self._target_hi, out=target)
        n = self.nq
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Position
        inp.target_position, inp.target_velocity, inp.target_acceleration = (
            target[:n].tolist(), target[n:2 * n].tolist(), target[2 * n:].tolist())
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
        inp = self._inp
        inp.current_position = self.q.tolist()
        inp.current_velocity = self.qd.tolist()
        inp.current_acceleration = self.qdd.tolist()
        state = self._solve(dt)
        if state is None:  # Ruckig failed even without synchronisation: brake each joint on its own
            state = self._fallback_brake(dt)
        cmd = self._checked(*state)
        self.q, self.qd, self.qdd = cmd.q, cmd.qd, cmd.qdd
        return cmd

    def _solve(self, dt: float):
        """One Ruckig step; synchronised joints first (a straight path in joint space),
        independent joints if that has no numerical solution."""
        inp, out = self._inp, self._out
        for sync in (ruckig.Synchronization.Time, ruckig.Synchronization.No):
            inp.synchronization = sync
            try:
                result = self._generator(dt).update(inp, out)
            except ruckig.RuckigError:  # raised on rare numerical corner cases
                continue
            if result in (ruckig.Result.Working, ruckig.Result.Finished):
                inp.synchronization = ruckig.Synchronization.Time
                return np.array(out.new_position), np.array(out.new_velocity), np.array(out.new_acceleration)
        inp.synchronization = ruckig.Synchronization.Time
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

    def _checked(self, q, qd, qdd) -> Output:
        """The last line of defence: finite and inside every limit, or corrected and said so."""
        n = self.nq
        state = np.concatenate([q, qd, qdd])
        corrected = not np.isfinite(state.sum())
        if corrected:  # never send NaN: hold the last good state
            state = np.concatenate([self.q, np.zeros(2 * n)])
        outside = (state < self._limit_lo) | (state > self._limit_hi)
        if outside.any():
            np.clip(state, self._limit_lo, self._limit_hi, out=state)
            corrected = True
        return Output(state[:n], state[n:2 * n], state[2 * n:], corrected=corrected)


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
