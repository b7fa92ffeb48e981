"""Issue 12 quality: the per-frame dB loss the held-out split is scored by."""
from __future__ import annotations

import math

import pytest
import torch

from lift_dl.geometry import LiftGeometry
from lift_dl.metrics import psnr
from lift_dl.operator import LiftOperator
from lift_dl.train.losses import SupervisedLoss

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def op():
    return LiftOperator(LiftGeometry.preset("lift7_limited", image_size=24))


def _pair(m=3, seed=0):
    gen = torch.Generator().manual_seed(seed)
    x = torch.rand(m, 24, 24, generator=gen, dtype=torch.float64)
    return x + 0.05 * torch.randn(m, 24, 24, generator=gen, dtype=torch.float64), x


def test_frame_db_is_minus_the_mean_psnr(op):
    pred, x = _pair()
    loss = SupervisedLoss(op, image_loss="frame_db", floor=1e-30)
    assert float(loss(pred, x)) == pytest.approx(-float(psnr(pred, x).mean()), rel=1e-12)
    # mse is unchanged: the batch mean (frames of one size: the mean of the frame means)
    assert float(SupervisedLoss(op)(pred, x)) == pytest.approx(float(torch.nn.functional.mse_loss(pred, x)))


def test_frame_db_weighs_frames_by_relative_error_not_brightness(op):
    """A frame 100x dimmer with the same relative error moves the loss by a constant only,
    and its gradient per unit of relative error equals the bright frame's; MSE gives it
    1e-4 of the weight."""
    pred, x = _pair(2)
    dim = torch.tensor([1.0, 0.01], dtype=torch.float64)[:, None, None]
    for mc in (0.0, 1.5):
        loss = SupervisedLoss(op, mc_weight=mc, image_loss="frame_db", floor=1e-30)
        shift = float(loss(pred * dim, x * dim) - loss(pred, x))
        assert shift == pytest.approx(20 * math.log10(0.01) / 2, rel=1e-10)
        rel = (pred / x).clone().requires_grad_(True)     # pred = rel * x: d loss / d rel per frame
        loss(rel * x * dim, x * dim).backward()
        g = rel.grad.flatten(1).norm(dim=1)
        assert float(g[1] / g[0]) == pytest.approx(float(_grad_norm(loss, pred, x, 1) / _grad_norm(loss, pred, x, 0)),
                                                   rel=1e-8)
    rel = (pred / x).clone().requires_grad_(True)
    SupervisedLoss(op)(rel * x * dim, x * dim).backward()
    g = rel.grad.flatten(1).norm(dim=1)
    ref = _grad_norm(SupervisedLoss(op), pred, x, 1) / _grad_norm(SupervisedLoss(op), pred, x, 0)
    assert float(g[1] / g[0]) == pytest.approx(1e-4 * float(ref), rel=1e-8)


def _grad_norm(loss, pred, x, k):
    rel = (pred / x).clone().requires_grad_(True)
    loss(rel * x, x).backward()
    return rel.grad[k].norm()


def test_frame_db_floor_keeps_exact_frames_finite(op):
    x = torch.zeros(2, 24, 24, dtype=torch.float64)
    pred = x.clone().requires_grad_(True)
    loss = SupervisedLoss(op, mc_weight=1.0, image_loss="frame_db")
    value = loss(pred, x)
    assert float(value.detach()) == pytest.approx(-60.0)
    value.backward()
    assert torch.isfinite(pred.grad).all()


def test_bad_image_loss_is_named(op):
    with pytest.raises(ValueError, match="trainer.image_loss must be one of"):
        SupervisedLoss(op, image_loss="l3")
    with pytest.raises(ValueError, match="floor must be"):
        SupervisedLoss(op, image_loss="frame_db", floor=0)
    for bad in (-1.0, float("nan"), True, "1"):
        with pytest.raises(ValueError, match="trainer.edge_weight must be a finite number >= 0"):
            SupervisedLoss(op, edge_weight=bad)


