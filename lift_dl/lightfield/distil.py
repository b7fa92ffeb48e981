"""Train a focal-stack DANN (:class:`~lift_dl.models.FocalDANN`) by distillation from a
trained single-plane DANN of a capture camera (the teacher).

``python -m lift_dl.lightfield.distil --teacher RUN/desense.onnx --calibration Calib_Res.mat
--output OUT [--width 8] [--frames 2400] [--epochs 8] [--shears a:b:step]``

Frames are rendered through the teacher's camera by its own training source and noise
(:class:`~lift_dl.data.SyntheticPairs` with the teacher run's ``.hydra/config.yaml``), each
moved to a random depth of the stack's range by the shift-mode refocus (one or two scenes
per frame, at their own depths), so every plane is sometimes the focused one. The targets
are the teacher's D planes of each frame exactly as the capture path makes them (the
model camera's sinogram shifted by ``(s_d - s_m) u_i``, the teacher's ONNX run on each),
computed once. The student's loss is the mean per-plane dB error against them
(``frame_db``). Writes ``OUT/checkpoints/best.ckpt`` (the project's checkpoint format: the
usual export path takes it), ``OUT/focal.onnx`` (exported and verified) and
``OUT/metrics.json`` (held-out PSNR of the student's planes against the teacher's).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from ..models import FocalDANN
from .refocus import lenslet_offsets, shift_sinogram


def stack_planes(teacher_geometry, calibration, sensor_length: int, shears) -> tuple[np.ndarray, float]:
    """The (D, V) offsets the capture path gives a model of ``teacher_geometry`` for ``shears``
    (:func:`~lift_dl.lightfield.refocus.capture_planes`) and the model camera's shear s_m."""
    from ..io.capture import layout_for
    lay = layout_for(teacher_geometry, calibration, sensor_length)
    return np.stack([lenslet_offsets(lay.geometry, s - lay.shear) for s in shears]), float(lay.shear)


def render(geometry, source: dict, noise: dict, n: int, seed: int, depth_range: tuple[float, float],
           model_shear: float, batch: int = 64) -> torch.Tensor:
    """``n`` sinograms (n, V, B) of ``geometry``: one scene, or with probability 1/2 two, each
    moved from the camera's shear s_m to a uniform random shear of ``depth_range``."""
    from ..data import SyntheticPairs
    pairs = SyntheticPairs(geometry, source, noise, length=2 * n, seed=seed)
    rng = np.random.default_rng(seed)
    u = lenslet_offsets(geometry, 1.0)
    out = []
    for start in range(0, n, batch):
        idx = np.arange(start, min(start + batch, n))
        y = pairs.batch(np.concatenate([idx, n + idx]))[0].reshape(2, len(idx), geometry.n_views, geometry.n_bins)
        depth = rng.uniform(*depth_range, (2, len(idx)))
        moved = shift_sinogram(y.reshape(-1, *y.shape[2:]),                          # one offset row per sinogram
                               (-(depth - model_shear)[..., None] * u).reshape(-1, len(u))).reshape(y.shape)
        second = torch.from_numpy(rng.random(len(idx)) < 0.5).to(moved.dtype)[:, None, None]
        out.append(moved[0] + second * moved[1])
    return torch.cat(out)


def teacher_planes(teacher, y: torch.Tensor, offsets: np.ndarray, batch: int = 16) -> torch.Tensor:
    """The teacher's (n, D, N, N) planes of sinograms y (n, V, B): each plane's shifted data
    through the single-plane model (an :class:`~lift_dl.export.OnnxModel` or a torch module)."""
    out = []
    for start in range(0, len(y), batch):
        sino = shift_sinogram(y[start:start + batch, None], offsets)               # (b, D, V, B)
        flat = sino.reshape(-1, *sino.shape[2:])
        with torch.no_grad():
            img = teacher(flat.numpy()) if not isinstance(teacher, torch.nn.Module) else teacher(flat).numpy()
        out.append(torch.from_numpy(np.asarray(img)).reshape(*sino.shape[:2], *img.shape[-2:]).half())
    return torch.cat(out)


def plane_psnr(pred: torch.Tensor, target: torch.Tensor) -> float:
    """Mean over frames and planes of the PSNR against the target plane's own peak (dB); blank
    target planes are left out. (n, D, N, N) each."""
    p, t = pred.reshape(-1, *pred.shape[-2:]).double(), target.reshape(-1, *target.shape[-2:]).double()
    peak = t.flatten(1).amax(1)
    keep = peak > 0
    mse = (p - t).pow(2).flatten(1).mean(1)[keep]
    return float((10 * torch.log10(peak[keep] ** 2 / mse.clamp_min(1e-20))).mean())


