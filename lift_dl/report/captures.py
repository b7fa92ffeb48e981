"""``lift report captures``: the authors' captures of one camera, FISTA against the DANN.

For every capture ``.mat`` under a folder (its ``Calib_Res.mat`` beside the captures, or
each file's own), reconstructed through the same capture pipeline as ``lift reconstruct``
at the model's camera (:func:`lift_dl.io.layout_for`, so a model of another calibration
is refused): FISTA-L1 with the authors' settings (30 iterations for a volume, 50 for a
line, weight 1e-3), FISTA + Richardson-Lucy (the calibrated PSF, ``rl_iterations``: 10 as the authors), the
DANN (onnxruntime) and DANN + Richardson-Lucy; with ``refine=K`` also DANN + K
data-consistency iterations (``dann_dc``: FISTA-L1 warm-started from the DANN) and that
+ RL. Writes ``captures.csv`` (capture, method,
metric, value), ``captures.md`` and one PNG per capture (selected frames, the maximum
intensity projection, the time-of-peak map per method).

Figures (the functions below are also what tests/test_captures.py checks):

* helical fibre: share of the MIP's bright mass in its largest connected piece;
* straight fibre: straightness (RMS distance of the ridge from its fitted line, px), FWHM
  across the fibre (median over columns, px), pulse monotonicity (Spearman correlation
  of the pulse's column with time);
* spot pattern: spots found, grid regularity (largest spread of a row or column of the
  3 x 3 grid and largest pitch mismatch, px; NaN unless 9 spots are found);
* every capture: data residual ``|A x - y| / |y|`` over all frames, ms per frame and
  seconds for the capture (reconstruction; the preprocessing is the same for all).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage as ndi

from ..files import atomic_write_csv, atomic_write_text
from ..io import layout_for, load_calibration, load_capture
from ..infer import make_reconstructor
from ..infer.flow import capture_psf
from ..operator import LiftOperator
from ..recon import richardson_lucy
from .defaults import CP_EVERY, CP_REFINE, CP_RL_ITERATIONS, CP_THREADS
from .montage import finish_figure, pick_frames, summarize

METHODS = ("fista", "fista_rl", "dann", "dann_rl")
REFINED = ("dann_dc", "dann_dc_rl")
LABELS = {"fista": "FISTA-L1", "fista_rl": "FISTA + RL", "dann": "DANN", "dann_rl": "DANN + RL",
          "dann_dc": "DANN + DC", "dann_dc_rl": "DANN + DC + RL"}


# ------------------------------------------------------------------ figures
def central(n: int, frac: float = 0.8) -> np.ndarray:
    """The disc of radius ``frac * N/2``: the rim of the field is seen by few views."""
    c = np.arange(n) - (n - 1) / 2
    return c[:, None] ** 2 + c[None, :] ** 2 <= (frac * n / 2) ** 2


def pulse_track(cube: np.ndarray, rel: float = 0.3):
    """(frame, row, col) of the brightest (smoothed) point of every frame that holds at
    least ``rel`` of the brightest frame's energy inside the central disc."""
    reg = central(cube.shape[-1])
    energy = (cube * reg).sum((1, 2))
    frames = np.flatnonzero(energy >= rel * energy.max())
    smooth = ndi.gaussian_filter(cube[frames] * reg, (0, 2, 2))
    r, c = np.unravel_index(smooth.reshape(len(frames), -1).argmax(1), cube.shape[1:])
    return frames, r, c


def helix_figures(cube: np.ndarray, threshold: float = 0.2) -> dict[str, float]:
    """Connectivity of a fibre's MIP: share of the bright mass (>= ``threshold`` of the
    99.9th percentile) in the largest 8-connected piece, pieces, skeleton length, width."""
    from skimage.morphology import skeletonize
    mip = cube.max(0) * central(cube.shape[-1])
    positive = mip[mip > 0]
    if positive.size == 0:
        return {"largest_piece_share": math.nan, "pieces": 0, "curve_length_px": 0, "mean_width_px": math.nan}
    mip = mip / np.percentile(positive, 99.9)
    labels, k = ndi.label(mip >= threshold, structure=np.ones((3, 3)))
    mass = ndi.sum(mip, labels, np.arange(1, k + 1))
    main = labels == 1 + int(mass.argmax())
    length, area = int(skeletonize(main).sum()), int(main.sum())
    return {"largest_piece_share": float(mass.max() / mass.sum()), "pieces": int(k),
            "curve_length_px": length, "mean_width_px": area / max(length, 1)}


