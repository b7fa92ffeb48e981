"""Focal stack (..., D, N, N) -> focus measure -> depth with confidence, all-in-focus image.

Also the stack's co-registration (the image shift a shear causes, Supplementary Eq. 8,
predicted or measured by phase correlation) and optional denoising (BM3D, the closest to
the authors' VBM3D, or a light Gaussian filter) before the focus measure.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from ..geometry import LiftGeometry

MEASURES = ("sml", "tenengrad", "variance")
DENOISERS = ("none", "gaussian", "bm3d")
BM3D_MIN_SIGMA = 0.05  # relative to a slice's range


def _stack(x, name: str = "stack") -> torch.Tensor:
    """A float32 view of ``x`` (copied only when it is not float32 or is read-only), checked."""
    if torch.is_tensor(x):
        t = x
    else:
        a = np.asarray(x, dtype=np.float32)
        t = torch.from_numpy(a if a.flags.writeable else a.copy())
    if t.ndim < 3:
        raise ValueError(f"{name} must be (..., D, N, N), got shape {tuple(t.shape)}")
    if t.shape[-3] < 2:
        raise ValueError(f"{name} has {t.shape[-3]} plane: depth from focus needs at least 2 planes")
    if not bool(torch.isfinite(t.sum())) and not bool(torch.isfinite(t).all()):     # one pass when finite
        raise ValueError(f"{name} contains NaN or Inf")
    return t


def _box(x: torch.Tensor, window: int) -> torch.Tensor:
    """Sum over a window x window neighbourhood (zero padding), (..., N, N) -> same: per axis,
    ``window - 1`` shifted in-place adds (exact zeros stay zero, unlike cumulative sums)."""
    if window == 1:
        return x
    out = x
    for axis in (-1, -2):
        src, n = out, out.shape[axis]
        out = src.clone()
        for k in range(1, min(window // 2, n - 1) + 1):           # taps, not pixels
            out.narrow(axis, k, n - k).add_(src.narrow(axis, 0, n - k))
            out.narrow(axis, 0, n - k).add_(src.narrow(axis, k, n - k))
    return out


def _check_step(k: int, n: int) -> None:
    """The SML's spacing ``k`` must stay inside an ``n``-pixel axis."""
    if not 1 <= k < n:
        raise ValueError(f"step must be in 1..{n - 1} for {n}-pixel images, got {k}")


def _check_window(window) -> int:
    """A positive odd window side, as an int."""
    if isinstance(window, bool) or int(window) != window or window < 1 or window % 2 == 0:
        raise ValueError(f"window must be a positive odd integer, got {window}")
    return int(window)


def _second_difference(x: torch.Tensor, k: int, axis: int) -> torch.Tensor:
    """``2 I - I(-k) - I(+k)`` along ``axis`` with the edge pixel repeated beyond the ends
    (replicate padding, without the padded copy). (..., N, N) -> same."""
    n = x.shape[axis]
    _check_step(k, n)
    out = 2 * x
    out.narrow(axis, k, n - k).sub_(x.narrow(axis, 0, n - k))
    out.narrow(axis, 0, k).sub_(x.narrow(axis, 0, 1))
    out.narrow(axis, 0, n - k).sub_(x.narrow(axis, k, n - k))
    out.narrow(axis, n - k, k).sub_(x.narrow(axis, n - 1, 1))
    return out


def focus_measure(stack, measure: str = "sml", window: int = 9, step: int = 1,
                  threshold: float = 0.0) -> torch.Tensor:
    """Per-pixel sharpness of every slice, windowed.

    Args:
        stack: (..., D, N, N).
        measure: ``"sml"`` (Nayar's sum of modified Laplacian, the paper's:
            ``|2I - I(x-k) - I(x+k)| + |2I - I(y-k) - I(y+k)|`` summed over the window
            where it is at least ``threshold``), ``"tenengrad"`` (squared Sobel gradient
            magnitude summed over the window) or ``"variance"`` (local grey-level variance).
        window: odd window side (pixels).
        step: the Laplacian's spacing k (SML).
    Returns:
        (..., D, N, N) float32, nonnegative.
    """
    return _focus(_stack(stack), measure, window, step, threshold)


