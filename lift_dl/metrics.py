"""Image quality metrics on images in [0, data_range]: PSNR and SSIM, per image.

SSIM is kornia's (Gaussian window 11, sigma 1.5, valid region only), which matches
``skimage.metrics.structural_similarity(gaussian_weights=True, sigma=1.5,
use_sample_covariance=False)``.
"""
from __future__ import annotations

import math

import torch
from kornia.metrics import ssim as _kornia_ssim

SSIM_WINDOW = 11


def _check_pair(pred: torch.Tensor, target: torch.Tensor, data_range: float, min_size: int = 1):
    if not (isinstance(pred, torch.Tensor) and isinstance(target, torch.Tensor)):
        raise ValueError("pred and target must be tensors")
    if pred.shape != target.shape or pred.dim() < 2:
        raise ValueError(f"pred and target must be images (..., H, W) of one shape, "
                         f"got {tuple(pred.shape)} and {tuple(target.shape)}")
    if min(pred.shape[-2:]) < min_size:
        raise ValueError(f"images must be at least {min_size} x {min_size}, got {tuple(pred.shape[-2:])}")
    if not (math.isfinite(data_range) and data_range > 0):
        raise ValueError(f"data_range must be positive and finite, got {data_range}")
    for name, t in (("pred", pred), ("target", target)):
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"{name} contains NaN or Inf")


def psnr(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """Peak signal-to-noise ratio in dB per image: (..., H, W) -> (...); inf for an exact match."""
    _check_pair(pred, target, data_range)
    mse = (pred.double() - target.double()).pow(2).mean(dim=(-2, -1))
    return 10.0 * torch.log10(data_range ** 2 / mse)


def ssim(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """Structural similarity per image: (..., H, W) -> (...), images at least 11 x 11."""
    _check_pair(pred, target, data_range, SSIM_WINDOW)
    lead, hw = pred.shape[:-2], pred.shape[-2:]
    a = (pred.double() / data_range).reshape(-1, 1, *hw)
    b = (target.double() / data_range).reshape(-1, 1, *hw)
    smap = _kornia_ssim(a, b, SSIM_WINDOW, max_val=1.0, padding="valid")
    return smap.mean(dim=(-3, -2, -1)).reshape(lead)
