"""LIFT-DL dataset files (HDF5, format version 1) and the torch Dataset that reads them.

One file holds one split. Datasets, K samples, each chunked per sample (one chunk
is one sample) so random access reads only what it needs:

=================  ==================  ==========================================
``images``         (K, N, N) float32   the scene, values in [0, 1]
``measurements``   (K, V, B) float32   sinograms (views x bins), operator units
``labels``         (K,) int64          class label (-1: unknown)
``sensor_lines``   (K, L) float32      optional: raw sensor lines (L pixels)
=================  ==================  ==========================================

Attributes: ``format_version`` (1), ``geometry`` (JSON of ``LiftGeometry.to_dict()``),
``fingerprint`` (its 16-hex fingerprint), ``split`` (train / val / test / ...),
``n_samples``, ``noise`` (JSON of the noise model, or of how a capture was made),
``source`` (JSON describing the image source or mix), ``seed``, and whatever else
the writer adds (dicts and lists as JSON strings).

Files are written to a temporary name beside the target and renamed into place
when complete (``os.replace``): an interrupted run never leaves a truncated file
under the final name. :class:`LiftDataset` opens the file lazily in every process
(DataLoader workers each get their own handle), checks it on construction and
refuses a file made for another camera, naming both fingerprints.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Sequence

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from ..files import StagedWriter, open_hdf5, temp_path
from ..geometry import LiftGeometry

FORMAT_VERSION = 1
REQUIRED = ("images", "measurements", "labels")


def _as_array(x, name: str, kind: str) -> np.ndarray:
    a = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    ok = np.issubdtype(a.dtype, np.floating) if kind == "float" else np.issubdtype(a.dtype, np.integer)
    if not ok:
        raise ValueError(f"{name} must be {'a floating' if kind == 'float' else 'an integer'} array, "
                         f"got dtype {a.dtype}")
    return a


def _attr(v: Any):
    return json.dumps(v) if isinstance(v, (dict, list, tuple)) or v is None else v


class DatasetWriter(StagedWriter):
    """Write one dataset file of exactly ``n`` samples, in appended blocks.

    Use as a context manager: on success the file appears under ``path``; on any
    error (or fewer samples than promised) the temporary file is removed.

    Args:
        path: target file.
        n: number of samples the file will hold.
        geometry: the camera the measurements belong to.
        attrs: extra attributes (noise, source, seed, ...).
        split: split name stored in the file.
        sensor_lines: the file also holds raw sensor lines.
    """

    def __init__(self, path, n: int, geometry: LiftGeometry, attrs: dict | None = None,
                 split: str = "all", sensor_lines: bool = False):
        if not isinstance(geometry, LiftGeometry):
            raise TypeError(f"geometry must be a LiftGeometry, got {type(geometry).__name__}")
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise ValueError(f"a dataset file needs at least one sample, got n={n!r}")
        self.path, self.n, self.geometry, self.count = Path(path), int(n), geometry, 0
        self.sensor_lines = bool(sensor_lines)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = temp_path(self.path)
        try:
            self.file = h5py.File(self.tmp, "w")
            g, N = geometry, geometry.image_size
            f = self.file
            f.create_dataset("images", (self.n, N, N), np.float32, chunks=(1, N, N))
            f.create_dataset("measurements", (self.n, g.n_views, g.n_bins), np.float32,
                             chunks=(1, g.n_views, g.n_bins))
            f.create_dataset("labels", (self.n,), np.int64, chunks=(min(self.n, 65536),))
            if self.sensor_lines:
                f.create_dataset("sensor_lines", (self.n, g.sensor_length), np.float32,
                                 chunks=(1, g.sensor_length))
            meta = {"format_version": FORMAT_VERSION, "geometry": g.to_json(), "fingerprint": g.fingerprint(),
                    "split": str(split), "n_samples": self.n, **(attrs or {})}
            for k, v in meta.items():
                f.attrs[k] = _attr(v)
        except BaseException:
            self.abort()
            raise

    def append(self, images, measurements, labels, sensor_lines=None) -> None:
        """Add k samples: images (k, N, N) in [0, 1], measurements (k, V, B), labels (k,)."""
        g, N = self.geometry, self.geometry.image_size
        img = _as_array(images, "images", "float")
        meas = _as_array(measurements, "measurements", "float")
        lab = _as_array(labels, "labels", "int")
        k = img.shape[0] if img.ndim else 0
        if img.shape != (k, N, N) or k == 0:
            raise ValueError(f"images must be (k>=1, {N}, {N}), got {img.shape}")
        if meas.shape != (k, g.n_views, g.n_bins):
            raise ValueError(f"measurements must be ({k}, {g.n_views}, {g.n_bins}) for geometry "
                             f"{g.fingerprint()}, got {meas.shape}")
        if lab.shape != (k,):
            raise ValueError(f"labels must be ({k},), got {lab.shape}")
        if (sensor_lines is None) == self.sensor_lines:
            raise ValueError("sensor_lines must be given exactly when the file was opened with sensor_lines=True")
        for name, a in (("images", img), ("measurements", meas)):
            if not (np.isfinite(a.sum()) or np.all(np.isfinite(a))):
                raise ValueError(f"{name} contain NaN or Inf")
        lo, hi = float(img.min()), float(img.max())
        if lo < 0 or hi > 1:
            raise ValueError(f"images must lie in [0, 1], got values in [{lo:g}, {hi:g}]")
        if self.count + k > self.n:
            raise ValueError(f"file holds {self.n} samples; {self.count} written, {k} more do not fit")
        s = slice(self.count, self.count + k)
        self.file["images"][s] = img.astype(np.float32, copy=False)
        self.file["measurements"][s] = meas.astype(np.float32, copy=False)
        self.file["labels"][s] = lab.astype(np.int64, copy=False)
        if self.sensor_lines:
            lines = _as_array(sensor_lines, "sensor_lines", "float")
            if lines.shape != (k, g.sensor_length) or not np.all(np.isfinite(lines)):
                raise ValueError(f"sensor_lines must be finite ({k}, {g.sensor_length}), got {lines.shape}")
            self.file["sensor_lines"][s] = lines.astype(np.float32, copy=False)
        self.count += k

    def close(self) -> Path:
        """Finish: the file must be full; it is then renamed into place."""
        if self.count != self.n:
            self.abort()
            raise ValueError(f"{self.path}: {self.count} of {self.n} samples written; file discarded")
        self.file.close()
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Drop the temporary file."""
        if getattr(self, "file", None) is not None and self.file.id.valid:
            self.file.close()
        self.tmp.unlink(missing_ok=True)



