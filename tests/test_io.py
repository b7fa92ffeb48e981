"""lift_dl.io: the capture/calibration reader, sensor windows and datacube files."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
import scipy.io as sio
import torch

from lift_dl.geometry import LiftGeometry
from lift_dl.io import (CaptureLayout, CubeWriter, correct_distortion, load_calibration, load_capture,
                        minmax_normalize, read_frames, read_metadata, sidecar_path, write_cube)
from lift_dl.operator import LiftOperator

# A small camera in the authors' file layout: Reg_Size 31 -> N = 32, five lenslets 40 px apart.
ANGLES = np.array([55.0, 70.0, 90.0, 110.0, 125.0])
CENTERS_1B = np.array([20.6, 60.0, 100.3, 139.8, 180.5])
SENSOR = 200


def calib_struct(**override) -> dict:
    s = {"Angle": ANGLES[:, None], "sub_img_cnt": CENTERS_1B[None, :], "Reg_Size": np.uint8(31),
         "RESAMPLE": np.uint8(1), "PSF": np.pad(np.ones((3, 3)), 14), "IMG_INV": np.uint8(0),
         "cntx_depth": CENTERS_1B[:, None] + np.array([[-2.0, 0.0, 2.0]]) * (np.arange(5)[:, None] - 2),
         "pixelSize": 0.0126}
    s.update(override)
    return {k: v for k, v in s.items() if v is not None}


def save_mat(path, **variables):
    sio.savemat(path, variables)
    return path


def synth_lines(layout: CaptureLayout, images: torch.Tensor) -> np.ndarray:
    """Sensor lines (T, L) that a camera with this layout records of ``images``: the
    projections placed at each measured bin's sensor pixel."""
    y = (LiftOperator(layout.geometry).A(images.double()) * torch.from_numpy(layout.measured)).numpy()
    lines = np.zeros((images.shape[0], layout.sensor_length))
    v, b = np.nonzero(layout.measured)
    lines[:, layout.bin_pixels[v, b].astype(int)] = y[:, v, b]
    return lines


def blob_images(t: int, n: int = 32, seed: int = 0) -> torch.Tensor:
    """Frames with one Gaussian spot each, inside the inscribed disc."""
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[:n, :n]
    out = []
    for _ in range(t):
        rho, phi = rng.uniform(0, 0.3 * n), rng.uniform(0, 2 * np.pi)
        r0, c0 = (n - 1) / 2 + rho * np.sin(phi), (n - 1) / 2 + rho * np.cos(phi)
        out.append(np.exp(-((r - r0) ** 2 + (c - c0) ** 2) / (2 * 1.5 ** 2)))
    return torch.tensor(np.array(out))


@pytest.fixture
def calib_file(tmp_path):
    return save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct())


# ------------------------------------------------------------------ reader
def test_calibration_fields_map_into_lift_dl_conventions(calib_file):
    c = load_calibration(calib_file)
    assert c.n_views == 5 and c.reg_size == 31 and c.image_size == 32 and c.resample
    np.testing.assert_allclose(c.theta_deg, ANGLES - 90)
    np.testing.assert_allclose(c.centers, CENTERS_1B - 1)           # 0-based pixels
    np.testing.assert_allclose(c.window_widths(), 31 / np.cos(np.deg2rad(ANGLES - 90)))
    assert c.psf.shape == (31, 31) and c.depth_centers.shape == (5, 3) and c.pixel_size == pytest.approx(0.0126)
    np.testing.assert_allclose(c.lenslet_centers(shear=1.5), c.centers + 1.5 * (np.arange(5) - 2))
    np.testing.assert_allclose(c.lenslet_centers(depth=2), CENTERS_1B - 1 + 2 * (np.arange(5) - 2))
    flat = load_calibration(save_mat(calib_file.parent / "flat.mat", Calib_Res=calib_struct(RESAMPLE=np.uint8(0))))
    assert not flat.resample and np.all(flat.window_widths() == 31)
    assert not CaptureLayout(flat, SENSOR).geometry.resampling


