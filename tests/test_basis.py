import numpy as np
import pytest

from armadapt.basis import RBFBasis, default_width
from armadapt.errors import InputError


def test_partition_of_unity_and_movement_primitives_width():
    basis = RBFBasis.uniform(7)
    z = np.linspace(0, 1, 301)
    assert np.allclose(basis(z).sum(axis=1), 1.0)
    assert np.allclose(basis(z, 1).sum(axis=1), 0.0, atol=1e-9)
    assert basis.width == pytest.approx(-1.0 / (8 * 49 * np.log(0.7)))
    assert np.allclose(basis.centers, np.linspace(0, 1, 7))
    assert default_width(10) == pytest.approx(-1.0 / (800 * np.log(0.7)))


@pytest.mark.parametrize("derivative", [1, 2])
def test_derivatives_match_central_differences(derivative):
    basis = RBFBasis.uniform(9)
    z = np.linspace(0.0, 1.0, 57)
    h = 1e-5
    fd = (basis(z + h, derivative - 1) - basis(z - h, derivative - 1)) / (2 * h)
    exact = basis(z, derivative)
    assert np.abs(fd - exact).max() < 1e-6 * max(1.0, np.abs(exact).max())


def test_scalar_phase_and_bad_options():
    basis = RBFBasis.uniform(5)
    assert basis(0.3).shape == (5,)
    with pytest.raises(InputError):
        basis(0.3, 3)
    assert np.allclose(basis(0.3), basis.reference(0.3)[0])
    with pytest.raises(InputError):
        RBFBasis.uniform(1)
    with pytest.raises(InputError):
        RBFBasis.uniform(5, width=-1.0)


@pytest.mark.parametrize("derivative", [0, 1, 2])
def test_compiled_kernel_matches_numpy_reference(derivative):
    basis = RBFBasis.uniform(7)
    z = np.concatenate([np.linspace(-0.1, 1.1, 97), [0.0, 1.0, 0.5]])
    assert np.allclose(basis(z, derivative), basis.reference(z, derivative), rtol=1e-13, atol=1e-12)


def test_row_outer_products():
    from armadapt.basis import row_outer

    phi = np.random.default_rng(0).random((5, 4))
    out = np.empty((5, 16))
    row_outer(phi, out)
    assert np.array_equal(out.reshape(5, 4, 4), phi[:, :, None] * phi[:, None, :])


def test_compiled_positions_match_the_numpy_reference():
    """The control cycle's positions of a plan at a few phases, ``wm @ phi(z)`` in loops,
    against the reference basis and a BLAS product."""
    from armadapt.basis import positions_at

    rng = np.random.default_rng(4)
    basis = RBFBasis.uniform(9)
    wm = rng.normal(size=(7, 9))
    z = np.concatenate([rng.random(13), [0.0, 1.0]])
    out = np.empty((len(z), 7))
    positions_at(wm, basis.centers, float(basis.width), z, out)
    assert np.allclose(out, basis.reference(z, 0) @ wm.T, rtol=1e-13, atol=1e-12)
