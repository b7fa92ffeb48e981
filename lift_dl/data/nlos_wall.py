"""Instantaneous relay-wall images of hidden scenes: the frames a LIFT camera films in NLOS.

:class:`NlosWallSource` (``nlos_wall``) draws a random hidden scene in front of the wall
(1 to ``max_objects`` objects: clusters of points, square patches or letters, at random
depths, positions, sizes and tilts) and one time bin within the scene's arrivals, and
renders the wall at that bin with :func:`lift_dl.nlos.render.render_frames`: the
renderer's three-bounce paths, 1/r^2 falloffs, cosines, linear splat and Gaussian jitter,
exactly ``render_transient(scene)[..., bin]``. The image is the LIFT frame
(:func:`lift_dl.nlos.wall.wall_to_frames`: ``frame[r, c] = wall[c, N-1-r]``) scaled to a
maximum of 1; the wall grid is the camera's N x N. Poisson noise through the LIFT
measurement comes from the run's ``noise`` group, as for every source.

The bin is drawn between the scene's shortest and longest paths (denser early, where most of
the light is); a few per cent of the frames fall where a tilted object sends no light and are
dark, as a real cube's frames between arrivals are. Every element of a scene is one lattice sample of its object, jittered within its cell
(stratified), so neighbouring elements' arrival rings do not beat into a regular pattern.
"""
from __future__ import annotations

import math
import string
from dataclasses import replace
from functools import lru_cache

import numpy as np
import torch

from ..nlos.phasor import C
from ..nlos.render import WallSetup, jitter_sigma_bins, letter_mask, path_range, render_frames
from ..nlos.wall import wall_to_frames
from .source_base import ImageSource, _range, _shares

FAMILIES = ("points", "patch", "letter")
_LETTERS = string.ascii_uppercase


@lru_cache(maxsize=64)
def _letter(ch: str, n: int) -> np.ndarray:
    return letter_mask(ch, n)


