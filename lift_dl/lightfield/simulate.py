"""Synthetic light-field scenes with ground truth, rendered through the LIFT forward model.

Each depth level z (in shear units: bins per lenslet step) is seen with its own
per-lenslet shear, ``y = sum_z A_z(x * [depth == z])`` with ``A_z`` the operator of the
camera sheared by z (:func:`lift_dl.lightfield.refocus.sheared_geometry`).

Scenes (image N x N, depth N x N, NaN where there is no surface):

* ``slanted_dots``: a ``grid`` x ``grid`` (default 3 x 3, as the SpotPattern capture) grid of dots on a plane slanted in x and y (Supplementary
  Fig. 5); depth from ``-depth_range`` to ``+depth_range`` across the grid.
* ``three_planes``: three patches, each textured by four spots, at depths ``-depth_range, 0, +depth_range``.
* ``point``: one small spot at ``depth``.
"""
from __future__ import annotations

import json

import numpy as np
import torch

from ..files import atomic_write
from ..geometry import LiftGeometry
from ..operator import LiftOperator
from .refocus import check_shear, sheared_geometry

SCENES = ("slanted_dots", "three_planes", "point")


def _coords(n: int) -> tuple[np.ndarray, np.ndarray]:
    c = np.arange(n) - (n - 1) / 2
    return np.meshgrid(c, -c)                      # X right, Y up (DESIGN.md)


def _spot(n: int, x0: float, y0: float, sigma: float) -> np.ndarray:
    X, Y = _coords(n)
    return np.exp(-((X - x0) ** 2 + (Y - y0) ** 2) / (2 * sigma ** 2))


