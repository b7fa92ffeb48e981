"""The authors' NLOS captures (``raw_data_Letter*.mat``): streak image -> wall cube ->
unwarp -> hidden volume.

A file holds the streak image ``image_t`` (1016 time rows x 1344 sensor pixels) and a
``Calib_Res`` with the LIFT calibration (as the LIF captures, :mod:`lift_dl.io.capture`)
plus the NLOS fields ``grid_pos`` (3 x G x G wall points, metres), ``camera_pos``,
``laser_pos`` and ``ReceiveDelay`` (time-zero bin). Their ``streak_tform`` is a MATLAB
``PolynomialTransformation2D`` (degree 2, with coordinate normalisations), decoded here.

Steps (:func:`reconstruct_capture`): distortion correction and min-max normalisation of the
streak image; sinograms cut by :class:`lift_dl.io.CaptureLayout`; FISTA-TV per time bin on
the N x N grid of the calibration (N = 2 round(Reg_Size / 2)), for the lit rows only (the
files are zero outside about 300 rows); each frame cropped to the G x G square inscribed in
the disc (:func:`crop_to_grid`, as the authors' code); frame pixel [r, c] is wall point
``grid_pos[:, r, c]``; the unwarp over the whole streak window; the wall frame fitted to
``grid_pos`` (plane by least squares, z away from the camera, where the authors' kernel puts
the hidden volume); phasor field on a ``shape`` volume of ``voxel`` metres centred laterally
on the laser spot: backprojection on the measured 3D wall points, or fast RSD after moving
each series by its point's height off the plane and interpolating the phasor spectrum onto a
regular lattice of voxel spacing in the plane.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..io.capture import (CameraCalibration, CaptureLayout, _calibration_from_struct, _field, _load_mat,
                          minmax_normalize, sample_bilinear)
from .phasor import C, PhasorSetup, VolumeGrid, backprojection, phasor_spectrum, rsd, _max_delay_bins
from .wall import advance, unwarp

DT_LETTERS = 4.6e-12  # s, the time bin of the authors' scripts for the letters
NLOS_FIELDS = ("grid_pos", "camera_pos", "laser_pos", "ReceiveDelay")


@dataclass(frozen=True, eq=False)
class NlosCapture:
    """A streak image with its LIFT calibration and NLOS geometry (metres, bins)."""

    streak: np.ndarray            # (T, L)
    calibration: CameraCalibration
    grid_pos: np.ndarray          # (G, G, 3)
    camera: np.ndarray            # (3,)
    laser: np.ndarray             # (3,)
    receive_delay: float
    poly: tuple | None            # (A (6,), B (6,), xy (s, cx, cy), uv (s, cx, cy)) or None
    path: str = ""
    dt: float = DT_LETTERS


def _affine_scale_offset(obj, what: str) -> tuple[float, float, float]:
    props = getattr(obj, "properties", {}).get("any")
    if props is None or "TransformationMatrix" not in (props.dtype.names or ()):
        raise ValueError(f"streak_tform's {what} holds no TransformationMatrix")
    m = np.asarray(props["TransformationMatrix"].reshape(-1)[0], dtype=np.float64)
    if m.shape != (3, 3) or not math.isclose(m[0, 0], m[1, 1]) or m[0, 1] or m[1, 0]:
        raise ValueError(f"streak_tform's {what} is not an isotropic scale and shift: {m.tolist()}")
    return float(m[0, 0]), float(m[2, 0]), float(m[2, 1])


def _polynomial(tform):
    """A MATLAB ``PolynomialTransformation2D`` of degree 2 -> (A, B, norm_xy, norm_uv)."""
    if getattr(tform, "classname", None) != "images.geotrans.PolynomialTransformation2D":
        return None
    props = tform.properties["any"].reshape(-1)[0]
    a, b = (np.asarray(props[k], dtype=np.float64).reshape(-1) for k in ("A", "B"))
    if a.size != 6 or b.size != 6:
        raise ValueError(f"streak_tform is a polynomial of {a.size} terms; only degree 2 (6 terms) is decoded")
    xy = _affine_scale_offset(_field(props, "normTransformXY"), "normTransformXY")
    uv = _affine_scale_offset(_field(props, "normTransformUV"), "normTransformUV")
    return a, b, xy, uv


def correct_polynomial(streak: np.ndarray, poly) -> np.ndarray:
    """MATLAB ``imwarp(image, tform, 'OutputView', imref2d(size(image)))`` for a degree-2
    ``PolynomialTransformation2D``: output pixel (x, y) (1-based column, row) reads the input
    bilinearly at (u, v) = ``transformPointsInverse(x, y)``: normalise (x, y), evaluate
    ``[1 x y xy x^2 y^2] @ A`` (``B`` for v), de-normalise. (T, L) -> (T, L)."""
    a, b, (sxy, cx, cy), (suv, cu, cv) = poly
    rows, cols = streak.shape
    y, x = np.mgrid[1:rows + 1, 1:cols + 1].astype(np.float64)
    xn, yn = (x - cx) / sxy, (y - cy) / sxy
    basis = np.stack([np.ones_like(xn), xn, yn, xn * yn, xn ** 2, yn ** 2], -1)
    return sample_bilinear(streak, basis @ a * suv + cu, basis @ b * suv + cv)


def load_nlos_capture(path, dt: float = DT_LETTERS) -> NlosCapture:
    """Read an authors' NLOS ``.mat`` (``image_t`` and ``Calib_Res`` with the NLOS fields)."""
    from pathlib import Path
    path = Path(path)
    data = _load_mat(path)
    if "image_t" not in data or "Calib_Res" not in data:
        raise ValueError(f"{path} is not an NLOS capture: it needs image_t and Calib_Res "
                         f"(variables: {sorted(k for k in data if not k.startswith('__'))})")
    struct = np.asarray(data["Calib_Res"]).reshape(-1)[0]
    names = set(getattr(struct, "dtype", np.dtype([])).names or ())
    missing = [f for f in NLOS_FIELDS if f not in names]
    if missing:
        raise ValueError(f"the calibration in {path} lacks the NLOS field(s) {missing}: grid_pos, camera_pos, "
                         "laser_pos and ReceiveDelay place the wall, camera, laser and time zero")
    calib = _calibration_from_struct(struct, str(path))
    grid = np.asarray(_field(struct, "grid_pos"), dtype=np.float64)
    if grid.ndim != 3 or grid.shape[0] != 3 or grid.shape[1] != grid.shape[2] or not np.all(np.isfinite(grid)):
        raise ValueError(f"grid_pos in {path} must be finite 3 x G x G metres, got shape {grid.shape}")
    vec = {}
    for key in ("camera_pos", "laser_pos"):
        v = np.asarray(_field(struct, key), dtype=np.float64).reshape(-1)
        if v.size != 3 or not np.all(np.isfinite(v)):
            raise ValueError(f"{key} in {path} must be 3 finite numbers (metres), got {v}")
        vec[key] = v
    delay = float(np.asarray(_field(struct, "ReceiveDelay"), dtype=np.float64).reshape(-1)[0])
    streak = np.asarray(data["image_t"], dtype=np.float64)
    if streak.ndim != 2 or streak.shape[0] < 2 or not np.all(np.isfinite(streak)):
        raise ValueError(f"image_t in {path} must be a finite (time rows x pixels) streak image, got {streak.shape}")
    calib.check_sensor(streak.shape[1])
    tform = _field(struct, "streak_tform") if "streak_tform" in names else None
    return NlosCapture(streak=streak, calibration=calib, grid_pos=grid.transpose(1, 2, 0), camera=vec["camera_pos"],
                       laser=vec["laser_pos"], receive_delay=delay,
                       poly=None if tform is None else _polynomial(tform), path=str(path), dt=float(dt))


