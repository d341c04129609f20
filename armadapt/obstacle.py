"""Static obstacles of the cell: boxes, spheres, cylinders and planes, each with a pose.

An :class:`Obstacle` is a solid convex shape in the world (robot base) frame:

- ``Obstacle.box(size, position, rpy)``: full edge lengths ``size`` (m) along its axes;
- ``Obstacle.sphere(radius, position)``;
- ``Obstacle.cylinder(radius, length, position, rpy)``: axis along its z;
- ``Obstacle.capsule(radius, length, position, rpy)``: a cylinder with round ends (axis
  along z, ``length`` between the end centres), or ``Obstacle.capsule_between(a, b, r)``;
- ``Obstacle.plane(point, normal)``: the half-space below the plane (``normal`` points
  out of the solid), e.g. a table top or a wall.

Distances to the robot's capsules are signed distance functions of convex sets, so
they are exact and valid in penetration too: a sphere and a plane in closed form; a box
and a cylinder by golden-section search of the (convex) signed distance along the
capsule's axis (:func:`capsule_distance`, compiled). The unit normal points from the
robot into the obstacle and the witness point lies on the capsule's axis: for a rigid
body ``-n^T J_p`` is the same there as on its surface.

Each may carry its own ``margin`` (m) that every link keeps from it; None takes the
caller's ``obstacle_margin`` (e.g. a person's torso keeps the person margin, a table 2 cm).

Scene files list them as ``[[obstacles]]`` tables (see :meth:`Obstacle.from_dict`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from . import checks
from ._io import did_you_mean
from .errors import InputError

KINDS = ("box", "sphere", "cylinder", "plane", "capsule")
_CODE = {kind: i for i, kind in enumerate(KINDS)}
_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A solid convex shape: ``kind``, ``size`` (box: 3 edge lengths; sphere: radius;
    cylinder and capsule: radius and length; plane: none), ``rotation`` (3, 3) and
    ``position`` (3,) of its frame in the world, a ``name``, and the ``margin`` (m) links
    keep from it (None: the caller's); ``exempt_at_ends``: whether a taught motion may
    start or end closer than that (see :func:`armadapt.adapt.obstacles.exempt_pairs`)."""

    kind: str
    size: tuple[float, ...]
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = ""
    margin: float | None = None
    # pairs the taught motion violates at its start or end are exempt (a base on its
    # table, a gripper in its box); False for what must never be touched (a person)
    exempt_at_ends: bool = True

    def __post_init__(self):
        if self.kind not in KINDS:
            raise InputError(f"obstacle {self.name!r}: kind must be one of {KINDS}, got {self.kind!r}")
        want = {"box": 3, "sphere": 1, "cylinder": 2, "plane": 0, "capsule": 2}[self.kind]
        numbers = isinstance(self.size, tuple | list | np.ndarray) and all(
            isinstance(s, int | float | np.floating | np.integer) and not isinstance(s, bool) for s in self.size)
        if not numbers:
            raise InputError(f"obstacle {self.name!r}: sizes must be numbers (m), got {self.size!r}")
        size = tuple(float(s) for s in self.size)
        if len(size) != want or not all(math.isfinite(s) and 0 < s <= checks.DISTANCE_MAX for s in size):
            raise InputError(f"obstacle {self.name!r}: a {self.kind} needs {want} positive sizes of at most "
                             f"{checks.DISTANCE_MAX:g} m, "
                             f"got {self.size!r}")
        rot = np.array(self.rotation, dtype=float)
        pos = np.array(self.position, dtype=float)
        if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise InputError(f"obstacle {self.name!r}: rotation must be a proper 3x3 rotation matrix")
        if pos.shape != (3,) or not np.all(np.isfinite(pos)) or np.any(np.abs(pos) > checks.DISTANCE_MAX):
            raise InputError(f"obstacle {self.name!r}: position must be 3 finite numbers (m), got {self.position!r}")
        if self.margin is not None and not (isinstance(self.margin, int | float) and not isinstance(self.margin, bool)
                                            and 0 <= self.margin <= checks.DISTANCE_MAX):
            raise InputError(f"obstacle {self.name!r}: margin must be a number >= 0 (m), got {self.margin!r}")
        rot.setflags(write=False)
        pos.setflags(write=False)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "position", pos)

    # ------------------------------------------------------------ makers
    @classmethod
    def box(cls, size, position, rpy=(0.0, 0.0, 0.0), name: str = "") -> Obstacle:
        return cls("box", tuple(size), rpy_matrix(rpy), np.asarray(position, dtype=float), name)

    @classmethod
    def sphere(cls, radius: float, position, name: str = "") -> Obstacle:
        return cls("sphere", (radius,), np.eye(3), np.asarray(position, dtype=float), name)

    @classmethod
    def cylinder(cls, radius: float, length: float, position, rpy=(0.0, 0.0, 0.0), name: str = "") -> Obstacle:
        return cls("cylinder", (radius, length), rpy_matrix(rpy), np.asarray(position, dtype=float), name)

    @classmethod
    def capsule(cls, radius: float, length: float, position, rpy=(0.0, 0.0, 0.0), name: str = "",
                margin: float | None = None) -> Obstacle:
        return cls("capsule", (radius, length), rpy_matrix(rpy), np.asarray(position, dtype=float), name, margin)

    @classmethod
    def capsule_between(cls, a, b, radius: float, name: str = "", margin: float | None = None) -> Obstacle:
        """The capsule whose axis runs from ``a`` to ``b`` (m, world)."""
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        axis = b - a
        length = float(np.linalg.norm(axis))
        if not (np.all(np.isfinite(axis)) and length > 1e-9):
            raise InputError(f"obstacle {name!r}: a capsule needs two distinct finite end points, got {a}, {b}")
        return cls("capsule", (radius, length), _frame_with_z(axis / length), 0.5 * (a + b), name, margin)

    @classmethod
    def plane(cls, point, normal, name: str = "") -> Obstacle:
        n = np.asarray(normal, dtype=float)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise InputError(f"obstacle {name!r}: a plane needs a non-zero normal, got {normal!r}")
        return cls("plane", (), _frame_with_z(n / np.linalg.norm(n)), np.asarray(point, dtype=float), name)

    @classmethod
    def from_dict(cls, doc: dict, where: str = "obstacle") -> Obstacle:
        """``{kind, size | radius (+ length), position, rpy}`` or, for a plane, ``{kind,
        point, normal}`` (m, rad), as in a scene's ``[[obstacles]]``."""
        if not isinstance(doc, dict):
            raise InputError(f"{where} must be a table")
        kind, name = doc.get("kind"), str(doc.get("name", ""))
        allowed = {"box": {"size", "position", "rpy"}, "sphere": {"radius", "position"},
                   "cylinder": {"radius", "length", "position", "rpy"}, "plane": {"point", "normal"},
                   "capsule": {"radius", "length", "position", "rpy"}}
        if kind not in allowed:
            raise InputError(f"{where}: kind must be one of {KINDS}, got {kind!r}")
        extra = set(doc) - allowed[kind] - {"kind", "name", "margin"}
        if extra:
            first = sorted(extra)[0]
            raise InputError(f"{where}: unknown keys {sorted(extra)} for a {kind}"
                             f"{did_you_mean(first, allowed[kind] | {'name', 'margin'})} "
                             f"(known: {sorted(allowed[kind])})")
        try:
            shape = cls._shape_from_dict(kind, doc, where, name)
        except KeyError as exc:
            raise InputError(f"{where}: a {kind} needs {exc.args[0]!r}") from None
        return shape.with_margin(_num(doc["margin"], where, "margin")) if "margin" in doc else shape

    @classmethod
    def _shape_from_dict(cls, kind: str, doc: dict, where: str, name: str) -> Obstacle:
        if kind == "box":
            return cls.box(_vec(doc["size"], where, "size"), _vec(doc["position"], where, "position"),
                           _vec(doc.get("rpy", [0, 0, 0]), where, "rpy"), name)
        if kind == "sphere":
            return cls.sphere(_num(doc["radius"], where, "radius"), _vec(doc["position"], where, "position"), name)
        if kind in ("cylinder", "capsule"):
            return cls(kind, (_num(doc["radius"], where, "radius"), _num(doc["length"], where, "length")),
                       rpy_matrix(_vec(doc.get("rpy", [0, 0, 0]), where, "rpy")),
                       _vec(doc["position"], where, "position"), name)
        return cls.plane(_vec(doc["point"], where, "point"), _vec(doc["normal"], where, "normal"), name)

    def with_margin(self, margin: float | None, exempt_at_ends: bool | None = None) -> Obstacle:
        """This shape, keeping ``margin`` (m) instead (and ``exempt_at_ends`` if given)."""
        ends = self.exempt_at_ends if exempt_at_ends is None else bool(exempt_at_ends)
        return Obstacle(self.kind, self.size, self.rotation, self.position, self.name, margin, ends)

    def record(self) -> dict:
        """Plain numbers for a run file's header (what playback draws)."""
        return {"kind": self.kind, "size": list(self.size), "rotation": self.rotation.tolist(),
                "position": self.position.tolist(), "name": self.name, "margin": self.margin}

    # ----------------------------------------------------------- geometry
    @property
    def code(self) -> int:
        return _CODE[self.kind]

    def params(self) -> np.ndarray:
        """(3,) sizes as the compiled distance takes them: box half-extents; sphere
        radius; cylinder and capsule radius and half-length; plane nothing."""
        if self.kind == "box":
            return 0.5 * np.array(self.size)
        if self.kind in ("cylinder", "capsule"):
            return np.array([self.size[0], 0.5 * self.size[1], 0.0])
        return np.array(list(self.size) + [0.0] * (3 - len(self.size)))

    def bounding_radius(self) -> float:
        """Radius of a ball around the shape's position that holds it (inf for a plane)."""
        if self.kind == "plane":
            return math.inf
        if self.kind == "sphere":
            return self.size[0]
        if self.kind == "capsule":
            return self.size[0] + 0.5 * self.size[1]
        return float(np.linalg.norm(self.params()[:2] if self.kind == "cylinder" else self.params()))

    def distance(self, a, b, radius: float = 0.0) -> float:
        """Signed distance (m) from the capsule with axis ``a``-``b`` and ``radius``."""
        normal, witness = np.empty(3), np.empty(3)
        return float(capsule_distance(np.asarray(a, dtype=float), np.asarray(b, dtype=float), float(radius),
                                      self.code, self.rotation, self.position, self.params(), normal, witness))


