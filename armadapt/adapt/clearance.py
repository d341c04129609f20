"""Constraint piece: every link keeps ``margin`` from the forecast spheres, along the path.

The clearance of a plan is checked by :class:`~armadapt.adapt.path.PathCheck` (a lower
bound per window and body, between samples too). A sample at phase ``z`` whose
nearest sphere is at distance ``d`` with inflation ``delta`` gives the row

    d + (dd/dq) Psi(z)^T dw >= margin + delta + target_slack

(``dd/dq = -n^T J_p`` from :meth:`armadapt.Robot.clearance`), the distance linearised in
the step; ``target_slack`` asks a little beyond the margin while the plan is unsafe,
so that steps land inside despite the curvature the linearisation misses (a tenth of
it once the plan is safe: a margin kept 2 mm wider than asked costs objective). Rows come from each window's samples
(the waypoint, or the fine phases of a refined window): per window the pairs with the
least slack whose gradients point in different directions (|cos| < 0.95: the hand,
fingers and wrist near one sphere all ask for the same motion, and one row says it),
and only pairs a step inside the trust region can reach (their slack is less than
``sum_i |dd/dq_i| trust_i``). The first window (the arm now) is fixed by continuity:
no plan changes it, so it gives no rows and no violation, and :attr:`ClearanceState.inside_now`
reports it instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .path import PathCheck, PathClearance
from .rows import Rows, trust_per_joint


@dataclass(frozen=True, eq=False)
class ClearanceState:
    """``path``: the checked plan; ``violation``: largest margin violation from the
    second window on (m); ``inside_now``: the arm, as it moves now, is inside the margin;
    ``min_clearance``: a lower bound on the clearance of the whole remaining path (m)."""

    path: PathClearance
    violation: float
    inside_now: bool
    min_clearance: float


class LinkClearance:
    """Whole-arm clearance rows from a :class:`PathCheck` (module docstring)."""

    name = "clearance"

    def __init__(self, path: PathCheck, rows_per_window: int = 2, target_slack: float = 2e-3, nearest: int = 3):
        self.path = path
        self.margin = path.margin
        self.rows_per_window = int(rows_per_window)
        self.target_slack = float(target_slack)
        self.nearest = int(nearest)
        self.nq, self.n_basis = path.nq, path.n_basis

    def evaluate(self, w, jacobian: bool = False, near=None) -> ClearanceState:
        """``near``: ``(state, step_reach, cushion)`` of a plan ``w`` differs from by a step
        that moves each body at most ``step_reach`` (B,) m: pairs that ``state`` shows
        clear by more than that plus ``cushion`` (B,) are not searched again (their
        bound carries over; see :meth:`PathCheck.clearance`)."""
        known = cushion = None
        if near is not None:
            state, reach, cushion = near
            known = state.path.slack + self.margin - reach[None, :]
        pc = self.path.clearance(w, jacobian, self.nearest, known, cushion)
        later = pc.slack[1:]
        violation = float(max(0.0, -later.min())) if later.size else 0.0
        return ClearanceState(pc, violation, bool(pc.slack[0].min() < 0.0), pc.min_clearance(self.margin))

    def rows(self, state: ClearanceState, trust: np.ndarray) -> Rows:
        pc = state.path
        target = self.target_slack if state.violation > 0.0 else 0.1 * self.target_slack
        a, need = window_rows(pc.distance, pc.inflation, pc.jacobian, pc.sample, self.path.phi_fine,
                              trust_per_joint(trust, self.nq), self.margin + target, self.rows_per_window, 0.95)
        return Rows(a, -need, np.full(len(need), np.inf), "soft")

    def constraint(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Per (window after the first, body): its slack (m; >= 0 is safe) and the gradient
        from its sample's nearest sphere, with the samples and motion bounds re-chosen at ``w``."""
        pc = self.path.clearance(w, True, 1)
        return self._values(pc.slack[1:], pc.jacobian[1:, :, 0], pc.sample[1:])

    def frozen(self, w_ref):
        """``constraint`` with the samples, spheres and motion bounds of ``w_ref`` held
        fixed: the smooth problem whose linearisation the SQP steps take (the reference
        solver works on it)."""
        pc = self.path.clearance(w_ref, False, 1)
        sample, sphere, infl = pc.sample[1:], pc.sphere[1:, :, 0], pc.inflation[1:]
        j, b = np.nonzero(sphere >= 0)
        centres = self.path.centers[1:][j, sphere[j, b]]
        radii = self.path.radii[1:][j, sphere[j, b]]
        caps = self.path.robot.capsule_clearance
        n_body = caps.n_bodies
        mask = np.zeros((len(j), n_body), dtype=bool)
        mask[np.arange(len(j)), b] = True
        far = np.minimum(pc.distance[1:, :, 0], self.path.activation) - infl - self.margin  # no sphere: a bound

        def function(w):
            q = self.path.phi_fine[sample[j, b]] @ self.path.promp.weight_matrix(w).T
            near = caps.nearest(q, centres[:, None], radii[:, None], 1, True, np.inf, bodies=mask)
            value = far.copy()
            value[j, b] = near.distance[np.arange(len(j)), b, 0] - infl[j, b] - self.margin
            grad_q = np.zeros(value.shape + (self.nq,))
            grad_q[j, b] = near.jacobian[np.arange(len(j)), b, 0]
            return self._values(value, grad_q, sample)
        return function

    def _values(self, value, grad_q, sample):
        """Flattened values (finite) and their w-gradients (``grad_q`` through the basis at ``sample``)."""
        phi = self.path.phi_fine[sample]  # (J-1, B, N)
        grad = (grad_q[:, :, :, None] * phi[:, :, None, :]).reshape(-1, self.nq * self.n_basis)
        finite = np.isfinite(value).reshape(-1)
        return np.where(finite, value.reshape(-1), 1.0), np.where(finite[:, None], grad, 0.0)


