"""``lift report``: error-runtime | ablation | captures | generalisation."""
from __future__ import annotations

import argparse

from ..errors import one_line
from . import defaults as D


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lift report")
    sub = p.add_subparsers(dest="what", required=True)
    er = sub.add_parser("error-runtime", help="PSNR/SSIM against ms per frame: FBP, FISTA-TV, DANN torch/ONNX")
    er.add_argument("--checkpoint", required=True)
    er.add_argument("--data", required=True, help="test split .h5 of the model's geometry")
    er.add_argument("--output", required=True, help="folder for error_runtime.csv/.md/.png")
    er.add_argument("--onnx", help="exported model (default: export the checkpoint into --output)")
    er.add_argument("--frames", type=int, default=D.ER_FRAMES, help=f"test frames (default {D.ER_FRAMES})")
    er.add_argument("--repeat", type=int, default=D.ER_REPEAT,
                    help=f"time each method this many times, keep the best (default {D.ER_REPEAT})")
    er.add_argument("--fista-weight", type=float, help="default: the weight tuned by the training run")
    er.add_argument("--threads", type=int, default=D.ER_THREADS, help="CPU threads for every method, torch and "
                    f"onnxruntime (default {D.ER_THREADS}: stable timings on a shared machine)")
    ab = sub.add_parser("ablation", help="one table and plots from a train.py -m sweep folder")
    ab.add_argument("sweep", help="the sweep folder (hydra.sweep.dir)")
    ab.add_argument("--output", required=True, help="folder for ablation.csv/.md/.png")
    cp = sub.add_parser("captures", help="the authors' captures of one camera: FISTA, FISTA+RL, DANN, DANN+RL")
    cp.add_argument("--model", required=True, help="the camera's exported DANN (.onnx)")
    cp.add_argument("--captures", required=True, help="folder of captures (with Calib_Res.mat, or each its own)")
    cp.add_argument("--output", required=True, help="folder for captures.csv/.md and one PNG per capture")
    cp.add_argument("--rows", help="time rows a:b of every capture (default all)")
    cp.add_argument("--every", type=int, default=D.CP_EVERY,
                    help=f"reconstruct every k-th of those rows (default {D.CP_EVERY}; 1: all)")
    cp.add_argument("--threads", type=int, default=D.CP_THREADS, help=f"onnxruntime threads (default {D.CP_THREADS})")
    cp.add_argument("--refine", type=int, default=D.CP_REFINE, help="also DANN + K data-consistency iterations "
                    f"(FISTA-L1 warm-started from the DANN), with and without RL (default {D.CP_REFINE}: none)")
    cp.add_argument("--rl-iterations", type=int, default=D.CP_RL_ITERATIONS, help="Richardson-Lucy iterations of "
                    f"the + RL methods (default {D.CP_RL_ITERATIONS}, the authors')")
    ge = sub.add_parser("generalisation", help="learned models and tuned FISTA-TV on scenes no model trains on")
    ge.add_argument("--model", action="append", required=True, help="a training checkpoint (repeat for more)")
    ge.add_argument("--output", required=True, help="folder for generalisation.csv/.md/.png, generalisation_errors.png")
    ge.add_argument("--frames", type=int, default=D.FRAMES, help="test frames per set")
    ge.add_argument("--tune-frames", type=int, default=D.TUNE_FRAMES, help="frames per set that tune FISTA-TV's weight")
    ge.add_argument("--photons", type=float, default=D.PHOTONS, help="photons per measurement pixel (0: noiseless)")
    ge.add_argument("--fista-iter", type=int, default=D.FISTA_ITER)
    ge.add_argument("--sets", nargs="+", default=list(D.SETS), help=f"default: all ({' '.join(D.SETS)})")
    return p


def main(argv: list[str]) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    try:
        if args.what == "error-runtime":
            from .error_runtime import monotonicity_warnings, run
            rows = run(args.checkpoint, args.data, args.output, args.onnx, args.frames, args.fista_weight,
                       args.repeat, args.threads)
            for r in rows:
                print(f"{r['method']:<11} {str(r['iterations']):>4}  PSNR {r['psnr']:6.2f} dB  "
                      f"SSIM {r['ssim']:.3f}  {r['ms_per_frame']:9.3f} ms/frame")
            for line in monotonicity_warnings(rows):
                print(f"warning: {line}")
            print(f"wrote {args.output}/error_runtime.csv, .md, .png")
        elif args.what == "captures":
            from .captures import run as run_captures
            rows = run_captures(args.model, args.captures, args.output, rows=args.rows, every=args.every,
                                threads=args.threads, refine=args.refine,
                                rl_iterations=args.rl_iterations)
            print(f"{len({r['capture'] for r in rows})} captures, {len(rows)} figures -> {args.output}/captures.csv, "
                  "captures.md and one PNG per capture")
        elif args.what == "generalisation":
            from .generalisation import run as generalise
            rows = generalise(args.model, args.output, args.frames, args.tune_frames, args.photons or None,
                              fista_iter=args.fista_iter, sets=args.sets)
            for r in rows:
                print(f"{r['set']:<20} {r['method']:<14} PSNR {r['psnr']:6.2f} dB  SSIM {r['ssim']:.3f}  "
                      f"{r['ms_per_frame']:9.3f} ms/frame")
            print(f"wrote {args.output}/generalisation.csv, .md, .png, generalisation_errors.png")
        else:
            from .ablation import collect, write_ablation
            rows = collect(args.sweep)
            paths = write_ablation(rows, args.output)
            bad = sorted({(r["job"], r["status"]) for r in rows if r["status"] != "complete"})
            print(f"{len({r['job'] for r in rows})} jobs, {len(rows)} rows -> {', '.join(map(str, paths.values()))}")
            for job, status in bad:
                print(f"   job {job}: {status}")
    except (ValueError, OSError) as err:
        p.exit(2, f"lift report: {one_line(err)}\n")
    return 0
