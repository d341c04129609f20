"""Constraint piece: the new plan continues the executed one without a jump.

At the current ``phase`` the plan keeps the executed plan's joint positions and phase
velocities (the paper's ``epsilon_w`` bound, made a tolerance on what the arm feels):

    |q_i(phase) - q_given,i(phase)| <= position_tol            (rad)
    |q_i'(phase) - q_given,i'(phase)| rate <= velocity_tol     (rad/s)

Both are linear in ``w``, so the rows are exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rows import JointRows, block_rows


@dataclass(frozen=True, eq=False)
class ContinuityState:
    position_error: np.ndarray  # (nq,) rad
    velocity_error: np.ndarray  # (nq,) rad per unit phase
    violation: float


class Continuity:
    """Position and velocity at ``phase`` held to those of ``given`` (module docstring)."""

    name = "continuity"

    def __init__(self, promp, phase: float, given, phase_rate: float, position_tol: float = 1e-4,
                 velocity_tol: float = 1e-3, tolerance: float = 1e-6):
        self.promp, self.nq = promp, promp.n_joints
        self.phi = promp.basis(float(phase))
        self.dphi = promp.basis(float(phase), 1)
        wm = promp.weight_matrix(given)
        self.q_now, self.dq_now = wm @ self.phi, wm @ self.dphi
        self.rate = float(phase_rate)
        self.position_tol = float(position_tol)
        self.dq_tol = float(velocity_tol) / self.rate
        self.tolerance = float(tolerance)
        self.A = np.vstack([block_rows(self.phi, self.nq), block_rows(self.dphi, self.nq)])
        # the rows' basis and joints never change, only their bounds: built once, bounds left empty
        self._template = JointRows.blocks(np.vstack([self.phi, self.dphi]), self.nq, np.zeros(0), np.zeros(0))
        self.target = np.concatenate([self.q_now, self.dq_now])
        self.tol = np.concatenate([np.full(self.nq, self.position_tol), np.full(self.nq, self.dq_tol)])

    def evaluate(self, w, jacobian: bool = False) -> ContinuityState:
        wm = self.promp.weight_matrix(w)
        dp, dv = wm @ self.phi - self.q_now, wm @ self.dphi - self.dq_now
        over = max(float(np.max(np.abs(dp))) - self.position_tol,
                   (float(np.max(np.abs(dv))) - self.dq_tol) * self.rate)
        return ContinuityState(dp, dv, max(over - self.tolerance, 0.0))

    def rows(self, state: ContinuityState, trust: np.ndarray) -> JointRows:
        err = np.concatenate([state.position_error, state.velocity_error])
        rows = self._template
        return JointRows(rows.basis, rows.joints, self.nq, -self.tol - err, self.tol - err)

    def equalities(self) -> tuple[np.ndarray, np.ndarray]:
        """``E w = e``: the plans that continue the executed one exactly."""
        return self.A, self.target

    def constraint(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Every row as ``g(w) >= 0`` and its gradient."""
        err = self.A @ np.asarray(w, dtype=float) - self.target
        return np.concatenate([self.tol - err, self.tol + err]), np.vstack([-self.A, self.A])
