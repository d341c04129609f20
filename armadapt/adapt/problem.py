"""The spatial-deformation problem at one replan: what must hold, evaluated for any w.

On top of the clearance of :mod:`armadapt.adapt.path` (time-indexed, whole arm, safe
between waypoints), the plan must keep

- joint position limits, and velocity limits ``|dq/dz| phase_rate <= v_max``, on a
  grid of phases up to the end of the motion (also past the forecast horizon);
- continuity: position and velocity at ``phase`` within tolerances of the plan being
  executed (the paper's ``epsilon_w`` bound);
- optionally the goal: the joint positions at the end of the motion (z = 1) within
  ``goal_tol`` (rad) of ``goal``, for a motion that must arrive where it was taught to
  (a place pose), not wherever the deformation leaves it.

The objective is the Mahalanobis distance ``(w - mu_w)^T D (w - mu_w)`` with
``D = diag(Sigma_w)^-1`` ("diag", the paper's default) or ``(Sigma_w + reg diag
Sigma_w)^-1`` ("full"; the small ridge keeps directions the demos never varied
possible but expensive).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy import linalg

from ..errors import InputError
from ..prediction import Prediction
from .path import PathCheck

LINEAR_TOL = 1e-6  # rad, rad/s: slack granted to the linear rows (QP tolerance)


def objective_matrix(promp, covariance: str, full_reg: float = 0.05) -> np.ndarray:
    """``D`` of the Mahalanobis objective (see the module docstring)."""
    sigma = promp.sigma_w
    if covariance == "diag":
        return np.diag(1.0 / np.diag(sigma))
    if covariance == "full":
        reg = sigma + full_reg * np.diag(np.diag(sigma))
        return linalg.cho_solve(linalg.cho_factor(reg, lower=True), np.eye(len(sigma)))
    raise InputError(f"covariance must be 'diag' or 'full', got {covariance!r}")


@dataclass(frozen=True)
class Evaluation:
    """A plan checked against the problem (lengths in m).

    ``distance`` (J, B, k) capsule distances to each body's k nearest spheres at the
    waypoints (nearest first, inf for none), ``jacobian`` (J, B, k, nq) or None,
    ``inflation`` (J, B) the motion bounds, ``slack`` (J, B) = nearest distance -
    inflation - margin (>= 0 is safe).
    """

    weights: np.ndarray
    distance: np.ndarray
    jacobian: np.ndarray | None
    inflation: np.ndarray
    slack: np.ndarray
    limit_violation: float
    continuity_violation: float

    @property
    def clearance_violation(self) -> float:
        """Largest margin violation from the first waypoint after the current phase on:
        the current phase's own window is fixed by continuity, no plan changes it."""
        return float(max(0.0, -self.slack[1:].min())) if len(self.slack) > 1 else 0.0

    @property
    def inside_now(self) -> bool:
        """The arm, as it moves now, is already inside the margin."""
        return bool(self.slack[0].min() < 0.0)

    @property
    def violation(self) -> float:
        """Largest violation any plan can still change (m for clearance, rad or rad/s
        for limits and continuity)."""
        return max(self.clearance_violation, self.limit_violation, self.continuity_violation)

    def min_clearance(self, margin: float) -> float:
        """A lower bound on the clearance of the whole remaining path (m)."""
        return float(self.slack.min() + margin) if self.slack.size else float("inf")


