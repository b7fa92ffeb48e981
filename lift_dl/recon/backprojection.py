"""Filtered back-projection for any LIFT geometry.

Each view is filtered with the spatial Ram-Lak kernel (zero padded, so the
convolution is linear, not circular), weighted by the angle it stands for on the
180-degree circle, and back-projected through the matched ``A^T``. The kernel for
bin spacing dt is ``h_1 / dt^2`` and the discrete convolution carries a factor
``|dt|``; ``A^T`` spreads a bin over pixels with weights that add to ``1/|dt|``
per view, so interpolating a filtered view takes another ``|dt|``: the spacings
cancel and every view is filtered with the unit-spacing kernel, whatever its own
(signed, per-view) spacing.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..operator import LiftOperator
from ._checks import as_float_tensor, check_finite, check_tail


def ramp_kernel(n_bins: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """Ram-Lak kernel for unit bin spacing at offsets -(n_bins-1) .. n_bins-1.

    ``h[0] = 1/4``, ``h[k] = -1/(pi k)^2`` for odd k, 0 for even k != 0.
    Shape: (2 * n_bins - 1,), offset 0 in the middle.
    """
    k = torch.arange(-(n_bins - 1), n_bins, dtype=torch.float64)
    h = torch.where(k.remainder(2) == 1, -1.0 / (math.pi * k) ** 2, torch.zeros_like(k))
    h[n_bins - 1] = 0.25
    return h.to(dtype=dtype, device=device)


def angular_weights(theta: np.ndarray) -> np.ndarray:
    """Quadrature weight (radians) of each view angle on the 180-degree circle.

    A view weighs half the gap to each neighbour (angles taken modulo pi); every
    gap is capped at the median gap, so the missing wedge of a limited set does not
    inflate its end views. Uniform views over [0, pi) get pi / V each. Shape: (V,).
    """
    theta = np.mod(np.asarray(theta, dtype=np.float64).reshape(-1), math.pi)
    n = theta.size
    if n == 1:
        return np.array([math.pi])
    order = np.argsort(theta, kind="stable")
    s = theta[order]
    gaps = np.diff(np.concatenate([s, s[:1] + math.pi]))      # gap after each sorted view
    gaps = np.minimum(gaps, np.median(gaps))
    w_sorted = 0.5 * (gaps + np.roll(gaps, 1))
    w = np.empty(n)
    w[order] = w_sorted
    return w


def ramp_filter(y: torch.Tensor) -> torch.Tensor:
    """Linear convolution of every view (last dim) with the unit-spacing Ram-Lak kernel."""
    n = y.shape[-1]
    m = 1 << (2 * n - 1).bit_length()                          # >= 2n-1: no wrap-around
    h = ramp_kernel(n, dtype=y.dtype, device=y.device)
    circ = torch.zeros(m, dtype=y.dtype, device=y.device)
    circ[:n] = h[n - 1:]                                       # offsets 0 .. n-1
    circ[m - n + 1:] = h[:n - 1]                               # offsets -(n-1) .. -1
    H = torch.fft.rfft(circ).real                              # symmetric kernel: real spectrum
    return torch.fft.irfft(torch.fft.rfft(y, n=m) * H, n=m)[..., :n]


def fbp(op: LiftOperator, y: torch.Tensor) -> torch.Tensor:
    """Filtered back-projection.

    Args:
        op: the camera's operator (its geometry gives angles and bin spacings).
        y: sinograms.

    Returns:
        Images, same dtype as ``y`` (ints become float32).

    Shape:
        y: (..., V, B) -> (..., N, N).
    """
    if not isinstance(op, LiftOperator):
        raise TypeError(f"fbp needs a LiftOperator, got {type(op).__name__}")
    y = as_float_tensor(y, "sinogram")
    check_tail(y, op.data_shape, "sinogram")
    check_finite(y, 2, "sinogram")
    w = torch.as_tensor(angular_weights(op.geometry.view_angles()), dtype=y.dtype, device=y.device)
    return op.A_adjoint(ramp_filter(y) * w[:, None])
