"""Calibration of a non-ideal LIFT camera from a point-source capture
(Supplementary Note 4, Eq. 12-13: y = A B x = A x').

A lenslet misaligned on the sensor shifts its projection by delta_i sensor pixels;
the optics add a system blur B. From one capture of a point source at a known
image position this module recovers

* the per-lenslet shifts: each view is cross-correlated with the ideal projection
  of the point (integer lag), then refined to sub-pixel by a centroid over a window
  that is re-centred until it is symmetric about the peak (unbiased for any
  symmetric blur);
* the system PSF: the point reconstructed with the corrected model, cropped around
  the point and normalised (B e_k), ready for :func:`richardson_lucy`.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch

from ..geometry import LiftGeometry
from ..operator import LiftOperator
from ._checks import as_float_tensor, check_finite, check_tail
from .iterative import fista


@dataclass
class Calibration:
    """A calibrated camera.

    Attributes:
        geometry: the input geometry with the recovered ``shifts``.
        shifts: per-lenslet shift, sensor pixels (bins), (V,).
        psf: system PSF, (psf_size, psf_size), sums to 1, centred on the point.
        point_image: the point source reconstructed with the corrected model, (N, N).
    """

    geometry: LiftGeometry
    shifts: np.ndarray
    psf: torch.Tensor
    point_image: torch.Tensor


def estimate_shifts(geometry: LiftGeometry, capture, point: tuple[float, float],
                    window: float = 6.0, max_shift: float | None = None, n_refine: int = 50) -> np.ndarray:
    """Per-lenslet shifts (sensor pixels) from a point-source capture.

    Args:
        geometry: the nominal camera (its own shifts are ignored).
        capture: the point source's sinogram (V, B).
        point: (row, col) of the point in the image, pixels (may be fractional).
        window: half-width of the centroid window in image pixels along t (a few blur
            widths); each view's window in bins is ``window / |dt|``.
        max_shift: largest shift searched by the cross-correlation, bins (default B/4).
        n_refine: centroid re-centring steps.

    Returns:
        Shifts (V,) such that ``dataclasses.replace(geometry, shifts=...)`` models the capture.
    """
    g = geometry
    y = as_float_tensor(capture, "capture").double()
    check_tail(y, (g.n_views, g.n_bins), "capture")
    if y.dim() != 2:
        raise ValueError(f"capture must be one sinogram (V, B), got shape {tuple(y.shape)}")
    check_finite(y, 2, "capture")
    r, c = (float(v) for v in point)
    if not (0 <= r <= g.image_size - 1 and 0 <= c <= g.image_size - 1):
        raise ValueError(f"point {point} lies outside the {g.image_size} x {g.image_size} image")
    if not window > 0:
        raise ValueError(f"window must be positive, got {window}")
    y = y.numpy()
    if np.any(y.max(axis=1) <= 0):
        raise ValueError(f"views {np.nonzero(y.max(axis=1) <= 0)[0].tolist()} of the capture hold no signal")
    ideal_g = replace(g, shifts=None)
    spot = torch.zeros(g.image_size, g.image_size, dtype=torch.float64)
    spot[int(round(r)), int(round(c))] = 1.0
    ideal = LiftOperator(ideal_g).A(spot).numpy()
    max_lag = int(np.ceil(g.n_bins / 4 if max_shift is None else max_shift))
    lags = np.arange(-max_lag, max_lag + 1)
    score = np.stack([(y * np.roll(ideal, k, axis=1)).sum(1) for k in lags], 1)   # (V, lags)
    nominal = ideal_g.point_bins(c - (g.image_size - 1) / 2, (g.image_size - 1) / 2 - r)   # (V,)
    centre = nominal + lags[score.argmax(1)]
    bins = np.arange(g.n_bins)[None, :]
    half = window / np.abs(g.bin_spacing())[:, None]
    for _ in range(int(n_refine)):
        w = np.clip(half + 0.5 - np.abs(bins - centre[:, None]), 0.0, 1.0) * np.clip(y, 0, None)
        new = (w * bins).sum(1) / np.maximum(w.sum(1), np.finfo(float).tiny)
        if np.max(np.abs(new - centre)) < 1e-9:
            break
        centre = new
    return centre - nominal


def calibrate_point_source(geometry: LiftGeometry, capture, point: tuple[float, float],
                           psf_size: int = 15, window: float = 6.0,
                           reconstruct: Callable[[LiftOperator, torch.Tensor], torch.Tensor] | None = None
                           ) -> Calibration:
    """Recover the shifts and the system PSF of a camera from a point-source capture.

    Args:
        geometry: the nominal camera.
        capture: the point source's sinogram (V, B).
        point: (row, col) of the point, pixels.
        psf_size: side of the returned PSF (odd), centred on the point's pixel.
        window: centroid half-width (image pixels) for :func:`estimate_shifts`.
        reconstruct: ``f(op, y) -> image`` used for the point (default: nonnegative
            least squares by FISTA, 300 iterations). Use the method that will
            reconstruct the scenes, so the PSF includes its response.

    Returns:
        :class:`Calibration`.
    """
    n = geometry.image_size
    if int(psf_size) != psf_size or psf_size < 1 or psf_size % 2 == 0 or psf_size > n:
        raise ValueError(f"psf_size must be an odd integer in [1, {n}], got {psf_size}")
    shifts = estimate_shifts(geometry, capture, point, window=window)
    g = replace(geometry, shifts=tuple(shifts.tolist()))
    op = LiftOperator(g)
    y = as_float_tensor(capture, "capture").double()
    if reconstruct is None:
        image = fista(op, y, reg=None, max_iter=300, tol=1e-7)[0]
    else:
        image = reconstruct(op, y)
    half = psf_size // 2
    r, c = (int(round(float(v))) for v in point)
    padded = torch.nn.functional.pad(image.double().clamp_min(0), (half, half, half, half))
    psf = padded[r:r + psf_size, c:c + psf_size]
    if not float(psf.sum()) > 0:
        raise ValueError("the reconstructed point is empty around its position: wrong point or capture")
    return Calibration(geometry=g, shifts=shifts, psf=psf / psf.sum(), point_image=image)
