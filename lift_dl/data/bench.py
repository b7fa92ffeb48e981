"""``lift bench data``: dataset generation speed and file size.

For each synthetic source: the end-to-end rate of :func:`generate_splits` (images,
operator, Poisson noise, HDF5 writing, ``--workers`` single-threaded processes) and
the CPU time it took (this process and its workers), the file size, and side by side
the single-threaded rates of the stages (rendering, simulation) and of on-the-fly
:class:`SyntheticPairs` at batch 16 (as in one DataLoader worker). Wall-clock rates
drop when other work shares the cores; ``2-core cpu/s`` (two cores' worth of seconds
over the CPU time per sample) is what the work itself allows.
"""
from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ..geometry import LiftGeometry
from ..operator import LiftOperator
from .generate import generate_splits
from .noise import NoiseModel, simulate
from .sources import make_source
from .stats import structure_stats
from .synthetic import SyntheticPairs

TARGET = 2000.0   # samples/s at N=128, 7 views, on 2 cores (issue 3)


def _cpu() -> float:
    """CPU seconds of this process and its finished children (the workers)."""
    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))


def _rate(fn, n: int) -> float:
    t = time.perf_counter()
    fn()
    return n / (time.perf_counter() - t)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lift bench data", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096, help="samples per source")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--camera", default="lift7_limited", help="geometry preset")
    ap.add_argument("--sources", default="mnist_style,fashion_style,mix")
    ap.add_argument("--photons", type=float, default=100.0)
    ap.add_argument("--batch-size", type=int, default=512)
    ap.add_argument("--workers", type=int, default=2, help="generation worker processes (0: in process)")
    ap.add_argument("--dir", default=None, help="where to write (default: a temporary folder)")
    ap.add_argument("--structure", action="store_true",
                    help="also print total variation and edge density of 28 x 28 canvases per source, "
                         "and of real MNIST / FashionMNIST found under --real-root")
    ap.add_argument("--real-root", default=None, help="folder with MNIST/raw and FashionMNIST/raw")
    a = ap.parse_args(argv)
    if a.n < 1:
        ap.error("--n must be >= 1")
    camera = {"preset": a.camera, "image_size": a.image_size}
    g = LiftGeometry.from_dict(camera)
    op = LiftOperator(g)
    noise = NoiseModel(a.photons)
    op.A(torch.zeros(1, g.image_size, g.image_size))      # build the operator outside the timings
    print(f"lift bench data: N={g.image_size}, {a.camera} ({g.n_views} views x {g.n_bins} bins), "
          f"photons={a.photons:g}, n={a.n}, batch={a.batch_size}, workers={a.workers}")
    print(f"{'source':<15}{'end-to-end/s':>13}{'2-core cpu/s':>14}{'file MB':>9}{'kB/sample':>11}"
          f"{'render/s':>10}{'simulate/s':>12}{'on-the-fly b16/s':>18}")
    worst, threads = np.inf, torch.get_num_threads()
    with tempfile.TemporaryDirectory(dir=a.dir) as tmp:
        for name in a.sources.split(","):
            cfg = {"source": {"name": name}, "camera": camera, "noise": noise.to_dict(), "n_train": a.n,
                   "splits": ["train"], "seed": 0, "output": str(Path(tmp) / name),
                   "batch_size": a.batch_size, "workers": a.workers, "progress": False}
            cpu0 = _cpu()
            total = _rate(lambda: generate_splits(cfg), a.n)
            cpu_rate = 2 * a.n / (_cpu() - cpu0)
            size = (Path(tmp) / name / "train.h5").stat().st_size
            src = make_source(name, g.image_size)
            m = min(a.n, a.batch_size)
            torch.set_num_threads(1)
            try:
                images, _ = src.sample(m, np.random.default_rng(1))
                render = _rate(lambda: src.sample(m, np.random.default_rng(1)), m)
                sim = _rate(lambda: simulate(op, images, noise, torch.Generator().manual_seed(0)), m)
                n_b = min(32, -(-a.n // 16))
                pairs = SyntheticPairs(g, src, noise, length=16 * n_b, seed=0)
                batches = [list(range(i, i + 16)) for i in range(0, 16 * n_b, 16)]
                fly = _rate(lambda: [pairs.batch(b) for b in batches], 16 * len(batches))
            finally:
                torch.set_num_threads(threads)
            worst = min(worst, total)
            print(f"{name:<15}{total:>13,.0f}{cpu_rate:>14,.0f}{size / 1e6:>9.1f}{size / a.n / 1e3:>11.1f}"
                  f"{render:>10,.0f}{sim:>12,.0f}{fly:>18,.0f}")
    verdict = "meets" if worst >= TARGET else "below"
    print(f"slowest end-to-end {worst:,.0f} samples/s: {verdict} the {TARGET:,.0f}/s target "
          f"({49000 / worst:.0f} s for the paper's 49,000 samples)")
    if a.structure:
        _structure(a.sources.split(","), a.real_root)
    return 0


def _structure(names: list[str], real_root: str | None, n: int = 1000) -> None:
    """TV and edge density (:func:`structure_stats`) of n canvases per source."""
    canvas = {"display_scale": 1.0, "display_shift": 0.0}    # the 28 x 28 canvas itself
    rows = [(name, make_source(name, 28, **canvas) if name != "mix" else make_source(
        "mix", 28, components=[{"name": c, "weight": 1.0, **canvas} for c in ("mnist_style", "fashion_style")]))
        for name in names]
    for real in ("mnist", "fashion_mnist"):
        try:
            rows.append((f"{real} (real)", make_source(real, 28, root=real_root or "data", split="test", **canvas)))
        except FileNotFoundError:
            print(f"{real}: no IDX files under {real_root or 'data'}; real figures not shown")
    print(f"{'source (28x28)':<22}{'TV mean':>9}{'TV std':>8}{'edges mean':>11}{'edges std':>10}"
          f"{'pixel mean':>11}{'pixel std':>10}")
    for name, src in rows:
        s = structure_stats(src.sample(n, np.random.default_rng(0))[0])
        print(f"{name:<22}{s['tv_mean']:>9.4f}{s['tv_std']:>8.4f}{s['edge_density_mean']:>11.4f}"
              f"{s['edge_density_std']:>10.4f}{s['pixel_mean']:>11.4f}{s['pixel_std']:>10.4f}")
