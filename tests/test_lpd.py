"""Learned primal-dual model, the dense tiled A, and measurement-only training."""
import json
import math

import numpy as np
import onnx
import pytest
import torch

from lift_dl.export import OnnxModel, export_onnx
from lift_dl.geometry import LiftGeometry
from lift_dl.models import DANN, LPD, model_from_config
from lift_dl.operator import LiftOperator, TiledAdjoint, TiledForward
from lift_dl.train import load_checkpoint, load_model, run
from lift_dl.train.losses import MeasurementOnlyLoss, random_transform
from lift_dl.data.noise import NoiseModel

from hydra import compose, initialize_config_dir

from test_train import CONFIGS, TINY, same_weights, weights

G32 = LiftGeometry.preset("lift7_limited", image_size=32)
SMALL = {"stages": 2, "width": 8, "dual_channels": 2, "fold": 2}
LPD_TINY = ["model=lpd", "model.lpd.stages=2", "model.lpd.width=8", "model.lpd.dual_channels=2",
            "model.lpd.fold=2"]
TINY_LPD = [o for o in TINY if not o.startswith("model.unet")] + LPD_TINY


def make_cfg(run_dir, *overrides):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose("train", overrides=[*TINY_LPD, *overrides, f"run_dir={run_dir}"])


DENSE_OPS = {"Abs", "Add", "Concat", "Constant", "ConstantOfShape", "Conv", "DepthToSpace", "Div", "Equal",
             "Expand", "Gather", "Greater", "Identity", "MatMul", "Mul", "ReduceMean", "Relu", "Reshape",
             "Shape", "Slice", "Tile", "Transpose", "Unsqueeze", "Where", "ReduceSum", "Cast"}


@pytest.mark.parametrize("preset,n,fold", [("lift7_limited", 32, 1), ("lift7_limited", 36, 2),
                                           ("lift7_full", 20, 1), ("lift7_limited", 32, 4)])
def test_tiled_forward_is_exactly_a_and_the_transpose_of_tiled_adjoint(preset, n, fold):
    g = LiftGeometry.preset(preset, image_size=n)
    op = LiftOperator(g)
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(3, n, n, generator=gen, dtype=torch.float64)
    y = torch.randn(3, g.n_views, g.n_bins, generator=gen, dtype=torch.float64)
    fwd = TiledForward(g, dtype=torch.float64, fold=fold)
    xin = x if fold == 1 else torch.nn.functional.pixel_unshuffle(x[:, None], fold)
    ax = fwd(xin)
    torch.testing.assert_close(ax, op.A(x), rtol=1e-12, atol=1e-12)
    aty = TiledAdjoint(g, dtype=torch.float64, fold=fold)(y)
    lhs, rhs = float((ax * y).sum()), float((xin * aty.reshape(xin.shape)).sum())
    assert abs(lhs - rhs) <= 1e-12 * ax.norm() * y.norm()
    assert fwd(xin[0]).shape == (g.n_views, g.n_bins) if fold == 1 else True   # no frames axis


def test_lpd_shapes_homogeneity_inputs_and_gradients():
    torch.manual_seed(0)
    m = LPD(G32, **SMALL)
    x = torch.rand(2, 3, 32, 32)
    y = LiftOperator(G32).A(x)
    out = m(y)
    assert out.shape == (2, 3, 32, 32)
    torch.testing.assert_close(m(3.5 * y), 3.5 * out, rtol=1e-4, atol=1e-5)           # photon level free
    torch.testing.assert_close(m(G32.sinogram_to_sensor(y)), out, rtol=1e-4, atol=1e-5)  # sensor lines
    assert torch.equal(m(torch.zeros(1, 7, G32.n_bins)), torch.zeros(1, 32, 32))
    out.square().mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in m.parameters())
    assert all(float(p.grad.abs().sum()) > 0 for p in m.dual.parameters())   # the dual path is used
    with pytest.raises(ValueError, match="NaN or Inf"):
        m(torch.full((1, 7, G32.n_bins), float("nan")))
    with pytest.raises(ValueError, match="expected a sinogram"):
        m(torch.zeros(1, 7, 5))


def test_lpd_config_round_trip_options_and_geometry_record():
    m = LPD(G32, **SMALL)
    again = model_from_config(json.loads(json.dumps(m.config())))
    assert isinstance(again, LPD) and again.config() == m.config()
    again.load_state_dict(m.state_dict())
    y = torch.rand(2, 7, G32.n_bins)
    torch.testing.assert_close(again(y), m(y))
    with pytest.raises(ValueError, match="trained for geometry"):
        LPD(LiftGeometry.preset("lift7_full", image_size=32), **SMALL).load_state_dict(m.state_dict())
    with pytest.raises(ValueError, match="unknown LPD option"):
        LPD(G32, widht=3)
    with pytest.raises(ValueError, match="stages must be a positive integer"):
        LPD(G32, stages=0)
    with pytest.raises(ValueError, match="not divisible by model.fold=3"):
        LPD(G32, fold=3)
    with pytest.raises(ValueError, match="unknown model"):
        model_from_config({"name": "unet", "geometry": G32.to_dict()})
    assert isinstance(model_from_config(DANN(G32, {"depth": 2, "base_width": 4}).config()), DANN)


