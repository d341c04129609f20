"""A SciPy SLSQP solver of the same deformation problem: the reference for tests and
benchmarks, not for the online path.

It minimises the same objective under the same constraints as
:class:`~armadapt.adapt.spatial.SpatialDeformer` (see :mod:`armadapt.adapt.problem`):
the nonlinear clearance ``min_s d_bjs(w) - delta_bj - margin >= 0`` for every body b
and waypoint j after the current one (gradient from the closest sphere), and the
limit and continuity rows, which are linear in ``w``. The motion bounds ``delta``
depend on ``w`` but have no useful gradient; they are held fixed during an SLSQP run
and recomputed at its solution, ``outer`` times.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from .problem import DeformationProblem


@dataclass(frozen=True)
class ReferenceResult:
    weights: np.ndarray
    objective: float
    min_clearance: float
    feasible: bool
    solve_time: float
    iterations: int


def solve_slsqp(prob: DeformationProblem, w0=None, outer: int = 3, maxiter: int = 300) -> ReferenceResult:
    """Solve ``prob`` with SLSQP from ``w0`` (default: the executed plan)."""
    start = time.perf_counter()
    w = np.array(prob.given if w0 is None else w0, dtype=float)
    c_rows, c_lo, c_hi = prob.continuity_rows(np.zeros_like(w))
    lim_rows, lim_lo, lim_hi = _all_limit_rows(prob)
    iterations = 0
    for _ in range(outer):
        inflation = prob.inflation(w)
        cons = [
            {"type": "ineq", "fun": lambda x: c_rows @ x - c_lo, "jac": lambda x: c_rows},
            {"type": "ineq", "fun": lambda x: c_hi - c_rows @ x, "jac": lambda x: -c_rows},
            {"type": "ineq", "fun": lambda x: lim_rows @ x - lim_lo, "jac": lambda x: lim_rows},
            {"type": "ineq", "fun": lambda x: lim_hi - lim_rows @ x, "jac": lambda x: -lim_rows},
            {"type": "ineq", "fun": lambda x, infl=inflation: _clearance(prob, x, infl)[0],
             "jac": lambda x, infl=inflation: _clearance(prob, x, infl)[1]},
        ]
        res = minimize(prob.objective, w, jac=prob.objective_gradient, constraints=cons, method="SLSQP",
                       options={"maxiter": maxiter, "ftol": 1e-9})
        iterations += int(res.nit)
        w = res.x
    ev = prob.evaluate(w)
    return ReferenceResult(w, prob.objective(w), ev.min_clearance(prob.margin), ev.violation <= 1e-6,
                           time.perf_counter() - start, iterations)


def _clearance(prob: DeformationProblem, w, inflation):
    """Per (waypoint after the current, body): clearance slack and its w-gradient."""
    q = prob.configurations(w)
    clr = prob.robot.capsule_clearance.nearest(q, prob.centers, prob.radii, 1, True)
    d, g = clr.distance[1:, :, 0], clr.jacobian[1:, :, 0]  # (J-1, B), (J-1, B, nq)
    slack = (d - inflation[1:] - prob.margin).reshape(-1)
    grad = (g[:, :, :, None] * prob.phi[1:, None, None, :]).reshape(len(slack), -1)
    return slack, grad


def _all_limit_rows(prob: DeformationProblem):
    """Every position and velocity limit row of the limit grid, in w (not dw)."""
    nq, n = prob.nq, prob.n_basis
    rows, lo, hi = [], [], []
    for basis, low, high in ((prob.phi_lim, prob.q_lo, prob.q_hi), (prob.dphi_lim, -prob.qd_max, prob.qd_max)):
        for k in range(len(basis)):
            for i in range(nq):
                row = np.zeros(nq * n)
                row[i * n:(i + 1) * n] = basis[k]
                rows.append(row)
                lo.append(low[i])
                hi.append(high[i])
    return np.array(rows), np.array(lo), np.array(hi)
