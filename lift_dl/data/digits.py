"""Handwritten-looking digits, synthesised (the ``mnist_style`` source).

Each digit class has a few pen-stroke skeletons (control points in a unit box,
x right, y down). A sample jitters every control point, applies a random slant,
rotation and aspect, varies the pen width along the stroke, renders the strokes
at 28 x 28 and normalises them the way MNIST was made: the bounding box scaled so
its longer side is 20 pixels, then the centre of mass moved to the canvas centre.
"""
from __future__ import annotations

import numpy as np
import torch

from .render import draw_strokes, spline_matrix

CANVAS = 28
BOX = 20.0
CLASS_NAMES = tuple(str(d) for d in range(10))

# Strokes per template: (control points, closed). Several styles per digit.
_T = {
    0: [[([(.5, .04), (.82, .25), (.8, .72), (.5, .96), (.2, .74), (.18, .28)], True)],
        [([(.55, .05), (.85, .35), (.7, .85), (.4, .95), (.15, .6), (.3, .15), (.62, .08)], False)]],
    1: [[([(.55, .03), (.45, .97)], False)],
        [([(.3, .22), (.58, .03), (.5, .97)], False)],
        [([(.32, .2), (.56, .03), (.5, .95)], False), ([(.3, .96), (.72, .95)], False)]],
    2: [[([(.18, .25), (.45, .04), (.8, .18), (.72, .5), (.15, .95)], False), ([(.15, .95), (.88, .93)], False)],
        [([(.2, .2), (.55, .03), (.8, .3), (.3, .8), (.2, .95), (.35, .82), (.6, .88), (.9, .95)], False)]],
    3: [[([(.18, .15), (.55, .03), (.8, .2), (.45, .46)], False),
         ([(.45, .46), (.85, .65), (.6, .96), (.15, .85)], False)],
        [([(.2, .1), (.8, .05), (.45, .42), (.85, .68), (.55, .96), (.15, .82)], False)]],
    4: [[([(.62, .03), (.15, .66), (.88, .64)], False), ([(.66, .35), (.64, .97)], False)],
        [([(.22, .03), (.18, .6), (.85, .58)], False), ([(.72, .05), (.7, .97)], False)]],
    5: [[([(.8, .04), (.3, .05)], False),
         ([(.3, .05), (.26, .46), (.6, .38), (.85, .65), (.6, .95), (.18, .86)], False)],
        [([(.82, .06), (.32, .04), (.25, .45), (.62, .4), (.82, .7), (.45, .96), (.15, .8)], False)]],
    6: [[([(.72, .03), (.35, .33), (.2, .7), (.42, .96), (.75, .82), (.7, .56), (.42, .5), (.22, .68)], False)],
        [([(.6, .03), (.25, .5), (.3, .9), (.65, .92), (.75, .65), (.45, .52), (.25, .7)], False)]],
    7: [[([(.15, .08), (.86, .06), (.42, .97)], False)],
        [([(.12, .12), (.85, .06), (.4, .97)], False), ([(.35, .52), (.78, .5)], False)],
        [([(.15, .2), (.2, .06), (.85, .08), (.6, .5), (.48, .96)], False)]],
    8: [[([(.5, .48), (.25, .28), (.5, .04), (.76, .27), (.5, .48), (.2, .72), (.5, .96), (.8, .72)], True)],
        [([(.7, .15), (.5, .04), (.28, .2), (.45, .45), (.78, .7), (.5, .96), (.22, .72), (.55, .45),
           (.74, .2)], False)]],
    9: [[([(.76, .3), (.5, .5), (.24, .3), (.5, .05)], True), ([(.76, .3), (.7, .97)], False)],
        [([(.78, .2), (.48, .45), (.22, .28), (.5, .04), (.8, .2), (.65, .6), (.45, .97)], False)]],
}
_PER_SPAN = 12


def _build_templates():
    """Per template: (label, spline matrix (K, C), stroke id per point (K,), C)."""
    out = []
    for label, styles in _T.items():
        for strokes in styles:
            mats, ids, ctrl = [], [], []
            for sid, (pts, closed) in enumerate(strokes):
                mats.append(spline_matrix(len(pts), _PER_SPAN, closed))
                ids.append(np.full(mats[-1].shape[0], sid))
                ctrl.extend(pts)
            C = len(ctrl)
            M = np.zeros((sum(m.shape[0] for m in mats), C))
            r = c = 0
            for m in mats:
                M[r:r + m.shape[0], c:c + m.shape[1]] = m
                r, c = r + m.shape[0], c + m.shape[1]
            out.append((label, M, np.concatenate(ids), np.asarray(ctrl, dtype=np.float64)))
    return out


TEMPLATES = _build_templates()
_K = max(M.shape[0] for _, M, _, _ in TEMPLATES)


