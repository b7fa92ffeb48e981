"""Datacube files (T, N, N) and frame files, written atomically and streamed.

Formats by suffix: ``.npy`` (geometry in a ``<name>.geometry.json`` beside it), ``.h5`` /
``.hdf5`` (dataset ``cube``, geometry JSON in its ``geometry`` attribute) and ``.tif`` /
``.tiff`` (one page per frame, geometry JSON in the image description). A
:class:`CubeWriter` writes to a temporary file in the target folder and renames it into
place only when every frame has arrived, so an interrupted run leaves the previous file.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..files import StagedWriter, atomic_write_text, open_hdf5, temp_path
from ..geometry import LiftGeometry

CUBE_SUFFIXES = (".npy", ".h5", ".hdf5", ".tif", ".tiff")
FRAME_KEYS = ("frames", "sinograms", "lines", "measurements", "cube", "image_t")  # measurements: dataset files


def _suffix(path: Path, allowed: tuple[str, ...], what: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in allowed:
        raise ValueError(f"{what} {path} has an unknown suffix {suffix!r}; known: {', '.join(allowed)}")
    return suffix


def sidecar_path(path) -> Path:
    """Where the geometry of a ``.npy`` cube is kept: ``<name>.geometry.json``."""
    path = Path(path)
    return path.with_name(path.stem + ".geometry.json")


def _set_attrs(dataset, attrs: dict[str, Any]) -> None:
    """HDF5 attributes: numbers and text as they are, lists and dicts as JSON; HDF5 has no
    null, so a None is left out (and reads back as absent)."""
    for k, v in attrs.items():
        if v is not None:
            dataset.attrs[k] = v if isinstance(v, (str, int, float)) else json.dumps(v)


class CubeWriter(StagedWriter):
    """Stream frames into a datacube file; the file appears when all frames are written.

    Args:
        path: output file (``.npy``, ``.h5``/``.hdf5``, ``.tif``/``.tiff``).
        shape: (T, N, N) of the whole cube.
        geometry: stored with the cube (JSON), optional.
        attrs: extra JSON-serialisable metadata (method, rows, source, ...).
        dtype: stored dtype, float32 by default.

    Use as a context manager; :meth:`write` appends frames (t, N, N) in order. Leaving
    the block with an exception, or with frames missing, discards the temporary file.
    """

    def __init__(self, path, shape: tuple[int, int, int], geometry: LiftGeometry | None = None,
                 attrs: dict[str, Any] | None = None, dtype=np.float32):
        self.path = Path(path)
        self.format = _suffix(self.path, CUBE_SUFFIXES, "output")
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"a datacube is (T, N, N) with positive sizes, got {tuple(shape)}")
        if not self.path.parent.is_dir():
            raise ValueError(f"output folder {self.path.parent} does not exist")
        if geometry is not None and tuple(shape[1:]) != (geometry.image_size,) * 2:
            raise ValueError(f"cube frames {tuple(shape[1:])} do not match the geometry's "
                             f"N = {geometry.image_size}")
        self.shape, self.dtype = tuple(int(s) for s in shape), np.dtype(dtype)
        self.meta = dict(attrs or {})
        if geometry is not None:
            self.meta["geometry"] = geometry.to_json()
            self.meta["geometry_fingerprint"] = geometry.fingerprint()
        self.geometry = geometry
        self.written = 0
        # a unique name beside the target, created by the format's own writer (usual file mode)
        self._tmp = temp_path(self.path)
        self._handle = self._open()

    # ------------------------------------------------------------ formats
    def _open(self):
        if self.format == ".npy":
            return np.lib.format.open_memmap(self._tmp, mode="w+", dtype=self.dtype, shape=self.shape)
        if self.format in (".h5", ".hdf5"):
            import h5py
            fh = h5py.File(self._tmp, "w")
            fh.create_dataset("cube", shape=self.shape, dtype=self.dtype,
                              chunks=(1, *self.shape[1:]))
            _set_attrs(fh["cube"], self.meta)
            return fh
        import tifffile
        big = np.prod(self.shape) * self.dtype.itemsize > 2 ** 31
        return tifffile.TiffWriter(self._tmp, bigtiff=bool(big))

    def annotate(self, attrs: dict[str, Any]) -> None:
        """Add metadata before the file is closed (a TIFF: before its first frame)."""
        if self.format in (".tif", ".tiff") and self.written:
            raise ValueError(f"{self.path}: a TIFF's metadata goes with its first frame, already written")
        self.meta.update(attrs)
        if self.format in (".h5", ".hdf5"):
            _set_attrs(self._handle["cube"], attrs)

    def write(self, frames) -> None:
        """Append frames (t, N, N)."""
        frames = np.asarray(frames, dtype=self.dtype)
        if frames.ndim != 3 or frames.shape[1:] != self.shape[1:]:
            raise ValueError(f"frames must be (t, {self.shape[1]}, {self.shape[2]}), got {frames.shape}")
        end = self.written + frames.shape[0]
        if end > self.shape[0]:
            raise ValueError(f"{end} frames written to a cube of {self.shape[0]}")
        if self.format != ".tif" and self.format != ".tiff" and not frames.any():
            pass    # zeros already: an HDF5 chunk never written reads 0 (and takes no space), a new .npy is 0
        elif self.format == ".npy":
            self._handle[self.written:end] = frames
        elif self.format in (".h5", ".hdf5"):
            self._handle["cube"][self.written:end] = frames
        else:
            for i, frame in enumerate(frames):
                first = self.written + i == 0
                self._handle.write(frame, contiguous=True, metadata=None,
                                   description=json.dumps({"shape": list(self.shape), **self.meta})
                                   if first else None)
        self.written = end

    def _close_handle(self) -> None:
        if self._handle is None:
            return
        if self.format == ".npy":
            self._handle.flush()
            del self._handle
        else:
            self._handle.close()
        self._handle = None

    def close(self) -> Path:
        """Finish: check every frame arrived and move the file into place."""
        self._close_handle()
        if self.written != self.shape[0]:
            self.abort()
            raise ValueError(f"only {self.written} of {self.shape[0]} frames were written; "
                             f"{self.path} left unchanged")
        if self.format == ".npy" and self.geometry is not None:
            atomic_write_text(sidecar_path(self.path), json.dumps(self.meta, sort_keys=True))
        with open(self._tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Discard the temporary file."""
        self._close_handle()
        self._tmp.unlink(missing_ok=True)



