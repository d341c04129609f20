"""A last-resort speed-and-separation monitor after ISO/TS 15066.

The protective separation distance for a robot moving at speed ``v_r`` toward a
person moving at ``v_h`` (both m/s), with reaction time ``T_r`` and stopping time
``T_s`` (s), is (ISO/TS 15066, clause 5.5.4, with constant speeds and a linear stop)::

    S_p = v_h (T_r + T_s) + v_r T_r + v_r T_s / 2 + C

with ``C`` the intrusion distance (m). The robot may move at speed ``v_r`` only while
the measured separation ``d`` is at least ``S_p``, so the allowed speed is

    v_r <= (d - C - v_h (T_r + T_s)) / (T_r + T_s / 2)     (0 if negative).

The monitor turns that into a cap on the phase rate from the fastest point of the arm
per unit phase (m per unit phase, from the robot's lever arms).

By approach speed (:meth:`SpeedSeparationMonitor.approach_rate_cap`): only the
components of the two velocities along the line between the closest points count,
``v_h`` the person's toward the robot and ``v_r = s r`` the robot's toward the person
(``s`` m per unit phase at phase rate ``r``); an arm moving away (``s <= 0``) is not
slowed. The robot's stop is the one its limits allow: the phase comes to rest from
``r`` under its acceleration ``a`` and jerk ``j`` (1/s^2, 1/s^3) in ``T_s = r/a + a/j``
covering ``B = r^2/(2a) + r a/(2j)`` of phase, so::

    S_p(r) = v_h (T_r + T_s(r)) + s r T_r + s B(r) + C

a quadratic in ``r``; the cap is its root at ``S_p = d``. An adapter passes its margin
as the clearance to keep in place of ``C``.

``s`` is the approach at the current phase; a path that turns toward the person over
the stop approaches faster than that. The adapter therefore also checks its plan at a
few phases over the braking distance ahead and stops before the first one that comes
nearer the person than the margin (``Adapter._ssm_ahead_cap``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from .. import checks


@dataclass(frozen=True)
class SpeedSeparationMonitor:
    """Caps the robot's speed so that it can always stop before reaching the person."""

    reaction_time: float = 0.1  # s, T_r
    stopping_time: float = 0.3  # s, T_s
    intrusion: float = 0.05  # m, C

    def __post_init__(self):
        who = "speed-and-separation monitor"
        for name in ("reaction_time", "stopping_time"):
            object.__setattr__(self, name, checks.number(getattr(self, name), name, low=0.0, high=60.0, owner=who))
        object.__setattr__(self, "intrusion", checks.distance(self.intrusion, "intrusion", owner=who))

    def protective_distance(self, robot_speed: float, human_speed: float) -> float:
        """``S_p`` in m for the given speeds (m/s)."""
        t_r, t_s = self.reaction_time, self.stopping_time
        return human_speed * (t_r + t_s) + robot_speed * t_r + robot_speed * t_s / 2.0 + self.intrusion

    def max_robot_speed(self, separation: float, human_speed: float) -> float:
        """Largest robot speed (m/s) that keeps ``separation`` >= ``S_p``."""
        t_r, t_s = self.reaction_time, self.stopping_time
        spare = separation - self.intrusion - human_speed * (t_r + t_s)
        return max(spare, 0.0) / max(t_r + t_s / 2.0, 1e-9)

    def approach_rate_cap(self, separation: float, human_approach: float, approach_per_phase: float,
                          phase_accel: float, phase_jerk: float, keep: float = 0.0) -> float:
        """Largest phase rate (1/s) with ``S_p(r) <= separation`` (module docstring):
        ``human_approach`` m/s toward the robot (negative: away), ``approach_per_phase`` m
        per unit phase toward the person, the phase's acceleration and jerk limits.
        ``keep`` (m): a clearance the stop must still leave, used in place of ``C`` when
        larger (an adapter's margin: the monitor stops the arm at the margin, not at
        the intrusion distance)."""
        a, j = max(phase_accel, 1e-9), max(phase_jerk, 1e-9)
        v_h, s, t_r = max(human_approach, 0.0), approach_per_phase, self.reaction_time
        if s <= 0.0:
            return float("inf")
        quad = s / (2.0 * a)
        lin = v_h / a + s * t_r + s * a / (2.0 * j)
        const = v_h * (t_r + a / j) + max(self.intrusion, keep) - separation
        if const >= 0.0:
            return 0.0
        return (-lin + math.sqrt(lin * lin - 4.0 * quad * const)) / (2.0 * quad)

    def rate_cap(self, separation: float, human_speed: float, speed_per_phase: float) -> float:
        """Largest phase rate (1/s) for a path whose fastest point moves
        ``speed_per_phase`` m per unit phase."""
        return self.max_robot_speed(separation, human_speed) / max(speed_per_phase, 1e-9)


class MinHold:
    """The smallest value given over the last ``window`` seconds: a value that falls is
    followed at once, one that rises only once it has stayed up for ``window``. A
    speed-and-separation cap computed from a marker's noisy velocity moves up and down
    every cycle while the arm passes a person; held, it slows the arm once and lets it
    speed up once, never less cautious than the cap itself. (A monotonic queue: each
    value enters and leaves once.)"""

    def __init__(self, window: float):
        self.window = checks.duration(window, "window", owner="MinHold")
        self._queue: deque[tuple[float, float]] = deque()  # (time, value), values rising front to back

    def reset(self) -> None:
        self._queue.clear()

    def __call__(self, t: float, value: float) -> float:
        """The smallest of ``value`` (given at ``t`` s) and the values of the last ``window`` s."""
        queue = self._queue
        while queue and queue[-1][1] >= value:
            queue.pop()
        queue.append((t, value))
        while queue[0][0] < t - self.window:
            queue.popleft()
        return queue[0][1]
