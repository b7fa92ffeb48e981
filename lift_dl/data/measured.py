"""Measurements without ground truth, for measurement-only training (``data.measurements``).

Two kinds of input:

* an HDF5 file holding ``measurements`` (K, V, B) float32 and a ``geometry`` attribute (the
  dataset format of :mod:`.store`; ``images`` and ``labels`` may be absent);
* the authors' capture ``.mat`` files (a file, or every capture under a folder): each
  capture's streak image through the capture pipeline of ``lift reconstruct`` (distortion
  correction, min-max normalisation, :func:`lift_dl.io.layout_for` at the run's camera),
  every time row one frame. The frames are returned in photons (the normalised capture
  times its photon scale from :func:`lift_dl.io.estimate_noise`), so captures of different
  brightness share one noise model: shot-noise variance = the value.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import torch

from ..files import open_hdf5, temp_path
from ..geometry import LiftGeometry


@dataclass
class Measurements:
    """Frames ``y`` (K, V, B) float32 and where they came from.

    ``photons_per_unit``: photons per unit of ``y`` when the frames have an absolute scale
    (captures: 1.0, the frames are in photons), else None (the run's noise model says).
    """

    y: torch.Tensor
    sources: list[str]
    photons_per_unit: float | None = None
    info: dict = field(default_factory=dict)


def _finite(y: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(y.reshape(y.shape[0], -1)).all(axis=1)
    if bad.any():
        raise ValueError(f"{what}: frame {int(np.argmax(bad))} holds NaN or Inf ({int(bad.sum())} bad frames)")


def read_measurements_h5(path: Path, geometry: LiftGeometry) -> np.ndarray:
    """``measurements`` (K, V, B) of an HDF5 file made for ``geometry`` (images not needed)."""
    with open_hdf5(path) as f:
        if "measurements" not in f:
            raise ValueError(f"{path} holds no 'measurements' dataset (datasets: {sorted(f)}): not LIFT data")
        if "geometry" not in f.attrs:
            raise ValueError(f"{path} has no 'geometry' attribute: the camera of its measurements is unknown")
        try:
            theirs = LiftGeometry.from_json(f.attrs["geometry"])
        except (ValueError, TypeError) as e:
            raise ValueError(f"{path}: geometry attribute invalid: {e}") from None
        if theirs.fingerprint() != geometry.fingerprint():
            raise ValueError(f"{path} was made for camera {theirs.name!r} ({theirs.fingerprint()}), the run's is "
                             f"{geometry.name!r} ({geometry.fingerprint()}): {theirs.differences(geometry)}")
        d = f["measurements"]
        want = (geometry.n_views, geometry.n_bins)
        if d.ndim != 3 or tuple(d.shape[1:]) != want or d.shape[0] < 1:
            raise ValueError(f"{path}: 'measurements' has shape {d.shape}, expected (K >= 1, {want[0]}, {want[1]})")
        if d.dtype.kind != "f":
            raise ValueError(f"{path}: 'measurements' must be floating point, got {d.dtype}")
        y = np.asarray(d[...], dtype=np.float32)
    _finite(y, str(path))
    return y


def capture_files(path: Path) -> list[Path]:
    """A capture ``.mat``, or every capture ``.mat`` under a folder (``Calib_Res.mat`` left out)."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*.mat") if p.name != "Calib_Res.mat")
    if not files:
        raise ValueError(f"no capture .mat files under {path}")
    return files


def read_capture_frames(path: Path, geometry: LiftGeometry, calibration=None) -> tuple[np.ndarray, dict]:
    """Every time row of a capture as sinograms (T, V, B) of ``geometry``, in photons, and the
    noise estimate; ``calibration`` (path or object) defaults to the capture's own."""
    from ..io import layout_for, load_capture
    from ..io.capture import estimate_noise
    capture = load_capture(path, calibration)
    image = capture.corrected()
    sino = layout_for(geometry, capture.calibration, image.shape[1]).sinograms(image)
    noise = estimate_noise(capture)
    y = (sino * noise["photons_per_unit"]).astype(np.float32)
    _finite(y, str(path))
    return y, noise


def load_measurements(path, geometry: LiftGeometry, calibration=None) -> Measurements:
    """The frames of ``path``: an ``.h5`` of measurements, a capture ``.mat`` or a folder of them.

    Args:
        path: the file or folder.
        geometry: the run's camera (a file made for another is refused; captures need the
            camera built from their calibration, ``camera=capture_dof`` for the DOF captures).
        calibration: the captures' ``Calib_Res`` (path), default each file's own.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"data.measurements={path} does not exist")
    if path.is_file() and path.suffix in (".h5", ".hdf5"):
        return Measurements(torch.from_numpy(read_measurements_h5(path, geometry)), [str(path)])
    if path.is_file() and path.suffix != ".mat":
        raise ValueError(f"data.measurements={path}: expected an .h5 of measurements, a capture .mat or a folder")
    frames, noise = [], {}
    for p in capture_files(path):
        y, noise[p.stem] = read_capture_frames(p, geometry, calibration)
        frames.append(y)
    return Measurements(torch.from_numpy(np.concatenate(frames)), [str(p) for p in capture_files(path)], 1.0,
                        {"noise": noise})


def write_measurements_h5(path, y, geometry: LiftGeometry, attrs: dict | None = None) -> Path:
    """Write frames (K, V, B) as a measurements-only HDF5 file (atomically)."""
    path = Path(path)
    y = np.asarray(y, dtype=np.float32)
    if y.ndim != 3 or y.shape[1:] != (geometry.n_views, geometry.n_bins) or y.shape[0] < 1:
        raise ValueError(f"measurements must be (K >= 1, {geometry.n_views}, {geometry.n_bins}), got {y.shape}")
    _finite(y, "measurements")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("measurements", data=y, chunks=(1, *y.shape[1:]))
            f.attrs.update({"format_version": 1, "geometry": geometry.to_json(), "fingerprint": geometry.fingerprint(),
                            "n_samples": int(y.shape[0]), **(attrs or {})})
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
