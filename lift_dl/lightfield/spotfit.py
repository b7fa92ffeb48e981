"""Per-spot position and shear fitted on the data of all views, with no reconstruction.

A point at image position (X, Y) (pixels, X right, Y up) on the plane of shear s lands in
view i at the continuous bin (DESIGN.md; :meth:`LiftGeometry.bin_centers` inverted)

    b_i = (B - 1) / 2 + delta_i + s * u_i + (X cos theta_i + Y sin theta_i) / dt_i

with ``delta_i + s_ref * u_i`` the reference camera's :meth:`~LiftGeometry.bin_offsets`
(any plane of a stack: its shear s_ref is taken out) and ``u_i`` the lenslet position
(``tan theta_i`` for the DOF option). Seven views give seven positions for three unknowns,
so each spot's (X, Y, s) is overdetermined where the ``u_i`` are not a combination of the
``cos / dt`` and ``sin / dt`` columns (the depth-sense arrangement); in the DOF arrangement
s and Y are nearly collinear and the fit reports a large depth error.

The fit (:func:`refine_spots`): each view is a sum of K Gaussian footprints (a width per
view, widened by the bin's box) with free amplitudes and a linear background per view
(variable projection: the linear part is solved exactly at every step), sub-bin. With
three or more spots it also fits each view's bin offset in the directions no common
shift of the spots can mimic (self-calibration of the lenslet centres). The cost has
local minima in s, so it starts from several shears and then scans each spot's s with
the others fixed. The depth error is the standard error of s from the Jacobian. The
spots' positions come from elsewhere (:func:`lift_dl.lightfield.depth.find_spots` on a
focal stack); the depth comes from the data alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import LiftGeometry
from .refocus import lenslet_offsets

#: a fitted depth whose standard error exceeds this (shear units) is reported as unsure
SURE_STD = 0.3


@dataclass
class SpotFit:
    """Fitted spots: (K,) arrays. ``rows``, ``cols``: image position; ``shear``: depth in
    shear units; ``shear_std``: its standard error; ``residual``: RMS misfit of the data
    near the spot's footprints over its largest fitted amplitude (0 = explained).
    ``sigma`` (V,): the spot width per view, image pixels; ``offsets`` (V,): the fitted
    per-view bin offsets (zero unless fitted); ``cost``: the residual sum of squares."""

    rows: np.ndarray
    cols: np.ndarray
    shear: np.ndarray
    shear_std: np.ndarray
    residual: np.ndarray
    sigma: np.ndarray
    offsets: np.ndarray
    cost: float

    def table(self) -> np.ndarray:
        """(K, 5): row, col, depth (shear), depth standard error, residual."""
        return np.column_stack([self.rows, self.cols, self.shear, self.shear_std, self.residual])


def point_bins(geometry: LiftGeometry, X, Y, shear, *, ref_shear: float = 0.0, dof: bool = False) -> np.ndarray:
    """Continuous bin of points (X, Y) at shears s in every view of ``geometry`` (whose own
    offsets hold shear ``ref_shear``): (...,) inputs -> (..., V)."""
    u = lenslet_offsets(geometry, 1.0, dof)
    return geometry.point_bins(X, Y) + (np.asarray(shear, dtype=np.float64)[..., None] - ref_shear) * u


def _check(geometry: LiftGeometry, y, measured) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=np.float64)
    shape = (geometry.n_views, geometry.n_bins)
    if y.shape != shape:
        raise ValueError(f"spot fit: data must be one sinogram {shape}, got shape {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("spot fit: the data hold NaN or inf")
    m = np.ones(shape, bool) if measured is None else np.asarray(measured, bool)
    return y, m


def agreement_start(geometry: LiftGeometry, y, X, Y, shears, *, measured=None, ref_shear: float = 0.0,
                    dof: bool = False, radius: int = 3, smooth: float = 1.0, floor: float = 0.02):
    """A start for each spot: the (X, Y, s) within ``radius`` pixels of (X, Y) (K,) and on the
    ``shears`` grid that every view sees brightest, by the geometric mean over the views of
    ``max(y~_i(b_i), floor)`` (y~: the data smoothed by ``smooth`` bins, its per-view
    median removed, over the view's range). Returns X, Y, s (K,)."""
    from scipy import ndimage
    y, m = _check(geometry, y, measured)
    prof = ndimage.gaussian_filter1d(y, smooth, axis=1) if smooth > 0 else y.copy()
    for v in range(len(prof)):
        inside = prof[v][m[v]]
        prof[v] = np.where(m[v], (prof[v] - np.median(inside)) / max(float(np.ptp(inside)), 1e-30), 0.0)
    d = np.arange(-radius, radius + 1, dtype=np.float64)
    dx, dy, ss = np.meshgrid(d, d, np.asarray(shears, dtype=np.float64), indexing="ij")
    b = point_bins(geometry, np.asarray(X, float)[:, None] + dx.ravel(), np.asarray(Y, float)[:, None] + dy.ravel(),
                   np.broadcast_to(ss.ravel(), (len(X), ss.size)), ref_shear=ref_shear, dof=dof)   # (K, G, V)
    nb = geometry.n_bins
    val = np.stack([np.interp(b[..., v], np.arange(nb), prof[v], left=0, right=0) for v in range(len(prof))], -1)
    score = np.log(np.maximum(val, floor)).mean(-1)                                    # (K, G)
    best = score.argmax(1)
    return (np.asarray(X, float) + dx.ravel()[best], np.asarray(Y, float) + dy.ravel()[best], ss.ravel()[best])


def _gauge(geometry: LiftGeometry, dof: bool) -> np.ndarray:
    """(V, V - 3) orthonormal per-view offset directions that no common shift of the spots'
    X, Y or s can make (the complement of the ``cos / dt``, ``sin / dt``, ``u`` columns)."""
    th, dt = geometry.view_angles(), geometry.bin_spacing()
    basis = np.stack([np.cos(th) / dt, np.sin(th) / dt, lenslet_offsets(geometry, 1.0, dof)], 1)
    return np.linalg.qr(basis, mode="complete")[0][:, 3:]


class _Model:
    """Packed parameters: X, Y, s (K each), log spot width (V, or 1 shared), per-view offsets
    in the gauge's directions (V - 3, or none)."""

    def __init__(self, geometry, k, ref_shear, dof, per_view):
        self.g, self.k, self.ref, self.dof, self.per_view = geometry, k, ref_shear, dof, per_view
        self.gauge = _gauge(geometry, dof) if per_view else np.zeros((geometry.n_views, 0))
        self.nw = geometry.n_views if per_view else 1

    def unpack(self, p):
        """p (..., P) -> X, Y, s (..., K), widths (..., V) in pixels, offsets (..., V)."""
        k = self.k
        X, Y, s = (p[..., i * k:(i + 1) * k] for i in range(3))
        sigma = np.broadcast_to(np.exp(p[..., 3 * k:3 * k + self.nw]), p.shape[:-1] + (self.g.n_views,))
        offsets = p[..., 3 * k + self.nw:] @ self.gauge.T
        return X, Y, s, sigma, offsets

    def footprints(self, p):
        """Bins (..., K, V) and widths in bins (..., V)."""
        X, Y, s, sigma, offsets = self.unpack(p)
        width = np.sqrt((sigma / np.abs(self.g.bin_spacing())) ** 2 + 1 / 12)      # Gaussian blur + bin box
        return point_bins(self.g, X, Y, s, ref_shear=self.ref, dof=self.dof) + offsets[..., None, :], width


def _design(geometry, b, width, m):
    """Per view, the columns: K unit Gaussians at b[..., :, v], a constant, a ramp.
    b (..., K, V), width (..., V) -> (..., V, K + 2, B), zero off the measured bins."""
    nb = geometry.n_bins
    grid = np.arange(nb, dtype=np.float64)
    bt = np.swapaxes(b, -1, -2)[..., None]                                      # (..., V, K, 1)
    g = np.exp(-0.5 * ((grid - bt) / width[..., None, None]) ** 2)              # (..., V, K, B)
    extra = np.broadcast_to(np.stack([np.ones(nb), (grid - (nb - 1) / 2) / nb]), g.shape[:-2] + (2, nb))
    return np.concatenate([g, extra], -2) * m[:, None, :]


def _solve(cols, y, m):
    """Linear least squares per view (batched): amplitudes (..., V, K + 2) and the model (..., V, B)."""
    gram = cols @ np.swapaxes(cols, -1, -2)                                     # (..., V, K+2, K+2)
    ridge = 1e-9 * np.trace(gram, axis1=-2, axis2=-1)[..., None, None] * np.eye(gram.shape[-1])
    coef = np.linalg.solve(gram + ridge, cols @ (y * m)[..., None])[..., 0]
    return coef, np.einsum("...vk,...vkb->...vb", coef, cols)


def refine_spots(geometry: LiftGeometry, y, rows, cols, shear, *, measured=None, ref_shear: float = 0.0,
                 dof: bool = False, sigma: float = 1.5, bounds=None, max_step: float = 4.0,
                 per_view: bool | None = None, starts=None, step: float = 0.1) -> SpotFit:
    """Joint least-squares fit of K spots' (X, Y, s) and the spot width to the data (V, B).

    Start at (rows, cols) (K,) with shears ``shear`` (K,), and also with all spots at each
    of ``starts`` (the cost has local minima in s); keep the best, then scan each spot's s
    over ``bounds`` on a ``step`` grid with the others fixed and refit where that lowers the
    cost. Positions may move ``max_step`` pixels; shears stay in ``bounds`` (lo, hi)
    (default: the start +- 3). ``per_view`` (default: K >= 3) then frees a width per view
    and the views' offsets (self-calibration: the part of them no common X, Y, s shift
    explains) from that solution, and scans again."""
    from scipy.optimize import least_squares
    y, m = _check(geometry, y, measured)
    n = geometry.image_size
    k = len(rows)
    per_view = k >= 3 if per_view is None else bool(per_view)
    X0, Y0 = np.asarray(cols, float) - (n - 1) / 2, (n - 1) / 2 - np.asarray(rows, float)
    s0 = np.broadcast_to(np.asarray(shear, dtype=np.float64), (k,))
    lo_s, hi_s = (s0 - 3, s0 + 3) if bounds is None else (np.full(k, bounds[0]), np.full(k, bounds[1]))
    grid = np.arange(lo_s.min(), hi_s.max() + step / 2, step)
    yn = y / max(float(np.abs(y[m]).max()), 1e-30)

    def stage(model, firsts):
        ng = model.gauge.shape[1]
        lo = np.concatenate([X0 - max_step, Y0 - max_step, lo_s, np.full(model.nw, np.log(0.3)), np.full(ng, -4.0)])
        hi = np.concatenate([X0 + max_step, Y0 + max_step, hi_s, np.full(model.nw, np.log(10.0)), np.full(ng, 4.0)])

        def residual(p):
            b, width = model.footprints(p)
            return (_solve(_design(geometry, b, width, m), yn, m)[1] - yn)[..., m]

        def fit(p0):
            return least_squares(residual, np.clip(p0, lo + 1e-6, hi - 1e-6), bounds=(lo, hi), x_scale="jac")

        sol = min((fit(p) for p in firsts), key=lambda r: r.cost)
        for j in range(k):                                     # escape a spot's local minimum in s
            trial = np.repeat(sol.x[None], len(grid), 0)
            trial[:, 2 * k + j] = np.clip(grid, lo_s[j], hi_s[j])
            cost = 0.5 * np.sum(residual(trial) ** 2, -1)       # all grid shears in one batch
            if cost.min() < sol.cost - 1e-9:
                better = fit(trial[int(np.argmin(cost))])
                sol = better if better.cost < sol.cost else sol
        return sol, residual

    shared = _Model(geometry, k, ref_shear, dof, False)
    p_init = np.concatenate([X0, Y0, s0, [np.log(sigma)]])
    firsts = [p_init] + [np.concatenate([X0, Y0, np.full(k, float(v)), [np.log(sigma)]])
                         for v in (starts if starts is not None else [])]
    sol, residual = stage(shared, firsts)
    model = shared
    if per_view:
        model = _Model(geometry, k, ref_shear, dof, True)
        p = np.concatenate([sol.x[:3 * k], np.full(model.nw, sol.x[3 * k]), np.zeros(model.gauge.shape[1])])
        sol, residual = stage(model, [p])
    b, width = model.footprints(sol.x)
    coef, fitted = _solve(_design(geometry, b, width, m), yn, m)
    dof_ = max(int(m.sum()) - sol.x.size - coef.size, 1)
    var = float(np.sum(sol.fun ** 2)) / dof_
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * var
    std = np.sqrt(np.clip(np.diag(cov)[2 * k:3 * k], 0, None))
    near = np.abs(np.arange(geometry.n_bins)[None, None, :] - b.T[:, :, None]) <= 2 * width[:, None, None]
    res = (fitted - yn) * m
    resid = np.array([np.sqrt(np.mean(res[near[:, j]] ** 2)) / max(float(np.abs(coef[:, j]).max()), 1e-30)
                      for j in range(k)])
    X, Y, s, sig, offsets = model.unpack(sol.x)
    return SpotFit(rows=(n - 1) / 2 - Y, cols=X + (n - 1) / 2, shear=s, shear_std=std, residual=resid,
                   sigma=sig.copy(), offsets=offsets, cost=float(2 * sol.cost))


def fit_spots(geometry: LiftGeometry, y, rows, cols, shear_range, *, measured=None, ref_shear: float = 0.0,
              dof: bool = False, starts=None, per_view: bool | None = None) -> SpotFit:
    """Fit the depth (and refine the position) of spots near (rows, cols) (K,) in one sinogram
    (V, B) over shears in ``shear_range`` (lo, hi): from :func:`agreement_start` and from all
    spots at each of ``starts`` (default: the quarter points of the range), see
    :func:`refine_spots`."""
    lo, hi = (float(v) for v in shear_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"spot fit: shear range must be two finite numbers lo < hi, got {shear_range}")
    n = geometry.image_size
    X, Y, s = agreement_start(geometry, y, np.asarray(cols, float) - (n - 1) / 2,
                              (n - 1) / 2 - np.asarray(rows, float), np.arange(lo, hi + 0.05, 0.1),
                              measured=measured, ref_shear=ref_shear, dof=dof)
    starts = [lo + (hi - lo) / 4, (lo + hi) / 2, hi - (hi - lo) / 4] if starts is None else starts
    return refine_spots(geometry, y, (n - 1) / 2 - Y, X + (n - 1) / 2, s, measured=measured,
                        ref_shear=ref_shear, dof=dof, bounds=(lo, hi), starts=starts, per_view=per_view)


def track_smoothness(depth, std, bounds) -> dict:
    """How smoothly a spot's fitted depth (T,) moves over time: the median and largest
    |dz| between consecutive sure samples (std <= :data:`SURE_STD`), the fraction of
    samples that are unsure, and the fraction within 0.05 of a ``bounds`` (lo, hi) end."""
    z, e = np.asarray(depth, dtype=np.float64), np.asarray(std, dtype=np.float64)
    sure = e <= SURE_STD
    dz = np.abs(np.diff(z[sure]))
    at_end = (z < bounds[0] + 0.05) | (z > bounds[1] - 0.05)
    return {"samples": int(z.size), "sure": int(sure.sum()),
            "median_abs_dz": float(np.median(dz)) if dz.size else float("nan"),
            "max_abs_dz": float(dz.max()) if dz.size else float("nan"),
            "unsure_fraction": float(1 - sure.mean()), "range_end_fraction": float(at_end.mean())}
