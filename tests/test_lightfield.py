"""Light field (issue 13): lenslet analysis, refocus, focal stacks, focus measures, depth
from focus, all-in-focus, Eq. 11 calibration, synthetic scenes and the CLI."""
import json

import h5py
import numpy as np
import pytest
import torch

from lift_dl.cli import main as lift
from lift_dl.geometry import LiftGeometry
from lift_dl.io.capture import CameraCalibration
from lift_dl.lightfield import focus as fm
from lift_dl.lightfield.calibration import check_in_range, depth_accuracy, fit_eq11
from lift_dl.lightfield.lenslets import analyse, search_orders
from lift_dl.lightfield.refocus import (check_shear, focal_stack, lenslet_offsets, sheared_geometry,
                                        shift_sinogram, sinogram_planes)
from lift_dl.lightfield.simulate import simulate, write_simulation
from lift_dl.metrics import psnr
from lift_dl.operator import LiftOperator

DOF = "49.4 60.6 77.0 87.1 97.6 113.2 135.0"
SENSE = "135 45 105.2 91.8 58 71.5 116.6"


@pytest.fixture(scope="module")
def g64():
    return LiftGeometry.preset("lift7_depth", 64)


# ------------------------------------------------------------------ lenslets
def test_authors_sets_are_classified_and_search_beats_them(capsys):
    assert lift(["lenslets", "--angles", DOF, "--json"]) == 0
    dof = json.loads(capsys.readouterr().out)
    assert dof["kind"] == "dof" and dof["m1"] > 0.25 and dof["dof_fraction"] > 0.99
    assert lift(["lenslets", "--angles", SENSE, "--search", "--json"]) == 0
    ds = json.loads(capsys.readouterr().out)
    assert ds["kind"] == "depth-sense" and abs(ds["m1"]) < 0.05
    assert abs(ds["best_depth_sense_m1"]) <= abs(ds["m1"]) and abs(ds["best_depth_sense_m1"]) < 1e-3
    assert sorted(ds["best_depth_sense_order"]) == sorted(ds["angles"])
    # the best DOF order is a sorted one (rearrangement inequality), and reaches m1_max
    assert ds["best_dof_order"] in (sorted(ds["angles"]), sorted(ds["angles"])[::-1])
    assert abs(ds["best_dof_m1"]) == pytest.approx(ds["m1_max"])
    assert ds["orders_searched"] == 5040


def test_taylor_fit_is_exact_for_a_quadratic_and_search_is_brute_force():
    u = np.arange(5) - 2.0
    theta = np.rad2deg(np.arctan(0.1 + 0.2 * u + 0.03 * u * u)) + 90    # authors' convention
    res = analyse(theta)
    assert (res["m0"], res["m1"], res["m2"]) == pytest.approx((0.1, 0.2, 0.03), abs=1e-12)
    import itertools
    angles = [100.0, 70.0, 120.0, 85.0]
    best = min(abs(analyse(list(p))["m1"]) for p in itertools.permutations(angles))
    assert abs(search_orders(angles)["best_depth_sense_m1"]) == pytest.approx(best, abs=1e-12)


@pytest.mark.parametrize("angles,msg", [("90 100", "at least 3"), ("0 45 90", "tan"),
                                        ("a b c", "numbers")])
def test_lenslets_bad_input(angles, msg, capsys):
    with pytest.raises(SystemExit) as e:
        lift(["lenslets", "--angles", angles])
    assert e.value.code == 2 and msg in capsys.readouterr().err


# ------------------------------------------------------------------- refocus
def test_integer_shift_of_the_data_is_the_sheared_operator(g64):
    x = torch.from_numpy(simulate("three_planes", g64)["image"]).double()
    y0 = LiftOperator(g64).double().A(x)
    for s in (2.0, -3.0):
        ys = LiftOperator(sheared_geometry(g64, s)).double().A(x)
        back = shift_sinogram(ys, lenslet_offsets(g64, s))
        assert torch.allclose(back, y0, atol=1e-12)


