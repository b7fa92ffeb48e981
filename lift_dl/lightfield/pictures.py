"""Pictures of a depth file (``lift depth --montage``): all-in-focus, depth and confidence
of the brightest frame, a few focal slices, and for a transient capture the maximum
intensity projection over time, a depth-coded MIP and the depth of the brightest pixel
against time (z against t); with ``--spots`` the spots and their depths, and the
brightest spot's depth against time."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..files import atomic_savefig
from ..report.montage import summarize
from .spotfit import SURE_STD


def save_depth_montage(depth_file, path) -> Path:
    """Write the PNG montage of an ``lift depth`` output (atomically)."""
    import h5py
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"montage must be a .png file, got {path}")
    with h5py.File(depth_file, "r") as fh:
        aif, depth, conf = fh["all_in_focus"], fh["depth"], fh["confidence"]
        energy, mip, peak = summarize(aif)
        k = int(np.argmax(energy))
        planes = np.asarray(json.loads(fh.attrs["planes"]), dtype=np.float64)   # lists are stored as JSON
        unit = fh.attrs.get("depth_unit", "shear")
        stack = np.asarray(fh["stack"][k]) if "stack" in fh else None
        a, d, c = np.asarray(aif[k]), np.asarray(depth[k]), np.asarray(conf[k])
        transient = aif.shape[0] > 1
        spots = np.asarray(fh["spots"]) if "spots" in fh else None           # (T, K, 3) row, col, depth
        spot_std = np.asarray(fh["spot_fit"])[:, 0, 0] if "spot_fit" in fh else None   # --spot-focus fit
        if transient:
            rows = np.arange(aif.shape[0])
            zt = np.full(aif.shape[0], np.nan)
            dmip = np.full(mip.shape, np.nan)
            for start in range(0, aif.shape[0], 64):
                blk, dep = np.asarray(aif[start:start + 64]), np.asarray(depth[start:start + 64])
                flat = blk.reshape(blk.shape[0], -1).argmax(1)
                zt[start:start + 64] = dep.reshape(dep.shape[0], -1)[np.arange(len(flat)), flat]
                sel = (peak >= start) & (peak < start + 64)
                idx = np.clip(peak - start, 0, blk.shape[0] - 1)
                dmip = np.where(sel, np.take_along_axis(dep, idx[None], 0)[0], dmip)
    slices = [] if stack is None else list(np.linspace(0, len(planes) - 1, min(4, len(planes))).round().astype(int))
    panels = 3 + len(slices) + (3 if transient else 0)
    cols = min(panels, 4)
    rows_ = -(-panels // cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(3.0 * cols, 2.9 * rows_), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    it = iter(axes.ravel())
    ax = next(it)
    ax.imshow(a, cmap="hot", vmin=0)
    ax.set_title(f"all-in-focus (frame {k})", fontsize=9)
    if spots is not None:
        ax.scatter(spots[k, :, 1], spots[k, :, 0], s=40, facecolors="none", edgecolors="cyan", linewidths=0.8)
        for r, col, z in spots[k]:
            ax.annotate(f"{z:.2f}", (col, r), color="cyan", fontsize=6, xytext=(4, 4), textcoords="offset points")
    ax = next(it)
    shown = np.ma.masked_where(~np.isfinite(d) | (a < 0.1 * max(float(a.max()), 1e-12)), d)
    im = ax.imshow(shown, cmap="viridis", vmin=planes.min(), vmax=planes.max())
    ax.set_title(f"depth ({unit}) where bright", fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    ax = next(it)
    im = ax.imshow(c, cmap="gray", vmin=0, vmax=1)
    ax.set_title("confidence", fontsize=9)
    for j in slices:
        ax = next(it)
        ax.imshow(stack[j], cmap="hot", vmin=0)
        ax.set_title(f"slice {planes[j]:g}", fontsize=9)
    if transient:
        ax = next(it)
        ax.imshow(mip, cmap="hot", vmin=0)
        ax.set_title("all-in-focus, max over t", fontsize=9)
        ax = next(it)
        im = ax.imshow(np.ma.masked_where(~np.isfinite(dmip) | (mip < 0.1 * mip.max()), dmip), cmap="viridis",
                       vmin=planes.min(), vmax=planes.max())
        ax.set_title("depth at each pixel's peak", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        ax = next(it)
        ax.axis("on")
        ax.plot(rows, zt, ".", ms=2, label="brightest pixel")
        if spot_std is not None:
            sure = spot_std <= SURE_STD
            ax.errorbar(rows[sure], spots[sure, 0, 2], spot_std[sure], fmt=".-", ms=3, lw=0.6, elinewidth=0.6,
                        label=f"brightest spot, fit (+-std <= {SURE_STD})")
            ax.plot(rows[~sure], np.clip(spots[~sure, 0, 2], planes.min(), planes.max()), "x", ms=3,
                    color="gray", label="fit, std > {:g} (unsure)".format(SURE_STD))
            ax.legend(fontsize=6)
        elif spots is not None:
            ax.plot(rows, spots[:, 0, 2], ".-", ms=3, lw=0.6, label="brightest spot (--spots)")
            ax.legend(fontsize=6)
        ax.set_xlabel("time row", fontsize=8)
        ax.set_ylabel(f"z of brightest pixel ({unit})", fontsize=8)
        ax.set_title("z against t", fontsize=9)
    fig.tight_layout()
    try:
        return atomic_savefig(fig, path, dpi=110)
    finally:
        plt.close(fig)