def _focus(x: torch.Tensor, measure: str, window: int, step: int = 1, threshold: float = 0.0) -> torch.Tensor:
    """:func:`focus_measure` of a checked float32 stack."""
    if measure not in MEASURES:
        raise ValueError(f"unknown focus measure {measure!r}; known: {', '.join(MEASURES)}")
    window = _check_window(window)
    flat = x.reshape(-1, 1, *x.shape[-2:])
    if measure == "sml":
        ml = _second_difference(x, int(step), -1).abs_().add_(_second_difference(x, int(step), -2).abs_())
        if threshold > 0:
            ml = torch.where(ml >= threshold, ml, torch.zeros_like(ml))
        return _box(ml, window)
    if measure == "tenengrad":
        sx = torch.tensor([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]], dtype=x.dtype)
        kern = torch.stack([sx, sx.T])[:, None]
        g = F.conv2d(F.pad(flat, (1, 1, 1, 1), mode="replicate"), kern)
        return _box((g * g).sum(1).reshape(x.shape), window)
    n = float(window * window)
    mean = _box(x, window) / n
    return (_box(x * x, window) / n - mean * mean).clamp_min(0)


def depth_from_focus(focus, planes=None, *, min_confidence: float = 0.05):
    """Depth of every pixel: the plane of largest focus, refined by a parabola through it
    and its neighbours, with a confidence.

    Args:
        focus: (..., D, N, N) focus measure (:func:`focus_measure`).
        planes: (D,) the planes' shears or depths (increasing or decreasing), default 0..D-1.
        min_confidence: below it a pixel gets depth NaN (too little texture to focus).

    Returns:
        ``(depth, confidence, index)``: depth (..., N, N) in the unit of ``planes`` (NaN
        where unconfident), confidence in [0, 1] (..., N, N), and the integer argmax plane
        (..., N, N). Confidence = (peak - mean over planes) / peak, times the peak's
        share of the frame's strongest focus (its 99th percentile), so flat regions, whose
        focus measure is near zero at every plane, score near 0.
    """
    f = _stack(focus, "focus measure")
    d = f.shape[-3]
    planes = np.arange(d, dtype=np.float64) if planes is None else np.asarray(planes, dtype=np.float64)
    if planes.shape != (d,):
        raise ValueError(f"planes must have one value per slice ({d}), got shape {planes.shape}")
    depth, conf, idx = _depth(f.to(torch.float32), torch.from_numpy(planes).to(torch.float32), min_confidence)
    return depth.numpy(), conf.numpy(), idx.numpy()


