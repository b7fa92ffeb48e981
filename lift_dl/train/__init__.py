"""DANN training: the Hydra-driven loop, checkpoints, evaluation against FISTA-TV and FBP, DDP."""
from .checkpoints import CheckpointError, load_checkpoint, load_model
from .loop import TrainingDiverged, run, summary

__all__ = ["CheckpointError", "TrainingDiverged", "load_checkpoint", "load_model", "run", "summary"]
