"""The DANN inside the acquisition loop: onnx and torch backends of lift reconstruct."""
import numpy as np
import pytest
import torch

from lift_dl.cli import main as lift
from lift_dl.export import export_onnx
from lift_dl.geometry import LiftGeometry
from lift_dl.infer import make_reconstructor
from lift_dl.io import read_frames
from lift_dl.models import DANN
from lift_dl.train.checkpoints import save_checkpoint


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """An untrained DANN with non-trivial batch-norm statistics, exported and checkpointed."""
    torch.manual_seed(1)
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    model = DANN(g, {"depth": 2, "base_width": 8})
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.rand(8, 7, g.n_bins) * 4)
    model.eval()
    root = tmp_path_factory.mktemp("model")
    onnx_path = root / "dann.onnx"
    export_onnx(model, onnx_path)
    ckpt = root / "best.ckpt"
    save_checkpoint(ckpt, {"model_config": model.config(), "model": model.state_dict(), "progress": {}})
    frames = torch.rand(37, 7, g.n_bins) * 3
    np.save(root / "frames.npy", frames.numpy())
    with torch.no_grad():
        want = model(frames).numpy()
    return dict(g=g, onnx=onnx_path, ckpt=ckpt, frames=root / "frames.npy", want=want, root=root)


@pytest.mark.parametrize("method,key", [("onnx", "onnx"), ("torch", "ckpt")])
def test_reconstruct_cli_learned(trained, method, key, tmp_path):
    out = tmp_path / "cube.npy"
    assert lift(["reconstruct", "--model", str(trained[key]), "--input", str(trained["frames"]),
                 "--output", str(out), "--method", method, "--chunk", "8", "--quiet"]) == 0
    cube = np.asarray(read_frames(out))
    assert cube.shape == (37, 32, 32)
    np.testing.assert_allclose(cube, trained["want"], atol=1e-4)


def test_sensor_lines_in_cube_out(trained):
    g = trained["g"]
    rec = make_reconstructor("onnx", g, model=str(trained["onnx"]), chunk=5, progress=False)
    lines = g.sinogram_to_sensor(np.load(trained["frames"]))
    np.testing.assert_allclose(rec(lines), trained["want"], atol=1e-4)


def test_learned_backends_refuse_other_cameras_and_bad_frames(trained, tmp_path):
    other = LiftGeometry.preset("lift7_full", image_size=32)
    with pytest.raises(ValueError, match="was made for geometry lift7_limited"):
        make_reconstructor("onnx", other, model=str(trained["onnx"]))
    geom = tmp_path / "other.yaml"
    geom.write_text(other.to_yaml())
    with pytest.raises(SystemExit):
        lift(["reconstruct", "--model", str(trained["onnx"]), "--input", str(trained["frames"]),
              "--output", str(tmp_path / "c.npy"), "--method", "onnx", "--geometry", str(geom)])
    bad = np.load(trained["frames"])
    bad[21, 3, 5] = np.nan
    rec = make_reconstructor("onnx", None, model=str(trained["onnx"]), chunk=8, progress=False)
    with pytest.raises(ValueError, match="frame 21 contains NaN"):
        rec(bad)
    with pytest.raises(ValueError, match="fit neither"):
        rec(np.zeros((3, 7, 5), np.float32))
    with pytest.raises(SystemExit):   # onnx without --model
        lift(["reconstruct", "--input", str(trained["frames"]), "--output", str(tmp_path / "d.npy"),
              "--method", "onnx"])
    assert not (tmp_path / "c.npy").exists() and not (tmp_path / "d.npy").exists()


def test_reconstruct_names_a_model_of_the_other_kind_and_refuses_stray_options(trained, tmp_path, capsys):
    """A checkpoint given as the ONNX model (and back), a folder as the model or input, options that
    would be ignored (--psf without --deconvolve, --key of a .npy), a folder as the montage, and
    a file without frames: exit 2 with a message naming the fix, nothing written, no traceback."""
    frames, out = str(trained["frames"]), tmp_path / "c.npy"
    (tmp_path / "m.png").mkdir()
    np.save(tmp_path / "psf.npy", np.ones((3, 3)))
    np.save(tmp_path / "none.npy", np.zeros((0, 7, trained["g"].n_bins), np.float32))
    for argv, msg in [
        (["--method", "onnx", "--model", str(trained["ckpt"])], "is a training checkpoint (torch.save), not an "
                                                                "exported ONNX model"),
        (["--method", "torch", "--model", str(trained["onnx"])], "is an exported ONNX model, not a training "
                                                                 "checkpoint"),
        (["--method", "onnx", "--model", str(tmp_path)], "is a folder; give the .onnx file"),
        (["--method", "torch", "--model", str(tmp_path)], "is a folder; give the checkpoint file in it"),
        (["--method", "onnx", "--model", str(trained["onnx"]), "--psf", str(tmp_path / "psf.npy")],
         "--psf is the PSF of --deconvolve"),
        (["--method", "onnx", "--model", str(trained["onnx"]), "--key", "frames"], "--key names a dataset of an .h5"),
        (["--method", "onnx", "--model", str(trained["onnx"]), "--montage", str(tmp_path / "m.png")],
         "--montage " + str(tmp_path / "m.png") + " is a folder"),
        (["--method", "onnx", "--model", str(trained["onnx"]), "--input", str(tmp_path)], "is a folder; give a "
                                                                                          "frames file"),
        (["--method", "onnx", "--model", str(trained["onnx"]), "--input", str(tmp_path / "none.npy")],
         "holds no frames (shape (0, 7,"),
    ]:
        args = ["reconstruct", "--input", frames, "--output", str(out), "--quiet"]
        with pytest.raises(SystemExit) as err:
            lift(args + argv)           # a later --input replaces the first
        text = capsys.readouterr().err
        assert err.value.code == 2 and msg in text and "Traceback" not in text, (argv, text)
        assert not out.exists()
