"""The spherical-harmonics colour (`representations.sh`): the hand-written contraction against einsum."""

from __future__ import annotations

import torch

from representations.sh import num_sh_bases, sh_basis, sh_to_rgb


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
