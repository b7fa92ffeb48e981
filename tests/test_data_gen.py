"""data_gen entry point, split generation, monitor-capture import, `lift bench data`."""
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from lift_dl.data import LiftDataset, generate_splits, import_capture, make_source, read_capture, read_info
from lift_dl.data.bench import main as bench_main
from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator

ROOT = Path(__file__).resolve().parents[1]
CAMERA = {"preset": "lift7_limited", "image_size": 32}


def run_entry(*overrides, cwd):
    return subprocess.run([sys.executable, str(ROOT / "data_gen" / "generate.py"), *overrides],
                          cwd=cwd, capture_output=True, text=True, timeout=300)


def arrays(path):
    with h5py.File(path) as f:
        return {k: f[k][()] for k in f}


def cfg(tmp_path, **kw):
    base = {"source": {"name": "mnist_style"}, "camera": dict(CAMERA), "noise": {"photons": 100},
            "n_train": 20, "n_val": 6, "n_test": 6, "seed": 0, "output": str(tmp_path / "out"),
            "batch_size": 8, "workers": 0, "progress": False}
    return {**base, **kw}


def test_entry_point_writes_three_byte_identical_splits(tmp_path):
    args = ["source=mnist_style", "camera=lift7_limited", "camera.image_size=64", "noise.photons=100",
            "n_train=64", "n_val=16", "n_test=16", "seed=0"]
    runs = []
    for name in ("a", "b"):
        r = run_entry(*args, f"output={tmp_path / name}", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert "train" in r.stderr and "samples" in r.stderr          # the progress bar
        runs.append({s: arrays(tmp_path / name / f"{s}.h5") for s in ("train", "val", "test")})
    g = LiftGeometry.preset("lift7_limited", image_size=64)
    for s, n in (("train", 64), ("val", 16), ("test", 16)):
        a, b = runs[0][s], runs[1][s]
        assert a["images"].shape == (n, 64, 64) and a["images"].dtype == np.float32
        assert a["measurements"].shape == (n, g.n_views, g.n_bins) and a["labels"].dtype == np.int64
        assert 0 <= a["images"].min() and a["images"].max() <= 1
        for k in a:
            assert a[k].tobytes() == b[k].tobytes()
        info = read_info(tmp_path / "a" / f"{s}.h5")
        assert info["split"] == s and info["fingerprint"] == g.fingerprint()
        assert info["noise"]["photons"] == 100 and info["source"]["name"] == "mnist_style"
        assert len(LiftDataset(tmp_path / "a" / f"{s}.h5", geometry=g)) == n
    assert not np.array_equal(runs[0]["train"]["images"][:16], runs[0]["val"]["images"])
    assert not (tmp_path / ".hydra").exists() and not (tmp_path / "outputs").exists()


def compose(*overrides):
    from hydra import compose as hydra_compose, initialize_config_dir
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return hydra_compose(config_name="data_gen", overrides=list(overrides))


def test_config_tree_noiseless_and_bad_names(tmp_path):
    c = compose("source=fashion_style", "camera.image_size=32", "noise.photons=null", "n_train=4",
                "n_val=2", "n_test=2", f"output={tmp_path / 'o'}", "workers=0", "progress=false")
    generate_splits(c)
    d = arrays(tmp_path / "o" / "train.h5")
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    assert np.allclose(d["measurements"], LiftOperator(g).A(torch.from_numpy(d["images"])).numpy(), atol=1e-6)
    for group in ("source", "camera", "noise"):
        with pytest.raises(Exception, match=f"{group}/nope"):
            compose(f"{group}=nope")
    for name in ("mnist_style", "fashion_style", "mix", "mnist", "fashion_mnist", "shepp_logan", "cameraman",
                 "captured"):
        assert compose(f"source={name}").source.name == name
    assert compose("noise=photon_range").noise.photons == [10, 1000]
    # A bad value on the command line: a clear message, a non-zero exit, nothing written.
    r = run_entry("source.name=nope", "camera.image_size=32", f"output={tmp_path / 'bad'}", cwd=tmp_path)
    assert r.returncode == 1 and "data_gen: error: unknown image source 'nope'" in r.stderr, r.stderr[-500:]
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "bad").exists()


def test_generate_splits_same_arrays_with_or_without_workers(tmp_path):
    one = generate_splits(cfg(tmp_path / "w0", source={"name": "mix"}, sensor_lines=True))
    two = generate_splits(cfg(tmp_path / "w2", source={"name": "mix"}, sensor_lines=True, workers=2))
    for s in ("train", "val", "test"):
        a, b = arrays(one[s]), arrays(two[s])
        assert set(a) == {"images", "measurements", "labels", "sensor_lines"}
        for k in a:
            assert np.array_equal(a[k], b[k]), (s, k)
    g = LiftGeometry.from_dict(CAMERA)
    a = arrays(one["train"])
    assert np.allclose(g.sensor_to_sinogram(a["sensor_lines"]), a["measurements"], atol=1e-5)
    assert a["labels"].max() >= 10                                   # mix: garments offset by 10


