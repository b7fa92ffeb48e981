"""Error against run time: FBP, FISTA-TV at several iteration counts and the DANN
(eager torch and onnxruntime) on the same test frames.

Writes ``error_runtime.csv`` (method, iterations, psnr, ssim, ms_per_frame),
``error_runtime.md`` and ``error_runtime.png`` (PSNR and SSIM against ms per frame,
log axis). This is the check of the exported model against the FISTA baselines.
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import torch

from ..bench import best_time
from ..files import atomic_savefig, atomic_write_text

FISTA_ITERATIONS = (5, 10, 20, 50, 100, 200)
FIELDS = ("method", "iterations", "psnr", "ssim", "ms_per_frame")


def _timed(fn, frames: int, repeat: int):
    """fn()'s output and its best-of-``repeat`` milliseconds per frame."""
    out, seconds = best_time(fn, repeat)
    return out, seconds / frames * 1e3


def _chunks(fn, data, chunk: int):
    return torch.cat([torch.as_tensor(fn(data[i:i + chunk])) for i in range(0, len(data), chunk)])


def fista_weight_of_run(checkpoint: Path, default: float = 0.01) -> float:
    """The FISTA-TV weight tuned by the training run that wrote ``checkpoint``
    (its ``metrics.json``), else ``default``."""
    metrics = checkpoint.resolve().parent.parent / "metrics.json"
    try:
        return float(json.loads(metrics.read_text())["fista"]["weight"])
    except (OSError, KeyError, TypeError, ValueError):
        return default


def error_runtime(model, measurements: torch.Tensor, images: torch.Tensor, onnx_path: str | None,
                  fista_weight: float, iterations=FISTA_ITERATIONS, chunk: int = 64,
                  repeat: int = 3) -> list[dict]:
    """Rows of FIELDS for every method on the same frames (T, V, B) / (T, N, N); every
    time is the best of ``repeat`` runs."""
    from ..export import OnnxModel
    from ..metrics import psnr, ssim
    from ..operator import LiftOperator
    from ..recon import fbp, fista

    op = LiftOperator(model.geometry)
    op.norm()
    T = measurements.shape[0]
    rows = []

    def score(name, its, x, ms):
        x = x.float().clamp(0, 1)
        rows.append(dict(method=name, iterations=its, psnr=float(psnr(x, images).mean()),
                         ssim=float(ssim(x, images).mean()), ms_per_frame=ms))

    score("fbp", "", *_timed(lambda: fbp(op, measurements), T, repeat))
    for k in iterations:
        score("fista_tv", k, *_timed(lambda: fista(op, measurements, reg="tv", weight=fista_weight,
                                                   max_iter=k, tol=0.0)[0], T, repeat))
    model = model.eval()
    with torch.no_grad():
        model(measurements[:chunk])                       # warm-up at the timed batch size
        score(f"{model.kind}_torch", "", *_timed(lambda: _chunks(model, measurements, chunk), T, repeat))
    if onnx_path is not None:
        om = OnnxModel(onnx_path)
        om(measurements[:chunk].numpy())
        score(f"{model.kind}_onnx", "", *_timed(lambda: _chunks(lambda d: om(d.numpy()), measurements, chunk), T, repeat))
    return rows


def write_report(rows: list[dict], output: Path, title: str) -> dict[str, Path]:
    """CSV + markdown + PNG plot of ``rows`` into ``output``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    output.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS)
    w.writeheader()
    w.writerows(rows)
    paths = {"csv": output / "error_runtime.csv", "md": output / "error_runtime.md",
             "png": output / "error_runtime.png"}
    atomic_write_text(paths["csv"], buf.getvalue())
    md = [f"# {title}", "", "| method | iterations | PSNR (dB) | SSIM | ms per frame |", "|---|---|---|---|---|"]
    md += [f"| {r['method']} | {r['iterations']} | {r['psnr']:.2f} | {r['ssim']:.3f} | {r['ms_per_frame']:.3f} |"
           for r in rows]
    atomic_write_text(paths["md"], "\n".join(md) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in ((axes[0], "psnr", "PSNR (dB)"), (axes[1], "ssim", "SSIM")):
        fi = [r for r in rows if r["method"] == "fista_tv"]
        ax.plot([r["ms_per_frame"] for r in fi], [r[key] for r in fi], "o-", label="FISTA-TV")
        for r in fi:
            ax.annotate(str(r["iterations"]), (r["ms_per_frame"], r[key]), fontsize=7,
                        textcoords="offset points", xytext=(3, 3))
        for r in rows:
            if r["method"] != "fista_tv":
                ax.plot(r["ms_per_frame"], r[key], "s" if "torch" in r["method"] else "^",
                        markersize=9, label=r["method"])
        ax.set_xscale("log")
        ax.set_xlabel("ms per frame (log)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    atomic_savefig(fig, paths["png"])
    plt.close(fig)
    return paths


def run(checkpoint: str, data: str, output: str, onnx: str | None = None, frames: int = 200,
        fista_weight: float | None = None, repeat: int = 3) -> list[dict]:
    """The whole report for a training checkpoint and a dataset file of its geometry."""
    from ..data import LiftDataset
    from ..export import export_onnx
    from ..models import DANN

    ckpt, out = Path(checkpoint), Path(output)
    if isinstance(repeat, bool) or int(repeat) != repeat or repeat < 1:
        raise ValueError(f"repeat must be a positive integer, got {repeat!r}")
    if not ckpt.is_file():
        raise ValueError(f"checkpoint {ckpt} does not exist")
    model = DANN.from_checkpoint(ckpt)
    ds = LiftDataset(data, geometry=model.geometry)
    n = min(int(frames), len(ds))
    if n < 1:
        raise ValueError(f"{data} holds no frames")
    measurements, images = (t.float() for t in ds.batch(range(n)))
    out.mkdir(parents=True, exist_ok=True)
    if onnx is None:
        onnx = str(out / f"{model.kind}.onnx")
        export_onnx(model, onnx, verify_frames=measurements[:16])
    weight = fista_weight if fista_weight is not None else fista_weight_of_run(ckpt)
    rows = error_runtime(model, measurements, images, onnx, weight, repeat=repeat)
    g = model.geometry
    write_report(rows, out, f"Error against run time: {g.name}, N={g.image_size}, {g.n_views} views, "
                            f"{n} test frames, {torch.get_num_threads()} CPU threads, best of {repeat} runs")
    return rows
