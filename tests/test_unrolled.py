"""Unrolled model: DANN initialiser + data-consistent gradient stages; warm start from a DANN."""
import json
import math

import numpy as np
import onnx
import pytest
import torch

from lift_dl.export import OnnxModel, export_onnx
from lift_dl.geometry import LiftGeometry
from lift_dl.models import DANN, Unrolled, model_from_config
from lift_dl.models.unrolled import TV_EPS, TV_STAGE_INIT, TVStage
from lift_dl.operator import LiftOperator
from lift_dl.recon import smooth_tv_gradient, weighted_prox_tv
from lift_dl.train import load_checkpoint, load_model, run
from lift_dl.train.checkpoints import CheckpointError

from test_lpd import DENSE_OPS
from test_train import make_cfg as dann_cfg

G32 = LiftGeometry.preset("lift7_limited", image_size=32)
UNET = {"depth": 2, "base_width": 4, "downscale": 2}
SMALL = {"stages": 2, "width": 8, "fold": 2}


def _perturbed(model, amount=0.05):
    torch.manual_seed(1)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(amount * torch.randn_like(p))
    return model.eval()


@pytest.mark.parametrize("tv, memory, tv_stages, tv_prox", [(0, 0, 0, 0), (1, 0, 0, 0), (0, 3, 0, 0), (0, 3, 2, 0),
                                                           (0, 3, 2, 3)])
def test_shapes_homogeneity_inputs_and_gradients(tv, memory, tv_stages, tv_prox):
    torch.manual_seed(0)
    m = Unrolled(G32, UNET, **SMALL, tv=tv, memory=memory, tv_stages=tv_stages, tv_prox=tv_prox)
    y = LiftOperator(G32).A(torch.rand(2, 3, 32, 32))
    out = m(y)
    assert out.shape == (2, 3, 32, 32)
    tol = 1e-4 * float(out.detach().abs().max())
    torch.testing.assert_close(m(3.5 * y), 3.5 * out, rtol=1e-4, atol=tol)           # photon level free
    torch.testing.assert_close(m(G32.sinogram_to_sensor(y)), out, rtol=1e-4, atol=tol)  # sensor lines
    assert torch.equal(m(torch.zeros(1, 7, G32.n_bins)), torch.zeros(1, 32, 32))
    out.square().mean().backward()
    assert all(float(p.grad.abs().sum()) > 0 for p in m.stages.parameters())      # the stages are used
    assert all(float(p.grad.abs().sum()) > 0 for p in m.tv_stages.parameters())
    with pytest.raises(ValueError, match="NaN or Inf"):
        m(torch.full((1, 7, G32.n_bins), float("nan")))


def test_a_stage_is_a_gradient_step_with_the_exact_operator():
    """Stage weights that output -alpha * gradient give x0 - alpha * c A^T (A x0 - y) (float64 frames)."""
    m = Unrolled(G32, UNET, stages=1, width=8, layers=3, fold=2).double().eval()
    alpha = 0.3
    with torch.no_grad():
        conv = [c for c in m.stages[0] if isinstance(c, torch.nn.Conv2d)]
        for c in conv:
            c.weight.zero_()
        for j in range(4):                      # folded channels: x 0-3, gradient 4-7
            conv[0].weight[j, 4 + j, 1, 1], conv[0].weight[4 + j, 4 + j, 1, 1] = 1.0, -1.0
            conv[1].weight[j, j, 1, 1], conv[1].weight[4 + j, 4 + j, 1, 1] = 1.0, 1.0
            conv[2].weight[j, j, 1, 1], conv[2].weight[j, 4 + j, 1, 1] = -alpha, alpha   # relu(g) - relu(-g) = g
    op = LiftOperator(G32)
    y = op.A(torch.rand(3, 32, 32, dtype=torch.float64))
    dann = DANN(G32, UNET).double().eval()
    dann.load_state_dict({k: v for k, v in m.state_dict().items() if not k.startswith(("stages", "project"))})
    x0 = dann(y)
    want = x0 - alpha * m.adjoint.calibration * op.A_adjoint(op.A(x0) - y)
    torch.testing.assert_close(m(y), want, rtol=1e-6, atol=1e-9)   # float32 operator blocks


