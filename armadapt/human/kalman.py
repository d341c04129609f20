"""The hand filter: a constant-velocity Kalman filter over the wrist marker stream.

State ``x = [p, v]`` (m, m/s) in 3-D. Between samples ``dt`` apart (irregular dt is
fine) the model is white-noise acceleration with spectral density ``q``::

    F = [[I, dt I], [0, I]],    Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]

and the marker measures ``p`` with noise ``R = r^2 I`` (``r`` = ``measurement_noise``, the
std per axis). The defaults suit a skin-mounted wrist marker (a few millimetres of
soft-tissue motion on top of the cameras' sub-millimetre error: ``r`` = 3 mm) and
seated reaching (peak accelerations of a few m/s^2): ``q`` trades the lag during a
reach against the velocity noise at rest. A larger ``r`` lags: at 5 mm the temporal
mode's time inside the margin doubled in the simulated study. A lost marker (NaN) predicts
without updating. A measurement whose squared Mahalanobis distance ``y^T S^-1 y`` (``y``
the innovation, ``S`` its covariance) exceeds ``gate^2`` is an outlier and is skipped;
but two in a row that agree with each other (no farther apart than a hand moves between
them, ``HAND_SPEED_MAX``) are the hand moving faster than the model expects, and the
filter restarts at the second, moving with the two (a brisk 0.5 m reach in 0.4 s,
2.3 m/s at its peak, had 14 samples thrown away and the filter 9 cm behind the hand;
now 1.9-2.2 cm, and at most 3.1 cm up to 3.7 m/s, over five noise seeds). After
``max_rejects`` in a row, or once the marker was lost for longer than ``reset_after``,
the filter restarts at the next measurement (the hand really is somewhere else). The
state lives in filterpy's ``KalmanFilter``; one cycle's predict and update (Joseph
form, as filterpy's) run in a compiled kernel (:func:`cv_step`, 100x fewer Python calls
on a 1 kHz control loop), tested against filterpy's own ``predict``/``update``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from filterpy.kalman import KalmanFilter

from .. import checks

_H = np.hstack([np.eye(3), np.zeros((3, 3))])
HAND_SPEED_MAX = 5.0  # m/s: a hand moves no faster (a brisk reach peaks at 2-4 m/s)


class HandFilter:
    """Kalman filter of the wrist; ``position``, ``velocity``, ``speed`` after ``update``."""

    # physical floors, not zero: 1e-300 m of noise or a gate of 1e-300 sigma load but
    # filter nonsense (shared with the saved model's schema, armadapt.human.schema)
    RANGES = {"measurement_noise": checks.Num(1e-6, 10.0), "accel_density": checks.Num(1e-9, 1e6),
              "gate": checks.Num(0.1, 1e6), "max_rejects": checks.Int(0), "reset_after": checks.Num(1e-3, 86_400.0),
              "initial_speed_std": checks.Num(1e-6, 100.0)}

    def __init__(self, measurement_noise: float = 0.003, accel_density: float = 0.15, gate: float = 5.0,
                 max_rejects: int = 8, reset_after: float = 0.5, initial_speed_std: float = 1.0):
        self.measurement_noise, self.accel_density, self.gate = measurement_noise, accel_density, gate
        self.max_rejects, self.reset_after, self.initial_speed_std = max_rejects, reset_after, initial_speed_std
        checks.fields(self, self.RANGES, "hand filter")
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = _H.copy()
        self.kf.R = np.eye(3) * self.measurement_noise**2
        self.initialized = False
        self.time = -math.inf  # time of the state estimate (s)
        self.last_measurement = -math.inf
        self.rejects = 0
        self.rejected_total = 0
        self._held: tuple[float, np.ndarray] | None = None  # the last rejected sample (time, point)

    # ------------------------------------------------------------------- state
    @property
    def position(self) -> np.ndarray:
        return self.kf.x[:3, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.kf.x[3:, 0].copy()

    def velocity_along(self, direction) -> float:
        """The filtered hand velocity's component (m/s) along ``direction`` (3,) (a
        control cycle's: three products, no array made)."""
        x = self.kf.x
        return float(x[3, 0] * direction[0] + x[4, 0] * direction[1] + x[5, 0] * direction[2])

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
    def _start(self, t: float, p: np.ndarray, velocity=None, velocity_var: float = 0.0) -> None:
        """Restart at the measurement ``p`` (at rest, or moving at ``velocity`` known to
        within a variance ``velocity_var`` more than a start's, m^2/s^2)."""
        v = np.zeros(3) if velocity is None else velocity
        self.kf.x = np.concatenate([p, v]).reshape(6, 1)
        self.kf.P = np.diag([self.measurement_noise**2] * 3 + [self.initial_speed_std**2 + velocity_var] * 3)
        self.initialized = True
        self.time = self.last_measurement = t
        self.rejects = 0
        self._held = None

    def _confirmed(self, held: tuple[float, np.ndarray] | None, t: float, z: np.ndarray) -> bool:
        """Whether two rejected samples in a row, ``held`` (time, point) and ``z`` at ``t``,
        are the hand moving faster than the filter expected rather than outliers: no
        farther apart than a hand can move in the time between them (``HAND_SPEED_MAX``),
        give or take the noise of two samples (``3 sqrt(6) r``: the RMS of their 3-D
        difference is ``sqrt(6) r``)."""
        if held is None or not t > held[0]:
            return False
        gap = math.sqrt(float(np.sum((z - held[1]) ** 2)))
        return gap <= HAND_SPEED_MAX * (t - held[0]) + 3.0 * math.sqrt(6.0) * self.measurement_noise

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
        dt = max(t - self.time, 0.0)
        # a copy: a read-only or strided marker array is another type to the compiled step
        z = np.zeros(3) if lost else np.array(p, dtype=float)
        used = cv_step(self.kf.x, self.kf.P, dt, self.accel_density, self.measurement_noise**2, z, self.gate**2,
                       not lost)
        self.time = max(self.time, t)
        if lost:
            return False
        if not used:
            self.rejects += 1
            self.rejected_total += 1
            held, self._held = self._held, (t, z)
            if self._confirmed(held, t, z):  # a fast hand, not an outlier: restart moving with it
                dt_held = t - held[0]
                self._start(t, z, (z - held[1]) / dt_held, 2.0 * self.measurement_noise**2 / dt_held**2)
                return True
            if self.rejects >= self.max_rejects:
                self._start(t, z)
                return True
            return False
        self.rejects = 0
        self._held = None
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


