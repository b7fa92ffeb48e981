"""FashionMNIST-like garment and shoe silhouettes, synthesised (``fashion_style``).

Ten classes in FashionMNIST's order. Every class is a parametric outline (a polygon
with random proportions: sleeve length and angle, neck depth, flare, heel height,
...) plus thin parts drawn as pen strokes (sandal straps, bag handles) and seams
drawn as darker lines (plackets, waistbands, soles, laces, buttons). The shape is
fitted into the 28 x 28 canvas with its longer side filling it, as FashionMNIST
was made, then shaded: a base grey level, a smooth gradient and folds, a rim that
darkens or brightens the outline, a sole or waistband band, and a texture (none,
stripes, checks or knit noise).
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .render import draw_strokes, fill_polygons, spline_matrix

CANVAS = 28
CLASS_NAMES = ("t-shirt/top", "trouser", "pullover", "dress", "coat",
               "sandal", "shirt", "sneaker", "bag", "ankle boot")
P_MAX = 20          # polygon vertices
K_PART = 256        # stroke points of additive parts
K_SEAM = 200        # stroke points of seams
SEAM_SIGMA_PX = 0.4  # thinnest seam (canvas pixels)
_NECK = np.deg2rad([150, 120, 90, 60, 30])


class _Shape:
    """Unit-box geometry of m samples of one class (x right, y down)."""

    def __init__(self, m: int):
        self.m = m
        self.poly: list[np.ndarray] = []       # vertices, each (m, 2)
        self.parts: list[tuple[np.ndarray, np.ndarray, bool]] = []   # (ctrl (m,C,2), sigma (m,), closed)
        self.seams: list[tuple[np.ndarray, np.ndarray, bool]] = []
        self.band = (np.full(m, 2.0), np.ones(m))   # (unit y, gain below it)

    def v(self, x, y):
        self.poly.append(np.stack(np.broadcast_arrays(x, y), -1) * np.ones((self.m, 1)))

    def mirror(self, right: list[tuple], neck: tuple | None = None):
        """Polygon from the right half (top to bottom), mirrored; ``neck`` = (half width, top, depth)."""
        for x, y in right:
            self.v(x, y)
        for x, y in reversed(right):
            self.v(1 - np.asarray(x), y)
        if neck is not None:
            nw, top, nd = neck
            for a in _NECK:
                self.v(0.5 + nw * np.cos(a), top + nd * np.sin(a))

    def _ctrl(self, points):
        return np.stack([np.stack([np.broadcast_to(x, (self.m,)), np.broadcast_to(y, (self.m,))], -1)
                         for x, y in points], 1)

    def part(self, points, sigma, closed=False):
        self.parts.append((self._ctrl(points), np.broadcast_to(sigma, (self.m,)), closed))

    def seam(self, points, sigma=0.012, closed=False):
        self.seams.append((self._ctrl(points), np.broadcast_to(sigma, (self.m,)), closed))


def _top(s: _Shape, U, rng, long: float, hem, neck_depth, sleeve_len, body, shoulder):
    """Shared outline of tops: ``long`` (m,) in [0, 1] blends a short sleeve angled
    out (t-shirt) into a long sleeve hanging beside the body (pullover, coat)."""
    nw, top = U(0.09, 0.16), 0.02
    sa = (1 - long) * U(0.35, 0.8) + long * U(1.2, 1.42)            # sleeve angle below horizontal
    sw = (1 - long) * U(0.13, 0.2) + long * U(0.1, 0.14)            # sleeve width (cuff)
    bx, by = 0.5 + shoulder, top + 0.04
    cx, cy = bx + sleeve_len * np.cos(sa), by + sleeve_len * np.sin(sa)
    dx, dy = cx - sw * np.sin(sa), cy + sw * np.cos(sa)
    ex, ey = 0.5 + body, by + U(0.16, 0.26)
    s.mirror([(0.5 + nw, top), (bx, by), (cx, cy), (dx, dy), (ex, ey), (ex + U(-0.02, 0.04), hem)],
             neck=(nw, top, neck_depth))
    for sign in (1, -1):                                            # armhole seams
        s.seam([(0.5 + sign * (bx - 0.5), by), (0.5 + sign * (ex - 0.5), ey)], 0.01)
    return nw, top


def _build(label: int, m: int, rng: np.random.Generator) -> _Shape:
    U = lambda a, b: rng.uniform(a, b, m)  # noqa: E731
    s = _Shape(m)
    if label == 0:      # t-shirt/top
        _top(s, U, rng, np.zeros(m), U(0.9, 0.99), U(0.03, 0.12), U(0.1, 0.2), U(0.2, 0.28), U(0.22, 0.3))
    elif label == 1:    # trouser
        wt = U(0.17, 0.24)
        hh = wt + U(0.0, 0.05)
        ho = hh + U(-0.06, 0.05)
        lw = np.minimum(U(0.13, 0.2), ho - 0.03)
        cy = U(0.2, 0.36)
        for x, y in [(0.5 - wt, 0.01), (0.5 + wt, 0.01), (0.5 + hh, 0.22), (0.5 + ho, 0.99),
                     (0.5 + ho - lw, 0.99), (0.5, cy), (0.5 - ho + lw, 0.99), (0.5 - ho, 0.99), (0.5 - hh, 0.22)]:
            s.v(x, y)
        s.seam([(0.5 - wt, 0.06), (0.5 + wt, 0.06)], 0.012)
        s.seam([(0.5, 0.06), (0.5, cy - 0.03)], 0.01)
    elif label in (2, 4, 6):    # pullover, coat, shirt: long sleeves (shirts sometimes short)
        long = np.ones(m) if label != 6 else (rng.random(m) < 0.7).astype(float)
        hem = U(0.92, 0.99) if label == 4 else U(0.85, 0.97)
        depth = U(0.12, 0.3) if label == 4 else U(0.03, 0.1)
        sh = U(0.2, 0.28)
        body = sh + (U(-0.02, 0.03) if label == 4 else U(-0.04, 0.0))
        nw, top = _top(s, U, rng, long, hem, depth, long * U(0.72, 0.9) + (1 - long) * U(0.12, 0.2), body, sh)
        if label == 2:
            s.seam([(0.5 - body, hem - 0.06), (0.5 + body, hem - 0.06)], 0.012)
        else:
            y0 = top + depth + (0.0 if label == 4 else 0.1)
            s.seam([(0.5, y0), (0.5, hem)], 0.012)                     # opening / placket
            s.seam([(0.5 - nw, top), (0.5 - 0.06, y0 + 0.04), (0.5, y0)], 0.012)   # collar / lapels
            s.seam([(0.5 + nw, top), (0.5 + 0.06, y0 + 0.04), (0.5, y0)], 0.012)
            for k in range(3):                                         # buttons: short dark dots
                yb = y0 + (hem - y0) * (0.15 + 0.25 * k)
                s.seam([(0.53, yb), (0.535, yb + 0.005)], U(0.01, 0.02))
            if label == 4:
                s.seam([(0.5 + body * 0.3, 0.68), (0.5 + body * 0.8, 0.68)], 0.012)
                s.seam([(0.5 - body * 0.8, 0.68), (0.5 - body * 0.3, 0.68)], 0.012)
    elif label == 3:    # dress
        tw, nd = U(0.1, 0.17), U(0.02, 0.12)
        sl = (rng.random(m) < 0.4) * U(0.08, 0.15)
        bw, ww, wy, hw = U(0.13, 0.2), U(0.1, 0.16), U(0.3, 0.42), U(0.25, 0.48)
        s.mirror([(0.5 + tw * 0.6, 0.02), (0.5 + tw, 0.03), (0.5 + tw + sl, 0.03 + 0.8 * sl),
                  (0.5 + tw + sl - 0.04 * (sl > 0), 0.03 + 0.8 * sl + 0.1 * (sl > 0)),
                  (0.5 + bw, 0.15), (0.5 + ww, wy), (0.5 + hw, 0.98)], neck=(tw * 0.6, 0.02, nd))
        s.seam([(0.5 - ww, wy), (0.5 + ww, wy)], 0.012)
    elif label == 5:    # sandal: a sole band with straps drawn as strokes
        hh, th = (rng.random(m) < 0.4) * U(0.1, 0.3), U(0.04, 0.08)
        xs = np.linspace(0.02, 0.98, 7)
        yb = [0.9 - hh * (1 - x) ** 2 for x in xs]
        for x, y in zip(xs, yb):
            s.v(x, y)
        for x, y in zip(xs[::-1], yb[::-1]):
            s.v(x, y - th)
        s.part([(0.12, 0.9 - hh * 0.77), (0.12, 0.97)], np.where(hh > 0, U(0.02, 0.04), 0.0))
        top = lambda x: 0.9 - hh * (1 - x) ** 2 - th  # noqa: E731
        sig = U(0.025, 0.045)
        arch = lambda x0, x1, h: [(x0, top(x0)), ((x0 + x1) / 2, top((x0 + x1) / 2) - h), (x1, top(x1))]  # noqa: E731
        s.part(arch(U(0.7, 0.78), U(0.9, 0.97), U(0.08, 0.2)), sig)                 # toe strap
        s.part(arch(U(0.42, 0.52), U(0.7, 0.8), U(0.15, 0.3)), sig)                 # instep strap
        xa, ya = U(0.15, 0.3), U(0.25, 0.45)
        s.part([(0.06, top(0.06)), (xa, top(xa) - ya), (0.55, top(0.55))], sig * (rng.random(m) < 0.7))
        s.part([(xa - 0.1, top(xa) - ya), (xa, top(xa) - ya - 0.05), (xa + 0.1, top(xa) - ya),
                (xa, top(xa) - ya + 0.05)], sig * (rng.random(m) < 0.5), closed=True)  # ankle loop
    elif label == 7:    # sneaker
        h, cd = U(-0.08, 0.08), U(0.02, 0.1)
        for x, y in [(0.02, 0.88), (0.03, 0.45 + h), (0.2, 0.5 + h + cd), (0.38, 0.36 + h), (0.46, 0.42 + h),
                     (0.7, 0.58 + h * 0.5), (0.9, 0.65), (0.98, 0.75), (0.98, 0.9), (0.5, 0.93)]:
            s.v(x, y)
        sole = U(0.78, 0.84)
        s.seam([(0.02, sole), (0.5, sole + 0.02), (0.98, sole)], 0.012)
        s.band = (sole, U(0.55, 1.6))
        for k in range(3):
            x = 0.44 + 0.08 * k
            s.seam([(x - 0.03, 0.47 + h + 0.05 * k), (x + 0.04, 0.44 + h + 0.05 * k)], 0.01)
    elif label == 8:    # bag
        t, tw, bw = U(0.3, 0.5), U(0.3, 0.42), U(0.36, 0.48)
        c = U(0.02, 0.06)
        for x, y in [(0.5 - tw, t + c), (0.5 - tw + c, t), (0.5 + tw - c, t), (0.5 + tw, t + c),
                     (0.5 + bw, 0.98 - c), (0.5 + bw - c, 0.98), (0.5 - bw + c, 0.98), (0.5 - bw, 0.98 - c)]:
            s.v(x, y)
        hx = U(0.12, 0.28)
        s.part([(0.5 - hx, t + 0.01), (0.5 - hx * 0.8, t - U(0.15, 0.3)), (0.5 + hx * 0.8, t - U(0.15, 0.3)),
                (0.5 + hx, t + 0.01)], U(0.015, 0.035) * (rng.random(m) < 0.75))
        flap = t + U(0.1, 0.3)
        s.seam([(0.5 - tw, flap), (0.5, flap + U(0.0, 0.12)), (0.5 + tw, flap)], 0.012 * (rng.random(m) < 0.6))
    else:               # ankle boot
        sw = U(0.3, 0.45)
        for x, y in [(0.05, 0.02), (0.05 + sw, 0.02), (0.08 + sw, 0.42), (0.62, 0.56), (0.85, 0.64),
                     (0.97, 0.75), (0.98, 0.9), (0.45, 0.9), (0.38, 0.86), (0.3, 0.97), (0.05, 0.97), (0.03, 0.5)]:
            s.v(x, y)
        sole = U(0.82, 0.88)
        s.seam([(0.3, sole), (0.98, sole)], 0.012)
        s.band = (sole, U(0.5, 1.5))
        s.seam([(0.05, 0.07), (0.05 + sw, 0.07)], 0.012)
        s.seam([(0.2, 0.1), (0.25, 0.4), (0.2, 0.75)], 0.012 * (rng.random(m) < 0.5))
    return s


def _strokes(items, m: int, K: int) -> tuple[np.ndarray, np.ndarray]:
    """Stroke list -> points (m, K, 3) with stroke ids, sigma (m, K); unused points id -1.
    A stroke with sigma 0 is absent. Points are spaced at most ~1.6 pen sigmas apart
    (the ripple of the Gaussian sum stays below 1%)."""
    pts, sig = np.zeros((m, K, 3)), np.full((m, K), 1e-3)
    pts[..., 2] = -1
    at = 0
    for sid, (ctrl, sigma, closed) in enumerate(items):
        ring = np.concatenate([ctrl, ctrl[:, :1]], 1) if closed else ctrl
        chord = np.linalg.norm(np.diff(ring, axis=1), axis=-1)
        pen = max(float(np.min(sigma, initial=np.inf, where=sigma > 0)) * CANVAS, SEAM_SIGMA_PX)
        per_span = max(2, int(np.ceil(chord.max() * CANVAS / (1.6 * min(pen, 2.0)))))
        M = spline_matrix(ctrl.shape[1], per_span, closed)
        k = M.shape[0]
        if at + k > K:
            raise AssertionError(f"garment strokes need more than K={K} points")
        pts[:, at:at + k, :2] = np.einsum("kc,mcd->mkd", M, ctrl)
        pts[:, at:at + k, 2] = np.where(sigma > 0, sid, -1)[:, None]
        sig[:, at:at + k] = np.maximum(sigma, 1e-3)[:, None]
        at += k
    return pts, sig


def draw_garments(n: int, rng: np.random.Generator, labels: np.ndarray | None = None) -> dict:
    """Random garment geometry and shading for n samples (fixed draw order)."""
    if labels is None:
        labels = rng.integers(0, 10, n)
    labels = np.asarray(labels, np.int64)
    poly, parts, psig = np.zeros((n, P_MAX, 2)), np.zeros((n, K_PART, 3)), np.zeros((n, K_PART))
    seams, ssig = np.zeros((n, K_SEAM, 3)), np.zeros((n, K_SEAM))
    band = np.zeros((n, 2))
    for lab in range(10):
        sel = np.flatnonzero(labels == lab)
        if sel.size == 0:
            continue
        s = _build(lab, sel.size, rng)
        p = np.stack(s.poly, 1)
        poly[sel] = np.concatenate([p, np.repeat(p[:, -1:], P_MAX - p.shape[1], 1)], 1)
        parts[sel], psig[sel] = _strokes(s.parts, sel.size, K_PART)
        seams[sel], ssig[sel] = _strokes(s.seams, sel.size, K_SEAM)
        band[sel] = np.stack(s.band, -1)
    flip = (rng.random(n) < 0.5) & np.isin(labels, (5, 7, 8, 9))
    for a in (poly, parts, seams):
        a[flip, :, 0] = 1 - a[flip, :, 0]
    return dict(labels=labels, poly=poly, parts=parts, part_sigma=psig, seams=seams, seam_sigma=ssig,
                band=band, fill=rng.uniform(0.9, 1.0, n), shift=rng.uniform(-0.6, 0.6, (n, 2)),
                base=rng.uniform(0.35, 1.0, n), grad=rng.uniform(-0.35, 0.35, (n, 2)),
                folds=rng.uniform(0, 1, (n, 2, 4)),
                rim=np.where(labels == 5, 1.0, rng.uniform(0.45, 1.35, n)),   # no rim on thin straps
                seam_depth=rng.uniform(0.25, 0.75, n), texture=rng.choice(4, n, p=[0.5, 0.17, 0.13, 0.2]),
                tex_amp=rng.uniform(0.05, 0.22, n), tex_period=rng.uniform(2.5, 6.0, n),
                tex_angle=rng.choice([0.0, np.pi / 2, np.pi / 4, -np.pi / 4], n),
                knit=rng.random((n, CANVAS, CANVAS)))


def _soft(mask: torch.Tensor) -> torch.Tensor:
    """Two 3 x 3 box blurs (about a Gaussian of sigma 1.15 px), zero outside."""
    x = mask[:, None]
    return F.avg_pool2d(F.avg_pool2d(x, 3, 1, 1), 3, 1, 1)[:, 0]


def _trim(pts: np.ndarray) -> np.ndarray | None:
    """Stroke points (m, K, 3) cut to the points any sample uses; None when none."""
    valid = (pts[..., 2] >= 0).any(0)
    return pts[:, :int(np.flatnonzero(valid)[-1]) + 1] if valid.any() else None


def render_garments(p: dict) -> torch.Tensor:
    """28 x 28 garment canvases (n, 28, 28) in [0, 1] from :func:`draw_garments` parameters."""
    n, labels = len(p["labels"]), p["labels"]
    # Classes differ a lot in how many stroke points they use: strokes go class by class.
    groups = [np.flatnonzero(labels == lab) for lab in np.unique(labels)]
    parts = [_trim(p["parts"][sel]) for sel in groups]
    seams = [_trim(p["seams"][sel]) for sel in groups]
    # Fit: the longer side of the outline (with parts) fills the canvas, centred.
    lo, hi = p["poly"].min(1), p["poly"].max(1)
    for sel, pts in zip(groups, parts):
        if pts is not None:
            valid = pts[..., 2:] >= 0
            lo[sel] = np.minimum(lo[sel], np.where(valid, pts[..., :2], np.inf).min(1))
            hi[sel] = np.maximum(hi[sel], np.where(valid, pts[..., :2], -np.inf).max(1))
    k = (CANVAS - 1.5) * p["fill"] / np.max(hi - lo, 1)
    off = CANVAS / 2 - k[:, None] * (lo + hi) / 2 + p["shift"]
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).float()  # noqa: E731

    def draw(sel, pts, sigma, thinnest):
        px = pts.copy()
        px[..., :2] = pts[..., :2] * k[sel, None, None] + off[sel, None, :]
        sig = np.maximum(sigma[sel, :px.shape[1]] * k[sel, None], thinnest)
        return draw_strokes(t(px), t(sig), CANVAS)

    mask = fill_polygons(t(p["poly"] * k[:, None, None] + off[:, None, :]), CANVAS)
    seam = torch.zeros(n, CANVAS, CANVAS)
    for sel, part, sm in zip(groups, parts, seams):
        if part is not None:
            mask[sel] = torch.maximum(mask[sel], draw(sel, part, p["part_sigma"], 0.0))
        if sm is not None:
            seam[sel] = draw(sel, sm, p["seam_sigma"], SEAM_SIGMA_PX)
    # Shading: base level, gradient, two folds, rim, band (sole / waistband).
    u = (torch.arange(CANVAS, dtype=torch.float32) + 0.5) / CANVAS - 0.5
    yy, xx = u[None, :, None], u[None, None, :]
    g, f = t(p["grad"]), t(p["folds"])
    shade = 1 + g[:, 0, None, None] * xx + g[:, 1, None, None] * yy
    for j in range(2):
        fx, fy = 1 + 2 * f[:, j, 0, None, None], 2 * f[:, j, 1, None, None] - 1
        shade = shade + 0.12 * f[:, j, 3, None, None] * torch.cos(
            2 * np.pi * (fx * xx + fy * yy) + 2 * np.pi * f[:, j, 2, None, None])
    rim = t(p["rim"])[:, None, None]
    inner = _soft(mask)
    shade = shade * (rim + (1 - rim) * inner)
    band_y = t(p["band"][:, 0] * k + off[:, 1])[:, None, None]
    rows = (torch.arange(CANVAS, dtype=torch.float32) + 0.5)[None, :, None]
    shade = shade * torch.where(rows > band_y, t(p["band"][:, 1])[:, None, None], torch.ones(()))
    # Texture: 0 none, 1 stripes, 2 checks, 3 knit noise.
    ang, per = t(p["tex_angle"])[:, None, None], t(p["tex_period"])[:, None, None]
    phase = 2 * np.pi * CANVAS * (xx * torch.cos(ang) + yy * torch.sin(ang)) / per
    cross = 2 * np.pi * CANVAS * (-xx * torch.sin(ang) + yy * torch.cos(ang)) / per
    kind = t(p["texture"])[:, None, None]
    tex = torch.where(kind == 1, 0.5 * torch.cos(phase), torch.zeros(()))
    tex = torch.where(kind == 2, 0.5 * torch.cos(phase) * torch.cos(cross), tex)
    tex = torch.where(kind == 3, t(p["knit"]) - 0.5, tex) * t(p["tex_amp"])[:, None, None]
    img = (t(p["base"])[:, None, None] * shade + tex).clamp(0.04, 1.0)
    img = img * (1 - t(p["seam_depth"])[:, None, None] * seam)
    return (img * mask).clamp(0, 1)
