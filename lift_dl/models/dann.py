"""Deep adjoint neural network (Supplementary Note 8): data -> A^T -> U-net -> image."""
from __future__ import annotations

import inspect
from typing import Any, Mapping

import torch
from torch import nn

from ..geometry import LiftGeometry
from .adjoint import AdjointLayer
from .base import LiftModel
from .unet import UNet


UNET_OPTIONS = ("depth", "base_width", "residual", "downscale", "stem_kernel", "head_kernel")


def unet_config(unet: Mapping[str, Any] | None) -> dict[str, Any]:
    """Every U-net option of a DANN, the given ones over :class:`UNet`'s defaults."""
    unet = dict(unet or {})
    unknown = sorted(set(unet) - set(UNET_OPTIONS))
    if unknown:
        raise ValueError(f"unknown U-net option(s) {unknown}; known: {list(UNET_OPTIONS)}")
    defaults = inspect.signature(UNet).parameters
    return {k: unet.get(k, defaults[k].default) for k in UNET_OPTIONS}


class DANN(LiftModel):
    """LIFT data -> :class:`AdjointLayer` -> :class:`UNet` -> image.

    The model stores its geometry: the state dict's ``geometry_record`` holds the
    geometry dict and fingerprint, and loading weights made for another camera raises.

    Args:
        geometry: the camera the model reconstructs for.
        unet: keyword arguments of :class:`UNet` (``depth``, ``base_width``, ``residual``,
            ``downscale``, ``stem_kernel``, ``head_kernel``).
        learn_view_weights: see :class:`AdjointLayer`.

    Shape:
        sinogram ``(..., V, B)`` or sensor line ``(..., sensor_length)`` -> ``(..., N, N)``.
    """

    kind = "dann"

    def __init__(self, geometry: LiftGeometry, unet: Mapping[str, Any] | None = None,
                 learn_view_weights: bool = False, *, channels: int = 1):
        super().__init__()
        self._unet_cfg = unet_config(unet)
        net = UNet(**self._unet_cfg, in_channels=channels, out_channels=channels)   # channels: a FocalDANN's planes
        n = geometry.image_size
        # A grid the U-net cannot halve often enough (a calibrated camera's 180 or 182) is
        # zero-padded to the next multiple and cropped back: padding keeps every pixel of
        # the field of view (cropping would cut the disc the lenslets see), and the pad
        # lies outside that disc, where the image is zero anyway.
        self.padded_size = -(-n // net.multiple) * net.multiple
        fold = net.downscale if self.padded_size == n else 1
        # adjoint first: the parameter order (and so optimizer state) stays that of earlier versions
        self.adjoint = AdjointLayer(geometry, learn_view_weights=learn_view_weights, fold=fold)
        self.unet = net
        self._learn_view_weights = bool(learn_view_weights)
        self._keep_geometry()

    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild the model: ``DANN.from_config(model.config())``."""
        return {"geometry": self.geometry.to_dict(), "unet": dict(self._unet_cfg),
                "learn_view_weights": self._learn_view_weights}

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "DANN":
        return cls(LiftGeometry.from_dict(cfg["geometry"]), unet=cfg.get("unet"),
                   learn_view_weights=bool(cfg.get("learn_view_weights", False)))

    def _forward(self, data: torch.Tensor) -> torch.Tensor:
        b = self.adjoint.back_project(self.adjoint.to_sinogram(data))     # pixel-unshuffled when the U-net downscales
        return self._scaled_net(b.unsqueeze(1) if self.adjoint.fold == 1 else b)

    def _scaled_net(self, b: torch.Tensor) -> torch.Tensor:
        """``s * U(b / s)``, ``s`` the per-frame mean ``|b|`` (:meth:`AdjointLayer.normalise`), on
        the back-projection ``b`` (M, C, N, N) or its unshuffled form (see :meth:`_net`) -> (M, C, N, N)."""
        n = self.geometry.image_size
        if self.padded_size != n and torch.onnx.is_in_onnx_export():
            # the same function with the padding and the pixel (un)shuffles folded into the U-net's first
            # and last layers, the division by s after the first and the product with s into the last
            # (UNet.forward_padded): less onnxruntime CPU per frame, but 16-22 % more in eager torch
            # (training and eval, 1 thread: docs/capture.md), which keeps the padded copy
            lo = (self.padded_size - n) // 2
            return self.unet.forward_padded(b, lo, self.padded_size - n - lo, scale=self.adjoint.scale(b))
        z, s = self.adjoint.normalise(b)
        return self._net(z) * s

    def _net(self, z: torch.Tensor) -> torch.Tensor:
        """The U-net on the normalised back-projection ``z`` (M, C, N, N), or pixel-unshuffled
        (M, C * f * f, N/f, N/f) when the grid needs no padding; -> (M, C, N, N)."""
        n = self.geometry.image_size
        if self.padded_size != n:
            lo = (self.padded_size - n) // 2
            z = nn.functional.pad(z, (lo, self.padded_size - n - lo) * 2)
            return self.unet(z)[..., lo:lo + n, lo:lo + n]
        return self.unet(z, folded=self.adjoint.fold > 1)
