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
    (sweep / "1" / ".hydra" / "config.yaml").unlink()          # job 1 gone: the sweep is job 0
    with pytest.raises(SystemExit):
        lift(["report", "ablation", str(sweep), "--output", str(sweep / "0" / "metrics.json")])
    assert "is a file; the report needs a folder" in capsys.readouterr().err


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
                          ("source=mnist_style", "source='mix' (config: 'mnist_style')"))):
        with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
            run(make_cfg(tmp_path / str(i), f"data.dir={data}", override))


def test_data_seed_keeps_the_files_while_the_run_seed_changes_the_training(tiny_run, tmp_path):
    """seed=5 data.seed=0 trains another model on the seed-0 files (read, not regenerated)."""
    data = tiny_run[0] / "data"
    stamps = {p.name: p.stat().st_mtime_ns for p in data.glob("*.h5")}
    other = run(make_cfg(tmp_path, f"data.dir={data}", "seed=5", "data.seed=0"))
    assert {p.name: p.stat().st_mtime_ns for p in data.glob("*.h5")} == stamps
    assert other["dann"]["psnr"] != tiny_run[1]["dann"]["psnr"]


def test_dataset_counts_name_the_override(tiny_run, tmp_path):
    with pytest.raises(ValueError, match="pass data.n_train=16 to use it"):
        run(make_cfg(tmp_path, f"data.dir={tiny_run[0] / 'data'}", "data.n_train=20"))


# ------------------------------------------------------------------ 7-12: readable errors
@pytest.mark.slow
def test_train_py_errors_are_one_line_and_leave_the_run_record(tmp_path):
    """A refused run exits 1 with one line, and leaves the finished run's .hydra/ as it was; in a new
    folder it leaves no folder."""
    def train(*extra, env=None, run_dir=tmp_path):
        return subprocess.run([sys.executable, str(ROOT / "train.py"), *TINY, *extra, f"hydra.run.dir={run_dir}"],
                              capture_output=True, text=True, env={**os.environ, **(env or {})}, timeout=300)
    fresh = tmp_path.parent / f"{tmp_path.name}_fresh" / "run"
    out = train("trainer.log_every_n_steps=0", run_dir=fresh)
    assert out.returncode == 1 and "trainer.log_every_n_steps" in out.stderr and not fresh.exists()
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


def test_a_refused_runs_folder_is_removed_only_when_it_holds_nothing_but_empty_logs(tmp_path):
    from lift_dl.train.record import discard_if_empty
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "train.log").touch()
    assert discard_if_empty(empty) and not empty.exists()
    assert not discard_if_empty(empty)                                   # gone already: nothing to do
    for name, text in (("train.log", "a line"), ("notes.txt", "")):      # a log with lines, any other file
        kept = tmp_path / name
        kept.mkdir()
        (kept / name).write_text(text)
        (kept / "train.log").touch()
        assert not discard_if_empty(kept) and sorted(p.name for p in kept.iterdir()) == sorted({name, "train.log"})


