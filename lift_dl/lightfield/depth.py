"""Focal stack to 3D / 4D: per time bin a depth map, its confidence and an all-in-focus
image (Supplementary Fig. 3c), streamed into an ``.h5`` file with pictures.

Pipeline per chunk of frames: focal stack (t, D, N, N) -> co-registration (none, the
shift Eq. 8 predicts, or phase correlation against the middle plane) -> denoising
(none, Gaussian, BM3D) -> focus measure -> depth from focus -> all-in-focus fusion
(argmax, graph cut, or ``layered``: a reconstruction with the depth map).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..files import StagedWriter
from ..geometry import LiftGeometry
from . import focus as fm
from .refocus import Plane, focal_stack, layered_reconstruction, lenslet_offsets

FUSIONS = ("argmax", "graphcut", "layered")
COREGISTRATIONS = ("none", "predicted", "measured")
SPOT_FOCUS = ("consistency", "image", "fit")


@dataclass
class DepthOptions:
    """How a focal stack becomes depth (see module doc)."""

    measure: str = "sml"
    window: int = 5
    denoise: str = "none"
    sigma: float | None = None
    coregister: str = "none"
    fusion: str = "graphcut"
    smoothness: float = 0.5
    min_confidence: float = 0.05
    spots: int = 0
    spot_focus: str = "consistency"
    spot_window: int = 9
    fused: bool = True          # the numba depth stage where it applies (focus.focus_and_depth); False: torch

    def __post_init__(self):
        if isinstance(self.spots, bool) or int(self.spots) != self.spots or self.spots < 0:
            raise ValueError(f"spots must be a nonnegative integer, got {self.spots}")
        for name, allowed in (("measure", fm.MEASURES), ("denoise", fm.DENOISERS),
                              ("coregister", COREGISTRATIONS), ("fusion", FUSIONS),
                              ("spot_focus", SPOT_FOCUS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"unknown {name} {getattr(self, name)!r}; known: {', '.join(allowed)}")


def plane_shifts(stack: np.ndarray, planes: list[Plane], how: str, geometry: LiftGeometry | None,
                 dof: bool = False) -> np.ndarray:
    """Shift (dy_rows, dx_cols) of every slice, (t, D, 2): predicted (Eq. 8) against shear 0, or
    measured by correlation against the middle plane."""
    t, d = stack.shape[:2]
    if how == "none":
        return np.zeros((t, d, 2))
    if how == "predicted":
        geometry = geometry or planes[0].reconstructor.geometry   # angles and bin spacing: any plane's
        xy = np.array([fm.predicted_shift(geometry, lenslet_offsets(geometry, p.shear, dof)) for p in planes])
        rows_cols = np.stack([xy[:, 1], -xy[:, 0]], 1)          # the slice moves by -(dx, dy): Y up, rows down
        return np.broadcast_to(rows_cols, (t, d, 2)).copy()
    ref = stack[:, d // 2]
    return fm.phase_correlation(stack, ref[:, None])


def depth_block(stack: np.ndarray, planes: list[Plane], options: DepthOptions, *, geometry=None,
                frames=None, dof: bool = False) -> dict:
    """One chunk: stack (t, D, N, N) -> depth, confidence, index (t, N, N), all_in_focus,
    the co-registered stack and the slice shifts."""
    shears = np.array([p.shear for p in planes])
    shifts = plane_shifts(stack, planes, options.coregister, geometry, dof)
    if options.coregister != "none":
        stack = fm.coregister(stack, shifts)
    f, depth, conf, index, aif = fm.focus_and_depth(stack, shears, measure=options.measure, window=options.window,
                                                    denoise_method=options.denoise, sigma=options.sigma,
                                                    min_confidence=options.min_confidence,
                                                    keep_focus=options.fusion != "argmax", fused=options.fused)
    if options.fusion != "argmax":
        labels = fm.graphcut_labels(f, options.smoothness)
        if options.fusion == "graphcut":
            aif = fm.all_in_focus_argmax(stack, labels)
        else:
            if frames is None or geometry is None or options.coregister != "none":
                raise ValueError("layered fusion needs sinogram frames of one camera and no co-registration")
            aif = np.stack([layered_reconstruction(geometry, y, lab, shears, dof=dof)
                            for y, lab in zip(np.asarray(frames), labels)])
    return {"depth": depth, "confidence": conf, "index": index.astype(np.int16),
            "all_in_focus": np.asarray(aif, dtype=np.float32), "stack": np.asarray(stack, dtype=np.float32),
            "shifts": shifts.astype(np.float32)}


class DepthWriter(StagedWriter):
    """Stream depth results of T frames into an ``.h5`` (temp file, renamed on close).

    Datasets: depth, confidence, all_in_focus (T, N, N); stack (T, D, N, N) unless
    ``stack=False``; shifts (T, D, 2); points (K, 5) = (x, y, z, t, value) of the
    confident bright pixels (thin scenes). Attrs: depth_unit, shears, planes, options."""

    def __init__(self, path, n_frames: int, n: int, planes: np.ndarray, *, stack: bool = True,
                 attrs: dict | None = None, point_threshold: float = 0.3):
        import h5py
        import uuid
        self.path = Path(path)
        if self.path.suffix.lower() not in (".h5", ".hdf5"):
            raise ValueError(f"depth output {self.path} must be an .h5 file")
        if not self.path.parent.is_dir():
            raise ValueError(f"output folder {self.path.parent} does not exist")
        self._tmp = self.path.with_name(f".{self.path.name}.{uuid.uuid4().hex}.tmp")
        self.fh = h5py.File(self._tmp, "w")
        d = len(planes)
        shapes = {"depth": (n, n), "confidence": (n, n), "all_in_focus": (n, n), "shifts": (d, 2)}
        # the datasets' handles, kept: h5py's lookup by name costs more than a small write
        self.sets = {k: self.fh.create_dataset(k, shape=(n_frames, *s), dtype=np.float32, chunks=(1, *s))
                     for k, s in shapes.items()}
        if stack:
            self.sets["stack"] = self.fh.create_dataset("stack", shape=(n_frames, d, n, n), dtype=np.float32,
                                                        chunks=(1, 1, n, n))
        for k, v in (attrs or {}).items():
            self.fh.attrs[k] = v if isinstance(v, (str, int, float)) else json.dumps(v)
        self.written, self.n_frames, self.point_threshold = 0, n_frames, point_threshold
        self.points: list[np.ndarray] = []
        self.peak = 0.0

    def write(self, block: dict) -> None:
        t = block["depth"].shape[0]
        sl = slice(self.written, self.written + t)
        for k, dset in self.sets.items():
            dset[sl] = block[k]
        aif = block["all_in_focus"]
        self.peak = max(self.peak, float(aif.max()))
        tt, r, c = np.nonzero(np.isfinite(block["depth"]) & (aif >= self.point_threshold * self.peak))
        n = aif.shape[-1]
        self.points.append(np.stack([c - (n - 1) / 2, (n - 1) / 2 - r, block["depth"][tt, r, c],
                                     tt + self.written, aif[tt, r, c]], 1).astype(np.float32))
        self.written += t

    def close(self) -> Path:
        import os
        pts = np.concatenate(self.points) if self.points else np.zeros((0, 5), np.float32)
        pts = pts[pts[:, 4] >= self.point_threshold * self.peak]
        self.fh.create_dataset("points", data=pts.reshape(-1, 5))
        self.fh["points"].attrs["columns"] = "x, y, z, t, value"
        self.fh.close()
        if self.written != self.n_frames:
            self.abort()
            raise ValueError(f"only {self.written} of {self.n_frames} frames were written; {self.path} unchanged")
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        try:
            self.fh.close()
        except Exception:  # already closed
            pass
        self._tmp.unlink(missing_ok=True)


def with_dark_frames(out: dict | None, keep: np.ndarray, d: int, n: int) -> dict:
    """A block's :func:`depth_block` results (of its ``keep`` frames; None for none) with the
    frames left out put back as no signal: depth NaN, confidence 0, zero images and shifts."""
    keep = np.asarray(keep, dtype=bool)
    if out is not None and keep.all():
        return out
    shapes = {"depth": (n, n), "confidence": (n, n), "index": (n, n), "all_in_focus": (n, n),
              "stack": (d, n, n), "shifts": (d, 2)}
    full = {}
    for k, shape in shapes.items():
        a = np.full((keep.size, *shape), np.nan if k == "depth" else 0,
                    np.int16 if k == "index" else np.float32)
        if out is not None:
            a[keep] = out[k]
        full[k] = a
    return full


def run_depth(planes: list[Plane], frames, options: DepthOptions, output, *, geometry=None,
              dof: bool = False, keep_stack: bool = True, chunk: int = 16, attrs=None,
              progress: bool = True, lit=None, ahead: int = 1) -> dict:
    """Stack -> depth for all frames, streamed into ``output``; returns a summary.

    ``ahead``: blocks reconstructed ahead on helper threads while the depth stage works
    (:func:`~lift_dl.lightfield.refocus.focal_stack`).

    ``lit`` (T,) bool, optional: the frames that hold signal (the capture path's lit-frame
    test decides); the others are not reconstructed, for FISTA and the DANN alike, and are
    written as no signal (:func:`with_dark_frames`). None: every frame."""
    n = planes[0].reconstructor.geometry.image_size
    shears = np.array([p.shear for p in planes])
    if lit is not None:
        lit = np.asarray(lit, dtype=bool)
        if lit.shape != (len(frames),):
            raise ValueError(f"lit must be one flag per frame ({len(frames)}), got shape {lit.shape}")
        if options.spots and not lit.all():
            raise ValueError(f"spots need every frame; the lit mask leaves {int((~lit).sum())} out")
    meta = {"depth_unit": "shear", "shears": shears.tolist(), "planes": shears.tolist(),
            "options": asdict(options), **(attrs or {})}
    confident, total, spots = 0, 0, []
    with DepthWriter(output, len(frames), n, shears, stack=keep_stack, attrs=meta) as writer:
        for k, stack in enumerate(focal_stack(planes, frames, chunk, progress, lit, ahead)):
            block = np.asarray(frames[k * chunk:(k + 1) * chunk])
            keep = np.ones(len(block), bool) if lit is None else lit[k * chunk:(k + 1) * chunk]
            out = depth_block(stack, planes, options, geometry=geometry, dof=dof,
                              frames=block[keep] if options.fusion == "layered" else None) if len(stack) else None
            out = with_dark_frames(out, keep, len(planes), n)
            if options.spots:
                spots += [frame_spots(planes, f, s, sh, options, dof=dof) for f, s, sh in
                          zip(np.asarray(block), out["stack"], out["shifts"])]
            writer.write(out)
            confident += int(np.isfinite(out["depth"]).sum())
            total += out["depth"].size
        summary = {"frames": len(frames), "planes": shears.tolist(),
                   "confident_fraction": confident / max(total, 1), "output": str(output)}
        if spots:
            table = np.stack([t for t, _ in spots]).astype(np.float32)
            writer.fh.create_dataset("spots", data=table)
            writer.fh["spots"].attrs["columns"] = "row, col, depth"
            if options.spot_focus == "fit":
                writer.fh.create_dataset("spot_fit", data=np.stack([f.table()[:, 3:] for _, f in spots])
                                         .astype(np.float32))
                writer.fh["spot_fit"].attrs["columns"] = "depth_std, residual"
                writer.fh.attrs["spot_view_offsets"] = json.dumps(spots[0][1].offsets.round(4).tolist())
                writer.fh.attrs["spot_view_sigma"] = json.dumps(spots[0][1].sigma.round(4).tolist())
                if len(spots) > 1:                             # the brightest spot over time
                    from .spotfit import track_smoothness
                    fits = [f for _, f in spots]
                    summary["spot_track"] = track_smoothness([f.shear[0] for f in fits],
                                                             [f.shear_std[0] for f in fits], spot_range(shears))
                    writer.fh.attrs["spot_track"] = json.dumps(summary["spot_track"])
            if options.spots >= 3:                             # a plane needs three spots
                fit = fit_plane(table[0][:, :2], table[0][:, 2], n)
                writer.fh.attrs["spot_plane"] = json.dumps(fit)
                summary["spot_plane"] = fit
    return summary


def frame_spots(planes, frame, stack, shifts, options: DepthOptions, dof: bool = False):
    """The ``options.spots`` bright spots of one frame's co-registered stack (D, N, N) and
    their depths by ``options.spot_focus``: ((K, 3) (row, col, depth), the
    :class:`~lift_dl.lightfield.spotfit.SpotFit` for ``fit``, else None).

    ``fit`` fits each spot's position and shear to the data of the plane nearest shear 0
    (:func:`~lift_dl.lightfield.spotfit.fit_spots`) over the planes' range widened by half
    its width on either side: no slice enters the depth."""
    shears = np.array([p.shear for p in planes])
    spots = find_spots(np.asarray(stack).max(0), options.spots)        # each spot where it is sharpest
    if options.spot_focus == "fit":
        from .spotfit import fit_spots
        k = int(np.argmin(np.abs(shears)))
        g = planes[k].reconstructor.geometry
        y = np.asarray(planes[k].cut(np.asarray(frame)[None]))[0]
        pos = spots + np.asarray(shifts)[k]                                 # the raw slice's frame
        fit = fit_spots(g, y, pos[:, 0], pos[:, 1], spot_range(shears),
                        measured=g.measured_mask(), ref_shear=shears[k], dof=dof)
        rows, cols = fit.rows - np.asarray(shifts)[k, 0], fit.cols - np.asarray(shifts)[k, 1]
        return np.column_stack([rows, cols, fit.shear]), fit
    if options.spot_focus == "image":
        _, depth = spot_depths(stack, shears, options.spots, window=options.spot_window, spots=spots)
    else:
        f = spot_consistency(planes, frame, stack, spots, shifts, window=options.spot_window)
        depth = fm.depth_from_focus(f[:, None, :], shears, min_confidence=0.0)[0][0]
    return np.column_stack([spots, depth]), None


def spot_range(shears) -> tuple[float, float]:
    """The shears ``--spot-focus fit`` searches: the planes' range widened by half its width each side."""
    half = float(np.ptp(shears)) / 2
    return float(np.min(shears)) - half, float(np.max(shears)) + half


