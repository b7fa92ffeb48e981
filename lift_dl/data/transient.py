"""Scenes that look like light in flight, for a camera that films transients.

One frame of a light-in-flight capture holds thin fibres lit along part of their length,
a short pulse running along one, spots, a few blobs of scattered light, or nothing at
all. :class:`TransientSource` (``transient``) draws those families with configurable
weights; ``configs/source/transient_mix.yaml`` mixes it with digits and garments.

Every family is a set of K isotropic Gaussians (x, y, sigma, weight) per sample,
rendered for the whole batch with a separable batched matmul (no loop over pixels or
points; spots, blobs and empty frames, at most 9 weighted Gaussians, with those alone).
A fibre is a densely sampled curve whose Gaussians overlap into a tube with a Gaussian
cross-section of width sigma and brightness falling along it; its points outside the
field of view (the inscribed disc, radius ``field`` * N/2) weigh 0.

=============  ==================================================================
``curved``     Catmull-Rom fibre through 5 random points, brightness exp(-s / L)
``straight``   a straight fibre at any orientation (uniform angle)
``spots``      1-9 spots (half of them on a turned, regular 3 x 3 grid)
``pulse``      a short lit stretch (Gaussian envelope) of a curved or straight fibre
``blobs``      1-5 broad Gaussian blobs
``empty``      nothing, or one faint spot
=============  ==================================================================

``glow`` g > 0 adds scattered light around the fibres, pulses and spots: one broad Gaussian
(sigma log-uniform in ``glow_width``) centred on the frame's brightest point, its peak
uniform in [0, g] of the frame's peak. A real capture's lit rows hold such light (the DOF
straight fibre: a floor of 2-5 % of each view's peak beside the pulse, docs/capture.md).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .render import spline_matrix
from .source_base import ImageSource, _range, _shares

FAMILIES = ("curved", "straight", "spots", "pulse", "blobs", "empty")
DEFAULT_WEIGHTS = {"curved": 0.3, "straight": 0.2, "spots": 0.12, "pulse": 0.2, "blobs": 0.1, "empty": 0.08}
_PER_SPAN = 100                       # curve samples per spline span (5 points: 4 spans)
K = 4 * _PER_SPAN + 1                 # Gaussians per sample
_FEW = 9                              # most Gaussians of a spots, blobs or empty sample


class TransientSource(ImageSource):
    """Light-in-flight-like frames (see module doc); labels are the family index.

    Args:
        image_size: N.
        weights: ``{family: weight}``, the families' shares (missing ones weigh 0).
        width: (lo, hi) Gaussian sigma of a fibre's cross-section, pixels (log-uniform).
        field: radius of the field of view as a fraction of N/2 (scenes stay inside).
        glow: largest peak of the scattered-light halo, a fraction of the frame's peak (0: none).
        glow_width: (lo, hi) sigma of the halo, pixels (log-uniform).
    """

    name = "transient"
    class_names = FAMILIES
    in_family = tuple(range(8))   # every family is isotropic in the round field: all 8 transforms

    def __init__(self, image_size: int, weights=None, width=(0.8, 4.0), field: float = 0.9,
                 glow: float = 0.0, glow_width=(15.0, 60.0)):
        super().__init__(image_size)
        self.p = _shares(DEFAULT_WEIGHTS if weights is None else weights, FAMILIES, "transient")
        self.width = _range(width, "width", lo=0.3)
        if not (np.isfinite(field) and 0.1 <= field <= 1.0):
            raise ValueError(f"field must be in [0.1, 1], got {field!r}")
        self.field = float(field)
        if not (np.isfinite(glow) and 0 <= glow <= 1):
            raise ValueError(f"glow must be in [0, 1] (a fraction of the frame's peak), got {glow!r}")
        self.glow, self.glow_width = float(glow), _range(glow_width, "glow_width", lo=1.0)
        self.options = {"weights": {f: float(x) for f, x in zip(FAMILIES, self.p)},
                        "width": list(self.width), "field": self.field,
                        **({"glow": self.glow, "glow_width": list(self.glow_width)} if self.glow else {})}

    # -------------------------------------------------------------- drawing
    def _disc_points(self, shape, rng, radius: float) -> np.ndarray:
        r = radius * np.sqrt(rng.uniform(0, 1, shape))
        a = rng.uniform(0, 2 * np.pi, shape)
        return np.stack([r * np.cos(a), r * np.sin(a)], -1)

    def _fibres(self, m: int, rng, straight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m, K, 2) points of curved or straight fibres and their arc length (m, K)."""
        R = self.field * self.image_size / 2
        ctrl = self._disc_points((m, 5), rng, R)
        line_mid = self._disc_points((m,), rng, 0.6 * R)
        ang = rng.uniform(0, np.pi, m)
        half = rng.uniform(0.3, 1.0, m) * R
        t = np.linspace(-1, 1, 5)
        direction = np.stack([np.cos(ang), np.sin(ang)], -1)
        lines = line_mid[:, None] + (half[:, None] * t)[..., None] * direction[:, None]
        ctrl = np.where(straight[:, None, None], lines, ctrl)
        pts = np.einsum("kc,mcd->mkd", spline_matrix(5, _PER_SPAN), ctrl)
        step = np.linalg.norm(np.diff(pts, axis=1), axis=-1)
        return pts, np.concatenate([np.zeros((m, 1)), np.cumsum(step, 1)], 1)

    def draw(self, n, rng):
        N = self.image_size
        fam = rng.choice(len(FAMILIES), n, p=self.p)
        pts = np.zeros((n, K, 2))
        sigma = np.ones((n, K))
        weight = np.zeros((n, K))
        peak = rng.uniform(0.5, 1.0, n)
        lo, hi = (math.log(v) for v in self.width)
        for k, name in enumerate(FAMILIES):
            sel = np.flatnonzero(fam == k)
            m = sel.size
            if m == 0:
                continue
            if name in ("curved", "straight", "pulse"):
                straight = np.full(m, name == "straight") if name != "pulse" else rng.uniform(0, 1, m) < 0.5
                p, s = self._fibres(m, rng, straight)
                sig = np.exp(rng.uniform(lo, hi, m))[:, None] * np.ones((1, K))
                if name == "pulse":
                    centre = rng.uniform(0, 1, m)[:, None] * s[:, -1:]
                    length = rng.uniform(2.0, 12.0, m)[:, None]
                    bright = np.exp(-0.5 * ((s - centre) / length) ** 2)
                else:
                    decay = rng.uniform(0.3, 3.0, m)[:, None] * s[:, -1:]
                    forward = rng.uniform(0, 1, m)[:, None] < 0.5
                    bright = np.exp(-np.where(forward, s, s[:, -1:] - s) / decay)
                step = np.gradient(s, axis=1)
                w = bright * step / (sig * math.sqrt(2 * math.pi))
            else:
                count = {"spots": rng.integers(1, 10, m), "blobs": rng.integers(1, 6, m),
                         "empty": (rng.uniform(0, 1, m) < 0.5).astype(int)}[name]
                R = self.field * N / 2
                p = np.zeros((m, K, 2))
                p[:, :9] = self._disc_points((m, 9), rng, 0.85 * R)
                if name == "spots":           # half of them a turned regular 3 x 3 grid
                    grid = rng.uniform(0, 1, m) < 0.5
                    pitch = rng.uniform(0.15, 0.35, m) * R
                    a = rng.uniform(0, np.pi, m)
                    g = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1]), -1).reshape(9, 2).astype(float)
                    rot = np.stack([np.stack([np.cos(a), -np.sin(a)], -1), np.stack([np.sin(a), np.cos(a)], -1)], -2)
                    centre = self._disc_points((m,), rng, 0.3 * R)
                    on_grid = centre[:, None] + pitch[:, None, None] * np.einsum("mij,kj->mki", rot, g)
                    p[:, :9] = np.where(grid[:, None, None], on_grid, p[:, :9])
                    count = np.where(grid, 9, count)
                    sig = np.exp(rng.uniform(lo, hi, (m, K)))
                elif name == "blobs":
                    sig = rng.uniform(3.0, 12.0, (m, K))
                else:
                    sig = np.exp(rng.uniform(lo, hi, (m, K)))
                    peak[sel] = rng.uniform(0.05, 0.2, m)
                w = (np.arange(K)[None, :] < count[:, None]) * rng.uniform(0.3, 1.0, (m, K))
            pts[sel], sigma[sel], weight[sel] = p, sig, w
        out = {"points": pts, "sigma": sigma, "weight": weight, "peak": peak, "labels": fam.astype(np.int64)}
        if self.glow:                         # (x, y, sigma, relative peak) of the halo; 0 for blobs, empty
            lit = np.isin(fam, [FAMILIES.index(f) for f in ("curved", "straight", "pulse", "spots")])
            brightest = pts[np.arange(n), np.argmax(weight / sigma ** 2, 1)]
            lo, hi = (math.log(v) for v in self.glow_width)
            out["glow"] = np.concatenate([brightest, np.exp(rng.uniform(lo, hi, (n, 1))),
                                          (lit * rng.uniform(0, self.glow, n))[:, None]], 1)
        return out

    # ------------------------------------------------------------ rendering
    def render(self, params):
        N = self.image_size
        xy = torch.from_numpy(params["points"]).float()             # centred pixel units, y up
        sig = torch.from_numpy(params["sigma"]).float()
        w = torch.from_numpy(params["weight"]).float()
        w = w * (xy.norm(dim=-1) <= self.field * N / 2)
        # Spots, blobs and empty frames weigh only their first Gaussians: render those alone.
        few = ~(w[:, _FEW:] != 0).any(1)
        img = torch.empty(len(w), N, N)
        for sel, k in ((few, _FEW), (~few, K)):
            if sel.any():
                img[sel] = _gaussians(xy[sel, :k], sig[sel, :k], w[sel, :k], N)
        if "glow" in params:
            g = torch.from_numpy(params["glow"]).float()                                     # (n, 4)
            c = _centres(N)
            s2 = 2 * g[:, 2:3] ** 2
            hx = torch.exp(-(c - g[:, 0:1]) ** 2 / s2)                                       # (n, W)
            hy = torch.exp(-(c.flip(0) - g[:, 1:2]) ** 2 / s2)                               # (n, H)
            top = img.flatten(1).amax(1)
            img = img + (g[:, 3] * top)[:, None, None] * hy[:, :, None] * hx[:, None, :]
        top = img.flatten(1).amax(1).clamp(min=1e-12)
        peak = torch.from_numpy(params["peak"]).float() * (top > 1e-9)
        img = img / top[:, None, None] * peak[:, None, None]
        return img.clamp_(0, 1).numpy(), params["labels"].astype(np.int64)


def _gaussians(xy: torch.Tensor, sigma: torch.Tensor, weight: torch.Tensor, size: int) -> torch.Tensor:
    """(n, size, size) sum of the weighted isotropic Gaussians at ``xy`` (n, k, 2) (centred pixel
    units, y up) of ``sigma`` and ``weight`` (n, k): a separable batched matmul."""
    c = _centres(size)
    s2 = 2 * sigma[..., None] ** 2
    # In place, exp(max(-d^2 / s2, -30)): the far tails would otherwise be slow float32 denormals.
    gx = (c - xy[..., 0:1]).square_().div_(s2).neg_().clamp_(min=-30).exp_()                        # (n, k, W)
    gy = (c.flip(0) - xy[..., 1:2]).square_().div_(s2).neg_().clamp_(min=-30).exp_().mul_(weight[..., None])  # y down
    return gy.transpose(1, 2) @ gx


def _centres(size: int) -> torch.Tensor:
    """(size,) pixel centres, centred pixel units."""
    return torch.arange(size, dtype=torch.float32) - (size - 1) / 2