def straight_fibre_figures(cube: np.ndarray) -> dict[str, float]:
    """A roughly horizontal fibre: angle, straightness RMS / max (px), FWHM across (px) and
    the Spearman correlation of the pulse's column with time."""
    from scipy.stats import spearmanr
    n = cube.shape[-1]
    reg = central(n)
    mip = cube.max(0) * reg
    cols = np.flatnonzero(reg.sum(0) > 0.3 * n)
    used, ridge, fwhm = [], [], []
    for c in cols:                                        # one profile across the fibre per column
        p = np.clip(mip[:, c] - np.median(mip[reg[:, c], c]), 0, None)
        if not p.max() > 0:
            continue
        lab, _ = ndi.label(p >= p.max() / 2)
        peak = lab == lab[p.argmax()]
        used.append(c)
        fwhm.append(int(peak.sum()))
        ridge.append(float((p * peak * np.arange(n)).sum() / (p * peak).sum()))
    if len(used) < 2:
        raise ValueError("the straight-fibre capture reconstructed to an empty projection")
    slope, icpt = np.polyfit(used, ridge, 1)
    dev = np.asarray(ridge) - (slope * np.asarray(used) + icpt)
    frames, _, c = pulse_track(cube)
    return {"angle_deg": float(np.degrees(np.arctan(slope))), "straightness_rms_px": float(np.sqrt((dev ** 2).mean())),
            "straightness_max_px": float(np.abs(dev).max()), "fwhm_px": float(np.median(fwhm)),
            "pulse_monotonicity": float(spearmanr(frames, c)[0]) if frames.size > 2 else math.nan,
            "pulse_frames": int(frames.size)}


def spot_figures(image: np.ndarray, min_distance: int = 8, threshold_rel: float = 0.25) -> dict[str, float]:
    """Spots (local maxima) in the central disc and, for 9 of them, the 3 x 3 grid's
    regularity: the largest spread of a row or column (px) and the largest mismatch of
    its two pitches relative to their mean."""
    from skimage.feature import peak_local_max
    peaks = peak_local_max(image * central(image.shape[0]), min_distance=min_distance, threshold_rel=threshold_rel)
    out = {"spots": int(len(peaks)), "grid_spread_px": math.nan, "grid_pitch_mismatch": math.nan}
    if len(peaks) == 9:
        spread, mismatch = [], []
        for axis in (np.sort(peaks[:, 0]), np.sort(peaks[:, 1])):
            groups = axis.reshape(3, 3)
            spread.append(float(np.ptp(groups, axis=1).max()))
            gaps = np.diff(groups.mean(1))
            mismatch.append(float(abs(gaps[0] - gaps[1]) / gaps.mean()))
        out.update(grid_spread_px=max(spread), grid_pitch_mismatch=max(mismatch))
    return out


def data_residual(op: LiftOperator, cube: np.ndarray, sino: np.ndarray, chunk: int = 128) -> float:
    """``|A x - y| / |y|`` over all frames together (:func:`lift_dl.train.evaluation.data_residual`)."""
    from ..train.evaluation import data_residual as residual
    return residual(op, torch.from_numpy(np.asarray(cube, dtype=np.float32)),
                    torch.from_numpy(np.asarray(sino, dtype=np.float32)), chunk)


def capture_kind(path: Path) -> str:
    """``helix``, ``straight``, ``spots`` or ``other`` from the capture's name."""
    name = path.stem.lower()
    return ("helix" if "helical" in name else "straight" if "linear" in name
            else "spots" if "spot" in name else "other")


