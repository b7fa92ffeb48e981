"""Refocus by shear-and-reconstruct (Supplementary Eq. 7) for every reconstructor.

A shear s moves view i's data by ``o_i = s * u_i`` bins; the DOF-version option
(Note 3.3) uses the lenslet-specific ``o_i = s * tan(theta_i)`` instead. Two ways:

* ``"operator"`` (FISTA, FBP, any operator-based backend): reconstruct with the sheared
  camera, whose operator integrates each pixel's exact footprint at the shifted bin
  positions (:meth:`LiftGeometry.bin_offsets`). Exact by construction, any fractional s.
* ``"shift"`` (the DANN through torch or ONNX, trained at shear 0; works for every
  backend): move the data instead, ``y'[v, b] = y[v, b + o_v]`` (linear interpolation,
  zeros past the ends). Since ``A_s x [v, b] = A_0 x [v, b - o_v]`` this is exact where
  every ``o_v`` is an integer (integer s with integer u_i); for fractional offsets it
  is a two-tap interpolation whose error is bounded in tests/test_lightfield.py.

Captures (sensor lines) are refocused by moving each lenslet's window
(:class:`lift_dl.io.capture.CaptureLayout` with ``shear``): integer window starts, the
fraction in the geometry's shifts, so also exact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch

from ..geometry import LiftGeometry
from ..infer.reconstructor import Reconstructor, make_reconstructor
from ..models.focal import shift_taps
from ..operator import LiftOperator

LEARNED = ("onnx", "torch")
#: a capture window may hang this fraction of its width off the sensor (the outer
#: lenslets' windows already reach the sensor ends at shear 0)
OFF_SENSOR = 0.1


def lenslet_offsets(geometry: LiftGeometry, shear: float, dof: bool = False) -> np.ndarray:
    """Bin offset of every view for shear s: ``s * u_i``, or ``s * tan(theta_i)`` (DOF option), (V,)."""
    if not math.isfinite(shear):
        raise ValueError(f"shear must be finite, got {shear}")
    pos = np.tan(geometry.view_angles()) if dof else np.asarray(geometry.lenslet_positions)
    return float(shear) * pos


def sheared_geometry(geometry: LiftGeometry, shear: float, dof: bool = False) -> LiftGeometry:
    """The camera refocused at shear s (its bin offsets gain :func:`lenslet_offsets`)."""
    if dof:
        geometry = replace(geometry, lenslet_positions=tuple(np.tan(geometry.view_angles()).tolist()))
    return geometry.with_shear(geometry.shear + float(shear))


def check_shear(geometry: LiftGeometry, shear: float, dof: bool = False) -> None:
    """Raise if shear s moves a lenslet's image (the inscribed disc) off its bins."""
    g = sheared_geometry(geometry, shear, dof)
    reach = (geometry.image_size / 2) / np.abs(g.bin_spacing())        # disc radius in bins
    centre = (g.n_bins - 1) / 2 + g.bin_offsets()
    lo, hi = centre - reach, centre + reach
    for i in np.flatnonzero((lo < -0.5 - 1e-9) | (hi > g.n_bins - 0.5 + 1e-9)):
        raise ValueError(f"shear {shear:g} moves lenslet {i} (theta {g.angles_deg[i]:g} deg) off its "
                         f"{g.n_bins} bins: its image would span bins {lo[i]:.1f}..{hi[i]:.1f}")


def shift_sinogram(y: torch.Tensor, offsets) -> torch.Tensor:
    """``y'[..., v, b] = y[..., v, b + o_v]`` by linear interpolation, zeros outside.

    Shape: (..., V, B) -> (..., V, B); offsets (V,), or (D, V) for D planes at once:
    y (..., 1, V, B) -> (..., D, V, B) (leading dims broadcast)."""
    o = np.asarray(offsets, dtype=np.float64)
    if o.ndim not in (1, 2) or o.shape[-1] != y.shape[-2]:
        raise ValueError(f"offsets must be one per view ({y.shape[-2]}), (V,) or (D, V), got shape {tuple(o.shape)}")
    n = y.shape[-1]
    index, weight = (t.to(y.device) for t in shift_taps(o, n, y.dtype))           # (..., V, B, 2)
    lead = torch.broadcast_shapes(y.shape[:-2], o.shape[:-1])
    padded = torch.nn.functional.pad(y, (1, 1)).expand(*lead, *y.shape[-2:-1], n + 2)  # [k] = y[k - 1]
    shape = lead + index.shape[-3:-1]
    return sum(padded.gather(-1, index[..., k].expand(shape)) * weight[..., k] for k in (0, 1))


