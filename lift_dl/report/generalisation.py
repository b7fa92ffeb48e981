"""Generalisation report: learned models and tuned FISTA-TV on scenes no model trains on.

Test sets (N x N, values in [0, 1], measured through the models' camera with Poisson
noise at ``photons``):

* ``natural``: random crops of scikit-image's bundled photographs (camera, astronaut,
  coins, brick, grass, gravel, moon, clock, coffee, chelsea), each crop resized to N and
  kept inside the centred disc of radius 0.45 N (zero outside), the part of the frame the
  training scenes light;
* ``natural_full``: crops of the same photographs filling the whole frame: a model
  trained on centred scenes has never seen light there, so this set measures that
  prior rather than texture (listed last: the other sets keep their seeds);
* ``shepp_logan``: the Shepp-Logan phantom at random scales, rotations and shifts;
* ``ellipses``: random ellipse phantoms;
* ``digits_small_dim``: synthetic digits at 0.35-0.55 of the training display size
  and 30-70 % of its contrast;
* ``garments_large_dim``: synthetic garments 1.0-1.25 times as large, 40-80 % contrast.

FISTA-TV's weight is tuned per set on separate frames of that set (an oracle choice
that favours FISTA), the same way for every set: the best of ``weights``, and while that is
an end of the grid, one grid step beyond it (up to 3 steps). Writes ``generalisation.csv``
(set, method, psnr, ssim, ms_per_frame), ``generalisation.md`` (with every model's lead over
FISTA-TV, the tuned weights and :func:`error_breakdown`: where the error sits, in space and in
frequency), ``generalisation.png`` (one row per set: truth, FISTA-TV, each model) and
``generalisation_errors.png`` (each method's mean |error| per pixel).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from tqdm.auto import tqdm

from ..data.noise import NoiseModel, simulate
from ..data.sources import make_source
from ..files import atomic_savefig, atomic_write_csv, atomic_write_text
from ..geometry import LiftGeometry
from ..operator import LiftOperator
from ..phantoms import random_ellipses, rasterize_ellipses, shepp_logan_ellipses
from ..recon import fista
from ..train.evaluation import missing_wedge, score, timed_batches, tune_fista, wedge_error
from .defaults import BATCH_SIZE, FISTA_ITER, FISTA_WEIGHTS, FRAMES, PHOTONS, SEED, SETS, TUNE_FRAMES

NATURAL = ("camera", "astronaut", "coins", "brick", "grass", "gravel", "moon", "clock", "coffee", "chelsea")
FIELDS = ("set", "method", "psnr", "ssim", "ms_per_frame")


def _natural_disc(n: int, count: int, rng: np.random.Generator) -> np.ndarray:
    r = np.hypot(*np.meshgrid(np.arange(n) - (n - 1) / 2, np.arange(n) - (n - 1) / 2, indexing="ij"))
    return _natural(n, count, rng) * (r < 0.45 * n).astype(np.float32)


def _natural(n: int, count: int, rng: np.random.Generator) -> np.ndarray:
    from skimage import data
    from skimage.color import rgb2gray

    photos = []
    for name in NATURAL:
        img = getattr(data, name)()
        photos.append(torch.from_numpy(np.asarray(rgb2gray(img) if img.ndim == 3 else img / 255.0, np.float32)))
    out = []
    for k in range(count):
        img = photos[k % len(photos)]
        side = int(rng.integers(min(n, *img.shape), min(img.shape) + 1))
        r, c = (int(rng.integers(0, s - side + 1)) for s in img.shape)
        crop = img[r:r + side, c:c + side][None, None]
        out.append(torch.nn.functional.interpolate(crop, size=(n, n), mode="area")[0, 0])
    return torch.stack(out).clamp(0, 1).numpy()


def _shepp_logan(n: int, count: int, rng: np.random.Generator) -> np.ndarray:
    out = []
    for _ in range(count):
        e = shepp_logan_ellipses(n, radius_fraction=rng.uniform(0.55, 0.95))
        angle = rng.uniform(0, 360)
        c, s = math.cos(math.radians(angle)), math.sin(math.radians(angle))
        x0, y0 = e[:, 3].copy(), e[:, 4].copy()
        shift = rng.uniform(-0.08, 0.08, 2) * n
        e[:, 3], e[:, 4] = c * x0 - s * y0 + shift[0], s * x0 + c * y0 + shift[1]
        e[:, 5] += angle
        out.append(rasterize_ellipses(e, n))
    return np.clip(np.stack(out), 0, 1).astype(np.float32)


def _ellipses(n: int, count: int, rng: np.random.Generator) -> np.ndarray:
    seeds = rng.integers(0, 2**31, count)
    imgs = [rasterize_ellipses(random_ellipses(n, n=int(rng.integers(3, 9)), seed=int(s)), n) for s in seeds]
    return np.clip(np.stack(imgs), 0, 1).astype(np.float32)


def _canvas(name: str, scale: tuple[float, float], contrast: tuple[float, float]):
    def make(n: int, count: int, rng: np.random.Generator) -> np.ndarray:
        images, _ = make_source(name, n, display_scale=list(scale), display_shift=0.08).sample(count, rng)
        return (images * rng.uniform(*contrast, count)[:, None, None]).astype(np.float32)
    return make


MAKERS = {"natural": _natural_disc, "natural_full": _natural, "shepp_logan": _shepp_logan, "ellipses": _ellipses,
          "digits_small_dim": _canvas("mnist_style", (0.35, 0.55), (0.3, 0.7)),
          "garments_large_dim": _canvas("fashion_style", (1.0, 1.25), (0.4, 0.8))}


def make_set(name: str, image_size: int, count: int, seed: int) -> np.ndarray:
    """``count`` images (count, N, N) float32 in [0, 1] of test set ``name``."""
    if name not in MAKERS:
        raise ValueError(f"unknown generalisation set {name!r}; known: {list(SETS)}")
    return MAKERS[name](image_size, int(count), np.random.default_rng([int(seed), SETS.index(name)]))


def _method_names(models: Sequence[torch.nn.Module], paths: Sequence[str]) -> list[str]:
    kinds = [m.kind for m in models]
    return [k if kinds.count(k) == 1 else f"{k}:{Path(p).resolve().parent.parent.name}"
            for k, p in zip(kinds, paths)]


def run(models: Sequence[str], output: str | Path, frames: int = FRAMES, tune_frames: int = TUNE_FRAMES,
        photons: float | None = PHOTONS, weights: Sequence[float] = FISTA_WEIGHTS, fista_iter: int = FISTA_ITER,
        sets: Sequence[str] = SETS, seed: int = SEED, batch_size: int = BATCH_SIZE,
        progress: bool = True) -> list[dict]:
    """Score every checkpoint in ``models`` and tuned FISTA-TV on each set; write the report."""
    from ..train.checkpoints import load_model

    if not models:
        raise ValueError("give at least one --model checkpoint")
    for k, v in (("frames", frames), ("tune_frames", tune_frames), ("fista_iter", fista_iter)):
        if isinstance(v, bool) or int(v) != v or v < 1:
            raise ValueError(f"{k} must be a positive integer, got {v!r}")
    unknown = [s for s in sets if s not in MAKERS]
    if unknown:
        raise ValueError(f"unknown generalisation set(s) {unknown}; known: {list(SETS)}")
    if Path(output).exists() and not Path(output).is_dir():
        raise ValueError(f"--output {output} is a file; the report needs a folder")
    nets = [load_model(Path(p)) for p in models]
    g: LiftGeometry = nets[0].geometry
    for p, m in zip(models, nets):
        if m.geometry.fingerprint() != g.fingerprint():
            raise ValueError(f"{p} is for camera {m.geometry.name} ({m.geometry.fingerprint()}), {models[0]} for "
                             f"{g.name} ({g.fingerprint()}); all models must share one camera")
    named = dict(zip(_method_names(nets, models), nets))
    op, noise = LiftOperator(g), NoiseModel(photons)
    rows, shown = [], {}
    wedge = missing_wedge(g)
    for k, name in enumerate(tqdm(list(sets), desc="sets", disable=not progress)):
        x_test, recons, weight = reconstruct_set(name, k, op, named, noise, frames, tune_frames, weights,
                                                 fista_iter, seed, batch_size)
        shown[name] = {"truth": x_test[0], **{method: recon[0] for method, (recon, _) in recons.items()}}
        rows += [{"set": name, "method": method, **_scores(recon, x_test, wedge), "ms_per_frame": ms,
                  **({"weight": weight} if method == "fista" else {})} for method, (recon, ms) in recons.items()]
    write(rows, shown, output, g, photons)
    return rows


def reconstruct_set(name: str, k: int, op: LiftOperator, nets: dict[str, torch.nn.Module], noise: NoiseModel,
                    frames: int = FRAMES, tune_frames: int = TUNE_FRAMES, weights: Sequence[float] = FISTA_WEIGHTS,
                    fista_iter: int = FISTA_ITER, seed: int = SEED, batch_size: int = BATCH_SIZE):
    """Test set ``name``, the ``k``-th of the report (its noise seed), through tuned FISTA-TV and each
    of ``nets`` ({method: model}): (truth (frames, N, N), {"fista" and each method: (reconstruction
    (frames, N, N), ms per frame)}, FISTA-TV's tuned weight). The images are ``make_set``'s first
    ``tune_frames`` (FISTA-TV's tuning) and then ``frames`` (the test)."""
    cpu = torch.device("cpu")
    images = torch.from_numpy(make_set(name, op.geometry.image_size, frames + tune_frames, seed))
    y = simulate(op, images, noise, torch.Generator().manual_seed(seed * 1000 + k))
    y_tune, x_tune, y_test, x_test = y[:tune_frames], images[:tune_frames], y[tune_frames:], images[tune_frames:]
    weight, _ = tune_fista(op, y_tune, x_tune, weights, fista_iter, extend=3)
    recons = {"fista": timed_batches(lambda b: fista(op, b, reg="tv", weight=weight, max_iter=fista_iter)[0],
                                     y_test, batch_size, cpu, warmup=1)}
    recons.update({method: timed_batches(net, y_test, batch_size, cpu) for method, net in nets.items()})
    return x_test, recons, weight


BANDS = (0.0625, 0.1875)   # radial frequency band edges, cycles per pixel (Nyquist 0.5)


def error_breakdown(pred: torch.Tensor, truth: torch.Tensor, wedge: torch.Tensor | None = None) -> dict[str, float]:
    """Where the error of ``pred`` (M, N, N), clamped to [0, 1], against ``truth`` sits: ``mse``;
    ``outside``, the share of the squared error outside the inscribed disc; ``low``, ``mid``,
    ``high``, the relative spectral error |F(e)|^2 / |F(truth)|^2 in the radial bands split at
    BANDS; ``wedge``, the same in the missing wedge (:func:`~lift_dl.train.evaluation.wedge_error`)."""
    n = truth.shape[-1]
    err = pred.detach().double().clamp(0, 1) - truth.double()
    c = torch.arange(n, dtype=torch.float64) - (n - 1) / 2
    outside = torch.hypot(c[:, None], c[None, :]) >= n / 2
    sq = err.pow(2)
    f = torch.fft.fftfreq(n, dtype=torch.float64)
    radius = torch.hypot(f[:, None], f[None, :])
    e_f, t_f = torch.fft.fft2(err).abs().pow(2), torch.fft.fft2(truth.double()).abs().pow(2)
    edges = (0.0, *BANDS, float("inf"))
    out = {"mse": float(sq.mean()), "outside": float(sq[..., outside].sum() / sq.sum().clamp_min(1e-30))}
    for name, lo, hi in zip(("low", "mid", "high"), edges[:-1], edges[1:]):
        band = (radius >= lo) & (radius < hi)
        out[name] = float(e_f[..., band].sum() / t_f[..., band].sum().clamp_min(1e-30))
    if wedge is not None:
        out["wedge"] = wedge_error(pred.clamp(0, 1), truth, wedge)
    return out


def _scores(pred: torch.Tensor, truth: torch.Tensor, wedge: torch.Tensor | None = None) -> dict:
    s = score(pred, truth)
    return {"psnr": s["psnr"], "ssim": s["ssim"], "errors": error_breakdown(pred, truth, wedge),
            "error_map": (pred.clamp(0, 1) - truth).abs().mean(0)}


def write(rows: list[dict], shown: dict, output: str | Path, geometry: LiftGeometry, photons) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    rounded = ({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()} for r in rows)
    atomic_write_csv(out / "generalisation.csv", rounded, FIELDS, extrasaction="ignore")
    fista_psnr = {r["set"]: r["psnr"] for r in rows if r["method"] == "fista"}
    md = [f"Camera {geometry.name}, N = {geometry.image_size}, "
          f"{'noiseless' if photons is None else f'{photons:g} photons'}; FISTA-TV weight tuned per set.", "",
          "| set | method | PSNR (dB) | lead over FISTA-TV (dB) | SSIM | ms/frame |", "|---|---|---|---|---|---|"]
    md += [f"| {r['set']} | {r['method']} | {r['psnr']:.2f} | {r['psnr'] - fista_psnr[r['set']]:+.2f} | "
           f"{r['ssim']:.3f} | {r['ms_per_frame']:.2f} |" for r in rows]
    md += ["", "FISTA-TV weights (tuned per set): "
           + ", ".join(f"{r['set']} {r['weight']:.3g}" for r in rows if r["method"] == "fista")]
    md += ["", "Where the error sits: MSE; its share outside the inscribed disc; relative spectral error "
           f"|F(e)|^2 / |F(truth)|^2 below {BANDS[0]}, {BANDS[0]}-{BANDS[1]} and above {BANDS[1]} cycles/pixel, "
           "and in the missing wedge (`generalisation_errors.png`: mean |error| per pixel).", "",
           "| set | method | MSE x 1e3 | outside disc | low | mid | high | wedge |", "|---|---|---|---|---|---|---|---|"]
    md += [f"| {r['set']} | {r['method']} | {1e3 * r['errors']['mse']:.2f} | {r['errors']['outside']:.2f} | "
           f"{r['errors']['low']:.3f} | {r['errors']['mid']:.3f} | {r['errors']['high']:.3f} | "
           f"{r['errors'].get('wedge', float('nan')):.3f} |" for r in rows]
    atomic_write_text(out / "generalisation.md", "\n".join(md) + "\n")
    by = {(r["set"], r["method"]): r for r in rows}
    _grid({name: {col: (img.clamp(0, 1), col if (name, col) not in by else f"{col}\n{by[name, col]['psnr']:.1f} dB")
                  for col, img in images.items()} for name, images in shown.items()},
          out / "generalisation.png", plt, cmap="gray")
    maps = {}
    for r in rows:
        maps.setdefault(r["set"], {})[r["method"]] = r["error_map"]
    _grid({name: {m: (e, f"{m}\nmean |e| {float(e.mean()):.3f}") for m, e in row.items()} for name, row in maps.items()},
          out / "generalisation_errors.png", plt, cmap="magma")


def _grid(panels: dict[str, dict[str, tuple[torch.Tensor, str]]], path: Path, plt, cmap: str) -> None:
    """One row per set, one panel per column: (image, title); a row shares its colour range."""
    columns = list(next(iter(panels.values())))
    fig, axes = plt.subplots(len(panels), len(columns), figsize=(2.1 * len(columns), 2.1 * len(panels)),
                             squeeze=False)
    for i, (name, row) in enumerate(panels.items()):
        top = max(float(img.max()) for img, _ in row.values()) if cmap != "gray" else 1.0
        for j, col in enumerate(columns):
            ax = axes[i, j]
            img, title = row[col]
            ax.imshow(img.numpy(), cmap=cmap, vmin=0, vmax=max(top, 1e-6))
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(title, fontsize=8)
            if j == 0:
                ax.set_ylabel(name, fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path)
    plt.close(fig)
