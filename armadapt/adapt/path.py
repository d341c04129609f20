"""Which part of a plan is clear of the forecast hand, at waypoints and between them.

The robot is at ``phase`` at time ``t0``; ``timing`` says when it reaches later phases:
a phase rate (1/s, constant: ``t(z) = t0 + (z - phase) / rate``) or any function from
phases to times. For weights ``w`` (``q(z) = Psi(z)^T w``) and ``n_waypoints`` phases
``z_j`` from ``phase`` to 1, every body b must keep ``d_bj(w) - delta_bj(w) >= margin``
against every sphere due during waypoint j's time window:

- ``d_bj`` is the capsule distance at ``q(z_j)``;
- ``delta_bj`` bounds how far any point of body b moves while the phase runs over the
  window ``[z_{j-1/2}, z_{j+1/2}]``. A capsule moves rigidly, so every point of it
  moves at most as far as the farther of its two segment end points (the motion is
  affine along the segment); the end points are placed exactly at ``SUBSAMPLES``
  sub-phases per half window, and between sub-phases a point moves at most
  ``sum_i rho_bi |dq_i|`` (``rho`` = the lever arms of
  :attr:`armadapt.Robot.displacement_bound`). So ``delta_bj = max_sub |end point
  shift| + max_sub-interval sum_i rho_bi |dq_i|``;
- the spheres of a window are the forecast steps whose sampling intervals meet it,
  each grown by half the particle's motion to its neighbouring steps.

So the whole arm stays clear between waypoints too, not only at them: the arm-wide
generalisation of the paper's segment distance (its eq. (3)). With ``hold`` > 0 the arm
rests at the end of the motion for that long (a grasp or a release), and the last
window lasts that much longer.
"""

from __future__ import annotations

import numba
import numpy as np

from ..errors import InputError
from ..prediction import Prediction

FAR = 1.0e3  # m: where unused sphere slots sit
SUBSAMPLES = 4  # sub-phases per half window for the motion bound


class PathCheck:
    """Waypoints, time windows and forecast spheres of one replan (module docstring)."""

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
        self._waypoints(n_waypoints)
        self._spheres(prediction)

    def _waypoints(self, n: int) -> None:
        z = np.linspace(self.phase, 1.0, max(int(n), 2))
        self.z = z
        self.times = self.arrival(z)
        self.phi = self.promp.basis(z)  # (J, N)
        edges = np.concatenate([[z[0]], 0.5 * (z[1:] + z[:-1]), [z[-1]]])
        self.window = np.column_stack([edges[:-1], edges[1:]])  # (J, 2) phase windows
        # sub-grids from each waypoint to both window edges, for the motion bound
        frac = np.linspace(0.0, 1.0, SUBSAMPLES + 1)
        left = z[:, None] + (self.window[:, :1] - z[:, None]) * frac
        right = z[:, None] + (self.window[:, 1:] - z[:, None]) * frac
        self.sub_phi = self.promp.basis(np.concatenate([left.ravel(), right.ravel()]))

    def _spheres(self, pred: Prediction) -> None:
        n_wp = len(self.z)
        t_window = np.array(self.arrival(self.window), dtype=float)
        t_window[-1, 1] += self.hold  # the arm rests at the end of the motion for ``hold`` s
        pts, step_move = pred.points, np.zeros(pred.points.shape[:2])
        if pred.n_steps > 1:
            hop = np.linalg.norm(np.diff(pts, axis=0), axis=2)  # (S-1, M)
            step_move[:-1] = np.maximum(step_move[:-1], hop)
            step_move[1:] = np.maximum(step_move[1:], hop)
        radii_all = pred.radius + 0.5 * step_move
        lo, hi = pred.step_windows(t_window[:, 0], t_window[:, 1])
        m = pred.n_particles
        size = max(int((hi - lo).max(initial=0)) * m, 1)
        # slot k of waypoint j holds particle k % m of step lo_j + k // m (if inside the window)
        slot = np.arange(size)
        step = lo[:, None] + slot[None, :] // m
        valid = step < hi[:, None]
        step = np.minimum(step, max(pred.n_steps - 1, 0))
        part = np.broadcast_to(slot % m, step.shape)
        if pred.n_steps:
            self.centers = np.where(valid[:, :, None], pts[step, part], FAR)
            self.radii = np.where(valid, radii_all[step, part], 0.0)
        else:
            self.centers = np.full((n_wp, size, 3), FAR)
            self.radii = np.zeros((n_wp, size))

    def configurations(self, w) -> np.ndarray:
        """Joint positions at the waypoints, (J, nq)."""
        return self.phi @ self.promp.weight_matrix(w).T

    def inflation(self, w) -> np.ndarray:
        """(J, B) motion bound ``delta_bj`` (module docstring)."""
        n_wp, n_sub = len(self.z), SUBSAMPLES + 1
        q = (self.sub_phi @ self.promp.weight_matrix(w).T).reshape(2, n_wp, n_sub, self.nq)
        caps = self.robot.capsule_clearance
        a, b = caps.world_segments_batch(q.reshape(-1, self.nq))
        per_body = np.zeros((n_wp, caps.n_bodies))
        _max_shift(a.reshape(2, n_wp, n_sub, -1, 3), b.reshape(2, n_wp, n_sub, -1, 3), caps.primitive_body, per_body)
        step = np.abs(np.diff(q, axis=2)).max(axis=(0, 2))  # (J, nq): largest joint move per sub-interval
        return per_body + step @ self.lever.T

    def clearance(self, w, jacobian: bool = False, nearest: int = 3):
        """``(nearest clearance, inflation (J, B), slack (J, B))`` of plan ``w``; the slack
        ``d_bj - delta_bj - margin`` is >= 0 where the plan is safe."""
        clr = self.robot.capsule_clearance.nearest(self.configurations(w), self.centers, self.radii, nearest,
                                                   jacobian, self.activation)
        infl = self.inflation(w)
        return clr, infl, clr.distance[:, :, 0] - infl - self.margin


@numba.njit(cache=True, nogil=True)
def _max_shift(a, b, prim_body, out):  # pragma: no cover - compiled
    """out[j, body] = largest end point shift of the body's capsules from waypoint j
    (sub-phase 0 of either half window) to any of its sub-phases."""
    for half in range(a.shape[0]):
        for j in range(a.shape[1]):
            for k in range(1, a.shape[2]):
                for p in range(a.shape[3]):
                    da = 0.0
                    db = 0.0
                    for r in range(3):
                        da += (a[half, j, k, p, r] - a[half, j, 0, p, r]) ** 2
                        db += (b[half, j, k, p, r] - b[half, j, 0, p, r]) ** 2
                    shift = np.sqrt(max(da, db))
                    if shift > out[j, prim_body[p]]:
                        out[j, prim_body[p]] = shift