@numba.njit(cache=True, nogil=True)
def cv_step(x, P, dt, q, r2, z, gate2, measure):  # pragma: no cover - compiled
    """One constant-velocity Kalman cycle in place on ``x`` (6, 1) and ``P`` (6, 6):
    predict over ``dt`` (F, Q of the module docstring), then, if ``measure``, the gate on
    ``y^T S^-1 y`` and the update with ``z`` (3,) (Joseph form ``(I-KH) P (I-KH)^T + K R
    K^T``). Returns whether the measurement was used."""
    if dt > 0.0:
        a, b, c = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
        for i in range(3):
            x[i, 0] += dt * x[i + 3, 0]
        # P <- F P F^T + Q with F = [[I, dt I], [0, I]]
        fp = P.copy()
        for i in range(3):
            for j in range(6):
                fp[i, j] = P[i, j] + dt * P[i + 3, j]
        for i in range(6):
            for j in range(3):
                P[i, j] = fp[i, j] + dt * fp[i, j + 3]
            for j in range(3, 6):
                P[i, j] = fp[i, j]
        for i in range(3):
            P[i, i] += a
            P[i, i + 3] += b
            P[i + 3, i] += b
            P[i + 3, i + 3] += c
    if not measure:
        return False
    # S = P[:3, :3] + R (symmetric positive definite), inverted in closed form (adjugate):
    # no LAPACK or BLAS call, whose code and buffers a 100 Hz loop would bring back cold
    s00, s01, s02 = P[0, 0] + r2, P[0, 1], P[0, 2]
    s11, s12, s22 = P[1, 1] + r2, P[1, 2], P[2, 2] + r2
    c00, c01, c02 = s11 * s22 - s12 * s12, s02 * s12 - s01 * s22, s01 * s12 - s02 * s11
    det = s00 * c00 + s01 * c01 + s02 * c02
    if not det > 0.0:
        return False
    s_inv = np.empty((3, 3))
    s_inv[0, 0], s_inv[0, 1], s_inv[0, 2] = c00 / det, c01 / det, c02 / det
    s_inv[1, 1], s_inv[1, 2] = (s00 * s22 - s02 * s02) / det, (s01 * s02 - s00 * s12) / det
    s_inv[2, 2] = (s00 * s11 - s01 * s01) / det
    s_inv[1, 0], s_inv[2, 0], s_inv[2, 1] = s_inv[0, 1], s_inv[0, 2], s_inv[1, 2]
    y = np.empty(3)
    for i in range(3):
        y[i] = z[i] - x[i, 0]
    d2 = 0.0
    for i in range(3):
        for j in range(3):
            d2 += y[i] * s_inv[i, j] * y[j]
    if d2 > gate2:
        return False
    k = np.zeros((6, 3))  # K = P H^T S^-1, H = [I 0]
    for i in range(6):
        for j in range(3):
            for m in range(3):
                k[i, j] += P[i, m] * s_inv[m, j]
    for i in range(6):
        for j in range(3):
            x[i, 0] += k[i, j] * y[j]
    # Joseph form with (I - K H) = I minus K in the first three columns:
    # T = (I - K H) P, then P = T (I - K H)^T + K R K^T
    t = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            acc = P[i, j]
            for m in range(3):
                acc -= k[i, m] * P[m, j]
            t[i, j] = acc
    for i in range(6):
        for j in range(6):
            acc = t[i, j]
            for m in range(3):
                acc += k[j, m] * (r2 * k[i, m] - t[i, m])
            P[i, j] = acc
    return True
