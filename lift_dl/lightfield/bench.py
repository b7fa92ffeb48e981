"""Speed of a 7-plane focal stack plus depth: FISTA against the DANN through onnxruntime.

``python -m lift_dl.lightfield.bench [--frames 1016] [--size 128] [--threads 2] [--model m.onnx]``

Without ``--model`` an untrained DANN of the right shape (U-net depth 3, width 16) is
exported for timing only: its speed is that of a trained one, its depth maps are not.
Frames are a simulated slanted_dots snapshot repeated with Poisson noise, as a transient
capture of that many time rows. Times are best-of-``repeats`` for one frame (after a
warm-up) and one run for all frames.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ..geometry import LiftGeometry
from .depth import DepthOptions, run_depth
from .refocus import sinogram_planes
from .simulate import simulate


def _time(planes, frames, out, repeats: int, options: DepthOptions) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_depth(planes, frames, options, out, keep_stack=False, chunk=64, progress=False)
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lift_dl.lightfield.bench", description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=1016)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--model", help="exported DANN .onnx for lift7_depth at --size (default: untrained)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    g = LiftGeometry.preset("lift7_depth", args.size)
    shears = np.arange(-3.0, 3.5, 1.0)
    one = simulate("slanted_dots", g)["frames"]
    rng = np.random.default_rng(0)
    many = (rng.poisson(np.clip(one, 0, None) * 200 * rng.uniform(0.2, 1.0, (args.frames, 1, 1))) / 200
            ).astype(np.float32)
    options = DepthOptions(fusion="argmax")
    with tempfile.TemporaryDirectory() as tmp:
        model = args.model
        if model is None:
            from ..export import export_onnx
            from ..models import DANN
            torch.manual_seed(0)
            model = str(Path(tmp) / "dann.onnx")
            export_onnx(DANN(g, {"depth": 3, "base_width": 16}).eval(), model)
        methods = {"fista": dict(iterations=args.iterations, tol=0.0),
                   "onnx": dict(model=model, threads=args.threads)}
        res = {"geometry": g.name, "size": args.size, "planes": len(shears), "threads": args.threads,
               "trained_model": args.model is not None}
        for name, opts in methods.items():
            planes = sinogram_planes(name, g, shears, chunk=64, **opts)
            out = Path(tmp) / f"{name}.h5"
            _time(planes, one, out, 1, options)                               # warm-up
            res[f"{name}_1_frame_s"] = round(_time(planes, one, out, args.repeats, options), 4)
            res[f"{name}_{args.frames}_frames_s"] = round(_time(planes, many, out, 1, options), 2)
        res["speedup_1_frame"] = round(res["fista_1_frame_s"] / res["onnx_1_frame_s"], 1)
        res[f"speedup_{args.frames}_frames"] = round(res[f"fista_{args.frames}_frames_s"]
                                                     / res[f"onnx_{args.frames}_frames_s"], 1)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
