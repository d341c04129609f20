"""A SciPy SLSQP solver of the same deformation problem: the reference for tests and
benchmarks, not for the online path.

It minimises the same objective under the same constraint pieces as
:class:`~armadapt.adapt.spatial.SpatialDeformer` (see :mod:`armadapt.adapt.problem`):
each piece's :meth:`constraint` gives its rows as functions ``g(w) >= 0`` with their
gradients (exact for limits, continuity and the goal; for the link clearance the
distance of every window and body after the first at its sample, to its nearest
sphere). Which sample and sphere, the motion bounds between samples and the limit pads
depend on ``w`` but have no useful gradient; they are held at the values of the run's
start within an SLSQP run (the smooth problem the SQP linearises) and chosen anew at
its solution, ``outer`` times.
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
    iterations = 0
    for _ in range(outer):
        cons = [_frozen(piece, w) for piece in prob.pieces]
        res = minimize(prob.objective, w, jac=prob.objective_gradient, constraints=cons, method="SLSQP",
                       options={"maxiter": maxiter, "ftol": 1e-9})
        iterations += int(res.nit)
        w = res.x
    ev = prob.evaluate(w)
    return ReferenceResult(w, prob.objective(w), ev.min_clearance(), ev.violation <= 1e-6,
                           time.perf_counter() - start, iterations)


def _frozen(piece, w_ref) -> dict:
    """An SLSQP constraint from ``piece``: linear pieces exactly; the clearance piece with
    its samples, spheres and bounds held at ``w_ref``."""
    if piece.name == "clearance":
        function = piece.frozen(w_ref)
        return {"type": "ineq", "fun": lambda x: function(x)[0], "jac": lambda x: function(x)[1]}
    values, grad = piece.constraint(w_ref)
    offset = values - grad @ w_ref  # linear: g(w) = grad w + offset
    return {"type": "ineq", "fun": lambda x, g=grad, o=offset: g @ x + o, "jac": lambda x, g=grad: g}
