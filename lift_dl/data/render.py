"""Vectorised 2D rasterisers for the synthetic image sources.

All functions work on a batch of n shapes at once, in canvas pixel coordinates
(x right, y down, pixel (r, c) spans [c, c+1] x [r, r+1]); there is no loop over
pixels or shapes.

* :func:`draw_strokes`: pen strokes as a sum of separable Gaussians along densely
  sampled points (one batched matmul), then a soft threshold: a flat core with
  anti-aliased edges, width following the per-point sigma.
* :func:`fill_polygons`: non-zero-winding fill with exact horizontal coverage per
  scan line (crossings scattered into a difference array, then a cumulative sum)
  and vertical supersampling.
* :func:`spline_matrix`: Catmull-Rom sampling as a fixed linear map from control
  points to curve points, so jittered control points of a whole batch become
  curves with one matmul.
* :func:`display`: separable bilinear (triangle-filter) resampling that scales and
  places a small canvas into an N x N frame, as an image shown on a monitor.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import torch

_SQRT_2PI = math.sqrt(2 * math.pi)


@lru_cache(maxsize=1024)
def spline_matrix(n_ctrl: int, per_span: int, closed: bool = False) -> np.ndarray:
    """Uniform Catmull-Rom curve through ``n_ctrl`` control points as a matrix.

    Returns M of shape (K, n_ctrl) with ``points = M @ ctrl``; K = per_span * spans + 1
    (open) or per_span * n_ctrl + 1 (closed, last point equals the first). Two control
    points give a straight line. Cached; the array is read-only.
    """
    if n_ctrl < 2 or per_span < 1:
        raise ValueError(f"a spline needs >= 2 control points and per_span >= 1, got {n_ctrl}, {per_span}")
    spans = n_ctrl if closed else n_ctrl - 1
    u = np.arange(per_span) / per_span
    basis = 0.5 * np.stack([-u ** 3 + 2 * u ** 2 - u, 3 * u ** 3 - 5 * u ** 2 + 2,
                            -3 * u ** 3 + 4 * u ** 2 + u, u ** 3 - u ** 2], 1)   # (per_span, 4)
    M = np.zeros((spans * per_span + 1, n_ctrl))
    for s in range(spans):
        idx = np.arange(s - 1, s + 3)
        idx = idx % n_ctrl if closed else np.clip(idx, 0, n_ctrl - 1)
        for j in range(4):
            np.add.at(M, (slice(s * per_span, (s + 1) * per_span), idx[j]), basis[:, j])
    M[-1, 0 if closed else n_ctrl - 1] = 1.0
    M.flags.writeable = False
    return M


def draw_strokes(points: torch.Tensor, sigma: torch.Tensor, size: int,
                 core: tuple[float, float] = (0.08, 0.65)) -> torch.Tensor:
    """Render strokes given as densely sampled points.

    Args:
        points: (n, K, 3) x, y in canvas pixels and a stroke id per point; consecutive
            points with the same id are joined. Padding points carry id < 0.
        sigma: (n, K) Gaussian radius of the pen at every point (pixels).
        size: canvas side H = W.
        core: soft threshold (lo, hi) on the normalised line density.

    Returns:
        (n, size, size) coverage in [0, 1].
    """
    xy, sid = points[..., :2], points[..., 2]
    # Line-integral weight of each point: half the distance to each stroke neighbour.
    step = (xy[:, 1:] - xy[:, :-1]).norm(dim=-1) * (sid[:, 1:] == sid[:, :-1]) * (sid[:, 1:] >= 0)
    w = 0.5 * (torch.nn.functional.pad(step, (1, 0)) + torch.nn.functional.pad(step, (0, 1)))
    w = w * (sid >= 0) / (sigma * _SQRT_2PI)
    c = torch.arange(size, dtype=xy.dtype) + 0.5
    s2 = 2 * sigma[..., None] ** 2
    # Exponents clamped at -30: far tails would otherwise be slow float32 denormals.
    gx = torch.exp((-(c - xy[..., 0:1]) ** 2 / s2).clamp(min=-30))                  # (n, K, W)
    gy = torch.exp((-(c - xy[..., 1:2]) ** 2 / s2).clamp(min=-30)) * w[..., None]   # (n, K, H)
    density = gy.transpose(1, 2) @ gx                              # (n, H, W)
    lo, hi = core
    t = ((density - lo) / (hi - lo)).clamp(0, 1)
    return t * t * (3 - 2 * t)


def fill_polygons(vertices: torch.Tensor, size: int, subrows: int = 3) -> torch.Tensor:
    """Fill closed polygons (non-zero winding) with anti-aliased edges.

    Args:
        vertices: (n, P, 2) x, y in canvas pixels; the polygon closes from the last
            vertex to the first. Repeat a vertex to pad (zero-length edges add nothing).
        size: canvas side H = W.
        subrows: scan lines per pixel row (vertical anti-aliasing).

    Returns:
        (n, size, size) coverage in [0, 1].
    """
    n = vertices.shape[0]
    p0, p1 = vertices, vertices.roll(-1, dims=1)
    y = (torch.arange(size * subrows, dtype=vertices.dtype) + 0.5) / subrows   # (R,)
    y0, y1 = p0[:, None, :, 1], p1[:, None, :, 1]                                 # (n, 1, P)
    crosses = (y0 <= y[:, None]) != (y1 <= y[:, None])                            # (n, R, P)
    slope = (p1[..., 0] - p0[..., 0]) / torch.where(y1 == y0, torch.ones_like(y1), y1 - y0)[:, 0]
    x = torch.addcmul(p0[:, None, :, 0], y[:, None] - y0, slope[:, None, :]).clamp(0, size)
    k = x.floor()
    f = x - k
    sign = torch.where(y1 > y0, 1.0, -1.0).to(vertices.dtype) * crosses
    diff = torch.zeros(n, y.numel(), size + 2, dtype=vertices.dtype)
    k = k.long()
    diff.scatter_add_(2, k, sign * (1 - f))
    diff.scatter_add_(2, k + 1, sign * f)
    cover = diff.cumsum(-1)[..., :size].abs().clamp(0, 1)
    return cover.reshape(n, size, subrows, size).mean(2)


def _resample_matrix(n_out: int, n_in: int, scale: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """(n, n_out, n_in) triangle-filter weights: output pixel o samples the input at
    ``(o + 0.5 - offset) / scale - 0.5``; the filter widens when shrinking (scale < 1)."""
    o = torch.arange(n_out, dtype=scale.dtype) + 0.5
    width = torch.clamp(1 / scale, min=1.0)[:, None]
    src = ((o[None, :] - offset[:, None]) / scale[:, None] - 0.5) / width               # (n, n_out)
    k = torch.arange(n_in, dtype=scale.dtype) / width                                  # (n, n_in)
    w = (src[..., None] - k[:, None, :]).abs_().neg_().add_(1).clamp_(min=0)          # in place: hot path
    return w.div_(width[..., None])


def display(canvas: torch.Tensor, size: int, scale: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """Show small canvases in an N x N frame, as on a monitor.

    Args:
        canvas: (n, h, w) images.
        size: output side N.
        scale: (n,) output pixels per canvas pixel.
        offset: (n, 2) position (x, y) of the canvas' top-left corner in the output, pixels.

    Returns:
        (n, size, size); outside the shown canvas the frame is 0.
    """
    wy = _resample_matrix(size, canvas.shape[1], scale, offset[:, 1])
    wx = _resample_matrix(size, canvas.shape[2], scale, offset[:, 0])
    return wy @ canvas @ wx.transpose(1, 2)
