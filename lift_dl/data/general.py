"""A broad training distribution for models that must generalise (the ``general`` source).

A learned reconstruction learns the prior of its training scenes: trained on glyphs on a dark,
centred canvas it leaves the frame's corners dark and smooths edges and textures it never saw.
:class:`~lift_dl.data.sources.GeneralSource` (``general``) mixes families of procedural scenes, every one rendered on the fly for a
whole batch (no loop over pixels), with configurable weights:

=============  ==================================================================
``shapes``     1-6 piecewise-constant shapes (random star-shaped polygons and smooth
               closed curves of random harmonics), painted over or added
``fields``     smooth random fields with a 1/f^beta spectrum (fBm-like), half of them
               cut into 2-5 flat regions along their level sets
``textures``   1-4 Gabor patches and gratings (sine to square profile) over a smooth field
``points``     sparse spots and blobs (:mod:`~lift_dl.data.transient`)
``curves``     thin curves and straight lines (:mod:`~lift_dl.data.transient`)
``digits``     synthetic digits (``mnist_style``, at its training display size)
``garments``   synthetic garments (``fashion_style``, likewise)
=============  ==================================================================

Then every frame gets a random look: inverted (bright background) with probability
``invert``, a support (the whole frame with probability ``full_frame``, else a disc of random
radius: frames with lit corners and frames without), a background level under it (with
probability ``background_p``, uniform in ``background``) and a contrast (log-uniform in
``contrast``). It holds none of the generalisation report's test images (no photographs, no
Shepp-Logan, no ellipse phantoms); digits and garments keep their training scale.
Labels are offset per family as in ``mix`` (``split_groups`` names the family). The families and
the look live here; the source, a :class:`~lift_dl.data.sources.MixSource` of them, in
:mod:`~lift_dl.data.sources`.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .render import fill_polygons
from .source_base import ImageSource, _range
from .transient import TransientSource

FAMILIES = ("shapes", "fields", "textures", "points", "curves", "digits", "garments")
DEFAULT_WEIGHTS = {"shapes": 0.25, "fields": 0.15, "textures": 0.15, "points": 0.07, "curves": 0.08,
                   "digits": 0.15, "garments": 0.15}
_SHAPES, _VERTS, _GABORS = 6, 32, 4


def _centred(n: int) -> torch.Tensor:
    """Pixel centres (N,) in centred pixel units."""
    return torch.arange(n, dtype=torch.float32) - (n - 1) / 2


def _normalise(img: torch.Tensor) -> torch.Tensor:
    """Each frame (n, N, N) stretched to [0, 1] (a flat frame becomes 0)."""
    lo = img.flatten(1).amin(1)[:, None, None]
    span = img.flatten(1).amax(1)[:, None, None] - lo
    return (img - lo) / span.clamp(min=1e-12)


def fbm(noise: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """White noise (n, N, N) -> fields with power spectrum ~ 1/(f^2 + f0^2)^beta, in [0, 1].

    beta (n,): 1 is rough (grass-like), 3 and more smooth (clouds)."""
    n = noise.shape[-1]
    fy = torch.fft.fftfreq(n)[:, None]
    fx = torch.fft.rfftfreq(n)[None, :]
    f2 = fy ** 2 + fx ** 2 + (1.0 / n) ** 2
    amp = f2[None] ** (-beta[:, None, None] / 2)
    amp[:, 0, 0] = 0
    return _normalise(torch.fft.irfft2(torch.fft.rfft2(noise) * amp, s=noise.shape[-2:]))


class _Family(ImageSource):
    """One procedural family: ``draw`` (numpy, fixed order) then ``render`` (torch, batched)."""

    def __init__(self, image_size: int, name: str):
        super().__init__(image_size)
        self.name, self.class_names = name, (name,)

    def render(self, params):
        img = self.frames(params).clamp_(0, 1)
        return img.numpy(), np.zeros(img.shape[0], np.int64)


class _Shapes(_Family):
    """Random polygons (3-9 vertices) and smooth closed curves (radial harmonics 2-5), flat inside."""

    def draw(self, n, rng):
        N, S, P = self.image_size, _SHAPES, _VERTS
        count = rng.integers(1, S + 1, n)
        centre = rng.uniform(-0.45, 0.45, (n, S, 2)) * N
        size = np.exp(rng.uniform(math.log(0.06), math.log(0.5), (n, S))) * N
        smooth = rng.uniform(0, 1, (n, S)) < 0.5
        # polygon: k sorted angles and radii; padded to P vertices by repeating (zero-length edges)
        k = rng.integers(3, 10, (n, S))
        ang = np.sort(rng.uniform(0, 2 * np.pi, (n, S, 9)), -1)
        rad = rng.uniform(0.35, 1.0, (n, S, 9))
        # smooth curve: r(phi) = 1 + sum_h a_h cos(h phi + p_h)
        harm = rng.uniform(0.03, 0.2, (n, S, 4))      # never an ellipse: r varies by >= 0.12
        phase = rng.uniform(0, 2 * np.pi, (n, S, 4))
        aspect = np.exp(rng.uniform(-0.8, 0.8, (n, S)))
        turn = rng.uniform(0, np.pi, (n, S))
        value = rng.uniform(0.1, 1.0, (n, S))
        additive = rng.uniform(0, 1, n) < 0.4
        return {"count": count, "centre": centre, "size": size, "smooth": smooth, "k": k, "ang": ang, "rad": rad,
                "harm": harm, "phase": phase, "aspect": aspect, "turn": turn, "value": value, "additive": additive}

    def vertices(self, p) -> torch.Tensor:
        """(n, S, P, 2) vertices in canvas pixels (x right, y down)."""
        P = _VERTS
        j = np.arange(P)
        which = np.minimum((j[None, None] * p["k"][..., None]) // P, p["k"][..., None] - 1)   # (n, S, P)
        poly_a = np.take_along_axis(p["ang"], which, -1)
        poly_r = np.take_along_axis(p["rad"], which, -1)
        phi = 2 * np.pi * j / P
        h = np.arange(2, 6)
        smooth_r = 1 + np.einsum("nsh,nsph->nsp", p["harm"], np.cos(h * phi[:, None] + p["phase"][..., None, :]))
        a = np.where(p["smooth"][..., None], phi, poly_a)
        r = np.where(p["smooth"][..., None], smooth_r, poly_r) * p["size"][..., None]
        x, y = r * np.cos(a) * p["aspect"][..., None], r * np.sin(a) / p["aspect"][..., None]
        c, s = np.cos(p["turn"])[..., None], np.sin(p["turn"])[..., None]
        xy = np.stack([c * x - s * y, s * x + c * y], -1) + p["centre"][..., None, :] + self.image_size / 2
        return torch.from_numpy(xy).float()

    def frames(self, p):
        N = self.image_size
        v = self.vertices(p)
        n, S = v.shape[:2]
        used = torch.from_numpy(np.arange(S)[None] < p["count"][:, None])          # (n, S): fill those only
        cover = torch.zeros(n, S, N, N)
        cover[used] = fill_polygons(v[used], N, subrows=2)
        value = torch.from_numpy(p["value"]).float()[..., None, None]
        painted = torch.zeros(n, N, N)
        for s in range(S):                       # painter's order over the (at most 6) shapes
            painted = painted * (1 - cover[:, s]) + value[:, s] * cover[:, s]
        summed = (cover * value).sum(1)
        summed = summed / summed.flatten(1).amax(1).clamp(min=1.0)[:, None, None]
        return torch.where(torch.from_numpy(p["additive"])[:, None, None], summed, painted)


class _Fields(_Family):
    """fBm-like fields; half of them cut into flat regions along 1-4 level sets."""

    def draw(self, n, rng):
        N = self.image_size
        return {"noise": rng.standard_normal((n, N, N), dtype=np.float32), "beta": rng.uniform(1.0, 4.0, n),
                "gamma": np.exp(rng.uniform(-0.7, 0.7, n)), "regions": rng.uniform(0, 1, n) < 0.5,
                "levels": rng.integers(1, 5, n), "cut": np.sort(rng.uniform(0.15, 0.85, (n, 4)), -1),
                "step": rng.uniform(-1, 1, (n, 4)), "edge": np.exp(rng.uniform(math.log(0.003), math.log(0.03), n))}

    def frames(self, p):
        f = fbm(torch.from_numpy(p["noise"]), torch.from_numpy(p["beta"]).float())
        smooth = f ** torch.from_numpy(p["gamma"]).float()[:, None, None]
        used = torch.from_numpy(np.arange(4)[None] < p["levels"][:, None]).float()               # (n, 4)
        cut = torch.from_numpy(p["cut"]).float()[..., None, None]
        edge = torch.from_numpy(p["edge"]).float()[:, None, None, None]
        steps = torch.sigmoid((f[:, None] - cut) / edge)                                          # (n, 4, N, N)
        regions = _normalise((steps * (torch.from_numpy(p["step"]).float() * used)[..., None, None]).sum(1))
        return torch.where(torch.from_numpy(p["regions"])[:, None, None], regions, smooth)


class _Textures(_Family):
    """Gabor patches and gratings, profile from sine to square (tanh), over a smooth field."""

    def draw(self, n, rng):
        N, G = self.image_size, _GABORS
        return {"noise": rng.standard_normal((n, N, N), dtype=np.float32), "base": rng.uniform(0, 0.6, n),
                "count": rng.integers(1, G + 1, n), "centre": rng.uniform(-0.5, 0.5, (n, G, 2)) * N,
                "sigma": np.exp(rng.uniform(math.log(0.06), math.log(0.8), (n, G))) * N,
                "freq": np.exp(rng.uniform(math.log(0.02), math.log(0.3), (n, G))),
                "theta": rng.uniform(0, np.pi, (n, G)), "phase": rng.uniform(0, 2 * np.pi, (n, G)),
                "sharp": np.exp(rng.uniform(0, math.log(12), (n, G))), "amp": rng.uniform(0.3, 1.0, (n, G))}

    def frames(self, p):
        N = self.image_size
        c = _centred(N)
        X, Y = c[None, None, None, :], -c[None, None, :, None]      # world X (columns), Y (rows, up)
        t = {k: torch.from_numpy(np.asarray(v)).float() for k, v in p.items() if k != "noise"}
        cx, cy = t["centre"][..., 0, None, None], t["centre"][..., 1, None, None]
        env = torch.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * t["sigma"][..., None, None] ** 2))
        along = (X - cx) * torch.cos(t["theta"])[..., None, None] + (Y - cy) * torch.sin(t["theta"])[..., None, None]
        k = t["sharp"][..., None, None]
        wave = torch.tanh(k * torch.cos(2 * math.pi * t["freq"][..., None, None] * along + t["phase"][..., None, None]))
        used = (torch.arange(_GABORS)[None] < t["count"][:, None]).float()
        patches = (t["amp"] * used)[..., None, None] * env * 0.5 * (1 + wave / torch.tanh(k))
        base = fbm(torch.from_numpy(p["noise"]), torch.full((p["noise"].shape[0],), 3.0))
        return _normalise(patches.sum(1) + t["base"][:, None, None] * base)


def procedural_families(image_size: int) -> dict[str, ImageSource]:
    """The families of FAMILIES drawn here (all but ``digits`` and ``garments``), by name."""
    return {"shapes": _Shapes(image_size, "shapes"), "fields": _Fields(image_size, "fields"),
            "textures": _Textures(image_size, "textures"),
            "points": TransientSource(image_size, weights={"spots": 0.7, "blobs": 0.3}, field=1.0),
            "curves": TransientSource(image_size, weights={"curved": 0.5, "straight": 0.3, "pulse": 0.2}, field=1.0)}


class Look:
    """A frame's random look: inversion, support (whole frame or disc), background, contrast.

    Args: see :class:`~lift_dl.data.sources.GeneralSource`.
    """

    def __init__(self, image_size: int, contrast=(0.35, 1.0), background=(0.0, 0.4), background_p: float = 0.4,
                 full_frame: float = 0.4, invert: float = 0.1):
        self.image_size = int(image_size)
        self.contrast = _range(contrast, "contrast", lo=1e-3)
        self.background = _range(background, "background")
        if self.contrast[1] > 1 or self.background[1] > 1:
            raise ValueError(f"contrast and background must lie in [0, 1], got {contrast!r}, {background!r}")
        for k, v in (("background_p", background_p), ("full_frame", full_frame), ("invert", invert)):
            if not (np.isfinite(v) and 0 <= v <= 1):
                raise ValueError(f"{k} must be a probability in [0, 1], got {v!r}")
        self.background_p, self.full_frame, self.invert = float(background_p), float(full_frame), float(invert)

    def describe(self) -> dict:
        return {"contrast": list(self.contrast), "background": list(self.background),
                "background_p": self.background_p, "full_frame": self.full_frame, "invert": self.invert}

    def draw(self, n: int, rng: np.random.Generator) -> dict:
        lo, hi = (math.log(v) for v in self.contrast)
        return {"invert": rng.uniform(0, 1, n) < self.invert, "full": rng.uniform(0, 1, n) < self.full_frame,
                "radius": rng.uniform(0.3, 0.75, n) * self.image_size,
                "disc_centre": rng.uniform(-0.1, 0.1, (n, 2)) * self.image_size,
                "bg": np.where(rng.uniform(0, 1, n) < self.background_p, rng.uniform(*self.background, n), 0.0),
                "peak": np.exp(rng.uniform(lo, hi, n))}

    def apply(self, images: np.ndarray, look: dict) -> np.ndarray:
        """peak * support * (bg + (1 - bg) * (image or 1 - image)), (n, N, N) in [0, 1]."""
        x = torch.from_numpy(images)
        x = torch.where(torch.from_numpy(look["invert"])[:, None, None], 1 - x, x)
        c = _centred(self.image_size)
        cx = torch.from_numpy(look["disc_centre"][:, 0]).float()[:, None, None]
        cy = torch.from_numpy(look["disc_centre"][:, 1]).float()[:, None, None]
        r = torch.sqrt((c[None, None, :] - cx) ** 2 + (c[None, :, None] - cy) ** 2)
        disc = (torch.from_numpy(look["radius"]).float()[:, None, None] - r + 0.5).clamp(0, 1)
        support = torch.where(torch.from_numpy(look["full"])[:, None, None], torch.ones_like(disc), disc)
        bg = torch.from_numpy(look["bg"]).float()[:, None, None]
        peak = torch.from_numpy(look["peak"]).float()[:, None, None]
        return (peak * support * (bg + (1 - bg) * x)).clamp_(0, 1).numpy().astype(np.float32)
