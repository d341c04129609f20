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

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

DOWN = np.array([0.0, 0.0, -1.0])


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
        for name in ("upper", "forearm", "upper_radius", "forearm_radius", "swivel_std", "reach"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"arm model {name} must be a positive number, got {value!r}")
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
        v = w - s
        d = np.linalg.norm(v, axis=-1, keepdims=True)
        excess = np.maximum(d - self.reach * (self.upper + self.forearm), 0.0)
        return s + v * (excess / np.maximum(d, 1e-9))

    def elbow(self, shoulder, wrist, swivel=None) -> np.ndarray:
        """The elbow (..., 3) for shoulders and wrists (..., 3) (module docstring);
        ``swivel`` (rad, broadcast) defaults to the natural one."""
        s = np.asarray(shoulder, dtype=float)
        w = np.asarray(wrist, dtype=float)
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

    def elbow_error(self, shoulder, wrist) -> float:
        """About how far (m, one standard deviation) an estimated elbow may be off: its
        circle's radius times the swivel's spread."""
        _, _, rho = self._circle(np.asarray(shoulder, dtype=float), np.asarray(wrist, dtype=float))
        return float(rho) * self.swivel_std

    def chain(self, shoulder, elbow, wrist) -> np.ndarray:
        """Sphere centres (..., P, 3): the wrist, then the forearm's and the upper arm's
        pieces' middles (from the wrist toward the shoulder)."""
        s, e, w = (np.asarray(x, dtype=float) for x in (shoulder, elbow, wrist))
        tf = (np.arange(self.n_forearm) + 0.5) / self.n_forearm
        tu = (np.arange(self.n_upper) + 0.5) / self.n_upper
        fore = w[..., None, :] + tf[:, None] * (e - w)[..., None, :]
        upper = e[..., None, :] + tu[:, None] * (s - e)[..., None, :]
        return np.concatenate([w[..., None, :], fore, upper], axis=-2)

    def radii(self, hand_radius: float, elbow_error: float = 0.0, sigmas: float = 2.0) -> np.ndarray:
        """(P,) sphere radii: the hand's, then each piece's cover radius grown by
        ``sigmas`` times the elbow's error in proportion to the piece's nearness to the
        elbow (an estimated elbow moves the middle of the arm, not its ends)."""
        tf = (np.arange(self.n_forearm) + 0.5) / self.n_forearm  # 0 at the wrist, 1 at the elbow
        tu = 1.0 - (np.arange(self.n_upper) + 0.5) / self.n_upper
        cover_f = math.hypot(self.forearm_radius, 0.5 * self.forearm / self.n_forearm)
        cover_u = math.hypot(self.upper_radius, 0.5 * self.upper / self.n_upper)
        grow = sigmas * max(float(elbow_error), 0.0)
        return np.concatenate([[hand_radius], cover_f + grow * tf, cover_u + grow * tu])

    # ------------------------------------------------------------ helpers
    def _circle(self, s, w):
        v = w - s
        d = np.linalg.norm(v, axis=-1)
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
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        fallback = np.cross(u, np.array([1.0, 0.0, 0.0]))
        n = np.where(norm > 1e-6, n / np.maximum(norm, 1e-12), fallback / np.maximum(
            np.linalg.norm(fallback, axis=-1, keepdims=True), 1e-12))
        return n, np.cross(n, u)

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, doc: dict) -> ArmModel:
        unknown = set(doc) - set(cls.__dataclass_fields__)
        if unknown:
            raise InputError(f"unknown arm model keys {sorted(unknown)}")
        return cls(**doc)