def wall_frame(grid_pos: np.ndarray, camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane of the wall points: (origin (3,), rotation R (3, 3)) so that
    ``(p - origin) @ R.T`` has the wall near z = 0, y against the grid's rows (``grid_pos[:, r, c]``
    with r growing; a depth MIP with y up is upright), z > 0 on the side away from ``camera_pos``
    and x = y cross z (against the columns). The hidden volume lies at z > 0: the authors'
    ``PhasorField.cu`` puts its voxels there (their camera at z < 0, voxels at z > 0), and on
    both letters' curved walls the data agree (see :func:`reconstruct_capture`). (The plane's
    principal axes are no frame: on a near-square grid they turn at random.)"""
    pts = grid_pos.reshape(-1, 3)
    origin = pts.mean(0)
    ez = np.linalg.svd(pts - origin, full_matrices=False)[2][2]
    if ez @ (camera - origin) > 0:
        ez = -ez
    ey = (grid_pos[0] - grid_pos[-1]).mean(0)
    ey = ey - (ey @ ez) * ez
    ey /= np.linalg.norm(ey)
    return origin, np.stack([np.cross(ey, ez), ey, ez])


def crop_to_grid(frames: np.ndarray, g: int) -> np.ndarray:
    """The authors' crop of the N x N wall frames to the square inscribed in the LIFT disc:
    half-width round(N / (2 sqrt 2)) about pixel round((N + 1) / 2) (1-based), so 125 of 174;
    ``grid_pos`` holds the wall points of that crop (a resampling to G would stretch the
    wall by N / G). (T, N, N) -> (T, G, G)."""
    n = frames.shape[-1]
    half, centre = round(n / math.sqrt(2) / 2), round((n + 1) / 2) - 1
    if 2 * half + 1 != g:
        raise ValueError(f"the wall grid of {g} x {g} points does not match the {2 * half + 1}-pixel crop "
                         f"of the {n} x {n} reconstruction")
    return frames[..., centre - half:centre + half + 1, centre - half:centre + half + 1]


def lit_rows(image: np.ndarray) -> tuple[int, int]:
    """First and last + 1 of the streak rows that hold any light (the authors' files are zero
    outside a window of about 300 rows: their reconstruction is exactly zero there)."""
    lit = np.flatnonzero(np.abs(image).sum(1) > 0)
    return (0, 0) if lit.size == 0 else (int(lit[0]), int(lit[-1]) + 1)


def wall_cube(cap: NlosCapture, *, method: str = "fista", weight: float = 0.02, iterations: int = 50,
              rows: tuple[int, int] | None = None, progress: bool = False) -> np.ndarray:
    """The unwarped wall cube (G, G, T) on ``grid_pos`` (index [r, c] of the grid) from the streak
    image, over all T streak rows: only the lit rows (``rows``, default :func:`lit_rows`) are
    reconstructed, the others are zero, and the unwarp then moves each wall point's series by
    up to a few hundred bins within the whole window (a cube of the lit rows alone would lose
    what moves past its ends)."""
    from ..infer import make_reconstructor
    image = cap.streak if cap.poly is None else correct_polynomial(cap.streak, cap.poly)
    image = minmax_normalize(image)
    r0, r1 = lit_rows(image) if rows is None else rows
    if rows is None and r0 == r1:
        raise ValueError(f"the streak image of {cap.path} is dark: no row holds any light")
    if not 0 <= r0 < r1 <= image.shape[0]:
        raise ValueError(f"time rows {r0}:{r1} are empty or outside the streak image's {image.shape[0]} rows")
    layout = CaptureLayout(cap.calibration, image.shape[1])
    sino = layout.sinograms(image[r0:r1])
    options = dict(reg="tv", weight=weight, iterations=iterations) if method == "fista" else {}
    rec = make_reconstructor(method, layout.geometry, measured=layout.measured, support="disc",
                             progress=progress, chunk=64, **options)
    g = cap.grid_pos.shape[0]
    cube = torch.zeros(g, g, image.shape[0])
    cube[..., r0:r1] = torch.from_numpy(crop_to_grid(rec(sino), g)).permute(1, 2, 0)  # [r, c] -> grid_pos[:, r, c]
    return unwarp(cube, cap.grid_pos, cap.camera, cap.laser, cap.dt).numpy()


def reconstruct_capture(cap: NlosCapture, *, wall: str = "fista", method: str = "rsd", coherence: bool = False,
                        voxel: float = 6e-3, shape: tuple[int, int, int] = (100, 100, 100),
                        depth_start: float | None = None, wavelength_voxels: float = 8.0, cycles: float = 3.0,
                        weight: float = 0.02, iterations: int = 50, rows: tuple[int, int] | None = None,
                        cube: np.ndarray | None = None, t0: float | None = None, progress: bool = False):
    """Hidden volume (Z, Y, X), its :class:`VolumeGrid` (wall frame, see :func:`wall_frame`) and notes.

    ``cube``: an already reconstructed unwarped wall cube (G, G, T) over all streak rows, as
    :func:`wall_cube` returns it (skips it); ``rows`` then plays no part.
    ``depth_start``: nearest plane (m from the wall), default one voxel.
    The volume is centred laterally on the laser spot, as the authors' kernel (their
    ``laser_pos`` is its origin; the lit patch of the wall surrounds it).
    ``t0``: the bin of time zero in the unwarped cube; default ``-ReceiveDelay`` (the streak
    window opens ReceiveDelay bins after the laser hits the wall): a fit of the three-bounce
    arrival times of the letters puts time zero before the first row (about -211 bins for
    LetterN), which rules out ``+ReceiveDelay``.
    """
    if cube is None:
        cube = wall_cube(cap, method=wall, weight=weight, iterations=iterations, rows=rows, progress=progress)
    t0 = -cap.receive_delay if t0 is None else float(t0)
    if cube.shape[:2] != cap.grid_pos.shape[:2]:
        raise ValueError(f"the wall grid {cap.grid_pos.shape[:2]} does not match the wall cube {cube.shape[:2]}")
    origin, rot = wall_frame(cap.grid_pos, cap.camera)
    pos = (cap.grid_pos - origin) @ rot.T                                   # (G, G, 3), wall near z = 0
    laser = (cap.laser - origin) @ rot.T
    nz, ny, nx = shape
    z0 = voxel if depth_start is None else float(depth_start)
    grid = VolumeGrid(shape, (laser[0] - voxel * (nx - 1) / 2, laser[1] - voxel * (ny - 1) / 2, z0), voxel)
    setup = PhasorSetup(dt=cap.dt, t0=t0, laser=tuple(laser), wavelength=wavelength_voxels * voxel, cycles=cycles)
    spacing = float(np.median(np.linalg.norm(np.diff(pos, axis=1), axis=-1)))
    setup.check_wall(spacing)
    wall_t = torch.from_numpy(np.ascontiguousarray(cube, dtype=np.float32))
    notes = {"wall_spacing_m": spacing, "plane_rms_m": float(np.sqrt(np.mean(pos[..., 2] ** 2))),
             "t0_bins": t0, "dt_s": cap.dt}
    if method == "backprojection":
        vol = backprojection(wall_t.reshape(-1, wall_t.shape[-1]), pos.reshape(-1, 3), (0.0, 0.0, 1.0), grid, setup,
                             coherence=coherence, progress=progress)
        return vol.numpy(), grid, notes
    if coherence:
        raise ValueError("the coherence factor is a backprojection option (method='backprojection')")
    from scipy.interpolate import LinearNDInterpolator
    pad = max(0, _max_delay_bins(grid.points(), pos, setup) - cube.shape[-1])
    # fast RSD needs a plane: the walls of the letters curve 2 cm RMS (up to 8 cm) off theirs, a
    # good part of the 48 mm wavelength; each series moves later by its point's height h towards
    # the hidden side, as if measured at its foot on the plane (paraxial: the path there is h longer)
    wall_t = advance(wall_t, -pos[..., 2] / (cap.dt * C))
    spec, k, length = phasor_spectrum(wall_t.reshape(-1, wall_t.shape[-1]), setup, pad)
    lo, hi = pos[..., :2].reshape(-1, 2).min(0), pos[..., :2].reshape(-1, 2).max(0)
    # lattice of voxel spacing in the wall plane, aligned with the volume's x, y
    ix = np.arange(math.floor((lo[0] - grid.origin[0]) / voxel), math.ceil((hi[0] - grid.origin[0]) / voxel) + 1)
    iy = np.arange(math.floor((lo[1] - grid.origin[1]) / voxel), math.ceil((hi[1] - grid.origin[1]) / voxel) + 1)
    lx, ly = grid.origin[0] + voxel * ix, grid.origin[1] + voxel * iy
    interp = LinearNDInterpolator(pos[..., :2].reshape(-1, 2), spec.numpy(), fill_value=0.0)
    xx, yy = np.meshgrid(lx, ly, indexing="ij")
    lattice = interp(np.column_stack([xx.ravel(), yy.ravel()])).reshape(len(lx), len(ly), -1)
    # the interpolated field stands for the wall's density of samples: weight by the area ratio
    lattice *= voxel ** 2 / spacing ** 2
    vol = rsd(torch.from_numpy(lattice.astype(np.complex64)), k, length, (float(lx[0]), float(ly[0])), voxel,
              grid, setup, progress=progress)
    notes["rsd_lattice"] = f"{len(lx)}x{len(ly)}"
    return vol.numpy(), grid, notes
