"""Training and evaluation data for LIFT-DL: image sources, noise, dataset files.

Public API (used by training, evaluation and the ablations):

* :func:`make_source` (name, image_size, **options) -> source with
  ``sample(n, rng) -> (images float32 (n, N, N) in [0, 1], labels int64 (n,))``;
  names ``mnist_style``, ``fashion_style``, ``mnist``, ``fashion_mnist``, ``mix``,
  ``shepp_logan``, ``cameraman``, ``captured`` (:mod:`.sources`).
* :class:`NoiseModel` (photons, read_noise, background) with
  ``apply(clean, generator)`` and :func:`simulate` (op, images, noise, generator,
  sensor_lines=False) -> sinograms (n, V, B) (:mod:`.noise`).
* :func:`write_dataset`, :class:`DatasetWriter`, :func:`read_info`,
  :class:`LiftDataset` (path, geometry=g) -> (measurement (V, B), image (N, N));
  the HDF5 format is documented in :mod:`.store`.
* :class:`SyntheticPairs` (geometry, source, noise, length, seed): fresh pairs on
  the fly, deterministic per index (:mod:`.synthetic`).
* :func:`generate_splits` (config) -> train/val/test files (:mod:`.generate`,
  entry point ``data_gen/generate.py``).
* :func:`import_capture`, :func:`read_capture`: monitor-captured pairs (:mod:`.monitor`, :class:`MonitorCapture`).
* :func:`structure_stats`: mean total variation and edge density of images.
"""
from .monitor import MonitorCapture, import_capture, read_capture
from .generate import generate_splits
from .noise import NoiseModel, simulate
from .sources import SOURCE_NAMES, ImageSource, make_source
from .stats import structure_stats
from .store import FORMAT_VERSION, DatasetWriter, LiftDataset, read_info, write_dataset
from .synthetic import SyntheticPairs

__all__ = [
    "DatasetWriter", "FORMAT_VERSION", "ImageSource", "LiftDataset", "MonitorCapture", "NoiseModel",
    "SOURCE_NAMES", "SyntheticPairs", "generate_splits", "import_capture", "make_source",
    "read_capture", "read_info", "simulate", "structure_stats", "write_dataset",
]
