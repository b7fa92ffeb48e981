"""FBP, FISTA, the regularisers and Richardson-Lucy: shapes, batching, errors, quality."""
import math

import numpy as np
import pytest
import scipy.signal
import torch
from skimage.restoration import denoise_tv_chambolle

from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator
from lift_dl.phantoms import ellipse_projections, rasterize_ellipses, shepp_logan_ellipses
from lift_dl.recon import (PsfBlur, angular_weights, blur, data_scale, fbp, fista, gradient,
                           gradient_adjoint, prox_l1, prox_tv, ramp_filter, ramp_kernel,
                           richardson_lucy, smooth_tv_gradient, tv_norm, weighted_prox_tv)


def op_for(name="lift7_limited", n=32, **fields):
    return LiftOperator(LiftGeometry.preset(name, image_size=n, **fields))


def phantom(n, dtype=torch.float64):
    return torch.tensor(rasterize_ellipses(shepp_logan_ellipses(n), n), dtype=dtype)


def psnr(x, ref):
    return 10 * math.log10(float(ref.max() - ref.min()) ** 2 / float((x - ref).pow(2).mean()))


def disk(n, radius):
    return np.array([[1.0, radius, radius, 0.0, 0.0, 0.0]])


# ---------------------------------------------------------------------- FBP
def test_ramp_kernel_values():
    h = ramp_kernel(4)
    assert h.shape == (7,)
    k = np.arange(-3, 4)
    ref = np.zeros(7)
    odd = k % 2 == 1
    ref[odd] = -1 / (np.pi * k[odd]) ** 2
    ref[3] = 0.25
    np.testing.assert_allclose(h.numpy(), ref)


def test_ramp_filter_is_linear_convolution():
    y = torch.randn(3, 5, 37, dtype=torch.float64)
    h = ramp_kernel(37).numpy()
    ref = np.apply_along_axis(lambda v: np.convolve(v, h)[36:36 + 37], -1, y.numpy())
    np.testing.assert_allclose(ramp_filter(y).numpy(), ref, atol=1e-12)


def test_angular_weights():
    uni = np.deg2rad(np.arange(12) * 15.0)
    np.testing.assert_allclose(angular_weights(uni), np.full(12, np.pi / 12))
    # a limited set: the missing wedge is capped at the median gap, so all views get 15 deg
    lim = LiftGeometry.preset("lift7_limited", image_size=16).view_angles()
    np.testing.assert_allclose(angular_weights(lim), np.full(7, np.deg2rad(15.0)))
    # non-uniform: gaps 10, 30, 140 (capped to the median 30) deg
    w = angular_weights(np.deg2rad([0.0, 10.0, 40.0]))
    np.testing.assert_allclose(np.rad2deg(w), [(30 + 10) / 2, (10 + 30) / 2, (30 + 30) / 2])
    # period pi and order do not matter; a single view stands for the whole half circle
    np.testing.assert_allclose(angular_weights(np.deg2rad([40.0, 190.0, 0.0])), w[[2, 1, 0]])
    np.testing.assert_allclose(angular_weights(np.array([0.3])), [np.pi])


def test_fbp_disk_absolute_scale():
    n = 64
    op = op_for("uniform", n, n_views=180, angle_range=(0.0, 180.0), resampling=False)
    e = disk(n, n / 4)
    for y in (op.A(torch.tensor(rasterize_ellipses(e, n))), torch.tensor(ellipse_projections(e, op.geometry))):
        x = fbp(op, y)
        assert abs(float(x[28:36, 28:36].mean()) - 1.0) < 0.01
        assert abs(float(x[:4, :4].mean())) < 0.01


