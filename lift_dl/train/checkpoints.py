"""Training checkpoints: atomic writes, validation on load, RNG state capture.

A checkpoint is a ``torch.save`` dict with ``format == FORMAT`` holding the model
config and weights, optimiser state, progress counters, history and RNG states.
It loads with ``weights_only=True`` (plain containers and tensors only).
"""
from __future__ import annotations

import random
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..files import atomic_write

FORMAT = "lift-dl/dann-training-checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, foreign or made for another setup."""


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` (plus the format tag) atomically to ``path``."""
    atomic_write(path, lambda f: torch.save({"format": FORMAT, "version": VERSION, **state}, f))


def load_checkpoint(path: Path, map_location="cpu") -> dict[str, Any]:
    """Read and validate a checkpoint written by :func:`save_checkpoint`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is a folder; give the checkpoint file in it (e.g. "
                              f"{path / 'checkpoints' / 'best.ckpt'})" if path.is_dir()
                              else f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises many types for truncated / foreign pickles
        if _is_onnx(path):
            raise CheckpointError(f"{path} is an exported ONNX model, not a training checkpoint: give the run's "
                                  "checkpoints/best.ckpt, or take the .onnx where an ONNX model is taken "
                                  "(lift reconstruct --method onnx)") from None
        why = str(err).splitlines()[0].split(". ")[0] if str(err) else ""
        raise CheckpointError(f"checkpoint {path} is corrupt or not a LIFT-DL checkpoint "
                              f"({type(err).__name__}: {why})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a LIFT-DL DANN training checkpoint "
                              f"(format tag {state.get('format') if isinstance(state, dict) else None!r})")
    if state.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {path} has version {state.get('version')}, this LIFT-DL reads {VERSION}")
    missing = [k for k in ("model_config", "model", "progress") if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {missing}; it is incomplete")
    return state


def _is_onnx(path: Path) -> bool:
    """An ONNX model rather than a torch.save file: not a zip archive, named .onnx or starting as an
    ONNX ModelProto does (field 1, ir_version)."""
    if zipfile.is_zipfile(path):
        return False
    with open(path, "rb") as f:
        return path.suffix.lower() == ".onnx" or f.read(1) == b"\x08"


def load_model(path: Path, map_location="cpu"):
    """The trained model (:class:`~lift_dl.models.DANN` or :class:`~lift_dl.models.LPD`) of a
    checkpoint, in eval mode."""
    return model_from_checkpoint(load_checkpoint(path, map_location), path, map_location)


def model_from_checkpoint(state: dict[str, Any], path: Path, map_location="cpu"):
    """The model of a checkpoint ``state`` that :func:`load_checkpoint` read from ``path`` (named
    in errors), in eval mode on ``map_location``."""
    from ..models import model_from_config
    try:
        model = model_from_config(state["model_config"])
        model.load_state_dict(state["model"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"checkpoint {path} holds an unusable model: {err}") from None
    return model.to(map_location).eval()


def capture_rng() -> dict[str, Any]:
    """Python, numpy and torch (CPU and CUDA) RNG states as checkpoint-safe values."""
    np_state = np.random.get_state()
    state = {"python": random.getstate(), "torch": torch.get_rng_state(),
             "numpy": {"keys": torch.from_numpy(np_state[1].astype(np.int64)),
                       "pos": int(np_state[2]), "has_gauss": int(np_state[3]), "gauss": float(np_state[4])}}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng`."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    torch.set_rng_state(state["torch"].cpu())
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
