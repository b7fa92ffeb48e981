"""Phasor-field reconstruction of a hidden volume from wall transients (non-confocal,
one laser spot), in two forms that compute the same field:

* :func:`backprojection`, the authors' time-domain form: the wall data ``H(p, t)`` are
  convolved in time with a Gaussian-windowed complex wave (:func:`phasor_kernel`) into
  ``P(p, t)``; every voxel v sums ``cos(theta_p) P(p, tau)`` over the wall points p at
  ``tau = t0 + (|l - v| + |v - p|) / (c dt)`` (linear interpolation in time), optionally
  times the coherence factor ``|sum P|^2 / (M sum |P|^2)``;
* :func:`rsd`, the fast Rayleigh-Sommerfeld diffraction form (Liu et al., Nature 2019;
  Nat. Commun. 2020): after a temporal FFT, ``P(p, tau)`` is the band-limited sum over the
  phasor's frequencies k, so for each depth plane z and frequency the sum over a planar
  wall lattice is a 2D convolution with the kernel ``(z / r) exp(2 pi i k r / (c dt L))``,
  done by FFT (zero-padded so it is linear, hence equal to the direct sum), and the
  illumination path ``|l - v|`` and time zero ``t0`` are one phase per voxel and frequency.

Units: positions in metres in the wall frame (wall plane z = 0, the hidden side z > 0),
time in bins of ``dt`` seconds, ``t0`` the bin of time zero (the laser's ``ReceiveDelay``).
Volumes are (Z, Y, X): ``volume[k, j, i]`` at ``origin + (i, j, k) * (voxel, voxel, dz)``
(y grows with j). Both methods return ``|I|`` (times the coherence factor if asked).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from tqdm.auto import tqdm

C = 299_792_458.0  # m/s
_VOXEL_BLOCK, _WALL_CHUNK = 4096, 64  # backprojection work unit: voxels x wall points


@dataclass(frozen=True)
class VolumeGrid:
    """A hidden volume: ``shape`` (Z, Y, X), voxel [0, 0, 0] at ``origin`` (x, y, z metres),
    lateral spacing ``voxel`` and depth spacing ``dz`` (default ``voxel``)."""

    shape: tuple[int, int, int]
    origin: tuple[float, float, float]
    voxel: float
    dz: float | None = None

    def __post_init__(self) -> None:
        if len(self.shape) != 3 or min(self.shape) < 1:
            raise ValueError(f"a hidden volume is (Z, Y, X) with positive sizes, got {self.shape}")
        object.__setattr__(self, "shape", tuple(int(s) for s in self.shape))
        object.__setattr__(self, "origin", tuple(float(o) for o in self.origin))
        if self.dz is None:
            object.__setattr__(self, "dz", float(self.voxel))
        if not (self.voxel > 0 and self.dz > 0 and all(math.isfinite(o) for o in self.origin)):
            raise ValueError(f"voxel and dz must be positive and the origin finite, got "
                             f"voxel={self.voxel}, dz={self.dz}, origin={self.origin}")
        if self.origin[2] <= 0:
            raise ValueError(f"the hidden volume lies behind (or on) the wall: its nearest plane is at "
                             f"z = {self.origin[2]:.4g} m; it must be at z > 0, on the side the wall faces")

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coordinates (z (Z,), y (Y,), x (X,)) in metres."""
        nz, ny, nx = self.shape
        x0, y0, z0 = self.origin
        return (z0 + self.dz * np.arange(nz), y0 + self.voxel * np.arange(ny), x0 + self.voxel * np.arange(nx))

    def points(self) -> np.ndarray:
        """Voxel centres, (Z, Y, X, 3) metres."""
        z, y, x = self.axes()
        zz, yy, xx = np.meshgrid(z, y, x, indexing="ij")
        return np.stack([xx, yy, zz], -1)

    def to_attrs(self) -> dict:
        return {"voxel_size_m": self.voxel, "dz_m": self.dz, "origin_m": list(self.origin)}


def phasor_kernel(wavelength_bins: float, cycles: float = 3.0) -> np.ndarray:
    """The Gaussian-windowed complex wave ``exp(2 pi i tau / lambda) exp(-tau^2 / (2 s^2))``,
    ``s = cycles * lambda / 6``, sampled at integer tau in [-3s, 3s]; (K,) complex128, centred."""
    if not (math.isfinite(wavelength_bins) and wavelength_bins >= 2):
        raise ValueError(f"the phasor wavelength is {wavelength_bins:.3g} time bins; it needs at least 2 "
                         "(use a longer wavelength or shorter time bins)")
    if not (math.isfinite(cycles) and cycles > 0):
        raise ValueError(f"cycles must be positive, got {cycles}")
    sigma = cycles * wavelength_bins / 6.0
    half = int(math.ceil(3 * sigma))
    tau = np.arange(-half, half + 1, dtype=np.float64)
    return np.exp(2j * math.pi * tau / wavelength_bins) * np.exp(-0.5 * (tau / sigma) ** 2)