@dataclass
class Plane:
    """One focal plane: its shear, the reconstructor and how frames become its sinograms.

    Shift-mode planes also carry ``data`` (frames -> the shared reconstructor's unshifted
    sinograms, the same function for all planes) and their ``offsets`` (V,), so that
    :func:`plane_sinograms` cuts a block once and shifts it to every plane in one gather."""

    shear: float
    reconstructor: Reconstructor
    cut: Callable[[np.ndarray], np.ndarray]
    data: Callable[[np.ndarray], np.ndarray] | None = None
    offsets: np.ndarray | None = None


def shift_planes(data: Callable[[np.ndarray], np.ndarray], rec: Reconstructor, shears, offsets) -> list[Plane]:
    """Shift-mode planes: ``data`` cuts frames into ``rec``'s sinograms, ``offsets(s)`` (V,) moves them to shear s.
    A focal-stack DANN (``rec.plane_offsets``) shifts the data itself: its planes must be these."""
    def cutter(off):
        return lambda f: shift_sinogram(torch.from_numpy(np.asarray(data(f), dtype=np.float32)), off).numpy()
    planes = [Plane(s, rec, cutter(off), data, off) for s, off in ((s, offsets(s)) for s in shears)]
    own = rec.plane_offsets
    asked = np.stack([p.offsets for p in planes])
    if own is not None and (own.shape != asked.shape or not np.allclose(own, asked, rtol=0, atol=1e-6)):
        raise ValueError(f"{getattr(rec.model, 'path', 'the model')} is a focal-stack DANN for its {len(own)} planes "
                         f"at shears {np.round(rec.plane_shears, 4).tolist()}; the stack asks for {len(shears)} at "
                         f"{np.round(np.asarray(shears, dtype=float), 4).tolist()}: use those shears (the default "
                         "7 over the calibrated range for a capture) or a single-plane DANN")
    return planes


def plane_sinograms(planes: list[Plane], block) -> np.ndarray:
    """Sinograms of every plane for a block of frames, (t, D, V, B) float32: one cut and one
    batched shift when the planes share their ``data`` (shift mode), else each plane's cut."""
    data = planes[0].data
    if data is not None and all(p.data is data and p.offsets is not None for p in planes):
        y = torch.from_numpy(np.asarray(data(block), dtype=np.float32))
        return shift_sinogram(y[:, None], np.stack([p.offsets for p in planes])).numpy()
    return np.stack([np.asarray(p.cut(block), dtype=np.float32) for p in planes], 1)


def sinogram_planes(method: str, geometry: LiftGeometry, shears, *, mode: str | None = None,
                    dof: bool = False, **options) -> list[Plane]:
    """Planes for frames that are sinograms (T, V, B) of ``geometry``.

    Args:
        method: a :func:`make_reconstructor` backend (fista, fbp, onnx, torch).
        shears: (D,) shears, bins per lenslet step.
        mode: ``"operator"`` or ``"shift"`` (see module doc); default operator for
            operator-based backends, shift for the learned ones.
        dof: the DOF-version lenslet-specific shear ``s * tan(theta_i)``.
        **options: the backend's options (model=..., iterations=..., support=...).
    """
    shears = check_shears(shears)
    mode = mode or ("shift" if method in LEARNED else "operator")
    if mode not in ("operator", "shift"):
        raise ValueError(f"refocus mode must be 'operator' or 'shift', got {mode!r}")
    if mode == "operator" and method in LEARNED:
        raise ValueError(f"a {method} model is fixed to its camera's shear: refocus it with mode='shift'")
    options.setdefault("progress", False)
    for s in shears:
        check_shear(geometry, s, dof)
    if mode == "operator":
        return [Plane(s, make_reconstructor(method, sheared_geometry(geometry, s, dof), **options),
                      lambda f: f) for s in shears]
    rec = make_reconstructor(method, geometry, **({"focal": True} if method in LEARNED else {}), **options)
    return shift_planes(np.asarray, rec, shears, lambda s: lenslet_offsets(rec.geometry, s, dof))