@pytest.mark.parametrize("overrides, msg", [
    (["+camera.foo=1"], "camera: unknown geometry field(s) ['foo']"),
    (["device=cuda:7"], "device 'cuda:7'"),
    (["optim.scheduler=linear"], "optim.scheduler"),
    (["resume=nowhere.ckpt"], "resume must be"),
    (["optim.optimizer.lr=-1"], "optim.optimizer: Invalid learning rate: -1"),
    (["optim.optimizer.lr=abc"], "optim.optimizer: '<=' not supported"),
    (["optim.warmup_steps=-3"], "optim.warmup_steps must be an integer >= 0, got -3"),
    (["optim.min_lr_ratio=2"], "optim.min_lr_ratio must be a number in [0, 1], got 2"),
    (["trainer.gradient_clip_val=-1"], "trainer.gradient_clip_val must be a finite number >= 0"),
    (["trainer.log_every_n_steps=0"], "trainer.log_every_n_steps must be an integer >= 1, got 0"),
    (["seed=abc"], "seed must be an integer >= 0, got 'abc'"),
    (["data.num_workers=-1"], "data.num_workers must be an integer >= 0, got -1"),
    (["eval.batch_size=0"], "eval.batch_size must be an integer >= 1, got 0"),
    (["eval.tune_frames=-2"], "eval.tune_frames must be an integer >= 1, got -2"),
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


def test_nan_in_a_dataset_is_found_before_training_naming_file_split_and_sample(tiny_run, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    for split in ("train", "val", "test"):
        (data / f"{split}.h5").write_bytes((tiny_run[0] / "data" / f"{split}.h5").read_bytes())
    with h5py.File(data / "train.h5", "r+") as fh:
        fh["images"][5, 3, 3] = np.nan
    with pytest.raises(ValueError, match=r"train.h5 \(split 'train'\): images of sample 5 holds NaN"):
        run(make_cfg(tmp_path / "run", f"data.dir={data}"))
    assert not (tmp_path / "run" / "checkpoints").exists()      # found before the first step
    with h5py.File(data / "train.h5", "r+") as fh:
        fh["images"][5, 3, 3] = 0.0
    with h5py.File(data / "val.h5", "r+") as fh:
        fh["measurements"][2, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"val.h5 \(split 'val'\): measurements of sample 2"):
        run(make_cfg(tmp_path / "run", f"data.dir={data}"))


def test_geometry_mismatch_names_the_field_that_differs(tiny_run, tmp_path):
    with pytest.raises(ValueError, match="image_size 32 vs 64"):
        run(make_cfg(tmp_path, f"data.dir={tiny_run[0] / 'data'}", "camera.image_size=64"))
    g32, g64 = (LiftGeometry.preset("lift7_limited", image_size=n) for n in (32, 64))
    assert g32.differences(g64) == "image_size 32 vs 64"
    assert g32.differences(g32.with_shear(1.0)) == "shear 0 vs 1"


def test_export_documented_command_with_verify_data(tiny_run, tmp_path):
    run_dir = tiny_run[0]
    cmd = [sys.executable, str(ROOT / "export" / "export_onnx.py"), f"checkpoint={run_dir}/checkpoints/best.ckpt"]
    out = subprocess.run([*cmd, f"output={tmp_path}/m/dann.onnx", f"verify_data={run_dir}/data/test.h5"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["frames"] == 8
    assert (tmp_path / "m" / "dann.onnx").stat().st_mode & 0o777 == 0o666 & ~_umask()   # not 0600
    bad = subprocess.run([*cmd, f"output={tmp_path}"], capture_output=True, text=True, timeout=300)
    err = bad.stderr.strip().splitlines()
    assert bad.returncode == 1 and len(err) == 1 and "must be an .onnx file (it is a folder)" in err[0]


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_data_gen_output_that_is_a_file_and_a_custom_camera(tmp_path):
    from lift_dl.data import generate_splits
    (tmp_path / "file").write_text("x")
    cfg = {"source": {"name": "shepp_logan"}, "camera": {"preset": "lift7_limited", "image_size": N},
           "n_train": 2, "n_val": 2, "n_test": 2, "workers": 0, "progress": False}
    with pytest.raises(ValueError, match="is a file; data_gen writes a folder"):
        generate_splits({**cfg, "output": str(tmp_path / "file")})
    from lift_dl.errors import user_errors
    with pytest.raises(SystemExit) as e, user_errors("data_gen"):            # unwritable: under a file
        generate_splits({**cfg, "output": str(tmp_path / "file" / "sub")})
    assert e.value.code == 1
    with pytest.raises(ValueError, match=r"camera: unknown geometry field\(s\) \['foo'\]"):
        generate_splits({**cfg, "output": str(tmp_path / "d"), "camera": {"preset": "lift7_limited", "foo": 1}})
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        custom = compose("data_gen", overrides=["~camera.preset", "+camera.angles_deg=[-40,-20,0,20,40]",
                                                f"camera.image_size={N}"])
    assert custom.output == f"data/mnist_style_custom_N{N}"     # no 'camera.preset' interpolation error


# ------------------------------------------------------------------ reconstruct: errors and quiet wrongs
@pytest.mark.parametrize("setup, argv, msg", [
    (lambda d: (d / "bad.yaml").write_text("image_size: [32\n"), ["--geometry", "bad.yaml"], "geometry YAML is malformed"),
    (lambda d: (d / "inc.yaml").write_text("image_size: 32\n"), ["--geometry", "inc.yaml"], "needs the field(s) ['angles_deg']"),
    (None, ["--output", "."], "is a folder; name the cube file"),
    (None, ["--iterations", "0"], "--iterations must be >= 1, got 0"),
    (None, ["--method", "fbp", "--iterations", "5"], "--iterations apply to --method fista only"),
    (None, ["--method", "fbp", "--weight", "0.1", "--reg", "tv"], "--reg, --weight apply to --method fista only"),
    (None, ["--weight", "-1"], "--weight must be a finite number >= 0"),
    (None, ["--montage", "x.xyz"], "--montage must name a .png file"),
])
def test_reconstruct_checks_every_argument_first(frames, capsys, tmp_path, setup, argv, msg):
    import shutil
    for name in ("f.npy", "g.yaml"):
        shutil.copy(frames / name, tmp_path / name)
    if setup:
        setup(tmp_path)
    argv = [str(tmp_path / a) if a.endswith(".yaml") or a == "." else a for a in argv]
    args = ["--input", tmp_path / "f.npy", "--output", tmp_path / "cube.npy", "--geometry", tmp_path / "g.yaml"]
    rc, err = reconstruct(capsys, *args, *argv)
    assert rc == 2 and msg in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "cube.npy").exists()          # nothing written before the check


@pytest.mark.parametrize("name, content, msg", [
    ("t.npy", b"hello", "is not a readable .npy array"),
    ("g.tif", b"garbage" * 10, "is not a readable TIFF"),
    ("t.h5", None, "is not a readable HDF5 file (corrupt or truncated"),
])
def test_reconstruct_names_an_unreadable_input(frames, capsys, tmp_path, name, content, msg):
    path = tmp_path / name
    path.write_bytes(content if content is not None else (frames / "f.h5").read_bytes()[:3000])
    rc, err = reconstruct(capsys, "--input", path, "--output", tmp_path / "o.npy", "--geometry", frames / "g.yaml")
    assert rc == 2 and msg in err and "allow_pickle" not in err and "shape (0,)" not in err


def test_reconstruct_papercuts(frames, capsys, tmp_path):
    """A dataset .h5 needs neither --geometry nor --key; the output folder is created;
    FISTA on frame files defaults to TV."""
    from lift_dl.io import read_metadata
    out = tmp_path / "new" / "folder" / "cube.h5"
    rc, err = reconstruct(capsys, "--input", frames / "f.h5", "--output", out, "--iterations", "5")
    assert rc == 0, err
    meta = read_metadata(out)
    assert meta["reg"] == "tv" and meta["iterations"] == 5 and meta["geometry"].image_size == N


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_is_computed_in_float32(geom, dtype):
    from lift_dl.recon import fbp, fista
    op = LiftOperator(geom)
    x = torch.rand(2, N, N)
    y = op.A(x.to(dtype))
    assert y.dtype == torch.float32 and torch.allclose(y, op.A(x.to(dtype).float()))
    assert op.A_adjoint(y.to(dtype)).dtype == torch.float32
    assert fbp(op, y.to(dtype)).dtype == torch.float32
    assert torch.isfinite(fista(op, y.to(dtype), max_iter=3)[0]).all()


def test_complex_input_is_refused(geom):
    from lift_dl.recon import fbp
    op = LiftOperator(geom)
    with pytest.raises(ValueError, match="complex"):
        op.A(torch.rand(N, N, dtype=torch.complex64))
    with pytest.raises(ValueError, match="complex"):
        fbp(op, torch.zeros(geom.n_views, geom.n_bins, dtype=torch.complex64))


def test_check_stability_refuses_an_unknown_case(capsys):
    with pytest.raises(SystemExit) as e:
        lift(["check-stability", "--only", "nosuchcase"])
    assert e.value.code == 2 and "matches no case" in capsys.readouterr().err


# ------------------------------------------------------------------ 18-20: temp files, modes, logs
def test_stale_temp_files_are_removed_on_the_next_run(tmp_path):
    from lift_dl.files import atomic_write_text, temp_path
    target = tmp_path / "x.json"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".x.json.{int(dead.stdout)}-abcd1234.tmp"   # left by a process that is gone
    stale.write_text("half")
    mine = temp_path(target)                                          # a live writer's (this process)
    atomic_write_text(target, "{}")
    assert not stale.exists() and mine.exists() and target.read_text() == "{}"
    mine.unlink()


def test_a_csv_with_a_bad_row_keeps_the_old_file(tmp_path):
    from lift_dl.files import atomic_write_csv
    target = tmp_path / "t.csv"
    atomic_write_csv(target, [{"a": 1, "b": 2.5}, {"a": 3}], ("a", "b"))
    assert target.read_text().splitlines() == ["a,b", "1,2.5", "3,"]
    with pytest.raises(ValueError, match="'c'"):                      # a key the header lacks
        atomic_write_csv(target, [{"a": 1, "c": 2}], ("a", "b"))
    assert target.read_text().splitlines()[1] == "1,2.5" and len(list(tmp_path.iterdir())) == 1
    atomic_write_csv(target, [{"a": 1, "c": 2}], ("a",), extrasaction="ignore")
    assert target.read_text().splitlines() == ["a", "1"]


def test_sigterm_removes_the_temp_file(tmp_path):
    code = ("import sys, time; from lift_dl.files import atomic_write\n"
            "def slow(f):\n    f.write(b'x'); print('writing', flush=True); time.sleep(60)\n"
            f"atomic_write({str(tmp_path / 'out.bin')!r}, slow)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.stdout.readline().strip() == "writing"
    assert len(list(tmp_path.glob(".out.bin.*.tmp"))) == 1
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    assert list(tmp_path.iterdir()) == []


def test_progress_off_a_terminal_writes_a_few_lines(tmp_path):
    import io
    from lift_dl.progress import tqdm
    log = io.StringIO()
    with tqdm(total=2000, file=log, desc="epoch 1") as bar:
        for _ in range(2000):
            time.sleep(0.0001)
            bar.update()
    lines = [s for s in log.getvalue().replace("\r", "\n").splitlines() if s.strip()]
    assert 1 <= len(lines) <= 4 and "2000/2000" in lines[-1] and len(log.getvalue()) < 500


def test_error_runtime_checks_before_work_and_warns_on_folded_timings(tiny_run, tmp_path, capsys):
    from lift_dl.report.error_runtime import monotonicity_warnings
    ckpt = tiny_run[0] / "checkpoints" / "best.ckpt"
    for extra, msg in ((["--data", str(tmp_path / "none.h5")], "--data"),
                       (["--data", str(tiny_run[0] / "data" / "test.h5"), "--frames", "0"], "--frames must be a positive"),
                       (["--data", str(tiny_run[0] / "data" / "test.h5"), "--fista-weight", "-1"], "--fista-weight"),
                       (["--data", str(tiny_run[0] / "data" / "test.h5"), "--threads", "0"], "--threads")):
        with pytest.raises(SystemExit) as e:
            lift(["report", "error-runtime", "--checkpoint", str(ckpt), "--output", str(tmp_path / "r"), *extra])
        assert e.value.code == 2 and msg in capsys.readouterr().err
    assert not (tmp_path / "r").exists()                      # no export before the checks
    (tmp_path / "file").write_text("x")
    with pytest.raises(SystemExit):
        lift(["report", "error-runtime", "--checkpoint", str(ckpt), "--data", str(tiny_run[0] / "data" / "test.h5"),
              "--output", str(tmp_path / "file")])
    assert "is a file; the report needs a folder" in capsys.readouterr().err
    rows = [dict(method="fista_tv", iterations=k, ms_per_frame=ms) for k, ms in ((5, 1.0), (10, 2.0), (200, 1.5))]
    assert monotonicity_warnings(rows) == [
        "FISTA-TV at 200 iterations (1.5 ms) timed faster than at 10 (2 ms): other load on the machine; "
        "rerun or raise --repeat"]
    assert monotonicity_warnings(rows[:2]) == []


def test_error_runtime_report_records_its_files_source_and_noise(tiny_run, tmp_path, capsys):
    data = tiny_run[0] / "data" / "test.h5"
    assert lift(["report", "error-runtime", "--checkpoint", str(tiny_run[0] / "checkpoints" / "best.ckpt"),
                 "--data", str(data), "--output", str(tmp_path), "--frames", "2", "--repeat", "1"]) == 0
    md = (tmp_path / "error_runtime.md").read_text()
    info = json.loads(h5py.File(data, "r").attrs["noise"])
    assert f"Test frames: the first 2 of {data}: source {{\"name\": \"mix\"" in md
    assert f"noise {json.dumps(info, separators=(', ', ': '))}, seed 0, split \"test\"." in md
    assert '"photons": 100' in md


LIF = ROOT.parent / "shared" / "lift-data" / "LIF"


def test_reports_and_export_refuse_bad_folders_and_models_before_any_work(tiny_run, tmp_path, capsys):
    """The reports: a missing folder, a file for a folder (and back), one run for a sweep, an
    ONNX model of another camera than the checkpoint (error-runtime) or than the captures; the
    export: a folder for the checkpoint, frames or atol out of range. Each is refused with a message
    naming it before any work: no report folder appears, no traceback."""
    from lift_dl.export import export_checkpoint, export_onnx
    from lift_dl.models import DANN
    ckpt, data, out = tiny_run[0] / "checkpoints" / "best.ckpt", tiny_run[0] / "data" / "test.h5", tmp_path / "r"
    (tmp_path / "file").write_text("x")
    (tmp_path / "one" / ".hydra").mkdir(parents=True)
    (tmp_path / "one" / ".hydra" / "config.yaml").write_text("seed: 0\n")
    other = tmp_path / "full.onnx"
    export_onnx(DANN(LiftGeometry.preset("lift7_full", image_size=N), {"depth": 2, "base_width": 4}).eval(), other)
    cases = [
        (["captures", "--model", str(ckpt), "--captures", str(tmp_path / "none"), "--output", str(out)],
         "--captures " + str(tmp_path / "none") + " is not a folder"),
        (["captures", "--model", str(ckpt), "--captures", str(tmp_path), "--output", str(tmp_path / "file")],
         "is a file; the report needs a folder"),
        (["captures", "--model", str(ckpt), "--captures", str(tmp_path), "--output", str(out), "--every", "0"],
         "--every must be a positive integer"),
        (["generalisation", "--model", str(ckpt), "--output", str(tmp_path / "file")], "is a file; the report needs"),
        (["error-runtime", "--checkpoint", str(ckpt), "--data", str(data), "--onnx", str(other), "--output", str(out)],
         f"--onnx {other} is for camera lift7_full"),
        (["error-runtime", "--checkpoint", str(ckpt), "--data", str(tmp_path), "--output", str(out)],
         f"--data {tmp_path} is a folder"),
        (["ablation", str(tmp_path / "file"), "--output", str(out)], "is a file"),
        (["ablation", str(tmp_path / "one"), "--output", str(out)], "is the folder of one run, not of a sweep"),
    ]
    if (LIF / "DOF_Ver" / "Calib_Res.mat").is_file():
        cases.append((["captures", "--model", str(other), "--captures", str(LIF / "DOF_Ver"), "--output", str(out),
                       "--rows", "300:301"], "the model was made for camera lift7_full (no calibration: a preset"))
    for argv, msg in cases:
        with pytest.raises(SystemExit) as e:
            lift(["report", *argv])
        err = capsys.readouterr().err
        assert e.value.code == 2 and msg in err and "Traceback" not in err, (argv, err)
        assert not out.exists(), argv
    for kwargs, msg in (({"checkpoint": tiny_run[0]}, "is a folder; give the checkpoint file in it"),
                        ({"checkpoint": ckpt, "frames": 0}, "frames must be a positive integer"),
                        ({"checkpoint": ckpt, "atol": -1.0}, "atol must be a finite number > 0")):
        with pytest.raises(ValueError, match=msg):
            export_checkpoint(output=out / "m.onnx", **kwargs)
        assert not out.exists()


def test_docstrings_say_what_the_api_does():
    import lift_dl
    from lift_dl.models import DANN
    assert "light field tomography" in lift_dl.__doc__
    assert "model(c * y) == c * model(y)" in DANN.forward.__doc__
    assert "sparse matrix" in LiftOperator.__init__.__doc__