def test_edge_term_weighs_fine_detail_by_its_differences(op):
    """A constant error has no differences: the edge term adds nothing. A checkerboard error of
    the same MSE has |D_r d|^2 = |D_c d|^2 = 4 a^2 on (N-1)/N of the pixels: weight w multiplies
    its squared error by 1 + 8 w (N-1)/N, and its L1 error by 1 + 4 w (N-1)/N."""
    n, a = 24, 0.1
    x = torch.rand(2, n, n, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    sign = (-1.0) ** (torch.arange(n)[:, None] + torch.arange(n)[None, :]).double()
    flat, fine = x + a, x + a * sign
    for name, p in (("mse", 2), ("l1", 1)):
        plain, edge = SupervisedLoss(op, image_loss=name), SupervisedLoss(op, image_loss=name, edge_weight=0.5)
        assert float(plain(flat, x)) == pytest.approx(a ** p) and float(plain(fine, x)) == pytest.approx(a ** p)
        assert float(edge(flat, x)) == pytest.approx(a ** p, rel=1e-12)
        assert float(edge(fine, x)) == pytest.approx(a ** p * (1 + 0.5 * 2 * 2 ** p * (n - 1) / n), rel=1e-12)
    # per frame in dB: the factor is a constant shift, the mc term adds on the same footing
    db = SupervisedLoss(op, image_loss="frame_db", edge_weight=0.5, floor=1e-30)
    assert float(db(fine, x)) == pytest.approx(10 * math.log10(a * a * (1 + 4 * (n - 1) / n)), rel=1e-12)
    both = SupervisedLoss(op, image_loss="mse", edge_weight=0.5, mc_weight=2.0)
    assert float(both(fine, x)) == pytest.approx(float(SupervisedLoss(op, edge_weight=0.5)(fine, x))
                                                 + float(SupervisedLoss(op, mc_weight=2.0)(fine, x)) - a * a, rel=1e-12)
    pred = fine.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: db(t, x), (pred,))


def test_l1_losses_are_the_mean_absolute_error_and_its_per_frame_db(op):
    pred, x = _pair()
    mae = (pred - x).abs().flatten(1).mean(1)
    assert float(SupervisedLoss(op, image_loss="l1")(pred, x)) == pytest.approx(float(mae.mean()), rel=1e-12)
    loss = SupervisedLoss(op, image_loss="frame_db_l1", floor=1e-30)
    assert float(loss(pred, x)) == pytest.approx(float((20 * torch.log10(mae)).mean()), rel=1e-12)
    dim = torch.tensor([1.0, 0.01, 1.0], dtype=torch.float64)[:, None, None]
    assert float(loss(pred * dim, x * dim) - loss(pred, x)) == pytest.approx(20 * math.log10(0.01) / 3, rel=1e-10)
    zero = torch.zeros(2, 24, 24, dtype=torch.float64, requires_grad=True)
    value = SupervisedLoss(op, image_loss="frame_db_l1")(zero, zero.detach())
    assert float(value.detach()) == pytest.approx(-60.0)     # the floor: 1e-6 squared error, 1e-3 absolute
    value.backward()
    assert torch.isfinite(zero.grad).all()


def _row_space_reference(op, eps_rel):
    """Dense float64 ``P = M^T (M M^T + eps I)^-1 M`` of the operator's matrix ``M``, eps relative
    to the mean eigenvalue of ``M M^T`` (its trace over its size), by a linear solve."""
    m = torch.from_numpy(op.matrix.toarray()).double()
    gram = m @ m.T
    eps = eps_rel * float(torch.trace(gram)) / gram.shape[0]
    return m.T @ torch.linalg.solve(gram + eps * torch.eye(gram.shape[0], dtype=torch.float64), m)