class NlosWallSource(ImageSource):
    """Wall frames of random hidden scenes (see module doc); labels: the first object's family.

    Args:
        image_size: N, wall samples per side.
        wall_size: side of the wall field, m (``lift nlos simulate --wall-size``).
        depth: (lo, hi) object distance from the wall, m.
        size: (lo, hi) side of a patch or letter, m (a point cluster's spread).
        offset: largest |x|, |y| of an object centre, m.
        tilt: largest tilt of an object's plane from facing the wall, degrees.
        max_objects: objects per scene (1 to this many, uniform).
        weights: ``{family: weight}`` of ``points``, ``patch``, ``letter``.
        samples: lattice samples per side of a patch or letter.
        dt: (lo, hi) time bin, ps (log-uniform per frame).
        jitter: system jitter FWHM, ps.
        laser: (x, y) of the laser spot on the wall, m.
    """

    name = "nlos_wall"
    class_names = FAMILIES

    def __init__(self, image_size: int, wall_size: float = 1.0, depth=(0.2, 0.9), size=(0.1, 0.5),
                 offset: float = 0.25, tilt: float = 30.0, max_objects: int = 2, weights=None,
                 samples: int = 12, dt=(6.0, 12.0), jitter: float = 60.0, laser=(0.0, 0.0)):
        super().__init__(image_size)
        self.p = _shares({"points": 0.25, "patch": 0.35, "letter": 0.4} if weights is None else weights,
                         FAMILIES, "nlos_wall")
        self.depth, self.size, self.dt = _range(depth, "depth", 1e-3), _range(size, "size", 1e-3), \
            _range(dt, "dt", 1e-3)
        for k, v, lo in (("wall_size", wall_size, 1e-3), ("offset", offset, 0.0), ("tilt", tilt, 0.0),
                         ("jitter", jitter, 0.0)):
            if not (np.isfinite(v) and v >= lo):
                raise ValueError(f"{k} must be a finite number >= {lo}, got {v!r}")
        if tilt >= 80:
            raise ValueError(f"tilt must be below 80 degrees (objects face the wall), got {tilt}")
        for k, v, lo in (("max_objects", max_objects, 1), ("samples", samples, 2)):
            if isinstance(v, bool) or int(v) != v or v < lo:
                raise ValueError(f"{k} must be an integer >= {lo}, got {v!r}")
        laser = tuple(float(v) for v in np.ravel(laser))
        if len(laser) != 2 or not np.all(np.isfinite(laser)):
            raise ValueError(f"laser must be the (x, y) of the spot on the wall, m, got {laser}")
        # the wall and laser; each frame brings its own dt (render_frames), this one is a placeholder
        self.wall = WallSetup(wall_size=float(wall_size), grid=self.image_size, dt=self.dt[0] * 1e-12, laser=laser)
        self.offset, self.tilt, self.jitter = float(offset), float(tilt), float(jitter)
        self.max_objects, self.samples = int(max_objects), int(samples)
        self.k = self.max_objects * self.samples ** 2          # elements per scene, padded
        self.options = {"wall_size": float(wall_size), "depth": list(self.depth), "size": list(self.size),
                        "offset": self.offset, "tilt": self.tilt, "max_objects": self.max_objects,
                        "weights": {f: float(x) for f, x in zip(FAMILIES, self.p)}, "samples": self.samples,
                        "dt": list(self.dt), "jitter": self.jitter, "laser": list(self.wall.laser)}

    # -------------------------------------------------------------- drawing
    def _object(self, rng) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """One object: family, element points (m, 3), normals (m, 3), albedo (m,)."""
        fam = int(rng.choice(len(FAMILIES), p=self.p))
        s = self.samples
        depth = rng.uniform(*self.depth)
        size = rng.uniform(*self.size)
        centre = np.array([*rng.uniform(-self.offset, self.offset, 2), depth])
        if fam == 0:                                    # 1-4 points within the object's box
            m = int(rng.integers(1, 5))
            local = np.column_stack([rng.uniform(-0.5, 0.5, (m, 2)) * size, np.zeros(m)])
            area = np.full(m, (size / s) ** 2 * rng.uniform(1, 4))
        else:
            c = ((np.arange(s) + 0.5) / s - 0.5) * size
            xx, yy = np.meshgrid(c, -c)                 # row 0 at the top, as letter_mask
            mask = np.ones((s, s), bool) if fam == 1 else _letter(_LETTERS[int(rng.integers(len(_LETTERS)))], s)
            jit = rng.uniform(-0.5, 0.5, (s, s, 2)) * size / s          # stratified: one sample per cell
            xy = np.stack([xx, yy], -1) + jit
            local = np.column_stack([xy[mask], np.zeros(int(mask.sum()))])
            area = np.full(len(local), (size / s) ** 2)
        # tilt the object's plane about a random in-plane axis by up to `tilt` degrees
        a, t = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(0, self.tilt))
        axis = np.array([np.cos(a), np.sin(a), 0.0])
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k
        pts = local @ rot.T + centre
        pts[:, 2] = np.maximum(pts[:, 2], 0.05)        # a tilted object stays on the hidden side
        normal = rot @ np.array([0.0, 0.0, -1.0])
        return fam, pts, np.tile(normal, (len(pts), 1)), area * rng.uniform(0.3, 1.0)

    def draw(self, n, rng):
        pts = np.zeros((n, self.k, 3))
        pts[..., 2] = 1.0
        nrm = np.tile([0.0, 0.0, -1.0], (n, self.k, 1))
        alb = np.zeros((n, self.k))
        labels = np.zeros(n, np.int64)
        for i in range(n):
            at = 0
            for j in range(int(rng.integers(1, self.max_objects + 1))):
                fam, p, q, w = self._object(rng)
                if j == 0:
                    labels[i] = fam
                m = len(p)
                pts[i, at:at + m], nrm[i, at:at + m], alb[i, at:at + m] = p, q, w
                at += m
        dt = np.exp(rng.uniform(*np.log(self.dt), n)) * 1e-12
        return {"points": pts, "normals": nrm, "albedo": alb, "dt": dt, "when": rng.uniform(0, 1, n),
                "labels": labels}

    # ------------------------------------------------------------ rendering
    def render(self, params):
        alb = torch.from_numpy(params["albedo"])
        n = alb.shape[0]
        keep = alb.reshape(-1) > 0
        sample = torch.arange(n).repeat_interleave(alb.shape[1])[keep]
        pts = torch.from_numpy(params["points"]).reshape(-1, 3)[keep]
        nrm = torch.from_numpy(params["normals"]).reshape(-1, 3)[keep]
        dt = torch.from_numpy(params["dt"])
        # the frame's bin within the scene's arrivals (shortest to longest path, +- 2 sigma), drawn
        # with density falling linearly from the first arrival: early frames hold most of the light
        lo, hi = path_range(pts, self.wall)
        first = torch.full((n,), math.inf, dtype=lo.dtype).scatter_reduce(0, sample, lo, "amin")
        last = torch.zeros(n, dtype=hi.dtype).scatter_reduce(0, sample, hi, "amax")
        rate = 1.0 / (C * dt)
        pad = 2 * jitter_sigma_bins(self.jitter * 1e-12, dt)
        when = torch.from_numpy(params["when"])
        bins = torch.floor(first * rate - pad + (1 - (1 - when).sqrt()) * ((last - first) * rate + 2 * pad))
        wall = replace(self.wall, n_bins=int(bins.max()) + 64)   # past every chosen bin: no truncation
        img = render_frames(pts.float(), nrm.float(), alb.reshape(-1)[keep].float(), sample, wall, bins, dt,
                            self.jitter * 1e-12)
        frames = wall_to_frames(img.permute(1, 2, 0))
        top = frames.flatten(1).amax(1).clamp_min(1e-30)
        return (frames / top[:, None, None]).float().clamp_(0, 1).numpy(), params["labels"].astype(np.int64)
