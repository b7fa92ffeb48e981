import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException
from omegaconf import OmegaConf

from lift_dl.geometry import LiftGeometry
from lift_dl.models import DANN
from lift_dl.metrics import psnr, ssim
from lift_dl.train import CheckpointError, TrainingDiverged, load_checkpoint, load_model, run
from lift_dl.train.checkpoints import atomic_write, save_checkpoint
from lift_dl.train.distributed import ResumableSampler
from lift_dl.train.loop import learning_rate

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = str(ROOT / "configs")
# A tiny run: N=32, 48 training pairs, batch 8 (6 steps per epoch), a 2-stage U-net of width 4.
TINY = ["camera.image_size=32", "data.n_train=48", "data.n_val=8", "data.n_test=8", "data.batch_size=8",
        "model.unet.depth=2", "model.unet.base_width=4", "trainer.max_epochs=2",
        "trainer.checkpoint_every_n_steps=2", "trainer.progress=false", "eval.fista_max_iter=30",
        "eval.fista_weights=[0.003,0.03]", "eval.tune_frames=4", "eval.batch_size=8", "device=cpu"]


def make_cfg(run_dir, *overrides):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose("train", overrides=[*TINY, *overrides, f"run_dir={run_dir}"])
    return cfg


def weights(path):
    return load_checkpoint(path)["model"]


def same_weights(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def shared_data(tmp_path_factory):
    """One tiny dataset folder reused by the runs below (data.dir)."""
    return tmp_path_factory.mktemp("data")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, shared_data):
    run_dir = tmp_path_factory.mktemp("run")
    metrics = run(make_cfg(run_dir, f"data.dir={shared_data}"))
    return run_dir, metrics


# -------------------------------------------------------------------------- metrics
def test_psnr_and_ssim_values():
    x = torch.rand(3, 32, 32, dtype=torch.float64)
    torch.testing.assert_close(psnr(x + 0.1, x), torch.full((3,), 20.0, dtype=torch.float64))
    assert torch.isinf(psnr(x, x)).all()
    torch.testing.assert_close(ssim(x, x), torch.ones(3, dtype=torch.float64))
    from skimage.metrics import structural_similarity
    noisy = (x + 0.1 * torch.randn_like(x)).clamp(0, 1)
    ref = [structural_similarity(noisy[i].numpy(), x[i].numpy(), data_range=1.0, gaussian_weights=True,
                                 sigma=1.5, use_sample_covariance=False) for i in range(3)]
    np.testing.assert_allclose(ssim(noisy, x).numpy(), ref, atol=1e-6)
    with pytest.raises(ValueError, match="one shape"):
        psnr(x, x[:, :16])
    with pytest.raises(ValueError, match="at least 11 x 11"):
        ssim(x[:, :8, :8], x[:, :8, :8])
    with pytest.raises(ValueError, match="NaN"):
        psnr(x * float("nan"), x)


# ------------------------------------------------------------------------ evaluation
def test_bar_resolution_sees_the_limited_view():
    from lift_dl.geometry import LiftGeometry
    from lift_dl.operator import LiftOperator
    from lift_dl.recon import fbp
    from lift_dl.train.evaluation import bar_resolution, bar_target
    op = LiftOperator(LiftGeometry.preset("lift7_limited", image_size=64))
    widths = [1, 2, 3, 4, 6]
    truth = torch.stack([bar_target(64, w, o) for o in ("horizontal", "vertical") for w in widths]).float()
    perfect = bar_resolution(lambda y: truth, op, widths)
    assert perfect["horizontal"] == perfect["vertical"] == 1.0 and perfect["ratio"] == 1.0

    def blur_rows(y):  # a reconstruction that smears along Y by 3 pixels
        k = torch.ones(1, 1, 3, 1) / 3
        return torch.nn.functional.conv2d(truth[:, None], k, padding=(1, 0))[:, 0]

    blurred = bar_resolution(blur_rows, op, widths)
    assert blurred["vertical"] == 1.0 and 2 < blurred["horizontal"] < 4 and blurred["ratio"] > 2
    # 7 views within 45 deg of the vertical: horizontal bars are invisible to FBP at any width
    limited = bar_resolution(lambda y: fbp(op, y), op, widths)
    assert limited["horizontal"] is None and limited["vertical"] <= 2
    full = LiftOperator(LiftGeometry.preset("lift7_full", image_size=64))
    assert bar_resolution(lambda y: fbp(full, y), full, widths)["horizontal"] is not None


