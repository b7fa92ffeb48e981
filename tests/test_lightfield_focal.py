"""The focal-stack DANN (issue 13, speed): every plane of a frame in one U-net pass. Its
in-graph refocus equals the shift-mode one, it stays positively homogeneous, ONNX equals
torch, the light-field path picks it up by itself, and it refuses other planes, other
calibrations and the one-image-per-frame path."""
import h5py
import numpy as np
import pytest
import torch

from lift_dl.cli import main as lift
from lift_dl.export import OnnxModel, export_onnx
from lift_dl.geometry import LiftGeometry
from lift_dl.infer.reconstructor import make_reconstructor
from lift_dl.lightfield.distil import plane_psnr, render, teacher_planes
from lift_dl.lightfield.refocus import lenslet_offsets, shift_sinogram, sinogram_planes, stack_block
from lift_dl.lightfield.simulate import simulate, write_simulation
from lift_dl.models import DANN, FocalDANN, model_from_config
from lift_dl.models.focal import shift_taps

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SHEARS = np.array([-2.0, -0.5, 1.0, 2.5])
UNET = {"depth": 2, "downscale": 4, "base_width": 4}


def focal(g: LiftGeometry, shears=SHEARS) -> FocalDANN:
    torch.manual_seed(0)
    model = FocalDANN(g, np.stack([lenslet_offsets(g, s) for s in shears]), shears, unet=UNET)
    with torch.no_grad():                     # trained-looking weights: the U-net's output is not ~0
        for p in model.unet.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return model.eval()


@pytest.fixture(scope="module", params=[32, 40], ids=["folded", "padded"])
def setup(request):
    """lift7_depth at N = 32 (no padding: pixel-unshuffled A^T) and 40 (padded to 48)."""
    g = LiftGeometry.preset("lift7_depth", request.param)
    frames = torch.from_numpy(np.concatenate([simulate("slanted_dots", g)["frames"],
                                              simulate("point", g, depth=1.0)["frames"]]).astype(np.float32))
    return g, focal(g), frames


def test_shift_taps_match_the_shift(setup):
    g, model, frames = setup
    offs = model.offsets
    idx, w = shift_taps(offs, g.n_bins)
    assert idx.shape == w.shape == (len(SHEARS), g.n_views, g.n_bins, 2)
    assert idx.min() >= 0 and idx.max() <= g.n_bins + 1 and torch.all((w >= 0) & (w <= 1))
    with torch.no_grad():                     # columns (V * B, M * D): frame m at plane d in column m * D + d
        got = model.refocused(frames).reshape(g.n_views, g.n_bins, len(frames), len(SHEARS)).permute(2, 3, 0, 1)
        assert torch.allclose(got, shift_sinogram(frames[:, None], offs), atol=1e-6)


def test_planes_are_the_unet_on_the_refocused_adjoints(setup):
    """Plane d is the U-net's channel d on A^T of the data shifted to plane d, one scale per frame."""
    g, model, frames = setup
    with torch.no_grad():
        out = model(frames)
        assert out.shape == (len(frames), len(SHEARS), g.image_size, g.image_size)
        b = torch.stack([model.adjoint.back_project(shift_sinogram(frames, o)) for o in model.offsets], 1)
        z, s = model.adjoint.normalise(b.reshape(len(frames), -1, *b.shape[-2:]))
        assert torch.allclose(out, model._net(z) * s, rtol=1e-5, atol=1e-6 * float(out.abs().max()))
        assert torch.allclose(model(3.0 * frames), 3.0 * out, rtol=1e-4, atol=1e-5 * float(out.abs().max()))
        assert float(model(torch.zeros_like(frames)).abs().max()) == 0.0


def test_config_round_trip_and_onnx_parity(setup, tmp_path):
    g, model, frames = setup
    again = model_from_config(model.config())
    again.load_state_dict(model.state_dict())
    with torch.no_grad():
        assert torch.equal(again.eval()(frames), model(frames))
    record = export_onnx(model, tmp_path / "f.onnx", verify_frames=frames)
    assert record["max_abs_diff"] <= 1e-4
    onnx = OnnxModel(str(tmp_path / "f.onnx"))
    assert np.allclose(onnx.shears, SHEARS) and np.allclose(onnx.offsets, model.offsets)
    with torch.no_grad():
        want = model(frames).numpy()
    assert np.allclose(onnx(frames.numpy()), want, atol=1e-4 * np.abs(want).max())