def make_scene(scene: str, n: int, *, depth_range: float = 3.0, depth: float = 2.0, grid: int = 3,
               seed: int = 0) -> tuple[np.ndarray, np.ndarray, list[tuple[float, np.ndarray]]]:
    """``(image, depth_map, layers)``: layers are (depth, layer image) summing to the image."""
    if scene not in SCENES:
        raise ValueError(f"unknown light-field scene {scene!r}; known: {', '.join(SCENES)}")
    if not (np.isfinite(depth_range) and depth_range > 0):
        raise ValueError(f"depth_range must be a positive number, got {depth_range}")
    X, Y = _coords(n)
    layers: list[tuple[float, np.ndarray]] = []
    if scene == "slanted_dots":
        if isinstance(grid, bool) or int(grid) != grid or grid < 2:
            raise ValueError(f"grid must be an integer >= 2 (dots per side), got {grid}")
        grid = np.linspace(-0.3, 0.3, int(grid)) * n
        slope = depth_range / (0.45 * n)                            # |depth| = depth_range at the corners
        plane = lambda x, y: slope * (x + 0.5 * y)                 # noqa: E731
        for y0 in grid:
            for x0 in grid:
                layers.append((float(plane(x0, y0)), _spot(n, x0, y0, max(1.0, n / 64))))
        depth_map = plane(X, Y)
    elif scene == "three_planes":
        rng = np.random.default_rng(seed)
        side = n // 4
        depth_map = np.full((n, n), np.nan)
        for k, (z, (r0, c0)) in enumerate(zip((-depth_range, 0.0, depth_range),
                                              ((n // 4, n // 6), (n // 2 - side // 2, n // 2 + n // 12),
                                               (5 * n // 8, n // 4)))):
            layer = np.zeros((n, n))                   # a sparse texture: a few spots per patch
            for r, c in rng.uniform(2, side - 2, (4, 2)):
                layer += _spot(n, c0 + c - (n - 1) / 2, (n - 1) / 2 - r0 - r, max(1.0, n / 64))
            depth_map[r0:r0 + side, c0:c0 + side] = z
            layers.append((z, layer))
    else:
        if not np.isfinite(depth):
            raise ValueError(f"depth must be finite, got {depth}")
        layers.append((float(depth), _spot(n, 0.15 * n, -0.1 * n, max(1.0, n / 64))))
        depth_map = np.where(layers[0][1] > 0.05, float(depth), np.nan)
    image = np.sum([layer for _, layer in layers], 0)
    return image, depth_map, layers


def render(geometry: LiftGeometry, layers, *, photons: float = 0.0, seed: int = 0) -> np.ndarray:
    """Sinogram (V, B) of depth-layered scenes: each layer through its own sheared operator;
    Poisson noise with ``photons`` at the brightest bin (0: noise-free)."""
    y = np.zeros((geometry.n_views, geometry.n_bins))
    for z, layer in layers:
        check_shear(geometry, z)
        op = LiftOperator(sheared_geometry(geometry, z)).to(torch.float64)
        y += op.A(torch.from_numpy(np.ascontiguousarray(layer))).numpy()
    if photons:
        if not photons > 0:
            raise ValueError(f"photons must be positive (or 0 for no noise), got {photons}")
        rng = np.random.default_rng(seed)
        scale = photons / max(float(y.max()), 1e-30)
        y = rng.poisson(np.clip(y, 0, None) * scale) / scale
    return y.astype(np.float32)


def simulate(scene: str, geometry: LiftGeometry, *, photons: float = 0.0, seed: int = 0, **scene_args) -> dict:
    """Everything a light-field file holds: frames (1, V, B), image, depth and attrs."""
    image, depth_map, layers = make_scene(scene, geometry.image_size, seed=seed, **scene_args)
    frames = render(geometry, layers, photons=photons, seed=seed)[None]
    attrs = {"scene": scene, "geometry": geometry.to_json(), "geometry_fingerprint": geometry.fingerprint(),
             "depth_unit": "shear", "photons": float(photons), "seed": int(seed),
             "scene_args": json.dumps(scene_args)}
    return {"frames": frames, "image": image.astype(np.float32), "depth": depth_map.astype(np.float32),
            "attrs": attrs}


def write_simulation(path, sim: dict):
    """Write :func:`simulate`'s result to ``.h5`` atomically."""
    import h5py

    def write(f):
        with h5py.File(f, "w") as fh:
            for key in ("frames", "image", "depth"):
                fh.create_dataset(key, data=sim[key])
            fh.attrs.update(sim["attrs"])
    return atomic_write(path, write)


def main(argv: list[str]) -> int:
    """``lift simulate light-field --scene S --geometry G --output sim.h5``."""
    import argparse
    parser = argparse.ArgumentParser(prog="lift simulate", description="synthetic data with ground truth")
    sub = parser.add_subparsers(dest="what", required=True)
    lf = sub.add_parser("light-field", help="a depth-layered scene through the light-field forward model")
    lf.add_argument("--scene", choices=SCENES, required=True)
    lf.add_argument("--geometry", default="lift7_depth", help="geometry preset (default lift7_depth)")
    lf.add_argument("--size", type=int, default=64, help="image size N (default 64)")
    lf.add_argument("--depth-range", type=float, default=3.0, help="scene depth half-range, shear units")
    lf.add_argument("--depth", type=float, default=2.0, help="depth of the point scene, shear units")
    lf.add_argument("--photons", type=float, default=0.0, help="Poisson photons at the peak (0: none)")
    lf.add_argument("--seed", type=int, default=0)
    lf.add_argument("--output", required=True, help="output .h5")
    args = parser.parse_args(argv)
    if not str(args.output).lower().endswith((".h5", ".hdf5")):
        parser.error(f"--output must be an .h5 file, got {args.output}")
    try:
        geometry = LiftGeometry.preset(args.geometry, args.size)
        extra = {"depth": args.depth} if args.scene == "point" else {}
        sim = simulate(args.scene, geometry, photons=args.photons, seed=args.seed,
                       depth_range=args.depth_range, **extra)
    except ValueError as exc:
        parser.exit(2, f"lift simulate: error: {exc}\n")
    write_simulation(args.output, sim)
    d = sim["depth"]
    print(f"{args.scene}: frames {sim['frames'].shape}, depth {np.nanmin(d):.2f}..{np.nanmax(d):.2f} "
          f"shear units -> {args.output}")
    return 0
