"""Stiff and extreme cases of the LIFT operator, the classical solvers and the DANN
(eager torch and its ONNX export).

Every check returns ``(passed, figure)``; ``lift check-stability`` runs them all
and prints a table (case | result | figure). The test-suite runs the same checks
(``tests/test_stability.py``), so the table and the tests cannot drift apart.
"""
from __future__ import annotations

import argparse
import functools
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .geometry import COS_MIN, LiftGeometry
from .operator import LiftOperator
from .phantoms import ellipse_projections, random_ellipses, rasterize_ellipses, shepp_logan_ellipses
from .recon import fbp, fista, richardson_lucy


@dataclass
class CheckResult:
    case: str
    passed: bool
    figure: str


@dataclass(frozen=True)
class Check:
    case: str
    run: Callable[[], tuple[bool, str]]
    slow: bool = False


CHECKS: list[Check] = []


def _check(case: str, slow: bool = False):
    def register(fn):
        CHECKS.append(Check(case, fn, slow))
        return fn
    return register


# ------------------------------------------------------------------ helpers
def _op(name: str = "lift7_limited", n: int = 32, **fields) -> LiftOperator:
    return LiftOperator(LiftGeometry.preset(name, image_size=n, **fields))


def _phantom(n: int, dtype=torch.float64) -> torch.Tensor:
    return torch.tensor(rasterize_ellipses(shepp_logan_ellipses(n), n), dtype=dtype)


def _psnr(x: torch.Tensor, ref: torch.Tensor) -> float:
    mse = float((x.double() - ref.double()).pow(2).mean())
    span = float(ref.max() - ref.min())
    return math.inf if mse == 0 else 10 * math.log10(span ** 2 / mse)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.double() - b.double()).norm() / b.double().norm().clamp_min(1e-300))


def _raises(fn, match: str) -> tuple[bool, str]:
    try:
        fn()
    except ValueError as err:
        return match in str(err), str(err)
    return False, "no error raised"


def _analytic_error(g: LiftGeometry, seed: int = 0, supersample: int = 4) -> float:
    """Relative L2 error of A(rasterised ellipses) against analytic line integrals."""
    e = random_ellipses(g.image_size, 6, seed)
    y = LiftOperator(g).A(torch.tensor(rasterize_ellipses(e, g.image_size, supersample)))
    ref = torch.tensor(ellipse_projections(e, g))
    return _rel(y, ref)


# ------------------------------------------------------------------- angles
@_check("view angle below COS_MIN, resampling on")
def angle_below_bound():
    theta = math.degrees(math.acos(COS_MIN * 0.99))
    ok, msg = _raises(lambda: LiftGeometry(image_size=32, angles_deg=(0.0, theta)), "cos theta")
    return ok, f"theta={theta:.2f} deg (|cos|={COS_MIN * 0.99:.4f}): ValueError" if ok else msg


@_check("view angle just above COS_MIN: A vs analytic")
def angle_above_bound():
    theta = math.degrees(math.acos(COS_MIN * 1.01))
    g = LiftGeometry(image_size=64, angles_deg=(-theta, 0.0, theta))
    err = _analytic_error(g)
    return err < 0.04, f"theta=+-{theta:.2f} deg, {g.n_bins} bins: rel err {err:.2%}"


# --------------------------------------------------------------- view counts
def _few_views(n_views: int) -> tuple[bool, str]:
    op = _op("uniform", 32, n_views=n_views, angle_range=(-30.0, 30.0))
    y = op.A(_phantom(32))
    x_fbp = fbp(op, y)
    x, info = fista(op, y, reg="tv", weight=1e-4, max_iter=300)
    res = _rel(op.A(x), y)
    ok = bool(torch.isfinite(x_fbp).all() and torch.isfinite(x).all()) and res < 0.02
    return ok, f"FBP finite; FISTA data residual {res:.2%} ({int(info.iterations)} it)"


@_check("1 view")
def one_view():
    return _few_views(1)


@_check("2 views")
def two_views():
    return _few_views(2)


@_check("128 views (full circle, N=64)")
def many_views():
    op = _op("uniform", 64, n_views=128, angle_range=(0.0, 180.0), resampling=False)
    x = _phantom(64)
    y = op.A(x)
    p_fbp = _psnr(fbp(op, y), x)
    p_fista = _psnr(fista(op, y, weight=1e-4, max_iter=200)[0], x)
    return p_fbp > 22 and p_fista > 35, f"PSNR FBP {p_fbp:.1f} dB, FISTA-TV {p_fista:.1f} dB"


