"""How much structure a set of images has: total variation and edge density.

Used to compare sources (synthetic digits and garments against real MNIST and
FashionMNIST where the files are at hand). Computed per image, then summarised.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

_SOBEL = np.array([[1, 2, 1], [0, 0, 0], [-1, -2, -1]], dtype=np.float64) / 8


def structure_stats(images, edge_threshold: float = 0.1) -> dict[str, float]:
    """Summary of (n, H, W) images in [0, 1].

    * ``tv``: anisotropic total variation per pixel, ``(sum|dx| + sum|dy|) / (H W)``;
    * ``edge_density``: fraction of pixels whose Sobel gradient magnitude (scaled so
      a unit step reads 0.5) exceeds ``edge_threshold``;
    * ``pixel_mean`` / ``pixel_std``: over all pixels (MNIST: 0.1307 / 0.3081,
      FashionMNIST: 0.2860 / 0.3530, the well-known normalisation constants).

    Returns ``{tv_mean, tv_std, edge_density_mean, edge_density_std, pixel_mean, pixel_std}``.
    """
    x = np.asarray(images, dtype=np.float64)
    if x.ndim != 3 or x.shape[0] < 1:
        raise ValueError(f"images must be (n>=1, H, W), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("images contain NaN or Inf")
    hw = x.shape[1] * x.shape[2]
    tv = (np.abs(np.diff(x, axis=1)).sum((1, 2)) + np.abs(np.diff(x, axis=2)).sum((1, 2))) / hw
    gy = ndimage.correlate(x, _SOBEL[None], mode="nearest")   # per image: no mixing along n
    gx = ndimage.correlate(x, _SOBEL.T[None], mode="nearest")
    edges = (np.hypot(gx, gy) > edge_threshold).mean((1, 2))
    return {"tv_mean": float(tv.mean()), "tv_std": float(tv.std()),
            "edge_density_mean": float(edges.mean()), "edge_density_std": float(edges.std()),
            "pixel_mean": float(x.mean()), "pixel_std": float(x.std())}
