"""Normalised Gaussian radial basis functions over the phase ``z`` in [0, 1].

For centres ``c_i`` (i = 1..N) and width ``h`` (a variance in phase units squared)::

    b_i(z)   = exp(-(z - c_i)^2 / (2 h))
    phi_i(z) = b_i(z) / sum_j b_j(z)

The normalised functions sum to one at every phase, so a weight vector is a smooth
interpolation of its entries and ``|phi(z)^T dw| <= max_i |dw_i|`` for any change ``dw``.
Analytic first and second derivatives with respect to ``z`` are provided.

The defaults follow movement_primitives (centres evenly spaced on [0, 1] and
``h = -1 / (8 N^2 ln 0.7)``), so both libraries can be compared on the same basis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from . import checks
from .errors import InputError

UNDERFLOW = 200.0  # largest exponent 0.5 d^2 / h of the nearest RBF at a phase in [0, 1]


def default_width(n_basis: int, overlap: float = 0.7) -> float:
    """Width ``h = -1 / (8 N^2 ln(overlap))`` (movement_primitives' convention)."""
    return -1.0 / (8.0 * n_basis**2 * np.log(overlap))


@dataclass(frozen=True)
class RBFBasis:
    """N normalised Gaussian RBFs on the phase; see the module docstring for the maths."""

    centers: np.ndarray
    width: float

    def __post_init__(self):
        """Centres: at least 2 finite increasing phases; width: positive and wide enough
        that at every phase in [0, 1] the nearest RBF is at least ``exp(-UNDERFLOW)``
        (so the normalising sum and its cube stay far from underflow), at most 1e6."""
        c = np.asarray(self.centers, dtype=float)
        if c.ndim != 1 or len(c) < 2 or not np.all(np.isfinite(c)) or np.any(np.diff(c) <= 0):
            raise InputError(f"basis centres must be at least 2 finite, increasing phases, got {self.centers!r}")
        if not isinstance(self.centers, np.ndarray) or self.centers.dtype != np.float64:
            c.setflags(write=False)
            object.__setattr__(self, "centers", c)
        h = checks.number(self.width, "width", low=0.0, low_open=True, high=1e6, owner="basis")
        probes = np.concatenate(([0.0, 1.0], 0.5 * (c[1:] + c[:-1])))
        far = float(np.max(np.min(np.abs(probes[:, None] - c[None, :]), axis=1)))
        if 0.5 * far * far / h > UNDERFLOW * (1 + 1e-9):  # (1 + 1e-9): the bound itself, rounded, is fine
            raise InputError(f"basis width {h:g} is too narrow for its centres: at phase distance {far:.3g} "
                             f"from the nearest centre every RBF underflows (need width >= "
                             f"{0.5 * far * far / UNDERFLOW:.3g})")
        object.__setattr__(self, "width", h)

    @classmethod
    def uniform(cls, n_basis: int, width: float | None = None) -> RBFBasis:
        """Centres evenly spaced on [0, 1]; width from :func:`default_width` unless given."""
        if int(n_basis) != n_basis or n_basis < 2:
            raise InputError(f"n_basis must be an integer >= 2, got {n_basis!r}")
        n_basis = int(n_basis)
        h = default_width(n_basis) if width is None else float(width)
        if not np.isfinite(h) or h <= 0:
            raise InputError(f"basis width must be a positive number, got {width!r}")
        centers = np.linspace(0.0, 1.0, n_basis)
        centers.setflags(write=False)
        return cls(centers, h)

    @property
    def n_basis(self) -> int:
        return len(self.centers)

    def __call__(self, z, derivative: int = 0) -> np.ndarray:
        """Basis values (or their ``derivative``-th phase derivative) at phases ``z``.

        Returns an array of shape ``(len(z), N)``; a scalar ``z`` gives shape ``(N,)``.
        """
        if derivative not in (0, 1, 2):
            raise InputError(f"basis derivative must be 0, 1 or 2, got {derivative!r}")
        z_arr = np.asarray(z, dtype=float)
        scalar = z_arr.ndim == 0
        z1 = np.ascontiguousarray(z_arr.reshape(-1))
        out = np.empty((len(z1), len(self.centers)))
        _rbf_kernel(z1, self.centers, float(self.width), int(derivative), out)
        return out[0] if scalar else out

    def with_derivatives(self, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Basis values and their first and second phase derivatives at phases ``z``,
        each (len(z), N), from one pass."""
        z1 = np.ascontiguousarray(np.asarray(z, dtype=float).reshape(-1))
        out = np.empty((3, len(z1), len(self.centers)))
        _rbf_all(z1, self.centers, float(self.width), out)
        return out[0], out[1], out[2]

    def joint_state(self, weight_matrix: np.ndarray, z: float, out: np.ndarray | None = None) -> np.ndarray:
        """``q``, ``q'``, ``q''`` (rows of a (3, D) array) of the weights (D, N) at one
        phase ``z``, in one compiled call (a control loop's per-cycle evaluation)."""
        wm = np.ascontiguousarray(weight_matrix, dtype=float)
        out = np.empty((3, wm.shape[0])) if out is None else out
        joint_state_at(wm, self.centers, float(self.width), float(z), out)
        return out

    def derivative_bound(self, order: int) -> np.ndarray:
        """``B_n >= max_z |phi_n^(order)(z)|`` over [0, 1], per basis function (N,).

        Orders 0-2 are sampled from the analytic derivatives, order 3 by central
        differences of the second (step 1e-5, error ~1e-9 relative), order 4 by its
        second differences (step 1e-4, error ~1e-7 relative), on 4001 phases;
        the grid maximum is grown by 2 % for what falls between samples (these are
        smooth functions whose peaks are a few hundredths of a phase wide). With
        ``sum_n phi_n^(k) = 0`` for k >= 1, ``|q^(k)(z)| <= sum_n B_n |w_n - c|`` for any
        constant ``c``: a bound on a joint's derivative between any samples.
        """
        if order not in (0, 1, 2, 3, 4):
            raise InputError(f"derivative bound order must be 0-4, got {order!r}")
        key = (id(self.centers), self.width, order)
        cached = _BOUNDS.get(key)
        if cached is not None and cached[0] is not self.centers:
            cached = None  # another basis whose centres reuse a freed id
        cached = cached[1] if cached is not None else None
        if cached is None:
            z = np.linspace(0.0, 1.0, 4001)
            if order < 3:
                values = self(z, order)
            elif order == 3:
                step = 1e-5
                values = (self(z + step, 2) - self(z - step, 2)) / (2.0 * step)
            else:
                step = 1e-4
                values = (self(z + step, 2) - 2.0 * self(z, 2) + self(z - step, 2)) / step**2
            cached = 1.02 * np.abs(values).max(axis=0)
            cached.setflags(write=False)
            _BOUNDS[key] = (self.centers, cached)  # holding the centres keeps their id unique
        return cached

    def reference(self, z, derivative: int = 0) -> np.ndarray:
        """The same values computed with plain numpy (the test reference of the kernel)."""
        z2 = np.atleast_1d(np.asarray(z, dtype=float))[:, None]
        d = z2 - self.centers[None, :]
        h = self.width
        b = np.exp(-0.5 * d * d / h)
        s = b.sum(axis=1, keepdims=True)
        if derivative == 0:
            return b / s
        b1 = -d / h * b
        s1 = b1.sum(axis=1, keepdims=True)
        if derivative == 1:
            return b1 / s - b * s1 / (s * s)
        b2 = (d * d / (h * h) - 1.0 / h) * b
        s2 = b2.sum(axis=1, keepdims=True)
        return b2 / s - (2.0 * b1 * s1 + b * s2) / (s * s) + 2.0 * b * s1 * s1 / (s * s * s)


_BOUNDS: dict = {}  # derivative bounds per (centres, width, order), see RBFBasis.derivative_bound


@numba.njit(cache=True, nogil=True)
def _rbf_kernel(z, centers, h, derivative, out):  # pragma: no cover - compiled
    """Normalised RBFs and their phase derivatives (quotient rule), row by row."""
    n = centers.shape[0]
    b = np.empty(n)
    b1 = np.empty(n)
    b2 = np.empty(n)
    for t in range(z.shape[0]):
        s = s1 = s2 = 0.0
        for i in range(n):
            d = z[t] - centers[i]
            bi = np.exp(-0.5 * d * d / h)
            b[i] = bi
            s += bi
            if derivative >= 1:
                b1[i] = -d / h * bi
                s1 += b1[i]
            if derivative == 2:
                b2[i] = (d * d / (h * h) - 1.0 / h) * bi
                s2 += b2[i]
        for i in range(n):
            if derivative == 0:
                out[t, i] = b[i] / s
            elif derivative == 1:
                out[t, i] = b1[i] / s - b[i] * s1 / (s * s)
            else:
                out[t, i] = (b2[i] / s - (2.0 * b1[i] * s1 + b[i] * s2) / (s * s)
                             + 2.0 * b[i] * s1 * s1 / (s * s * s))


@numba.njit(cache=True, nogil=True)
def _rbf_all(z, centers, h, out):  # pragma: no cover - compiled
    """``out[k]`` = the k-th phase derivative of the normalised RBFs (k = 0, 1, 2)."""
    n = centers.shape[0]
    b = np.empty(n)
    b1 = np.empty(n)
    b2 = np.empty(n)
    for t in range(z.shape[0]):
        s = s1 = s2 = 0.0
        for i in range(n):
            d = z[t] - centers[i]
            bi = np.exp(-0.5 * d * d / h)
            b[i] = bi
            b1[i] = -d / h * bi
            b2[i] = (d * d / (h * h) - 1.0 / h) * bi
            s += bi
            s1 += b1[i]
            s2 += b2[i]
        for i in range(n):
            out[0, t, i] = b[i] / s
            out[1, t, i] = b1[i] / s - b[i] * s1 / (s * s)
            out[2, t, i] = b2[i] / s - (2.0 * b1[i] * s1 + b[i] * s2) / (s * s) + 2.0 * b[i] * s1 * s1 / (s * s * s)


@numba.njit(cache=True, nogil=True)
def joint_state_at(wm, centers, h, z, out):  # pragma: no cover - compiled
    """``out[k] = wm @ phi^(k)(z)`` for k = 0, 1, 2 at one phase."""
    basis = np.empty((3, 1, centers.shape[0]))
    _rbf_all(np.array([z]), centers, h, basis)
    for k in range(3):
        for i in range(wm.shape[0]):
            acc = 0.0
            for n in range(wm.shape[1]):
                acc += wm[i, n] * basis[k, 0, n]
            out[k, i] = acc


@numba.njit(cache=True, nogil=True)
def positions_at(wm, centers, h, z, out):  # pragma: no cover - compiled
    """``out[t] = wm @ phi(z[t])``: joint positions (rad) of the weights (D, N) at the
    phases ``z`` (T,), in loops (no BLAS call and no validation: a control cycle's
    evaluation of a few phases of its plan)."""
    phi = np.empty((z.shape[0], centers.shape[0]))
    _rbf_kernel(z, centers, h, 0, phi)
    for t in range(z.shape[0]):
        for i in range(wm.shape[0]):
            acc = 0.0
            for n in range(wm.shape[1]):
                acc += wm[i, n] * phi[t, n]
            out[t, i] = acc


@numba.njit(cache=True, nogil=True)
def row_outer(phi, out):  # pragma: no cover - compiled
    """``out[t, n * N + m] = phi[t, n] * phi[t, m]`` (row-wise outer products)."""
    n = phi.shape[1]
    for t in range(phi.shape[0]):
        for i in range(n):
            for j in range(n):
                out[t, i * n + j] = phi[t, i] * phi[t, j]