class DeformationProblem(PathCheck):
    """Everything :class:`~armadapt.adapt.spatial.SpatialDeformer` needs at one replan."""

    def __init__(self, robot, promp, d_matrix, margin, phase, weights, prediction: Prediction, phase_rate,
                 n_waypoints=30, n_limit_samples=40, position_tol=1e-3, velocity_tol=1e-2, activation=0.3,
                 limit_pad=1e-3, hold=0.0, goal=None, goal_tol=None):
        if not (np.isfinite(phase_rate) and phase_rate > 0):
            raise InputError(f"phase_rate must be positive, got {phase_rate}")
        w = np.asarray(weights, dtype=float)
        if w.shape != (promp.n_weights,) or not np.all(np.isfinite(w)):
            raise InputError(f"weights must be {promp.n_weights} finite numbers, got shape {w.shape}")
        super().__init__(robot, promp, margin, phase, prediction, phase_rate, n_waypoints, activation, hold)
        self.d_matrix, self.mu = d_matrix, promp.mu_w
        self.phase_rate = float(phase_rate)
        self.given = w
        self._limits(n_limit_samples, limit_pad)
        self._continuity(position_tol, velocity_tol)
        self._goal(goal, goal_tol)

    # ------------------------------------------------------------ set-up
    def _limits(self, n: int, pad: float) -> None:
        self.z_lim = np.linspace(self.phase, 1.0, max(int(n), 2))
        self.phi_lim = self.promp.basis(self.z_lim)
        self.dphi_lim = self.promp.basis(self.z_lim, 1)
        rob = self.robot
        self.q_lo, self.q_hi = rob.lower + pad, rob.upper - pad
        self.qd_max = rob.velocity_limit / self.phase_rate * (1.0 - 1e-3)  # rad per unit phase

    def _continuity(self, pos_tol: float, vel_tol: float) -> None:
        self.phi_now = self.promp.basis(self.phase)
        self.dphi_now = self.promp.basis(self.phase, 1)
        wm = self.promp.weight_matrix(self.given)
        self.q_now = wm @ self.phi_now
        self.dq_now = wm @ self.dphi_now
        self.pos_tol = float(pos_tol)
        self.dq_tol = float(vel_tol) / self.phase_rate

    def _goal(self, goal, tol) -> None:
        self.goal = None
        if tol is None:
            return
        goal = np.asarray(goal, dtype=float)
        if goal.shape != (self.nq,) or not np.all(np.isfinite(goal)):
            raise InputError(f"goal must be {self.nq} finite joint positions, got shape {goal.shape}")
        if not (np.isfinite(tol) and tol >= 0):
            raise InputError(f"goal tolerance must be >= 0 rad, got {tol}")
        self.goal, self.goal_tol = goal, float(tol)
        self.phi_end = self.promp.basis(1.0)

    # --------------------------------------------------------- evaluation
    def objective(self, w) -> float:
        e = w - self.mu
        return float(e @ self.d_matrix @ e)

    def objective_gradient(self, w) -> np.ndarray:
        return 2.0 * self.d_matrix @ (w - self.mu)

    def evaluate(self, w, jacobian: bool = False, nearest: int = 3) -> Evaluation:
        """Check ``w``; keeps each body's ``nearest`` spheres per waypoint (and their
        Jacobians if asked), enough to build the QP rows from."""
        w = np.asarray(w, dtype=float)
        clr, infl, slack = self.clearance(w, jacobian, nearest)
        wm = self.promp.weight_matrix(w)
        q_lim = self.phi_lim @ wm.T
        dq_lim = self.dphi_lim @ wm.T
        # the QP meets its linear rows to ~1e-7; do not call that a violation
        lim = max(0.0, float(np.max(self.q_lo - q_lim)), float(np.max(q_lim - self.q_hi)),
                  float(np.max((np.abs(dq_lim) - self.qd_max) * self.phase_rate))) - LINEAR_TOL
        cont = max(float(np.max(np.abs(wm @ self.phi_now - self.q_now))) - self.pos_tol,
                   (float(np.max(np.abs(wm @ self.dphi_now - self.dq_now))) - self.dq_tol) * self.phase_rate,
                   0.0) - LINEAR_TOL
        if self.goal is not None:
            cont = max(cont, float(np.max(np.abs(wm @ self.phi_end - self.goal))) - self.goal_tol - LINEAR_TOL)
        lim, cont = max(lim, 0.0), max(cont, 0.0)
        return Evaluation(w, clr.distance, clr.jacobian, infl, slack, lim, cont)

    # ------------------------------------------------------ linear rows
    def clearance_rows(self, ev: Evaluation, trust: np.ndarray, per_waypoint: int = 3, target_slack: float = 0.0):
        """Linearised clearance rows ``G dw >= h`` for pairs that the step can reach.

        Normalised basis functions move a joint by at most the largest step of its
        weights, so a pair's distance changes by at most ``sum_i |dd/dq_i| trust_i``
        within the trust region (to first order); pairs with more slack than that get
        no row. Of the rest, each waypoint keeps its closest (body, sphere) pair and
        up to ``per_waypoint - 1`` more whose gradients point elsewhere (|cos| < 0.95):
        the hand, fingers and wrist near one sphere all ask for the same motion, and
        one row says it. The rows ask for ``target_slack`` (m) beyond the margin, so
        that steps land a little inside despite the curvature the linearisation misses.
        """
        jac = ev.jacobian
        trust_joint = trust.reshape(self.nq, self.n_basis).max(axis=1)
        need = ev.distance - ev.inflation[:, :, None] - self.margin - target_slack  # (J, B, S)
        reach = np.abs(jac) @ trust_joint  # (J, B, S)
        candidate = np.isfinite(need) & (need < reach + 1e-3)
        candidate[0] = False  # the current phase's window is fixed by continuity
        n_wp = len(self.z)
        picks = np.full((n_wp, per_waypoint, 2), -1, dtype=np.int64)
        _pick_rows(need, candidate, jac, picks)
        j_idx, k_idx = np.nonzero(picks[:, :, 0] >= 0)
        b_idx, s_idx = picks[j_idx, k_idx, 0], picks[j_idx, k_idx, 1]
        g = jac[j_idx, b_idx, s_idx]  # (R, nq)
        rows = (g[:, :, None] * self.phi[j_idx][:, None, :]).reshape(len(j_idx), self.nq * self.n_basis)
        return rows, -need[j_idx, b_idx, s_idx]

    def limit_rows(self, w, trust: np.ndarray):
        """Position and velocity limit rows ``lo <= A dw <= hi`` that the step can reach."""
        wm = self.promp.weight_matrix(w)
        trust_joint = trust.reshape(self.nq, self.n_basis).max(axis=1)
        q = self.phi_lim @ wm.T
        dq = self.dphi_lim @ wm.T
        dreach = np.abs(self.dphi_lim).sum(axis=1)[:, None] * trust_joint[None, :]
        near_q = (q - self.q_lo < trust_joint) | (self.q_hi - q < trust_joint)
        near_v = np.abs(dq) + dreach > self.qd_max
        rows, lo, hi = [], [], []
        for k, i in zip(*np.nonzero(near_q)):
            rows.append(self._joint_row(i, self.phi_lim[k]))
            lo.append(self.q_lo[i] - q[k, i])
            hi.append(self.q_hi[i] - q[k, i])
        for k, i in zip(*np.nonzero(near_v)):
            rows.append(self._joint_row(i, self.dphi_lim[k]))
            lo.append(-self.qd_max[i] - dq[k, i])
            hi.append(self.qd_max[i] - dq[k, i])
        return self._stack(rows, lo, hi)

    def continuity_rows(self, w):
        """Rows keeping position and phase velocity at ``phase`` near the executed plan,
        and the end of the motion near the goal (if one is set)."""
        wm = self.promp.weight_matrix(w)
        dq = wm @ self.phi_now - self.q_now
        ddq = wm @ self.dphi_now - self.dq_now
        rows, lo, hi = [], [], []
        for i in range(self.nq):
            rows.append(self._joint_row(i, self.phi_now))
            lo.append(-self.pos_tol - dq[i])
            hi.append(self.pos_tol - dq[i])
            rows.append(self._joint_row(i, self.dphi_now))
            lo.append(-self.dq_tol - ddq[i])
            hi.append(self.dq_tol - ddq[i])
        if self.goal is not None:
            miss = wm @ self.phi_end - self.goal
            for i in range(self.nq):
                rows.append(self._joint_row(i, self.phi_end))
                lo.append(-self.goal_tol - miss[i])
                hi.append(self.goal_tol - miss[i])
        return self._stack(rows, lo, hi)

    def _joint_row(self, joint: int, basis_row: np.ndarray) -> np.ndarray:
        row = np.zeros(self.nq * self.n_basis)
        row[joint * self.n_basis:(joint + 1) * self.n_basis] = basis_row
        return row

    def _stack(self, rows, lo, hi):
        if not rows:
            n = self.nq * self.n_basis
            return np.zeros((0, n)), np.zeros(0), np.zeros(0)
        return np.array(rows), np.array(lo), np.array(hi)


