"""Triangle surfaces of Coal collision geometries, for fitting and checking capsules.

``surface(obj)`` gives vertices (n, 3) in the frame of the object's parent joint and
triangles (m, 3) indexing them: for a mesh its own triangles; for a primitive (box,
sphere, cylinder, capsule) a convex polytope that contains the primitive (exact for
boxes; round surfaces are circumscribed, at most 0.3 % larger than the shape). A
convex set (a capsule) that holds the three vertices of a triangle holds the triangle.
"""

from __future__ import annotations

from functools import lru_cache

import coal
import numpy as np

from .errors import InputError


@lru_cache(maxsize=1)
def _unit_icosphere(subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of a polytope whose inscribed sphere is the unit sphere."""
    phi = (1 + 5**0.5) / 2
    verts = [(-1, phi, 0), (1, phi, 0), (-1, -phi, 0), (1, -phi, 0), (0, -1, phi), (0, 1, phi), (0, -1, -phi),
             (0, 1, -phi), (phi, 0, -1), (phi, 0, 1), (-phi, 0, -1), (-phi, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
             (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    points = [np.array(v, dtype=float) / np.linalg.norm(v) for v in verts]
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def middle(i, j):
            key = (min(i, j), max(i, j))
            if key not in cache:
                m = points[i] + points[j]
                points.append(m / np.linalg.norm(m))
                cache[key] = len(points) - 1
            return cache[key]

        new_faces = []
        for a, b, c in faces:
            ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
            new_faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new_faces
    pts = np.array(points)
    tris = np.array(faces, dtype=np.int64)
    normals = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    inradius = np.min(np.abs(np.einsum("ij,ij->i", normals / np.linalg.norm(normals, axis=1)[:, None],
                                       pts[tris[:, 0]])))
    return pts / inradius, tris


def _prism(radius: float, z_lo: float, z_hi: float, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """A polygonal prism circumscribing a cylinder of ``radius`` between z_lo and z_hi."""
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([np.cos(angles), np.sin(angles)]) * radius / np.cos(np.pi / n)
    pts = np.vstack([np.column_stack([ring, np.full(n, z)]) for z in (z_lo, z_hi)])
    return pts, _hull_triangles(pts)


def _hull_triangles(points: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull

    return ConvexHull(points).simplices.astype(np.int64)


def vertices(obj) -> np.ndarray:
    """Vertices (n, 3), in the parent joint frame, of a polytope containing the geometry."""
    geom = obj.geometry
    if hasattr(geom, "num_tris") and geom.num_tris > 0:
        local = np.asarray(geom.vertices(), dtype=float)
        placement = obj.placement
        return local @ placement.rotation.T + placement.translation
    return surface(obj)[0]


def surface(obj) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) in the parent joint frame, triangles (m, 3)) of a GeometryObject."""
    geom = obj.geometry
    if hasattr(geom, "num_tris") and geom.num_tris > 0:
        local = np.asarray(geom.vertices(), dtype=float)
        tris = np.array([[t[0], t[1], t[2]] for t in (geom.tri_indices(i) for i in range(geom.num_tris))],
                        dtype=np.int64)
    elif isinstance(geom, coal.Box):
        h = np.asarray(geom.halfSide)
        local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        tris = _hull_triangles(local)
    elif isinstance(geom, coal.Sphere):
        unit, tris = _unit_icosphere()
        local = unit * geom.radius
    elif isinstance(geom, coal.Capsule):
        unit, _ = _unit_icosphere()
        h = geom.halfLength
        local = np.vstack([unit * geom.radius + [0, 0, -h], unit * geom.radius + [0, 0, h]])
        tris = _hull_triangles(local)
    elif isinstance(geom, coal.Cylinder):
        local, tris = _prism(geom.radius, -geom.halfLength, geom.halfLength)
    elif hasattr(geom, "points"):  # a convex hull
        local = np.asarray(geom.points(), dtype=float)
        tris = _hull_triangles(local)
    else:
        raise InputError(f"geometry {obj.name!r} of type {type(geom).__name__} is not supported")
    placement = obj.placement
    return local @ placement.rotation.T + placement.translation, tris


def body_vertices(geometry_model, ids) -> np.ndarray:
    """Stacked :func:`vertices` of several geometry objects of one body."""
    return np.vstack([vertices(geometry_model.geometryObjects[g]) for g in ids])


def body_surface(geometry_model, ids) -> tuple[np.ndarray, np.ndarray]:
    """Stacked :func:`surface` of several geometry objects (triangle indices shifted)."""
    pts, tris, offset = [], [], 0
    for g in ids:
        p, t = surface(geometry_model.geometryObjects[g])
        pts.append(p)
        tris.append(t + offset)
        offset += len(p)
    return np.vstack(pts), np.vstack(tris)
