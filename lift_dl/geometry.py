"""The LIFT camera: lenslet angles, sensor sampling and light-field coordinates.

Conventions (DESIGN.md, used everywhere in LIFT-DL):

* Image ``x[..., r, c]`` of size N x N, row 0 at the top. World coordinates in
  pixel units: ``X = c - (N-1)/2`` (right), ``Y = (N-1)/2 - r`` (up).
* A view's angle theta is measured from the +Y axis, counter-clockwise positive.
  Rays run along ``(-sin theta, cos theta)``; the detector coordinate is
  ``t = X cos theta + Y sin theta``.
* Resampling (Supplementary Eq. 5): with ``resampling=True`` the sinogram bins are
  the physical sensor pixels of each lenslet's sub-image. A sensor pixel of pitch
  ``p`` covers ``p * cos(theta)`` of t (the sign follows cos theta: the sensor line
  is fixed while the projection direction turns). With ``resampling=False`` the
  bins are those of an ideal detector perpendicular to the rays (spacing ``p``).
* Misalignment shift ``delta_i`` (sensor pixels) and refocus shear ``s`` (Eq. 7,
  bin shift ``s * u_i``) move view i's projection by ``delta_i + s*u_i`` bins
  towards higher bin indices: bin b sees ``t = dt_i * (b - (n_bins-1)/2 - delta_i - s*u_i)``.

The authors' calibration angles ``Angle`` (degrees) are mapped into this convention
by ``theta = Angle - 90``: their code rotates the image by ``90 - Angle`` and sums
columns, i.e. an Angle of 90 integrates along the vertical axis (theta = 0 here).
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Sequence

import numpy as np

#: With resampling on, views need ``|cos theta| >= COS_MIN``: below it the
#: sub-image of a lenslet grows past 10x the image width on the sensor and the
#: bin spacing collapses (theta within ~5.7 deg of +-90 deg cannot be recorded).
COS_MIN = 0.1
MIN_IMAGE_SIZE = 8


def unrecordable_angles(lenslet_angles_deg) -> list[float]:
    """The lenslet angles (deg) that resampling cannot record: ``|cos theta| < COS_MIN``."""
    angles = [float(a) for a in lenslet_angles_deg]
    return [a for a, c in zip(angles, np.abs(np.cos(np.deg2rad(angles)))) if c < COS_MIN]

#: The authors' calibrated lenslet angles (their convention, degrees).
AUTHOR_ANGLES = {
    "lift7_dof": (49.4, 60.6, 77.0, 87.1, 97.6, 113.2, 135.0),
    "lift7_depth": (135.0, 45.0, 105.2, 91.8, 58.0, 71.5, 116.6),
}


def disc_support(n: int) -> np.ndarray:
    """The inscribed disc of an N x N grid (bool, N x N): a lenslet's field of view."""
    c = np.arange(n) - (n - 1) / 2
    return c[:, None] ** 2 + c[None, :] ** 2 <= (n / 2) ** 2


def author_angle_to_theta(angle_deg: float) -> float:
    """Map an authors' calibration ``Angle`` (deg) to our theta (deg)."""
    return float(angle_deg) - 90.0


def _as_tuple(values, n: int, name: str, default: float = 0.0) -> tuple[float, ...]:
    if values is None:
        return tuple([default] * n)
    out = tuple(float(v) for v in np.asarray(values, dtype=float).reshape(-1))
    if len(out) != n:
        raise ValueError(f"{name} has {len(out)} entries, expected one per view ({n})")
    return out


