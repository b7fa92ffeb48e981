"""Training data for a run: dataset files (generated on first use), fresh pairs on the fly, or
measurements without ground truth (``data.measurements``: an .h5 of measurements, a capture .mat
or a folder of captures; see :mod:`lift_dl.data.measured`)."""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import Dataset, TensorDataset

from ..data import LiftDataset, NoiseModel, SyntheticPairs, generate_splits, read_info
from ..data.generate import camera_psf
from ..data.measured import load_measurements
from ..geometry import LiftGeometry
from .distributed import DistContext, barrier

log = logging.getLogger(__name__)


@dataclass
class Splits:
    """The training Dataset and the validation and test splits in memory as (y, x) pairs;
    x is None for measurements without ground truth (``photons_per_unit``: their absolute
    scale when they have one, see :class:`lift_dl.data.measured.Measurements`)."""

    train: Dataset
    val: tuple[torch.Tensor, torch.Tensor | None]
    test: tuple[torch.Tensor, torch.Tensor | None]
    dir: Path
    photons_per_unit: float | None = None

    @property
    def ground_truth(self) -> bool:
        return self.test[1] is not None


def measurement_splits(cfg: DictConfig, geometry: LiftGeometry, run_dir: Path) -> Splits:
    """``data.measurements``: every frame trains (items (y, empty)); ``data.n_val`` frames spread
    evenly over them validate and all of them are the test split (no truth: data residuals)."""
    m = load_measurements(str(cfg.data.measurements), geometry, cfg.camera.get("calibration"))
    k = len(m.y)
    val = torch.linspace(0, k - 1, min(k, int(cfg.data.n_val))).round().long().unique()
    log.info("%d measured frames without ground truth from %s", k, ", ".join(m.sources))
    return Splits(TensorDataset(m.y, torch.zeros(k, 0)), (m.y[val], None), (m.y, None), run_dir / "data",
                  m.photons_per_unit)


def _load_all(path: Path, geometry: LiftGeometry) -> tuple[torch.Tensor, torch.Tensor]:
    ds = LiftDataset(path, geometry=geometry)
    try:
        ds.check_finite()
        return ds.batch(range(len(ds)))
    finally:
        ds.close()


def data_seed(cfg: DictConfig) -> int:
    """The seed of the run's dataset files: ``data.seed``, or the run's ``seed`` when that is null."""
    seed = cfg.data.get("seed") if cfg.get("data") is not None else None
    return int(cfg.seed if seed is None else seed)


def check_provenance(path: Path, info: dict, cfg: DictConfig) -> None:
    """Refuse a dataset file made with another noise model, seed or image source than the
    run's config says (``info`` from :func:`read_info`), naming the override that matches it."""
    source = (info.get("source") or {}).get("name") if isinstance(info.get("source"), dict) else None
    if source == "captured" or cfg.source.name == "captured":
        return  # a capture's file records how it was captured, not a noise model
    ours = {"noise": NoiseModel.from_dict(OmegaConf.to_container(cfg.noise, resolve=True)).to_dict(),
            "seed": data_seed(cfg), "source": cfg.source.name,     # source=NAME picks the group
            "deconvolve": bool(cfg.data.get("deconvolve", False))}
    theirs = {"noise": info.get("noise"), "seed": info.get("seed"), "source": source,
              "deconvolve": bool(info.get("deconvolve", False))}
    diff = []
    for key in ours:
        if theirs[key] is None or theirs[key] == ours[key]:
            continue
        if key == "noise":
            diff += [f"noise.{k}={theirs[key].get(k)!r} (config: {v!r})" for k, v in ours[key].items()
                     if isinstance(theirs[key], dict) and theirs[key].get(k) != v]
        else:
            name = "data.seed" if key == "seed" else key
            diff.append(f"{name}={theirs[key]!r} (config: {ours[key]!r})")
    if diff:
        raise ValueError(f"{path} was made with {', '.join(diff)}; pass those values as overrides "
                         "or point data.dir at data made with the run's config")


def build_splits(cfg: DictConfig, geometry: LiftGeometry, run_dir: Path, ctx: DistContext) -> Splits:
    """Open (rank 0 first generating what is missing) the splits ``cfg`` asks for.

    ``cfg`` is the whole training config: ``data`` (counts, ``dir``, ``on_the_fly``),
    ``source``, ``noise``, ``camera`` and ``seed``. Files live in ``data.dir``, default
    ``<run_dir>/data``; a file whose sample count, noise, seed or source differs from the
    config, or that holds NaN or Inf, is refused before training starts.
    With ``data.on_the_fly`` training pairs come from :class:`SyntheticPairs`
    (``data.n_train`` per epoch) and only val/test files are made.
    """
    data = cfg.data
    if data.get("measurements"):
        return measurement_splits(cfg, geometry, run_dir)
    folder = Path(str(data.dir)) if data.dir else run_dir / "data"
    splits = ("val", "test") if data.on_the_fly else ("train", "val", "test")
    counts = {s: int(data[f"n_{s}"]) for s in splits}
    missing = [s for s in splits if not (folder / f"{s}.h5").exists()]
    if ctx.is_main and missing:
        log.info("generating %s into %s", ", ".join(missing), folder)
        generate_splits({"source": OmegaConf.to_container(cfg.source, resolve=True),
                         "camera": OmegaConf.to_container(cfg.camera, resolve=True),
                         "noise": OmegaConf.to_container(cfg.noise, resolve=True),
                         "seed": data_seed(cfg), "output": str(folder), "splits": missing,
                         "progress": bool(cfg.trainer.progress), "workers": int(data.get("gen_workers", 2)),
                         "deconvolve": bool(data.get("deconvolve", False)),
                         **{f"n_{s}": counts[s] for s in missing}})
    barrier(ctx)
    for s in splits:
        info = read_info(folder / f"{s}.h5")
        have = info["n_samples"]
        if have != counts[s]:
            raise ValueError(f"{folder / f'{s}.h5'} holds {have} samples but data.n_{s}={counts[s]}; pass "
                             f"data.n_{s}={have} to use it, point data.dir at another folder or remove the file "
                             "to regenerate it")
        check_provenance(folder / f"{s}.h5", info, cfg)
    if data.on_the_fly:
        train: Dataset = SyntheticPairs(geometry, OmegaConf.to_container(cfg.source, resolve=True),
                                        OmegaConf.to_container(cfg.noise, resolve=True),
                                        length=int(data.n_train), seed=int(cfg.seed),
                                        psf=camera_psf(OmegaConf.to_container(cfg.camera, resolve=True))
                                        if data.get("deconvolve") else None)
    else:
        train = LiftDataset(folder / "train.h5", geometry=geometry)
        train.check_finite(progress=ctx.is_main and bool(cfg.trainer.progress))  # every rank: none waits
    return Splits(train, _load_all(folder / "val.h5", geometry), _load_all(folder / "test.h5", geometry), folder)
