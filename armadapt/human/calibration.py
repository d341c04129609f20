"""The forecast checks itself: an online, conformal widening of the hand's radius.

Every ``every`` seconds the predictor makes a small probe forecast ``lead`` seconds
ahead (its own random stream, so the forecasts it hands out are not disturbed) with the
radius it would use uncalibrated. When that time comes, the filtered hand position is
compared with the probe: the miss ``m = min_i |x_i - x| - r`` (negative when a particle's
sphere holds the hand). The ``target`` quantile of the last ``window`` misses (with the
split-conformal finite-sample rank ``ceil((n + 1) target)``) is the margin added to the
hand's radius, never below zero: a person whose paths bend more than the forecast's
attractor model expects, or who hesitates, widens their own forecast until about
``target`` of the forecasts ``lead`` ahead cover them. It learns from the person, not
from any assumption about how they move.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

MIN_MISSES = 20  # probes before the margin is trusted


class ForecastCalibration:
    """Probes, their misses and the margin (module docstring); SI units."""

    def __init__(self, lead: float = 0.5, every: float = 0.1, target: float = 0.95, window: int = 400,
                 particles: int = 24, seed: int = 0):
        self.lead, self.every, self.target = float(lead), float(every), float(target)
        self.particles = int(particles)
        self.misses: deque = deque(maxlen=int(window))
        self.pending: deque = deque()  # (time due, particles (M, 3), radius)
        self.rng = np.random.default_rng([int(seed), 0xCA11B])
        self._next = -math.inf
        self._margin = 0.0

    @property
    def margin(self) -> float:
        """Metres added to the hand's radius."""
        return self._margin

    def due(self, t: float) -> bool:
        return t >= self._next

    def probe(self, t: float, state, forecast) -> None:
        """Forecast ``lead`` s ahead from ``state`` (uncalibrated) with ``forecast``
        (:func:`armadapt.human.forecast.forecast`) and keep it until it is due."""
        steps = 5
        pred = forecast(state, self.lead, self.lead / steps, self.particles, self.rng)
        self.pending.append((float(pred.times[-1]), pred.hand[-1].copy(), float(pred.radius)))
        self._next = t + self.every

    def mature(self, t: float, position) -> None:
        """Score the probes due by ``t`` against the hand's ``position`` now."""
        changed = False
        while self.pending and self.pending[0][0] <= t:
            _, points, radius = self.pending.popleft()
            self.misses.append(float(np.min(np.linalg.norm(points - position, axis=1)) - radius))
            changed = True
        if changed and len(self.misses) >= MIN_MISSES:
            n = len(self.misses)
            rank = min(math.ceil((n + 1) * self.target), n)
            self._margin = max(0.0, float(np.partition(np.array(self.misses), rank - 1)[rank - 1]))

    def to_dict(self) -> dict:
        return {"lead": self.lead, "every": self.every, "target": self.target, "window": self.misses.maxlen,
                "particles": self.particles, "misses": list(self.misses), "margin": self._margin}

    @classmethod
    def from_dict(cls, doc: dict, seed: int = 0) -> ForecastCalibration:
        out = cls(doc["lead"], doc["every"], doc["target"], doc["window"], doc["particles"], seed)
        out.misses.extend(float(m) for m in doc["misses"])
        out._margin = float(doc["margin"])
        return out