@dataclass(frozen=True)
class PhasorSetup:
    """What both methods share: time bin ``dt`` (s), time zero ``t0`` (bins), the laser spot
    (x, y, z metres), the phasor ``wavelength`` (m) and ``cycles``."""

    dt: float
    t0: float
    laser: tuple[float, float, float]
    wavelength: float
    cycles: float = 3.0

    @property
    def bin_length(self) -> float:
        """Path length of one time bin, c * dt (m)."""
        return C * self.dt

    @property
    def wavelength_bins(self) -> float:
        return self.wavelength / self.bin_length

    def check_wall(self, spacing: float) -> None:
        """Raise if the phasor wavelength under-samples a wall of this sample spacing (m)."""
        if not self.wavelength >= 2 * spacing:
            raise ValueError(f"phasor wavelength {self.wavelength * 1e3:.3g} mm is below 2 wall-sample "
                             f"spacings ({2 * spacing * 1e3:.3g} mm): the wall under-samples the field; "
                             "use a longer wavelength (more voxel sizes) or a finer wall")


def _kernel_spectrum(setup: PhasorSetup, n: int) -> tuple[int, np.ndarray]:
    """FFT length L (a multiple of 256, >= n + kernel) and the kernel's spectrum (L,), the kernel
    stored circularly (negative tau at the end) so the convolution keeps time zero."""
    kern = phasor_kernel(setup.wavelength_bins, setup.cycles)
    length = -(-(n + kern.size) // 256) * 256   # the kept frequencies grow with L: no power-of-two padding
    half = kern.size // 2
    circ = np.zeros(length, dtype=np.complex128)
    circ[:half + 1] = kern[half:]
    circ[length - half:] = kern[:half]
    return length, np.fft.fft(circ)


def phasor_spectrum(wall: torch.Tensor, setup: PhasorSetup, pad: int, threshold: float = 1e-3):
    """Temporal FFT of the phasor-filtered wall data on the frequencies the kernel passes.

    Args:
        wall: (..., T) real wall transients.
        pad: extra bins after T (at least the longest path delay past T), so nothing wraps.
        threshold: keep frequencies where |kernel spectrum| >= threshold * its peak.

    Returns:
        ``(spec (..., F) complex, k (F,) int64 frequency indices, L)``: ``P(p, tau) =
        (1/L) sum_k spec[p, k] exp(2 pi i k tau / L)`` for the kept k.
    """
    length, kspec = _kernel_spectrum(setup, wall.shape[-1] + int(pad))
    keep = np.flatnonzero(np.abs(kspec) >= threshold * np.abs(kspec).max())
    cdtype = torch.complex128 if wall.dtype == torch.float64 else torch.complex64
    k = torch.as_tensor(keep, dtype=torch.int64, device=wall.device)
    spec = torch.fft.fft(wall, n=length, dim=-1).index_select(-1, k)
    spec = spec.to(cdtype) * torch.as_tensor(kspec[keep], dtype=cdtype, device=wall.device)
    return spec, k, length


def phasor_field(wall: torch.Tensor, setup: PhasorSetup, pad: int) -> torch.Tensor:
    """``P(p, n)``: the wall data convolved with :func:`phasor_kernel`, (..., T) -> (..., L) complex
    (the full circular buffer of :func:`phasor_spectrum`'s length, zero beyond the signal)."""
    length, kspec = _kernel_spectrum(setup, wall.shape[-1] + int(pad))
    cdtype = torch.complex128 if wall.dtype == torch.float64 else torch.complex64
    kspec = torch.as_tensor(kspec, dtype=cdtype, device=wall.device)
    return torch.fft.ifft(torch.fft.fft(wall.to(cdtype), n=length, dim=-1) * kspec, dim=-1)


def _max_delay_bins(points: np.ndarray, wall_pos: np.ndarray, setup: PhasorSetup) -> int:
    """An upper bound of every tau (bins) a reconstruction reads."""
    lo, hi = points.reshape(-1, 3).min(0), points.reshape(-1, 3).max(0)
    corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(3, -1).T
    wl, wh = wall_pos.reshape(-1, 3).min(0), wall_pos.reshape(-1, 3).max(0)
    far = np.linalg.norm(np.maximum(np.abs(corners[:, None] - wl), np.abs(corners[:, None] - wh)), axis=-1).max()
    dl = np.linalg.norm(corners - np.asarray(setup.laser), axis=-1).max()
    return int(math.ceil(setup.t0 + (far + dl) / setup.bin_length)) + 2


def backprojection(wall, wall_pos, normal, grid: VolumeGrid, setup: PhasorSetup, *,
                   coherence: bool = False, progress: bool = False) -> torch.Tensor:
    """Time-domain phasor-field backprojection (the authors' CUDA method, batched in torch).

    Args:
        wall: (P, T) wall transients (unwarped: time counted from the laser spot).
        wall_pos: (P, 3) wall points, metres.
        normal: (3,) unit wall normal towards the hidden side (sets cos theta).
        grid: the hidden volume.
        setup: dt, t0, laser, phasor wavelength.
        coherence: multiply the magnitude by the coherence factor.

    Returns:
        (Z, Y, X) real volume in the dtype of ``wall``.
    """
    wall = torch.as_tensor(wall)
    wall = wall if wall.is_floating_point() else wall.float()
    dev, rdtype = wall.device, wall.dtype
    pos = torch.as_tensor(np.asarray(wall_pos, dtype=np.float64), dtype=rdtype, device=dev)
    nrm = torch.as_tensor(np.asarray(normal, dtype=np.float64), dtype=rdtype, device=dev)
    pts = grid.points()
    length_needed = _max_delay_bins(pts, np.asarray(wall_pos), setup)
    field = phasor_field(wall, setup, max(0, length_needed - wall.shape[-1]))   # (P, L) complex
    n_wall, length = field.shape
    re, im = field.real.contiguous(), field.imag.contiguous()
    inv_bin = 1.0 / setup.bin_length
    laser = torch.as_tensor(setup.laser, dtype=rdtype, device=dev)
    vox = torch.as_tensor(pts.reshape(-1, 3), dtype=rdtype, device=dev)
    t_vox = setup.t0 + (vox - laser).norm(dim=-1) * inv_bin                  # (voxels,)
    out = torch.empty(vox.shape[0], dtype=rdtype, device=dev)
    # blocks of voxels x chunks of wall points: a chunk's field rows stay in cache for the gathers
    for s in tqdm(range(0, vox.shape[0], _VOXEL_BLOCK), desc="backprojection", disable=not progress, leave=False):
        v, tv = vox[s:s + _VOXEL_BLOCK], t_vox[s:s + _VOXEL_BLOCK, None]
        acc_r = v.new_zeros(v.shape[0])
        acc_i, power = torch.zeros_like(acc_r), torch.zeros_like(acc_r)
        for w in range(0, n_wall, _WALL_CHUNK):
            p = pos[w:w + _WALL_CHUNK]
            dx, dy, dz = v[:, 0:1] - p[:, 0], v[:, 1:2] - p[:, 1], v[:, 2:3] - p[:, 2]   # (b, w)
            r = (dx * dx + dy * dy + dz * dz).sqrt_()
            cos = (dx * nrm[0] + dy * nrm[1] + dz * nrm[2]).div_(r.clamp_min(1e-12))
            tau = r.mul_(inv_bin).add_(tv)
            i0 = tau.floor()
            frac = tau.sub_(i0)
            cos.masked_fill_(~((i0 >= 0) & (i0 < length - 1)), 0.0)
            idx = (i0.long().clamp_(0, length - 2) + (torch.arange(p.shape[0], device=dev) * length)).reshape(-1)
            w1 = frac.mul_(cos).reshape(-1)
            w0 = cos.reshape(-1) - w1
            fr, fi = re[w:w + _WALL_CHUNK].reshape(-1), im[w:w + _WALL_CHUNK].reshape(-1)
            vr = (fr.take(idx) * w0).addcmul_(fr.take(idx + 1), w1).reshape(r.shape)
            vi = (fi.take(idx) * w0).addcmul_(fi.take(idx + 1), w1).reshape(r.shape)
            acc_r += vr.sum(1)
            acc_i += vi.sum(1)
            if coherence:
                power += (vr.square() + vi.square()).sum(1)
        mag2 = acc_r.square() + acc_i.square()
        if coherence:
            out[s:s + _VOXEL_BLOCK] = mag2.sqrt() * mag2 / (n_wall * power).clamp_min(torch.finfo(rdtype).tiny)
        else:
            out[s:s + _VOXEL_BLOCK] = mag2.sqrt()
    return out.reshape(grid.shape)


def rsd(spec: torch.Tensor, k: torch.Tensor, length: int, wall_origin: tuple[float, float], spacing: float,
        grid: VolumeGrid, setup: PhasorSetup, *, progress: bool = False) -> torch.Tensor:
    """Fast RSD phasor-field reconstruction from a planar, regular wall lattice.

    Args:
        spec: (X_w, Y_w, F) complex, :func:`phasor_spectrum` of the wall (X, Y, T) cube.
        k, length: its frequency indices and FFT length.
        wall_origin: (x, y) of wall sample [0, 0] (wall plane z = 0), metres.
        spacing: wall sample spacing, metres; must equal ``grid.voxel``.
        grid: the hidden volume.

    Returns:
        (Z, Y, X) real volume; equals :func:`backprojection` up to the time interpolation
        (band-limited here, linear there).
    """
    if not math.isclose(spacing, grid.voxel, rel_tol=1e-6):
        raise ValueError(f"fast RSD needs voxels on the wall lattice: voxel {grid.voxel:.6g} m "
                         f"but wall spacing {spacing:.6g} m")
    gx, gy, n_freq = spec.shape
    nz, ny, nx = grid.shape
    dev, cdtype = spec.device, spec.dtype
    rdtype = torch.float64 if cdtype == torch.complex128 else torch.float32
    mx, my = nx + gx - 1, ny + gy - 1
    # kernel offsets: voxel i - wall p = q in [-(gx-1), nx-1], stored circularly at q mod mx
    qx = np.arange(mx)
    qx = np.where(qx < nx, qx, qx - mx)
    qy = np.arange(my)
    qy = np.where(qy < ny, qy, qy - my)
    ox = grid.origin[0] - wall_origin[0] + spacing * qx
    oy = grid.origin[1] - wall_origin[1] + spacing * qy
    r2_xy = torch.as_tensor(ox[:, None] ** 2 + oy[None, :] ** 2, dtype=rdtype, device=dev)   # (mx, my)
    wall_f = torch.fft.fft2(spec.permute(2, 0, 1), s=(mx, my))                             # (F, mx, my)
    omega = (2 * math.pi / length) * k.to(rdtype)                                           # rad per bin
    z_axis, y_axis, x_axis = grid.axes()
    xx, yy = np.meshgrid(x_axis, y_axis, indexing="ij")                                     # (X, Y)
    out = torch.empty(grid.shape, dtype=rdtype, device=dev)
    laser = np.asarray(setup.laser, dtype=np.float64)
    for iz in tqdm(range(nz), desc="rsd", disable=not progress, leave=False):
        z = float(z_axis[iz])
        r = (r2_xy + z * z).sqrt()
        kern = torch.polar(z / r, omega[:, None, None] * (r / setup.bin_length))            # (F, mx, my)
        field = torch.fft.ifft2(wall_f * torch.fft.fft2(kern))[:, :nx, :ny]                # (F, X, Y)
        dl = np.sqrt((xx - laser[0]) ** 2 + (yy - laser[1]) ** 2 + (z - laser[2]) ** 2)
        delay = torch.as_tensor(setup.t0 + dl / setup.bin_length, dtype=rdtype, device=dev)
        phase = torch.polar(torch.ones((), dtype=rdtype, device=dev), omega[:, None, None] * delay)
        out[iz] = ((field * phase).sum(0) / length).abs().T
    return out


METHODS = ("rsd", "backprojection")


def reconstruct_lattice(wall, spacing: float, wall_origin: tuple[float, float], grid: VolumeGrid,
                        setup: PhasorSetup, method: str = "rsd", *, coherence: bool = False,
                        progress: bool = False) -> torch.Tensor:
    """Hidden volume (Z, Y, X) from a wall cube (X, Y, T) on a regular lattice in the plane z = 0.

    Args:
        wall: (X, Y, T) unwarped wall transients; sample [i, j] at ``wall_origin + (i, j) * spacing``.
        method: ``"rsd"`` (fast) or ``"backprojection"``; ``coherence`` is for backprojection only.
    """
    if method not in METHODS:
        raise ValueError(f"unknown phasor-field method {method!r}; known: {', '.join(METHODS)}")
    wall = torch.as_tensor(wall)
    wall = wall if wall.is_floating_point() else wall.float()
    if wall.dim() != 3:
        raise ValueError(f"the wall cube must be (X, Y, T), got shape {tuple(wall.shape)}")
    if not bool(torch.isfinite(wall).all()):
        raise ValueError("the wall cube contains NaN or Inf")
    setup.check_wall(spacing)
    gx, gy, _ = wall.shape
    ax, ay = wall_origin[0] + spacing * np.arange(gx), wall_origin[1] + spacing * np.arange(gy)
    xx, yy = np.meshgrid(ax, ay, indexing="ij")
    pos = np.stack([xx, yy, np.zeros_like(xx)], -1)
    if method == "backprojection":
        return backprojection(wall.reshape(gx * gy, -1), pos.reshape(-1, 3), (0.0, 0.0, 1.0), grid, setup,
                              coherence=coherence, progress=progress)
    if coherence:
        raise ValueError("the coherence factor is a backprojection option (method='backprojection')")
    pad = max(0, _max_delay_bins(grid.points(), pos, setup) - wall.shape[-1])
    spec, k, length = phasor_spectrum(wall, setup, pad)
    return rsd(spec, k, length, (float(ax[0]), float(ay[0])), spacing, grid, setup, progress=progress)