def test_one_by_one_stem_round_trips_and_exports(tmp_path):
    """``stem_kernel=1`` (the cheaper first convolution) is part of the config, and ONNX equals torch."""
    g = LiftGeometry.preset("lift7_depth", 40)
    torch.manual_seed(0)
    model = FocalDANN(g, np.stack([lenslet_offsets(g, s) for s in SHEARS]), SHEARS,
                      unet={**UNET, "stem_kernel": 1}).eval()
    assert model.config()["unet"]["stem_kernel"] == 1 and model.unet.down[0][0].kernel_size == (1, 1)
    again = model_from_config(model.config())
    again.load_state_dict(model.state_dict())
    frames = torch.from_numpy(simulate("slanted_dots", g)["frames"].astype(np.float32))
    with torch.no_grad():
        want = model(frames)
        assert torch.equal(again.eval()(frames), want)
    assert export_onnx(model, tmp_path / "f.onnx", verify_frames=frames)["max_abs_diff"] <= 1e-4 * float(want.abs().max())
    assert FocalDANN(g, model.offsets, SHEARS, unet=UNET).config()["unet"]["stem_kernel"] == 3   # the default


def test_disc_camera_export_equals_the_per_plane_reference(tmp_path):
    """A camera that sees the inscribed disc only, on a grid the U-net pads (60 -> 64), as the
    calibrated capture camera: its export (corner tiles left out of the A^T, tile rows placed by
    one gather, the scale divided after the first convolution and multiplied inside the head) gives
    what the U-net gives on the per-plane refocused adjoints, normalised by one scale per frame,
    and zero for zero data."""
    g = LiftGeometry.preset("lift7_depth", 60, support_disc=True)
    model = focal(g)
    assert model.adjoint.transpose.weight.shape[0] - 1 < 64 and model.padded_size == 64
    frames = torch.from_numpy(np.concatenate([simulate("slanted_dots", g)["frames"],
                                              simulate("point", g, depth=1.0)["frames"]]).astype(np.float32))
    with torch.no_grad():
        b = torch.stack([model.adjoint.back_project(shift_sinogram(frames, o)) for o in model.offsets], 1)
        z, s = model.adjoint.normalise(b)
        want = (model._net(z) * s).numpy()
        assert np.allclose(model(frames).numpy(), want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    export_onnx(model, tmp_path / "f.onnx", verify_frames=frames)
    onnx = OnnxModel(str(tmp_path / "f.onnx"))
    assert np.allclose(onnx(frames.numpy()), want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    assert float(np.abs(onnx(np.zeros((2, g.n_views, g.n_bins), np.float32))).max()) == 0.0


def test_model_input_checks():
    g = LiftGeometry.preset("lift7_depth", 32)
    with pytest.raises(ValueError, match="offsets must be"):
        FocalDANN(g, np.zeros((1, g.n_views)), [0.0])
    with pytest.raises(ValueError, match="offsets must be"):
        FocalDANN(g, np.zeros((3, g.n_views - 1)), [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="one per plane"):
        FocalDANN(g, np.zeros((3, g.n_views)), [0.0, 1.0])
    with pytest.raises(ValueError, match="NaN or Inf"):
        focal(g)(torch.full((1, g.n_views, g.n_bins), float("nan")))


def test_light_field_path_uses_it_and_refuses_other_planes(tmp_path, capsys):
    """`lift depth --method onnx --model focal.onnx` gives the model's planes as its stack; other
    shears and the one-image-per-frame path are refused with the reason."""
    g = LiftGeometry.preset("lift7_depth", 32)
    model = focal(g)
    path = tmp_path / "f.onnx"
    export_onnx(model, path)
    sim = simulate("point", g, depth=1.0)
    src = tmp_path / "s.h5"
    write_simulation(src, sim)
    out = tmp_path / "d.h5"
    shears = ",".join(f"{s:g}" for s in SHEARS)
    assert lift(["depth", "--input", str(src), "--method", "onnx", "--model", str(path), f"--shears={shears}",
                 "--output", str(out)]) == 0
    with h5py.File(out, "r") as fh, torch.no_grad():
        want = model(torch.from_numpy(sim["frames"].astype(np.float32)))[0].numpy()
        assert np.allclose(fh["stack"][0], want, atol=1e-4 * np.abs(want).max())
    planes = sinogram_planes("torch", g, SHEARS, model=model)          # torch backend too
    assert np.allclose(stack_block(planes, sim["frames"])[0], want, atol=1e-4 * np.abs(want).max())
    assert lift(["depth", "--input", str(src), "--method", "onnx", "--model", str(path), "--shears=-2:2:1",
                 "--output", str(tmp_path / "e.h5")]) == 2
    err = capsys.readouterr().err
    assert "focal-stack DANN for its 4 planes" in err and "asks for 5" in err
    with pytest.raises(ValueError, match="gives a focal stack per frame"):
        make_reconstructor("onnx", g, model=str(path))
    with pytest.raises(ValueError, match="refine, psf and skip_dark do not apply"):
        make_reconstructor("onnx", g, model=str(path), focal=True, refine=2)


def test_a_capture_model_refuses_another_calibration(tmp_path):
    """The capture path checks the model's camera against the calibration (layout_for)."""
    from lift_dl.io.capture import capture_geometry, load_calibration
    from lift_dl.lightfield.distil import stack_planes
    from lift_dl.lightfield.refocus import capture_planes
    from pathlib import Path
    import os
    data = Path(os.environ.get("LIFT_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "lift-data"))
    sense, dof = data / "LIF/DeSense_Ver/Calib_Res.mat", data / "LIF/DOF_Ver/Calib_Res.mat"
    if not (sense.is_file() and dof.is_file()):
        pytest.skip(f"the calibrations are not under {data}")
    cal = load_calibration(sense)
    g = capture_geometry(cal, shear=-1.5)
    shears = np.array([-2.0, 0.0, 2.0])
    offsets, s_m = stack_planes(g, cal, 1344, shears)
    assert s_m == -1.5 and np.allclose(offsets, [lenslet_offsets(g, s + 1.5) for s in shears])
    export_onnx(FocalDANN(g, offsets, shears, unet=UNET).eval(), tmp_path / "c.onnx")
    planes = capture_planes("onnx", cal, 1344, shears, model=str(tmp_path / "c.onnx"))
    assert len(planes) == 3
    with pytest.raises(ValueError, match="the model was made for camera"):
        capture_planes("onnx", load_calibration(dof), 1344, shears, model=str(tmp_path / "c.onnx"))
    with pytest.raises(ValueError, match="asks for 3"):
        capture_planes("onnx", cal, 1344, shears + 0.5, model=str(tmp_path / "c.onnx"))


def test_distillation_data(tmp_path):
    """Rendered frames sit at random depths; the targets are the teacher on each plane's shifted data."""
    g = LiftGeometry.preset("lift7_depth", 32)
    y = render(g, {"name": "transient"}, {"photons": 100}, 5, 0, (-2.0, 2.0), 0.0, batch=2)
    assert y.shape == (5, g.n_views, g.n_bins) and torch.isfinite(y).all() and y.abs().sum() > 0
    assert not torch.equal(y, render(g, {"name": "transient"}, {"photons": 100}, 5, 1, (-2.0, 2.0), 0.0))
    teacher = DANN(g, UNET).eval()
    offs = np.stack([lenslet_offsets(g, s) for s in SHEARS])
    got = teacher_planes(teacher, y, offs, batch=2)
    assert got.shape == (5, len(SHEARS), 32, 32) and got.dtype == torch.float16
    with torch.no_grad():
        want = teacher(shift_sinogram(y[:, None], offs))
    assert torch.allclose(got.float(), want, rtol=2e-3, atol=1e-3 * float(want.abs().max()))
    target = torch.full((2, 3, 4, 4), 2.0)
    target[1, 2] = 0                                                # a blank plane is left out
    assert plane_psnr(target + 0.02, target) == pytest.approx(40.0, abs=1e-4)
