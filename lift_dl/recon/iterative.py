"""FISTA for LIFT: data fidelity + TV / L1 / nothing, x >= 0, batched over frames.

Each frame is solved in its own units: the sinogram is divided by a robust data
scale s (:func:`data_scale`), so the normalised image is O(1) for an extended
scene, and the problem

    min_{x >= 0}  1/(2L) |A x - y/s|^2 + weight * R(x),     L = |A^T A|,

is solved with step 1 (FISTA, Beck & Teboulle 2009), momentum restarted per frame
when its objective goes up (O'Donoghue & Candes 2015). The result is ``s * x``:
outputs scale linearly with the input, and one ``weight`` serves frames of any
brightness. Frames stop, one by one, when the relative change of x drops below
``tol``; a stopped frame no longer changes.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch
from ..progress import tqdm

from ..operator import LiftOperator, frames_last
from ._checks import as_float_tensor, check_finite, check_tail
from .regularizers import l1_norm, prox_l1, prox_tv, tv_norm

REGULARIZERS = ("tv", "l1", None)
_FRAME_BLOCK = 32  # frames solved together: the FGP buffers of a block stay in cache


@dataclass
class FistaInfo:
    """What a FISTA run did. Shapes use the leading dims ``(...)`` of the input.

    Attributes:
        iterations: iterations each frame ran, (...) int64.
        converged: whether a frame met ``tol`` before ``max_iter``, (...) bool.
        objective: normalised objective after every iteration, (..., K) float64
            (K = the most iterations any frame ran; a stopped frame repeats its last value).
        time_per_iter: wall time of every iteration for the whole batch, (K,) seconds.
        scale: the data scale s of every frame, (...).
    """

    iterations: torch.Tensor
    converged: torch.Tensor
    objective: torch.Tensor
    time_per_iter: torch.Tensor
    scale: torch.Tensor


def data_scale(op: LiftOperator, y: torch.Tensor) -> torch.Tensor:
    """Robust, positively homogeneous scale of every frame: the mean of the largest
    1 % of |y| (at least one value per view) divided by N, about the brightness of a
    scene that fills the field. Zero only for an all-zero frame. (..., V, B) -> (...)."""
    flat = y.abs().reshape(*y.shape[:-2], -1)
    k = max(op.geometry.n_views, math.ceil(0.01 * flat.shape[-1]))
    return flat.topk(min(k, flat.shape[-1]), dim=-1).values.mean(-1) / op.geometry.image_size


def _regularizer(reg, nonneg: bool, tv_iter: int):
    """(prox(z, tau, dual) -> (x, dual), value(x) -> (...))."""
    if reg == "tv":
        return (lambda z, tau, dual: prox_tv(z, tau, tv_iter, nonneg, dual)), tv_norm
    if reg == "l1":
        return (lambda z, tau, dual: (prox_l1(z, tau, nonneg), dual)), l1_norm
    return (lambda z, tau, dual: ((z.clamp_min(0) if nonneg else z), dual)), (lambda x: x.new_zeros(x.shape[:-2]))


def fista(op: LiftOperator, y: torch.Tensor, reg: str | None = "tv", weight: float = 3e-3,
          max_iter: int = 100, tol: float = 1e-4, x0: torch.Tensor | None = None,
          nonneg: bool = True, tv_iter: int = 2, restart: bool = True,
          progress: bool = False) -> tuple[torch.Tensor, FistaInfo]:
    """FISTA reconstruction of a batch of sinograms.

    Args:
        op: the camera's operator.
        y: sinograms; negative values (background-subtracted data) are fine.
        reg: ``"tv"`` (isotropic), ``"l1"`` or ``None``.
        weight: regularisation weight relative to the data scale (see module doc).
        max_iter: iteration cap.
        tol: a frame stops when |x_k - x_{k-1}| <= tol |x_k| (with 0: only once it stops changing).
        x0: warm start, (..., N, N) in the units of the output (default zeros).
        nonneg: constrain x >= 0.
        tv_iter: FGP iterations per TV prox (the dual is warm-started across iterations).
        restart: reset a frame's momentum when its objective increases.
        progress: show a tqdm bar over iterations.

    Returns:
        ``(x, info)``: images (..., N, N) in the dtype of ``y`` and a :class:`FistaInfo`.

    Shape:
        y: (..., V, B) -> x: (..., N, N).
    """
    if not isinstance(op, LiftOperator):
        raise TypeError(f"fista needs a LiftOperator, got {type(op).__name__}")
    if reg not in REGULARIZERS:
        raise ValueError(f"reg must be one of {REGULARIZERS}, got {reg!r}")
    if not (math.isfinite(weight) and weight >= 0):
        raise ValueError(f"weight must be finite and >= 0, got {weight}")
    if int(max_iter) != max_iter or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter}")
    if not (math.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be finite and >= 0, got {tol}")
    if int(tv_iter) != tv_iter or tv_iter < 1:
        raise ValueError(f"tv_iter must be a positive integer, got {tv_iter}")
    y = as_float_tensor(y, "sinogram")
    check_tail(y, op.data_shape, "sinogram")
    check_finite(y, 2, "sinogram")
    lead, n = y.shape[:-2], op.geometry.image_size
    frames = y.reshape(-1, *op.data_shape)
    n_frames = frames.shape[0]
    scale = data_scale(op, frames)
    safe = torch.where(scale > 0, scale, torch.ones_like(scale))[:, None, None]
    scale = scale.cpu()
    yn = frames / safe
    if x0 is None:
        x = yn.new_zeros(n_frames, n, n)
    else:
        x0 = as_float_tensor(x0, "x0").to(dtype=y.dtype, device=y.device)
        check_tail(x0, op.image_shape, "x0")
        check_finite(x0, 2, "x0")
        x = (torch.broadcast_to(x0, (*lead, n, n)).reshape(-1, n, n) / safe).clone()
        if nonneg:
            x.clamp_(min=0)
    lip = op.norm()
    if lip <= 0:
        raise ValueError(f"the operator of geometry {op.geometry.name} is zero (norm {lip})")
    prox, value = _regularizer(reg, nonneg, int(tv_iter))
    tau = float(weight) if reg is not None else 0.0
    out = torch.empty_like(x)
    iters = torch.zeros(n_frames, dtype=torch.int64)
    converged = torch.zeros(n_frames, dtype=torch.bool)
    objectives, times = [], torch.zeros(int(max_iter), dtype=torch.float64)
    blocks = range(0, n_frames, _FRAME_BLOCK)
    with torch.no_grad(), tqdm(total=len(blocks) * int(max_iter), desc="fista", disable=not progress, leave=False) as bar:
        for i in blocks:
            sl = slice(i, i + _FRAME_BLOCK)
            out[sl], iters[sl], converged[sl], obj, dt = _solve_block(
                op, yn[sl], x[sl], lip, prox, value, tau, int(max_iter), tol, restart, bar)
            objectives.append(obj)
            times[:len(dt)] += torch.tensor(dt, dtype=torch.float64)
    k = int(iters.max())
    objective = torch.cat([torch.cat([o, o[:, -1:].expand(-1, k - o.shape[1])], 1) for o in objectives])
    info = FistaInfo(iterations=iters.reshape(lead), converged=converged.reshape(lead),
                     objective=objective.reshape(*lead, k), time_per_iter=times[:k],
                     scale=scale.reshape(lead))
    return (out * safe).reshape(*lead, n, n), info


def _solve_block(op, y, x, lip, prox, value, tau, max_iter, tol, restart, bar):
    """FISTA on one block of normalised frames (F, V, B) from x (F, N, N).

    Every tensor of the loop is frames-last (:func:`~lift_dl.operator.frames_last`), the
    layout the operator reads and writes without a copy, so no iteration transposes. Frames
    that meet ``tol`` leave the working set (one compaction when some stop, no gather per
    iteration) and keep their last x.
    Returns (x (F, N, N), iterations, converged, objective (F, K), seconds per iteration).
    """
    n_frames, dev = x.shape[0], x.device
    result = x.clone()
    y, x = frames_last(y), frames_last(x)
    ax = op.A(x)
    x_prev, ax_prev, dual = x, ax, None                  # never written in place: no copies
    live = torch.arange(n_frames, device=dev)            # the working set's frames of the block
    t = torch.ones(n_frames, dtype=torch.float64, device=dev)
    obj_now = (0.5 / lip * (ax - y).pow(2).sum((-1, -2)) + tau * value(x)).double()
    obj_all = obj_now.clone()
    iters = torch.zeros(n_frames, dtype=torch.int64, device=dev)
    converged = torch.zeros(n_frames, dtype=torch.bool, device=dev)
    objective, times = [], []
    for _ in range(max_iter):
        start = time.perf_counter()
        t_next = (1.0 + torch.sqrt(1.0 + 4.0 * t ** 2)) / 2.0
        beta = ((t - 1.0) / t_next).to(x.dtype)[:, None, None]
        z = torch.lerp(x, x_prev, -beta)                 # x + beta (x - x_prev)
        az = torch.lerp(ax, ax_prev, -beta)              # A z, by linearity
        z.sub_(op.A_adjoint(az.sub_(y)), alpha=1.0 / lip)  # gradient step on the data term
        x_new, dual = prox(z, tau, dual)
        ax_new = op.A(x_new)
        obj = (0.5 / lip * (ax_new - y).pow(2).sum((-1, -2)) + tau * value(x_new)).double()
        if restart:
            t_next = torch.where(obj > obj_now, torch.ones_like(t_next), t_next)
        change = torch.linalg.vector_norm(x_new - x, dim=(-2, -1))
        done = change <= tol * torch.linalg.vector_norm(x_new, dim=(-2, -1))
        x_prev, ax_prev, x, ax, t, obj_now = x, ax, x_new, ax_new, t_next, obj
        iters[live] += 1
        obj_all[live] = obj
        objective.append(obj_all.clone())
        times.append(time.perf_counter() - start)
        bar.update(1)
        if bool(done.any()):
            result[live[done]] = x[done]
            converged[live[done]] = True
            if bool(done.all()):
                bar.update(max_iter - len(times))
                break
            keep = (~done).nonzero().squeeze(1)
            live, t, obj_now = live[keep], t[keep], obj_now[keep]
            y, x, x_prev, ax, ax_prev = (frames_last(v[keep]) for v in (y, x, x_prev, ax, ax_prev))
            dual = None if dual is None else frames_last(dual[keep])
    result[live] = x
    return result, iters.cpu(), converged.cpu(), torch.stack(objective, 1).cpu(), times
