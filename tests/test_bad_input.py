"""Bad input, as a new user would give it (issue 17): every case gets a clear one-line
error naming what is wrong, nothing is lost and nothing is relabelled."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir

from lift_dl.cli import main as lift
from lift_dl.data import write_dataset
from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator
from lift_dl.train import run

ROOT = Path(__file__).resolve().parents[1]
N = 32
TINY = [f"camera.image_size={N}", "data.n_train=16", "data.n_val=8", "data.n_test=8", "data.batch_size=8",
        "model.unet.depth=2", "model.unet.base_width=4", "trainer.max_epochs=1", "trainer.progress=false",
        "eval.baselines=false", "eval.bar_widths=[]", "device=cpu", "data.gen_workers=0"]


def make_cfg(run_dir, *overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("train", overrides=[*TINY, *overrides, f"run_dir={run_dir}"])


@pytest.fixture(scope="module")
def geom():
    return LiftGeometry.preset("lift7_limited", image_size=N)


@pytest.fixture(scope="module")
def frames(tmp_path_factory, geom):
    """4 sinograms as .npy and as a LIFT-DL dataset .h5 (with its geometry), and the camera YAML."""
    d = tmp_path_factory.mktemp("frames")
    x = torch.rand(4, N, N, generator=torch.Generator().manual_seed(0))
    y = LiftOperator(geom).A(x).contiguous().numpy()
    np.save(d / "f.npy", y)
    write_dataset(d / "f.h5", x.numpy(), y, np.zeros(4, np.int64), geom, split="test")
    (d / "g.yaml").write_text(geom.to_yaml())
    return d


def reconstruct(capsys, *argv):
    """(exit code, stderr) of ``lift reconstruct``."""
    try:
        rc = lift(["reconstruct", "--quiet", *map(str, argv)])
    except SystemExit as e:
        rc = e.code
    return rc, capsys.readouterr().err


# ------------------------------------------------------------------ 1-3: data lost
def test_reconstruct_never_writes_over_its_input(frames, capsys):
    for inp, out in (("f.npy", "f.npy"), ("f.h5", "f.h5")):
        before = (frames / inp).read_bytes()
        rc, err = reconstruct(capsys, "--input", frames / inp, "--output", frames / out)
        assert rc == 2 and "is the input file" in err and (frames / inp).read_bytes() == before
    link = frames / "link.npy"
    link.symlink_to(frames / "f.npy")
    rc, err = reconstruct(capsys, "--input", frames / "f.npy", "--output", link, "--geometry", frames / "g.yaml")
    assert rc == 2 and "is the input file" in err


def test_reconstruct_keeps_an_h5_with_other_datasets_unless_asked(frames, capsys, tmp_path):
    other = tmp_path / "keep.h5"
    with h5py.File(other, "w") as fh:
        fh["precious"] = np.arange(3)
    rc, err = reconstruct(capsys, "--input", frames / "f.npy", "--output", other, "--geometry", frames / "g.yaml")
    assert rc == 2 and "holds other datasets ['precious']" in err and "--overwrite" in err
    with h5py.File(other) as fh:
        assert list(fh) == ["precious"]
    assert reconstruct(capsys, "--input", frames / "f.npy", "--output", other, "--geometry",
                       frames / "g.yaml", "--overwrite")[0] == 0
    with h5py.File(other) as fh:
        assert list(fh) == ["cube"]


def _good_report(tmp_path):
    sweep = tmp_path / "sweep"
    for i, photons in enumerate((4, 16)):
        job = sweep / str(i)
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump(
            {"camera": {"preset": "lift7_limited", "image_size": 32}, "noise": {"photons": photons}}))
        (job / "metrics.json").write_text(json.dumps(
            {m: {"psnr": 20.0 + i, "ssim": 0.5, "ms_per_frame": 1.0} for m in ("dann", "fista", "fbp")}))
    out = tmp_path / "report"
    assert lift(["report", "ablation", str(sweep), "--output", str(out)]) == 0
    return sweep, out


def test_ablation_report_of_an_empty_folder_keeps_the_good_report(tmp_path, capsys):
    sweep, out = _good_report(tmp_path)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert "ablation_photons.png" in before
    (tmp_path / "empty").mkdir()
    for folder in (tmp_path / "empty", tmp_path / "report"):
        with pytest.raises(SystemExit) as e:
            lift(["report", "ablation", str(folder), "--output", str(out)])
        assert e.value.code == 2 and "holds no sweep jobs" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_ablation_report_drops_a_stale_photon_plot_and_names_a_malformed_job(tmp_path, capsys):
    sweep, out = _good_report(tmp_path)
    (sweep / "1" / "metrics.json").unlink()            # one photon level left: no photon plot
    assert lift(["report", "ablation", str(sweep), "--output", str(out)]) == 0
    assert not (out / "ablation_photons.png").exists()
    (sweep / "1" / ".hydra" / "config.yaml").write_text("camera: [unclosed\n")
    with pytest.raises(SystemExit):
        lift(["report", "ablation", str(sweep), "--output", str(out)])
    assert "job 1:" in capsys.readouterr().err


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A finished one-epoch run (through the library, no Hydra)."""
    run_dir = tmp_path_factory.mktemp("run")
    return run_dir, run(make_cfg(run_dir))


