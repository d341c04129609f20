"""Forward kinematics of a tree of 1-DoF joints, compiled with numba.

Pinocchio is the robot model; this module copies what a batched clearance query needs
(joint placements, axes, parents) into flat arrays once, so that a whole trajectory of
configurations is evaluated in one compiled call instead of one Python call (and a
few microseconds of binding overhead) per configuration and per frame. Every result is
tested against Pinocchio's ``forwardKinematics`` and ``computeJointJacobians``.

For joint ``i`` with parent ``p(i)``, placement ``(R_i, t_i)`` in its parent and joint
motion ``M_i(q)`` (a rotation about the unit axis ``a_i`` for revolute joints, a
translation along it for prismatic ones)::

    oM_i = oM_p(i) * (R_i, t_i) * M_i(q_i)

The world-frame velocity of a point ``x`` rigidly attached to joint ``j`` is
``sum_i J_i(x) qdot_i`` over the joints ``i`` supporting ``j``, with
``J_i(x) = a_i^w x (x - o_i)`` (revolute) or ``a_i^w`` (prismatic), where
``a_i^w = oR_i a_i`` and ``o_i`` is joint i's origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .errors import RobotError

REVOLUTE, PRISMATIC = 0, 1

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _joint_kind_axis(joint) -> tuple[int, np.ndarray]:
    name = joint.shortname()
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return REVOLUTE, np.array(_AXES[name[-1]])
    if name in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return PRISMATIC, np.array(_AXES[name[-1]])
    if name == "JointModelRevoluteUnaligned":
        return REVOLUTE, np.array(joint.extract().axis, dtype=float)
    if name == "JointModelPrismaticUnaligned":
        return PRISMATIC, np.array(joint.extract().axis, dtype=float)
    raise RobotError(f"joint type {name} is not supported (armadapt controls 1-DoF revolute or prismatic joints)")


@dataclass(frozen=True, eq=False)
class JointChain:
    """Flat arrays describing a Pinocchio model of 1-DoF joints (index 0 = universe)."""

    parent: np.ndarray  # (nj,) int64, -1 for the universe
    rot: np.ndarray  # (nj, 3, 3) joint placement rotation in the parent joint frame
    trans: np.ndarray  # (nj, 3) joint placement translation
    axis: np.ndarray  # (nj, 3) unit joint axis in the joint frame
    kind: np.ndarray  # (nj,) int64: REVOLUTE or PRISMATIC (universe: -1)
    q_index: np.ndarray  # (nj,) int64 index into q (universe: -1)
    nq: int

    @classmethod
    def from_model(cls, model) -> JointChain:
        nj = model.njoints
        parent = np.full(nj, -1, dtype=np.int64)
        rot = np.tile(np.eye(3), (nj, 1, 1))
        trans = np.zeros((nj, 3))
        axis = np.zeros((nj, 3))
        kind = np.full(nj, -1, dtype=np.int64)
        q_index = np.full(nj, -1, dtype=np.int64)
        for i in range(1, nj):
            joint = model.joints[i]
            if joint.nq != 1 or joint.nv != 1:
                raise RobotError(f"joint {model.names[i]!r} has nq={joint.nq}: armadapt needs 1-DoF joints")
            kind[i], axis[i] = _joint_kind_axis(joint)
            axis[i] /= np.linalg.norm(axis[i])
            parent[i] = model.parents[i]
            placement = model.jointPlacements[i]
            rot[i] = placement.rotation
            trans[i] = placement.translation
            q_index[i] = joint.idx_q
        return cls(parent, rot, trans, axis, kind, q_index, int(model.nq))

    @property
    def n_joints(self) -> int:
        return len(self.parent)

    def forward(self, q) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (K, nj, 3, 3) and origins (K, nj, 3) of every joint frame.

        ``q`` is (nq,) or (K, nq); a single configuration gives K = 1.
        """
        q2 = np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=float)))
        rots = np.empty((len(q2), self.n_joints, 3, 3))
        origins = np.empty((len(q2), self.n_joints, 3))
        fk_batch(q2, self.parent, self.rot, self.trans, self.axis, self.kind, self.q_index, rots, origins)
        return rots, origins

    def point_jacobian(self, rots, origins, k: int, joint: int, point) -> np.ndarray:
        """(3, nq) world Jacobian of ``point`` (world coordinates) fixed to ``joint``."""
        jac = np.zeros((3, self.nq))
        point_jacobian_into(rots[k], origins[k], self.parent, self.axis, self.kind, self.q_index, joint,
                            np.asarray(point, dtype=float), jac)
        return jac


