"""The focal-stack DANN: a frame's D refocused back-projections in, its D focal planes out,
in one U-net pass (instead of D single-plane DANN passes)."""
from __future__ import annotations

import json
from typing import Any, Mapping

import numpy as np
import torch

from ..geometry import LiftGeometry
from .dann import DANN


def shift_taps(offsets, n_bins: int, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """The two-tap linear interpolation ``y'[..., v, b] = y[..., v, b + o_v]``, zeros outside,
    as indices into the bins padded by one zero at either end and their weights.

    offsets (..., V) -> index (..., V, B, 2) int64 in 0..B+1, weight (..., V, B, 2) ``dtype``
    (zero where a tap falls off the ends)."""
    o = torch.as_tensor(np.asarray(offsets, dtype=np.float64), dtype=dtype)
    pos = torch.arange(n_bins, dtype=dtype) + o[..., None]                     # (..., V, B)
    lo = torch.floor(pos).long()
    frac = pos - lo.to(dtype)
    j = torch.stack([lo + 1, lo + 2], -1)                                      # [k] = y[k - 1]
    inside = ((j >= 0) & (j <= n_bins + 1)).to(dtype)
    return j.clamp(0, n_bins + 1), torch.stack([1 - frac, frac], -1) * inside


class FocalDANN(DANN):
    """A DANN for a whole focal stack: the data are shifted to each of the D planes
    (``y_d[v, b] = y[v, b + o_dv]``, :func:`shift_taps`, as the single-plane DANN's shift-mode
    refocus does), back-projected with the same fixed ``A^T``, normalised by one per-frame
    scale (the mean ``|A^T y_d|`` over all planes, so ``model(k y) = k model(y)`` still holds)
    and mapped by one U-net with D input and D output channels to the D planes.

    Trained by distillation from a single-plane DANN (:mod:`lift_dl.lightfield.distil`); its
    planes are fixed: ``offsets`` (D, V) bins per view, ``shears`` (D,) their labels (the
    shears the capture path asks for), both in the ONNX metadata so a stack of other planes
    is refused.

    Args:
        geometry: the camera the data come from (the teacher's).
        offsets: (D, V) per-plane, per-view bin offsets, D >= 2.
        shears: (D,) the planes' shears.
        unet: U-net options as :class:`DANN`.

    Shape:
        sinogram ``(..., V, B)`` or sensor line ``(..., sensor_length)`` -> ``(..., D, N, N)``.
    """

    kind = "focal_dann"

    def __init__(self, geometry: LiftGeometry, offsets, shears, unet: Mapping[str, Any] | None = None):
        offsets = np.asarray(offsets, dtype=np.float64)
        shears = np.asarray(shears, dtype=np.float64)
        if offsets.ndim != 2 or offsets.shape[0] < 2 or offsets.shape[1] != geometry.n_views:
            raise ValueError(f"offsets must be (planes >= 2, views = {geometry.n_views}), got shape {offsets.shape}")
        if shears.shape != (offsets.shape[0],) or not (np.all(np.isfinite(shears)) and np.all(np.isfinite(offsets))):
            raise ValueError(f"shears must be {offsets.shape[0]} finite numbers, one per plane of the offsets, "
                             f"got {shears.tolist()}")
        super().__init__(geometry, unet, channels=offsets.shape[0])
        self.offsets, self.shears = offsets, shears
        v, n_bins, d = geometry.n_views, geometry.n_bins, offsets.shape[0]
        index, weight = shift_taps(offsets, n_bins)                            # (D, V, B, 2)
        # rows of the padded sinogram stored frames-last, (V * (B + 2), M): one gather of rows for
        # every (tap, view, bin, plane), rows of M frames (a gather of single numbers cost 14x more)
        index = index + torch.arange(v)[:, None, None] * (n_bins + 2)
        self.register_buffer("shift_index", index.permute(3, 1, 2, 0).reshape(-1), persistent=False)
        self.register_buffer("shift_weight", weight.permute(3, 1, 2, 0).reshape(2, v * n_bins, d, 1),
                             persistent=False)

    @property
    def planes(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def output_dims(self) -> tuple[int, ...]:
        return (self.planes,) + super().output_dims

    def config(self) -> dict[str, Any]:
        return {"name": "focal_dann", "geometry": self.geometry.to_dict(), "unet": dict(self._unet_cfg),
                "offsets": self.offsets.tolist(), "shears": self.shears.tolist()}

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "FocalDANN":
        return cls(LiftGeometry.from_dict(cfg["geometry"]), cfg["offsets"], cfg["shears"], unet=cfg.get("unet"))

    def export_metadata(self) -> dict[str, str]:
        return {"lift_dl.planes": json.dumps({"shears": self.shears.tolist(), "offsets": self.offsets.tolist()})}

    def refocused(self, data: torch.Tensor) -> torch.Tensor:
        """The data shifted to every plane, stored frames-last as ``A^T`` reads them:
        (M, V, B) sinograms -> (V * B, M * D) columns (column m * D + d: frame m at plane d)."""
        v, b = self.geometry.n_views, self.geometry.n_bins
        padded = torch.nn.functional.pad(data, (1, 1)).reshape(-1, v * (b + 2)).t()  # (V * (B + 2), M)
        taps = padded.index_select(0, self.shift_index).reshape(2, v * b, self.planes, -1)
        return (taps * self.shift_weight.to(data.dtype)).sum(0).transpose(1, 2).reshape(v * b, -1)

    def _forward(self, data: torch.Tensor) -> torch.Tensor:
        sino = self.adjoint.to_sinogram(data)
        b = self.adjoint.transpose.from_columns(self.refocused(sino), (sino.shape[0], self.planes))
        f, n = self.adjoint.fold, self.geometry.image_size                # (M, D, N, N), or folded (M * D, f * f, ...)
        if f > 1:
            b = b.reshape(-1, self.planes * f * f, n // f, n // f)        # plane-major channels
        return self._scaled_net(b)
