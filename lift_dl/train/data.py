"""Training data for a run: dataset files (generated on first use) or fresh pairs on the fly."""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import Dataset

from ..data import LiftDataset, SyntheticPairs, generate_splits, read_info
from ..geometry import LiftGeometry
from .distributed import DistContext, barrier

log = logging.getLogger(__name__)


@dataclass
class Splits:
    """The training Dataset and the validation and test splits in memory as (y, x) pairs."""

    train: Dataset
    val: tuple[torch.Tensor, torch.Tensor]
    test: tuple[torch.Tensor, torch.Tensor]
    dir: Path


def _load_all(path: Path, geometry: LiftGeometry) -> tuple[torch.Tensor, torch.Tensor]:
    ds = LiftDataset(path, geometry=geometry)
    try:
        return ds.batch(range(len(ds)))
    finally:
        ds.close()


def build_splits(cfg: DictConfig, geometry: LiftGeometry, run_dir: Path, ctx: DistContext) -> Splits:
    """Open (rank 0 first generating what is missing) the splits ``cfg`` asks for.

    ``cfg`` is the whole training config: ``data`` (counts, ``dir``, ``on_the_fly``),
    ``source``, ``noise``, ``camera`` and ``seed``. Files live in ``data.dir``, default
    ``<run_dir>/data``; a file whose sample count differs from the config is refused.
    With ``data.on_the_fly`` training pairs come from :class:`SyntheticPairs`
    (``data.n_train`` per epoch) and only val/test files are made.
    """
    data = cfg.data
    folder = Path(str(data.dir)) if data.dir else run_dir / "data"
    splits = ("val", "test") if data.on_the_fly else ("train", "val", "test")
    counts = {s: int(data[f"n_{s}"]) for s in splits}
    missing = [s for s in splits if not (folder / f"{s}.h5").exists()]
    if ctx.is_main and missing:
        log.info("generating %s into %s", ", ".join(missing), folder)
        generate_splits({"source": OmegaConf.to_container(cfg.source, resolve=True),
                         "camera": OmegaConf.to_container(cfg.camera, resolve=True),
                         "noise": OmegaConf.to_container(cfg.noise, resolve=True),
                         "seed": int(cfg.seed), "output": str(folder), "splits": missing,
                         "progress": bool(cfg.trainer.progress), "workers": int(data.get("gen_workers", 2)),
                         **{f"n_{s}": counts[s] for s in missing}})
    barrier(ctx)
    for s in splits:
        have = read_info(folder / f"{s}.h5")["n_samples"]
        if have != counts[s]:
            raise ValueError(f"{folder / f'{s}.h5'} holds {have} samples but data.n_{s}={counts[s]}; "
                             "point data.dir at another folder or remove the file to regenerate it")
    if data.on_the_fly:
        train: Dataset = SyntheticPairs(geometry, OmegaConf.to_container(cfg.source, resolve=True),
                                        OmegaConf.to_container(cfg.noise, resolve=True),
                                        length=int(data.n_train), seed=int(cfg.seed))
    else:
        train = LiftDataset(folder / "train.h5", geometry=geometry)
    return Splits(train, _load_all(folder / "val.h5", geometry), _load_all(folder / "test.h5", geometry), folder)
