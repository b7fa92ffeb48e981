"""Hidden-volume files and pictures.

``hidden.h5``: ``volume`` (Z, Y, X) float32, ``mip`` (Y, X) its maximum along depth;
attributes ``voxel_size_m``, ``dz_m``, ``origin_m`` (x, y, z of voxel [0, 0, 0]), ``method``
and whatever else the run records. y grows with the row index (pictures put it upwards).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..files import atomic_savefig, atomic_write
from .phasor import VolumeGrid


def write_hidden(path, volume: np.ndarray, grid: VolumeGrid, attrs: dict) -> Path:
    """Write the hidden volume and its depth MIP to HDF5, atomically."""
    import h5py
    volume = np.asarray(volume, dtype=np.float32)
    if volume.shape != grid.shape:
        raise ValueError(f"volume {volume.shape} does not match its grid {grid.shape}")

    def write(f):
        with h5py.File(f, "w") as fh:
            fh.create_dataset("volume", data=volume, compression="gzip", compression_opts=1)
            fh.create_dataset("mip", data=volume.max(0))
            for key, value in {**grid.to_attrs(), **attrs}.items():
                fh.attrs[key] = value
    return atomic_write(path, write)


def save_hidden_png(path, volume: np.ndarray, grid: VolumeGrid, title: str = "",
                    reference: np.ndarray | None = None) -> Path:
    """PNG: depth MIP (front view), depth of the brightest voxel, top view (MIP along y);
    with ``reference`` (Z, Y, X), its depth MIP first."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    z, y, x = grid.axes()
    mip, arg = volume.max(0), volume.argmax(0)
    ext_xy = [x[0], x[-1], y[0], y[-1]]
    panels = 3 + (reference is not None)
    fig, axes = plt.subplots(1, panels, figsize=(3.6 * panels, 3.6), constrained_layout=True)
    axes = list(axes)
    if reference is not None:
        ax = axes.pop(0)
        ax.imshow(reference.max(0), origin="lower", extent=ext_xy, cmap="gray")
        ax.set_title("ground truth (depth MIP)")
    axes[0].imshow(mip, origin="lower", extent=ext_xy, cmap="hot")
    axes[0].set_title("depth MIP")
    depth = np.where(mip >= 0.3 * mip.max(), z[arg], np.nan)
    im = axes[1].imshow(depth, origin="lower", extent=ext_xy, cmap="viridis")
    fig.colorbar(im, ax=axes[1], shrink=0.8, label="z (m)")
    axes[1].set_title("depth of the peak (>30 % MIP)")
    axes[2].imshow(volume.max(1), origin="lower", extent=[x[0], x[-1], z[0], z[-1]], cmap="hot", aspect="auto")
    axes[2].set_title("top view (MIP along y)")
    axes[2].set_ylabel("z (m)")
    for ax in axes[:2]:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    if title:
        fig.suptitle(title)
    out = atomic_savefig(fig, path)
    plt.close(fig)
    return out


def template_correlation(mip: np.ndarray, letter: str, sizes=None, mirror: bool = True) -> dict:
    """Best normalised cross-correlation of a depth MIP (Y, X; y up) with a rendered letter
    over positions (every pixel) and template sizes (default 15-90 % of the MIP's side),
    upright and, with ``mirror``, left-right mirrored (the view through the wall from the
    hidden side). Returns ``{"correlation", "size", "row", "col", "mirrored"}``."""
    from skimage.feature import match_template
    from .render import letter_mask
    mip = np.asarray(mip, dtype=np.float64)
    side = min(mip.shape)
    sizes = np.unique(np.linspace(0.15 * side, 0.9 * side, 16).astype(int)) if sizes is None else sizes
    best = {"correlation": -1.0}
    for size in sizes:
        base = np.flipud(letter_mask(letter, int(size))).astype(np.float64)   # y up, as the MIP
        for mirrored in (False, True) if mirror else (False,):
            tmpl = base[:, ::-1] if mirrored else base
            ncc = match_template(mip, tmpl)
            r, c = np.unravel_index(int(ncc.argmax()), ncc.shape)
            if ncc[r, c] > best["correlation"]:
                best = {"correlation": float(ncc[r, c]), "size": int(size), "row": int(r), "col": int(c),
                        "mirrored": mirrored}
    return best