# ------------------------------------------------------------------ 4-5: relabelled
def test_finished_run_is_reused_only_under_its_own_config(tiny_run):
    run_dir, metrics = tiny_run
    assert len(metrics["config_hash"]) == 16
    assert run(make_cfg(run_dir, "resume=auto", "threads=1")) == json.loads(json.dumps(metrics))
    with pytest.raises(ValueError, match=r"another config \(noise.photons 100 -> 64\)"):
        run(make_cfg(run_dir, "resume=auto", "noise.photons=64"))
    with pytest.raises(ValueError, match="seed 0 -> 3"):
        run(make_cfg(run_dir, "resume=auto", "seed=3"))


def test_dataset_made_with_other_noise_seed_or_source_is_refused(tiny_run, tmp_path):
    data = tiny_run[0] / "data"
    for i, (override, msg) in enumerate((("noise.photons=7", "noise.photons=100.0 (config: 7.0)"),
                          ("seed=5", "seed=0 (config: 5)"),
                          ("source=mnist_style", "source.name='mix' (config: 'mnist_style')"))):
        with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
            run(make_cfg(tmp_path / str(i), f"data.dir={data}", override))


def test_dataset_counts_name_the_override(tiny_run, tmp_path):
    with pytest.raises(ValueError, match="pass data.n_train=16 to use it"):
        run(make_cfg(tmp_path, f"data.dir={tiny_run[0] / 'data'}", "data.n_train=20"))


# ------------------------------------------------------------------ 7-12: readable errors
@pytest.mark.slow
def test_train_py_errors_are_one_line_and_leave_the_run_record(tmp_path):
    """A refused run exits 1 with one line, and leaves the finished run's .hydra/ as it was."""
    def train(*extra, env=None):
        return subprocess.run([sys.executable, str(ROOT / "train.py"), *TINY, *extra, f"hydra.run.dir={tmp_path}"],
                              capture_output=True, text=True, env={**os.environ, **(env or {})}, timeout=300)
    assert train().returncode == 0
    record = {p.name: p.read_text() for p in (tmp_path / ".hydra").iterdir()}
    assert set(record) == {"config.yaml", "hydra.yaml", "overrides.yaml"}
    for extra, msg in ((["resume=auto", "noise.photons=64"], "noise.photons 100 -> 64"),
                       (["camera.image_size=abc"], "camera: image_size must be an integer, got 'abc'")):
        out = train(*extra)
        err = [line for line in out.stderr.splitlines() if line.strip()]
        assert out.returncode == 1 and len(err) == 1 and err[0].startswith("train.py: error: ") and msg in err[0], \
            (extra, out.stderr)
    assert {p.name: p.read_text() for p in (tmp_path / ".hydra").iterdir()} == record
    full = train("camera.image_size=abc", env={"HYDRA_FULL_ERROR": "1"})
    assert full.returncode == 1 and "Traceback" in full.stderr


@pytest.mark.parametrize("overrides, msg", [
    (["+camera.foo=1"], "camera: unknown geometry field(s) ['foo']"),
    (["device=cuda:7"], "device 'cuda:7'"),
    (["optim.scheduler=linear"], "optim.scheduler"),
    (["resume=nowhere.ckpt"], "resume must be"),
])
def test_expected_train_errors_become_one_line_and_exit_1(tmp_path, capsys, overrides, msg):
    from lift_dl.errors import user_errors
    if overrides == ["device=cuda:7"] and torch.cuda.device_count() > 7:
        pytest.skip("this machine has a cuda:7")
    with pytest.raises(SystemExit) as e, user_errors("train.py"):
        run(make_cfg(tmp_path, *overrides))
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 1 and len(err) == 1 and err[0].startswith("train.py: error: ") and msg in err[0]


def test_real_bugs_keep_their_traceback():
    from lift_dl.errors import user_errors
    with pytest.raises(KeyError), user_errors("train.py"):
        raise KeyError("a bug")
