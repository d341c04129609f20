"""Which part of a plan is clear of the forecast spheres, at waypoints and between them.

The robot is at ``phase`` at time ``t0``; ``timing`` says when it reaches later phases:
a phase rate (1/s, constant: ``t(z) = t0 + (z - phase) / rate``) or any function from
phases to times. For weights ``w`` (``q(z) = Psi(z)^T w``) the remaining path is cut
into ``n_waypoints`` windows ``[z_j - D/2, z_j + D/2]`` around waypoints ``z_j``
(uniform from ``phase`` to 1, spacing ``D``), each sampled at ``2 SUBSAMPLES + 1`` fine
phases (spacing ``h_f = D / (2 SUBSAMPLES)``), and every body b must keep ``margin``
from every sphere due during its window's time.

The bound between samples. A capsule moves rigidly, so every point of it moves at most
as far as the farther of its two end points (the motion is affine along the segment).
Over a phase interval ``[z_a, z_b]`` of length ``h`` a point ``x(z)`` stays within
``h^2 / 8 M_b`` of its chord (the interpolation error bound), with ``M_b`` a bound on
``|x''|`` for any point of body b (:meth:`PathCheck.curvature`):

    |x''| <= sum_i rho_bi |q_i''| + 2 max_i rho_bi (sum_i |q_i'|)^2

(``rho`` = the lever arms of :attr:`armadapt.Robot.displacement_bound`; the second term
is the centripetal part of a chain of rotations; ``'`` = d/dz). So within ``t h`` of
``z_a`` a point moves at most ``t |x(z_b) - x(z_a)| + h^2 / 8 M_b``; the maxima of
``|q'|`` and ``|q''|`` between fine phases are bounded from the samples with
``M3_i = sum_n B3_n |w_in - c_i|`` >= ``|q_i'''|`` (:meth:`~armadapt.RBFBasis.derivative_bound`).
Distances are 1-Lipschitz in the points.

Two levels, per window and body (one compiled pass, :func:`_path_kernel`):

- coarse: ``slack_bj = d_b(z_j) - delta_bj - margin`` with ``delta_bj`` the larger end
  point shift from the waypoint to either window edge plus ``(D/2)^2 / 8 M_b``.
- fine, where the coarse slack is negative but the waypoint itself keeps the margin:
  every fine phase ``z_k`` of the window gets ``slack = d_b(z_k) - delta_k - margin``
  with ``delta_k`` half the larger end point shift to a neighbouring fine phase plus
  ``h_f^2 / 8 M_b`` (every phase of the window is within half a fine interval of a fine
  phase); the pair's slack is the smallest. This is tight where the coarse bound is not
  (a fast link that passes close); where the waypoint is inside the margin, no bound
  helps and the pair is violated.

The spheres of a window are the forecast steps whose sampling intervals meet its time
interval, each grown by half the particle's motion to its neighbouring steps. With
``hold`` > 0 the arm rests at the end of the motion for that long (a grasp or a
release) and the last window lasts that much longer. So the whole arm stays clear
between samples too, not only at them: the arm-wide generalisation of the paper's
segment distance (its eq. (3)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..clearance import SphereGroups, body_nearest, capsules_point, distance_jacobian, place_body
from ..errors import InputError
from ..kinematics import fk_one
from ..prediction import Prediction

FAR = 1.0e3  # m: where unused sphere slots sit
MERGE_TOLERANCE = 0.02  # m an arm sphere's particles may spread and still be searched as one ball
SUBSAMPLES = 4  # fine intervals per half window


def span(start: float, count: int) -> np.ndarray:
    """``count`` evenly spaced phases from ``start`` to exactly 1 (``np.linspace`` without
    its overhead, for the grids every replan rebuilds)."""
    out = start + (1.0 - start) / (count - 1) * np.arange(count, dtype=float)
    out[-1] = 1.0
    return out


@dataclass(frozen=True, eq=False)
class PathClearance:
    """A plan checked against the spheres (lengths in m), per window j and body b.

    ``slack`` (J, B): a lower bound of ``distance - margin`` over the window's phases
    (>= 0 is safe; spheres farther than the activation distance count as that far). It
    comes from one sample of the window, ``sample`` (J, B) (an index
    into the fine grid: the waypoint, or the worst fine phase of a refined pair,
    ``refined`` (J, B)), whose ``k`` nearest spheres are ``distance`` (J, B, k) (nearest
    first, inf for none) and ``sphere`` (J, B, k) (-1 for none), with Jacobians
    ``jacobian`` (J, B, k, nq) or None and the motion bound ``inflation`` (J, B) that
    goes with that sample: ``slack = distance[..., 0] - inflation - margin``.
    """

    slack: np.ndarray
    sample: np.ndarray
    distance: np.ndarray
    sphere: np.ndarray
    jacobian: np.ndarray | None
    inflation: np.ndarray
    refined: np.ndarray

    def min_clearance(self, margin: float) -> float:
        """A lower bound on the clearance of the whole remaining path (m)."""
        return float(self.slack.min() + margin) if self.slack.size else float("inf")


class PathCheck:
    """Waypoints, windows and forecast spheres of one replan (module docstring)."""

    def __init__(self, robot, promp, margin, phase, prediction: Prediction, timing, n_waypoints=30,
                 activation=0.3, hold: float = 0.0):
        if not (np.isfinite(phase) and 0.0 <= phase <= 1.0):
            raise InputError(f"phase must be in [0, 1], got {phase}")
        if not isinstance(prediction, Prediction):
            raise InputError("prediction must be an armadapt.Prediction")
        if callable(timing):
            self.arrival = timing
        else:
            rate = float(timing)
            if not (np.isfinite(rate) and rate > 0):
                raise InputError(f"phase_rate must be positive, got {timing}")
            self.arrival = lambda z, r=rate, z0=float(phase), t0=prediction.t0: t0 + (np.asarray(z) - z0) / r
        self.robot, self.promp, self.margin = robot, promp, float(margin)
        self.phase, self.t0 = float(phase), prediction.t0
        self.activation = float(activation)
        self.hold = max(float(hold), 0.0)
        self.nq, self.n_basis = promp.n_joints, promp.n_basis
        self.lever = robot.displacement_bound  # (B, nq)
        self.b3 = promp.basis.derivative_bound(3)  # (N,)
        self._grid(n_waypoints)
        self._spheres(prediction)
        self._last_profile: tuple | None = None

    # ------------------------------------------------------------ set-up
    def _grid(self, n: int) -> None:
        n_wp = max(int(n), 2)
        z = span(self.phase, n_wp)
        self.z = z
        self.times = self.arrival(z)
        spacing = z[1] - z[0]
        self.window = np.column_stack([np.maximum(z - 0.5 * spacing, z[0]), np.minimum(z + 0.5 * spacing, z[-1])])
        self.half_width = np.maximum(z - self.window[:, 0], self.window[:, 1] - z)  # (J,)
        n_fine = (n_wp - 1) * 2 * SUBSAMPLES + 1
        self.z_fine = span(self.phase, n_fine)
        self.h_fine = self.z_fine[1] - self.z_fine[0]
        self.phi_fine, self.dphi_fine, self.ddphi_fine = self.promp.basis.with_derivatives(self.z_fine)
        centre = 2 * SUBSAMPLES * np.arange(n_wp)
        self.phi = self.phi_fine[centre]  # (J, N): the waypoints are fine phases
        self.fine_lo = np.maximum(centre - SUBSAMPLES, 0)  # fine phases of window j: fine_lo..fine_hi
        self.fine_hi = np.minimum(centre + SUBSAMPLES, n_fine - 1)

    def _spheres(self, pred: Prediction) -> None:
        t_window = np.array(self.arrival(self.window), dtype=float)
        t_window[-1, 1] += self.hold  # the arm rests at the end of the motion for ``hold`` s
        lo, hi = pred.step_windows(t_window[:, 0], t_window[:, 1])
        self.empty = np.ascontiguousarray(hi <= lo)  # (J,): windows no forecast step reaches
        m, n_parts = pred.n_particles, pred.n_parts
        steps = max(int((hi - lo).max(initial=0)), 1)
        n_wp = len(self.z)
        self.centers = np.empty((n_wp, steps * n_parts * m, 3))
        self.radii = np.empty((n_wp, steps * n_parts * m))
        centre, radius = np.empty((n_wp, steps * n_parts, 3)), np.empty((n_wp, steps * n_parts))
        # part-major per step: the particles of one sphere of the arm lie together
        # a fresh writable array: numba compiles a read-only argument as another type (a
        # Prediction's arrays are read-only, a reshape may or may not copy them)
        points = np.array(pred.points.transpose(0, 2, 1, 3).reshape(pred.n_steps, n_parts * m, 3), order="C")
        _gather_spheres(points, np.repeat(pred.radii, m), m, lo.astype(np.int64), hi.astype(np.int64),
                        self.centers, self.radii, centre, radius)
        # the spheres of a window come as one group of particles per forecast step and sphere of the arm
        self.groups = SphereGroups(m, centre, radius)
        self.n_parts = n_parts  # spheres of the person per particle (groups.size: particles per sphere)

    # --------------------------------------------------------- evaluation
    def configurations(self, w) -> np.ndarray:
        """Joint positions at the waypoints, (J, nq)."""
        return self.phi @ self.promp.weight_matrix(w).T

    def profile(self, w) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(weight matrix (nq, N), joint positions at the fine phases (F, nq), curvature
        (B,))`` of plan ``w``; the last plan's are kept, since every piece of one evaluation
        asks for the same plan's."""
        w = np.asarray(w, dtype=float)
        last = self._last_profile
        if last is not None and np.array_equal(last[0], w):
            return last[1]
        wm = self.promp.kernel_weights(w)
        curvature, speed = self._bounds(wm)
        out = (wm, np.ascontiguousarray(self.phi_fine @ wm.T), curvature)
        self._last_profile = (w.copy(), out, speed)
        return out

    def joint_speed(self, w) -> np.ndarray:
        """(nq,): ``Q1_i``, a bound on ``|q_i'|`` over the rest of plan ``w`` (rad per unit
        phase; the fine grid's largest plus ``h_f^2 / 8 M3_i`` for what lies between)."""
        self.profile(w)
        return self._last_profile[2]

    def curvature(self, w) -> np.ndarray:
        """(B,): ``M_b``, a bound on ``|d^2 x / dz^2|`` of any point of body b (m per unit
        phase squared) over the rest of the plan (module docstring)."""
        return self._bounds(self.promp.kernel_weights(w))[0]

    def _bounds(self, wm) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`curvature` and :meth:`joint_speed` of weight matrix ``wm``, in one pass."""
        out, speed = np.empty(len(self.lever)), np.empty(self.nq)
        _curvature(wm, self.dphi_fine, self.ddphi_fine, self.b3, self.h_fine, self.lever, out, speed)
        return out, speed

    def clearance(self, w, jacobian: bool = False, nearest: int = 3, known: np.ndarray | None = None,
                  cushion: np.ndarray | None = None) -> PathClearance:
        """Check plan ``w`` (module docstring): one compiled pass over the windows places
        every body at the waypoint and the window's edges, bounds its motion, finds its
        ``nearest`` spheres at the waypoint and, where that bound fails, at every fine
        phase of the window.

        ``known`` (J, B): lower bounds (m) on each body's distance over each window that
        already hold for ``w`` (e.g. a nearby plan's, less how far the change moves the
        body); a pair known to keep ``margin + cushion[b]`` is not searched again and
        reports that bound (no spheres, no rows)."""
        caps, chain = self.robot.capsule_clearance, self.robot.chain
        _, q_fine, curvature = self.profile(w)
        half = 0.5 * (self.z[1] - self.z[0]) if len(self.z) > 1 else 0.0
        n_wp, n_body = len(self.z), caps.n_bodies
        sample = np.empty((n_wp, n_body), dtype=np.int64)
        dist = np.empty((n_wp, n_body, nearest))
        sphere = np.empty((n_wp, n_body, nearest), dtype=np.int64)
        jac = np.zeros((n_wp, n_body, nearest, self.nq) if jacobian else (1, 1, 1, 1))
        infl = np.empty((n_wp, n_body))
        slack = np.empty((n_wp, n_body))
        refined = np.zeros((n_wp, n_body), dtype=np.bool_)
        g = self.groups
        if known is None:
            known = np.full((n_wp, n_body), -np.inf)
            cushion = np.zeros(n_body)
        _path_kernel(q_fine, chain.parent, chain.rot, chain.trans, chain.axis, chain.kind,
                     chain.q_index, caps.prim_a, caps.prim_b, caps.prim_r, caps.body_start, caps.body_joint,
                     caps.body_centre, caps.body_radius, 2 * SUBSAMPLES, SUBSAMPLES, half**2 / 8.0 * curvature,
                     self.h_fine**2 / 8.0 * curvature, self.centers, self.radii, g.centre, g.radius, g.size,
                     self.margin, self.activation, jacobian, self.empty, np.ascontiguousarray(known, dtype=float),
                     np.ascontiguousarray(cushion, dtype=float), sample, dist, sphere, jac, infl, slack, refined)
        return PathClearance(slack, sample, dist, sphere, jac if jacobian else None, infl, refined)


@numba.njit(cache=True, nogil=True)
def _sphere_distance(wa, wb, prim_r, start, stop, centre, radius):  # pragma: no cover - compiled
    """Signed distance of one sphere to a placed body (capsules ``start:stop``)."""
    return capsules_point(wa, wb, prim_r, start, stop, centre[0], centre[1], centre[2], radius)[0]


@numba.njit(cache=True, nogil=True)
def capsule_shift(a0, b0, a1, b1, start, stop):  # pragma: no cover - compiled
    """Largest end point displacement of capsules ``start:stop`` between two placements."""
    out = 0.0
    for p in range(start, stop):
        da = (a1[p, 0] - a0[p, 0]) ** 2 + (a1[p, 1] - a0[p, 1]) ** 2 + (a1[p, 2] - a0[p, 2]) ** 2
        db = (b1[p, 0] - b0[p, 0]) ** 2 + (b1[p, 1] - b0[p, 1]) ** 2 + (b1[p, 2] - b0[p, 2]) ** 2
        out = max(out, np.sqrt(max(da, db)))
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _path_kernel(q_fine, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, body_start, body_joint,
                 body_centre, body_radius, stride, half, curve_coarse, curve_fine, centers, radii, g_centre,
                 g_radius, g_size, margin, activation, want_jac, empty, known, cushion, out_sample, out_dist,
                 out_sphere, out_jac, out_infl, out_slack, out_refined):  # pragma: no cover - compiled
    """Per window j (waypoint = fine phase ``stride * j``, edges ``half`` fine phases
    away) and body b (module docstring):

    1. coarse bound: the larger end point shift of b's capsules from the waypoint to
       either edge, plus the chord error of half a window (``curve_coarse``);
    2. b's nearest spheres of the window at the waypoint; slack = nearest - bound - margin;
    3. if that slack is negative: every fine phase of the window, with half the larger
       shift to its neighbours plus the fine chord error (``curve_fine``); the worst is kept.

    A pair whose ``known`` lower bound keeps ``margin + cushion[b]`` is skipped and
    reports that bound; a window no forecast step reaches (``empty``) has no sphere, so
    every body keeps the activation distance there whatever it does (no kinematics).
    Joint frames are computed for the fine phases that are used,
    once. Jacobians (``-n^T J_p`` of the witness points) of the kept sample's spheres."""
    n_fine, nj = q_fine.shape[0], parent.shape[0]
    n_wp, n_body, n_prim = centers.shape[0], body_joint.shape[0], prim_r.shape[0]
    n_keep = out_dist.shape[2]
    rots, origins = np.empty((n_fine, nj, 3, 3)), np.empty((n_fine, nj, 3))
    have = np.zeros(n_fine, dtype=np.bool_)
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    width = 2 * half + 1
    pa, pb, pc = np.empty((width, n_prim, 3)), np.empty((width, n_prim, 3)), np.empty((width, 3))
    move = np.empty(width)
    ca, cb = np.empty((n_prim, 3)), np.empty((n_prim, 3))
    fa, fb = np.empty((n_prim, 3)), np.empty((n_prim, 3))
    dist, index = np.empty(n_keep), np.empty(n_keep, dtype=np.int64)
    keep_c, keep_n = np.empty((n_keep, 3)), np.empty((n_keep, 3))
    best_c, best_n = np.empty((n_keep, 3)), np.empty((n_keep, 3))
    one, one_index = np.empty(1), np.empty(1, dtype=np.int64)
    g_bound, g_order = np.empty(g_radius.shape[1]), np.empty(g_radius.shape[1], dtype=np.int64)
    for j in range(n_wp):
        c = stride * j
        lo, hi = max(c - half, 0), min(c + half, n_fine - 1)
        framed = False
        for b in range(n_body):
            if empty[j]:
                out_sample[j, b], out_slack[j, b], out_infl[j, b] = c, activation - margin, 0.0
                for s in range(n_keep):
                    out_dist[j, b, s], out_sphere[j, b, s] = np.inf, -1
                continue
            if known[j, b] - margin >= cushion[b]:  # known to be clear: no search
                out_sample[j, b], out_slack[j, b], out_infl[j, b] = c, known[j, b] - margin, 0.0
                for s in range(n_keep):
                    out_dist[j, b, s], out_sphere[j, b, s] = np.inf, -1
                continue
            if not framed:
                for k in (c, lo, hi):
                    if not have[k]:
                        fk_one(q_fine[k], parent, rot, trans, axis, kind, q_index, rots[k], origins[k], motion, local)
                        have[k] = True
                framed = True
            jt = body_joint[b]
            start, stop = body_start[b], body_start[b + 1]
            bc0, bc1, bc2 = place_body(rots[c, jt], origins[c, jt], prim_a, prim_b, start, stop, body_centre[b], ca, cb)
            place_body(rots[lo, jt], origins[lo, jt], prim_a, prim_b, start, stop, body_centre[b], fa, fb)
            bound = capsule_shift(ca, cb, fa, fb, start, stop)
            place_body(rots[hi, jt], origins[hi, jt], prim_a, prim_b, start, stop, body_centre[b], fa, fb)
            bound = max(bound, capsule_shift(ca, cb, fa, fb, start, stop)) + curve_coarse[b]
            for s in range(n_keep):
                dist[s], index[s] = np.inf, -1
            body_nearest(ca, cb, prim_r, start, stop, bc0, bc1, bc2, body_radius[b], centers[j], radii[j],
                         g_centre[j], g_radius[j], g_size, activation, dist, index, keep_c, keep_n, g_bound,
                         g_order)
            # spheres beyond ``activation`` were skipped: they are at least that far
            sample, slack, infl = c, min(dist[0], activation) - bound - margin, bound
            for s in range(n_keep):
                out_dist[j, b, s], out_sphere[j, b, s] = dist[s], index[s]
                for r in range(3):
                    best_c[s, r], best_n[s, r] = keep_c[s, r], keep_n[s, r]
            if slack < 0.0 <= min(dist[0], activation) - margin:
                # the waypoint is clear but the motion bound fails: the worst fine phase,
                # from each one's nearest sphere (seeded with the waypoint's nearest); then its
                # k nearest. (Where the waypoint itself is inside the margin no bound can
                # help: the pair is violated and its waypoint gives the rows.)
                out_refined[j, b] = True
                seed = index[0]
                for k in range(lo, hi + 1):
                    if not have[k]:
                        fk_one(q_fine[k], parent, rot, trans, axis, kind, q_index, rots[k], origins[k], motion, local)
                        have[k] = True
                    x0, x1, x2 = place_body(rots[k, jt], origins[k, jt], prim_a, prim_b, start, stop, body_centre[b],
                                            pa[k - lo], pb[k - lo])
                    pc[k - lo, 0], pc[k - lo, 1], pc[k - lo, 2] = x0, x1, x2
                    if k > lo:
                        move[k - lo - 1] = capsule_shift(pa[k - lo - 1], pb[k - lo - 1], pa[k - lo], pb[k - lo],
                                                         start, stop)
                slack = np.inf
                for k in range(lo, hi + 1):
                    near = 0.0
                    if k > lo:
                        near = move[k - lo - 1]
                    if k < hi:
                        near = max(near, move[k - lo])
                    delta = 0.5 * near + curve_fine[b]
                    if k == c:
                        one[0] = dist[0]
                    else:
                        one[0], one_index[0] = np.inf, -1
                        if seed >= 0:
                            one[0] = _sphere_distance(pa[k - lo], pb[k - lo], prim_r, start, stop, centers[j, seed],
                                                      radii[j, seed])
                        body_nearest(pa[k - lo], pb[k - lo], prim_r, start, stop, pc[k - lo, 0], pc[k - lo, 1],
                                     pc[k - lo, 2], body_radius[b], centers[j], radii[j], g_centre[j], g_radius[j],
                                     g_size, activation, one, one_index, keep_c, keep_n, g_bound, g_order)
                    here = min(one[0], activation) - delta - margin
                    if here < slack:
                        sample, slack, infl = k, here, delta
                if sample != c:
                    i = sample - lo
                    for s in range(n_keep):
                        dist[s], index[s] = np.inf, -1
                    body_nearest(pa[i], pb[i], prim_r, start, stop, pc[i, 0], pc[i, 1], pc[i, 2], body_radius[b],
                                 centers[j], radii[j], g_centre[j], g_radius[j], g_size, activation, dist, index,
                                 keep_c, keep_n, g_bound, g_order)
                    for s in range(n_keep):
                        out_dist[j, b, s], out_sphere[j, b, s] = dist[s], index[s]
                        for r in range(3):
                            best_c[s, r], best_n[s, r] = keep_c[s, r], keep_n[s, r]
            out_sample[j, b], out_slack[j, b], out_infl[j, b] = sample, slack, infl
            if want_jac:
                for s in range(n_keep):
                    if out_sphere[j, b, s] < 0:
                        break
                    distance_jacobian(rots[sample], origins[sample], jt, best_c[s, 0], best_c[s, 1], best_c[s, 2],
                                      best_n[s, 0], best_n[s, 1], best_n[s, 2], parent, axis, kind, q_index,
                                      out_jac[j, b, s])


