"""Constraint piece: every link keeps its margin from the cell's static obstacles
(``obstacle_margin``, or an obstacle's own, e.g. the person margin from a seated torso).

The same windows as the link clearance (:class:`~armadapt.adapt.path.PathCheck`): per
window and (body, obstacle) pair a lower bound on the distance over the whole window,
so that nothing passes through an obstacle between samples. At the window's waypoint
the bound is the distance (:func:`armadapt.obstacle.capsule_distance`, exact for the
convex shapes) less the larger capsule end point shift to either edge of the window
and the chord error of half a window; where that fails although the waypoint is clear,
every fine phase of the window is checked with half the shift to its neighbours and
the fine chord error, as the link clearance does. A sample with distance ``d`` and
inflation ``delta`` gives the row

    d + (dd/dq) Psi(z)^T dw >= margin + delta

with ``dd/dq = -n^T J_p`` at the witness point. Pairs the taught motion violates where it
starts or ends (a base standing on the table plane, a gripper that reaches into a box
to place a part) are exempt: continuity and the goal fix those configurations, no plan
could keep them, and the demonstrations say they are meant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..clearance import distance_jacobian, place_body
from ..kinematics import fk_one
from ..obstacle import ObstacleSet, capsule_distance
from .path import SUBSAMPLES, PathCheck, capsule_shift
from .rows import Rows, trust_per_joint


@dataclass(frozen=True, eq=False)
class ObstacleState:
    """``slack`` (J, B, O) m (>= 0 is clear), the kept fine ``sample`` (J, B, O), the
    Jacobian rows (J, B, O, nq) or None, ``inflation`` (J, B, O); ``violation`` (m) from
    the second window on."""

    slack: np.ndarray
    sample: np.ndarray
    jacobian: np.ndarray | None
    inflation: np.ndarray
    violation: float


class ObstacleClearance:
    """Static-obstacle rows along the path (module docstring)."""

    name = "obstacles"

    def __init__(self, path: PathCheck, obstacles: ObstacleSet, margin: float, exempt: np.ndarray,
                 activation: float = 0.3, rows_per_window: int = 2):
        self.path, self.obstacles = path, obstacles
        self.margins, self.activation = obstacles.margins_for(margin), float(activation)
        self.exempt = np.ascontiguousarray(exempt, dtype=np.bool_)
        self.rows_per_window = int(rows_per_window)
        self.nq, self.n_basis = path.nq, path.n_basis

    def evaluate(self, w, jacobian: bool = False) -> ObstacleState:
        path, caps, chain = self.path, self.path.robot.capsule_clearance, self.path.robot.chain
        _, q_fine, curvature = path.profile(w)
        half = 0.5 * (path.z[1] - path.z[0]) if len(path.z) > 1 else 0.0
        n_wp, n_body, n_obs = len(path.z), caps.n_bodies, len(self.obstacles)
        slack = np.full((n_wp, n_body, n_obs), np.inf)
        sample = np.zeros((n_wp, n_body, n_obs), dtype=np.int64)
        infl = np.zeros((n_wp, n_body, n_obs))
        jac = np.zeros((n_wp, n_body, n_obs, self.nq) if jacobian else (1, 1, 1, 1))
        o = self.obstacles
        _obstacle_kernel(q_fine, chain.parent, chain.rot, chain.trans, chain.axis, chain.kind, chain.q_index,
                         caps.prim_a, caps.prim_b, caps.prim_r, caps.body_start, caps.body_joint, caps.body_centre,
                         caps.body_radius, o.codes, o.rotations, o.positions, o.params, o.bounding, self.exempt,
                         2 * SUBSAMPLES, SUBSAMPLES, half**2 / 8.0 * curvature, path.h_fine**2 / 8.0 * curvature,
                         self.margins, self.activation, jacobian, slack, sample, infl, jac)
        later = slack[1:]
        violation = float(max(0.0, -later.min())) if later.size else 0.0
        return ObstacleState(slack, sample, jac if jacobian else None, infl, violation)

    def rows(self, state: ObstacleState, trust: np.ndarray) -> Rows:
        need = state.slack[1:]  # (J-1, B, O)
        grad = state.jacobian[1:]
        reach = np.abs(grad) @ trust_per_joint(trust, self.nq)
        j, b, o = np.nonzero(np.isfinite(need) & (need < reach + 1e-3))
        if not len(j):
            return Rows.empty(self.nq * self.n_basis, "soft")
        order = np.lexsort((need[j, b, o], j))
        keep = np.zeros(len(order), dtype=np.bool_)
        per = {}
        for k in order:  # the tightest few pairs of each window
            if per.get(j[k], 0) < self.rows_per_window * max(len(self.obstacles), 1):
                keep[k] = True
                per[j[k]] = per.get(j[k], 0) + 1
        j, b, o = j[keep], b[keep], o[keep]
        phi = self.path.phi_fine[state.sample[1:][j, b, o]]
        g = grad[j, b, o]
        a = (g[:, :, None] * phi[:, None, :]).reshape(len(j), self.nq * self.n_basis)
        return Rows(a, -need[j, b, o], np.full(len(j), np.inf), "soft")

    def constraint(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Per (window after the first, body, obstacle) its slack and w-gradient."""
        state = self.evaluate(w, True)
        value, grad_q, sample = state.slack[1:], state.jacobian[1:], state.sample[1:]
        phi = self.path.phi_fine[sample]  # (J-1, B, O, N)
        grad = (grad_q[..., :, None] * phi[..., None, :]).reshape(-1, self.nq * self.n_basis)
        finite = np.isfinite(value).reshape(-1)
        return np.where(finite, value.reshape(-1), 1.0), np.where(finite[:, None], grad, 0.0)