def draw_digits(n: int, rng: np.random.Generator, width: tuple[float, float] = (0.6, 1.25),
                slant: float = 0.35, rotation: float = 12.0, jitter: float = 0.05,
                labels: np.ndarray | None = None) -> dict:
    """Random digit parameters for n samples (every draw in a fixed order, so the
    same generator state gives the same digits). ``width`` is the pen sigma range
    in canvas pixels, ``slant`` the max shear, ``rotation`` the max angle (deg)."""
    if labels is None:
        labels = rng.integers(0, 10, n)
    style = rng.random(n)
    ctrl = np.zeros((n, max(len(t[3]) for t in TEMPLATES), 2))
    tid = np.zeros(n, np.int64)
    by_label = {lab: [i for i, t in enumerate(TEMPLATES) if t[0] == lab] for lab in range(10)}
    for lab, ids in by_label.items():
        sel = labels == lab
        tid[sel] = np.asarray(ids)[np.minimum((style[sel] * len(ids)).astype(int), len(ids) - 1)]
    for t, (_, _, _, base) in enumerate(TEMPLATES):
        ctrl[tid == t, :len(base)] = base
    ctrl += rng.normal(0, jitter, ctrl.shape)
    return dict(labels=np.asarray(labels, np.int64), template=tid, ctrl=ctrl,
                sigma=rng.uniform(*width, n), sigma_var=rng.uniform(0.75, 1.25, ctrl.shape[:2]),
                slant=rng.uniform(-slant, slant, n), rotation=np.deg2rad(rng.uniform(-rotation, rotation, n)),
                aspect=rng.uniform(0.7, 1.15, n))


def render_digits(p: dict) -> torch.Tensor:
    """28 x 28 digit canvases (n, 28, 28) in [0, 1] from :func:`draw_digits` parameters."""
    n = len(p["labels"])
    pts = np.zeros((n, _K, 3))
    pts[..., 2] = -1
    sig = np.ones((n, _K))
    for t, (_, M, ids, base) in enumerate(TEMPLATES):
        sel = p["template"] == t
        if not sel.any():
            continue
        C, K = len(base), M.shape[0]
        pts[sel, :K, :2] = M @ p["ctrl"][sel, :C]
        pts[sel, :K, 2] = ids
        sig[sel, :K] = p["sigma"][sel, None] * np.clip(M @ p["sigma_var"][sel, :C, None], 0.5, 1.5)[..., 0]
    # Slant (shear), aspect and rotation about the box centre.
    x, y = pts[..., 0] - 0.5, pts[..., 1] - 0.5
    x = (x - p["slant"][:, None] * y) * p["aspect"][:, None]
    c, s = np.cos(p["rotation"])[:, None], np.sin(p["rotation"])[:, None]
    x, y = c * x - s * y, s * x + c * y
    # MNIST normalisation: longer bbox side (with the pen) -> 20 px, then centre of mass -> centre.
    valid = pts[..., 2] >= 0
    big = np.where(valid, 0, np.inf)
    lo_x, hi_x = np.min(x + big, 1), np.max(x - big, 1)
    lo_y, hi_y = np.min(y + big, 1), np.max(y - big, 1)
    pen = 2.2 * p["sigma"]
    k = (BOX - pen) / np.maximum(hi_x - lo_x, hi_y - lo_y)
    x = (x - (lo_x + hi_x)[:, None] / 2) * k[:, None]
    y = (y - (lo_y + hi_y)[:, None] / 2) * k[:, None]
    sig_t = torch.from_numpy(sig).float()
    pts[..., 0], pts[..., 1] = x + CANVAS / 2, y + CANVAS / 2
    img = draw_strokes(torch.from_numpy(pts).float(), sig_t, CANVAS)
    return _centre_of_mass(img)


def _centre_of_mass(img: torch.Tensor) -> torch.Tensor:
    """Shift each canvas by whole pixels so its centre of mass is nearest the centre."""
    n, h, w = img.shape
    mass = img.sum((1, 2)).clamp(min=1e-6)
    r = torch.arange(h, dtype=img.dtype)
    cy = (img.sum(2) * r).sum(1) / mass
    cx = (img.sum(1) * r).sum(1) / mass
    dy = torch.round((h - 1) / 2 - cy).long().clamp(-3, 3)
    dx = torch.round((w - 1) / 2 - cx).long().clamp(-3, 3)
    rows = (torch.arange(h)[None, :] - dy[:, None])           # source row of each output row
    cols = (torch.arange(w)[None, :] - dx[:, None])
    ok = ((rows >= 0) & (rows < h))[:, :, None] & ((cols >= 0) & (cols < w))[:, None, :]
    out = img[torch.arange(n)[:, None, None], rows.clamp(0, h - 1)[:, :, None], cols.clamp(0, w - 1)[:, None, :]]
    return out * ok