def test_lpd_exports_with_dense_ops_only_and_matches_torch(tmp_path):
    torch.manual_seed(0)
    m = LPD(G32, **SMALL)
    with torch.no_grad():                      # weights far from the near-identity start
        for p in m.parameters():
            p.add_(0.05 * torch.randn_like(p))
    m.eval()
    path = tmp_path / "lpd.onnx"
    x = torch.rand(9, 32, 32)
    frames = LiftOperator(G32).A(x)
    record = export_onnx(m, path, verify_frames=frames)
    assert record["max_abs_diff"] <= 1e-4
    graph = onnx.load(str(path)).graph
    ops = {n.op_type for n in graph.node}
    assert ops <= DENSE_OPS, ops - DENSE_OPS
    consts = [n.attribute[0].t.SerializeToString() for n in graph.node if n.op_type == "Constant"]
    assert len(consts) == len(set(consts))            # A's blocks stored once, not once per stage
    om = OnnxModel(str(path))
    more = LiftOperator(G32).A(torch.rand(5, 32, 32)) * 2.0
    with torch.no_grad():
        want = m(more).numpy()
    np.testing.assert_allclose(om(more.numpy()), want, rtol=1e-4, atol=1e-4 * float(np.abs(want).max()))


# ------------------------------------------------------------------ measurement-only loss
def test_random_transform_rotates_and_shifts():
    n = 33
    c = torch.arange(n, dtype=torch.float64) - n // 2
    yy, xx = c[:, None].expand(n, n), c[None, :].expand(n, n)
    disc = ((yy ** 2 + xx ** 2).sqrt() <= 8).double()[None].repeat(4, 1, 1)
    rotated = random_transform(disc, torch.Generator().manual_seed(0), max_shift=0)[0]
    assert float((rotated - disc).abs().mean()) < 0.03          # a centred disc is rotation invariant
    blob = torch.exp(-((yy - 6) ** 2 + (xx - 3) ** 2) / 4)[None].repeat(8, 1, 1)
    moved = random_transform(blob, torch.Generator().manual_seed(3), max_shift=0)[0]
    centroid = torch.stack([(moved * yy).sum((-2, -1)), (moved * xx).sum((-2, -1))], -1) / moved.sum((-2, -1))[:, None]
    torch.testing.assert_close(centroid.norm(dim=-1), torch.full((8,), math.hypot(6, 3), dtype=torch.float64),
                               atol=0.05, rtol=0)              # rotated about the centre: same radius
    assert float(centroid.std(0).norm()) > 1                    # by different angles
    shifted = random_transform(blob, torch.Generator().manual_seed(3), max_shift=4)[0]
    off = torch.stack([(shifted * yy).sum((-2, -1)), (shifted * xx).sum((-2, -1))], -1) / shifted.sum((-2, -1))[:, None]
    assert 0.3 < float((off - centroid).norm(dim=-1).max()) <= 4 * math.sqrt(2) + 0.05
    torch.testing.assert_close(moved.sum((-2, -1)), blob.sum((-2, -1)), rtol=1e-2, atol=0)   # mass kept


def test_measurement_only_terms():
    g = LiftGeometry.preset("lift7_limited", image_size=24)
    op = LiftOperator(g)
    x = torch.rand(3, 24, 24, dtype=torch.float64)
    y = op.A(x)
    loss = MeasurementOnlyLoss(op, NoiseModel(photons=100.0), {"ei_weight": 0.0, "poisson_weight": 1.0})
    total, parts = loss(lambda data: x, y)
    assert parts["mc"] < 1e-20 and set(parts) == {"mc", "poisson"}
    _, worse = loss(lambda data: 1.3 * x, y)
    assert worse["mc"] > 0 and worse["poisson"] > parts["poisson"]        # the NLL is smallest at the truth
    ei = MeasurementOnlyLoss(op, NoiseModel(None), {"max_shift": 2})
    oracle = lambda data: op.A_adjoint(data) * 0 + x if data is y else torch.zeros(3, 24, 24, dtype=torch.float64)  # noqa: E731
    _, p = ei(oracle, y)
    assert p["ei"] > 0.01                  # a model that ignores its input is not equivariant
    with pytest.raises(ValueError, match="unknown measurement-only option"):
        MeasurementOnlyLoss(op, NoiseModel(None), {"eiweight": 1})
    with pytest.raises(ValueError, match="needs a photon level"):
        MeasurementOnlyLoss(op, NoiseModel(None), {"poisson_weight": 1})


