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
import numba
import numpy as np
import proxsuite

from ..errors import InputError
from .rows import AnyRows, JointRows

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
        self._h_base: tuple[bytes, np.ndarray] | None = None
        self.calls = 0
        self.failures = 0

    def reach(self, trust: np.ndarray) -> np.ndarray:
        """How far (rad per weight) a step given ``trust`` may really go: twice it when
        damped (the box is doubled). Rows that a step this long cannot make active may be
        left out; any other must be in the QP."""
        return 2.0 * np.asarray(trust) if self.damped else np.asarray(trust)

    def solve(self, grad: np.ndarray, rows: list[AnyRows], trust: np.ndarray, active: np.ndarray,
              tau_max: float, exact: bool = False) -> Step | None:
        """The step for objective gradient ``grad`` (in w), ``rows`` of the pieces, per-weight
        ``trust`` (rad) and ``active`` weights; None if the engine does not solve it.
        ``exact``: hard bounds the iterate breaks are asked for whole (not capped to what
        the trust box allows): None then means no step meets them."""
        n_all = len(grad)
        cols = np.flatnonzero(active & (trust > 0))
        s = self.scale[cols]
        box = trust[cols] / s
        blocks = [r for r in rows if r.kind == "soft" and len(r)] + [r for r in rows if r.kind != "soft" and len(r)]
        n, m_soft = len(cols), sum(len(r) for r in blocks if r.kind == "soft")
        c, lo, hi = _constraint_matrix(blocks, cols, n_all, s)
        _finish_rows(c, lo, hi, m_soft, box, not exact)
        h, g = self._hessian(cols), np.empty(n + 1)
        upper, lower = np.empty(n + 1 + len(c)), np.empty(n + 1 + len(c))
        # Levenberg-Marquardt when damped (and not exact): H + lam diag(H), lam such that
        # the free step just fits the box; the box (doubled) then rarely binds, and an
        # active-set QP with few active bounds is fast
        _step_data(h, g, upper, lower, grad, cols, s, box, self.price, max(tau_max, 0.0), lo, hi,
                   self.damped and not exact)
        solve = self._daqp if self.engine == "daqp" else self._proxqp
        x = solve(h, g, c, lower, upper)
        if x is None:
            return None
        dw = np.zeros(n_all)
        dw[cols] = x[0][:n] * s
        return Step(dw, float(max(x[0][n], 0.0)), x[1])

    def _hessian(self, cols: np.ndarray) -> np.ndarray:
        """A fresh ``H`` of the active weights and tau (tau enters the price linearly; a
        unit curvature keeps H definite, 2 tau^2 << price tau); the last one's base is kept,
        since the active weights rarely change within one replan."""
        key = cols.tobytes()
        if self._h_base is None or self._h_base[0] != key:
            n = len(cols)
            base = np.zeros((n + 1, n + 1))
            base[:n, :n] = self.h_scaled[cols[:, None], cols]
            base[n, n] = 2.0
            self._h_base = (key, base)
        return self._h_base[1].copy()

    def _daqp(self, h, g, c, lower, upper):
        """DAQP on ``lower <= (x, C x) <= upper`` (the box, then the rows)."""
        self.calls += 1
        x, _, flag, info = daqp.solve(h, g, c, upper, lower, np.zeros(len(upper), dtype=np.int32),
                                      primal_tol=self.eps)
        if flag < 1:
            self.failures += 1
            return None
        return np.asarray(x), int(info["iterations"])

    def _proxqp(self, h, g, c, lower, upper):
        """ProxQP on the same problem (the box as its box constraints)."""
        n, m = len(g), len(c)
        box_lo, box_hi, lo, hi = lower[:n], upper[:n], lower[n:], upper[n:]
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


