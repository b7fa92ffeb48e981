"""Issue 12, second round: the held-out score without blank frames swamping it, the
camera's departures from its model in the noise (offset, view shift, sensor blur), the
measurement-consistency term of the supervised loss."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lift_dl.data.noise import NoiseModel
from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator
from lift_dl.train.evaluation import score, split_groups
from lift_dl.train.losses import SupervisedLoss

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_blank_frames_are_scored_apart_not_averaged_in_db():
    target = torch.zeros(4, 16, 16, dtype=torch.float64)
    target[:2, 4:12, 4:12] = 0.5
    pred = target.clone()
    pred[:2] += 0.1                        # MSE 0.01 on the lit frames: PSNR 20 dB exactly
    pred[2] = 1e-10                        # a blank frame left nearly dark: 200 dB on its own
    pred[3, 0, 0] = 0.16                   # a blank frame with one invented pixel
    out = score(pred, target)
    assert out["psnr"] == pytest.approx(20.0, abs=1e-9)       # the mean of dB without blank frames
    assert out["blank_frames"] == 2
    groups = ["a", "b", "a", "b"]
    by = score(pred, target, groups=groups)["by_group"]
    assert by["a"]["frames"] == 2 and by["a"]["psnr"] == pytest.approx(20.0) and by["b"]["frames"] == 2
    assert math.isnan(score(pred[2:], target[2:])["psnr"])      # nothing lit: no PSNR, not inf
    with pytest.raises(ValueError, match="groups name 3 frames"):
        score(pred, target, groups=groups[:3])


def test_split_groups_name_transient_families_and_mixed_sources():
    names = ("transient:curved", "transient:empty", "mnist_style:0", "mnist_style:1", "fashion_style:bag")
    assert split_groups(torch.tensor([0, 1, 3, 2, 4, -1]), names) == [
        "transient:curved", "transient:empty", "mnist_style", "mnist_style", "fashion_style", "unknown"]


def test_view_shift_moves_each_view_by_a_sub_bin_amount_and_keeps_its_light():
    clean = torch.zeros(64, 3, 41, dtype=torch.float64)
    clean[..., 20] = 1.0
    noisy = NoiseModel(photons=1e9, view_shift=0.8).apply(clean, torch.Generator().manual_seed(0))
    bins = torch.arange(41, dtype=torch.float64)
    centre = (noisy * bins).sum(-1) / noisy.sum(-1)
    assert torch.allclose(noisy.sum(-1), torch.ones(64, 3, dtype=torch.float64), atol=1e-3)        # light kept
    moved = centre - 20
    assert moved.abs().max() <= 0.8 + 1e-3 and moved.abs().max() > 0.6        # within [-0.8, 0.8], spread
    assert moved.std() > 0.3 and (moved[:, 0] - moved[:, 1]).abs().max() > 0.1  # each view its own
    # a pure shift (no blur) of a delta splits it linearly between two bins
    assert bool(((noisy > 1e-3).sum(-1) <= 2).all())


def test_sensor_blur_widens_views_up_to_its_sigma():
    clean = torch.zeros(200, 2, 41, dtype=torch.float64)
    clean[..., 20] = 1.0
    noisy = NoiseModel(photons=1e9, sensor_blur=1.2).apply(clean, torch.Generator().manual_seed(1))
    bins = torch.arange(41, dtype=torch.float64)
    var = (noisy * (bins - 20) ** 2).sum(-1) / noisy.sum(-1)
    assert var.max() <= 1.2 ** 2 + 0.05 and var.max() > 1.0 and var.min() < 0.1
    assert torch.allclose(noisy.sum(-1), torch.ones(200, 2, dtype=torch.float64), atol=1e-3)


def test_offset_adds_undarkened_background_photons_per_frame():
    clean = torch.full((4000, 2, 300), 1.0, dtype=torch.float64)
    photons = 100.0
    noisy = NoiseModel(photons=photons, offset=10.0).apply(clean, torch.Generator().manual_seed(2))
    level = noisy.mean((1, 2)) * photons - photons        # the offset of each frame, photons per bin
    assert level.min() > -2.5 and level.max() < 12.5 and abs(float(level.mean()) - 5.0) < 0.2
    assert float(((level - level.mean()) / 10).pow(2).mean()) == pytest.approx(1 / 12 + 105 / 600 / 100, rel=0.1)
    # a blank frame gets offset photons too: its data are noise and offset, no image
    blank = NoiseModel(photons=photons, offset=10.0).apply(torch.zeros(3, 2, 30), torch.Generator().manual_seed(3))
    assert bool((blank.mean((1, 2)) > 0).all())


def test_new_noise_options_validate_and_round_trip():
    m = NoiseModel(photons=(5, 150), read_noise=1.5, view_gain=0.25, offset=8, view_shift=0.75, sensor_blur=0.7)
    assert NoiseModel.from_dict(m.to_dict()).to_dict() == m.to_dict()
    assert NoiseModel(photons=10).to_dict() == {"photons": 10.0, "read_noise": 0.0, "background": 0.0}
    with pytest.raises(ValueError, match="offset=1.0 needs a photon level"):
        NoiseModel(offset=1.0)
    with pytest.raises(ValueError, match="view_shift must be <= 2"):
        NoiseModel(photons=10, view_shift=3)
    with pytest.raises(ValueError, match="view_shift needs sinograms"):
        NoiseModel(photons=10, view_shift=0.5).apply(torch.ones(2, 50), torch.Generator())
    with pytest.raises(ValueError, match="unknown noise option"):
        NoiseModel.from_dict({"photons": 10, "shift": 1})


def test_options_off_leave_the_random_stream_unchanged():
    clean = torch.rand(3, 4, 20, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    a = NoiseModel(photons=50, view_gain=0.2).apply(clean, torch.Generator().manual_seed(5))
    b = NoiseModel(photons=50, view_gain=0.2, offset=0.0, view_shift=0.0).apply(clean, torch.Generator().manual_seed(5))
    assert torch.equal(a, b)


def test_supervised_mc_term_is_the_error_the_camera_sees():
    g = LiftGeometry.preset("lift7_limited", image_size=24)
    op = LiftOperator(g)
    x = torch.rand(2, 24, 24, dtype=torch.float64)
    pred = x + 0.1 * torch.randn(2, 24, 24, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    plain = float(SupervisedLoss(op)(pred, x))
    assert plain == pytest.approx(float(torch.nn.functional.mse_loss(pred, x)))
    loss = SupervisedLoss(op, mc_weight=2.0)
    scale = 1.0 / float(op.A(torch.ones(24, 24, dtype=torch.float64)).mean())
    want = plain + 2.0 * float((op.A(pred - x) * scale).pow(2).mean())
    assert float(loss(pred, x)) == pytest.approx(want, rel=1e-10)
    # a uniform error of 0.1: the term is of the order of 0.1^2 (both terms on the image's scale;
    # the mean square of the chord lengths exceeds the square of their mean)
    dc = loss(x + 0.1, x) - SupervisedLoss(op)(x + 0.1, x)
    assert 2 * 0.01 <= float(dc) < 2.5 * 2 * 0.01
    pred.requires_grad_(True)
    loss(pred, x).backward()
    assert torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="trainer.mc_weight must be"):
        SupervisedLoss(op, mc_weight=-1)


def test_deconvolve_pairs_measure_the_blurred_scene_and_keep_it_sharp():
    from lift_dl.data import SyntheticPairs
    from lift_dl.recon.deconv import blur
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    psf = np.outer(np.hanning(7), np.hanning(5)) + 1e-3
    sharp = SyntheticPairs(g, "transient", None, length=4, seed=3)
    blurred = SyntheticPairs(g, "transient", None, length=4, seed=3, psf=psf)
    y0, x0 = sharp.batch(range(4))
    y1, x1 = blurred.batch(range(4))
    assert torch.equal(x0, x1)                                          # the targets stay sharp
    want = LiftOperator(g).A(blur(x1, psf.astype(np.float32)))
    assert torch.allclose(y1, want, atol=1e-6) and not torch.allclose(y0, y1, atol=1e-3)


def test_deconvolve_needs_a_calibrated_camera_and_is_part_of_a_files_provenance(tmp_path):
    from lift_dl.data import generate_splits, read_info
    from lift_dl.data.generate import camera_psf
    with pytest.raises(ValueError, match="deconvolve needs a capture camera with a calibration"):
        camera_psf({"preset": "lift7_limited", "image_size": 32})
    cfg = {"source": {"name": "transient"}, "camera": {"preset": "lift7_limited", "image_size": 32},
           "noise": None, "n_val": 2, "splits": ["val"], "output": str(tmp_path / "d"), "workers": 0,
           "progress": False}
    generate_splits(cfg)
    assert "deconvolve" not in read_info(tmp_path / "d" / "val.h5")    # files without it read as before
    from omegaconf import OmegaConf
    from lift_dl.train.data import check_provenance
    run_cfg = OmegaConf.create({"noise": {"photons": None}, "seed": 0, "source": {"name": "transient"},
                                "data": {"deconvolve": True}})
    with pytest.raises(ValueError, match="deconvolve=False"):
        check_provenance(tmp_path / "d" / "val.h5", read_info(tmp_path / "d" / "val.h5"), run_cfg)


def test_refine_pulls_a_learned_output_towards_its_data():
    from lift_dl.infer.reconstructor import Reconstructor
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    op = LiftOperator(g)
    truth = torch.zeros(3, 32, 32)
    truth[:, 10:20, 12:16] = 1.0
    y = op.A(truth)

    class Blurry(Reconstructor):        # a backend whose output is too smooth and too dim
        def solve(self, y):
            return torch.full((y.shape[0], 32, 32), float(truth.mean()))

    def residual(cube):
        return float((op.A(torch.from_numpy(cube)) - y).norm() / y.norm())

    plain = residual(Blurry(g, progress=False)(y.numpy()))
    refined = [residual(Blurry(g, progress=False, refine=k)(y.numpy())) for k in (3, 20)]
    assert refined[0] < 0.8 * plain and refined[1] < refined[0]
    with pytest.raises(ValueError, match="refine must be a nonnegative integer"):
        Blurry(g, refine=-1)
    with pytest.raises(ValueError, match="refine_weight must be finite"):
        Blurry(g, refine=2, refine_weight=float("nan"))


def test_report_and_reconstruct_refine_the_dann_towards_its_data(tmp_path, capsys):
    import csv
    from lift_dl.cli import main as lift
    from lift_dl.export import export_onnx
    from test_camera import _synthetic_capture, tiny_model
    calib, _, lay = _synthetic_capture(tmp_path)
    export_onnx(tiny_model(lay.geometry), tmp_path / "m.onnx")
    assert lift(["report", "captures", "--model", str(tmp_path / "m.onnx"), "--captures", str(tmp_path),
                 "--output", str(tmp_path / "out"), "--threads", "1", "--refine", "5"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "out" / "captures.csv")))
    got = {(r["method"], r["metric"]): float(r["value"]) for r in rows if r["capture"] == "LinearFiber"}
    assert {m for m, _ in got} == {"fista", "fista_rl", "dann", "dann_rl", "dann_dc", "dann_dc_rl"}
    assert got[("dann_dc", "data_residual")] < 0.9 * got[("dann", "data_residual")]   # an untrained DANN
    assert "DANN + DC" in (tmp_path / "out" / "captures.md").read_text()
    base = ["reconstruct", "--input", str(tmp_path / "LinearFiber.mat"), "--calibration", str(calib),
            "--output", str(tmp_path / "c.h5"), "--quiet", "--refine", "2"]
    with pytest.raises(SystemExit):
        lift(base)                                     # fista
    assert "--refine applies to the learned methods" in capsys.readouterr().err
    assert lift(base + ["--method", "onnx", "--model", str(tmp_path / "m.onnx")]) == 0


def test_deconvolved_training_uses_the_psf_the_captures_are_deconvolved_with():
    from test_camera import DOF, needs_data
    if not (DOF / "Calib_Res.mat").is_file():
        pytest.skip(needs_data.kwargs["reason"])
    from lift_dl.data.generate import camera_psf
    from lift_dl.infer.flow import capture_psf
    from lift_dl.io import load_capture
    cap = load_capture(DOF / "LinearFiber" / "LinearFiber.mat", DOF / "Calib_Res.mat")
    np.testing.assert_array_equal(camera_psf({"calibration": str(DOF / "Calib_Res.mat"), "shear": 4.3}),
                                  capture_psf(cap))
