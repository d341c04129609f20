"""Rows of the deformation QP and the interface every constraint piece implements.

A plan is a weight vector ``w`` (joint-major, ``q(z) = Psi(z)^T w``). At an SQP iterate
``w`` each constraint piece emits rows ``lo <= A dw <= hi`` in the step ``dw``, linearised
at ``w`` (exact for the pieces that are linear in ``w``), and says by how much ``w``
violates it. The QP is assembled from a list of pieces (:class:`~armadapt.adapt.qp.StepQP`),
separately from solving it, the way pink and mink build theirs:

- ``evaluate(w, jacobian)``: the piece's state at ``w`` (what its rows and violation need;
  ``jacobian=False`` when only the violation is wanted, e.g. for a candidate step);
- ``rows(state, trust)``: its rows, given the per-weight trust region ``trust`` (rad):
  rows that no step inside the trust region can make active may be left out;
- ``state.violation``: >= 0, in the piece's own units (m, rad, rad/s);
- ``constraint(w)``: every row as a function ``g(w) >= 0`` with its gradient, for the
  SciPy reference (:mod:`armadapt.adapt.reference`).

Kinds: ``"equality"`` rows (lo = hi), ``"hard"`` rows, and ``"soft"`` rows (clearance)
that share one elastic slack when the linearised margin cannot be met in the trust
region.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

KINDS = ("equality", "hard", "soft")


@dataclass(frozen=True, eq=False)
class Rows:
    """``lo <= A dw <= hi`` (``hi`` may be inf), of one ``kind``."""

    A: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    kind: str = "hard"

    @classmethod
    def empty(cls, n: int, kind: str = "hard") -> Rows:
        return cls(np.zeros((0, n)), np.zeros(0), np.zeros(0), kind)

    def __len__(self) -> int:
        return len(self.lo)


@dataclass(frozen=True, eq=False)
class JointRows:
    """Rows that each touch one joint's weights: row ``r`` applies ``basis[r]`` (N,) to
    joint ``joints[r]``'s weights, ``lo_r <= basis[r] . dw_joint <= hi_r``.

    The joint limits, continuity and the goal are all of this form. Kept compact (R x N
    instead of R x nq N), the QP builds its matrix from them without a dense copy
    (:mod:`armadapt.adapt.qp`); :attr:`A` is the dense form, for everything else.
    """

    basis: np.ndarray  # (R, N)
    joints: np.ndarray  # (R,) int64
    n_joints: int
    lo: np.ndarray
    hi: np.ndarray
    kind: str = "hard"

    def __len__(self) -> int:
        return len(self.lo)

    @cached_property
    def A(self) -> np.ndarray:
        """The dense rows, (R, n_joints * N)."""
        return joint_rows(self.basis, self.joints, self.n_joints)

    @classmethod
    def blocks(cls, basis_rows: np.ndarray, n_joints: int, lo, hi, kind: str = "hard") -> JointRows:
        """Each of ``basis_rows`` (B, N) applied to every joint in turn: rows ``b n_joints + i``
        (as :func:`block_rows` stacked)."""
        basis = np.repeat(np.atleast_2d(basis_rows), n_joints, axis=0)
        joints = np.tile(np.arange(n_joints, dtype=np.int64), len(np.atleast_2d(basis_rows)))
        return cls(basis, joints, n_joints, np.asarray(lo, dtype=float), np.asarray(hi, dtype=float), kind)


AnyRows = Rows | JointRows  # what a constraint piece's ``rows`` returns


def joint_rows(basis_rows: np.ndarray, joints: np.ndarray, n_joints: int) -> np.ndarray:
    """Rows in ``w`` that apply ``basis_rows[r]`` (N,) to joint ``joints[r]``'s weights:
    ``(R, n_joints * N)``, zero elsewhere (weights are joint-major)."""
    count, n = basis_rows.shape
    out = np.zeros((count, n_joints, n))
    out[np.arange(count), joints] = basis_rows
    return out.reshape(count, n_joints * n)


def block_rows(basis_row: np.ndarray, n_joints: int) -> np.ndarray:
    """``(n_joints, n_joints * N)``: row i applies ``basis_row`` (N,) to joint i's weights
    (one row per joint, as :func:`joint_rows` with every joint once). Basis rows (B, N)
    give each one's rows in turn, ``(B n_joints, n_joints N)``: row ``b n_joints + i``."""
    rows = np.atleast_2d(basis_row)
    n_rows, n = rows.shape
    out = np.zeros((n_rows, n_joints, n_joints, n))
    index = np.arange(n_joints)
    out[:, index, index, :] = rows[:, None, :]
    return out.reshape(n_rows * n_joints, n_joints * n)


def trust_per_joint(trust: np.ndarray, n_joints: int) -> np.ndarray:
    """Largest weight step per joint (rad): normalised basis functions move a joint by at
    most its largest weight change, so this bounds ``|dq_i(z)|`` at every phase."""
    return np.asarray(trust).reshape(n_joints, -1).max(axis=1)
