"""Monitor-captured training pairs: import what a lab records into a dataset file.
(Not the authors' streak captures of a scene: those are :mod:`lift_dl.io.capture`.)

The paper's training data (Supplementary Note 8) are images shown on a monitor and
the sensor line the LIFT camera recorded for each. A capture is three things:

* displayed images: a folder of ``.png`` / ``.tif`` / ``.npy`` files (one image
  each, sorted by name with numbers compared as numbers), or one ``.npy`` array
  (K, H, W), or an ``.h5`` file with an ``images`` dataset. Integer images are
  divided by their type's maximum, colour images turned to grey; square images
  of another size are resized to N x N (they are the scene registered to the
  reconstruction grid).
* measurements: ``.npy`` or ``.h5`` (dataset ``sensor_lines`` or ``measurements``),
  either raw sensor lines (K, sensor_length), read into sinograms with the
  geometry's sensor layout, or sinograms (K, V, B).
* the camera: a LiftGeometry, a dict, or a ``.json`` / ``.yaml`` file (the
  ``LiftGeometry.to_dict`` form or a camera config such as ``configs/camera/*.yaml``).
* optionally labels: ``.npy`` / ``.txt`` with K integers (default -1, unknown).

Checks: the counts agree, shapes fit the geometry, no NaN or Inf, images in range.
The camera's counts are in arbitrary units; ``gain="fit"`` (default) scales them by
the least-squares factor that best matches ``A x`` of the displayed images, so the
data share the simulated data's units (the factor and the relative residual are
stored; a large residual flags a misregistered display or a wrong geometry).
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from ..geometry import LiftGeometry
from ..operator import LiftOperator
from .source_base import ImageSource
from .store import write_dataset

IMAGE_EXT = (".png", ".tif", ".tiff", ".npy")


@dataclass
class MonitorCapture:
    """Checked capture: images (K, N, N), measurements (K, V, B), labels (K,)."""

    images: np.ndarray
    measurements: np.ndarray
    labels: np.ndarray
    geometry: LiftGeometry
    sensor_lines: np.ndarray | None
    gain: float
    residual: float
    origin: dict[str, Any]

    def __len__(self) -> int:
        return len(self.images)

    def attrs(self) -> dict[str, Any]:
        return {"noise": {"captured": True, "gain": self.gain, "fit_residual": self.residual},
                "source": {"name": "captured", **self.origin}}


def load_geometry(geometry) -> LiftGeometry:
    """A LiftGeometry from itself, a dict, or a .json / .yaml(.yml) file."""
    if isinstance(geometry, LiftGeometry):
        return geometry
    if isinstance(geometry, dict) or hasattr(geometry, "keys"):
        return LiftGeometry.from_dict(dict(geometry))
    path = Path(geometry)
    if not path.is_file():
        raise FileNotFoundError(f"geometry file not found: {path}")
    text = path.read_text()
    if path.suffix == ".json":
        return LiftGeometry.from_dict(json.loads(text))
    if path.suffix in (".yaml", ".yml"):
        import yaml
        try:
            return LiftGeometry.from_dict(yaml.safe_load(text))
        except yaml.YAMLError as e:
            raise ValueError(f"{path}: not valid YAML: {e}") from e
    raise ValueError(f"geometry file must be .json or .yaml, got {path}")


def _natural(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


_LUMA = np.array([0.2125, 0.7154, 0.0721])


def _to_unit(a: np.ndarray, where: str) -> np.ndarray:
    """One image or a stack to float64; integers divided by their type's maximum,
    colour (..., 3 or 4 channels) to grey."""
    if a.dtype.kind not in "biuf":
        raise ValueError(f"{where}: images must be numeric, got dtype {a.dtype}")
    a = a.astype(np.float64) / (np.iinfo(a.dtype).max if a.dtype.kind in "iu" else 1.0)
    if a.ndim >= 3 and a.shape[-1] in (3, 4) and a.shape[-2] > 4:
        a = a[..., :3] @ _LUMA
    return a


def _read_image_file(p: Path) -> np.ndarray:
    if p.suffix == ".npy":
        return np.load(p, allow_pickle=False)
    if p.suffix in (".tif", ".tiff"):
        import tifffile
        return tifffile.imread(p)
    from skimage.io import imread
    return imread(p)


def read_images(path, image_size: int) -> np.ndarray:
    """Displayed images (K, N, N) float32 in [0, 1] from a folder or a file."""
    path = Path(path)
    if path.is_dir():
        files = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXT), key=_natural)
        if not files:
            raise ValueError(f"no image files ({', '.join(IMAGE_EXT)}) in {path}")
        imgs = []
        for p in files:
            a = _to_unit(_read_image_file(p), str(p))
            if a.ndim != 2:
                raise ValueError(f"{p}: expected one 2D image, got shape {a.shape}")
            imgs.append(a)
        shapes = {a.shape for a in imgs}
        if len(shapes) > 1:
            raise ValueError(f"images in {path} differ in size: {sorted(shapes)}")
        stack = np.stack(imgs)
    elif path.is_file():
        if path.suffix == ".npy":
            stack = np.load(path, allow_pickle=False)
        elif path.suffix in (".h5", ".hdf5"):
            with h5py.File(path, "r") as f:
                if "images" not in f:
                    raise ValueError(f"{path}: no 'images' dataset")
                stack = f["images"][()]
        else:
            raise ValueError(f"images must be a folder, .npy or .h5 file, got {path}")
        stack = _to_unit(stack, str(path))
        if stack.ndim != 3:
            raise ValueError(f"{path}: images must be (K, H, W), got shape {stack.shape}")
    else:
        raise FileNotFoundError(f"displayed images not found: {path}")
    if not np.all(np.isfinite(stack)):
        raise ValueError(f"{path}: images contain NaN or Inf")
    K, H, W = stack.shape
    if H != W:
        raise ValueError(f"{path}: images must be square, got {H} x {W}")
    lo, hi = float(stack.min()), float(stack.max())
    if lo < 0 or hi > 1:
        raise ValueError(f"{path}: float images must lie in [0, 1], got [{lo:g}, {hi:g}]")
    if H != image_size:
        from skimage.transform import resize
        stack = resize(stack, (K, image_size, image_size), order=1, anti_aliasing=H > image_size)
    return np.clip(stack, 0, 1).astype(np.float32)


def read_measurements(path, geometry: LiftGeometry) -> tuple[np.ndarray, np.ndarray | None]:
    """Sinograms (K, V, B) float32 and the sensor lines (K, L) if those were given."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"captured measurements not found: {path}")
    if path.suffix == ".npy":
        a = np.load(path, allow_pickle=False)
    elif path.suffix in (".h5", ".hdf5"):
        with h5py.File(path, "r") as f:
            name = next((k for k in ("sensor_lines", "measurements") if k in f), None)
            if name is None:
                raise ValueError(f"{path}: needs a 'sensor_lines' or 'measurements' dataset, has {list(f)}")
            a = f[name][()]
    else:
        raise ValueError(f"measurements must be a .npy or .h5 file, got {path}")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ValueError(f"{path}: measurements must be real numbers, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{path}: measurements contain NaN or Inf")
    g = geometry
    if a.ndim == 2 and a.shape[1] == g.sensor_length:
        return g.sensor_to_sinogram(a).astype(np.float32), a.astype(np.float32)
    if a.ndim == 3 and a.shape[1:] == (g.n_views, g.n_bins):
        return a.astype(np.float32), None
    raise ValueError(f"{path}: measurements have shape {a.shape}; geometry {g.name} ({g.fingerprint()}) "
                     f"expects sensor lines (K, {g.sensor_length}) or sinograms (K, {g.n_views}, {g.n_bins})")


