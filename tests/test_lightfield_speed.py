"""Light-field speed work (issue 13): the fast depth stage (focus measures, depth from focus,
fusion) equals plain NumPy / SciPy references to round-off, the batched refocus shift equals
the per-plane one, and a lit-frame mask skips the dark frames for every backend."""
import threading

import h5py
import numpy as np
import pytest
import torch
from scipy import ndimage

from lift_dl.geometry import LiftGeometry
from lift_dl.lightfield import focus as fm
from lift_dl.lightfield.depth import DepthOptions, depth_block, run_depth
from lift_dl.lightfield.refocus import (focal_stack, lenslet_offsets, plane_sinograms, shift_sinogram,
                                        sinogram_planes)
from lift_dl.lightfield.simulate import simulate

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SHEARS = np.array([-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0])


@pytest.fixture(scope="module")
def scene():
    """A real focal stack: FBP (shift mode) of slanted_dots with noise, N = 48, 3 frames, plus
    a frame whose left part is exactly zero (ties at 0 in every plane)."""
    g = LiftGeometry.preset("lift7_depth", 48)
    rng = np.random.default_rng(1)
    one = simulate("slanted_dots", g)["frames"]
    frames = (rng.poisson(np.clip(one, 0, None) * 300 * np.array([1.0, 0.6, 0.3])[:, None, None]) / 300
              ).astype(np.float32)
    planes = sinogram_planes("fbp", g, SHEARS, mode="shift")
    stack = next(focal_stack(planes, frames, progress=False))
    stack = np.concatenate([stack, stack[:1]], 0)
    stack[-1, :, :, :20] = 0
    return g, planes, frames, stack


def ref_focus(stack, measure, window):
    """NumPy / SciPy reference, float64: replicate-padded derivatives, zero-padded window sums."""
    x = np.asarray(stack, np.float64)
    def box(a):
        return ndimage.uniform_filter(a, (1,) * (a.ndim - 2) + (window, window), mode="constant") * window ** 2
    if measure == "sml":
        p = np.pad(x, [(0, 0)] * (x.ndim - 2) + [(1, 1), (1, 1)], mode="edge")
        c = p[..., 1:-1, 1:-1]
        ml = np.abs(2 * c - p[..., 1:-1, :-2] - p[..., 1:-1, 2:]) + np.abs(2 * c - p[..., :-2, 1:-1] - p[..., 2:, 1:-1])
        return box(ml)
    if measure == "tenengrad":
        sobel = lambda a, d, s: ndimage.correlate1d(ndimage.correlate1d(a, [-1, 0, 1], d, mode="nearest"),  # noqa: E731
                                                     [1, 2, 1], s, mode="nearest")
        gx, gy = sobel(x, -1, -2), sobel(x, -2, -1)                 # per image (not across planes)
        return box(gx * gx + gy * gy)
    n = window ** 2
    m = box(x) / n
    return np.clip(box(x * x) / n - m * m, 0, None)


def ref_depth(f, planes, min_confidence):
    """NumPy reference of depth_from_focus, float64: argmax, parabola, np.interp, np.quantile."""
    f = np.asarray(f, np.float64)
    d = f.shape[-3]
    idx = f.argmax(-3)
    peak = np.take_along_axis(f, idx[..., None, :, :], -3)[..., 0, :, :]
    k = np.clip(idx, 1, d - 2)
    fm_, f0, fp = (np.take_along_axis(f, (k + o)[..., None, :, :], -3)[..., 0, :, :] for o in (-1, 0, 1))
    den = fm_ - 2 * f0 + fp
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where((den < 0) & (idx == k), np.clip(0.5 * (fm_ - fp) / den, -0.5, 0.5), 0.0)
    depth = np.interp(idx + frac, np.arange(d), planes)
    ref = np.quantile(peak.reshape(*peak.shape[:-2], -1), 0.99, axis=-1)[..., None, None]
    prom = (peak - f.mean(-3)) / np.maximum(peak, 1e-30)
    share = np.where(ref > 0, np.minimum(peak / np.maximum(ref, 1e-30), 1.0), 0.0)
    conf = np.clip(prom * share, 0, 1)
    return np.where(conf >= min_confidence, depth, np.nan), conf, idx