def _depth(f: torch.Tensor, planes: torch.Tensor, min_confidence: float):
    """:func:`depth_from_focus` on a checked float32 focus (..., D, N, N) in torch (float32,
    one max over the planes, flat ``take`` for the peak's neighbours and the plane table,
    the 99th percentile from the top 1 % only)."""
    d = f.shape[-3]
    peak, idx = f.max(-3)
    if d > 2:                                                        # parabola through the peak's neighbours
        k = idx.clamp(1, d - 2)                                      # = idx where it is refined
        f = f.contiguous()
        size = peak.shape[-2] * peak.shape[-1]
        at = (torch.arange(peak.numel() // size).reshape(peak.shape[:-2] + (1, 1)) * (d * size)
              + torch.arange(size).reshape(peak.shape[-2:]) + k * size)          # flat index of f[..., k, :, :]
        fm, fp = f.take(at - size), f.take(at + size)
        denom = fm - 2 * peak + fp
        frac = torch.where((denom < 0) & (idx == k), 0.5 * (fm - fp) / denom, torch.zeros_like(denom))
        pos = idx.to(torch.float32) + frac.clamp(-0.5, 0.5)         # no refinement at the ends
    else:
        pos = idx.to(torch.float32)
    lo = pos.floor().clamp(0, d - 2)
    seg = lo.long()                                                  # np.interp's segment
    depth = planes[:-1].take(seg) + (pos - lo) * (planes[1:] - planes[:-1]).take(seg)
    flat = peak.reshape(-1, peak.shape[-2] * peak.shape[-1])
    n = flat.shape[1]
    q = 0.99 * (n - 1)                                               # torch.quantile's linear rule
    top = flat.topk(n - int(q), dim=1, sorted=True).values          # the ascending order's tail, reversed
    below, above = top[:, -1], top[:, -2] if top.shape[1] > 1 else top[:, -1]
    ref = (below + (q - int(q)) * (above - below)).reshape(peak.shape[:-2] + (1, 1))
    prominence = (peak - f.mean(-3)) / peak.clamp_min(1e-30)
    share = torch.where(ref > 0, peak / ref.clamp_min(1e-30), torch.zeros_like(peak)).clamp(max=1.0)
    conf = (prominence * share).clamp(0, 1)
    depth = torch.where(conf >= min_confidence, depth, torch.full_like(depth, float("nan")))
    return depth, conf, idx


#: frames of a stack the depth stage takes at a time: a frame's 7 x 182 x 182 float32 planes are
#: 0.9 MB, so each of the stage's ~25 passes over two frames (and their temporaries) stays in the
#: cache instead of going to memory (the results do not depend on it: every step is per frame)
DEPTH_FRAMES = 2


def focus_and_depth(stack, planes, *, measure: str = "sml", window: int = 9, step: int = 1, threshold: float = 0.0,
                    denoise_method: str = "none", sigma: float | None = None, min_confidence: float = 0.05,
                    keep_focus: bool = True, frames: int = DEPTH_FRAMES, fused: bool = True):
    """The depth stage with one check of the stack: :func:`denoise`, :func:`focus_measure`,
    :func:`depth_from_focus` and the argmax fusion's image (:func:`all_in_focus_argmax`).

    With ``fused`` (the default) a float32 stack measured by SML without denoising goes
    through one numba pass per frame (:mod:`.fused`, frames in parallel on torch's thread
    count; the same results up to float32 rounding); otherwise torch, ``frames`` frames at a
    time (the reference).

    stack (..., D, N, N), planes (D,) -> ``(focus, depth, confidence, index, fused)``: the
    focus measure (..., D, N, N) torch float32 (None with ``keep_focus=False``), then numpy
    (..., N, N) each (see :func:`depth_from_focus`; ``fused`` the all-in-focus image at the
    sharpest plane)."""
    x = _stack(stack)
    d = x.shape[-3]
    planes = np.asarray(planes, dtype=np.float64)
    if planes.shape != (d,):
        raise ValueError(f"planes must have one value per slice ({d}), got shape {planes.shape}")
    if isinstance(frames, bool) or int(frames) != frames or frames < 1:
        raise ValueError(f"frames must be a positive integer, got {frames}")
    table = torch.from_numpy(planes).to(torch.float32)
    lead, n = x.shape[:-3], x.shape[-2:]
    flat = x.reshape(-1, *x.shape[-3:])
    if fused and measure == "sml" and denoise_method == "none" and x.dtype == torch.float32:
        from . import fused as kernel
        window, step = _check_window(window), int(step)
        for axis_len in (n[1], n[0]):
            _check_step(step, axis_len)
        f, *rest = kernel.run(flat.numpy(), table.numpy(), window, step, threshold, min_confidence,
                              keep_focus, torch.get_num_threads())
        depth, conf, idx, fused_image = (o.reshape(*lead, *n) for o in rest)
        return (None if f is None else torch.from_numpy(f).reshape(x.shape)), depth, conf, idx, fused_image
    f_all = torch.empty(flat.shape, dtype=torch.float32) if keep_focus else None
    out = [torch.empty((flat.shape[0], *n), dtype=dt) for dt in (torch.float32, torch.float32, torch.long, x.dtype)]
    for lo in range(0, flat.shape[0], int(frames)):
        part = flat[lo:lo + int(frames)]
        clean = part if denoise_method == "none" else torch.from_numpy(denoise(part, denoise_method, sigma))
        f = _focus(clean, measure, window, step, threshold)
        depth, conf, idx = _depth(f, table, min_confidence)
        for o, v in zip(out, (depth, conf, idx, part.gather(-3, idx.unsqueeze(-3)).squeeze(-3))):
            o[lo:lo + len(part)] = v
        if keep_focus:
            f_all[lo:lo + len(part)] = f
    depth, conf, idx, fused = (o.reshape(*lead, *n).numpy() for o in out)
    return (None if f_all is None else f_all.reshape(x.shape)), depth, conf, idx, fused


def all_in_focus_argmax(stack, index) -> np.ndarray:
    """Each pixel from its sharpest slice: (..., D, N, N), (..., N, N) -> (..., N, N)."""
    s = _stack(stack)
    i = torch.as_tensor(np.asarray(index), dtype=torch.long)
    return s.gather(-3, i.unsqueeze(-3)).squeeze(-3).numpy()


def graphcut_labels(focus, smoothness: float = 0.5) -> np.ndarray:
    """The paper's graph-cut fusion (PyMaxflow alpha-expansion): labels minimising
    ``sum_p (1 - F_p(l_p) / max_l F_p) + smoothness * sum_pq |l_p - l_q|`` (truncated at 2),
    one frame at a time. (..., D, N, N) -> (..., N, N) int."""
    import maxflow.fastmin
    f = _stack(focus, "focus measure").to(torch.float64).numpy()
    lead = f.shape[:-3]
    f = f.reshape(-1, *f.shape[-3:])
    d = f.shape[1]
    lab = np.arange(d)
    pair = smoothness * np.minimum(np.abs(lab[:, None] - lab[None, :]), 2).astype(np.float64)
    out = np.empty((f.shape[0],) + f.shape[-2:], dtype=np.int64)
    for t, frame in enumerate(f):   # one graph per frame; the solver is C++
        cost = 1 - frame / np.maximum(frame.max(0, keepdims=True), 1e-30)
        init = np.argmin(cost, 0).astype(np.int32)
        out[t] = maxflow.fastmin.aexpansion_grid(np.ascontiguousarray(cost.transpose(1, 2, 0)), pair,
                                                 max_cycles=3, labels=init)
    return out.reshape(lead + f.shape[-2:])


def denoise(stack, method: str = "gaussian", sigma: float | None = None) -> np.ndarray:
    """Denoise every slice before the focus measure.

    ``"gaussian"``: a Gaussian filter of ``sigma`` pixels (default 1), batched;
    ``"bm3d"``: BM3D (PyPI ``bm3d``) per slice with noise level ``sigma`` relative to the
    slice's value range (default: the median absolute deviation of the slice's finest
    diagonal detail, at least :data:`BM3D_MIN_SIGMA`: refocusing artefacts, not only
    noise, are what it is there to attenuate, and a sparse FISTA slice has a MAD near 0);
    ``"none"``: unchanged. (..., D, N, N) -> same, float32."""
    s = _stack(stack).to(torch.float32)
    if method not in DENOISERS:
        raise ValueError(f"unknown denoiser {method!r}; known: {', '.join(DENOISERS)}")
    if method == "none":
        return s.numpy()
    if method == "gaussian":
        from kornia.filters import gaussian_blur2d
        sig = 1.0 if sigma is None else float(sigma)
        k = 2 * int(math.ceil(3 * sig)) + 1
        flat = s.reshape(-1, 1, *s.shape[-2:])
        return gaussian_blur2d(flat, (k, k), (sig, sig), border_type="replicate").reshape(s.shape).numpy()
    import bm3d
    flat = s.reshape(-1, *s.shape[-2:]).numpy().astype(np.float64)
    out = np.empty_like(flat)
    for i, img in enumerate(flat):
        lo, hi = float(img.min()), float(img.max())
        if hi <= lo:
            out[i] = img
            continue
        z = (img - lo) / (hi - lo)
        sd = sigma if sigma is not None else _mad_sigma(z)
        out[i] = bm3d.bm3d(z, max(sd, BM3D_MIN_SIGMA)) * (hi - lo) + lo
    return out.reshape(s.shape).astype(np.float32)


def _mad_sigma(img: np.ndarray) -> float:
    """Noise level from the median absolute deviation of the diagonal detail."""
    d = (img[1:, 1:] - img[:-1, 1:] - img[1:, :-1] + img[:-1, :-1]) / 2
    return float(np.median(np.abs(d)) / 0.6745)


# -------------------------------------------------------------- co-registration
def predicted_shift(geometry: LiftGeometry, offsets) -> tuple[float, float]:
    """The image translation (dx right, dy up, pixels) that best explains per-view bin
    offsets (V,) in least squares (Eq. 8): translating the image by (dx, dy) moves view
    i's data by ``(dx cos theta_i + dy sin theta_i) / dt_i`` bins. Refocusing by these
    offsets moves the image by ``-(dx, dy)``, i.e. ``(dy, -dx)`` in (rows, cols); exactly
    where the offsets are a pure translation (the DOF option's ``s * tan(theta_i)`` with
    resampling), nearly in the DOF version."""
    th = geometry.view_angles()
    dt = geometry.bin_spacing()
    basis = np.stack([np.cos(th) / dt, np.sin(th) / dt], 1)
    sol = np.linalg.lstsq(basis, np.asarray(offsets, dtype=np.float64), rcond=None)[0]
    return float(sol[0]), float(sol[1])


def disc_taper(n: int) -> np.ndarray:
    """1 inside 0.35 N of the centre, falling linearly to 0 at 0.45 N: keeps the edge of a
    lenslet's field of view (the same in every slice) out of a correlation. (N, N)."""
    c = np.arange(n) - (n - 1) / 2
    r = np.sqrt(c[:, None] ** 2 + c[None, :] ** 2)
    return np.clip((0.45 * n - r) / (0.1 * n), 0, 1)


def phase_correlation(image, reference, whiten: float = 0.5, taper: bool = True) -> np.ndarray:
    """Shift (dy_rows, dx_cols) that moves ``reference`` onto ``image``, batched:
    (..., N, N) against (N, N) or (..., N, N) -> (..., 2).

    The cross-power spectrum is divided by its magnitude to the power ``whiten`` (1: pure
    phase correlation, 0: plain cross-correlation; 0.5 resists both the fixed pattern of
    sparse-view artefacts and low-contrast drift); ``taper`` applies :func:`disc_taper`
    first. Integer peak plus a parabola through it and its neighbours."""
    a = torch.as_tensor(np.asarray(image, dtype=np.float64))
    b = torch.as_tensor(np.asarray(reference, dtype=np.float64))
    if taper:
        w = torch.from_numpy(disc_taper(a.shape[-1]))
        a, b = a * w, b * w
    a = a - a.mean((-2, -1), keepdim=True)
    b = b - b.mean((-2, -1), keepdim=True)
    cross = torch.fft.fft2(a) * torch.fft.fft2(b).conj()
    r = torch.fft.ifft2(cross / cross.abs().clamp_min(1e-12) ** float(whiten)).real
    n0, n1 = r.shape[-2:]
    flat = r.reshape(*r.shape[:-2], -1).argmax(-1)
    i0, i1 = flat // n1, flat % n1

    def refine(axis_len, i, get):
        fm, f0, fp = get(-1), get(0), get(1)
        den = fm - 2 * f0 + fp
        sub = torch.where(den < 0, 0.5 * (fm - fp) / den, torch.zeros_like(den)).clamp(-0.5, 0.5)
        pos = i.to(torch.float64) + sub
        return torch.where(pos > axis_len / 2, pos - axis_len, pos)
    val = lambda di, dj: r.reshape(*r.shape[:-2], -1).gather(   # noqa: E731
        -1, (((i0 + di) % n0) * n1 + (i1 + dj) % n1).unsqueeze(-1)).squeeze(-1)
    dy = refine(n0, i0, lambda o: val(o, 0))
    dx = refine(n1, i1, lambda o: val(0, o))
    return torch.stack([dy, dx], -1).numpy()


def translate(images, shifts) -> np.ndarray:
    """Move images by (dy_rows, dx_cols) each (Fourier shift, periodic): (..., N, N), (..., 2)."""
    x = torch.as_tensor(np.asarray(images, dtype=np.float64))
    s = torch.as_tensor(np.asarray(shifts, dtype=np.float64))
    n0, n1 = x.shape[-2:]
    k0 = torch.fft.fftfreq(n0, dtype=torch.float64)[:, None]
    k1 = torch.fft.fftfreq(n1, dtype=torch.float64)[None, :]
    phase = torch.exp(-2j * math.pi * (k0 * s[..., 0, None, None] + k1 * s[..., 1, None, None]))
    return torch.fft.ifft2(torch.fft.fft2(x) * phase).real.to(torch.float32).numpy()


def coregister(stack, shifts) -> np.ndarray:
    """Undo each slice's shift (dy_rows, dx_cols): stack (..., D, N, N), shifts (..., D, 2)."""
    return translate(stack, -np.asarray(shifts, dtype=np.float64))


def ncc(a, b, mask=None) -> np.ndarray:
    """Normalised cross-correlation of image pairs (..., N, N) -> (...), over ``mask``
    (N, N) bool where given (e.g. ``disc_taper(N) == 1``, away from what a shift wraps)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    m = np.ones(a.shape[-2:], bool) if mask is None else np.asarray(mask, bool)
    a, b = a[..., m], b[..., m]
    a = a - a.mean(-1, keepdims=True)
    b = b - b.mean(-1, keepdims=True)
    return (a * b).sum(-1) / np.maximum(np.sqrt((a * a).sum(-1) * (b * b).sum(-1)), 1e-30)
