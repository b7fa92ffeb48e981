"""Learned backends of :class:`Reconstructor`: the DANN through onnxruntime or torch."""
from __future__ import annotations

import numpy as np
import torch

from ..geometry import LiftGeometry
from .reconstructor import Reconstructor, register_backend


def _same_camera(model_geometry: LiftGeometry, geometry: LiftGeometry | None, source: str) -> LiftGeometry:
    if geometry is not None and geometry.fingerprint() != model_geometry.fingerprint():
        raise ValueError(f"{source} was made for geometry {model_geometry.name} ({model_geometry.fingerprint()}), "
                         f"the data are for {geometry.name} ({geometry.fingerprint()}): "
                         f"{model_geometry.differences(geometry)}")
    return model_geometry


@register_backend("onnx")
class OnnxReconstructor(Reconstructor):
    """An exported DANN (``.onnx``) run by onnxruntime (CUDA where installed, else CPU).

    Args:
        model: path of the exported model (its metadata sets the geometry), or an opened
            :class:`~lift_dl.export.OnnxModel`.
        geometry: the data's camera, checked against the model's (optional).
        threads: onnxruntime intra-op threads (0: its default) of a model opened from a path.
        **common: see :class:`Reconstructor` (``chunk`` sets the frames per run).
    """

    def __init__(self, geometry: LiftGeometry | None = None, *, model, threads: int = 0, **common):
        from ..export import OnnxModel
        self.model = model if isinstance(model, OnnxModel) else OnnxModel(str(model), threads=threads)
        super().__init__(_same_camera(self.model.geometry, geometry, self.model.path), **common)

    def solve(self, y: torch.Tensor) -> torch.Tensor:
        data = y if self.model.layout == "sinogram" else self.geometry.sinogram_to_sensor(y)
        return torch.from_numpy(self.model(data.numpy().astype(np.float32, copy=False)))


@register_backend("torch")
class TorchReconstructor(Reconstructor):
    """A DANN training checkpoint (a path, or the model :func:`~lift_dl.train.checkpoints.load_model`
    gave) run by eager torch (on ``device``)."""

    def __init__(self, geometry: LiftGeometry | None = None, *, model, device: str = "cpu", **common):
        from ..train.checkpoints import load_model
        self.device = torch.device(device)
        source = "the given model" if isinstance(model, torch.nn.Module) else str(model)
        self.model = (model.to(self.device) if isinstance(model, torch.nn.Module)
                      else load_model(model, map_location=self.device))
        super().__init__(_same_camera(self.model.geometry, geometry, source), **common)

    def solve(self, y: torch.Tensor) -> torch.Tensor:
        return self.model(y.to(self.device, torch.float32)).cpu()
