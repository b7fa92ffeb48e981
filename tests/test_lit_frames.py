"""Signal-free frames: lift_dl.infer.lit decides, every backend skips them and writes exact zeros."""
from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from lift_dl.infer import cli as infer_cli, make_reconstructor
from lift_dl.infer.lit import MIN_FLOOR_ROWS, lit_frames
from lift_dl.io import read_metadata
from lift_dl.operator import LiftOperator
from test_infer import N, geom  # noqa: F401  (the module's camera fixture)

pytestmark = pytest.mark.usefixtures("one_torch_thread")
T = 240
LIT = np.r_[40:110, 150:152, 200:203]       # frames with light; the rest is noise, offsets, empty rows
EMPTY = np.r_[0:3, 237:240]                 # all zero (outside a corrected field)
SIGMA = 0.01


@pytest.fixture(scope="module")
def capture(geom):
    """Sinograms (T, V, B) float32: in the frames ``LIT`` a spot moving and fading from 100 to
    8 noise sigmas per bin (its projection's peak; 6 scores about 6, the threshold), on
    correlated noise with an offset that changes from row to row; ``EMPTY`` rows all zero."""
    rng = np.random.default_rng(1)
    r, c = np.mgrid[:N, :N]
    x = np.zeros((T, N, N))
    peaks = np.geomspace(100, 8, LIT.size)
    for k, (t, p) in enumerate(zip(LIT, peaks)):
        cy, cx = 10 + 12 * k / LIT.size, 8 + 16 * k / LIT.size
        spot = np.exp(-((r - cy) ** 2 + (c - cx) ** 2) / (2 * 1.5 ** 2))
        x[t] = spot
    op = LiftOperator(geom)
    y = op.A(torch.from_numpy(x)).numpy()
    y[LIT] *= (peaks * SIGMA / y[LIT].max((1, 2)))[:, None, None]
    noise = rng.normal(0, SIGMA, y.shape)
    noise = noise + np.roll(noise, 1, axis=2)                      # neighbouring bins correlated
    y = y + noise + rng.uniform(0, 5 * SIGMA, (T, 1, 1))           # an offset per row
    y[EMPTY] = 0
    return y.astype(np.float32)


def test_keeps_every_frame_with_light_and_drops_most_dark_ones(capture):
    y = capture
    lit = lit_frames(y)
    assert lit.mask[LIT].all(), f"frames with light dropped: {LIT[~lit.mask[LIT]]}"
    dark = np.setdiff1d(np.arange(T), LIT)
    assert not lit.mask[EMPTY].any() and (lit.score[EMPTY] == 0).all()
    assert lit.mask[dark].mean() < 0.05                 # the detector does drop noise (it can fail)
    assert lit.floor_rows > MIN_FLOOR_ROWS
    runs = lit.runs()
    assert [40, 110] in runs and sum(b - a for a, b in runs) == lit.count
    # a brighter noise makes the faintest frames dark: the decision follows the noise floor
    louder = lit_frames(y + np.random.default_rng(2).normal(0, 4 * SIGMA, y.shape).astype(np.float32) * (y != 0))
    assert louder.count < lit.count


def test_hot_pixel_in_one_view_is_not_light(capture):
    y = capture
    y = y.copy()
    y[20, 3, 40] += 100 * SIGMA
    lit = lit_frames(y)
    assert not lit.mask[20]


@pytest.mark.parametrize("method", ["fbp", "fista"])
def test_backends_skip_dark_frames_as_exact_zeros_and_keep_lit_ones(geom, capture, method):
    y = capture
    opts = dict(chunk=32, progress=False, **({"iterations": 10} if method == "fista" else {}))
    every = make_reconstructor(method, geom, **opts)
    skip = make_reconstructor(method, geom, skip_dark=True, **opts)
    full, part = every(y), skip(y)
    mask = skip.lit.mask
    assert every.lit is None and mask[LIT].all() and not mask.all()
    assert part.shape == full.shape and part.dtype == np.float32
    assert not part[~mask].any()                                    # exact zeros, nothing solved
    np.testing.assert_allclose(part[mask], full[mask], rtol=1e-4, atol=1e-5 * np.abs(full).max())
    stats = skip.stream(y)
    assert stats.frames == T and stats.solved == mask.sum() and "written as zeros" in stats.summary()


def test_all_frames_is_the_old_stream_exactly(geom, capture):
    """Without skipping, the cube is the backend on consecutive chunks of ``chunk`` rows, bit for bit."""
    y = capture
    rec = make_reconstructor("fbp", geom, chunk=50, progress=False)
    expect = np.concatenate([rec.solve(torch.from_numpy(y[s:s + 50])).numpy() for s in range(0, T, 50)])
    np.testing.assert_array_equal(rec(y), expect)