def test_fbp_per_view_spacing_and_shifts():
    """Resampled views (signed dt = cos theta, per view) and shifted views reconstruct a
    smooth scene like an ideal detector does (sharp edges differ: finer bins resolve more)."""
    n, angles = 64, dict(n_views=48, angle_range=(-80.0, 80.0))
    c = np.arange(n) - (n - 1) / 2
    x = torch.tensor(np.exp(-(c[:, None] ** 2 + (c[None, :] - 6) ** 2) / (2 * 8.0 ** 2)))
    ideal = op_for("uniform", n, resampling=False, **angles)
    ref = fbp(ideal, ideal.A(x))
    shifts = tuple(np.random.default_rng(0).uniform(-2, 2, 48))
    for fields in ({"resampling": True}, {"resampling": True, "shifts": shifts}):
        op = op_for("uniform", n, **angles, **fields)
        assert float((fbp(op, op.A(x)) - ref).norm() / ref.norm()) < 0.01


def test_fbp_shapes_batching_dtypes():
    op = op_for()
    y = op.A(torch.rand(2, 3, 32, 32, dtype=torch.float64))
    x = fbp(op, y)
    assert x.shape == (2, 3, 32, 32) and x.dtype == torch.float64
    torch.testing.assert_close(x[1, 2], fbp(op, y[1, 2]))
    assert fbp(op, y.float()).dtype == torch.float32
    assert fbp(op, torch.zeros(op.data_shape, dtype=torch.int64)).dtype == torch.float32


def test_fbp_errors():
    op = op_for()
    with pytest.raises(ValueError, match="must end in shape"):
        fbp(op, torch.zeros(7, 10))
    y = torch.zeros(3, *op.data_shape)
    y[1, 0, 0] = math.inf
    with pytest.raises(ValueError, match="frame 1 contains NaN or Inf"):
        fbp(op, y)
    with pytest.raises(TypeError, match="LiftOperator"):
        fbp(op.geometry, y)


# -------------------------------------------------------------- regularisers
def test_gradient_adjoint_is_transpose():
    x = torch.randn(2, 9, 9, dtype=torch.float64)
    p = torch.randn(2, 2, 9, 9, dtype=torch.float64)
    lhs, rhs = (gradient(x) * p).sum(), (x * gradient_adjoint(p)).sum()
    assert abs(float(lhs - rhs)) < 1e-12 * float(x.norm() * p.norm())


def test_smooth_tv_gradient_is_the_gradient_of_the_smoothed_tv():
    x = torch.randn(2, 9, 9, dtype=torch.float64, requires_grad=True)
    g = gradient(x.detach())
    field = g / (g.pow(2).sum(-3, keepdim=True) + 0.3 ** 2).sqrt()
    torch.testing.assert_close(smooth_tv_gradient(x.detach(), 0.3), gradient_adjoint(field), rtol=0, atol=1e-12)
    pad = torch.nn.functional.pad
    tv = (pad(torch.diff(x, dim=-2), (0, 0, 0, 1)).pow(2) + pad(torch.diff(x, dim=-1), (0, 1)).pow(2)
          + 0.3 ** 2).sqrt().sum()
    (grad,) = torch.autograd.grad(tv, x)
    torch.testing.assert_close(smooth_tv_gradient(x.detach(), 0.3), grad, rtol=0, atol=1e-12)
    assert float(smooth_tv_gradient(torch.full((5, 5), 2.0), 0.1).abs().max()) == 0.0   # flat: no pull


def test_tv_norm_of_an_edge():
    x = torch.zeros(2, 10, 10)
    x[0, :, 5:] = 2.0                       # one vertical edge of height 10, jump 2
    x[1, 3, 3] = 1.0                        # a single pixel: |(-1, -1)| + 1 + 1 = sqrt 2 + 2
    torch.testing.assert_close(tv_norm(x), torch.tensor([20.0, 2 + math.sqrt(2)]))