def write_dataset(path, images, measurements, labels, geometry: LiftGeometry, attrs: dict | None = None,
                  split: str = "all", sensor_lines=None) -> Path:
    """Write arrays held in memory as one dataset file (atomically); returns the path."""
    n = len(images)
    with DatasetWriter(path, n, geometry, attrs, split, sensor_lines is not None) as w:
        w.append(images, measurements, labels, sensor_lines)
    return Path(path)


def read_info(path) -> dict[str, Any]:
    """Check a dataset file and return its attributes (JSON ones decoded) plus
    ``geometry`` as a LiftGeometry, ``n_samples`` and ``has_sensor_lines``."""
    path = Path(path)
    with open_hdf5(path) as f:
        missing = [k for k in REQUIRED if k not in f]
        if missing:
            raise ValueError(f"{path} is not a LIFT-DL dataset: missing dataset(s) {missing}")
        attrs = {k: (v.decode() if isinstance(v, bytes) else v.item() if isinstance(v, np.generic) else v)
                 for k, v in f.attrs.items()}
        version = attrs.get("format_version")
        if version != FORMAT_VERSION:
            raise ValueError(f"{path}: format_version {version!r} is not supported (this LIFT-DL reads "
                             f"{FORMAT_VERSION})")
        try:
            geometry = LiftGeometry.from_json(attrs["geometry"])
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"{path}: geometry attribute missing or invalid: {e}") from e
        if "fingerprint" not in attrs:
            raise ValueError(f"{path}: fingerprint attribute missing")
        N, K = geometry.image_size, f["images"].shape[0]
        expect = {"images": ((K, N, N), np.float32), "measurements": ((K, geometry.n_views, geometry.n_bins),
                                                                      np.float32), "labels": ((K,), np.int64)}
        if "sensor_lines" in f:
            expect["sensor_lines"] = ((K, geometry.sensor_length), np.float32)
        for k, (shape, dtype) in expect.items():
            if f[k].shape != shape:
                raise ValueError(f"{path}: dataset {k!r} has shape {f[k].shape}, expected {shape}")
            if f[k].dtype != dtype:
                raise ValueError(f"{path}: dataset {k!r} has dtype {f[k].dtype}, expected {np.dtype(dtype)}")
        if K < 1:
            raise ValueError(f"{path}: dataset is empty")
        has_lines = "sensor_lines" in f
    for k in ("noise", "source"):
        if isinstance(attrs.get(k), str):
            try:
                attrs[k] = json.loads(attrs[k])
            except json.JSONDecodeError:
                pass
    attrs.update(geometry=geometry, n_samples=K, has_sensor_lines=has_lines)
    return attrs


