import json

import numpy as np
import onnx
import pytest
import torch

from lift_dl.export import OnnxModel, export_onnx
from lift_dl.geometry import LiftGeometry
from lift_dl.models import DANN


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    m = DANN(g, {"depth": 2, "base_width": 8})
    m.train()
    with torch.no_grad():  # non-trivial batch-norm statistics
        for _ in range(3):
            m(torch.rand(8, 7, g.n_bins) * 5)
    return m.eval()


@pytest.mark.parametrize("layout", ["sinogram", "sensor"])
def test_export_parity_and_metadata(model, layout, tmp_path):
    g = model.geometry
    path = tmp_path / "dann.onnx"
    record = export_onnx(model, path, layout=layout, run_id="run42")
    assert record["max_abs_diff"] <= 1e-4
    om = OnnxModel(str(path))
    assert om.geometry == g and om.layout == layout
    assert om.metadata["lift_dl.fingerprint"] == g.fingerprint()
    assert om.metadata["lift_dl.run_id"] == "run42"
    assert json.loads(om.metadata["lift_dl.output_shape"])[1:] == [32, 32]
    tail = (7, g.n_bins) if layout == "sinogram" else (g.sensor_length,)
    frames = torch.rand(13, *tail) * 3   # another batch size than exported with
    with torch.no_grad():
        want = model(frames).numpy()
    np.testing.assert_allclose(om(frames.numpy()), want, atol=1e-4)


def test_failed_verification_keeps_the_old_file(model, tmp_path):
    path = tmp_path / "dann.onnx"
    export_onnx(model, path)
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="failed verification"):
        export_onnx(model, path, atol=-1.0)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["dann.onnx"]


def test_bad_files_and_inputs(model, tmp_path):
    path = tmp_path / "dann.onnx"
    export_onnx(model, path)
    om = OnnxModel(str(path))
    with pytest.raises(ValueError, match=r"expects frames of shape \(T, 7,"):
        om(np.zeros((2, 7, 3), np.float32))
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ValueError, match="truncated.onnx is not a readable ONNX model"):
        OnnxModel(str(truncated))
    with pytest.raises(ValueError, match="does not exist"):
        OnnxModel(str(tmp_path / "nothing.onnx"))
    foreign = tmp_path / "foreign.onnx"
    torch.onnx.export(torch.nn.Linear(3, 2), (torch.zeros(1, 3),), str(foreign), dynamo=False)
    with pytest.raises(ValueError, match="carries no LIFT-DL metadata"):
        OnnxModel(str(foreign))
    # external data whose file is gone
    proto = onnx.load(str(path))
    ext = tmp_path / "ext.onnx"
    onnx.save(proto, str(ext), save_as_external_data=True, location="ext.data", size_threshold=0)
    (tmp_path / "ext.data").unlink()
    with pytest.raises(ValueError, match="external-data file"):
        OnnxModel(str(ext))
    with pytest.raises(ValueError, match="unknown input layout"):
        export_onnx(model, tmp_path / "x.onnx", layout="streak")


@pytest.mark.parametrize("head_kernel", [1, 3])
def test_padded_dann_exports_without_pad_or_pixel_shuffles(tmp_path, head_kernel):
    """A camera grid the U-net cannot halve (a calibrated capture camera's 180 / 182) is padded
    inside the first convolution and cropped inside the head (1 x 1 or 3 x 3): the exported graph
    holds no Pad, no pixel (un)shuffle and no Transpose outside the adjoint, and computes what
    padding, the U-net and cropping compute; its scaled form (the division by the frame's scale
    after the first convolution, the product inside the head) too, and zero for zero data."""
    torch.manual_seed(0)
    g = LiftGeometry.preset("lift7_limited", image_size=36)               # padded to 48
    m = DANN(g, {"depth": 2, "base_width": 8, "downscale": 4, "head_kernel": head_kernel})
    m.train()
    with torch.no_grad():
        for _ in range(3):
            m(torch.rand(8, 7, g.n_bins) * 5)
    m.eval()
    frames = torch.rand(5, 7, g.n_bins) * 3
    with torch.no_grad():
        z, s = m.adjoint(frames)
        lo = (m.padded_size - 36) // 2
        old = (m.unet(torch.nn.functional.pad(z, (lo, m.padded_size - 36 - lo) * 2))[..., lo:lo + 36, lo:lo + 36]
               * s)[:, 0]
        torch.testing.assert_close(m(frames), old, rtol=1e-5, atol=1e-6)     # eager torch keeps the padded copy
        folded = (m.unet.forward_padded(z, lo, m.padded_size - 36 - lo) * s)[:, 0]
        torch.testing.assert_close(folded, old, rtol=1e-5, atol=1e-6)
        b = m.adjoint.back_project(frames).unsqueeze(1)                      # what the export traces: s U(b / s)
        scaled = m.unet.forward_padded(b, lo, m.padded_size - 36 - lo, scale=m.adjoint.scale(b))[:, 0]
        torch.testing.assert_close(scaled, old, rtol=1e-5, atol=1e-6)
        zero = torch.zeros_like(b[:2])
        assert float(m.unet.forward_padded(zero, lo, m.padded_size - 36 - lo, scale=m.adjoint.scale(zero)).abs().max()) == 0
    path = tmp_path / "padded.onnx"
    assert export_onnx(m, path)["max_abs_diff"] <= 1e-4
    nodes = onnx.load(str(path)).graph.node
    ops = {node.op_type for node in nodes}
    assert not ops & {"Pad", "DepthToSpace", "SpaceToDepth"}, sorted(ops)
    assert all(node.name.startswith("/transpose/") for node in nodes if node.op_type == "Transpose")   # A^T's own
    np.testing.assert_allclose(OnnxModel(str(path))(frames.numpy()), old.numpy(), rtol=1e-5, atol=1e-5)