def test_a_tv_stage_sees_the_smoothed_tv_gradient_of_x():
    """tv=1: stage weights that output -beta * the TV channels give x0 - beta * s * grad TV_eps(x0 / s),
    s the model's data normalisation (the stages work on x / s)."""
    m = Unrolled(G32, UNET, stages=1, width=8, layers=3, fold=2, tv=1).double().eval()
    beta = 0.2
    with torch.no_grad():
        conv = [c for c in m.stages[0] if isinstance(c, torch.nn.Conv2d)]
        for c in conv:
            c.weight.zero_()
        for j in range(4):                      # folded channels: x 0-3, gradient 4-7, TV gradient 8-11
            conv[0].weight[j, 8 + j, 1, 1], conv[0].weight[4 + j, 8 + j, 1, 1] = 1.0, -1.0
            conv[1].weight[j, j, 1, 1], conv[1].weight[4 + j, 4 + j, 1, 1] = 1.0, 1.0
            conv[2].weight[j, j, 1, 1], conv[2].weight[j, 4 + j, 1, 1] = -beta, beta
    y = LiftOperator(G32).A(torch.rand(3, 32, 32, dtype=torch.float64))
    dann = DANN(G32, UNET).double().eval()
    dann.load_state_dict({k: v for k, v in m.state_dict().items() if not k.startswith(("stages", "project"))})
    x0 = dann(y)
    s = m.adjoint.back_project(y).abs().mean(dim=(-3, -2, -1))[:, None, None]
    torch.testing.assert_close(m(y), x0 - beta * s * smooth_tv_gradient(x0 / s, TV_EPS), rtol=1e-6, atol=1e-9)


def _one_tv_stage_after_the_dann(m):
    """For ``m`` (float64, no stages, one TV stage): zero the stage's weight CNN (a constant map), set its
    step, and return data y, the scale s, the DANN part's normalised output x0, the data gradient
    r = c A^T (A x0 - y / s) and the stage's scalars."""
    stage = m.tv_stages[0]
    with torch.no_grad():
        for c in stage.weight:
            if isinstance(c, torch.nn.Conv2d):
                c.weight.zero_()
        stage.raw_step.fill_(0.4)
    op = LiftOperator(G32)
    y = op.A(torch.rand(3, 32, 32, dtype=torch.float64))
    dann = DANN(G32, UNET).double().eval()
    dann.load_state_dict({k: v for k, v in m.state_dict().items() if not k.startswith(("tv_stages", "project"))})
    s = m.adjoint.back_project(y).abs().mean(dim=(-3, -2, -1))[:, None, None]
    x0 = dann(y) / s
    return y, s, x0, m.adjoint.calibration * op.A_adjoint(op.A(x0) - y / s), stage.scalars()


def _random_weight_map(stage):
    """Folded x and r (2, 4, 16, 16) and the stage's weight map for them, its CNN drawn at random (seeded)."""
    torch.manual_seed(2)
    x, r = torch.randn(2, 4, 16, 16, dtype=torch.float64), torch.randn(2, 4, 16, 16, dtype=torch.float64)
    for c in stage.weight:
        if isinstance(c, torch.nn.Conv2d):
            c.weight.data.normal_(0, 0.5)
    with torch.no_grad():
        return x, r, torch.nn.functional.softplus(stage.weight(torch.cat([x, r], 1)) + stage.raw_level)


def test_a_tv_stage_is_a_weighted_tv_gradient_step():
    """tv_stages=1 after no stages: a constant weight map (CNN zeroed) gives
    x0 - s a [c A^T (A x0 / s - y / s) + lambda grad TV_eps(x0 / s)] with the learned scalars (float64);
    a spatial map weighs the TV gradient pixel by pixel, and lambda >= 0 always."""
    m = Unrolled(G32, UNET, stages=0, width=8, fold=2, tv_stages=1).double().eval()
    stage = m.tv_stages[0]
    assert {k: round(float(v.detach()), 6) for k, v in stage.scalars().items()} == TV_STAGE_INIT   # softplus round trip
    with torch.no_grad():
        stage.raw_eps.fill_(-2.0)
    y, s, x0, r, k = _one_tv_stage_after_the_dann(m)
    want = s * (x0 - k["step"] * (r + k["level"] * smooth_tv_gradient(x0, k["eps"])))
    torch.testing.assert_close(m(y), want, rtol=1e-6, atol=1e-9)   # float32 operator blocks
    x, r, lam = _random_weight_map(stage)
    assert float(lam.min()) >= 0 and float(lam.std()) > 0.1 * float(lam.mean())    # a spatial map
    tv = torch.nn.functional.pixel_unshuffle(smooth_tv_gradient(torch.nn.functional.pixel_shuffle(x, 2),
                                                                k["eps"]), 2)
    torch.testing.assert_close(stage(x, r), x - k["step"] * (r + lam * tv))


