"""Constraint piece: joint position and velocity limits on the whole rest of the plan.

On a grid of ``K`` phases ``z_k`` from the current phase to 1 (spacing ``h``):

    lo_i + pad_q_i <= q_i(z_k) <= hi_i - pad_q_i
    |q_i'(z_k)| <= v_max_i / rate - pad_v_i          (q' = dq/dz; rate in 1/s)

and that is enough for every phase in between, not only the samples: a function
exceeds its linear interpolation between two samples by at most ``h^2 / 8 max |f''|``,
so with ``pad_q_i = h^2 / 8 M2_i`` and ``pad_v_i = h^2 / 8 M3_i``, where
``M_k,i = sum_n B_k,n |w_in - c_i|`` bounds ``|q_i^(k)|`` on [0, 1]
(:meth:`~armadapt.RBFBasis.derivative_bound`, ``c_i`` the middle of the joint's weight
range), the limits hold on the continuous plan. The rows are exact (linear in ``w``);
the pads are taken at the iterate and re-checked at the next one. Since they move with
the weights, the rows aim ``aim`` inside (rad, rad/s) at every sample after the first
(the first is the executed plan's, pinned by continuity): a step that lands on the
boundary would find the next iterate's pads a few micro-radians over it, an SQP run
stuck just short of feasible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .path import span
from .rows import Rows, joint_rows, trust_per_joint


@dataclass(frozen=True, eq=False)
class LimitState:
    """Positions ``q`` (K, nq) and phase velocities ``dq`` (K, nq) on the grid, the pads
    (nq,) and the largest violation (rad for positions, rad/s for velocities)."""

    q: np.ndarray
    dq: np.ndarray
    pad_q: np.ndarray
    pad_v: np.ndarray
    violation: float


class JointLimits:
    """Position and velocity limits from ``phase`` to the end of the motion (module docstring)."""

    name = "limits"

    def __init__(self, robot, promp, phase: float, phase_rate: float, n_samples: int = 64, pad: float = 1e-3,
                 tolerance: float = 1e-6, aim: float = 1e-5):
        self.promp, self.nq = promp, promp.n_joints
        self.z = span(float(phase), max(int(n_samples), 2))
        self.h = float(self.z[1] - self.z[0])
        self.phi = promp.basis(self.z)
        self.dphi = promp.basis(self.z, 1)
        self.b2 = promp.basis.derivative_bound(2)
        self.b3 = promp.basis.derivative_bound(3)
        self.lower, self.upper = robot.lower + pad, robot.upper - pad
        self.rate = float(phase_rate)
        self.v_max = robot.velocity_limit / self.rate * (1.0 - 1e-3)  # rad per unit phase
        self.tolerance = float(tolerance)  # what the QP's own accuracy may leave over
        self._dreach = np.abs(self.dphi).sum(axis=1)  # (K,)
        inside = np.full((len(self.z), self.nq), float(aim))
        inside[0] = 0.0  # the executed plan's own sample: continuity holds it where it is
        self._aim_q, self._aim_v = inside.ravel(), inside.ravel() / self.rate  # rad; rad per unit phase

    def _pads(self, wm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        spread = np.abs(wm - 0.5 * (wm.max(axis=1, keepdims=True) + wm.min(axis=1, keepdims=True)))
        scale = self.h**2 / 8.0
        return scale * (spread @ self.b2), scale * (spread @ self.b3)

    def evaluate(self, w, jacobian: bool = False) -> LimitState:
        wm = self.promp.weight_matrix(w)
        q, dq = self.phi @ wm.T, self.dphi @ wm.T
        pad_q, pad_v = self._pads(wm)
        over = max(float(np.max(self.lower + pad_q - q)), float(np.max(q - self.upper + pad_q)),
                   float(np.max((np.abs(dq) - self.v_max + pad_v) * self.rate)))
        return LimitState(q, dq, pad_q, pad_v, max(over - self.tolerance, 0.0))

    def violations(self, weights: np.ndarray) -> np.ndarray:
        """:attr:`LimitState.violation` of many plans at once, (C, n) -> (C,)."""
        wm = self.promp.weight_matrix(weights)  # (C, nq, N)
        q = wm @ self.phi.T  # (C, nq, K)
        dq = wm @ self.dphi.T
        spread = np.abs(wm - 0.5 * (wm.max(axis=2, keepdims=True) + wm.min(axis=2, keepdims=True)))
        scale = self.h**2 / 8.0
        pad_q = (scale * spread @ self.b2)[:, :, None]  # (C, nq, 1)
        pad_v = (scale * spread @ self.b3)[:, :, None]
        low, high, v_max = self.lower[:, None], self.upper[:, None], self.v_max[:, None]
        over = np.maximum.reduce([
            (low + pad_q - q).max(axis=(1, 2)),
            (q - high + pad_q).max(axis=(1, 2)),
            ((np.abs(dq) - v_max + pad_v) * self.rate).max(axis=(1, 2)),
        ])
        return np.maximum(over - self.tolerance, 0.0)

    def rows(self, state: LimitState, trust: np.ndarray) -> Rows:
        """The rows a step inside ``trust`` can reach: positions within a joint's largest
        weight step of a limit, velocities within ``sum_n |phi_n'| trust``."""
        step = trust_per_joint(trust, self.nq)
        below, above = state.q - (self.lower + state.pad_q), (self.upper - state.pad_q) - state.q  # (K, nq)
        v = self.v_max - state.pad_v
        idx_q = np.flatnonzero((below < step) | (above < step))  # flat (sample, joint)
        idx_v = np.flatnonzero(np.abs(state.dq) + self._dreach[:, None] * step[None, :] > v)
        n_q, n_v = len(idx_q), len(idx_v)
        a = np.zeros((n_q + n_v, self.nq, self.promp.n_basis))
        a[np.arange(n_q), idx_q % self.nq] = self.phi[idx_q // self.nq]
        a[n_q + np.arange(n_v), idx_v % self.nq] = self.dphi[idx_v // self.nq]
        dq = state.dq.ravel()[idx_v]
        v_rows = v[idx_v % self.nq]
        aim_q, aim_v = self._aim_q[idx_q], self._aim_v[idx_v]
        low = np.concatenate([aim_q - below.ravel()[idx_q], aim_v - v_rows - dq])
        high = np.concatenate([above.ravel()[idx_q] - aim_q, v_rows - dq - aim_v])
        return Rows(a.reshape(n_q + n_v, self.nq * self.promp.n_basis), low, high, "hard")

    def constraint(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Every row as ``g(w) >= 0`` (pads held at ``w``) and its gradient."""
        state = self.evaluate(w)
        i = np.tile(np.arange(self.nq), len(self.z))
        lo, hi = (self.lower + state.pad_q)[i], (self.upper - state.pad_q)[i]
        v = (self.v_max - state.pad_v)[i]
        q, dq = state.q.ravel(), state.dq.ravel()
        values = np.concatenate([q - lo, hi - q, v - dq, v + dq])
        k = np.repeat(np.arange(len(self.z)), self.nq)
        pos, vel = joint_rows(self.phi[k], i, self.nq), joint_rows(self.dphi[k], i, self.nq)
        return values, np.vstack([pos, -pos, -vel, vel])
