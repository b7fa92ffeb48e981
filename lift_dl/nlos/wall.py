"""The relay wall through a LIFT camera: the camera for n projections, wall cube <-> LIFT
frames, measurements with Poisson noise, and the unwarp of the camera-to-wall path.

Wall cubes are (X, Y, T) with ``wall[i, j]`` at (x_i, y_j), both growing with the index.
A LIFT frame is the image of the wall at one time bin in LIFT-DL's image convention
(row 0 at the top): ``frame[r, c] = wall[c, N - 1 - r]``.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..geometry import LiftGeometry
from ..operator import LiftOperator
from .phasor import C

def nlos_geometry(n_views: int, image_size: int) -> LiftGeometry:
    """The NLOS camera of Supplementary Note 6.2: ``n_views`` = 7 k projections sampling
    [0, 180) uniformly, from a 7-lenslet LIFT camera turned k times by 180/k deg
    (:meth:`LiftGeometry.with_rotations`); the lenslets keep their resampling factor.
    The geometry preset ``nlos`` (``configs/camera/nlos.yaml``)."""
    return LiftGeometry.preset("nlos", int(image_size), n_views=n_views)


def wall_to_frames(wall):
    """(X, Y, T) -> (T, N, N) LIFT frames (torch or numpy)."""
    if wall.ndim != 3 or wall.shape[0] != wall.shape[1]:
        raise ValueError(f"a wall cube is (X, Y, T) with X = Y, got shape {tuple(wall.shape)}")
    if isinstance(wall, np.ndarray):
        return np.ascontiguousarray(np.flip(wall.transpose(2, 1, 0), 1))
    return wall.permute(2, 1, 0).flip(1).contiguous()


def frames_to_wall(frames):
    """(T, N, N) LIFT frames -> (X, Y, T) wall cube (torch or numpy); inverse of :func:`wall_to_frames`."""
    if frames.ndim != 3 or frames.shape[1] != frames.shape[2]:
        raise ValueError(f"LIFT frames are (T, N, N), got shape {tuple(frames.shape)}")
    if isinstance(frames, np.ndarray):
        return np.ascontiguousarray(np.flip(frames, 1).transpose(2, 1, 0))
    return frames.flip(1).permute(2, 1, 0).contiguous()


def measure(geometry: LiftGeometry, wall: torch.Tensor, photons: float | None,
            generator: torch.Generator) -> tuple[torch.Tensor, float]:
    """LIFT measurements (T, V, B) of a wall cube: Poisson counts whose maximum expected
    count is ``photons`` (None: noiseless). Returns ``(y, scale)``: ``y`` estimates
    ``A(scale * frames)``, so ``scale * wall`` is the wall in the measurement's units."""
    if wall.shape[0] != geometry.image_size:
        raise ValueError(f"the wall grid ({wall.shape[0]} x {wall.shape[1]}) does not match the "
                         f"camera's {geometry.image_size} x {geometry.image_size} image")
    clean = LiftOperator(geometry).A(wall_to_frames(wall).to(torch.float64)).clamp_min(0)
    if photons is None:
        return clean.float(), 1.0
    if not (math.isfinite(photons) and photons > 0):
        raise ValueError(f"photons must be a positive number, got {photons}")
    peak = float(clean.max())
    if not peak > 0:
        raise ValueError("the wall is dark: nothing to measure")
    scale = photons / peak
    return torch.poisson(clean * scale, generator=generator).float(), scale


def unwarp(wall, positions, camera, laser, dt: float) -> torch.Tensor:
    """Remove the camera-to-wall path: wall point p's series moves earlier by
    ``(|p - camera| - |laser - camera|) / (c dt)`` bins (linear interpolation, zero past the end).

    Shape: wall (..., T), positions (..., 3) metres -> (..., T).
    """
    wall = torch.as_tensor(wall)
    pos = np.asarray(positions, dtype=np.float64)
    if pos.shape != (*wall.shape[:-1], 3):
        raise ValueError(f"the wall grid {pos.shape[:-1]} does not match the wall cube {tuple(wall.shape[:-1])}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    cam = np.asarray(camera, dtype=np.float64).reshape(3)
    shift = (np.linalg.norm(pos - cam, axis=-1) - np.linalg.norm(np.asarray(laser, float).reshape(3) - cam)) / (C * dt)
    return advance(wall, shift)


def advance(wall, shift) -> torch.Tensor:
    """Each series earlier by its own ``shift`` bins: ``out[..., n] = wall[..., n + shift]``
    (linear interpolation, zero past either end). wall (..., T), shift (...) -> (..., T)."""
    wall = torch.as_tensor(wall)
    wall = wall if wall.is_floating_point() else wall.float()
    t_len = wall.shape[-1]
    src = torch.arange(t_len, dtype=torch.float64) + torch.as_tensor(shift, dtype=torch.float64)[..., None]
    i0 = src.floor()
    frac = (src - i0).to(wall.dtype)
    i0 = i0.long()
    ok0 = ((i0 >= 0) & (i0 < t_len)).to(wall.dtype)
    ok1 = ((i0 + 1 >= 0) & (i0 + 1 < t_len)).to(wall.dtype)
    a = wall.gather(-1, i0.clamp(0, t_len - 1))
    b = wall.gather(-1, (i0 + 1).clamp(0, t_len - 1))
    return a * (1 - frac) * ok0 + b * frac * ok1