def test_fractional_shift_error_is_bounded(g64):
    """Two-tap interpolation vs the exact sheared footprint: a smooth scene, half-bin shears."""
    sim = simulate("slanted_dots", g64)
    x = torch.from_numpy(sim["image"]).double()
    y0 = LiftOperator(g64).double().A(x)
    for s in (0.5, 1.25):
        ys = LiftOperator(sheared_geometry(g64, s)).double().A(x)
        err = (shift_sinogram(ys, lenslet_offsets(g64, s)) - y0).norm() / y0.norm()
        assert 1e-4 < err < 0.05          # inexact, but small: the bound the README quotes


def test_shift_mode_equals_operator_mode_for_fbp_at_integer_shears(g64):
    frames = simulate("point", g64, depth=1.0)["frames"]
    a = next(focal_stack(sinogram_planes("fbp", g64, [-1.0, 1.0, 2.0]), frames, progress=False))
    b = next(focal_stack(sinogram_planes("fbp", g64, [-1.0, 1.0, 2.0], mode="shift"), frames, progress=False))
    assert np.allclose(a, b, atol=1e-4 * np.abs(a).max())


def test_dof_option_refocus_is_a_pure_shift_as_eq8_predicts():
    g = LiftGeometry.preset("lift7_dof", 64)
    frames = simulate("point", g, depth=0.0)["frames"]
    st = next(focal_stack(sinogram_planes("fista", g, [0.0, 2.0], dof=True), frames, progress=False))[0]
    dx, dy = fm.predicted_shift(g, lenslet_offsets(g, 2.0, dof=True))
    assert (dx, dy) == pytest.approx((0.0, 2.0), abs=1e-9)
    assert fm.phase_correlation(st[1], st[0]) == pytest.approx([dy, -dx], abs=0.1)
    assert fm.ncc(fm.coregister(st[1], [dy, -dx]), st[0]) > 0.99


def test_shear_off_the_bins_names_shear_and_lenslet(g64):
    with pytest.raises(ValueError, match=r"shear 40 moves lenslet 0 .*off its 131 bins"):
        check_shear(g64, 40.0)
    with pytest.raises(ValueError, match="at least 2 planes"):
        sinogram_planes("fista", g64, [1.0])
    with pytest.raises(ValueError, match="shift"):
        sinogram_planes("onnx", g64, [0.0, 1.0], mode="operator", model="x.onnx")


# ------------------------------------------------------------- focus, depth
def test_focus_measures_analytic_values():
    img = np.zeros((1, 2, 15, 15), np.float32)
    img[0, 0, 7, 7] = 1.0                                 # a delta: SML = 4 + 4 * 1 in a 3x3 window
    assert float(fm.focus_measure(img, "sml", 3)[0, 0, 7, 7]) == pytest.approx(8.0)
    assert float(fm.focus_measure(img, "sml", 3)[0, 1].abs().max()) == 0.0
    ramp = np.broadcast_to(np.arange(15, dtype=np.float32), (1, 2, 15, 15))
    assert fm.focus_measure(ramp, "tenengrad", 1)[0, 0, 7, 7] == pytest.approx(64.0)   # Sobel: 8 per px
    assert fm.focus_measure(ramp, "variance", 3)[0, 0, 7, 7] == pytest.approx(2 / 3, rel=1e-5)
    with pytest.raises(ValueError, match="odd"):
        fm.focus_measure(img, "sml", 4)
    with pytest.raises(ValueError, match="1 plane"):
        fm.focus_measure(img[:, :1], "sml", 3)


def test_depth_from_focus_parabola_and_confidence():
    planes = np.array([-3.0, -1.0, 1.0, 3.0, 5.0])
    true = 1.6                                              # curves exactly quadratic in the plane
    f = np.clip(10 - (planes[:, None, None] - true) ** 2, 0, None) * np.ones((1, 8, 8))
    f = np.concatenate([f, np.zeros((5, 8, 8))], 2)         # right half: no texture at all
    depth, conf, idx = fm.depth_from_focus(f, planes)
    assert np.allclose(depth[:, :8], true, atol=1e-6) and np.all(idx[:, :8] == 2)
    assert np.all(np.isnan(depth[:, 8:])) and np.all(conf[:, 8:] == 0) and np.all(conf[:, :8] > 0.3)