def test_missing_wedge_and_its_error():
    from lift_dl.geometry import LiftGeometry
    from lift_dl.train.evaluation import missing_wedge, wedge_error
    wedge = missing_wedge(LiftGeometry.preset("lift7_limited", image_size=32))
    # views within 45 deg of theta = 0 sample k along X; the wedge holds the k_Y axis, not the k_X axis
    assert wedge[1:, 0].all() and not wedge[0, :].any() and 0.2 < float(wedge.double().mean()) < 0.34
    assert missing_wedge(LiftGeometry.preset("lift7_full", image_size=32)) is None
    x = torch.rand(4, 32, 32, dtype=torch.float64)
    assert wedge_error(x, x, wedge) == 0.0 and wedge_error(torch.zeros_like(x), x, wedge) == pytest.approx(1.0)
    rows_only = x.mean(dim=-1, keepdim=True).expand_as(x)     # varies along Y only: all k_X = 0
    cols_only = x.mean(dim=-2, keepdim=True).expand_as(x)     # varies along X only: outside the wedge
    assert wedge_error(rows_only + cols_only, rows_only, wedge) == pytest.approx(0.0, abs=1e-20)
    assert wedge_error(cols_only, rows_only + cols_only, wedge) == pytest.approx(1.0)


def test_tune_fista_picks_the_best_weight():
    from lift_dl.geometry import LiftGeometry
    from lift_dl.operator import LiftOperator
    from lift_dl.train.evaluation import evaluate_fista, tune_fista
    op = LiftOperator(LiftGeometry.preset("lift7_full", image_size=32))
    x = torch.zeros(2, 32, 32)
    x[:, 10:22, 8:20] = 0.8
    y = op.A(x) + 0.5 * torch.randn(2, 7, op.geometry.n_bins, generator=torch.Generator().manual_seed(0))
    best, table = tune_fista(op, y, x, [0.0, 0.01, 10.0], max_iter=40)
    assert best == max((0.0, 0.01, 10.0), key=lambda w: table[repr(w)]) and table["0.01"] > table["10.0"]
    got = evaluate_fista(op, y, x, best, max_iter=40, batch_size=1)
    assert got["psnr"] == pytest.approx(table[repr(best)], abs=1e-4) and got["mean_iterations"] <= 40
    with pytest.raises(ValueError, match="non-empty"):
        tune_fista(op, y, x, [])


# ------------------------------------------------------------------ schedule, sampler
def test_cosine_and_warmup_schedule():
    cfg = OmegaConf.create({"optimizer": {"lr": 1e-3}, "scheduler": "cosine", "warmup_steps": 10,
                            "min_lr_ratio": 0.1})
    assert learning_rate(cfg, 0, 110) == pytest.approx(1e-4)
    assert learning_rate(cfg, 9, 110) == pytest.approx(1e-3)
    assert learning_rate(cfg, 10, 110) == pytest.approx(1e-3)
    assert learning_rate(cfg, 60, 110) == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5))
    assert learning_rate(cfg, 110, 110) == pytest.approx(1e-4)
    cfg.scheduler = "constant"
    assert learning_rate(cfg, 60, 110) == pytest.approx(1e-3)


def test_resumable_sampler_skips_and_shards():
    data = list(range(21))
    full = list(ResumableSampler(data, 1, 0, seed=3).__iter__())
    assert sorted(full) == data and full != data
    s = ResumableSampler(data, 1, 0, seed=3)
    s.set_position(0, 2, 4)
    assert list(s) == full[8:] and len(s) == 13
    s.set_position(1, 0, 4)
    assert list(s) != full                                   # a new epoch, a new order
    shards = [list(ResumableSampler(data, 2, r, seed=3)) for r in (0, 1)]
    assert len(shards[0]) == len(shards[1]) == 11 and set(shards[0]) | set(shards[1]) == set(data)


def test_resumable_sampler_keeps_blocks_whole():
    data = list(range(24))
    full = list(ResumableSampler(data, 1, 0, seed=3, block=4))
    assert sorted(full) == data and full != data
    assert all(full[i:i + 4] == list(range(full[i], full[i] + 4)) and full[i] % 4 == 0 for i in range(0, 24, 4))
    s = ResumableSampler(data, 1, 0, seed=3, block=4)
    s.set_position(0, 2, 4)
    assert list(s) == full[8:] and len(s) == 16
    s.set_position(1, 0, 4)
    assert list(s) != full
    shards = [list(ResumableSampler(data[:20], 2, r, seed=3, block=4)) for r in (0, 1)]   # 5 blocks on 2 ranks
    assert len(shards[0]) == len(shards[1]) == 12 and set(shards[0]) | set(shards[1]) == set(range(20))
    assert all(sh[i] % 4 == 0 and sh[i:i + 4] == list(range(sh[i], sh[i] + 4)) for sh in shards for i in range(0, 12, 4))
    with pytest.raises(ValueError, match="block must be an integer >= 1 that divides the 24 items"):
        ResumableSampler(data, 1, 0, seed=3, block=5)