# ------------------------------------------------------------------ training
@pytest.fixture(scope="module")
def lpd_run(tmp_path_factory):
    data = tmp_path_factory.mktemp("lpd_data")
    run_dir = tmp_path_factory.mktemp("lpd_run")
    metrics = run(make_cfg(run_dir, f"data.dir={data}"))
    return run_dir, data, metrics


def test_lpd_trains_through_the_loop(lpd_run):
    run_dir, _, metrics = lpd_run
    assert set(metrics) >= {"lpd", "fista", "fbp", "bar_resolution"} and "dann" not in metrics
    assert 0 < metrics["lpd"]["psnr"] < 60 and metrics["lpd"]["ms_per_frame"] > 0
    model = load_model(run_dir / "checkpoints" / "best.ckpt")
    assert isinstance(model, LPD) and model.config()["lpd"]["stages"] == 2


def test_measurement_only_fine_tunes_from_a_checkpoint_and_resumes(lpd_run, tmp_path, crash_after_checkpoints):
    run_dir, data, _ = lpd_run
    start = run_dir / "checkpoints" / "best.ckpt"
    mo = [f"data.dir={data}", "trainer.loss=measurement_only", f"trainer.init_from={start}",
          "eval.baselines=false", "eval.bar_widths=[]"]
    frozen = run(make_cfg(tmp_path / "lr0", *mo, "optim.optimizer.lr=0", "trainer.max_epochs=1"))
    assert same_weights(weights(tmp_path / "lr0" / "checkpoints" / "last.ckpt"), weights(start))
    assert frozen["lpd"]["psnr"] == pytest.approx(load_checkpoint(start)["progress"]["best_psnr"], abs=3)
    full = run(make_cfg(tmp_path / "full", *mo))
    assert math.isfinite(full["lpd"]["psnr"])
    assert not same_weights(weights(tmp_path / "full" / "checkpoints" / "last.ckpt"), weights(start))
    last = load_checkpoint(tmp_path / "full" / "checkpoints" / "last.ckpt")
    best = load_checkpoint(tmp_path / "full" / "checkpoints" / "best.ckpt")
    assert best["progress"]["epoch"] == last["progress"]["epoch"] == 2     # no truth: best is the last epoch
    with crash_after_checkpoints(5):        # dies inside epoch 2, after the step-8 checkpoint
        run(make_cfg(tmp_path / "split", *mo))
    run(make_cfg(tmp_path / "split", *mo, "resume=auto"))     # same transforms and noise draws as unbroken
    assert same_weights(weights(tmp_path / "split" / "checkpoints" / "last.ckpt"),
                        weights(tmp_path / "full" / "checkpoints" / "last.ckpt"))


def test_bad_loss_and_init_from(tmp_path):
    with pytest.raises(ValueError, match="trainer.loss must be one of"):
        run(make_cfg(tmp_path, "trainer.loss=ssim"))
    with pytest.raises(ValueError, match="trainer.init_from must be null or an existing"):
        run(make_cfg(tmp_path, f"trainer.init_from={tmp_path / 'none.ckpt'}"))


# ------------------------------------------------------------------ reports
def test_ablation_and_error_runtime_show_the_lpd(tmp_path):
    from lift_dl.report.ablation import collect
    from lift_dl.report.error_runtime import error_runtime
    from test_report_ablation import fake_job

    cam = {"preset": "lift7_limited", "image_size": 32}
    fake_job(tmp_path / "sweep", "0", cam, 100, {m: {"psnr": 20.0 + k, "ssim": 0.5, "ms_per_frame": 1.0}
                                                 for k, m in enumerate(("lpd", "fista", "fbp"))})
    rows = collect(tmp_path / "sweep")
    assert [(r["method"], r["psnr"], r["status"]) for r in rows] == [("lpd", 20.0, "complete"),
                                                                      ("fista", 21.0, "complete"),
                                                                      ("fbp", 22.0, "complete")]
    m = LPD(G32, **SMALL).eval()
    path = tmp_path / "lpd.onnx"
    x = torch.rand(4, 32, 32)
    y = LiftOperator(G32).A(x)
    export_onnx(m, path, verify_frames=y)
    out = error_runtime(m, y, x, str(path), 0.01, iterations=(2,), chunk=2, repeat=1)
    assert [r["method"] for r in out] == ["fbp", "fista_tv", "lpd_torch", "lpd_onnx"]
    assert abs(out[2]["psnr"] - out[3]["psnr"]) < 1e-3
