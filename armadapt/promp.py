"""Probabilistic movement primitives (ProMPs) in joint space.

A ProMP over D joints with N basis functions per joint represents a trajectory by a
weight vector ``w`` of length D*N, stored joint-major (all N weights of the first
joint, then the next). At phase ``z`` in [0, 1] the joint positions are::

    q(z) = Psi(z)^T w + eps,     Psi(z) = blockdiag(phi(z), ..., phi(z))   (D blocks)

with ``phi`` the normalised RBF basis (:mod:`armadapt.basis`) and ``eps`` zero-mean
observation noise with per-joint variance ``noise``. Demonstrations give a Gaussian
over weights ``p(w) = N(mu_w, Sigma_w)``, so positions at ``z`` are Gaussian with::

    mean(z) = Psi(z)^T mu_w,      cov(z) = Psi(z)^T Sigma_w Psi(z)  (+ diag(noise))

The block structure is never expanded into dense (D*T)^2 matrices: every product is
taken block by block through reshaped arrays.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import numba
import numpy as np
from scipy import linalg
from scipy.linalg import lapack

from . import checks
from ._io import parse_json, read_text, write_text_atomic
from .basis import RBFBasis, row_outer
from .errors import InputError, PrompFileError

FORMAT_NAME = "armadapt.promp"
FORMAT_VERSION = 1


def _joint_vector(value, d: int, name: str) -> np.ndarray:
    """``value`` as a fresh (d,) float array of finite numbers, or a clear error."""
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be {d} finite numbers, got {value!r}") from None
    if arr.shape != (d,) or not checks.all_finite(arr):
        raise InputError(f"{name} must be {d} finite numbers, got {np.shape(value)}")
    return arr


@numba.njit(cache=True, nogil=True)
def _pass_through(mu, var, phi0, phi1, q, dq, with_velocity, d, n, out):  # pragma: no cover - compiled
    """:meth:`ProMP.pass_through` joint by joint into ``out`` (d n,): with ``a = phi(z)``,
    ``b = phi'(z)`` and ``V`` joint j's block of ``diag(Sigma_w)``, ``w_j = mu_j + V (a l0 +
    b l1)`` where ``[[a'Va, a'Vb], [a'Vb, b'Vb]] [l0, l1] = [q_j - a'mu_j, dq_j - b'mu_j]``
    (without ``dq``: ``l0 = (q_j - a'mu_j) / a'Va``, ``l1 = 0``). False where a system is
    singular."""
    for j in range(d):
        s = j * n
        gaa = gab = gbb = ea = eb = 0.0
        for i in range(n):
            v, a, b = var[s + i], phi0[i], phi1[i]
            gaa += v * a * a
            gab += v * a * b
            gbb += v * b * b
            ea += a * mu[s + i]
            eb += b * mu[s + i]
        r0, r1 = q[j] - ea, dq[j] - eb
        if with_velocity:
            det = gaa * gbb - gab * gab
            if not det > 1e-12 * gaa * gbb:
                return False
            l0, l1 = (gbb * r0 - gab * r1) / det, (gaa * r1 - gab * r0) / det
        else:
            if not gaa > 0.0:
                return False
            l0, l1 = r0 / gaa, 0.0
        for i in range(n):
            out[s + i] = mu[s + i] + var[s + i] * (phi0[i] * l0 + phi1[i] * l1)
    return True


def _cholesky(matrix: np.ndarray, what: str) -> np.ndarray:
    """Lower Cholesky factor, retrying with a growing diagonal jitter if needed."""
    scale = max(float(np.mean(np.abs(np.diag(matrix)))), 1e-300)
    jitter = 0.0
    for _ in range(8):
        try:
            return linalg.cholesky(matrix + jitter * np.eye(len(matrix)), lower=True)
        except linalg.LinAlgError:
            jitter = scale * 1e-12 if jitter == 0.0 else jitter * 100.0
    raise InputError(f"{what} is not positive definite")


def _phases(z, name: str = "phase") -> np.ndarray:
    z_arr = np.atleast_1d(np.asarray(z, dtype=float))
    if z_arr.ndim != 1:
        raise InputError(f"{name} must be a scalar or a 1-D array, got shape {z_arr.shape}")
    if not math.isfinite(float(np.sum(z_arr))):  # one reduction instead of isfinite + all
        raise InputError(f"{name} contains NaN or inf")
    return z_arr


@dataclass(frozen=True)
class FitReport:
    """How well a fitted ProMP explains its demonstrations.

    ``rmse`` is the per-joint reconstruction RMSE of the per-demo ridge fits (rad);
    ``inside_2sigma`` the fraction of all demo samples inside mean +- 2 sigma, per joint.
    """

    n_demos: int
    duration: float
    rmse: np.ndarray
    inside_2sigma: np.ndarray


MIN_DURATION = 1e-3  # s: a motion shorter than one 1 kHz control cycle is not a motion
MAX_WEIGHT = 1e4  # rad or m: the largest weight (a joint position) a ProMP may hold


@dataclass(frozen=True, eq=False)
class ProMP:
    """A Gaussian over basis weights; see the module docstring for the model.

    Build one with :meth:`fit` from demonstrations or :meth:`load` from a file.
    """

    joint_names: tuple[str, ...]
    basis: RBFBasis
    mu_w: np.ndarray
    sigma_w: np.ndarray
    noise: np.ndarray
    duration: float
    demo_weights: np.ndarray | None = None
    source: dict = field(default_factory=dict)
    _sigma_nddn: np.ndarray = field(init=False, repr=False, compare=False)  # Sigma_w rearranged, see __post_init__
    _sigma_nn_dd: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        d, n = len(self.joint_names), self.basis.n_basis
        mu = np.array(self.mu_w, dtype=float).reshape(-1)
        sigma = np.array(self.sigma_w, dtype=float)
        if sigma.ndim == 2 and sigma.shape[0] == sigma.shape[1]:
            sigma = 0.5 * (sigma + sigma.T)  # bit-identical when already symmetric
        noise = np.array(self.noise, dtype=float).reshape(-1)
        demo_w = np.array([] if self.demo_weights is None else self.demo_weights, dtype=float)
        if demo_w.size == 0:
            demo_w = np.zeros((0, d * n))
        if mu.shape != (d * n,) or sigma.shape != (d * n, d * n) or noise.shape != (d,):
            raise InputError(
                f"ProMP shapes do not match {d} joints x {n} basis functions: "
                f"mu_w {mu.shape}, sigma_w {sigma.shape}, noise {noise.shape}"
            )
        if demo_w.ndim != 2 or demo_w.shape[1] != d * n:
            raise InputError(f"demo_weights must have shape (n_demos, {d * n}), got {demo_w.shape}")
        for name, arr in (("mu_w", mu), ("sigma_w", sigma), ("noise", noise), ("demo_weights", demo_w)):
            if not np.all(np.isfinite(arr)):
                raise InputError(f"ProMP {name} has NaN or infinite entries")
        if np.any(noise < 0):
            raise InputError("ProMP noise has a negative variance")
        checks.number(self.duration, "duration (s)", low=MIN_DURATION, high=checks.TIME_MAX, owner="ProMP")
        for name, arr, most in (("mu_w", mu, MAX_WEIGHT), ("demo_weights", demo_w, MAX_WEIGHT),
                                ("sigma_w", sigma, MAX_WEIGHT**2), ("noise", noise, MAX_WEIGHT**2)):
            if arr.size and np.abs(arr).max() > most:
                raise InputError(f"ProMP {name} has an entry of {np.abs(arr).max():.3g}, more than the "
                                 f"{most:g} any joint position (rad or m) or its variance can be")
        names = list(self.joint_names)
        if not names or not all(isinstance(x, str) and x for x in names) or len(set(names)) != len(names):
            raise InputError(f"ProMP joint_names must be distinct non-empty strings, got {names!r}")
        for arr in (mu, sigma, noise, demo_w):
            arr.setflags(write=False)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "mu_w", mu)
        object.__setattr__(self, "sigma_w", sigma)
        object.__setattr__(self, "noise", noise)
        object.__setattr__(self, "demo_weights", demo_w)
        object.__setattr__(self, "duration", float(self.duration))
        # Sigma_w rearranged so that products with the block basis are single matmuls:
        # (N, D*D*N) for conditioning, (N*N, D*D) for cov(z) (see _cov_from_basis)
        s4 = sigma.reshape(d, n, d, n)
        object.__setattr__(self, "_sigma_nddn", np.ascontiguousarray(s4.transpose(1, 0, 2, 3)).reshape(n, -1))
        object.__setattr__(self, "_sigma_nn_dd", np.ascontiguousarray(s4.transpose(1, 3, 0, 2)).reshape(n * n, d * d))

    # ------------------------------------------------------------------ shapes
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    nq = n_joints

    @property
    def n_basis(self) -> int:
        return self.basis.n_basis

    @property
    def n_weights(self) -> int:
        return self.n_joints * self.n_basis

    def weight_matrix(self, w) -> np.ndarray:
        """Weights as a (D, N) matrix (joint-major); ``w`` may be (..., D*N)."""
        w = np.asarray(w, dtype=float)
        if w.shape[-1] != self.n_weights:
            raise InputError(f"weights must have length {self.n_weights}, got shape {w.shape}")
        return w.reshape(*w.shape[:-1], self.n_joints, self.n_basis)

    def kernel_weights(self, w) -> np.ndarray:
        """:meth:`weight_matrix` as a fresh writable C-ordered array, for compiled kernels.
        Numba compiles a read-only argument as another type, and plans are read-only once
        handed out (a deformation's weights, the taught motion): a kernel given a view of
        one compiled itself again in the middle of a replan (0.9 s in the worker, on the
        first run after an install, and the worker was reported late)."""
        return np.array(self.weight_matrix(w), order="C")

    # ------------------------------------------------------------ trajectories
    def trajectory(self, w, z, derivative: int = 0) -> np.ndarray:
        """Joint positions (or d^k q / dz^k) of weight vector(s) ``w`` at phases ``z``.

        ``w`` of shape (D*N,) gives (len(z), D); (M, D*N) gives (M, len(z), D).
        """
        phi = self.basis(_phases(z), derivative)
        return np.swapaxes(self.weight_matrix(w) @ phi.T, -1, -2)

    def mean(self, z) -> np.ndarray:
        """Mean joint positions ``Psi(z)^T mu_w``, shape (len(z), D)."""
        return self.trajectory(self.mu_w, z)

    def mean_velocity(self, z) -> np.ndarray:
        """Phase derivative of the mean, dq/dz (rad per unit phase), shape (len(z), D).

        Multiply by the phase rate dz/dt (1/s) to get joint velocities in rad/s.
        """
        return self.trajectory(self.mu_w, z, derivative=1)

    def mean_acceleration(self, z) -> np.ndarray:
        """Second phase derivative of the mean, d^2 q / dz^2, shape (len(z), D)."""
        return self.trajectory(self.mu_w, z, derivative=2)

    def cov(self, z, noise: bool = False) -> np.ndarray:
        """Covariance of joint positions at phases ``z``, shape (len(z), D, D).

        ``Psi(z)^T Sigma_w Psi(z)``, plus ``diag(noise)`` when ``noise`` is true.
        """
        return self._cov_from_basis(self.basis(_phases(z)), noise)

    def _cov_from_basis(self, phi: np.ndarray, noise: bool) -> np.ndarray:
        """``cov[t, d, e] = sum_{n, m} phi[t, n] phi[t, m] Sigma_w[(d, n), (e, m)]``: one
        (T, N*N) x (N*N, D*D) matmul of the basis outer products with rearranged Sigma_w."""
        t, d, n = len(phi), self.n_joints, self.n_basis
        outer = np.empty((t, n * n))
        row_outer(phi, outer)
        out = (outer @ self._sigma_nn_dd).reshape(t, d, d)
        if noise:
            out = out + np.diag(self.noise)
        return out

    def mean_cov(self, z, noise: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`mean` and :meth:`cov` together, sharing one basis evaluation."""
        phi = self.basis(_phases(z))
        return phi @ self.weight_matrix(self.mu_w).T, self._cov_from_basis(phi, noise)

    def std(self, z, noise: bool = False) -> np.ndarray:
        """Per-joint standard deviation at phases ``z``, shape (len(z), D)."""
        var = np.diagonal(self.cov(z, noise=noise), axis1=1, axis2=2)
        return np.sqrt(np.maximum(var, 0.0))

    # --------------------------------------------------------------- sampling
    def sample_weights(self, n: int, rng=None) -> np.ndarray:
        """``n`` weight vectors drawn from N(mu_w, Sigma_w), shape (n, D*N)."""
        rng = np.random.default_rng(rng)
        chol = _cholesky(self.sigma_w, "Sigma_w")
        return self.mu_w + rng.standard_normal((int(n), self.n_weights)) @ chol.T

    def sample(self, z, n: int = 1, rng=None) -> np.ndarray:
        """``n`` sampled trajectories at phases ``z``, shape (n, len(z), D)."""
        return self.trajectory(self.sample_weights(n, rng), z)

    # ------------------------------------------------------------- likelihood
    def log_likelihood(self, q, z) -> float:
        """log N(vec q ; Psi mu_w, Psi Sigma_w Psi^T + R) of a trajectory ``q`` (T, D).

        ``R = diag(noise)`` per sample. With ``Sigma_w = L L^T``, ``G = Psi^T R^-1 Psi``
        (block diagonal) and ``M = I + L^T G L``, Woodbury and the determinant lemma give::

            r^T C^-1 r = r^T R^-1 r - b^T M^-1 b,    b = L^T Psi^T R^-1 r
            log|C|     = log|R| + log|M|

        so the cost is O(T D N + (D N)^3), never a (D T)^2 matrix.
        """
        z = _phases(z)
        q = np.asarray(q, dtype=float)
        if q.shape != (len(z), self.n_joints):
            raise InputError(f"trajectory must have shape ({len(z)}, {self.n_joints}), got {q.shape}")
        if np.any(self.noise <= 0):
            raise InputError("log_likelihood needs a positive observation noise for every joint")
        phi = self.basis(z)  # (T, N)
        resid = q - self.mean(z)  # (T, D)
        inv_r = 1.0 / self.noise  # (D,)
        # Psi^T R^-1 r  (joint-major, length D*N)
        pr = (phi.T @ (resid * inv_r)).T.reshape(-1)
        chol = _cholesky(self.sigma_w, "Sigma_w")
        gram = phi.T @ phi  # (N, N), same for every joint
        g_block = linalg.block_diag(*[gram * inv_r[d] for d in range(self.n_joints)])
        m = np.eye(self.n_weights) + chol.T @ g_block @ chol
        m_chol = _cholesky(m, "I + L^T G L")
        b = chol.T @ pr
        y = linalg.solve_triangular(m_chol, b, lower=True)
        quad = float(np.sum(resid * resid * inv_r) - y @ y)
        logdet = len(z) * float(np.sum(np.log(self.noise))) + 2.0 * float(np.sum(np.log(np.diag(m_chol))))
        return -0.5 * (quad + logdet + len(z) * self.n_joints * math.log(2.0 * math.pi))

    # ------------------------------------------------------------ conditioning
    def condition(self, z, q, cov=None) -> ProMP:
        """New ProMP conditioned on via points: joint positions ``q`` at phases ``z``.

        ``z`` scalar with ``q`` (D,), or ``z`` (n,) with ``q`` (n, D). ``cov`` is the
        via-point covariance: None (pass exactly through ``q``), a (D, D) matrix for
        every via point, or (n, D, D). With ``H`` the stacked ``Psi(z_j)^T``::

            S     = H Sigma_w H^T + R
            mu'   = mu_w + Sigma_w H^T S^-1 (q - H mu_w)
            Sigma'= Sigma_w - Sigma_w H^T S^-1 H Sigma_w

        solved with a Cholesky factor of ``S``.
        """
        z = _phases(z)
        n_via, d, n = len(z), self.n_joints, self.n_basis
        q = np.asarray(q, dtype=float).reshape(n_via, -1) if np.ndim(q) else np.asarray(q)
        if q.shape != (n_via, d):
            raise InputError(f"via-point positions must have shape ({n_via}, {d}), got {np.shape(q)}")
        if not np.all(np.isfinite(q)):
            raise InputError("via-point positions contain NaN or inf")
        r = self._via_cov(cov, n_via)
        phi = self.basis(z)  # (n, N)
        hs = (phi @ self._sigma_nddn).reshape(n_via * d, d * n)  # H Sigma_w, rows (j, d)
        s = (hs.reshape(n_via * d * d, n) @ phi.T).reshape(n_via, d, d, n_via)
        s = s.transpose(0, 1, 3, 2).reshape(n_via * d, n_via * d) + r
        s = 0.5 * (s + s.T) + 1e-14 * np.trace(s) / len(s) * np.eye(len(s))
        innovation = (q - phi @ self.weight_matrix(self.mu_w).T).reshape(-1)
        chol, info = lapack.dpotrf(s, lower=1)
        if info != 0:
            raise InputError("via points are inconsistent: H Sigma_w H^T + cov is not positive definite")
        rhs = np.column_stack([hs, innovation])
        sol, _ = lapack.dpotrs(chol, rhs, lower=1)  # S^-1 [H Sigma_w, innovation]
        mu = self.mu_w + hs.T @ sol[:, -1]
        sigma = self.sigma_w - hs.T @ sol[:, :-1]
        sigma = 0.5 * (sigma + sigma.T)
        # exact conditioning leaves Sigma' singular along the constrained directions;
        # a tiny floor keeps it positive definite for sampling and Cholesky solves
        sigma.flat[:: d * n + 1] += 1e-10 * max(float(np.trace(self.sigma_w)) / (d * n), 1e-300)
        return ProMP(self.joint_names, self.basis, mu, sigma, self.noise, self.duration, self.demo_weights,
                     dict(self.source))

    def pass_through(self, z: float, q, dq=None) -> np.ndarray:
        """Weights closest to ``mu_w`` that pass through ``q`` (and ``dq``, d q / d z) at
        phase ``z``, closeness measured by ``diag(Sigma_w)^-1``.

        With ``E`` the rows of ``Psi(z)^T`` (and its phase derivative) and
        ``D^-1 = diag(Sigma_w)``: ``w = mu_w + D^-1 E^T (E D^-1 E^T)^-1 (e - E mu_w)``.
        Unlike :meth:`condition`, the diagonal metric keeps the change where the basis
        functions at ``z`` act (the full covariance of a dozen demos would spread it
        over the whole motion): this is how a motion is joined to where the last one
        ended.
        """
        d, n = self.n_joints, self.n_basis
        z = checks.number(z, "phase", owner="ProMP.pass_through")
        q = _joint_vector(q, d, "q")
        with_velocity = dq is not None
        dq = _joint_vector(dq, d, "dq") if with_velocity else np.zeros(d)
        phi0, phi1, _ = self.basis.with_derivatives([z])
        out = np.empty(d * n)
        # E D^-1 E^T is block-diagonal by joint (each row acts on one joint's weights), so
        # the solve is one 2x2 (or 1x1) system per joint, in one compiled call: a motion
        # change in the control cycle took 0.3 ms through dense matrices and LAPACK
        if not _pass_through(np.array(self.mu_w, dtype=float), np.array(np.diag(self.sigma_w), dtype=float),
                             phi0[0], phi1[0], q, dq, with_velocity, d, n, out):
            raise InputError(f"the basis at phase {z} cannot be conditioned on a position and velocity "
                             "(its value and derivative are parallel there)")
        return out

    def _via_cov(self, cov, n_via: int) -> np.ndarray:
        d = self.n_joints
        if cov is None:
            return np.zeros((n_via * d, n_via * d))
        c = np.asarray(cov, dtype=float)
        if c.shape == (d, d):
            c = np.broadcast_to(c, (n_via, d, d))
        if c.shape != (n_via, d, d) or not np.all(np.isfinite(c)):
            raise InputError(f"via-point covariance must be (D, D) or (n, D, D) finite, got {c.shape}")
        if np.any(np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, 1, 2))) < 0):
            raise InputError("via-point covariance must be positive semi-definite")
        return linalg.block_diag(*c)

    # ---------------------------------------------------------------- fitting
    @classmethod
    def fit(
        cls,
        demos: Sequence,
        n_basis: int = 7,
        ridge: float = 1e-6,
        width: float | None = None,
        cov_reg: float = 1e-6,
    ) -> ProMP:
        """Fit a ProMP to demonstrations (:class:`armadapt.Demo`), as in the paper.

        For demo ``n`` with phase ``z = (t - t_0) / (t_end - t_0)`` and basis matrix
        ``Phi_n`` (T_n x N), ridge regression gives the (N x D) weights::

            W_n = (Phi_n^T Phi_n + ridge I)^-1 Phi_n^T Q_n

        then the maximum-likelihood Gaussian ``mu_w = mean(w_n)``,
        ``Sigma_w = mean((w_n - mu_w)(w_n - mu_w)^T) + cov_reg * mean(diag) * I``
        (the floor keeps it positive definite with fewer demos than weights), and
        per-joint observation noise = mean squared ridge residual. ``duration`` is the
        mean demo duration in seconds.
        """
        demos = list(demos)
        if len(demos) < 2:
            raise InputError(f"fitting a ProMP needs at least 2 demonstrations, got {len(demos)}")
        n_basis = checks.integer(n_basis, "n_basis", low=2, high=1000, owner="ProMP.fit")
        ridge = checks.number(ridge, "ridge", low=0.0, high=1e6, owner="ProMP.fit")
        cov_reg = checks.number(cov_reg, "cov_reg", low=0.0, high=1e6, owner="ProMP.fit")
        names = tuple(demos[0].joint_names)
        for demo in demos[1:]:
            if tuple(demo.joint_names) != names:
                raise InputError(
                    f"demonstrations disagree on joints: {list(names)} vs {list(demo.joint_names)} ({demo.source})"
                )
        if not (np.isfinite(ridge) and ridge >= 0):
            raise InputError(f"ridge must be a non-negative number, got {ridge!r}")
        if not (np.isfinite(cov_reg) and cov_reg >= 0):
            raise InputError(f"cov_reg must be a non-negative number, got {cov_reg!r}")
        basis = RBFBasis.uniform(n_basis, width)
        rows, sq_err, n_samples = [], np.zeros(len(names)), 0
        for demo in demos:
            w_mat, resid = _ridge_weights(basis, demo, ridge)
            rows.append(w_mat.T.reshape(-1))
            sq_err += np.sum(resid * resid, axis=0)
            n_samples += len(resid)
        weights = np.array(rows)
        mu = weights.mean(axis=0)
        centred = weights - mu
        sigma = centred.T @ centred / len(weights)
        floor = cov_reg * max(float(np.mean(np.diag(sigma))), 1e-12)
        sigma = 0.5 * (sigma + sigma.T) + floor * np.eye(len(mu))
        noise = np.maximum(sq_err / n_samples, 1e-12)
        duration = float(np.mean([demo.t[-1] - demo.t[0] for demo in demos]))
        source = {
            "demos": [str(demo.source) for demo in demos],
            "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "armadapt_version": _version(),
            "ridge": float(ridge),
            "cov_reg": float(cov_reg),
        }
        return cls(names, basis, mu, sigma, noise, duration, weights, source)

    def fit_report(self, demos: Sequence) -> FitReport:
        """Reconstruction RMSE of the per-demo fits and the 2-sigma band coverage."""
        ridge = float(self.source.get("ridge", 1e-6))
        sq, inside, count = np.zeros(self.n_joints), np.zeros(self.n_joints), 0
        for demo in demos:
            _, resid = _ridge_weights(self.basis, demo, ridge)
            sq += np.sum(resid * resid, axis=0)
            z = demo.phase
            band = 2.0 * self.std(z, noise=True)
            inside += np.sum(np.abs(demo.q - self.mean(z)) <= band, axis=0)
            count += len(z)
        return FitReport(len(demos), self.duration, np.sqrt(sq / count), inside / count)

    # -------------------------------------------------------------------- I/O
    def to_dict(self) -> dict:
        """The JSON document of the ProMP file format (see docs/architecture.md)."""
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "joint_names": list(self.joint_names),
            "basis": {
                "type": "normalized_rbf",
                "n_basis": self.n_basis,
                "centers": self.basis.centers.tolist(),
                "width": float(self.basis.width),
            },
            "duration": self.duration,
            "mu_w": self.mu_w.tolist(),
            "sigma_w": self.sigma_w.tolist(),
            "noise": self.noise.tolist(),
            "demo_weights": np.asarray(self.demo_weights).tolist(),
            "source": self.source,
        }

    def dumps(self) -> str:
        """The ProMP file's JSON text; floats round-trip exactly."""
        return json.dumps(self.to_dict(), indent=1, allow_nan=False)

    def save(self, path) -> Path:
        """Write the ProMP file atomically (temp file + rename); floats round-trip exactly."""
        return write_text_atomic(path, self.dumps(), "ProMP file")

    @classmethod
    def load(cls, path) -> ProMP:
        """Read and validate a ProMP file; any problem is a :class:`PrompFileError`."""
        path = Path(path)
        doc = parse_json(read_text(path, PrompFileError, "ProMP"), path, PrompFileError)
        return cls.from_dict(doc, where=str(path))

    def to_movement_primitives(self):
        """This ProMP as a ``movement_primitives.promp.ProMP`` (same basis and weight
        distribution; see :mod:`armadapt.bridges`)."""
        from .bridges import to_movement_primitives

        return to_movement_primitives(self)

    @classmethod
    def from_movement_primitives(cls, mp_promp, joint_names, duration: float, noise=1e-6) -> ProMP:
        """A ProMP from a ``movement_primitives.promp.ProMP`` with the robot's joint names,
        the motion's duration (s) and observation noise (see :mod:`armadapt.bridges`)."""
        from .bridges import from_movement_primitives

        return from_movement_primitives(mp_promp, joint_names, duration, noise)

    @classmethod
    def from_dict(cls, doc, where: str = "ProMP") -> ProMP:
        """Validate a ProMP document (format, version, shapes, symmetry, definiteness)."""
        return _parse_promp(cls, doc, where)


