"""Constraint piece: the motion arrives where it was taught to, and at rest.

At the end of the motion (z = 1) every joint ends within ``tolerance_i`` of the goal and
(nearly) at rest:

    |q_i(1) - goal_i| <= tolerance_i                      (rad)
    |q_i'(1)| <= rest_i                                   (rad per unit phase)

By default (:func:`demonstrated_tolerance`) the tolerance is the demonstrations' own
spread at the end, ``s sigma_i(1)`` with ``sigma_i(1)`` the ProMP's standard deviation
and ``s = min(2, tool_error / sum_i |J_i| sigma_i(1))``, so that the tool ends at most
``tool_error`` (1 cm) from where it would with the goal (``J`` the tool's translational
Jacobian at the goal: a box of joint errors ``t_i`` moves the tool at most
``sum_i |J_i| t_i``, to first order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .rows import JointRows, block_rows

REST_SPEED = 0.02  # rad/s: the end speed a motion may keep beyond the taught one's


def demonstrated_tolerance(robot, promp, goal, tool_error: float = 0.01, sigmas: float = 2.0) -> np.ndarray:
    """Per-joint goal tolerance (rad) from the demonstrated spread (module docstring)."""
    goal = np.asarray(goal, dtype=float)
    sigma = np.maximum(promp.std(np.array([1.0]))[0], 1e-6)
    step = 1e-6
    base = robot.tool_position(goal)
    jac = np.array([(robot.tool_position(goal + step * e) - base) / step for e in np.eye(len(goal))]).T
    sensitivity = float(np.linalg.norm(jac, axis=0) @ sigma)
    scale = min(float(sigmas), tool_error / max(sensitivity, 1e-12))
    return scale * sigma


@dataclass(frozen=True, eq=False)
class GoalState:
    position_error: np.ndarray  # (nq,) rad
    end_velocity: np.ndarray  # (nq,) rad per unit phase
    violation: float


class Goal:
    """The end of the motion held at ``goal`` and at rest (module docstring)."""

    name = "goal"

    def __init__(self, promp, goal, tolerance, rest, tolerance_qp: float = 1e-6):
        self.promp, self.nq = promp, promp.n_joints
        goal = np.asarray(goal, dtype=float)
        if goal.shape != (self.nq,) or not np.all(np.isfinite(goal)):
            raise InputError(f"goal must be {self.nq} finite joint positions, got shape {goal.shape}")
        tol = np.broadcast_to(np.asarray(tolerance, dtype=float), (self.nq,)).copy()
        if not np.all(np.isfinite(tol) & (tol >= 0)):
            raise InputError(f"goal tolerance must be >= 0 rad, got {tolerance}")
        self.goal, self.tolerance = goal, tol
        self.rest = np.broadcast_to(np.asarray(rest, dtype=float), (self.nq,)).copy()
        self.phi, self.dphi = promp.basis(1.0), promp.basis(1.0, 1)
        self.A = np.vstack([block_rows(self.phi, self.nq), block_rows(self.dphi, self.nq)])
        # the rows' basis and joints never change, only their bounds: built once, bounds left empty
        self._template = JointRows.blocks(np.vstack([self.phi, self.dphi]), self.nq, np.zeros(0), np.zeros(0))
        self.target = np.concatenate([goal, np.zeros(self.nq)])
        self.tol = np.concatenate([self.tolerance, self.rest])
        self.qp_tolerance = float(tolerance_qp)

    def evaluate(self, w, jacobian: bool = False) -> GoalState:
        err = self.A @ np.asarray(w, dtype=float) - self.target
        over = float(np.max(np.abs(err) - self.tol))
        return GoalState(err[: self.nq], err[self.nq:], max(over - self.qp_tolerance, 0.0))

    def violations(self, weights: np.ndarray) -> np.ndarray:
        """:attr:`GoalState.violation` of many plans at once, (C, n) -> (C,)."""
        err = np.atleast_2d(weights) @ self.A.T - self.target  # (C, 2 nq)
        over = (np.abs(err) - self.tol).max(axis=1)
        return np.maximum(over - self.qp_tolerance, 0.0)

    def rows(self, state: GoalState, trust: np.ndarray) -> JointRows:
        err = np.concatenate([state.position_error, state.end_velocity])
        rows = self._template
        return JointRows(rows.basis, rows.joints, self.nq, -self.tol - err, self.tol - err)

    def equalities(self) -> tuple[np.ndarray, np.ndarray]:
        """``E w = e``: the plans that end exactly at the goal (the end speed is left to
        the inequality rows, so that a plan that arrives is its own projection)."""
        return self.A[: self.nq], self.target[: self.nq]

    def constraint(self, w) -> tuple[np.ndarray, np.ndarray]:
        err = self.A @ np.asarray(w, dtype=float) - self.target
        return np.concatenate([self.tol - err, self.tol + err]), np.vstack([-self.A, self.A])
