"""The steps of a reconstruction that ``lift reconstruct`` (:mod:`lift_dl.infer.cli`) and the
scene stages (:mod:`lift_dl.scenes.stages`) share, so the flow has one home: time rows, a
frame file's camera, a capture's PSF, the streamed write of the cube (T, N, N) and its montage.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ..geometry import LiftGeometry
from ..io.capture import TD_PSF_MARGIN, calibration_psf  # noqa: F401  (TD_PSF_MARGIN: re-exported)


def parse_rows(text: str | None, total: int, flag: str = "--rows") -> slice:
    """``"a:b"`` (either end optional, negative ends count from the end) or ``"k"`` -> a non-empty
    slice within ``total`` rows; an end past the rows is an error, not cut short."""
    if text is None:
        return slice(0, total)
    try:
        if ":" in text:
            a, b = text.split(":", 1)
            start, stop = int(a) if a.strip() else 0, int(b) if b.strip() else total
        else:
            start = int(text)
    except ValueError:
        raise ValueError(f"{flag} must look like a:b or k, got {text!r}") from None
    if ":" in text:
        past = not (-total <= start <= total and -total <= stop <= total)
    else:                                   # row k (from the end when negative)
        past = not -total <= start < total
        start = start + total if start < 0 else start
        stop = start + 1
    if past:
        raise ValueError(f"{flag} {text} reaches past the {total} rows available ({flag} 0:{total} is all of them)")
    start, stop, _ = slice(start, stop).indices(total)
    if stop <= start:
        raise ValueError(f"{flag} {text} selects no rows of the {total} available")
    return slice(start, stop)


class RowView:
    """Rows ``rows`` of a lazily read array (memmap, HDF5 dataset), still read lazily."""

    def __init__(self, data, rows: slice):
        self.data, self.start = data, rows.start
        self.shape = (rows.stop - rows.start, *data.shape[1:])

    def __getitem__(self, index: slice):
        start, stop, _ = index.indices(self.shape[0])
        return self.data[self.start + start:self.start + stop]


def read_geometry(path: str | Path, flag: str = "--geometry") -> LiftGeometry:
    """The camera in a ``.yaml``/``.yml``/``.json`` file (``flag`` names the option in errors)."""
    suffix = Path(path).suffix.lower()
    if suffix not in (".json", ".yaml", ".yml"):
        raise ValueError(f"{flag} must be a .yaml/.yml or .json file, got {path}")
    if not Path(path).is_file():
        raise FileNotFoundError(f"{flag} {path} does not exist")
    text = Path(path).read_text()
    try:
        return LiftGeometry.from_json(text) if suffix == ".json" else LiftGeometry.from_yaml(text)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{flag} {path}: {err}") from None


def file_geometry(path: str | Path) -> LiftGeometry | None:
    """The camera a LIFT-DL dataset or cube ``.h5`` carries (its ``geometry`` attribute), if any."""
    if Path(path).suffix.lower() not in (".h5", ".hdf5"):
        return None
    import h5py
    try:
        with h5py.File(path, "r") as fh:
            text = fh.attrs.get("geometry")
    except OSError:
        return None  # read_frames names the problem
    return LiftGeometry.from_json(text.decode() if isinstance(text, bytes) else text) if text else None


def capture_psf(capture, stage: str = "--deconvolve") -> np.ndarray:
    """The PSF (H, W) to deconvolve a capture's cube with: the time-resolved one (cropped by
    :data:`TD_PSF_MARGIN`, as the authors) for a transient capture that has it, else ``psf``."""
    return calibration_psf(capture.calibration, capture.transient, stage)


def close(data) -> None:
    """Close the file behind an HDF5 dataset (or a :class:`RowView` of one; others need nothing)."""
    fh = getattr(getattr(data, "data", data), "file", None)
    if fh is not None and hasattr(fh, "close"):
        fh.close()


def write_cube(recon, frames, path: str | Path, attrs: dict, check=None):
    """Reconstruct ``frames`` (T, V, B) or (T, L) with ``recon`` (a
    :class:`~lift_dl.infer.Reconstructor`) chunk by chunk into the cube file ``path`` (T, N, N),
    atomically; closes the file behind ``frames``. A ``skip_dark`` reconstructor's lit frames are
    recorded in the cube's attributes (:meth:`~lift_dl.infer.lit.LitFrames.attrs`). ``check``, when
    given, is called before the file is committed (a TIFF: before its first frame): it raises to
    discard the cube or returns attributes to record. Returns the stream's stats."""
    from ..io import CubeWriter
    try:
        recon.frame_kind(frames.shape)  # raises for a shape that fits neither sinograms nor lines
        n = recon.geometry.image_size
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with CubeWriter(path, (frames.shape[0], n, n), recon.geometry, attrs) as writer:
            if check is not None and writer.format in (".tif", ".tiff"):
                writer.annotate(check())
                check = None
            with WriteBehind(writer.write) as write:
                stats = recon.stream(frames, write, on_lit=lambda lit: writer.annotate(lit.attrs()))
            if check is not None:
                writer.annotate(check())
            return stats
    finally:
        close(frames)


class WriteBehind:
    """``write(block)`` run in one worker thread, in order, at most ``depth`` blocks behind the
    caller: the cube's writing overlaps the next chunk's solver (onnxruntime and torch release
    the GIL). A write's error is raised by a later call, or on leaving the ``with``, which waits
    for every write (an error already leaving it is not masked). The blocks must not change
    after the call (the stream hands fresh arrays)."""

    def __init__(self, write: Callable[[np.ndarray], None], depth: int = 2):
        from concurrent.futures import ThreadPoolExecutor
        self._write, self._depth = write, int(depth)
        self._pool, self._pending = ThreadPoolExecutor(1, thread_name_prefix="cube-write"), []

    def __call__(self, block: np.ndarray) -> None:
        while self._pending and (self._pending[0].done() or len(self._pending) >= self._depth):
            self._pending.pop(0).result()
        self._pending.append(self._pool.submit(self._write, block))

    def __enter__(self) -> "WriteBehind":
        return self

    def __exit__(self, kind, value, tb) -> None:
        try:
            while self._pending:
                future = self._pending.pop(0)
                if kind is None:
                    future.result()
                else:
                    future.exception()      # waits; the error already leaving goes on
        finally:
            self._pool.shutdown(wait=True)


def cube_montage(cube_path: str | Path, png: str | Path, rows: slice, title: str) -> Path:
    """A PNG montage (frames, MIP, time of peak) of a cube file whose frame 0 is time row ``rows.start``."""
    from ..io import read_frames
    from ..report.montage import save_montage
    cube = read_frames(cube_path)
    try:
        return save_montage(cube, png, row_offset=rows.start, title=title)
    finally:
        close(cube)
