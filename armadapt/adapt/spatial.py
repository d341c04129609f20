"""Online spatial deformation: new ProMP weights that keep every link clear (eq. (2)).

:class:`SpatialDeformer` solves the problem of :mod:`armadapt.adapt.problem` by
sequential quadratic programming. At iterate ``w_k``, in the step ``dw``:

    min  (w_k + dw - mu_w)^T D (w_k + dw - mu_w)
    s.t. d + J_w dw >= margin + delta    (linearised clearance, J_w = dd/dq * dq/dw)
         limits and continuity rows       (exactly linear in w)
         |dw_i| <= trust_i                (trust region, per weight)

with ``dd/dq`` from :meth:`armadapt.Robot.clearance_batch` and ``dq/dw`` the basis.
The QP is solved by ProxSuite's dense ProxQP in scaled variables ``u = dw / s``
(``s_i`` = the weight's demonstrated std), which makes the "diag" Hessian ``2 I`` and
lets ProxQP skip its preconditioner. A step is accepted only if the true (nonlinear)
clearance improves, or the plan stays feasible and the objective decreases (a filter);
otherwise the trust region shrinks. The loop stops when the true constraints hold and
the step is small, or at the iteration/time budget.

Outcomes (``Deformation.status``): ``"clear"`` (the given weights already keep the
margin: returned unchanged), ``"deformed"``, ``"infeasible"`` (no plan can keep the
margin, e.g. the arm is already inside it; the best plan found is returned), or
``"budget"`` (time or iterations ran out first). ``min_clearance`` is always the
checked lower bound for the returned plan, never an estimate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import proxsuite

from ..errors import InputError
from .problem import DeformationProblem, Evaluation, objective_matrix

INF = 1e20


@dataclass(frozen=True)
class _Run:
    best: Evaluation
    iterations: int
    stuck: bool
    unreachable: bool


@dataclass(frozen=True)
class Deformation:
    """Result of :meth:`SpatialDeformer.solve` (see the module docstring)."""

    weights: np.ndarray
    min_clearance: float
    status: str
    iterations: int
    solve_time: float
    objective: float = float("nan")

    @property
    def safe(self) -> bool:
        return self.status in ("clear", "deformed")


class SpatialDeformer:
    """Whole-arm spatial deformation of a ProMP around predicted human spheres.

    ``margin`` (m) is kept on the robot model given (its capsules). ``covariance``:
    "diag" (the paper's default) or "full". ``position_tol`` (rad) and
    ``velocity_tol`` (rad/s) bound the jump at the current phase. ``trust_region``
    (rad) is the initial step bound per weight. ``time_budget`` (s) and
    ``max_iterations`` bound the SQP. ``goal_tolerance`` (rad, default None: the
    paper's unconstrained end) keeps every joint at the end of the motion within that
    of the goal (the ``goal`` passed to :meth:`solve`, else the ProMP's mean end): a
    deformation may then go around the person but must still arrive, and reports
    ``"infeasible"``/``"budget"`` when the person is in the way of the goal itself.
    """

    def __init__(self, robot, promp, margin: float = 0.10, covariance: str = "diag", n_waypoints: int = 30,
                 n_limit_samples: int = 40, position_tol: float = 1e-3, velocity_tol: float = 1e-2,
                 trust_region: float = 3.0, max_iterations: int = 12, time_budget: float = 0.01,
                 init_from_demos: bool = True, rows_per_waypoint: int = 2, full_reg: float = 0.05,
                 restart_violation: float = 0.03, restarts: int = 4, hold: float = 0.0,
                 goal_tolerance: float | None = None):
        if tuple(promp.joint_names) != tuple(robot.joint_names):
            raise InputError(f"the ProMP's joints {list(promp.joint_names)} are not the robot's "
                             f"{list(robot.joint_names)}")
        if not (np.isfinite(margin) and margin >= 0):
            raise InputError(f"margin must be >= 0, got {margin}")
        self.robot, self.promp, self.margin = robot, promp, float(margin)
        self.covariance = covariance
        self.d_matrix = objective_matrix(promp, covariance, full_reg)
        self.scale = np.sqrt(np.diag(promp.sigma_w))
        self.h_scaled = 2.0 * self.scale[:, None] * self.d_matrix * self.scale[None, :]
        self.options = dict(n_waypoints=n_waypoints, n_limit_samples=n_limit_samples, position_tol=position_tol,
                            velocity_tol=velocity_tol)
        self.trust_region = float(trust_region)
        self.max_iterations = int(max_iterations)
        self.time_budget = float(time_budget)
        self.init_from_demos = bool(init_from_demos) and len(promp.demo_weights) > 0
        self.rows_per_waypoint = int(rows_per_waypoint)
        self.violation_price = 1e4  # objective units per metre of margin violation
        self.target_slack = 2e-3  # m asked of the linearised rows beyond the margin
        self.restart_violation = float(restart_violation)
        self.hold = float(hold)  # s the arm rests at the end of the motion (kept clear too)
        if goal_tolerance is not None and not (np.isfinite(goal_tolerance) and goal_tolerance >= 0):
            raise InputError(f"goal_tolerance must be >= 0 rad or None, got {goal_tolerance}")
        self.goal_tolerance = None if goal_tolerance is None else float(goal_tolerance)
        self.mean_goal = promp.mean(np.array([1.0]))[0]
        self._iteration_time = 1e-3
        self.restarts = int(restarts)

    def problem(self, phase, weights, prediction, phase_rate, goal=None) -> DeformationProblem:
        """The nonlinear problem this deformer solves for one replan."""
        if self.goal_tolerance is not None and goal is None:
            goal = self.mean_goal
        return DeformationProblem(self.robot, self.promp, self.d_matrix, self.margin, phase, weights, prediction,
                                  phase_rate, hold=self.hold, goal=goal, goal_tol=self.goal_tolerance,
                                  **self.options)

    # -------------------------------------------------------------- solve
    def solve(self, phase: float, weights, prediction, phase_rate: float, goal=None) -> Deformation:
        """New weights for the rest of the motion; see the module docstring. ``goal``
        (joint positions, rad) is where the motion must end if ``goal_tolerance`` is set.

        The SQP starts from the given plan. The problem is not convex (a link can pass
        an obstacle on either side), so when the given plan is far from safe (more
        than ``restart_violation``) and time is left, it also starts from the
        demonstrations (moved to match the current state, as in the paper) that keep
        the most clearance, and the best result wins.
        """
        start = time.perf_counter()
        deadline = start + self.time_budget
        self._iteration_time = 1e-3  # s, until an iteration of this solve says more
        prob = self.problem(phase, weights, prediction, phase_rate, goal)
        given = prob.evaluate(prob.given, jacobian=True)
        if given.violation <= 0.0 and not given.inside_now:
            return self._result(given, "clear", 0, start, prob)
        runs = [self._sqp(prob, given, deadline)]
        if self.init_from_demos and given.violation > self.restart_violation and self._time_left(deadline, 3):
            for w_demo in self._ranked_demos(prob):
                if not self._time_left(deadline, 2):
                    break
                runs.append(self._sqp(prob, prob.evaluate(w_demo, jacobian=True), deadline))
        best = runs[0]
        for run in runs[1:]:
            if self._pick(best.best, run.best, prob) is run.best:
                best = run
        iterations = sum(r.iterations for r in runs)
        ev = best.best
        if ev.violation <= 0.0 and not ev.inside_now:
            status = "deformed"
        elif ev.inside_now or (best.stuck and best.unreachable):
            status = "infeasible"
        else:
            status = "budget"
        return self._result(ev, status, iterations, start, prob)

    def _sqp(self, prob: DeformationProblem, current: Evaluation, deadline: float) -> _Run:
        """Trust-region SQP from ``current`` until converged, stuck or out of budget."""
        best = current
        trust = self.trust_region * self.scale
        iterations, stuck, unreachable = 0, False, False
        self._elastic = False
        while iterations < self.max_iterations and (iterations == 0 or self._time_left(deadline)):
            tick = time.perf_counter()
            iterations += 1
            step, tau = self._qp_step(prob, current, trust, deadline)
            if step is None:
                trust *= 0.5
                continue
            unreachable = tau > 1e-4
            candidate = prob.evaluate(current.weights + step, jacobian=True)
            f_now = prob.objective(current.weights)
            predicted_gain = f_now - prob.objective(current.weights + step)
            if self._better(candidate, current, prob):
                hit = np.any(np.abs(step) >= 0.99 * trust)
                current = candidate
                best = self._pick(best, current, prob)
                if hit:
                    trust = np.minimum(trust * 1.5, 4 * self.trust_region * self.scale)
                converged = abs(f_now - prob.objective(current.weights)) < 1e-2 * max(f_now, 1.0)
            else:
                trust *= 0.5
                stuck = np.max(trust / self.scale) < 1e-3
                # a feasible plan whose next step would gain little is as good as converged
                converged = current.violation <= 0.0 and predicted_gain < 2e-2 * max(f_now, 1.0)
            # the next iteration may cost what this one did
            self._iteration_time = max(self._iteration_time, time.perf_counter() - tick)
            if (current.violation <= 0.0 and converged) or stuck:
                break
        return _Run(best, iterations, stuck, unreachable)

    def _time_left(self, deadline: float, iterations: float = 1.0) -> bool:
        """Whether ``iterations`` more SQP iterations fit before ``deadline``, at the
        cost of the slowest iteration of this solve so far."""
        return time.perf_counter() + iterations * self._iteration_time <= deadline

    # ---------------------------------------------------------- pieces
    def _ranked_demos(self, prob: DeformationProblem) -> list[np.ndarray]:
        """The ``restarts`` demonstrations (continuous with the executed plan) that keep
        the most clearance at the waypoints, checked in one batched call."""
        demos = self._continuous_demos(prob)
        n_wp = len(prob.z)
        q = np.concatenate([prob.configurations(w) for w in demos])
        centers = np.tile(prob.centers, (len(demos), 1, 1))
        radii = np.tile(prob.radii, (len(demos), 1))
        clr = self.robot.capsule_clearance.nearest(q, centers, radii, 1, False, prob.activation)
        score = clr.distance[:, :, 0].reshape(len(demos), n_wp, -1)[:, 1:].min(axis=(1, 2))
        order = np.argsort(-score)[: self.restarts]
        return [demos[i] for i in order]

    def _continuous_demos(self, prob: DeformationProblem) -> list[np.ndarray]:
        """Demo weights with the smallest D-weighted change that matches the executed
        plan's position and phase velocity at the current phase."""
        e_rows, _, _ = prob.continuity_rows(prob.given)  # rows E: E w = E w_given
        target = e_rows @ prob.given
        d_inv = np.linalg.inv(self.d_matrix) if self.covariance == "full" else np.diag(1.0 / np.diag(self.d_matrix))
        gram = e_rows @ d_inv @ e_rows.T
        out = []
        for w_demo in self.promp.demo_weights:
            lam = np.linalg.solve(gram + 1e-12 * np.eye(len(gram)), target - e_rows @ w_demo)
            out.append(w_demo + d_inv @ e_rows.T @ lam)
        return out

    def _qp_step(self, prob: DeformationProblem, current: Evaluation, trust: np.ndarray, deadline: float):
        """The QP step ``dw`` and its predicted leftover violation ``tau`` (m); (None, inf)
        if ProxQP fails, or if the hard QP failed so close to ``deadline`` that the
        elastic one (which costs about twice as much) would overrun it.

        First with hard clearance rows; if that QP is infeasible (the linearised
        margin cannot be met inside the trust region), again with elastic rows: one
        shared slack ``tau >= 0`` enters every clearance row, ``G dw + tau >= h``,
        priced at ``violation_price`` per metre, which minimises the largest violation.
        """
        s = self.scale
        w = current.weights
        g_rows, g_rhs = prob.clearance_rows(current, trust, self.rows_per_waypoint, self.target_slack)
        l_rows, l_lo, l_hi = prob.limit_rows(w, trust)
        c_rows, c_lo, c_hi = prob.continuity_rows(w)
        soft = g_rows * s[None, :]
        hard = np.vstack([l_rows, c_rows]) * s[None, :]
        box = trust / s
        hard_lo, hard_hi = self._reachable(hard, np.concatenate([l_lo, c_lo]), np.concatenate([l_hi, c_hi]), box)
        grad = s * (2.0 * self.d_matrix @ (w - prob.mu))
        if not self._elastic:
            # a row asking for more than it can get is capped at 90 % of what it can
            # get inside the box while the continuity rows hold (its gradient projected
            # on their null space): the hard QP stays likely feasible and makes progress
            e = c_rows * s[None, :]
            free = soft - (soft @ e.T) @ np.linalg.solve(e @ e.T + 1e-12 * np.eye(len(e)), e)
            attainable = np.abs(free) @ box
            capped = np.minimum(g_rhs, np.where(g_rhs > 0, 0.9 * attainable, g_rhs))
            tick = time.perf_counter()
            x = self._proxqp(self.h_scaled, grad, np.vstack([soft, hard]), np.concatenate([capped, hard_lo]),
                             np.concatenate([np.full(len(g_rhs), INF), hard_hi]), -box, box, max_iter=15)
            if x is not None:
                return x * s, float(np.max(g_rhs - capped, initial=0.0))
            self._elastic = True  # proving infeasibility is slow: stay elastic for this solve
            if time.perf_counter() + 2.0 * (time.perf_counter() - tick) > deadline:
                return None, np.inf
        n = len(w)
        h = np.zeros((n + 1, n + 1))
        h[:n, :n] = self.h_scaled
        h[n, n] = 1.0
        rows = np.zeros((len(soft) + len(hard), n + 1))
        rows[:len(soft), :n], rows[:len(soft), n], rows[len(soft):, :n] = soft, 1.0, hard
        x = self._proxqp(h, np.concatenate([grad, [self.violation_price]]), rows,
                         np.concatenate([g_rhs, hard_lo]), np.concatenate([np.full(len(g_rhs), INF), hard_hi]),
                         np.concatenate([-box, [0.0]]), np.concatenate([box, [current.clearance_violation + 1.0]]))
        if x is None:
            return None, np.inf
        if x[n] < 1e-6:
            self._elastic = False  # the margin is reachable again: hard rows are cheaper
        return x[:n] * s, float(x[n])

    @staticmethod
    def _reachable(rows, lo, hi, box):
        """Linear rows ``lo <= rows x <= hi`` that the plan violates now (``lo > 0`` or
        ``hi < 0``: a goal or limit it does not meet yet) ask for at most 90 % of what
        the trust box can give each row on its own, so that the QP stays feasible and
        each step closes part of the gap; rows that hold keep their bounds."""
        attainable = 0.9 * (np.abs(rows) @ box)
        return np.where(lo > 0, np.minimum(lo, attainable), lo), np.where(hi < 0, np.maximum(hi, -attainable), hi)

    @staticmethod
    def _proxqp(h, g, rows, lo, hi, box_lo, box_hi, max_iter: int = 100):
        """Solve ``min 1/2 x'Hx + g'x, lo <= rows x <= hi, box_lo <= x <= box_hi`` with
        ProxQP (rows are normalised first); None unless solved."""
        norms = np.maximum(np.linalg.norm(rows, axis=1), 1e-12)
        rows, lo, hi = rows / norms[:, None], lo / norms, np.where(hi >= INF, INF, hi / norms)
        qp = proxsuite.proxqp.dense.QP(len(g), 0, len(rows), True)
        qp.settings.eps_abs = 1e-6
        qp.settings.verbose = False
        qp.settings.max_iter = max_iter
        qp.init(h, g, None, None, rows, lo, hi, box_lo, box_hi, compute_preconditioner=False)
        qp.solve()
        if qp.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
            return None
        return qp.results.x.copy()

    @staticmethod
    def _better(candidate: Evaluation, current: Evaluation, prob: DeformationProblem) -> bool:
        """Filter acceptance: less violation, or still feasible with a lower objective."""
        if candidate.violation < current.violation - 1e-6:
            return True
        if candidate.violation <= 0.0 and current.violation <= 0.0:
            return prob.objective(candidate.weights) < prob.objective(current.weights)
        return False

    @staticmethod
    def _pick(best: Evaluation, current: Evaluation, prob: DeformationProblem) -> Evaluation:
        if current.violation < best.violation:
            return current
        if current.violation <= 0.0 and prob.objective(current.weights) <= prob.objective(best.weights):
            return current
        return best

    def _result(self, ev: Evaluation, status: str, iterations: int, start: float, prob) -> Deformation:
        weights = ev.weights.copy()
        weights.setflags(write=False)
        return Deformation(weights, ev.min_clearance(self.margin), status, iterations,
                           time.perf_counter() - start, prob.objective(ev.weights))
