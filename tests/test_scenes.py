"""``lift run``: scene configs compose, each scene runs on a crop of a shared capture, stages
that are off are never entered, ``--dry-run`` runs nothing, and bad input gets one clear line."""
from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from lift_dl.scenes import cli, run as scene_run, stages

DATA = Path(os.environ.get("LIFT_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "lift-data"))
DOF = DATA / "LIF" / "DOF_Ver"
DESENSE = DATA / "LIF" / "DeSense_Ver"
LETTER_N = DATA / "NLOS" / "raw_data_LetterN.mat"
needs_data = pytest.mark.skipif(not (DOF / "Calib_Res.mat").is_file(),
                                reason=f"shared captures not at {DATA} (set LIFT_DATA)")
FAST = ["progress=false", "refocus.shear=0", "reconstruct.iterations=5"]
DOF_HELICAL = [f"input={DOF / 'HelicalFiber' / 'HelicalFiber.mat'}", f"calibration={DOF / 'Calib_Res.mat'}"]


def _off(name):
    def boom(ctx):
        raise AssertionError(f"stage {name} is off but ran")
    return boom


def _lift_run(args, capsys) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_every_scene_composes_with_its_stages():
    expect = {"planar": "load distortion refocus sinogram reconstruct deconvolve pictures",
              "transient": "load distortion refocus sinogram reconstruct deconvolve depth pictures",
              "volume": "load distortion depth pictures", "transient_volume": "load distortion depth pictures",
              "nlos": "load wall phasor pictures", "auto": ""}
    assert scene_run.scene_names() == sorted(expect)
    for scene, names in expect.items():
        cfg = scene_run.compose([f"scene={scene}", "input=x.mat", "output=d"])
        assert cfg["scene_name"] == scene and " ".join(cfg["stages"]) == names
        assert scene_run.declared_stages(scene) == names.split()
    cfg = scene_run.compose(["scene=transient", "input=x.mat", "output=d", "+stages.deconvolve=true",
                             "+stages.depth=true", "stages.pictures=false"])
    assert (cfg["stages"]["deconvolve"], cfg["stages"]["depth"], cfg["stages"]["pictures"]) == (True, True, False)
    assert not scene_run.compose(["scene=transient", "input=x.mat", "output=d"])["stages"]["depth"]
    assert scene_run.compose(["scene=volume", "input=x.mat", "output=d"])["depth"]["denoise"] == "gaussian"


def test_stage_flow_is_checked():
    cfg = scene_run.compose(["scene=transient", "input=x.mat", "output=d", "stages.sinogram=false"])
    with pytest.raises(ValueError, match="stage reconstruct needs sinograms, layout, which sinogram makes"):
        scene_run._check_flow(cfg)
    cfg = scene_run.compose(["scene=nlos", "input=x.mat", "output=d", "stages.wall=false"])
    with pytest.raises(ValueError, match=r"stage phasor needs wall.*\+stages.wall=true"):
        scene_run._check_flow(cfg)


@needs_data
def test_transient_runs_its_stages_only(tmp_path, capsys, monkeypatch):
    """DOF HelicalFiber, 6 time rows: cube.h5 (6, 180, 180), deconvolved cube, montage; depth is
    never entered (mocked to raise) and no focal plane is built."""
    import lift_dl.lightfield.refocus as refocus
    monkeypatch.setattr(stages, "depth", _off("depth"))
    monkeypatch.setattr(refocus, "capture_planes", _off("capture_planes"))
    out = tmp_path / "t"
    rc, text, err = _lift_run(["scene=transient", *DOF_HELICAL, "method=fista", "rows=400:406",
                               "+stages.deconvolve=true", f"output={out}", *FAST], capsys)
    assert rc == 0, err
    record = json.loads((out / "run.json").read_text())
    assert record["scene"] == "transient"
    ran = {s["name"]: s["ran"] for s in record["stages"]}
    assert ran == {"load": True, "distortion": True, "refocus": True, "sinogram": True, "reconstruct": True,
                   "deconvolve": True, "depth": False, "pictures": True}
    for s in record["stages"]:
        assert set(s) >= {"name", "ran", "seconds", "peak_mb"} and (s["peak_mb"] > 0) == s["ran"]
    assert [i["path"] for i in record["inputs"]] == [str(DOF / "HelicalFiber" / "HelicalFiber.mat"),
                                                     str(DOF / "Calib_Res.mat")]
    assert len(record["inputs"][0]["sha256"]) == 64 and record["config"]["rows"] == "400:406"
    assert record["outputs"] == ["cube.h5", "cube_deconvolved.h5", "montage.png"]
    with h5py.File(out / "cube.h5") as fh, h5py.File(out / "cube_deconvolved.h5") as fd:
        cube, rl = fh["cube"][()], fd["cube"][()]
    assert cube.shape == rl.shape == (6, 180, 180) and np.isfinite(cube).all() and cube.max() > 0
    assert rl.min() >= 0 and not np.allclose(rl, cube)
    assert "scene transient" in text


@needs_data
def test_planar_builds_no_focal_stack(tmp_path, capsys, monkeypatch):
    import lift_dl.lightfield.refocus as refocus
    monkeypatch.setattr(refocus, "capture_planes", _off("capture_planes"))
    monkeypatch.setattr(stages, "deconvolve", _off("deconvolve"))
    out = tmp_path / "p"
    rc, _, err = _lift_run(["scene=planar", *DOF_HELICAL, "rows=450", "method=fbp", "stages.pictures=false",
                            f"output={out}", *FAST], capsys)
    assert rc == 0, err
    record = json.loads((out / "run.json").read_text())
    assert [s["name"] for s in record["stages"] if s["ran"]] == ["load", "distortion", "refocus", "sinogram",
                                                                 "reconstruct"]
    assert record["outputs"] == ["cube.h5"]


@needs_data
def test_volume_spot_pattern_depth(tmp_path, capsys):
    """SpotPattern (one static line): depth.h5 with a depth map and an all-in-focus image."""
    out = tmp_path / "v"
    rc, _, err = _lift_run(["scene=volume", f"input={DESENSE / 'SpotPattern' / 'SpotPattern.mat'}",
                            f"calibration={DESENSE / 'Calib_Res.mat'}", "depth.planes=3", "depth.iterations=10",
                            f"output={out}", *FAST], capsys)
    assert rc == 0, err
    record = json.loads((out / "run.json").read_text())
    assert [(s["name"], s["ran"]) for s in record["stages"]] == [("load", True), ("distortion", False),
                                                                 ("depth", True), ("pictures", True)]
    with h5py.File(out / "depth.h5") as fh:
        assert fh["depth"].shape == fh["all_in_focus"].shape == (1, 182, 182)
        assert fh["stack"].shape == (1, 3, 182, 182)
        assert np.isfinite(fh["depth"][()]).any()
    assert (out / "depth.png").stat().st_size > 0


@needs_data
def test_transient_volume_desense_helical(tmp_path, capsys):
    out = tmp_path / "tv"
    rc, _, err = _lift_run(["scene=transient_volume", f"input={DESENSE / 'HelicalFiber' / 'HelicalFiber.mat'}",
                            f"calibration={DESENSE / 'Calib_Res.mat'}", "rows=300:302", "depth.planes=3",
                            "depth.iterations=5", "stages.pictures=false", f"output={out}", *FAST], capsys)
    assert rc == 0, err
    with h5py.File(out / "depth.h5") as fh:
        assert fh["depth"].shape == (2, 182, 182) and "stack" not in fh
    assert json.loads((out / "run.json").read_text())["scene"] == "transient_volume"


@needs_data
def test_nlos_letter_n_small_hidden_grid(tmp_path, capsys):
    out = tmp_path / "n"
    rc, _, err = _lift_run(["scene=auto", f"input={LETTER_N}", "rows=250:266", "wall.iterations=3",
                            "phasor.method=backprojection", "phasor.shape=[4,8,8]", "stages.pictures=false",
                            f"output={out}", "progress=false"], capsys)
    assert rc == 0, err
    assert "NLOS wall data" in err                       # auto says why
    record = json.loads((out / "run.json").read_text())
    assert record["scene"] == "nlos" and "grid_pos" in record["why"]
    with h5py.File(out / "hidden.h5") as fh:
        vol = fh["volume"][()]
    assert vol.shape == (4, 8, 8) and np.isfinite(vol).all() and vol.max() > 0


@needs_data
def test_dry_run_prints_the_plan_and_runs_nothing(tmp_path, capsys, monkeypatch):
    for name in stages.STAGES:
        monkeypatch.setattr(stages, name, _off(name))
    out = tmp_path / "dry"
    rc, text, err = _lift_run(["scene=auto", f"input={DATA / 'NLOS' / 'raw_data_LetterV.mat'}", f"output={out}",
                               "--dry-run"], capsys)
    assert rc == 0, err
    assert "scene nlos (auto: its Calib_Res holds grid_pos" in text
    assert "wall (125, 125, 1016)" in text and "hidden (100, 100, 100)" in text and "estimated:" in text
    assert not out.exists()
    rc, text, _ = _lift_run(["scene=transient", *DOF_HELICAL, "rows=0:16", f"output={out}", "--dry-run"], capsys)
    assert rc == 0 and "cube (16, 180, 180)" in text and not out.exists()
    depth_line = [ln for ln in text.splitlines() if ln.startswith("depth")][0]
    assert depth_line.split()[1] == "no"


@needs_data
@pytest.mark.parametrize("args, message", [
    (["scene=foo"], "unknown scene 'foo'; known: auto, nlos, planar, transient, transient_volume, volume"),
    (["scene=planar", "+stages.depth=true", "INPUT_DOF"],
     "scene planar cannot run stage(s) depth (one view set: no focal stack); its stages: load, distortion"),
    (["scene=transient", "+stages.phasor=true", "INPUT_DOF"], "scene transient cannot run stage(s) phasor"),
    (["scene=volume", f"input={LETTER_N}"], "is an NLOS capture"),
    (["scene=nlos", "INPUT_DOF"], "is no NLOS capture"),
    (["scene=volume", "INPUT_DOF"], "scene volume is static (one sensor line) but"),
    (["scene=transient", f"input={DESENSE / 'SpotPattern' / 'SpotPattern.mat'}",
      f"calibration={DESENSE / 'Calib_Res.mat'}"], "needs time rows"),
    (["scene=transient", f"input={DOF / 'HelicalFiber' / 'HelicalFiber.mat'}"], "carries no Calib_Res"),
    (["scene=transient", f"input={DOF / 'Calib_Res.mat'}"], "holds no streak image image_t"),
    (["scene=transient", "input=/nonexistent/x.mat"], "does not exist"),
    (["scene=transient", "INPUT_DOF", "rows=2000:3000"], "rows 2000:3000 reaches past the 1016 rows"),
    (["scene=transient", "INPUT_DOF", "--fast"], "unknown option(s) --fast"),
    (["scene=nlos", f"input={LETTER_N}", f"calibration={DOF / 'Calib_Res.mat'}"], "drop calibration="),
    (["scene=nlos", f"input={LETTER_N}", "method=onnx"], "method=fista or fbp, not onnx"),
    (["scene=transient", "INPUT_DOF", "nosuchkey=1"], "Could not override 'nosuchkey'"),
    (["scene=transient", "INPUT_DOF", "method=foo"], "unknown method 'foo'; known: fbp, fista, onnx, torch"),
    (["scene=transient", "INPUT_DOF", "method=onnx"], "method=onnx needs model_path=FILE"),
    (["scene=transient", "INPUT_DOF", "method=torch", "model_path=/nonexistent.pt"], "/nonexistent.pt does not exist"),
    (["scene=transient", "INPUT_DOF", "stages.sinogram=false"], "stage reconstruct needs sinograms"),
    (["scene=transient", "INPUT_DOF", "reconstruct.reg=foo"], "reconstruct.reg must be l1, tv or none, got 'foo'"),
    (["scene=transient", "INPUT_DOF", "reconstruct.iterations=-5"], "reconstruct.iterations must be null"),
    (["scene=transient", "INPUT_DOF", "reconstruct.weight=-1"], "reconstruct.weight must be a finite number >= 0"),
    (["scene=transient", "INPUT_DOF", "reconstruct.chunk=0"], "reconstruct.chunk must be an integer >= 1, got 0"),
    (["scene=transient", "INPUT_DOF", "threads=0"], "threads must be an integer >= 1, got 0"),
    (["scene=transient", "INPUT_DOF", "refocus.shear=abc"], "refocus.shear must be null (the best shear) or a"),
    (["scene=transient", "INPUT_DOF", "+stages.deconvolve=maybe"], "stages.deconvolve must be true or false"),
    (["scene=transient", "INPUT_DOF", "+stages.depth=true", "depth.planes=1"], "depth.planes must be an integer"),
    (["scene=transient", "INPUT_DOF", "depth.measure=foo"], "depth: unknown measure 'foo'; known: sml"),
    (["scene=transient", "INPUT_DOF", "deconvolve.iterations=0"], "deconvolve.iterations must be an integer >= 1"),
    (["scene=nlos", f"input={LETTER_N}", "phasor.shape=[0,10,10]"], "phasor.shape must be [Z, Y, X], three"),
    (["scene=nlos", f"input={LETTER_N}", "phasor.method=foo"], "phasor.method must be rsd or backprojection"),
])
def test_bad_input_one_clear_line(tmp_path, capsys, args, message):
    argv = [a for x in args for a in (DOF_HELICAL if x == "INPUT_DOF" else [x])]
    if not any(a.startswith("input=") for a in argv):
        argv.append("input=x.mat")
    rc, _, err = _lift_run([*argv, f"output={tmp_path / 'o'}", "--dry-run"], capsys)
    assert rc == 2 and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "o").exists()


@needs_data    # the scene's input is a shared capture
def test_an_output_that_is_a_file_is_refused_before_any_stage(tmp_path, capsys):
    (tmp_path / "o").write_text("kept")
    rc, _, err = _lift_run([*DOF_HELICAL, "scene=transient", f"output={tmp_path / 'o'}", "--dry-run"], capsys)
    assert rc == 2 and "output " + str(tmp_path / "o") + " is a file; lift run writes into a folder" in err
    assert (tmp_path / "o").read_text() == "kept"


def test_missing_output_is_named(capsys):
    rc, _, err = _lift_run(["scene=planar", "input=x.mat"], capsys)
    assert rc == 2 and "lift run needs output=..." in err


@needs_data
def test_a_failing_stage_is_recorded(tmp_path, capsys, monkeypatch):
    def fails(ctx):
        raise ValueError("no room left on the disk")
    monkeypatch.setattr(stages, "pictures", fails)
    out = tmp_path / "f"
    (out).mkdir()
    (out / "old.h5").write_bytes(b"")
    os.utime(out / "old.h5", (0, 0))                    # an earlier run's file is not this run's output
    rc, _, err = _lift_run(["scene=planar", *DOF_HELICAL, "rows=450", "method=fbp", f"output={out}", *FAST], capsys)
    assert rc == 2 and "no room left on the disk" in err
    record = json.loads((out / "run.json").read_text())
    last = record["stages"][-1]
    assert last["name"] == "pictures" and not last["ran"] and "no room left" in last["error"]
    assert record["outputs"] == ["cube.h5"]


def test_planar_on_synthetic_frames_matches_the_truth(tmp_path, capsys):
    """Sinograms A x of a phantom in a .npy with the camera in a .yaml: the capture stages are off,
    the cube is close to the phantom, and contradicting stages or scenes are refused."""
    import torch
    from lift_dl.geometry import LiftGeometry
    from lift_dl.operator import LiftOperator
    from lift_dl.phantoms import rasterize_ellipses, shepp_logan_ellipses
    g = LiftGeometry.preset("uniform", image_size=32, n_views=32, angle_range=(0, 180))
    phantom = rasterize_ellipses(shepp_logan_ellipses(32), 32)
    x = torch.from_numpy(np.stack([phantom, np.roll(phantom, 2, axis=1)])).double()
    np.save(tmp_path / "frames.npy", LiftOperator(g).A(x).numpy().astype(np.float32))
    (tmp_path / "cam.yaml").write_text(g.to_yaml())
    args = [f"input={tmp_path / 'frames.npy'}", f"geometry={tmp_path / 'cam.yaml'}", "progress=false",
            "reconstruct.iterations=100", "reconstruct.support=none", "reconstruct.reg=tv", "stages.pictures=false"]
    rc, _, err = _lift_run(["scene=auto", *args, f"output={tmp_path / 'o'}"], capsys)
    assert rc == 0, err
    record = json.loads((tmp_path / "o" / "run.json").read_text())
    assert record["scene"] == "planar" and "frames file (2, 32" in record["why"]
    assert [s["name"] for s in record["stages"] if s["ran"]] == ["load", "reconstruct"]
    with h5py.File(tmp_path / "o" / "cube.h5") as fh:
        cube = fh["cube"][()]
    err_rel = np.linalg.norm(cube - x.numpy()) / np.linalg.norm(x.numpy())
    assert cube.shape == (2, 32, 32) and err_rel < 0.25, err_rel
    for extra, message in (("scene=volume", "scene volume needs a capture .mat"),
                           ("+stages.deconvolve=true", "stage(s) deconvolve need a calibrated capture")):
        rc, _, err = _lift_run([extra, *args, f"output={tmp_path / 'x'}", "--dry-run"], capsys)
        assert rc == 2 and message in err, err
    rc, _, err = _lift_run(["scene=planar", f"input={tmp_path / 'frames.npy'}", f"output={tmp_path / 'x'}"], capsys)
    assert rc == 2 and "give geometry=camera.yaml" in err
