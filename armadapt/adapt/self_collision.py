"""Constraint piece: the arm keeps clear of itself.

Every body pair the robot checks for self-collision (its SRDF's pairs, see
:attr:`armadapt.Robot.self_pairs`) keeps ``required_p`` between its capsules along the
whole remaining path, windowed like the link clearance
(:class:`~armadapt.adapt.path.PathCheck`). Per window and pair a lower bound on the
distance over the whole window, from the waypoint's distance and how far the two
bodies can move *relative to each other*:

    slack = d_ab(z_j) - sum_i rho^rel_pi Delta_ij - required_p

Joints upstream of the deepest joint the two bodies share move both rigidly, so they
cannot change the distance; every other joint i that carries a or b moves that body's
points by at most ``rho_bi |dq_i|`` (the lever arms of
:attr:`armadapt.Robot.displacement_bound`; a sequence of joint moves adds up by the
triangle inequality). ``Delta_ij`` bounds how far joint i gets from its waypoint value
within window j: the largest change over the window's fine phases plus half a fine
interval times ``Q1_i``, a bound on ``|q_i'|`` everywhere (the fine maximum padded by
``h^2 / 8 M3_i``, :meth:`~armadapt.RBFBasis.derivative_bound`). That bound needs no
kinematics between waypoints and is tight where the whole arm swings but the pair's
relative pose barely changes (neighbouring wrist links). Where it fails, the larger end
point shifts of both bodies to the window's edges plus their chord errors are tried;
where those fail too although the waypoint keeps ``required_p``, every fine phase of
the window, as the link clearance does; the pair takes the tightest bound. The row of
a sample with witness points ``x_a``, ``x_b`` and unit normal ``n`` from a to b is

    d + (dd/dq) Psi(z_j)^T dw >= required_p + delta,   dd/dq = -n^T J_a(x_a) + n^T J_b(x_b).

``required_p = min(margin, taught_p - TAUGHT_CUSHION)``: capsules over-approximate the
links, and a demonstration may bring two of them closer than ``margin`` (a gripper
folded past the base, capsules of neighbours that overlap by construction); the
deformation is then asked not to come closer than the demonstrations did, never to do
what no demonstration does. Where the window bound of the taught motion (from the start
of the motion: the widest windows a replan uses) falls short of that, by the shortfall
too, so the taught motion itself always meets the rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..clearance import distance_jacobian, place_body
from ..kinematics import fk_one
from ..obstacle import segment_params
from ..prediction import Prediction
from .clearance import window_rows
from .path import FAR, SUBSAMPLES, PathCheck, capsule_shift
from .rows import Rows, trust_per_joint

TAUGHT_CUSHION = 0.01  # m below the demonstrations' closest approach of a pair
TAUGHT_SAMPLES = 400  # phases of the taught mean searched for each pair's closest approach
SELF_ACTIVATION = 0.1  # m: pairs farther apart (less their motion bounds) get no rows; violations are still exact


@dataclass(frozen=True)
class SelfPairs:
    """The pairs kept apart: ``pairs`` (P, 2) body indices, ``required`` (P,) m, and
    their ``levers`` (P, nq, :func:`relative_levers`)."""

    pairs: np.ndarray
    required: np.ndarray
    levers: np.ndarray

    def __len__(self) -> int:
        return len(self.pairs)


def self_pairs(robot, promp, margin: float, n_waypoints: int = 30) -> SelfPairs:
    """The robot's self-collision pairs with what each must keep along a deformation of
    ``promp`` (module docstring)."""
    pairs = np.asarray(robot.self_pairs, dtype=np.int64).reshape(-1, 2)
    if not len(pairs):
        return SelfPairs(pairs, np.zeros(0), np.zeros((0, robot.nq)))
    levers = relative_levers(robot, pairs)
    q = np.ascontiguousarray(promp.mean(np.linspace(0.0, 1.0, TAUGHT_SAMPLES)))
    taught = pair_minimum(robot, q, pairs)
    wanted = np.minimum(float(margin), taught)
    far = Prediction.static([FAR, FAR, FAR], 0.0, 0.0, 1.0)
    path = PathCheck(robot, promp, 0.0, 0.0, far, 1.0 / promp.duration, n_waypoints, 0.0, 0.0)
    windows = SelfClearance(path, SelfPairs(pairs, wanted, levers), activation=np.inf)
    shortfall = np.minimum(windows.evaluate(promp.mu_w).slack.min(axis=0), 0.0)  # where the bounds need more
    return SelfPairs(pairs, np.minimum(float(margin), taught - TAUGHT_CUSHION) + shortfall, levers)


def relative_levers(robot, pairs) -> np.ndarray:
    """(P, nq): per pair, the lever arm of each joint that moves one body of the pair
    relative to the other (joints below the deepest joint they share), else 0."""
    chain, caps, lever = robot.chain, robot.capsule_clearance, robot.displacement_bound
    out = np.zeros((len(pairs), robot.nq))
    for p, (a, b) in enumerate(np.asarray(pairs).reshape(-1, 2)):
        up_a, up_b = _ancestors(chain.parent, caps.body_joint[a]), _ancestors(chain.parent, caps.body_joint[b])
        shared = set(up_a) & set(up_b)
        for body, joints in ((a, up_a), (b, up_b)):
            for j in joints:
                if j not in shared and chain.q_index[j] >= 0:
                    out[p, chain.q_index[j]] += lever[body, chain.q_index[j]]
    return out


def _ancestors(parent, joint: int) -> list[int]:
    """``joint`` and every joint above it, without the universe (0)."""
    out = []
    while joint > 0:
        out.append(int(joint))
        joint = parent[joint]
    return out


def pair_minimum(robot, q, pairs) -> np.ndarray:
    """(P,): the smallest capsule distance (m) of each body pair over configurations ``q`` (K, nq)."""
    caps, chain = robot.capsule_clearance, robot.chain
    out = np.full(len(pairs), np.inf)
    _pair_minimum(np.ascontiguousarray(np.atleast_2d(q), dtype=float), chain.parent, chain.rot, chain.trans,
                  chain.axis, chain.kind, chain.q_index, caps.prim_a, caps.prim_b, caps.prim_r, caps.body_start,
                  caps.body_joint, np.ascontiguousarray(pairs, dtype=np.int64), out)
    return out


@dataclass(frozen=True, eq=False)
class SelfState:
    """``slack`` (J, P) m (>= 0 is clear), the kept fine ``sample`` (J, P), the Jacobian
    rows (J, P, nq) or None; ``violation`` (m) from the second window on."""

    slack: np.ndarray
    sample: np.ndarray
    jacobian: np.ndarray | None
    violation: float


class SelfClearance:
    """Self-collision rows along the path (module docstring)."""

    name = "self_collision"

    def __init__(self, path: PathCheck, pairs: SelfPairs, activation: float = SELF_ACTIVATION,
                 rows_per_window: int = 2):
        self.path, self.pairs = path, pairs
        self.activation = float(activation)
        self.rel_lever = pairs.levers  # (P, nq)
        self.rows_per_window = int(rows_per_window)
        self.nq, self.n_basis = path.nq, path.n_basis

    def evaluate(self, w, jacobian: bool = False, near: tuple | None = None) -> SelfState:
        """The pairs' window slacks at ``w``. ``near`` = (state, weights, cushion): a
        state of a plan close to ``w``; when every pair keeps more than ``cushion`` (m)
        beyond how far the change can move its two bodies (lever arms times the largest
        weight change per joint, the basis being a partition of unity), that bound is
        the answer and nothing is searched (no rows can be needed)."""
        if near is not None:
            known = self._known(w, *near)
            if known is not None:
                return known
        path, caps, chain = self.path, self.path.robot.capsule_clearance, self.path.robot.chain
        wm, q_fine, curvature = path.profile(w)  # (nq, N), (F, nq), (B,)
        half = 0.5 * (path.z[1] - path.z[0]) if len(path.z) > 1 else 0.0
        n_wp, n_pair = len(path.z), len(self.pairs)
        rel_bound = self._excursion(w, q_fine, n_wp) @ self.rel_lever.T  # (J, P) m
        slack = np.full((n_wp, n_pair), np.inf)
        sample = np.zeros((n_wp, n_pair), dtype=np.int64)
        jac = np.zeros((n_wp, n_pair, self.nq) if jacobian else (1, 1, 1))
        _self_kernel(q_fine, chain.parent, chain.rot, chain.trans, chain.axis, chain.kind, chain.q_index,
                     caps.prim_a, caps.prim_b, caps.prim_r, caps.body_start, caps.body_joint, caps.body_centre,
                     caps.body_radius, self.pairs.pairs, self.pairs.required, np.ascontiguousarray(rel_bound),
                     2 * SUBSAMPLES, SUBSAMPLES, half**2 / 8.0 * curvature, path.h_fine**2 / 8.0 * curvature,
                     self.activation, jacobian, slack, sample, jac)
        later = slack[1:]
        violation = float(max(0.0, -later.min())) if later.size else 0.0
        return SelfState(slack, sample, jac if jacobian else None, violation)

    def _excursion(self, w, q_fine, n_wp: int) -> np.ndarray:
        """(J, nq): how far each joint gets from its waypoint value within each window
        (module docstring): the fine phases' largest, plus half a fine interval at the
        joint's speed bound."""
        path = self.path
        out = np.empty((n_wp, self.nq))
        _excursions(q_fine, 2 * SUBSAMPLES, SUBSAMPLES, 0.5 * path.h_fine * path.joint_speed(w), out)
        return out

    def _known(self, w, state: SelfState, weights, cushion: float) -> SelfState | None:
        moved = np.abs(np.asarray(w) - weights).reshape(self.nq, -1).max(axis=1)
        reach = self.path.robot.displacement_bound @ moved  # (B,) m
        pairs = self.pairs.pairs
        lower = state.slack - (reach[pairs[:, 0]] + reach[pairs[:, 1]])[None, :]
        if lower[1:].size and lower[1:].min() <= cushion:
            return None
        shape = (len(self.path.z), len(pairs), self.nq) if state.jacobian is not None else (1, 1, 1)
        return SelfState(lower, state.sample, np.zeros(shape) if state.jacobian is not None else None, 0.0)

    def rows(self, state: SelfState, trust: np.ndarray) -> Rows:
        """Per window after the first, the ``rows_per_window`` tightest pairs a step inside
        ``trust`` can reach (slack below ``sum_i |dd/dq_i| trust_i`` + 1 mm; a pair that no
        joint moves relative to the other is left out: no step changes it)."""
        n_wp, n_pair = state.slack.shape
        a, need = window_rows(state.slack[:, :, None], np.zeros((n_wp, n_pair)), state.jacobian[:, :, None, :],
                              state.sample, self.path.phi_fine, trust_per_joint(trust, self.nq), 0.0,
                              self.rows_per_window, 2.0)
        return Rows(a, -need, np.full(len(need), np.inf), "soft")

    def constraint(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Per (window after the first, pair) its slack and w-gradient."""
        state = self.evaluate(w, True)
        value, grad_q, sample = state.slack[1:], state.jacobian[1:], state.sample[1:]
        phi = self.path.phi_fine[sample]  # (J-1, P, N)
        grad = (grad_q[..., :, None] * phi[..., None, :]).reshape(-1, self.nq * self.n_basis)
        finite = np.isfinite(value).reshape(-1)
        return np.where(finite, value.reshape(-1), 1.0), np.where(finite[:, None], grad, 0.0)


# ------------------------------------------------------------------ kernels
@numba.njit(cache=True, nogil=True)
def _pair_distance(wa, wb, prim_r, a0, a1, b0, b1, normal, xa, xb):  # pragma: no cover - compiled
    """Signed distance of two placed bodies (capsules ``a0:a1`` and ``b0:b1``), with the
    unit normal from the first to the second and the witness points on their surfaces
    (scalar arithmetic only: no temporary arrays in this inner loop)."""
    best = np.inf
    for p in range(a0, a1):
        d1x, d1y, d1z = wb[p, 0] - wa[p, 0], wb[p, 1] - wa[p, 1], wb[p, 2] - wa[p, 2]
        for r in range(b0, b1):
            d2x, d2y, d2z = wb[r, 0] - wa[r, 0], wb[r, 1] - wa[r, 1], wb[r, 2] - wa[r, 2]
            s, t = segment_params(d1x, d1y, d1z, d2x, d2y, d2z, wa[p, 0] - wa[r, 0], wa[p, 1] - wa[r, 1],
                                  wa[p, 2] - wa[r, 2])
            cax, cay, caz = wa[p, 0] + s * d1x, wa[p, 1] + s * d1y, wa[p, 2] + s * d1z
            gx, gy, gz = wa[r, 0] + t * d2x - cax, wa[r, 1] + t * d2y - cay, wa[r, 2] + t * d2z - caz
            length = np.sqrt(gx * gx + gy * gy + gz * gz)
            d = length - prim_r[p] - prim_r[r]
            if d < best:
                best = d
                nx, ny, nz = 0.0, 0.0, 1.0
                if length > 1e-12:
                    nx, ny, nz = gx / length, gy / length, gz / length
                normal[0], normal[1], normal[2] = nx, ny, nz
                xa[0], xa[1], xa[2] = cax + prim_r[p] * nx, cay + prim_r[p] * ny, caz + prim_r[p] * nz
                xb[0] = cax + gx - prim_r[r] * nx
                xb[1] = cay + gy - prim_r[r] * ny
                xb[2] = caz + gz - prim_r[r] * nz
    return best


@numba.njit(cache=True, nogil=True)
def _pair_minimum(q, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, body_start, body_joint, pairs,
                  out):  # pragma: no cover - compiled
    nj, n_prim = parent.shape[0], prim_r.shape[0]
    r_k, o_k = np.empty((nj, 3, 3)), np.empty((nj, 3))
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    wa, wb = np.empty((n_prim, 3)), np.empty((n_prim, 3))
    normal, xa, xb, origin = np.empty(3), np.empty(3), np.empty(3), np.zeros(3)
    for k in range(q.shape[0]):
        fk_one(q[k], parent, rot, trans, axis, kind, q_index, r_k, o_k, motion, local)
        for b in range(body_joint.shape[0]):
            place_body(r_k[body_joint[b]], o_k[body_joint[b]], prim_a, prim_b, body_start[b], body_start[b + 1],
                       origin, wa, wb)
        for p in range(pairs.shape[0]):
            i, j = pairs[p, 0], pairs[p, 1]
            d = _pair_distance(wa, wb, prim_r, body_start[i], body_start[i + 1], body_start[j], body_start[j + 1],
                               normal, xa, xb)
            out[p] = min(out[p], d)


@numba.njit(cache=True, nogil=True)
def _excursions(q_fine, stride, half, pad, out):  # pragma: no cover - compiled
    """``out[j, i]``: the largest ``|q_i(z_k) - q_i(z_j)|`` over window j's fine phases, plus ``pad[i]``."""
    n_fine, nq = q_fine.shape
    for j in range(out.shape[0]):
        c = stride * j
        for i in range(nq):
            best = 0.0
            for k in range(max(c - half, 0), min(c + half, n_fine - 1) + 1):
                best = max(best, abs(q_fine[k, i] - q_fine[c, i]))
            out[j, i] = best + pad[i]


@numba.njit(cache=True, nogil=True)
def _place_all(r_k, o_k, prim_a, prim_b, body_start, body_joint, body_centre, wa, wb, centres):  # pragma: no cover
    for b in range(body_joint.shape[0]):
        x0, x1, x2 = place_body(r_k[body_joint[b]], o_k[body_joint[b]], prim_a, prim_b, body_start[b],
                                body_start[b + 1], body_centre[b], wa, wb)
        centres[b, 0], centres[b, 1], centres[b, 2] = x0, x1, x2


@numba.njit(cache=True, nogil=True)
def _self_kernel(q_fine, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, body_start, body_joint,
                 body_centre, body_radius, pairs, required, rel_bound, stride, half, curve_coarse, curve_fine,
                 activation, want_jac, out_slack, out_sample, out_jac):  # pragma: no cover - compiled
    """Window bounds per self-collision pair (module docstring): the relative-motion
    bound first; where it fails, the shift of both bodies to the window's edges, and
    where that fails although the waypoint is clear, every fine phase of the window."""
    n_fine, nj = q_fine.shape[0], parent.shape[0]
    n_wp, n_body, n_prim, n_pair = out_slack.shape[0], body_joint.shape[0], prim_r.shape[0], pairs.shape[0]
    nq = out_jac.shape[2]
    width = 2 * half + 1
    rots_k, origins_k = np.empty((n_fine, nj, 3, 3)), np.empty((n_fine, nj, 3))
    placed_a, placed_b = np.empty((n_fine, n_prim, 3)), np.empty((n_fine, n_prim, 3))
    centres = np.empty((n_fine, n_body, 3))
    have = np.zeros(n_fine, dtype=np.bool_)
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    bound = np.empty(n_body)
    move = np.empty((width, n_body))
    normal, xa, xb = np.empty(3), np.empty(3), np.empty(3)
    best_n, best_a, best_b = np.empty(3), np.empty(3), np.empty(3)
    row_a, row_b = np.empty(nq), np.empty(nq)
    for j in range(n_wp):
        c = stride * j
        lo, hi = max(c - half, 0), min(c + half, n_fine - 1)
        if not have[c]:
            fk_one(q_fine[c], parent, rot, trans, axis, kind, q_index, rots_k[c], origins_k[c], motion, local)
            _place_all(rots_k[c], origins_k[c], prim_a, prim_b, body_start, body_joint, body_centre, placed_a[c],
                       placed_b[c], centres[c])
            have[c] = True
        edges, window_placed = False, False
        for p in range(n_pair):
            ia, ib = pairs[p, 0], pairs[p, 1]
            gap = np.sqrt((centres[c, ia, 0] - centres[c, ib, 0]) ** 2 + (centres[c, ia, 1] - centres[c, ib, 1]) ** 2
                          + (centres[c, ia, 2] - centres[c, ib, 2]) ** 2) - body_radius[ia] - body_radius[ib]
            if gap - rel_bound[j, p] - required[p] > activation:
                continue
            a0, a1, b0, b1 = body_start[ia], body_start[ia + 1], body_start[ib], body_start[ib + 1]
            d = _pair_distance(placed_a[c], placed_b[c], prim_r, a0, a1, b0, b1, best_n, best_a, best_b)
            sample, slack = c, d - rel_bound[j, p] - required[p]
            if slack < 0.0:  # the shifts of both bodies to the window's edges
                if not edges:
                    for k in (lo, hi):
                        if not have[k]:
                            fk_one(q_fine[k], parent, rot, trans, axis, kind, q_index, rots_k[k], origins_k[k],
                                   motion, local)
                            _place_all(rots_k[k], origins_k[k], prim_a, prim_b, body_start, body_joint, body_centre,
                                       placed_a[k], placed_b[k], centres[k])
                            have[k] = True
                    for b in range(n_body):
                        s0, s1 = body_start[b], body_start[b + 1]
                        bound[b] = max(capsule_shift(placed_a[c], placed_b[c], placed_a[lo], placed_b[lo], s0, s1),
                                       capsule_shift(placed_a[c], placed_b[c], placed_a[hi], placed_b[hi], s0,
                                                     s1)) + curve_coarse[b]
                    edges = True
                slack = max(slack, d - bound[ia] - bound[ib] - required[p])
            if slack < 0.0 <= d - required[p]:  # the waypoint is clear, the window bounds are not: the fine phases
                if not window_placed:
                    for k in range(lo, hi + 1):
                        if not have[k]:
                            fk_one(q_fine[k], parent, rot, trans, axis, kind, q_index, rots_k[k], origins_k[k],
                                   motion, local)
                            _place_all(rots_k[k], origins_k[k], prim_a, prim_b, body_start, body_joint,
                                       body_centre, placed_a[k], placed_b[k], centres[k])
                            have[k] = True
                    for k in range(lo, hi):
                        for b in range(n_body):
                            move[k - lo, b] = capsule_shift(placed_a[k], placed_b[k], placed_a[k + 1],
                                                            placed_b[k + 1], body_start[b], body_start[b + 1])
                    window_placed = True
                fine = np.inf
                for k in range(lo, hi + 1):
                    delta = curve_fine[ia] + curve_fine[ib]
                    for b in (ia, ib):
                        shift = 0.0
                        if k > lo:
                            shift = move[k - lo - 1, b]
                        if k < hi:
                            shift = max(shift, move[k - lo, b])
                        delta += 0.5 * shift
                    here = _pair_distance(placed_a[k], placed_b[k], prim_r, a0, a1, b0, b1, normal, xa, xb)
                    here -= delta + required[p]
                    if here < fine:
                        fine = here
                        if fine > slack:
                            sample = k
                            for r in range(3):
                                best_n[r], best_a[r], best_b[r] = normal[r], xa[r], xb[r]
                if fine > slack:
                    slack = fine
                else:  # the waypoint's witness stays (its bound was the tighter)
                    sample = c
                    _pair_distance(placed_a[c], placed_b[c], prim_r, a0, a1, b0, b1, best_n, best_a, best_b)
            out_slack[j, p], out_sample[j, p] = slack, sample
            if want_jac:
                row_a[:] = 0.0
                row_b[:] = 0.0
                distance_jacobian(rots_k[sample], origins_k[sample], body_joint[ia], best_a[0], best_a[1], best_a[2],
                                  best_n[0], best_n[1], best_n[2], parent, axis, kind, q_index, row_a)
                distance_jacobian(rots_k[sample], origins_k[sample], body_joint[ib], best_b[0], best_b[1], best_b[2],
                                  -best_n[0], -best_n[1], -best_n[2], parent, axis, kind, q_index, row_b)
                for i in range(nq):
                    out_jac[j, p, i] = row_a[i] + row_b[i]
