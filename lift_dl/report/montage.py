"""PNG montage of a datacube: selected frames, the maximum intensity projection over
time and the time at which every pixel peaks (where the light pulse is when)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..files import atomic_savefig


_BLOCK = 64  # frames read at a time: a cube on disk is never loaded whole


def summarize(cube) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Energy per frame (T,), maximum over time (N, N) and the frame index of each
    pixel's maximum (N, N), reading ``cube`` (array, memmap or HDF5 dataset) in blocks."""
    energy, mip, arg = [], None, None
    for start in range(0, cube.shape[0], _BLOCK):
        block = np.asarray(cube[start:start + _BLOCK], dtype=np.float64)
        energy.append(np.abs(block).sum((1, 2)))
        bmax, barg = block.max(0), block.argmax(0) + start
        if mip is None:
            mip, arg = bmax, barg
        else:
            arg = np.where(bmax > mip, barg, arg)
            mip = np.maximum(mip, bmax)
    return np.concatenate(energy), mip, arg


def pick_frames(energy: np.ndarray, n: int = 8, threshold: float = 0.05) -> np.ndarray:
    """``n`` frame indices spread evenly over the frames that hold signal (energy above
    ``threshold`` times the brightest frame's); all frames if none stand out."""
    energy = np.asarray(energy, dtype=np.float64)
    lit = np.flatnonzero(energy >= threshold * energy.max()) if energy.max() > 0 else np.arange(len(energy))
    lit = lit if lit.size else np.arange(len(energy))
    return np.unique(lit[np.linspace(0, lit.size - 1, min(n, lit.size)).round().astype(int)])


def save_montage(cube, path, frames=None, n: int = 8, title: str | None = None,
                 row_offset: int = 0, cmap: str = "hot") -> Path:
    """Write a montage PNG (atomically).

    Args:
        cube: (T, N, N) images (array, memmap or HDF5 dataset).
        path: output ``.png``.
        frames: indices into ``cube`` to show; default :func:`pick_frames`.
        n: frames to pick when ``frames`` is None.
        title: figure title.
        row_offset: time row of ``cube[0]`` in the capture, for the labels.
        cmap: colour map of the frames and the projection.

    Each frame is scaled to its own peak; the last two panels are the maximum intensity
    projection over all frames and the time row of each pixel's peak (shown where the
    projection exceeds 10 % of its maximum).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shape = tuple(getattr(cube, "shape", ()))
    if len(shape) != 3 or shape[0] == 0:
        raise ValueError(f"cube must be (T, N, N) with T >= 1, got shape {shape}")
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"montage must be a .png file, got {path}")
    energy, mip, peak = summarize(cube)
    if not (np.all(np.isfinite(energy)) and np.all(np.isfinite(mip))):
        raise ValueError("cube contains NaN or Inf")
    frames = pick_frames(energy, n) if frames is None else np.asarray(frames, dtype=int).reshape(-1)
    if frames.size == 0 or frames.min() < 0 or frames.max() >= shape[0]:
        raise ValueError(f"frame indices must lie in [0, {shape[0]}), got {frames.tolist()}")
    peak_row = peak + row_offset
    panels = len(frames) + 2
    cols = min(panels, 5)
    rows = -(-panels // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.7 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, k in zip(axes.ravel(), frames):
        img = np.asarray(cube[int(k)])
        ax.imshow(img, cmap=cmap, vmin=0, vmax=max(float(img.max()), 1e-12))
        ax.set_title(f"row {k + row_offset}", fontsize=9)
    ax = axes.ravel()[len(frames)]
    ax.imshow(mip, cmap=cmap, vmin=0)
    ax.set_title("max over time", fontsize=9)
    ax = axes.ravel()[len(frames) + 1]
    shown = np.ma.masked_where(mip < 0.1 * mip.max(), peak_row)
    im = ax.imshow(shown, cmap="viridis")
    ax.set_title("time row of peak", fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    return finish_figure(fig, path, title, dpi=110)


def finish_figure(fig, path, title: str | None = None, dpi: int = 110) -> Path:
    """Title, tight layout, atomic PNG write, and the figure closed whatever happens."""
    import matplotlib.pyplot as plt
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    try:
        return atomic_savefig(fig, path, dpi=dpi)
    finally:
        plt.close(fig)
