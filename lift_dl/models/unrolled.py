"""Unrolled proximal-gradient reconstruction for LIFT: a DANN initialiser, then K
data-consistent refinement stages.

``x0`` is the output of a :class:`~lift_dl.models.DANN`'s U-net on the normalised
back-projection (the same parts under the same names, so a DANN checkpoint initialises
it: ``trainer.init_from``); each stage k then takes one learned gradient step

    x <- x + CNN_k([x, c A^T (A x - y)])

with the camera's exact A (:class:`~lift_dl.operator.TiledForward`) and calibrated A^T
(:class:`~lift_dl.operator.TiledAdjoint`), so the model exports to ONNX with dense ops
only. The stage CNNs have no biases: each is positively homogeneous, so the stages act
the same whatever the intensity of the scene (dim or bright, sparse or dense), and a
stage starts near the identity (its last layer is scaled down at initialisation).
With ``tv=1`` a stage also sees the gradient of the smoothed total variation of x
(:func:`~lift_dl.recon.smooth_tv_gradient`, at full resolution), the descent direction of the
piecewise-constant prior, which its ReLU convolutions cannot form themselves (a division by
the local gradient magnitude). With ``memory=m`` the stages also carry m state channels from
one to the next (zero before the first; each stage adds its update to them, as learned
primal-dual keeps its primal memory), so a stage can pass on what the earlier ones saw.
With ``tv_stages=K'`` K' learned, spatially weighted TV-gradient steps follow at full resolution,

    x <- x - a_k [c A^T (A x - y) + Lambda_k * grad TV_eps_k(x)],

with a per-pixel weight map ``Lambda_k >= 0`` from a small CNN on ``[x, c A^T (A x - y)]`` (at
1/fold resolution, its fold**2 outputs the full-resolution map; softplus) and learned scalars
``a_k, eps_k > 0``: the network decides where TV keeps edges sharp and where it stays off.
With ``tv_prox=n`` as well, each is a proximal-gradient step instead, the weighted TV prox by n
unrolled FGP iterations whose dual is clipped to |p| <= a_k Lambda_k pixel by pixel
(:func:`~lift_dl.recon.weighted_prox_tv`; no eps):

    x <- argmin_u 0.5 |u - (x - a_k c A^T (A x - y))|^2 + a_k sum Lambda_k |grad u|.
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from typing import Any, Iterator, Mapping

import torch
from torch import nn

from ..geometry import LiftGeometry
from ..operator import TiledForward
from ..recon.regularizers import smooth_tv_gradient, weighted_prox_tv
from .adjoint import AdjointLayer
from .base import LiftModel, integer_options
from .dann import unet_config
from .unet import UNet

UNROLLED_OPTIONS = {"stages": 3, "width": 32, "layers": 3, "fold": 4, "tv": 0, "memory": 0,
                    "tv_stages": 0, "tv_prox": 0}   # as configs/model/unrolled.yaml
#: smoothing of the stages' TV input (``tv=1``), in the model's normalised units (x / mean |c A^T y|)
TV_EPS = 0.05
#: a TV stage's step a, weight level and eps at initialisation, in normalised units (|c A^T A| is 1.03 for
#: lift7_limited at 128 x 128, so a = 1 is a full gradient step; three such steps at a constant weight 0.03 move
#: the s11 recipe model by +0.04 to +0.16 dB on four generalisation sets: a mild start that the weight map can
#: then shape; a = 0.1 barely moved in 1000 fine-tuning steps)
TV_STAGE_INIT = {"step": 1.0, "level": 0.03, "eps": TV_EPS}


def unrolled_config(options: Mapping[str, Any] | None) -> dict[str, int]:
    """Every stage option, the given ones over the defaults; raises on unknown or bad values."""
    cfg = integer_options("unrolled", options, UNROLLED_OPTIONS,
                          {"stages": 0, "layers": 2, "tv": 0, "memory": 0, "tv_stages": 0, "tv_prox": 0})
    if cfg["tv"] > 1:
        raise ValueError(f"unrolled tv must be 0 or 1, got {cfg['tv']}")
    if cfg["tv_prox"] and not cfg["tv_stages"]:
        raise ValueError(f"unrolled tv_prox={cfg['tv_prox']} needs tv_stages > 0 (the TV stages it makes proximal)")
    return cfg


def _stage(width: int, layers: int, fold: int, inputs: int = 2, memory: int = 0) -> nn.Sequential:
    """Bias-free 3 x 3 conv - ReLU stack on pixel-unshuffled ``[x, gradient(, TV gradient)(, memory)]``:
    (M, inputs * fold**2 + memory, N/fold, N/fold) -> the update of x and the memory
    (M, fold**2 + memory, N/fold, N/fold)."""
    chans = [inputs * fold * fold + memory] + [width] * (layers - 1) + [fold * fold + memory]
    mods: list[nn.Module] = []
    for k in range(layers):
        mods.append(nn.Conv2d(chans[k], chans[k + 1], 3, padding=1, bias=False))
        if k < layers - 1:
            mods.append(nn.ReLU(inplace=True))
    with torch.no_grad():
        mods[-1].weight.mul_(0.1)
    return nn.Sequential(*mods)


def _inverse_softplus(v: float) -> float:
    return v + math.log(-math.expm1(-v))


class TVStage(nn.Module):
    """One learned, spatially weighted smoothed-TV gradient step at full resolution on the folded x:
    ``x - a [r + Lambda * grad TV_eps(x)]`` with ``Lambda = softplus(CNN([x, r]) + level)`` per pixel and
    ``a = softplus(.)``, ``eps = softplus(.)`` learned scalars. With ``prox=n > 0`` the proximal step
    ``weighted_prox_tv(x - a r, a Lambda, n)`` instead (no eps). (M, f*f, N/f, N/f) x 2 -> the same."""

    def __init__(self, width: int, layers: int, fold: int, prox: int = 0):
        super().__init__()
        self.fold, self.prox = fold, prox
        self.weight = _stage(width, layers, fold)                     # [x, r] -> the map's logits
        for name in self._scalar_names():                             # raw values, through softplus
            setattr(self, f"raw_{name}", nn.Parameter(torch.tensor(_inverse_softplus(TV_STAGE_INIT[name]))))

    def _scalar_names(self) -> list[str]:
        return [k for k in TV_STAGE_INIT if not (self.prox and k == "eps")]

    def scalars(self) -> dict[str, torch.Tensor]:
        """The positive scalars ``{"step": a, "level": softplus(level), "eps": eps}`` (no eps with ``prox``)."""
        return {k: nn.functional.softplus(getattr(self, f"raw_{k}")) for k in self._scalar_names()}

    def forward(self, x: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        f, soft = self.fold, nn.functional.softplus
        lam = soft(self.weight(torch.cat([x, r], dim=1)) + self.raw_level)           # (M, f*f, N/f, N/f) >= 0
        a = soft(self.raw_step)
        if self.prox:
            return _refold(weighted_prox_tv(_refold(x - a * r, f, 1), _refold(a * lam, f, 1), self.prox), 1, f)
        tv = _refold(smooth_tv_gradient(_refold(x, f, 1), soft(self.raw_eps)), 1, f)
        return x - a * (r + lam * tv)


def _refold(x: torch.Tensor, have: int, want: int) -> torch.Tensor:
    """(M, have**2, N/have, N/have) -> (M, want**2, N/want, N/want) (pixel shuffles; 1: the image)."""
    if have == want:
        return x
    x = nn.functional.pixel_shuffle(x, have) if have > 1 else x
    return nn.functional.pixel_unshuffle(x, want) if want > 1 else x


class Unrolled(LiftModel):
    """LIFT data -> DANN initialiser -> K learned gradient steps with the matched A / A^T -> image.

    Args:
        geometry: the camera; ``image_size`` must be divisible by the U-net's ``multiple``.
        unet: the initialiser's U-net options (as :class:`~lift_dl.models.DANN`'s).
        stages: number of refinement stages K (0: the DANN alone).
        width: hidden channels of every stage CNN.
        layers: convolutions per stage CNN.
        fold: the stage CNNs run at 1/fold resolution on pixel-unshuffled channels (1: full
            resolution); ``image_size`` must be divisible by it.
        tv: 1: every stage also gets the smoothed-TV gradient of x as input (0: not).
        memory: state channels (at 1/fold resolution) the stages carry from one to the next (0: none).
        tv_stages: learned, spatially weighted TV-gradient steps after the stages (:class:`TVStage`; 0: none).
        tv_prox: n > 0: the TV stages are proximal steps, n dual iterations each (0: gradient steps).

    Shape:
        sinogram ``(..., V, B)`` or sensor line ``(..., sensor_length)`` -> ``(..., N, N)``.
    """

    kind = "unrolled"

    def __init__(self, geometry: LiftGeometry, unet: Mapping[str, Any] | None = None, **options: Any):
        super().__init__()
        self._unet_cfg, self._cfg = unet_config(unet), unrolled_config(options)
        net = UNet(**self._unet_cfg)
        net.check_size(geometry.image_size, geometry.image_size)
        if geometry.image_size % self._cfg["fold"]:
            raise ValueError(f"image_size {geometry.image_size} of geometry {geometry.name} is not divisible by "
                             f"model.unrolled.fold={self._cfg['fold']}")
        # the DANN's parts under the DANN's names: its checkpoint loads into them
        self.adjoint = AdjointLayer(geometry, fold=net.downscale)
        self.unet = net
        self.project = TiledForward(geometry, fold=self._cfg["fold"])
        self.stages = nn.ModuleList([_stage(self._cfg["width"], self._cfg["layers"], self._cfg["fold"],
                                            2 + self._cfg["tv"], self._cfg["memory"])
                                     for _ in range(self._cfg["stages"])])
        self.tv_stages = nn.ModuleList([TVStage(self._cfg["width"], self._cfg["layers"], self._cfg["fold"],
                                                self._cfg["tv_prox"])
                                        for _ in range(self._cfg["tv_stages"])])
        self._skip_stages = False
        self._keep_geometry()

    @contextmanager
    def initialiser_only(self, on: bool = True) -> Iterator["Unrolled"]:
        """Inside (``on``), the model returns its initialiser's output x0 and skips the stages:
        the warm-up phase of training (``trainer.initialiser_fraction``)."""
        before, self._skip_stages = self._skip_stages, bool(on)
        try:
            yield self
        finally:
            self._skip_stages = before

    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild the model: ``Unrolled.from_config(model.config())``."""
        return {"name": self.kind, "geometry": self.geometry.to_dict(), "unet": dict(self._unet_cfg),
                "unrolled": dict(self._cfg)}

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "Unrolled":
        return cls(LiftGeometry.from_dict(cfg["geometry"]), unet=cfg.get("unet"), **dict(cfg.get("unrolled") or {}))

    def _forward(self, data: torch.Tensor) -> torch.Tensor:
        # x stays pixel-unshuffled by the stage fold f from the U-net's output to the end: A
        # takes and A^T gives that layout directly, so a stage adds no shuffle or transpose
        d, f = self.adjoint.fold, self._cfg["fold"]
        y = self.adjoint.to_sinogram(data)                               # (M, V, B)
        b = self.adjoint.back_project(y)                                 # c A^T y, folded when d > 1
        b = b.unsqueeze(1) if d == 1 else b
        scale = b.abs().mean(dim=(-3, -2, -1), keepdim=True)             # (M, 1, 1, 1); 0: all-zero data
        s = torch.where(scale > 0, scale, torch.ones_like(scale))
        x = _refold(self.unet(b / s, folded=d > 1, unfold=False), d, f)  # (M, f*f, N/f, N/f), normalised
        y = y / s[..., 0]
        m = self._cfg["memory"]
        mem = x.new_zeros(x.shape[0], m, *x.shape[-2:]) if m else None  # (M, memory, N/f, N/f)
        for stage in ([] if self._skip_stages else self.stages):
            inputs = [x, self._data_gradient(x, y)]
            if self._cfg["tv"]:
                inputs.append(_refold(smooth_tv_gradient(_refold(x, f, 1), TV_EPS), 1, f))
            if m:
                inputs.append(mem)
            update = stage(torch.cat(inputs, dim=1))
            x = x + (update[:, :f * f] if m else update)
            if m:
                mem = mem + update[:, f * f:]
        for stage in ([] if self._skip_stages else self.tv_stages):
            x = stage(x, self._data_gradient(x, y))
        x = nn.functional.pixel_shuffle(x, f) if f > 1 else x
        return x[:, 0] * scale[:, 0]

    def _data_gradient(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """c A^T (A x - y) in x's layout (M, f*f, N/f, N/f), for x and y in normalised units."""
        d, f = self.adjoint.fold, self._cfg["fold"]
        r = self.adjoint.back_project(self.project(x if f > 1 else x[:, 0]) - y)
        return _refold(r.unsqueeze(1) if d == 1 else r, d, f)

    def _load_from_state_dict(self, state_dict, prefix, *args):
        # weights saved before the stages kept x folded: their Sequential began with a PixelUnshuffle
        if self._cfg["fold"] > 1 and prefix + "stages.0.1.weight" in state_dict:
            for k in [k for k in state_dict if k.startswith(prefix + "stages.")]:
                stage, index, rest = k[len(prefix) + 7:].split(".", 2)
                state_dict[f"{prefix}stages.{stage}.{int(index) - 1}.{rest}"] = state_dict.pop(k)
        super()._load_from_state_dict(state_dict, prefix, *args)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in {**self._cfg, "unet": self._unet_cfg}.items())
