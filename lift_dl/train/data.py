"""Training data for a run: dataset files (generated on first use), fresh pairs on the fly, or
measurements without ground truth (``data.measurements``: an .h5 of measurements, a capture .mat
or a folder of captures; see :mod:`lift_dl.data.measured`)."""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import Dataset, TensorDataset

from ..data import ImageSource, LiftDataset, NoiseModel, SyntheticPairs, generate_splits, make_source, read_info
from ..data.generate import camera_psf
from ..data.measured import load_measurements
from ..data.source_base import SPLITS
from ..geometry import LiftGeometry
from .distributed import DistContext, barrier
from .record import flatten

log = logging.getLogger(__name__)


@dataclass
class Splits:
    """The training Dataset and the validation and test splits in memory as (y, x) pairs;
    x is None for measurements without ground truth (``photons_per_unit``: their absolute
    scale when they have one, see :class:`lift_dl.data.measured.Measurements`); ``test_info``: the
    test file's :func:`read_info` (None for measurements)."""

    train: Dataset
    val: tuple[torch.Tensor, torch.Tensor | None]
    test: tuple[torch.Tensor, torch.Tensor | None]
    dir: Path
    photons_per_unit: float | None = None
    test_info: dict[str, Any] | None = None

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


def split_source(name: str, options: dict, image_size: int, split: str | None) -> ImageSource:
    """Source ``name`` with ``options`` as a file of ``split`` draws it."""
    source = make_source(name, image_size, **options)
    return source.for_split(split) if split in SPLITS else source


def _described(source: ImageSource) -> dict[str, Any]:
    """``{"source.KEY": value}`` of what a file of ``source`` records (its JSON ``describe()``)."""
    return flatten(json.loads(json.dumps(source.describe())), "source.", lists=True)


def file_source(info: dict) -> ImageSource:
    """The image source a dataset file records (``info`` from :func:`read_info`), rebuilt: the
    options it does not record (it predates them) take their defaults. Raises ValueError (or
    TypeError, OSError) where the record cannot be built."""
    recorded = info.get("source")
    if not isinstance(recorded, dict) or "name" not in recorded:
        raise ValueError("the file records no image source")
    return split_source(recorded["name"], {k: v for k, v in recorded.items() if k != "name"},
                   info["geometry"].image_size, info.get("split"))


def source_differences(path: Path, info: dict, cfg: DictConfig) -> list[str]:
    """``["source.weights.shapes=0.25 (config: 0.5)", ...]``: every option the file's image source
    (``info["source"]``) differs in from the run's ``cfg.source``, as described in the files. An
    option the file does not record (it predates the option) takes the option's default."""
    recorded = info.get("source")
    if not isinstance(recorded, dict) or "name" not in recorded:
        log.warning("%s records no image source: its scenes are not checked against source=%s", path,
                    cfg.source.name)
        return []
    ours = OmegaConf.to_container(cfg.source, resolve=True)
    name = ours.pop("name")
    if recorded["name"] != name:
        return [f"source={recorded['name']!r} (config: {name!r})"]
    theirs = flatten(recorded, "source.", lists=True)
    try:
        unrecorded = {k: v for k, v in _described(file_source(info)).items() if k not in theirs}
    except (ValueError, TypeError, OSError):   # an option this LIFT-DL no longer has: compared as recorded
        unrecorded = {}
    if unrecorded:
        log.info("%s does not record %s (made before those options): taken as their defaults", path,
                 ", ".join(sorted(unrecorded)))
    ours = _described(split_source(name, ours, info["geometry"].image_size, info.get("split")))
    theirs = {**unrecorded, **theirs}

    def said(d: dict, k: str) -> str:
        if k not in d:
            return "unset"
        v = d[k]
        return (f"{v:.10g}" if isinstance(v, float) else repr(v)) + \
            (" (not recorded: the default)" if d is theirs and k in unrecorded else "")
    return [f"{k}={said(theirs, k)} (config: {said(ours, k)})" for k in sorted(set(ours) | set(theirs))
            if k not in ours or k not in theirs or not _same(ours[k], theirs[k])]


def _same(a, b) -> bool:
    """Equal, numbers to 1e-9 (the shares of equal weights written otherwise differ in their last bits)."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b))
        return numbers and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def check_provenance(path: Path, info: dict, cfg: DictConfig) -> None:
    """Refuse a dataset file made with another noise model, seed or image source (any of its
    options, see :func:`source_differences`) than the run's config says (``info`` from
    :func:`read_info`), naming every key that differs; ``data.allow_other_source=true`` reads a file
    of another image source with a warning that lists the differences."""
    source = (info.get("source") or {}).get("name") if isinstance(info.get("source"), dict) else None
    if source == "captured" or cfg.source.name == "captured":
        return  # a capture's file records how it was captured, not a noise model
    ours = {"noise": NoiseModel.from_dict(OmegaConf.to_container(cfg.noise, resolve=True)).to_dict(),
            "seed": data_seed(cfg), "deconvolve": bool(cfg.data.get("deconvolve", False))}
    theirs = {"noise": info.get("noise"), "seed": info.get("seed"), "deconvolve": bool(info.get("deconvolve", False))}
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
    scenes = source_differences(path, info, cfg)
    if scenes and cfg.data.get("allow_other_source", False):
        log.warning("%s was made with another image source than the run's (%s); read anyway, as "
                    "data.allow_other_source=true asks: its figures are not those of the run's source", path,
                    ", ".join(scenes))
    elif scenes:
        diff += scenes
    if diff:
        raise ValueError(f"{path} was made with {', '.join(diff)}; pass those values as overrides, point data.dir "
                         "at data made with the run's config" + (" or pass data.allow_other_source=true to read "
                                                                 "it with another source's scenes" if scenes else ""))


def build_splits(cfg: DictConfig, geometry: LiftGeometry, run_dir: Path, ctx: DistContext) -> Splits:
    """Open (rank 0 first generating what is missing) the splits ``cfg`` asks for.

    ``cfg`` is the whole training config: ``data`` (counts, ``dir``, ``on_the_fly``),
    ``source``, ``noise``, ``camera`` and ``seed``. Files live in ``data.dir``, default
    ``<run_dir>/data``; a file whose sample count, noise, seed or image source (its name or any
    option, unless ``data.allow_other_source``: :func:`check_provenance`) differs from the
    config, or that holds NaN or Inf, is refused before training starts.
    With ``data.on_the_fly`` training pairs come from :class:`SyntheticPairs`
    (``data.n_train`` per epoch, ``data.scene_reuse`` pairs per scene under ``data.scene_transforms``) and
    only val/test files are made.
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
    infos = {}
    for s in splits:
        info = infos[s] = read_info(folder / f"{s}.h5")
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
                                        if data.get("deconvolve") else None,
                                        scene_reuse=int(data.get("scene_reuse", 1)),
                                        scene_transforms=str(data.get("scene_transforms", "all")))
    else:
        train = LiftDataset(folder / "train.h5", geometry=geometry)
        train.check_finite(progress=ctx.is_main and bool(cfg.trainer.progress))  # every rank: none waits
    return Splits(train, _load_all(folder / "val.h5", geometry), _load_all(folder / "test.h5", geometry), folder,
                  test_info=infos["test"])