# ----------------------------------------------------------------- running
def reconstruct_capture(path: Path, calibration, model: str, *, rows: slice | None = None,
                        fista_iterations: int | None = None, threads: int = 2, progress: bool = False,
                        refine: int = 0, rl_iterations: int = 10):
    """Every method on one capture at the model's camera (``refine`` > 0 adds :data:`REFINED`;
    the + RL methods run ``rl_iterations`` Richardson-Lucy iterations).

    Returns ``(cubes {method: (T, N, N)}, figures {method: {metric: value}}, info)``."""
    capture = load_capture(path, calibration)
    t0 = time.perf_counter()
    image = capture.corrected()
    image = image if rows is None else image[rows]
    from ..export import OnnxModel
    geometry = OnnxModel(model).geometry
    lay = layout_for(geometry, capture.calibration, image.shape[1])
    sino = lay.sinograms(image)
    prep = time.perf_counter() - t0
    try:
        psf = capture_psf(capture)
    except ValueError:                  # a calibration without PSF: the cubes are not deconvolved
        psf = None
    op = LiftOperator(lay.geometry)
    iterations = fista_iterations or (30 if capture.transient else 50)
    chunk, skip = 64, dict(skip_dark=True)  # signal-free frames: zeros, unsolved (lift_dl.infer.lit)
    recons = {"fista": make_reconstructor("fista", lay.geometry, reg="l1", weight=1e-3, iterations=iterations,
                                          chunk=chunk, progress=progress, **skip),
              "dann": make_reconstructor("onnx", lay.geometry, model=model, threads=threads, chunk=chunk,
                                         progress=progress, **skip)}
    if refine:
        recons["dann_dc"] = make_reconstructor("onnx", lay.geometry, model=model, threads=threads, chunk=chunk,
                                               progress=progress, refine=refine, **skip)
    cubes, seconds = {}, {}
    before = torch.get_num_threads()
    torch.set_num_threads(1)             # small per-frame ops: one thread ran fastest on 2 busy cores
    try:
        for name, rec in recons.items():
            rec(sino[:min(chunk, len(sino))])                    # warm-up: model load, operator tables
            t = time.perf_counter()
            cubes[name] = rec(sino)
            seconds[name] = time.perf_counter() - t
            t = time.perf_counter()
            with torch.no_grad():
                cubes[f"{name}_rl"] = np.concatenate([
                    richardson_lucy(torch.from_numpy(cubes[name][s:s + chunk]).clamp_min(0), psf,
                                    n_iter=rl_iterations).numpy()
                    for s in range(0, len(sino), chunk)]) if psf is not None else cubes[name]
            seconds[f"{name}_rl"] = seconds[name] + time.perf_counter() - t
        kind = capture_kind(Path(path))
        figures = {}
        for m in (m for m in METHODS + REFINED if m in cubes):
            cube = cubes[m]
            f = {"data_residual": data_residual(op, cube, sino), "ms_per_frame": 1e3 * seconds[m] / len(sino),
                 "s_per_capture": seconds[m]}
            if kind == "helix" and capture.transient:
                f.update(helix_figures(cube))
            elif kind == "straight":
                f.update(straight_fibre_figures(cube))
            elif kind == "spots":
                f.update(spot_figures(cube[0]))
            figures[m] = f
    finally:
        torch.set_num_threads(before)
    info = {"rows": len(sino), "preprocess_s": prep, "shear": lay.shear, "kind": kind, "refine": int(refine),
            "rl_iterations": int(rl_iterations),
            "calibration": capture.calibration.source, "camera": lay.geometry.name}
    return cubes, figures, info


