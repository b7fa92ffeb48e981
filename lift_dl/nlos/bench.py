"""``lift bench nlos``: phasor-field run time, fast RSD against the time-domain backprojection,
for a (Z, Y, X) volume from a G x G wall (default the paper's 100^3 at 6 mm from 125 x 125)."""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from .phasor import PhasorSetup, VolumeGrid, reconstruct_lattice
from .render import WallSetup, make_scene, render_transient


def bench_phasor(wall_grid: int = 125, volume: int = 100, voxel: float = 6e-3, dt: float = 4.6e-12,
                 bp_planes: int | None = None, repeat: int = 1) -> dict:
    """Seconds for each method (best of ``repeat``) and their volumes' correlation. With
    ``bp_planes`` the backprojection runs on that many depth planes only and is scaled to the
    whole volume (its cost is linear in the planes), on the planes around the letter's depth;
    the correlation is over the planes both computed."""
    setup = WallSetup(wall_size=wall_grid * voxel, grid=wall_grid, dt=dt, n_bins=2)
    grid = VolumeGrid((volume, volume, volume), (-voxel * (volume - 1) / 2,) * 2 + (0.1,), voxel)
    far = grid.origin[2] + voxel * (volume - 1)
    t_len = int(np.ceil(2 * np.sqrt(2 * (setup.wall_size) ** 2 + far ** 2) / (3e8 * dt))) + 8
    setup = WallSetup(wall_size=wall_grid * voxel, grid=wall_grid, dt=dt, n_bins=t_len)
    depth = 0.35
    cube = render_transient(make_scene("letter_T", depth, size=0.3, samples=40), setup).float()
    phasor = PhasorSetup(dt=dt, t0=0.0, laser=setup.laser3, wavelength=8 * voxel)
    a0 = float(setup.axis()[0])
    out = {"wall": f"{wall_grid}x{wall_grid}x{t_len}", "volume": f"{volume}^3", "threads": torch.get_num_threads()}
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        v_rsd = reconstruct_lattice(cube, setup.spacing, (a0, a0), grid, phasor, "rsd", progress=True)
        best = min(best, time.perf_counter() - t)
    out["rsd_s"] = best
    planes = volume if bp_planes is None else int(bp_planes)
    first = 0 if planes == volume else min(volume - planes, max(0, int(round((depth - 0.1) / voxel)) - planes // 2))
    sub = VolumeGrid((planes, volume, volume), grid.origin[:2] + (grid.origin[2] + first * voxel,), voxel)
    t = time.perf_counter()
    v_bp = reconstruct_lattice(cube, setup.spacing, (a0, a0), sub, phasor, "backprojection", progress=True)
    out["backprojection_s"] = (time.perf_counter() - t) * volume / planes
    out["backprojection_planes_run"] = planes
    out["speedup"] = out["backprojection_s"] / out["rsd_s"]
    out["correlation"] = float(np.corrcoef(v_rsd[first:first + planes].numpy().ravel(), v_bp.numpy().ravel())[0, 1])
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="lift bench nlos", description=__doc__)
    p.add_argument("--wall-grid", type=int, default=125)
    p.add_argument("--volume", type=int, default=100)
    p.add_argument("--voxel", type=float, default=6.0, help="mm")
    p.add_argument("--bp-planes", type=int, default=None, help="time the backprojection on this many planes")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    r = bench_phasor(args.wall_grid, args.volume, args.voxel * 1e-3, bp_planes=args.bp_planes)
    scaled = "" if r["backprojection_planes_run"] == args.volume else \
        f" (measured on {r['backprojection_planes_run']} planes, scaled to {args.volume})"
    print(f"phasor field, {r['volume']} volume from a {r['wall']} wall, {r['threads']} threads")
    print(f"  fast RSD        {r['rsd_s']:9.1f} s")
    print(f"  backprojection  {r['backprojection_s']:9.1f} s{scaled}")
    print(f"  RSD speed-up {r['speedup']:.0f}x, volume correlation {r['correlation']:.4f}")
    return 0