def test_a_proximal_tv_stage_is_the_weighted_tv_prox_of_a_gradient_step():
    """tv_prox=n: a constant weight map (CNN zeroed) gives s * weighted_prox_tv(x0 - a r, a lambda, n) with
    r = c A^T (A x0 - y / s) (float64); a spatial map enters pixel by pixel; the stage has no eps."""
    m = Unrolled(G32, UNET, stages=0, width=8, fold=2, tv_stages=1, tv_prox=4).double().eval()
    stage = m.tv_stages[0]
    assert {k: round(float(v.detach()), 6) for k, v in stage.scalars().items()} == {
        k: v for k, v in TV_STAGE_INIT.items() if k != "eps"} and not hasattr(stage, "raw_eps")
    with torch.no_grad():
        stage.raw_level.fill_(-1.0)
    y, s, x0, r, k = _one_tv_stage_after_the_dann(m)
    want = s * weighted_prox_tv(x0 - k["step"] * r, (k["step"] * k["level"]).expand_as(x0), 4)
    torch.testing.assert_close(m(y), want, rtol=1e-6, atol=1e-9)   # float32 operator blocks
    with torch.no_grad():                                                                  # the prox acts
        assert float((m(y) - s * (x0 - k["step"] * r)).abs().max()) > 1e-3 * float(want.abs().max())
    x, r, lam = _random_weight_map(stage)
    shuffle, unshuffle = torch.nn.functional.pixel_shuffle, torch.nn.functional.pixel_unshuffle
    want = unshuffle(weighted_prox_tv(shuffle(x - k["step"] * r, 2), shuffle(k["step"] * lam, 2), 4), 2)
    torch.testing.assert_close(stage(x, r), want)