def test_graph_cut_removes_an_isolated_wrong_label():
    f = np.zeros((3, 12, 12))
    f[0, :, :6], f[2, :, 6:] = 1.0, 1.0
    f[:, 3, 3] = (0.9, 1.0, 0.0)                             # one noisy pixel prefers label 1
    assert fm.graphcut_labels(f, smoothness=0.5)[3, 3] == 0
    assert fm.depth_from_focus(f)[2][3, 3] == 1
    labels = fm.graphcut_labels(f, smoothness=0.5)
    assert np.all(labels[:, :6] == 0) and np.all(labels[:, 6:] == 2)


def test_phase_correlation_and_translate_round_trip():
    c = np.arange(32) - 15.5
    blob = lambda y, x, w: np.exp(-((c[:, None] - y) ** 2 + (c[None, :] - x) ** 2) / (2 * w * w))  # noqa: E731
    img = np.stack([blob(3, -4, 2.0) + blob(-5, 2, 1.5), blob(0, 5, 1.5) + blob(-4, -6, 2.5)])
    moved = fm.translate(img, [[2.5, -3.0], [0.0, 1.25]])
    assert fm.phase_correlation(moved, img) == pytest.approx(np.array([[2.5, -3.0], [0.0, 1.25]]), abs=0.1)


@pytest.mark.parametrize("method", ["gaussian", pytest.param("bm3d", marks=pytest.mark.slow)])
def test_denoisers_reduce_noise(method):
    rng = np.random.default_rng(0)
    c = np.arange(32) - 15.5
    clean = np.broadcast_to(np.exp(-(c[:, None] ** 2 + c[None, :] ** 2) / 50), (1, 2, 32, 32)).astype(np.float32)
    noisy = clean + 0.1 * rng.standard_normal(clean.shape).astype(np.float32)
    out = fm.denoise(noisy, method)
    assert out.shape == noisy.shape
    assert np.mean((out - clean) ** 2) < 0.5 * np.mean((noisy - clean) ** 2)


# -------------------------------------------------------------- calibration
def test_eq11_fit_round_trip_and_range():
    d = np.array([90.0, 100, 110, 120])
    fit = fit_eq11(d, (d + 8.0) * 13.5 / d)
    assert (fit.D, fit.a) == pytest.approx((13.5, 8.0), rel=1e-10) and fit.rms < 1e-10
    assert fit.depth(fit.spacing(105.0)) == pytest.approx(105.0)
    with pytest.raises(ValueError, match="outside the calibration's fitted range"):
        fit.depth(fit.spacing(200.0))
    assert depth_accuracy(18, 8, 1200) == pytest.approx(2.16)


def test_depth_range_outside_the_calibration_is_refused():
    u = np.arange(7) - 3.0
    centres = 100 + 180 * (u + 3)
    calib = CameraCalibration(angles_deg=np.full(7, 90.0), centers=centres, reg_size=64,
                              depth_centers=centres[:, None] + u[:, None] * np.array([-2.0, 0.0, 3.0]),
                              source="synthetic")
    check_in_range([-2.0, 3.0], calib)
    with pytest.raises(ValueError, match=r"shear\(s\) \[6.0\] lie outside the depth range"):
        check_in_range([0.0, 6.0], calib)


# ------------------------------------------------- synthetic scenes end to end
def _depth_run(tmp_path, scene, *extra, **scene_args):
    g = LiftGeometry.preset("lift7_depth", 64)
    sim = simulate(scene, g, **scene_args)
    src = tmp_path / f"{scene}.h5"
    write_simulation(src, sim)
    out = tmp_path / f"{scene}_depth.h5"
    assert lift(["depth", "--input", str(src), "--method", "fista", "--output", str(out), *extra]) == 0
    return sim, h5py.File(out, "r")


def test_simulate_cli_writes_frames_image_depth(tmp_path):
    out = tmp_path / "sim.h5"
    assert lift(["simulate", "light-field", "--scene", "slanted_dots", "--geometry", "lift7_depth",
                 "--size", "32", "--output", str(out)]) == 0
    with h5py.File(out, "r") as fh:
        g = LiftGeometry.from_json(fh.attrs["geometry"])
        assert fh["frames"].shape == (1, g.n_views, g.n_bins) and fh["image"].shape == (32, 32)
        assert fh["depth"].shape == (32, 32) and fh.attrs["depth_unit"] == "shear"


