"""Capsule collision models: taken from URDF primitives or fitted around link meshes.

A capsule is the set of points within ``radius`` of the segment ``[a, b]`` (a sphere
when ``a == b``), expressed in the frame of the joint that carries its link. The
capsule model of a robot lists its capsules grouped by body (one body per link); a
body's distance to anything is the minimum over its capsules.

Two sources:

- URDF primitives: a cylinder whose two end caps are spheres of the same radius (the
  way ``panda_collision.urdf`` writes capsules) becomes one capsule of the cylinder's
  full length; a lone sphere stays a sphere; a box gets a capsule fitted around its
  corners.
- Fitted: :func:`fit_capsule` encloses a mesh's vertices with a capsule along one of
  their principal axes, choosing the radius that minimises the capsule volume.

:func:`build_capsule_model` checks that every triangle of every link's collision mesh
lies inside one capsule (grows radii where not) and reports how much bigger than the
mesh the capsules are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry
from .kinematics import REVOLUTE

_TOUCH = 1e-4  # m: a sphere this close to a cylinder's end cap is that cap


@dataclass(frozen=True)
class Capsule:
    """Segment ``[a, b]`` (m, in the carrying joint's frame) swept by a ball of ``radius``."""

    body: str
    joint: int
    a: np.ndarray
    b: np.ndarray
    radius: float
    source: str = "urdf"

    def distance_to_points(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of points (n, 3), in the joint frame, to the capsule surface."""
        return segment_distance(points, self.a, self.b) - self.radius


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance of points (n, 3) to the segment [a, b]."""
    ab = b - a
    denom = float(ab @ ab)
    t = np.zeros(len(points)) if denom < 1e-24 else np.clip((points - a) @ ab / denom, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def capsules_from_primitives(body: str, joint: int, primitives) -> list[Capsule]:
    """Capsules of one link from its URDF primitives.

    ``primitives``: (kind, placement (4x4 in joint frame), params) with kind
    ``"cylinder"`` (radius, length), ``"sphere"`` (radius,), ``"capsule"`` (radius,
    length) or ``"box"`` (sx, sy, sz full sides).
    """
    capsules, spheres = [], []
    for kind, pose, params in primitives:
        rot, trans = pose[:3, :3], pose[:3, 3]
        if kind in ("cylinder", "capsule"):
            radius, length = params
            half = 0.5 * length * rot[:, 2]
            capsules.append(Capsule(body, joint, trans - half, trans + half, float(radius)))
        elif kind == "sphere":
            spheres.append((trans, float(params[0])))
        elif kind == "box":
            half = 0.5 * np.asarray(params, dtype=float)
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
            a, b, r = fit_capsule(corners @ rot.T + trans)
            capsules.append(Capsule(body, joint, a, b, r, "box"))
    for centre, radius in spheres:
        for k, cap in enumerate(capsules):
            offset = min(np.linalg.norm(centre - cap.a), np.linalg.norm(centre - cap.b))
            if abs(cap.radius - radius) < 1e-9 and offset < _TOUCH:
                if offset > 0:  # keep the sphere inside: grow the cap by the offset
                    capsules[k] = Capsule(cap.body, cap.joint, cap.a, cap.b, max(cap.radius, radius + offset))
                break
        else:
            capsules.append(Capsule(body, joint, centre.copy(), centre.copy(), radius))
    return capsules


def fit_capsule(points: np.ndarray, n_radii: int = 48) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule ``(a, b, r)`` enclosing ``points`` (n, 3), of small volume.

    For each principal axis ``u`` of the points, the axis line passes through the
    centre of an (approximate) smallest circle around the points projected on the
    plane normal to ``u``. Each point has axial coordinate ``t_i`` and distance
    ``rho_i`` to the line; for a radius ``r >= max rho`` the shortest enclosing segment
    is ``[min_i(t_i + s_i), max_i(t_i - s_i)]`` with ``s_i = sqrt(r^2 - rho_i^2)``. The
    radius minimising ``pi r^2 L + 4/3 pi r^3`` over a grid, and the best axis, win.
    """
    pts = hull_points(np.asarray(points, dtype=float))
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    best = None
    for axis in vt:
        rel = pts - centre
        t = rel @ axis
        perp = rel - t[:, None] * axis
        offset = _min_circle_centre(perp)
        rho = np.linalg.norm(perp - offset, axis=1)
        rho_max = float(rho.max())
        span = float(t.max() - t.min())
        radii = rho_max + np.linspace(0.0, 1.0, n_radii) ** 2 * max(0.5 * span, 1e-9)
        for r in radii:
            s = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
            t_lo, t_hi = float(np.min(t + s)), float(np.max(t - s))
            if t_lo > t_hi:
                t_lo = t_hi = 0.5 * (t_lo + t_hi)
            volume = np.pi * r * r * (t_hi - t_lo) + 4.0 / 3.0 * np.pi * r**3
            if best is None or volume < best[0]:
                base = centre + offset
                best = (volume, base + t_lo * axis, base + t_hi * axis, float(r))
    _, a, b, r = best
    # guard against rounding: grow the radius so every point is inside
    r = max(r, float(segment_distance(pts, a, b).max()))
    return a, b, r * (1.0 + 1e-9)


def _min_circle_centre(perp: np.ndarray, iterations: int = 80) -> np.ndarray:
    """Approximate centre of the smallest ball around points (Badoiu-Clarkson)."""
    centre = 0.5 * (perp.min(axis=0) + perp.max(axis=0))
    for i in range(1, iterations + 1):
        far = perp[np.argmax(np.linalg.norm(perp - centre, axis=1))]
        centre = centre + (far - centre) / (i + 1)
    return centre


@dataclass(frozen=True)
class EnclosureReport:
    """How a body's capsules enclose its mesh vertices (all lengths in m).

    ``max_outside``: largest distance of a vertex outside the capsules (<= 0: all
    inside). ``mean_gap``: mean distance from the vertices to the capsule surface
    (how much bigger than the mesh they are, measured at the mesh). ``volume_ratio``:
    capsule volume over the volume of the mesh's convex hull. ``inflation``: radius
    added to URDF capsules to enclose the mesh.
    """

    body: str
    n_vertices: int
    max_outside: float
    mean_gap: float
    volume_ratio: float
    inflation: float = 0.0


def capsule_volume(capsules) -> float:
    """Sum of the capsule volumes (overlaps counted twice: an upper bound), m^3."""
    return float(sum(np.pi * c.radius**2 * np.linalg.norm(c.b - c.a) + 4.0 / 3.0 * np.pi * c.radius**3
                     for c in capsules))


def hull_points(points: np.ndarray) -> np.ndarray:
    """The vertices of the points' convex hull (a convex set encloses all or none)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return points[ConvexHull(points).vertices]
    except (QhullError, ValueError):
        return points


def hull_volume(points: np.ndarray) -> float:
    """Volume of the convex hull of points (m^3); 0 for degenerate sets."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return float(ConvexHull(points).volume)
    except (QhullError, ValueError):
        return 0.0


def outside_distance(points: np.ndarray, capsules) -> np.ndarray:
    """Signed distance of each point to the union of capsules (< 0: inside)."""
    return np.min([cap.distance_to_points(points) for cap in capsules], axis=0)


# ------------------------------------------------------------- robot models
def build_capsule_model(model, chain, mesh_geom, mesh_bodies, prim_bodies, primitive_lists):
    """Capsules for every body of a reduced Pinocchio model, and enclosure reports.

    ``mesh_bodies``/``prim_bodies``: (link, geometry ids) in the mesh and primitive
    GeometryModels; ``primitive_lists[link]``: that link's URDF primitives (see
    :func:`capsules_from_primitives`). Links without primitives get a fitted capsule.
    """
    joints = {name: int(mesh_geom.geometryObjects[ids[0]].parentJoint) for name, ids in mesh_bodies}
    mesh_ids = dict(mesh_bodies)
    names = [n for n, _ in mesh_bodies] + [n for n, _ in prim_bodies if n not in mesh_ids]
    for name, _ in prim_bodies:
        joints.setdefault(name, int(primitive_lists[name][0][3]))
    per_body: dict[str, list[Capsule]] = {}
    for name in names:
        shapes = [p[:3] for p in primitive_lists.get(name, [])]
        if shapes:
            per_body[name] = capsules_from_primitives(name, joints[name], shapes)
        else:
            a, b, r = fit_capsule(geometry.body_vertices(mesh_geom, mesh_ids[name]))
            per_body[name] = [Capsule(name, joints[name], a, b, r, "fitted")]
    reports = []
    for name in names:
        if name in mesh_ids:
            reports.append(enclose(name, mesh_geom, mesh_ids[name], per_body, joints, chain))
    return [c for name in names for c in per_body[name]], names, reports


def enclose(name, mesh_geom, ids, per_body, joints, chain, max_depth: int = 5) -> EnclosureReport:
    """Grow capsules until every part of body ``name``'s mesh lies inside one of them.

    The candidates are the body's own capsules and those of other bodies that cover it
    in every configuration (:func:`coaxial_neighbours`). A triangle piece is held when
    its three vertices lie in one capsule (capsules are convex), or when one vertex is
    deeper inside a capsule than the piece's longest edge (a ball around that vertex
    holding the whole piece is inside). Pieces not held are split into four, up to
    ``max_depth`` times; what is still loose goes to the candidate that needs the least
    growth of its radius to hold the piece's vertices (``per_body`` is updated).
    """
    cands = [(c, name, k) for k, c in enumerate(per_body[name])] + coaxial_neighbours(name, per_body, joints, chain)
    pts = geometry.body_vertices(mesh_geom, ids)
    inflation = 0.0
    own = per_body[name]
    if not (len(own) == 1 and np.all(own[0].distance_to_points(pts) <= 0)):
        pts, tris = geometry.body_surface(mesh_geom, ids)
        loose = _loose_pieces(pts[tris], [c for c, _, _ in cands], max_depth)
        if len(loose):
            corners = loose.reshape(-1, 3)
            need = np.array([c.distance_to_points(corners).reshape(-1, 3).max(axis=1) for c, _, _ in cands])
            choice = np.argmin(need, axis=0)
            for i, (cap, body, k) in enumerate(cands):
                mine = choice == i
                if np.any(mine) and need[i, mine].max() > 0:
                    extra = float(need[i, mine].max()) + 1e-9
                    inflation = max(inflation, extra)
                    src = per_body[body][k]
                    per_body[body][k] = Capsule(src.body, src.joint, src.a, src.b, src.radius + extra,
                                                src.source.removesuffix("+grown") + "+grown")
                    cands[i] = (Capsule(cap.body, cap.joint, cap.a, cap.b, cap.radius + extra, cap.source), body, k)
    gap = outside_distance(pts, [c for c, _, _ in cands])
    return EnclosureReport(
        body=name,
        n_vertices=len(pts),
        max_outside=float(gap.max()),
        mean_gap=float(np.mean(np.maximum(-gap, 0.0))),
        volume_ratio=capsule_volume(per_body[name]) / max(hull_volume(pts), 1e-12),
        inflation=inflation,
    )


def _loose_pieces(triangles: np.ndarray, capsules, max_depth: int) -> np.ndarray:
    """Pieces (m, 3, 3) of ``triangles`` that no capsule provably holds after splitting."""
    pending = triangles
    for depth in range(max_depth + 1):
        corners = pending.reshape(-1, 3)
        dist = np.array([cap.distance_to_points(corners).reshape(-1, 3) for cap in capsules])  # (caps, m, 3)
        edge = np.max(np.linalg.norm(pending - np.roll(pending, 1, axis=1), axis=2), axis=1)  # (m,)
        held = (dist <= 0).all(axis=2).any(axis=0) | (dist.min(axis=(0, 2)) <= -edge)
        pending = pending[~held]
        if len(pending) == 0 or depth == max_depth:
            break
        a, b, c = pending[:, 0], pending[:, 1], pending[:, 2]
        ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
        pending = np.concatenate([np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return pending


def coaxial_neighbours(name, per_body, joints, chain, tol: float = 1e-6) -> list:
    """Capsules of other bodies that never move relative to body ``name``, up to a turn
    about their own axis: (capsule in ``name``'s joint frame, owner body, index).

    Bodies on the same joint qualify as they are; a body across one revolute joint
    qualifies with those capsules whose segment lies on that joint's axis (turning
    the joint maps such a capsule onto itself), so coverage never depends on q.
    """
    j = joints[name]
    out = []
    for other, caps in per_body.items():
        k = joints[other]
        if other == name:
            continue
        for idx, c in enumerate(caps):
            if k == j:
                out.append((c, other, idx))
            elif chain.parent[k] == j and chain.kind[k] == REVOLUTE:  # other is the child
                rot, trans, axis = chain.rot[k], chain.trans[k], chain.axis[k]
                if _on_line(c.a, np.zeros(3), axis, tol) and _on_line(c.b, np.zeros(3), axis, tol):
                    out.append((Capsule(c.body, j, rot @ c.a + trans, rot @ c.b + trans, c.radius, c.source),
                                other, idx))
            elif chain.parent[j] == k and chain.kind[j] == REVOLUTE:  # other is the parent
                rot, trans = chain.rot[j], chain.trans[j]
                if _on_line(c.a, trans, rot @ chain.axis[j], tol) and _on_line(c.b, trans, rot @ chain.axis[j], tol):
                    out.append((Capsule(c.body, j, rot.T @ (c.a - trans), rot.T @ (c.b - trans), c.radius, c.source),
                                other, idx))
    return out


def _on_line(point, origin, direction, tol) -> bool:
    rel = point - origin
    return float(np.linalg.norm(rel - (rel @ direction) * direction)) < tol
