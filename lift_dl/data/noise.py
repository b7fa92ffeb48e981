"""Measurement noise (Supplementary Note 5.2) and measurement simulation.

Photon level K is the average number of photons per measurement pixel. A clean
measurement y (one sample, in the operator's units) is scaled so its mean maps to
K photons, ``q = y * K / mean(y)``; the camera records
``c = Poisson(q + b) + read_noise * N(0, 1)`` with b background photons per pixel;
the returned measurement is ``(c - b) * mean(y) / K``: back in the clean units, so
noisy and clean data are comparable and the background's mean is removed (as a
recorded dark frame would) while its shot noise stays. ``photons=None`` is
noiseless. With a range ``(lo, hi)`` each sample draws its own K log-uniformly
(every octave equally likely). ``view_gain`` g > 0 first multiplies every view of every
sample (sinograms (n, V, B)) by its own gain, uniform in [1 - g, 1 + g]: the unequal
lenslet throughputs of a real camera (the shared captures' views differ by up to 25 %).

Three more departures of a real camera from its model, each drawn per sample (off at 0):
``offset`` o: background photons per bin that the dark frame did not remove, uniform in
[0, o] per frame and the same on every bin (the shared straight-fibre capture's dark rows
hold about 6 photons per bin against 100 in its lit rows); ``view_shift`` d: each view's
bins moved by a sub-pixel shift uniform in [-d, d] bins (calibration error of the
sub-image centres); ``sensor_blur`` b: each view blurred along its bins by a Gaussian of
sigma uniform in [0, b] bins (optics and streak tube). Shift and blur act on the clean
sinogram before the gains and the noise, as one 7-tap kernel per view.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
import torch

from ..operator import LiftOperator


def all_finite(x: torch.Tensor) -> bool:
    """True when x holds no NaN or Inf (a sum first: one pass, no mask)."""
    return bool(torch.isfinite(x.sum())) or bool(torch.isfinite(x).all())


class NoiseModel:
    """Shot noise at a photon level, optional Gaussian read noise and background.

    Args:
        photons: None (noiseless), K > 0, or a range (lo, hi) drawn per sample.
        read_noise: standard deviation of the Gaussian read noise, photons.
        background: mean background photons per pixel.
    """

    def __init__(self, photons: float | tuple[float, float] | None = None, read_noise: float = 0.0,
                 background: float = 0.0, view_gain: float = 0.0, offset: float = 0.0,
                 view_shift: float = 0.0, sensor_blur: float = 0.0):
        if photons is not None:
            lo, hi = (photons, photons) if np.isscalar(photons) else tuple(photons)
            lo, hi = float(lo), float(hi)
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo <= 0 or hi < lo:
                raise ValueError(f"photons must be None, a number > 0 or a range (lo, hi) with "
                                 f"0 < lo <= hi, got {photons!r}")
            photons = lo if lo == hi else (lo, hi)
        for k, v in (("read_noise", read_noise), ("background", background), ("view_gain", view_gain),
                     ("offset", offset), ("view_shift", view_shift), ("sensor_blur", sensor_blur)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be a finite number >= 0, got {v!r}")
            if photons is None and v > 0:
                raise ValueError(f"{k}={v} needs a photon level (photons is None: noiseless)")
        if not (math.isfinite(view_gain) and 0 <= view_gain < 1):
            raise ValueError(f"view_gain must be in [0, 1), got {view_gain!r}")
        self.photons, self.read_noise, self.background = photons, float(read_noise), float(background)
        if view_shift > 2 or sensor_blur > 1.5:
            raise ValueError(f"view_shift must be <= 2 and sensor_blur <= 1.5 bins (a 7-tap kernel), got "
                             f"{view_shift!r} and {sensor_blur!r}")
        self.view_gain = float(view_gain)
        self.offset, self.view_shift, self.sensor_blur = float(offset), float(view_shift), float(sensor_blur)

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "NoiseModel":
        """From ``{photons, read_noise, background}`` (a Hydra noise config); None = noiseless."""
        d = dict(d or {})
        unknown = set(d) - set(_OPTIONS)
        if unknown:
            raise ValueError(f"unknown noise option(s) {sorted(unknown)}; known: {', '.join(_OPTIONS)}")
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        """The options; those added after the first three only when set (older files compare equal)."""
        p = list(self.photons) if isinstance(self.photons, tuple) else self.photons
        out = {"photons": p, "read_noise": self.read_noise, "background": self.background}
        return {**out, **{k: getattr(self, k) for k in _OPTIONS[3:] if getattr(self, k)}}

    @property
    def noiseless(self) -> bool:
        return self.photons is None

    def photon_levels(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """K per sample, (n,) float64."""
        if isinstance(self.photons, tuple):
            lo, hi = (math.log(v) for v in self.photons)
            u = torch.rand(n, generator=generator, dtype=torch.float64)
            return torch.exp(lo + (hi - lo) * u)
        return torch.full((n,), float(self.photons), dtype=torch.float64)

    def apply(self, clean: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Noisy copy of clean measurements (n, ...), one photon scale per sample (first axis)."""
        return self._apply(clean, [generator])

    def apply_each(self, clean: torch.Tensor, generators: Sequence[torch.Generator]) -> torch.Tensor:
        """Noisy copy of clean measurements (n, ...), sample j drawn from ``generators[j]`` alone:
        equal, bit for bit, to ``apply(clean[j:j + 1], generators[j])`` for every j (so a sample never
        depends on its batch mates), with the arithmetic done once for the whole batch."""
        if len(generators) != len(clean):
            raise ValueError(f"apply_each needs one generator per sample: {len(generators)} generators for "
                             f"{len(clean)} samples")
        return self._apply(clean, list(generators))

    def _apply(self, clean: torch.Tensor, generators: list[torch.Generator]) -> torch.Tensor:
        """``apply`` (one generator for the batch) or ``apply_each`` (one per sample): every random
        draw goes through ``draw``, in the same order for either."""
        if not isinstance(clean, torch.Tensor) or not clean.is_floating_point() or clean.dim() < 2:
            raise ValueError("clean measurements must be a floating torch tensor (n, ...) with a sample axis")
        if not all_finite(clean):
            raise ValueError("clean measurements contain NaN or Inf")
        n = clean.shape[0]

        def draw(make, like: torch.Tensor | None = None) -> torch.Tensor:
            """``make(rows, generator)`` for the whole batch, or each sample's rows of ``like`` from its own
            generator."""
            if len(generators) == 1:
                return make(like if like is not None else n, generators[0])
            return torch.cat([make(like[j:j + 1] if like is not None else 1, g) for j, g in enumerate(generators)])

        per_view = [k for k in ("view_shift", "sensor_blur", "view_gain") if getattr(self, k)]
        if per_view and clean.dim() != 3:
            raise ValueError(f"{per_view[0]} needs sinograms (n, views, bins), got shape {tuple(clean.shape)}")
        views = clean.shape[1]
        if self.view_shift or self.sensor_blur:
            d = draw(lambda m, g: torch.rand(m, views, 1, generator=g, dtype=torch.float64))
            sigma = draw(lambda m, g: torch.rand(m, views, 1, generator=g, dtype=torch.float64))
            clean = _shift_blur(clean, (2 * d - 1) * self.view_shift, sigma * self.sensor_blur)
        if self.view_gain:
            u = draw(lambda m, g: torch.rand(m, views, 1, generator=g, dtype=torch.float64))
            clean = clean * (1 + self.view_gain * (2 * u - 1)).to(clean.dtype)
        if self.noiseless:
            return clean.clone()
        dims = tuple(range(1, clean.dim()))
        mean = clean.double().mean(dims).clamp(min=1e-12)
        shape = (1,) * (clean.dim() - 1)
        scale = (draw(self.photon_levels) / mean).to(clean.dtype).reshape((n,) + shape)
        rate = (clean * scale).clamp(min=0) + self.background
        if self.offset:
            u = draw(lambda m, g: torch.rand((m,) + shape, generator=g, dtype=torch.float64))
            rate = rate + (self.offset * u).to(rate.dtype)
        counts = draw(lambda r, g: torch.poisson(r, generator=g), like=rate)
        if self.read_noise > 0:
            counts = counts + self.read_noise * draw(
                lambda c, g: torch.randn(c.shape, generator=g, dtype=clean.dtype), like=clean)
        return (counts - self.background) / scale

    __call__ = apply

    def __repr__(self) -> str:
        return f"NoiseModel({', '.join(f'{k}={getattr(self, k)!r}' for k in _OPTIONS)})"