class ObstacleSet:
    """Obstacles packed for the compiled kernels: codes (O,), rotations (O, 3, 3),
    positions (O, 3), params (O, 3), bounding radii (O,)."""

    def __init__(self, obstacles=()):
        obstacles = tuple(obstacles)
        for o in obstacles:
            if not isinstance(o, Obstacle):
                raise InputError(f"obstacles must be armadapt.Obstacle objects, got {type(o).__name__}")
        self.obstacles = obstacles
        n = len(obstacles)
        self.codes = np.array([o.code for o in obstacles], dtype=np.int64)
        self.rotations = np.array([o.rotation for o in obstacles]).reshape(n, 3, 3)
        self.positions = np.array([o.position for o in obstacles]).reshape(n, 3)
        self.params = np.array([o.params() for o in obstacles]).reshape(n, 3)
        self.bounding = np.array([o.bounding_radius() for o in obstacles])

    def __len__(self) -> int:
        return len(self.obstacles)

    def margins_for(self, default: float) -> np.ndarray:
        """(O,) the margin (m) each obstacle keeps: its own, else ``default``."""
        return np.array([float(default) if o.margin is None else float(o.margin) for o in self.obstacles])


def rpy_matrix(rpy) -> np.ndarray:
    """Rotation from roll, pitch, yaw (rad) about the fixed x, y, z axes: ``Rz Ry Rx``."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _frame_with_z(z) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _vec(value, where, name) -> np.ndarray:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise InputError(f"{where}.{name} must be 3 numbers, got {value!r}")
    return np.array([_num(v, where, name) for v in value])


def _num(value, where, name) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{where}.{name} must be a finite number, got {value!r}")
    return float(value)


# ------------------------------------------------------------------ kernels
@numba.njit(cache=True, nogil=True, inline="always")
def dot3(x, y):  # pragma: no cover - compiled
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]


@numba.njit(cache=True, nogil=True)
def segment_points(p1, q1, p2, q2):  # pragma: no cover - compiled
    """Parameters (s, t) in [0, 1] of the closest points ``p1 + s (q1 - p1)`` and
    ``p2 + t (q2 - p2)`` of two segments (Ericson, Real-Time Collision Detection, 5.1.9)."""
    return segment_params(q1[0] - p1[0], q1[1] - p1[1], q1[2] - p1[2], q2[0] - p2[0], q2[1] - p2[1], q2[2] - p2[2],
                          p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2])


@numba.njit(cache=True, nogil=True, inline="always")
def segment_params(d1x, d1y, d1z, d2x, d2y, d2z, rx, ry, rz):  # pragma: no cover - compiled
    """:func:`segment_points` from the segments' directions ``d1 = q1 - p1``, ``d2 = q2 - p2``
    and ``r = p1 - p2``, in scalars (no arrays: it runs in the innermost loops)."""
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-18
    if a <= eps and e <= eps:
        return 0.0, 0.0
    if a <= eps:
        return 0.0, min(max(f / e, 0.0), 1.0)
    c = d1x * rx + d1y * ry + d1z * rz
    if e <= eps:
        return min(max(-c / a, 0.0), 1.0), 0.0
    b = d1x * d2x + d1y * d2y + d1z * d2z
    denom = a * e - b * b
    s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        return min(max(-c / a, 0.0), 1.0), 0.0
    if t > 1.0:
        return min(max((b - c) / a, 0.0), 1.0), 1.0
    return s, t


@numba.njit(cache=True, nogil=True)
def shape_sdf(kind, p, params):  # pragma: no cover - compiled
    """Signed distance of a point ``p`` (3,) in the shape's own frame."""
    if kind == 0:  # box: half-extents
        dx, dy, dz = abs(p[0]) - params[0], abs(p[1]) - params[1], abs(p[2]) - params[2]
        outside = math.sqrt(max(dx, 0.0) ** 2 + max(dy, 0.0) ** 2 + max(dz, 0.0) ** 2)
        return outside + min(max(dx, max(dy, dz)), 0.0)
    if kind == 1:  # sphere
        return math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) - params[0]
    if kind == 2:  # cylinder: radius, half-length
        dr, dz = math.sqrt(p[0] * p[0] + p[1] * p[1]) - params[0], abs(p[2]) - params[1]
        return math.sqrt(max(dr, 0.0) ** 2 + max(dz, 0.0) ** 2) + min(max(dr, dz), 0.0)
    if kind == 4:  # capsule: radius, half-length (end centres at z = -/+ half-length)
        dz = max(abs(p[2]) - params[1], 0.0)
        return math.sqrt(p[0] * p[0] + p[1] * p[1] + dz * dz) - params[0]
    return p[2]  # plane: the solid is z <= 0


