"""Regularisers for FISTA: isotropic total variation (prox by Beck-Teboulle FGP)
and L1, with an optional nonnegativity constraint folded into the prox.

All functions act on the last two dims (..., N, N) and batch over the rest. The
FGP loop works in preallocated buffers (no temporaries per iteration): on CPU it is
memory bound, so callers should hand it cache-sized blocks of frames.
"""
from __future__ import annotations

import torch


def gradient(x: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Forward differences with Neumann boundary. (..., N, N) -> (..., 2, N, N)
    (rows, then columns; the last difference along each axis is 0)."""
    g = x.new_empty(*x.shape[:-2], 2, *x.shape[-2:]) if out is None else out
    torch.sub(x[..., 1:, :], x[..., :-1, :], out=g[..., 0, :-1, :])
    g[..., 0, -1, :] = 0
    torch.sub(x[..., :, 1:], x[..., :, :-1], out=g[..., 1, :, :-1])
    g[..., 1, :, -1] = 0
    return g


def gradient_adjoint(p: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Exact transpose of :func:`gradient` (minus the divergence). (..., 2, N, N) -> (..., N, N)."""
    pr, pc = p[..., 0, :, :], p[..., 1, :, :]
    o = torch.neg(pr, out=out) if out is not None else torch.neg(pr)
    o[..., -1, :] = 0
    o[..., 1:, :] += pr[..., :-1, :]
    o -= pc
    o[..., :, -1] += pc[..., :, -1]
    o[..., :, 1:] += pc[..., :, :-1]
    return o


def tv_norm(x: torch.Tensor) -> torch.Tensor:
    """Isotropic TV, sum over pixels of |grad x|. (..., N, N) -> (...)."""
    g = gradient(x)
    return torch.hypot(g[..., 0, :, :], g[..., 1, :, :]).sum((-1, -2))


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
        return (z.clamp_min(0) if nonneg else z.clone()), (z.new_zeros(shape) if dual is None else dual)
    p = z.new_zeros(shape) if dual is None else dual.clone()
    r, scratch = p.clone(), torch.empty_like(p)
    u, radius = torch.empty_like(z), torch.empty_like(z)
    step, t = 1.0 / (8.0 * tau), 1.0                      # |grad|^2 <= 8 in 2D

    def primal(dual_field, out):                          # clip(z - tau * grad^T dual)
        gradient_adjoint(dual_field, out=out).mul_(-tau).add_(z)
        return out.clamp_(min=0) if nonneg else out

    for _ in range(n_iter):
        q = gradient(primal(r, u), out=scratch).mul_(step).add_(r)
        # |q| as sqrt(a*a + b*b): about 20 % faster than torch.hypot, and q (a unit-ball field plus a
        # bounded gradient step) is far from overflow
        torch.mul(q[..., 0, :, :], q[..., 0, :, :], out=radius).addcmul_(q[..., 1, :, :], q[..., 1, :, :]).sqrt_()
        q.div_(radius.clamp_(min=1.0).unsqueeze(-3))
        t_next = (1.0 + (1.0 + 4.0 * t * t) ** 0.5) / 2.0
        torch.lerp(q, p, -(t - 1.0) / t_next, out=r)      # r = q + (t-1)/t_next (q - p)
        p, scratch, t = q, p, t_next
    return primal(p, u), p
