"""Which time rows of a capture hold light: the others are reconstructed as exact zeros.

A streak capture is mostly dark before the pulse arrives and after it leaves; no backend
needs to run there. :func:`lit_frames` decides per frame from a noise floor that the
capture itself gives. Each view of a frame first loses its own baseline (the median of its
measured bins). The darkest rows (by measured-bin energy; rows that are all zero, e.g.
outside the distortion-corrected field, left out) are taken as signal-free: their per-bin
median is the background ``mu`` (V, B) and the RMS of their w-bin sums about it, per view,
the noise ``sigma_w`` (V,). A frame's score is, per view, the largest excess over ``mu``
summed over ``w`` bins (``w`` in :data:`WINDOWS`: a thin fibre to the whole disc) in units of
``sigma_w``; then the median over the views that frame observes (a view with no nonzero bin
lies outside the corrected field in that row). Light in the scene reaches every lenslet, so
it raises every view; a hot pixel or a cosmic ray in one view does not move the median. The
noise is then estimated once more on every row that scored at most the threshold, and the
frames scoring above it are lit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Score above which a frame is lit (noise units). On dark rows the score is the median over
#: the views of a maximum over ~1000 windows of noise: below 3 for Gaussian noise; the DOF
#: straight fibre's signal-free rows 480-950 score 2.5-6.6, median 4.5 (README, "Speed of a
#: whole capture; signal-free frames": the frames each capture keeps, against FISTA's cube).
THRESHOLD = 6.0
#: Window widths in bins over which the excess is summed.
WINDOWS = (3, 15, 63, 255)
#: Share of the non-empty rows, the darkest, taken as signal-free (at least ``MIN_FLOOR_ROWS``);
#: a stream of fewer than ``MIN_ROWS`` non-empty rows keeps every non-empty frame.
FLOOR_FRACTION = 0.02
MIN_FLOOR_ROWS = 8
MIN_ROWS = 50


@dataclass(frozen=True)
class LitFrames:
    """The decision of :func:`lit_frames`.

    Attributes:
        mask: (T,) bool, True for a frame that holds light.
        score: (T,) float, the frame's score in noise units (0 for an all-zero frame).
        threshold: the score a lit frame exceeds.
        floor_rows: how many rows the noise floor was estimated on (0: none; all kept).
        note: why every frame was kept without a floor, or None.
    """

    mask: np.ndarray
    score: np.ndarray
    threshold: float
    floor_rows: int
    note: str | None = None

    @property
    def count(self) -> int:
        return int(self.mask.sum())

    def runs(self) -> list[list[int]]:
        """The lit rows as half-open runs ``[[start, stop], ...]``."""
        edges = np.flatnonzero(np.diff(np.concatenate([[0], self.mask.astype(np.int8), [0]])))
        return edges.reshape(-1, 2).tolist()

    def attrs(self) -> dict:
        """What a cube file records of the decision (JSON-serialisable)."""
        return {"lit_frames": self.count, "lit_rows": self.runs(), "lit_threshold": self.threshold,
                "lit_floor_rows": self.floor_rows, **({"lit_note": self.note} if self.note else {})}


def lit_frames(frames, measured: np.ndarray | None = None, *, threshold: float = THRESHOLD,
               floor_fraction: float = FLOOR_FRACTION) -> LitFrames:
    """Decide which frames hold light (module doc).

    Args:
        frames: sinograms (T, V, B), finite.
        measured: (V, B) bool, the bins that are data (None: all).
        threshold: lit above this score (noise units), > 0.
        floor_fraction: share of the non-empty rows, the darkest, that estimate the floor (0, 0.5].

    Returns:
        :class:`LitFrames`.
    """
    y = np.asarray(frames)
    if y.ndim != 3 or y.shape[0] == 0:
        raise ValueError(f"lit_frames needs sinograms (T, views, bins) with T >= 1, got shape {y.shape}")
    if y.dtype.kind not in "fiu":
        raise ValueError(f"lit_frames needs real-valued frames, got dtype {y.dtype}")
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a finite number > 0, got {threshold}")
    if not (np.isfinite(floor_fraction) and 0 < floor_fraction <= 0.5):
        raise ValueError(f"floor_fraction must lie in (0, 0.5], got {floor_fraction}")
    t, v, b = y.shape
    m = np.ones((v, b), bool) if measured is None else np.asarray(measured, bool)
    if m.shape != (v, b):
        raise ValueError(f"measured mask must be ({v}, {b}) like the frames' views and bins, got {m.shape}")
    y = np.where(m, y, 0).astype(np.float32, copy=False)
    nonzero = np.any(y != 0, axis=(1, 2))
    n_rows = int(nonzero.sum())
    if n_rows < MIN_ROWS:
        note = f"{n_rows} non-empty rows are too few (< {MIN_ROWS}) for a noise floor: every non-empty frame is kept"
        return LitFrames(nonzero.copy(), np.where(nonzero, np.inf, 0).astype(np.float32), float(threshold), 0, note)
    n_floor = max(MIN_FLOOR_ROWS, int(np.ceil(floor_fraction * n_rows)))
    energy = np.abs(y).sum((1, 2))
    observed = np.any(y != 0, axis=2)                                           # (T, V)
    # Each view's own baseline (median of its measured bins) goes first: an offset uniform
    # over a view (background the dark frame did not remove, varying from row to row) is not light.
    # One partition finds every view's median: its unmeasured bins sort last (+inf).
    count = np.maximum(m.sum(1), 1)
    lo, hi, views = (count - 1) // 2, count // 2, np.arange(v)
    part = np.partition(np.where(m, y, np.inf), np.unique(np.r_[lo, hi]), axis=2)
    y = np.where(m, y - 0.5 * (part[:, views, lo] + part[:, views, hi])[:, :, None], 0).astype(np.float32)
    cum = _cumsum(y)
    windows = {w: cum[:, :, w:] - cum[:, :, :-w] for w in sorted({min(w, b) for w in WINDOWS})}  # (T, V, P_w)
    rows = np.flatnonzero(nonzero)
    floor = rows[np.argsort(energy[rows], kind="stable")[:n_floor]]             # (F,) row indices
    score = _score(windows, y, m, observed, nonzero, floor)
    # The darkest rows by energy are also the quietest: their noise is low. Once more with every
    # non-empty row below the threshold as the floor (a truncated, so still slightly low, estimate).
    below = nonzero & (score <= threshold)
    if below.sum() > n_floor:
        floor = np.flatnonzero(below)
        score = _score(windows, y, m, observed, nonzero, floor)
    return LitFrames(score > threshold, score, float(threshold), int(floor.size))


def _cumsum(y: np.ndarray) -> np.ndarray:
    """Running sums along the bins with a leading 0: (..., B) -> (..., B + 1), float32."""
    return np.concatenate([np.zeros((*y.shape[:-1], 1), np.float32), np.cumsum(y, axis=-1, dtype=np.float32)], -1)


def _score(windows: dict, y: np.ndarray, m: np.ndarray, observed: np.ndarray, nonzero: np.ndarray,
           floor: np.ndarray) -> np.ndarray:
    """Scores (T,) of baseline-free frames ``y`` (T, V, B), whose w-bin sums are ``windows``,
    against the floor rows ``floor``."""
    t, v, b = y.shape
    cum_mu = _cumsum(np.median(y[floor], 0) * m)                                # (V, B + 1)
    best = np.full((t, v), -np.inf, np.float32)
    for w, window in windows.items():
        excess = window - (cum_mu[:, w:] - cum_mu[:, :-w])                      # (T, V, positions)
        # The noise of a w-bin sum, measured on the floor rows: neighbouring bins are correlated
        # (interpolation in the distortion correction, the optics), so it is not sqrt(w) sigma.
        sq = (excess[floor] ** 2).mean((0, 2))                                  # (V,)
        # A view whose floor is all alike (sparse photon counts) takes the pooled noise of all
        # views, never zero: every floor row holds at least one nonzero bin.
        sigma = np.sqrt(np.where(sq > 0, sq, sq.mean()))
        np.maximum(best, excess.max(2) / np.maximum(sigma, np.finfo(np.float32).tiny), out=best)
    # A view without a single nonzero bin in a frame lies outside the distortion-corrected field
    # there (the field's edge crosses the sub-images at different rows): it says nothing.
    best[~observed] = np.nan
    score = np.zeros(t, np.float32)
    score[nonzero] = np.nanmedian(best[nonzero], 1)
    return score