def read_capture(images, measurements, geometry, labels=None, gain: float | str | None = "fit") -> MonitorCapture:
    """Read and check a capture (see module doc)."""
    g = load_geometry(geometry)
    img = read_images(images, g.image_size)
    meas, lines = read_measurements(measurements, g)
    if len(img) != len(meas):
        raise ValueError(f"capture counts differ: {len(img)} displayed images ({images}) but "
                         f"{len(meas)} measurements ({measurements})")
    if labels is None:
        lab = np.full(len(img), -1, np.int64)
    else:
        p = Path(labels)
        lab = np.load(p, allow_pickle=False) if p.suffix == ".npy" else np.loadtxt(p, ndmin=1)
        if lab.shape != (len(img),) or not np.all(np.isfinite(lab)) or np.any(lab != np.round(lab)):
            raise ValueError(f"{p}: labels must be {len(img)} integers, got shape {lab.shape}")
        lab = lab.astype(np.int64)
    with torch.no_grad():
        sim = LiftOperator(g).A(torch.from_numpy(img)).double().numpy()
    if gain == "fit":
        k = float((sim * meas).sum() / max(float((meas.astype(np.float64) ** 2).sum()), 1e-300))
        if not np.isfinite(k) or k <= 0:
            raise ValueError(f"captured measurements do not match the displayed images (fitted gain {k:g}): "
                             "check the pairing, the geometry and the background")
    elif gain is None:
        k = 1.0
    else:
        k = float(gain)
        if not np.isfinite(k) or k <= 0:
            raise ValueError(f"gain must be 'fit', None or a number > 0, got {gain!r}")
    meas = (meas * k).astype(np.float32)
    residual = float(np.linalg.norm(meas - sim) / max(np.linalg.norm(sim), 1e-300))
    origin = {"images": str(images), "measurements": str(measurements),
              "labels": None if labels is None else str(labels)}
    return MonitorCapture(img, meas, lab, g, None if lines is None else (lines * k).astype(np.float32),
                   k, residual, origin)