@numba.njit(cache=True, nogil=True)
def _pick_rows(need, candidate, jac, picks):  # pragma: no cover - compiled
    """Per waypoint: the (body, sphere) pairs with the least slack whose gradients are
    not nearly parallel to one already picked (|cos| >= 0.95), at most picks.shape[1]."""
    n_wp, n_body, n_sph = need.shape
    nq = jac.shape[3]
    for j in range(n_wp):
        count = 0
        flat = np.empty(n_body * n_sph)
        for b in range(n_body):
            for s in range(n_sph):
                flat[b * n_sph + s] = need[j, b, s] if candidate[j, b, s] else np.inf
        order = np.argsort(flat)
        for idx in order:
            if count >= picks.shape[1] or not np.isfinite(flat[idx]):
                break
            b, s = idx // n_sph, idx % n_sph
            norm = 0.0
            for i in range(nq):
                norm += jac[j, b, s, i] ** 2
            if norm < 1e-12:  # a pair the joints cannot move (the base)
                continue
            distinct = True
            for k in range(count):
                kb, ks = picks[j, k, 0], picks[j, k, 1]
                dot = 0.0
                other = 0.0
                for i in range(nq):
                    dot += jac[j, b, s, i] * jac[j, kb, ks, i]
                    other += jac[j, kb, ks, i] ** 2
                if abs(dot) >= 0.95 * np.sqrt(norm * other):
                    distinct = False
                    break
            if distinct:
                picks[j, count, 0] = b
                picks[j, count, 1] = s
                count += 1
