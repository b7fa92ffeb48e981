"""Per-spot position and shear fitted to all views' data (``lift depth --spot-focus fit``,
issue 13): the bin model against the operator, the depth's sign and scale on synthetic
scenes with known truth, the self-calibration of per-view offsets, bad input."""
import json
from dataclasses import replace

import h5py
import numpy as np
import pytest
import torch

from lift_dl.cli import main as lift
from lift_dl.geometry import LiftGeometry
from lift_dl.lightfield.simulate import make_scene, render, simulate, write_simulation
from lift_dl.lightfield.spotfit import fit_spots, point_bins
from lift_dl.operator import LiftOperator


def test_point_bins_match_the_operators_footprint():
    """The centroid of a one-pixel image's projection, per view, at shear 1.5 and with
    misalignment shifts, is where point_bins puts it (to the footprint's sub-bin symmetry)."""
    g = replace(LiftGeometry.preset("lift7_depth", 32), shifts=(0.3, -0.7, 0, 0.2, 0, 0.5, -0.4))
    x = torch.zeros(32, 32, dtype=torch.float64)
    x[10, 21] = 1
    proj = LiftOperator(g.with_shear(1.5)).to(torch.float64).A(x).numpy()
    centroid = (proj * np.arange(g.n_bins)).sum(1) / proj.sum(1)
    b = point_bins(g.with_shear(1.5), 21 - 15.5, 15.5 - 10, 1.5, ref_shear=1.5)
    assert b == pytest.approx(centroid, abs=1e-6)
    assert point_bins(g, 21 - 15.5, 15.5 - 10, 1.5) == pytest.approx(centroid, abs=1e-6)


@pytest.mark.parametrize("depth", [1.7, -2.5])
def test_point_depth_sign_and_scale(depth):
    g = LiftGeometry.preset("lift7_depth", 64)
    sim = simulate("point", g, depth=depth)
    r, c = np.unravel_index(np.argmax(sim["image"]), sim["image"].shape)
    fit = fit_spots(g, sim["frames"][0], [r], [c], (-4.5, 4.5))
    assert fit.shear[0] == pytest.approx(depth, abs=0.05)
    assert fit.shear_std[0] < 0.05 and fit.residual[0] < 0.05


def _dots(n=64, photons=0.0):
    g = LiftGeometry.preset("lift7_depth", n)
    _, _, layers = make_scene("slanted_dots", n)
    y = render(g, layers, photons=photons)
    true = np.array([z for z, _ in layers])
    peaks = np.array([np.unravel_index(np.argmax(layer), layer.shape) for _, layer in layers], float)
    return g, y, true, peaks


def test_slanted_dots_depths_and_positions():
    g, y, true, peaks = _dots(photons=300)
    fit = fit_spots(g, y, peaks[:, 0] + 1.5, peaks[:, 1] - 1.5, (-4.5, 4.5))      # start 2 px off
    assert np.sqrt(np.mean((fit.shear - true) ** 2)) < 0.1
    assert np.all(np.hypot(fit.rows - peaks[:, 0], fit.cols - peaks[:, 1]) < 1.0)
    assert np.all(np.abs(fit.offsets) < 0.3)                         # nothing to self-calibrate


def test_self_calibration_recovers_view_offsets():
    """Data of a camera whose lenslets sit off their nominal centres by (V,) bins, fitted
    with the nominal camera: the depths still follow the truth, and the fitted offsets are
    the misalignment's part no common shift of X, Y, s can mimic."""
    g, _, true, peaks = _dots()
    wrong = np.array([0.8, -1.2, 0.5, 1.5, -0.6, -1.0, 0.9])
    _, _, layers = make_scene("slanted_dots", 64)
    y = render(replace(g, shifts=tuple(wrong)), layers)
    plain = fit_spots(g, y, peaks[:, 0], peaks[:, 1], (-4.5, 4.5), per_view=False)
    fit = fit_spots(g, y, peaks[:, 0], peaks[:, 1], (-4.5, 4.5))
    th, dt = g.view_angles(), g.bin_spacing()
    basis = np.stack([np.cos(th) / dt, np.sin(th) / dt, np.asarray(g.lenslet_positions)], 1)
    seen = wrong - basis @ np.linalg.lstsq(basis, wrong, rcond=None)[0]
    assert fit.offsets == pytest.approx(seen, abs=0.4)
    slope = lambda s: np.polyfit(true, s, 1)[0]                       # noqa: E731
    assert abs(slope(fit.shear) - 1) < 0.05 and np.std(fit.shear - slope(fit.shear) * true) < 0.05
    assert plain.cost > 10 * fit.cost


def test_lift_depth_spot_focus_fit(tmp_path):
    g = LiftGeometry.preset("lift7_depth", 64)
    src, out = tmp_path / "dots.h5", tmp_path / "d.h5"
    write_simulation(src, simulate("slanted_dots", g))
    assert lift(["depth", "--input", str(src), "--method", "fista", "--fusion", "argmax", "--no-stack",
                 "--spots", "9", "--spot-focus", "fit", "--output", str(out)]) == 0
    with h5py.File(out, "r") as fh:
        spots, extra = fh["spots"][0], fh["spot_fit"][0]
        plane = json.loads(fh.attrs["spot_plane"])
        assert len(json.loads(fh.attrs["spot_view_offsets"])) == 7
    _, _, true, peaks = _dots()
    gap = np.hypot(spots[:, None, 0] - peaks[None, :, 0], spots[:, None, 1] - peaks[None, :, 1])
    assert np.all(gap.min(1) < 1.0) and len(set(gap.argmin(1))) == 9
    assert np.abs(spots[:, 2] - true[gap.argmin(1)]).max() < 0.05
    assert plane["rms_fraction"] < 0.02 and plane["tilt"] > 4 and np.all(extra[:, 0] < 0.05)


def test_bad_spot_fit_input():
    g = LiftGeometry.preset("lift7_depth", 32)
    with pytest.raises(ValueError, match="data must be one sinogram"):
        fit_spots(g, np.zeros((7, 3)), [10], [10], (-3, 3))
    with pytest.raises(ValueError, match="shear range must be"):
        fit_spots(g, np.zeros((g.n_views, g.n_bins)), [10], [10], (3, -3))


def test_moving_point_track_and_montage(tmp_path, capsys):
    """A point moving in depth over 3 frames (frames file + geometry): the fitted track
    follows it, the summary reports its smoothness, the montage draws z against t."""
    g = LiftGeometry.preset("lift7_depth", 32)
    frames = np.concatenate([simulate("point", g, depth=z)["frames"] for z in (-1.0, -0.6, -0.2)])
    np.save(tmp_path / "f.npy", frames)
    (tmp_path / "g.json").write_text(g.to_json())
    assert lift(["depth", "--input", str(tmp_path / "f.npy"), "--geometry", str(tmp_path / "g.json"),
                 "--method", "fbp", "--shears=-2:2:1", "--fusion", "argmax", "--spots", "1", "--spot-focus",
                 "fit", "--no-stack", "--output", str(tmp_path / "d.h5"), "--montage", str(tmp_path / "m.png")]) == 0
    track = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["spot_track"]
    assert track["sure"] == 3 and track["median_abs_dz"] == pytest.approx(0.4, abs=0.05)
    assert track["range_end_fraction"] == 0 and (tmp_path / "m.png").stat().st_size > 0
    with h5py.File(tmp_path / "d.h5", "r") as fh:
        assert fh["spots"][:, 0, 2] == pytest.approx([-1.0, -0.6, -0.2], abs=0.05)
