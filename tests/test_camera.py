"""The DANN on the calibrated capture camera (issue 12): the camera from its Calib_Res with
its masks in the geometry, light-in-flight scenes, the noise estimate, padding 180 / 182
through the U-net, `lift reconstruct --method onnx|torch` on captures, the calibration
fit check and the captures report. Tests on the shared captures skip without them."""
from __future__ import annotations

import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from lift_dl.cli import main as lift
from lift_dl.data.sources import make_source
from lift_dl.data.transient import FAMILIES
from lift_dl.export import export_onnx
from lift_dl.geometry import LiftGeometry
from lift_dl.io import CaptureLayout, Capture, layout_for, load_calibration, load_capture, read_frames
from lift_dl.io.capture import capture_geometry, estimate_noise
from lift_dl.models import DANN
from lift_dl.operator import LiftOperator, TiledAdjoint
from lift_dl.report.captures import helix_figures, spot_figures, straight_fibre_figures
from lift_dl.train.checkpoints import save_checkpoint
from test_io import SENSOR, calib_struct, save_mat, synth_lines

DATA = Path(os.environ.get("LIFT_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "lift-data"))
DOF, DES = DATA / "LIF" / "DOF_Ver", DATA / "LIF" / "DeSense_Ver"
needs_data = pytest.mark.skipif(not (DOF / "Calib_Res.mat").is_file(),
                                reason=f"the LIFT captures are not at {DATA} (set LIFT_DATA to their folder)")
TINY = {"depth": 1, "base_width": 4, "downscale": 4}     # multiple 8: 180 is padded to 184


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny_model(geometry: LiftGeometry, seed: int = 0) -> DANN:
    """An untrained DANN with non-trivial batch-norm statistics (eval mode)."""
    torch.manual_seed(seed)
    model = DANN(geometry, TINY)
    with torch.no_grad():
        for _ in range(2):
            model(torch.rand(4, geometry.n_views, geometry.n_bins))
    return model.eval()


# ------------------------------------------------------------- geometry
def test_masks_live_in_the_geometry_matched_and_fingerprinted():
    g0 = LiftGeometry.preset("lift7_limited", 32)
    runs = tuple((3 + v, g0.n_bins - 2 - v) for v in range(7))
    g = replace(g0, support_disc=True, measured_bins=runs, calibration_id="abc")
    op = LiftOperator(g)
    assert op.adjointness_error() < 1e-12                      # float64 dot-product test
    x = torch.rand(3, 32, 32, dtype=torch.float64)
    y = op.A(x)
    m, s = torch.from_numpy(g.measured_mask()), torch.from_numpy(g.support_mask())
    assert float(y[:, ~m].abs().max()) == 0.0                 # nothing outside the measured bins
    torch.testing.assert_close(y, LiftOperator(g0).A(x * s) * m)
    assert float(op.A(x * ~s).abs().max()) == 0.0              # nothing read outside the disc
    yt = torch.rand(2, 7, g.n_bins)
    torch.testing.assert_close(TiledAdjoint(g)(yt), op.A_adjoint(yt.double()).float(), atol=1e-5, rtol=1e-5)
    fps = {h.fingerprint() for h in (g0, g, replace(g, support_disc=False), replace(g, calibration_id="abd"),
                                     replace(g, measured_bins=runs[:-1] + ((2, 30),)))}
    assert len(fps) == 5
    assert LiftGeometry.from_json(g.to_json()) == g and LiftGeometry.from_yaml(g.to_yaml()) == g
    with pytest.raises(ValueError, match="measured_bins must hold one"):
        replace(g0, measured_bins=((0, 5),) * 6)
    with pytest.raises(ValueError, match="measured_bins must hold one"):
        replace(g0, measured_bins=((4, 4),) * 7)


def test_capture_geometry_is_the_capture_path_camera(tmp_path):
    path = save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct())
    calib = load_calibration(path)
    lay = CaptureLayout(calib, SENSOR, shear=1.5)
    g = LiftGeometry.from_dict({"calibration": str(path), "shear": 1.5, "sensor_length": SENSOR})
    assert g == lay.geometry and g.fingerprint() == lay.geometry.fingerprint()
    assert g.support_disc and g.calibration_id == calib.fingerprint()
    np.testing.assert_array_equal(g.measured_mask(), lay.measured)
    assert layout_for(g, calib, SENSOR).shear == pytest.approx(1.5)
    other = load_calibration(save_mat(tmp_path / "other.mat", Calib_Res=calib_struct(Reg_Size=np.uint8(29))))
    with pytest.raises(ValueError, match=r"made for camera capture:.*Calib_Res.mat.*calibration .*other.mat"):
        layout_for(g, other, SENSOR)
    with pytest.raises(ValueError, match="image_size=64 does not fit calibration"):
        capture_geometry(path, sensor_length=SENSOR, image_size=64)


@needs_data
def test_ready_camera_configs_build_the_shared_cameras():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf
    conf = Path(__file__).resolve().parents[1] / "configs"
    with initialize_config_dir(str(conf), version_base="1.3"):
        for exp, folder, n, shear in (("capture_dof", DOF, 180, 4.3), ("capture_desense", DES, 182, -1.5)):
            cfg = compose("train", overrides=[f"experiment={exp}", f"camera.calibration={folder / 'Calib_Res.mat'}"])
            g = LiftGeometry.from_dict(OmegaConf.to_container(cfg.camera, resolve=True))
            want = CaptureLayout(load_calibration(folder / "Calib_Res.mat"), 1344, shear=shear).geometry
            assert g.fingerprint() == want.fingerprint() and g.image_size == n
            assert cfg.source.name == "mix" and cfg.data.on_the_fly


# -------------------------------------------------------------- scenes
def test_transient_scenes_are_reproducible_and_inside_the_field():
    src = make_source("transient", 96)
    a, la = src.sample(48, np.random.default_rng(3))
    b, lb = src.sample(48, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (48, 96, 96) and a.min() >= 0 and a.max() <= 1 and set(la) > {0, 1, 3}
    c = np.arange(96) - 47.5
    outside = c[:, None] ** 2 + c[None, :] ** 2 > (0.9 * 48) ** 2             # the field of view
    assert a[:, outside].sum() < 0.05 * a.sum()                            # only Gaussian tails reach out
    only = make_source("transient", 64, weights={"empty": 1.0}).sample(16, np.random.default_rng(0))[0]
    assert only.max() <= 0.2
    with pytest.raises(ValueError, match=r"unknown transient famil"):
        make_source("transient", 64, weights={"comet": 1.0})


def test_transient_render_of_the_few_gaussian_families_equals_every_gaussian_rendered():
    """Spots, blobs and empty frames are rendered from their first Gaussians only; a mistake in that cut
    (a weighted Gaussian left out, a sample put in the wrong group) changes their frames."""
    from lift_dl.data.transient import _gaussians
    src = make_source("transient", 64)
    p = src.draw(60, np.random.default_rng(7))
    got, labels = src.render(p)
    assert {FAMILIES.index(f) for f in ("spots", "blobs", "empty", "curved")} <= set(labels)
    xy, peak = torch.from_numpy(p["points"]).float(), torch.from_numpy(p["peak"]).float()
    full = _gaussians(xy, torch.from_numpy(p["sigma"]).float(),
                      torch.from_numpy(p["weight"]).float() * (xy.norm(dim=-1) <= 0.9 * 32), 64)   # all K
    top = full.flatten(1).amax(1).clamp(min=1e-12)
    want = full / top[:, None, None] * (peak * (top > 1e-9))[:, None, None]
    np.testing.assert_allclose(got, want.clamp(0, 1).numpy(), rtol=0, atol=1e-6)


def test_glow_adds_a_faint_halo_to_the_lit_families_only():
    plain = make_source("transient", 96)
    glow = make_source("transient", 96, glow=0.05, glow_width=(20, 20))
    a, la = plain.sample(64, np.random.default_rng(5))
    b, lb = glow.sample(64, np.random.default_rng(5))
    np.testing.assert_array_equal(la, lb)                                  # the same scenes, halo added
    np.testing.assert_allclose(a.max((1, 2)), b.max((1, 2)), rtol=1e-5)    # each frame keeps its peak
    lit = np.isin(la, [FAMILIES.index(f) for f in ("curved", "straight", "pulse", "spots")])
    np.testing.assert_array_equal(a[~lit], b[~lit])                        # no halo on blobs, empty frames
    far = np.abs(b - a)[lit]
    assert far.max() <= 0.05 * 1.0 + 1e-6 and far.mean() > 1e-4            # faint, but there
    assert b[lit].mean() > a[lit].mean()
    with pytest.raises(ValueError, match="glow must be in"):
        make_source("transient", 64, glow=1.5)
    with pytest.raises(ValueError, match="glow_width"):
        make_source("transient", 64, glow=0.02, glow_width=(30, 10))


def test_a_fibre_has_a_gaussian_cross_section():
    src = make_source("transient", 64)
    sigma, k = 2.0, 401
    x = np.linspace(-20, 20, k)
    params = {"points": np.stack([x, np.full(k, 3.5)], -1)[None], "sigma": np.full((1, k), sigma),
              "weight": np.full((1, k), (x[1] - x[0]) / (sigma * math.sqrt(2 * math.pi))),
              "peak": np.array([0.8]), "labels": np.array([1])}
    img = src.render(params)[0][0]
    y = 31.5 - np.arange(64)                                  # row r sits at Y = (N-1)/2 - r
    want = 0.8 * np.exp(-(y - 3.5) ** 2 / (2 * sigma ** 2))
    np.testing.assert_allclose(img[:, 32], want, atol=2e-3)


def test_training_targets_are_what_the_camera_sees(tmp_path):
    from lift_dl.data import SyntheticPairs
    path = save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct())
    g = capture_geometry(path, sensor_length=SENSOR)
    y, x = SyntheticPairs(g, "mnist_style", {"photons": 50}, length=4).batch(range(4))
    assert float(x[:, ~torch.from_numpy(g.support_mask())].abs().max()) == 0.0
    assert float(y[:, ~torch.from_numpy(g.measured_mask())].abs().max()) == 0.0


def test_noise_estimate_recovers_the_photon_scale(tmp_path):
    calib = load_calibration(save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct()))
    rng = np.random.default_rng(0)
    t, p = np.mgrid[:400, :SENSOR]
    signal = 0.5 * (1 + np.sin(p / 9.0)) * np.exp(-((t - 200) / 150.0) ** 2)
    counts = rng.poisson(600 * signal).astype(float)
    est = estimate_noise(Capture(streak=counts, calibration=calib, path="synthetic"))
    assert est["photons_per_unit"] == pytest.approx(counts.max(), rel=0.15)
    assert est["read_noise"] < 1.0 and est["photons_lo"] < est["photons_median"] < est["photons_hi"]


