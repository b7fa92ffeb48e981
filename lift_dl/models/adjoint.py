"""The DANN's first stage: fixed, matched back-projection with photon-level normalisation."""
from __future__ import annotations

import math

import torch
from torch import nn

from ..geometry import LiftGeometry
from ..operator import LiftOperator, TiledAdjoint


def nonzero(s: torch.Tensor) -> torch.Tensor:
    """``s`` with its zeros replaced by 1: the divisor of a normalisation by ``s`` (0 / 1 = 0)."""
    return torch.where(s > 0, s, torch.ones_like(s))


class AdjointLayer(nn.Module):
    """Back-project LIFT data with the exact ``A^T`` and normalise it.

    The back-projection is calibrated by a fixed geometry constant ``c``
    (``c * A^T A 1`` has mean 1, so ``b = c * A^T y`` is on the image's scale) and
    then divided by its per-sample mean absolute value ``s``. The network after it
    sees ``z = b / s`` whatever the photon level, and multiplies its output back by
    ``s``: the DANN is then positively homogeneous, ``DANN(k y) = k DANN(y)`` for
    ``k > 0``. An all-zero input gives ``s = 0`` and ``z = 0``.

    ``A^T`` is :class:`~lift_dl.operator.TiledAdjoint` (gather, batched matmul,
    reshapes), so the layer exports to ONNX.

    Args:
        geometry: the camera.
        learn_view_weights: learn a positive weight per view applied to the sinogram
            before ``A^T`` (initialised to 1); off by default, ``A^T`` is then fixed.
        fold: give ``z`` pixel-unshuffled by this factor (the input of a U-net with
            ``downscale=fold``).

    Shape:
        - Input: sinogram ``(..., V, B)`` or raw sensor line ``(..., sensor_length)``.
        - Output: ``(z, s)`` with ``z`` ``(M, 1, N, N)`` (M = product of the leading
          dims), or ``(M, fold**2, N/fold, N/fold)``, and ``s`` ``(M, 1, 1, 1)``.
    """

    def __init__(self, geometry: LiftGeometry, learn_view_weights: bool = False, fold: int = 1):
        super().__init__()
        if not isinstance(geometry, LiftGeometry):
            raise TypeError(f"AdjointLayer needs a LiftGeometry, got {type(geometry).__name__}")
        self.geometry = geometry
        op = LiftOperator(geometry)
        ones = torch.ones(geometry.image_size, geometry.image_size, dtype=torch.float64)
        self.calibration = float(1.0 / op.A_adjoint(op.A(ones)).mean())
        self.transpose = TiledAdjoint(geometry, fold=fold, scale=self.calibration)     # c in its blocks
        s_index, s_weight = geometry.sensor_table()
        self.register_buffer("sensor_index", torch.from_numpy(s_index), persistent=False)
        self.register_buffer("sensor_weight", torch.from_numpy(s_weight).float(), persistent=False)
        self.view_logits = nn.Parameter(torch.zeros(geometry.n_views)) if learn_view_weights else None

    @property
    def fold(self) -> int:
        """Pixel-unshuffle factor of ``z`` (1: the image)."""
        return self.transpose.fold

    def describe_input(self) -> str:
        g = self.geometry
        return (f"a sinogram (..., {g.n_views}, {g.n_bins}) or a sensor line (..., {g.sensor_length}) "
                f"for geometry {g.name} ({g.fingerprint()})")

    def to_sinogram(self, data: torch.Tensor) -> torch.Tensor:
        """Sinogram ``(M, V, B)`` from either input form (see class doc)."""
        g = self.geometry
        if not isinstance(data, torch.Tensor) or not data.is_floating_point():
            raise ValueError(f"expected a floating-point tensor, {self.describe_input()}; "
                             f"got {type(data).__name__} {getattr(data, 'dtype', '')}")
        if data.dim() >= 2 and tuple(data.shape[-2:]) == (g.n_views, g.n_bins):
            return data.reshape(-1, g.n_views, g.n_bins)
        if data.dim() >= 1 and data.shape[-1] == g.sensor_length:
            line = data.reshape(-1, g.sensor_length)
            return (line[:, self.sensor_index] * self.sensor_weight.to(line.dtype)).sum(-1)
        raise ValueError(f"expected {self.describe_input()}, got shape {tuple(data.shape)}")

    def back_project(self, sino: torch.Tensor) -> torch.Tensor:
        """Calibrated back-projection ``c * A^T (w * y)``: ``(M, V, B)`` -> ``(M, N, N)``,
        or pixel-unshuffled ``(M, fold**2, N/fold, N/fold)`` (see :class:`TiledAdjoint`)."""
        if self.view_logits is not None:
            sino = sino * (nn.functional.softplus(self.view_logits) / math.log(2.0))[:, None]
        return self.transpose(sino)

    def forward(self, data: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b = self.back_project(self.to_sinogram(data))
        return self.normalise(b.unsqueeze(1) if self.fold == 1 else b)

    @staticmethod
    def normalise(b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(z, s)``: ``b`` (M, C, H, W) over its per-sample mean absolute value ``s`` (M, 1, 1, 1)."""
        s = AdjointLayer.scale(b)
        return b / nonzero(s), s

    @staticmethod
    def scale(b: torch.Tensor) -> torch.Tensor:
        """The per-sample mean absolute value ``s`` (M, 1, 1, 1) of ``b`` (M, C, H, W)."""
        return b.abs().mean(dim=(-3, -2, -1), keepdim=True)

    def extra_repr(self) -> str:
        g = self.geometry
        return (f"{g.name}: N={g.image_size}, views={g.n_views}, bins={g.n_bins}, "
                f"learn_view_weights={self.view_logits is not None}")
