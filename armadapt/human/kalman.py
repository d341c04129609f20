"""The hand filter: a constant-velocity Kalman filter over the wrist marker stream.

State ``x = [p, v]`` (m, m/s) in 3-D. Between samples ``dt`` apart (irregular dt is
fine) the model is white-noise acceleration with spectral density ``q``::

    F = [[I, dt I], [0, I]],    Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]

and the marker measures ``p`` with noise ``R = r^2 I`` (``r`` = ``measurement_noise``, the
std per axis). The defaults suit a wrist marker with 5 mm RMS 3-D error at ~110 Hz
and seated reaching (peak accelerations of a few m/s^2): ``q`` trades the lag during
a reach against the velocity noise at rest. A lost marker (NaN) predicts
without updating. A measurement whose squared Mahalanobis distance
``y^T S^-1 y`` (``y`` the innovation, ``S`` its covariance) exceeds ``gate^2`` is an
outlier and is skipped; after ``max_rejects`` in a row, or once the marker was lost
for longer than ``reset_after``, the filter restarts at the next measurement (the
hand really is somewhere else). The filtering itself is filterpy's ``KalmanFilter``.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

_H = np.hstack([np.eye(3), np.zeros((3, 3))])


class HandFilter:
    """Kalman filter of the wrist; ``position``, ``velocity``, ``speed`` after ``update``."""

    def __init__(self, measurement_noise: float = 0.003, accel_density: float = 0.15, gate: float = 5.0,
                 max_rejects: int = 8, reset_after: float = 0.5, initial_speed_std: float = 1.0):
        self.measurement_noise = float(measurement_noise)
        self.accel_density = float(accel_density)
        self.gate = float(gate)
        self.max_rejects = int(max_rejects)
        self.reset_after = float(reset_after)
        self.initial_speed_std = float(initial_speed_std)
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = _H.copy()
        self.kf.R = np.eye(3) * self.measurement_noise**2
        self.initialized = False
        self.time = -math.inf  # time of the state estimate (s)
        self.last_measurement = -math.inf
        self.rejects = 0
        self.rejected_total = 0

    # ------------------------------------------------------------------- state
    @property
    def position(self) -> np.ndarray:
        return self.kf.x[:3, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.kf.x[3:, 0].copy()

    @property
    def speed(self) -> float:
        """``v_h``: the filtered hand speed (m/s)."""
        x = self.kf.x
        return math.sqrt(float(x[3, 0] ** 2 + x[4, 0] ** 2 + x[5, 0] ** 2))

    @property
    def position_std(self) -> float:
        """RMS standard deviation of the position estimate over the three axes (m)."""
        return math.sqrt(max(float(np.trace(self.kf.P[:3, :3])) / 3.0, 0.0))

    # ------------------------------------------------------------------ update
    def _start(self, t: float, p: np.ndarray) -> None:
        self.kf.x = np.concatenate([p, np.zeros(3)]).reshape(6, 1)
        self.kf.P = np.diag([self.measurement_noise**2] * 3 + [self.initial_speed_std**2] * 3)
        self.initialized = True
        self.time = self.last_measurement = t
        self.rejects = 0

    def _predict(self, t: float) -> None:
        dt = t - self.time
        if dt <= 0:
            return
        f = np.eye(6)
        f[0, 3] = f[1, 4] = f[2, 5] = dt
        q = self.accel_density
        a, b, c = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
        qm = np.zeros((6, 6))
        for i in range(3):
            qm[i, i], qm[i, i + 3], qm[i + 3, i], qm[i + 3, i + 3] = a, b, b, c
        self.kf.predict(F=f, Q=qm)
        self.time = t

    def update(self, t: float, p) -> bool:
        """Take the sample ``p`` (3,) at time ``t`` (NaN = marker lost). Returns whether
        the sample was used (False for a lost or rejected sample)."""
        lost = not (math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2]))
        if not self.initialized:
            if lost:
                return False
            self._start(t, np.asarray(p, dtype=float))
            return True
        if not lost and t - self.last_measurement > self.reset_after:
            self._start(t, np.asarray(p, dtype=float))
            return True
        self._predict(t)
        if lost:
            return False
        z = np.asarray(p, dtype=float).reshape(3, 1)
        innovation = (z - self.kf.x[:3])[:, 0]
        d2 = _mahalanobis3(self.kf.P[:3, :3] + self.kf.R, innovation)
        if d2 > self.gate**2:
            self.rejects += 1
            self.rejected_total += 1
            if self.rejects >= self.max_rejects:
                self._start(t, z[:, 0])
                return True
            return False
        self.rejects = 0
        self.kf.update(z)
        self.last_measurement = t
        return True

    def state_dict(self) -> dict:
        """The filter's parameters (its state is not saved: it restarts on new data)."""
        return {
            "measurement_noise": self.measurement_noise,
            "accel_density": self.accel_density,
            "gate": self.gate,
            "max_rejects": self.max_rejects,
            "reset_after": self.reset_after,
            "initial_speed_std": self.initial_speed_std,
        }


def _mahalanobis3(s: np.ndarray, y: np.ndarray) -> float:
    """``y^T s^-1 y`` for a symmetric positive definite 3x3 ``s`` (cofactors: a
    numpy solve costs ~40 us per call here)."""
    a, b, c = float(s[0, 0]), float(s[0, 1]), float(s[0, 2])
    d, e, f = float(s[1, 1]), float(s[1, 2]), float(s[2, 2])
    x0, x1, x2 = float(y[0]), float(y[1]), float(y[2])
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    quad = (c00 * x0 * x0 + c11 * x1 * x1 + c22 * x2 * x2
            + 2.0 * (c01 * x0 * x1 + c02 * x0 * x2 + c12 * x1 * x2))
    return quad / det