def find_spots(image, n_spots: int, *, sigma: float = 2.0, spacing: int = 21) -> np.ndarray:
    """The ``n_spots`` brightest local maxima of a Gaussian-smoothed image at least
    ``spacing // 2`` pixels apart and from the image border (where the field of view ends
    and a spot's window would hang off): (K, 2) (row, col), brightest first."""
    from scipy import ndimage
    sm = ndimage.gaussian_filter(np.asarray(image, dtype=np.float64), sigma)
    peaks = (sm == ndimage.maximum_filter(sm, size=spacing)) & (sm > 0)
    m = spacing // 2
    peaks[:m], peaks[-m:], peaks[:, :m], peaks[:, -m:] = False, False, False, False
    labels, count = ndimage.label(peaks)                      # a plateau of equal maxima is one spot
    r, c = (np.array(ndimage.maximum_position(sm, labels, np.arange(1, count + 1)), dtype=int).reshape(-1, 2).T
            if count else (np.zeros(0, int), np.zeros(0, int)))
    order = np.argsort(-sm[r, c])[:n_spots]
    if order.size < n_spots:
        raise ValueError(f"found {order.size} spots, expected {n_spots}")
    return np.stack([r[order], c[order]], 1)


def spot_depths(stack, planes, n_spots: int, *, measure: str = "variance", window: int = 9,
                sigma: float = 2.0, spacing: int = 21, spots=None) -> tuple[np.ndarray, np.ndarray]:
    """Depths of the ``n_spots`` bright spots of a co-registered stack (D, N, N): spots
    (given, or from the stack's mean, :func:`find_spots`), each one's depth from its image
    focus curve (argmax plus parabola, :func:`depth_from_focus`). Returns (spots (K, 2), depths (K,))."""
    stack = np.asarray(stack, dtype=np.float32)
    if spots is None:
        spots = find_spots(stack.mean(0), n_spots, sigma=sigma, spacing=spacing)
    f = fm.focus_measure(stack, measure, window)[:, spots[:, 0], spots[:, 1]]      # (D, K)
    depth, _, _ = fm.depth_from_focus(f[:, None, :], planes, min_confidence=0.0)
    return spots, depth[0]


