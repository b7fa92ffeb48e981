"""``lift bench``: speed figures printed side by side with a peer, in one run.

* ``lift bench operator``: A and A^T per frame at N=128, 7 views, T = 1, 64, 1000,
  against scikit-image's ``radon`` / ``iradon`` (filter off) on the same angles.
* ``lift bench fista``: 100 FISTA-TV iterations per frame, batched over T frames.
* ``lift bench data``: dataset synthesis and writing (lift_dl.data.bench).
"""
from __future__ import annotations

import argparse
import importlib
import time

import numpy as np
import torch

from .geometry import LiftGeometry
from .operator import LiftOperator


def _per_frame(fn, frames: int, repeat: int = 3) -> float:
    """Best-of-``repeat`` seconds per frame of ``fn()`` that handles ``frames`` frames."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / frames


def bench_operator(image_size: int = 128, preset: str = "lift7_limited",
                   frames=(1, 64, 1000), skimage_frames: int = 20) -> list[dict]:
    """Rows of {T, ours_A_us, ours_AT_us, skimage_radon_us, skimage_iradon_us, ratio}."""
    from skimage.transform import iradon, radon

    g = LiftGeometry.preset(preset, image_size=image_size)
    op = LiftOperator(g)
    angles = np.asarray(g.angles_deg)
    rng = np.random.default_rng(0)
    img = rng.random((image_size, image_size))
    sk_sino = radon(img, theta=angles, circle=False)
    sk_a = _per_frame(lambda: [radon(img, theta=angles, circle=False) for _ in range(skimage_frames)],
                      skimage_frames, repeat=1)
    sk_at = _per_frame(lambda: [iradon(sk_sino, theta=angles, filter_name=None, circle=False,
                                       output_size=image_size) for _ in range(skimage_frames)],
                       skimage_frames, repeat=1)
    rows = []
    for T in frames:
        x = torch.rand(T, image_size, image_size)
        y = op.A(x)
        a = _per_frame(lambda: op.A(x), T)
        at = _per_frame(lambda: op.A_adjoint(y), T)
        rows.append(dict(T=T, ours_A_us=a * 1e6, ours_AT_us=at * 1e6, skimage_radon_us=sk_a * 1e6,
                         skimage_iradon_us=sk_at * 1e6, ratio=(sk_a + sk_at) / (a + at)))
    return rows


def bench_fista(image_size: int = 128, frames: int = 1000, iterations: int = 100,
                preset: str = "lift7_limited") -> dict:
    """Seconds per frame of ``iterations`` FISTA-TV iterations batched over ``frames``."""
    from .phantoms import random_ellipses, rasterize_ellipses
    from .recon import fista

    g = LiftGeometry.preset(preset, image_size=image_size)
    op = LiftOperator(g)
    base = torch.from_numpy(rasterize_ellipses(random_ellipses(image_size, 6, 0), image_size)).float()
    x = base * torch.linspace(0.5, 1.5, frames)[:, None, None]
    y = op.A(x)
    op.norm()
    t0 = time.perf_counter()
    _, info = fista(op, y, reg="tv", weight=3e-3, max_iter=iterations, tol=0.0)
    total = time.perf_counter() - t0
    return dict(T=frames, iterations=iterations, seconds=total, ms_per_frame=total / frames * 1e3,
                us_per_frame_iteration=total / frames / iterations * 1e6)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="lift bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=["operator", "fista", "data"])
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--frames", type=int, default=1000)
    args, rest = p.parse_known_args(argv)
    torch.set_num_threads(torch.get_num_threads())
    if args.what == "data":
        return importlib.import_module("lift_dl.data.bench").main(rest)
    if args.what == "operator":
        print(f"LIFT operator, N={args.image_size}, 7 views over [-45, 45] deg, "
              f"{torch.get_num_threads()} threads (per-frame times, microseconds)")
        print(f"{'T':>6} {'A':>9} {'A^T':>9} {'A+A^T':>9} | {'sk radon':>9} {'sk iradon':>9} | {'ratio':>6}")
        for r in bench_operator(args.image_size, frames=(1, 64, args.frames)):
            print(f"{r['T']:>6} {r['ours_A_us']:9.1f} {r['ours_AT_us']:9.1f} "
                  f"{r['ours_A_us'] + r['ours_AT_us']:9.1f} | {r['skimage_radon_us']:9.1f} "
                  f"{r['skimage_iradon_us']:9.1f} | {r['ratio']:5.1f}x")
        return 0
    r = bench_fista(args.image_size, args.frames)
    print(f"FISTA-TV, N={args.image_size}, 7 views, {r['iterations']} iterations, T={r['T']} frames: "
          f"{r['seconds']:.2f} s total, {r['ms_per_frame']:.2f} ms per frame, "
          f"{r['us_per_frame_iteration']:.1f} us per frame-iteration")
    return 0
