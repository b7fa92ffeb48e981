"""``lift lenslets`` (Eq. 9-10 analysis) and ``lift depth`` (focal stack -> depth, all-in-focus).

``lift depth`` takes a light-field file from ``lift simulate light-field`` (frames with
the geometry in its attributes), frames with ``--geometry``, or a capture ``.mat`` with
its calibration; ``--method`` is any reconstruction backend (fista, fbp, onnx, torch).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from .lenslets import analyse


def parse_angles(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise ValueError(f"--angles must be numbers separated by spaces or commas, got {text!r}") from None
    return values


def parse_shears(text: str) -> np.ndarray:
    """``"a:b:step"`` (inclusive) or a comma/space list."""
    try:
        if ":" in text:
            a, b, step = (float(v) for v in text.split(":"))
            if not step > 0:
                raise ValueError
            return np.round(np.arange(a, b + step / 2, step), 9)
        return np.array([float(v) for v in text.replace(",", " ").split()])
    except ValueError:
        raise ValueError(f"--shears must be a:b:step (step > 0) or a list of numbers, got {text!r}") from None


def _stride(every: int) -> int:
    if every < 1:
        raise ValueError(f"--every must be a positive integer, got {every}")
    return every


def lenslets_main(argv: list[str]) -> int:
    """``lift lenslets --angles "..." [--positions "..."] [--search] [--json]``."""
    p = argparse.ArgumentParser(prog="lift lenslets", description="lenslet arrangement analysis (Eqs. 9-10)")
    p.add_argument("--angles", required=True, help="lenslet angles, authors' convention (deg), sensor order")
    p.add_argument("--positions", help="lenslet positions u_i (default: centred index)")
    p.add_argument("--search", action="store_true", help="search all orders for the best depth-sense / DOF order")
    p.add_argument("--json", action="store_true", help="print JSON")
    args = p.parse_args(argv)
    try:
        res = analyse(parse_angles(args.angles), None if args.positions is None else parse_angles(args.positions),
                      search=args.search)
    except ValueError as exc:
        p.exit(2, f"lift lenslets: error: {exc}\n")
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"m1 = {res['m1']:.4f}, m2 = {res['m2']:.4f} (largest |m1| of any order {res['m1_max']:.4f}): "
          f"{res['kind']}")
    if args.search:
        print(f"best depth-sense order {res['best_depth_sense_order']} (m1 {res['best_depth_sense_m1']:.2e}); "
              f"best DOF order {res['best_dof_order']} (m1 {res['best_dof_m1']:.4f}); this order ranks "
              f"{res['rank']} of {res['orders_searched']} by |m1|")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from ..infer.reconstructor import BACKENDS
    from . import focus as fm
    from .depth import COREGISTRATIONS, FUSIONS, SPOT_FOCUS
    p = argparse.ArgumentParser(prog="lift depth", description="focal stack -> depth map, confidence, all-in-focus")
    p.add_argument("--input", required=True, help="light-field .h5, frames (.npy/.h5/.tif), or capture .mat")
    p.add_argument("--calibration", help="Calib_Res .mat of a capture (default: the capture's own)")
    p.add_argument("--geometry", help="geometry YAML/JSON for a frames file without one")
    p.add_argument("--method", default="fista", help=f"reconstruction backend: {', '.join(sorted(BACKENDS))}")
    p.add_argument("--model", help="exported .onnx or checkpoint for --method onnx|torch")
    p.add_argument("--shears", help="planes: a:b:step or a list (default: -3:3:1, or the calibration's range "
                                    "in 7 planes for a capture)")
    p.add_argument("--dof", action="store_true", help="DOF-version shear s*tan(theta_i) instead of s*u_i")
    p.add_argument("--mode", choices=("operator", "shift"), help="refocus by sheared operator or shifted data")
    p.add_argument("--rows", help="time rows a:b of a transient input (default all)")
    p.add_argument("--every", type=int, default=1, help="keep every k-th of those rows (default 1)")
    p.add_argument("--iterations", type=int, help="FISTA iterations (default 30)")
    p.add_argument("--measure", default="sml", choices=fm.MEASURES)
    p.add_argument("--window", type=int, default=5)
    p.add_argument("--denoise", default="none", choices=fm.DENOISERS)
    p.add_argument("--coregister", default="none", choices=COREGISTRATIONS)
    p.add_argument("--fusion", choices=FUSIONS, help="all-in-focus fusion (default: layered for one "
                                                     "simulated frame, graphcut otherwise)")
    p.add_argument("--min-confidence", type=float, default=0.05)
    p.add_argument("--spots", type=int, default=0, help="also find this many bright spots per frame and their "
                                                        "depths (dataset 'spots', plane fit in attrs)")
    p.add_argument("--spot-focus", default="consistency", choices=SPOT_FOCUS,
                   help="per-spot depth: data consistency of the spot's re-projected window (default), "
                        "the image focus measure, or fit: position and shear fitted to all views' data "
                        "(dataset spot_fit: depth_std, residual)")
    p.add_argument("--spot-window", type=int, default=9, help="spot window side, pixels (odd)")
    p.add_argument("--no-stack", action="store_true", help="do not store the focal stack")
    p.add_argument("--all-frames", action="store_true", help="a capture: focus every row, also the signal-free "
                                                              "ones (default: only the rows that hold light)")
    p.add_argument("--chunk", type=int, default=16, help="frames per block")
    p.add_argument("--output", required=True, help="output .h5")
    p.add_argument("--montage", help="PNG of the results")
    return p


def _inputs(args):
    """(planes, frames, geometry, attrs) for the three kinds of input."""
    from pathlib import Path
    from .refocus import capture_planes, sinogram_planes
    opts = {}
    if args.model:
        opts["model"] = args.model
    if args.method == "onnx":
        opts["threads"] = 1            # one onnxruntime thread per block, blocks side by side (onnx_ahead)
    if args.iterations and args.method == "fista":
        opts["iterations"] = args.iterations
    path = Path(args.input)
    if path.suffix.lower() == ".mat":
        from ..infer.flow import parse_rows
        from ..io import load_capture
        from .calibration import calibration_shears, check_in_range
        if args.dof or args.mode:
            raise ValueError("--dof and --mode apply to sinogram frames; a capture is refocused by moving "
                             "its lenslet windows (s * u_i), learned backends by shifting the data")
        capture = load_capture(path, args.calibration)
        calib = capture.calibration
        image = capture.corrected()
        rows = parse_rows(args.rows, capture.n_rows)
        image = image[rows][::_stride(args.every)]
        cal = calibration_shears(calib)
        shears = (np.linspace(cal.min(), cal.max(), 7) if args.shears is None else parse_shears(args.shears))
        check_in_range(shears, calib)
        if args.method == "fista":
            opts.setdefault("iterations", 30 if capture.transient else 50)
        planes = capture_planes(args.method, calib, image.shape[1], shears, support="disc", **opts)
        attrs = {"source": str(path), "calibration": calib.source, "calibration_shears": cal.tolist(),
                 "rows": [rows.start, rows.stop], "every": args.every}
        if not (args.all_frames or args.spots):       # spots are fitted over every frame
            from ..infer.lit import lit_frames
            from ..io.capture import CaptureLayout
            lay = CaptureLayout(calib, image.shape[1], shear=float(np.median(shears)))
            lit = lit_frames(lay.sinograms(image), lay.measured)
            attrs.update(lit.attrs(), lit_mask=lit.mask)
        return planes, image, None, attrs
    from ..io import read_frames
    frames = read_frames(path)
    geometry = None
    attrs = {"source": str(path)}
    from ..infer.flow import file_geometry, read_geometry
    if args.geometry:
        geometry = read_geometry(args.geometry)
    elif (geometry := file_geometry(path)) is not None:
        attrs["scene"] = str(frames.file.attrs.get("scene", ""))
    if geometry is None and args.method not in ("onnx", "torch"):
        raise ValueError(f"{path} carries no geometry: give --geometry")
    if args.rows or args.every != 1:
        from ..infer.flow import parse_rows
        frames = frames[parse_rows(args.rows, frames.shape[0])][::_stride(args.every)]
    frames = np.asarray(frames, dtype=np.float32)
    shears = parse_shears(args.shears or "-3:3:1")
    planes = sinogram_planes(args.method, geometry, shears, mode=args.mode, dof=args.dof, **opts)
    return planes, frames, planes[0].reconstructor.geometry if geometry is None else geometry, attrs


def onnx_ahead() -> int:
    """Blocks the ONNX DANN reconstructs side by side, each on one onnxruntime thread, while the
    depth stage works: one per available core. On 2 cores two single-threaded blocks cost less
    CPU than one block on 2 threads (docs/lightfield.md, lf11); fewer blocks than cores (one
    frame) run on the idle ones' threads (:func:`~lift_dl.lightfield.refocus.focal_stack`)."""
    from ..cores import available_cores
    return max(available_cores(), 1)


