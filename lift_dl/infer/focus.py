"""Automatic refocus of a capture: the shear whose views agree best.

Refocusing by a shear s moves lenslet i's sub-image centre by ``s * u_i`` pixels
(Supplementary Eq. 7). At the scene's depth the seven views describe one image, so a
reconstruction explains the data best: the focus measure is the relative data residual
``|A x - y| / |y|`` of a short FISTA-L1 run on a few bright time rows.
"""
from __future__ import annotations

import numpy as np
import torch

from ..io.capture import CameraCalibration, CaptureLayout
from ..recon import fista
from .reconstructor import SupportOperator, disc_support


def bright_rows(image: np.ndarray, n: int = 12, threshold: float = 0.2) -> np.ndarray:
    """Up to ``n`` row indices spread over the rows whose energy exceeds ``threshold``
    times the brightest row's."""
    energy = np.abs(image).sum(1)
    lit = np.flatnonzero(energy >= threshold * energy.max())
    return lit[np.linspace(0, lit.size - 1, min(n, lit.size)).round().astype(int)]


def focus_residual(image: np.ndarray, calibration: CameraCalibration, shear: float, *,
                   iterations: int = 30, weight: float = 1e-3, **layout) -> float:
    """Mean relative residual of FISTA-L1 (disc support) on the rows of ``image`` (T, L)."""
    lay = CaptureLayout(calibration, image.shape[1], shear=shear, **layout)
    y = torch.from_numpy(lay.sinograms(image))
    op = SupportOperator(lay.geometry, disc_support(lay.geometry.image_size), lay.measured)
    x, _ = fista(op, y, reg="l1", weight=weight, max_iter=iterations, tol=0)
    norm = y.flatten(1).norm(dim=1).clamp_min(torch.finfo(y.dtype).tiny)
    return float(((op.A(x) - y).flatten(1).norm(dim=1) / norm).mean())


def focus_shear(image: np.ndarray, calibration: CameraCalibration, shears=None, *, rows: int = 8,
                **options) -> tuple[float, dict[float, float]]:
    """The shear (pixels per lenslet step) that minimises :func:`focus_residual`.

    Args:
        image: corrected, normalised capture rows (T, L).
        calibration: the camera.
        shears: coarse candidates, default -10 .. 10 in steps of 2. The best one's
            neighbours at half the step are tried too, and a parabola through the best
            and its two neighbours gives the result.
        rows: bright rows to judge on.
        **options: iterations, weight, depth, resample_windows.

    Returns:
        ``(shear, {candidate: residual})``.
    """
    shears = np.arange(-10.0, 10.5, 2.0) if shears is None else np.asarray(shears, dtype=float)
    if shears.ndim != 1 or shears.size == 0 or not np.all(np.isfinite(shears)):
        raise ValueError(f"shears must be a non-empty 1D list of finite numbers, got {shears}")
    sample = np.asarray(image)[bright_rows(np.asarray(image), rows)]
    table: dict[float, float] = {}

    def evaluate(candidates) -> float:
        for s in candidates:
            if float(s) not in table:
                table[float(s)] = focus_residual(sample, calibration, float(s), **options)
        return min(table, key=table.get)

    best = evaluate(shears)
    if shears.size > 1:
        half = 0.5 * float(np.min(np.diff(np.sort(shears))))
        best = evaluate([best - half, best + half])
    keys = sorted(table)
    k = keys.index(best)
    if 0 < k < len(keys) - 1:
        (a, fa), (b, fb), (c, fc) = ((keys[i], table[keys[i]]) for i in (k - 1, k, k + 1))
        denom = (b - a) * (fb - fc) - (b - c) * (fb - fa)
        if denom != 0:
            vertex = b - 0.5 * ((b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)) / denom
            best = float(np.clip(vertex, a, c))
    return best, table
