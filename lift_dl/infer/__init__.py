"""Reconstruction of frame streams into datacubes, one interface over the backends."""
from .focus import focus_shear
from .learned import OnnxReconstructor, TorchReconstructor
from .reconstructor import (BACKENDS, FbpReconstructor, FistaReconstructor, ReconStats, Reconstructor,
                            SupportOperator, disc_support, make_reconstructor, register_backend)

__all__ = ["BACKENDS", "FbpReconstructor", "FistaReconstructor", "OnnxReconstructor", "ReconStats", "Reconstructor",
           "SupportOperator", "disc_support", "focus_shear", "make_reconstructor", "register_backend", "TorchReconstructor"]
