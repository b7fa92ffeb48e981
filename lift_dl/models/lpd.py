"""Learned primal-dual reconstruction (Adler & Oektem, IEEE TMI 2018) for LIFT.

K stages, each applying the camera's exact A and A^T. Stage k updates a dual state
``h`` (in sinogram space) from ``(h, A f, y)`` with a small CNN along the bins, then
the primal state ``f`` (the image and memory channels) from ``(f, A^T h)`` with a small
CNN that runs on pixel-unshuffled channels (``fold``), like ``model=dann_fast``.

A and A^T are :class:`~lift_dl.operator.TiledForward` and
:class:`~lift_dl.operator.TiledAdjoint` (matmul, gather, scatter-add, reshapes), so the
whole model exports to ONNX with no sparse op. As in the DANN the data are divided by
the per-frame scale ``s`` of the calibrated back-projection and the output multiplied
back: ``LPD(k y) = k LPD(y)`` for ``k > 0``.
"""
from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import nn

from ..geometry import LiftGeometry
from ..operator import LiftOperator, TiledForward
from .adjoint import AdjointLayer
from .base import LiftModel, integer_options

LPD_OPTIONS = {"stages": 5, "width": 32, "primal_channels": 1, "dual_channels": 4, "fold": 4, "dual_kernel": 5}


def lpd_config(options: Mapping[str, Any] | None) -> dict[str, int]:
    """Every LPD option, the given ones over the defaults; raises on unknown or bad values."""
    out = integer_options("LPD", options, LPD_OPTIONS)
    if out["dual_kernel"] % 2 == 0:
        raise ValueError(f"LPD dual_kernel must be odd, got {out['dual_kernel']}")
    return out


def _cnn(conv, c_in: int, width: int, c_out: int, kernel) -> nn.Sequential:
    """conv - ReLU - conv - ReLU - conv; the last layer starts small (each stage starts near identity)."""
    pad = tuple(k // 2 for k in kernel)
    net = nn.Sequential(conv(c_in, width, kernel, padding=pad), nn.ReLU(inplace=True),
                        conv(width, width, kernel, padding=pad), nn.ReLU(inplace=True),
                        conv(width, c_out, kernel, padding=pad))
    with torch.no_grad():
        net[-1].weight.mul_(0.1)
        net[-1].bias.zero_()
    return net


class LPD(LiftModel):
    """LIFT data -> K learned primal-dual stages with the matched A / A^T -> image.

    Args:
        geometry: the camera; ``image_size`` must be divisible by ``fold``.
        stages: number of primal-dual iterations K.
        width: channels of the hidden layers of every CNN.
        primal_channels: image-space state channels (channel 0 is the image).
        dual_channels: sinogram-space state channels (channel 0 is back-projected).
        fold: pixel-unshuffle factor at which the primal CNNs run.
        dual_kernel: length of the dual CNNs' kernels along the bins.

    Shape:
        sinogram ``(..., V, B)`` or sensor line ``(..., sensor_length)`` -> ``(..., N, N)``.
    """

    kind = "lpd"

    def __init__(self, geometry: LiftGeometry, **options: Any):
        super().__init__()
        self._cfg = lpd_config(options)
        c = self._cfg
        n, f = geometry.image_size, c["fold"]
        if n % f:
            raise ValueError(f"image_size {n} of geometry {geometry.name} is not divisible by model.fold={f}")
        self.adjoint = AdjointLayer(geometry, fold=f)                    # A^T into the folded image
        self.project = TiledForward(geometry, fold=f)                     # A from it
        ones = torch.ones(1, n, n, dtype=torch.float64)
        # A scaled so that A 1 has mean 1, A^T by the inverse (the pair keeps c * A^T A)
        self.data_scale = float(1.0 / LiftOperator(geometry).A(ones).mean())
        p, d, w = c["primal_channels"], c["dual_channels"], c["width"]
        self.dual = nn.ModuleList([_cnn(nn.Conv2d, d + 2, w, d, (1, c["dual_kernel"])) for _ in range(c["stages"])])
        self.primal = nn.ModuleList([_cnn(nn.Conv2d, (p + 1) * f * f, w, p * f * f, (3, 3))
                                     for _ in range(c["stages"])])
        self._keep_geometry()

    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild the model: ``LPD.from_config(model.config())``."""
        return {"name": self.kind, "geometry": self.geometry.to_dict(), "lpd": dict(self._cfg)}

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "LPD":
        return cls(LiftGeometry.from_dict(cfg["geometry"]), **dict(cfg.get("lpd") or {}))

    def _forward(self, data: torch.Tensor) -> torch.Tensor:
        g, c = self.geometry, self._cfg
        ff = c["fold"] ** 2                                              # channels of one folded image
        y = self.adjoint.to_sinogram(data)                               # (M, V, B)
        back = self.adjoint.back_project(y)                              # c A^T y, (M, ff, N/fold, N/fold)
        scale = back.abs().mean(dim=(-3, -2, -1), keepdim=True)          # (M, 1, 1, 1); 0: all-zero data
        s = torch.where(scale > 0, scale, torch.ones_like(scale))
        y = (y * self.data_scale / s[..., 0]).unsqueeze(1)               # (M, 1, V, B)
        f = (back / s).repeat(1, c["primal_channels"], 1, 1)             # (M, p * ff, N/fold, N/fold)
        h = y.new_zeros(y.shape[0], c["dual_channels"], g.n_views, g.n_bins)
        for dual, primal in zip(self.dual, self.primal):
            fp = self.project(f[:, :ff]).unsqueeze(1) * self.data_scale
            h = h + dual(torch.cat([h, fp, y], dim=1))
            bp = self.adjoint.back_project(h[:, 0]) / self.data_scale
            f = f + primal(torch.cat([f, bp], dim=1))
        return nn.functional.pixel_shuffle(f[:, :ff], c["fold"]) * scale

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self._cfg.items())
