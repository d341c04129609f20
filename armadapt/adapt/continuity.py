"""Constraint piece: the new plan continues the executed one without a jump.

At the current ``phase`` the plan keeps the executed plan's joint positions, phase
velocities and phase accelerations (the paper's ``epsilon_w`` bound, made a tolerance on
what the arm feels):

    |q_i(phase) - q_given,i(phase)| <= position_tol                 (rad)
    |q_i'(phase) - q_given,i'(phase)| rate <= velocity_tol          (rad/s)
    |q_i''(phase) - q_given,i''(phase)| rate^2 <= acceleration_tol  (rad/s^2)

All are linear in ``w``, so the rows are exact. The acceleration row is ours: a jerk-
limited arm cannot follow a step in acceleration at once: after hand-overs a UR5's
command was about 8 rad/s^2 off its target's acceleration (its jerk limit is
160 rad/s^3, some 50 ms of catching up), fell behind and then, chasing a target that
ran away, turned back: 0.35 rad behind the plan in hybrid mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rows import JointRows, block_rows

ACCELERATION_TOL = 0.5  # rad/s^2 a hand-over may change a joint's acceleration by


@dataclass(frozen=True, eq=False)
class ContinuityState:
    error: np.ndarray  # (3 nq,): position (rad), velocity (rad per unit phase), acceleration (rad per unit phase^2)
    violation: float

    @property
    def position_error(self) -> np.ndarray:
        return self.error[: len(self.error) // 3]

    @property
    def velocity_error(self) -> np.ndarray:
        n = len(self.error) // 3
        return self.error[n: 2 * n]

    @property
    def acceleration_error(self) -> np.ndarray:
        return self.error[2 * (len(self.error) // 3):]


class Continuity:
    """Position, velocity and acceleration at ``phase`` held to those of ``given`` (module
    docstring)."""

    name = "continuity"

    def __init__(self, promp, phase: float, given, phase_rate: float, position_tol: float = 1e-4,
                 velocity_tol: float = 1e-3, acceleration_tol: float = ACCELERATION_TOL, tolerance: float = 1e-6):
        self.promp, self.nq = promp, promp.n_joints
        basis = np.concatenate(promp.basis.with_derivatives(float(phase)))  # (3, N): phi, phi', phi''
        self.rate = float(phase_rate)
        self.position_tol = float(position_tol)
        self.dq_tol = float(velocity_tol) / self.rate
        self.ddq_tol = float(acceleration_tol) / self.rate**2
        self.tolerance = float(tolerance)
        self.A = block_rows(basis, self.nq)
        # the rows' basis and joints never change, only their bounds: built once, bounds left empty
        self._template = JointRows.blocks(basis, self.nq, np.zeros(0), np.zeros(0))
        self.target = self.A @ np.asarray(given, dtype=float)  # the executed plan's q, q', q'' at phase
        self.tol = np.repeat([self.position_tol, self.dq_tol, self.ddq_tol], self.nq)
        self._per_second = np.repeat([1.0, self.rate, self.rate**2], self.nq)  # to rad, rad/s, rad/s^2

    def evaluate(self, w, jacobian: bool = False) -> ContinuityState:
        err = self.A @ np.asarray(w, dtype=float) - self.target
        over = float(np.max((np.abs(err) - self.tol) * self._per_second))
        return ContinuityState(err, max(over - self.tolerance, 0.0))

    def rows(self, state: ContinuityState, trust: np.ndarray) -> JointRows:
        rows = self._template
        return JointRows(rows.basis, rows.joints, self.nq, -self.tol - state.error, self.tol - state.error)

    def equalities(self, acceleration: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``E w = e``: the plans that continue the executed one's position and velocity
        exactly, and with ``acceleration`` its acceleration too (near the end of a motion,
        with the goal's rows, that system is nearly singular: seven basis functions a joint
        asked for five values; see :meth:`~armadapt.adapt.problem.DeformationProblem.matched`)."""
        n = (3 if acceleration else 2) * self.nq
        return self.A[:n], self.target[:n]

    def constraint(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Every row as ``g(w) >= 0`` and its gradient."""
        err = self.A @ np.asarray(w, dtype=float) - self.target
        return np.concatenate([self.tol - err, self.tol + err]), np.vstack([-self.A, self.A])