def _constraint_matrix(blocks: list, cols: np.ndarray, n_all: int, s: np.ndarray):
    """``(C, lo, hi)`` of ``blocks`` (soft ones first) in the scaled active variables:
    ``C[:, :n] = A[:, cols] s``, ``C[:, n]`` = 1 for soft rows (tau), 0 for hard ones; a
    soft row's ``hi`` is INF. :class:`JointRows` are written from their compact form."""
    n = len(cols)
    m = sum(len(r) for r in blocks)
    c = np.zeros((m, n + 1))
    lo, hi = np.empty(m), np.empty(m)
    column = np.full(n_all, -1, dtype=np.int64)
    column[cols] = np.arange(n)
    start = 0
    for r in blocks:
        stop = start + len(r)
        if isinstance(r, JointRows):
            _write_joint_rows(c, start, r.basis, r.joints, column, s)
        else:
            _write_dense_rows(c, start, r.A, cols, s)
        lo[start:stop] = r.lo
        if r.kind == "soft":
            c[start:stop, n] = 1.0
            hi[start:stop] = INF
        else:
            hi[start:stop] = r.hi
        start = stop
    return c, lo, hi


@numba.njit(cache=True, nogil=True)
def _write_dense_rows(c, start, a, cols, s):  # pragma: no cover - compiled
    """Rows ``start...`` of ``c`` get ``a[:, cols] s`` (the active columns, scaled)."""
    for r in range(a.shape[0]):
        for k in range(cols.shape[0]):
            c[start + r, k] = a[r, cols[k]] * s[k]


@numba.njit(cache=True, nogil=True)
def _write_joint_rows(c, start, basis, joints, column, s):  # pragma: no cover - compiled
    """Row ``start + r`` of ``c`` (zero) gets ``basis[r] s`` in joint ``joints[r]``'s
    active columns (``column`` maps a weight to its QP column, -1 if inactive)."""
    n_basis = basis.shape[1]
    for r in range(basis.shape[0]):
        first = joints[r] * n_basis
        for b in range(n_basis):
            k = column[first + b]
            if k >= 0:
                c[start + r, k] = basis[r, b] * s[k]


@numba.njit(cache=True, nogil=True)
def _step_data(h, g, upper, lower, grad, cols, s, box, price, tau_max, lo, hi, damped):  # pragma: no cover
    """In place: the gradient ``g = (s grad[cols], price)``; when ``damped``, ``H``'s
    first ``n`` diagonal entries times ``1 + lam`` with ``lam = max_i |g_i| / (H_ii box_i)
    - 1`` (at least 0) and the box doubled; ``lower``/``upper`` = the box (``0 <= tau <=
    tau_max``), then the rows' bounds (clipped to +-1e30, DAQP's infinity)."""
    n = cols.shape[0]
    lam = 0.0
    for i in range(n):
        g[i] = s[i] * grad[cols[i]]
        if damped:
            lam = max(lam, abs(g[i]) / (h[i, i] * box[i]) - 1.0)
    g[n] = price
    widen = 2.0 if damped else 1.0
    for i in range(n):
        if damped:
            h[i, i] *= 1.0 + lam
        upper[i], lower[i] = widen * box[i], -widen * box[i]
    upper[n], lower[n] = tau_max, 0.0
    for r in range(lo.shape[0]):
        upper[n + 1 + r], lower[n + 1 + r] = min(hi[r], 1e30), max(lo[r], -1e30)


@numba.njit(cache=True, nogil=True)
def _finish_rows(c, lo, hi, m_soft, box, capped):  # pragma: no cover - compiled
    """In place, row by row: a hard bound the iterate does not meet yet (``lo > 0`` or
    ``hi < 0``) asks for at most 90 % of what the trust ``box`` can give that row on its
    own, ``0.9 sum_j |C_ij| box_j`` (if ``capped``); then the row and its bounds are
    divided by the row's length (bounds at +-INF stay there)."""
    m, width = c.shape
    n = width - 1
    for i in range(m):
        length, attainable = 0.0, 0.0
        for j in range(width):
            length += c[i, j] * c[i, j]
        if capped and i >= m_soft:
            for j in range(n):
                attainable += abs(c[i, j]) * box[j]
            attainable *= 0.9
            if lo[i] > 0.0:
                lo[i] = min(lo[i], attainable)
            if hi[i] < 0.0:
                hi[i] = max(hi[i], -attainable)
        length = max(np.sqrt(length), 1e-12)
        for j in range(width):
            c[i, j] /= length
        if abs(lo[i]) < INF:
            lo[i] /= length
        if abs(hi[i]) < INF:
            hi[i] /= length