@pytest.mark.parametrize("change,msg", [
    ({"n_val": 0}, "n_val must be an integer >= 1"),
    ({"seed": -1}, "seed must be"),
    ({"splits": ["train", "dev"]}, "splits must be"),
    ({"camera": {"preset": "lift9"}}, "unknown geometry preset"),
    ({"noise": {"photons": -1}}, "photons must be"),
    ({"source": {"name": "mnist_style", "slant": -1}}, "slant"),
    ({"source": {"name": "mnist", "root": "/nonexistent"}}, "expected /nonexistent/MNIST/raw"),
    ({"typo": 1}, r"unknown data_gen option\(s\) \['typo'\]"),
])
def test_generate_splits_checks_everything_before_writing(tmp_path, change, msg):
    with pytest.raises((ValueError, FileNotFoundError), match=msg):
        generate_splits(cfg(tmp_path, **change))
    assert not (tmp_path / "out").exists()


def test_real_mnist_splits_from_fake_idx_files(tmp_path):
    from test_data_sources import fake_idx
    fake_idx(tmp_path / "raw", n_train=36, n_test=10)
    paths = generate_splits(cfg(tmp_path, source={"name": "mnist", "root": str(tmp_path / "raw"),
                                                  "val_fraction": 1 / 6}, n_train=30, n_val=6, n_test=10))
    sizes = {s: read_info(p)["n_samples"] for s, p in paths.items()}
    assert sizes == {"train": 30, "val": 6, "test": 10}
    assert read_info(paths["test"])["source"]["split"] == "test"


# ------------------------------------------------------------- captures
def fake_capture(tmp_path, n=12, gain=3.7, noise=0.0, as_sinograms=False):
    """A lab's capture: PNGs shown on the monitor (28 x 28, resized to N), the sensor
    lines the camera recorded (in arbitrary counts), and the camera's geometry."""
    from skimage.io import imsave
    from skimage.transform import resize
    g = LiftGeometry.from_dict(CAMERA)
    shown, labels = make_source("mnist_style", 28, display_scale=1, display_shift=0).sample(
        n, np.random.default_rng(0))
    folder = tmp_path / "shown"
    folder.mkdir()
    u8 = np.round(shown * 255).astype(np.uint8)
    for i, im in enumerate(u8):
        imsave(folder / f"img_{i}.png", im, check_contrast=False)  # img_10 sorts after img_9
    scene = resize(u8 / 255.0, (n, 32, 32), order=1, anti_aliasing=False).astype(np.float32)
    sino = LiftOperator(g).A(torch.from_numpy(scene)).numpy()
    data = sino if as_sinograms else g.sinogram_to_sensor(sino)
    data = data / gain + noise * np.random.default_rng(1).standard_normal(data.shape)
    np.save(tmp_path / "lines.npy", data)
    np.save(tmp_path / "labels.npy", labels)
    (tmp_path / "camera.json").write_text(g.to_json())
    return g, scene, sino, labels


def test_import_capture_round_trip_and_gain_fit(tmp_path):
    g, scene, sino, labels = fake_capture(tmp_path)
    out = import_capture(tmp_path / "shown", tmp_path / "lines.npy", tmp_path / "camera.json",
                         tmp_path / "cap.h5", labels=tmp_path / "labels.npy")
    info = read_info(out)
    assert info["noise"]["gain"] == pytest.approx(3.7, rel=1e-4) and info["noise"]["fit_residual"] < 1e-4
    assert info["has_sensor_lines"] and info["source"]["name"] == "captured"
    ds = LiftDataset(out, geometry=g, with_labels=True)
    m, x, y = ds.batch(range(12))
    assert np.allclose(x.numpy(), scene, atol=1e-6)                   # order follows img_0 .. img_11
    assert np.allclose(m.numpy(), sino, rtol=1e-4, atol=1e-4) and np.array_equal(y.numpy(), labels)
    yaml_cam = tmp_path / "camera.yaml"
    yaml_cam.write_text("preset: lift7_limited\nimage_size: 32\n")     # a camera config works too
    cap = read_capture(tmp_path / "shown", tmp_path / "lines.npy", yaml_cam, gain=None)
    assert cap.gain == 1.0 and np.allclose(cap.measurements * 3.7, sino, rtol=1e-4, atol=1e-4)


def test_import_capture_sinogram_stack_and_h5(tmp_path):
    g, scene, sino, _ = fake_capture(tmp_path, as_sinograms=True, noise=1e-3)
    with h5py.File(tmp_path / "shown.h5", "w") as f:
        f["images"] = scene
    cap = read_capture(tmp_path / "shown.h5", tmp_path / "lines.npy", g)
    assert cap.sensor_lines is None and cap.residual < 0.05 and cap.gain == pytest.approx(3.7, rel=0.02)