@numba.njit(cache=True, nogil=True)
def _gather_spheres(points, sphere_r, m, lo, hi, centers, radii, g_centre, g_radius):  # pragma: no cover - compiled
    """Window j's spheres: those of forecast steps ``lo[j]..hi[j]-1``; ``points`` (S, Q, 3)
    holds per step Q = P * m spheres of radius ``sphere_r`` (Q,), in groups of the ``m``
    particles of one sphere of the arm. Slot ``g * Q + i`` is sphere i of the window's
    g-th step, grown by half its motion to the neighbouring steps; unused slots sit at
    ``FAR`` with radius 0. Per step and group, the ball around its spheres
    (``g_centre``/``g_radius``, group ``g * P + p``); an arm sphere's group that is
    hardly larger than its spheres is that ball alone."""
    n_steps, q = points.shape[0], points.shape[1]
    n_parts = q // m
    grow = np.zeros((n_steps, q))
    for s in range(n_steps - 1):
        for k in range(q):
            hop = np.sqrt((points[s + 1, k, 0] - points[s, k, 0]) ** 2 + (points[s + 1, k, 1] - points[s, k, 1]) ** 2
                          + (points[s + 1, k, 2] - points[s, k, 2]) ** 2)
            grow[s, k] = max(grow[s, k], 0.5 * hop)
            grow[s + 1, k] = max(grow[s + 1, k], 0.5 * hop)
    part_c, part_r = np.empty((n_steps, n_parts, 3)), np.empty((n_steps, n_parts))
    for s in range(n_steps):
        for p in range(n_parts):
            for r in range(3):
                a, b = np.inf, -np.inf
                for k in range(p * m, (p + 1) * m):
                    a, b = min(a, points[s, k, r]), max(b, points[s, k, r])
                part_c[s, p, r] = 0.5 * (a + b)
            reach = 0.0
            for k in range(p * m, (p + 1) * m):
                d = np.sqrt((points[s, k, 0] - part_c[s, p, 0]) ** 2 + (points[s, k, 1] - part_c[s, p, 1]) ** 2
                            + (points[s, k, 2] - part_c[s, p, 2]) ** 2)
                reach = max(reach, d + sphere_r[k] + grow[s, k])
            part_r[s, p] = reach
    # an arm sphere (not the hand) whose particles agree to within MERGE_TOLERANCE is
    # replaced by the ball around them all: one sphere to search instead of m, at most
    # that much more cautious
    merged = np.zeros((n_steps, n_parts), dtype=np.bool_)
    for s in range(n_steps):
        for p in range(1, n_parts):
            largest = 0.0
            for k in range(p * m, (p + 1) * m):
                largest = max(largest, sphere_r[k] + grow[s, k])
            merged[s, p] = part_r[s, p] - largest <= MERGE_TOLERANCE
    n_window_steps = g_radius.shape[1] // n_parts
    for j in range(centers.shape[0]):
        if hi[j] <= lo[j]:  # no forecast step reaches this window: every slot unused
            centers[j, :, :] = FAR
            radii[j, :] = 0.0
            g_centre[j, :, :] = FAR
            g_radius[j, :] = 0.0
            continue
        for g in range(n_window_steps):
            s = lo[j] + g
            inside = s < hi[j]
            for p in range(n_parts):
                group = g * n_parts + p
                for r in range(3):
                    g_centre[j, group, r] = part_c[s, p, r] if inside else FAR
                g_radius[j, group] = part_r[s, p] if inside else 0.0
            for k in range(q):
                slot = g * q + k
                live = inside and (not merged[s, k // m] or k % m == 0)
                ball = inside and merged[s, k // m]
                for r in range(3):
                    centers[j, slot, r] = (part_c[s, k // m, r] if ball else points[s, k, r]) if live else FAR
                radii[j, slot] = (part_r[s, k // m] if ball else sphere_r[k] + grow[s, k]) if live else 0.0


@numba.njit(cache=True, nogil=True)
def _curvature(wm, dphi, ddphi, b3, h, lever, out, speed):  # pragma: no cover - compiled
    """``out[b] = sum_i rho_bi Q2_i + 2 max_i rho_bi (sum_i carried Q1_i)^2`` with ``Q1``, ``Q2``
    the largest ``|q'|``, ``|q''|`` of each joint over the fine grid, padded for what lies
    between fine phases by the third-derivative bound ``M3_i = sum_n b3_n |w_in - c_i|``;
    ``speed[i] = Q1_i``."""
    nq, n = wm.shape
    q1, q2 = np.zeros(nq), np.zeros(nq)
    for i in range(nq):
        lo, hi = np.inf, -np.inf
        for k in range(n):
            lo, hi = min(lo, wm[i, k]), max(hi, wm[i, k])
        m3 = 0.0
        for k in range(n):
            m3 += b3[k] * abs(wm[i, k] - 0.5 * (lo + hi))
        for f in range(dphi.shape[0]):
            v, a = 0.0, 0.0
            for k in range(n):
                v += dphi[f, k] * wm[i, k]
                a += ddphi[f, k] * wm[i, k]
            q1[i], q2[i] = max(q1[i], abs(v)), max(q2[i], abs(a))
        q1[i] += h * h / 8.0 * m3
        q2[i] += 0.5 * h * m3
    for b in range(lever.shape[0]):
        linear, carried, reach = 0.0, 0.0, 0.0
        for i in range(nq):
            linear += lever[b, i] * q2[i]
            if lever[b, i] > 0.0:
                carried += q1[i]
                reach = max(reach, lever[b, i])
        out[b] = linear + 2.0 * reach * carried * carried
    for i in range(nq):
        speed[i] = q1[i]
