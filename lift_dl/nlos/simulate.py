"""A simulated NLOS experiment: scene -> wall transients -> LIFT measurements, and its
HDF5 file (written atomically).

File layout (``lift nlos simulate``): ``wall`` (X, Y, T) float32, the noiseless wall cube in
the measurement's units (what point scanning without noise would see); ``hidden`` (Z, Y, X)
float32 ground truth; ``measurements`` (T, V, B) float32 Poisson counts; ``positions``
(X, Y, 3) wall points (m). Attributes: ``geometry`` (JSON), ``dt_s``, ``t0_bins``,
``laser_m``, ``wall_size_m``, ``grid``, ``photons``, ``scene``, ``depth_m``, the hidden
volume's ``voxel_size_m``, ``dz_m``, ``origin_m``. The camera-to-wall path is not simulated:
the wall cube is already unwarped (time counted from the laser spot).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..files import atomic_write, open_hdf5
from ..geometry import LiftGeometry
from .phasor import C, PhasorSetup, VolumeGrid, reconstruct_lattice
from .render import JITTER_FWHM, WallSetup, make_scene, render_transient, voxelize
from .wall import measure, nlos_geometry
from .wallcube import reconstruct_wall


@dataclass
class Simulation:
    """One simulated experiment (see the module doc for the fields)."""

    wall: np.ndarray
    hidden: np.ndarray
    measurements: np.ndarray | None
    geometry: LiftGeometry | None
    setup: WallSetup
    grid: VolumeGrid
    attrs: dict


def needed_bins(setup: WallSetup, grid: VolumeGrid, jitter_fwhm: float) -> int:
    """Time bins that hold every three-bounce path through the volume, plus the jitter tail."""
    far_z = grid.origin[2] + grid.dz * (grid.shape[0] - 1)
    half = setup.wall_size / 2
    corner = math.sqrt(2 * (2 * half) ** 2 + far_z ** 2)     # wall corner to opposite volume corner
    tail = 4 * jitter_fwhm / setup.dt
    return int(math.ceil(setup.t0 + 2 * corner / (C * setup.dt) + tail)) + 2


def simulate(scene: str, depth: float, *, wall_size: float = 1.0, grid: int = 64, views: int | None = 14,
             photons: float | None = 1000.0, dt: float = 8e-12, jitter_fwhm: float = JITTER_FWHM,
             scene_size: float = 0.4, seed: int = 0, n_bins: int | None = None) -> Simulation:
    """Render ``scene`` at ``depth`` and measure the wall with a LIFT camera of ``views``
    projections (None: no LIFT measurements) at ``photons`` maximum counts."""
    sc = make_scene(scene, depth, size=scene_size)
    setup = WallSetup(wall_size=wall_size, grid=grid, dt=dt)
    vol = setup.volume(depth)
    t_len = needed_bins(setup, vol, jitter_fwhm) if n_bins is None else int(n_bins)
    setup = WallSetup(wall_size=wall_size, grid=grid, dt=dt, n_bins=t_len)
    wall = render_transient(sc, setup, jitter_fwhm)
    gen = torch.Generator().manual_seed(int(seed))
    geometry, y, scale = None, None, 1.0
    if views is not None:
        geometry = nlos_geometry(views, grid)
        y, scale = measure(geometry, wall, photons, gen)
        y = y.numpy()
    attrs = {**setup.to_attrs(), **vol.to_attrs(), "scene": scene, "depth_m": float(depth),
             "photons": -1.0 if photons is None else float(photons), "jitter_fwhm_s": float(jitter_fwhm),
             "seed": int(seed)}
    return Simulation(wall=(wall * scale).float().numpy(), hidden=voxelize(sc, vol), measurements=y,
                      geometry=geometry, setup=setup, grid=vol, attrs=attrs)


def write_simulation(path, sim: Simulation) -> Path:
    """Write ``sim`` to an HDF5 file atomically."""
    import h5py

    def write(f):
        with h5py.File(f, "w") as fh:
            fh.create_dataset("wall", data=sim.wall.astype(np.float32), compression="gzip", compression_opts=1)
            fh.create_dataset("hidden", data=sim.hidden.astype(np.float32), compression="gzip", compression_opts=1)
            fh.create_dataset("positions", data=sim.setup.positions().astype(np.float64))
            if sim.measurements is not None:
                fh.create_dataset("measurements", data=sim.measurements.astype(np.float32),
                                  compression="gzip", compression_opts=1)
                fh.attrs["geometry"] = sim.geometry.to_json()
            for key, value in sim.attrs.items():
                fh.attrs[key] = value
    return atomic_write(path, write)


def read_simulation(path) -> Simulation:
    """Read a file written by :func:`write_simulation`; a clear error for anything else."""
    path = Path(path)
    with open_hdf5(path) as fh:
        missing = [k for k in ("wall", "hidden", "positions") if k not in fh]
        need = [k for k in ("dt_s", "t0_bins", "wall_size_m", "grid", "voxel_size_m", "origin_m") if k not in fh.attrs]
        if missing or need:
            raise ValueError(f"{path} is not an NLOS simulation: missing dataset(s) {missing} and "
                             f"attribute(s) {need} (write one with `lift nlos simulate`)")
        attrs = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in fh.attrs.items()}
        wall = np.asarray(fh["wall"], dtype=np.float32)
        hidden = np.asarray(fh["hidden"], dtype=np.float32)
        y = np.asarray(fh["measurements"], dtype=np.float32) if "measurements" in fh else None
    geometry = LiftGeometry.from_json(attrs["geometry"]) if "geometry" in attrs else None
    setup = WallSetup(wall_size=float(attrs["wall_size_m"]), grid=int(attrs["grid"]), dt=float(attrs["dt_s"]),
                      t0=float(attrs["t0_bins"]), n_bins=int(wall.shape[-1]),
                      laser=tuple(float(v) for v in attrs["laser_m"][:2]))
    if wall.shape[:2] != (setup.grid, setup.grid):
        raise ValueError(f"{path}: the wall cube is {wall.shape[:2]} but its grid attribute says {setup.grid}")
    grid = VolumeGrid(hidden.shape, tuple(attrs["origin_m"]), float(attrs["voxel_size_m"]), float(attrs["dz_m"]))
    return Simulation(wall=wall, hidden=hidden, measurements=y, geometry=geometry, setup=setup, grid=grid,
                      attrs={k: v for k, v in attrs.items() if k != "geometry"})


def reconstruct_simulation(sim, wall: str = "fista", method: str = "rsd", *, coherence: bool = False,
                           wavelength_voxels: float = 8.0, cycles: float = 3.0, weight: float = 0.02,
                           iterations: int = 50, model=None,
                           progress: bool = False) -> tuple[np.ndarray, np.ndarray, dict]:
    """(hidden volume (Z, Y, X), wall cube (X, Y, T), notes) of a :class:`Simulation`;
    ``model`` is the wall-cube DANN for ``wall="dann"``."""
    t = time.perf_counter()
    if wall == "truth":
        cube = sim.wall
    else:
        if sim.measurements is None or sim.geometry is None:
            raise ValueError("the simulation holds no LIFT measurements; use --wall truth")
        cube = reconstruct_wall(sim.measurements, sim.geometry, method=wall, weight=weight,
                                iterations=iterations, model=model, progress=progress)
    wall_seconds = time.perf_counter() - t
    if cube.shape[:2] != (sim.setup.grid, sim.setup.grid):
        raise ValueError(f"the wall grid ({sim.setup.grid} x {sim.setup.grid}) does not match the "
                         f"reconstructed cube {cube.shape[:2]}")
    setup = PhasorSetup(dt=sim.setup.dt, t0=sim.setup.t0, laser=sim.setup.laser3,
                        wavelength=wavelength_voxels * sim.grid.voxel, cycles=cycles)
    a0 = float(sim.setup.axis()[0])
    t = time.perf_counter()
    vol = reconstruct_lattice(torch.from_numpy(np.ascontiguousarray(cube)), sim.setup.spacing, (a0, a0),
                              sim.grid, setup, method, coherence=coherence, progress=progress)
    return vol.numpy(), cube, {"wall_seconds": wall_seconds, "phasor_seconds": time.perf_counter() - t,
                               "wavelength_m": setup.wavelength}
