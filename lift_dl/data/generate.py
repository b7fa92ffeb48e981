"""Generate train / val / test dataset files from a config (``data_gen/generate.py``).

The config is a mapping (a Hydra DictConfig or a dict) with:

* ``source``: ``{name: ..., <options>}`` (see :func:`~lift_dl.data.sources.make_source`);
  ``name: captured`` imports a monitor capture instead of simulating (its
  ``geometry`` defaults to the camera config; pairs are split by a seeded shuffle).
* ``camera``: a camera config (``LiftGeometry.from_dict`` form).
* ``noise``: ``{photons, read_noise, background}``; ``photons: null`` is noiseless.
* ``deconvolve`` (default false): scenes are blurred by the capture camera's calibrated
  PSF (:func:`lift_dl.io.capture.calibration_psf`) before they are measured; the images
  stored stay sharp. Needs ``camera.calibration``.
* ``n_train``, ``n_val``, ``n_test``: sample counts of the splits named in ``splits``
  (default all three); each must be >= 1.
* ``seed``, ``output`` (folder: ``<output>/<split>.h5``), ``batch_size`` (samples per
  vectorised block, default 512), ``workers`` (processes rendering blocks, default 2;
  0 renders in this process), ``sensor_lines`` (also store raw sensor lines),
  ``progress`` (tqdm bar, default on).

Block b of split k draws its images from ``numpy.random.default_rng([seed, k, b])``
and its noise from a torch generator seeded from ``[seed, k, b, 1]``: the same
config and seed give byte-identical arrays, whatever the number of workers. The
workers are single-threaded DataLoader processes (robust on a shared machine; the
tensors come back through shared memory); this process writes the blocks in order.
Every input is checked before the first file is opened, and each file is written
atomically.
"""
from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader, Dataset
from ..progress import tqdm

from ..geometry import LiftGeometry
from ..operator import LiftOperator
from .monitor import read_capture, write_capture
from ..recon.deconv import blur
from .noise import NoiseModel, simulate
from .sources import SPLITS, make_source
from .store import DatasetWriter

_KEYS = {"source", "camera", "noise", "n_train", "n_val", "n_test", "seed", "output", "splits",
         "batch_size", "workers", "sensor_lines", "progress", "deconvolve"}


def _plain(cfg) -> dict[str, Any]:
    """A Hydra DictConfig (resolved) or a mapping as plain, independent dicts."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return copy.deepcopy(dict(cfg))


def _int(cfg: Mapping, key: str, default=None, lo: int = 1, why: str = "") -> int:
    v = cfg.get(key, default)
    if v is None or isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise ValueError(f"{key} must be an integer >= {lo}{why}, got {v!r}")
    return int(v)


def block_seeds(seed: int, split: int, block: int) -> tuple[np.random.Generator, torch.Generator]:
    """Image and noise generators of block ``block`` of split number ``split``."""
    noise_seed = int(np.random.SeedSequence([seed, split, block, 1]).generate_state(1, np.uint64)[0])
    return np.random.default_rng([seed, split, block]), torch.Generator().manual_seed(noise_seed)


class _Blocks(Dataset):
    """Block b of a split: (images, sinograms, labels[, sensor lines]) tensors."""

    def __init__(self, source, geometry: LiftGeometry, noise: NoiseModel, n: int, batch: int, seed: int,
                 split: int, sensor: bool, psf=None):
        self.source, self.geometry, self.noise, self.n, self.batch = source, geometry, noise, n, batch
        self.seed, self.split, self.sensor, self.psf = seed, split, sensor, psf
        self._op = None

    def __len__(self) -> int:
        return -(-self.n // self.batch)

    def __getitem__(self, b: int):
        if self._op is None:          # built in each worker process, never pickled
            self._op = LiftOperator(self.geometry)
        rng, gen = block_seeds(self.seed, self.split, b)
        images, labels = self.source.sample(min(self.batch, self.n - b * self.batch), rng)
        images = self.geometry.visible(images)
        seen = images if self.psf is None else blur(torch.from_numpy(images), self.psf).numpy()
        meas = simulate(self._op, seen, self.noise, gen, sensor_lines=self.sensor)
        meas = meas if self.sensor else (meas,)
        return (torch.from_numpy(images), meas[0], torch.from_numpy(labels), *meas[1:])

    def __getstate__(self):
        return {**self.__dict__, "_op": None}


def camera_psf(camera: Mapping) -> np.ndarray:
    """The calibrated PSF (h, w) of a capture camera config (``camera.calibration``), for
    ``deconvolve``: the time-resolved one, as the transient captures are deconvolved with."""
    from ..io.capture import calibration_psf
    if not camera.get("calibration"):
        raise ValueError("deconvolve needs a capture camera with a calibration (camera=capture_dof, "
                         "camera.calibration=PATH); this camera has no PSF")
    return calibration_psf(camera["calibration"], transient=True, stage="deconvolve")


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
    counts = {s: _int(cfg, f"n_{s}", why=" (each split needs at least one sample)") for s in splits}
    seed = _int(cfg, "seed", 0, lo=0)
    batch = _int(cfg, "batch_size", 512)
    workers = _int(cfg, "workers", 2, lo=0)
    try:
        geometry = LiftGeometry.from_dict(cfg["camera"])
    except (TypeError, ValueError) as err:
        raise ValueError(f"camera: {err}") from None
    noise = NoiseModel.from_dict(cfg.get("noise"))
    src_cfg = dict(cfg["source"])
    name = src_cfg.pop("name", None)
    if name is None:
        raise ValueError("source config needs a 'name'")
    out = Path(cfg["output"])
    if out.exists() and not out.is_dir():
        raise ValueError(f"output {out} is a file; data_gen writes a folder of <split>.h5 files")
    paths = {s: out / f"{s}.h5" for s in splits}
    extra = {"seed": seed, "config": json.dumps(cfg, sort_keys=True, default=str)}
    progress = bool(cfg.get("progress", True))

    if name == "captured":
        missing = [k for k in ("images", "measurements") if not src_cfg.get(k)]
        if missing:
            raise ValueError(f"source 'captured' needs {missing} (paths; see lift_dl.data.monitor)")
        src_cfg["geometry"] = src_cfg.get("geometry") or geometry
        capture = read_capture(**src_cfg)
        need = sum(counts.values())
        if need > len(capture):
            raise ValueError(f"the capture has {len(capture)} pairs; splits ask for {need} ({counts})")
        order = np.random.default_rng([seed, len(SPLITS)]).permutation(len(capture))
        at = 0
        for s in splits:
            write_capture(capture, paths[s], order[at:at + counts[s]], s, extra)
            at += counts[s]
        return paths

    psf = camera_psf(cfg["camera"]) if cfg.get("deconvolve") else None
    if psf is not None:
        extra["deconvolve"] = True
    source = make_source(name, geometry.image_size, **src_cfg)
    per_split = {s: source.for_split(s) for s in splits}
    sensor = bool(cfg.get("sensor_lines", False))
    for s in splits:
        src, n = per_split[s], counts[s]
        attrs = {"noise": noise.to_dict(), "source": src.describe(), **extra}
        blocks = _Blocks(src, geometry, noise, n, batch, seed, SPLITS.index(s), sensor, psf)
        loader = DataLoader(blocks, batch_size=None, num_workers=min(workers, len(blocks)))
        with DatasetWriter(paths[s], n, geometry, attrs, s, sensor) as w, \
                tqdm(total=n, desc=f"{s} ({name})", unit="samples", disable=not progress) as bar:
            for block in loader:
                w.append(*block)
                bar.update(len(block[0]))
    return paths
