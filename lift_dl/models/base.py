"""What every learned LIFT reconstruction shares: its geometry travels with the weights,
its input is checked (not while exporting), and its output takes the input's leading dims."""
from __future__ import annotations

import json
import warnings
from typing import Any, Mapping

import torch
from torch import nn

from ..geometry import LiftGeometry


def _tracing() -> bool:
    """True while the graph is traced or exported (data-dependent checks are skipped)."""
    return torch.jit.is_tracing() or torch.onnx.is_in_onnx_export() or torch.compiler.is_compiling()


class LiftModel(nn.Module):
    """Base of the learned models (:class:`~lift_dl.models.DANN`, :class:`~lift_dl.models.LPD`).

    A subclass sets ``self.adjoint`` (an :class:`~lift_dl.models.AdjointLayer`, which
    reads both input forms), implements ``_forward`` ((M, V, B) or (M, L) data ->
    (M, ..., N, N)), ``config`` and ``from_config``, and calls :meth:`_keep_geometry`
    at the end of ``__init__``. The state dict's ``geometry_record`` holds the geometry
    dict and fingerprint; loading weights made for another camera raises.
    """

    kind = "model"
    #: a focal-stack model's planes: bin offsets (D, V) and shears (D,); None for one image per frame
    offsets = shears = None

    @property
    def geometry(self) -> LiftGeometry:
        return self.adjoint.geometry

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
            # The branches depend only on the static trailing dims.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                return self._shaped(data)
        if isinstance(data, torch.Tensor) and data.is_floating_point() and not bool(torch.isfinite(data).all()):
            raise ValueError(f"{self.kind.upper()} input contains NaN or Inf ({self.adjoint.describe_input()})")
        return self._shaped(data)

    @property
    def output_dims(self) -> tuple[int, ...]:
        """The trailing dims of one frame's output: (N, N) (a focal stack: (D, N, N))."""
        return (self.geometry.image_size,) * 2

    def export_metadata(self) -> dict[str, str]:
        """Entries the ONNX export adds to its metadata beyond the geometry (none here)."""
        return {}

    def _shaped(self, data: torch.Tensor) -> torch.Tensor:
        x = self._forward(data)
        g = self.geometry
        lead = data.shape[:-2] if tuple(data.shape[-2:]) == (g.n_views, g.n_bins) else data.shape[:-1]
        if len(lead) == 1 and tuple(x.shape[1:]) == self.output_dims:
            return x                  # already shaped: an exported graph's output then needs no copy
        return x.reshape(*lead, *self.output_dims)

    # The geometry travels with the weights as a uint8 buffer holding its JSON (a
    # tensor, so tracing exporters accept the state dict) and is checked on loading.
    def _keep_geometry(self) -> None:
        text = json.dumps({"geometry": self.geometry.to_dict(), "fingerprint": self.geometry.fingerprint()},
                          sort_keys=True)
        self.register_buffer("geometry_record", torch.tensor(list(text.encode()), dtype=torch.uint8))

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, *args):
        key = prefix + "geometry_record"
        if key in state_dict:
            check_geometry_record(state_dict[key], self.geometry)
            state_dict[key] = self.geometry_record  # same camera: keep this model's own record
        elif strict:
            raise ValueError(f"these weights carry no {self.kind.upper()} geometry record; they were not saved by "
                             f"a LIFT-DL {self.kind.upper()}")
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, *args)


def integer_options(kind: str, options: Mapping[str, Any] | None, defaults: Mapping[str, int],
                    minimum: Mapping[str, int] | None = None) -> dict[str, int]:
    """``defaults`` overridden by ``options``, every value an integer at least its ``minimum``
    (default 1); raises ValueError naming an unknown option or a bad value."""
    options = dict(options or {})
    unknown = sorted(set(options) - set(defaults))
    if unknown:
        raise ValueError(f"unknown {kind} option(s) {unknown}; known: {list(defaults)}")
    out = {**defaults, **options}
    for k, v in out.items():
        low = (minimum or {}).get(k, 1)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v or v < low:
            need = "a positive integer" if low == 1 else f"an integer >= {low}"
            raise ValueError(f"{kind} {k} must be {need}, got {v!r}")
    return {k: int(v) for k, v in out.items()}


def read_geometry_record(record: torch.Tensor) -> dict[str, Any]:
    """``{"geometry": dict, "fingerprint": str}`` from a model's ``geometry_record`` buffer."""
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
