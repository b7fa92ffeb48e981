"""``lift reconstruct``: captures or frame files in, a datacube (T, N, N) out.

Two kinds of input:

* a capture ``.mat`` (``image_t``) with its calibration (``--calibration`` or the file's
  own ``Calib_Res``): distortion correction, normalisation, windows, geometry, all from
  the calibration (:mod:`lift_dl.io.capture`); with ``--method onnx|torch`` the model's
  camera must be this calibration's (its shear is the model's);
* frames ``.npy`` / ``.h5`` / ``.tif``, (T, views, bins) sinograms or (T, sensor_length)
  lines, with ``--geometry`` (YAML or JSON of a :class:`~lift_dl.geometry.LiftGeometry`);
  with ``--method onnx|torch`` the camera comes from ``--model`` (an exported ``.onnx``
  or a training checkpoint) and ``--geometry``, when given, must match it.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ..cores import busy_cores_warning
from ..errors import one_line
from ..geometry import LiftGeometry
from ..io import CaptureLayout, layout_for, load_capture, read_frames
from ..io.cube import CUBE_SUFFIXES, cube_file_datasets
from .flow import RowView, capture_psf, cube_montage, file_geometry, parse_rows, read_geometry, write_cube
from .focus import bright_rows, focus_residual, focus_shear
from .reconstructor import BACKENDS, make_reconstructor

LEARNED = ("onnx", "torch")

#: Largest view disagreement (relative FISTA-L1 residual on the bright rows, see
#: :func:`focus_residual`) of a calibration that fits its capture. On the shared captures
#: the right calibration leaves 0.18-0.24 at the best shear, the other camera's 0.39 or
#: more (README, "The DANN on the real camera"); 0.3 sits between them.
FIT_THRESHOLD = 0.3



def check_args(args) -> None:
    """Every argument checked before any work: one clear error naming the option."""
    for flag, value, low in (("--iterations", args.iterations, 1), ("--rl-iterations", args.rl_iterations, 1),
                             ("--chunk", args.chunk, 1), ("--threads", args.threads, 1),
                             ("--refine", args.refine, 0)):
        if value is not None and value < low:
            raise ValueError(f"{flag} must be >= {low}, got {value}")
    if args.weight is not None and not (args.weight >= 0 and np.isfinite(args.weight)):
        raise ValueError(f"--weight must be a finite number >= 0, got {args.weight}")
    if args.method != "fista":
        given = [f for f, v in (("--iterations", args.iterations), ("--reg", args.reg), ("--weight", args.weight))
                 if v is not None]
        if given:
            raise ValueError(f"{', '.join(given)} apply to --method fista only, not {args.method}")
    if args.refine and args.method not in LEARNED:
        raise ValueError(f"--refine applies to the learned methods ({', '.join(sorted(LEARNED))}), not {args.method}")
    if args.shear not in (None, "auto"):
        try:
            float(args.shear)
        except ValueError:
            raise ValueError(f"--shear must be a number or 'auto', got {args.shear!r}") from None
    if args.psf is not None and not args.deconvolve:
        raise ValueError("--psf is the PSF of --deconvolve; pass --deconvolve too, or leave --psf out")
    if args.psf is not None and Path(args.input).suffix.lower() == ".mat":
        raise ValueError("--psf applies to frame files; a capture is deconvolved with its calibration's PSF")
    if args.montage is not None and Path(args.montage).suffix.lower() != ".png":
        raise ValueError(f"--montage must name a .png file, got {args.montage}")
    if args.montage is not None and Path(args.montage).is_dir():
        raise ValueError(f"--montage {args.montage} is a folder; name the .png file")
    if args.key is not None and Path(args.input).suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"--key names a dataset of an .h5 input; {args.input} is not one")
    out, inp = Path(args.output), Path(args.input)
    if out.is_dir():
        raise ValueError(f"--output {out} is a folder; name the cube file, e.g. {out / 'cube.h5'}")
    if out.suffix.lower() not in CUBE_SUFFIXES:
        raise ValueError(f"--output {out} has an unknown suffix {out.suffix!r}; known: {', '.join(CUBE_SUFFIXES)}")
    for flag, path in (("--output", out), ("--montage", Path(args.montage) if args.montage else None)):
        if path is not None and inp.exists() and path.exists() and path.samefile(inp):
            raise ValueError(f"{flag} {path} is the input file; write the result elsewhere")
    if out.suffix.lower() in (".h5", ".hdf5") and out.is_file() and not args.overwrite:
        others = cube_file_datasets(out)
        if others:
            raise ValueError(f"--output {out} holds other datasets {others[:4]}; replacing it would lose them "
                             "(pass --overwrite to replace it anyway)")


def _capture_frames(args, notes: dict):
    """Sinograms, geometry, PSF, rows, default iterations and masks of a capture ``.mat``."""
    capture = load_capture(args.input, args.calibration)
    calib = capture.calibration
    image = capture.corrected(distortion=False if args.no_distortion else None)
    rows = parse_rows(args.rows, capture.n_rows)
    image = image[rows]
    layout = dict(depth=args.depth, resample_windows=args.resample_windows)
    model_geometry = _model_geometry(args)
    if model_geometry is not None:      # the model fixes the camera: its calibration, shear, windows
        if args.depth is not None or args.resample_windows or args.shear not in (None, "auto"):
            raise ValueError(f"--shear, --depth and --resample-windows are fixed by --model {args.model} "
                             f"(camera {model_geometry.name}); leave them out")
        lay = layout_for(model_geometry, calib, image.shape[1])
        shear, misfit = lay.shear, None
    else:
        if args.shear in (None, "auto"):
            t0 = time.perf_counter()
            shear, table = focus_shear(image, calib, **layout)
            misfit = min(table.values())
            notes["focus_seconds"] = round(time.perf_counter() - t0, 3)
        else:
            shear, misfit = float(args.shear), None
        lay = CaptureLayout(calib, image.shape[1], shear=shear, **layout)
    fit_check = None if args.no_fit_check else _fit_check(args, image, calib, shear, misfit, layout, notes)
    if fit_check is not None and (misfit is not None or args.method not in LEARNED):
        fit_check()     # known already (the shear search), or before a slow solver: refuse before any work
        fit_check = None
    psf = capture_psf(capture) if args.deconvolve else None
    notes.update(source=str(args.input), calibration=calib.source, shear=round(shear, 4),
                 depth=args.depth, resample_windows=bool(args.resample_windows))
    # The camera's disc and measured bins are part of lay.geometry (its operator applies them).
    return dict(frames=lay.sinograms(image), geometry=lay.geometry, psf=psf, rows=rows,
                iterations=30 if capture.transient else 50, support=None, measured=None, fit_check=fit_check)


def _fit_check(args, image, calib, shear: float, misfit: float | None, layout: dict, notes: dict):
    """The check that ``calib`` fits the capture (:data:`FIT_THRESHOLD`), as a function that
    raises or returns the attributes to record; it computes the misfit when not yet known
    (FISTA on the bright rows, torch at 1 thread: it may run in a thread beside the solver)."""
    def check() -> dict:
        import torch
        torch.set_num_threads(1)        # per thread: a worker thread does not inherit it
        value = misfit if misfit is not None else focus_residual(image[bright_rows(image)], calib, shear, **layout)
        if value > FIT_THRESHOLD:
            raise ValueError(f"calibration {calib.source} does not fit capture {args.input}: its views disagree "
                             f"(relative residual {value:.3f} at shear {shear:g}, above {FIT_THRESHOLD} that no "
                             "shared capture with its own calibration exceeds); give the capture's own calibration, "
                             "or --no-fit-check to reconstruct anyway")
        notes["calibration_misfit"] = round(float(value), 4)
        return {"calibration_misfit": notes["calibration_misfit"]}
    return check


def _model_geometry(args) -> LiftGeometry | None:
    """The camera of ``--model`` for the learned methods (None for the classical ones); the
    model, opened once, is kept in ``args.opened_model`` for the reconstructor."""
    if args.method not in LEARNED:
        if args.model is not None:
            raise ValueError(f"--model is for --method {' or '.join(LEARNED)}, not {args.method}")
        return None
    if args.model is None:
        raise ValueError(f"--method {args.method} needs --model (an exported .onnx or a checkpoint)")
    if args.method == "onnx":
        from ..export import OnnxModel
        args.opened_model = OnnxModel(args.model, threads=args.threads)
    else:
        from ..train.checkpoints import load_model
        args.opened_model = load_model(Path(args.model))
    return args.opened_model.geometry


def _file_frames(args, notes: dict):
    """The same for a frame file with ``--geometry`` (or the camera of ``--model``)."""
    model_geometry = _model_geometry(args)
    own = file_geometry(args.input) if args.geometry is None else None
    if args.geometry is None and model_geometry is None and own is None:
        raise ValueError(f"{args.input} is not a capture .mat and carries no geometry: give its camera "
                         "with --geometry")
    for flag, value in (("--shear", args.shear), ("--depth", args.depth), ("--calibration", args.calibration)):
        if value is not None:
            raise ValueError(f"{flag} applies to capture .mat files; a frame file's camera is its --geometry")
    if args.resample_windows or args.no_distortion:
        raise ValueError("--resample-windows and --no-distortion apply to capture .mat files only")
    geometry = read_geometry(args.geometry) if args.geometry else (model_geometry or own)
    if model_geometry is not None and geometry.fingerprint() != model_geometry.fingerprint():
        raise ValueError(f"--model {args.model} was made for geometry {model_geometry.name} "
                         f"({model_geometry.fingerprint()}), --geometry is {geometry.name} ({geometry.fingerprint()}): "
                         f"{model_geometry.differences(geometry)}")
    frames = read_frames(args.input, args.key)
    if frames.ndim >= 1 and frames.shape[0] == 0:
        raise ValueError(f"{args.input} holds no frames (shape {tuple(frames.shape)})")
    if frames.ndim == 1 or (frames.ndim == 2 and frames.shape[-1] != geometry.sensor_length):
        raise ValueError(f"{args.input}: frames of shape {frames.shape} need a leading time axis "
                         f"(T, views, bins) or (T, sensor_length={geometry.sensor_length})")
    rows = parse_rows(args.rows, frames.shape[0])
    psf = None
    if args.deconvolve:
        if args.psf is None:
            raise ValueError("--deconvolve on a frame file needs --psf (a 2D .npy)")
        psf = read_frames(args.psf)
        if psf.ndim != 2:
            raise ValueError(f"--psf {args.psf} must hold a 2D array, got shape {psf.shape}")
        psf = np.asarray(psf)
    notes.update(source=str(args.input))
    return dict(frames=RowView(frames, rows), geometry=geometry, psf=psf, rows=rows,
                iterations=50, support=None, measured=None, fit_check=None)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lift reconstruct", description=__doc__.split("\n\n")[0])
    p.add_argument("--input", required=True, help="capture .mat, or frames .npy/.h5/.tif")
    p.add_argument("--output", required=True, help="datacube .h5/.npy/.tif (T, N, N)")
    p.add_argument("--calibration", help="Calib_Res .mat (default: the capture's own)")
    p.add_argument("--geometry", help="camera .yaml/.json for frame files")
    p.add_argument("--method", default="fista", choices=sorted(BACKENDS))
    p.add_argument("--model", help="for --method onnx: the exported .onnx; for torch: a training checkpoint")
    p.add_argument("--rows", help="time rows a:b (python slice; default all)")
    p.add_argument("--iterations", type=int, help="FISTA iterations (default 50 for one line, 30 for a volume)")
    p.add_argument("--reg", choices=["l1", "tv", "none"],
                   help="FISTA regulariser; default l1 for captures (sparse light-in-flight scenes, as the "
                        "authors) and tv for frame files (extended scenes; issue 17 measured 21.5 dB for tv "
                        "against 20.1 dB for l1 on synthetic test frames)")
    p.add_argument("--weight", type=float, help="regularisation weight, relative to the data scale (default 1e-3)")
    p.add_argument("--deconvolve", action="store_true", help="Richardson-Lucy with the calibrated PSF")
    p.add_argument("--rl-iterations", type=int, default=10)
    p.add_argument("--psf", help="2D PSF .npy for --deconvolve on frame files")
    p.add_argument("--refine", type=int, default=0, help="--method onnx/torch: K data-consistency iterations "
                   "after the network (FISTA-L1 warm-started from its output; lowers the data residual)")
    p.add_argument("--montage", help="PNG montage of selected frames and the projections")
    p.add_argument("--chunk", type=int, default=64, help="time rows per reconstruction chunk")
    p.add_argument("--all-frames", action="store_true",
                   help="reconstruct every frame; by default the frames without light (below the noise floor "
                        "of the input's own darkest rows, lift_dl.infer.lit) are written as exact zeros unsolved")
    p.add_argument("--shear", help="captures: refocus shear in pixels per lenslet step, or 'auto' "
                                   "(the default: the shear whose views agree best)")
    p.add_argument("--depth", type=int, help="use column k of the calibration's cntx_depth as centres")
    p.add_argument("--resample-windows", action="store_true",
                   help="resample each window to N samples (the authors' way) instead of raw pixels")
    p.add_argument("--no-distortion", action="store_true", help="skip the streak distortion correction")
    p.add_argument("--no-fit-check", action="store_true",
                   help="captures: skip the check that the calibration fits the capture (views agree)")
    p.add_argument("--support", choices=["disc", "none"], help="default: disc for captures, none for frames")
    p.add_argument("--key", help="dataset name in an .h5 input (default: frames, sinograms, lines, measurements, "
                                 "cube, image_t, or the only dataset)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an --output .h5 that holds datasets other than a cube")
    p.add_argument("--threads", type=int, default=1,
                   help="CPU threads of the solver: torch's, or onnxruntime's for --method onnx, whose torch "
                        "steps (fit check, refine) stay at 1 (default 1: the per-frame operations are small, "
                        "and on a busy 2-core machine 2 torch threads ran 6x slower)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args) -> dict:
    """Do what ``args`` say; returns the notes stored with the cube plus timings."""
    check_args(args)
    import torch
    before = torch.get_num_threads()
    # onnxruntime takes --threads; torch's small steps beside it ran 7x slower at 2 threads on
    # busy cores (the fit check: 8.6 s against 1.3 s at load 8, README "Speed of a whole capture")
    torch.set_num_threads(1 if args.method == "onnx" else args.threads)
    if busy := busy_cores_warning(args.threads):
        print(f"lift reconstruct: warning: {busy} (--threads 1)", file=sys.stderr)
    try:
        return _run(args)
    finally:
        torch.set_num_threads(before)


def _run(args) -> dict:
    start = time.perf_counter()
    notes: dict = {}
    is_capture = Path(args.input).suffix.lower() == ".mat"
    job = (_capture_frames if is_capture else _file_frames)(args, notes)
    frames, geometry, rows = job["frames"], job["geometry"], job["rows"]
    if is_capture and args.support == "none":
        raise ValueError("--support none does not apply to a capture: its camera sees the disc of its "
                         "lenslets only (part of the calibrated geometry)")
    support = job["support"] if args.support is None else (None if args.support == "none" else args.support)
    options = dict(chunk=args.chunk, support=support, measured=job["measured"], psf=job["psf"],
                   rl_iterations=args.rl_iterations, progress=not args.quiet, skip_dark=not args.all_frames)
    if args.method in LEARNED:
        options.update(model=args.opened_model, refine=args.refine)
        notes.update(model=str(args.model), refine=args.refine)
    if args.method == "fista":
        reg = args.reg or ("l1" if is_capture else "tv")
        weight = 1e-3 if args.weight is None else args.weight
        options.update(reg=None if reg == "none" else reg, weight=weight,
                       iterations=job["iterations"] if args.iterations is None else args.iterations)
        notes.update(reg=reg, weight=weight, iterations=options["iterations"])
    recon = make_reconstructor(args.method, geometry, **options)
    notes.update(method=args.method, rows=[rows.start, rows.stop], deconvolve=bool(args.deconvolve),
                 support=support or ("disc" if geometry.support_disc else "none"))
    if job["fit_check"] is None:
        stats = write_cube(recon, frames, args.output, notes)
    else:   # a learned solver: the fit check (0.5-1 s of FISTA) runs beside it; a misfit discards the cube
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(1) as pool:
            stats = write_cube(recon, frames, args.output, notes, check=pool.submit(job["fit_check"]).result)
    if recon.lit is not None:
        notes.update(recon.lit.attrs())
    if args.montage:
        cube_montage(args.output, args.montage, rows,
                     title=f"{Path(args.input).stem}: {args.method}, rows {rows.start}:{rows.stop}")
    return {**notes, "frames": stats.frames, "seconds": stats.seconds,
            "ms_per_frame": 1e3 * stats.seconds_per_frame, "summary": stats.summary(),
            "solved": stats.solved, "solve_seconds": stats.solve_seconds,
            "total_seconds": time.perf_counter() - start}


def main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        out = run(args)
    except (ValueError, OSError) as err:
        parser.exit(2, f"lift reconstruct: {one_line(err)}\n")
    focus = f", focus {out['focus_seconds']:.1f} s (shear {out['shear']})" if "focus_seconds" in out else ""
    print(f"lift reconstruct: {out['summary']}{focus}; {out['total_seconds']:.1f} s in all; wrote {args.output}"
          + (f" and {args.montage}" if args.montage else ""))
    return 0