# --------------------------------------------------------------- image sizes
@_check("N=16 (lift7_limited)")
def small_image():
    op = _op("lift7_limited", 16)
    y = op.A(_phantom(16))
    adj = op.adjointness_error()
    x, _ = fista(op, y, max_iter=100)
    ok = adj < 1e-12 and bool(torch.isfinite(fbp(op, y)).all() and torch.isfinite(x).all())
    return ok, f"{op.geometry.n_bins} bins, adjointness {adj:.1e}, FBP/FISTA finite"


@_check("N=512 (lift7_limited): A, A^T, one FBP", slow=True)
def large_image():
    start = time.perf_counter()
    g = LiftGeometry.preset("lift7_limited", image_size=512)
    op = LiftOperator(g)
    err = _analytic_error(g, supersample=2)
    adj = op.adjointness_error(batch=1)
    x = fbp(op, op.A(_phantom(512, torch.float32)))
    ok = err < 0.04 and adj < 1e-12 and bool(torch.isfinite(x).all())
    return ok, (f"A vs analytic {err:.2%}, adjointness {adj:.1e}, FBP finite, "
                f"{time.perf_counter() - start:.1f} s")


# ------------------------------------------------------ degenerate sinograms
@_check("all-zero sinogram")
def zero_sinogram():
    op = _op()
    y = torch.zeros(3, *op.data_shape)
    x_fbp, (x, info) = fbp(op, y), fista(op, y)
    ok = bool((x_fbp == 0).all() and (x == 0).all()) and int(info.iterations.max()) == 1
    return ok, f"FBP and FISTA exactly zero, FISTA stopped after {int(info.iterations.max())} it"


@_check("constant sinogram (FBP vs analytic inverse)")
def constant_sinogram():
    # The inverse Radon transform of p(t) = 1 for |t| < T is 1 / (pi sqrt(T^2 - r^2)).
    op = _op("uniform", 64, n_views=180, angle_range=(0.0, 180.0), resampling=False)
    g = op.geometry
    x = fbp(op, torch.ones(op.data_shape, dtype=torch.float64)).numpy()
    c = np.arange(64) - 31.5
    r = np.hypot(*np.meshgrid(c, c))
    ref = 1 / (np.pi * np.sqrt((g.n_bins / 2) ** 2 - r ** 2))
    inner = r < 16
    err = float(np.abs(x - ref)[inner].max() / ref[inner].mean())
    xf, _ = fista(_op(), torch.ones(_op().data_shape))
    ok = err < 0.01 and bool(np.isfinite(x).all() and torch.isfinite(xf).all())
    return ok, f"FBP centre within {err:.2%} of 1/(pi sqrt(T^2-r^2)); FISTA finite"


# -------------------------------------------------------------------- scales
def _scaling(factor: float) -> tuple[bool, str]:
    op = _op()
    y = op.A(_phantom(32, torch.float32))
    ys = y * factor
    e_fbp = _rel(fbp(op, ys), fbp(op, y) * factor)
    e_fista = _rel(fista(op, ys, max_iter=50, tol=0)[0], fista(op, y, max_iter=50, tol=0)[0] * factor)
    return max(e_fbp, e_fista) < 1e-4, f"float32, rel dev FBP {e_fbp:.1e}, FISTA {e_fista:.1e}"


@_check("input scaled by 1e-8")
def scale_small():
    return _scaling(1e-8)


@_check("input scaled by 1e8")
def scale_large():
    return _scaling(1e8)


@_check("negative measurements (background-subtracted)")
def negative_measurements():
    op = _op()
    x = _phantom(32)
    gen = torch.Generator().manual_seed(0)
    y = op.A(x) + 0.5 * torch.randn(op.data_shape, generator=gen, dtype=torch.float64)
    frac = float((y < 0).double().mean())
    xh, _ = fista(op, torch.stack([y, -op.A(x)]), weight=0.01)
    ok = bool(torch.isfinite(xh).all() and (xh >= 0).all() and (xh[1] == 0).all())
    ok &= _psnr(xh[0], x) > _psnr(fbp(op, y), x)
    return ok, (f"{frac:.0%} bins < 0: FISTA finite, >= 0, PSNR {_psnr(xh[0], x):.1f} dB "
                f"(FBP {_psnr(fbp(op, y), x):.1f}); all-negative frame -> 0")


@_check("NaN / Inf in the input names the frame")
def non_finite():
    op = _op()
    y = op.A(_phantom(32)).expand(4, -1, -1).clone()
    y[2, 3, 5] = math.nan
    z = y.clone()
    z[2, 3, 5] = 0.0
    z[1, 0, 0] = math.inf
    img = _phantom(32).expand(4, -1, -1).clone()
    img[3, 0, 0] = math.inf
    results = [_raises(lambda: fbp(op, y), "frame 2"), _raises(lambda: fista(op, y), "frame 2"),
               _raises(lambda: fbp(op, z), "frame 1"),
               _raises(lambda: richardson_lucy(img, torch.ones(3, 3)), "frame 3")]
    return all(ok for ok, _ in results), f"FBP, FISTA, RL: ValueError '{results[0][1]}'"