def exempt_pairs(robot, promp, obstacles: ObstacleSet, margin: float, ends: float = 0.05,
                 samples: int = 11) -> np.ndarray:
    """(B, O) bool: body-obstacle pairs the taught mean motion comes closer than their
    margin to within ``ends`` of its start or its end (module docstring), for obstacles
    that allow it (``exempt_at_ends``; never a person)."""
    caps = robot.capsule_clearance
    out = np.zeros((caps.n_bodies, len(obstacles)), dtype=np.bool_)
    if not len(obstacles):
        return out
    z = np.concatenate([np.linspace(0.0, ends, samples), np.linspace(1.0 - ends, 1.0, samples)])
    q = np.ascontiguousarray(promp.mean(z))
    d = np.full((caps.n_bodies, len(obstacles)), np.inf)
    chain = robot.chain
    _body_obstacle_min(q, chain.parent, chain.rot, chain.trans, chain.axis, chain.kind, chain.q_index, caps.prim_a,
                       caps.prim_b, caps.prim_r, caps.body_start, caps.body_joint, obstacles.codes,
                       obstacles.rotations, obstacles.positions, obstacles.params, d)
    allowed = np.array([o.exempt_at_ends for o in obstacles.obstacles], dtype=np.bool_)
    out[:] = (d < obstacles.margins_for(margin)[None, :]) & allowed[None, :]
    return out


def path_obstacle_slack(robot, promp, weights, phase: float, obstacles: ObstacleSet, margin: float,
                        exempt: np.ndarray, samples: int = 60, activation: float = 0.3) -> tuple[float | None, float]:
    """(first phase from ``phase`` on where the plan comes closer than its margin
    (``margin`` or the obstacle's own) to an obstacle, or None; the smallest slack in m)
    on ``samples`` phases (a temporal scaler's check of the path it cannot change); a
    slack above ``activation`` may be reported as that lower bound."""
    if not len(obstacles) or phase >= 1.0:
        return None, float("inf")
    z = np.linspace(phase, 1.0, samples)
    q = np.ascontiguousarray(promp.trajectory(weights, z))
    caps, chain = robot.capsule_clearance, robot.chain
    per = np.full((len(z),), np.inf)
    _config_obstacle_min(q, chain.parent, chain.rot, chain.trans, chain.axis, chain.kind, chain.q_index, caps.prim_a,
                         caps.prim_b, caps.prim_r, caps.body_start, caps.body_joint, caps.body_centre,
                         caps.body_radius, obstacles.codes, obstacles.rotations, obstacles.positions,
                         obstacles.params, obstacles.bounding, obstacles.margins_for(margin),
                         np.ascontiguousarray(exempt), activation, per)
    slack = per
    bad = np.flatnonzero(slack < 0.0)
    return (float(z[bad[0]]) if len(bad) else None), float(slack.min())


# ------------------------------------------------------------------ kernels
@numba.njit(cache=True, nogil=True)
def _body_distance(wa, wb, prim_r, start, stop, code, rot, pos, params, normal, witness):  # pragma: no cover
    """Smallest signed distance of one placed body (capsules ``start:stop``) to a shape."""
    best = np.inf
    n, x = np.empty(3), np.empty(3)
    for p in range(start, stop):
        d = capsule_distance(wa[p], wb[p], prim_r[p], code, rot, pos, params, n, x)
        if d < best:
            best = d
            normal[:] = n
            witness[:] = x
    return best


