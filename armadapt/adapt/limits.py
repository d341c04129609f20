"""Constraint piece: joint position, velocity and acceleration limits on the whole rest
of the plan.

On a grid of ``K`` phases ``z_k`` from the current phase to 1 (spacing ``h``):

    lo_i + pad_q_i <= q_i(z_k) <= hi_i - pad_q_i
    |q_i'(z_k)| <= v_max_i / rate - pad_v_i          (q' = dq/dz; rate in 1/s)
    |q_i''(z_k)| <= a_max_i / rate^2 - pad_a_i        (at the rate the plan is made for)

and that is enough for every phase in between, not only the samples: a function
exceeds its linear interpolation between two samples by at most ``h^2 / 8 max |f''|``,
so with ``pad_q_i = h^2 / 8 M2_i``, ``pad_v_i = h^2 / 8 M3_i`` and ``pad_a_i = h^2 / 8
M4_i``, where ``M_k,i = sum_n B_k,n |w_in - c_i|`` bounds ``|q_i^(k)|`` on [0, 1]
(:meth:`~armadapt.RBFBasis.derivative_bound`, ``c_i`` the middle of the joint's weight
range), the limits hold on the continuous plan. (Without the acceleration rows a
deformation around a hand asked an SO-101 for 2.5 times its acceleration limit at its
nominal rate: the jerk-limited output fell behind the plan, overshot it by up to 1.6 rad and met
a position limit at 4 rad/s.) The rows are exact (linear in ``w``); the pads are taken
at the iterate and re-checked at the next one. Since they move with the weights, the
rows aim ``aim`` inside (rad, rad/s, rad/s^2) at every sample after the first (the
first is the executed plan's, pinned by continuity): a step that lands on the boundary
would find the next iterate's pads a few micro-radians over it, an SQP run stuck just
short of feasible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .path import span
from .rows import JointRows, joint_rows, trust_per_joint


@dataclass(frozen=True, eq=False)
class LimitState:
    """Positions ``q``, phase velocities ``dq`` and phase accelerations ``ddq`` (K, nq)
    on the grid, the pads (nq,) and the largest violation (rad for positions, rad/s for
    velocities, rad/s^2 for accelerations)."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    pad_q: np.ndarray
    pad_v: np.ndarray
    pad_a: np.ndarray
    violation: float