class LiftDataset(Dataset):
    """Pairs (measurement (V, B) float32, image (N, N) float32) from a dataset file.

    Args:
        path: the HDF5 file.
        geometry: the camera the caller expects; a file with another fingerprint is
            refused (ValueError naming both). None accepts the file's camera.
        with_labels: items are (measurement, image, label).

    The file is opened on first access in each process, so the dataset can go to
    many DataLoader workers. ``__getitems__`` reads a whole batch at once.
    """

    def __init__(self, path, geometry: LiftGeometry | None = None, with_labels: bool = False):
        self.path = Path(path)
        self.info = read_info(self.path)
        self.geometry: LiftGeometry = self.info["geometry"]
        if geometry is not None:
            if not isinstance(geometry, LiftGeometry):
                raise TypeError(f"geometry must be a LiftGeometry, got {type(geometry).__name__}")
            if geometry.fingerprint() != self.info["fingerprint"]:
                raise ValueError(
                    f"{self.path} was made for camera {self.geometry.name!r} (fingerprint "
                    f"{self.info['fingerprint']}), but the caller expects {geometry.name!r} "
                    f"(fingerprint {geometry.fingerprint()}): {self.geometry.differences(geometry)}")
        self.with_labels = bool(with_labels)
        self._file: h5py.File | None = None
        self._pid: int | None = None

    @property
    def fingerprint(self) -> str:
        return self.info["fingerprint"]

    def __len__(self) -> int:
        return self.info["n_samples"]

    def _h5(self) -> h5py.File:
        if self._file is None or self._pid != os.getpid():
            self._file, self._pid = h5py.File(self.path, "r"), os.getpid()
        return self._file

    def _read(self, name: str, idx: np.ndarray) -> np.ndarray:
        order = np.argsort(idx, kind="stable")
        uniq, inv = np.unique(idx[order], return_inverse=True)
        try:
            block = self._h5()[name][uniq]     # h5py needs increasing, unique indices
        except OSError as e:
            raise ValueError(f"{self.path}: cannot read {name!r} (corrupt file?): {e}") from e
        out = np.empty((len(idx),) + block.shape[1:], block.dtype)
        out[order] = block[inv]
        return out

    def _index(self, indices) -> np.ndarray:
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        n = len(self)
        if idx.size and (idx.min() < -n or idx.max() >= n):
            raise IndexError(f"index out of range for a dataset of {n} samples")
        return np.where(idx < 0, idx + n, idx)

    def batch(self, indices: Sequence[int]) -> tuple[torch.Tensor, ...]:
        """Stacked (measurements (b, V, B), images (b, N, N)[, labels (b,)])."""
        idx = self._index(indices)
        out = [torch.from_numpy(self._read("measurements", idx)), torch.from_numpy(self._read("images", idx))]
        if self.with_labels:
            out.append(torch.from_numpy(self._read("labels", idx)))
        return tuple(out)

    def __getitem__(self, i: int):
        return tuple(t[0] for t in self.batch([i]))

    def check_finite(self, block: int = 1024, progress: bool = False) -> None:
        """Raise ValueError naming the file, split, dataset and first sample index that
        holds a NaN or Inf in ``measurements`` or ``images`` (read in blocks of samples)."""
        from ..progress import tqdm
        n = len(self)
        with tqdm(total=n, desc=f"checking {self.path.name}", unit="samples", disable=not progress) as bar:
            for start in range(0, n, block):
                for name in ("measurements", "images"):
                    try:
                        values = self._h5()[name][start:start + block]
                    except OSError as e:
                        raise ValueError(f"{self.path}: cannot read {name!r} (corrupt file?): {e}") from e
                    bad = ~np.isfinite(values.reshape(values.shape[0], -1)).all(axis=1)
                    if bad.any():
                        raise ValueError(f"{self.path} (split {self.info.get('split')!r}): {name} of sample "
                                         f"{start + int(np.argmax(bad))} holds NaN or Inf "
                                         f"({int(bad.sum())} bad samples in {start}..{start + len(bad) - 1})")
                bar.update(min(block, n - start))

    def __getitems__(self, indices: Sequence[int]) -> list[tuple[torch.Tensor, ...]]:
        return list(zip(*self.batch(indices)))

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_file"], state["_pid"] = None, None
        return state