@numba.njit(cache=True, nogil=True)
def _gap(bc0, bc1, bc2, body_r, code, rot, pos, bounding):  # pragma: no cover - compiled
    """A lower bound on a body's distance to a shape from their bounding balls."""
    if code == 3:
        local_z = rot[0, 2] * (bc0 - pos[0]) + rot[1, 2] * (bc1 - pos[1]) + rot[2, 2] * (bc2 - pos[2])
        return local_z - body_r
    return np.sqrt((bc0 - pos[0]) ** 2 + (bc1 - pos[1]) ** 2 + (bc2 - pos[2]) ** 2) - body_r - bounding


@numba.njit(cache=True, nogil=True)
def _far(bc0, bc1, bc2, body_r, code, rot, pos, params, bounding, activation):  # pragma: no cover - compiled
    """Whether a body's bounding ball is farther than ``activation`` from a shape."""
    return _gap(bc0, bc1, bc2, body_r, code, rot, pos, bounding) > activation


@numba.njit(cache=True, nogil=True)
def _obstacle_kernel(q_fine, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, body_start,
                     body_joint, body_centre, body_radius, codes, rots, poss, params, bounding, exempt, stride, half,
                     curve_coarse, curve_fine, margins, activation, want_jac, out_slack, out_sample, out_infl,
                     out_jac):  # pragma: no cover - compiled
    """Window bounds per (body, obstacle) (module docstring)."""
    n_fine, nj = q_fine.shape[0], parent.shape[0]
    n_wp, n_body, n_obs, n_prim = out_slack.shape[0], body_joint.shape[0], codes.shape[0], prim_r.shape[0]
    rots_k, origins_k = np.empty((n_fine, nj, 3, 3)), np.empty((n_fine, nj, 3))
    have = np.zeros(n_fine, dtype=np.bool_)
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    ca, cb, fa, fb = np.empty((n_prim, 3)), np.empty((n_prim, 3)), np.empty((n_prim, 3)), np.empty((n_prim, 3))
    width = 2 * half + 1
    pa, pb, pc = np.empty((width, n_prim, 3)), np.empty((width, n_prim, 3)), np.empty((width, 3))
    move = np.empty(width)
    normal, witness = np.empty(3), np.empty(3)
    best_n, best_x = np.empty(3), np.empty(3)
    for j in range(n_wp):
        c = stride * j
        lo, hi = max(c - half, 0), min(c + half, n_fine - 1)
        for k in (c, lo, hi):
            if not have[k]:
                fk_one(q_fine[k], parent, rot, trans, axis, kind, q_index, rots_k[k], origins_k[k], motion, local)
                have[k] = True
        for b in range(n_body):
            jt, start, stop = body_joint[b], body_start[b], body_start[b + 1]
            bc0, bc1, bc2 = place_body(rots_k[c, jt], origins_k[c, jt], prim_a, prim_b, start, stop, body_centre[b],
                                       ca, cb)
            near = False
            for o in range(n_obs):
                if not exempt[b, o] and not _far(bc0, bc1, bc2, body_radius[b], codes[o], rots[o], poss[o], params[o],
                                                 bounding[o], activation):
                    near = True
            if not near:
                continue
            place_body(rots_k[lo, jt], origins_k[lo, jt], prim_a, prim_b, start, stop, body_centre[b], fa, fb)
            bound = capsule_shift(ca, cb, fa, fb, start, stop)
            place_body(rots_k[hi, jt], origins_k[hi, jt], prim_a, prim_b, start, stop, body_centre[b], fa, fb)
            bound = max(bound, capsule_shift(ca, cb, fa, fb, start, stop)) + curve_coarse[b]
            placed = False
            for o in range(n_obs):
                if exempt[b, o] or _far(bc0, bc1, bc2, body_radius[b], codes[o], rots[o], poss[o], params[o],
                                        bounding[o], activation):
                    continue
                d = _body_distance(ca, cb, prim_r, start, stop, codes[o], rots[o], poss[o], params[o], best_n, best_x)
                margin = margins[o]
                sample, slack, infl = c, d - bound - margin, bound
                if slack < 0.0 <= d - margin:  # the waypoint is clear, the window bound is not: the fine phases
                    if not placed:
                        for k in range(lo, hi + 1):
                            if not have[k]:
                                fk_one(q_fine[k], parent, rot, trans, axis, kind, q_index, rots_k[k], origins_k[k],
                                       motion, local)
                                have[k] = True
                            x0, x1, x2 = place_body(rots_k[k, jt], origins_k[k, jt], prim_a, prim_b, start, stop,
                                                    body_centre[b], pa[k - lo], pb[k - lo])
                            pc[k - lo, 0], pc[k - lo, 1], pc[k - lo, 2] = x0, x1, x2
                            if k > lo:
                                move[k - lo - 1] = capsule_shift(pa[k - lo - 1], pb[k - lo - 1], pa[k - lo], pb[k - lo],
                                                          start, stop)
                        placed = True
                    slack = np.inf
                    for k in range(lo, hi + 1):
                        shift = 0.0
                        if k > lo:
                            shift = move[k - lo - 1]
                        if k < hi:
                            shift = max(shift, move[k - lo])
                        delta = 0.5 * shift + curve_fine[b]
                        here = _body_distance(pa[k - lo], pb[k - lo], prim_r, start, stop, codes[o], rots[o], poss[o],
                                              params[o], normal, witness) - delta - margin
                        if here < slack:
                            sample, slack, infl = k, here, delta
                            best_n[:] = normal
                            best_x[:] = witness
                out_slack[j, b, o], out_sample[j, b, o], out_infl[j, b, o] = slack, sample, infl
                if want_jac:
                    distance_jacobian(rots_k[sample], origins_k[sample], jt, best_x[0], best_x[1], best_x[2], best_n[0],
                                      best_n[1], best_n[2], parent, axis, kind, q_index, out_jac[j, b, o])