def test_calibration_errors(tmp_path):
    for field in ("Angle", "sub_img_cnt", "Reg_Size"):
        p = save_mat(tmp_path / f"no_{field}.mat", Calib_Res=calib_struct(**{field: None}))
        with pytest.raises(ValueError, match=f"lacks field.*{field}"):
            load_calibration(p)
    p = save_mat(tmp_path / "mismatch.mat", Calib_Res=calib_struct(Angle=ANGLES[:4, None]))
    with pytest.raises(ValueError, match="4 lenslet angles but 5 sub-image centres"):
        load_calibration(p)
    p = save_mat(tmp_path / "nan.mat", Calib_Res=calib_struct(Angle=np.array([[np.nan, 70, 90, 110, 125]]).T))
    with pytest.raises(ValueError, match="Angle .* finite"):
        load_calibration(p)
    p = save_mat(tmp_path / "capture_only.mat", image_t=np.ones((2, SENSOR)))
    with pytest.raises(ValueError, match="no Calib_Res"):
        load_calibration(p)
    (tmp_path / "text.mat").write_text("not a mat file")
    with pytest.raises(ValueError, match="not a readable MATLAB .mat file"):
        load_calibration(tmp_path / "text.mat")
    with pytest.raises(FileNotFoundError):
        load_calibration(tmp_path / "missing.mat")
    c = load_calibration(save_mat(tmp_path / "c.mat", Calib_Res=calib_struct()))
    with pytest.raises(ValueError, match="depth must be an integer column"):
        c.lenslet_centers(depth=3)


def test_capture_reader_and_its_errors(tmp_path, calib_file):
    rng = np.random.default_rng(1)
    p = save_mat(tmp_path / "cap.mat", image_t=rng.random((4, SENSOR)), lambda_TV=0.5)
    cap = load_capture(p, calib_file)
    assert cap.streak.shape == (4, SENSOR) and cap.transient and cap.extras["lambda_TV"] == 0.5
    own = save_mat(tmp_path / "own.mat", image_t=rng.random((1, SENSOR)).astype(np.uint16),
                   Calib_Res=calib_struct())
    assert load_capture(own).calibration.n_views == 5 and not load_capture(own).transient
    with pytest.raises(ValueError, match="carries no Calib_Res of its own"):
        load_capture(p)
    with pytest.raises(ValueError, match="is a calibration file"):
        load_capture(calib_file)
    bad = rng.random((5, SENSOR))
    bad[3, 7] = np.inf
    with pytest.raises(ValueError, match="first in time row 3"):
        load_capture(save_mat(tmp_path / "inf.mat", image_t=bad), calib_file)
    short = save_mat(tmp_path / "short.mat", image_t=rng.random((2, 150)))
    with pytest.raises(ValueError, match="does not fit the capture.*150-pixel"):
        load_capture(short, calib_file)
    with pytest.raises(ValueError, match="row selection .* is empty"):
        cap.sinograms(slice(9, 12))


def test_minmax_normalize():
    x = np.array([[-2.0, 0.0], [2.0, 6.0]])
    np.testing.assert_allclose(minmax_normalize(x), (x + 2) / 8)
    with pytest.raises(ValueError, match="flat"):
        minmax_normalize(np.full((2, 3), 4.0))


# ------------------------------------------------------ distortion correction
def test_distortion_translation_is_matlab_imwarp():
    """Row-vector convention [u v 1] = [x y 1] T: a translation by (dx, dy) moves content
    to higher columns/rows; the corrected image samples the input at (u - dx, v - dy)."""
    rng = np.random.default_rng(2)
    img = rng.random((20, 30))
    T = np.array([[1.0, 0, 0], [0, 1.0, 0], [3.0, 2.0, 1.0]])
    out = correct_distortion(img, T)
    np.testing.assert_allclose(out[2:, 3:], img[:-2, :-3], atol=1e-12)
    assert np.all(out[:2] == 0) and np.all(out[:, :3] == 0)


def test_distortion_projective_against_exact_inverse_map():
    """Bilinear interpolation is exact on a linear image, so the output must equal the
    linear function evaluated at the inverse-mapped points."""
    rows, cols = 40, 60
    y, x = np.mgrid[1:rows + 1, 1:cols + 1].astype(float)
    img = 0.3 * x - 0.7 * y + 5.0
    T = np.array([[1.02, 0.004, 1e-4], [-0.005, 0.99, -1.5e-4], [1.5, -0.8, 1.0]])
    out = correct_distortion(img, T)
    uvw = np.stack([x, y, np.ones_like(x)], -1) @ np.linalg.inv(T)
    xs, ys = uvw[..., 0] / uvw[..., 2], uvw[..., 1] / uvw[..., 2]
    inside = (xs >= 1) & (xs <= cols) & (ys >= 1) & (ys <= rows)
    assert inside.mean() > 0.8
    np.testing.assert_allclose(out[inside], (0.3 * xs - 0.7 * ys + 5.0)[inside], atol=1e-9)
    with pytest.raises(ValueError, match="3x3"):
        correct_distortion(img, np.eye(2))


