"""Generate train / val / test dataset files from a config (``data_gen/generate.py``).

The config is a mapping (a Hydra DictConfig or a dict) with:

* ``source``: ``{name: ..., <options>}`` (see :func:`~lift_dl.data.sources.make_source`);
  ``name: captured`` imports a monitor capture instead of simulating (its
  ``geometry`` defaults to the camera config; pairs are split by a seeded shuffle).
* ``camera``: a camera config (``LiftGeometry.from_dict`` form).
* ``noise``: ``{photons, read_noise, background}``; ``photons: null`` is noiseless.
* ``n_train``, ``n_val``, ``n_test``: sample counts of the splits named in ``splits``
  (default all three); each must be >= 1.
* ``seed``, ``output`` (folder: ``<output>/<split>.h5``), ``batch_size`` (samples per
  vectorised block, default 512), ``sensor_lines`` (also store raw sensor lines),
  ``progress`` (tqdm bar, default on).

Split k draws from ``numpy.random.default_rng([seed, k])`` and a torch generator
seeded from ``[seed, k, 1]``, block after block: the same config and seed give
byte-identical arrays. Every input is checked before the first file is opened, and
each file is written atomically.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from tqdm.auto import tqdm

from ..geometry import LiftGeometry
from ..operator import LiftOperator
from .capture import read_capture, write_capture
from .noise import NoiseModel, simulate
from .sources import SPLITS, make_source
from .store import DatasetWriter

_KEYS = {"source", "camera", "noise", "n_train", "n_val", "n_test", "seed", "output", "splits",
         "batch_size", "sensor_lines", "progress"}


def _plain(cfg) -> dict[str, Any]:
    try:
        from omegaconf import DictConfig, OmegaConf
        if isinstance(cfg, DictConfig):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:   # pragma: no cover - omegaconf is a dependency
        pass
    return json.loads(json.dumps(dict(cfg)))


def _count(cfg: Mapping, key: str) -> int:
    v = cfg.get(key)
    if v is None or isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"{key} must be a positive integer (each split needs at least one sample), got {v!r}")
    return int(v)


def split_seeds(seed: int, k: int) -> tuple[np.random.Generator, torch.Generator]:
    """Image and noise generators of split number k."""
    noise_seed = int(np.random.SeedSequence([seed, k, 1]).generate_state(1, np.uint64)[0])
    return np.random.default_rng([seed, k]), torch.Generator().manual_seed(noise_seed)


def generate_splits(cfg: Mapping) -> dict[str, Path]:
    """Write the splits of ``cfg`` (see module doc); returns {split: path}."""
    cfg = _plain(cfg)
    unknown = set(cfg) - _KEYS
    if unknown:
        raise ValueError(f"unknown data_gen option(s) {sorted(unknown)}; known: {sorted(_KEYS)}")
    for k in ("source", "camera", "output"):
        if cfg.get(k) is None:
            raise ValueError(f"data_gen config needs {k!r}")
    splits = list(cfg.get("splits") or SPLITS)
    bad = [s for s in splits if s not in SPLITS]
    if bad or len(set(splits)) != len(splits):
        raise ValueError(f"splits must be distinct names from {SPLITS}, got {splits}")
    counts = {s: _count(cfg, f"n_{s}") for s in splits}
    seed = cfg.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    batch = cfg.get("batch_size", 512)
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch!r}")
    geometry = LiftGeometry.from_dict(cfg["camera"])
    noise = NoiseModel.from_dict(cfg.get("noise"))
    src_cfg = dict(cfg["source"])
    name = src_cfg.pop("name", None)
    if name is None:
        raise ValueError("source config needs a 'name'")
    out = Path(cfg["output"])
    paths = {s: out / f"{s}.h5" for s in splits}
    extra = {"seed": int(seed), "config": json.dumps(cfg, sort_keys=True, default=str)}
    progress = bool(cfg.get("progress", True))

    if name == "captured":
        missing = [k for k in ("images", "measurements") if not src_cfg.get(k)]
        if missing:
            raise ValueError(f"source 'captured' needs {missing} (paths; see lift_dl.data.capture)")
        src_cfg["geometry"] = src_cfg.get("geometry") or geometry
        capture = read_capture(**src_cfg)
        need = sum(counts.values())
        if need > len(capture):
            raise ValueError(f"the capture has {len(capture)} pairs; splits ask for {need} ({counts})")
        order = np.random.default_rng([int(seed), len(SPLITS)]).permutation(len(capture))
        at = 0
        for s in splits:
            write_capture(capture, paths[s], order[at:at + counts[s]], s, extra)
            at += counts[s]
        return paths

    source = make_source(name, geometry.image_size, **src_cfg)
    per_split = {s: source.for_split(s) for s in splits}
    op = LiftOperator(geometry)
    sensor = bool(cfg.get("sensor_lines", False))
    for s in splits:
        src, n = per_split[s], counts[s]
        rng, gen = split_seeds(int(seed), SPLITS.index(s))
        attrs = {"noise": noise.to_dict(), "source": src.describe(), **extra}
        with DatasetWriter(paths[s], n, geometry, attrs, s, sensor) as w, \
                tqdm(total=n, desc=f"{s} ({name})", unit="samples", disable=not progress) as bar:
            for start in range(0, n, batch):
                b = min(batch, n - start)
                images, labels = src.sample(b, rng)
                meas = simulate(op, images, noise, gen, sensor_lines=sensor)
                if sensor:
                    w.append(images, meas[0], labels, meas[1])
                else:
                    w.append(images, meas, labels)
                bar.update(b)
    return paths