_OPTIONS = ("photons", "read_noise", "background", "view_gain", "offset", "view_shift", "sensor_blur")
_TAPS = torch.arange(-3, 4, dtype=torch.float64)


def _shift_blur(clean: torch.Tensor, d: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Each view of sinograms (n, V, B) moved by ``d`` bins and blurred by a Gaussian of ``sigma``
    bins (both (n, V, 1) float64): one normalised 7-tap kernel per view (linear interpolation
    blended into the Gaussian, so sigma 0 is a pure shift)."""
    linear = (1 - (_TAPS - d).abs()).clamp_min(0)                     # exact sub-pixel shift at sigma 0
    gauss = torch.exp(-0.5 * ((_TAPS - d) / sigma.clamp_min(1e-6)) ** 2)
    mix = (sigma / 0.5).clamp(max=1)                                  # Gaussian from sigma 0.5 on
    w = (1 - mix) * linear / linear.sum(-1, keepdim=True) + mix * gauss / gauss.sum(-1, keepdim=True).clamp_min(1e-300)
    padded = torch.nn.functional.pad(clean, (3, 3))
    windows = padded.unfold(-1, 7, 1)                                  # (n, V, B, 7): bins b-3 .. b+3
    return (windows * w.flip(-1)[:, :, None, :].to(clean.dtype)).sum(-1)


def simulate(op: LiftOperator, images, noise: NoiseModel | None, generator: torch.Generator,
             sensor_lines: bool = False):
    """Measurements of images through the camera.

    Args:
        op: the camera's operator.
        images: (n, N, N) float, numpy or torch.
        noise: the noise model (None = noiseless).
        generator: torch generator for the noise.
        sensor_lines: also return the raw sensor lines; the noise is then applied
            to the sensor pixels (the physical measurement) and the sinogram is read
            from the noisy lines.

    Returns:
        sinograms (n, V, B) float32, or (sinograms, lines (n, sensor_length)) with
        ``sensor_lines=True``.
    """
    x = torch.as_tensor(images)
    if not x.is_floating_point():
        raise ValueError(f"images must be floating point, got {x.dtype}")
    if x.dim() != 3:
        raise ValueError(f"images must be (n, N, N), got shape {tuple(x.shape)}")
    if not all_finite(x):
        raise ValueError("images contain NaN or Inf")
    noise = noise or NoiseModel()
    with torch.no_grad():
        clean = op.A(x.float())
        if not sensor_lines:
            return noise.apply(clean, generator)
        g = op.geometry
        lines = noise.apply(g.sinogram_to_sensor(clean), generator)
        return g.sensor_to_sinogram(lines), lines
