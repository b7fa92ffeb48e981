"""Richardson-Lucy deconvolution with a calibrated system PSF (Supplementary Note 4).

The blur is a linear ("same") convolution by FFT with zero padding: no wrap-around
at the image edges. The PSF centre is pixel ``((h-1)//2, (w-1)//2)`` (the centre
of an odd PSF; for an even size the one just before the middle), as in
``scipy.signal.fftconvolve(..., mode="same")``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from ._checks import as_float_tensor, check_finite


def _check_psf(psf, image: torch.Tensor) -> torch.Tensor:
    psf = as_float_tensor(psf, "psf").to(dtype=image.dtype, device=image.device)
    if psf.dim() != 2:
        raise ValueError(f"psf must be a 2D array (h, w), got shape {tuple(psf.shape)}")
    h, w = psf.shape
    if not (1 <= h <= image.shape[-2] and 1 <= w <= image.shape[-1]):
        raise ValueError(f"psf of shape {(h, w)} must fit the image {tuple(image.shape[-2:])}")
    check_finite(psf, 2, "psf")
    if bool((psf < 0).any()):
        raise ValueError("psf must be nonnegative")
    total = psf.sum()
    if not float(total) > 0:
        raise ValueError("psf must have a positive sum")
    return psf / total


class PsfBlur:
    """'same' convolution of (..., N, M) images with a 2D PSF (normalised to sum 1)
    and its exact transpose (correlation), by zero-padded FFT."""

    def __init__(self, psf: torch.Tensor, shape: tuple[int, int]):
        (h, w), (n, m) = psf.shape, shape
        # >= n+h-1 (no wrap-around), of small prime factors: 324 instead of 512 for a
        # 180-pixel image and the authors' 142-pixel PSF, 2.5x fewer points
        from scipy.fft import next_fast_len  # here: scipy.fft takes 0.2 s to import, and only RL needs it
        self.size = (next_fast_len(n + h - 1, real=True), next_fast_len(m + w - 1, real=True))
        self.shape, self.offset = (n, m), ((h - 1) // 2, (w - 1) // 2)
        self.spectrum = torch.fft.rfft2(psf, s=self.size)

    def _filter(self, x: torch.Tensor, spectrum: torch.Tensor, row: int, col: int) -> torch.Tensor:
        full = torch.fft.irfft2(torch.fft.rfft2(x, s=self.size) * spectrum, s=self.size)
        return full[..., row:row + self.shape[0], col:col + self.shape[1]]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return self._filter(x, self.spectrum, *self.offset)

    def transpose(self, x: torch.Tensor) -> torch.Tensor:
        (r, c), (n, m) = self.offset, self.shape
        padded = F.pad(x, (c, self.size[1] - m - c, r, self.size[0] - n - r))
        return self._filter(padded, self.spectrum.conj(), 0, 0)


def blur(image: torch.Tensor, psf) -> torch.Tensor:
    """Convolve images with a PSF (normalised to sum 1), 'same' size, zero boundary.

    Shape: image (..., N, M), psf (h, w) with h <= N, w <= M -> (..., N, M).
    """
    image = as_float_tensor(image, "image")
    if image.dim() < 2:
        raise ValueError(f"image must have at least 2 dims (..., N, M), got shape {tuple(image.shape)}")
    return PsfBlur(_check_psf(psf, image), tuple(image.shape[-2:]))(image)


def richardson_lucy(image: torch.Tensor, psf, n_iter: int = 10, eps: float = 1e-6) -> torch.Tensor:
    """Richardson-Lucy deconvolution, batched over leading dims.

    Starts from the image (negative values clipped to 0, as for background-subtracted
    reconstructions) and multiplies by the back-projected ratio ``image / (psf * u)``,
    normalised by ``psf^T 1`` so the edges are not darkened. Divisions are floored at
    ``eps`` times the frame's peak: zeros in the image or the PSF give no NaN, an
    all-zero frame stays zero.

    Args:
        image: blurred images (..., N, M).
        psf: 2D PSF (h, w), any odd or even size up to the image's; normalised to sum 1.
        n_iter: iterations (the authors use 10).
        eps: relative floor of the denominators.

    Returns:
        Nonnegative deconvolved images (..., N, M), dtype of ``image``.
    """
    image = as_float_tensor(image, "image")
    if image.dim() < 2:
        raise ValueError(f"image must have at least 2 dims (..., N, M), got shape {tuple(image.shape)}")
    if int(n_iter) != n_iter or n_iter < 0:
        raise ValueError(f"n_iter must be a nonnegative integer, got {n_iter}")
    if not eps > 0:
        raise ValueError(f"eps must be positive, got {eps}")
    check_finite(image, 2, "image")
    op = PsfBlur(_check_psf(psf, image), tuple(image.shape[-2:]))
    d = image.clamp_min(0)
    tiny = torch.finfo(d.dtype).tiny
    floor = (eps * d.amax((-1, -2), keepdim=True)).clamp_min(tiny)
    edge = op.transpose(torch.ones(image.shape[-2:], dtype=d.dtype, device=d.device)).clamp_min(eps)
    u = d.clone()
    for _ in range(int(n_iter)):
        u = (u * op.transpose(d / (op(u).clamp_min(0) + floor)) / edge).clamp_min(0)
    return u
