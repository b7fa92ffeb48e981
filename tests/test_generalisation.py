"""`lift report generalisation`: the test sets and the report files."""
import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lift_dl.geometry import LiftGeometry
from lift_dl.models import DANN, LPD
from lift_dl.report.generalisation import BANDS, SETS, error_breakdown, make_set, reconstruct_set, run
from lift_dl.train.checkpoints import save_checkpoint

G32 = LiftGeometry.preset("lift7_limited", image_size=32)


def _checkpoint(model, path):
    path.parent.mkdir(parents=True)
    save_checkpoint(path, {"model_config": model.config(), "model": model.state_dict(), "progress": {}})
    return str(path)


@pytest.mark.parametrize("name", SETS)
def test_sets_are_images_in_range_seeded_and_distinct(name):
    a = make_set(name, 32, 4, seed=0)
    assert a.shape == (4, 32, 32) and a.dtype == np.float32
    assert a.min() >= 0 and a.max() <= 1 and a.max() > 0.1
    np.testing.assert_array_equal(a, make_set(name, 32, 4, seed=0))
    assert not np.array_equal(a, make_set(name, 32, 4, seed=1))
    assert not np.allclose(a[0], a[1])                     # frames differ


def test_natural_crops_inside_the_disc_and_filling_the_frame():
    r = np.hypot(*np.meshgrid(np.arange(32) - 15.5, np.arange(32) - 15.5, indexing="ij"))
    disc, full = make_set("natural", 32, 6, seed=0), make_set("natural_full", 32, 6, seed=0)
    assert (disc[:, r >= 0.45 * 32] == 0).all() and (disc[:, r < 0.4 * 32] > 0).mean() > 0.5
    assert (full[:, r >= 0.45 * 32] > 0).mean() > 0.5


def test_small_scale_and_low_contrast_digits():
    small = make_set("digits_small_dim", 64, 8, seed=0)
    assert small.max() <= 0.7 + 1e-6                       # dimmer than the training digits
    assert ((small > 0.05).mean((1, 2)) < 0.12).all()       # and smaller


def test_report_files_and_errors(tmp_path):
    torch.manual_seed(0)
    models = [_checkpoint(LPD(G32, stages=1, width=4, dual_channels=1, fold=2), tmp_path / "a" / "c" / "best.ckpt"),
              _checkpoint(DANN(G32, {"depth": 1, "base_width": 4}), tmp_path / "b" / "c" / "best.ckpt")]
    rows = run(models, tmp_path / "out", frames=2, tune_frames=2, fista_iter=5, sets=("shepp_logan", "natural"),
               weights=(0.01, 0.1), progress=False)
    with open(tmp_path / "out" / "generalisation.csv") as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == ["set", "method", "psnr", "ssim", "ms_per_frame"]
    assert [(r["set"], r["method"]) for r in table] == [(s, m) for s in ("shepp_logan", "natural")
                                                       for m in ("fista", "lpd", "dann")]
    assert all(0 < float(r["psnr"]) < 60 and float(r["ms_per_frame"]) > 0 for r in table)
    md = (tmp_path / "out" / "generalisation.md").read_text()
    assert len(rows) == 6 and "lead over FISTA-TV" in md and "FISTA-TV weights (tuned per set): shepp_logan" in md
    assert (tmp_path / "out" / "generalisation.png").stat().st_size > 5000
    assert (tmp_path / "out" / "generalisation_errors.png").stat().st_size > 5000 and "| outside disc |" in md
    other = _checkpoint(DANN(LiftGeometry.preset("lift7_full", image_size=32), {"depth": 1, "base_width": 4}),
                        tmp_path / "c" / "c" / "best.ckpt")
    with pytest.raises(ValueError, match="all models must share one camera"):
        run([models[0], other], tmp_path / "bad", progress=False)
    with pytest.raises(ValueError, match="unknown generalisation set"):
        run(models, tmp_path / "bad", sets=("mars",), progress=False)


def test_one_set_tunes_on_its_first_frames_and_reconstructs_the_rest():
    from lift_dl.data.noise import NoiseModel
    from lift_dl.operator import LiftOperator

    op, noise = LiftOperator(G32), NoiseModel(100.0)
    kw = dict(frames=3, tune_frames=2, weights=(0.01, 0.1), fista_iter=5)
    x, recons, weight = reconstruct_set("ellipses", 2, op, {"adjoint": op.A_adjoint}, noise, **kw)
    np.testing.assert_array_equal(x.numpy(), make_set("ellipses", 32, 5, seed=0)[2:])
    assert list(recons) == ["fista", "adjoint"] and weight > 0
    assert all(r.shape == (3, 32, 32) and ms > 0 for r, ms in recons.values())
    again, other = (reconstruct_set("ellipses", k, op, {"adjoint": op.A_adjoint}, noise, **kw)[1] for k in (2, 3))
    torch.testing.assert_close(again["adjoint"][0], recons["adjoint"][0], rtol=0, atol=0)   # seeded noise
    assert not torch.equal(other["adjoint"][0], recons["adjoint"][0])      # the set's index seeds it