class JointLimits:
    """Position, velocity and acceleration limits from ``phase`` to the end of the motion
    (module docstring)."""

    name = "limits"

    def __init__(self, robot, promp, phase: float, phase_rate: float, n_samples: int = 64, pad: float = 1e-3,
                 tolerance: float = 1e-6, aim: float = 1e-5):
        self.promp, self.nq = promp, promp.n_joints
        self.z = span(float(phase), max(int(n_samples), 2))
        self.h = float(self.z[1] - self.z[0])
        self.phi, self.dphi, self.ddphi = promp.basis.with_derivatives(self.z)
        self.b2 = promp.basis.derivative_bound(2)
        self.b3 = promp.basis.derivative_bound(3)
        self.b4 = promp.basis.derivative_bound(4)
        self.lower, self.upper = robot.lower + pad, robot.upper - pad
        self.rate = float(phase_rate)
        self.v_max = robot.velocity_limit / self.rate * (1.0 - 1e-3)  # rad per unit phase
        self.a_max = robot.acceleration_limit / self.rate**2 * (1.0 - 1e-3)  # rad per unit phase^2
        self.tolerance = float(tolerance)  # what the QP's own accuracy may leave over
        self._dreach = np.abs(self.dphi).sum(axis=1)  # (K,)
        self._ddreach = np.abs(self.ddphi).sum(axis=1)  # (K,)
        inside = np.full((len(self.z), self.nq), float(aim))
        inside[0] = 0.0  # the executed plan's own sample: continuity holds it where it is
        aim_q = inside.ravel()  # rad; rad per unit phase; rad per unit phase^2
        self._aim_q, self._aim_v, self._aim_a = aim_q, aim_q / self.rate, aim_q / self.rate**2

    def evaluate(self, w, jacobian: bool = False) -> LimitState:
        wm = self.promp.kernel_weights(w)
        q, dq, ddq, pad_q, pad_v, pad_a, over = _limit_state(self.phi, self.dphi, self.ddphi, wm, self.b2, self.b3,
                                                             self.b4, self.h**2 / 8.0, self.lower, self.upper,
                                                             self.v_max, self.a_max, self.rate)
        return LimitState(q, dq, ddq, pad_q, pad_v, pad_a, max(over - self.tolerance, 0.0))

    def violations(self, weights: np.ndarray) -> np.ndarray:
        """:attr:`LimitState.violation` of many plans at once, (C, n) -> (C,)."""
        wm = self.promp.kernel_weights(np.atleast_2d(weights))  # (C, nq, N)
        over = _limit_violations(self.phi, self.dphi, self.ddphi, wm, self.b2, self.b3, self.b4, self.h**2 / 8.0,
                                 self.lower, self.upper, self.v_max, self.a_max, self.rate)
        return np.maximum(over - self.tolerance, 0.0)

    def rows(self, state: LimitState, trust: np.ndarray) -> JointRows:
        """The rows a step inside ``trust`` can reach: positions within a joint's largest
        weight step of a limit, velocities within ``sum_n |phi_n'| trust``, accelerations
        within ``sum_n |phi_n''| trust``."""
        step = trust_per_joint(trust, self.nq)
        basis, joints, low, high = _limit_rows(state, self.lower, self.upper, self.v_max, self.a_max, step,
                                               self._dreach, self._ddreach, self.phi, self.dphi, self.ddphi,
                                               self._aim_q, self._aim_v, self._aim_a)
        return JointRows(basis, joints, self.nq, low, high, "hard")

    def constraint(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Every row as ``g(w) >= 0`` (pads held at ``w``) and its gradient."""
        state = self.evaluate(w)
        i = np.tile(np.arange(self.nq), len(self.z))
        lo, hi = (self.lower + state.pad_q)[i], (self.upper - state.pad_q)[i]
        v, a = (self.v_max - state.pad_v)[i], (self.a_max - state.pad_a)[i]
        q, dq, ddq = state.q.ravel(), state.dq.ravel(), state.ddq.ravel()
        values = np.concatenate([q - lo, hi - q, v - dq, v + dq, a - ddq, a + ddq])
        k = np.repeat(np.arange(len(self.z)), self.nq)
        pos, vel = joint_rows(self.phi[k], i, self.nq), joint_rows(self.dphi[k], i, self.nq)
        acc = joint_rows(self.ddphi[k], i, self.nq)
        return values, np.vstack([pos, -pos, -vel, vel, -acc, acc])


@numba.njit(cache=True, nogil=True)
def _limit_state(phi, dphi, ddphi, wm, b2, b3, b4, scale, lower, upper, v_max, a_max,
                 rate):  # pragma: no cover - compiled
    """``q = phi wm^T``, ``dq = dphi wm^T``, ``ddq = ddphi wm^T`` (K, nq), the pads
    ``scale sum_n b_n |w_in - c_i|`` (``c_i`` the middle of joint i's weights) and the
    largest violation before the tolerance (rad; rad/s for velocities, rad/s^2 for
    accelerations): :meth:`JointLimits.evaluate`."""
    n_samples, n_basis = phi.shape
    nq = wm.shape[0]
    q, dq, ddq = np.empty((n_samples, nq)), np.empty((n_samples, nq)), np.empty((n_samples, nq))
    pad_q, pad_v, pad_a = np.empty(nq), np.empty(nq), np.empty(nq)
    over = -np.inf
    for i in range(nq):
        middle = 0.5 * (wm[i].max() + wm[i].min())
        bq, bv, ba = 0.0, 0.0, 0.0
        for n in range(n_basis):
            spread = abs(wm[i, n] - middle)
            bq += spread * b2[n]
            bv += spread * b3[n]
            ba += spread * b4[n]
        pad_q[i], pad_v[i], pad_a[i] = scale * bq, scale * bv, scale * ba
        for k in range(n_samples):
            x, v, a = 0.0, 0.0, 0.0
            for n in range(n_basis):
                x += phi[k, n] * wm[i, n]
                v += dphi[k, n] * wm[i, n]
                a += ddphi[k, n] * wm[i, n]
            q[k, i], dq[k, i], ddq[k, i] = x, v, a
            over = max(over, lower[i] + pad_q[i] - x, x - upper[i] + pad_q[i], (abs(v) - v_max[i] + pad_v[i]) * rate,
                       (abs(a) - a_max[i] + pad_a[i]) * rate * rate)
    return q, dq, ddq, pad_q, pad_v, pad_a, over


@numba.njit(cache=True, nogil=True)
def _limit_violations(phi, dphi, ddphi, wms, b2, b3, b4, scale, lower, upper, v_max, a_max,
                      rate):  # pragma: no cover - compiled
    """The violation of :func:`_limit_state` for each of the plans ``wms`` (C, nq, N)."""
    out = np.empty(wms.shape[0])
    for c in range(wms.shape[0]):
        out[c] = _limit_state(phi, dphi, ddphi, wms[c], b2, b3, b4, scale, lower, upper, v_max, a_max, rate)[6]
    return out


def _limit_rows(state: LimitState, lower, upper, v_max, a_max, step, dreach, ddreach, phi, dphi, ddphi,
                aim_q, aim_v, aim_a):
    """:meth:`JointLimits.rows` in compact form (see :func:`_limit_row_kernel`)."""
    return _limit_row_kernel(state.q, state.dq, state.ddq, state.pad_q, state.pad_v, state.pad_a, lower, upper,
                             v_max, a_max, step, dreach, ddreach, phi, dphi, ddphi, aim_q, aim_v, aim_a)


@numba.njit(cache=True, nogil=True)
def _limit_row_kernel(q, dq, ddq, pad_q, pad_v, pad_a, lower, upper, v_max, a_max, step, dreach, ddreach, phi, dphi,
                      ddphi, aim_q, aim_v, aim_a):  # pragma: no cover - compiled
    """The position rows (sample-major) of the samples within ``step`` of a limit, then
    the velocity rows within ``dreach step``, then the acceleration rows within
    ``ddreach step``; each row's basis, joint and bounds on ``basis . dw_joint``."""
    n_samples, nq = q.shape
    n_basis = phi.shape[1]
    position = np.zeros((n_samples, nq), dtype=np.bool_)
    velocity = np.zeros((n_samples, nq), dtype=np.bool_)
    acceleration = np.zeros((n_samples, nq), dtype=np.bool_)
    count = 0
    for k in range(n_samples):
        for i in range(nq):
            below, above = q[k, i] - (lower[i] + pad_q[i]), (upper[i] - pad_q[i]) - q[k, i]
            position[k, i] = below < step[i] or above < step[i]
            velocity[k, i] = abs(dq[k, i]) + dreach[k] * step[i] > v_max[i] - pad_v[i]
            acceleration[k, i] = abs(ddq[k, i]) + ddreach[k] * step[i] > a_max[i] - pad_a[i]
            count += position[k, i] + velocity[k, i] + acceleration[k, i]
    basis = np.empty((count, n_basis))
    joints = np.empty(count, dtype=np.int64)
    low, high = np.empty(count), np.empty(count)
    r = 0
    for k in range(n_samples):
        for i in range(nq):
            if position[k, i]:
                basis[r] = phi[k]
                joints[r] = i
                aim = aim_q[k * nq + i]
                low[r] = aim - (q[k, i] - (lower[i] + pad_q[i]))
                high[r] = (upper[i] - pad_q[i]) - q[k, i] - aim
                r += 1
    r = _bound_rows(velocity, dq, v_max - pad_v, aim_v, dphi, r, basis, joints, low, high)
    _bound_rows(acceleration, ddq, a_max - pad_a, aim_a, ddphi, r, basis, joints, low, high)
    return basis, joints, low, high


@numba.njit(cache=True, nogil=True)
def _bound_rows(chosen, value, bound, aim, basis_rows, r, basis, joints, low, high):  # pragma: no cover
    """Rows ``r, r + 1, ...`` of :func:`_limit_row_kernel` for the ``chosen`` (K, nq)
    samples of ``|value| <= bound`` (a derivative of the plan, its bound per joint),
    each aiming ``aim`` inside; the next free row."""
    n_samples, nq = value.shape
    for k in range(n_samples):
        for i in range(nq):
            if chosen[k, i]:
                basis[r] = basis_rows[k]
                joints[r] = i
                room = aim[k * nq + i]
                low[r] = room - bound[i] - value[k, i]
                high[r] = bound[i] - value[k, i] - room
                r += 1
    return r
