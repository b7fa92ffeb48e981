"""Transient rendering of hidden scenes in front of a relay wall (non-confocal, one laser spot).

The wall is the plane z = 0 sampled on a G x G lattice of cell centres over
``[-w/2, w/2]^2``; the hidden side is z > 0; the laser spot sits on the wall. A scene is a
set of small Lambertian surface elements (position, normal, albedo x area). Three-bounce
paths laser spot l -> element s -> wall point p arrive at bin ``t0 + (|l-s| + |s-p|)/(c dt)``
with weight ``albedo * cos_l cos_s,in / |l-s|^2 * cos_s,out cos_p / |s-p|^2`` (cosines of
the wall normal at l and p and of the element's normal, clamped at 0), splatted linearly
into the two neighbouring bins, then blurred by a Gaussian system jitter (FWHM) and,
optionally, given Poisson noise at a chosen maximum photon count.

Scenes (:func:`make_scene`): ``point``, ``patch`` (a square facing the wall) and
``letter_<c>`` (a letter cut from a plane facing the wall, rendered from a font).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .phasor import C, VolumeGrid

JITTER_FWHM = 60e-12  # s, the paper's system jitter


@dataclass(frozen=True)
class Scene:
    """Surface elements: ``points`` (S, 3) m, ``normals`` (S, 3) unit, ``albedo`` (S,) (x area)."""

    points: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    name: str = "scene"

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 3 or self.points.shape != self.normals.shape \
                or self.albedo.shape != (self.points.shape[0],) or self.points.shape[0] == 0:
            raise ValueError(f"a scene needs points and normals (S, 3) and albedo (S,), got "
                             f"{self.points.shape}, {self.normals.shape}, {self.albedo.shape}")
        if np.any(self.points[:, 2] <= 0):
            raise ValueError(f"scene {self.name} has points behind (or on) the wall (z <= 0); "
                             "hidden objects lie at z > 0")


def _facing_plane(xy: np.ndarray, depth: float, weight: float, name: str) -> Scene:
    pts = np.column_stack([xy, np.full(len(xy), float(depth))])
    normals = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    return Scene(pts, normals, np.full(len(xy), weight), name)


def letter_mask(letter: str, n: int) -> np.ndarray:
    """An n x n bool mask of ``letter`` (bold sans-serif), row 0 at the top, filling ~80 %."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.path import Path as MplPath
    from matplotlib.textpath import TextPath
    if len(letter) != 1 or not letter.isprintable() or letter.isspace():
        raise ValueError(f"a letter scene needs one printable character, got {letter!r}")
    path = TextPath((0, 0), letter, size=1.0, prop=FontProperties(family="DejaVu Sans", weight="bold"))
    verts = path.vertices
    lo, hi = verts.min(0), verts.max(0)
    scale = 0.8 / max(hi - lo)
    centre = (lo + hi) / 2
    c = (np.arange(n) + 0.5) / n - 0.5
    xx, yy = np.meshgrid(c, -c)  # row 0 at the top
    probe = np.column_stack([xx.ravel(), yy.ravel()]) / scale + centre
    return MplPath(path.vertices, path.codes).contains_points(probe).reshape(n, n)


def make_scene(name: str, depth: float, size: float = 0.4, samples: int = 48,
               offset: tuple[float, float] = (0.0, 0.0)) -> Scene:
    """A named hidden scene at distance ``depth`` (m) from the wall.

    Args:
        name: ``point``, ``patch`` or ``letter_<c>`` (e.g. ``letter_T``).
        depth: z of the scene, metres (> 0).
        size: side of a patch / letter, metres.
        samples: surface samples per side (patch, letter).
        offset: (x, y) of the scene centre, metres.
    """
    if not (math.isfinite(depth) and depth > 0):
        raise ValueError(f"the scene lies behind the wall: depth must be > 0 m (in front of it), got {depth}")
    if not (size > 0 and int(samples) == samples and samples >= 2):
        raise ValueError(f"size must be > 0 and samples an integer >= 2, got {size}, {samples}")
    ox, oy = (float(v) for v in offset)
    if name == "point":
        return Scene(np.array([[ox, oy, float(depth)]]), np.array([[0.0, 0.0, -1.0]]), np.ones(1), name)
    c = ((np.arange(samples) + 0.5) / samples - 0.5) * size
    xx, yy = np.meshgrid(c + ox, oy - c)  # row 0 at the top
    area = (size / samples) ** 2
    if name == "patch":
        mask = np.ones((samples, samples), bool)
    elif name.startswith("letter_"):
        mask = letter_mask(name[len("letter_"):], samples)
    else:
        raise ValueError(f"unknown scene {name!r}; known: point, patch, letter_<c> (e.g. letter_T)")
    xy = np.column_stack([xx[mask], yy[mask]])
    return _facing_plane(xy, depth, area, name)


