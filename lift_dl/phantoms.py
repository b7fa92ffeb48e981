"""Ellipse phantoms with analytic projections, for checks and demos.

An ellipse is (rho, a, b, x0, y0, phi_deg): density, semi-axes (pixels), centre in
world coordinates (pixels, X right, Y up) and the angle of axis ``a`` from +X.
"""
from __future__ import annotations

import numpy as np

from .geometry import LiftGeometry

#: Modified Shepp-Logan (Toft), in units of the half image width.
SHEPP_LOGAN = (
    (1.0, .69, .92, 0, 0, 0), (-.8, .6624, .874, 0, -.0184, 0),
    (-.2, .11, .31, .22, 0, -18), (-.2, .16, .41, -.22, 0, 18),
    (.1, .21, .25, 0, .35, 0), (.1, .046, .046, 0, .1, 0), (.1, .046, .046, 0, -.1, 0),
    (.1, .046, .023, -.08, -.605, 0), (.1, .023, .023, 0, -.606, 0), (.1, .023, .046, .06, -.605, 0),
)


def shepp_logan_ellipses(image_size: int, radius_fraction: float = 1.0) -> np.ndarray:
    """Shepp-Logan ellipses in the standard scaling (outer ellipse touches the image edge), (E, 6)."""
    e = np.array(SHEPP_LOGAN, dtype=np.float64)
    half = radius_fraction * image_size / 2
    e[:, 1:5] *= half
    return e


def random_ellipses(image_size: int, n: int = 6, seed: int = 0) -> np.ndarray:
    """Random, asymmetric ellipses inside the inscribed circle, (n, 6)."""
    rng = np.random.default_rng(seed)
    half = image_size / 2
    out = []
    for _ in range(n):
        a, b = rng.uniform(0.05, 0.3, 2) * half
        r = rng.uniform(0, 0.9 * half - max(a, b))
        ang = rng.uniform(0, 2 * np.pi)
        out.append((rng.uniform(0.2, 1.0), a, b, r * np.cos(ang), r * np.sin(ang), rng.uniform(0, 180)))
    return np.array(out)


def rasterize_ellipses(ellipses: np.ndarray, image_size: int, supersample: int = 4) -> np.ndarray:
    """Pixel averages of the ellipse phantom, (N, N) float64."""
    n, s = image_size, supersample
    sub = (np.arange(n * s) + 0.5) / s - 0.5 - (n - 1) / 2
    X, Y = np.meshgrid(sub, -sub)
    img = np.zeros_like(X)
    for rho, a, b, x0, y0, phi in ellipses:
        c, si = np.cos(np.deg2rad(phi)), np.sin(np.deg2rad(phi))
        u = (X - x0) * c + (Y - y0) * si
        v = -(X - x0) * si + (Y - y0) * c
        img += rho * ((u / a) ** 2 + (v / b) ** 2 <= 1)
    return img.reshape(n, s, n, s).mean(axis=(1, 3))


def ellipse_projections(ellipses: np.ndarray, geometry: LiftGeometry) -> np.ndarray:
    """Analytic line integrals at the geometry's own angles and bin centres, (views, bins)."""
    theta = geometry.view_angles()[:, None]
    t = geometry.bin_centers()
    out = np.zeros_like(t)
    for rho, a, b, x0, y0, phi in ellipses:
        tc = t - (x0 * np.cos(theta) + y0 * np.sin(theta))
        s2 = (a * np.cos(theta - np.deg2rad(phi))) ** 2 + (b * np.sin(theta - np.deg2rad(phi))) ** 2
        out += np.where(tc ** 2 < s2, 2 * rho * a * b / s2 * np.sqrt(np.maximum(s2 - tc ** 2, 0)), 0.0)
    return out
