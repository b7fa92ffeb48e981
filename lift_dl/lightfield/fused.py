"""The default depth stage in one numba pass per frame: SML focus measure, depth from focus with
its confidence, and the argmax fusion's image (what :func:`focus._focus`, :func:`focus._depth`
and the gather compute in about 25 torch passes), float32 in the torch path's order of
operations, frames in parallel.

Compiled on the first call (``cache=True``: once per machine, then loaded from ``__pycache__``).
The frames run on numba's ``workqueue`` threads unless ``NUMBA_THREADING_LAYER`` says otherwise:
its ``omp`` layer's idle workers spin after each call (unless ``OMP_WAIT_POLICY=PASSIVE``) and
made the torch stage that follows 100x slower on 2 shared cores (45 ms -> 4.5 s CPU for 16
frames); calls are serialised by a lock, as ``workqueue`` takes one caller at a time.
"""
from __future__ import annotations

import os
import threading

import numba
import numpy as np
from numba import njit, prange

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"
_LOCK = threading.Lock()


@njit(cache=True)
def _frame_focus(x, f, window, step, threshold):
    """SML of one frame: x (D, H, W) -> f (D, H, W): replicate-padded second differences of
    spacing ``step`` (``(2 I - I(-k)) - I(+k)``, columns then rows), values below ``threshold``
    zeroed (when it is > 0), a ``window`` box with zero padding (columns, then rows), its sums
    in the torch path's order (``v + v(-1) + v(+1) + v(-2) + ...``: exact zeros stay zero).
    Inner loops run over row views from index 0 (no negative-index checks: they vectorize)."""
    d, h, w = x.shape
    row = np.empty((h, w), np.float32)
    ml = np.empty(w, np.float32)
    rw, rh = min(window // 2, w - 1), min(window // 2, h - 1)
    lo, hi = min(step, w), max(w - step, min(step, w))         # columns whose neighbours are inside
    two, zero = np.float32(2.0), np.float32(0.0)
    for p in range(d):
        img = x[p]
        for i in range(h):
            line, up, down = img[i], img[max(i - step, 0)], img[min(i + step, h - 1)]
            left, mid, right, top, bottom, inner = (line[:hi - step], line[lo:hi], line[2 * step:],
                                                    up[lo:hi], down[lo:hi], ml[lo:hi])
            for j in range(hi - lo):
                c = two * mid[j]
                inner[j] = abs((c - left[j]) - right[j]) + abs((c - top[j]) - bottom[j])
            for e in range(w - hi + lo):                         # the edge columns, neighbours clamped
                j = e if e < lo else hi + e - lo
                c = two * line[j]
                ml[j] = abs((c - line[max(j - step, 0)]) - line[min(j + step, w - 1)]) + abs((c - up[j]) - down[j])
            if threshold > zero:
                for j in range(w):
                    ml[j] = ml[j] if ml[j] >= threshold else zero
            out = row[i]
            for j in range(w):
                out[j] = ml[j]
            for k in range(1, rw + 1):
                shifted, ahead = out[k:], ml[k:]
                for j in range(w - k):
                    shifted[j] += ml[j]
                for j in range(w - k):
                    out[j] += ahead[j]
        for i in range(h):
            out = f[p, i]
            for j in range(w):
                out[j] = row[i, j]
            for k in range(1, rh + 1):
                if i - k >= 0:
                    other = row[i - k]
                    for j in range(w):
                        out[j] += other[j]
                if i + k < h:
                    other = row[i + k]
                    for j in range(w):
                        out[j] += other[j]


@njit(cache=True)
def _order_pair(a, k):
    """The ``k``-th and ``k+1``-th smallest of ``a`` (1-D, nonnegative; the last twice when
    ``k + 1`` is past the end), sorting only the top histogram bins that hold them."""
    n, top, bins = a.size, a.max(), 256
    if top <= 0:
        return a[0], a[0]
    scale = bins / np.float64(top)
    counts = np.zeros(bins, np.int64)
    for v in a:
        counts[min(int(v * scale), bins - 1)] += 1
    b, held = bins - 1, counts[bins - 1]
    while held < n - k:                                          # bins from the top until rank k is in
        b -= 1
        held += counts[b]
    sel = np.empty(held, a.dtype)
    m = 0
    for v in a:
        if min(int(v * scale), bins - 1) >= b:
            sel[m] = v
            m += 1
    sel.sort()
    first = k - (n - held)                                       # rank k's place among the selected
    return sel[first], sel[min(first + 1, held - 1)]


@njit(cache=True, parallel=True)
def fused_depth(x, planes, window, step, threshold, min_confidence, focus, depth, conf, index, fused):
    """x (T, D, H, W) float32 C-contiguous, planes (D,) float32 -> fills depth, conf (T, H, W)
    float32, index (T, H, W) int64, fused (T, H, W) float32 and, unless it has 0 frames, focus
    (T, D, H, W) float32 (see :func:`focus.depth_from_focus`)."""
    t, d, h, w = x.shape
    n = h * w
    q = 0.99 * (n - 1)                                           # torch.quantile's linear rule
    kq = int(q)
    qfrac = np.float32(q - kq)
    nan, tiny, half = np.float32(np.nan), np.float32(1e-30), np.float32(0.5)
    zero, one = np.float32(0.0), np.float32(1.0)
    for s in prange(t):
        f = focus[s] if focus.shape[0] else np.empty((d, h, w), np.float32)
        _frame_focus(x[s], f, window, step, threshold)
        peak = np.empty((h, w), np.float32)
        arg = np.empty(w, np.int64)
        total = np.empty(w, np.float32)
        for i in range(h):
            best = peak[i]
            first = f[0, i]
            for j in range(w):                                   # max over the planes, first on ties
                best[j], arg[j], total[j] = first[j], 0, first[j]
            for p in range(1, d):
                plane = f[p, i]
                for j in range(w):
                    v = plane[j]
                    total[j] += v
                    up = v > best[j]
                    best[j] = v if up else best[j]
                    arg[j] = p if up else arg[j]
            depth_i, index_i, fused_i, conf_i = depth[s, i], index[s, i], fused[s, i], conf[s, i]
            for j in range(w):
                a, b = arg[j], best[j]
                index_i[j] = a
                fused_i[j] = x[s, a, i, j]
                conf_i[j] = (b - total[j] / np.float32(d)) / max(b, tiny)          # the prominence, for now
                if d > 2 and 1 <= a <= d - 2:                    # parabola through the peak's neighbours
                    fm, fp = f[a - 1, i, j], f[a + 1, i, j]
                    den = (fm - np.float32(2.0) * b) + fp
                    if den < 0:
                        pos = np.float32(a) + min(max(half * (fm - fp) / den, -half), half)
                        lo = min(np.floor(pos), np.float32(d - 2))
                        seg = int(lo)
                        depth_i[j] = planes[seg] + (pos - lo) * (planes[seg + 1] - planes[seg])
                        continue
                seg = min(a, d - 2)                              # pos = a: np.interp at a node
                depth_i[j] = planes[seg] + np.float32(a - seg) * (planes[seg + 1] - planes[seg])
        below, above = _order_pair(peak.ravel(), kq)
        ref = below + qfrac * (above - below)                    # the peak's 99th percentile in the frame
        for i in range(h):
            depth_i, conf_i, peak_i = depth[s, i], conf[s, i], peak[i]
            for j in range(w):
                share = min(peak_i[j] / max(ref, tiny), one) if ref > 0 else zero
                c = min(max(conf_i[j] * share, zero), one)
                conf_i[j] = c
                depth_i[j] = depth_i[j] if c >= min_confidence else nan


def run(x: np.ndarray, planes: np.ndarray, window: int, step: int, threshold: float, min_confidence: float,
        keep_focus: bool, threads: int):
    """x (T, D, H, W) float32, planes (D,) -> ``(focus or None, depth, conf, index, fused)`` numpy,
    on ``threads`` threads (checked arguments: see :func:`focus.focus_and_depth`)."""
    t, d, h, w = x.shape
    x = np.ascontiguousarray(x, dtype=np.float32)
    focus = np.empty((t if keep_focus else 0, d, h, w), np.float32)
    depth, conf, fused = (np.empty((t, h, w), np.float32) for _ in range(3))
    index = np.empty((t, h, w), np.int64)
    with _LOCK:
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
        fused_depth(x, np.ascontiguousarray(planes, dtype=np.float32), int(window), int(step),
                    np.float32(threshold), np.float32(min_confidence), focus, depth, conf, index, fused)
    return (focus if keep_focus else None), depth, conf, index, fused