@dataclass(frozen=True)
class WallSetup:
    """The relay wall and time axis of a simulation.

    Args:
        wall_size: side of the square wall field, metres.
        grid: G, wall samples per side (cell centres).
        dt: time bin, seconds (4.6-10 ps in the paper).
        t0: bin of time zero (the light leaves the laser spot), like ``ReceiveDelay``.
        n_bins: T, time bins.
        laser: (x, y) of the laser spot on the wall, metres.
    """

    wall_size: float = 1.0
    grid: int = 64
    dt: float = 8e-12
    t0: float = 0.0
    n_bins: int = 512
    laser: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not (self.wall_size > 0 and int(self.grid) == self.grid and self.grid >= 8):
            raise ValueError(f"wall_size must be > 0 and grid an integer >= 8, got {self.wall_size}, {self.grid}")
        if not (self.dt > 0 and math.isfinite(self.dt) and int(self.n_bins) == self.n_bins and self.n_bins >= 2):
            raise ValueError(f"dt must be > 0 s and n_bins an integer >= 2, got {self.dt}, {self.n_bins}")

    @property
    def spacing(self) -> float:
        return self.wall_size / self.grid

    @property
    def laser3(self) -> tuple[float, float, float]:
        return (float(self.laser[0]), float(self.laser[1]), 0.0)

    def axis(self) -> np.ndarray:
        """Wall sample coordinates along x (and y), (G,) metres."""
        return ((np.arange(self.grid) + 0.5) / self.grid - 0.5) * self.wall_size

    def positions(self) -> np.ndarray:
        """Wall points (X, Y, 3): ``positions[i, j] = (x_i, y_j, 0)``."""
        a = self.axis()
        xx, yy = np.meshgrid(a, a, indexing="ij")
        return np.stack([xx, yy, np.zeros_like(xx)], -1)

    def volume(self, depth: float, n_depth: int | None = None) -> VolumeGrid:
        """The hidden volume on the wall lattice: (Z = n_depth or G, G, G), depth spacing = the
        wall spacing, centred on ``depth`` but starting at least half a spacing off the wall."""
        d = self.spacing
        nz = self.grid if n_depth is None else int(n_depth)
        z0 = max(0.5 * d, float(depth) - 0.5 * (nz - 1) * d)
        a0 = float(self.axis()[0])
        return VolumeGrid((nz, self.grid, self.grid), (a0, a0, z0), d)

    def to_attrs(self) -> dict:
        return {"wall_size_m": self.wall_size, "grid": self.grid, "dt_s": self.dt, "t0_bins": self.t0,
                "n_bins": self.n_bins, "laser_m": list(self.laser3)}


