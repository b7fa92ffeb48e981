"""FISTA-TV against a straightforward per-frame reference, and the one-layout (frames-last)
loop: layouts of inputs never change results, prox_tv keeps its input's layout."""
import math

import pytest
import torch

from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator, frames_last
from lift_dl.phantoms import random_ellipses, rasterize_ellipses
from lift_dl.recon import data_scale, fista, gradient, prox_tv, tv_norm


def _grad(x):                      # forward differences, Neumann: zero last row / column
    zr, zc = torch.zeros_like(x[..., :1, :]), torch.zeros_like(x[..., :, :1])
    return torch.stack([torch.cat([x.diff(dim=-2), zr], -2), torch.cat([x.diff(dim=-1), zc], -1)], -3)


def _grad_t(p):                    # exact transpose of _grad, by autograd
    x = torch.zeros(p.shape[:-3] + p.shape[-2:], dtype=p.dtype, requires_grad=True)
    return torch.autograd.grad((_grad(x) * p).sum(), x)[0]


def reference_fista_tv(op, y, weight, iters, tv_iter=2):
    """Textbook FISTA-TV (Beck & Teboulle), one frame at a time, nothing fused or batched."""
    out, lip = [], op.norm()
    for frame in y:
        s = float(data_scale(op, frame))
        yn = frame / s
        x = x_prev = torch.zeros(op.image_shape, dtype=y.dtype)
        dual = torch.zeros(2, *op.image_shape, dtype=y.dtype)
        obj = lambda v: 0.5 / lip * float((op.A(v) - yn).pow(2).sum()) + weight * float(  # noqa: E731
            _grad(v).pow(2).sum(0).sqrt().sum())
        t, f_now = 1.0, obj(x)
        for _ in range(iters):
            t_next = (1 + math.sqrt(1 + 4 * t * t)) / 2
            z = x + (t - 1) / t_next * (x - x_prev)
            v = z - op.A_adjoint(op.A(z) - yn) / lip
            p, r, tt = dual, dual.clone(), 1.0             # FGP on the dual, warm-started
            for _ in range(tv_iter):
                u = (v - weight * _grad_t(r)).clamp_min(0)
                q = r + _grad(u) / (8 * weight)
                q = q / q.pow(2).sum(0).sqrt().clamp_min(1)
                tt_next = (1 + math.sqrt(1 + 4 * tt * tt)) / 2
                r = q + (tt - 1) / tt_next * (q - p)
                p, tt = q, tt_next
            x_new, dual = (v - weight * _grad_t(p)).clamp_min(0), p
            f_new = obj(x_new)
            if f_new > f_now:
                t_next = 1.0                               # restart the momentum
            x_prev, x, t, f_now = x, x_new, t_next, f_new
        out.append(s * x)
    return torch.stack(out)


def _frames(n=32, frames=5):
    g = LiftGeometry.preset("lift7_limited", image_size=n)
    op = LiftOperator(g)
    x = torch.stack([torch.from_numpy(rasterize_ellipses(random_ellipses(n, 5, seed=k), n)) for k in range(frames)])
    gen = torch.Generator().manual_seed(1)
    return op, op.A(x) + 0.05 * torch.randn(frames, *op.data_shape, generator=gen, dtype=torch.float64)


def test_fista_tv_equals_straightforward_reference():
    op, y = _frames()
    ref = reference_fista_tv(op, y, 3e-3, 25)
    got, info = fista(op, y, reg="tv", weight=3e-3, max_iter=25, tol=0.0)
    assert bool((info.iterations == 25).all())
    torch.testing.assert_close(got, ref, rtol=1e-9, atol=1e-9 * float(ref.abs().max()))


def test_fista_results_do_not_depend_on_input_layout():
    op, y = _frames(frames=6)
    a, ia = fista(op, y, max_iter=40, tol=1e-3)
    b, ib = fista(op, frames_last(y), max_iter=40, tol=1e-3)       # a frames-last input
    assert not frames_last(y).is_contiguous()
    torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    assert torch.equal(ia.iterations, ib.iterations) and a.is_contiguous()


def test_frames_last_and_prox_keep_layout():
    x = torch.rand(5, 12, 12, dtype=torch.float64)
    fl = frames_last(x)
    assert fl.stride(0) == 1 and torch.equal(fl, x) and frames_last(fl) is fl
    one = x[:1]
    assert frames_last(one) is one                               # one frame: nothing to move
    assert gradient(fl).stride(0) == 1 and torch.equal(gradient(fl), gradient(x))
    torch.testing.assert_close(tv_norm(fl), tv_norm(x), rtol=1e-14, atol=0)
    xa, da = prox_tv(x, 0.1, n_iter=5)
    xb, db = prox_tv(fl, 0.1, n_iter=5)
    assert xb.stride(0) == 1 and db.stride(0) == 1            # stays frames-last
    torch.testing.assert_close(xa, xb, rtol=0, atol=1e-14)
    dual = da.clone()
    prox_tv(x, 0.1, n_iter=3, dual=dual)
    assert torch.equal(dual, da)                               # the warm-start dual is not written


@pytest.mark.parametrize("layout", ["first", "last"])
def test_fista_float32_matches_float64(layout):
    op, y = _frames(frames=4)
    y32 = y.float() if layout == "first" else frames_last(y.float())
    a = fista(op, y32, max_iter=30, tol=0.0)[0]
    b = fista(op, y, max_iter=30, tol=0.0)[0]
    assert a.dtype == torch.float32
    assert float((a.double() - b).abs().max() / b.abs().max()) < 1e-4
