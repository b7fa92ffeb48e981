"""One home for the reconstruction flow: ``lift reconstruct`` and the scene stages of ``lift run``
both write the cube through :mod:`lift_dl.infer.flow` and pick the deconvolution PSF there."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
import torch

from lift_dl.geometry import LiftGeometry
from lift_dl.infer import cli as infer_cli, flow
from lift_dl.infer.flow import TD_PSF_MARGIN, capture_psf
from lift_dl.operator import LiftOperator
from lift_dl.phantoms import rasterize_ellipses, shepp_logan_ellipses
from lift_dl.scenes import cli as scene_cli


def test_lift_reconstruct_and_lift_run_share_one_flow(tmp_path, capsys, monkeypatch):
    """The same frames file through both entry points, with the same defaults: each enters
    ``write_cube`` once and the two cubes agree (and are close to the phantoms)."""
    g = LiftGeometry.preset("uniform", image_size=24, n_views=16, angle_range=(0, 180))
    phantom = rasterize_ellipses(shepp_logan_ellipses(24), 24)
    x = torch.from_numpy(np.stack([phantom, np.roll(phantom, 3, axis=0), 0.5 * phantom])).double()
    np.save(tmp_path / "f.npy", LiftOperator(g).A(x).numpy().astype(np.float32))
    (tmp_path / "g.yaml").write_text(g.to_yaml())
    written, real = [], flow.write_cube

    def counted(recon, frames, path, attrs):
        written.append(Path(path).name)
        return real(recon, frames, path, attrs)
    monkeypatch.setattr(flow, "write_cube", counted)           # what the scene stages call
    monkeypatch.setattr(infer_cli, "write_cube", counted)      # the name lift reconstruct calls
    assert infer_cli.main(["--input", str(tmp_path / "f.npy"), "--geometry", str(tmp_path / "g.yaml"),
                           "--output", str(tmp_path / "a.h5"), "--rows", "1:3", "--quiet"]) == 0
    rc = scene_cli.main([f"input={tmp_path / 'f.npy'}", f"geometry={tmp_path / 'g.yaml'}", "scene=planar",
                         "rows=1:3", f"output={tmp_path / 'o'}", "progress=false", "stages.pictures=false",
                         "reconstruct.iterations=50", "reconstruct.reg=tv", "reconstruct.weight=0.001",
                         "reconstruct.support=none"])
    assert rc == 0, capsys.readouterr().err
    assert written == ["a.h5", "cube.h5"]
    with h5py.File(tmp_path / "a.h5") as fa, h5py.File(tmp_path / "o" / "cube.h5") as fb:
        a, b = fa["cube"][()], fb["cube"][()]
    assert a.shape == (2, 24, 24) and np.abs(a).max() > 0.1
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-6 * np.abs(a).max())   # same defaults, same cube
    err_rel = np.linalg.norm(a - x.numpy()[1:3]) / np.linalg.norm(x.numpy()[1:3])
    assert err_rel < 0.3, err_rel


def test_capture_psf_is_the_one_psf_choice():
    """A transient capture with a time-resolved PSF gets it cropped by TD_PSF_MARGIN; otherwise
    the calibration's PSF; none at all names the stage that asked."""
    td, psf = np.arange(50 * 60.0).reshape(50, 60), np.ones((5, 5))
    cap = SimpleNamespace(transient=True, calibration=SimpleNamespace(td_psf=td, psf=psf, source="c.mat"))
    np.testing.assert_array_equal(capture_psf(cap), td[TD_PSF_MARGIN:50 - TD_PSF_MARGIN,
                                                       TD_PSF_MARGIN:60 - TD_PSF_MARGIN])
    assert capture_psf(SimpleNamespace(transient=False, calibration=cap.calibration)) is psf
    bare = SimpleNamespace(transient=True, calibration=SimpleNamespace(td_psf=None, psf=None, source="c.mat"))
    with pytest.raises(ValueError, match="calibration c.mat has no PSF for the deconvolve stage"):
        capture_psf(bare, "the deconvolve stage")


def test_rows_errors_name_the_option_of_each_entry_point():
    assert flow.parse_rows("2:", 5) == slice(2, 5) and flow.parse_rows("3", 5) == slice(3, 4)
    with pytest.raises(ValueError, match=r"^--rows must look like a:b or k, got 'x'$"):
        flow.parse_rows("x", 5)
    with pytest.raises(ValueError, match=r"^rows 3:3 selects no rows of the 5 available$"):
        flow.parse_rows("3:3", 5, "rows")
    assert flow.parse_rows("-2:", 5) == slice(3, 5) and flow.parse_rows("0:5", 5) == slice(0, 5)
    assert flow.parse_rows("4", 5) == slice(4, 5) and flow.parse_rows(":-1", 5) == slice(0, 4)
    assert flow.parse_rows("-1", 5) == slice(4, 5)
    for text in ("9:12", "2:6", "5", "-6:", "7:", "-6"):      # rows that do not exist: refused, not cut short
        with pytest.raises(ValueError, match=rf"^rows {text} reaches past the 5 rows available \(rows 0:5 is all"):
            flow.parse_rows(text, 5, "rows")


def test_write_behind_keeps_order_bounds_the_queue_and_raises_write_errors():
    """The cube is written in a worker thread beside the solver: blocks arrive in order, at most
    ``depth`` wait, a failed write surfaces in the caller, and an error already leaving the
    ``with`` is not replaced by a write's."""
    import threading
    import time

    from lift_dl.infer.flow import WriteBehind
    got, waiting, gate = [], [], threading.Event()

    def slow(block):
        gate.wait(5)
        got.append(int(block[0]))

    with WriteBehind(slow, depth=2) as write:
        for k in range(2):
            write(np.full(3, k))
        waiting.append(threading.Thread(target=write, args=(np.full(3, 2),), daemon=True))
        waiting[0].start()
        time.sleep(0.2)
        assert waiting[0].is_alive() and got == []          # the third waits for the first
        gate.set()
        waiting[0].join(5)
    assert got == [0, 1, 2]

    def broken(block):
        raise OSError("disk full")
    with pytest.raises(OSError, match="disk full"):
        with WriteBehind(broken) as write:
            write(np.zeros(1))
    with pytest.raises(KeyError, match="solver"):
        with WriteBehind(broken) as write:
            write(np.zeros(1))
            raise KeyError("solver")
