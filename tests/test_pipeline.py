"""The demo's workflow on tiny settings: train -> export -> streamed ONNX cube -> report."""
import csv

import h5py
import numpy as np
import pytest

from lift_dl.pipeline import quick_pipeline

TINY = ("camera.image_size=32", "data.n_train=64", "data.n_val=16", "data.n_test=16", "trainer.max_epochs=1",
        "model.unet.depth=2", "model.unet.base_width=8", "eval.fista_weights=[0.003]", "eval.fista_max_iter=50",
        "trainer.progress=false", "data.gen_workers=0")


@pytest.mark.slow
def test_quick_pipeline_end_to_end(tmp_path):
    out = quick_pipeline(tmp_path, TINY)
    assert out["export"]["max_abs_diff"] <= 1e-4
    with h5py.File(tmp_path / "cube.h5") as f:
        cube = f["cube"][:]
    assert cube.shape == (16, 32, 32) and np.isfinite(cube).all()
    rows = list(csv.DictReader((tmp_path / "report" / "error_runtime.csv").open()))
    methods = [r["method"] for r in rows]
    assert methods == ["fbp"] + ["fista_tv"] * 6 + ["dann_torch", "dann_onnx"]
    assert [r["iterations"] for r in rows[1:7]] == ["5", "10", "20", "50", "100", "200"]
    torch_row, onnx_row = rows[-2], rows[-1]
    assert abs(float(torch_row["psnr"]) - float(onnx_row["psnr"])) < 1e-3   # same model, same frames
    assert (tmp_path / "report" / "error_runtime.png").stat().st_size > 10_000
    # the ONNX cube is the DANN's reconstruction of the test frames
    frames = np.load(tmp_path / "test_frames.npy")
    from lift_dl.export import OnnxModel
    np.testing.assert_allclose(cube, OnnxModel(str(tmp_path / "dann.onnx"))(frames), atol=1e-5)
    again = quick_pipeline(tmp_path, TINY)          # a second run reuses the finished training
    assert again["metrics"] == out["metrics"]