@pytest.mark.slow
@pytest.mark.parametrize("transforms", ["all", "family"])
def test_scene_reuse_and_fused_adam_train_and_resume_bit_identically(shared_data, tmp_path, crash_after_checkpoints,
                                                                    monkeypatch, transforms):
    """data.scene_reuse=2 with optim.optimizer.fused=true: every batch holds both copies of its scenes, and a
    run killed after a checkpoint resumes to the uninterrupted weights (family: the digits' copies fresh digits)."""
    from lift_dl.data.synthetic import SyntheticPairs
    args = [f"data.dir={shared_data}", "eval.baselines=false", "data.on_the_fly=true", "data.scene_reuse=2",
            "optim.optimizer.fused=true", f"data.scene_transforms={transforms}"]
    batches, batch = [], SyntheticPairs.batch
    monkeypatch.setattr(SyntheticPairs, "batch", lambda self, idx: batches.append((self.scene_reuse, list(idx)))
                        or batch(self, idx))
    run(make_cfg(tmp_path / "whole", *args))
    assert len(batches) == 12 and all(k == 2 for k, _ in batches)
    assert all(i[0::2] == [j - 1 for j in i[1::2]] and i[0] % 2 == 0 for _, i in batches)   # scene copies together
    assert sorted(i for _, b in batches[:6] for i in b) == list(range(48))
    whole = load_checkpoint(tmp_path / "whole" / "checkpoints" / "last.ckpt")
    assert whole["optimizer"]["param_groups"][0]["fused"] is True
    with crash_after_checkpoints(5):
        run(make_cfg(tmp_path / "crashed", *args))
    run(make_cfg(tmp_path / "crashed", *args, "resume=auto"))
    assert same_weights(weights(tmp_path / "crashed" / "checkpoints" / "last.ckpt"), whole["model"])


@pytest.mark.parametrize("override, message", [
    ("data.scene_reuse=9", "data.scene_reuse must be an integer in 1..8"),
    ("data.scene_reuse=true", "data.scene_reuse must be an integer in 1..8"),
    ("data.scene_reuse=5", "data.n_train=48 must be a multiple of data.scene_reuse=5"),
    ("optim.optimizer.fused=1", "optim.optimizer.fused must be true or false"),
    ("data.scene_transforms=isotropic", r"data.scene_transforms must be one of \('all', 'family'\)"),
])
def test_scene_reuse_and_fused_errors(tmp_path, override, message):
    with pytest.raises(ValueError, match=message):
        run(make_cfg(tmp_path, "data.on_the_fly=true", override))
    with pytest.raises(ValueError, match="reuses scenes rendered on the fly: set data.on_the_fly=true"):
        run(make_cfg(tmp_path, "data.scene_reuse=2"))


def test_fused_adam_needs_torch_2_4(tmp_path, monkeypatch):
    monkeypatch.setattr(torch, "__version__", "2.3.1")
    with pytest.raises(ValueError, match="fused=true needs torch >= 2.4.*torch 2.3.1"):
        run(make_cfg(tmp_path, "optim.optimizer.fused=true"))


