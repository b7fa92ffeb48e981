"""Deep adjoint neural network (Supplementary Note 8): data -> A^T -> U-net -> image."""
from __future__ import annotations

import inspect
import json
import warnings
from typing import Any, Mapping

import torch
from torch import nn

from ..geometry import LiftGeometry
from .adjoint import AdjointLayer
from .unet import UNet


UNET_OPTIONS = ("depth", "base_width", "residual", "downscale")


def unet_config(unet: Mapping[str, Any] | None) -> dict[str, Any]:
    """Every U-net option of a DANN, the given ones over :class:`UNet`'s defaults."""
    unet = dict(unet or {})
    unknown = sorted(set(unet) - set(UNET_OPTIONS))
    if unknown:
        raise ValueError(f"unknown U-net option(s) {unknown}; known: {list(UNET_OPTIONS)}")
    defaults = inspect.signature(UNet).parameters
    return {k: unet.get(k, defaults[k].default) for k in UNET_OPTIONS}


def _tracing() -> bool:
    """True while the graph is traced or exported (data-dependent checks are skipped)."""
    return torch.jit.is_tracing() or torch.onnx.is_in_onnx_export() or torch.compiler.is_compiling()


class DANN(nn.Module):
    """LIFT data -> :class:`AdjointLayer` -> :class:`UNet` -> image.

    The model stores its geometry: the state dict's ``geometry_record`` holds the
    geometry dict and fingerprint, and loading weights made for another camera raises.

    Args:
        geometry: the camera the model reconstructs for.
        unet: keyword arguments of :class:`UNet` (``depth``, ``base_width``, ``residual``,
            ``downscale``).
        learn_view_weights: see :class:`AdjointLayer`.

    Shape:
        sinogram ``(..., V, B)`` or sensor line ``(..., sensor_length)`` -> ``(..., N, N)``.
    """

    def __init__(self, geometry: LiftGeometry, unet: Mapping[str, Any] | None = None,
                 learn_view_weights: bool = False):
        super().__init__()
        self._unet_cfg = unet_config(unet)
        net = UNet(**self._unet_cfg)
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
        self.register_buffer("geometry_record", self._geometry_record())

    @property
    def geometry(self) -> LiftGeometry:
        return self.adjoint.geometry

    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild the model: ``DANN.from_config(model.config())``."""
        return {"geometry": self.geometry.to_dict(), "unet": dict(self._unet_cfg),
                "learn_view_weights": self._learn_view_weights}

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "DANN":
        return cls(LiftGeometry.from_dict(cfg["geometry"]), unet=cfg.get("unet"),
                   learn_view_weights=bool(cfg.get("learn_view_weights", False)))

    @classmethod
    def from_checkpoint(cls, path, map_location="cpu") -> "DANN":
        """The model (eval mode) from a training checkpoint (see :mod:`lift_dl.train.checkpoints`)."""
        from ..train.checkpoints import load_model
        return load_model(path, map_location=map_location)

    def forward(self, data: torch.Tensor) -> torch.Tensor:
        """Reconstruct images from LIFT data.

        Args:
            data: sinograms ``(..., V, B)`` or sensor lines ``(..., sensor_length)`` of this
                model's geometry, in any intensity unit: the back-projection is divided by its
                per-frame mean ``|A^T y|`` and the output multiplied back by it, so
                ``model(c * y) == c * model(y)`` for ``c > 0`` and zero frames give zero.

        Returns:
            images ``(..., N, N)``. NaN or Inf in ``data`` raises ValueError.
        """
        if _tracing():
            # The branches below depend only on the static trailing dims.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                return self._forward(data)
        if isinstance(data, torch.Tensor) and data.is_floating_point() and not bool(torch.isfinite(data).all()):
            raise ValueError(f"DANN input contains NaN or Inf ({self.adjoint.describe_input()})")
        return self._forward(data)

    def _forward(self, data: torch.Tensor) -> torch.Tensor:
        z, s = self.adjoint(data)                 # pixel-unshuffled when the U-net downscales
        n = self.geometry.image_size
        if self.padded_size != n:
            lo = (self.padded_size - n) // 2
            z = nn.functional.pad(z, (lo, self.padded_size - n - lo) * 2)
            x = self.unet(z)[..., lo:lo + n, lo:lo + n] * s
        else:
            x = self.unet(z, folded=self.adjoint.fold > 1) * s
        lead = data.shape[:-2] if tuple(data.shape[-2:]) == (self.geometry.n_views, self.geometry.n_bins) \
            else data.shape[:-1]
        return x.reshape(*lead, n, n)

    # The geometry travels with the weights as a uint8 buffer holding its JSON (a
    # tensor, so tracing exporters accept the state dict) and is checked on loading.
    def _geometry_record(self) -> torch.Tensor:
        text = json.dumps({"geometry": self.geometry.to_dict(), "fingerprint": self.geometry.fingerprint()},
                          sort_keys=True)
        return torch.tensor(list(text.encode()), dtype=torch.uint8)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, *args):
        key = prefix + "geometry_record"
        if key in state_dict:
            check_geometry_record(state_dict[key], self.geometry)
            state_dict[key] = self.geometry_record  # same camera: keep this model's own record
        elif strict:
            raise ValueError("these weights carry no DANN geometry record; they were not saved by a LIFT-DL DANN")
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, *args)


def read_geometry_record(record: torch.Tensor) -> dict[str, Any]:
    """``{"geometry": dict, "fingerprint": str}`` from a DANN's ``geometry_record`` buffer."""
    try:
        return json.loads(bytes(record.to(torch.uint8).tolist()).decode())
    except (ValueError, UnicodeDecodeError) as err:
        raise ValueError(f"the DANN geometry record is unreadable ({err}); the weights are corrupt "
                         "or were not saved by LIFT-DL") from None


def check_geometry_record(record: torch.Tensor, geometry: LiftGeometry) -> None:
    """Raise ValueError unless the record describes ``geometry``."""
    got = read_geometry_record(record)
    if got.get("fingerprint") != geometry.fingerprint():
        other = got.get("geometry", {}).get("name", "?")
        raise ValueError(f"these DANN weights were trained for geometry {other} ({got.get('fingerprint')}), "
                         f"this model is for {geometry.name} ({geometry.fingerprint()})")
