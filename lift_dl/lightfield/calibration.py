"""Depth calibration (Supplementary Eq. 11) and the calibrated shear range of a camera.

For a plane at depth d, the leftmost and rightmost sub-images are ``L = (d + a) D / d``
apart (D the lenslet baseline, a its distance to the sensor), so ``d = a D / (L - D)``.
Refocusing by a shear s moves lenslet i by ``s * u_i``, i.e. changes L by
``s * (u_r - u_l)``. The authors' ``cntx_depth`` holds the sub-image centres measured at
several depths: their slope against u (pixels per lenslet step) minus that of
``sub_img_cnt`` is the shear that focuses on each calibration plane. Depth accuracy:
``dd = m^2 f / N_x`` (m the magnification, f the lenslet focal length, N_x sensor pixels
across the baseline; the paper's ~2 mm for m ~ 18, f = 8 mm, N_x ~ 1200).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DepthFit:
    """Eq. 11 fit: baseline ``D`` and lenslet-sensor distance ``a`` (units of L and d)."""

    D: float
    a: float
    rms: float = 0.0
    d_range: tuple[float, float] = (0.0, math.inf)

    def spacing(self, d) -> np.ndarray:
        """L(d) = (d + a) D / d."""
        d = np.asarray(d, dtype=np.float64)
        return (d + self.a) * self.D / d

    def depth(self, L) -> np.ndarray:
        """d(L) = a D / (L - D); raises outside the fitted depth range."""
        L = np.asarray(L, dtype=np.float64)
        with np.errstate(divide="ignore"):
            d = self.a * self.D / (L - self.D)
        lo, hi = self.d_range
        bad = ~((d >= lo - 1e-9 * abs(lo)) & (d <= hi + 1e-9 * abs(hi)))
        if np.any(bad):
            raise ValueError(f"sub-image spacing(s) {np.atleast_1d(L)[np.atleast_1d(bad)].tolist()} give depths "
                             f"outside the calibration's fitted range {lo:g}..{hi:g}")
        return d

    def accuracy(self, d, pixel: float) -> np.ndarray:
        """Depth change for a one-pixel change of L: ``d^2 dL / (D a)``."""
        return np.asarray(d, dtype=np.float64) ** 2 * pixel / (self.D * self.a)


def fit_eq11(d, L) -> DepthFit:
    """Least-squares fit of ``L = D + (D a) / d`` (linear in D and D a) to (d, L) pairs."""
    d = np.asarray(d, dtype=np.float64).reshape(-1)
    L = np.asarray(L, dtype=np.float64).reshape(-1)
    if d.shape != L.shape or d.size < 2:
        raise ValueError(f"need at least 2 (d, L) pairs of equal length, got {d.size} and {L.size}")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(L)) and np.all(d > 0)):
        raise ValueError("depths must be positive and finite, spacings finite")
    if np.ptp(d) == 0:
        raise ValueError("the calibration depths must not all be equal")
    (D, Da), *_ = np.linalg.lstsq(np.stack([np.ones_like(d), 1 / d], 1), L, rcond=None)
    fit = DepthFit(float(D), float(Da / D), d_range=(float(d.min()), float(d.max())))
    return DepthFit(fit.D, fit.a, float(np.sqrt(np.mean((fit.spacing(d) - L) ** 2))), fit.d_range)


def depth_accuracy(magnification: float, focal_length: float, n_pixels: float) -> float:
    """``dd = m^2 f / N_x`` (the paper's estimate of the depth retrieval accuracy)."""
    return float(magnification) ** 2 * float(focal_length) / float(n_pixels)


def calibration_shears(calibration) -> np.ndarray:
    """Shear (pixels per lenslet step) that focuses on each ``cntx_depth`` plane, (K,)."""
    if calibration.depth_centers is None:
        raise ValueError(f"calibration {calibration.source} has no cntx_depth: no calibrated depth range")
    u = np.arange(calibration.n_views) - (calibration.n_views - 1) / 2
    slopes = np.polyfit(u, calibration.depth_centers, 1)[0]
    return slopes - np.polyfit(u, calibration.centers, 1)[0]


def outer_spacing(calibration) -> np.ndarray:
    """L of every ``cntx_depth`` plane from the fitted slope: ``slope * (u_r - u_l)``, pixels (K,)."""
    u = np.arange(calibration.n_views) - (calibration.n_views - 1) / 2
    return np.polyfit(u, calibration.depth_centers, 1)[0] * (u[-1] - u[0])


def check_in_range(shears, calibration, margin: float = 0.5) -> None:
    """Raise if a requested shear lies outside the calibrated planes' range (plus ``margin``)."""
    cal = calibration_shears(calibration)
    lo, hi = float(cal.min()) - margin, float(cal.max()) + margin
    s = np.asarray(shears, dtype=np.float64)
    bad = s[(s < lo) | (s > hi)]
    if bad.size:
        raise ValueError(f"shear(s) {bad.tolist()} lie outside the depth range of calibration "
                         f"{calibration.source} ({cal.min():.2f}..{cal.max():.2f} pixels per lenslet step, "
                         f"from its cntx_depth planes, +-{margin})")


def b_opt_report(b_opt, calibration) -> dict:
    """The authors' ``b_opt`` beside what the calibration itself says (see README)."""
    b = np.asarray(b_opt, dtype=np.float64).reshape(-1)
    L = outer_spacing(calibration) * (calibration.pixel_size or 1.0)
    fit = DepthFit(float(b[0]), float(b[1]))
    with np.errstate(divide="ignore"):
        d = fit.a * fit.D / (L - fit.D)
    return {"b_opt": b.tolist(), "L_mm": L.tolist(), "shears": calibration_shears(calibration).tolist(),
            "depth_if_D_a": d.tolist(), "paper_accuracy_mm": depth_accuracy(18, 8, 1200)}