def test_undecodable_distortion_is_refused_with_the_reason(tmp_path):
    cap = load_capture(save_mat(tmp_path / "c.mat", image_t=np.random.default_rng(6).random((3, SENSOR)),
                                Calib_Res=calib_struct(streak_tform=np.eye(2))))
    assert cap.calibration.streak_tform is None and "not a 3x3 matrix" in cap.calibration.streak_tform_note
    with pytest.raises(ValueError, match="not a 3x3 matrix.*--no-distortion"):
        cap.corrected()
    assert cap.corrected(distortion=False).shape == (3, SENSOR)


def test_single_line_capture_is_not_warped(tmp_path):
    line = np.random.default_rng(3).random((1, SENSOR))
    T = np.array([[1.0, 0, 0], [0, 1.0, 0], [3.0, 2.0, 1.0]])
    cap = load_capture(save_mat(tmp_path / "l.mat", image_t=line, Calib_Res=calib_struct(streak_tform=T)))
    np.testing.assert_allclose(cap.corrected(), minmax_normalize(line))
    two = load_capture(save_mat(tmp_path / "t.mat", image_t=np.vstack([line] * 6),
                                Calib_Res=calib_struct(streak_tform=T)))
    assert not np.allclose(two.corrected(), minmax_normalize(np.vstack([line] * 6)))
    np.testing.assert_allclose(two.corrected(distortion=False), minmax_normalize(np.vstack([line] * 6)))


# ------------------------------------------------------------------ windows
def test_raw_windows_read_sensor_pixels_without_interpolation(calib_file):
    c = load_calibration(calib_file)
    lay = CaptureLayout(c, SENSOR, shear=0.7)
    g = lay.geometry
    assert g.resampling and g.n_bins % 2 == 1 and g.pixel_pitch == pytest.approx(32 / 31)
    assert g.n_bins >= c.window_widths().max()
    lines = np.random.default_rng(4).random((3, SENSOR))
    sino = lay.sinograms(lines)
    v, b = np.nonzero(lay.measured)
    assert np.all(lay.bin_pixels == np.round(lay.bin_pixels))
    np.testing.assert_allclose(sino[:, v, b], lines[:, lay.bin_pixels[v, b].astype(int)], rtol=1e-6)
    assert np.all(sino[:, ~lay.measured] == 0)
    # every bin's t is the resampled distance of its pixel from the (fractional) centre
    dt = g.pixel_pitch * np.cos(np.deg2rad(c.theta_deg))
    np.testing.assert_allclose(g.bin_centers(), dt[:, None] * (lay.bin_pixels - lay.centers[:, None]), atol=1e-9)
    # exclusive windows: no sensor pixel feeds two views; each stays within its own width
    used = lay.bin_pixels[lay.measured]
    assert used.size == np.unique(used).size
    own = np.abs(lay.bin_pixels - lay.centers[:, None])
    assert np.all(own[lay.measured] <= (c.window_widths()[:, None] / 2 * np.ones_like(own))[lay.measured])
    with pytest.raises(ValueError, match=r"must be \(T, 200\)"):
        lay.sinograms(lines[:, :-1])


def test_resampled_windows_follow_the_sensor(calib_file):
    """A line that is linear in the sensor pixel resamples to the same linear function of
    each bin's pixel; the bins' t is the pixel distance from the centre in resampled bins."""
    c = load_calibration(calib_file)
    lay = CaptureLayout(c, SENSOR, resample_windows=True, exclusive=False)
    g = lay.geometry
    assert not g.resampling and g.n_bins == 32 and g.pixel_pitch == 1.0
    p = np.arange(SENSOR, dtype=float)
    sino = lay.sinograms((0.01 * p + 1.0)[None])[0]
    inner = slice(10, -10)                                  # away from the filter's edge effects
    np.testing.assert_allclose(sino[:, inner], (0.01 * lay.bin_pixels + 1.0)[:, inner], rtol=2e-3)
    step = np.diff(lay.bin_pixels, axis=1)[:, :1]
    np.testing.assert_allclose(g.bin_centers(), (lay.bin_pixels - lay.centers[:, None]) / step, atol=1e-9)


