"""Regularisers for FISTA: isotropic total variation (prox by Beck-Teboulle FGP)
and L1, with an optional nonnegativity constraint folded into the prox.

All functions act on the last two dims (..., N, N) and batch over the rest. The
FGP loop works in preallocated buffers (no temporaries per iteration) and folds its
scalings into the additions: on CPU it is memory bound, so every pass over the images
counts, and callers should hand it cache-sized blocks of frames. The fields
(..., 2, N, N) it allocates follow the layout of the images: a frames-last block
(:func:`lift_dl.operator.frames_last`) stays frames-last throughout.
"""
from __future__ import annotations

import torch


def _new_field(x: torch.Tensor) -> torch.Tensor:
    """An uninitialised (..., 2, N, N) field for images ``x`` (..., N, N): frames-last
    (frame index innermost in memory) when ``x`` is a frames-last (F, N, N), else contiguous."""
    if x.dim() == 3 and x.shape[0] > 1 and x.stride(0) == 1:
        return x.new_empty(2, *x.shape[-2:], x.shape[0]).permute(3, 0, 1, 2)
    return x.new_empty(*x.shape[:-2], 2, *x.shape[-2:])


def gradient(x: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Forward differences with Neumann boundary. (..., N, N) -> (..., 2, N, N)
    (rows, then columns; the last difference along each axis is 0)."""
    g = _new_field(x) if out is None else out
    torch.sub(x[..., 1:, :], x[..., :-1, :], out=g[..., 0, :-1, :])
    g[..., 0, -1, :] = 0
    torch.sub(x[..., :, 1:], x[..., :, :-1], out=g[..., 1, :, :-1])
    g[..., 1, :, -1] = 0
    return g


def gradient_adjoint(p: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Exact transpose of :func:`gradient` (minus the divergence). (..., 2, N, N) -> (..., N, N)."""
    o = p.new_zeros(p.shape[:-3] + p.shape[-2:]) if out is None else out.zero_()
    return _add_gradient_adjoint(o, p, 1.0)


def _add_gradient_adjoint(o: torch.Tensor, p: torch.Tensor, alpha: float) -> torch.Tensor:
    """``o += alpha * gradient_adjoint(p)`` in place, four passes (the last row of p's row
    component and the last column of its column component do not enter)."""
    pr, pc = p[..., 0, :-1, :], p[..., 1, :, :-1]
    o[..., :-1, :].add_(pr, alpha=-alpha)
    o[..., 1:, :].add_(pr, alpha=alpha)
    o[..., :, :-1].add_(pc, alpha=-alpha)
    o[..., :, 1:].add_(pc, alpha=alpha)
    return o


def _magnitude(g: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Pixel-wise |g| of a field, (..., 2, N, N) -> (..., N, N), as sqrt(a*a + b*b): about 20 %
    faster than torch.hypot, and the fields here (unit-ball duals plus bounded gradient
    steps, differences of finite images) are far from overflow."""
    a, b = g[..., 0, :, :], g[..., 1, :, :]
    return (torch.mul(a, a) if out is None else torch.mul(a, a, out=out)).addcmul_(b, b).sqrt_()


def tv_norm(x: torch.Tensor) -> torch.Tensor:
    """Isotropic TV, sum over pixels of |grad x|. (..., N, N) -> (...)."""
    return _magnitude(gradient(x)).sum((-1, -2))


def _differences(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`gradient` out of place (pads and subtractions: differentiable, exports to ONNX):
    (..., N, N) -> its row and column components, each (..., N, N)."""
    pad = torch.nn.functional.pad
    return pad(x[..., 1:, :] - x[..., :-1, :], (0, 0, 0, 1)), pad(x[..., :, 1:] - x[..., :, :-1], (0, 1))


def _differences_adjoint(pr: torch.Tensor, pc: torch.Tensor) -> torch.Tensor:
    """:func:`gradient_adjoint` out of place, of a field's row and column components (..., N, N) each
    (the last row of ``pr`` and the last column of ``pc`` do not enter). -> (..., N, N)."""
    pad = torch.nn.functional.pad
    pr, pc = pr[..., :-1, :], pc[..., :, :-1]
    return pad(pr, (0, 0, 1, 0)) - pad(pr, (0, 0, 0, 1)) + pad(pc, (1, 0)) - pad(pc, (0, 1))


def smooth_tv_gradient(x: torch.Tensor, eps: float) -> torch.Tensor:
    """The gradient of the smoothed TV, sum over pixels of sqrt(|grad x|^2 + eps^2):
    ``gradient_adjoint(g / sqrt(|g|^2 + eps^2))`` with ``g = gradient(x)``, out of place, so it
    is differentiable and exports to ONNX (pads, subtractions, sqrt; no in-place writes).
    (..., N, N) -> (..., N, N)."""
    gr, gc = _differences(x)
    norm = (gr * gr + gc * gc + eps * eps).sqrt()
    return _differences_adjoint(gr / norm, gc / norm)


def weighted_prox_tv(z: torch.Tensor, weight: torch.Tensor, n_iter: int) -> torch.Tensor:
    """argmin_x 0.5 |x - z|^2 + sum over pixels of weight * |grad x|, by ``n_iter`` FGP iterations
    (:func:`prox_tv`'s, without the nonnegativity, from a zero dual) with the dual clipped to
    |p| <= weight pixel by pixel; out of place (pads, Max, Sqrt, Div), so it is differentiable, also in
    ``weight``, and exports to ONNX. A constant weight tau gives ``prox_tv(z, tau, n_iter, nonneg=False)``.
    z (..., N, N), weight >= 0 broadcastable to it -> (..., N, N)."""
    if n_iter < 1:
        raise ValueError(f"weighted_prox_tv needs n_iter >= 1, got {n_iter!r}")
    w2 = (weight * weight).clamp_min(1e-30)           # > 0: no 0 / 0 where the weight is 0

    def project(qr, qc):                              # q * w / max(w, |q|), at |q| = 0 too (finite gradient)
        scale = weight / torch.maximum(w2, qr * qr + qc * qc).sqrt()
        return qr * scale, qc * scale

    pr, pc = project(*(g / 8.0 for g in _differences(z)))    # the first iteration, from p = 0
    rr, rc, t = pr, pc, (1.0 + 5.0 ** 0.5) / 2.0
    for _ in range(n_iter - 1):
        gr, gc = _differences(z - _differences_adjoint(rr, rc))
        qr, qc = project(rr + gr / 8.0, rc + gc / 8.0)
        t_next = (1.0 + (1.0 + 4.0 * t * t) ** 0.5) / 2.0
        beta = (t - 1.0) / t_next
        rr, rc = qr + beta * (qr - pr), qc + beta * (qc - pc)
        pr, pc, t = qr, qc, t_next
    return z - _differences_adjoint(pr, pc)


def l1_norm(x: torch.Tensor) -> torch.Tensor:
    """Sum of |x| over the last two dims. (..., N, N) -> (...)."""
    return x.abs().sum((-1, -2))


def prox_l1(z: torch.Tensor, tau: float, nonneg: bool = True) -> torch.Tensor:
    """argmin_x 0.5 |x - z|^2 + tau |x|_1 (and x >= 0 if ``nonneg``)."""
    if nonneg:
        return (z - tau).clamp_min(0)
    return torch.sign(z) * (z.abs() - tau).clamp_min(0)


def prox_tv(z: torch.Tensor, tau: float, n_iter: int = 10, nonneg: bool = True,
            dual: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """argmin_x 0.5 |x - z|^2 + tau TV(x) (and x >= 0 if ``nonneg``) by FGP
    (Beck & Teboulle 2009, fast gradient projection on the dual).

    Args:
        z: images (..., N, N).
        tau: TV weight (>= 0).
        n_iter: dual iterations.
        nonneg: project onto x >= 0.
        dual: warm start for the dual field (..., 2, N, N), e.g. the one returned by the
            previous call inside an outer FISTA loop (not modified).

    Returns:
        ``(x, dual)``: the prox and the dual field (pixel-wise in the unit ball).
    """
    shape = (*z.shape[:-2], 2, *z.shape[-2:])
    if dual is not None and tuple(dual.shape) != shape:
        raise ValueError(f"dual must have shape {shape}, got {tuple(dual.shape)}")
    if tau <= 0:
        return (z.clamp_min(0) if nonneg else z.clone()), (_new_field(z).zero_() if dual is None else dual)
    p = _new_field(z).zero_() if dual is None else dual    # read, never written: the caller's dual
    r, scratch = p.clone(), torch.empty_like(p)
    u, radius = torch.empty_like(z), torch.empty_like(z)
    step, t = 1.0 / (8.0 * tau), 1.0                      # |grad|^2 <= 8 in 2D

    def primal(dual_field, out):                          # clip(z - tau * grad^T dual)
        _add_gradient_adjoint(out.copy_(z), dual_field, -tau)
        return out.clamp_(min=0) if nonneg else out

    for _ in range(n_iter):
        q = gradient(primal(r, u), out=scratch)
        torch.add(r, q, alpha=step, out=q)                # q = r + step * grad(u)
        q.div_(_magnitude(q, out=radius).clamp_(min=1.0).unsqueeze(-3))
        t_next = (1.0 + (1.0 + 4.0 * t * t) ** 0.5) / 2.0
        torch.lerp(q, p, -(t - 1.0) / t_next, out=r)      # r = q + (t-1)/t_next (q - p)
        p, scratch, t = q, (torch.empty_like(r) if p is dual else p), t_next
    return primal(p, u), p