def depth_main(argv: list[str]) -> int:
    """``lift depth --input X --output depth.h5 [--montage m.png]``."""
    from .depth import DepthOptions, run_depth
    p = build_parser()
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    try:
        if not str(args.output).lower().endswith((".h5", ".hdf5")):
            raise ValueError(f"--output must be an .h5 file, got {args.output}")
        planes, frames, geometry, attrs = _inputs(args)
        fusion = args.fusion or ("layered" if geometry is not None and len(frames) == 1
                                 and args.method in ("fista", "fbp") and args.coregister == "none"
                                 and not str(args.input).lower().endswith(".mat") else "graphcut")
        options = DepthOptions(measure=args.measure, window=args.window, denoise=args.denoise,
                               coregister=args.coregister, fusion=fusion, min_confidence=args.min_confidence,
                               spots=args.spots, spot_focus=args.spot_focus, spot_window=args.spot_window)
        attrs.update(method=args.method, dof=bool(args.dof))
        lit = attrs.pop("lit_mask", None)
        summary = run_depth(planes, frames, options, args.output, geometry=geometry, dof=args.dof,
                            keep_stack=not args.no_stack, chunk=args.chunk, attrs=attrs, lit=lit,
                            ahead=onnx_ahead() if args.method == "onnx" else 1)
    except (ValueError, FileNotFoundError) as exc:
        print(f"lift depth: error: {exc}", file=sys.stderr)
        return 2
    summary["seconds"] = round(time.perf_counter() - t0, 3)
    if summary["confident_fraction"] < 0.01:
        print(f"lift depth: warning: only {100 * summary['confident_fraction']:.2f}% of the pixels have a "
              f"confident depth (too little texture to focus); the others are NaN", file=sys.stderr)
    if args.montage:
        from .pictures import save_depth_montage
        save_depth_montage(args.output, args.montage)
        summary["montage"] = args.montage
    print(json.dumps(summary))
    return 0
