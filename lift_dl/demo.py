"""``lift demo``: the main job on an embedded default, no downloads.

1. Reconstruct the Shepp-Logan phantom at the paper's limited-view 7-lenslet
   geometry with FBP and FISTA-TV (PSNR and time per method).
2. Generate the quick synthetic dataset, train the DANN (``experiment=quick``),
   export it to ONNX, reconstruct the test frames through onnxruntime as one
   streamed datacube, and write the error-against-run-time report.

Everything lands in ``--output`` (default ``outputs/demo``).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from .geometry import LiftGeometry
from .operator import LiftOperator
from .phantoms import rasterize_ellipses, shepp_logan_ellipses


def phantom_table(image_size: int = 128, photons: float | None = 100.0, seed: int = 0) -> list[dict]:
    """FBP and FISTA-TV on Shepp-Logan, lift7_limited: rows of method, psnr, ms."""
    from .data import NoiseModel
    from .metrics import psnr
    from .recon import fbp, fista

    g = LiftGeometry.preset("lift7_limited", image_size=image_size)
    op = LiftOperator(g)
    x = torch.from_numpy(rasterize_ellipses(shepp_logan_ellipses(image_size), image_size)).float()
    y = op.A(x)
    if photons is not None:
        y = NoiseModel(photons=photons).apply(y[None], torch.Generator().manual_seed(seed))[0]
    op.norm()
    rows = []
    for name, fn in (("FBP", lambda: fbp(op, y)),
                     ("FISTA-TV (200 it.)", lambda: fista(op, y, reg="tv", weight=3e-3, max_iter=200)[0])):
        t0 = time.perf_counter()
        out = fn()
        ms = (time.perf_counter() - t0) * 1e3
        rows.append(dict(method=name, psnr=float(psnr(out.clamp(0, 1), x)), ms=ms))
    return rows


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="lift demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output", default="outputs/demo")
    p.add_argument("--phantom-only", action="store_true", help="stop after step 1")
    args = p.parse_args(argv)
    print("== 1. Shepp-Logan, lift7_limited (7 views over [-45, 45] deg), N=128, 100 photons")
    for r in phantom_table():
        print(f"   {r['method']:<20} PSNR {r['psnr']:6.2f} dB   {r['ms']:8.1f} ms")
    if args.phantom_only:
        return 0
    from .pipeline import quick_pipeline
    quick_pipeline(Path(args.output))
    return 0
