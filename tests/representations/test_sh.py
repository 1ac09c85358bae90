"""The spherical-harmonics colour (`representations.sh`): its basis against the real spherical harmonics
built from SciPy's complex ones (an independent source of the constants and signs), and the hand-written
contraction against einsum."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import special

from representations.sh import SH_C0, SH_C1, num_sh_bases, sh_basis, sh_to_rgb


def _real_sh_from_scipy(directions: np.ndarray, degree: int) -> np.ndarray:
    """(N, (degree + 1)^2) real spherical harmonics in the 3DGS / gsplat order and sign convention: for each
    l, m = -l .. l, sqrt(2) Im Y_l^|m| (m < 0), Y_l^0, sqrt(2) Re Y_l^m (m > 0), with SciPy's Y_l^m (which
    carries the Condon-Shortley phase)."""
    x, y, z = (directions / np.linalg.norm(directions, axis=1, keepdims=True)).T
    polar, azimuth = np.arccos(np.clip(z, -1, 1)), np.arctan2(y, x)
    columns = []
    for band in range(degree + 1):
        for m in range(-band, band + 1):
            value = special.sph_harm_y(band, abs(m), polar, azimuth)
            columns.append(np.sqrt(2) * value.imag if m < 0 else value.real if m == 0 else np.sqrt(2) * value.real)
    return np.stack(columns, axis=1)


def test_the_basis_is_the_real_spherical_harmonics_of_3dgs():
    directions = np.random.default_rng(0).normal(size=(200, 3))
    for degree in range(4):
        ours = sh_basis(torch.as_tensor(directions / np.linalg.norm(directions, axis=1, keepdims=True)), degree)
        np.testing.assert_allclose(ours.numpy(), _real_sh_from_scipy(directions, degree), rtol=1e-10, atol=1e-12)
    assert SH_C0 == pytest.approx(1 / (2 * math.sqrt(math.pi)), abs=1e-15)  # Y_0^0
    assert SH_C1 == pytest.approx(math.sqrt(3 / (4 * math.pi)), abs=1e-15)


def _einsum_colour(coefficients: torch.Tensor, directions: torch.Tensor, degree: int) -> torch.Tensor:
    k = num_sh_bases(degree)
    return torch.clamp_min(torch.einsum("nk,nkc->nc", sh_basis(directions, degree), coefficients[:, :k]) + 0.5, 0.0)


def test_colour_and_gradients_equal_the_einsum_formula():
    generator = torch.Generator().manual_seed(0)
    for degree in range(4):
        coefficients = torch.randn(50, 16, 3, generator=generator, dtype=torch.float64, requires_grad=True)
        directions = torch.randn(50, 3, generator=generator, dtype=torch.float64, requires_grad=True)
        weights = torch.randn(50, 3, generator=generator, dtype=torch.float64)
        ours = sh_to_rgb(coefficients, directions, degree)
        grads = torch.autograd.grad((ours * weights).sum(), (coefficients, directions), materialize_grads=True)
        reference = _einsum_colour(coefficients, directions, degree)
        expected = torch.autograd.grad((reference * weights).sum(), (coefficients, directions), materialize_grads=True)
        torch.testing.assert_close(ours, reference, rtol=1e-12, atol=1e-12)
        for got, want in zip(grads, expected):
            torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def test_gradcheck_float64():
    generator = torch.Generator().manual_seed(1)
    coefficients = torch.randn(6, 16, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    directions = torch.randn(6, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    # shift the colours away from the clamp at 0, where the function has a kink
    assert torch.autograd.gradcheck(lambda c, d: sh_to_rgb(c + 1.0, d, 3), (coefficients, directions))


def test_only_the_needed_gradient_is_formed():
    coefficients = torch.randn(4, 16, 3, requires_grad=True)
    directions = torch.randn(4, 3)
    sh_to_rgb(coefficients, directions, 3).sum().backward()
    assert coefficients.grad is not None and torch.isfinite(coefficients.grad).all()


def test_the_rotated_coefficients_give_the_colour_along_the_rotated_direction():
    from scipy.spatial.transform import Rotation

    from representations.sh import sh_rotation

    rotation = torch.from_numpy(Rotation.from_euler("zyx", [30.0, -70.0, 140.0], degrees=True).as_matrix())
    generator = torch.Generator().manual_seed(3)
    coefficients = torch.randn(50, 16, 3, generator=generator, dtype=torch.float64)
    directions = torch.randn(50, 3, generator=generator, dtype=torch.float64)
    for degree in range(4):
        k = num_sh_bases(degree)
        matrix = sh_rotation(rotation, degree)
        assert matrix.shape == (k, k)
        turned = torch.einsum("jk,nkc->njc", matrix, coefficients[:, :k])
        # the turned expansion seen along d is the original seen along R d
        torch.testing.assert_close(sh_to_rgb(turned, directions, degree),
                                   sh_to_rgb(coefficients[:, :k], directions @ rotation.T, degree))