def distil(args) -> dict:
    from ..export import OnnxModel, export_checkpoint
    from ..io.capture import load_calibration
    from ..operator import LiftOperator
    from ..train.checkpoints import save_checkpoint
    from ..train.losses import SupervisedLoss
    from .calibration import calibration_shears
    from omegaconf import OmegaConf

    torch.manual_seed(args.seed)
    out = Path(args.output)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    teacher = OnnxModel(args.teacher, threads=args.threads)
    if teacher.shears is not None:
        raise ValueError(f"{args.teacher} is already a focal-stack DANN; the teacher is a single-plane DANN")
    g = teacher.geometry
    config = Path(args.config) if args.config else Path(args.teacher).parent / ".hydra" / "config.yaml"
    if not config.is_file():
        raise ValueError(f"the teacher run's config {config} does not exist (pass --config)")
    run_cfg = OmegaConf.load(config)
    source, noise = (OmegaConf.to_container(run_cfg.get(k), resolve=True) for k in ("source", "noise"))
    calib = load_calibration(args.calibration)
    cal = calibration_shears(calib)
    if args.shears:
        from .calibration import check_in_range
        from .cli import parse_shears
        shears = parse_shears(args.shears)
        check_in_range(shears, calib)
    else:
        shears = np.linspace(cal.min(), cal.max(), args.planes)
    offsets, s_m = stack_planes(g, calib, args.sensor_length, shears)
    t0 = time.perf_counter()
    y = render(g, source, noise, args.frames + args.val, args.seed, (shears.min(), shears.max()), s_m)
    t_render = time.perf_counter() - t0
    target = teacher_planes(teacher, y, offsets)
    t_teacher = time.perf_counter() - t0 - t_render
    y_val, x_val, y, x = y[args.frames:], target[args.frames:], y[:args.frames], target[:args.frames]

    unet = OmegaConf.to_container(run_cfg.model.unet, resolve=True)       # the teacher's depth, downscale, residual
    model = FocalDANN(g, offsets, shears, unet={**{k: unet[k] for k in ("depth", "residual", "downscale") if k in unet},
                                                "base_width": args.width, "stem_kernel": args.stem_kernel})
    loss_fn = SupervisedLoss(LiftOperator(g), image_loss="frame_db")
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    steps = args.epochs * math.ceil(args.frames / args.batch)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.5 * (1 + math.cos(math.pi * min(k, steps) / steps)))
    history, best, step = [], -float("inf"), 0
    rng = np.random.default_rng(args.seed)
    t1 = time.perf_counter()
    for epoch in range(args.epochs):
        model.train()
        for idx in np.array_split(rng.permutation(args.frames), math.ceil(args.frames / args.batch)):
            pred = model(y[idx])
            loss = loss_fn(pred.flatten(0, 1), x[idx].float().flatten(0, 1))
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            step += 1
        model.eval()
        with torch.no_grad():
            val = plane_psnr(torch.cat([model(y_val[i:i + 16]) for i in range(0, len(y_val), 16)]), x_val.float())
        history.append({"epoch": epoch + 1, "step": step, "loss": round(float(loss.detach()), 4), "val_psnr_vs_teacher": round(val, 3),
                        "seconds": round(time.perf_counter() - t1, 1)})
        print(json.dumps(history[-1]), flush=True)
        if val > best:
            best = val
            save_checkpoint(out / "checkpoints" / "best.ckpt",
                            {"model_config": model.config(), "model": model.state_dict(),
                             "progress": {"epoch": epoch + 1, "step": step}, "history": history,
                             "teacher": str(args.teacher)})
    record = export_checkpoint(out / "checkpoints" / "best.ckpt", out / "focal.onnx")
    metrics = {"teacher": str(args.teacher), "shears": shears.tolist(), "model_shear": s_m, "width": args.width,
               "stem_kernel": args.stem_kernel,
               "frames": args.frames, "val_frames": args.val, "epochs": args.epochs, "batch": args.batch,
               "lr": args.lr, "seed": args.seed, "threads": args.threads,
               "best_val_psnr_vs_teacher": round(best, 3), "history": history,
               "render_s": round(t_render, 1), "teacher_s": round(t_teacher, 1),
               "train_s": round(time.perf_counter() - t1, 1), "onnx_max_abs_diff": record["max_abs_diff"]}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return metrics


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lift_dl.lightfield.distil", description=__doc__.split("\n")[0])
    p.add_argument("--teacher", required=True, help="the single-plane DANN's .onnx (in its training run folder)")
    p.add_argument("--config", help="the teacher run's .hydra/config.yaml (default: next to --teacher)")
    p.add_argument("--calibration", required=True, help="the camera's Calib_Res .mat")
    p.add_argument("--output", required=True, help="run folder for checkpoints/, focal.onnx, metrics.json")
    p.add_argument("--planes", type=int, default=7, help="planes over the calibrated range (lift depth's default: 7)")
    p.add_argument("--shears", help="the planes instead, a:b:step or a list (as lift depth --shears)")
    p.add_argument("--sensor-length", type=int, default=1344)
    p.add_argument("--width", type=int, default=8, help="U-net base width")
    p.add_argument("--stem-kernel", type=int, default=3, help="the U-net's first convolution, 3 or 1 (1: a per-pixel "
                   "mix of the planes' unshuffled channels, about 40 %% less U-net CPU)")
    p.add_argument("--frames", type=int, default=2400)
    p.add_argument("--val", type=int, default=64)
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.stem_kernel < 1 or args.stem_kernel % 2 == 0:
        raise SystemExit(f"--stem-kernel must be a positive odd integer, got {args.stem_kernel}")
    for flag, v in (("--planes", args.planes - 1), ("--width", args.width), ("--frames", args.frames),
                    ("--val", args.val), ("--epochs", args.epochs), ("--batch", args.batch), ("--threads", args.threads)):
        if v < 1:
            raise SystemExit(f"{flag} is too small ({'at least 2' if flag == '--planes' else 'at least 1'})")
    torch.set_num_threads(args.threads)
    print(json.dumps(distil(args)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
