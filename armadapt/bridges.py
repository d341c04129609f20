"""ProMPs to and from movement_primitives (Fabisch, JOSS 2024), whose basis this one shares.

movement_primitives' ``ProMP(n_dims, n_weights_per_dim)`` has ``N`` normalised Gaussian
RBFs with centres evenly spaced on [0, 1] and width ``h = -1 / (8 N^2 ln 0.7)``
(:func:`armadapt.basis.default_width`), weights dimension-major (all of the first
joint's, then the next) in ``weight_mean`` (n,) and ``weight_cov`` (n, n), and time
normalised by its duration (``t / t_max``): exactly :class:`~armadapt.ProMP`'s phase,
basis and weight order. So the weight distribution carries over unchanged; what
movement_primitives does not hold (joint names, the duration in seconds, the
observation noise) comes from the caller. movement_primitives is an optional
dependency (``pip install "armadapt[interop]"``).
"""

from __future__ import annotations

import numpy as np

from .basis import RBFBasis, default_width
from .errors import InputError
from .promp import ProMP

WIDTH_TOLERANCE = 1e-12  # relative: a basis width this close to the convention's is the convention's


def _movement_primitives():
    try:
        from movement_primitives.promp import ProMP as MPProMP
    except ImportError:
        raise InputError("the movement_primitives bridge needs the 'movement-primitives' package "
                         "(pip install 'armadapt[interop]')") from None
    return MPProMP


def to_movement_primitives(promp: ProMP):
    """A ``movement_primitives.promp.ProMP`` with the same weight distribution; its time
    runs on [0, 1] as the phase does (pass ``t_max=promp.duration`` to its methods that
    take one, or phases as times). Refused if the basis is not movement_primitives'."""
    mp_promp_class = _movement_primitives()
    basis, n = promp.basis, promp.n_basis
    if not np.allclose(basis.centers, np.linspace(0.0, 1.0, n), rtol=0.0, atol=1e-12):
        raise InputError("movement_primitives needs basis centres evenly spaced on [0, 1]; this ProMP's are not")
    if abs(basis.width - default_width(n)) > WIDTH_TOLERANCE * default_width(n):
        raise InputError(f"movement_primitives fixes the basis width at {default_width(n):.6g} for {n} basis "
                         f"functions; this ProMP's is {basis.width:.6g}")
    out = mp_promp_class(promp.n_joints, n)
    return out.from_weight_distribution(np.array(promp.mu_w, dtype=float), np.array(promp.sigma_w, dtype=float))


def from_movement_primitives(mp_promp, joint_names, duration: float, noise=1e-6) -> ProMP:
    """A :class:`~armadapt.ProMP` from a movement_primitives ProMP: its weight mean and
    covariance, the robot's ``joint_names`` (one per dimension), the motion's
    ``duration`` (s) and the observation ``noise`` (rad^2, one or one per joint)."""
    names = tuple(str(j) for j in joint_names)
    n_dims, n = int(getattr(mp_promp, "n_dims", -1)), int(getattr(mp_promp, "n_weights_per_dim", -1))
    if n_dims != len(names):
        raise InputError(f"the movement_primitives ProMP has {n_dims} dimensions, not {len(names)} joints")
    if n < 2:
        raise InputError(f"the movement_primitives ProMP needs at least 2 weights per dimension, got {n}")
    mean = np.asarray(mp_promp.weight_mean, dtype=float)
    cov = np.asarray(mp_promp.weight_cov, dtype=float)
    if mean.shape != (n_dims * n,) or cov.shape != (n_dims * n, n_dims * n):
        raise InputError(f"the movement_primitives ProMP's weights must be ({n_dims * n},) and "
                         f"({n_dims * n}, {n_dims * n}), got {mean.shape} and {cov.shape}")
    if not np.allclose(np.asarray(mp_promp.centers, dtype=float), np.linspace(0.0, 1.0, n), atol=1e-12):
        raise InputError("the movement_primitives ProMP's centres are not evenly spaced on [0, 1]")
    if not (np.isfinite(duration) and duration > 0):
        raise InputError(f"duration must be a positive number of seconds, got {duration!r}")
    noise = np.broadcast_to(np.asarray(noise, dtype=float), (n_dims,)).copy()
    source = {"movement_primitives": "from_movement_primitives"}
    return ProMP(names, RBFBasis.uniform(n), mean, cov, noise, float(duration), None, source)