@dataclass(frozen=True)
class LiftGeometry:
    """One LIFT camera.

    Args:
        image_size: N, the reconstruction grid is N x N.
        angles_deg: view angle theta of every lenslet, degrees (see module doc).
        n_bins: detector bins per view; default covers the image diagonal for every view.
        pixel_pitch: sensor pixel pitch in image-pixel units.
        resampling: apply the LIFT cos(theta) resampling factor (True) or model an
            ideal perpendicular detector (False).
        lenslet_positions: u_i, light-field (angular) coordinate of each lenslet,
            default the centred lenslet index ``i - (n-1)/2``.
        shifts: per-lenslet misalignment, sensor pixels.
        psf: optional per-lenslet 1D PSF along the sensor (views x taps, odd taps,
            centred); applied as a convolution along the bins after projection.
        shear: refocus shear s (Eq. 7); view i is shifted by ``s * u_i`` bins.
        sensor_centers: sensor pixel (0-based, may be fractional) of each view's
            sub-image centre; default: sub-images side by side.
        sensor_length: pixels on the sensor line; default ``n_views * n_bins``.
        lenslet_angles_deg: each lenslet's angle relative to the sensor line, which
            sets the resampling factor cos(lenslet angle); default ``angles_deg``.
            It differs from the view angle behind a Dove prism or a turned camera.
        support_disc: the camera sees the inscribed disc of the grid only: A reads
            no pixel outside it (a calibrated lenslet's field of view).
        measured_bins: per view, the bins ``[start, stop)`` that are data (a calibrated
            capture's own sub-image); A writes 0 elsewhere. None: all bins.
        calibration_id: fingerprint of the calibration file the camera was built from
            (:meth:`lift_dl.io.CameraCalibration.fingerprint`), or None.
        name: preset name, informational (not part of the fingerprint).
    """

    image_size: int
    angles_deg: tuple[float, ...]
    n_bins: int | None = None
    pixel_pitch: float = 1.0
    resampling: bool = True
    lenslet_positions: tuple[float, ...] | None = None
    shifts: tuple[float, ...] | None = None
    psf: tuple[tuple[float, ...], ...] | None = None
    shear: float = 0.0
    sensor_centers: tuple[float, ...] | None = None
    sensor_length: int | None = None
    lenslet_angles_deg: tuple[float, ...] | None = None
    support_disc: bool = False
    measured_bins: tuple[tuple[int, int], ...] | None = None
    calibration_id: str | None = None
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        try:
            whole = not isinstance(self.image_size, bool) and int(self.image_size) == self.image_size
        except (TypeError, ValueError):
            whole = False
        if not whole:
            raise ValueError(f"image_size must be an integer, got {self.image_size!r}")
        set_("image_size", int(self.image_size))
        if self.image_size < MIN_IMAGE_SIZE:
            raise ValueError(f"image_size must be >= {MIN_IMAGE_SIZE}, got {self.image_size}")
        angles = tuple(float(a) for a in np.asarray(self.angles_deg, dtype=float).reshape(-1))
        if len(angles) == 0:
            raise ValueError("a LIFT camera needs at least one view (angles_deg is empty)")
        if not all(math.isfinite(a) for a in angles):
            raise ValueError(f"angles_deg must be finite, got {angles}")
        set_("angles_deg", angles)
        n = len(angles)
        if not (math.isfinite(self.pixel_pitch) and self.pixel_pitch > 0):
            raise ValueError(f"pixel_pitch must be a positive finite number, got {self.pixel_pitch}")
        set_("pixel_pitch", float(self.pixel_pitch))
        set_("resampling", bool(self.resampling))
        if not math.isfinite(self.shear):
            raise ValueError(f"shear must be finite, got {self.shear}")
        set_("shear", float(self.shear))
        set_("lenslet_positions", _as_tuple(self.lenslet_positions, n, "lenslet_positions")
             if self.lenslet_positions is not None
             else tuple(float(i - (n - 1) / 2) for i in range(n)))
        set_("shifts", _as_tuple(self.shifts, n, "shifts"))
        for name in ("lenslet_positions", "shifts"):
            if not all(math.isfinite(v) for v in getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        set_("lenslet_angles_deg", angles if self.lenslet_angles_deg is None
             else _as_tuple(self.lenslet_angles_deg, n, "lenslet_angles_deg"))
        if not all(math.isfinite(a) for a in self.lenslet_angles_deg):
            raise ValueError(f"lenslet_angles_deg must be finite, got {self.lenslet_angles_deg}")
        if self.resampling:
            bad = unrecordable_angles(self.lenslet_angles_deg)
            if bad:
                raise ValueError(
                    f"view angle(s) {bad} deg have |cos theta| < {COS_MIN}: with resampling on, "
                    "a lenslet turned this close to +-90 deg cannot be recorded on the sensor line "
                    "(its sub-image would exceed 10x the image width); use a Dove prism or camera "
                    "rotation to reach these angles")
        if self.psf is not None:
            psf = np.asarray(self.psf, dtype=float)
            if psf.ndim == 1:
                psf = np.broadcast_to(psf, (n, psf.size))
            if psf.ndim != 2 or psf.shape[0] != n or psf.shape[1] % 2 == 0:
                raise ValueError(f"psf must be (views={n}, odd taps), got shape {psf.shape}")
            if not np.all(np.isfinite(psf)):
                raise ValueError("psf must be finite")
            set_("psf", tuple(tuple(float(v) for v in row) for row in psf))
        if self.n_bins is None:
            diag = math.sqrt(2.0) * self.image_size + 2.0
            set_("n_bins", int(math.ceil(diag / float(np.min(np.abs(self.bin_spacing()))))))
        if int(self.n_bins) != self.n_bins or self.n_bins < 1:
            raise ValueError(f"n_bins must be a positive integer, got {self.n_bins}")
        set_("n_bins", int(self.n_bins))
        if self.sensor_centers is None:
            set_("sensor_centers", tuple(float(v * self.n_bins + (self.n_bins - 1) / 2) for v in range(n)))
        else:
            set_("sensor_centers", _as_tuple(self.sensor_centers, n, "sensor_centers"))
        if self.sensor_length is None:
            end = max(self.sensor_centers) + (self.n_bins - 1) / 2 + 1
            set_("sensor_length", int(math.ceil(end - 1e-9)))
        set_("sensor_length", int(self.sensor_length))
        if self.sensor_length < 1 or not all(math.isfinite(c) for c in self.sensor_centers):
            raise ValueError("sensor_centers must be finite and sensor_length positive")
        set_("support_disc", bool(self.support_disc))
        if self.measured_bins is not None:
            runs = np.asarray(self.measured_bins, dtype=float)
            if runs.shape != (n, 2) or not np.all(runs == np.round(runs)) or np.any(runs[:, 0] < 0) \
                    or np.any(runs[:, 1] > self.n_bins) or np.any(runs[:, 1] <= runs[:, 0]):
                raise ValueError(f"measured_bins must hold one (start, stop) per view ({n}) with "
                                 f"0 <= start < stop <= n_bins={self.n_bins}, got {self.measured_bins}")
            set_("measured_bins", tuple((int(a), int(b)) for a, b in runs))
        if self.calibration_id is not None:
            set_("calibration_id", str(self.calibration_id))

    # ------------------------------------------------------------------ presets
    @classmethod
    def preset(cls, name: str, image_size: int = 128, **kwargs: Any) -> "LiftGeometry":
        """A named camera at any N.

        Names: ``lift7_limited`` (7 views uniform over [-45, 45] deg, the paper's camera),
        ``lift7_full`` (7 views uniform over [0, 180)), ``uniform`` (``n_views``,
        ``angle_range`` in degrees; a range spanning 180 deg is half-open; resampling
        off by default where views come too close to 90 deg, see :meth:`uniform`),
        ``lift7_dof`` and ``lift7_depth`` (the authors' calibrated arrangements,
        mapped by :func:`author_angle_to_theta`), ``nlos`` (``n_views`` = 7 k sampling [0, 180):
        the 7 lenslets at 180 i / n_views deg, turned k times by 180 / k deg, the NLOS camera of
        :func:`lift_dl.nlos.wall.nlos_geometry`). Extra keyword arguments are fields.
        """
        if name == "lift7_limited":
            return cls.uniform(7, (-45.0, 45.0), image_size, name=name, **kwargs)
        if name == "lift7_full":
            return cls.uniform(7, (0.0, 180.0), image_size, name=name, **kwargs)
        if name == "uniform":
            n_views = kwargs.pop("n_views", 7)
            angle_range = kwargs.pop("angle_range", (-45.0, 45.0))
            return cls.uniform(n_views, angle_range, image_size, **kwargs)
        if name in AUTHOR_ANGLES:
            angles = tuple(author_angle_to_theta(a) for a in AUTHOR_ANGLES[name])
            return cls(image_size=image_size, angles_deg=angles, name=name, **kwargs)
        if name == "nlos":     # Supplementary Note 6.2: a 7-lenslet camera turned n_views / 7 times
            n = kwargs.pop("n_views", 14)
            if isinstance(n, bool) or int(n) != n or n < 7 or n % 7:
                raise ValueError(f"views must be a multiple of 7 (one 7-lenslet camera turned k times), got {n}")
            base = cls(image_size=image_size, angles_deg=tuple(180.0 * i / n for i in range(7)), name="nlos7",
                       **kwargs)
            return base.with_rotations(int(n) // 7) if n > 7 else base
        raise ValueError(f"unknown geometry preset {name!r}; known: {sorted(PRESETS)}")

    @classmethod
    def uniform(cls, n_views: int, angle_range: Sequence[float], image_size: int = 128,
                **kwargs: Any) -> "LiftGeometry":
        """``n_views`` angles uniform over ``angle_range`` (deg). A range of 180 deg
        or more is half-open (the end equals the start); otherwise both ends are views.

        ``resampling`` defaults to on where a turned lenslet can record every view
        (|cos theta| >= ``COS_MIN``) and to off otherwise, an ideal detector, as for 64
        views over [0, 180); ``resampling=True`` with such views is refused."""
        if int(n_views) != n_views or n_views < 1:
            raise ValueError(f"n_views must be a positive integer, got {n_views}")
        lo, hi = (float(a) for a in angle_range)
        if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
            raise ValueError(f"angle_range must be finite (lo, hi) with hi >= lo, got {angle_range}")
        half_open = hi - lo >= 180.0 - 1e-9
        if half_open:
            angles = lo + (hi - lo) * np.arange(n_views) / n_views
        elif n_views == 1:
            angles = np.array([(lo + hi) / 2])
        else:
            angles = np.linspace(lo, hi, int(n_views))
        kwargs.setdefault("name", f"uniform{n_views}_{lo:g}_{hi:g}")
        lenslets = kwargs.get("lenslet_angles_deg")
        kwargs.setdefault("resampling", not unrecordable_angles(angles if lenslets is None else lenslets))
        return cls(image_size=image_size, angles_deg=tuple(angles.tolist()), **kwargs)

    # --------------------------------------------------------------- transforms
    def with_dove_prism(self) -> "LiftGeometry":
        """Supplementary Note 2.3: a Dove prism turns the image by 90 deg, so every
        lenslet also records the view turned by 90 deg; the view count doubles.
        Both halves share the lenslets' u_i, shifts and PSF. The turned views are
        recorded through the prism onto their own sensor stretch, so the sensor
        layout is rebuilt side by side."""
        return self._stack([0.0, 90.0], "dove")

    def with_rotations(self, k: int) -> "LiftGeometry":
        """Camera rotation / camera array: k rotations by 180/k deg of this camera
        give k * n views (7 x 3 = 21). Each rotation has its own sensor stretch."""
        if int(k) != k or k < 1:
            raise ValueError(f"k must be a positive integer, got {k}")
        return self._stack([180.0 * i / k for i in range(int(k))], f"rot{k}")

    def _stack(self, offsets: Sequence[float], tag: str) -> "LiftGeometry":
        angles = [a + o for o in offsets for a in self.angles_deg]  # no wrap: t keeps the sensor's direction
        m = len(offsets)
        psf = None if self.psf is None else tuple(self.psf) * m
        # The image (Dove prism) or the camera turns; each lenslet keeps its angle to
        # its own sensor line, so the resampling factor stays that of the lenslet.
        return LiftGeometry(
            image_size=self.image_size, angles_deg=tuple(angles), n_bins=None,
            lenslet_angles_deg=tuple(self.lenslet_angles_deg) * m,
            pixel_pitch=self.pixel_pitch, resampling=self.resampling,
            lenslet_positions=tuple(self.lenslet_positions) * m, shifts=tuple(self.shifts) * m,
            psf=psf, shear=self.shear, name=f"{self.name}+{tag}")

    def with_shear(self, shear: float) -> "LiftGeometry":
        """The same camera refocused by shear s (Eq. 7)."""
        return replace(self, shear=float(shear))

    # -------------------------------------------------------------- properties
    @property
    def n_views(self) -> int:
        return len(self.angles_deg)

    def view_angles(self) -> np.ndarray:
        """Angles theta, radians, shape (views,)."""
        return np.deg2rad(np.asarray(self.angles_deg, dtype=np.float64))

    def bin_spacing(self) -> np.ndarray:
        """Signed t-spacing of consecutive bins per view, shape (views,)."""
        if self.resampling:
            return self.pixel_pitch * np.cos(np.deg2rad(np.asarray(self.lenslet_angles_deg)))
        return np.full(self.n_views, self.pixel_pitch)

    def bin_offsets(self) -> np.ndarray:
        """Shift of every view in bins (misalignment + shear * u), shape (views,)."""
        return np.asarray(self.shifts) + self.shear * np.asarray(self.lenslet_positions)

    def point_bins(self, x, y) -> np.ndarray:
        """Continuous bin index of the image points (x, y) (pixels from the centre, x right,
        y up) in every view, the inverse of :meth:`bin_centers`: (...,) -> (..., views)."""
        th = self.view_angles()
        x, y = (np.asarray(v, dtype=np.float64)[..., None] for v in (x, y))
        return (x * np.cos(th) + y * np.sin(th)) / self.bin_spacing() + (self.n_bins - 1) / 2 + self.bin_offsets()

    def bin_centers(self) -> np.ndarray:
        """t of every bin centre (pixel units), shape (views, bins)."""
        b = np.arange(self.n_bins, dtype=np.float64) - (self.n_bins - 1) / 2
        return self.bin_spacing()[:, None] * (b[None, :] - self.bin_offsets()[:, None])

    def support_mask(self) -> np.ndarray | None:
        """(N, N) bool: the pixels the camera sees (``support_disc``), or None for all."""
        return disc_support(self.image_size) if self.support_disc else None

    def visible(self, images: np.ndarray) -> np.ndarray:
        """The part of images (..., N, N) that the camera sees: zero outside the support
        (a training target cannot hold what no view records)."""
        support = self.support_mask()
        return images if support is None else images * support.astype(images.dtype)

    def measured_mask(self) -> np.ndarray | None:
        """(V, B) bool: the bins that are data (``measured_bins``), or None for all."""
        if self.measured_bins is None:
            return None
        b = np.arange(self.n_bins)[None, :]
        runs = np.asarray(self.measured_bins)
        return (b >= runs[:, :1]) & (b < runs[:, 1:])

    def psf_array(self) -> np.ndarray | None:
        """Per-view 1D PSF, shape (views, taps), or None."""
        return None if self.psf is None else np.asarray(self.psf, dtype=np.float64)

    # ------------------------------------------------------------ sensor layout
    def sensor_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear-interpolation table from the sensor line to the sinogram.

        Returns ``(index, weight)``, each (views, bins, 2): sinogram bin (v, b) reads
        ``sum_k weight[v,b,k] * line[index[v,b,k]]``; pixels off the sensor weigh 0.
        """
        pos = np.asarray(self.sensor_centers)[:, None] + (
            np.arange(self.n_bins) - (self.n_bins - 1) / 2)[None, :]
        lo = np.floor(pos + 1e-9)
        frac = np.clip(pos - lo, 0.0, 1.0)
        idx = np.stack([lo, lo + 1], -1).astype(np.int64)
        w = np.stack([1 - frac, frac], -1)
        valid = (idx >= 0) & (idx < self.sensor_length)
        return np.where(valid, idx, 0), np.where(valid, w, 0.0)

    def sensor_to_sinogram(self, line):
        """Sensor line (..., sensor_length) -> sinogram (..., views, bins). Numpy or torch."""
        return _sensor_gather(self, line)

    def sinogram_to_sensor(self, sino):
        """Transpose of :meth:`sensor_to_sinogram`: (..., views, bins) -> (..., sensor_length).
        For the default side-by-side layout the two are exact inverses."""
        return _sensor_scatter(self, sino)

    # ---------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists, floats, ints): YAML/JSON/Hydra-friendly."""
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = [list(r) if isinstance(r, tuple) else r for r in v]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "LiftGeometry":
        """Inverse of :meth:`to_dict`; also accepts a Hydra/OmegaConf mapping and a
        preset form ``{"preset": name, "image_size": N, ...}``, optionally with
        ``transform: dove`` and/or ``rotations: k`` (applied in that order), or an
        ``arrangement`` naming one of :data:`ARRANGEMENTS` (used by ablation sweeps), or a
        capture form ``{"calibration": Calib_Res path, "shear": s, ...}`` (see
        :func:`lift_dl.io.capture.capture_geometry`)."""
        d = {k: v for k, v in dict(d).items()}
        if "calibration" in d:   # a calibrated capture camera: configs/camera/capture.yaml
            from .io.capture import capture_geometry
            return capture_geometry(**d)
        arrangement = d.pop("arrangement", None)
        if arrangement is not None:
            if arrangement not in ARRANGEMENTS:
                raise ValueError(f"unknown arrangement {arrangement!r}; known: {sorted(ARRANGEMENTS)}")
            d.update(ARRANGEMENTS[arrangement])
        transform, rotations = d.pop("transform", None), d.pop("rotations", None)
        if transform is not None or rotations is not None:
            g = cls.from_dict(d)
            if transform not in (None, "dove"):
                raise ValueError(f"unknown geometry transform {transform!r}; known: 'dove'")
            g = g.with_dove_prism() if transform == "dove" else g
            return g.with_rotations(int(rotations)) if rotations else g
        known = set(cls.__dataclass_fields__)
        if "preset" in d:
            name = d.pop("preset")
            unknown = set(d) - known - {"n_views", "angle_range"}
            if unknown:
                raise ValueError(f"unknown geometry field(s) {sorted(unknown)} for preset {name!r}; "
                                 f"known: {sorted(known)}")
            size = d.pop("image_size", 128)
            d = {k: v for k, v in d.items() if v is not None}
            if "angle_range" in d:
                d["angle_range"] = tuple(d["angle_range"])
            return cls.preset(name, image_size=size, **d)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown geometry field(s) {sorted(unknown)}; known: {sorted(known)}")
        missing = [k for k in ("image_size", "angles_deg") if k not in d]
        if missing:
            raise ValueError(f"a geometry needs the field(s) {missing} (or a 'preset'); got {sorted(d)}")
        for key in ("psf", "measured_bins"):
            if d.get(key) is not None:
                d[key] = tuple(tuple(r) for r in d[key])
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "LiftGeometry":
        try:
            d = json.loads(text)
        except ValueError as err:
            raise ValueError(f"geometry JSON is malformed: {err}") from None
        return cls.from_dict(_mapping(d))

    def to_yaml(self) -> str:
        import yaml
        return yaml.safe_dump(self.to_dict(), sort_keys=True)

    @classmethod
    def from_yaml(cls, text: str) -> "LiftGeometry":
        import yaml
        try:
            d = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise ValueError(f"geometry YAML is malformed: {' '.join(str(err).split())}") from None
        return cls.from_dict(_mapping(d))

    def differences(self, other: "LiftGeometry") -> str:
        """The fields in which ``other`` differs, e.g. ``"image_size 32 vs 64"`` (``"none"``
        when only the name differs)."""
        a, b = self.to_dict(), other.to_dict()
        keys = [k for k in a if k != "name" and a[k] != b[k]]
        primary = [k for k in keys if k not in _DERIVED]   # derived fields follow from these
        diff = [f"{k} {_short(a[k])} vs {_short(b[k])}" for k in (primary or keys)]
        return ", ".join(diff) or "none"

    def fingerprint(self) -> str:
        """Stable 16-hex-digit hash of everything that changes the operator
        (numbers rounded to 1e-9, the name left out)."""
        d = self.to_dict()
        d.pop("name")

        def rnd(v):
            if isinstance(v, float):
                return round(v, 9) + 0.0
            if isinstance(v, list):
                return [rnd(x) for x in v]
            return v

        text = json.dumps({k: rnd(v) for k, v in d.items()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


#: Angular arrangements an ablation sweeps over (with ``preset: uniform``, ``n_views``
#: lenslets): the limited view of the paper's camera, the full range, and the two
#: remedies of Supplementary Note 2.3 applied to the limited camera.
ARRANGEMENTS = {
    "limited": {"angle_range": (-45.0, 45.0)},
    "full": {"angle_range": (0.0, 180.0), "resampling": False},  # ideal detector: one LIFT camera
                                                                  # cannot record views near 90 deg
    "dove": {"angle_range": (-45.0, 45.0), "transform": "dove"},
    "rot3": {"angle_range": (-45.0, 45.0), "rotations": 3},
}

PRESETS = ("lift7_limited", "lift7_full", "uniform", *AUTHOR_ANGLES, "nlos")


#: Fields that follow from the others when left unset (named only when nothing else differs).
_DERIVED = ("n_bins", "sensor_centers", "sensor_length", "lenslet_angles_deg")


def _mapping(d) -> dict:
    if not isinstance(d, dict):
        raise ValueError(f"a geometry file must hold a mapping of fields, got {type(d).__name__}")
    return d


def _short(v) -> str:
    """A field value for a message: rounded numbers, long lists cut."""
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        items = [_short(x) for x in v[:8]]
        return "[" + ", ".join(items) + (", ...]" if len(v) > 8 else "]")
    return repr(v) if isinstance(v, str) else str(v)


def _sensor_gather(g: LiftGeometry, line):
    import torch
    if line.shape[-1] != g.sensor_length:
        raise ValueError(f"sensor line has {line.shape[-1]} pixels, geometry expects {g.sensor_length}")
    if isinstance(line, np.ndarray):
        return _sensor_gather(g, torch.from_numpy(line)).numpy()
    idx, w = g.sensor_table()
    it = torch.as_tensor(idx, device=line.device)
    wt = torch.as_tensor(w, dtype=line.dtype, device=line.device)
    return (line[..., it] * wt).sum(-1)


def _sensor_scatter(g: LiftGeometry, sino):
    import torch
    if tuple(sino.shape[-2:]) != (g.n_views, g.n_bins):
        raise ValueError(f"sinogram ends in {tuple(sino.shape[-2:])}, geometry expects "
                         f"(views={g.n_views}, bins={g.n_bins})")
    if isinstance(sino, np.ndarray):
        return _sensor_scatter(g, torch.from_numpy(sino)).numpy()
    idx, w = g.sensor_table()
    lead = sino.shape[:-2]
    wt = torch.as_tensor(w, dtype=sino.dtype, device=sino.device)
    it = torch.as_tensor(idx.reshape(-1), device=sino.device)
    vals = (sino[..., None] * wt).reshape(*lead, -1)
    return sino.new_zeros(*lead, g.sensor_length).index_add(-1, it, vals)
