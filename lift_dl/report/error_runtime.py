"""Error against run time: FBP, FISTA-TV at several iteration counts and the DANN
(eager torch and onnxruntime) on the same test frames.

Writes ``error_runtime.csv`` (method, iterations, psnr, ssim, ms_per_frame),
``error_runtime.md`` (with the test file's image source, noise and seed) and
``error_runtime.png`` (PSNR and SSIM against ms per frame, log axis). This is the check of the exported model against the FISTA baselines.

Timings hold on a shared machine: every method runs at one thread count (``threads``,
torch and onnxruntime alike), each is warmed up on its own first, each time is the best
of ``repeat`` runs, and a FISTA time that falls as the iteration count grows (another
job took the CPU) is reported as a warning, in the table too.
"""
from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import torch

from ..bench import best_time
from ..files import atomic_savefig, atomic_write_csv, atomic_write_text
from .defaults import ER_FRAMES, ER_REPEAT, ER_THREADS

FISTA_ITERATIONS = (5, 10, 20, 50, 100, 200)
FIELDS = ("method", "iterations", "psnr", "ssim", "ms_per_frame")


def _timed(fn, frames: int, repeat: int):
    """fn()'s output and its best-of-``repeat`` milliseconds per frame, after one warm-up call."""
    fn()
    out, seconds = best_time(fn, repeat)
    return out, seconds / frames * 1e3


def monotonicity_warnings(rows: list[dict]) -> list[str]:
    """One line per FISTA iteration count timed faster than a smaller count."""
    fi = [r for r in rows if r["method"] == "fista_tv"]
    return [f"FISTA-TV at {b['iterations']} iterations ({b['ms_per_frame']:.3g} ms) timed faster than at "
            f"{a['iterations']} ({a['ms_per_frame']:.3g} ms): other load on the machine; rerun or raise --repeat"
            for a, b in zip(fi, fi[1:]) if b["ms_per_frame"] < a["ms_per_frame"]]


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
                  repeat: int = 3, threads: int = 1) -> list[dict]:
    """Rows of FIELDS for every method on the same frames (T, V, B) / (T, N, N); every
    method runs on ``threads`` CPU threads, warmed up, best of ``repeat`` runs."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _error_runtime(model, measurements, images, onnx_path, fista_weight, iterations, chunk, repeat,
                              threads)
    finally:
        torch.set_num_threads(before)


def _error_runtime(model, measurements, images, onnx_path, fista_weight, iterations, chunk, repeat, threads):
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
    fista(op, measurements, reg="tv", weight=fista_weight, max_iter=min(iterations), tol=0.0)  # warm-up
    for k in iterations:  # one warm-up for the series: a warm-up per count would double its cost
        out, seconds = best_time(lambda: fista(op, measurements, reg="tv", weight=fista_weight, max_iter=k,
                                               tol=0.0)[0], repeat)
        score("fista_tv", k, out, seconds / T * 1e3)
    model = model.eval()
    with torch.no_grad():
        score(f"{model.kind}_torch", "", *_timed(lambda: _chunks(model, measurements, chunk), T, repeat))
    if onnx_path is not None:
        om = OnnxModel(onnx_path, threads=threads)
        score(f"{model.kind}_onnx", "", *_timed(lambda: _chunks(lambda d: om(d.numpy()), measurements, chunk), T, repeat))
    for line in monotonicity_warnings(rows):
        warnings.warn(line, RuntimeWarning, stacklevel=2)
    return rows


def data_note(path, info: dict, frames: int) -> str:
    """What the test frames are: the first ``frames`` of dataset ``path`` and the image source,
    noise, seed and split its ``info`` (:func:`~lift_dl.data.read_info`) records."""
    said = {k: json.dumps(info.get(k), separators=(", ", ": ")) if k in info else "not recorded"
            for k in ("source", "noise", "seed", "split")}
    return (f"Test frames: the first {frames} of {path}: source {said['source']}, noise {said['noise']}, "
            f"seed {said['seed']}, split {said['split']}.")


def write_report(rows: list[dict], output: Path, title: str, notes: tuple[str, ...] = ()) -> dict[str, Path]:
    """CSV + markdown + PNG plot of ``rows`` into ``output``; ``notes``: lines under the markdown's title."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    output.mkdir(parents=True, exist_ok=True)
    paths = {"csv": output / "error_runtime.csv", "md": output / "error_runtime.md",
             "png": output / "error_runtime.png"}
    atomic_write_csv(paths["csv"], rows, FIELDS)
    md = [f"# {title}", "", *(line for note in notes for line in (note, "")), "| method | iterations | PSNR (dB) | SSIM | ms per frame |", "|---|---|---|---|---|"]
    md += [f"| {r['method']} | {r['iterations']} | {r['psnr']:.2f} | {r['ssim']:.3f} | {r['ms_per_frame']:.3f} |"
           for r in rows]
    md += [""] + [f"Warning: {line}" for line in monotonicity_warnings(rows)]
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


def run(checkpoint: str, data: str, output: str, onnx: str | None = None, frames: int = ER_FRAMES,
        fista_weight: float | None = None, repeat: int = ER_REPEAT, threads: int = ER_THREADS) -> list[dict]:
    """The whole report for a training checkpoint and a dataset file of its geometry; every
    argument is checked before any work."""
    from ..data import LiftDataset
    from ..export import OnnxModel, export_onnx
    from ..train.checkpoints import load_model

    ckpt, out = Path(checkpoint), Path(output)
    for name, value in (("--repeat", repeat), ("--frames", frames), ("--threads", threads)):
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if fista_weight is not None and not (fista_weight >= 0 and math.isfinite(fista_weight)):
        raise ValueError(f"--fista-weight must be a finite number >= 0, got {fista_weight}")
    if not ckpt.is_file():
        raise ValueError(f"checkpoint {ckpt} does not exist")
    if not Path(data).is_file():
        raise ValueError(f"--data {data} {'is a folder' if Path(data).is_dir() else 'does not exist'} (a dataset "
                         ".h5 of the model's camera, e.g. RUN/data/test.h5)")
    if out.exists() and not out.is_dir():
        raise ValueError(f"--output {out} is a file; the report needs a folder")
    model = load_model(ckpt)
    if onnx is not None:    # a missing, foreign or other camera's model fails here, before the timings
        g, theirs = model.geometry, OnnxModel(onnx).geometry
        if theirs.fingerprint() != g.fingerprint():
            raise ValueError(f"--onnx {onnx} is for camera {theirs.name} ({theirs.fingerprint()}), --checkpoint "
                             f"{ckpt} for {g.name} ({g.fingerprint()}): {theirs.differences(g)}")
    ds = LiftDataset(data, geometry=model.geometry)
    n = min(int(frames), len(ds))
    measurements, images = (t.float() for t in ds.batch(range(n)))
    out.mkdir(parents=True, exist_ok=True)
    if onnx is None:
        onnx = str(out / f"{model.kind}.onnx")
        export_onnx(model, onnx, verify_frames=measurements[:16])
    weight = fista_weight if fista_weight is not None else fista_weight_of_run(ckpt)
    rows = error_runtime(model, measurements, images, onnx, weight, repeat=repeat, threads=threads)
    g = model.geometry
    write_report(rows, out, f"Error against run time: {g.name}, N={g.image_size}, {g.n_views} views, "
                            f"{n} test frames, {threads} CPU thread(s) for every method, best of {repeat} runs",
                 (data_note(data, ds.info, n),))
    return rows
