"""Signed distances between the robot's bodies and spheres, and their Jacobians.

For a body (a link; its distance is the minimum over its parts) and a sphere with
centre ``p`` and radius ``r_s``, the signed distance ``d`` is positive when apart and
negative in penetration. Its derivative with respect to the joints is::

    dd/dq = -n^T J_p(x)

with ``n`` the unit normal from the body toward the sphere and ``J_p(x)`` the (3, nq)
world-frame translational Jacobian of the witness point ``x`` on the body.

Two engines:

- capsules (:class:`CapsuleClearance`): a capsule is a segment ``[a, b]`` swept by a
  ball of radius ``r_c``, so in closed form ``d = |p - c| - r_c - r_s`` with ``c`` the
  point of the segment closest to ``p`` and ``n = (p - c) / |p - c|``; exact also in
  penetration. A compiled numba kernel evaluates a whole trajectory (configurations x
  bodies x spheres) in one call, tested against Coal to 1e-9.
- meshes (:class:`MeshClearance`): Coal's ``distance`` on the URDF's collision
  geometry (BVH meshes, boxes, ...), Pinocchio for kinematics and Jacobians. Exact
  while apart; inside a non-convex mesh Coal reports about 0.

Both skip pairs whose bounding spheres are farther apart than ``activation``: such a
pair reports the bounding-sphere lower bound (>= activation), no Jacobian, and
``active = False``.
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numba
import numpy as np
import pinocchio as pin

from . import geometry
from .errors import InputError
from .kinematics import fk_one


@dataclass(frozen=True, eq=False)
class Clearance:
    """Distances of every body to every sphere at one configuration.

    ``distance`` (n_bodies, n_spheres) in m; ``jacobian`` (n_bodies, n_spheres, nq) of
    d distance / d q in m/rad (None unless requested); ``active`` marks the pairs that
    were evaluated exactly (the rest are lower bounds beyond the activation distance).
    """

    distance: np.ndarray
    jacobian: np.ndarray | None = None
    active: np.ndarray | None = None

    @property
    def min(self) -> float:
        """Smallest distance over all bodies and spheres (inf without spheres)."""
        return float(self.distance.min()) if self.distance.size else float("inf")


@dataclass(frozen=True, eq=False)
class TrajectoryClearance:
    """Distances along a trajectory: ``distance`` (K, n_bodies, n_spheres), ``jacobian``
    (K, n_bodies, n_spheres, nq) or None, ``active`` (K, n_bodies, n_spheres)."""

    distance: np.ndarray
    jacobian: np.ndarray | None
    active: np.ndarray

    @property
    def min(self) -> float:
        return float(self.distance.min()) if self.distance.size else float("inf")

    def per_configuration(self) -> np.ndarray:
        """Smallest distance at each configuration, shape (K,)."""
        if self.distance.size == 0:
            return np.full(len(self.distance), np.inf)
        return self.distance.reshape(len(self.distance), -1).min(axis=1)

    def __getitem__(self, k: int) -> Clearance:
        jac = None if self.jacobian is None else self.jacobian[k]
        return Clearance(self.distance[k], jac, self.active[k])


@dataclass(frozen=True, eq=False)
class NearestClearance:
    """The ``k`` nearest spheres per (configuration, body), nearest first.

    ``distance`` (K, B, k) in m (inf where fewer than k spheres are within the
    activation distance), ``sphere`` (K, B, k) their indices (-1 for none),
    ``jacobian`` (K, B, k, nq) or None.
    """

    distance: np.ndarray
    sphere: np.ndarray
    jacobian: np.ndarray | None

    @property
    def min(self) -> float:
        return float(self.distance[..., 0].min()) if self.distance.size else float("inf")


def as_spheres(centers, radii, n_conf: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Validate sphere centres and radii.

    ``centers``: (S, 3), or (K, S, 3) per configuration when ``n_conf`` is given.
    ``radii``: scalar, (S,) or (K, S). Returns contiguous float arrays shaped
    (K, S, 3) and (K, S) (K = 1 for a single configuration).
    """
    c = np.asarray(centers, dtype=float)
    if c.ndim == 1 and c.shape == (3,):
        c = c[None, :]
    k = 1 if n_conf is None else n_conf
    if c.ndim == 2:
        if c.shape[1] != 3:
            raise InputError(f"sphere centres must have shape (S, 3), got {c.shape}")
        c = np.broadcast_to(c, (k, *c.shape))
    if c.ndim != 3 or c.shape[0] != k or c.shape[2] != 3:
        raise InputError(f"sphere centres must have shape (S, 3) or ({k}, S, 3), got {np.shape(centers)}")
    r = np.asarray(radii, dtype=float)
    try:
        r = np.broadcast_to(r if r.ndim != 1 else r[None, :], c.shape[:2])
    except ValueError:
        raise InputError(f"sphere radii of shape {np.shape(radii)} do not match {c.shape[1]} spheres") from None
    if not np.all(np.isfinite(c)):
        raise InputError("sphere centres contain NaN or inf")
    if not np.all(np.isfinite(r)) or np.any(r < 0):
        raise InputError("sphere radii must be finite and >= 0")
    return np.ascontiguousarray(c), np.ascontiguousarray(r)