def save_capture_png(cubes: dict[str, np.ndarray], path: Path, title: str, n_frames: int = 3) -> Path:
    """Methods (those of :data:`METHODS` and :data:`REFINED` in ``cubes``) as rows; selected
    frames, the MIP and the time-of-peak map as columns."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    energy, _, _ = summarize(cubes["fista"])
    frames = pick_frames(energy, n_frames)
    transient = cubes["fista"].shape[0] > 1
    cols = len(frames) + (2 if transient else 0)
    methods = [m for m in METHODS + REFINED if m in cubes]
    fig, axes = plt.subplots(len(methods), cols, figsize=(2.3 * cols, 2.4 * len(methods)), squeeze=False)
    for i, m in enumerate(methods):
        cube = cubes[m]
        _, mip, peak = summarize(cube)
        panels = [(cube[k], f"row {k}") for k in frames]
        if transient:
            panels += [(mip, "max over time"), (np.ma.masked_where(mip < 0.2 * mip.max(), peak), "time of peak")]
        for j, (img, name) in enumerate(panels):
            ax = axes[i, j]
            ax.imshow(img, cmap="viridis" if name == "time of peak" else "hot",
                      **({} if name == "time of peak" else {"vmin": 0}))
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(name, fontsize=9)
            if j == 0:
                ax.set_ylabel(LABELS[m], fontsize=9)
    return finish_figure(fig, path, title, dpi=90)


def find_captures(folder: Path) -> list[Path]:
    """Capture ``.mat`` files under ``folder`` (calibration files left out)."""
    files = sorted(p for p in Path(folder).rglob("*.mat") if p.name != "Calib_Res.mat")
    if not files:
        raise ValueError(f"no capture .mat files under {folder}")
    return files


def run(model: str, captures: str, output: str, *, rows: str | None = None, every: int = CP_EVERY,
        threads: int = CP_THREADS, progress: bool = True, refine: int = CP_REFINE,
        rl_iterations: int = CP_RL_ITERATIONS) -> list[dict]:
    """Write captures.csv / .md / PNGs for every capture under ``captures``; returns the rows."""
    from tqdm.auto import tqdm
    from ..infer.flow import parse_rows
    folder, out = Path(captures), Path(output)
    if not Path(model).is_file():
        raise ValueError(f"--model {model} does not exist")
    if not folder.is_dir():
        raise ValueError(f"--captures {folder} is not a folder (of capture .mat files)")
    if out.exists() and not out.is_dir():
        raise ValueError(f"--output {out} is a file; the report needs a folder")
    if isinstance(refine, bool) or int(refine) != refine or refine < 0:
        raise ValueError(f"--refine must be an integer >= 0, got {refine}")
    if isinstance(rl_iterations, bool) or int(rl_iterations) != rl_iterations or rl_iterations < 1:
        raise ValueError(f"--rl-iterations must be an integer >= 1, got {rl_iterations}")
    if isinstance(every, bool) or int(every) != every or every < 1:
        raise ValueError(f"--every must be a positive integer, got {every}")
    files = find_captures(folder)
    calib_path = folder / "Calib_Res.mat"
    calibration = load_calibration(calib_path) if calib_path.is_file() else None
    table, infos = [], {}
    for path in tqdm(files, desc="captures", unit="capture", disable=not progress):
        n_rows = load_capture(path, calibration).n_rows
        sel = parse_rows(rows, n_rows) if rows else slice(0, n_rows)
        sel = slice(sel.start, sel.stop, int(every))
        cubes, figures, info = reconstruct_capture(path, calibration, model, rows=sel, threads=threads,
                                                   refine=refine, rl_iterations=rl_iterations)
        infos[path.stem] = info
        save_capture_png(cubes, out / f"{path.stem}.png",
                         f"{path.stem} ({info['rows']} rows, shear {info['shear']:g}): {Path(model).name}")
        for m, f in figures.items():
            table += [{"capture": path.stem, "method": m, "metric": k, "value": v} for k, v in f.items()]
    atomic_write_csv(out / "captures.csv", table, ("capture", "method", "metric", "value"))
    atomic_write_text(out / "captures.md", markdown(table, infos, model))
    return table


def markdown(table: list[dict], infos: dict, model: str) -> str:
    """One table per capture: metrics as rows, methods as columns."""
    lines = [f"# Captures reconstructed with {model}", "",
             "Methods: FISTA-L1 (weight 1e-3, 30 iterations for a volume, 50 for a line), FISTA + "
             "Richardson-Lucy (calibrated PSF; iterations per capture below), the DANN (onnxruntime) and "
             "DANN + RL. The data "
             "residual of the + RL columns compares the deconvolved image's projection with the blurred data "
             "(RL removes the PSF on purpose): it is not a fit figure. ms per frame and seconds are for the "
             "rows reconstructed (+ RL includes the reconstruction before it). DANN + DC: the DANN followed "
             "by K FISTA-L1 iterations warm-started from it (data consistency).", ""]
    for cap, info in infos.items():
        methods = METHODS + (REFINED if info.get("refine") else ())
        lines += [f"## {cap}", "", f"{info['rows']} time rows, shear {info['shear']:g}, calibration "
                  f"{info['calibration']}; preprocessing {info['preprocess_s']:.2f} s; "
                  f"RL: {info.get('rl_iterations', 10)} iterations"
                  + (f"; DANN + DC: {info['refine']} iterations" if info.get("refine") else ""), "",
                  "| metric | " + " | ".join(LABELS[m] for m in methods) + " |",
                  "|---|" + "---|" * len(methods)]
        metrics = list(dict.fromkeys(r["metric"] for r in table if r["capture"] == cap))
        for k in metrics:
            vals = {r["method"]: r["value"] for r in table if r["capture"] == cap and r["metric"] == k}
            lines.append(f"| {k} | " + " | ".join(f"{vals[m]:.4g}" if isinstance(vals[m], float)
                                                  else str(vals[m]) for m in methods) + " |")
        lines += ["", f"![{cap}]({cap}.png)", ""]
    return "\n".join(lines)