@numba.njit(cache=True, nogil=True)
def _body_obstacle_min(q, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, body_start, body_joint,
                       codes, rots, poss, params, out):  # pragma: no cover - compiled
    """``out[b, o]``: the smallest distance of body b to obstacle o over configurations ``q``."""
    nj, n_prim = parent.shape[0], prim_r.shape[0]
    r_k, o_k = np.empty((nj, 3, 3)), np.empty((nj, 3))
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    wa, wb = np.empty((n_prim, 3)), np.empty((n_prim, 3))
    normal, witness = np.empty(3), np.empty(3)
    for k in range(q.shape[0]):
        fk_one(q[k], parent, rot, trans, axis, kind, q_index, r_k, o_k, motion, local)
        for b in range(body_joint.shape[0]):
            jt, start, stop = body_joint[b], body_start[b], body_start[b + 1]
            place_body(r_k[jt], o_k[jt], prim_a, prim_b, start, stop, np.zeros(3), wa, wb)
            for o in range(codes.shape[0]):
                d = _body_distance(wa, wb, prim_r, start, stop, codes[o], rots[o], poss[o], params[o], normal,
                                   witness)
                out[b, o] = min(out[b, o], d)


@numba.njit(cache=True, nogil=True)
def _config_obstacle_min(q, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, body_start, body_joint,
                         body_centre, body_radius, codes, rots, poss, params, bounding, margins, exempt, activation,
                         out):  # pragma: no cover - compiled
    """``out[k]``: the smallest distance less its margin of any non-exempt body-obstacle
    pair at ``q[k]``; a pair whose bounding balls are farther apart than ``activation``
    gives that lower bound instead."""
    nj, n_prim = parent.shape[0], prim_r.shape[0]
    r_k, o_k = np.empty((nj, 3, 3)), np.empty((nj, 3))
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    wa, wb = np.empty((n_prim, 3)), np.empty((n_prim, 3))
    normal, witness = np.empty(3), np.empty(3)
    for k in range(q.shape[0]):
        fk_one(q[k], parent, rot, trans, axis, kind, q_index, r_k, o_k, motion, local)
        for b in range(body_joint.shape[0]):
            jt, start, stop = body_joint[b], body_start[b], body_start[b + 1]
            bc0, bc1, bc2 = place_body(r_k[jt], o_k[jt], prim_a, prim_b, start, stop, body_centre[b], wa, wb)
            for o in range(codes.shape[0]):
                if exempt[b, o]:
                    continue
                lower = _gap(bc0, bc1, bc2, body_radius[b], codes[o], rots[o], poss[o], bounding[o])
                if lower > activation:
                    out[k] = min(out[k], lower - margins[o])
                    continue
                out[k] = min(out[k], _body_distance(wa, wb, prim_r, start, stop, codes[o], rots[o], poss[o],
                                                    params[o], normal, witness) - margins[o])