def test_row_space_mc_term_is_the_seen_part_of_the_image_error():
    """mc_metric=image: an error in the null space of A costs nothing extra, one in its row space
    costs 1 + mc_weight times its MSE (eps -> 0), and the term equals a dense float64 reference
    (mse and frame_db), with a gradient (gradcheck)."""
    op = LiftOperator(LiftGeometry.preset("lift7_limited", image_size=12))     # rank 110 of 144
    n2 = 144
    x = torch.rand(3, 12, 12, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    z = 0.1 * torch.randn(3, n2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    m = torch.from_numpy(op.matrix.toarray()).double()
    seen = (z @ torch.linalg.pinv(m) @ m).reshape(3, 12, 12)
    unseen = z.reshape(3, 12, 12) - seen
    for name in ("mse", "frame_db"):
        plain = SupervisedLoss(op, image_loss=name, floor=1e-30)
        row = SupervisedLoss(op, mc_weight=2.5, image_loss=name, floor=1e-30, mc_metric="image", mc_eps=1e-9)
        assert float(row(x + unseen, x)) == pytest.approx(float(plain(x + unseen, x)), rel=1e-6)   # no extra cost
        e = seen.pow(2).flatten(1).mean(1) * 3.5                   # (1 + mc_weight) x the MSE, per frame
        want = e.mean() if name == "mse" else (10 * torch.log10(e)).mean()
        assert float(row(x + seen, x)) == pytest.approx(float(want), rel=1e-4)
    d = z.reshape(3, 12, 12)
    ref = (d.flatten(1) @ _row_space_reference(op, 0.05)).pow(2).mean(1)      # P symmetric: d P = (P d)^T
    assert 0 < float(ref.mean()) < float(seen.pow(2).mean())                   # eps damps: below the exact part
    for name in ("mse", "frame_db"):
        loss = SupervisedLoss(op, mc_weight=4.0, image_loss=name, mc_metric="image", mc_eps=0.05)
        e = d.pow(2).flatten(1).mean(1) + 4.0 * ref
        want = e.mean() if name == "mse" else (10 * torch.log10(e + 1e-6)).mean()
        assert float(loss(x + d, x)) == pytest.approx(float(want), rel=1e-10)
    pred = (x + d).clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: loss(t, x), (pred,))


def test_bad_row_space_options_are_named():
    op = LiftOperator(LiftGeometry.preset("lift7_limited", image_size=12))
    with pytest.raises(ValueError, match="trainer.mc_metric must be one of"):
        SupervisedLoss(op, mc_weight=1.0, mc_metric="pixels")
    for bad in (0, -1e-3, float("inf"), True, "0.01"):
        with pytest.raises(ValueError, match="trainer.mc_eps must be a finite number > 0"):
            SupervisedLoss(op, mc_weight=1.0, mc_metric="image", mc_eps=bad)
    for name in ("l1", "frame_db_l1"):
        with pytest.raises(ValueError, match="mc_metric=image is a squared image error: it needs"):
            SupervisedLoss(op, mc_weight=1.0, image_loss=name, mc_metric="image")


def test_captures_report_runs_the_rl_iterations_asked_for(tmp_path):
    """``lift report captures --rl-iterations K``: the + RL methods run K Richardson-Lucy
    iterations (their cubes change, and move farther from the blurred data), the others do not."""
    import csv

    from lift_dl.cli import main as lift
    from lift_dl.export import export_onnx
    from test_camera import _synthetic_capture, tiny_model

    _, _, lay = _synthetic_capture(tmp_path)
    export_onnx(tiny_model(lay.geometry), tmp_path / "m.onnx")
    got = {}
    for k in (1, 30):
        out = tmp_path / f"out{k}"
        assert lift(["report", "captures", "--model", str(tmp_path / "m.onnx"), "--captures", str(tmp_path),
                     "--output", str(out), "--threads", "1", "--rl-iterations", str(k)]) == 0
        got[k] = {(r["method"], r["metric"]): float(r["value"]) for r in csv.DictReader(open(out / "captures.csv"))}
        assert f"RL: {k} iterations" in (out / "captures.md").read_text()
    for m in ("fista_rl", "dann_rl"):
        assert got[30][(m, "data_residual")] > got[1][(m, "data_residual")] * 1.01
    for m in ("fista", "dann"):
        assert got[30][(m, "data_residual")] == got[1][(m, "data_residual")]
    with pytest.raises(SystemExit):
        lift(["report", "captures", "--model", str(tmp_path / "m.onnx"), "--captures", str(tmp_path),
              "--output", str(tmp_path / "bad"), "--rl-iterations", "0"])


def test_training_with_frame_db_runs_and_a_bad_image_loss_stops_before_any_data(tmp_path):
    """frame_db with the row-space mc term trains; bad loss options stop before any data."""
    from test_train import make_cfg

    from lift_dl.train import run

    metrics = run(make_cfg(tmp_path / "ok", "trainer.image_loss=frame_db", "trainer.max_epochs=1",
                           "trainer.mc_weight=1", "trainer.mc_metric=image", "eval.baselines=false",
                           "eval.bar_widths=[]"))
    assert math.isfinite(metrics["dann"]["psnr"])
    rows = (tmp_path / "ok" / "metrics.csv").read_text().splitlines()
    assert float(rows[1].split(",")[2]) < 0            # train_loss: mean per-frame dB error
    with pytest.raises(ValueError, match="trainer.image_loss must be one of"):
        run(make_cfg(tmp_path / "bad", "trainer.image_loss=l3"))
    with pytest.raises(ValueError, match="trainer.edge_weight must be a finite number >= 0"):
        run(make_cfg(tmp_path / "bad", "trainer.edge_weight=-1"))
    with pytest.raises(ValueError, match="trainer.mc_metric must be one of"):
        run(make_cfg(tmp_path / "bad", "trainer.mc_metric=pixels"))
    with pytest.raises(ValueError, match="trainer.mc_eps must be a finite number > 0"):
        run(make_cfg(tmp_path / "bad", "trainer.mc_metric=image", "trainer.mc_eps=0"))
    with pytest.raises(ValueError, match="mc_metric=image is a squared image error"):
        run(make_cfg(tmp_path / "bad", "trainer.mc_metric=image", "trainer.image_loss=l1"))
    assert not (tmp_path / "bad" / "data").exists()
