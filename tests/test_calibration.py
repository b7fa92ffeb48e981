"""Point-source calibration of a non-ideal camera (Supplementary Note 4, Eq. 12-13)."""
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator
from lift_dl.phantoms import rasterize_ellipses, shepp_logan_ellipses
from lift_dl.recon import blur, calibrate_point_source, estimate_shifts, fista, richardson_lucy

N = 64
POINT = (24, 40)


def gaussian_psf(size=7, sigma=1.2):
    c = np.arange(size) - (size - 1) / 2
    g = np.exp(-(c[:, None] ** 2 + c[None, :] ** 2) / (2 * sigma ** 2))
    return torch.tensor(g / g.sum())


def camera(name, seed=1):
    """(nominal geometry, true misaligned operator, true shifts, true blur)."""
    g = LiftGeometry.preset(name, image_size=N)
    shifts = np.random.default_rng(seed).uniform(-2, 2, g.n_views)
    return g, LiftOperator(replace(g, shifts=tuple(shifts))), shifts, gaussian_psf()


def point_capture(op_true, psf, point=POINT):
    spot = torch.zeros(N, N, dtype=torch.float64)
    spot[point] = 1.0
    return op_true.A(blur(spot, psf))


def psnr(x, ref):
    return 10 * math.log10(float(ref.max() - ref.min()) ** 2 / float((x - ref).pow(2).mean()))


@pytest.mark.parametrize("name", ["lift7_full", "lift7_limited"])
def test_shifts_recovered_to_a_tenth_of_a_pixel(name):
    g, op_true, shifts, psf = camera(name)
    est = estimate_shifts(g, point_capture(op_true, psf), POINT)
    assert np.abs(est - shifts).max() < 0.1
    # photon noise on a bright calibration spot does not spoil it
    cap = point_capture(op_true, psf)
    gen = torch.Generator().manual_seed(0)
    noisy = torch.poisson((cap / cap.max() * 2000).clamp_min(0), generator=gen)
    assert np.abs(estimate_shifts(g, noisy, POINT) - shifts).max() < 0.1


def test_calibrated_model_beats_uncorrected():
    g, op_true, shifts, psf = camera("lift7_full")
    cal = calibrate_point_source(g, point_capture(op_true, psf), POINT, psf_size=15)
    np.testing.assert_allclose(cal.geometry.shifts, cal.shifts)
    assert cal.geometry.angles_deg == g.angles_deg and np.abs(cal.shifts - shifts).max() < 0.1
    assert cal.psf.shape == (15, 15) and abs(float(cal.psf.sum()) - 1) < 1e-12
    assert float(cal.psf.min()) >= 0 and tuple(np.unravel_index(int(cal.psf.argmax()), (15, 15))) == (7, 7)
    x = torch.tensor(rasterize_ellipses(shepp_logan_ellipses(N), N))
    y = op_true.A(blur(x, psf))
    x_plain, _ = fista(LiftOperator(g), y, weight=1e-3, max_iter=300)
    x_shift, _ = fista(LiftOperator(cal.geometry), y, weight=1e-3, max_iter=300)
    x_full = richardson_lucy(x_shift, cal.psf, n_iter=10)
    p_plain, p_shift, p_full = psnr(x_plain, x), psnr(x_shift, x), psnr(x_full, x)
    assert p_shift > p_plain + 0.3
    assert p_full > p_plain + 2.0
    # the calibrated PSF deconvolves as well as the true blur would
    assert p_full > psnr(richardson_lucy(x_shift, psf, n_iter=10), x) - 0.2


def test_custom_reconstruction_is_used():
    g, op_true, _, psf = camera("lift7_limited")
    seen = []

    def rec(op, y):
        seen.append(op.geometry)
        return fista(op, y, weight=1e-4, max_iter=100)[0]

    cal = calibrate_point_source(g, point_capture(op_true, psf), POINT, psf_size=9, reconstruct=rec)
    assert seen == [cal.geometry] and cal.psf.shape == (9, 9)


def test_calibration_errors():
    g, op_true, _, psf = camera("lift7_limited")
    cap = point_capture(op_true, psf)
    with pytest.raises(ValueError, match="outside"):
        estimate_shifts(g, cap, (70, 3))
    with pytest.raises(ValueError, match="must end in shape"):
        estimate_shifts(g, cap[:, :-1], POINT)
    with pytest.raises(ValueError, match="one sinogram"):
        estimate_shifts(g, cap.expand(2, -1, -1), POINT)
    empty = cap.clone()
    empty[3] = 0
    with pytest.raises(ValueError, match=r"views \[3\]"):
        estimate_shifts(g, empty, POINT)
    nan = cap.clone()
    nan[0, 0] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        estimate_shifts(g, nan, POINT)
    with pytest.raises(ValueError, match="psf_size must be an odd"):
        calibrate_point_source(g, cap, POINT, psf_size=8)
