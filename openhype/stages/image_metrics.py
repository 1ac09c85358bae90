"""Image-space losses and metrics.  Images are (H, W, 3) float tensors in [0, 1]."""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F


def _gaussian_window(size: int, sigma: float, dtype: torch.dtype) -> torch.Tensor:
    """(size,) normalised 1-D Gaussian taps (the 2-D window is their outer product)."""
    coordinates = torch.arange(size, dtype=dtype) - (size - 1) / 2
    kernel = torch.exp(-coordinates.pow(2) / (2 * sigma**2))
    return kernel / kernel.sum()


def ssim(prediction: torch.Tensor, target: torch.Tensor, window: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """Mean structural similarity (Gaussian 11x11 window, sigma 1.5, as 3DGS).  (H, W, 3) -> scalar."""
    x = prediction.permute(2, 0, 1)[None]
    y = target.permute(2, 0, 1)[None]
    size = min(window, x.shape[-1], x.shape[-2])
    taps = _gaussian_window(size, sigma, x.dtype)
    rows, cols = taps.reshape(1, 1, size, 1).expand(3, 1, size, 1), taps.reshape(1, 1, 1, size).expand(3, 1, 1, size)
    padding = size // 2

    def blur(image: torch.Tensor) -> torch.Tensor:
        # the Gaussian window is separable: two 1-D passes (2 x 11 taps instead of 121), zero padding as one
        # 2-D pass with the same window
        vertical = F.conv2d(image, rows, padding=(padding, 0), groups=3)
        return F.conv2d(vertical, cols, padding=(0, padding), groups=3)

    mean_x, mean_y = blur(x), blur(y)
    var_x = blur(x * x) - mean_x.pow(2)
    var_y = blur(y * y) - mean_y.pow(2)
    covariance = blur(x * y) - mean_x * mean_y
    c1, c2 = 0.01**2, 0.03**2
    score = ((2 * mean_x * mean_y + c1) * (2 * covariance + c2)) / (
        (mean_x.pow(2) + mean_y.pow(2) + c1) * (var_x + var_y + c2))
    return score.mean()


def psnr(prediction: torch.Tensor, target: torch.Tensor) -> float:
    """Peak signal-to-noise ratio in dB for images in [0, 1]."""
    mse = float(F.mse_loss(prediction.clamp(0, 1), target))
    return 10 * math.log10(1.0 / max(mse, 1e-12))