# ---------------------------------------------------------------------- checkpoints
def test_atomic_write_keeps_the_old_file_on_failure(tmp_path):
    path = tmp_path / "f.bin"
    atomic_write(path, lambda f: f.write(b"good"))

    def broken(f):
        f.write(b"partial")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_write(path, broken)
    assert path.read_bytes() == b"good" and [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def test_corrupt_and_foreign_checkpoints(tmp_path, finished_run):
    run_dir, _ = finished_run
    good = (run_dir / "checkpoints" / "last.ckpt").read_bytes()
    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(truncated)
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(CheckpointError, match="not a LIFT-DL"):
        load_checkpoint(foreign)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_model(tmp_path / "missing.ckpt")
    incomplete = tmp_path / "incomplete.ckpt"
    save_checkpoint(incomplete, {"model": {}})
    with pytest.raises(CheckpointError, match="lacks"):
        load_checkpoint(incomplete)


# --------------------------------------------------------------------- tiny training
def test_tiny_training_writes_everything(finished_run):
    run_dir, metrics = finished_run
    assert (run_dir / "checkpoints" / "last.ckpt").is_file() and (run_dir / "checkpoints" / "best.ckpt").is_file()
    on_disk = json.loads((run_dir / "metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(metrics))
    from lift_dl.geometry import LiftGeometry
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    assert on_disk["geometry_fingerprint"] == g.fingerprint()
    for method in ("dann", "fista", "fbp"):
        m = on_disk[method]
        assert 0 < m["psnr"] < 60 and -1 <= m["ssim"] <= 1 and m["ms_per_frame"] > 0 and m["wedge_error"] > 0
    assert on_disk["fista"]["weight"] in (0.003, 0.03)
    assert set(on_disk["bar_resolution"]) == {"dann", "fista", "fbp"}   # N=32: widths 1..3
    rows = (run_dir / "metrics.csv").read_text().strip().splitlines()
    assert rows[0].startswith("epoch,global_step,train_loss") and len(rows) == 3
    last = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")
    assert last["progress"]["epoch"] == 2 and last["progress"]["global_step"] == 12
    best = load_checkpoint(run_dir / "checkpoints" / "best.ckpt")
    assert best["progress"]["best_psnr"] == max(r["val_psnr"] for r in last["history"])
    model = load_model(run_dir / "checkpoints" / "best.ckpt")
    assert model.geometry.fingerprint() == g.fingerprint() and not model.training


def test_export_entry_point_writes_a_verified_model_and_no_log(finished_run, tmp_path):
    run_dir, _ = finished_run
    out = tmp_path / "dann.onnx"
    done = subprocess.run([sys.executable, str(ROOT / "export" / "export_onnx.py"),
                           f"checkpoint={run_dir / 'checkpoints' / 'best.ckpt'}", f"output={out}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert out.is_file() and '"lift_dl.fingerprint"' in done.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dann.onnx"]     # no log or .hydra next to it


def test_resume_auto_on_a_finished_run_returns_its_metrics(finished_run, shared_data):
    run_dir, metrics = finished_run
    before = (run_dir / "checkpoints" / "last.ckpt").stat().st_mtime_ns
    again = run(make_cfg(run_dir, f"data.dir={shared_data}", "resume=auto"))
    assert again == json.loads(json.dumps(metrics))
    assert (run_dir / "checkpoints" / "last.ckpt").stat().st_mtime_ns == before


def test_evaluate_a_checkpoint_on_its_splits_and_on_a_larger_test_split(finished_run, shared_data, tmp_path):
    """evaluate=CKPT trains nothing and scores as the run itself did (the same split: the same
    figures, FISTA-TV tuned on validation as the run tuned it); a larger data.n_test of the same
    seed gives that many test frames."""
    run_dir, metrics = finished_run
    best = run_dir / "checkpoints" / "best.ckpt"
    again = run(make_cfg(tmp_path / "same", f"data.dir={shared_data}", f"evaluate={best}"))
    for method in ("dann", "fista", "fbp"):
        assert again[method]["psnr"] == metrics[method]["psnr"] and again[method]["ssim"] == metrics[method]["ssim"]
    assert again["fista"]["weight"] == metrics["fista"]["weight"] and again["evaluated"] == str(best)
    assert not (tmp_path / "same" / "checkpoints").exists()
    assert json.loads((tmp_path / "same" / "metrics.json").read_text()) == json.loads(json.dumps(again))
    larger = run(make_cfg(tmp_path / "larger", f"evaluate={best}", "data.n_test=12", "eval.bar_widths=[]"))
    assert larger["n_test"] == 12 and larger["fista"]["weight"] == metrics["fista"]["weight"]   # same val split
    with pytest.raises(CheckpointError, match="trained for geometry lift7_limited"):
        run(make_cfg(tmp_path / "other", "camera=lift7_full", f"evaluate={best}"))
    with pytest.raises(ValueError, match="evaluate must be"):
        run(make_cfg(tmp_path / "missing", f"evaluate={tmp_path / 'nowhere.ckpt'}"))


def relative_drift(a: dict, b: dict) -> float:
    """|a - b| / |b| over all floating-point tensors of two state dicts, as one vector."""
    keys = [k for k, v in b.items() if v.is_floating_point()]
    flat = lambda sd: torch.cat([sd[k].double().flatten() for k in keys])        # noqa: E731
    return float((flat(a) - flat(b)).norm() / flat(b).norm())


def test_channels_last_trains_the_same_model_and_resumes_bit_identically(finished_run, shared_data, tmp_path,
                                                                         crash_after_checkpoints):
    args = [f"data.dir={shared_data}", "eval.baselines=false", "trainer.channels_last=true"]
    run(make_cfg(tmp_path / "whole", *args))
    last = load_checkpoint(tmp_path / "whole" / "checkpoints" / "last.ckpt")["model"]
    conv = last["unet.down.1.0.weight"]                                  # (8, 4, 3, 3)
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    plain = weights(finished_run[0] / "checkpoints" / "last.ckpt")
    assert last.keys() == plain.keys()
    # the same training up to rounding. Adam turns a rounding-level change of a near-zero gradient into a
    # step of lr, so a single small weight can drift far more than rounding (1 thread: 9 % of one bias);
    # all weights together drift 5e-4 at 1 thread, 1e-7 at 2; the same run with seed=1 drifts 0.77
    assert [k for k, v in plain.items() if not v.is_floating_point() and not torch.equal(last[k], v)] == []
    assert relative_drift(last, plain) < 5e-3
    with crash_after_checkpoints(5):
        run(make_cfg(tmp_path / "crashed", *args))
    run(make_cfg(tmp_path / "crashed", *args, "resume=auto"))
    assert same_weights(weights(tmp_path / "crashed" / "checkpoints" / "last.ckpt"), last)
    with pytest.raises(ValueError, match="trainer.channels_last must be true or false"):
        run(make_cfg(tmp_path / "bad", "trainer.channels_last=2"))


def test_evaluate_reads_the_checkpoint_once_and_scores_its_weights(finished_run, shared_data, tmp_path,
                                                                  monkeypatch):
    run_dir, metrics = finished_run
    best = run_dir / "checkpoints" / "best.ckpt"
    reads, load = [], torch.load
    monkeypatch.setattr(torch, "load", lambda f, *a, **k: reads.append(Path(f)) or load(f, *a, **k))
    import lift_dl.train.data as train_data
    import lift_dl.train.loop as loop
    infos = []
    for module in (train_data, loop):       # every reader of the files' info in a run
        if hasattr(module, "read_info"):
            real = module.read_info
            monkeypatch.setattr(module, "read_info", lambda p, real=real: infos.append(Path(p).name) or real(p))
    again = run(make_cfg(tmp_path, f"data.dir={shared_data}", f"evaluate={best}", "eval.baselines=false",
                         "eval.bar_widths=[]"))
    assert reads == [best] and again["dann"]["psnr"] == metrics["dann"]["psnr"]   # its weights, read once
    assert sorted(infos) == ["test.h5", "train.h5", "val.h5"] and again["test_split"] == metrics["test_split"]


def test_test_families_of_a_file_whose_source_cannot_be_rebuilt_are_the_runs(finished_run, shared_data, tmp_path):
    """A test file recording a source this LIFT-DL cannot build (an option it does not know), read
    with data.allow_other_source: its frames' families come from the run's own source."""
    import shutil
    import h5py
    data = tmp_path / "data"
    shutil.copytree(shared_data, data)
    with h5py.File(data / "test.h5", "a") as f:
        source = json.loads(f.attrs["source"])
        f.attrs["source"] = json.dumps({**source, "no_such_option": 1})
    run_dir, metrics = finished_run
    again = run(make_cfg(tmp_path / "run", f"data.dir={data}", f"evaluate={run_dir / 'checkpoints' / 'best.ckpt'}",
                         "data.allow_other_source=true", "eval.baselines=false", "eval.bar_widths=[]"))
    assert again["test_split"] == metrics["test_split"]


def test_fresh_run_refuses_to_overwrite_and_foreign_resume_fails(finished_run, shared_data):
    run_dir, _ = finished_run
    with pytest.raises(ValueError, match="resume=auto"):
        run(make_cfg(run_dir, f"data.dir={shared_data}"))
    with pytest.raises(CheckpointError, match="trained for geometry lift7_limited"):
        run(make_cfg(run_dir, "camera=lift7_full", "resume=auto", "trainer.max_epochs=3"))
    with pytest.raises(CheckpointError, match="different model"):
        run(make_cfg(run_dir, f"data.dir={shared_data}", "resume=auto", "trainer.max_epochs=3",
                     "model.unet.base_width=8"))


def test_metrics_csv_goes_through_the_one_csv_writer(tmp_path, monkeypatch):
    """metrics.csv: files.atomic_write_csv, the header CSV_FIELDS and one row per epoch as given;
    a row with a key outside the columns is an error, not a silently dropped figure."""
    import csv
    import lift_dl.train.loop as loop
    calls, real = [], loop.atomic_write_csv
    monkeypatch.setattr(loop, "atomic_write_csv", lambda path, *a, **k: calls.append(path) or real(path, *a, **k))
    writers = loop._Writers(tmp_path, 0, enabled=False)
    history = [{"epoch": e, "global_step": 6 * e, "train_loss": 0.5 / e, "val_loss": 0.25 / e, "val_psnr": 20.0 + e,
                "val_ssim": 0.7, "lr": 1e-3, "epoch_s": 1.5, "images_per_s": 32.0} for e in (1, 2)]
    writers.epoch(history)
    assert calls == [tmp_path / "metrics.csv"]
    with open(tmp_path / "metrics.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == loop.CSV_FIELDS
        assert list(reader) == [{k: str(v) for k, v in row.items()} for row in history]
    with pytest.raises(ValueError, match="extra"):
        writers.epoch([{**history[0], "extra": 1}])
    assert len((tmp_path / "metrics.csv").read_text().splitlines()) == 3     # the earlier file kept


def test_resume_accepts_a_key_added_since_at_its_default_only(finished_run, shared_data, tmp_path, caplog):
    """A run saved before a config key existed (trainer.channels_last) resumes where the run holds
    the key's default, saying so; the key set otherwise, or a changed value, is refused naming both."""
    import shutil
    from lift_dl.train.record import check_same_config, default_values
    run_dir = tmp_path / "old"
    shutil.copytree(finished_run[0], run_dir)
    last = run_dir / "checkpoints" / "last.ckpt"
    state = load_checkpoint(last)
    del state["config"]["trainer"]["channels_last"]
    save_checkpoint(last, {k: v for k, v in state.items() if k not in ("format", "version")})
    args = (f"data.dir={shared_data}", "resume=auto")
    with caplog.at_level(logging.INFO, logger="lift_dl.train.record"):
        again = run(make_cfg(run_dir, *args))        # complete: its metrics, after the config check
    assert again["dann"]["psnr"] == finished_run[1]["dann"]["psnr"]
    assert "before the config had trainer.channels_last: accepted, as this run holds the default " \
           "(trainer.channels_last=False)" in caplog.text
    with pytest.raises(ValueError, match=r"trainer.channels_last unset \(the saved config predates it; its "
                                         r"default False\) -> True"):
        run(make_cfg(run_dir, *args, "trainer.channels_last=true"))
    with pytest.raises(ValueError, match=r"trainer.mc_weight 0.0 -> 0.5"):
        run(make_cfg(run_dir, *args, "trainer.mc_weight=0.5"))
    old = OmegaConf.to_container(make_cfg(run_dir), resolve=True)
    old["trainer"]["brand_new"] = 1          # a key the configs no longer have: a difference
    with pytest.raises(ValueError, match=r"trainer.brand_new 1 -> '<unset>'"):
        check_same_config(old, make_cfg(run_dir), run_dir)
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):   # Hydra already initialised
        assert default_values(["trainer.channels_last", "model.unet.depth", "no.such"]) == \
            {"trainer.channels_last": False, "model.unet.depth": 3}


def test_dataset_of_another_camera_is_refused(tmp_path, shared_data, finished_run):
    with pytest.raises(ValueError, match="was made for camera 'lift7_limited'"):
        run(make_cfg(tmp_path, f"data.dir={shared_data}", "camera=lift7_full"))
    with pytest.raises(ValueError, match="holds 48 samples but data.n_train=40"):
        run(make_cfg(tmp_path, f"data.dir={shared_data}", "data.n_train=40"))


def test_dataset_of_another_mix_is_refused_by_run_and_evaluate(tmp_path, shared_data, finished_run):
    best = finished_run[0] / "checkpoints" / "best.ckpt"
    for extra in ((), (f"evaluate={best}",)):
        with pytest.raises(ValueError, match=r"source.components\[0\].weight=0.5 \(config: 0.7\).*allow_other_source"):
            run(make_cfg(tmp_path / str(len(extra)), f"data.dir={shared_data}", "source.components.mnist_style=0.7",
                         "source.components.fashion_style=0.3", *extra))


def test_files_read_with_another_source_are_split_by_their_own_families(tmp_path, shared_data, finished_run):
    run_dir, metrics = finished_run
    again = run(make_cfg(tmp_path, f"data.dir={shared_data}", f"evaluate={run_dir / 'checkpoints' / 'best.ckpt'}",
                         "source=general", "data.allow_other_source=true", "eval.baselines=false",
                         "eval.bar_widths=[]"))
    assert again["test_split"] == metrics["test_split"] == {"fashion_style": 1, "mnist_style": 7}


def _provenance_cfg(source, **data):
    return OmegaConf.create({"noise": {"photons": None}, "seed": 0, "source": source, "data": data})


@pytest.fixture(scope="module")
def general_val(tmp_path_factory):
    """A 2-frame val file of source=general with its own shares of two families."""
    from lift_dl.data import generate_splits
    folder = tmp_path_factory.mktemp("general")
    generate_splits({"source": {"name": "general", "weights": {"shapes": 0.25, "fields": 0.75}},
                     "camera": {"preset": "lift7_limited", "image_size": 32}, "noise": None, "n_val": 2,
                     "splits": ["val"], "output": str(folder), "workers": 0, "progress": False})
    return folder / "val.h5"


def test_provenance_names_every_source_option_that_differs(general_val, caplog):
    """Files of the same source name with other options were read silently before: now every
    differing option is named, and data.allow_other_source reads them with a warning naming it."""
    from lift_dl.data import read_info
    from lift_dl.train.data import check_provenance
    info = read_info(general_val)
    same = {"name": "general", "weights": {"shapes": 1.0, "fields": 3.0}}       # the same shares
    check_provenance(general_val, info, _provenance_cfg(same))
    other = {"name": "general", "weights": {"shapes": 0.75, "fields": 0.75}, "invert": 0.3}
    with pytest.raises(ValueError, match=r"source.invert=0.1 \(config: 0.3\), source.weights.fields=0.75 "
                                         r"\(config: 0.5\), source.weights.shapes=0.25 \(config: 0.5\);.*"
                                         r"data.allow_other_source=true"):
        check_provenance(general_val, info, _provenance_cfg(other))
    with pytest.raises(ValueError, match=r"source='general' \(config: 'mnist_style'\)"):
        check_provenance(general_val, info, _provenance_cfg({"name": "mnist_style"}))
    with caplog.at_level(logging.WARNING, logger="lift_dl.train.data"):
        check_provenance(general_val, info, _provenance_cfg(other, allow_other_source=True))
    assert "source.weights.shapes=0.25 (config: 0.5)" in caplog.text and "allow_other_source" in caplog.text
    with pytest.raises(ValueError, match=r"data.seed=0 \(config: 1\)") as err:   # the opt-in is for the scenes only
        check_provenance(general_val, info, _provenance_cfg(other, allow_other_source=True, seed=1))
    assert "source." not in str(err.value)


def test_provenance_of_a_file_that_records_fewer_or_other_options(general_val, tmp_path, caplog):
    """An option a file does not record (made before it existed) is taken at its default; one this
    LIFT-DL no longer has is a difference."""
    import shutil
    import h5py
    from lift_dl.data import read_info
    from lift_dl.train.data import check_provenance
    old, foreign = tmp_path / "old.h5", tmp_path / "foreign.h5"
    for path, change in ((old, lambda d: d.pop("invert")), (foreign, lambda d: d.update(sparkle=0.5))):
        shutil.copy(general_val, path)
        with h5py.File(path, "r+") as f:
            record = json.loads(f.attrs["source"])
            change(record)
            f.attrs["source"] = json.dumps(record)
    cfg = _provenance_cfg({"name": "general", "weights": {"shapes": 0.25, "fields": 0.75}})
    with caplog.at_level(logging.INFO, logger="lift_dl.train.data"):
        check_provenance(old, read_info(old), cfg)
    assert "does not record source.invert" in caplog.text
    cfg.source.invert = 0.3
    with pytest.raises(ValueError, match=r"source.invert=0.1 \(not recorded: the default\) \(config: 0.3\)"):
        check_provenance(old, read_info(old), cfg)
    cfg.source.invert = 0.1
    with pytest.raises(ValueError, match=r"source.sparkle=0.5 \(config: unset\)"):
        check_provenance(foreign, read_info(foreign), cfg)
    del cfg.source["weights"]       # the default shares: every family differs, the old file's invert does not
    with pytest.raises(ValueError, match=r"source.weights.curves=0 \(config: 0.08\)") as err:
        check_provenance(old, read_info(old), cfg)
    assert "invert" not in str(err.value)


def test_on_the_fly_training_makes_only_val_and_test_files(tmp_path):
    threads = torch.get_num_threads()
    metrics = run(make_cfg(tmp_path, "data.on_the_fly=true", "trainer.max_epochs=1", "eval.baselines=false",
                           "eval.bar_widths=[]", f"threads={threads + 1}"))
    assert torch.get_num_threads() == threads    # an in-process run leaves the caller's thread count
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["test.h5", "val.h5"]
    assert set(metrics) >= {"dann", "geometry_fingerprint"} and "fista" not in metrics
    assert load_checkpoint(tmp_path / "checkpoints" / "last.ckpt")["progress"]["global_step"] == 6


def test_crash_after_a_checkpoint_then_resume_matches_uninterrupted(tmp_path, finished_run, shared_data,
                                                                    crash_after_checkpoints):
    """The run dies right after its 5th checkpoint write (step 8, inside epoch 2);
    resume=auto ends with the uninterrupted run's weights and history."""
    run_dir, _ = finished_run
    crashed = tmp_path / "crashed"
    with crash_after_checkpoints(5) as calls:
        run(make_cfg(crashed, f"data.dir={shared_data}", "eval.baselines=false"))
    assert calls == [2, 4, 6, 6, 8]          # last, last, best + last at the epoch end, last
    run(make_cfg(crashed, f"data.dir={shared_data}", "eval.baselines=false", "resume=auto"))
    assert same_weights(weights(crashed / "checkpoints" / "last.ckpt"), weights(run_dir / "checkpoints" / "last.ckpt"))

    def rows(folder):  # every column but the timings
        return [line.split(",")[:7] for line in (folder / "metrics.csv").read_text().strip().splitlines()]

    assert len(rows(crashed)) == 3 and rows(crashed) == rows(run_dir)
    ours, theirs = (json.loads((d / "metrics.json").read_text()) for d in (crashed, run_dir))
    assert ours["dann"]["psnr"] == theirs["dann"]["psnr"]


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, shared_data):
    run_dir = tmp_path / "nan"
    with pytest.raises(TrainingDiverged, match="NaN or Inf"):
        run(make_cfg(run_dir, f"data.dir={shared_data}", "optim.optimizer.lr=1e30", "optim.scheduler=constant",
                     "trainer.checkpoint_every_n_steps=1"))
    last = run_dir / "checkpoints" / "last.ckpt"
    if last.exists():
        assert all(torch.isfinite(v).all() for v in weights(last).values() if v.is_floating_point())
    assert not (run_dir / "metrics.json").exists()


def test_bad_config_values(tmp_path):
    with pytest.raises(MissingConfigException):
        make_cfg(tmp_path, "camera=no_such_camera")
    with pytest.raises(MissingConfigException):
        make_cfg(tmp_path, "experiment=no_such_experiment")
    with pytest.raises(ValueError, match="optim.scheduler"):
        run(make_cfg(tmp_path, "optim.scheduler=linear"))
    with pytest.raises(ValueError, match="trainer.max_epochs"):
        run(make_cfg(tmp_path, "trainer.max_epochs=0"))
    with pytest.raises(ValueError, match="resume must be"):
        run(make_cfg(tmp_path, "resume=nowhere.ckpt"))


def test_experiment_configs_compose(tmp_path):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        quick = compose("train", overrides=["experiment=quick", f"run_dir={tmp_path}"])
        paper = compose("train", overrides=["experiment=paper", f"run_dir={tmp_path}"])
        fast = compose("train", overrides=["experiment=fast", f"run_dir={tmp_path}"])
    model = DANN(LiftGeometry.from_dict(OmegaConf.to_container(fast.camera)), OmegaConf.to_container(fast.model.unet))
    assert model.geometry.image_size == 128 and model.unet.downscale == 4 and model.unet.depth == 2
    assert model.adjoint.fold == 4 and fast.data.on_the_fly
    assert paper.camera.preset == "lift7_limited" and paper.camera.image_size == 128
    assert (paper.data.n_train, paper.data.n_test, paper.data.batch_size, paper.trainer.max_epochs) == (48000, 1000, 16, 5)
    assert paper.optim.optimizer._target_ == "torch.optim.Adam"
    assert quick.camera.image_size == 64 and quick.data.batch_size == 16


# ----------------------------------------------------------------- subprocess runs
def _train_cmd(run_dir, *extra):
    return [sys.executable, str(ROOT / "train.py"), *TINY, *extra, f"hydra.run.dir={run_dir}"]


@pytest.mark.slow
def test_kill_9_and_resume_gives_the_uninterrupted_weights(tmp_path, finished_run, shared_data):
    run_dir, _ = finished_run
    killed = tmp_path / "killed"
    last = killed / "checkpoints" / "last.ckpt"
    args = [f"data.dir={shared_data}", "eval.baselines=false"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(_train_cmd(killed, *args), cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not last.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert last.exists(), "the run was killed before it wrote a checkpoint"
    step = load_checkpoint(last)["progress"]["global_step"]
    assert step < 12, "the run finished before it could be killed"
    done = subprocess.run(_train_cmd(killed, *args, "resume=auto"), cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert same_weights(weights(last), weights(run_dir / "checkpoints" / "last.ckpt"))
    assert (killed / "metrics.json").is_file()


@pytest.mark.slow
def test_torchrun_two_processes_share_one_run_folder(tmp_path, shared_data):
    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.exists():
        pytest.skip("torchrun is not installed next to the interpreter")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [str(torchrun), "--standalone", "--nproc-per-node=2", str(ROOT / "train.py"), *TINY,
           f"data.dir={shared_data}", "eval.baselines=false", "trainer.max_epochs=1"]
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    runs = [p.parent for p in (tmp_path / "outputs").rglob("metrics.json")]
    assert len(runs) == 1 and len(list((tmp_path / "outputs").rglob(".hydra"))) == 1
    state = load_checkpoint(runs[0] / "checkpoints" / "last.ckpt")
    assert state["progress"]["global_step"] == math.ceil(48 / 2 / 8)   # each rank: half the data
    assert json.loads((runs[0] / "metrics.json").read_text())["train"]["world_size"] == 2
    assert "distributed training: 2 ranks" in (runs[0] / "train.log").read_text()   # the run says so
