"""Captures of a real LIFT camera: the authors' MATLAB ``.mat`` files and their calibration.

A capture is a streak image ``image_t`` (time rows x sensor pixels; one row for a 2D
snapshot). Its calibration ``Calib_Res`` gives the lenslet angles, the sub-image centres
on the sensor, the sub-image size ``Reg_Size`` and the streak distortion ``streak_tform``.

Pipeline (:meth:`Capture.sinograms`), following the authors' preprocessing:

1. distortion correction of the streak image with ``streak_tform`` (transient captures),
2. min-max normalisation over the whole corrected capture (so any row selection sees the
   same values),
3. time-row selection,
4. each lenslet's window around its sub-image centre becomes one view of the sinogram.

Windows (:class:`CaptureLayout`). A lenslet at view angle theta maps the inscribed disc of
the N x N grid onto ``Reg_Size / |cos theta|`` sensor pixels. By default the raw sensor
pixels are the sinogram bins: the geometry uses ``resampling=True`` with pixel pitch
``N / Reg_Size``, one rectangular sinogram of ``n_bins`` = the widest window (odd), and no
interpolation: each window starts at an integer pixel and the fractional part of the
centre goes into the geometry's ``shifts``. The oblique lenslets' windows would overlap
their neighbours' sub-images, so each sensor pixel is given to the lenslet with the
nearest centre only; :attr:`CaptureLayout.measured` marks the bins that are data (the
sinograms are zero elsewhere, and the reconstruction leaves those bins out). With
``resample_windows=True`` every window is resampled to N samples with a polyphase filter,
as the authors do, for a ``resampling=False`` geometry of pitch 1.

Orientation (checked on the captures in tests/test_captures.py): the authors' ``Angle``
maps to ``theta = Angle - 90`` (:func:`lift_dl.geometry.author_angle_to_theta`) and the
bins run towards increasing sensor pixel; this is the authors' forward model (rotate by
``90 - Angle``, sum the columns) in LIFT-DL's convention. Negating every angle or
reversing every window is an exact symmetry of the grid (a vertical flip, a half turn):
the data fit is identical, so the captures cannot choose, and LIFT-DL keeps the authors'
handedness. What the data do decide: the resampling factor cos(theta) of each lenslet
and the pairing of angles with sub-images (without the factor, or with the angles in
reverse order, the views disagree), the direction of the distortion correction (MATLAB
``imwarp`` semantics: the views' time profiles then agree best) and the focus (shear).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry import LiftGeometry, author_angle_to_theta

REQUIRED_FIELDS = ("Angle", "sub_img_cnt", "Reg_Size")


def _load_mat(path: Path) -> dict[str, Any]:
    with warnings.catch_warnings():  # mat-io sets a pandas option that pandas >= 3 deprecates
        warnings.simplefilter("ignore")
        import matio
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    try:
        return matio.load_from_mat(str(path))
    except Exception as exc:  # matio raises several kinds for a file that is not a .mat
        raise ValueError(f"{path} is not a readable MATLAB .mat file ({exc})") from exc


def _field(struct, name: str):
    value = struct[name]
    while isinstance(value, np.ndarray) and value.dtype == object and value.size == 1:
        value = value.reshape(-1)[0]
    return value


def _numbers(value, name: str, source: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise ValueError(f"calibration field {name} in {source} must hold finite numbers, got {arr}")
    return arr


def _projective_matrix(tform) -> tuple[np.ndarray | None, str | None]:
    """A MATLAB ``projective2d`` / ``affine2d`` object -> its 3x3 row-vector matrix.

    Returns ``(matrix, None)``, or ``(None, reason)`` for a transform LIFT-DL does not decode."""
    classname = getattr(tform, "classname", None)
    if classname is None:
        matrix = np.asarray(tform, dtype=np.float64)
        if matrix.shape == (3, 3):
            return matrix, None
        return None, f"streak_tform is not a 3x3 matrix (shape {matrix.shape})"
    if classname not in ("projective2d", "affine2d"):
        return None, (f"streak_tform is a MATLAB {classname}; LIFT-DL decodes projective2d and "
                      "affine2d only")
    props = tform.properties.get("any")
    if props is None or "TransformationMatrix" not in (props.dtype.names or ()):
        return None, f"streak_tform ({classname}) holds no TransformationMatrix"
    matrix = np.asarray(props["TransformationMatrix"].reshape(-1)[0], dtype=np.float64)
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        return None, f"streak_tform matrix of shape {matrix.shape} is not a finite 3x3 matrix"
    return matrix, None


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """A LIFT camera calibration (the authors' ``Calib_Res``).

    Args:
        angles_deg: lenslet angles in the authors' convention (``Angle``), shape (V,).
        centers: sub-image centre of each lenslet, 0-based sensor pixel (``sub_img_cnt - 1``).
        reg_size: sub-image width in sensor pixels (``Reg_Size``).
        resample: the authors' ``RESAMPLE`` flag (the cos theta resampling factor applies).
        depth_centers: sub-image centres measured at several depths, 0-based, (V, K), or None.
        psf, td_psf: 2D system PSFs (N x N) for Richardson-Lucy, static / time-resolved.
        pixel_size: sensor pixel size in mm.
        streak_tform: 3x3 projective streak distortion, MATLAB row-vector convention
            (``[u v w] = [x y 1] @ T`` with 1-based x = column, y = row), or None.
        streak_tform_note: why ``streak_tform`` is None although the file had one.
        source: where it was read from.
    """

    angles_deg: np.ndarray
    centers: np.ndarray
    reg_size: int
    resample: bool = True
    depth_centers: np.ndarray | None = None
    psf: np.ndarray | None = None
    td_psf: np.ndarray | None = None
    pixel_size: float | None = None
    streak_tform: np.ndarray | None = None
    streak_tform_note: str | None = None
    source: str = ""

    def __post_init__(self) -> None:
        if self.angles_deg.shape != self.centers.shape:
            raise ValueError(f"calibration {self.source}: {self.angles_deg.size} lenslet angles but "
                             f"{self.centers.size} sub-image centres")
        if self.reg_size < 8:
            raise ValueError(f"calibration {self.source}: Reg_Size must be >= 8 pixels, got {self.reg_size}")
        if self.depth_centers is not None and self.depth_centers.shape[0] != self.n_views:
            raise ValueError(f"calibration {self.source}: cntx_depth has {self.depth_centers.shape[0]} "
                             f"rows, expected one per lenslet ({self.n_views})")

    @property
    def n_views(self) -> int:
        return int(self.angles_deg.size)

    @property
    def image_size(self) -> int:
        """N = 2 * round(Reg_Size / 2), the authors' reconstruction grid."""
        return 2 * int(math.floor(self.reg_size / 2 + 0.5))

    @property
    def theta_deg(self) -> np.ndarray:
        """View angles in LIFT-DL's convention (deg), shape (V,)."""
        return np.array([author_angle_to_theta(a) for a in self.angles_deg])

    def window_widths(self) -> np.ndarray:
        """Sensor pixels that the inscribed disc of the grid covers, per lenslet, shape (V,)."""
        if not self.resample:
            return np.full(self.n_views, float(self.reg_size))
        return self.reg_size / np.abs(np.cos(np.deg2rad(self.theta_deg)))

    def lenslet_centers(self, depth: int | None = None, shear: float = 0.0) -> np.ndarray:
        """Sub-image centres (0-based sensor pixels), shape (V,).

        Args:
            depth: column of ``cntx_depth`` (0-based) to use instead of ``sub_img_cnt``.
            shear: refocus shear s (Supplementary Eq. 7): lenslet i moves by ``s * u_i``
                pixels, ``u_i = i - (V-1)/2``.
        """
        if depth is None:
            centers = self.centers
        else:
            if self.depth_centers is None:
                raise ValueError(f"calibration {self.source} has no cntx_depth: depth={depth} is unavailable")
            k = self.depth_centers.shape[1]
            if isinstance(depth, bool) or int(depth) != depth or not -k <= depth < k:
                raise ValueError(f"depth must be an integer column of cntx_depth in [0, {k}), got {depth}")
            centers = self.depth_centers[:, int(depth)]
        if not math.isfinite(shear):
            raise ValueError(f"shear must be finite, got {shear}")
        u = np.arange(self.n_views) - (self.n_views - 1) / 2
        return centers + float(shear) * u

    def fingerprint(self) -> str:
        """16 hex digits hashing every number of the calibration (angles, centres, sizes,
        PSFs, distortion); the same camera read from another file gives the same value."""
        import hashlib
        h = hashlib.sha256()
        for value in (self.angles_deg, self.centers, self.reg_size, self.resample, self.depth_centers,
                      self.psf, self.td_psf, self.pixel_size, self.streak_tform):
            arr = np.asarray(np.nan if value is None else value, dtype=np.float64)
            h.update(str(arr.shape).encode() + np.round(arr, 9).tobytes())
        return h.hexdigest()[:16]

    def check_sensor(self, sensor_length: int) -> None:
        """Raise if the sub-image centres do not lie on a sensor of this many pixels."""
        outside = [float(c) for c in self.centers if not 0 <= c < sensor_length]
        if outside:
            raise ValueError(f"calibration {self.source} does not fit the capture: sub-image centre(s) "
                             f"{outside} lie outside its {sensor_length}-pixel sensor line")


def _calibration_from_struct(struct, source: str) -> CameraCalibration:
    names = set(struct.dtype.names or ())
    missing = [f for f in REQUIRED_FIELDS if f not in names]
    if missing:
        raise ValueError(f"calibration in {source} lacks field(s) {missing} (has {sorted(names)})")
    get = lambda name: _field(struct, name) if name in names else None  # noqa: E731
    angles = _numbers(get("Angle"), "Angle", source)
    centers = _numbers(get("sub_img_cnt"), "sub_img_cnt", source) - 1.0
    reg = _numbers(get("Reg_Size"), "Reg_Size", source)
    depth = get("cntx_depth")
    depth = None if depth is None else np.asarray(depth, dtype=np.float64) - 1.0
    psfs = {}
    for key in ("PSF", "TD_PSF"):
        p = get(key)
        psfs[key] = None if p is None else np.asarray(p, dtype=np.float64)
    tform, note = (None, None)
    if get("streak_tform") is not None:
        tform, note = _projective_matrix(get("streak_tform"))
    pixel, resample = get("pixelSize"), get("RESAMPLE")
    return CameraCalibration(
        angles_deg=angles, centers=centers, reg_size=int(round(float(reg[0]))),
        resample=True if resample is None else bool(np.asarray(resample).reshape(-1)[0]),
        depth_centers=depth, psf=psfs["PSF"], td_psf=psfs["TD_PSF"],
        pixel_size=None if pixel is None else float(np.asarray(pixel).reshape(-1)[0]),
        streak_tform=tform, streak_tform_note=note, source=source)


def load_calibration(path) -> CameraCalibration:
    """Read ``Calib_Res`` from a calibration file or from a capture that carries its own."""
    path = Path(path)
    data = _load_mat(path)
    if "Calib_Res" not in data:
        raise ValueError(f"{path} holds no Calib_Res struct (variables: {sorted(data)}); "
                         "is it a capture without a calibration?")
    struct = data["Calib_Res"]
    if not isinstance(struct, np.ndarray) or struct.dtype.names is None:
        raise ValueError(f"Calib_Res in {path} is not a MATLAB struct")
    return _calibration_from_struct(struct.reshape(-1)[0], str(path))


def correct_distortion(streak: np.ndarray, tform: np.ndarray) -> np.ndarray:
    """Undo the streak-image distortion, as MATLAB's ``imwarp(image, tform, 'OutputView',
    imref2d(size(image)))``: output pixel (u, v) samples the input bilinearly at the
    inverse transform of (u, v); outside the input reads 0.

    Shape: (T, L) -> (T, L).
    """
    tform = np.asarray(tform, dtype=np.float64)
    if tform.shape != (3, 3) or not np.all(np.isfinite(tform)):
        raise ValueError(f"streak_tform must be a finite 3x3 matrix, got shape {tform.shape}")
    rows, cols = streak.shape
    uv1 = np.empty((rows, cols, 3))                    # [u v 1], 1-based, MATLAB intrinsic; filled in
    uv1[..., 0] = np.arange(1, cols + 1)               # place (no mgrid + stack: 5x faster, same bits)
    uv1[..., 1] = np.arange(1, rows + 1)[:, None]
    uv1[..., 2] = 1.0
    uvw = uv1 @ np.linalg.inv(tform)                   # row-vector convention
    return sample_bilinear(streak, uvw[..., 0] / uvw[..., 2], uvw[..., 1] / uvw[..., 2])


def sample_bilinear(streak: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``streak`` read bilinearly at 1-based MATLAB (column x, row y); outside reads 0.
    The last step of every ``imwarp`` here. (T, L) at (H, W) points -> (H, W)."""
    from scipy.ndimage import map_coordinates
    return map_coordinates(np.asarray(streak, dtype=np.float64), [y - 1.0, x - 1.0], order=1,
                           mode="constant", cval=0.0)


def minmax_normalize(streak: np.ndarray) -> np.ndarray:
    """(x - min) / (max - min) over the whole array; a flat capture raises."""
    lo, hi = float(np.min(streak)), float(np.max(streak))
    if not hi > lo:
        raise ValueError(f"the capture is flat (all values {lo}); nothing to reconstruct")
    return (streak - lo) / (hi - lo)


class CaptureLayout:
    """How sinograms are cut from a calibrated sensor line, and the geometry they fit.

    Args:
        calibration: the camera.
        sensor_length: pixels on the capture's sensor line.
        depth: ``cntx_depth`` column for the sub-image centres (default ``sub_img_cnt``).
        shear: refocus shear s, sensor pixels per lenslet step.
        resample_windows: resample each window to N samples (the authors' way) instead of
            using the raw sensor pixels as bins.
        exclusive: a sensor pixel belongs to the lenslet with the nearest centre only
            (the authors let the windows of oblique lenslets overlap their neighbours).

    Attributes:
        geometry: the :class:`LiftGeometry` the sinograms fit.
        measured: (V, B) bool, the bins that record the lenslet's own sub-image; the
            sinograms are zero elsewhere and a reconstruction should leave those bins
            out of its data term (:class:`lift_dl.infer.SupportOperator`).

    Shape:
        ``sinograms``: (T, sensor_length) -> (T, V, n_bins), float32.
    """

    def __init__(self, calibration: CameraCalibration, sensor_length: int, *, depth: int | None = None,
                 shear: float = 0.0, resample_windows: bool = False, exclusive: bool = True):
        calibration.check_sensor(sensor_length)
        self.calibration = calibration
        self.sensor_length = int(sensor_length)
        self.resample_windows = bool(resample_windows)
        self.centers = calibration.lenslet_centers(depth, shear)
        self.shear = float(shear)
        n = calibration.image_size
        widths = calibration.window_widths()
        if self.resample_windows:
            # The authors' even window of 2*half pixels starting at round(centre) - half.
            half = np.floor(0.5 * widths).astype(np.int64)
            half += half % 2
            self._starts = np.floor(self.centers + 1.5).astype(np.int64) - 1 - half
            self._lengths = 2 * half
            step = self._lengths / n                      # sensor pixels per resampled bin
            shifts = (self.centers - self._starts) / step - (n - 1) / 2
            self.geometry = LiftGeometry(
                image_size=n, angles_deg=tuple(calibration.theta_deg), n_bins=n,
                pixel_pitch=1.0, resampling=False, shifts=tuple(shifts), name="capture-resampled")
            pixels = self._starts[:, None] + step[:, None] * np.arange(n)[None, :]
        else:
            n_bins = 2 * int(math.ceil(float(widths.max()) / 2)) + 1
            start = np.floor(self.centers + 0.5)
            self.geometry = LiftGeometry(
                image_size=n, angles_deg=tuple(calibration.theta_deg), n_bins=n_bins,
                pixel_pitch=n / calibration.reg_size, resampling=calibration.resample,
                shifts=tuple(self.centers - start), sensor_centers=tuple(start),
                sensor_length=self.sensor_length, name="capture-raw")
            pixels = start[:, None] + np.arange(n_bins)[None, :] - (n_bins - 1) / 2
        #: sensor pixel (0-based, fractional) at the centre of every bin, (V, B)
        self.bin_pixels = pixels
        distance = np.abs(pixels[None, :, :] - self.centers[:, None, None])   # (lenslet, V, B)
        own = distance[np.arange(self.geometry.n_views), np.arange(self.geometry.n_views)]
        measured = (own <= widths[:, None] / 2) & (pixels >= -0.5) & (pixels <= self.sensor_length - 0.5)
        if exclusive:
            measured &= own <= distance.min(0)
        runs = [(int(np.argmax(m)), int(m.size - np.argmax(m[::-1]))) for m in measured]
        if not all(m.any() and m[a:b].all() for m, (a, b) in zip(measured, runs)):
            raise ValueError(f"calibration {calibration.source}: a lenslet's measured bins are not one run "
                             "(sub-image centres out of order?)")
        # The geometry carries the masks, so one fingerprint covers them and every operator,
        # dataset and model of this camera applies them (A reads the disc, writes measured bins).
        self.geometry = replace(self.geometry, support_disc=True, measured_bins=tuple(runs),
                                calibration_id=calibration.fingerprint(),
                                name=f"capture:{calibration.source} (shear {float(shear):g})")
        #: bins that record this lenslet's sub-image, (V, B) bool: the others are not data
        self.measured = self.geometry.measured_mask()

    def sinograms(self, lines: np.ndarray) -> np.ndarray:
        """Cut (T, L) sensor lines into (T, V, B) sinograms (float32)."""
        lines = np.asarray(lines, dtype=np.float64)
        if lines.ndim != 2 or lines.shape[1] != self.sensor_length:
            raise ValueError(f"sensor lines must be (T, {self.sensor_length}) for this layout, "
                             f"got shape {lines.shape}")
        if self.resample_windows:
            from scipy.signal import resample_poly
            n = self.geometry.image_size
            pad = int(max(0, -self._starts.min(), (self._starts + self._lengths).max() - self.sensor_length))
            padded = np.pad(lines, ((0, 0), (pad, pad)))
            views = [resample_poly(padded[:, s + pad:s + pad + m], n, int(m), axis=1)
                     for s, m in zip(self._starts, self._lengths)]   # one call per lenslet (7)
            sino = np.stack(views, 1)
        else:
            sino = self.geometry.sensor_to_sinogram(lines)
        return (sino * self.measured).astype(np.float32)


@dataclass(frozen=True, eq=False)
class Capture:
    """A streak image and the calibration it is reconstructed with.

    Args:
        streak: (T, L) float64, time rows x sensor pixels (T = 1 for a 2D snapshot).
        calibration: the camera (the file's own ``Calib_Res`` or a separate one).
        path: the file it came from.
        extras: other scalars the file holds (e.g. ``lambda_TV``).
    """

    streak: np.ndarray
    calibration: CameraCalibration
    path: str = ""
    extras: dict = field(default_factory=dict)

    @property
    def n_rows(self) -> int:
        return int(self.streak.shape[0])

    @property
    def transient(self) -> bool:
        return self.n_rows > 1

    def corrected(self, *, distortion: bool | None = None, normalize: bool = True) -> np.ndarray:
        """The streak image after distortion correction and min-max normalisation, (T, L).

        Args:
            distortion: apply ``streak_tform``; default: for transient captures when the
                calibration has one (a single line has no time axis to correct).
            normalize: min-max normalise over the whole (corrected) capture.
        """
        calib = self.calibration
        if distortion is None:
            distortion = self.transient and (calib.streak_tform is not None or calib.streak_tform_note is not None)
        image = self.streak
        if distortion:
            if calib.streak_tform is None:
                why = calib.streak_tform_note or "the calibration has no streak_tform"
                raise ValueError(f"cannot correct the streak distortion of {self.path}: {why}; "
                                 "reconstruct without distortion correction (--no-distortion) instead")
            image = correct_distortion(image, calib.streak_tform)
        return minmax_normalize(image) if normalize else image

    def sinograms(self, rows: slice | None = None, *, distortion: bool | None = None,
                  normalize: bool = True, **layout) -> tuple[np.ndarray, "CaptureLayout"]:
        """Sinograms (T', V, B) of the selected time rows and the :class:`CaptureLayout`
        that cut them (its ``geometry`` and ``measured`` bins go to the reconstruction).

        ``layout`` goes to :class:`CaptureLayout` (depth, shear, resample_windows, exclusive)."""
        image = self.corrected(distortion=distortion, normalize=normalize)
        if rows is not None:
            image = image[rows]
            if image.shape[0] == 0:
                raise ValueError(f"row selection {rows} is empty for a capture of {self.n_rows} rows")
        lay = CaptureLayout(self.calibration, image.shape[1], **layout)
        return lay.sinograms(image), lay


def capture_geometry(calibration, shear: float = 0.0, sensor_length: int = 1344, depth: int | None = None,
                     resample_windows: bool = False, image_size: int | None = None) -> LiftGeometry:
    """The camera of a ``Calib_Res`` file as the capture path builds it (``camera=capture``).

    Args:
        calibration: path of the calibration (or a capture carrying one), or a
            :class:`CameraCalibration`.
        shear: refocus shear chosen for the camera (pixels per lenslet step).
        sensor_length: pixels on the sensor line (1344 for the authors' streak camera).
        depth, resample_windows: see :class:`CaptureLayout`.
        image_size: must be the calibration's N (180 / 182) when given: the grid is set by
            ``Reg_Size``.
    """
    calib = calibration if isinstance(calibration, CameraCalibration) else load_calibration(calibration)
    if image_size is not None and int(image_size) != calib.image_size:
        raise ValueError(f"camera.image_size={image_size} does not fit calibration {calib.source}: its "
                         f"Reg_Size {calib.reg_size} sets N = {calib.image_size}")
    return CaptureLayout(calib, int(sensor_length), depth=depth, shear=float(shear),
                         resample_windows=resample_windows).geometry


#: The authors crop their time-resolved PSF to its centre before Richardson-Lucy.
TD_PSF_MARGIN = 19


def calibration_psf(calibration, transient: bool = True, stage: str = "--deconvolve") -> np.ndarray:
    """The PSF (H, W) of a calibration (a path or :class:`CameraCalibration`): the time-resolved
    one cropped by :data:`TD_PSF_MARGIN` (as the authors) for transient data when it has one,
    else ``PSF``; raises, naming ``stage``, when it has none."""
    calib = load_calibration(calibration) if isinstance(calibration, (str, Path)) else calibration
    if transient and calib.td_psf is not None:
        return calib.td_psf[TD_PSF_MARGIN:-TD_PSF_MARGIN, TD_PSF_MARGIN:-TD_PSF_MARGIN]
    if calib.psf is None:
        raise ValueError(f"calibration {calib.source} has no PSF for {stage}")
    return calib.psf


def layout_for(geometry: LiftGeometry, calibration: CameraCalibration, sensor_length: int) -> CaptureLayout:
    """The :class:`CaptureLayout` of ``calibration`` that builds ``geometry`` (a model's camera),
    its shear recovered from the sub-image centres (raw-pixel windows, ``cntx_depth`` unused);
    raises, naming both, when they differ."""
    if geometry.calibration_id != calibration.fingerprint():
        made = "no calibration: a preset camera" if geometry.calibration_id is None \
            else f"calibration {geometry.calibration_id}"
        raise ValueError(f"the model was made for camera {geometry.name} ({made}), the capture is reconstructed with calibration "
                         f"{calibration.source} ({calibration.fingerprint()}): use the model of this "
                         "camera or the calibration the model was trained for")
    u = np.arange(calibration.n_views) - (calibration.n_views - 1) / 2
    centres = np.asarray(geometry.sensor_centers) + np.asarray(geometry.shifts)
    shear = float(np.round(np.dot(centres - calibration.centers, u) / np.dot(u, u), 6))
    lay = CaptureLayout(calibration, sensor_length, shear=shear)
    if lay.geometry.fingerprint() != geometry.fingerprint():
        raise ValueError(f"calibration {calibration.source} at shear {shear:g} on a {sensor_length}-pixel "
                         f"sensor gives camera {lay.geometry.fingerprint()}, the model's is {geometry.name} "
                         f"({geometry.fingerprint()})")
    return lay


def load_capture(path, calibration=None) -> Capture:
    """Read a capture ``.mat`` (``image_t``) with its calibration.

    Args:
        path: the capture file.
        calibration: a :class:`CameraCalibration` or a path to a ``Calib_Res`` file; default: the
            capture's own ``Calib_Res``.
    """
    path = Path(path)
    data = _load_mat(path)
    if "image_t" not in data:
        if "Calib_Res" in data:
            raise ValueError(f"{path} is a calibration file (Calib_Res, no image_t), not a capture; "
                             "pass it as the calibration")
        raise ValueError(f"{path} holds no streak image image_t (variables: {sorted(data)})")
    streak = np.asarray(data["image_t"])
    if streak.dtype.kind not in "fiu" or streak.ndim != 2 or min(streak.shape) == 0:
        raise ValueError(f"image_t in {path} must be a 2D numeric (time rows x pixels) array, "
                         f"got {streak.dtype} {streak.shape}")
    streak = streak.astype(np.float64)
    bad = ~np.isfinite(streak)
    if bad.any():
        r = int(np.argwhere(bad)[0, 0])
        raise ValueError(f"image_t in {path} has {int(bad.sum())} non-finite values (first in time row {r})")
    if calibration is None:
        if "Calib_Res" not in data:
            raise ValueError(f"{path} carries no Calib_Res of its own: give a calibration file")
        calibration = _calibration_from_struct(data["Calib_Res"].reshape(-1)[0], str(path))
    elif not isinstance(calibration, CameraCalibration):
        calibration = load_calibration(calibration)
    calibration.check_sensor(streak.shape[1])
    extras = {k: float(np.asarray(v).reshape(-1)[0]) for k, v in data.items()
              if isinstance(v, np.ndarray) and v.dtype.kind in "fiu" and v.size == 1}
    return Capture(streak=streak, calibration=calibration, path=str(path), extras=extras)


def estimate_noise(capture: Capture, *, max_level: float = 0.2, rel_lit: float = 0.2) -> dict[str, float]:
    """Photon scale and noise of a capture from its own signal-free and smooth parts.

    Shot noise makes the variance of a pixel grow with its level: in the normalised
    capture y (max 1), ``var(y) = y / P + r**2`` with P photons per unit of y and r the
    read / background noise. Neighbouring time rows see nearly the same light, so half
    the variance of their difference estimates var(y) at their mean level; a line
    fitted through 8 level bins below ``max_level`` (where the signal changes little
    between rows) gives 1/P (slope) and r**2 (intercept). The signal changing between
    rows adds variance, so P is a lower bound (the noise an upper bound).

    Returns:
        ``photons_per_unit`` (P), ``read_noise`` (r in photons, ``sqrt(intercept) * P``),
        ``dark_std`` (std of the darkest 5% of rows, photons), and ``photons_lo`` /
        ``photons_median`` / ``photons_hi``: the mean photons per measured bin of the lit
        rows (energy >= ``rel_lit`` of the brightest), 10th / 50th / 90th percentile, the
        ``noise.photons`` range of :class:`lift_dl.data.NoiseModel`.
    """
    y = capture.corrected(distortion=False)
    if y.shape[0] < 20:
        raise ValueError(f"{capture.path}: {y.shape[0]} time rows are too few to estimate the noise from")
    d, m = np.diff(y, axis=0).ravel(), 0.5 * (y[1:] + y[:-1]).ravel()
    keep = (m > 1e-6) & (m < max_level)
    if keep.sum() < 1000:
        raise ValueError(f"{capture.path}: too few pixels between levels 0 and {max_level} to estimate the noise")
    edges = np.quantile(m[keep], np.linspace(0, 1, 9))
    idx = np.clip(np.searchsorted(edges, m[keep], side="right") - 1, 0, 7)
    level = np.array([m[keep][idx == k].mean() for k in range(8)])
    var = np.array([0.5 * d[keep][idx == k].var() for k in range(8)])
    slope, icpt = np.polyfit(level, var, 1)
    if not slope > 0:
        raise ValueError(f"{capture.path}: the noise does not grow with the signal; no photon scale to estimate")
    P = 1.0 / slope
    energy = y.sum(1)
    dark = y[np.argsort(energy)[:max(1, y.shape[0] // 20)]]
    sino, lay = capture.sinograms(distortion=False)
    lit = energy >= rel_lit * energy.max()
    per_bin = sino[lit].sum((1, 2)) / lay.measured.sum() * P
    lo, med, hi = np.percentile(per_bin, [10, 50, 90])
    return {"photons_per_unit": float(P), "read_noise": float(np.sqrt(max(icpt, 0.0)) * P),
            "dark_std": float(dark.std() * P), "photons_lo": float(lo), "photons_median": float(med),
            "photons_hi": float(hi), "lit_rows": int(lit.sum())}