# --------------------------------------------------------------- FISTA weights
@_check("FISTA weight 0 = least squares (well posed)")
def weight_zero():
    op = _op("uniform", 16, n_views=64, angle_range=(0.0, 180.0), resampling=False, pixel_pitch=0.5)
    gen = torch.Generator().manual_seed(0)
    y = op.A(_phantom(16)) + 0.01 * torch.randn(op.data_shape, generator=gen, dtype=torch.float64)
    ref = np.linalg.lstsq(op.matrix.toarray(), y.numpy().ravel(), rcond=None)[0].reshape(16, 16)
    x, info = fista(op, y, reg="tv", weight=0.0, nonneg=False, max_iter=500, tol=1e-10)
    err = _rel(x, torch.tensor(ref))
    return err < 1e-6, f"rel dist to lstsq {err:.1e} after {int(info.iterations)} it"


@_check("FISTA huge weight: TV -> best constant, L1 -> 0")
def weight_huge():
    op = _op()
    y = op.A(_phantom(32))
    ones = torch.ones(op.image_shape, dtype=torch.float64)
    a1 = op.A(ones)
    best = float((a1 * y).sum() / (a1 * a1).sum())          # argmin_c |c A1 - y|^2
    x_tv, _ = fista(op, y, reg="tv", weight=1e6, max_iter=300, tol=1e-9, tv_iter=10)
    x_l1, _ = fista(op, y, reg="l1", weight=1e6, max_iter=20)
    spread = float((x_tv.max() - x_tv.min()) / best)
    err = abs(float(x_tv.mean()) - best) / best
    ok = spread < 1e-3 and err < 1e-3 and bool((x_l1 == 0).all())
    return ok, f"weight 1e6: TV flat to {spread:.1e}, level off the best constant by {err:.1e}; L1 zero"


@_check("float32 vs float64")
def precision():
    op = _op()
    y = op.A(_phantom(32))
    e_fbp = _rel(fbp(op, y.float()), fbp(op, y))
    e_fista = _rel(fista(op, y.float(), max_iter=100, tol=0)[0], fista(op, y, max_iter=100, tol=0)[0])
    return max(e_fbp, e_fista) < 1e-4, f"rel dev FBP {e_fbp:.1e}, FISTA-TV (100 it) {e_fista:.1e}"


@_check("limited-view conditioning (N=32) vs FISTA over 500 it")
def conditioning():
    op = _op("lift7_limited", 32)
    s = np.linalg.svd(op.matrix.toarray(), compute_uv=False)
    tol = s[0] * max(op.matrix.shape) * np.finfo(float).eps
    rank = int((s > tol).sum())
    cond = s[0] / s[rank - 1]
    y = op.A(_phantom(32))
    ok, figures = True, []
    for weight in (0.0, 1e-3):
        _, info = fista(op, y, reg="tv", weight=weight, max_iter=500, tol=0)
        obj = info.objective.numpy()
        rise = float(np.max(obj - np.minimum.accumulate(obj)) / obj[0])
        ok &= bool(np.isfinite(obj).all()) and obj[-1] <= obj[:10].min() and rise < 1e-3
        figures.append(f"w={weight:g}: obj {obj[0]:.3g}->{obj[-1]:.3g}, max rise {rise:.0e}")
    null = op.matrix.shape[1] - rank
    return ok, (f"cond(A)={cond:.1e}, cond(A^T A)={cond ** 2:.1e} on rank {rank}, null dim {null}; "
                + "; ".join(figures))


# ------------------------------------------------------------ DANN and ONNX
# The DANN divides its back-projection by the per-frame mean |A^T y| and multiplies the
# U-net's output back by it: for any weights, DANN(c y) = c DANN(y) for c > 0 and an
# all-zero frame gives exactly zero. An untrained model of the shipped shape checks it.
@functools.lru_cache(maxsize=1)
def _dann():
    """(geometry, eager DANN, its ONNX export in onnxruntime), built once per process."""
    from .export import OnnxModel, export_onnx
    from .models import DANN
    torch.manual_seed(0)
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    model = DANN(g, {"depth": 2, "base_width": 4}).eval()
    folder = Path(tempfile.mkdtemp(prefix="lift-stability-"))
    export_onnx(model, folder / "dann.onnx")
    onnx_model = OnnxModel(str(folder / "dann.onnx"))
    (folder / "dann.onnx").unlink()
    folder.rmdir()
    return g, model, onnx_model