@numba.njit(cache=True, nogil=True)
def fk_batch(q, parent, rot, trans, axis, kind, q_index, rots, origins):  # pragma: no cover - compiled
    """Fill ``rots`` (K, nj, 3, 3) and ``origins`` (K, nj, 3) for configurations ``q`` (K, nq)."""
    motion = np.empty((3, 3))
    local = np.empty((3, 3))
    for k in range(q.shape[0]):
        fk_one(q[k], parent, rot, trans, axis, kind, q_index, rots[k], origins[k], motion, local)


@numba.njit(cache=True, nogil=True, inline="always")
def fk_one(q, parent, rot, trans, axis, kind, q_index, rots, origins, motion, local):  # pragma: no cover - compiled
    """World rotations (nj, 3, 3) and origins (nj, 3) of every joint at one configuration
    (``motion`` and ``local`` are 3 x 3 scratch arrays)."""
    nj = parent.shape[0]
    for r in range(3):
        for c in range(3):
            rots[0, r, c] = 1.0 if r == c else 0.0
        origins[0, r] = 0.0
    for i in range(1, nj):
        par = parent[i]
        qi = q[q_index[i]]
        ax, ay, az = axis[i, 0], axis[i, 1], axis[i, 2]
        shift0, shift1, shift2 = 0.0, 0.0, 0.0
        if kind[i] == 0:
            s, cth = np.sin(qi), np.cos(qi)
            v = 1.0 - cth
            motion[0, 0] = cth + ax * ax * v
            motion[0, 1] = ax * ay * v - az * s
            motion[0, 2] = ax * az * v + ay * s
            motion[1, 0] = ay * ax * v + az * s
            motion[1, 1] = cth + ay * ay * v
            motion[1, 2] = ay * az * v - ax * s
            motion[2, 0] = az * ax * v - ay * s
            motion[2, 1] = az * ay * v + ax * s
            motion[2, 2] = cth + az * az * v
        else:
            for r in range(3):
                for c in range(3):
                    motion[r, c] = 1.0 if r == c else 0.0
            shift0, shift1, shift2 = ax * qi, ay * qi, az * qi
        # local = rot_i @ motion ; local translation = trans_i + rot_i @ shift
        for r in range(3):
            for c in range(3):
                local[r, c] = rot[i, r, 0] * motion[0, c] + rot[i, r, 1] * motion[1, c] + rot[i, r, 2] * motion[2, c]
        lt0 = trans[i, 0] + rot[i, 0, 0] * shift0 + rot[i, 0, 1] * shift1 + rot[i, 0, 2] * shift2
        lt1 = trans[i, 1] + rot[i, 1, 0] * shift0 + rot[i, 1, 1] * shift1 + rot[i, 1, 2] * shift2
        lt2 = trans[i, 2] + rot[i, 2, 0] * shift0 + rot[i, 2, 1] * shift1 + rot[i, 2, 2] * shift2
        for r in range(3):
            origins[i, r] = origins[par, r] + rots[par, r, 0] * lt0 + rots[par, r, 1] * lt1 + rots[par, r, 2] * lt2
        for r in range(3):
            for c in range(3):
                rots[i, r, c] = (rots[par, r, 0] * local[0, c] + rots[par, r, 1] * local[1, c]
                                 + rots[par, r, 2] * local[2, c])


@numba.njit(cache=True, nogil=True)
def point_jacobian_into(rot, origin, parent, axis, kind, q_index, joint, point, jac):  # pragma: no cover
    """Add the (3, nq) world Jacobian of ``point`` fixed to ``joint`` into ``jac``."""
    i = joint
    while i > 0:
        ax = rot[i, 0, 0] * axis[i, 0] + rot[i, 0, 1] * axis[i, 1] + rot[i, 0, 2] * axis[i, 2]
        ay = rot[i, 1, 0] * axis[i, 0] + rot[i, 1, 1] * axis[i, 1] + rot[i, 1, 2] * axis[i, 2]
        az = rot[i, 2, 0] * axis[i, 0] + rot[i, 2, 1] * axis[i, 1] + rot[i, 2, 2] * axis[i, 2]
        col = q_index[i]
        if kind[i] == 0:
            rx = point[0] - origin[i, 0]
            ry = point[1] - origin[i, 1]
            rz = point[2] - origin[i, 2]
            jac[0, col] += ay * rz - az * ry
            jac[1, col] += az * rx - ax * rz
            jac[2, col] += ax * ry - ay * rx
        else:
            jac[0, col] += ax
            jac[1, col] += ay
            jac[2, col] += az
        i = parent[i]