@numba.njit(cache=True, nogil=True)
def capsule_distance(a, b, radius, kind, rot, pos, params, normal, witness):  # pragma: no cover - compiled
    """Signed distance from the capsule ``a``-``b`` (world, m) of ``radius`` to the shape;
    ``normal`` gets the unit vector from the robot into the shape, ``witness`` the point
    on the capsule's axis. The signed distance of a convex set is convex, so along the
    axis its minimum is found by golden-section search (closed forms for sphere, plane)."""
    la, lb = np.empty(3), np.empty(3)
    for r in range(3):
        la[r] = rot[0, r] * (a[0] - pos[0]) + rot[1, r] * (a[1] - pos[1]) + rot[2, r] * (a[2] - pos[2])
        lb[r] = rot[0, r] * (b[0] - pos[0]) + rot[1, r] * (b[1] - pos[1]) + rot[2, r] * (b[2] - pos[2])
    if kind == 4:  # capsule: the closest points of the two axes, in closed form
        lo_end, hi_end = np.zeros(3), np.zeros(3)
        lo_end[2], hi_end[2] = -params[1], params[1]
        t, s = segment_points(la, lb, lo_end, hi_end)
        gap = lo_end + s * (hi_end - lo_end) - (la + t * (lb - la))
        length = math.sqrt(dot3(gap, gap))
        distance = length - params[0] - radius
        if length < 1e-12:  # the axes meet: any direction across the obstacle's axis
            gap[0], gap[1], gap[2], length = 1.0, 0.0, 0.0, 1.0
        for r in range(3):
            normal[r] = (rot[r, 0] * gap[0] + rot[r, 1] * gap[1] + rot[r, 2] * gap[2]) / length
            witness[r] = a[r] + t * (b[r] - a[r])
        return distance
    if kind == 3:
        t = 0.0 if la[2] <= lb[2] else 1.0
    elif kind == 1:
        ab = lb - la
        denom = ab @ ab
        t = min(max(-(la @ ab) / denom, 0.0), 1.0) if denom > 1e-24 else 0.0
    else:
        lo, hi = 0.0, 1.0
        x1, x2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
        f1, f2 = shape_sdf(kind, la + x1 * (lb - la), params), shape_sdf(kind, la + x2 * (lb - la), params)
        for _ in range(40):
            if f1 <= f2:
                hi, x2, f2 = x2, x1, f1
                x1 = hi - _GOLDEN * (hi - lo)
                f1 = shape_sdf(kind, la + x1 * (lb - la), params)
            else:
                lo, x1, f1 = x1, x2, f2
                x2 = lo + _GOLDEN * (hi - lo)
                f2 = shape_sdf(kind, la + x2 * (lb - la), params)
        t = 0.5 * (lo + hi)
        for end in (0.0, 1.0):  # the ends (the search brackets the interior minimum)
            if shape_sdf(kind, la + end * (lb - la), params) < shape_sdf(kind, la + t * (lb - la), params):
                t = end
    p = la + t * (lb - la)
    d = shape_sdf(kind, p, params)
    grad = np.empty(3)  # outward gradient of the signed distance, by central differences
    for r in range(3):
        step = np.zeros(3)
        step[r] = 1e-7
        grad[r] = (shape_sdf(kind, p + step, params) - shape_sdf(kind, p - step, params)) / 2e-7
    norm = math.sqrt(grad @ grad)
    for r in range(3):
        normal[r] = -(rot[r, 0] * grad[0] + rot[r, 1] * grad[1] + rot[r, 2] * grad[2]) / max(norm, 1e-12)
        witness[r] = a[r] + t * (b[r] - a[r])
    return d - radius
