"""The wall-cube DANN for NLOS: the frame renderer against the transient renderer, the
``nlos_wall`` data source, a tiny training through the Hydra config and its export, and
``lift nlos reconstruct|sweep --wall dann`` end to end with the camera check."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from lift_dl.cli import main as lift_main
from lift_dl.data import SyntheticPairs, make_source
from lift_dl.geometry import LiftGeometry
from lift_dl.nlos import WallSetup, make_scene, nlos_geometry, render_transient, wall_to_frames
from lift_dl.nlos.render import path_range, render_frames

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
# grid 16, 7 views: the smallest NLOS camera the fast U-net (downscale 4, depth 2) takes
TINY = ["experiment=nlos_wall", "camera.image_size=16", "camera.n_views=7", "model.unet.base_width=4",
        "data.n_train=32", "data.n_val=4", "data.n_test=4", "data.batch_size=8", "trainer.max_epochs=1",
        "trainer.checkpoint_every_n_steps=0", "trainer.progress=false", "trainer.tensorboard=false",
        "eval.baselines=false", "device=cpu", "source.samples=6"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("jitter", [60e-12, 0.0])
def test_frames_equal_the_transient_renderer_at_their_bins(jitter):
    scenes = [make_scene("letter_T", 0.35, samples=10, offset=(0.05, -0.1)), make_scene("point", 0.3, offset=(0.1, 0))]
    dts = [8e-12, 11e-12]
    wall = WallSetup(wall_size=0.8, grid=12, n_bins=400)
    bins = torch.tensor([310, 200])
    expect = [render_transient(sc, WallSetup(wall_size=0.8, grid=12, n_bins=400, dt=dt), jitter)[..., b]
              for sc, dt, b in zip(scenes, dts, bins.tolist())]
    pts = torch.from_numpy(np.concatenate([sc.points for sc in scenes]))
    nrm = torch.from_numpy(np.concatenate([sc.normals for sc in scenes]))
    alb = torch.from_numpy(np.concatenate([sc.albedo for sc in scenes]))
    sample = torch.tensor([0] * len(scenes[0].albedo) + [1] * len(scenes[1].albedo))
    got = render_frames(pts, nrm, alb, sample, wall, bins, torch.tensor(dts, dtype=torch.float64), jitter)
    for k in range(2):
        assert float(expect[k].max()) > 0                                    # the bin holds light
        torch.testing.assert_close(got[k], expect[k], rtol=1e-10, atol=1e-12 * float(expect[k].max()))
    lo, hi = path_range(pts[-1:], wall)                                      # the point: nearest wall point right below
    r1 = float(np.linalg.norm(scenes[1].points[0] - np.array(wall.laser3)))
    assert float(lo) >= r1 + 0.3 - 1e-12 and float(hi) == pytest.approx(r1 + np.linalg.norm([0.4 + 0.1 - 1 / 30, 0.4 - 1 / 30, 0.3]))


def test_source_frames_are_seeded_wall_images():
    src = make_source("nlos_wall", 16, samples=6, wall_size=0.8)
    a, la = src.sample_each([np.random.default_rng(s) for s in (3, 4, 5, 6)])
    b, lb = src.sample_each([np.random.default_rng(s) for s in (3, 4, 5, 6)])
    c, _ = src.sample_each([np.random.default_rng(s) for s in (7, 8, 9, 10)])
    assert a.shape == (4, 16, 16) and a.dtype == np.float32 and la.dtype == np.int64
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(la, lb)
    assert not np.array_equal(a, c)
    peak = a.reshape(4, -1).max(1)                     # peak 1; a bin between a tilted object's arrivals
    assert a.min() >= 0 and set(peak.tolist()) <= {0.0, 1.0} and peak.sum() >= 3      # may be dark
    # one point hand-placed off centre: the frame is the renderer's cube at one of its bins, in
    # LIFT's frame convention (frame[r, c] = wall[c, N-1-r])
    params = src.draw(1, np.random.default_rng(0))
    params["albedo"][:] = 0
    params["albedo"][0, 0], params["points"][0, 0], params["normals"][0, 0] = 1.0, (0.2, -0.1, 0.4), (0, 0, -1)
    frame, _ = src.render(params)
    sc = make_scene("point", 0.4, offset=(0.2, -0.1))
    cube = render_transient(sc, WallSetup(wall_size=0.8, grid=16, dt=float(params["dt"][0]), n_bins=600))
    frames = wall_to_frames(cube).numpy()
    frames = frames / np.maximum(frames.reshape(len(frames), -1).max(1), 1e-30)[:, None, None]
    assert np.abs(frames - frame[0]).reshape(len(frames), -1).max(1).min() < 1e-4
    with pytest.raises(ValueError, match="unknown nlos_wall famil"):
        make_source("nlos_wall", 16, weights={"ring": 1.0})
    with pytest.raises(ValueError, match="tilt"):
        make_source("nlos_wall", 16, tilt=85.0)


def test_nlos_camera_preset_is_the_simulations_camera():
    for n in (7, 14, 21):
        g = LiftGeometry.from_dict({"preset": "nlos", "image_size": 32, "n_views": n})
        assert g.fingerprint() == nlos_geometry(n, 32).fingerprint() and g.n_views == n
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose("train", overrides=["experiment=nlos_wall"])
    assert cfg.source.name == "nlos_wall" and cfg.threads == 1
    g = LiftGeometry.from_dict(dict(cfg.camera))
    assert g.fingerprint() == nlos_geometry(14, 64).fingerprint()
    with pytest.raises(ValueError, match="multiple of 7"):
        LiftGeometry.from_dict({"preset": "nlos", "image_size": 32, "n_views": 10})
    ds = SyntheticPairs(nlos_geometry(7, 16), {"name": "nlos_wall", "samples": 4}, {"photons": [0.2, 300]},
                        length=4, seed=1)
    y, x = ds.batch([0, 1])
    assert y.shape == (2, 7, nlos_geometry(7, 16).n_bins) and x.shape == (2, 16, 16)
    torch.testing.assert_close(ds.batch([1])[0][0], y[1])                  # item i depends on i alone


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A few steps of experiment=nlos_wall at grid 16, exported to ONNX."""
    from lift_dl.export import export_checkpoint
    from lift_dl.train import run
    run_dir = tmp_path_factory.mktemp("nlos_run")
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose("train", overrides=[*TINY, f"run_dir={run_dir}"])
    metrics = run(cfg)
    ckpt = run_dir / "checkpoints" / "best.ckpt"
    onnx = run_dir / "wall.onnx"
    export_checkpoint(ckpt, onnx, data=run_dir / "data" / "test.h5", frames=4)
    return run_dir, metrics, ckpt, onnx


