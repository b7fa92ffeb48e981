"""Measurement-only training: the loss (MC + EI + R2R), data without images, capture frames."""
from __future__ import annotations

import copy
import csv
import json
import math
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from lift_dl.data import NoiseModel, make_source, simulate
from lift_dl.data.measured import load_measurements, write_measurements_h5
from lift_dl.geometry import LiftGeometry, disc_support
from lift_dl.operator import LiftOperator
from lift_dl.train import run
from lift_dl.train.evaluation import missing_wedge, transformed_wedge
from lift_dl.recon.regularizers import tv_norm
from lift_dl.models import DANN
from lift_dl.train import CheckpointError, load_checkpoint
from lift_dl.train.checkpoints import save_checkpoint
from lift_dl.train.losses import MeasurementOnlyLoss, ema_update, make_teacher, random_transform, tv_penalty
from lift_dl.train.loop import learning_rate

from test_train import make_cfg

pytestmark = pytest.mark.usefixtures("one_torch_thread")
DATA = Path(os.environ.get("LIFT_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "lift-data"))


def pinv_net(op: LiftOperator):
    """The least-squares inverse of the camera as a 'model' (float64)."""
    n = op.geometry.image_size
    basis = torch.eye(n * n, dtype=torch.float64).reshape(-1, n, n)
    pinv = torch.linalg.pinv(op.A(basis).reshape(n * n, -1).T)            # (N*N, V*B)
    return lambda y: (y.reshape(y.shape[0], -1) @ pinv.T).reshape(-1, n, n)


def disc_images(n: int, k: int = 4) -> torch.Tensor:
    x = torch.rand(k, n, n, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    return x * torch.from_numpy(disc_support(n))


def test_loss_is_zero_for_an_exact_inverse_and_ei_sees_the_wedge():
    opts = {"support": "disc", "max_shift": 1, "ei_noise": False}
    full = LiftOperator(LiftGeometry.preset("lift7_full", image_size=8))       # A injective: 420 x 64, rank 64
    x = disc_images(8)
    total, parts = MeasurementOnlyLoss(full, NoiseModel(None), opts)(pinv_net(full), full.A(x))
    assert total < 1e-20 and parts["mc"] < 1e-20 and parts["ei"] < 1e-20
    # the limited view: the min-norm inverse fits the data exactly but fills no missing wedge,
    # so its reconstructions of rotated copies of its own output differ from them
    lim = LiftOperator(LiftGeometry.preset("lift7_limited", image_size=12))    # 189 x 144, rank 110
    _, parts = MeasurementOnlyLoss(lim, NoiseModel(None), opts)(pinv_net(lim), lim.A(disc_images(12)))
    assert parts["mc"] < 1e-20 and parts["ei"] > 1e-3
    _, worse = MeasurementOnlyLoss(full, NoiseModel(None), opts)(lambda y: 1.2 * pinv_net(full)(y), full.A(x))
    assert worse["mc"] > 1e-4
    # the same with the wedge-targeted transforms, mirrors and several transforms per frame
    more = {**opts, "rotation": "quarter", "angle_spread": 10.0, "mirror": True, "ei_transforms": 3}
    total, parts = MeasurementOnlyLoss(full, NoiseModel(None), more)(pinv_net(full), full.A(x))
    assert total < 1e-20 and parts["ei"] < 1e-20
    _, parts = MeasurementOnlyLoss(lim, NoiseModel(None), more)(pinv_net(lim), lim.A(disc_images(12)))
    assert parts["ei"] > 1e-3


def test_quarter_rotations_are_right_angles_that_carry_the_wedge_into_view():
    n = 32
    x = torch.randn(6, n, n, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    quarter = lambda x, mirror: random_transform(x, torch.Generator().manual_seed(1), 0, None,  # noqa: E731
                                                 "quarter", 0.0, mirror)[0]
    right = lambda t, x: min(float((t - torch.rot90(x, k, (0, 1))).abs().max()) for k in (1, -1))  # noqa: E731
    t = quarter(x, False)
    assert max(right(t[i], x[i]) for i in range(6)) < 1e-5      # exact: pixel centres land on pixel centres
    t = quarter(x, True)
    errs = [min(right(t[i], x[i]), right(t[i], x[i].flip(-1))) for i in range(6)]
    assert max(errs) < 1e-5 and sum(right(t[i], x[i]) > 1e-3 for i in range(6)) > 0   # some frames mirrored
    # a smooth image whose spectrum lies in the missing wedge: the camera barely sees it, its
    # quarter-rotated copy it sees about as well as an image of the views' cone
    g = LiftGeometry.preset("lift7_limited", image_size=n)
    op, wedge = LiftOperator(g), missing_wedge(g)
    k = torch.fft.fftfreq(n, dtype=torch.float64)
    low = k[:, None] ** 2 + k[None, :] ** 2 < 0.15 ** 2
    xw = torch.fft.ifft2(torch.fft.fft2(x) * (wedge & low)).real
    seen = lambda z: op.A(z).flatten(1).norm(dim=1) / z.flatten(1).norm(dim=1)  # noqa: E731
    assert bool((seen(quarter(xw, True)) > 2 * seen(xw)).all())
    with pytest.raises(ValueError, match="rotation must be one of"):
        MeasurementOnlyLoss(op, NoiseModel(None), {"rotation": "right"})
    with pytest.raises(ValueError, match="angle_spread must be in"):
        MeasurementOnlyLoss(op, NoiseModel(None), {"angle_spread": 120})
    with pytest.raises(ValueError, match="ei_transforms must be an integer"):
        MeasurementOnlyLoss(op, NoiseModel(None), {"ei_transforms": 0})


def test_transformed_wedge_moves_with_the_image_and_seen_ei_ignores_it():
    n = 32
    g = LiftGeometry.preset("lift7_limited", image_size=n)
    wedge = missing_wedge(g)
    k = torch.fft.fftfreq(n, dtype=torch.float64)
    low = (k[:, None] ** 2 + k[None, :] ** 2).sqrt() < 0.25
    c = torch.arange(n, dtype=torch.float64) - (n - 1) / 2
    window = torch.exp(-(c[:, None] ** 2 + c[None, :] ** 2) / (2 * (n / 6) ** 2))
    x = torch.randn(12, n, n, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    def energy(z, mask):                                   # the fraction of each frame's energy in mask
        e = torch.fft.fft2(z).abs().pow(2)
        return (e * mask).sum((-2, -1)) / e.sum((-2, -1))
    for part, inside in ((~wedge & low, False), (wedge & low, True)):   # images of the cone, of the wedge only
        xs = torch.fft.ifft2(torch.fft.fft2(x) * part).real * window
        for mirror in (False, True):
            t, theta = random_transform(xs, torch.Generator().manual_seed(1), 0, None, "any", 45.0, mirror)
            frac = energy(t, transformed_wedge(g, theta))
            assert bool((frac > 0.75).all()) if inside else bool((frac < 0.2).all())
    theta = random_transform(x, torch.Generator().manual_seed(1), 0)[1]
    theta[:, :, :2] = theta[:, :, :2].transpose(1, 2).clone()              # the inverse rotations: wrong
    xs = torch.fft.ifft2(torch.fft.fft2(x) * (~wedge & low)).real * window
    assert float(energy(random_transform(xs, torch.Generator().manual_seed(1), 0)[0],
                        transformed_wedge(g, theta)).max()) > 0.3
    # the seen-spectrum EI error: blind to an error in the transformed wedge, the MSE elsewhere
    op = LiftOperator(g)
    loss = MeasurementOnlyLoss(op, NoiseModel(None), {"ei_spectrum": "seen"})
    target, theta = random_transform(x, torch.Generator().manual_seed(4), 2)
    tw = transformed_wedge(g, theta)
    noise = torch.randn(x.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    in_wedge = torch.fft.ifft2(torch.fft.fft2(noise) * tw).real
    assert float(loss.ei_error(target + in_wedge, target, theta)) < 1e-20
    out_wedge = noise - torch.fft.ifft2(torch.fft.fft2(noise) * tw).real
    assert float(loss.ei_error(target + out_wedge, target, theta)) == pytest.approx(float(out_wedge.pow(2).mean()),
                                                                                   rel=1e-9)
    # "wedge": of that only the output's missing wedge; an error in the views' cone is the data term's
    only_wedge = MeasurementOnlyLoss(op, NoiseModel(None), {"ei_spectrum": "wedge"})
    in_cone = torch.fft.ifft2(torch.fft.fft2(noise) * ~wedge).real
    assert float(only_wedge.ei_error(target + in_cone, target, theta)) < 1e-20
    assert float(only_wedge.ei_error(target + out_wedge, target, theta)) == pytest.approx(
        float(torch.fft.ifft2(torch.fft.fft2(out_wedge) * wedge).real.pow(2).mean()), rel=1e-9)
    assert float(only_wedge.ei_error(target + out_wedge, target, theta)) > 0.1 * float(out_wedge.pow(2).mean())
    full = LiftOperator(LiftGeometry.preset("lift7_full", image_size=12))   # no wedge: seen is the MSE
    y = full.A(disc_images(12))
    parts = [MeasurementOnlyLoss(full, NoiseModel(None), {"ei_spectrum": s, "max_shift": 1})(
        lambda y: full.A_adjoint(y) / 20, y)[1]["ei"] for s in ("all", "seen")]
    assert parts[1] == pytest.approx(parts[0], rel=1e-9) and parts[0] > 1e-4
    with pytest.raises(ValueError, match="ei_spectrum must be one of"):
        MeasurementOnlyLoss(op, NoiseModel(None), {"ei_spectrum": "cone"})
    for bad in (0, -1.0, float("nan"), True, "2"):
        with pytest.raises(ValueError, match="lr_scale must be a finite number > 0"):
            MeasurementOnlyLoss(op, NoiseModel(None), {"lr_scale": bad})


def test_transforms_keep_the_disc_and_detach_changes_only_the_gradient():
    n = 16
    x = torch.ones(6, n, n, dtype=torch.float64)
    disc = torch.from_numpy(disc_support(n))
    t = random_transform(x, torch.Generator().manual_seed(0), 2, disc.double())[0]
    assert float(t[:, ~disc].abs().max()) == 0 and float(t[:, disc].max()) > 0.99
    op = LiftOperator(LiftGeometry.preset("lift7_limited", image_size=n))
    w = torch.nn.Parameter(torch.tensor(0.7, dtype=torch.float64))
    back = lambda y: w * op.A_adjoint(y) / 10  # noqa: E731  a one-parameter 'model'
    y = op.A(disc_images(n))
    grads, values = [], []
    for detach in (False, True):
        loss = MeasurementOnlyLoss(op, NoiseModel(None), {"mc_weight": 0, "ei_detach": detach, "support": "disc"})
        value, _ = loss(back, y)
        grads.append(torch.autograd.grad(value, w)[0])
        values.append(float(value.detach()))
    assert values[0] == pytest.approx(values[1], rel=1e-12) and not torch.isclose(grads[0], grads[1])


def test_tv_term_is_the_images_tv_at_the_datas_level():
    n = 16
    x = disc_images(n, 3)
    level = torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64)
    want = (level * tv_norm(x) / n ** 2).mean()
    assert float(tv_penalty(x, level, eps=1e-9)) == pytest.approx(float(want), rel=1e-6)
    assert float(tv_penalty(3 * x, 3 * level)) == pytest.approx(9 * float(tv_penalty(x, level)), rel=1e-12)
    assert float(tv_penalty(torch.full((2, n, n), 0.3, dtype=torch.float64), level[:2])) == 0.0
    full = LiftOperator(LiftGeometry.preset("lift7_full", image_size=8))
    x = disc_images(8)
    y = full.A(x)
    opts = {"support": "disc", "max_shift": 1, "ei_noise": False, "tv_weight": 0.5}
    loss = MeasurementOnlyLoss(full, NoiseModel(None), opts)
    total, parts = loss(pinv_net(full), y)
    level = (y * loss.data_scale).mean(dim=(-2, -1))
    assert parts["tv"] == pytest.approx(float(tv_penalty(x, level)), rel=1e-9)
    assert float(total) == pytest.approx(0.5 * parts["tv"], rel=1e-9)   # the exact inverse: MC = EI = 0
    with pytest.raises(ValueError, match="tv_weight must be a finite number"):
        MeasurementOnlyLoss(full, NoiseModel(None), {"tv_weight": -1})


def test_r2r_pair_has_uncorrelated_noise_of_the_right_size():
    op = LiftOperator(LiftGeometry.preset("lift7_limited", image_size=16))
    clean = op.A(disc_images(16, 64).float()).double()
    noise = NoiseModel(photons=50.0, read_noise=1.0)
    y = noise.apply(clean, torch.Generator().manual_seed(4))
    loss = MeasurementOnlyLoss(op, noise, {"noise_aware": "r2r", "r2r_alpha": 0.2})
    e = y - clean
    assert float(loss.variance(y).mean()) == pytest.approx(float(e.pow(2).mean()), rel=0.05)
    y_in, y_target = loss.recorrupt(y)
    e1, e2 = y_in - clean, y_target - clean
    assert float(e1.pow(2).mean()) == pytest.approx(float(e.pow(2).mean()) / 0.8, rel=0.05)
    corr = float((e1 * e2).mean() / (e1.pow(2).mean() * e2.pow(2).mean()).sqrt())
    assert abs(corr) < 0.03                         # the plain data term's target is its input (corr 1)
    plain = MeasurementOnlyLoss(op, NoiseModel(None), {"noise_aware": "r2r"}).recorrupt(clean)
    assert plain[0] is clean and plain[1] is clean              # noiseless data: nothing to decorrelate
    with pytest.raises(ValueError, match="r2r_alpha must be in"):
        MeasurementOnlyLoss(op, noise, {"r2r_alpha": 1.0})
    with pytest.raises(ValueError, match="support must be one of"):
        MeasurementOnlyLoss(op, noise, {"support": "square"})


def test_image_metric_is_the_image_error_in_the_row_space_of_a():
    full = LiftOperator(LiftGeometry.preset("lift7_full", image_size=8))        # A injective
    d = torch.randn(3, 8, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    exact = MeasurementOnlyLoss(full, NoiseModel(None), {"mc_metric": "image", "mc_eps": 1e-9})
    assert float(exact.data_error(full.A(d), torch.zeros_like(full.A(d)))) == pytest.approx(
        float(d.pow(2).mean()), rel=1e-4)
    lim = LiftOperator(LiftGeometry.preset("lift7_limited", image_size=12))     # rank 110 of 144
    m = torch.from_numpy(lim.matrix.toarray())
    z = torch.randn(3, 144, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    seen = z @ torch.linalg.pinv(m) @ m                                          # the row space of A
    loss = MeasurementOnlyLoss(lim, NoiseModel(None), {"mc_metric": "image", "mc_eps": 1e-9})
    for part, want in ((seen, float(seen.pow(2).mean())), (z - seen, 0.0)):     # the null space: invisible
        y = lim.A(part.reshape(3, 12, 12))
        assert float(loss.data_error(y, torch.zeros_like(y))) == pytest.approx(want, rel=1e-4, abs=1e-10)
    y = lim.A(seen.reshape(3, 12, 12))                                          # eps damps: never more
    damped = MeasurementOnlyLoss(lim, NoiseModel(None), {"mc_metric": "image", "mc_eps": 0.1})
    assert 0.3 * float(seen.pow(2).mean()) < float(damped.data_error(y, torch.zeros_like(y))) < float(
        seen.pow(2).mean())
    x = disc_images(8)                                                           # an exact inverse: no loss
    opts = {"support": "disc", "max_shift": 1, "ei_noise": False, "mc_metric": "image"}
    total, parts = MeasurementOnlyLoss(full, NoiseModel(None), opts)(pinv_net(full), full.A(x))
    assert total < 1e-20 and parts["mc"] < 1e-20
    with pytest.raises(ValueError, match="mc_metric must be one of"):
        MeasurementOnlyLoss(full, NoiseModel(None), {"mc_metric": "pixels"})
    for bad in (0, -1e-3, float("inf"), True):
        with pytest.raises(ValueError, match="trainer.measurement.mc_eps must be a finite number > 0"):
            MeasurementOnlyLoss(full, NoiseModel(None), {"mc_eps": bad})


def test_mean_teacher_update_rule_and_batch_statistics():
    torch.manual_seed(0)
    model = DANN(LiftGeometry.preset("lift7_limited", image_size=16), {"depth": 1, "base_width": 4})
    teacher = make_teacher(model)
    assert not any(p.requires_grad for p in teacher.parameters())
    before = {k: v.clone() for k, v in teacher.state_dict().items()}
    with torch.no_grad():
        for t in model.state_dict().values():
            if t.is_floating_point():
                t.add_(torch.rand_like(t))
            elif t.ndim == 0:
                t.add_(7)                                   # the batch norms' batch counts
    live = model.state_dict()
    y = torch.rand(4, model.geometry.n_views, model.geometry.n_bins)
    out = teacher(y)                                        # train mode: normalised by the batch ...
    assert all(torch.equal(t, before[k]) for k, t in teacher.state_dict().items()
               if t.is_floating_point())                    # ... and no running statistic moves
    assert not torch.allclose(out, copy.deepcopy(teacher).eval()(y))   # not by the running statistics
    ema_update(teacher, model, 0.9, step=100)               # d = min(0.9, 1 - 1/101) = 0.9
    for k, t in teacher.state_dict().items():
        want = 0.9 * before[k] + 0.1 * live[k] if t.is_floating_point() else live[k]
        torch.testing.assert_close(t, want, rtol=1e-6, atol=1e-7)
    assert any(not torch.equal(teacher.state_dict()[k], live[k]) for k in live)
    mid = {k: v.clone() for k, v in teacher.state_dict().items()}
    ema_update(teacher, model, 0.9, step=3)                 # early steps: d = 1 - 1/4 = 0.75
    torch.testing.assert_close(teacher.unet.head.weight, 0.75 * mid["unet.head.weight"] + 0.25 * live["unet.head.weight"])
    ema_update(teacher, model, 0.9, step=0)                 # the first step copies the model
    assert same_state(teacher.state_dict(), live)


def same_state(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_mean_teacher_makes_the_ei_target_and_gets_no_gradient():
    n = 16
    op = LiftOperator(LiftGeometry.preset("lift7_limited", image_size=n))
    torch.manual_seed(1)
    model = DANN(op.geometry, {"depth": 1, "base_width": 4})
    y = op.A(disc_images(n).float())
    opts = {"support": "disc", "max_shift": 2, "ei_noise": False, "ei_detach": True}

    def loss_and_grads(options, teacher=None):
        model.zero_grad(set_to_none=True)
        value, parts = MeasurementOnlyLoss(op, NoiseModel(None), options, seed=3)(model, y, teacher)
        value.backward()
        return float(value.detach()), parts, [p.grad.clone() for p in model.parameters() if p.grad is not None]

    plain = loss_and_grads(opts)
    teacher = make_teacher(model)                           # the same weights: the detached EI target
    same = loss_and_grads({**opts, "ema": 0.5}, teacher)
    assert same[0] == pytest.approx(plain[0], rel=1e-6)
    assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-8) for a, b in zip(same[2], plain[2]))
    assert all(p.grad is None for p in teacher.parameters())
    with torch.no_grad():
        teacher.unet.head.weight.mul_(0.5)                 # another teacher: another target
    other = loss_and_grads({**opts, "ema": 0.5}, teacher)
    assert other[1]["mc"] == pytest.approx(plain[1]["mc"], rel=1e-6) and other[1]["ei"] != pytest.approx(
        plain[1]["ei"], rel=1e-3)
    assert all(p.grad is None for p in teacher.parameters())
    with pytest.raises(ValueError, match="needs a teacher"):
        MeasurementOnlyLoss(op, NoiseModel(None), {**opts, "ema": 0.5})(model, y)
    with pytest.raises(ValueError, match="needs a teacher"):
        MeasurementOnlyLoss(op, NoiseModel(None), opts)(model, y, teacher)
    for bad in (-0.1, 1.0, True, "0.9", float("nan")):
        with pytest.raises(ValueError, match="trainer.measurement.ema must be a number in"):
            MeasurementOnlyLoss(op, NoiseModel(None), {"ema": bad})


def test_resume_restores_the_mean_teacher(tmp_path, crash_after_checkpoints):
    """A measurement-only run with a teacher dies after its 2nd checkpoint (step 4 of 12);
    resume=auto ends with the uninterrupted run's weights and teacher."""
    args = ["trainer.loss=measurement_only", "trainer.measurement.max_shift=2", "trainer.measurement.ema=0.8",
            "eval.baselines=false", "eval.bar_widths=[]", f"data.dir={tmp_path / 'data'}"]
    run(make_cfg(tmp_path / "whole", *args))
    whole = load_checkpoint(tmp_path / "whole" / "checkpoints" / "last.ckpt")
    assert not same_state(whole["teacher"], whole["model"])
    with crash_after_checkpoints(2) as calls:
        run(make_cfg(tmp_path / "crashed", *args))
    last = tmp_path / "crashed" / "checkpoints" / "last.ckpt"
    state = load_checkpoint(last)
    assert calls == [2, 4] and "teacher" in state
    without = {k: v for k, v in state.items() if k not in ("teacher", "format", "version")}
    save_checkpoint(tmp_path / "no_teacher.ckpt", without)
    with pytest.raises(CheckpointError, match="holds no mean teacher"):
        run(make_cfg(tmp_path / "crashed", *args, f"resume={tmp_path / 'no_teacher.ckpt'}"))
    run(make_cfg(tmp_path / "crashed", *args, "resume=auto"))
    done = load_checkpoint(last)
    assert same_state(done["model"], whole["model"]) and same_state(done["teacher"], whole["teacher"])


# ------------------------------------------------------------------ data without images
@pytest.fixture(scope="module")
def measured_file(tmp_path_factory):
    """48 noisy sinograms of the tiny run's camera (N = 32), no images in the file."""
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    images, _ = make_source("mix", 32).sample(48, np.random.default_rng(0))
    y = simulate(LiftOperator(g), torch.from_numpy(images), NoiseModel(photons=100.0), torch.Generator().manual_seed(0))
    path = write_measurements_h5(tmp_path_factory.mktemp("measured") / "frames.h5", y, g)
    with h5py.File(path) as f:
        assert "images" not in f
    return path, g


MO = ["trainer.loss=measurement_only", "trainer.measurement.max_shift=2", "trainer.max_epochs=3",
      "optim.optimizer.lr=3e-3", "data.n_val=16"]


def test_training_on_measurements_only_lowers_the_data_residual(measured_file, tmp_path):
    path, _ = measured_file
    frozen = run(make_cfg(tmp_path / "lr0", f"data.measurements={path}", *MO, "optim.optimizer.lr=0"))
    trained = run(make_cfg(tmp_path / "run", f"data.measurements={path}", *MO))
    assert trained["ground_truth"] is False and "no PSNR" in trained["note"]
    assert "fista" not in trained and "psnr" not in trained["dann"] and trained["n_test"] == 48
    before, after = frozen["dann"]["data_residual"], trained["dann"]["data_residual"]
    assert 0 < after < 0.93 * before
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["dann"]["data_residual"] == after
    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    assert len(rows) == 3 and all(math.isnan(float(r["val_psnr"])) for r in rows)
    assert float(rows[-1]["val_loss"]) < float(rows[0]["val_loss"])       # the validation data residual
    steps = int(rows[0]["global_step"])                                    # the default lr_scale 2: twice the rate
    cfg = make_cfg(tmp_path / "run", f"data.measurements={path}", *MO)
    assert float(rows[0]["lr"]) == pytest.approx(2 * learning_rate(cfg.optim, steps - 1, 3 * steps), rel=1e-9)


def test_bad_measurement_files_are_refused(measured_file, tmp_path):
    path, g = measured_file
    with pytest.raises(ValueError, match="holds no images to supervise with"):
        run(make_cfg(tmp_path / "sup", f"data.measurements={path}"))
    other = LiftGeometry.preset("lift7_full", image_size=32)
    with pytest.raises(ValueError, match="was made for camera 'lift7_full'"):
        load_measurements(write_measurements_h5(tmp_path / "other.h5", np.zeros((2, other.n_views, other.n_bins)),
                                                other), g)
    with h5py.File(tmp_path / "nothing.h5", "w") as f:
        f.create_dataset("images", data=np.zeros((2, 32, 32), np.float32))
    with pytest.raises(ValueError, match="holds no 'measurements' dataset"):
        load_measurements(tmp_path / "nothing.h5", g)
    with h5py.File(path) as src, h5py.File(tmp_path / "nan.h5", "w") as f:
        y = src["measurements"][...]
        y[5, 0, 3] = np.nan
        f.create_dataset("measurements", data=y)
        f.attrs["geometry"] = src.attrs["geometry"]
    with pytest.raises(ValueError, match="frame 5 holds NaN or Inf"):
        load_measurements(tmp_path / "nan.h5", g)
    with pytest.raises(ValueError, match="does not exist"):
        load_measurements(tmp_path / "missing.h5", g)
    with pytest.raises(ValueError, match="expected an .h5 of measurements"):
        load_measurements(Path(__file__), g)


@pytest.mark.skipif(not (DATA / "LIF" / "DOF_Ver").is_dir(), reason=f"the LIFT captures are not at {DATA}")
def test_capture_frames_are_sinograms_of_the_capture_camera_in_photons():
    folder = DATA / "LIF" / "DOF_Ver"
    g = LiftGeometry.from_dict({"calibration": str(folder / "Calib_Res.mat"), "shear": 4.3})
    m = load_measurements(folder / "HelicalFiber" / "HelicalFiber.mat", g, folder / "Calib_Res.mat")
    assert m.y.shape == (1016, g.n_views, g.n_bins) and m.photons_per_unit == 1.0
    assert bool(torch.isfinite(m.y).all()) and float(m.y.max()) > 100           # photons, not the [0, 1] capture
    assert float(m.y[:, ~torch.from_numpy(g.measured_mask())].abs().max()) == 0  # unmeasured bins stay empty
    with pytest.raises(ValueError, match="calibration"):                          # another camera's model
        load_measurements(folder / "HelicalFiber" / "HelicalFiber.mat",
                          LiftGeometry.from_dict({"calibration": str(folder / "Calib_Res.mat"), "shear": 0.0}))
