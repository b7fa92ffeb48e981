"""Learned backends of :class:`Reconstructor`: the DANN through onnxruntime or torch."""
from __future__ import annotations

import copy

import numpy as np
import torch

from ..geometry import LiftGeometry
from .reconstructor import Reconstructor, _check_factor, register_backend


def _same_camera(model_geometry: LiftGeometry, geometry: LiftGeometry | None, source: str) -> LiftGeometry:
    if geometry is not None and geometry.fingerprint() != model_geometry.fingerprint():
        raise ValueError(f"{source} was made for geometry {model_geometry.name} ({model_geometry.fingerprint()}), "
                         f"the data are for {geometry.name} ({geometry.fingerprint()}): "
                         f"{model_geometry.differences(geometry)}")
    return model_geometry


def _planes(rec: Reconstructor, offsets, shears, focal: bool, source: str) -> None:
    """Set ``rec.plane_offsets`` (D, V) and ``rec.plane_shears`` (D,) of a focal-stack DANN (None
    for a single-plane one); refuse a focal model where one image per frame is asked for."""
    rec.plane_offsets = None if offsets is None else np.asarray(offsets, dtype=np.float64)
    rec.plane_shears = None if shears is None else np.asarray(shears, dtype=np.float64)
    if offsets is None:
        return
    if not focal:
        raise ValueError(f"{source} is a focal-stack DANN ({len(shears)} planes at shears "
                         f"{np.round(shears, 3).tolist()}): it gives a focal stack per frame, for `lift depth "
                         "--method onnx|torch --model`, not one image per frame")
    if rec.refine or rec.psf is not None or rec.skip_dark:
        raise ValueError(f"{source} is a focal-stack DANN: refine, psf and skip_dark do not apply to its stacks")


@register_backend("onnx")
class OnnxReconstructor(Reconstructor):
    """An exported DANN (``.onnx``) run by onnxruntime (CUDA where installed, else CPU).

    Args:
        model: path of the exported model (its metadata sets the geometry), or an opened
            :class:`~lift_dl.export.OnnxModel`.
        geometry: the data's camera, checked against the model's (optional).
        threads: onnxruntime intra-op threads (0: its default) of a model opened from a path.
        focal: accept a focal-stack DANN (frames -> (T, D, N, N)); the light-field path does.
        **common: see :class:`Reconstructor` (``chunk`` sets the frames per run).
    """

    def __init__(self, geometry: LiftGeometry | None = None, *, model, threads: int = 0, focal: bool = False,
                 **common):
        from ..export import OnnxModel
        self.model = model if isinstance(model, OnnxModel) else OnnxModel(str(model), threads=threads)
        super().__init__(_same_camera(self.model.geometry, geometry, self.model.path), **common)
        _planes(self, self.model.offsets, self.model.shears, focal, self.model.path)

    def solve(self, y: torch.Tensor) -> torch.Tensor:
        data = y if self.model.layout == "sinogram" else self.geometry.sinogram_to_sensor(y)
        return torch.from_numpy(self.model(data.numpy().astype(np.float32, copy=False)))

    def widened(self, factor: int) -> "OnnxReconstructor":
        """This reconstructor on a session with ``factor`` times its intra-op threads (the same
        graph: the same images to float rounding); itself for a factor of 1 or onnxruntime's
        default thread count (0)."""
        factor = _check_factor(factor)
        if factor == 1 or not self.model.threads:
            return self
        wide = copy.copy(self)
        wide.model = self.model.with_threads(self.model.threads * factor)
        return wide


@register_backend("torch")
class TorchReconstructor(Reconstructor):
    """A DANN training checkpoint (a path, or the model :func:`~lift_dl.train.checkpoints.load_model`
    gave) run by eager torch (on ``device``); ``focal`` as :class:`OnnxReconstructor`."""

    def __init__(self, geometry: LiftGeometry | None = None, *, model, device: str = "cpu", focal: bool = False,
                 **common):
        from ..train.checkpoints import load_model
        self.device = torch.device(device)
        source = "the given model" if isinstance(model, torch.nn.Module) else str(model)
        self.model = (model.to(self.device) if isinstance(model, torch.nn.Module)
                      else load_model(model, map_location=self.device))
        super().__init__(_same_camera(self.model.geometry, geometry, source), **common)
        _planes(self, self.model.offsets, self.model.shears, focal, source)

    def solve(self, y: torch.Tensor) -> torch.Tensor:
        return self.model(y.to(self.device, torch.float32)).cpu()