def write_capture(capture: MonitorCapture, output, indices=None, split: str = "captured", attrs=None) -> Path:
    """Write (a subset of) a capture as a dataset file."""
    idx = np.arange(len(capture)) if indices is None else np.asarray(indices)
    lines = None if capture.sensor_lines is None else capture.sensor_lines[idx]
    return write_dataset(output, capture.images[idx], capture.measurements[idx], capture.labels[idx],
                         capture.geometry, {**capture.attrs(), **(attrs or {})}, split, lines)


def import_capture(images, measurements, geometry, output, labels=None, gain: float | str | None = "fit",
                   split: str = "captured") -> Path:
    """Read, check and write a capture as one dataset file; returns its path."""
    return write_capture(read_capture(images, measurements, geometry, labels, gain), output, split=split)


class CapturedSource(ImageSource):
    """The displayed images of a capture as an image source (``captured``); the
    measured pairs are in ``.capture``. ``geometry`` None: the caller must pass one
    to :func:`read_capture` instead (data_gen uses its camera config)."""

    name = "captured"

    def __init__(self, image_size: int, images=None, measurements=None, geometry=None, labels=None,
                 gain: float | str | None = "fit"):
        super().__init__(image_size)
        if images is None or measurements is None or geometry is None:
            raise ValueError("source 'captured' needs images=, measurements= and geometry= paths "
                             "(see lift_dl.data.monitor)")
        self.capture = read_capture(images, measurements, geometry, labels, gain)
        if self.capture.geometry.image_size != self.image_size:
            raise ValueError(f"capture geometry has N={self.capture.geometry.image_size}, "
                             f"source asked for {self.image_size}")
        self.options = dict(self.capture.origin, fingerprint=self.capture.geometry.fingerprint(),
                            gain=self.capture.gain)

    def draw(self, n, rng):
        i = rng.choice(len(self.capture), n, replace=n > len(self.capture))
        return {"index": i}

    def render(self, params):
        i = params["index"]
        return self.capture.images[i], self.capture.labels[i]