def fit_plane(spots, depths, n: int, *, keep: int | None = None) -> dict:
    """Least-squares plane ``z = c0 + cx X + cy Y`` through spot depths (X right, Y up,
    pixels from the centre). With ``keep`` < K: least trimmed squares, the best plane
    through any ``keep`` of the spots (the others reported as outliers).

    Returns coef, rms residual, its fraction of the depth range, the tilt across the
    spots (|grad z| times their extent) and the outlier indices."""
    import itertools
    spots = np.asarray(spots, dtype=np.float64)
    z = np.asarray(depths, dtype=np.float64)
    X, Y = spots[:, 1] - (n - 1) / 2, (n - 1) / 2 - spots[:, 0]
    A = np.stack([np.ones_like(X), X, Y], 1)
    keep = len(z) if keep is None else int(keep)
    best = None
    for subset in itertools.combinations(range(len(z)), keep):
        s = list(subset)
        coef = np.linalg.lstsq(A[s], z[s], rcond=None)[0]
        rms = float(np.sqrt(np.mean((z[s] - A[s] @ coef) ** 2)))
        if best is None or rms < best[0]:
            best = (rms, coef, s)
    rms, coef, s = best
    extent = float(max(np.ptp(X[s]), np.ptp(Y[s])))
    return {"coef": coef.tolist(), "rms": rms, "rms_fraction": rms / max(float(np.ptp(z[s])), 1e-12),
            "tilt": float(np.hypot(coef[1], coef[2]) * extent), "depth_range": float(np.ptp(z[s])),
            "outliers": sorted(set(range(len(z))) - set(s))}



