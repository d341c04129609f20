"""The person's arm as the predictor sees it: shoulder, elbow and wrist, and the spheres
that cover the forearm and the upper arm.

Two segments, upper arm ``L1`` (shoulder-elbow) and forearm ``L2`` (elbow-wrist). Given
the shoulder ``S`` and the wrist ``W`` (distance ``d``), the elbow lies on the circle
where the spheres ``|E - S| = L1`` and ``|E - W| = L2`` meet::

    u = (W - S) / d,   a = (L1^2 - L2^2 + d^2) / (2 d),   rho = sqrt(L1^2 - a^2)
    E = S + a u + rho (cos(phi) n + sin(phi) side (n x u))

``n`` is straight down projected off ``u`` (a relaxed arm's elbow hangs), ``phi`` the
swivel about the shoulder-wrist axis (0: elbow straight down; positive: outward, to
the arm's own side for an arm reaching forward: ``side`` = +1 for a right arm, -1 for
a left one). A wrist out of reach (``d > reach L1 + L2``) pulls the
shoulder after it: the person leans, the shoulder moving along ``W - S`` by the
excess. A wrist nearer than ``|L1 - L2|`` folds the arm. With an elbow marker the
swivel is measured instead (:meth:`ArmModel.swivel_of`); without one the elbow is an
estimate whose error, about ``rho * swivel_std`` at the elbow, widens the radii.

Spheres: the hand (part 0, around the wrist), ``n_forearm`` spheres on the forearm
and ``n_upper`` on the upper arm, centred at the middles of equal pieces of each
segment; a sphere of radius ``sqrt(r^2 + (l/2)^2)`` covers its piece of length ``l`` of
a limb of radius ``r``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numba
import numpy as np

from .. import checks
from ..errors import InputError

DOWN = np.array([0.0, 0.0, -1.0])
ACROSS = np.array([1.0, 0.0, 0.0])


# the ranges of ArmModel's fields (m, rad, counts; shared with the saved model's schema)
ARM_RANGES = {"upper": checks.Num(1e-3, 10.0), "forearm": checks.Num(1e-3, 10.0),
              "upper_radius": checks.Num(1e-3, 1.0), "forearm_radius": checks.Num(1e-3, 1.0),
              "swivel": checks.Num(-2 * math.pi, 2 * math.pi), "swivel_std": checks.Num(0.0, 2 * math.pi, True),
              "side": checks.Num(-1.0, 1.0), "reach": checks.Num(1e-3, 10.0), "n_forearm": checks.Int(1, 100),
              "n_upper": checks.Int(1, 100)}


@dataclass(frozen=True)
class ArmModel:
    """Segment lengths and radii (m), the natural swivel and its spread (rad)."""

    upper: float = 0.31
    forearm: float = 0.27
    upper_radius: float = 0.06
    forearm_radius: float = 0.045
    swivel: float = 0.5
    swivel_std: float = 0.25
    side: float = 1.0  # +1 right arm, -1 left arm
    reach: float = 0.92  # share of full reach before the shoulder follows the wrist
    n_forearm: int = 3
    n_upper: int = 3

    def __post_init__(self):
        checks.fields(self, ARM_RANGES, "arm model")
        if self.side not in (1.0, -1.0):
            raise InputError(f"arm model side must be +1 (right) or -1 (left), got {self.side!r}")
        if int(self.n_forearm) < 1 or int(self.n_upper) < 1:
            raise InputError("an arm model needs at least one sphere per segment")

    @property
    def n_parts(self) -> int:
        return 1 + int(self.n_forearm) + int(self.n_upper)

    @property
    def parts(self) -> tuple[str, ...]:
        return (("hand",) + tuple(f"forearm{k}" for k in range(self.n_forearm))
                + tuple(f"upper_arm{k}" for k in range(self.n_upper)))

    # ---------------------------------------------------------- geometry
    def shoulder_for(self, shoulder, wrist) -> np.ndarray:
        """The shoulder (..., 3) once the person leans toward a wrist out of reach."""
        s = np.asarray(shoulder, dtype=float)
        w = np.asarray(wrist, dtype=float)
        if s.shape == (3,) and w.shape == (3,):  # one arm (the control cycle's): plain floats
            d = math.dist(s.tolist(), w.tolist())
            excess = max(d - self.reach * (self.upper + self.forearm), 0.0)
            return s + (w - s) * (excess / max(d, 1e-9))
        v = w - s
        d = _norm(v)[..., None]
        excess = np.maximum(d - self.reach * (self.upper + self.forearm), 0.0)
        return s + v * (excess / np.maximum(d, 1e-9))

    def elbow(self, shoulder, wrist, swivel=None) -> np.ndarray:
        """The elbow (..., 3) for shoulders and wrists (..., 3) (module docstring);
        ``swivel`` (rad, broadcast) defaults to the natural one."""
        s = np.asarray(shoulder, dtype=float)
        w = np.asarray(wrist, dtype=float)
        if s.shape == (3,) and w.shape == (3,) and np.ndim(swivel) == 0:  # one arm: compiled, no array overhead
            out = np.empty(3)
            _elbow_one(s, w, self.upper, self.forearm, float(self.swivel if swivel is None else swivel),
                       float(self.side), out)
            return out
        u, a, rho = self._circle(s, w)
        n, b = self._frame(u)
        phi = np.asarray(self.swivel if swivel is None else swivel, dtype=float)[..., None]
        return s + a[..., None] * u + rho[..., None] * (np.cos(phi) * n + np.sin(phi) * self.side * b)

    def swivel_of(self, shoulder, elbow, wrist) -> float:
        """The swivel (rad) that puts the elbow nearest to a measured one."""
        s, e, w = (np.asarray(x, dtype=float) for x in (shoulder, elbow, wrist))
        u, _, _ = self._circle(s, w)
        n, b = self._frame(u)
        off = e - s
        return float(math.atan2(float(off @ b) * self.side, float(off @ n)))

    def elbow_error(self, shoulder, wrist, swivel_std: float | None = None) -> float:
        """About how far (m, one standard deviation) an estimated elbow may be off: its
        circle's radius times the swivel's spread (rad; the model's unless given)."""
        d = math.dist(np.asarray(shoulder, dtype=float).tolist(), np.asarray(wrist, dtype=float).tolist())
        std = self.swivel_std if swivel_std is None else swivel_std
        return _circle_one(d, self.upper, self.forearm)[1] * std

    def chain(self, shoulder, elbow, wrist) -> np.ndarray:
        """Sphere centres (..., P, 3): the wrist, then the forearm's and the upper arm's
        pieces' middles (from the wrist toward the shoulder)."""
        s, e, w = (np.asarray(x, dtype=float) for x in (shoulder, elbow, wrist))
        tf, tu = self._pieces
        fore = w[..., None, :] + tf[:, None] * (e - w)[..., None, :]
        upper = e[..., None, :] + tu[:, None] * (s - e)[..., None, :]
        return np.concatenate([w[..., None, :], fore, upper], axis=-2)

    def spheres_one(self, shoulder, wrist, swivel: float, swivel_std: float, hand_radius: float = 0.0,
                    sigmas: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """Sphere centres (P, 3) and radii (P,) of one arm now, in one compiled call (the
        control cycle's, at every motion-capture frame): ``chain(shoulder_for(S, W), E,
        W)`` with the elbow ``E`` at ``swivel`` and ``radii(hand_radius, e)`` with the
        elbow error ``e = elbow_error(S, W, swivel_std)`` (``S`` the shoulder as given)."""
        s, w = _point(shoulder), _point(wrist)
        tf, tu = self._pieces
        centres, radii = np.empty((self.n_parts, 3)), np.empty(self.n_parts)
        _spheres_one(s, w, float(swivel), float(swivel_std), float(hand_radius), float(sigmas), self.upper,
                     self.forearm, self.reach, float(self.side), tf, tu, self._covers[0], self._covers[1],
                     centres, radii)
        return centres, radii

    @functools.cached_property
    def _covers(self) -> tuple[float, float]:
        """The cover radii (m) of one forearm piece and one upper-arm piece."""
        return (math.hypot(self.forearm_radius, 0.5 * self.forearm / self.n_forearm),
                math.hypot(self.upper_radius, 0.5 * self.upper / self.n_upper))

    def radii(self, hand_radius: float, elbow_error: float = 0.0, sigmas: float = 2.0) -> np.ndarray:
        """(P,) sphere radii: the hand's, then each piece's cover radius grown by
        ``sigmas`` times the elbow's error in proportion to the piece's nearness to the
        elbow (an estimated elbow moves the middle of the arm, not its ends)."""
        tf, tu = self._pieces  # tf: 0 at the wrist, 1 at the elbow; 1 - tu: 1 at the elbow
        cover_f, cover_u = self._covers
        grow = sigmas * max(float(elbow_error), 0.0)
        out = np.empty(self.n_parts)
        out[0] = hand_radius
        out[1:1 + len(tf)] = cover_f + grow * tf
        out[1 + len(tf):] = cover_u + grow * (1.0 - tu)
        return out

    @functools.cached_property
    def speed_shares(self) -> np.ndarray:
        """(P,) the share of the wrist's speed each sphere moves with, the elbow taken to
        move at half the wrist's speed and the shoulder to stay (a first-order guess for
        the speed-and-separation monitor)."""
        tf, tu = self._pieces
        out = np.concatenate([[1.0], 1.0 - 0.5 * tf, 0.5 * (1.0 - tu)])
        out.setflags(write=False)
        return out

    @functools.cached_property
    def _pieces(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the sphere centres sit along the forearm (from the wrist) and the upper
        arm (from the elbow), as shares of each segment."""
        tf = (np.arange(self.n_forearm) + 0.5) / self.n_forearm
        tu = (np.arange(self.n_upper) + 0.5) / self.n_upper
        return tf, tu

    # ------------------------------------------------------------ helpers
    def _circle(self, s, w):
        v = w - s
        d = _norm(v)
        l1, l2 = self.upper, self.forearm
        d_eff = np.clip(d, abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6)
        u = v / np.maximum(d, 1e-9)[..., None]
        a = (l1 * l1 - l2 * l2 + d_eff * d_eff) / (2.0 * d_eff)
        rho = np.sqrt(np.maximum(l1 * l1 - a * a, 0.0))
        return u, a, rho

    @staticmethod
    def _frame(u):
        """``n``: down, off the axis ``u`` (horizontal if the axis is vertical);
        ``b = n x u`` (to the right of an arm reaching forward)."""
        n = DOWN - (u @ DOWN)[..., None] * u
        norm = _norm(n)[..., None]
        fallback = _cross(u, ACROSS)
        n = np.where(norm > 1e-6, n / np.maximum(norm, 1e-12), fallback / np.maximum(_norm(fallback)[..., None], 1e-12))
        return n, _cross(n, u)

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, doc: dict) -> ArmModel:
        unknown = set(doc) - set(cls.__dataclass_fields__)
        if unknown:
            raise InputError(f"unknown arm model keys {sorted(unknown)}")
        return cls(**doc)


def _point(p) -> np.ndarray:
    """A writable contiguous float (3,) copy: what the compiled one-arm kernels take."""
    out = np.array(p, dtype=float)
    if out.shape != (3,):
        raise InputError(f"a shoulder or wrist must be a point (3,), got shape {out.shape}")
    return out


def _norm(v: np.ndarray) -> np.ndarray:
    """``|v|`` over the last axis (np.linalg.norm's overhead dominates for one point: the
    control cycle computes the person's arm at every motion-capture frame)."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis (np.cross's axis handling costs more than the product)."""
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


@numba.njit(cache=True, nogil=True)
def _circle_one(d, l1, l2):  # pragma: no cover - compiled
    """The elbow's circle for a shoulder-wrist distance ``d`` (m): how far along the axis
    its centre lies from the shoulder, and its radius (``_circle`` for one arm; ``d`` held
    where the arm can reach)."""
    d_eff = min(max(d, abs(l1 - l2) + 1e-6), l1 + l2 - 1e-6)
    a = (l1 * l1 - l2 * l2 + d_eff * d_eff) / (2.0 * d_eff)
    return a, math.sqrt(max(l1 * l1 - a * a, 0.0))


@numba.njit(cache=True, nogil=True)
def _elbow_one(s, w, l1, l2, swivel, side, out):  # pragma: no cover - compiled
    """:meth:`ArmModel.elbow` for one shoulder and wrist (3,), into ``out`` (3,)."""
    vx, vy, vz = w[0] - s[0], w[1] - s[1], w[2] - s[2]
    d = math.sqrt(vx * vx + vy * vy + vz * vz)
    scale = 1.0 / max(d, 1e-9)
    ux, uy, uz = vx * scale, vy * scale, vz * scale
    a, rho = _circle_one(d, l1, l2)
    nx, ny, nz = uz * ux, uz * uy, -1.0 + uz * uz  # DOWN - (u . DOWN) u
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    if norm > 1e-6:
        nx, ny, nz = nx / norm, ny / norm, nz / norm
    else:  # u x (1, 0, 0)
        nx, ny, nz = 0.0, uz, -uy
        norm = max(math.sqrt(ny * ny + nz * nz), 1e-12)
        nx, ny, nz = 0.0, ny / norm, nz / norm
    bx, by, bz = ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux  # n x u
    c, sn = math.cos(swivel), math.sin(swivel) * side
    out[0] = s[0] + a * ux + rho * (c * nx + sn * bx)
    out[1] = s[1] + a * uy + rho * (c * ny + sn * by)
    out[2] = s[2] + a * uz + rho * (c * nz + sn * bz)


@numba.njit(cache=True, nogil=True)
def _spheres_one(s, w, swivel, swivel_std, hand_radius, sigmas, l1, l2, reach, side, tf, tu, cover_f, cover_u,
                 centres, radii):  # pragma: no cover - compiled
    """:meth:`ArmModel.spheres_one` into ``centres`` (P, 3) and ``radii`` (P,)."""
    vx, vy, vz = w[0] - s[0], w[1] - s[1], w[2] - s[2]
    d = math.sqrt(vx * vx + vy * vy + vz * vz)
    grow = sigmas * max(_circle_one(d, l1, l2)[1] * swivel_std, 0.0)  # elbow_error, as given
    lean = max(d - reach * (l1 + l2), 0.0) / max(d, 1e-9)  # shoulder_for
    shoulder = np.empty(3)
    for i in range(3):
        shoulder[i] = s[i] + (w[i] - s[i]) * lean
    elbow = np.empty(3)
    _elbow_one(shoulder, w, l1, l2, swivel, side, elbow)
    nf = tf.shape[0]
    radii[0] = hand_radius
    for i in range(3):
        centres[0, i] = w[i]
    for k in range(nf):
        radii[1 + k] = cover_f + grow * tf[k]
        for i in range(3):
            centres[1 + k, i] = w[i] + tf[k] * (elbow[i] - w[i])
    for k in range(tu.shape[0]):
        radii[1 + nf + k] = cover_u + grow * (1.0 - tu[k])
        for i in range(3):
            centres[1 + nf + k, i] = elbow[i] + tu[k] * (shoulder[i] - elbow[i])