# ------------------------------------------------------------- model path
def test_dann_pads_a_grid_the_unet_cannot_halve_and_exports(tmp_path):
    path = save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct(Reg_Size=np.uint8(27)))   # N = 28
    g = capture_geometry(path, sensor_length=SENSOR)
    model = tiny_model(g)
    assert g.image_size == 28 and model.padded_size == 32
    record = export_onnx(model, tmp_path / "m.onnx")
    assert record["max_abs_diff"] < 1e-4


def _synthetic_capture(tmp_path):
    path = save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct())
    calib = load_calibration(path)
    lay = CaptureLayout(calib, SENSOR, shear=1.0)
    n = calib.image_size
    r, c = np.mgrid[:n, :n]
    frames = []
    for k in range(12):                                  # a pulse running right to left along a fibre
        col = 24 - 1.5 * k
        frames.append(np.exp(-(r - 15.5) ** 2 / 4.5 - (c - col) ** 2 / 8.0))
    lines = synth_lines(lay, torch.tensor(np.array(frames)))
    save_mat(tmp_path / "LinearFiber.mat", image_t=lines)
    return path, calib, lay


def test_learned_methods_reconstruct_a_capture_at_the_models_camera(tmp_path, capsys):
    path, calib, lay = _synthetic_capture(tmp_path)
    model = tiny_model(lay.geometry)
    export_onnx(model, tmp_path / "m.onnx")
    save_checkpoint(tmp_path / "m.ckpt", {"model_config": model.config(), "model": model.state_dict(), "progress": {}})
    base = ["reconstruct", "--input", str(tmp_path / "LinearFiber.mat"), "--calibration", str(path), "--quiet"]
    sino = load_capture(tmp_path / "LinearFiber.mat", calib).sinograms(shear=1.0)[0]
    with torch.no_grad():
        want = model(torch.from_numpy(sino)).numpy()
    for method, file in (("onnx", "m.onnx"), ("torch", "m.ckpt")):
        out = tmp_path / f"{method}.h5"
        assert lift(base + ["--method", method, "--model", str(tmp_path / file), "--output", str(out)]) == 0
        cube = read_frames(out)
        np.testing.assert_allclose(cube[:], want, atol=1e-4 * float(np.abs(want).max()))
        cube.file.close()
    other = save_mat(tmp_path / "Other.mat", Calib_Res=calib_struct(Reg_Size=np.uint8(29)))
    for extra, msg in (([], "the model was made for camera"), (["--shear", "2"], "fixed by --model")):
        argv = base + ["--method", "onnx", "--model", str(tmp_path / "m.onnx"), "--output", str(tmp_path / "x.h5")]
        if not extra:
            argv[argv.index(str(path))] = str(other)
        with pytest.raises(SystemExit):
            lift(argv + extra)
        assert msg in capsys.readouterr().err


