"""SSIM and PSNR (`openhype.stages.image_metrics`): the separable window against the 2-D window of 3DGS."""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

from openhype.stages.image_metrics import psnr, ssim


def _ssim_2d(prediction: torch.Tensor, target: torch.Tensor, size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """3DGS's SSIM: one 11x11 Gaussian window, zero padding."""
    coordinates = torch.arange(size, dtype=prediction.dtype) - (size - 1) / 2
    taps = torch.exp(-coordinates**2 / (2 * sigma**2))
    taps = taps / taps.sum()
    window = (taps[:, None] * taps[None, :]).expand(3, 1, size, size)
    x, y = prediction.permute(2, 0, 1)[None], target.permute(2, 0, 1)[None]

    def blur(image):
        return F.conv2d(image, window, padding=size // 2, groups=3)

    mx, my = blur(x), blur(y)
    vx, vy, cxy = blur(x * x) - mx**2, blur(y * y) - my**2, blur(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return (((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))).mean()


def test_ssim_and_its_gradient_equal_the_2d_window():
    generator = torch.Generator().manual_seed(0)
    for height, width in ((36, 48), (7, 9)):  # the second is smaller than the window
        prediction = torch.rand(height, width, 3, generator=generator, dtype=torch.float64, requires_grad=True)
        target = torch.rand(height, width, 3, generator=generator, dtype=torch.float64)
        size = min(11, height, width)
        ours, reference = ssim(prediction, target), _ssim_2d(prediction, target, size)
        torch.testing.assert_close(ours, reference, rtol=1e-12, atol=1e-12)
        grad, = torch.autograd.grad(ours, prediction)
        expected, = torch.autograd.grad(reference, prediction)
        torch.testing.assert_close(grad, expected, rtol=1e-9, atol=1e-12)


def test_identical_images_score_one_and_psnr_is_finite():
    image = torch.rand(20, 30, 3)
    assert math.isclose(float(ssim(image, image)), 1.0, abs_tol=1e-5)
    assert psnr(image, image) == 120.0  # the mse floor of 1e-12 keeps it finite