@numba.njit(cache=True, nogil=True)
def window_rows(distance, inflation, jacobian, sample, phi_fine, step, offset, per_window,
                parallel):  # pragma: no cover - compiled
    """Soft rows per window after the first, as :meth:`LinkClearance.rows` (module
    docstring) and the self-collision piece choose them: of the (body, sphere) pairs
    (J, B, K) with ``need = distance - inflation - offset`` less than ``sum_i |dd/dq_i|
    step_i`` (+1 mm), taken by increasing need, the first ``per_window`` whose
    gradients are not nearly parallel (|cos| >= ``parallel``; > 1: never) to one already
    taken there (a pair the joints cannot move is never taken). Returns the rows
    ``dd/dq (x) Psi(z)`` (R, nq N), ``z`` the pair's fine ``sample``, and their ``need``
    (R,), window by window."""
    n_wp, n_body, n_keep = distance.shape
    nq, n_basis = jacobian.shape[3], phi_fine.shape[1]
    a = np.zeros(((n_wp - 1) * per_window, nq * n_basis))
    need_out = np.empty((n_wp - 1) * per_window)
    need = np.empty(n_body * n_keep)
    order = np.empty(n_body * n_keep, dtype=np.int64)
    taken = np.empty(per_window, dtype=np.int64)
    rows = 0
    for j in range(1, n_wp):
        count = 0
        for b in range(n_body):
            for k in range(n_keep):
                value = distance[j, b, k] - inflation[j, b] - offset
                reach = 0.0
                for i in range(nq):
                    reach += abs(jacobian[j, b, k, i]) * step[i]
                if value < reach + 1e-3:  # never true without a sphere (d = inf)
                    flat = b * n_keep + k
                    need[flat] = value
                    at = count  # insertion by need, stable: ties keep (body, sphere) order
                    while at > 0 and need[order[at - 1]] > value:
                        order[at] = order[at - 1]
                        at -= 1
                    order[at] = flat
                    count += 1
        n_taken = 0
        for c in range(count):
            if n_taken >= per_window:
                break
            b, k = order[c] // n_keep, order[c] % n_keep
            norm = 0.0
            for i in range(nq):
                norm += jacobian[j, b, k, i] ** 2
            if norm < 1e-12:  # a pair the joints cannot move (the base)
                continue
            distinct = True
            for t in range(n_taken):
                ob, ok = taken[t] // n_keep, taken[t] % n_keep
                dot, other = 0.0, 0.0
                for i in range(nq):
                    dot += jacobian[j, b, k, i] * jacobian[j, ob, ok, i]
                    other += jacobian[j, ob, ok, i] ** 2
                if abs(dot) >= parallel * np.sqrt(norm * other):
                    distinct = False
                    break
            if not distinct:
                continue
            taken[n_taken] = order[c]
            n_taken += 1
            phi = phi_fine[sample[j, b]]
            for i in range(nq):
                for n in range(n_basis):
                    a[rows, i * n_basis + n] = jacobian[j, b, k, i] * phi[n]
            need_out[rows] = need[order[c]]
            rows += 1
    return a[:rows], need_out[:rows]
