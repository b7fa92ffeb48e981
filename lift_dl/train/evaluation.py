"""Scoring reconstructions: DANN, FISTA-TV (weight tuned on validation data) and FBP.

Every method's output is clamped to [0, 1] (the range of the ground truth) before
PSNR and SSIM; ``ms_per_frame`` is wall time per frame over the whole split,
processed in batches, after one warm-up batch.
"""
from __future__ import annotations

import math
import time
from typing import Callable, Sequence

import torch
from tqdm.auto import tqdm

from ..metrics import psnr, ssim
from ..operator import LiftOperator
from ..recon import fbp, fista


def score(pred: torch.Tensor, target: torch.Tensor) -> dict[str, float]:
    """Mean PSNR (dB) and SSIM of ``pred`` clamped to [0, 1] against ``target``, (M, N, N) each."""
    pred = pred.detach().to(torch.float64).cpu().clamp(0.0, 1.0)
    target = target.detach().to(torch.float64).cpu()
    return {"psnr": float(psnr(pred, target).mean()), "ssim": float(ssim(pred, target).mean())}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed_batches(fn: Callable[[torch.Tensor], torch.Tensor], y: torch.Tensor, batch_size: int,
                  device: torch.device, desc: str = "", progress: bool = False) -> tuple[torch.Tensor, float]:
    """``fn`` over ``y`` in batches on ``device``: (outputs on CPU, ms per frame)."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    chunks = list(torch.split(y, batch_size))
    with torch.no_grad():
        fn(chunks[0].to(device))  # warm-up: caches, kernels, allocator
        _sync(device)
        outs, elapsed = [], 0.0
        for chunk in tqdm(chunks, desc=desc, disable=not progress, leave=False):
            chunk = chunk.to(device)
            _sync(device)
            start = time.perf_counter()
            out = fn(chunk)
            _sync(device)
            elapsed += time.perf_counter() - start
            outs.append(out.cpu())
    return torch.cat(outs), 1000.0 * elapsed / y.shape[0]


def evaluate_model(model: torch.nn.Module, y: torch.Tensor, x: torch.Tensor, batch_size: int = 64,
                   device: torch.device | str = "cpu", progress: bool = False) -> dict[str, float]:
    """PSNR, SSIM and ms per frame of a model (eval mode) on measurements ``y`` with truth ``x``."""
    device = torch.device(device)
    was_training = model.training
    model.eval()
    try:
        pred, ms = timed_batches(model, y, batch_size, device, "dann", progress)
    finally:
        model.train(was_training)
    return {**score(pred, x), "ms_per_frame": ms}


def evaluate_fbp(op: LiftOperator, y: torch.Tensor, x: torch.Tensor, batch_size: int = 64,
                 progress: bool = False) -> dict[str, float]:
    pred, ms = timed_batches(lambda b: fbp(op, b), y, batch_size, torch.device("cpu"), "fbp", progress)
    return {**score(pred, x), "ms_per_frame": ms}


def evaluate_fista(op: LiftOperator, y: torch.Tensor, x: torch.Tensor, weight: float, max_iter: int = 500,
                   tol: float = 1e-4, batch_size: int = 64, progress: bool = False) -> dict[str, float]:
    """FISTA-TV at ``weight``, each frame iterated until its relative change is below ``tol``."""
    iters: list[torch.Tensor] = []

    def run(b):
        out, info = fista(op, b, reg="tv", weight=weight, max_iter=max_iter, tol=tol)
        iters.append(info.iterations)
        return out

    pred, ms = timed_batches(run, y, batch_size, torch.device("cpu"), "fista", progress)
    counted = torch.cat(iters[1:]).double()  # the first entry is the warm-up batch
    return {**score(pred, x), "ms_per_frame": ms, "weight": float(weight),
            "mean_iterations": float(counted.mean()), "max_iterations": int(counted.max())}


def tune_fista(op: LiftOperator, y: torch.Tensor, x: torch.Tensor, weights: Sequence[float],
               max_iter: int = 500, tol: float = 1e-4, progress: bool = False) -> tuple[float, dict[str, float]]:
    """The TV weight of ``weights`` with the best mean PSNR on (``y``, ``x``): (weight, {weight: psnr})."""
    weights = [float(w) for w in weights]
    if not weights or not all(math.isfinite(w) and w >= 0 for w in weights):
        raise ValueError(f"fista weights must be a non-empty list of finite values >= 0, got {weights}")
    table = {}
    for w in tqdm(weights, desc="tune fista", disable=not progress, leave=False):
        with torch.no_grad():
            out, _ = fista(op, y, reg="tv", weight=w, max_iter=max_iter, tol=tol)
        table[repr(w)] = score(out, x)["psnr"]
    best = max(weights, key=lambda w: table[repr(w)])
    return best, table
