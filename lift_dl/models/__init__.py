"""Learned reconstruction: the deep adjoint neural network (DANN) and its focal-stack form,
the learned primal-dual network (LPD), the unrolled proximal-gradient model and their parts."""
from typing import Any, Mapping

from .adjoint import AdjointLayer
from .base import LiftModel
from .dann import DANN
from .focal import FocalDANN
from .lpd import LPD
from .unet import UNet
from .unrolled import Unrolled

MODELS = {"dann": DANN, "focal_dann": FocalDANN, "lpd": LPD, "unrolled": Unrolled}


def model_from_config(cfg: Mapping[str, Any]) -> LiftModel:
    """The model a ``model.config()`` dict describes (``name`` picks the class; none: DANN)."""
    name = cfg.get("name", "dann")
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; known: {sorted(MODELS)}")
    return MODELS[name].from_config(cfg)


__all__ = ["AdjointLayer", "DANN", "FocalDANN", "LPD", "LiftModel", "MODELS", "UNet", "Unrolled", "model_from_config"]
