"""Wall cubes from LIFT data: the per-time-bin reconstruction of the wall, batched and streamed
through :mod:`lift_dl.infer` (FISTA-TV, FBP, or the wall-cube DANN of ``experiment=nlos_wall``
run by onnxruntime or torch). Apart from :mod:`lift_dl.nlos.wall` (the camera and its frames),
so the data sources can render wall frames without importing the reconstruction backends.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..geometry import LiftGeometry
from .wall import frames_to_wall


def dann_backend(model) -> str:
    """The :mod:`lift_dl.infer` backend that runs a wall-cube DANN file: ``onnx`` for an
    exported ``.onnx``, ``torch`` for a training checkpoint (``.ckpt``/``.pt``)."""
    if model is None:
        raise ValueError("the DANN wall needs --model: an exported .onnx or a training checkpoint .ckpt")
    suffix = Path(str(model)).suffix.lower()
    if suffix not in (".onnx", ".ckpt", ".pt"):
        raise ValueError(f"--model {model} must be an exported .onnx or a training checkpoint .ckpt/.pt")
    if not Path(str(model)).is_file():
        raise FileNotFoundError(f"--model {model} does not exist")
    return "onnx" if suffix == ".onnx" else "torch"


def reconstruct_wall(y, geometry: LiftGeometry, *, method: str = "fista", weight: float = 0.02,
                     iterations: int = 50, chunk: int = 64, measured=None, support=None, model=None,
                     progress: bool = False) -> np.ndarray:
    """Wall cube (X, Y, T) float32 from LIFT measurements (T, V, B), per time bin, streamed in
    chunks of ``chunk`` bins through :func:`lift_dl.infer.make_reconstructor` (FISTA-TV by
    default; ``method`` is any registered backend, e.g. ``"fbp"``, or ``"dann"``: the wall-cube
    DANN ``model`` (``.onnx`` or ``.ckpt``), whose camera must be ``geometry``).

    Bins whose measurements are all zero (no photon: most of a simulated cube) give the zero
    frame without running the backend; that is every backend's own answer (FISTA from x = 0
    stays there, the DANN maps zero to zero), so only the time is saved."""
    from ..infer import make_reconstructor
    options = dict(reg="tv", weight=weight, iterations=iterations) if method == "fista" else {}
    if method == "dann":                 # onnxruntime on as many threads as torch (FISTA) uses
        method = dann_backend(model)
        options = {"model": str(model), **({"threads": torch.get_num_threads()} if method == "onnx" else {})}
    rec = make_reconstructor(method, geometry, chunk=chunk, measured=measured, support=support,
                             progress=progress, **options)
    y = y.numpy() if isinstance(y, torch.Tensor) else np.asarray(y)
    rec.frame_kind(y.shape)              # a clear error for data of another camera, before anything runs
    lit = np.flatnonzero(y.reshape(y.shape[0], -1).any(1))   # NaN counts as light: the backend refuses it
    n = geometry.image_size
    frames = np.zeros((y.shape[0], n, n), np.float32)
    if lit.size:
        frames[lit] = rec(y[lit])
    return frames_to_wall(frames)