def test_prox_tv_matches_chambolle_and_is_nonnegative():
    rng = np.random.default_rng(0)
    z = np.zeros((24, 24))
    z[6:18, 8:20] = 1.0
    z += 0.3 * rng.standard_normal(z.shape)
    x, dual = prox_tv(torch.tensor(z), 0.2, n_iter=2000, nonneg=False)
    ref = denoise_tv_chambolle(z, weight=0.2, eps=1e-10, max_num_iter=5000)
    assert np.abs(x.numpy() - ref).max() < 1e-3
    assert dual.shape == (2, 24, 24) and float(dual.pow(2).sum(0).sqrt().max()) <= 1 + 1e-12
    xp, _ = prox_tv(torch.tensor(z), 0.2, n_iter=50)
    assert float(xp.min()) >= 0
    torch.testing.assert_close(prox_tv(torch.tensor(z), 0.0)[0], torch.tensor(z).clamp_min(0))
    with pytest.raises(ValueError, match="dual must have shape"):
        prox_tv(torch.tensor(z), 0.1, dual=torch.zeros(24, 24))


def test_weighted_prox_tv_is_prox_tv_at_a_constant_weight_and_splits_where_the_weight_is_zero():
    """float64: a constant weight gives prox_tv's FGP iterates exactly; on a step image (left 4 columns 0,
    right 4 columns 1, 8 x 8) with weight w the converged prox raises the left region by w / 4 and lowers
    the right by w / 4; a zero weight on column 1 cuts the left region there, so only its columns 2-3 rise,
    by w / 2 (the TV of a region's boundary spread over its area); the result is differentiable in the weight."""
    z = torch.rand(2, 12, 12, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    for n in (1, 2, 7):
        torch.testing.assert_close(weighted_prox_tv(z, torch.full_like(z, 0.15), n),
                                   prox_tv(z, 0.15, n_iter=n, nonneg=False)[0], rtol=0, atol=1e-14)
    step = torch.zeros(8, 8, dtype=torch.float64)
    step[:, 4:] = 1.0
    w = torch.full_like(step, 0.2)
    want = step + torch.tensor([0.05] * 4 + [-0.05] * 4, dtype=torch.float64)
    torch.testing.assert_close(weighted_prox_tv(step, w, 3000), want, rtol=0, atol=1e-6)
    w[:, 1] = 0.0
    want = step + torch.tensor([0, 0, 0.1, 0.1] + [-0.05] * 4, dtype=torch.float64)
    torch.testing.assert_close(weighted_prox_tv(step, w, 3000), want, rtol=0, atol=1e-6)
    torch.testing.assert_close(weighted_prox_tv(step, torch.zeros_like(step), 4), step, rtol=0, atol=0)
    weight = torch.full((1, 6, 6), 0.1, dtype=torch.float64).add(0.05 * torch.rand(1, 6, 6, dtype=torch.float64))
    assert torch.autograd.gradcheck(lambda wt: weighted_prox_tv(z[:1, :6, :6], wt, 4), (weight.requires_grad_(),))
    with pytest.raises(ValueError, match="n_iter >= 1"):
        weighted_prox_tv(step, w, 0)


def test_prox_l1():
    z = torch.tensor([-2.0, -0.5, 0.2, 1.5])
    torch.testing.assert_close(prox_l1(z, 0.5), torch.tensor([0.0, 0.0, 0.0, 1.0]))
    torch.testing.assert_close(prox_l1(z, 0.5, nonneg=False), torch.tensor([-1.5, 0.0, 0.0, 1.0]))


# -------------------------------------------------------------------- FISTA
def test_fista_shapes_and_info():
    op = op_for()
    y = op.A(torch.rand(2, 3, 32, 32))
    x, info = fista(op, y, max_iter=7, tol=0)
    assert x.shape == (2, 3, 32, 32) and x.dtype == torch.float32
    assert info.iterations.shape == (2, 3) and bool((info.iterations == 7).all())
    assert info.objective.shape == (2, 3, 7) and info.time_per_iter.shape == (7,)
    assert info.scale.shape == (2, 3) and info.converged.shape == (2, 3)
    assert bool((info.time_per_iter > 0).all())
    x1, info1 = fista(op, y[0, 0], max_iter=7, tol=0)
    assert x1.shape == (32, 32) and info1.iterations.shape == () and info1.objective.shape == (7,)


def test_fista_batched_equals_per_frame_with_own_convergence():
    op = op_for()
    base = op.A(phantom(32))
    y = torch.stack([base, 0.01 * op.A(phantom(32).flip(-1)), torch.zeros_like(base), 300 * base])
    x, info = fista(op, y, max_iter=200, tol=1e-4)
    for i in range(4):
        xi, infoi = fista(op, y[i], max_iter=200, tol=1e-4)
        torch.testing.assert_close(x[i], xi, rtol=1e-5, atol=1e-7 * float(xi.abs().max() + 1e-30))
        assert int(info.iterations[i]) == int(infoi.iterations)
    assert len(set(info.iterations.tolist())) > 1             # frames stopped at their own time
    # a stopped frame no longer changes: its objective stays at its last value
    k = int(info.iterations[2])
    assert bool((info.objective[2, k:] == info.objective[2, k - 1]).all())
    assert bool((x[2] == 0).all())
    torch.testing.assert_close(x[3], 300 * x[0], rtol=1e-4, atol=1e-4)   # brightness-free weight


def test_fista_tv_beats_fbp():
    n = 64
    op = op_for("lift7_full", n)
    x = phantom(n, torch.float32)
    y = op.A(x)
    p_fbp = psnr(fbp(op, y), x)
    p_tv = psnr(fista(op, y, reg="tv", weight=1e-3, max_iter=200)[0], x)
    assert p_tv > p_fbp + 5


def test_fista_l1_and_none():
    op = op_for()
    y = op.A(phantom(32))
    for reg in ("l1", None):
        x, info = fista(op, y, reg=reg, weight=1e-3, max_iter=100)
        assert bool(torch.isfinite(x).all()) and float(x.min()) >= 0
        assert float(info.objective[-1]) < float(info.objective[0])
    x, _ = fista(op, y - 2 * op.A(torch.ones(32, 32, dtype=torch.float64)), reg=None, nonneg=False, max_iter=50)
    assert float(x.min()) < 0


def test_fista_warm_start():
    op = op_for()
    y = op.A(phantom(32))
    x, info = fista(op, y, max_iter=60, tol=0)
    x2, info2 = fista(op, y, max_iter=5, tol=0, x0=x)
    assert float(info2.objective[0]) <= float(info.objective[-1]) * 1.01
    cold, _ = fista(op, y, max_iter=5, tol=0)
    assert float((x2 - x).norm()) < float((cold - x).norm()) / 5
    with pytest.raises(ValueError, match="x0 must end in shape"):
        fista(op, y, x0=torch.zeros(16, 16))


def test_data_scale_is_homogeneous_and_zero_only_for_zero_frames():
    op = op_for()
    y = op.A(phantom(32))
    s = data_scale(op, torch.stack([y, 5 * y, -y, 0 * y]))
    torch.testing.assert_close(s[:3], torch.stack([s[0], 5 * s[0], s[0]]))
    assert float(s[0]) > 0 and float(s[3]) == 0


@pytest.mark.parametrize("kwargs, match", [
    ({"reg": "tikhonov"}, "reg must be one of"), ({"weight": -1.0}, "weight must be finite"),
    ({"weight": math.nan}, "weight must be finite"), ({"max_iter": 0}, "max_iter must be a positive"),
    ({"tol": -1.0}, "tol must be finite"), ({"tv_iter": 0}, "tv_iter must be a positive")])
def test_fista_argument_errors(kwargs, match):
    op = op_for()
    with pytest.raises(ValueError, match=match):
        fista(op, torch.zeros(op.data_shape), **kwargs)


def test_fista_nan_names_frame():
    op = op_for()
    y = torch.zeros(2, 3, *op.data_shape)
    y[1, 2, 4, 4] = math.nan
    with pytest.raises(ValueError, match=r"frame \(1, 2\) contains NaN or Inf"):
        fista(op, y)
    with pytest.raises(ValueError, match="must end in shape"):
        fista(op, torch.zeros(3, 5))


# ------------------------------------------------------------ Richardson-Lucy
@pytest.mark.parametrize("size", [(5, 5), (4, 6), (1, 1), (16, 16)])
def test_blur_matches_scipy_and_transpose(size):
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(2, 16, 16, generator=gen, dtype=torch.float64)
    psf = torch.rand(*size, generator=gen, dtype=torch.float64)
    ref = scipy.signal.fftconvolve(x[1].numpy(), (psf / psf.sum()).numpy(), mode="same")
    np.testing.assert_allclose(blur(x, psf)[1].numpy(), ref, atol=1e-12)
    op, r = PsfBlur(psf / psf.sum(), (16, 16)), torch.rand(2, 16, 16, generator=gen, dtype=torch.float64)
    assert abs(float((op(x) * r).sum() - (x * op.transpose(r)).sum())) < 1e-12


def gaussian_psf(size, sigma):
    c = np.arange(size) - (size - 1) / 2
    g = np.exp(-(c[:, None] ** 2 + c[None, :] ** 2) / (2 * sigma ** 2))
    return torch.tensor(g / g.sum())


def test_richardson_lucy_sharpens_and_batches():
    x = torch.zeros(3, 32, 32, dtype=torch.float64)
    x[0, 10, 10] = x[0, 20, 14] = 1.0
    x[1, 8:24, 12:18] = 0.5
    x[2] = phantom(32)
    psf = gaussian_psf(9, 1.5)
    b = blur(x, psf)
    u = richardson_lucy(b, psf, n_iter=30)
    for i in range(3):
        assert float((u[i] - x[i]).norm()) < 0.8 * float((b[i] - x[i]).norm())
        torch.testing.assert_close(u[i], richardson_lucy(b[i], psf, n_iter=30))
    assert float(u.min()) >= 0
    torch.testing.assert_close(richardson_lucy(b, torch.ones(1, 1)), b, rtol=0, atol=1e-5)  # delta: identity up to eps
    even = richardson_lucy(b, gaussian_psf(8, 1.5), n_iter=5)
    assert even.shape == b.shape and bool(torch.isfinite(even).all())


def test_richardson_lucy_zeros_are_safe():
    psf = torch.zeros(5, 5)
    psf[2, :] = 1.0                                   # a line PSF: mostly zeros
    img = torch.zeros(3, 16, 16)
    img[0, 4:8, 4:8] = 1.0
    img[2] = -torch.rand(16, 16)                      # background-subtracted: negatives clip to 0
    u = richardson_lucy(img, psf, n_iter=20)
    assert bool(torch.isfinite(u).all()) and float(u.min()) >= 0
    assert bool((u[1] == 0).all()) and bool((u[2] == 0).all())
    assert abs(float(u[0].sum()) - float(img[0].sum())) < 0.05 * float(img[0].sum())


@pytest.mark.parametrize("psf, match", [
    (torch.ones(17, 17), "must fit the image"), (-torch.ones(3, 3), "nonnegative"),
    (torch.zeros(3, 3), "positive sum"), (torch.ones(3, 3, 3), "2D array"),
    (torch.full((3, 3), math.nan), "psf contains NaN")])
def test_richardson_lucy_errors(psf, match):
    with pytest.raises(ValueError, match=match):
        richardson_lucy(torch.ones(16, 16), psf)


def test_richardson_lucy_nan_and_args():
    img = torch.ones(4, 16, 16)
    img[3, 2, 2] = math.nan
    with pytest.raises(ValueError, match="image frame 3 contains NaN"):
        richardson_lucy(img, torch.ones(3, 3))
    with pytest.raises(ValueError, match="n_iter"):
        richardson_lucy(torch.ones(16, 16), torch.ones(3, 3), n_iter=-1)
    with pytest.raises(ValueError, match="at least 2 dims"):
        richardson_lucy(torch.ones(16), torch.ones(1, 1))