def test_import_capture_errors(tmp_path):
    g, scene, sino, _ = fake_capture(tmp_path)
    lines = np.load(tmp_path / "lines.npy")
    cam = tmp_path / "camera.json"

    def fails(msg, images=tmp_path / "shown", meas=tmp_path / "lines.npy", **kw):
        with pytest.raises((ValueError, FileNotFoundError), match=msg):
            import_capture(images, meas, kw.pop("geometry", cam), tmp_path / "cap.h5", **kw)
        assert not (tmp_path / "cap.h5").exists()

    np.save(tmp_path / "short.npy", lines[:-1])
    fails(r"12 displayed images .* but 11 measurements", meas=tmp_path / "short.npy")
    np.save(tmp_path / "wide.npy", lines[:, :-3])
    fails(rf"expects sensor lines \(K, {g.sensor_length}\) or sinograms \(K, 7, {g.n_bins}\)",
          meas=tmp_path / "wide.npy")
    bad = lines.copy()
    bad[3, 5] = np.nan
    np.save(tmp_path / "nan.npy", bad)
    fails("NaN or Inf", meas=tmp_path / "nan.npy")
    np.save(tmp_path / "neg.npy", -lines)
    fails("do not match the displayed images", meas=tmp_path / "neg.npy")
    fails("not found", images=tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    fails("no image files", images=tmp_path / "empty")
    np.save(tmp_path / "rect.npy", np.zeros((12, 32, 30)))
    fails("square", images=tmp_path / "rect.npy")
    np.save(tmp_path / "hot.npy", np.full((12, 32, 32), 2.0))
    fails(r"\[0, 1\]", images=tmp_path / "hot.npy")
    np.save(tmp_path / "lab.npy", np.arange(5))
    fails("labels must be 12 integers", labels=tmp_path / "lab.npy")
    (tmp_path / "cam.txt").write_text("{}")
    fails(".json or .yaml", geometry=tmp_path / "cam.txt")


def test_data_gen_captured_source_splits_the_capture(tmp_path):
    fake_capture(tmp_path)
    src = {"name": "captured", "images": str(tmp_path / "shown"), "measurements": str(tmp_path / "lines.npy")}
    paths = generate_splits(cfg(tmp_path, source=src, n_train=8, n_val=2, n_test=2))
    ids = [arrays(paths[s])["images"].reshape(-1, 32 * 32).sum(1) for s in ("train", "val", "test")]
    assert sorted(np.concatenate(ids).round(3).tolist()) == sorted(
        read_capture(src["images"], src["measurements"], CAMERA).images.reshape(12, -1).sum(1).round(3).tolist())
    with pytest.raises(ValueError, match="the capture has 12 pairs; splits ask for 13"):
        generate_splits(cfg(tmp_path / "more", source=src, n_train=9, n_val=2, n_test=2))
    with pytest.raises(ValueError, match=r"needs \['measurements'\]"):
        generate_splits(cfg(tmp_path / "x", source={"name": "captured", "images": src["images"]}))
    source = make_source("captured", 32, images=src["images"], measurements=src["measurements"],
                         geometry=str(tmp_path / "camera.json"))
    img, lab = source.sample(5, np.random.default_rng(0))
    assert img.shape == (5, 32, 32) and (lab == -1).all()


def test_bench_data_structure_table_with_real_files(tmp_path, capsys):
    from test_data_sources import fake_idx
    fake_idx(tmp_path)
    assert bench_main(["--n", "16", "--image-size", "16", "--sources", "mnist_style", "--batch-size", "16",
                       "--workers", "0", "--structure", "--real-root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = {line.split("  ")[0].strip(): line.split()[-6:] for line in out.splitlines()
            if line.startswith(("mnist_style ", "mnist (real)"))}
    assert "fashion_mnist: no IDX files" in out
    # The fake MNIST digit is a flat 12 x 12 square of brightness 10 (label + 1) / 255.
    lab = np.arange(24) % 10
    assert float(rows["mnist (real)"][4]) == pytest.approx(np.mean(144 * 10 * (lab[:6] + 1) / 255 / 784), rel=0.3)
    assert float(rows["mnist_style"][4]) > 0.05


def test_bench_data_prints_rates_and_file_size(capsys):
    assert bench_main(["--n", "48", "--image-size", "24", "--sources", "mnist_style,fashion_style",
                       "--batch-size", "16", "--workers", "0"]) == 0
    out = capsys.readouterr().out
    assert "end-to-end/s" in out and "2-core cpu/s" in out and "file MB" in out and "on-the-fly b16/s" in out
    rows = [line.split() for line in out.splitlines() if line.startswith(("mnist_style", "fashion_style"))]
    assert len(rows) == 2
    g = LiftGeometry.preset("lift7_limited", image_size=24)
    payload = 48 * (24 * 24 + g.n_views * g.n_bins) * 4 + 48 * 8
    assert float(rows[0][3]) * 1e6 == pytest.approx(payload, rel=0.25)
    assert all(float(v.replace(",", "")) > 0 for v in rows[0][1:]) and "target" in out