def test_captures_report_on_a_synthetic_straight_fibre(tmp_path):
    _, _, lay = _synthetic_capture(tmp_path)
    export_onnx(tiny_model(lay.geometry), tmp_path / "m.onnx")
    (tmp_path / "out").mkdir()
    assert lift(["report", "captures", "--model", str(tmp_path / "m.onnx"), "--captures", str(tmp_path),
                 "--output", str(tmp_path / "out"), "--threads", "1"]) == 0
    import csv
    rows = list(csv.DictReader(open(tmp_path / "out" / "captures.csv")))
    got = {(r["method"], r["metric"]): float(r["value"]) for r in rows if r["capture"] == "LinearFiber"}
    assert {m for m, _ in got} == {"fista", "fista_rl", "dann", "dann_rl"}
    assert got[("fista", "pulse_monotonicity")] < -0.9 and got[("fista", "data_residual")] < 0.2
    assert got[("fista", "straightness_rms_px")] < 1.5
    assert (tmp_path / "out" / "LinearFiber.png").read_bytes()[:4] == b"\x89PNG"
    assert "| fwhm_px |" in (tmp_path / "out" / "captures.md").read_text()


# ------------------------------------------------------------ figures
def test_figures_on_known_pictures():
    n = 96
    r, c = np.mgrid[:n, :n]
    spots = sum(np.exp(-((r - 48 - dr) ** 2 + (c - 48 - dc) ** 2) / 4.0)
                for dr in (-15, 0, 15) for dc in (-14, 0, 14))
    f = spot_figures(spots)
    assert f["spots"] == 9 and f["grid_spread_px"] <= 1 and f["grid_pitch_mismatch"] < 0.05
    sigma = 3.0
    cube = np.array([np.exp(-(r - 50) ** 2 / (2 * sigma ** 2)) * np.exp(-(c - (70 - 3 * k)) ** 2 / 50.0)
                     + 0.3 * np.exp(-(r - 50) ** 2 / (2 * sigma ** 2)) for k in range(15)])
    f = straight_fibre_figures(cube)
    assert abs(f["angle_deg"]) < 0.5 and f["straightness_rms_px"] < 0.1
    assert abs(f["fwhm_px"] - 2.355 * sigma) <= 1.0 and f["pulse_monotonicity"] < -0.99
    ring = np.exp(-(np.hypot(r - 48, c - 48) - 25) ** 2 / 4.0)
    two = ring * (c < 40) + ring * (c > 56)
    assert helix_figures(ring[None])["largest_piece_share"] > 0.99
    assert helix_figures(two[None])["largest_piece_share"] < 0.6