def write_cube(path, cube, geometry: LiftGeometry | None = None, attrs=None) -> Path:
    """Write a whole (T, N, N) cube atomically."""
    cube = np.asarray(cube)
    with CubeWriter(path, cube.shape, geometry, attrs) as writer:
        writer.write(cube)
    return writer.path


def cube_file_datasets(path) -> list[str]:
    """Datasets of an existing .h5 other than ``cube`` (what replacing it would lose)."""
    import h5py
    try:
        with h5py.File(path, "r") as fh:
            return sorted(k for k in fh if k != "cube")
    except OSError:
        return []  # not HDF5 (or unreadable): nothing of ours to lose


def read_metadata(path) -> dict[str, Any]:
    """The metadata a cube was written with (``geometry`` decoded to a :class:`LiftGeometry`)."""
    path = Path(path)
    fmt = _suffix(path, CUBE_SUFFIXES, "cube")
    if fmt == ".npy":
        side = sidecar_path(path)
        meta = json.loads(side.read_text()) if side.is_file() else {}
    elif fmt in (".h5", ".hdf5"):
        import h5py
        with h5py.File(path, "r") as fh:
            meta = {k: _from_attr(k, v) for k, v in fh["cube"].attrs.items()}
    else:
        import tifffile
        with tifffile.TiffFile(path) as tf:
            meta = json.loads(tf.pages[0].description or "{}")
        meta.pop("shape", None)
    if "geometry" in meta:
        meta["geometry"] = LiftGeometry.from_json(meta["geometry"])
    return meta


def _from_attr(key: str, value):
    """An HDF5 attribute back to Python: lists and dicts were stored as JSON text."""
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, np.generic):
        value = value.item()
    if key != "geometry" and isinstance(value, str) and value[:1] in "[{":
        return json.loads(value)
    return value


def read_frames(path, key: str | None = None):
    """Frames from a file, lazily where the format allows (memmap / HDF5 dataset).

    ``.npy``; ``.h5``/``.hdf5`` (dataset ``key``, else the first of
    ``frames, sinograms, lines, measurements, cube, image_t``, else the only dataset);
    ``.tif``/``.tiff``. Returns an array-like of shape (T, ...) that can be sliced along T.
    A file that is not what its suffix says raises ValueError naming it.
    """
    path = Path(path)
    if not path.is_file():
        raise (IsADirectoryError(f"{path} is a folder; give a frames file") if path.is_dir()
               else FileNotFoundError(f"no such file: {path}"))
    fmt = _suffix(path, (".npy", ".h5", ".hdf5", ".tif", ".tiff"), "input")
    if fmt == ".npy":
        try:
            data = np.load(path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as err:
            raise ValueError(f"{path} is not a readable .npy array (another format, pickled objects "
                             f"or a truncated file: {type(err).__name__})") from None
        if data.dtype.kind not in "fiu":
            raise ValueError(f"{path} holds {data.dtype} values; frames must be real numbers")
        return data
    if fmt in (".tif", ".tiff"):
        import tifffile
        try:
            data = tifffile.imread(path)
        except Exception as err:  # tifffile raises its own types for non-TIFF data
            raise ValueError(f"{path} is not a readable TIFF ({type(err).__name__}: {err})") from None
        if data.size == 0:
            raise ValueError(f"{path} is a TIFF without image data")
        return data
    import h5py
    fh = open_hdf5(path)
    names = [k for k in fh if isinstance(fh[k], h5py.Dataset)]
    if key is None:
        key = next((k for k in FRAME_KEYS if k in names), names[0] if len(names) == 1 else None)
    if key not in names:
        fh.close()
        raise ValueError(f"{path}: no dataset {key!r}; datasets: {names} (choose one with --key)")
    return fh[key]