def test_refine_runs_on_lit_frames_only(geom, capture, monkeypatch):
    y = capture
    from lift_dl.infer import reconstructor
    seen, real = [], reconstructor.fista
    monkeypatch.setattr(reconstructor, "fista", lambda op, yy, **k: (seen.append(yy.shape[0]), real(op, yy, **k))[1])
    rec = make_reconstructor("fbp", geom, chunk=64, progress=False, refine=2, skip_dark=True)
    out = rec(y)
    assert sum(seen) == rec.lit.count < T and not out[~rec.lit.mask].any()


def test_lift_reconstruct_records_lit_rows_and_all_frames_opts_out(tmp_path, geom, capture, capsys):
    y = capture
    np.save(tmp_path / "f.npy", y)
    (tmp_path / "g.yaml").write_text(geom.to_yaml())
    base = ["--input", str(tmp_path / "f.npy"), "--geometry", str(tmp_path / "g.yaml"), "--method", "fbp", "--quiet"]
    assert infer_cli.main(base + ["--output", str(tmp_path / "a.h5")]) == 0
    assert "written as zeros" in capsys.readouterr().out
    assert infer_cli.main(base + ["--output", str(tmp_path / "b.h5"), "--all-frames"]) == 0
    assert infer_cli.main(base + ["--output", str(tmp_path / "c.tif")]) == 0
    meta, every = read_metadata(tmp_path / "a.h5"), read_metadata(tmp_path / "b.h5")
    mask = np.zeros(T, bool)
    for a, b in meta["lit_rows"]:
        mask[a:b] = True
    assert meta["lit_frames"] == mask.sum() and mask[LIT].all() and "lit_rows" not in every
    assert read_metadata(tmp_path / "c.tif")["lit_rows"] == meta["lit_rows"]
    with h5py.File(tmp_path / "a.h5") as fa, h5py.File(tmp_path / "b.h5") as fb:
        a, b = fa["cube"][:], fb["cube"][:]
    assert not a[~mask].any() and b[~mask].any()
    np.testing.assert_allclose(a[mask], b[mask], rtol=1e-5, atol=1e-6 * np.abs(b).max())
    expect = make_reconstructor("fbp", geom, chunk=64, progress=False)(y)
    np.testing.assert_array_equal(b, expect)                          # --all-frames: the old cube


def test_few_rows_keep_every_non_empty_frame(capture):
    y = capture
    lit = lit_frames(y[:30])
    assert lit.floor_rows == 0 and "too few" in lit.note
    assert lit.mask[3:].all() and not lit.mask[:3].any()


@pytest.mark.parametrize("kwargs, match", [
    (dict(frames=np.zeros((4, 7))), "sinograms"),
    (dict(frames=np.zeros((0, 7, 5))), "T >= 1"),
    (dict(frames=np.zeros((40, 7, 5), complex)), "real-valued"),
    (dict(frames=np.zeros((40, 7, 5)), threshold=0), "threshold"),
    (dict(frames=np.zeros((40, 7, 5)), threshold=np.nan), "threshold"),
    (dict(frames=np.zeros((40, 7, 5)), floor_fraction=0.9), "floor_fraction"),
    (dict(frames=np.zeros((40, 7, 5)), measured=np.ones((7, 4), bool)), r"measured mask must be \(7, 5\)"),
])
def test_bad_arguments_say_what_is_wrong(kwargs, match):
    with pytest.raises(ValueError, match=match):
        lit_frames(**kwargs)