def _ridge_weights(basis: RBFBasis, demo, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """Ridge weights (N, D) of one demo on its own phase, and its residuals (T, D)."""
    phi = basis(demo.phase)
    gram = phi.T @ phi + ridge * np.eye(basis.n_basis)
    w = linalg.cho_solve(linalg.cho_factor(gram, lower=True), phi.T @ demo.q)
    return w, demo.q - phi @ w


def _version() -> str:
    from . import __version__

    return __version__


def _parse_promp(cls, doc, where: str) -> ProMP:
    def fail(msg: str) -> NoReturn:
        raise PrompFileError(f"{where}: {msg}")

    if not isinstance(doc, dict):
        fail("the top level must be a JSON object")
    if doc.get("format") != FORMAT_NAME:
        fail(f"format must be {FORMAT_NAME!r}, got {doc.get('format')!r}")
    version = doc.get("version")
    if isinstance(version, bool) or version != FORMAT_VERSION:
        fail(f"unsupported version {doc.get('version')!r} (this armadapt reads version {FORMAT_VERSION})")
    for key in ("joint_names", "basis", "duration", "mu_w", "sigma_w", "noise"):
        if key not in doc:
            fail(f"missing field {key!r}")
    names = doc["joint_names"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        fail("joint_names must be a non-empty list of strings")
    if len(set(names)) != len(names):
        fail(f"joint_names has duplicates: {names}")
    basis_doc = doc["basis"]
    if not isinstance(basis_doc, dict):
        fail("basis must be an object")
    if basis_doc.get("type", "normalized_rbf") != "normalized_rbf":
        fail(f"basis.type must be \"normalized_rbf\" (the only basis armadapt evaluates), "
             f"got {basis_doc.get('type')!r}")
    centers = _float_array(basis_doc.get("centers"), "basis.centers", fail)
    width = _float_scalar(basis_doc.get("width"), "basis.width", fail)
    if centers.ndim != 1 or len(centers) < 2:
        fail(f"basis.centers must be a list of at least 2 numbers, got shape {centers.shape}")
    if basis_doc.get("n_basis", len(centers)) != len(centers):
        fail(f"basis.n_basis {basis_doc.get('n_basis')} does not match {len(centers)} centres")
    if width <= 0:
        fail(f"basis.width must be positive, got {width}")
    duration = _float_scalar(doc["duration"], "duration", fail)
    if duration <= 0:
        fail(f"duration must be positive, got {duration}")
    d, n = len(names), len(centers)
    mu = _float_array(doc["mu_w"], "mu_w", fail)
    sigma = _float_array(doc["sigma_w"], "sigma_w", fail)
    noise = _float_array(doc["noise"], "noise", fail)
    demo_w = _float_array(doc.get("demo_weights", []), "demo_weights", fail)
    if mu.shape != (d * n,):
        fail(f"mu_w must have {d * n} entries ({d} joints x {n} basis functions), got shape {mu.shape}")
    if sigma.shape != (d * n, d * n):
        fail(f"sigma_w must be {d * n} x {d * n}, got shape {sigma.shape}")
    if noise.shape != (d,):
        fail(f"noise must have {d} entries (one per joint), got shape {noise.shape}")
    if np.any(noise < 0):
        fail("noise has a negative variance")
    if demo_w.size and (demo_w.ndim != 2 or demo_w.shape[1] != d * n):
        fail(f"demo_weights must be a list of rows of {d * n} numbers, got shape {demo_w.shape}")
    if not np.allclose(sigma, sigma.T, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(sigma).max())):
        i, j = np.unravel_index(np.argmax(np.abs(sigma - sigma.T)), sigma.shape)
        fail(f"sigma_w is not symmetric (entry [{i}][{j}] = {sigma[i, j]} vs [{j}][{i}] = {sigma[j, i]})")
    try:
        linalg.cholesky(sigma, lower=True)
    except linalg.LinAlgError:
        fail(f"sigma_w is not positive definite (smallest eigenvalue {np.linalg.eigvalsh(sigma)[0]:.3g})")
    source = doc.get("source", {})
    if not isinstance(source, dict):
        fail("source must be an object")
    centers.setflags(write=False)
    try:
        basis = RBFBasis(centers, width)
        return cls(tuple(names), basis, mu, sigma, noise, duration, demo_w if demo_w.size else None, source)
    except InputError as exc:  # what the constructors check (ranges, the basis' width)
        fail(str(exc))


def _has_bool(value) -> bool:
    if isinstance(value, bool):
        return True
    return isinstance(value, list) and any(_has_bool(v) for v in value)


def _float_array(value, name: str, fail) -> np.ndarray:
    if _has_bool(value):
        fail(f"{name} must be numbers, not true/false")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        fail(f"{name} must be numbers (nested lists of equal length)")
    if not np.all(np.isfinite(arr)):
        fail(f"{name} contains NaN or infinity")
    return arr


def _float_scalar(value, name: str, fail) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        fail(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        fail(f"{name} must be finite, got {value!r}")
    return float(value)