def capture_planes(method: str, calibration, sensor_length: int, shears, *, depth: int | None = None,
                   resample_windows: bool = False, **options) -> list[Plane]:
    """Planes for capture sensor lines (T, L): each shear moves the lenslet windows
    (:class:`CaptureLayout`), and the reconstruction leaves unmeasured bins out. A learned
    backend is fixed to its model's camera (this calibration at the shear s_m it was
    trained at, :func:`layout_for`): it gets that camera's sinograms shifted by
    ``(s - s_m) * u_i`` instead (:func:`shift_sinogram`)."""
    from ..io.capture import CaptureLayout, layout_for
    shears = check_shears(shears)
    options.setdefault("progress", False)
    widths = calibration.window_widths()
    planes = []
    if method in LEARNED:
        if depth is not None or resample_windows:
            raise ValueError(f"a {method} model fixes the capture's windows: depth and resample_windows do not apply")
        options.pop("support", None)
        rec = make_reconstructor(method, None, focal=True, **options)
        lay = layout_for(rec.geometry, calibration, sensor_length)
        return shift_planes(lay.sinograms, rec, shears, lambda s: lenslet_offsets(lay.geometry, s - lay.shear))
    for s in shears:
        centres = calibration.lenslet_centers(depth, s)
        lo, hi = centres - widths / 2, centres + widths / 2
        off = np.maximum(-0.5 - lo, 0) + np.maximum(hi - (sensor_length - 0.5), 0)
        for i in np.flatnonzero(off > OFF_SENSOR * widths):
            raise ValueError(f"shear {s:g} moves lenslet {i} (Angle {calibration.angles_deg[i]:g} deg) off the "
                             f"{sensor_length}-pixel sensor: its window would span pixels {lo[i]:.0f}..{hi[i]:.0f}, "
                             f"{100 * off[i] / widths[i]:.0f}% of it off the sensor")
        lay = CaptureLayout(calibration, sensor_length, depth=depth, shear=s, resample_windows=resample_windows)
        rec = make_reconstructor(method, lay.geometry, measured=lay.measured, **options)
        planes.append(Plane(s, rec, lay.sinograms))
    return planes


def check_shears(shears) -> np.ndarray:
    """A focal stack's shears: 1D, finite, distinct, at least two planes."""
    s = np.asarray(shears, dtype=np.float64)
    if s.ndim != 1 or not np.all(np.isfinite(s)):
        raise ValueError(f"shears must be a 1D list of finite numbers, got {np.asarray(shears).tolist()}")
    if s.size < 2:
        raise ValueError(f"a focal stack needs at least 2 planes to focus between, got {s.size} "
                         f"(shears {s.tolist()})")
    if np.unique(s).size != s.size:
        raise ValueError(f"shears must be distinct, got {s.tolist()}")
    return s


