"""The spatial-deformation problem at one replan: eq. (2) and the pieces that must hold.

    min_w (w - mu_w)^T D (w - mu_w)
    s.t.  every constraint piece holds:
          - joint limits (:mod:`~armadapt.adapt.limits`), positions, velocities and accelerations on the
            continuous plan up to the end of the motion, also past the forecast horizon;
          - continuity (:mod:`~armadapt.adapt.continuity`) with the executed plan;
          - optionally the goal (:mod:`~armadapt.adapt.goal`): arrive where taught, at rest;
          - link clearance (:mod:`~armadapt.adapt.clearance`): every link, between samples too;
          - optionally static obstacles (:mod:`~armadapt.adapt.obstacles`), likewise;
          - optionally self-collision (:mod:`~armadapt.adapt.self_collision`): the
            robot's SRDF pairs keep apart, likewise.

``D = diag(Sigma_w)^-1`` ("diag", the paper's default) or ``(Sigma_w + reg diag
Sigma_w)^-1`` ("full"; the small ridge keeps directions the demos never varied possible
but expensive).

Plans that meet the equalities (continuity, and the goal when one is kept) exactly are
found in closed form: the D-metric projection ``P(w) = w + D^-1 E^T (E D^-1 E^T)^-1
(e - E w)`` onto ``{E w = e}``. ``P(mu_w)`` is the taught motion from here: the
minimiser of eq. (2) when nothing is in the way, where a plan returns once the person
has gone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import linalg

from ..errors import InputError
from ..prediction import Prediction
from .clearance import ClearanceState, LinkClearance
from .continuity import ACCELERATION_TOL, Continuity
from .goal import Goal
from .limits import JointLimits
from .obstacles import ObstacleClearance
from .path import PathCheck
from .rows import AnyRows
from .self_collision import SELF_ACTIVATION, SelfClearance


def objective_matrix(promp, covariance: str, full_reg: float = 0.05) -> np.ndarray:
    """``D`` of the Mahalanobis objective (see the module docstring)."""
    sigma = promp.sigma_w
    if covariance == "diag":
        return np.diag(1.0 / np.diag(sigma))
    if covariance == "full":
        reg = sigma + full_reg * np.diag(np.diag(sigma))
        return linalg.cho_solve(linalg.cho_factor(reg, lower=True), np.eye(len(sigma)))
    raise InputError(f"covariance must be 'diag' or 'full', got {covariance!r}")


LINEAR_PIECES = ("limits", "continuity", "goal")
WELL_POSED = 1e-9  # smallest / largest eigenvalue of the projector's Gram matrix it is built with


def _solve_with_inverse_trace(gram: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, float]:
    """``(G^-1 rhs, trace(G^-1))`` from one factorisation of ``G`` (m, m)."""
    m = len(gram)
    x = np.linalg.solve(gram, np.hstack([rhs, np.eye(m)]))
    return x[:, :-m], float(np.trace(x[:, -m:]))


def inverse_objective_matrix(d_matrix: np.ndarray) -> np.ndarray:
    """``D^-1`` (exact for a diagonal ``D``)."""
    if np.count_nonzero(d_matrix - np.diag(np.diag(d_matrix))) == 0:
        return np.diag(1.0 / np.diag(d_matrix))
    return np.linalg.inv(d_matrix)


@dataclass(frozen=True, eq=False)
class Evaluation:
    """A plan checked against every piece: ``states`` by piece name."""

    weights: np.ndarray
    states: dict
    objective: float
    violation: float = field(init=False)
    """Largest violation any plan can still change (m for clearance, rad or rad/s for the
    others)."""
    linear_violation: float = field(init=False)
    """Largest violation of the pieces linear in ``w`` (limits, continuity, goal; rad or
    rad/s): a plan that keeps these exists whenever the motion can still arrive within the
    limits, so they come before any clearance."""

    def __post_init__(self):
        # an SQP run compares these a dozen times an iteration: worked out once (the
        # states never change after the evaluation)
        object.__setattr__(self, "violation", max(s.violation for s in self.states.values()))
        object.__setattr__(self, "linear_violation", max(
            (s.violation for n, s in self.states.items() if n in LINEAR_PIECES), default=0.0))

    @property
    def clearance(self) -> ClearanceState:
        return self.states["clearance"]

    @property
    def clearance_violation(self) -> float:
        return self.clearance.violation

    @property
    def inside_now(self) -> bool:
        return self.clearance.inside_now

    @property
    def feasible(self) -> bool:
        return self.violation <= 0.0

    def min_clearance(self, margin: float | None = None) -> float:
        """A lower bound on the clearance of the whole remaining path (m)."""
        return self.clearance.min_clearance


class DeformationProblem:
    """Everything :class:`~armadapt.adapt.spatial.SpatialDeformer` needs at one replan."""

    def __init__(self, robot, promp, d_matrix, margin, phase, weights, prediction: Prediction, phase_rate, *,
                 n_waypoints=30, n_limit_samples=64, position_tol=1e-4, velocity_tol=1e-3,
                 acceleration_tol=ACCELERATION_TOL, activation=0.3,
                 hold=0.0, goal=None, goal_tol=None, rest=None, rows_per_window=2, target_slack=2e-3,
                 obstacles=None, self_pairs=None, d_inverse: np.ndarray | None = None):
        if not (np.isfinite(phase_rate) and phase_rate > 0):
            raise InputError(f"phase_rate must be positive, got {phase_rate}")
        w = np.asarray(weights, dtype=float)
        if w.shape != (promp.n_weights,) or not np.all(np.isfinite(w)):
            raise InputError(f"weights must be {promp.n_weights} finite numbers, got shape {w.shape}")
        self.robot, self.promp, self.margin = robot, promp, float(margin)
        self.phase, self.phase_rate = float(phase), float(phase_rate)
        self.d_matrix, self.mu, self.given = d_matrix, promp.mu_w, w
        self.nq, self.n_basis = promp.n_joints, promp.n_basis
        self.path = PathCheck(robot, promp, margin, phase, prediction, phase_rate, n_waypoints, activation, hold)
        self.continuity = Continuity(promp, phase, w, phase_rate, position_tol, velocity_tol, acceleration_tol)
        self.limits = JointLimits(robot, promp, phase, phase_rate, n_limit_samples)
        self.goal = goal if isinstance(goal, Goal) else None  # a Goal piece is kept as given (a cache's)
        if self.goal is None and goal_tol is not None:
            self.goal = Goal(promp, goal, goal_tol, np.zeros(self.nq) if rest is None else rest)
        self.link_clearance = LinkClearance(self.path, rows_per_window, target_slack)
        self.obstacles = None
        if obstacles is not None:  # (ObstacleSet, margin, exempt pairs)
            self.obstacles = ObstacleClearance(self.path, obstacles[0], obstacles[1], obstacles[2], activation)
        self.self_collision = None
        if self_pairs is not None and len(self_pairs):  # SelfPairs
            self.self_collision = SelfClearance(self.path, self_pairs, min(activation, SELF_ACTIVATION))
        self.pieces = [p for p in (self.limits, self.continuity, self.goal, self.link_clearance, self.obstacles,
                                   self.self_collision) if p is not None]
        self.active = self._active_weights()
        self._d_inv = d_inverse
        self._projector = self._equality_projector()
        self._returned: np.ndarray | None = None

    # ------------------------------------------------------------ set-up
    def _active_weights(self) -> np.ndarray:
        """(n,) bool: the weights that still shape the plan from ``phase`` on (a basis
        function that is below 1e-9 everywhere on [phase, 1] cannot change it)."""
        peak = np.abs(self.limits.phi).max(axis=0) > 1e-9
        return np.tile(peak, self.nq)

    def _equality_projector(self):
        """``(E, e, K)`` with ``K = D^-1 E^T (E D^-1 E^T)^-1`` (n, m): ``P(w) = w + K (e - E w)``.

        ``E w = e`` continues the executed plan's position, velocity and acceleration (and
        ends at the goal) where that system is well posed: its Gram matrix's eigenvalues
        within ``WELL_POSED`` of each other. Near the end of a motion, where few basis
        functions are left to meet the continuity and the goal together, it is not (the
        crossing bench's projections moved weights by up to 745 rad there), and the
        acceleration is left to the tolerance row. A start or a return that steps the
        acceleration is one no SQP step can mend within its trust region: on the
        crossing bench such starts broke the acceleration by 1-4.5 rad/s^2 and ran 14
        refused QPs each, the slowest replans' time."""
        goal = [self.goal.equalities()] if self.goal is not None else []
        for acceleration in (True, False):
            rows = [self.continuity.equalities(acceleration)] + goal
            e = np.vstack([r[0] for r in rows])
            targets = np.concatenate([r[1] for r in rows])
            spread = self.d_inverse() @ e.T  # (n, m)
            gram = e @ spread
            trace = float(np.trace(gram))
            ridge = 1e-12 * max(trace / len(gram), 1e-300)
            gain, inverse_trace = _solve_with_inverse_trace(gram + ridge * np.eye(len(gram)), spread.T)
            # well posed: lambda_min > WELL_POSED lambda_max, shown cheaply where it holds by
            # lambda_min >= 1 / trace(G^-1) and lambda_max <= trace(G) (in four replans of
            # five on the crossing bench), else from the eigenvalues
            if acceleration and not 1.0 / inverse_trace - ridge > WELL_POSED * trace:
                eig = np.linalg.eigvalsh(gram)
                if not eig[0] > WELL_POSED * eig[-1]:
                    continue
            return e, targets, gain.T  # gram is symmetric
        raise AssertionError("unreachable: the projector without acceleration is always built")

    def d_inverse(self) -> np.ndarray:
        """``D^-1`` (given by the caller, who keeps it across replans, or computed here)."""
        if self._d_inv is None:
            self._d_inv = inverse_objective_matrix(self.d_matrix)
        return self._d_inv

    # --------------------------------------------------------- closed forms
    def matched(self, w) -> np.ndarray:
        """``w`` moved the least (D-metric) to continue the executed plan exactly (its
        position, velocity and, where well posed, acceleration: :meth:`_equality_projector`)
        and end exactly at the goal when one is kept; ``w`` (n,) or (C, n)."""
        e, target, gain = self._projector
        w = np.asarray(w, dtype=float)
        gap = target[:, None] - e @ np.atleast_2d(w).T  # (m, C)
        moved = np.atleast_2d(w) + (gain @ gap).T
        return moved[0] if w.ndim == 1 else moved

    def returned(self) -> np.ndarray:
        """The taught motion from here, ``P(mu_w)``: eq. (2)'s minimiser when nothing is
        in the way."""
        if self._returned is None:
            self._returned = self.matched(self.mu)
            self._returned.setflags(write=False)
        return self._returned

    def reducible(self, objective: float) -> float:
        """How much of ``objective`` any plan could still remove: its excess over the
        taught motion's, the least objective any plan meeting the equalities has (the
        weights of the past, which no plan can change, are in both)."""
        return max(objective - self.objective(self.returned()), 0.0)

    # --------------------------------------------------------- evaluation
    def objective(self, w) -> float:
        e = np.asarray(w, dtype=float) - self.mu
        return float(e @ self.d_matrix @ e)

    def objective_gradient(self, w) -> np.ndarray:
        return 2.0 * self.d_matrix @ (np.asarray(w, dtype=float) - self.mu)

    def evaluate(self, w, jacobian: bool = False, near: Evaluation | None = None,
                 trust: np.ndarray | None = None) -> Evaluation:
        """Check ``w`` against every piece (Jacobians only if rows will be built).

        ``near``: an evaluation of a plan close to ``w``; body-window pairs it shows clear
        by more than the change can move them (the basis is a partition of unity, so a
        joint moves by at most its largest weight change, and a body by the lever arms
        times that), plus what a step inside ``trust`` (rad per weight) could, are not
        searched again."""
        w = np.asarray(w, dtype=float)
        states = {}
        for p in self.pieces:
            if p is self.link_clearance and near is not None:
                lever = self.robot.displacement_bound  # (B, nq)
                moved = np.abs(w - near.weights).reshape(self.nq, -1).max(axis=1)
                step = np.asarray(trust).reshape(self.nq, -1).max(axis=1)
                reach, cushion = lever @ moved, lever @ (2.0 * step) + 1e-3
                states[p.name] = p.evaluate(w, jacobian, (near.clearance, reach, cushion))
            elif p is self.self_collision and near is not None:
                step = float(np.max(self.robot.displacement_bound @ (2.0 * np.asarray(trust).reshape(self.nq, -1)
                                                                        .max(axis=1))))
                states[p.name] = p.evaluate(w, jacobian, (near.states[p.name], near.weights, 2.0 * step + 1e-3))
            else:
                states[p.name] = p.evaluate(w, jacobian)
        return Evaluation(w, states, self.objective(w))

    def rows(self, ev: Evaluation, trust: np.ndarray) -> list[AnyRows]:
        """Every piece's rows at ``ev`` (evaluated with Jacobians)."""
        return [p.rows(ev.states[p.name], trust) for p in self.pieces]

    def configurations(self, w) -> np.ndarray:
        """Joint positions at the waypoints, (J, nq)."""
        return self.path.configurations(w)
