"""Projections x photons against point scanning (Supplementary Figs. 10-12).

For one rendered scene: point scanning (PS) is the wall cube itself with Poisson noise at
the maximum count; LIFT-n measures the wall with n projections, Poisson noise at the same
maximum count in the measurements, and reconstructs the cube from the same measurements by
each wall method: FISTA-TV and/or the wall-cube DANN (the model made for that camera, matched
by geometry fingerprint; ``wall_seconds`` is the time of that reconstruction alone, ``seconds``
the row's own: measurement, wall cube and phasor field). Every wall cube
goes through the same fast-RSD phasor field. Scores against the noiseless wall cube and the
depth MIP of its hidden volume (both scaled to the reference's peak): PSNR and mean SSIM
over the time bins that hold light (5 % of the brightest bin's energy), PSNR / SSIM of the depth MIP.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from ..files import atomic_savefig, atomic_write_csv, atomic_write_text
from ..metrics import psnr, ssim
from .phasor import PhasorSetup, reconstruct_lattice
from .render import poisson
from .simulate import simulate
from .wall import measure, nlos_geometry, wall_to_frames
from .wallcube import dann_backend, reconstruct_wall

COLUMNS = ("acquisition", "wall", "views", "photons", "wall_psnr", "wall_ssim", "mip_psnr", "mip_ssim",
           "wall_seconds", "seconds")
WALLS = ("fista", "dann")


def _scores(cube: np.ndarray, ref: np.ndarray, mip: np.ndarray, ref_mip: np.ndarray) -> dict:
    peak = float(ref.max())
    a, b = torch.from_numpy(cube / peak).clamp(0, 1), torch.from_numpy(ref / peak)
    fa, fb = wall_to_frames(a.double()), wall_to_frames(b.double())
    lit = fb.flatten(1).sum(1) >= 0.05 * float(fb.flatten(1).sum(1).max())
    m, r = torch.from_numpy(mip / mip.max()), torch.from_numpy(ref_mip / ref_mip.max())
    return {"wall_psnr": float(10 * torch.log10(1.0 / (fa[lit] - fb[lit]).pow(2).mean())),
            "wall_ssim": float(ssim(fa[lit], fb[lit]).mean()),
            "mip_psnr": float(psnr(m[None], r[None])[0]), "mip_ssim": float(ssim(m[None], r[None])[0])}


def _models_by_camera(models, views: list[int], grid: int) -> dict[int, str]:
    """The DANN file for each view count, matched by geometry fingerprint; a clear error names
    the camera that has no model and the cameras the files were made for."""
    from ..infer.learned import OnnxReconstructor, TorchReconstructor
    made = {}
    for m in models:
        cls = OnnxReconstructor if dann_backend(m) == "onnx" else TorchReconstructor
        made[cls(model=str(m), progress=False).geometry.fingerprint()] = str(m)
    out = {}
    for n in views:
        g = nlos_geometry(n, grid)
        if g.fingerprint() not in made:
            raise ValueError(f"no --model was made for the {n}-view camera on the {grid} x {grid} wall "
                             f"({g.name}, {g.fingerprint()}); the models are for {sorted(made)} ({', '.join(made.values())})")
        out[n] = made[g.fingerprint()]
    return out


def sweep(scene: str, views: list[int], photons: list[float], *, depth: float = 0.5, wall_size: float = 1.0,
          grid: int = 32, dt: float = 10e-12, iterations: int = 30, weight: float = 0.02, seed: int = 0,
          wavelength_voxels: float = 4.0, walls=("fista",), models=(), progress: bool = True) -> tuple[list[dict], dict]:
    """Rows of :data:`COLUMNS` and the MIPs shown in the plot ({(acq, wall, views, photons): (Y, X)});
    ``walls`` are the LIFT wall methods (:data:`WALLS`), ``models`` the DANN files for ``dann``."""
    unknown = sorted(set(walls) - set(WALLS))
    if unknown or not walls:
        raise ValueError(f"unknown wall method(s) {unknown or list(walls)}; known: {list(WALLS)}")
    for n in views:
        nlos_geometry(n, grid)                       # reject a bad view count before the long work
    dann = _models_by_camera(models, views, grid) if "dann" in walls else {}
    sim = simulate(scene, depth, wall_size=wall_size, grid=grid, views=None, dt=dt, seed=seed)
    ref = sim.wall.astype(np.float64)
    setup = PhasorSetup(dt=sim.setup.dt, t0=sim.setup.t0, laser=sim.setup.laser3,
                        wavelength=wavelength_voxels * sim.grid.voxel)
    a0 = float(sim.setup.axis()[0])

    def hidden_mip(cube):
        vol = reconstruct_lattice(torch.from_numpy(np.ascontiguousarray(cube, dtype=np.float32)),
                                  sim.setup.spacing, (a0, a0), sim.grid, setup, "rsd")
        return vol.numpy().max(0)

    ref_mip = hidden_mip(ref)
    mips = {("reference", "-", 0, 0.0): ref_mip}
    rows = []
    gen = torch.Generator().manual_seed(int(seed))
    jobs = [("PS", 0, p) for p in photons] + [("LIFT", n, p) for n in views for p in photons]
    for acq, n, p in tqdm(jobs, desc="nlos sweep", disable=not progress):
        start = time.perf_counter()
        if acq == "PS":
            noisy = poisson(torch.from_numpy(ref), p, gen)
            cubes = [("-", (noisy * (float(ref.max()) / p)).numpy(), 0.0)]
            shared = time.perf_counter() - start
        else:
            g = nlos_geometry(n, grid)
            y, scale = measure(g, torch.from_numpy(ref), p, gen)
            shared = time.perf_counter() - start     # the acquisition, common to the job's rows
            cubes = []
            for wall in walls:                       # every wall method from the same measurements
                t = time.perf_counter()
                cube = reconstruct_wall(y, g, method=wall, weight=weight, iterations=iterations,
                                        model=dann.get(n)) / scale
                cubes.append((wall, cube, time.perf_counter() - t))
        for wall, cube, wall_seconds in cubes:
            t = time.perf_counter()
            mip = hidden_mip(cube)
            rows.append({"acquisition": acq, "wall": wall, "views": n, "photons": p,
                         **_scores(cube, ref, mip, ref_mip), "wall_seconds": wall_seconds,
                         "seconds": shared + wall_seconds + time.perf_counter() - t})
            mips[(acq, wall, n, p)] = mip
    return rows, mips


def write_sweep(out: Path, rows: list[dict], mips: dict, title: str) -> dict:
    """``nlos_sweep.csv``, ``.md`` (table) and ``.png`` (MIPs: rows acquisitions, columns photons)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    shown = ({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()} for r in rows)
    atomic_write_csv(out / "nlos_sweep.csv", shown, COLUMNS)
    lines = [f"# {title}", "", "| acquisition | wall | views | photons | wall PSNR (dB) | wall SSIM | MIP PSNR (dB) | "
             "MIP SSIM | wall s | s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['acquisition']} | {r['wall']} | {r['views'] or '-'} | {r['photons']:g} | "
                     f"{r['wall_psnr']:.2f} | {r['wall_ssim']:.3f} | {r['mip_psnr']:.2f} | {r['mip_ssim']:.3f} | "
                     f"{r['wall_seconds']:.2f} | {r['seconds']:.1f} |")
    atomic_write_text(out / "nlos_sweep.md", "\n".join(lines) + "\n")
    photons = sorted({r["photons"] for r in rows})
    acqs = list(dict.fromkeys((r["acquisition"], r["wall"], r["views"]) for r in rows))
    fig, axes = plt.subplots(len(acqs), len(photons) + 1, figsize=(2.2 * (len(photons) + 1), 2.2 * len(acqs)),
                             squeeze=False, constrained_layout=True)
    ref = mips[("reference", "-", 0, 0.0)]
    for i, (acq, wall, n) in enumerate(acqs):
        axes[i, 0].imshow(ref, origin="lower", cmap="hot")
        axes[i, 0].set_title("noiseless PS" if i == 0 else "", fontsize=8)
        axes[i, 0].set_ylabel(acq if acq == "PS" else f"LIFT-{n} {wall}")
        for j, p in enumerate(photons):
            ax = axes[i, j + 1]
            ax.imshow(mips[(acq, wall, n, p)], origin="lower", cmap="hot")
            r = next(r for r in rows if (r["acquisition"], r["wall"], r["views"], r["photons"]) == (acq, wall, n, p))
            ax.set_title(f"{p:g} ph: {r['mip_ssim']:.2f}", fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{title} (depth MIP, title: photons, MIP SSIM)")
    atomic_savefig(fig, out / "nlos_sweep.png")
    plt.close(fig)
    return {"csv": str(out / "nlos_sweep.csv"), "md": str(out / "nlos_sweep.md"), "png": str(out / "nlos_sweep.png")}


def run_sweep(args) -> dict:
    """``lift nlos sweep`` (see :func:`lift_dl.nlos.cli.build_parser`)."""
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output {out} exists and is not a folder")
    walls = [w.strip() for w in args.wall.split(",") if w.strip()]
    models = [m.strip() for m in (args.model or "").split(",") if m.strip()]
    if bool(models) != ("dann" in walls):
        raise ValueError("--model goes with --wall ...,dann (and the dann wall needs --model)")
    rows, mips = sweep(args.scene, args.views, args.photons, depth=args.depth, wall_size=args.wall_size,
                       grid=args.grid, dt=args.dt * 1e-12, iterations=args.iterations, weight=args.tv_weight,
                       seed=args.seed, wavelength_voxels=args.wavelength, walls=walls, models=models)
    return write_sweep(out, rows, mips, f"{args.scene}, {args.grid}x{args.grid} wall, depth {args.depth} m, "
                                        f"phasor {args.wavelength:g} voxels")
