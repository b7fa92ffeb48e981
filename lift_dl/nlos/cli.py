"""``lift nlos simulate | reconstruct | sweep``: thin entry points over :mod:`lift_dl.nlos`."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .phasor import METHODS

WALL_METHODS = ("fista", "fbp", "dann", "truth")


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc


def _ints(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from exc


def _output(path: str, suffixes: tuple[str, ...]) -> Path:
    out = Path(path)
    if out.suffix.lower() not in suffixes:
        raise ValueError(f"output {out} must end in {' or '.join(suffixes)}")
    if not out.parent.is_dir():
        raise ValueError(f"output folder {out.parent} does not exist")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lift nlos", description="non-line-of-sight imaging through LIFT")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="render a hidden scene's wall transients and their LIFT measurements")
    s.add_argument("--scene", default="point", help="point | patch | letter_<c> (e.g. letter_T)")
    s.add_argument("--depth", type=float, default=0.5, help="scene distance from the wall, m")
    s.add_argument("--wall-size", type=float, default=1.0, help="side of the wall field, m")
    s.add_argument("--grid", type=int, default=64, help="wall samples per side (= LIFT image size)")
    s.add_argument("--views", type=int, default=14, help="LIFT projections: 7, 14, 21, 28 (7 per camera turn)")
    s.add_argument("--photons", type=float, default=1000.0, help="maximum expected count in the measurements")
    s.add_argument("--dt", type=float, default=8.0, help="time bin, ps")
    s.add_argument("--jitter", type=float, default=60.0, help="system jitter FWHM, ps")
    s.add_argument("--scene-size", type=float, default=0.4, help="side of a patch or letter, m")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--output", required=True, help="simulation .h5")
    r = sub.add_parser("reconstruct", help="LIFT data -> wall cube -> unwarp -> hidden volume")
    r.add_argument("--input", required=True, help="a `lift nlos simulate` .h5 or the authors' NLOS .mat")
    r.add_argument("--wall", choices=WALL_METHODS, default="fista",
                   help="wall cube from the LIFT data (fista: FISTA-TV; fbp; dann: the wall-cube DANN of "
                        "--model) or the simulation's own (truth)")
    r.add_argument("--model", default=None, help="for --wall dann: an exported .onnx or a training checkpoint .ckpt")
    r.add_argument("--method", choices=METHODS, default="rsd", help="phasor-field reconstruction")
    r.add_argument("--coherence", action="store_true", help="coherence factor (backprojection)")
    r.add_argument("--wavelength", type=float, default=8.0, help="phasor wavelength, voxel sizes")
    r.add_argument("--cycles", type=float, default=3.0, help="phasor cycles")
    r.add_argument("--tv-weight", type=float, default=0.02, help="FISTA-TV weight (relative to the data scale)")
    r.add_argument("--iterations", type=int, default=50, help="FISTA iterations per time bin")
    r.add_argument("--voxel", type=float, default=6.0, help="voxel size for captures, mm")
    r.add_argument("--shape", type=_ints, default=[100, 100, 100], help="Z,Y,X voxels for captures")
    r.add_argument("--depth-start", type=float, default=None, help="nearest plane for captures, m")
    r.add_argument("--t0", type=float, default=None, help="time-zero bin of a capture (default -ReceiveDelay)")
    r.add_argument("--time-rows", type=_ints, default=None, help="first,last streak rows to use (captures)")
    r.add_argument("--output", required=True, help="hidden volume .h5")
    r.add_argument("--montage", default=None, help="PNG of the depth MIP, depth and top view")
    w = sub.add_parser("sweep", help="projections x photons against point scanning (Supplementary Figs. 10-12)")
    w.add_argument("--scene", default="letter_T")
    w.add_argument("--views", type=_ints, default=[7, 14, 21, 28])
    w.add_argument("--photons", type=_floats, default=[50, 100, 500, 2000])
    w.add_argument("--depth", type=float, default=0.5)
    w.add_argument("--wall-size", type=float, default=1.0)
    w.add_argument("--grid", type=int, default=32)
    w.add_argument("--dt", type=float, default=10.0, help="time bin, ps")
    w.add_argument("--iterations", type=int, default=30)
    w.add_argument("--tv-weight", type=float, default=0.02)
    w.add_argument("--wall", default="fista", help="wall methods for LIFT, comma-separated: fista, dann")
    w.add_argument("--model", default=None,
                   help="for dann: wall-cube DANN file(s) (.onnx/.ckpt), comma-separated; each view count "
                        "uses the one made for its camera")
    w.add_argument("--seed", type=int, default=0)
    w.add_argument("--wavelength", type=float, default=4.0, help="phasor wavelength, voxel sizes (>= 2)")
    w.add_argument("--output", required=True, help="folder for nlos_sweep.csv, .md, .png")
    return p


def _simulate(args) -> dict:
    from .simulate import simulate, write_simulation
    out = _output(args.output, (".h5", ".hdf5"))
    sim = simulate(args.scene, args.depth, wall_size=args.wall_size, grid=args.grid, views=args.views,
                   photons=args.photons, dt=args.dt * 1e-12, jitter_fwhm=args.jitter * 1e-12,
                   scene_size=args.scene_size, seed=args.seed)
    write_simulation(out, sim)
    return {"output": str(out), "wall": list(sim.wall.shape), "hidden": list(sim.hidden.shape),
            "measurements": list(sim.measurements.shape), "views": args.views}


def _reconstruct(args) -> dict:
    from .hidden import save_hidden_png, write_hidden
    out = _output(args.output, (".h5", ".hdf5"))
    if args.montage is not None:
        _output(args.montage, (".png",))
    if (args.model is not None) != (args.wall == "dann"):
        raise ValueError("--model goes with --wall dann (and --wall dann needs --model)")
    src = Path(args.input)
    if src.suffix.lower() == ".mat":
        from .capture import load_nlos_capture, reconstruct_capture
        if args.wall == "dann":
            raise ValueError("--wall dann reads simulated files (`lift nlos simulate`); a capture's camera "
                             "(its calibrated disc and sensor bins) needs a DANN trained for it")
        cap = load_nlos_capture(src)
        if args.wall == "truth":
            raise ValueError("a capture has no ground-truth wall cube; use --wall fista or fbp")
        if len(args.shape) != 3:
            raise ValueError(f"--shape needs Z,Y,X, got {args.shape}")
        vol, grid, notes = reconstruct_capture(
            cap, wall=args.wall, method=args.method, coherence=args.coherence, voxel=args.voxel * 1e-3,
            shape=tuple(args.shape), depth_start=args.depth_start, wavelength_voxels=args.wavelength,
            cycles=args.cycles, weight=args.tv_weight, iterations=args.iterations,
            rows=None if args.time_rows is None else tuple(args.time_rows), t0=args.t0, progress=True)
        reference = None
    else:
        from .simulate import read_simulation, reconstruct_simulation
        sim = read_simulation(src)
        vol, _, notes = reconstruct_simulation(sim, args.wall, args.method, coherence=args.coherence,
                                               wavelength_voxels=args.wavelength, cycles=args.cycles,
                                               weight=args.tv_weight, iterations=args.iterations,
                                               model=args.model, progress=True)
        grid, reference = sim.grid, sim.hidden
    attrs = {"method": args.method, "wall": args.wall, "coherence": bool(args.coherence), "source": str(src),
             **{k: v for k, v in notes.items() if isinstance(v, (int, float, str))}}
    write_hidden(out, vol, grid, attrs)
    if args.montage is not None:
        save_hidden_png(args.montage, vol, grid, f"{src.name}: wall {args.wall}, {args.method}", reference)
    z, y, x = grid.axes()
    peak = np.unravel_index(int(np.argmax(vol)), vol.shape)
    return {"output": str(out), "shape": list(vol.shape), "peak_xyz_m": [float(x[peak[2]]), float(y[peak[1]]),
            float(z[peak[0]])], **notes}


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "simulate":
            result = _simulate(args)
        elif args.command == "reconstruct":
            result = _reconstruct(args)
        else:
            from .sweep import run_sweep
            result = run_sweep(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"lift nlos {args.command}: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, default=float))
    return 0