DATA = Path(os.environ.get("LIFT_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "lift-data"))


@pytest.mark.skipif(not (DATA / "LIF").is_dir(), reason=f"the LIFT captures are not at {DATA} (set LIFT_DATA)")
def test_straight_fibre_capture_keeps_its_pulse_and_drops_the_dark_tail():
    """The DOF straight fibre: light from row ~190 to ~450; rows 480-950 hold only background
    (FISTA's peak there is 0.4-1.1 % of the cube's, README)."""
    from lift_dl.io import load_capture
    from lift_dl.io.capture import CaptureLayout
    d = DATA / "LIF" / "DOF_Ver"
    cap = load_capture(d / "LinearFiber" / "LinearFiber.mat", d / "Calib_Res.mat")
    image = cap.corrected()
    lay = CaptureLayout(cap.calibration, image.shape[1], shear=4.3)
    lit = lit_frames(lay.sinograms(image), lay.measured)
    assert lit.mask[180:440].all()
    assert lit.mask[480:950].mean() < 0.1


@pytest.mark.skipif(not (DATA / "LIF").is_dir(), reason=f"the LIFT captures are not at {DATA} (set LIFT_DATA)")
def test_lift_depth_focuses_only_the_lit_rows_of_a_capture(tmp_path):
    """``lift depth`` on the straight fibre's pulse end (rows 400-560, every 2nd): the dark tail
    gets no stack (confidence 0, zero image), the lit rows are focused as with --all-frames."""
    from lift_dl.lightfield.cli import depth_main
    d = DATA / "LIF" / "DOF_Ver"
    common = ["--input", str(d / "LinearFiber" / "LinearFiber.mat"), "--calibration", str(d / "Calib_Res.mat"),
              "--method", "fbp", "--rows", "400:560", "--every", "2", "--fusion", "argmax", "--no-stack"]
    assert depth_main(common + ["--output", str(tmp_path / "lit.h5")]) == 0
    assert depth_main(common + ["--all-frames", "--output", str(tmp_path / "all.h5")]) == 0
    with h5py.File(tmp_path / "lit.h5") as f, h5py.File(tmp_path / "all.h5") as g:
        lit = np.zeros(80, bool)
        for start, stop in json.loads(f.attrs["lit_rows"]):      # attributes that are lists are JSON
            lit[start:stop] = True
        assert f.attrs["lit_frames"] == lit.sum() and 10 < lit.sum() < 60 and lit[:10].all()
        assert "lit_frames" not in g.attrs
        conf, image = f["confidence"][:], f["all_in_focus"][:]
        assert not conf[~lit].any() and not image[~lit].any()
        np.testing.assert_array_equal(image[lit], g["all_in_focus"][:][lit])
        assert g["confidence"][:][~lit].any()


@pytest.mark.skipif(not (DATA / "LIF").is_dir(), reason=f"the LIFT captures are not at {DATA} (set LIFT_DATA)")
def test_a_misfit_calibration_is_refused_beside_the_onnx_solver(tmp_path, capsys):
    """With a model the fit check runs in a thread beside onnxruntime; a misfit still refuses
    the capture (exit 2) and leaves the earlier output file as it was."""
    from test_camera import tiny_model
    from lift_dl.cli import main as lift
    from lift_dl.export import export_onnx
    from lift_dl.io.capture import capture_geometry
    des = DATA / "LIF" / "DeSense_Ver" / "Calib_Res.mat"
    export_onnx(tiny_model(capture_geometry(des, shear=7.75)), tmp_path / "m.onnx")
    out = tmp_path / "x.h5"
    out.write_bytes(b"earlier")
    with pytest.raises(SystemExit) as err:
        lift(["reconstruct", "--input", str(DATA / "LIF" / "DOF_Ver" / "HelicalFiber" / "HelicalFiber.mat"),
              "--calibration", str(des), "--rows", "300:302", "--method", "onnx", "--model", str(tmp_path / "m.onnx"),
              "--output", str(out), "--quiet"])
    assert err.value.code == 2 and "does not fit capture" in capsys.readouterr().err
    assert out.read_bytes() == b"earlier" and sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx", "x.h5"]


def test_cube_metadata_added_late_goes_into_every_format_but_a_started_tiff(tmp_path, geom):
    from lift_dl.io import CubeWriter
    for name in ("c.h5", "c.npy", "c.tif"):
        with CubeWriter(tmp_path / name, (2, N, N), geom) as w:
            w.annotate({"lit_rows": [[0, 1]]})
            w.write(np.ones((2, N, N)))
            if name != "c.tif":
                w.annotate({"lit_frames": 1})
        assert read_metadata(tmp_path / name)["lit_rows"] == [[0, 1]]
    assert read_metadata(tmp_path / "c.h5")["lit_frames"] == 1 == read_metadata(tmp_path / "c.npy")["lit_frames"]
    w = CubeWriter(tmp_path / "d.tif", (2, N, N))
    w.write(np.ones((1, N, N)))
    with pytest.raises(ValueError, match="first frame, already written"):
        w.annotate({"lit_frames": 1})
    w.abort()


@pytest.mark.slow
@pytest.mark.skipif(not (DATA / "LIF").is_dir(), reason=f"the LIFT captures are not at {DATA} (set LIFT_DATA)")
def test_bench_capture_prints_models_side_by_side(tmp_path, capsys):
    """`lift bench capture` runs `lift reconstruct` per model and compares their cubes: a model
    against itself gives the same cube (0), no times asserted."""
    from test_camera import tiny_model
    from lift_dl.bench import main as bench
    from lift_dl.export import export_onnx
    from lift_dl.io.capture import capture_geometry
    dof = DATA / "LIF" / "DOF_Ver"
    export_onnx(tiny_model(capture_geometry(dof / "Calib_Res.mat", shear=4.3)), tmp_path / "m.onnx")
    model = str(tmp_path / "m.onnx")
    assert bench(["capture", "--input", str(dof / "HelicalFiber" / "HelicalFiber.mat"), "--calibration",
                  str(dof / "Calib_Res.mat"), "--rows", "300:304", "--model", model, "--model", model,
                  "--repeat", "1", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert "4 rows" in out and out.count(model[-44:]) == 2 and "0.0e+00" in out
    with pytest.raises(SystemExit):
        bench(["capture", "--input", str(dof / "HelicalFiber" / "HelicalFiber.mat")])