def test_one_set_and_the_report_share_one_home_for_their_defaults():
    import inspect
    from lift_dl.report import generalisation as gen
    home = {"frames": gen.FRAMES, "tune_frames": gen.TUNE_FRAMES, "weights": gen.FISTA_WEIGHTS,
            "fista_iter": gen.FISTA_ITER, "seed": gen.SEED, "batch_size": gen.BATCH_SIZE}
    for fn in (run, reconstruct_set):
        params = inspect.signature(fn).parameters
        assert {k: params[k].default for k in home} == home, fn.__name__


def test_the_report_command_lines_take_the_run_defaults_without_importing_torch():
    """``lift report generalisation``, ``error-runtime`` and ``captures`` parse with the defaults of
    their run() from one home (lift_dl/report/defaults.py), and building the parser imports no torch
    (lift report --help stays fast)."""
    import inspect
    import subprocess
    import sys
    from lift_dl.report import captures, error_runtime
    keys = {"generalisation": (run, ["--model", "m"], ("frames", "tune_frames", "photons", "fista_iter", "sets")),
            "error-runtime": (error_runtime.run, ["--checkpoint", "c", "--data", "d"], ("frames", "repeat", "threads")),
            "captures": (captures.run, ["--model", "m", "--captures", "c"],
                         ("every", "threads", "refine", "rl_iterations"))}
    code = ("import json, sys; from lift_dl.report.cli import build_parser; p = build_parser(); "
            f"keys = {({k: (v[1], v[2]) for k, v in keys.items()})!r}; "
            "print(json.dumps([{k: vars(p.parse_args([what, *args, '--output', 'o']))[k] for k in names} "
            "for what, (args, names) in keys.items()] + ['torch' in sys.modules]))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == 0, done.stderr
    *parsed, torch_imported = json.loads(done.stdout)
    assert not torch_imported
    for (what, (fn, _, names)), got in zip(keys.items(), parsed):
        params = inspect.signature(fn).parameters
        expect = {k: list(params[k].default) if k == "sets" else params[k].default for k in names}
        assert got == expect, what


def test_fista_tuning_steps_beyond_the_end_of_the_grid():
    from lift_dl.data.noise import NoiseModel, simulate
    from lift_dl.operator import LiftOperator
    from lift_dl.train.evaluation import tune_fista

    op = LiftOperator(G32)
    x = torch.from_numpy(make_set("shepp_logan", 32, 2, seed=0))
    y = simulate(op, x, NoiseModel(30.0), torch.Generator().manual_seed(0))
    best0, table0 = tune_fista(op, y, x, [1e-6, 1e-5], max_iter=30)
    best, table = tune_fista(op, y, x, [1e-6, 1e-5], max_iter=30, extend=3)
    assert best0 == 1e-5 and len(table0) == 2                 # too weak: the grid's end wins
    assert len(table) > 2 and best > 1e-5                     # stepped up the grid (1e-4, 1e-3, ...)
    assert table[repr(best)] == max(table.values()) and table[repr(best)] > table0[repr(1e-5)]


def test_error_breakdown_places_the_error_in_space_and_frequency():
    truth = torch.full((2, 32, 32), 0.5, dtype=torch.float64)
    c = torch.arange(32) - 15.5
    corners = (torch.hypot(c[:, None], c[None, :]) >= 16).double()
    e = error_breakdown(truth + 0.1 * corners, truth)
    assert e["outside"] == pytest.approx(1.0) and e["mse"] == pytest.approx(0.01 * corners.mean().item())
    checker = 0.1 * (-1.0) ** (torch.arange(32)[:, None] + torch.arange(32)[None, :])   # Nyquist: the high band
    truth = truth + 0.2 * torch.cos(2 * torch.pi * 8 * torch.arange(32) / 32)[None, :]  # 0.25 cycles/px
    e = error_breakdown(truth + checker, truth)
    assert BANDS[1] < 0.25 and e["high"] > 0 and e["low"] == pytest.approx(0) and e["mid"] == pytest.approx(0)
    assert 0.2 < e["outside"] < 0.3                                                       # spread evenly