def spot_consistency(planes: list[Plane], frame, stack, spots, shifts=None, *, window: int = 9) -> np.ndarray:
    """Per-spot data-consistency focus: how much of each plane's data a spot's own window
    of that plane's slice explains, (D, K).

    For plane d and spot k, ``p = A_d(M_k x_d)``: the slice ``x_d`` (raw, i.e. at the spot
    position plus the slice's shift) cut to a ``window`` x ``window`` box around the spot,
    re-projected with the plane's operator; the score is the squared cosine
    ``<y_d, p>^2 / (|p|^2 |y_d|^2)`` with the plane's data ``y_d``, the share of the data that
    box explains in least squares. In focus the spot's energy sits in its box and its
    footprint falls on the data in every view; out of focus the box holds part of it and
    ghosts of other spots, which re-project where the data are not.

    Args:
        planes: the stack's planes (their reconstructors' operators and data cuts).
        frame: one frame as the planes take it ((V, B) sinogram or (L,) sensor line).
        stack: (D, N, N) slices, co-registered by ``shifts`` (D, 2) (dy, dx) when given.
        spots: (K, 2) (row, col) in the co-registered frame.
    """
    import torch
    stack = np.asarray(stack, dtype=np.float32)
    d, n = stack.shape[0], stack.shape[-1]
    if len(planes) != d:
        raise ValueError(f"{len(planes)} planes for a stack of {d} slices")
    if isinstance(window, bool) or int(window) != window or window < 1 or window % 2 == 0:
        raise ValueError(f"window must be a positive odd integer, got {window}")
    spots = np.asarray(spots, dtype=np.float64).reshape(-1, 2)
    shifts = np.zeros((d, 2)) if shifts is None else np.asarray(shifts, dtype=np.float64).reshape(d, 2)
    raw = fm.translate(stack, shifts) if np.any(shifts) else stack
    idx = np.arange(n)
    score = np.zeros((d, len(spots)))
    for k, (p, x) in enumerate(zip(planes, raw)):             # one batch of K windows per plane
        op = p.reconstructor.op
        y = torch.as_tensor(np.asarray(p.cut(np.asarray(frame)[None]), dtype=np.float32)).reshape(op.data_shape)
        measured = getattr(op, "measured", None)
        if measured is not None:
            y = y * measured
        centre = np.rint(spots + shifts[k])                                      # (K, 2)
        inside = [(np.abs(idx[None, :] - centre[:, a, None]) <= window // 2) for a in (0, 1)]
        masks = torch.from_numpy((inside[0][:, :, None] & inside[1][:, None, :]).astype(np.float32))
        proj = op.A(masks * torch.from_numpy(x)).reshape(len(spots), -1).to(torch.float64)
        yy = y.reshape(-1).to(torch.float64)
        dot = proj @ yy
        score[k] = (dot.clamp_min(0) ** 2 / ((proj * proj).sum(1) * (yy @ yy)).clamp_min(1e-30)).numpy()
    return score