def focal_stack(planes: list[Plane], frames, chunk: int = 16, progress: bool = True, lit=None,
                ahead: int = 1):
    """Reconstruct every plane for chunks of frames; yields (t, D, N, N) float32 blocks.

    Memory stays bounded by ``chunk`` frames whatever T is (``ahead + 1`` chunks).
    Planes that share one reconstructor (shift mode) go through it in one batch of t * D
    sinograms. ``lit`` (T,) bool: reconstruct only those frames; each chunk then yields the
    stack of its lit frames (possibly none). ``ahead``: the next ``ahead`` chunks are
    reconstructed on as many helper threads while the caller works on the one yielded (the
    depth stage), so they overlap on the cores (onnxruntime and torch release the GIL); 0:
    none. Fewer blocks to reconstruct than ``ahead`` (one frame: one block) leave helpers
    idle: their threads go to the blocks instead (:func:`widened`), and a lone block is
    reconstructed by the caller's thread. The blocks and their order are the same."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor
    from tqdm.auto import tqdm
    n = len(frames)
    size = planes[0].reconstructor.geometry.image_size
    ahead = int(ahead)
    if ahead < 0:
        raise ValueError(f"ahead must be a number of chunks >= 0, got {ahead}")

    def make(start: int) -> np.ndarray:
        block = np.asarray(frames[start:start + chunk])
        if lit is not None:
            block = block[np.asarray(lit[start:start + chunk], dtype=bool)]
        return stack_block(planes, block) if len(block) else np.zeros((0, len(planes), size, size), np.float32)

    starts = range(0, n, chunk)
    busy = sum(1 for s in starts if lit is None or np.any(lit[s:s + chunk]))      # blocks to reconstruct
    if ahead > busy > 0:
        planes = widened(planes, ahead // busy)
    if busy <= 1:                  # nothing to overlap: no helper thread to start (ms on a busy host)
        ahead = 0
    with tqdm(total=n, unit="frame", desc=f"focal stack ({len(planes)} planes)", disable=not progress,
              leave=False) as bar, ThreadPoolExecutor(max(ahead, 1), thread_name_prefix="focal-stack") as pool:
        pending = deque(pool.submit(make, s) for s in starts[:ahead])
        for i, start in enumerate(starts):
            if ahead:
                block = pending.popleft().result()
                if i + ahead < len(starts):
                    pending.append(pool.submit(make, starts[i + ahead]))
            else:
                block = make(start)
            yield block
            bar.update(min(chunk, n - start))


def widened(planes: list[Plane], factor: int) -> list[Plane]:
    """The planes on their reconstructors widened to ``factor`` times their threads
    (:meth:`Reconstructor.widened`); planes that shared a reconstructor still share one."""
    wide: dict[int, Reconstructor] = {}
    for p in planes:
        if id(p.reconstructor) not in wide:
            wide[id(p.reconstructor)] = p.reconstructor.widened(factor)
    return [replace(p, reconstructor=wide[id(p.reconstructor)]) for p in planes]


def stack_block(planes: list[Plane], block) -> np.ndarray:
    """One block of frames -> its focal stack (t, D, N, N) float32; planes that share one
    reconstructor (shift mode) go through it in one batch (:func:`plane_data`, :func:`reconstruct_planes`)."""
    if all(p.reconstructor is planes[0].reconstructor for p in planes):
        return reconstruct_planes(planes, plane_data(planes, block))
    return np.stack([p.reconstructor(p.cut(block)) for p in planes], 1)


def plane_data(planes: list[Plane], block) -> np.ndarray:
    """What the planes' shared reconstructor takes for a block of frames: the unshifted
    sinograms (t, V, B) for a focal-stack DANN (it shifts them itself), else every plane's
    sinograms (t, D, V, B) (:func:`plane_sinograms`)."""
    if planes[0].reconstructor.plane_offsets is not None:
        return np.asarray(planes[0].data(block), dtype=np.float32)
    return plane_sinograms(planes, block)


def reconstruct_planes(planes: list[Plane], data: np.ndarray) -> np.ndarray:
    """:func:`plane_data`'s output through the shared reconstructor: (t, D, N, N) float32, one
    call (a focal-stack DANN: t frames; otherwise t * D sinograms)."""
    rec = planes[0].reconstructor
    if rec.plane_offsets is not None:
        return rec(data)
    n = rec.geometry.image_size
    return rec(data.reshape(-1, *data.shape[2:])).reshape(*data.shape[:2], n, n)


class LayeredOperator(LiftOperator):
    """The light-field forward model with a depth map: pixel j is seen through the camera
    sheared by its own plane's shear, ``A_L x = sum_z A_z (M_z x)`` with M_z the pixels
    labelled z. Assembled column by column from the sheared operators (exact transpose).

    Args:
        geometry: the camera; labels (N, N) int plane index per pixel; shears (D,).
    """

    def __init__(self, geometry: LiftGeometry, labels, shears, dof: bool = False):
        import scipy.sparse as sp
        from ..operator import _cached_matrix
        super().__init__(geometry)
        labels = np.asarray(labels)
        shears = check_shears(shears)
        if labels.shape != (geometry.image_size,) * 2:
            raise ValueError(f"labels must be ({geometry.image_size}, {geometry.image_size}), got {labels.shape}")
        if labels.min() < 0 or labels.max() >= shears.size:
            raise ValueError(f"labels must index the {shears.size} planes, got {labels.min()}..{labels.max()}")
        flat = labels.reshape(-1)
        self.matrix = sum(_cached_matrix(sheared_geometry(geometry, s, dof)) @ sp.diags((flat == k).astype(float))
                          for k, s in enumerate(shears) if np.any(flat == k)).tocsr()
        self._norm: float | None = None

    def norm(self, max_iter: int = 200, tol: float = 1e-7) -> float:
        if self._norm is None:
            import scipy.sparse.linalg as sla
            self._norm = float(sla.svds(self.matrix, k=1, return_singular_vectors=False, tol=tol)[0] ** 2)
        return self._norm


def layered_reconstruction(geometry: LiftGeometry, y, labels, shears, *, dof: bool = False,
                           reg: str = "l1", weight: float = 1e-3, iterations: int = 30) -> np.ndarray:
    """All-in-focus image by reconstructing once more with the depth map (FISTA on
    :class:`LayeredOperator`): every pixel in focus, no ghosts of the other planes.
    y (V, B) or (1, V, B); labels (N, N) -> (N, N)."""
    from ..recon import fista
    op = LayeredOperator(geometry, labels, shears, dof)
    y = torch.as_tensor(np.asarray(y, dtype=np.float32)).reshape(op.data_shape)
    x, _ = fista(op, y, reg=reg, weight=weight, max_iter=iterations, tol=0)
    return x.numpy()
