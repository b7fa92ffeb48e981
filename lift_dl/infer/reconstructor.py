"""Frames in, datacube out: one interface over every reconstruction backend.

A :class:`Reconstructor` takes frames, either sinograms (T, V, B) or raw sensor lines
(T, sensor_length), checks them against its geometry, and reconstructs them in chunks of
time rows, so memory stays bounded by the chunk whatever T is. A backend only implements
:meth:`Reconstructor.solve` on one chunk of sinograms; register it with
:func:`register_backend` and build it by name with :func:`make_reconstructor`
(``"fista"`` and ``"fbp"`` here; learned backends plug in the same way).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np
import torch
from ..progress import tqdm

from ..geometry import LiftGeometry, disc_support
from ..operator import LiftOperator
from ..recon import fbp, fista, richardson_lucy

BACKENDS: dict[str, type["Reconstructor"]] = {}
_NUMPY = {torch.float32: np.float32, torch.float64: np.float64}


def register_backend(name: str):
    """Class decorator: make a :class:`Reconstructor` subclass available by ``name``."""
    def deco(cls):
        if name in BACKENDS and BACKENDS[name] is not cls:
            raise ValueError(f"a reconstruction backend named {name!r} is already registered")
        BACKENDS[name] = cls
        cls.name = name
        return cls
    return deco


def make_reconstructor(method: str, geometry: LiftGeometry, **options) -> "Reconstructor":
    """Build the backend ``method`` (``"fista"``, ``"fbp"``, ...) for ``geometry``."""
    if method not in BACKENDS:
        raise ValueError(f"unknown reconstruction method {method!r}; known: {sorted(BACKENDS)}")
    return BACKENDS[method](geometry, **options)


class SupportOperator(LiftOperator):
    """The LIFT operator restricted to an image support m and to the measured bins M:
    ``M * A(m * x)`` and its exact transpose ``m * A^T(M * y)``. Either mask may be None
    (all ones). ``norm()`` stays that of the full operator, an upper bound."""

    def __init__(self, geometry: LiftGeometry, support: np.ndarray | None = None,
                 measured: np.ndarray | None = None):
        super().__init__(geometry)
        for name, mask, shape in (("support", support, self.image_shape),
                                  ("measured", measured, self.data_shape)):
            if mask is not None and np.shape(mask) != shape:
                raise ValueError(f"{name} mask must be {shape}, got {np.shape(mask)}")
            self.register_buffer(name, None if mask is None else torch.from_numpy(
                np.asarray(mask, dtype=bool)), persistent=False)

    @staticmethod
    def _mask(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        return x if mask is None else x * mask.to(x.dtype)

    def A(self, x: torch.Tensor) -> torch.Tensor:
        x = self._check(x, self.image_shape, "image")
        return self._mask(super().A(self._mask(x, self.support)), self.measured)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:
        y = self._check(y, self.data_shape, "sinogram")
        return self._mask(super().A_adjoint(self._mask(y, self.measured)), self.support)

    def A_adjoint_dense(self, y: torch.Tensor) -> torch.Tensor:
        return self._mask(super().A_adjoint_dense(self._mask(y, self.measured)), self.support)


def _check_factor(factor) -> int:
    if isinstance(factor, bool) or int(factor) != factor or factor < 1:
        raise ValueError(f"a thread factor must be a positive integer, got {factor!r}")
    return int(factor)


@dataclass
class ReconStats:
    """What a run did: frames, of them solved (the others signal-free, zeros), wall seconds in
    all and spent in the solver, iterations per solved frame (iterative backends), time per frame."""

    frames: int = 0
    solved: int = 0
    seconds: float = 0.0
    solve_seconds: float = 0.0
    iterations: list[int] = field(default_factory=list)

    @property
    def seconds_per_frame(self) -> float:
        return self.seconds / self.frames if self.frames else math.nan

    def summary(self) -> str:
        it = f", {np.mean(self.iterations):.1f} iterations/frame" if self.iterations else ""
        dark = f", {self.frames - self.solved} signal-free written as zeros" if self.solved < self.frames else ""
        return (f"{self.frames} frames in {self.seconds:.2f} s ({1e3 * self.seconds_per_frame:.1f} ms/frame, "
                f"solver {self.solve_seconds:.2f} s{it}{dark})")


class Reconstructor:
    """Base class: checks, chunking, optional support and Richardson-Lucy deconvolution.

    Args:
        geometry: the camera the frames were recorded with.
        chunk: time rows reconstructed together (bounds the memory).
        support: ``None``, ``"disc"`` (the inscribed disc of the grid) or an (N, N) mask.
        measured: (V, B) mask of the bins that are data (e.g. :attr:`CaptureLayout.measured`),
            or None for all.
        psf: 2D PSF for Richardson-Lucy after the reconstruction, or None.
        rl_iterations: Richardson-Lucy iterations (the authors use 10).
        refine: data-consistency iterations after the backend (before Richardson-Lucy):
            FISTA-L1 at ``refine_weight``, x >= 0, warm-started from the backend's images,
            so a learned output is pulled towards what its data say (0: none).
        refine_weight: the L1 weight of those iterations (relative to each frame's data scale).
        skip_dark: reconstruct only the frames that hold light (:func:`~lift_dl.infer.lit.lit_frames`,
            on the sinograms of the whole stream) and write exact zeros for the others; the
            decision is kept in :attr:`lit` after :meth:`stream`.
        dtype: float32 or float64.
        progress: show a tqdm bar over frames.

    Shape:
        frames (T, V, B) or (T, sensor_length) -> cube (T, N, N).
    """

    name = "base"
    #: a focal-stack DANN's planes, bin offsets (D, V) and shears (D,) (:mod:`.learned`); None:
    #: one image per frame
    plane_offsets: np.ndarray | None = None
    plane_shears: np.ndarray | None = None

    def __init__(self, geometry: LiftGeometry, *, chunk: int = 32, support=None, measured=None, psf=None,
                 rl_iterations: int = 10, dtype=torch.float32, progress: bool = True, refine: int = 0,
                 refine_weight: float = 1e-3, skip_dark: bool = False):
        if not isinstance(geometry, LiftGeometry):
            raise TypeError(f"a Reconstructor needs a LiftGeometry, got {type(geometry).__name__}")
        if isinstance(chunk, bool) or int(chunk) != chunk or chunk < 1:
            raise ValueError(f"chunk must be a positive integer, got {chunk}")
        if int(rl_iterations) != rl_iterations or rl_iterations < 0:
            raise ValueError(f"rl_iterations must be a nonnegative integer, got {rl_iterations}")
        if isinstance(refine, bool) or int(refine) != refine or refine < 0:
            raise ValueError(f"refine must be a nonnegative integer (iterations), got {refine!r}")
        if not (math.isfinite(refine_weight) and refine_weight >= 0):
            raise ValueError(f"refine_weight must be finite and >= 0, got {refine_weight!r}")
        self.refine, self.refine_weight = int(refine), float(refine_weight)
        self.skip_dark, self.lit = bool(skip_dark), None
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.geometry, self.chunk, self.dtype = geometry, int(chunk), dtype
        self.rl_iterations, self.progress = int(rl_iterations), bool(progress)
        n = geometry.image_size
        if isinstance(support, str):
            if support != "disc":
                raise ValueError(f"support must be None, 'disc' or an ({n}, {n}) mask, got {support!r}")
            support = disc_support(n)
        self._masks = (support, measured)
        if psf is not None:
            psf = np.asarray(psf, dtype=np.float64)
            if psf.ndim != 2 or psf.shape[0] > n or psf.shape[1] > n:
                raise ValueError(f"psf must be a 2D array no larger than the image ({n} x {n}), "
                                 f"got shape {psf.shape}")
            if not np.all(np.isfinite(psf)) or psf.min() < 0 or not psf.sum() > 0:
                raise ValueError("psf must be finite, nonnegative and have a positive sum")
        self.psf = psf

    @cached_property
    def op(self) -> LiftOperator:
        """The camera's operator (with the support and measured masks), built on first use: a
        learned backend without ``refine`` never needs it."""
        support, measured = self._masks
        return (LiftOperator(self.geometry) if support is None and measured is None
                else SupportOperator(self.geometry, support, measured))

    # -------------------------------------------------------------- backend
    def solve(self, y: torch.Tensor) -> torch.Tensor:
        """Reconstruct one chunk of sinograms (t, V, B) -> images (t, N, N)."""
        raise NotImplementedError

    def solve_info(self) -> list[int]:
        """Iterations per frame of the last :meth:`solve` (empty for direct methods)."""
        return []

    def widened(self, factor: int) -> "Reconstructor":
        """The same reconstruction on ``factor`` times this one's threads, for work too small to
        fill the cores side by side (a lone block of a focal stack). Here: itself, since torch's
        threads are the process's (a backend with threads of its own overrides it)."""
        _check_factor(factor)
        return self

    # --------------------------------------------------------------- frames
    def frame_kind(self, shape: tuple[int, ...]) -> str:
        """``"sinograms"`` or ``"lines"`` for frames of this shape; raises otherwise."""
        g = self.geometry
        if len(shape) == 3 and tuple(shape[1:]) == (g.n_views, g.n_bins):
            return "sinograms"
        if len(shape) == 2 and shape[1] == g.sensor_length:
            return "lines"
        raise ValueError(f"frames of shape {tuple(shape)} fit neither (T, views={g.n_views}, "
                         f"bins={g.n_bins}) sinograms nor (T, sensor_length={g.sensor_length}) lines "
                         f"of geometry {g.name} ({g.fingerprint()})")

    def _sinograms(self, block, start: int, kind: str) -> torch.Tensor:
        arr = np.asarray(block)
        if arr.dtype.kind not in "fiu":
            raise ValueError(f"frames must be real numbers, got dtype {arr.dtype}")
        arr = np.array(arr, dtype=_NUMPY[self.dtype])  # a copy: inputs may be read-only
        bad = ~np.isfinite(arr.reshape(arr.shape[0], -1)).all(1)  # numpy: no torch threads for a check
        if bad.any():
            first = start + int(np.flatnonzero(bad)[0])
            raise ValueError(f"frame {first} contains NaN or Inf ({int(bad.sum())} bad frames in "
                             f"rows {start}..{start + arr.shape[0] - 1})")
        y = torch.from_numpy(arr)
        return self.geometry.sensor_to_sinogram(y) if kind == "lines" else y

    # ------------------------------------------------------------------ run
    def stream(self, frames, write: Callable[[np.ndarray], None] | None = None,
               on_lit: Callable | None = None) -> ReconStats:
        """Reconstruct ``frames`` chunk by chunk, handing each (t, N, N) block to ``write`` in order.

        With ``skip_dark`` every frame's sinogram is made first (they are 1/20 of the cube's
        size for a capture), :func:`~lift_dl.infer.lit.lit_frames` picks the lit ones, the
        backend (and ``refine``, Richardson-Lucy) runs on chunks of lit frames only, and the
        signal-free frames are written as zeros; ``on_lit`` gets the
        :class:`~lift_dl.infer.lit.LitFrames` before the first write."""
        shape = tuple(getattr(frames, "shape", np.shape(frames)))
        kind = self.frame_kind(shape)
        total, n = shape[0], self.geometry.image_size
        stats = ReconStats(frames=total)
        start_all = time.perf_counter()
        if self.skip_dark:
            from .lit import lit_frames
            y_all = self._sinograms(frames[0:total], 0, kind)
            self.lit = lit_frames(y_all.numpy(), self.geometry.measured_mask())
            if on_lit is not None:
                on_lit(self.lit)
            rows = np.flatnonzero(self.lit.mask)
            take = lambda idx: (y_all[idx[0]:idx[-1] + 1] if idx[-1] - idx[0] + 1 == idx.size  # noqa: E731
                                else y_all[idx])                                  # a run: no copy
        else:
            self.lit, rows = None, np.arange(total)
            take = lambda idx: self._sinograms(frames[idx[0]:idx[-1] + 1], int(idx[0]), kind)  # noqa: E731
        done = 0                                         # rows handed to write so far
        with tqdm(total=total, unit="frame", desc=f"reconstruct ({self.name})",
                  disable=not self.progress, leave=False) as bar:
            for i in range(0, rows.size, self.chunk):
                idx = rows[i:i + self.chunk]
                y = take(idx)
                t0 = time.perf_counter()
                with torch.no_grad():
                    x = self.solve(y)
                    if self.refine:
                        x = fista(self.op, y, reg="l1", weight=self.refine_weight, max_iter=self.refine, tol=0.0,
                                  x0=x.to(y.dtype))[0]
                    if self.psf is not None and self.rl_iterations:
                        x = richardson_lucy(x, self.psf, n_iter=self.rl_iterations)
                stats.solve_seconds += time.perf_counter() - t0
                stats.iterations.extend(self.solve_info())
                stats.solved += idx.size
                done = self._emit(write, x.numpy().astype(np.float32, copy=False), idx, done, int(idx[-1]) + 1, n)
                bar.update(int(idx[-1]) + 1 - bar.n)
            self._emit(write, np.zeros((0, n, n), np.float32), rows[:0], done, total, n)
            bar.update(total - bar.n)
        stats.seconds = time.perf_counter() - start_all
        return stats

    def _emit(self, write, x: np.ndarray, idx: np.ndarray, start: int, stop: int, n: int) -> int:
        """Write rows ``start:stop`` in order: ``x`` (k, N, N) holds the rows ``idx`` (sorted, in
        that range), each run of them written as one slice of ``x``; the rows between are zero
        blocks of at most ``chunk`` (a writer may skip them: :class:`~lift_dl.io.CubeWriter`).
        Returns ``stop``."""
        if write is None or stop == start:
            return stop
        lit = np.zeros(stop - start, bool)
        lit[idx - start] = True
        bounds = np.r_[0, np.flatnonzero(np.diff(lit.view(np.int8))) + 1, stop - start]
        first = np.cumsum(lit) - 1                       # row -> its index in x (lit rows)
        for a, b in zip(bounds[:-1], bounds[1:]):
            if lit[a]:
                write(x[first[a]:first[a] + b - a])
            else:
                for c in range(a, b, self.chunk):
                    write(np.zeros((min(c + self.chunk, b) - c, n, n), np.float32))
        return stop

    def __call__(self, frames) -> np.ndarray:
        """Reconstruct all frames in memory: (T, ...) -> (T, N, N) float32."""
        blocks: list[np.ndarray] = []
        self.stream(frames, blocks.append)
        return blocks[0] if len(blocks) == 1 else np.concatenate(blocks, 0)    # one block: no copy


@register_backend("fista")
class FistaReconstructor(Reconstructor):
    """FISTA with L1 (the authors' choice), TV or no regulariser, x >= 0.

    Args:
        reg: ``"l1"``, ``"tv"`` or None.
        weight: regularisation weight relative to the data scale of each frame.
        iterations: iteration cap (the authors use 50 for a single line, 30 for a volume).
        tol: per-frame relative-change stopping tolerance (0: always ``iterations``).
        **common: see :class:`Reconstructor`.
    """

    def __init__(self, geometry: LiftGeometry, *, reg: str | None = "l1", weight: float = 1e-3,
                 iterations: int = 30, tol: float = 1e-4, **common):
        super().__init__(geometry, **common)
        if reg not in ("l1", "tv", None):
            raise ValueError(f"reg must be 'l1', 'tv' or None, got {reg!r}")
        if int(iterations) != iterations or iterations < 1:
            raise ValueError(f"iterations must be a positive integer, got {iterations}")
        if not (math.isfinite(weight) and weight >= 0):
            raise ValueError(f"weight must be finite and >= 0, got {weight}")
        self.reg, self.weight, self.iterations, self.tol = reg, float(weight), int(iterations), float(tol)
        self._iters: list[int] = []

    def solve(self, y: torch.Tensor) -> torch.Tensor:
        x, info = fista(self.op, y, reg=self.reg, weight=self.weight, max_iter=self.iterations,
                        tol=self.tol)
        self._iters = info.iterations.reshape(-1).tolist()
        return x

    def solve_info(self) -> list[int]:
        return self._iters


@register_backend("fbp")
class FbpReconstructor(Reconstructor):
    """Filtered back-projection (ramp filter, angular weights for limited view sets)."""

    def solve(self, y: torch.Tensor) -> torch.Tensor:
        return fbp(self.op, y)