def test_layout_round_trip_with_the_operator(calib_file):
    """Lines synthesised by the layout's own geometry come back as its sinograms."""
    c = load_calibration(calib_file)
    lay = CaptureLayout(c, SENSOR, shear=-1.3)
    images = blob_images(3)
    y = LiftOperator(lay.geometry).A(images.double()).numpy() * lay.measured
    np.testing.assert_allclose(lay.sinograms(synth_lines(lay, images)), y, rtol=1e-5, atol=1e-6)


# -------------------------------------------------------------- cube files
@pytest.mark.parametrize("suffix", [".npy", ".h5", ".tif"])
def test_cube_round_trip_with_geometry(tmp_path, suffix):
    g = LiftGeometry.preset("lift7_limited", 16)
    cube = np.random.default_rng(5).random((5, 16, 16)).astype(np.float32)
    path = tmp_path / f"cube{suffix}"
    with CubeWriter(path, cube.shape, g, {"method": "fista", "rows": [3, 8]}) as w:
        w.write(cube[:2])
        w.write(cube[2:])
    frames = read_frames(path)
    np.testing.assert_array_equal(np.asarray(frames[:]), cube)
    meta = read_metadata(path)
    assert meta["geometry"] == g and meta["method"] == "fista" and list(meta["rows"]) == [3, 8]
    assert meta["geometry_fingerprint"] == g.fingerprint()
    if suffix == ".h5":
        import h5py
        frames.file.close()
        with h5py.File(path) as fh:
            assert fh["cube"].shape == (5, 16, 16)
            assert LiftGeometry.from_json(fh["cube"].attrs["geometry"]) == g
    if suffix == ".npy":
        assert json.loads(sidecar_path(path).read_text())["method"] == "fista"
    assert sorted(os.listdir(tmp_path)) == sorted([path.name] + ([sidecar_path(path).name] if suffix == ".npy" else []))
    ref = tmp_path / "ref.txt"
    ref.write_text("x")                                   # the cube gets the usual mode, not a temp file's 0600
    assert path.stat().st_mode & 0o777 == ref.stat().st_mode & 0o777


@pytest.mark.parametrize("suffix", [".npy", ".h5", ".tif"])
def test_interrupted_write_keeps_the_previous_file(tmp_path, suffix):
    path = tmp_path / f"cube{suffix}"
    old = np.ones((2, 8, 8), np.float32)
    write_cube(path, old)
    with pytest.raises(RuntimeError, match="interrupted"):
        with CubeWriter(path, (4, 8, 8)) as w:
            w.write(np.zeros((2, 8, 8)))
            raise RuntimeError("interrupted")
    with pytest.raises(ValueError, match="only 3 of 4 frames"):
        with CubeWriter(path, (4, 8, 8)) as w:
            w.write(np.zeros((3, 8, 8)))
    np.testing.assert_array_equal(np.asarray(read_frames(path)[:]), old)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_cube_writer_errors(tmp_path):
    g = LiftGeometry.preset("lift7_limited", 16)
    with pytest.raises(ValueError, match="unknown suffix"):
        CubeWriter(tmp_path / "c.png", (2, 16, 16))
    with pytest.raises(ValueError, match="do not match the geometry"):
        CubeWriter(tmp_path / "c.npy", (2, 8, 8), g)
    with pytest.raises(ValueError, match="does not exist"):
        CubeWriter(tmp_path / "nope" / "c.npy", (2, 8, 8))
    with CubeWriter(tmp_path / "c.h5", (2, 8, 8)) as w:
        with pytest.raises(ValueError, match=r"frames must be \(t, 8, 8\)"):
            w.write(np.zeros((1, 8, 9)))
        with pytest.raises(ValueError, match="3 frames written to a cube of 2"):
            w.write(np.zeros((3, 8, 8)))
        w.write(np.zeros((2, 8, 8)))


def test_read_frames_h5_keys(tmp_path):
    import h5py
    with h5py.File(tmp_path / "f.h5", "w") as fh:
        fh["sinograms"] = np.ones((3, 7, 9))
        fh["other"] = np.zeros(2)
    d = read_frames(tmp_path / "f.h5")
    assert d.name == "/sinograms" and d.shape == (3, 7, 9)
    d.file.close()
    with pytest.raises(ValueError, match="no dataset 'x'"):
        read_frames(tmp_path / "f.h5", key="x")
    with pytest.raises(ValueError, match="unknown suffix"):
        read_frames(save_mat(tmp_path / "f.mat", a=np.ones(2)))
