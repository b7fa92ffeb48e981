"""The main workflow end to end: train -> export -> streamed ONNX datacube -> report.

``quick_pipeline`` is what ``make demo`` runs (``experiment=quick``); any training
overrides can be passed, so the same path serves other experiments.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

def quick_pipeline(out: Path, overrides: tuple[str, ...] = ()) -> dict:
    """Train (resuming a finished or interrupted run in ``out/train``), export, reconstruct
    the test split as one streamed datacube through onnxruntime, write the report."""
    from .configs import compose_config
    from .export import export_checkpoint
    from .infer import make_reconstructor
    from .io import CubeWriter
    from .report.error_runtime import run as error_runtime
    from .train import run as train

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    out = Path(out)
    run_dir = out / "train"
    metrics_path = run_dir / "metrics.json"
    print(f"== 2. train the DANN (experiment=quick) into {run_dir}")
    if metrics_path.is_file():
        print(f"   {metrics_path} exists: training already done (delete {run_dir} to retrain)")
        metrics = json.loads(metrics_path.read_text())
    else:
        cfg = compose_config("train", ["experiment=quick", f"run_dir={run_dir}",
                                    "resume=auto" if (run_dir / "checkpoints" / "last.ckpt").is_file()
                                    else "resume=null", *overrides])
        metrics = train(cfg)
    best = run_dir / "checkpoints" / "best.ckpt"
    test_h5 = run_dir / "data" / "test.h5"

    print("== 3. export to ONNX and verify against torch")
    onnx_path = out / "dann.onnx"
    record = export_checkpoint(best, onnx_path, data=test_h5)
    print(f"   {onnx_path}: max |onnxruntime - torch| = {record['max_abs_diff']:.2e}")

    print("== 4. reconstruct the test frames as one streamed datacube through onnxruntime")
    from .data import LiftDataset
    ds = LiftDataset(test_h5)
    frames = ds.batch(range(len(ds)))[0].numpy()
    frames_path = out / "test_frames.npy"
    np.save(frames_path, frames)
    rec = make_reconstructor("onnx", None, model=str(onnx_path), chunk=64, progress=True)
    n = rec.geometry.image_size
    with CubeWriter(out / "cube.h5", (len(frames), n, n), rec.geometry, {"method": "onnx"}) as writer:
        stats = rec.stream(np.load(frames_path, mmap_mode="r"), writer.write)
    print(f"   {frames_path} -> {out / 'cube.h5'} ({len(frames)}, {n}, {n}): {stats.summary()}")

    print("== 5. error against run time (FBP, FISTA-TV 5..200 it., DANN torch / ONNX)")
    rows = error_runtime(str(best), str(test_h5), str(out / "report"), onnx=str(onnx_path))
    for r in rows:
        print(f"   {r['method']:<11} {str(r['iterations']):>4}  PSNR {r['psnr']:6.2f} dB  "
              f"SSIM {r['ssim']:.3f}  {r['ms_per_frame']:9.3f} ms/frame")
    print(f"   report: {out / 'report' / 'error_runtime.md'} and .png")
    return {"metrics": metrics, "export": record, "error_runtime": rows}