# ---------------------------------------------------------------------- capsules
class CapsuleClearance:
    """Closed-form capsule-sphere clearance over a :class:`~armadapt.kinematics.JointChain`."""

    def __init__(self, chain, capsules, body_names):
        self.chain = chain
        self.body_names = tuple(body_names)
        index = {name: i for i, name in enumerate(self.body_names)}
        order = sorted(range(len(capsules)), key=lambda i: index[capsules[i].body])
        caps = [capsules[i] for i in order]
        self.capsules = tuple(caps)
        self.prim_a = np.array([c.a for c in caps], dtype=float).reshape(-1, 3)
        self.prim_b = np.array([c.b for c in caps], dtype=float).reshape(-1, 3)
        self.prim_r = np.array([c.radius for c in caps], dtype=float)
        self.prim_joint = np.array([c.joint for c in caps], dtype=np.int64)
        counts = np.bincount([index[c.body] for c in caps], minlength=len(self.body_names))
        self.body_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.body_joint = np.zeros(len(self.body_names), dtype=np.int64)
        self.body_centre = np.zeros((len(self.body_names), 3))
        self.body_radius = np.zeros(len(self.body_names))
        for b in range(len(self.body_names)):
            mine = caps[self.body_start[b]:self.body_start[b + 1]]
            joints = {c.joint for c in mine}
            if len(joints) != 1:
                raise InputError(f"body {self.body_names[b]!r} has capsules on joints {sorted(joints)}")
            self.body_joint[b] = joints.pop()
            ends = np.array([p for c in mine for p in (c.a, c.b)])
            centre = 0.5 * (ends.min(axis=0) + ends.max(axis=0))
            self.body_centre[b] = centre
            self.body_radius[b] = max(np.linalg.norm(c.a - centre) + c.radius for c in mine)
            self.body_radius[b] = max(self.body_radius[b], max(np.linalg.norm(c.b - centre) + c.radius for c in mine))

    @property
    def n_bodies(self) -> int:
        return len(self.body_names)

    def evaluate(self, q, centers, radii, jacobian: bool = False, activation: float = np.inf):
        """Clearance of configurations ``q`` (K, nq) against spheres (see :func:`as_spheres`)."""
        q2 = np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=float)))
        c, r = as_spheres(centers, radii, len(q2))
        rots, origins = self.chain.forward(q2)
        n_conf, n_sph = c.shape[:2]
        dist = np.empty((n_conf, self.n_bodies, n_sph))
        active = np.empty((n_conf, self.n_bodies, n_sph), dtype=np.bool_)
        jac = np.zeros((n_conf, self.n_bodies, n_sph, self.chain.nq)) if jacobian else np.zeros((1, 1, 1, 1))
        ch = self.chain
        capsule_sphere_batch(
            rots, origins, self.prim_a, self.prim_b, self.prim_r, self.body_start, self.body_joint,
            self.body_centre, self.body_radius, c, r, float(activation), jacobian,
            ch.parent, ch.axis, ch.kind, ch.q_index, dist, active, jac,
        )
        return TrajectoryClearance(dist, jac if jacobian else None, active)

    def nearest(self, q, centers, radii, k: int = 3, jacobian: bool = True, activation: float = np.inf,
                groups: SphereGroups | None = None, bodies: np.ndarray | None = None) -> NearestClearance:
        """The ``k`` nearest spheres of every body at each configuration, with Jacobians.

        Like :meth:`evaluate`, but keeps only the ``k`` smallest distances per
        (configuration, body) and computes Jacobians for those alone: a trajectory
        against a particle cloud needs the worst few pairs of each body, not all of them.

        ``groups``: the spheres of each configuration in consecutive groups (e.g. the
        particles of one forecast step) with bounding balls; a group whose ball is
        farther from a body's bounding sphere than ``activation``, or than the body's k-th
        nearest sphere found so far, is skipped whole. Results are the same.
        ``bodies`` (K, B) bool: evaluate only these (configuration, body) pairs; the
        others report no sphere (inf).
        """
        q2 = np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=float)))
        c, r = as_spheres(centers, radii, len(q2))
        rots, origins = self.chain.forward(q2)
        n_conf, n_sph = c.shape[:2]
        if groups is None:  # one group per configuration, never skipped
            groups = SphereGroups(max(n_sph, 1), np.zeros((n_conf, 1, 3)), np.full((n_conf, 1), np.inf))
        if groups.centre.shape[0] != n_conf:
            raise InputError(f"sphere groups are for {groups.centre.shape[0]} configurations, not {n_conf}")
        if bodies is None:
            bodies = np.ones((n_conf, self.n_bodies), dtype=np.bool_)
        elif np.shape(bodies) != (n_conf, self.n_bodies):
            raise InputError(f"body mask must have shape ({n_conf}, {self.n_bodies}), got {np.shape(bodies)}")
        dist = np.full((n_conf, self.n_bodies, k), np.inf)
        index = np.full((n_conf, self.n_bodies, k), -1, dtype=np.int64)
        jac = np.zeros((n_conf, self.n_bodies, k, self.chain.nq))
        ch = self.chain
        capsule_sphere_nearest(
            rots, origins, self.prim_a, self.prim_b, self.prim_r, self.body_start, self.body_joint,
            self.body_centre, self.body_radius, _writable(c), _writable(r), _writable(groups.centre),
            _writable(groups.radius), groups.size,
            np.ascontiguousarray(bodies, dtype=np.bool_), float(activation), jacobian,
            ch.parent, ch.axis, ch.kind, ch.q_index, dist, index, jac,
        )
        return NearestClearance(dist, index, jac if jacobian else None)

    def point_distance(self, q: np.ndarray, point: np.ndarray) -> float:
        """Distance (m) from the arm at one configuration ``q`` (nq,) to a point (3,): the
        fast path of a control loop (no validation; ``q`` and ``point`` must be finite
        float arrays), the same number as :meth:`nearest` with one zero-radius sphere."""
        ch = self.chain
        rots = np.empty((ch.n_joints, 3, 3))
        origins = np.empty((ch.n_joints, 3))
        return float(_point_distance(np.ascontiguousarray(q, dtype=float), ch.parent, ch.rot, ch.trans, ch.axis,
                                     ch.kind, ch.q_index, self.prim_a, self.prim_b, self.prim_r, self.prim_joint,
                                     np.ascontiguousarray(point, dtype=float), rots, origins))

    def approach(self, q: np.ndarray, dq: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                 step: float = 1e-4, *, copy: bool = True) -> tuple[float, float, int, np.ndarray]:
        """The closest pair between the arm at ``q`` and spheres (n, 3) of ``radii`` (n,):
        ``(distance in m, how fast the arm's closest point moves toward that sphere's
        centre per unit of dq (m per unit), the sphere's index, the unit normal from the
        arm to it)``. The speed is the witness point's velocity ``J_p dq`` along the normal,
        from the same material point placed at ``q + step dq`` (a control loop's fast
        path: no validation; finite float arrays). ``copy=False``: the caller's arrays are
        already float, C-contiguous and writable (``q``, ``dq`` (nq,), ``centres`` (n, 3),
        ``radii`` (n,)), and are passed as they are."""
        ch = self.chain
        rots = np.empty((ch.n_joints, 3, 3))
        origins = np.empty((ch.n_joints, 3))
        normal = np.empty(3)
        if copy:  # fresh writable copies (a few numbers): numba compiles read-only arrays as
            # another type, and a compile or cache load in the control cycle must not happen
            q, dq = np.array(q, dtype=float), np.array(dq, dtype=float)
            centres, radii = np.array(centres, dtype=float, order="C"), np.array(radii, dtype=float)
        out = _approach(q, dq, float(step), ch.parent, ch.rot, ch.trans, ch.axis, ch.kind, ch.q_index, self.prim_a,
                        self.prim_b, self.prim_r, self.prim_joint, centres, radii, rots, origins, normal)
        return float(out[0]), float(out[1]), int(out[2]), normal

    def separation(self, q: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> float:
        """Smallest distance (m) between the arm at any of the configurations ``q`` (K, nq)
        and spheres (n, 3) of ``radii`` (n,) (a control loop's fast path, as
        :meth:`approach`: no validation; finite float arrays)."""
        return float(self.separations(q, centres, radii).min())

    def separations(self, q: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """(K,): the smallest distance (m) between the arm at each configuration ``q[k]``
        (K, nq) and spheres (n, 3) of ``radii`` (n,) (the fast path of :meth:`separation`)."""
        ch = self.chain
        qs = np.array(q, dtype=float, order="C", ndmin=2)
        out = np.empty(len(qs))
        _separations(qs, ch.parent, ch.rot, ch.trans, ch.axis, ch.kind, ch.q_index, self.prim_a, self.prim_b,
                     self.prim_r, self.prim_joint, np.array(centres, dtype=float, order="C"),
                     np.array(radii, dtype=float), np.empty((ch.n_joints, 3, 3)), np.empty((ch.n_joints, 3)), out)
        return out

    def first_nearer(self, qs: np.ndarray, q_now: np.ndarray, lever: np.ndarray, separation: float,
                     threshold: float, centres: np.ndarray, radii: np.ndarray) -> int:
        """The first ``k`` whose configuration ``qs[k]`` (K, nq) is nearer the spheres
        (n, 3) of ``radii`` (n,) than both ``threshold`` and ``separation`` (m), -1 if none.
        A configuration whose joints moved from ``q_now`` by ``dq`` with
        ``sum_i lever_i |dq_i| <= separation - threshold`` cannot be (no point of the arm
        moved farther: ``lever`` as :attr:`Robot.displacement_bound`, m per rad) and is not
        computed. The speed-and-separation monitor's look-ahead: a control loop's fast path
        (no validation; float, C-contiguous, writable arrays)."""
        ch = self.chain
        return int(_first_nearer(qs, q_now, lever, float(separation), float(threshold), ch.parent, ch.rot, ch.trans,
                                 ch.axis, ch.kind, ch.q_index, self.prim_a, self.prim_b, self.prim_r, self.prim_joint,
                                 centres, radii, np.empty((ch.n_joints, 3, 3)), np.empty((ch.n_joints, 3))))

    def masked_separation(self, q: np.ndarray, group: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                          bodies: np.ndarray) -> np.ndarray:
        """(K,): the smallest distance (m) between the bodies ``bodies[group[k]]`` (G, B)
        bool of the arm at ``q[k]`` (K, nq) and the spheres ``centres[group[k]]`` (G, S, 3)
        of ``radii[group[k]]`` (G, S); inf where no body is asked for. A fast path of the
        deformer (no validation; finite float arrays, ``group`` in ``0..G-1``)."""
        ch = self.chain
        q2 = np.array(q, dtype=float, order="C", ndmin=2)
        out = np.empty(len(q2))
        _masked_separation(q2, np.array(group, dtype=np.int64), ch.parent, ch.rot, ch.trans, ch.axis, ch.kind,
                           ch.q_index, self.prim_a, self.prim_b, self.prim_r, self.prim_joint, self.body_start,
                           np.array(centres, dtype=float, order="C"), np.array(radii, dtype=float, order="C"),
                           np.array(bodies, dtype=np.bool_, order="C"), np.empty((ch.n_joints, 3, 3)),
                           np.empty((ch.n_joints, 3)), out)
        return out

    def world_segments(self, q) -> tuple[np.ndarray, np.ndarray]:
        """World endpoints (P, 3), (P, 3) of every capsule at configuration ``q``."""
        a, b = self.world_segments_batch(np.atleast_2d(q))
        return a[0], b[0]

    def world_segments_batch(self, q) -> tuple[np.ndarray, np.ndarray]:
        """World endpoints (K, P, 3), (K, P, 3) of every capsule at configurations (K, nq)."""
        rots, origins = self.chain.forward(q)
        a = np.empty((len(rots), len(self.capsules), 3))
        b = np.empty_like(a)
        place_segments(rots, origins, self.prim_joint, self.prim_a, self.prim_b, a, b)
        return a, b

    @property
    def primitive_body(self) -> np.ndarray:
        """Body index of each capsule, (P,)."""
        return np.repeat(np.arange(self.n_bodies), np.diff(self.body_start))


@numba.njit(cache=True, nogil=True, inline="always")
def place_body(rot, org, prim_a, prim_b, start, stop, centre, wa, wb):  # pragma: no cover - compiled
    """World end points of a body's capsules ``start:stop`` into ``wa``/``wb``; returns
    the world position of the body's bounding-sphere centre."""
    for p in range(start, stop):
        for r in range(3):
            wa[p, r] = org[r] + rot[r, 0] * prim_a[p, 0] + rot[r, 1] * prim_a[p, 1] + rot[r, 2] * prim_a[p, 2]
            wb[p, r] = org[r] + rot[r, 0] * prim_b[p, 0] + rot[r, 1] * prim_b[p, 1] + rot[r, 2] * prim_b[p, 2]
    return (org[0] + rot[0, 0] * centre[0] + rot[0, 1] * centre[1] + rot[0, 2] * centre[2],
            org[1] + rot[1, 0] * centre[0] + rot[1, 1] * centre[1] + rot[1, 2] * centre[2],
            org[2] + rot[2, 0] * centre[0] + rot[2, 1] * centre[1] + rot[2, 2] * centre[2])


@numba.njit(cache=True, nogil=True, inline="always")
def distance_jacobian(rots, origins, joint, cx, cy, cz, nx, ny, nz, parent, axis, kind, q_index,
                       out):  # pragma: no cover - compiled
    """``out[q] = dd/dq = -n . J_p`` for the witness point c on a body moved by ``joint``
    (and its ancestors): revolute ``J_p = a x (c - o)``, prismatic ``J_p = a``, with the
    joint axis ``a`` and origin ``o`` in the world frame (``rots``/``origins`` of one
    configuration)."""
    i = joint
    while i > 0:
        ax = rots[i, 0, 0] * axis[i, 0] + rots[i, 0, 1] * axis[i, 1] + rots[i, 0, 2] * axis[i, 2]
        ay = rots[i, 1, 0] * axis[i, 0] + rots[i, 1, 1] * axis[i, 1] + rots[i, 1, 2] * axis[i, 2]
        az = rots[i, 2, 0] * axis[i, 0] + rots[i, 2, 1] * axis[i, 1] + rots[i, 2, 2] * axis[i, 2]
        if kind[i] == 0:
            rx, ry, rz = cx - origins[i, 0], cy - origins[i, 1], cz - origins[i, 2]
            vx, vy, vz = ay * rz - az * ry, az * rx - ax * rz, ax * ry - ay * rx
        else:
            vx, vy, vz = ax, ay, az
        out[q_index[i]] = -(nx * vx + ny * vy + nz * vz)
        i = parent[i]


@numba.njit(cache=True, nogil=True, inline="always")
def capsules_point(wa, wb, prim_r, start, stop, px, py, pz, radius):  # pragma: no cover - compiled
    """Signed distance from a sphere (centre ``p``, ``radius``) to the nearest of the placed
    capsules ``start:stop`` (world end points ``wa``/``wb``), with the witness point c on
    that capsule's axis and the unit normal n from c toward p: ``(d, cx, cy, cz, nx, ny, nz)``."""
    best = np.inf
    cx, cy, cz, nx, ny, nz = 0.0, 0.0, 0.0, 1.0, 0.0, 0.0
    for p in range(start, stop):
        abx, aby, abz = wb[p, 0] - wa[p, 0], wb[p, 1] - wa[p, 1], wb[p, 2] - wa[p, 2]
        denom = abx * abx + aby * aby + abz * abz
        t = 0.0
        if denom > 1e-24:
            t = ((px - wa[p, 0]) * abx + (py - wa[p, 1]) * aby + (pz - wa[p, 2]) * abz) / denom
            t = min(max(t, 0.0), 1.0)
        qx, qy, qz = wa[p, 0] + t * abx, wa[p, 1] + t * aby, wa[p, 2] + t * abz
        dx, dy, dz = px - qx, py - qy, pz - qz
        norm = np.sqrt(dx * dx + dy * dy + dz * dz)
        d = norm - prim_r[p] - radius
        if d < best:
            best = d
            cx, cy, cz = qx, qy, qz
            if norm > 1e-12:
                nx, ny, nz = dx / norm, dy / norm, dz / norm
            else:  # centre on the segment: any normal orthogonal to it
                nx, ny, nz = _orthogonal(abx, aby, abz)
    return best, cx, cy, cz, nx, ny, nz


@numba.njit(cache=True, nogil=True)
def capsule_sphere_batch(rots, origins, prim_a, prim_b, prim_r, body_start, body_joint, body_centre, body_radius,
                         centers, radii, activation, want_jac, parent, axis, kind, q_index,
                         dist, active, jac):  # pragma: no cover - compiled
    """Fill ``dist``/``active``/``jac`` (K, B, S[, nq]); see :class:`CapsuleClearance`.

    The nearest-capsule loop is written out here and in :func:`capsule_sphere_nearest`
    on purpose: as a shared helper (also with ``inline="always"``) both kernels ran
    2.3x slower (1.44 ms instead of 0.64 ms for 30 x 11 x 50, measured)."""
    n_conf = centers.shape[0]
    n_sph = centers.shape[1]
    n_body = body_joint.shape[0]
    n_prim = prim_r.shape[0]
    wa = np.empty((n_prim, 3))
    wb = np.empty((n_prim, 3))
    for k in range(n_conf):
        for b in range(n_body):
            j = body_joint[b]
            start, stop = body_start[b], body_start[b + 1]
            bc0, bc1, bc2 = place_body(rots[k, j], origins[k, j], prim_a, prim_b, start, stop, body_centre[b], wa, wb)
            for s in range(n_sph):
                px, py, pz = centers[k, s, 0], centers[k, s, 1], centers[k, s, 2]
                lower = np.sqrt((px - bc0) ** 2 + (py - bc1) ** 2 + (pz - bc2) ** 2) - body_radius[b] - radii[k, s]
                if lower > activation:
                    dist[k, b, s] = lower
                    active[k, b, s] = False
                    continue
                best, cx, cy, cz, nx, ny, nz = capsules_point(wa, wb, prim_r, start, stop, px, py, pz, radii[k, s])
                dist[k, b, s] = best
                active[k, b, s] = True
                if want_jac:
                    distance_jacobian(rots[k], origins[k], j, cx, cy, cz, nx, ny, nz, parent, axis, kind, q_index,
                                       jac[k, b, s])


@dataclass(frozen=True, eq=False)
class SphereGroups:
    """Consecutive groups of ``size`` spheres per configuration with their bounding balls:
    ``centre`` (K, G, 3), ``radius`` (K, G) (see :meth:`CapsuleClearance.nearest`)."""

    size: int
    centre: np.ndarray
    radius: np.ndarray

    @classmethod
    def of(cls, centers, radii, size: int) -> SphereGroups:
        c, r = as_spheres(centers, radii, np.shape(centers)[0] if np.ndim(centers) == 3 else None)
        size = max(int(size), 1)
        n_group = -(-c.shape[1] // size)
        centre = np.empty((c.shape[0], n_group, 3))
        radius = np.empty((c.shape[0], n_group))
        _group_bounds(c, r, size, centre, radius)
        return cls(size, centre, radius)

    def take(self, index) -> SphereGroups:
        """The groups of configurations ``index`` (e.g. repeated for finer samples)."""
        return SphereGroups(self.size, np.ascontiguousarray(self.centre[index]),
                            np.ascontiguousarray(self.radius[index]))


def _writable(a) -> np.ndarray:
    """``a`` as a writable C-ordered float array (copied only if it is not one): numba
    compiles a read-only argument as another type, and a Prediction's arrays are read-only."""
    return np.require(a, np.float64, ["C", "W"])


@numba.njit(cache=True, nogil=True)
def _group_bounds(centers, radii, size, centre, radius):  # pragma: no cover - compiled
    """Per configuration and group: the middle of the group's box and the radius that
    reaches every sphere of the group from it."""
    n_sph = centers.shape[1]
    for k in range(centers.shape[0]):
        for g in range(centre.shape[1]):
            lo, hi = g * size, min((g + 1) * size, n_sph)
            for r in range(3):
                a, b = np.inf, -np.inf
                for s in range(lo, hi):
                    a, b = min(a, centers[k, s, r]), max(b, centers[k, s, r])
                centre[k, g, r] = 0.5 * (a + b)
            reach = 0.0
            for s in range(lo, hi):
                d = np.sqrt((centers[k, s, 0] - centre[k, g, 0]) ** 2 + (centers[k, s, 1] - centre[k, g, 1]) ** 2
                            + (centers[k, s, 2] - centre[k, g, 2]) ** 2) + radii[k, s]
                reach = max(reach, d)
            radius[k, g] = reach


@numba.njit(cache=True, nogil=True, inline="always")
def body_nearest(wa, wb, prim_r, start, stop, bc0, bc1, bc2, body_r, centers, radii, group_centre, group_radius,
                 group_size, activation, dist, index, keep_c, keep_n, g_bound,
                 g_order):  # pragma: no cover - compiled
    """The k nearest of ``centers``/``radii`` (S, 3), (S,) to one placed body (capsules
    ``start:stop`` with world end points ``wa``/``wb``, bounding sphere ``bc``/``body_r``),
    merged into the sorted ``dist``/``index`` (k,) with witness points ``keep_c`` and
    normals ``keep_n`` (k, 3). Groups of ``group_size`` spheres are visited nearest
    bounding ball (``group_centre``/``group_radius``) first, so that the k nearest are
    found early and every group whose ball cannot hold a nearer one is skipped whole
    (``g_bound``/``g_order``: scratch arrays, one slot per group)."""
    n_sph = centers.shape[0]
    n_keep = dist.shape[0]
    n_live = 0
    for g in range((n_sph + group_size - 1) // group_size):  # the groups in reach, sorted by bound
        gx, gy, gz = group_centre[g, 0], group_centre[g, 1], group_centre[g, 2]
        bound = np.sqrt((gx - bc0) ** 2 + (gy - bc1) ** 2 + (gz - bc2) ** 2) - body_r - group_radius[g]
        if bound > activation or bound >= dist[n_keep - 1]:
            continue
        slot = n_live
        while slot > 0 and g_bound[slot - 1] > bound:
            g_bound[slot], g_order[slot] = g_bound[slot - 1], g_order[slot - 1]
            slot -= 1
        g_bound[slot], g_order[slot] = bound, g
        n_live += 1
    for o in range(n_live):
        if g_bound[o] >= dist[n_keep - 1]:
            break  # this group and every later one are farther than the k-th nearest
        g = g_order[o]
        for s in range(g * group_size, min((g + 1) * group_size, n_sph)):
            px, py, pz = centers[s, 0], centers[s, 1], centers[s, 2]
            # skip when the bound ``|p - bc| - body_r - r_s`` exceeds the activation or reaches the
            # k-th nearest so far; compared squared (no square root for the many skipped spheres)
            reach = body_r + radii[s]
            far = min(activation + reach, dist[n_keep - 1] + reach)
            d2 = (px - bc0) ** 2 + (py - bc1) ** 2 + (pz - bc2) ** 2
            if far < 0.0 or d2 > far * far:
                continue
            lower = np.sqrt(d2) - reach
            if lower > activation or lower >= dist[n_keep - 1]:
                continue
            best, cx, cy, cz, nx, ny, nz = capsules_point(wa, wb, prim_r, start, stop, px, py, pz, radii[s])
            if best >= dist[n_keep - 1]:
                continue
            slot = n_keep - 1  # insertion into the sorted keep list
            while slot > 0 and dist[slot - 1] > best:
                dist[slot] = dist[slot - 1]
                index[slot] = index[slot - 1]
                for r in range(3):
                    keep_c[slot, r] = keep_c[slot - 1, r]
                    keep_n[slot, r] = keep_n[slot - 1, r]
                slot -= 1
            dist[slot] = best
            index[slot] = s
            keep_c[slot, 0], keep_c[slot, 1], keep_c[slot, 2] = cx, cy, cz
            keep_n[slot, 0], keep_n[slot, 1], keep_n[slot, 2] = nx, ny, nz


@numba.njit(cache=True, nogil=True, error_model="numpy")
def capsule_sphere_nearest(rots, origins, prim_a, prim_b, prim_r, body_start, body_joint, body_centre, body_radius,
                           centers, radii, group_centre, group_radius, group_size, body_mask, activation, want_jac,
                           parent, axis, kind, q_index, dist, index, jac):  # pragma: no cover - compiled
    """Fill ``dist``/``index``/``jac`` (K, B, k[, nq]) with each body's k nearest spheres
    (:func:`body_nearest` for each configuration and body)."""
    n_conf = centers.shape[0]
    n_body = body_joint.shape[0]
    n_keep = dist.shape[2]
    wa = np.empty((prim_r.shape[0], 3))
    wb = np.empty((prim_r.shape[0], 3))
    keep_c = np.empty((n_keep, 3))
    keep_n = np.empty((n_keep, 3))
    g_bound, g_order = np.empty(group_radius.shape[1]), np.empty(group_radius.shape[1], dtype=np.int64)
    for k in range(n_conf):
        for b in range(n_body):
            if not body_mask[k, b]:
                continue
            j = body_joint[b]
            start, stop = body_start[b], body_start[b + 1]
            bc0, bc1, bc2 = place_body(rots[k, j], origins[k, j], prim_a, prim_b, start, stop, body_centre[b], wa, wb)
            body_nearest(wa, wb, prim_r, start, stop, bc0, bc1, bc2, body_radius[b], centers[k], radii[k],
                         group_centre[k], group_radius[k], group_size, activation, dist[k, b], index[k, b],
                         keep_c, keep_n, g_bound, g_order)
            if want_jac:
                for slot in range(n_keep):
                    if index[k, b, slot] < 0:
                        break
                    distance_jacobian(rots[k], origins[k], j, keep_c[slot, 0], keep_c[slot, 1], keep_c[slot, 2],
                                       keep_n[slot, 0], keep_n[slot, 1], keep_n[slot, 2], parent, axis, kind,
                                       q_index, jac[k, b, slot])


@numba.njit(cache=True, nogil=True)
def _point_distance(q, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, prim_joint, point, rots,
                    origins):  # pragma: no cover - compiled
    """Smallest capsule distance to ``point`` at one configuration (see point_distance)."""
    fk_one(q, parent, rot, trans, axis, kind, q_index, rots, origins, np.empty((3, 3)), np.empty((3, 3)))
    best = np.inf
    px, py, pz = point[0], point[1], point[2]
    for p in range(prim_r.shape[0]):
        j = prim_joint[p]
        a0 = origins[j, 0] + rots[j, 0, 0] * prim_a[p, 0] + rots[j, 0, 1] * prim_a[p, 1] + rots[j, 0, 2] * prim_a[p, 2]
        a1 = origins[j, 1] + rots[j, 1, 0] * prim_a[p, 0] + rots[j, 1, 1] * prim_a[p, 1] + rots[j, 1, 2] * prim_a[p, 2]
        a2 = origins[j, 2] + rots[j, 2, 0] * prim_a[p, 0] + rots[j, 2, 1] * prim_a[p, 1] + rots[j, 2, 2] * prim_a[p, 2]
        b0 = origins[j, 0] + rots[j, 0, 0] * prim_b[p, 0] + rots[j, 0, 1] * prim_b[p, 1] + rots[j, 0, 2] * prim_b[p, 2]
        b1 = origins[j, 1] + rots[j, 1, 0] * prim_b[p, 0] + rots[j, 1, 1] * prim_b[p, 1] + rots[j, 1, 2] * prim_b[p, 2]
        b2 = origins[j, 2] + rots[j, 2, 0] * prim_b[p, 0] + rots[j, 2, 1] * prim_b[p, 1] + rots[j, 2, 2] * prim_b[p, 2]
        abx, aby, abz = b0 - a0, b1 - a1, b2 - a2
        denom = abx * abx + aby * aby + abz * abz
        t = 0.0
        if denom > 1e-24:
            t = min(max(((px - a0) * abx + (py - a1) * aby + (pz - a2) * abz) / denom, 0.0), 1.0)
        dx, dy, dz = px - a0 - t * abx, py - a1 - t * aby, pz - a2 - t * abz
        best = min(best, np.sqrt(dx * dx + dy * dy + dz * dz) - prim_r[p])
    return best


@numba.njit(cache=True, nogil=True)
def _approach(q, dq, step, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, prim_joint, centres,
              radii, rots, origins, normal):  # pragma: no cover - compiled
    """(distance, approach speed per unit dq, sphere index) of the closest capsule-sphere
    pair (see CapsuleClearance.approach); ``normal`` gets the unit normal. Scalar
    arithmetic only: it runs in every control cycle."""
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    fk_one(q, parent, rot, trans, axis, kind, q_index, rots, origins, motion, local)
    best, best_p, best_i, best_t, wx, wy, wz = _closest_pair(rots, origins, prim_a, prim_b, prim_r, prim_joint,
                                                             centres, radii, 0, prim_r.shape[0])
    if best_p < 0:
        normal[:] = 0.0
        return best, 0.0, -1.0
    gx, gy, gz = centres[best_i, 0] - wx, centres[best_i, 1] - wy, centres[best_i, 2] - wz
    length = max(np.sqrt(gx * gx + gy * gy + gz * gz), 1e-12)
    normal[0], normal[1], normal[2] = gx / length, gy / length, gz / length
    fk_one(q + step * dq, parent, rot, trans, axis, kind, q_index, rots, origins, motion, local)
    a0, a1, a2, b0, b1, b2 = _placed(rots, origins, prim_joint[best_p], prim_a[best_p], prim_b[best_p])
    mx, my, mz = a0 + best_t * (b0 - a0), a1 + best_t * (b1 - a1), a2 + best_t * (b2 - a2)
    speed = ((mx - wx) * normal[0] + (my - wy) * normal[1] + (mz - wz) * normal[2]) / step
    return best, speed, float(best_i)


@numba.njit(cache=True, nogil=True)
def _separations(qs, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, prim_joint, centres, radii,
                 rots, origins, out):  # pragma: no cover - compiled
    """``out[k]``: the smallest capsule-sphere distance of configuration ``qs[k]`` (see
    CapsuleClearance.separations)."""
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    for k in range(qs.shape[0]):
        fk_one(qs[k], parent, rot, trans, axis, kind, q_index, rots, origins, motion, local)
        out[k] = _closest_pair(rots, origins, prim_a, prim_b, prim_r, prim_joint, centres, radii, 0,
                               prim_r.shape[0])[0]


@numba.njit(cache=True, nogil=True)
def _first_nearer(qs, q_now, lever, separation, threshold, parent, rot, trans, axis, kind, q_index, prim_a, prim_b,
                  prim_r, prim_joint, centres, radii, rots, origins):  # pragma: no cover - compiled
    """See CapsuleClearance.first_nearer."""
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    for k in range(qs.shape[0]):
        moved = 0.0
        for i in range(qs.shape[1]):
            moved += lever[i] * abs(qs[k, i] - q_now[i])
        if separation - moved >= threshold:
            continue
        fk_one(qs[k], parent, rot, trans, axis, kind, q_index, rots, origins, motion, local)
        d = _closest_pair(rots, origins, prim_a, prim_b, prim_r, prim_joint, centres, radii, 0, prim_r.shape[0])[0]
        if d < threshold and d < separation:
            return k
    return -1


@numba.njit(cache=True, nogil=True)
def _masked_separation(qs, group, parent, rot, trans, axis, kind, q_index, prim_a, prim_b, prim_r, prim_joint,
                       body_start, centres, radii, bodies, rots, origins, out):  # pragma: no cover - compiled
    """``out[k]``: smallest distance between the bodies ``bodies[group[k]]`` of the arm at
    ``qs[k]`` and the spheres ``centres[group[k]]`` (see CapsuleClearance.masked_separation)."""
    motion, local = np.empty((3, 3)), np.empty((3, 3))
    for k in range(qs.shape[0]):
        g = group[k]
        fk_one(qs[k], parent, rot, trans, axis, kind, q_index, rots, origins, motion, local)
        best = np.inf
        for b in range(bodies.shape[1]):
            if bodies[g, b]:
                best = min(best, _closest_pair(rots, origins, prim_a, prim_b, prim_r, prim_joint, centres[g],
                                               radii[g], body_start[b], body_start[b + 1])[0])
        out[k] = best


@numba.njit(cache=True, nogil=True, inline="always")
def _closest_pair(rots, origins, prim_a, prim_b, prim_r, prim_joint, centres, radii, first, stop):  # pragma: no cover
    """The closest pair of capsules ``first:stop`` of the arm placed at ``rots``,
    ``origins`` and the spheres: ``(distance, capsule, sphere, segment parameter t,
    witness point x, y, z)`` (capsule -1 for no pair)."""
    best, best_p, best_i, best_t = np.inf, -1, -1, 0.0
    wx, wy, wz = 0.0, 0.0, 0.0
    for p in range(first, stop):
        a0, a1, a2, b0, b1, b2 = _placed(rots, origins, prim_joint[p], prim_a[p], prim_b[p])
        abx, aby, abz = b0 - a0, b1 - a1, b2 - a2
        denom = abx * abx + aby * aby + abz * abz
        for i in range(centres.shape[0]):
            cx, cy, cz = centres[i, 0], centres[i, 1], centres[i, 2]
            t = 0.0
            if denom > 1e-24:
                t = min(max(((cx - a0) * abx + (cy - a1) * aby + (cz - a2) * abz) / denom, 0.0), 1.0)
            x0, x1, x2 = a0 + t * abx, a1 + t * aby, a2 + t * abz
            d = np.sqrt((cx - x0) ** 2 + (cy - x1) ** 2 + (cz - x2) ** 2) - prim_r[p] - radii[i]
            if d < best:
                best, best_p, best_i, best_t = d, p, i, t
                wx, wy, wz = x0, x1, x2
    return best, best_p, best_i, best_t, wx, wy, wz


@numba.njit(cache=True, nogil=True, inline="always")
def _placed(rots, origins, j, a, b):  # pragma: no cover - compiled
    """World end points of a capsule on joint j, as six floats."""
    return (origins[j, 0] + rots[j, 0, 0] * a[0] + rots[j, 0, 1] * a[1] + rots[j, 0, 2] * a[2],
            origins[j, 1] + rots[j, 1, 0] * a[0] + rots[j, 1, 1] * a[1] + rots[j, 1, 2] * a[2],
            origins[j, 2] + rots[j, 2, 0] * a[0] + rots[j, 2, 1] * a[1] + rots[j, 2, 2] * a[2],
            origins[j, 0] + rots[j, 0, 0] * b[0] + rots[j, 0, 1] * b[1] + rots[j, 0, 2] * b[2],
            origins[j, 1] + rots[j, 1, 0] * b[0] + rots[j, 1, 1] * b[1] + rots[j, 1, 2] * b[2],
            origins[j, 2] + rots[j, 2, 0] * b[0] + rots[j, 2, 1] * b[1] + rots[j, 2, 2] * b[2])


@numba.njit(cache=True, nogil=True)
def place_segments(rots, origins, prim_joint, prim_a, prim_b, out_a, out_b):  # pragma: no cover - compiled
    """World capsule end points for every configuration: ``oR_j a + o_j``."""
    for k in range(rots.shape[0]):
        for p in range(prim_joint.shape[0]):
            j = prim_joint[p]
            for r in range(3):
                out_a[k, p, r] = (origins[k, j, r] + rots[k, j, r, 0] * prim_a[p, 0] + rots[k, j, r, 1] * prim_a[p, 1]
                                  + rots[k, j, r, 2] * prim_a[p, 2])
                out_b[k, p, r] = (origins[k, j, r] + rots[k, j, r, 0] * prim_b[p, 0] + rots[k, j, r, 1] * prim_b[p, 1]
                                  + rots[k, j, r, 2] * prim_b[p, 2])


@numba.njit(cache=True, nogil=True)
def _orthogonal(x, y, z):  # pragma: no cover - compiled
    norm = np.sqrt(x * x + y * y + z * z)
    if norm < 1e-12:
        return 1.0, 0.0, 0.0
    x, y, z = x / norm, y / norm, z / norm
    if abs(x) < 0.9:
        ox, oy, oz = 0.0, z, -y  # e_x x v
    else:
        ox, oy, oz = -z, 0.0, x  # e_y x v
    n = np.sqrt(ox * ox + oy * oy + oz * oz)
    return ox / n, oy / n, oz / n


# ------------------------------------------------------------------------ meshes
class MeshClearance:
    """Coal distances on a Pinocchio collision GeometryModel, bodies = links."""

    def __init__(self, model, geometry_model, body_names, body_geometries):
        self.model = model
        self.data = model.createData()
        self.geometry_model = geometry_model
        self.geometry_data = pin.GeometryData(geometry_model)
        self.body_names = tuple(body_names)
        self.body_geometries = tuple(tuple(ids) for ids in body_geometries)
        self.request = coal.DistanceRequest()
        self.request.enable_signed_distance = True
        self.result = coal.DistanceResult()
        self._sphere_cache: dict[float, coal.Sphere] = {}
        centres, radii = [], []
        for ids in self.body_geometries:
            c, r = _geometry_bounds(geometry_model, ids)
            centres.append(c)
            radii.append(r)
        self.body_joint = np.array([geometry_model.geometryObjects[ids[0]].parentJoint for ids in self.body_geometries],
                                   dtype=np.int64)
        self.body_centre = np.array(centres).reshape(-1, 3)
        self.body_radius = np.array(radii)

    @property
    def n_bodies(self) -> int:
        return len(self.body_names)

    def _sphere(self, radius: float) -> coal.Sphere:
        sphere = self._sphere_cache.get(radius)
        if sphere is None:
            sphere = self._sphere_cache[radius] = coal.Sphere(max(radius, 1e-9))
        return sphere

    def evaluate(self, q, centers, radii, jacobian: bool = False, activation: float = np.inf):
        """Clearance of configurations ``q`` (K, nq) against spheres; Coal for each pair."""
        q2 = np.atleast_2d(np.asarray(q, dtype=float))
        c, r = as_spheres(centers, radii, len(q2))
        n_conf, n_sph = c.shape[:2]
        nq = self.model.nq
        dist = np.empty((n_conf, self.n_bodies, n_sph))
        active = np.zeros((n_conf, self.n_bodies, n_sph), dtype=bool)
        jac = np.zeros((n_conf, self.n_bodies, n_sph, nq)) if jacobian else None
        for k in range(n_conf):
            self._place(q2[k], jacobian)
            for b in range(self.n_bodies):
                joint = int(self.body_joint[b])
                omi = self.data.oMi[joint]
                centre = omi.act(self.body_centre[b])
                for s in range(n_sph):
                    lower = float(np.linalg.norm(c[k, s] - centre)) - self.body_radius[b] - r[k, s]
                    if lower > activation:
                        dist[k, b, s] = lower
                        continue
                    d, witness, normal = self._body_sphere(b, c[k, s], r[k, s])
                    dist[k, b, s] = d
                    active[k, b, s] = True
                    if jac is not None:
                        jac[k, b, s] = -normal @ self._point_jacobian(joint, witness)
        return TrajectoryClearance(dist, jac, active)

    def capsule_distance(self, q, a, b, radius: float, activation: float = np.inf) -> float:
        """Smallest signed distance (m) from the robot's meshes at ``q`` to the capsule
        with axis ``a``-``b`` (3,) and ``radius`` (Coal, one call per body geometry; bodies
        whose bounding sphere is farther than ``activation`` give that lower bound)."""
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        axis = b - a
        length = float(np.linalg.norm(axis))
        shape = coal.Capsule(max(float(radius), 1e-9), max(length, 1e-9))
        tf = coal.Transform3s(_rotation_to(axis / max(length, 1e-12)), 0.5 * (a + b))
        self._place(np.asarray(q, dtype=float), False)
        best = np.inf
        for body, ids in enumerate(self.body_geometries):
            centre = self.data.oMi[int(self.body_joint[body])].act(self.body_centre[body])
            lower = _segment_point_distance(a, b, centre) - self.body_radius[body] - radius
            if lower > activation:
                best = min(best, lower)
                continue
            for gid in ids:
                placement = self.geometry_data.oMg[gid]
                self.result.clear()
                d = coal.distance(self.geometry_model.geometryObjects[gid].geometry,
                                  coal.Transform3s(placement.rotation, placement.translation), shape, tf,
                                  self.request, self.result)
                best = min(best, d)
        return float(best)

    def _place(self, q, jacobian: bool) -> None:
        if jacobian:
            pin.computeJointJacobians(self.model, self.data, q)
        else:
            pin.forwardKinematics(self.model, self.data, q)
        pin.updateGeometryPlacements(self.model, self.data, self.geometry_model, self.geometry_data)

    def _body_sphere(self, body: int, centre, radius):
        tf_sphere = coal.Transform3s(np.eye(3), centre)
        sphere = self._sphere(float(radius))
        best = (np.inf, None, None)
        for gid in self.body_geometries[body]:
            obj = self.geometry_model.geometryObjects[gid]
            placement = self.geometry_data.oMg[gid]
            tf = coal.Transform3s(placement.rotation, placement.translation)
            self.result.clear()
            d = coal.distance(obj.geometry, tf, sphere, tf_sphere, self.request, self.result)
            if d < best[0]:
                best = (d, self.result.getNearestPoint1().copy(), self.result.normal.copy())
        return best

    def _point_jacobian(self, joint: int, point) -> np.ndarray:
        j6 = pin.getJointJacobian(self.model, self.data, int(joint), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        offset = point - self.data.oMi[int(joint)].translation
        return j6[:3] - pin.skew(offset) @ j6[3:]


def _rotation_to(direction) -> np.ndarray:
    """A rotation whose z axis is the unit vector ``direction`` (Coal's capsules lie on z);
    the identity for a zero vector (a capsule of no length: a ball)."""
    z = np.asarray(direction, dtype=float)
    if np.linalg.norm(z) < 1e-12:
        return np.eye(3)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _segment_point_distance(a, b, p) -> float:
    ab = b - a
    t = min(max(float((p - a) @ ab) / max(float(ab @ ab), 1e-24), 0.0), 1.0)
    return float(np.linalg.norm(p - a - t * ab))


def _geometry_bounds(geometry_model, ids) -> tuple[np.ndarray, float]:
    """A sphere (centre in the joint frame, radius) around a body's geometries."""
    pts = geometry.body_vertices(geometry_model, ids)
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    return centre, float(np.linalg.norm(pts - centre, axis=1).max()) + 1e-9
