"""Learned reconstruction: the deep adjoint neural network (DANN) and its parts."""
from .adjoint import AdjointLayer
from .dann import DANN
from .unet import UNet

__all__ = ["AdjointLayer", "DANN", "UNet"]
