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