def _both(y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The DANN's torch and ONNX outputs for float32 frames (T, V, B)."""
    _, model, onnx_model = _dann()
    with torch.no_grad():
        return model(y), torch.from_numpy(onnx_model(y.numpy()))


def _dann_frames(k: int = 4) -> torch.Tensor:
    g = _dann()[0]
    gen = torch.Generator().manual_seed(1)
    return LiftOperator(g).A(torch.rand(k, g.image_size, g.image_size, generator=gen))


def _finite_and_parity(y: torch.Tensor, what: str) -> tuple[bool, str]:
    xt, xo = _both(y)
    dev = _rel(xo, xt)
    ok = bool(torch.isfinite(xt).all() and torch.isfinite(xo).all()) and dev < 1e-4
    return ok, f"{what}: output finite, max |x| {float(xt.abs().max()):.3g}, ONNX vs torch rel dev {dev:.1e}"


@_check("DANN / ONNX: all-zero frames")
def dann_zero():
    g = _dann()[0]
    xt, xo = _both(torch.zeros(3, g.n_views, g.n_bins))
    return bool((xt == 0).all() and (xo == 0).all()), "torch and ONNX outputs exactly zero (no 0/0)"


@_check("DANN / ONNX: one photon per frame")
def dann_one_photon():
    g = _dann()[0]
    y = torch.zeros(g.n_views, g.n_views, g.n_bins)
    y[torch.arange(g.n_views), torch.arange(g.n_views), g.n_bins // 2] = 1.0   # frame k: one count in view k
    return _finite_and_parity(y, f"{g.n_views} frames of one count")


def _dann_scaling(factor: float) -> tuple[bool, str]:
    y = _dann_frames()
    (xt, xo), (st, so) = _both(y), _both(y * factor)
    et, eo = _rel(st, xt * factor), _rel(so, xo * factor)
    return max(et, eo) < 1e-5, f"DANN(c y) = c DANN(y): rel dev torch {et:.1e}, ONNX {eo:.1e}"


@_check("DANN / ONNX: input scaled by 1e-8")
def dann_scale_small():
    return _dann_scaling(1e-8)


@_check("DANN / ONNX: input scaled by 1e8")
def dann_scale_large():
    return _dann_scaling(1e8)


@_check("DANN / ONNX: saturated (clipped) sensor lines")
def dann_saturated():
    y = _dann_frames()
    clipped = y.clamp(max=float(y.quantile(0.5)))
    return _finite_and_parity(clipped, f"{float((y > clipped).float().mean()):.0%} of bins clipped")


@_check("DANN / ONNX: negative (background-subtracted) data")
def dann_negative():
    y = _dann_frames()
    y = y - y.mean(dim=(-2, -1), keepdim=True)
    return _finite_and_parity(y, f"{float((y < 0).float().mean()):.0%} of bins < 0")


# --------------------------------------------------------------------- runner
def run_checks(include_slow: bool = True, only: str | None = None) -> list[CheckResult]:
    """Run the registered checks; an exception counts as a failure with its message.
    ``only`` that matches no case raises ValueError listing the cases."""
    if only and not any(only.lower() in c.case.lower() for c in CHECKS):
        raise ValueError(f"--only {only!r} matches no case; cases: {'; '.join(c.case for c in CHECKS)}")
    out = []
    for check in CHECKS:
        if (check.slow and not include_slow) or (only and only.lower() not in check.case.lower()):
            continue
        try:
            passed, figure = check.run()
        except Exception as err:  # noqa: BLE001 - reported in the table
            passed, figure = False, f"{type(err).__name__}: {err}"
        out.append(CheckResult(check.case, bool(passed), figure))
    return out


def format_table(results: list[CheckResult]) -> str:
    width = max([len(r.case) for r in results] + [4])
    lines = [f"{'case':<{width}} | result | figure", f"{'-' * width}-|--------|-------"]
    lines += [f"{r.case:<{width}} | {'pass' if r.passed else 'FAIL':<6} | {r.figure}" for r in results]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lift check-stability", description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="skip the slow cases (N=512)")
    parser.add_argument("--only", help="run the cases whose name contains this text")
    args = parser.parse_args(argv)
    try:
        results = run_checks(include_slow=not args.quick, only=args.only)
    except ValueError as err:
        parser.error(str(err))
    print(format_table(results))
    failed = [r.case for r in results if not r.passed]
    print(f"\n{len(results) - len(failed)} of {len(results)} cases pass")
    return 1 if failed else 0
