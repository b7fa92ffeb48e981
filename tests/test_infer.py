"""lift_dl.infer: the Reconstructor interface, its backends, autofocus and `lift reconstruct`."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from lift_dl.cli import main as lift_main
from lift_dl.geometry import LiftGeometry
from lift_dl.infer import (BACKENDS, FistaReconstructor, Reconstructor, SupportOperator, disc_support,
                           focus_shear, make_reconstructor, register_backend)
from lift_dl.io import CaptureLayout, load_calibration, read_frames, read_metadata
from lift_dl.operator import LiftOperator
from lift_dl.report.montage import pick_frames, save_montage
from test_io import SENSOR, blob_images, calib_struct, save_mat, synth_lines

N = 32


@pytest.fixture(scope="module")
def geom():
    return LiftGeometry.preset("lift7_limited", N)


@pytest.fixture(scope="module")
def scene(geom):
    x = blob_images(6, N)
    return x.float(), LiftOperator(geom).A(x).float()


def rel_err(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


def test_fista_backend_recovers_spots_and_chunks_do_not_matter(geom, scene):
    x, y = scene
    one = make_reconstructor("fista", geom, chunk=100, iterations=100, progress=False)(y)
    assert one.shape == (6, N, N) and one.dtype == np.float32
    assert rel_err(one, x) < 0.35
    assert rel_err(one, x) < 0.5 * rel_err(make_reconstructor("fbp", geom, progress=False)(y).clip(0), x)
    chunked = make_reconstructor("fista", geom, chunk=4, iterations=100, progress=False)(y)
    np.testing.assert_allclose(chunked, one, atol=1e-5 * float(np.abs(one).max()))


def test_sensor_lines_give_the_same_cube(geom, scene):
    _, y = scene
    lines = geom.sinogram_to_sensor(y)
    rec = make_reconstructor("fbp", geom, progress=False)
    np.testing.assert_allclose(rec(lines), rec(y), atol=1e-5)
    assert rec.frame_kind(lines.shape) == "lines" and rec.frame_kind(y.shape) == "sinograms"


def test_stream_bounds_the_chunk_and_counts(geom, scene):
    _, y = scene
    seen = []

    class Spy(FistaReconstructor):
        def solve(self, block):
            seen.append(block.shape[0])
            return super().solve(block)

    blocks = []
    stats = Spy(geom, chunk=4, iterations=5, tol=0, progress=False).stream(y.numpy(), blocks.append)
    assert seen == [4, 2] and [b.shape[0] for b in blocks] == [4, 2]
    assert stats.frames == 6 and stats.iterations == [5] * 6 and stats.seconds > 0
    assert "6 frames" in stats.summary()


def test_input_checks_name_the_problem(geom, scene):
    _, y = scene
    rec = make_reconstructor("fbp", geom, chunk=2, progress=False)
    with pytest.raises(ValueError, match="fit neither"):
        rec(y[:, :, :-1])
    with pytest.raises(ValueError, match="fit neither"):
        rec(y[0])
    bad = y.clone()
    bad[5, 1, 3] = float("nan")
    with pytest.raises(ValueError, match="frame 5 contains NaN or Inf"):
        rec(bad)
    with pytest.raises(ValueError, match="real numbers"):
        rec(np.ones((2, geom.n_views, geom.n_bins), dtype=bool))
    with pytest.raises(ValueError, match="unknown reconstruction method 'nope'"):
        make_reconstructor("nope", geom)
    for kwargs, msg in [({"chunk": 0}, "chunk"), ({"support": "square"}, "support"),
                        ({"psf": np.ones((N + 1, 3))}, "psf"), ({"psf": -np.ones((3, 3))}, "psf"),
                        ({"rl_iterations": -1}, "rl_iterations"), ({"dtype": torch.int32}, "dtype")]:
        with pytest.raises(ValueError, match=msg):
            make_reconstructor("fbp", geom, **kwargs)
    for kwargs, msg in [({"reg": "l2"}, "reg"), ({"iterations": 0}, "iterations"), ({"weight": -1.0}, "weight")]:
        with pytest.raises(ValueError, match=msg):
            make_reconstructor("fista", geom, **kwargs)
    with pytest.raises(TypeError, match="LiftGeometry"):
        make_reconstructor("fbp", "lift7_limited")


def test_new_backends_plug_in_by_name(geom, scene):
    _, y = scene

    @register_backend("adjoint-test")
    class Adjoint(Reconstructor):
        def solve(self, block):
            return self.op.A_adjoint(block)

    try:
        out = make_reconstructor("adjoint-test", geom, progress=False)(y)
        np.testing.assert_allclose(out, LiftOperator(geom).A_adjoint(y).numpy(), rtol=1e-5, atol=1e-6)
        with pytest.raises(ValueError, match="already registered"):
            register_backend("adjoint-test")(type("Other", (Reconstructor,), {}))
    finally:
        BACKENDS.pop("adjoint-test")


def test_support_operator_is_matched_and_masks(geom):
    rng = np.random.default_rng(0)
    measured = rng.random((geom.n_views, geom.n_bins)) > 0.3
    op = SupportOperator(geom, disc_support(N), measured)
    x = torch.randn(3, N, N, dtype=torch.float64)
    y = torch.randn(3, geom.n_views, geom.n_bins, dtype=torch.float64)
    lhs, rhs = (op.A(x) * y).sum(), (x * op.A_adjoint(y)).sum()
    assert abs(float(lhs - rhs)) < 1e-10 * float(op.A(x).norm() * y.norm())
    assert torch.all(op.A(x)[:, ~torch.from_numpy(measured)] == 0)
    assert torch.all(op.A_adjoint(y)[:, ~torch.from_numpy(disc_support(N))] == 0)
    torch.testing.assert_close(op.A_adjoint_dense(y), op.A_adjoint(y))
    assert disc_support(N).sum() == pytest.approx(np.pi * (N / 2) ** 2, rel=0.05)
    with pytest.raises(ValueError, match="measured mask"):
        SupportOperator(geom, None, measured[:, 1:])


def test_deconvolution_with_a_delta_psf_only_clips(geom, scene):
    _, y = scene
    plain = make_reconstructor("fbp", geom, progress=False)(y)
    delta = np.zeros((5, 5))
    delta[2, 2] = 1.0
    deconv = make_reconstructor("fbp", geom, psf=delta, progress=False)(y)
    np.testing.assert_allclose(deconv, plain.clip(0), atol=1e-5 * float(plain.max()))


def test_focus_finds_the_shear_of_a_synthetic_capture(tmp_path):
    """Lines recorded at shear 3 (a scene off the calibrated depth): the views agree best
    when the reconstruction uses that shear again."""
    calib = load_calibration(save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct()))
    lines = synth_lines(CaptureLayout(calib, SENSOR, shear=3.0), blob_images(4, N, seed=3))
    best, table = focus_shear(lines, calib, rows=4, iterations=40)
    assert abs(best - 3.0) < 0.75, table
    assert table[2.0] < table[-2.0] and table[4.0] < table[8.0]


# ---------------------------------------------------------------------- CLI
def test_cli_reconstructs_a_frame_file(tmp_path, geom, scene):
    _, y = scene
    np.save(tmp_path / "frames.npy", y.numpy())
    (tmp_path / "geom.json").write_text(geom.to_json())
    rc = lift_main(["reconstruct", "--geometry", str(tmp_path / "geom.json"), "--input", str(tmp_path / "frames.npy"),
                    "--output", str(tmp_path / "cube.npy"), "--method", "fbp", "--rows", "1:5", "--quiet",
                    "--montage", str(tmp_path / "m.png")])
    assert rc == 0
    cube = np.load(tmp_path / "cube.npy")
    rec = make_reconstructor("fbp", geom, progress=False)
    np.testing.assert_allclose(cube, rec(y[1:5]), atol=1e-6)
    meta = read_metadata(tmp_path / "cube.npy")
    assert meta["geometry"] == geom and meta["rows"] == [1, 5] and meta["method"] == "fbp"
    assert (tmp_path / "m.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "geom.yaml").write_text(geom.to_yaml())
    lines = geom.sinogram_to_sensor(y).numpy()
    import h5py
    with h5py.File(tmp_path / "lines.h5", "w") as fh:
        fh["lines"] = lines
    assert lift_main(["reconstruct", "--geometry", str(tmp_path / "geom.yaml"), "--input", str(tmp_path / "lines.h5"),
                      "--output", str(tmp_path / "cube.h5"), "--method", "fista", "--iterations", "20",
                      "--reg", "tv", "--quiet"]) == 0
    with h5py.File(tmp_path / "cube.h5") as fh:
        assert fh["cube"].shape == (6, N, N) and LiftGeometry.from_json(fh["cube"].attrs["geometry"]) == geom
        assert fh["cube"].attrs["reg"] == "tv" and fh["cube"].attrs["iterations"] == 20


def test_cli_reconstructs_a_capture(tmp_path):
    calib = load_calibration(save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct()))
    lines = synth_lines(CaptureLayout(calib, SENSOR), blob_images(5, N, seed=4))
    save_mat(tmp_path / "cap.mat", image_t=lines)
    out = tmp_path / "cube.h5"
    rc = lift_main(["reconstruct", "--input", str(tmp_path / "cap.mat"), "--calibration", str(tmp_path / "Calib_Res.mat"),
                    "--output", str(out), "--quiet", "--deconvolve", "--rows", "1:4", "--chunk", "2", "--shear", "0"])
    assert rc == 0
    cube = read_frames(out)
    assert cube.shape == (3, N, N) and np.all(np.asarray(cube[:]) >= 0)
    cube.file.close()
    meta = read_metadata(out)
    assert meta["geometry"].image_size == N and meta["iterations"] == 30 and meta["support"] == "disc"
    assert meta["deconvolve"] and meta["shear"] == 0.0


@pytest.mark.parametrize("argv, msg", [
    (["--rows", "7:9"], "--rows 7:9 reaches past the 5 rows available"),
    (["--rows", "3:3"], "selects no rows"),
    (["--rows", "x"], "--rows must look like"),
    (["--shear", "far"], "--shear must be a number or 'auto'"),
    (["--no-calibration"], None),
])
def test_cli_errors_exit_2_with_a_message(tmp_path, capsys, argv, msg):
    lines = np.zeros((5, SENSOR))
    lines[:, 50:60] = 1.0
    save_mat(tmp_path / "cap.mat", image_t=lines)
    save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct())
    base = ["reconstruct", "--input", str(tmp_path / "cap.mat"), "--output", str(tmp_path / "c.npy")]
    if argv == ["--no-calibration"]:
        argv, msg = [], "carries no Calib_Res of its own"
    else:
        base += ["--calibration", str(tmp_path / "Calib_Res.mat")]
    with pytest.raises(SystemExit) as err:
        lift_main(base + argv)
    assert err.value.code == 2 and msg in capsys.readouterr().err
    assert not (tmp_path / "c.npy").exists()


def test_cli_frame_file_needs_a_geometry_and_no_capture_options(tmp_path, capsys, geom):
    np.save(tmp_path / "f.npy", np.zeros((2, geom.n_views, geom.n_bins)))
    (tmp_path / "g.json").write_text(geom.to_json())
    base = ["reconstruct", "--input", str(tmp_path / "f.npy"), "--output", str(tmp_path / "c.npy")]
    for extra, msg in [([], "give its camera with --geometry"),
                       (["--geometry", str(tmp_path / "g.json"), "--shear", "2"], "--shear applies to capture"),
                       (["--geometry", str(tmp_path / "g.json"), "--no-distortion"], "capture .mat files only"),
                       (["--geometry", str(tmp_path / "g.json"), "--threads", "0"], "--threads must be >= 1")]:
        with pytest.raises(SystemExit):
            lift_main(base + extra)
        assert msg in capsys.readouterr().err


# ------------------------------------------------------------------ montage
def test_montage_picks_lit_frames_and_writes_png(tmp_path):
    cube = np.zeros((20, 16, 16), np.float32)
    cube[5:15, 8, 3:13] = 1.0
    assert set(pick_frames(np.abs(cube).sum((1, 2)), n=4)) <= set(range(5, 15))
    path = save_montage(cube, tmp_path / "m.png", n=4, title="t", row_offset=100)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and sorted(p.name for p in tmp_path.iterdir()) == ["m.png"]
    with pytest.raises(ValueError, match=".png"):
        save_montage(cube, tmp_path / "m.jpg")
    with pytest.raises(ValueError, match="frame indices"):
        save_montage(cube, tmp_path / "m.png", frames=[25])
    bad = cube.copy()
    bad[3, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        save_montage(bad, tmp_path / "m.png")
