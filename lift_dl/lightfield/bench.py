"""Speed of a 7-plane focal stack plus depth: FISTA against the DANN through onnxruntime.

``python -m lift_dl.lightfield.bench [--frames 1016] [--size 128] [--threads 2] [--model m.onnx]``

Without ``--model`` an untrained DANN of the right shape (U-net depth 3, width 16) is
exported for timing only: its speed is that of a trained one, its depth maps are not.
Frames are a simulated slanted_dots snapshot repeated with Poisson noise, as a transient
capture of that many time rows. Times are best-of-``repeats`` for one frame (after a
warm-up) and one run for all frames.

``--capture X.mat --calibration C.mat --model camera.onnx`` times the capture path of
``lift depth`` instead: the capture's lit rows (cycled to ``--frames``), 7 planes over the
calibrated range, FISTA as ``lift depth`` runs it on a transient capture (L1, 30
iterations, disc support, tolerance 1e-4) against the camera's trained ONNX DANN (shifted
data, all planes of a block in one session call), the rows timed as ``lift depth`` runs
them (the next ``--ahead`` blocks reconstructed on helper threads while the depth stage works
on the last, default ``--threads``, each block on ``--onnx-threads`` onnxruntime threads,
default 1: on 2 cores two single-threaded blocks side by side cost less CPU than one block on
2 threads; FISTA one block ahead on ``--threads`` torch threads; the results not written), with
the time split into stages in a second, sequential pass (``*_stages``: data cut, reconstruction, depth),
the CPU seconds beside the wall seconds (on a shared machine the wall time follows the
load, the CPU time less) and the load average. One frame
is timed twice: best of ``repeats`` on the first lit row, and the median of ``repeats``
single rows spread over the capture (``*_1_frame_median_*``); the ``--frames`` rows best of
``repeats`` too. A lone block (one frame) runs on the threads of the helpers it leaves idle
(``focal_stack``). Every job (one run of one row, of one spread row, of all rows) times all
methods one after the other, in turn forwards and backwards, so that one job's times share
the host's state: ``speedup*_KEY`` is the ratio of the best (of the medians for the spread
rows), ``speedup*_KEY_paired`` the median of the jobs' own ratios, ``*_KEY_runs_s`` /
``*_KEY_runs_cpu_s`` every job's seconds. ``--model`` given again times
more models against the same FISTA run (keys ``onnx_2_*``, ``speedup_2_*``, ...): an old
export against a new, or two widths, side by side. The depth stage is the fused numba kernel
(its compilation, or its load from numba's cache, falls in the untimed warm-up);
``--torch-depth`` times the torch reference instead.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import uuid
from functools import partial
from pathlib import Path

import numpy as np
import torch

from ..geometry import LiftGeometry
from .depth import DepthOptions, run_depth
from .refocus import plane_data, reconstruct_planes, sinogram_planes
from .simulate import simulate


def _time(planes, frames, folder, repeats: int, options: DepthOptions, chunk: int = 64) -> float:
    return _timed(planes, frames, folder, repeats, options, chunk)[0]


def _timed(planes, frames, folder, repeats: int, options: DepthOptions, chunk: int = 64,
           ahead: int = 1) -> tuple[float, float]:
    """Best wall and best CPU seconds (this process, all threads) of ``repeats`` runs of ``lift
    depth``'s :func:`run_depth` (``ahead`` blocks on helper threads): on a shared machine the CPU
    time is what the load changes least. Each run writes a new ``.h5`` in ``folder``, as ``lift
    depth --output NEW.h5`` does, removed after its timing (renamed over the last run's file, it
    was first flushed to the disk by ext4: a wait of some ms that varies from run to run)."""
    wall = cpu = float("inf")
    for _ in range(repeats):
        out = Path(folder) / f"run-{uuid.uuid4().hex}.h5"
        t0, c0 = time.perf_counter(), time.process_time()
        run_depth(planes, frames, options, out, keep_stack=False, chunk=chunk, progress=False, ahead=ahead)
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
        out.unlink()
    return wall, cpu


def interleaved(methods: dict, jobs: list, run) -> dict[str, list]:
    """``run(methods[m], job)`` for every job and method, all methods of a job one after the other
    (forwards for even jobs, backwards for odd ones), so that the methods' times of one job see
    the same state of the host: {m: [run's result per job]}."""
    names = list(methods)
    out: dict[str, list] = {m: [] for m in names}
    for j, job in enumerate(jobs):
        for m in (names if j % 2 == 0 else names[::-1]):
            out[m].append(run(methods[m], job))
    return out


def ratios(base: list, other: list, reduce) -> dict:
    """Speed-up of ``other`` over ``base`` ((wall, cpu) per job, the same jobs): the ratio of
    ``reduce`` (min: best, np.median) over the jobs (``wall``, ``cpu``), and the median of the
    per-job ratios, each job's two times taken side by side (``paired``, ``paired_cpu``)."""
    (bw, bc), (ow, oc) = (np.array(v, dtype=np.float64).T for v in (base, other))
    return {"wall": float(reduce(bw) / reduce(ow)), "cpu": float(reduce(bc) / reduce(oc)),
            "paired": float(np.median(bw / ow)), "paired_cpu": float(np.median(bc / oc))}


def _overlapped(planes, frames, options: DepthOptions, chunk: int, ahead: int = 1) -> tuple[float, float]:
    """Wall and CPU seconds of the focal stack plus the depth stage over ``frames`` as ``lift
    depth`` runs them (the next ``ahead`` blocks reconstructed on helper threads while the depth
    stage works on the last), without writing the results."""
    from .depth import depth_block
    from .refocus import focal_stack
    t0, c0 = time.perf_counter(), time.process_time()
    for stack in focal_stack(planes, frames, chunk, progress=False, ahead=ahead):
        depth_block(stack, planes, options)
    return time.perf_counter() - t0, time.process_time() - c0


def _stages(planes, frames, options: DepthOptions, chunk: int) -> dict:
    """Seconds of each stage of the depth pipeline over ``frames``, wall (``*_s``) and CPU of
    this process (``*_cpu_s``): cutting the planes' data, reconstructing them (one call per
    block where the planes share a reconstructor) and the depth stage (focus measure, depth,
    fusion)."""
    from .depth import depth_block
    keys = ("cut_s", "reconstruct_s", "depth_s")
    out = dict.fromkeys(keys + tuple(k[:-2] + "_cpu_s" for k in keys), 0.0)
    shared = all(p.reconstructor is planes[0].reconstructor for p in planes)
    for start in range(0, len(frames), chunk):
        block = np.asarray(frames[start:start + chunk])
        t = [(time.perf_counter(), time.process_time())]
        sino = plane_data(planes, block) if shared else [p.cut(block) for p in planes]
        t.append((time.perf_counter(), time.process_time()))
        if shared:
            stack = reconstruct_planes(planes, sino)
        else:
            stack = np.stack([p.reconstructor(y) for p, y in zip(planes, sino)], 1)
        t.append((time.perf_counter(), time.process_time()))
        depth_block(stack, planes, options)
        t.append((time.perf_counter(), time.process_time()))
        for i, k in enumerate(keys):
            out[k] += t[i + 1][0] - t[i][0]
            out[k[:-2] + "_cpu_s"] += t[i + 1][1] - t[i][1]
    return {k: round(v, 3) for k, v in out.items()}


def capture_bench(args) -> dict:
    """The capture path (see module doc): per method, one row (best of repeats after a
    warm-up), single rows over the capture (median) and ``args.frames`` rows (best of
    repeats), each job's methods timed side by side (:func:`interleaved`), then the stage
    split of the ``args.frames`` rows."""
    from ..io import load_capture
    from .calibration import calibration_shears
    from .refocus import capture_planes
    capture = load_capture(args.capture, args.calibration)
    lines = capture.corrected()
    energy = lines.sum(1)
    lit = lines[energy >= 0.1 * energy.max()]                 # rows with light (FISTA stops early on dark ones)
    rows = lit[np.arange(args.frames) % len(lit)]
    cal = calibration_shears(capture.calibration)
    shears = np.linspace(cal.min(), cal.max(), 7)
    options = DepthOptions(fusion="argmax", fused=not args.torch_depth)
    ahead = args.threads if args.ahead is None else args.ahead
    methods = {"fista": ("fista", dict(iterations=args.iterations, support="disc", chunk=args.chunk), 1)}
    for k, model in enumerate(args.model):          # onnx, onnx_2, ...: each against the same FISTA run
        methods[_onnx_key(k)] = ("onnx", dict(model=model, threads=args.onnx_threads, chunk=7 * args.chunk), ahead)
    res = {"capture": str(args.capture), "capture_rows": len(lines), "lit_rows": len(lit),
           "frames": args.frames, "planes": 7, "depth_stage": "torch" if args.torch_depth else "fused",
           "threads": args.threads, "onnx_threads": args.onnx_threads, "onnx_ahead": ahead,
           "model": args.model[0], "fista_iterations": args.iterations,
           "chunk_rows": args.chunk, **{f"{_onnx_key(k)}_model": m for k, m in enumerate(args.model) if k}}
    res["load_average_start"] = [round(v, 2) for v in os.getloadavg()]
    n = args.frames
    spread = [lit[[i]] for i in np.linspace(0, len(lit) - 1, args.repeats).astype(int)]   # one row each
    # key -> (the frames of each job, how the jobs' times reduce, streamed): one row or single rows
    # over the capture through `lift depth`'s run_depth (the .h5 written), n rows streamed unwritten
    jobs = {"1_frame": ([rows[:1]] * args.repeats, min, False), "1_frame_median": (spread, np.median, False),
            f"{n}_frames": ([rows] * args.repeats, min, True)}
    with tempfile.TemporaryDirectory() as tmp:
        runs = {}
        for name, (method, opts, blocks) in methods.items():
            planes = capture_planes(method, capture.calibration, lines.shape[1], shears, **opts)
            _timed(planes, rows[:1], tmp, 1, options, args.chunk, blocks)     # warm-up (a lone block's session too)
            runs[name] = (planes, blocks)

        def timed(run, frames, stream: bool) -> tuple[float, float]:
            planes, blocks = run
            if stream:
                return _overlapped(planes, frames, options, args.chunk, blocks)
            return _timed(planes, frames, tmp, 1, options, args.chunk, blocks)
        times = {key: interleaved(runs, frames, partial(timed, stream=stream))
                 for key, (frames, _, stream) in jobs.items()}
        for name, (planes, _) in runs.items():
            for key, (_, reduce, _) in jobs.items():
                wall, cpu = zip(*times[key][name])
                res[f"{name}_{key}_s"] = round(float(reduce(wall)), 4)
                res[f"{name}_{key}_cpu_s"] = round(float(reduce(cpu)), 4)
                res[f"{name}_{key}_runs_s"] = [round(v, 4) for v in wall]
                res[f"{name}_{key}_runs_cpu_s"] = [round(v, 4) for v in cpu]
            res[f"{name}_{n}_frames_stages"] = _stages(planes, rows, options, args.chunk)
    for k in range(len(args.model)):
        name = _onnx_key(k)
        tag = name[4:]                                          # "" for the first model, "_2", ...
        for key, (_, reduce, _) in jobs.items():
            r = ratios(times[key]["fista"], times[key][name], reduce)
            res[f"speedup{tag}_{key}"], res[f"speedup{tag}_{key}_cpu"] = round(r["wall"], 1), round(r["cpu"], 1)
            res[f"speedup{tag}_{key}_paired"] = round(r["paired"], 1)
            res[f"speedup{tag}_{key}_paired_cpu"] = round(r["paired_cpu"], 1)
    res["load_average"] = [round(v, 2) for v in os.getloadavg()]
    return res


def _onnx_key(k: int) -> str:
    """The result keys' method name of the k-th ``--model``: ``onnx``, ``onnx_2``, ..."""
    return "onnx" if k == 0 else f"onnx_{k + 1}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lift_dl.lightfield.bench", description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=1016)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--threads", type=int, default=2, help="torch threads (FISTA); with --capture also the "
                   "ONNX DANN's blocks in flight (--ahead)")
    p.add_argument("--onnx-threads", type=int, default=1, help="with --capture: onnxruntime intra-op threads "
                   "of each block (default 1: the cores run blocks side by side instead)")
    p.add_argument("--ahead", type=int, help="with --capture: the ONNX DANN's blocks reconstructed ahead on "
                   "helper threads while the depth stage works (default --threads)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--model", action="append", help="exported DANN .onnx for lift7_depth at --size (default: "
                   "untrained); with --capture the camera's, repeat it to time several models against one "
                   "FISTA run (keys onnx_2_*, speedup_2_*, ...)")
    p.add_argument("--capture", help="time the capture path on this .mat (needs --model, the camera's ONNX DANN)")
    p.add_argument("--calibration", help="the capture's Calib_Res .mat (default: its own)")
    p.add_argument("--chunk", type=int, default=16, help="capture rows per block (the ONNX runs 7x as many)")
    p.add_argument("--torch-depth", action="store_true", help="with --capture: the torch depth stage (the "
                   "reference) instead of the fused numba one")
    args = p.parse_args(argv)
    for flag, value, low in (("--threads", args.threads, 1), ("--onnx-threads", args.onnx_threads, 1),
                             ("--ahead", 0 if args.ahead is None else args.ahead, 0)):
        if value < low:
            p.error(f"{flag} must be at least {low}, got {value}")
    torch.set_num_threads(args.threads)
    if args.capture:
        if not args.model:
            p.error("--capture needs --model (the capture camera's exported DANN)")
        print(json.dumps(capture_bench(args)))
        return 0
    g = LiftGeometry.preset("lift7_depth", args.size)
    shears = np.arange(-3.0, 3.5, 1.0)
    one = simulate("slanted_dots", g)["frames"]
    rng = np.random.default_rng(0)
    many = (rng.poisson(np.clip(one, 0, None) * 200 * rng.uniform(0.2, 1.0, (args.frames, 1, 1))) / 200
            ).astype(np.float32)
    options = DepthOptions(fusion="argmax")
    with tempfile.TemporaryDirectory() as tmp:
        if args.model and len(args.model) > 1:
            p.error("several --model are for --capture")
        model = args.model[0] if args.model else None
        if model is None:
            from ..export import export_onnx
            from ..models import DANN
            torch.manual_seed(0)
            model = str(Path(tmp) / "dann.onnx")
            export_onnx(DANN(g, {"depth": 3, "base_width": 16}).eval(), model)
        methods = {"fista": dict(iterations=args.iterations, tol=0.0),
                   "onnx": dict(model=model, threads=args.threads)}
        res = {"geometry": g.name, "size": args.size, "planes": len(shears), "threads": args.threads,
               "trained_model": bool(args.model)}
        for name, opts in methods.items():
            planes = sinogram_planes(name, g, shears, chunk=64, **opts)
            _time(planes, one, tmp, 1, options)                               # warm-up
            res[f"{name}_1_frame_s"] = round(_time(planes, one, tmp, args.repeats, options), 4)
            res[f"{name}_{args.frames}_frames_s"] = round(_time(planes, many, tmp, 1, options), 2)
        res["speedup_1_frame"] = round(res["fista_1_frame_s"] / res["onnx_1_frame_s"], 1)
        res[f"speedup_{args.frames}_frames"] = round(res[f"fista_{args.frames}_frames_s"]
                                                     / res[f"onnx_{args.frames}_frames_s"], 1)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