@pytest.mark.parametrize("measure", fm.MEASURES)
@pytest.mark.parametrize("window", [1, 5, 9])
def test_focus_measures_equal_the_reference(scene, measure, window):
    stack = scene[3]
    want = ref_focus(stack, measure, window)
    got = fm.focus_measure(stack, measure, window).double().numpy()
    assert np.abs(got - want).max() <= 2e-6 * np.abs(want).max()
    if measure != "variance":                                  # exact zeros stay exact (no cumulative sums)
        assert np.all(got[-1, :, :, :20 - 1 - window // 2 - 1] == 0)
    tiny = stack[:1, :, 20:24, 20:24]                          # a window wider than the image
    assert np.allclose(fm.focus_measure(tiny, measure, window).numpy(), ref_focus(tiny, measure, window),
                       rtol=1e-5, atol=1e-6 * np.abs(want).max())


def test_depth_and_fusion_equal_the_reference(scene):
    g, planes, frames, stack = scene
    f = fm.focus_measure(stack, "sml", 5)
    depth, conf, idx = fm.depth_from_focus(f, SHEARS, min_confidence=0.05)
    want_d, want_c, want_i = ref_depth(f.numpy(), SHEARS, 0.05)
    assert np.array_equal(idx, want_i)                          # ties (the zero region) too: first plane
    assert np.array_equal(np.isnan(depth), np.isnan(want_d))
    assert np.nanmax(np.abs(depth - want_d)) < 1e-5 and np.abs(conf - want_c).max() < 1e-6
    for fused in (True, False):                                 # the numba stage and the torch one
        out = depth_block(stack, planes, DepthOptions(fusion="argmax", fused=fused))
        assert np.array_equal(out["index"], want_i)
        assert np.array_equal(out["all_in_focus"], np.take_along_axis(stack, want_i[:, None], 1)[:, 0])
        assert np.allclose(out["depth"], want_d, atol=1e-5, equal_nan=True)


def test_two_planes_and_decreasing_planes():
    f = np.zeros((2, 4, 4), np.float32)
    f[0, :2], f[1, 2:] = 1.0, 2.0
    depth, conf, idx = fm.depth_from_focus(f, [5.0, -1.0], min_confidence=0.0)      # was an index error
    assert np.array_equal(idx, (np.arange(4)[:, None] >= 2).repeat(4, 1).astype(int))
    assert np.array_equal(depth, np.where(idx == 1, -1.0, 5.0).astype(np.float32))


def test_batched_shift_equals_per_plane_shifts(scene):
    g, planes, frames, _ = scene
    offs = np.stack([lenslet_offsets(g, s) for s in (-1.3, 0.0, 2.5)])
    y = torch.from_numpy(frames)
    both = shift_sinogram(y[:, None], offs)
    for k, o in enumerate(offs):
        assert torch.equal(both[:, k], shift_sinogram(y, o))
    per_plane = np.stack([p.cut(frames) for p in planes], 1)
    assert np.array_equal(plane_sinograms(planes, frames), per_plane)
    with pytest.raises(ValueError, match="one per view"):
        shift_sinogram(y, np.zeros((2, 3)))


@pytest.mark.parametrize("method", ["fbp", "fista"])
def test_lit_mask_skips_dark_frames_for_every_backend(scene, tmp_path, method):
    g, _, frames, _ = scene
    planes = sinogram_planes(method, g, SHEARS[::2], **({"iterations": 5} if method == "fista" else {}))
    seen = []
    for p in planes:                                              # count what each reconstructor is given
        solve = p.reconstructor.solve
        p.reconstructor.solve = lambda y, solve=solve: seen.append(y.shape[0]) or solve(y)
    lit = np.array([True, False, True])
    opts = DepthOptions(fusion="argmax")
    run_depth(planes, frames[lit], opts, tmp_path / "two.h5", chunk=3, progress=False)
    n_two = list(seen)
    seen.clear()
    run_depth(planes, frames, opts, tmp_path / "lit.h5", chunk=3, progress=False, lit=lit)
    assert seen == n_two                                         # the dark frame never reaches a solver
    with h5py.File(tmp_path / "two.h5") as a, h5py.File(tmp_path / "lit.h5") as b:
        for key in ("depth", "confidence", "all_in_focus", "stack", "shifts"):
            assert np.array_equal(b[key][[0, 2]], a[key][:], equal_nan=True)
        assert np.all(np.isnan(b["depth"][1])) and not np.any(b["confidence"][1]) and not np.any(b["stack"][1])
        assert np.array_equal(b["points"][:], a["points"][:] + [0, 0, 0, 1, 0] * (a["points"][:, 3:4] > 0))
    with pytest.raises(ValueError, match="one flag per frame"):
        run_depth(planes, frames, opts, tmp_path / "x.h5", lit=[True], progress=False)


def test_bench_runs_both_paths_and_reports_the_ratio(capsys):
    """The synthetic bench end to end at a toy size (an untrained DANN): keys and ratios, no times asserted."""
    import json
    from lift_dl.lightfield.bench import main
    assert main(["--frames", "3", "--size", "32", "--repeats", "1", "--iterations", "2", "--threads", "1"]) == 0
    res = json.loads(capsys.readouterr().out)
    for key in ("fista_1_frame_s", "onnx_1_frame_s", "fista_3_frames_s", "onnx_3_frames_s"):
        assert res[key] > 0
    assert res["speedup_1_frame"] == pytest.approx(res["fista_1_frame_s"] / res["onnx_1_frame_s"], rel=0.05, abs=0.05)


@pytest.mark.parametrize("flag,value", [("--threads", "0"), ("--onnx-threads", "0"), ("--ahead", "-1")])
def test_bench_refuses_bad_thread_counts(capsys, flag, value):
    from lift_dl.lightfield.bench import main
    with pytest.raises(SystemExit):
        main(["--frames", "1", flag, value])
    assert f"{flag} must be at least" in capsys.readouterr().err


@pytest.mark.slow
def test_capture_bench_times_several_models_against_one_fista_run(capsys):
    """The capture bench with two (tiny, untrained) models, a single-plane DANN and a focal-stack
    DANN (taken as such with no extra flag): one FISTA run, a ratio per model."""
    import json
    from pathlib import Path
    from test_camera import tiny_model
    from lift_dl.export import export_onnx
    from lift_dl.io.capture import capture_geometry
    from lift_dl.lightfield.bench import main
    des = Path(__file__).resolve().parents[1].parent / "shared" / "lift-data" / "LIF" / "DeSense_Ver"
    if not des.is_dir():
        pytest.skip(f"the LIFT captures are not at {des}")
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        from lift_dl.io.capture import load_calibration
        from lift_dl.lightfield.calibration import calibration_shears
        from lift_dl.lightfield.distil import stack_planes
        from lift_dl.models import FocalDANN
        g = capture_geometry(des / "Calib_Res.mat", shear=7.75)
        cal = load_calibration(des / "Calib_Res.mat")
        shears = np.linspace(calibration_shears(cal).min(), calibration_shears(cal).max(), 7)
        focal = FocalDANN(g, stack_planes(g, cal, 1344, shears)[0], shears,
                          unet={"depth": 2, "downscale": 4, "base_width": 4}).eval()
        for k, model in enumerate((tiny_model(g, seed=0), focal)):
            export_onnx(model, f"{tmp}/m{k}.onnx")
            paths += ["--model", f"{tmp}/m{k}.onnx"]
        assert main(["--capture", str(des / "HelicalFiber" / "HelicalFiber.mat"), "--calibration",
                     str(des / "Calib_Res.mat"), *paths, "--frames", "2", "--repeats", "2", "--iterations", "2",
                     "--threads", "1", "--chunk", "2"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["onnx_2_model"].endswith("m1.onnx") and res["model"].endswith("m0.onnx")
    assert res["depth_stage"] == "fused" and res["onnx_threads"] == 1 and res["onnx_ahead"] == 1
    assert res["onnx_2_2_frames_stages"]["reconstruct_cpu_s"] > 0
    for tag in ("", "_2"):
        assert res[f"speedup{tag}_2_frames"] == pytest.approx(res["fista_2_frames_s"] / res[f"onnx{tag}_2_frames_s"],
                                                              rel=0.1, abs=0.1)
        for key in ("1_frame", "1_frame_median", "2_frames"):          # every job timed, paired ratios
            assert len(res[f"onnx{tag}_{key}_runs_s"]) == len(res[f"fista_{key}_runs_cpu_s"]) == 2
            assert res[f"speedup{tag}_{key}_paired"] > 0 and res[f"speedup{tag}_{key}_paired_cpu"] > 0
        assert res[f"onnx{tag}_1_frame_s"] == min(res[f"onnx{tag}_1_frame_runs_s"])


def test_depth_stage_in_frame_chunks_is_the_same(scene):
    """The depth stage taken a few frames at a time (to stay in the cache) gives the same
    bits as the whole block at once, and leaves the focus measure out when asked."""
    stack = scene[3]
    stack = np.concatenate([stack, stack[::-1] * 0.5, np.zeros_like(stack[:1])])
    ref = fm.focus_and_depth(stack, SHEARS, window=5, frames=len(stack), fused=False)
    for frames in (1, 2, 3):
        got = fm.focus_and_depth(stack, SHEARS, window=5, frames=frames, fused=False)
        assert torch.equal(got[0], ref[0])
        for a, b in zip(got[1:], ref[1:]):
            assert np.array_equal(a, b, equal_nan=True)
    assert fm.focus_and_depth(stack, SHEARS, window=5, keep_focus=False)[0] is None
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="frames must be a positive integer"):
            fm.focus_and_depth(stack, SHEARS, frames=bad)


def test_stack_ahead_gives_the_same_blocks_and_raises_the_same_errors():
    """Reconstructing the next chunks on helper threads (1, 2 or more than there are) changes
    nothing but the timing: the same blocks in the same order."""
    g = LiftGeometry.preset("lift7_depth", 32)
    frames = np.random.default_rng(0).random((7, g.n_views, g.n_bins)).astype(np.float32)
    planes = sinogram_planes("fbp", g, SHEARS)
    lit = np.array([1, 0, 0, 1, 1, 0, 1], bool)
    for kw in ({}, {"lit": lit}):
        want = list(focal_stack(planes, frames, 3, False, ahead=0, **kw))
        for ahead in (1, 2, 5):
            got = list(focal_stack(planes, frames, 3, False, ahead=ahead, **kw))
            assert len(got) == len(want) == 3
            for a, b in zip(got, want):
                assert np.array_equal(a, b)
    for ahead in (1, 2):
        with pytest.raises(ValueError):
            list(focal_stack(planes, frames[:, :, :-1], 3, False, ahead=ahead))
    with pytest.raises(ValueError, match="ahead must be a number of chunks >= 0"):
        list(focal_stack(planes, frames, 3, False, ahead=-1))


def torch_depth_stage(stack, planes, window, step, threshold, min_confidence):
    """The torch reference of the fused kernel: ``_focus`` + ``_depth`` + the gather."""
    x = torch.from_numpy(np.asarray(stack, np.float32))
    f = fm._focus(x, "sml", window, step, threshold)
    depth, conf, idx = fm._depth(f, torch.from_numpy(np.asarray(planes, np.float32)), min_confidence)
    return f.numpy(), depth.numpy(), conf.numpy(), idx.numpy(), x.gather(-3, idx.unsqueeze(-3)).squeeze(-3).numpy()


def assert_fused_matches(stack, planes, window=5, step=1, threshold=0.0, min_confidence=0.05):
    """The fused numba stage equals the torch reference up to float32 rounding: the argmax
    may differ only where two planes' focus values tie to rounding (tiny fraction, checked)."""
    want_f, want_d, want_c, want_i, want_a = torch_depth_stage(stack, planes, window, step, threshold, min_confidence)
    f, depth, conf, idx, fused = fm.focus_and_depth(stack, planes, window=window, step=step, threshold=threshold,
                                                    min_confidence=min_confidence)
    f = f.numpy()
    scale = max(float(np.abs(want_f).max()), 1e-30)
    assert f.dtype == np.float32 and np.abs(f - want_f).max() <= 1e-6 * scale
    assert idx.dtype == want_i.dtype and depth.dtype == conf.dtype == fused.dtype == np.float32
    differ = idx != want_i
    assert differ.mean() <= 1e-3
    lead = np.nonzero(differ)
    at = lambda i: want_f[lead[:-2] + (i[differ],) + lead[-2:]]           # noqa: E731
    assert np.allclose(at(idx), at(want_i), rtol=1e-6, atol=1e-7 * scale)  # ties to rounding only
    same = ~differ
    assert np.abs(conf - want_c).max() <= 1e-6
    sure = same & (np.abs(want_c - min_confidence) > 1e-6)                  # NaN where unconfident, alike
    assert np.array_equal(np.isnan(depth[sure]), np.isnan(want_d[sure]))
    assert np.allclose(depth[sure], want_d[sure], atol=1e-5, equal_nan=True)
    gathered = np.take_along_axis(np.asarray(stack, np.float32), idx[..., None, :, :], -3)[..., 0, :, :]
    assert np.array_equal(fused, gathered)
    assert np.array_equal(fused[same], want_a[same])
    none = fm.focus_and_depth(stack, planes, window=window, step=step, threshold=threshold,
                              min_confidence=min_confidence, keep_focus=False)
    assert none[0] is None
    for a, b in zip(none[1:], (depth, conf, idx, fused)):
        assert np.array_equal(a, b, equal_nan=True)
    return depth, conf, idx


@pytest.mark.parametrize("d", [2, 3, 7])
@pytest.mark.parametrize("window,step,threshold", [(1, 1, 0.0), (5, 1, 0.0), (9, 2, 0.0), (5, 1, 0.5)])
def test_fused_depth_stage_equals_torch_on_random_stacks(d, window, step, threshold):
    rng = np.random.default_rng(d * 100 + window)
    stack = rng.gamma(2.0, 1.0, (3, d, 23, 31)).astype(np.float32)        # rectangular, several frames
    stack[1, :, 5:12, 3:20] = 1.5                                            # a flat patch: ties at 0
    stack[2] *= np.linspace(0.2, 1.0, d, dtype=np.float32)[:, None, None]   # a focus trend over planes
    planes = np.linspace(2.0, -1.0, d)                                       # decreasing planes
    depth, conf, idx = assert_fused_matches(stack, planes, window, step, threshold,
                                            min_confidence=0.3 if threshold else 0.05)
    assert np.isnan(depth).any() and np.isfinite(depth).any()


def test_fused_depth_stage_on_a_real_stack_and_lead_axes(scene):
    stack = scene[3]
    for mc in (0.0, 0.05):
        assert_fused_matches(stack, SHEARS, 5, min_confidence=mc)
    two = np.stack([stack[:2], stack[2:]])                                 # (2, 2, D, N, N): lead axes kept
    depth, conf, idx = assert_fused_matches(two, SHEARS, 3)
    assert depth.shape == conf.shape == idx.shape == (2, 2, 48, 48)


def test_fused_depth_stage_constant_stack_threads_and_bad_input():
    flat = np.full((2, 7, 16, 16), 3.0, np.float32)
    f, depth, conf, idx, fused = fm.focus_and_depth(flat, SHEARS, window=5)
    assert not f.any() and not conf.any() and np.isnan(depth).all()         # no texture: no made-up depth
    assert not idx.any() and np.all(fused == 3.0)
    rng = np.random.default_rng(3)
    x = rng.random((5, 7, 20, 20)).astype(np.float32)
    from lift_dl.lightfield import fused as kernel
    one = kernel.run(x, SHEARS, 5, 1, 0.0, 0.05, True, 1)
    two = kernel.run(x, SHEARS, 5, 1, 0.0, 0.05, True, 2)                  # frames in parallel: same bits
    for a, b in zip(one, two):
        assert np.array_equal(a, b, equal_nan=True)
    bad = x.copy()
    bad[1, 2, 3, 4] = np.nan
    with pytest.raises(ValueError, match="NaN or Inf"):
        fm.focus_and_depth(bad, SHEARS)
    with pytest.raises(ValueError, match="window must be a positive odd integer"):
        fm.focus_and_depth(x, SHEARS, window=4)
    with pytest.raises(ValueError, match="step must be in 1..19"):
        fm.focus_and_depth(x, SHEARS, step=20)
    with pytest.raises(ValueError, match="at least 2 planes"):
        fm.focus_and_depth(x[:, :1], SHEARS[:1])


def test_fused_depth_stage_from_several_threads_on_the_workqueue_layer():
    """Calls from two threads at once (the lock) give the same bits; the threading layer is
    numba's workqueue unless NUMBA_THREADING_LAYER chose one (omp's spinning workers slow torch)."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    import numba
    x = np.random.default_rng(4).random((4, 3, 24, 24)).astype(np.float32)
    want = fm.focus_and_depth(x, [0.0, 1.0, 2.0])
    with ThreadPoolExecutor(2) as pool:
        got = list(pool.map(lambda _: fm.focus_and_depth(x, [0.0, 1.0, 2.0]), range(4)))
    for g in got:
        assert torch.equal(g[0], want[0])
        for a, b in zip(g[1:], want[1:]):
            assert np.array_equal(a, b, equal_nan=True)
    if "NUMBA_THREADING_LAYER" not in os.environ:
        assert numba.threading_layer() == "workqueue"


def test_a_lone_block_runs_on_the_idle_helpers_threads(tmp_path, monkeypatch):
    """Fewer blocks to reconstruct than helpers (one frame; or one lit block) run on a session with
    the idle helpers' threads, giving the stack and depth of the one-thread path to float rounding;
    enough blocks keep the one-thread session."""
    from test_lightfield_focal import SHEARS as FOCAL_SHEARS, focal
    from lift_dl.export import OnnxModel, export_onnx
    g = LiftGeometry.preset("lift7_depth", 40)
    path = tmp_path / "f.onnx"
    export_onnx(focal(g), path)
    rng = np.random.default_rng(5)
    frames = np.concatenate([simulate("slanted_dots", g)["frames"], simulate("point", g, depth=1.0)["frames"],
                             rng.random((1, g.n_views, g.n_bins))]).astype(np.float32)
    planes = sinogram_planes("onnx", g, FOCAL_SHEARS, model=str(path), threads=1)
    model = planes[0].reconstructor.model
    seen, call = [], OnnxModel.__call__
    def spy(self, x):                                     # the session's threads, the calling thread
        seen.append((self.threads, threading.current_thread() is threading.main_thread()))
        return call(self, x)
    monkeypatch.setattr(OnnxModel, "__call__", spy)
    want = next(focal_stack(planes, frames[:1], 16, False, ahead=0))
    assert seen == [(1, True)] and not model._wider
    got = next(focal_stack(planes, frames[:1], 16, False, ahead=2))     # on the caller's thread: no helper
    assert seen[1:] == [(2, True)] and model._wider[2].session.get_session_options().intra_op_num_threads == 2
    assert np.abs(got - want).max() <= 1e-6 * np.abs(want).max()
    seen.clear()
    list(focal_stack(planes, frames, 1, False, ahead=2))                 # 3 blocks for 2 helpers: one thread
    assert seen == [(1, False)] * 3
    seen.clear()
    lit = np.array([False, True, False])
    list(focal_stack(planes, frames, 1, False, ahead=3, lit=lit))        # one lit block for 3 helpers
    assert seen == [(3, True)]
    opts = DepthOptions(fusion="argmax")
    for ahead in (1, 2):
        run_depth(planes, frames[:1], opts, tmp_path / f"a{ahead}.h5", progress=False, ahead=ahead)
    with h5py.File(tmp_path / "a1.h5") as a, h5py.File(tmp_path / "a2.h5") as b:
        scale = np.abs(a["stack"][:]).max()
        for key in ("stack", "all_in_focus"):
            assert np.abs(b[key][:] - a[key][:]).max() <= 1e-6 * scale
        assert np.abs(b["confidence"][:] - a["confidence"][:]).max() <= 1e-5
        sure = np.isfinite(a["depth"][:]) & np.isfinite(b["depth"][:])
        assert sure.mean() >= 0.99 * np.isfinite(a["depth"][:]).mean() > 0
        assert np.abs(b["depth"][:][sure] - a["depth"][:][sure]).max() <= 1e-4


def test_widening_other_backends_and_bad_thread_counts(tmp_path):
    """Backends on the process's torch threads are their own widened version; a factor below 1 or
    not an integer, and a negative onnxruntime thread count, are refused by name."""
    from test_lightfield_focal import focal
    from lift_dl.export import OnnxModel, export_onnx
    from lift_dl.infer.reconstructor import make_reconstructor
    g = LiftGeometry.preset("lift7_depth", 32)
    rec = make_reconstructor("fbp", g)
    assert rec.widened(1) is rec and rec.widened(3) is rec
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="thread factor must be a positive integer"):
            rec.widened(bad)
    path = tmp_path / "f.onnx"
    export_onnx(focal(g), path)
    default = make_reconstructor("onnx", g, model=str(path), focal=True)       # onnxruntime's own count
    assert default.widened(2) is default
    with pytest.raises(ValueError, match="onnxruntime threads must be an integer >= 0"):
        OnnxModel(str(path), threads=-1)


def test_bench_interleaves_the_methods_and_pairs_their_ratios():
    """Each job runs every method, in turn forwards and backwards; the ratios are of the best (or
    median) and the median of each job's own ratio."""
    from lift_dl.lightfield.bench import interleaved, ratios
    calls = []
    out = interleaved({"a": "A", "b": "B", "c": "C"}, [1, 2, 3], lambda m, j: calls.append((m, j)) or (m, j))
    assert calls == [("A", 1), ("B", 1), ("C", 1), ("C", 2), ("B", 2), ("A", 2), ("A", 3), ("B", 3), ("C", 3)]
    assert out == {m: [(m.upper(), j) for j in (1, 2, 3)] for m in "abc"}
    base = [(10.0, 20.0), (30.0, 60.0), (12.0, 22.0)]          # the host slowed 3x during the 2nd job
    other = [(1.0, 1.0), (3.0, 2.0), (2.0, 2.0)]
    r = ratios(base, other, min)
    assert r == {"wall": 10.0, "cpu": 20.0, "paired": 10.0, "paired_cpu": 20.0}
    r = ratios(base, other, np.median)
    assert r["wall"] == 12.0 / 2.0 and r["cpu"] == 22.0 / 2.0