@pytest.mark.parametrize("prox", [0, pytest.param(3, marks=pytest.mark.slow)])
def test_tv_stage_gradcheck_float64(prox):
    """Gradients of a TV stage (gradient or proximal form) with respect to x, the data gradient r and its
    learned scalars."""
    torch.manual_seed(3)
    stage = TVStage(width=4, layers=2, fold=2, prox=prox).double()
    with torch.no_grad():
        for p in stage.parameters():
            p.add_(0.3 * torch.randn_like(p))
    x = torch.randn(1, 4, 4, 4, dtype=torch.float64, requires_grad=True)
    r = torch.randn(1, 4, 4, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(stage, (x, r), eps=1e-6, atol=1e-5)
    names = [f"raw_{k}" for k in stage.scalars()]
    raw = tuple(getattr(stage, n).detach().clone().requires_grad_() for n in names)
    assert torch.autograd.gradcheck(lambda *ps: torch.func.functional_call(
        stage, dict(zip(names, ps)), (x.detach(), r.detach()), strict=False), raw, eps=1e-6, atol=1e-5)


def test_memory_starts_at_zero_and_carries_to_later_stages():
    """memory=m: the first stage's memory input is zero (its weights there do not matter); a later
    stage reads what the earlier ones wrote (its weights there do)."""
    m = _perturbed(Unrolled(G32, UNET, stages=2, width=8, fold=2, memory=3), 0.3)
    y = LiftOperator(G32).A(torch.rand(3, 32, 32))
    first = [c for c in m.stages[0] if isinstance(c, torch.nn.Conv2d)][0]
    assert first.weight.shape[1] == 2 * 4 + 3 and m.stages[0][-1].weight.shape[0] == 4 + 3
    with torch.no_grad():
        out = m(y)
        for k, moved in ((0, False), (1, True)):
            conv = [c for c in m.stages[k] if isinstance(c, torch.nn.Conv2d)][0]
            keep = conv.weight[:, 8:].clone()
            conv.weight[:, 8:] = 0
            changed = float((m(y) - out).abs().max()) / float(out.abs().max())
            conv.weight[:, 8:] = keep
            assert (changed > 1e-3) if moved else changed == 0.0, (k, changed)


def test_config_round_trip_and_bad_options():
    m = _perturbed(Unrolled(G32, UNET, **SMALL, tv=1, memory=2, tv_stages=1, tv_prox=2))
    again = model_from_config(json.loads(json.dumps(m.config())))
    assert isinstance(again, Unrolled) and again.config() == m.config()
    again.load_state_dict(m.state_dict())
    y = torch.rand(2, 7, G32.n_bins)
    torch.testing.assert_close(again.eval()(y), m(y))
    with pytest.raises(ValueError, match="unknown unrolled option"):
        Unrolled(G32, UNET, widht=3)
    with pytest.raises(ValueError, match="layers must be an integer >= 2"):
        Unrolled(G32, UNET, layers=1)
    with pytest.raises(ValueError, match="memory must be an integer >= 0"):
        Unrolled(G32, UNET, memory=-1)
    with pytest.raises(ValueError, match="tv_stages must be an integer >= 0"):
        Unrolled(G32, UNET, tv_stages=-1)
    with pytest.raises(ValueError, match="tv_stages must be an integer >= 0"):
        Unrolled(G32, UNET, tv_stages=1.5)
    with pytest.raises(ValueError, match="tv_prox must be an integer >= 0"):
        Unrolled(G32, UNET, tv_stages=1, tv_prox=-2)
    with pytest.raises(ValueError, match="tv_prox=3 needs tv_stages > 0"):
        Unrolled(G32, UNET, tv_prox=3)
    with pytest.raises(ValueError, match="tv must be 0 or 1"):
        Unrolled(G32, UNET, tv=2)
    with pytest.raises(ValueError, match="not divisible by model.unrolled.fold=3"):
        Unrolled(G32, UNET, fold=3)
    with pytest.raises(ValueError, match="needs H and W divisible by 64"):
        Unrolled(G32, {"depth": 4, "downscale": 4})


@pytest.mark.parametrize("tv, memory, tv_stages, tv_prox", [(0, 0, 0, 0), (1, 0, 0, 0), (0, 3, 0, 0), (0, 3, 2, 0),
                                                           (0, 0, 2, 3)])
def test_exports_with_dense_ops_only_and_matches_torch(tmp_path, tv, memory, tv_stages, tv_prox):
    m = _perturbed(Unrolled(G32, UNET, **SMALL, tv=tv, memory=memory, tv_stages=tv_stages, tv_prox=tv_prox))
    path = tmp_path / "unrolled.onnx"
    frames = LiftOperator(G32).A(torch.rand(9, 32, 32))
    assert export_onnx(m, path, verify_frames=frames)["max_abs_diff"] <= 1e-4
    ops = {n.op_type for n in onnx.load(str(path)).graph.node}
    allowed = DENSE_OPS | {"BatchNormalization", "MaxPool", "ConvTranspose", "SpaceToDepth", "Sub", "Squeeze",
                           "Pad", "Sqrt", "Softplus", "Max", "Clip"}
    assert ops <= allowed, ops - allowed
    more = LiftOperator(G32).A(torch.rand(5, 32, 32)) * 2.0
    with torch.no_grad():
        want = m(more).numpy()
    np.testing.assert_allclose(OnnxModel(str(path))(more.numpy()), want, rtol=1e-4,
                               atol=1e-4 * float(np.abs(want).max()))


def test_trains_from_a_dann_checkpoint(tmp_path):
    """trainer.init_from=DANN: the run starts from the DANN's weights (stages near identity)."""
    data = tmp_path / "data"
    run(dann_cfg(tmp_path / "dann", f"data.dir={data}", "model.unet.downscale=2", "trainer.max_epochs=1",
                 "eval.baselines=false", "eval.bar_widths=[]"))
    start = tmp_path / "dann" / "checkpoints" / "best.ckpt"
    tiny = [f"data.dir={data}", "model=unrolled", "model.unet.base_width=4", "model.unet.downscale=2",
            "model.unrolled.stages=2", "model.unrolled.width=8", "eval.baselines=false", "eval.bar_widths=[]"]
    frozen = run(dann_cfg(tmp_path / "lr0", *tiny, f"trainer.init_from={start}", "optim.optimizer.lr=0",
                          "trainer.max_epochs=1"))
    dann, unrolled = load_model(start), load_model(tmp_path / "lr0" / "checkpoints" / "best.ckpt")
    assert isinstance(unrolled, Unrolled) and "unrolled" in frozen and "dann" not in frozen
    ours = dict(unrolled.named_parameters())    # (lr 0 leaves the weights; batch norm's statistics move)
    assert all(torch.equal(v, ours[k]) for k, v in dann.named_parameters())
    trained = run(dann_cfg(tmp_path / "ft", *tiny, f"trainer.init_from={start}"))
    assert 0 < trained["unrolled"]["psnr"] < 60
    with pytest.raises(CheckpointError, match="do not fit this run's unrolled"):
        run(dann_cfg(tmp_path / "bad", *tiny, "model.unet.base_width=8", f"trainer.init_from={start}"))


def test_tv_stages_fine_tune_an_unrolled_checkpoint_at_their_own_rate(tmp_path):
    """trainer.init_from=an unrolled run without TV stages: its weights load, the TV stages start fresh
    (at their initial scalars); trainer.lr_ratios puts them in their own optimiser group; bad ratios named."""
    from lift_dl.train.loop import parameter_groups
    data = tmp_path / "data"
    tiny = [f"data.dir={data}", "model=unrolled", "model.unet.base_width=4", "model.unet.downscale=2",
            "model.unrolled.stages=1", "model.unrolled.width=8", "eval.baselines=false", "eval.bar_widths=[]",
            "trainer.max_epochs=1"]
    run(dann_cfg(tmp_path / "base", *tiny))
    start = tmp_path / "base" / "checkpoints" / "best.ckpt"
    run(dann_cfg(tmp_path / "tv", *tiny, "model.unrolled.tv_stages=1", f"trainer.init_from={start}",
                 "optim.optimizer.lr=0", "trainer.lr_ratios={tv_stages:10}"))
    base, tv = load_model(start), load_model(tmp_path / "tv" / "checkpoints" / "best.ckpt")
    ours = dict(tv.named_parameters())
    assert all(torch.equal(v, ours[k]) for k, v in base.named_parameters())
    assert {k: round(float(v.detach()), 6) for k, v in tv.tv_stages[0].scalars().items()} == TV_STAGE_INIT
    groups = parameter_groups(tv, {"tv_stages": 10, "tv_stages.0.raw": 3})    # the longest prefix wins
    assert [(g["lr_ratio"], len(g["params"])) for g in groups] == [(1.0, len(ours) - 6), (10.0, 3), (3.0, 3)]
    with pytest.raises(ValueError, match=r"no parameter of the unrolled starts with \['tv'\]"):
        parameter_groups(base, {"tv": 2})
    with pytest.raises(ValueError, match="lr_ratios must map parameter-name prefixes to numbers > 0"):
        run(dann_cfg(tmp_path / "bad", *tiny, "trainer.lr_ratios={stages:0}"))


def test_ablation_collects_the_unrolled_model(tmp_path):
    from lift_dl.report.ablation import collect
    from test_report_ablation import fake_job

    cam = {"preset": "lift7_limited", "image_size": 32}
    fake_job(tmp_path / "sweep", "0", cam, 100, {m: {"psnr": 20.0 + k, "ssim": 0.5, "ms_per_frame": 1.0}
                                                 for k, m in enumerate(("unrolled", "fista", "fbp"))})
    rows = collect(tmp_path / "sweep")
    assert [(r["method"], r["psnr"], r["status"]) for r in rows] == [("unrolled", 20.0, "complete"),
                                                                      ("fista", 21.0, "complete"),
                                                                      ("fbp", 22.0, "complete")]


def test_initialiser_only_gives_the_dann_output_and_skips_the_stages():
    m = _perturbed(Unrolled(G32, UNET, **SMALL)).train()
    dann = DANN(G32, UNET).train()
    dann.load_state_dict({k: v for k, v in m.state_dict().items() if not k.startswith("stages")})
    y = LiftOperator(G32).A(torch.rand(3, 32, 32))
    with m.initialiser_only():
        x0 = m(y)
    torch.testing.assert_close(x0, dann(y), rtol=1e-5, atol=1e-6)
    x0.square().mean().backward()
    assert all(p.grad is None for p in m.stages.parameters())
    assert not torch.allclose(m(y), x0)                       # outside it the stages run again


def test_lpd_fast_trains_from_random_weights_with_an_initialiser_warm_up(tmp_path):
    """experiment=lpd_fast (tiny): the first W = 4 of 12 steps train the initialiser alone (Adam stepped
    the stages T - W times, the U-net T times), then the whole model; no init_from."""
    from test_train import make_cfg
    tiny = ["experiment=lpd_fast", "model.unet.base_width=4", "model.unrolled.width=8", "data.n_train=48",
            "trainer.max_epochs=2", "trainer.initialiser_fraction=0.34", "eval.bar_widths=[]"]
    metrics = run(make_cfg(tmp_path / "run", *tiny))
    assert set(metrics) >= {"unrolled", "fista", "fbp"} and 0 < metrics["unrolled"]["psnr"] < 60
    state = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.ckpt")
    names = [k for k, _ in Unrolled(G32, UNET, **SMALL).named_parameters()]   # same order as the run's
    steps = {k: int(s["step"]) for k, s in zip(names, state["optimizer"]["state"].values())}
    assert state["progress"]["global_step"] == 12
    assert {v for k, v in steps.items() if k.startswith("stages")} == {8}
    assert {v for k, v in steps.items() if k.startswith("unet")} == {12}
    # epoch 1 ends at step 5, the joint phase's step 1 of 8: its schedule restarted at 0.5 x lr
    assert state["history"][0]["lr"] == pytest.approx(0.5e-3 * 0.5 * (1 + math.cos(math.pi / 8)))
    with pytest.raises(ValueError, match="needs a model with an initialiser"):
        run(make_cfg(tmp_path / "dann", "model=dann_fast", "trainer.initialiser_fraction=0.5"))
    with pytest.raises(ValueError, match=r"initialiser_fraction must be a number in \[0, 1\)"):
        run(make_cfg(tmp_path / "long", *tiny, "trainer.initialiser_fraction=1.0"))


def test_phase_learning_rate_restarts_at_the_joint_phase():
    from omegaconf import OmegaConf
    from lift_dl.train.loop import phase_learning_rate
    cfg = OmegaConf.create({"optim": {"optimizer": {"lr": 1e-3}, "scheduler": "cosine"},
                            "trainer": {"initialiser_fraction": 1 / 3, "joint_lr_ratio": 0.5}})
    assert phase_learning_rate(cfg, 0, 30) == pytest.approx(1e-3)
    assert phase_learning_rate(cfg, 5, 30) == pytest.approx(0.5e-3)        # half-way down the first cosine
    assert phase_learning_rate(cfg, 10, 30) == pytest.approx(0.5e-3)       # restart at 0.5 x lr
    assert phase_learning_rate(cfg, 20, 30) == pytest.approx(0.25e-3)
    cfg.trainer.initialiser_fraction = 0.0                                # no warm-up: one schedule
    assert phase_learning_rate(cfg, 15, 30) == pytest.approx(0.5e-3)
    cfg.trainer.measurement = {"lr_scale": 2.0}                           # measurement-only training only
    assert phase_learning_rate(cfg, 15, 30) == pytest.approx(0.5e-3)
    cfg.trainer.loss = "measurement_only"
    assert phase_learning_rate(cfg, 15, 30) == pytest.approx(1e-3)
    cfg.trainer.initialiser_fraction = 1 / 3
    assert phase_learning_rate(cfg, 20, 30) == pytest.approx(0.5e-3)      # times the joint ratio as well


def test_weights_saved_before_the_folded_stages_still_load():
    """Stages once began with a PixelUnshuffle (conv weights at Sequential index 1, 3, 5)."""
    m = _perturbed(Unrolled(G32, UNET, **SMALL))
    old = {}
    for k, v in m.state_dict().items():
        if k.startswith("stages."):
            stage, index, rest = k[7:].split(".", 2)
            k = f"stages.{stage}.{int(index) + 1}.{rest}"
        old[k] = v
    again = Unrolled(G32, UNET, **SMALL)
    again.load_state_dict(old)
    y = LiftOperator(G32).A(torch.rand(2, 32, 32))
    torch.testing.assert_close(again.eval()(y), m(y))