def three_bounce(positions: torch.Tensor, points: torch.Tensor, normals: torch.Tensor, albedo: torch.Tensor,
                 laser: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights and lengths of the paths laser spot -> element -> wall point (wall normal +z).

    Shape: positions (P, 3), points and normals (..., S, 3), albedo (..., S), laser (..., 3)
    -> (weight, length), both (..., S, P); the weight is the module doc's, the length in metres.
    """
    to_l = laser[..., None, :] - points                                   # (..., S, 3)
    r1 = to_l.norm(dim=-1)
    u1 = to_l / r1[..., None]
    g1 = albedo * (-u1[..., 2]).clamp_min(0) * (u1 * normals).sum(-1).clamp_min(0) / r1 ** 2
    d = positions - points[..., None, :]                                  # (..., S, P, 3)
    r2 = d.norm(dim=-1)
    u = d / r2[..., None]
    g = g1[..., None] * (u * normals[..., None, :]).sum(-1).clamp_min(0) * (-u[..., 2]).clamp_min(0) / r2 ** 2
    return g, r1[..., None] + r2


def jitter_sigma_bins(jitter_fwhm: float, dt):
    """The Gaussian jitter's sigma in bins of ``dt`` (a number or an array of them)."""
    return jitter_fwhm / dt / (2 * math.sqrt(2 * math.log(2)))


def render_transient(scene: Scene, wall: WallSetup, jitter_fwhm: float = JITTER_FWHM,
                     dtype=torch.float64) -> torch.Tensor:
    """Noiseless three-bounce wall transients, (X, Y, T), batched over elements and wall points."""
    pos = torch.as_tensor(wall.positions().reshape(-1, 3), dtype=dtype)
    pts = torch.as_tensor(scene.points, dtype=dtype)
    nrm = torch.as_tensor(scene.normals, dtype=dtype)
    alb = torch.as_tensor(scene.albedo, dtype=dtype)
    laser = torch.as_tensor(wall.laser3, dtype=dtype)
    n_wall, t_len = pos.shape[0], int(wall.n_bins)
    out = torch.zeros(n_wall * t_len + 1, dtype=dtype)
    step = max(1, (1 << 21) // n_wall)
    for s in range(0, pts.shape[0], step):
        g, length = three_bounce(pos, pts[s:s + step], nrm[s:s + step], alb[s:s + step], laser)
        tau = wall.t0 + length / (C * wall.dt)
        i0 = tau.floor()
        frac = tau - i0
        i0 = i0.long()
        ok = (i0 >= 0) & (i0 < t_len - 1)
        base = torch.arange(n_wall)[None, :] * t_len
        idx = torch.where(ok, base + i0, n_wall * t_len)
        out.index_add_(0, idx.reshape(-1), (g * (1 - frac) * ok).reshape(-1))
        out.index_add_(0, torch.where(ok, idx + 1, n_wall * t_len).reshape(-1), (g * frac * ok).reshape(-1))
    cube = out[:-1].reshape(wall.grid, wall.grid, t_len)
    return gaussian_blur_time(cube, jitter_sigma_bins(jitter_fwhm, wall.dt))


def _offsets(wall: WallSetup, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Element-to-lattice offsets: dx (E, X) and dy^2 + z^2 (E, Y) (the lattice is separable)."""
    a = torch.as_tensor(wall.axis(), dtype=points.dtype)
    return a - points[:, 0:1], (a - points[:, 1:2]) ** 2 + points[:, 2:3] ** 2


def path_range(points: torch.Tensor, wall: WallSetup) -> tuple[torch.Tensor, torch.Tensor]:
    """Shortest and longest path laser spot -> element -> wall point of each element, (E,) m each."""
    r1 = (torch.as_tensor(wall.laser3, dtype=points.dtype) - points).norm(dim=-1)
    dx, dyz = _offsets(wall, points)
    lo = (dx.pow(2).amin(1) + dyz.amin(1)).sqrt()
    hi = (dx.pow(2).amax(1) + dyz.amax(1)).sqrt()
    return r1 + lo, r1 + hi


def render_frames(points: torch.Tensor, normals: torch.Tensor, albedo: torch.Tensor, sample: torch.Tensor,
                  wall: WallSetup, bins: torch.Tensor, dt: torch.Tensor,
                  jitter_fwhm: float = JITTER_FWHM) -> torch.Tensor:
    """Instantaneous wall images of n scenes, one time bin each: image k equals
    ``render_transient(scene_k, wall with dt_k)[..., bins_k]`` (same paths, splat, jitter and
    bin range) without rendering the other bins: only the element-wall pairs whose arrival
    lies within the jitter kernel of their bin are weighed (found on squared distances).

    Shape: points, normals (E, 3), albedo (E,) and ``sample`` (E,) (the scene, 0..n-1, each
    element belongs to), bins (n,) integer, dt (n,) seconds -> (n, X, Y) in ``points``' dtype.
    """
    dtype, G, n = points.dtype, wall.grid, bins.shape[0]
    dt = dt.to(dtype)
    sigma = jitter_sigma_bins(jitter_fwhm, dt) if jitter_fwhm > 0 else torch.zeros_like(dt)
    half = torch.ceil(4 * sigma)
    to_l = torch.as_tensor(wall.laser3, dtype=dtype) - points
    r1 = to_l.norm(dim=-1)
    u1 = to_l / r1[:, None]
    g1 = albedo * (-u1[:, 2]).clamp_min(0) * (u1 * normals).sum(-1).clamp_min(0) / r1 ** 2
    dx, dyz = _offsets(wall, points)
    rate = 1.0 / (C * dt[sample])                                          # bins per metre, (E,)
    b = bins.to(dtype)[sample]
    lo = torch.maximum(b - half[sample] - 1, torch.zeros_like(b))          # splats that reach bin b, inside [0, T-1)
    hi = torch.minimum(b + half[sample] + 1, torch.full_like(b, int(wall.n_bins) - 1))
    r_lo = ((lo - wall.t0) / rate - r1).clamp_min(0)                       # the same window in |s - p|, m
    r_hi = ((hi - wall.t0) / rate - r1).clamp_min(0)
    q = dx[:, :, None] ** 2 + dyz[:, None, :]                              # |s - p|^2, (E, X, Y)
    e, i, j = ((q >= (r_lo ** 2)[:, None, None]) & (q < (r_hi ** 2)[:, None, None])).nonzero(as_tuple=True)
    r2 = q[e, i, j].sqrt()
    t = wall.t0 + (r1[e] + r2) * rate[e]                                   # arrival bin of each weighed pair
    a = torch.as_tensor(wall.axis(), dtype=dtype)
    ddx, ddy, z = dx[e, i], a[j] - points[e, 1], points[e, 2]
    cos_num = ddx * normals[e, 0] + ddy * normals[e, 1] - z * normals[e, 2]
    g = g1[e] * cos_num.clamp_min(0) * z / r2 ** 4                        # cos_s = num / r2, cos_p = z / r2, 1 / r2^2
    i0 = t.floor()
    frac = t - i0
    m = b[e] - i0                                                          # bin offset from the splat's first bin
    s, h = sigma[sample[e]], half[sample[e]]
    if jitter_fwhm > 0:
        steps = torch.arange(-int(half.max()), int(half.max()) + 1, dtype=dtype)
        norm = (torch.exp(-0.5 * (steps / sigma[:, None]) ** 2) * (steps.abs() <= half[:, None])).sum(-1)
        kernel = lambda k: torch.exp(-0.5 * (k / s) ** 2) * (k.abs() <= h) / norm[sample[e]]  # noqa: E731
    else:
        kernel = lambda k: (k == 0).to(dtype)  # noqa: E731
    w = g * ((1 - frac) * kernel(m) + frac * kernel(m - 1))
    out = torch.zeros(n * G * G, dtype=dtype)
    return out.index_add_(0, (sample[e] * G + i) * G + j, w).reshape(n, G, G)


def gaussian_blur_time(cube: torch.Tensor, sigma_bins: float) -> torch.Tensor:
    """Convolve (..., T) with a normalised Gaussian of ``sigma_bins`` (0: unchanged), zero-padded."""
    if sigma_bins <= 0:
        return cube
    half = int(math.ceil(4 * sigma_bins))
    tau = torch.arange(-half, half + 1, dtype=cube.dtype)
    g = torch.exp(-0.5 * (tau / sigma_bins) ** 2)
    flat = cube.reshape(-1, 1, cube.shape[-1])
    out = torch.nn.functional.conv1d(flat, (g / g.sum()).flip(0)[None, None], padding=half)
    return out.reshape(cube.shape)


def voxelize(scene: Scene, grid: VolumeGrid) -> np.ndarray:
    """Ground truth (Z, Y, X) float32: albedo per voxel (nearest), normalised to a maximum of 1."""
    z, y, x = grid.axes()
    idx = np.rint((scene.points - np.array(grid.origin)) / np.array([grid.voxel, grid.voxel, grid.dz])).astype(int)
    ok = np.all((idx >= 0) & (idx < np.array([len(x), len(y), len(z)])), axis=1)
    vol = np.zeros(grid.shape, dtype=np.float64)
    np.add.at(vol, (idx[ok, 2], idx[ok, 1], idx[ok, 0]), scene.albedo[ok])
    return (vol / vol.max() if vol.max() > 0 else vol).astype(np.float32)


def poisson(clean: torch.Tensor, photons: float | None, generator: torch.Generator) -> torch.Tensor:
    """Scale ``clean`` so its maximum is ``photons`` and draw Poisson counts; None: ``clean``."""
    if photons is None:
        return clean
    if not (math.isfinite(photons) and photons > 0):
        raise ValueError(f"photons must be a positive number, got {photons}")
    peak = float(clean.max())
    if not peak > 0:
        raise ValueError("the transient is empty: no light reaches the wall (is the scene facing it?)")
    return torch.poisson(clean.clamp_min(0) * (photons / peak), generator=generator)