@pytest.fixture(scope="module")
def sims(tmp_path_factory):
    out = tmp_path_factory.mktemp("nlos_sims")
    for views in (7, 14):
        assert lift_main(["nlos", "simulate", "--scene", "patch", "--depth", "0.3", "--wall-size", "0.6",
                          "--grid", "16", "--views", str(views), "--photons", "500", "--dt", "20",
                          "--scene-size", "0.2", "--output", str(out / f"sim{views}.h5")]) == 0
    return out


def test_tiny_training_exports_and_reconstructs_the_wall(trained, sims, tmp_path, capsys):
    run_dir, metrics, ckpt, onnx = trained
    assert json.loads((run_dir / "metrics.json").read_text())["dann"]["psnr"] == metrics["dann"]["psnr"]
    capsys.readouterr()
    walls = {}
    for model in (onnx, ckpt):
        out = tmp_path / f"hidden_{model.suffix[1:]}.h5"
        assert lift_main(["nlos", "reconstruct", "--input", str(sims / "sim7.h5"), "--wall", "dann", "--model",
                          str(model), "--output", str(out), "--montage", str(tmp_path / "m.png")]) == 0
        res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert res["shape"] == [16, 16, 16] and res["wall_seconds"] > 0 and out.is_file()
        from lift_dl.nlos.simulate import read_simulation, reconstruct_simulation
        _, walls[model.suffix], _ = reconstruct_simulation(read_simulation(sims / "sim7.h5"), "dann", model=model)
    ref = walls[".ckpt"]
    assert ref.shape[:2] == (16, 16) and np.isfinite(ref).all() and ref.max() > 0
    np.testing.assert_allclose(walls[".onnx"], ref, atol=1e-4 * float(np.abs(ref).max()))   # ONNX == torch


def test_dann_wall_refuses_another_camera_and_bad_flags(trained, sims, tmp_path, capsys):
    _, _, ckpt, onnx = trained
    out = str(tmp_path / "h.h5")
    capsys.readouterr()
    assert lift_main(["nlos", "reconstruct", "--input", str(sims / "sim14.h5"), "--wall", "dann", "--model",
                      str(onnx), "--output", out]) == 2
    err = capsys.readouterr().err
    assert nlos_geometry(7, 16).fingerprint() in err and nlos_geometry(14, 16).fingerprint() in err
    for extra, match in ((["--wall", "dann"], "needs --model"), (["--wall", "fista", "--model", str(onnx)], "goes with"),
                         (["--wall", "dann", "--model", str(tmp_path / "m.txt")], "must be an exported")):
        assert lift_main(["nlos", "reconstruct", "--input", str(sims / "sim7.h5"), *extra, "--output", out]) == 2
        assert match in capsys.readouterr().err
    assert not Path(out).exists()


def test_sweep_compares_fista_and_dann_walls(trained, tmp_path):
    from lift_dl.nlos.sweep import COLUMNS, sweep, write_sweep
    _, _, ckpt, onnx = trained
    rows, mips = sweep("patch", [7], [500.0], depth=0.3, wall_size=0.6, grid=16, dt=20e-12, iterations=10,
                       walls=("fista", "dann"), models=[onnx], progress=False)
    assert [(r["acquisition"], r["wall"]) for r in rows] == [("PS", "-"), ("LIFT", "fista"), ("LIFT", "dann")]
    assert all(set(COLUMNS) == set(r) and np.isfinite(r["wall_psnr"]) for r in rows)
    assert all(r["wall_seconds"] > 0 for r in rows[1:])
    files = write_sweep(tmp_path / "out", rows, mips, "test")
    assert "| LIFT | dann | 7 |" in Path(files["md"]).read_text()
    with pytest.raises(ValueError, match="no --model was made for the 14-view camera"):
        sweep("patch", [7, 14], [500.0], grid=16, walls=("fista", "dann"), models=[ckpt], progress=False)
    with pytest.raises(ValueError, match="unknown wall method"):
        sweep("patch", [7], [500.0], grid=16, walls=("fbp",), progress=False)