def test_slanted_dots_depth_follows_the_plane(tmp_path):
    sim, fh = _depth_run(tmp_path, "slanted_dots", "--montage", str(tmp_path / "m.png"))
    n = 64
    grid = np.linspace(-0.3, 0.3, 3) * n
    pts = [(int(round((n - 1) / 2 - y)), int(round((n - 1) / 2 + x))) for y in grid for x in grid]
    est = np.array([fh["depth"][0][p] for p in pts])
    true = np.array([sim["depth"][p] for p in pts])
    assert np.all(np.isfinite(est))
    r2 = 1 - np.sum((est - true) ** 2) / np.sum((true - true.mean()) ** 2)
    assert r2 >= 0.95 and np.sqrt(np.mean((est - true) ** 2)) <= 1.5        # depth step = 1 shear unit
    assert fh["stack"].shape == (1, 7, n, n) and json.loads(fh.attrs["planes"]) == list(range(-3, 4))
    assert (tmp_path / "m.png").stat().st_size > 0 and fh["points"].shape[1] == 5


def test_three_planes_all_in_focus_beats_the_best_slice(tmp_path):
    sim, fh = _depth_run(tmp_path, "three_planes")
    target = torch.from_numpy(sim["image"])
    peak = float(target.max())
    best = max(float(psnr(torch.from_numpy(s), target, peak)) for s in fh["stack"][0])
    aif = float(psnr(torch.from_numpy(fh["all_in_focus"][0]), target, peak))
    assert aif >= best + 1.0


def test_point_is_found_within_one_step(tmp_path):
    sim, fh = _depth_run(tmp_path, "point", "--no-stack", depth=1.7)
    r, c = np.unravel_index(np.argmax(sim["image"]), sim["image"].shape)
    assert abs(fh["depth"][0][r, c] - 1.7) <= 1.0 and "stack" not in fh


def test_textureless_scene_gets_low_confidence_not_a_depth(tmp_path, capsys):
    g = LiftGeometry.preset("lift7_depth", 32)
    src = tmp_path / "flat.h5"
    with h5py.File(src, "w") as fh:
        fh["frames"] = np.zeros((2, g.n_views, g.n_bins), np.float32)
        fh.attrs["geometry"] = g.to_json()
    out = tmp_path / "d.h5"
    assert lift(["depth", "--input", str(src), "--output", str(out), "--fusion", "argmax"]) == 0
    assert "too little texture" in capsys.readouterr().err
    with h5py.File(out, "r") as fh:
        assert np.all(np.isnan(fh["depth"][:])) and np.all(fh["confidence"][:] == 0)


@pytest.mark.parametrize("argv,msg", [
    (["--shears", "1"], "at least 2 planes"),
    (["--shears=-60:60:30"], "off its"),
    (["--output", "x.npy"], ".h5"),
])
def test_depth_cli_errors(tmp_path, capsys, argv, msg):
    g = LiftGeometry.preset("lift7_depth", 32)
    src = tmp_path / "s.h5"
    write_simulation(src, simulate("point", g))
    args = ["depth", "--input", str(src), "--output", str(tmp_path / "d.h5"), *argv]
    assert lift(args) == 2
    assert msg in capsys.readouterr().err and not (tmp_path / "d.h5").exists()


def test_dann_refocuses_through_onnx_by_shifting_the_data(tmp_path):
    """No retraining: the exported model sees the data moved by s * u_i."""
    from lift_dl.export import export_onnx
    from lift_dl.models import DANN
    g = LiftGeometry.preset("lift7_depth", 32)
    model = DANN(g, {"depth": 2, "base_width": 8}).eval()
    export_onnx(model, tmp_path / "m.onnx")
    src = tmp_path / "s.h5"
    sim = simulate("point", g, depth=1.0)
    write_simulation(src, sim)
    out = tmp_path / "d.h5"
    assert lift(["depth", "--input", str(src), "--method", "onnx", "--model", str(tmp_path / "m.onnx"),
                 "--shears", "0,1,2", "--output", str(out)]) == 0
    with h5py.File(out, "r") as fh, torch.no_grad():
        want = model(shift_sinogram(torch.from_numpy(sim["frames"]), lenslet_offsets(g, 1.0)))
        assert np.allclose(fh["stack"][0, 1], want[0].numpy(), atol=1e-4)
        assert fh["depth"].shape == (1, 32, 32)