# --------------------------------------------------------------- bad input
@needs_data
def test_a_calibration_that_does_not_fit_its_capture_is_refused(tmp_path, capsys):
    helix = DOF / "HelicalFiber" / "HelicalFiber.mat"
    base = ["reconstruct", "--input", str(helix), "--rows", "300:302", "--iterations", "5", "--quiet"]
    with pytest.raises(SystemExit) as err:
        lift(base + ["--calibration", str(DES / "Calib_Res.mat"), "--shear", "7.75", "--output", str(tmp_path / "x.h5")])
    assert err.value.code == 2 and "does not fit capture" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()
    assert lift(base + ["--calibration", str(DOF / "Calib_Res.mat"), "--shear", "4.4",
                        "--output", str(tmp_path / "ok.h5")]) == 0


def test_view_gains_scale_whole_views_within_their_range():
    from lift_dl.data import NoiseModel
    clean = torch.rand(64, 7, 40, dtype=torch.float64) + 0.5
    noisy = NoiseModel(photons=1e12, view_gain=0.2).apply(clean, torch.Generator().manual_seed(0))
    gain = noisy / clean
    torch.testing.assert_close(gain, gain[..., :1].expand_as(gain), atol=1e-4, rtol=0)   # one gain per view
    assert 0.8 <= float(gain.min()) and float(gain.max()) <= 1.2 and float(gain[..., 0].std()) > 0.05
    with pytest.raises(ValueError, match="view_gain needs sinograms"):
        NoiseModel(photons=10, view_gain=0.2).apply(torch.ones(2, 50), torch.Generator())
    with pytest.raises(ValueError, match="view_gain=0.2 needs a photon level"):
        NoiseModel(view_gain=0.2)


def test_a_dataset_of_another_calibration_is_refused(tmp_path):
    from lift_dl.data import LiftDataset, generate_splits
    path = save_mat(tmp_path / "Calib_Res.mat", Calib_Res=calib_struct())
    other = save_mat(tmp_path / "Other.mat", Calib_Res=calib_struct(Reg_Size=np.uint8(29)))
    camera = {"calibration": str(path), "shear": 1.0, "sensor_length": SENSOR}
    out = generate_splits({"source": {"name": "transient"}, "camera": camera, "noise": {"photons": 50},
                           "output": str(tmp_path / "data"), "splits": ["test"], "n_test": 6, "workers": 0,
                           "progress": False})
    ds = LiftDataset(out["test"], geometry=LiftGeometry.from_dict(camera))
    assert len(ds) == 6
    ds.close()
    with pytest.raises(ValueError, match=r"capture:.*Calib_Res.mat.*capture:.*Other.mat|capture:.*Other.mat.*capture:.*Calib_Res.mat"):
        LiftDataset(out["test"], geometry=LiftGeometry.from_dict({**camera, "calibration": str(other)}))
