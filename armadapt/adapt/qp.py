"""The QP of one SQP step, assembled from constraint pieces and solved with ProxQP.

In scaled variables ``u = dw / s`` (``s_i`` = the weight's demonstrated standard
deviation, which makes the "diag" Hessian ``2 I`` and the problem well conditioned)::

    min  1/2 u^T H_s u + (s * grad f)^T u + price * tau
    s.t. soft rows (clearance):   (A s) u + tau >= lo
         hard rows (the others):  lo <= (A s) u <= hi
         |u_i| <= trust_i / s_i,  0 <= tau <= tau_max

One shared elastic slack ``tau`` (m), priced at ``price`` per metre, enters every soft
row, so the QP is always feasible and minimises the largest linearised margin
violation when the margin cannot be met inside the trust region. A hard bound that
the iterate does not meet yet (``lo > 0`` or ``hi < 0``, e.g. a limit the given plan
breaks) asks for at most 90 % of what the trust box can give that row, so each step
closes part of the gap and the QP stays feasible. Only the weights that still shape
the plan are variables, and every row is normalised to unit length.

Two engines, same problem, same answer (tested against each other):

- ``"daqp"`` (default): DAQP, a dual active-set solver for small dense QPs (Arnstroem,
  Bemporad, Axehill, IEEE TAC 2022); the trust box enters as simple bounds. On the QPs
  of this deformer (40-200 rows, 43-50 weights) it takes 16-100 us, median 30 us,
  against 0.6-2.5 ms for ProxQP, whose proximal iterations (45-75 here, about 35 us
  each) dominate; see BENCHMARKS.md.
- ``"proxqp"``: ProxSuite's dense ProxQP, one solver object per problem size kept and
  warm-started from its previous solution when the size is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np
import proxsuite

from ..errors import InputError
from .rows import Rows

INF = 1e20
ENGINES = ("daqp", "proxqp")
_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED


@dataclass(frozen=True)
class Step:
    """A QP solution: the weight step ``dw`` (rad) and the predicted leftover margin
    violation ``tau`` (m); ``iterations`` of ProxQP."""

    dw: np.ndarray
    tau: float
    iterations: int


class StepQP:
    """Builds and solves one SQP step (module docstring)."""

    def __init__(self, h_scaled: np.ndarray, scale: np.ndarray, price: float = 1e5, eps: float = 1e-6,
                 max_iter: int = 200, engine: str = "daqp", damped: bool = True):
        if engine not in ENGINES:
            raise InputError(f"QP engine must be one of {ENGINES}, got {engine!r}")
        self.h_scaled, self.scale = h_scaled, scale
        self.price, self.eps, self.max_iter = float(price), float(eps), int(max_iter)
        self.engine = engine
        self.damped = bool(damped)
        self._solvers: dict = {}
        self.calls = 0
        self.failures = 0

    def reach(self, trust: np.ndarray) -> np.ndarray:
        """How far (rad per weight) a step given ``trust`` may really go: twice it when
        damped (the box is doubled). Rows that a step this long cannot make active may be
        left out; any other must be in the QP."""
        return 2.0 * np.asarray(trust) if self.damped else np.asarray(trust)

    def solve(self, grad: np.ndarray, rows: list[Rows], trust: np.ndarray, active: np.ndarray,
              tau_max: float, exact: bool = False) -> Step | None:
        """The step for objective gradient ``grad`` (in w), ``rows`` of the pieces, per-weight
        ``trust`` (rad) and ``active`` weights; None if the engine does not solve it.
        ``exact``: hard bounds the iterate breaks are asked for whole (not capped to what
        the trust box allows): None then means no step meets them."""
        n_all = len(grad)
        cols = np.flatnonzero(active & (trust > 0))
        s = self.scale[cols]
        box = trust[cols] / s
        soft = [r for r in rows if r.kind == "soft" and len(r)]
        hard = [r for r in rows if r.kind != "soft" and len(r)]
        n, m_soft = len(cols), sum(len(r) for r in soft)
        m_hard = sum(len(r) for r in hard)
        blocks = soft + hard
        c = np.empty((m_soft + m_hard, n + 1))
        if blocks:
            c[:, :n] = np.vstack([r.A for r in blocks])[:, cols] * s
            lo = np.concatenate([r.lo for r in blocks])
            hi = np.concatenate([np.full(len(r), INF) if r.kind == "soft" else r.hi for r in blocks])
        else:
            lo, hi = np.empty(0), np.empty(0)
        c[:m_soft, n] = 1.0
        c[m_soft:, n] = 0.0
        if not exact and m_hard:
            lo[m_soft:], hi[m_soft:] = _reachable(c[m_soft:, :n], lo[m_soft:], hi[m_soft:], box)
        h = np.zeros((n + 1, n + 1))
        h[:n, :n] = self.h_scaled[cols[:, None], cols]
        h[n, n] = 2.0  # tau enters the price linearly; a unit curvature keeps H definite (2 tau^2 << price tau)
        g = np.concatenate([s * grad[cols], [self.price]])
        if self.damped and not exact:
            # Levenberg-Marquardt: H + lam diag(H), lam such that the free step just fits the
            # box; the box (doubled) then rarely binds, and an active-set QP with few active
            # bounds is fast
            diag = np.diag(h)[:n]
            lam = max(float(np.max(np.abs(g[:n]) / (diag * box))) - 1.0, 0.0)
            h[np.arange(n), np.arange(n)] += lam * diag
            box = 2.0 * box
        norms = np.maximum(np.sqrt(np.einsum("ij,ij->i", c, c)), 1e-12)
        c /= norms[:, None]
        lo /= norms
        hi = np.where(hi >= INF, INF, hi / norms)
        solve = self._daqp if self.engine == "daqp" else self._proxqp
        x = solve(h, g, c, lo, hi, np.concatenate([-box, [0.0]]), np.concatenate([box, [max(tau_max, 0.0)]]))
        if x is None:
            return None
        dw = np.zeros(n_all)
        dw[cols] = x[0][:n] * s
        return Step(dw, float(max(x[0][n], 0.0)), x[1])

    def _daqp(self, h, g, c, lo, hi, box_lo, box_hi):
        self.calls += 1
        upper = np.concatenate([box_hi, np.minimum(hi, 1e30)])
        lower = np.concatenate([box_lo, np.maximum(lo, -1e30)])
        x, _, flag, info = daqp.solve(h, g, np.ascontiguousarray(c), upper, lower,
                                      np.zeros(len(upper), dtype=np.int32), primal_tol=self.eps)
        if flag < 1:
            self.failures += 1
            return None
        return np.asarray(x), int(info["iterations"])

    def _proxqp(self, h, g, c, lo, hi, box_lo, box_hi):
        n, m = len(g), len(c)
        self.calls += 1
        key = (n, m)
        qp = self._solvers.get(key)
        warm = qp is not None
        if qp is None:
            qp = self._solvers[key] = proxsuite.proxqp.dense.QP(n, 0, m, True)
            qp.settings.eps_abs = self.eps
            qp.settings.eps_rel = 0.0
            qp.settings.verbose = False
            qp.settings.max_iter = self.max_iter
        qp.settings.initial_guess = (proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT if warm
                                     else proxsuite.proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS)
        if warm:
            qp.update(h, g, None, None, c, lo, hi, box_lo, box_hi, update_preconditioner=False)
        else:
            qp.init(h, g, None, None, c, lo, hi, box_lo, box_hi, compute_preconditioner=False)
        qp.solve()
        if qp.results.info.status != _SOLVED:
            self.failures += 1
            self._solvers.pop(key, None)  # a failed solve is no warm start
            return None
        return qp.results.x.copy(), int(qp.results.info.iter)


def _reachable(rows, lo, hi, box):
    """Bounds that the iterate does not meet yet (``lo > 0`` or ``hi < 0``) ask for at most
    90 % of what the trust box can give each row on its own; the others are kept."""
    attainable = 0.9 * (np.abs(rows) @ box)
    return np.where(lo > 0, np.minimum(lo, attainable), lo), np.where(hi < 0, np.maximum(hi, -attainable), hi)
