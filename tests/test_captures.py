"""Checks on the authors' real LIFT captures (../shared/lift-data; skipped when absent).

Each check reconstructs a subset of time rows with FISTA-L1 (30 iterations, the authors'
setting for volumes) at the shear the autofocus picks for that capture (pinned here so
the tests stay quick; ``test_autofocus_*`` checks the focus itself). Run with ``-s`` to
see the figures (fibre width and straightness, spot count, ...).
"""
from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.stats import spearmanr

from lift_dl.infer import SupportOperator, disc_support, focus_shear, make_reconstructor
from lift_dl.io import CaptureLayout, correct_distortion, load_calibration, load_capture
from lift_dl.recon import fista
from lift_dl.report.captures import central, helix_figures, pulse_track, spot_figures, straight_fibre_figures

DATA = Path(os.environ.get("LIFT_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "lift-data"))
LIF = DATA / "LIF"
if not (LIF / "DOF_Ver" / "Calib_Res.mat").is_file():
    pytest.skip(f"the LIFT captures are not at {DATA} (set LIFT_DATA to their folder)", allow_module_level=True)

DOF, DES = LIF / "DOF_Ver", LIF / "DeSense_Ver"
# Shear (pixels per lenslet step) the autofocus finds for each capture (lift reconstruct --shear auto).
FOCUS = {"dof_helix": 4.3, "linear": 1.0, "des_helix": -1.5, "spots": -2.2}
TD_PSF_MARGIN = 19


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def reconstruct(capture, rows, shear, *, psf=None, iterations=30, **layout):
    sino, lay = capture.sinograms(rows, shear=shear, **layout)
    rec = make_reconstructor("fista", lay.geometry, support="disc", measured=lay.measured, psf=psf,
                             iterations=iterations, progress=False)
    return rec(sino)


@pytest.fixture(scope="module")
def dof_helix():
    return load_capture(DOF / "HelicalFiber" / "HelicalFiber.mat", DOF / "Calib_Res.mat")


@pytest.fixture(scope="module")
def linear():
    return load_capture(DOF / "LinearFiber" / "LinearFiber.mat")


@pytest.fixture(scope="module")
def des_helix():
    return load_capture(DES / "HelicalFiber" / "HelicalFiber.mat", DES / "Calib_Res.mat")


@pytest.fixture(scope="module")
def spots():
    return load_capture(DES / "SpotPattern" / "SpotPattern.mat", DES / "Calib_Res.mat")


# ------------------------------------------------------------------ reader
def test_calibrations_read_into_lift_dl_geometry(dof_helix, des_helix, linear):
    c = dof_helix.calibration
    assert c.image_size == 180 and c.reg_size == 179 and c.resample
    np.testing.assert_allclose(c.theta_deg, [-40.6, -29.4, -13.0, -2.9, 7.6, 23.2, 45.0])
    assert c.streak_tform.shape == (3, 3) and c.psf.shape == c.td_psf.shape == (180, 180)
    assert des_helix.calibration.image_size == 182 and des_helix.streak.shape == (801, 1344)
    np.testing.assert_allclose(linear.calibration.centers, c.centers)     # its own copy of the same camera
    lay = CaptureLayout(c, 1344)
    assert lay.geometry.n_bins == 255 and lay.geometry.sensor_length == 1344


def test_nlos_files_read_but_their_distortion_is_refused():
    cap = load_capture(DATA / "NLOS" / "raw_data_LetterN.mat")
    assert cap.calibration.n_views == 7 and cap.calibration.image_size == 174
    assert cap.calibration.streak_tform is None
    assert "PolynomialTransformation2D" in cap.calibration.streak_tform_note
    with pytest.raises(ValueError, match="PolynomialTransformation2D.*--no-distortion"):
        cap.corrected()
    sino, lay = cap.sinograms(slice(250, 252), distortion=False)
    assert sino.shape == (2, 7, lay.geometry.n_bins) and np.isfinite(sino).all()


def test_distortion_correction_aligns_the_views_in_time(dof_helix, des_helix):
    """Every view integrates the same scene, so after a right correction the seven
    windows' time profiles agree better than before it, and better than with the
    inverse transform (which would mean the MATLAB convention was read backwards)."""
    def agreement(image, calib):
        prof = [image[:, max(int(c - w / 2), 0):int(c + w / 2)].sum(1)
                for c, w in zip(calib.centers, calib.window_widths())]
        return float(np.corrcoef(prof).mean())

    for cap in (dof_helix, des_helix):
        T = cap.calibration.streak_tform
        raw = agreement(cap.streak, cap.calibration)
        good = agreement(correct_distortion(cap.streak, T), cap.calibration)
        inverse = agreement(correct_distortion(cap.streak, np.linalg.inv(T)), cap.calibration)
        print(f"\n{Path(cap.path).parent.parent.name}: view agreement raw {raw:.3f}, corrected {good:.3f}, "
              f"inverse {inverse:.3f}")
        assert good > raw + 0.02 and good > inverse + 0.05


# ------------------------------------------------------------- orientation
@pytest.mark.slow
def test_orientation_candidates(dof_helix):
    """Flipping every view's angle sign, or reversing every window, is an exact symmetry
    of the image grid (a vertical flip, a half turn): the data fit is identical, so the
    data cannot choose among them and LIFT-DL keeps the authors' convention. What the
    data does reject is a wrong per-view model: no resampling factor, or the angles
    assigned to the lenslets in reverse order."""
    image = dof_helix.corrected()[np.arange(100, 640, 60)]
    lay = CaptureLayout(dof_helix.calibration, image.shape[1], shear=FOCUS["dof_helix"])
    y = torch.from_numpy(lay.sinograms(image))
    g, m = lay.geometry, lay.measured

    def residual(geom, data, measured):
        op = SupportOperator(geom, disc_support(geom.image_size), measured)
        x, _ = fista(op, data, reg="l1", weight=1e-3, max_iter=30, tol=0)
        return float(((op.A(x) - data).flatten(1).norm(dim=1) / data.flatten(1).norm(dim=1)).mean()), x

    neg = tuple(-a for a in g.angles_deg)
    base, x0 = residual(g, y, m)
    vflip, x1 = residual(replace(g, angles_deg=neg, lenslet_angles_deg=neg), y, m)
    flipped = tuple((g.n_bins - b, g.n_bins - a) for a, b in g.measured_bins)
    half, x2 = residual(replace(g, shifts=tuple(-s for s in g.shifts), measured_bins=flipped), y.flip(-1),
                        m[:, ::-1].copy())
    rev = tuple(reversed(g.angles_deg))
    reversed_order, _ = residual(replace(g, angles_deg=rev, lenslet_angles_deg=rev), y, m)
    no_resampling, _ = residual(replace(g, resampling=False), y, m)
    print(f"\nresidual: as calibrated {base:.4f}, angles negated {vflip:.4f}, windows reversed {half:.4f}, "
          f"lenslet order reversed {reversed_order:.4f}, no resampling factor {no_resampling:.4f}")
    assert abs(vflip - base) < 1e-3 * base and abs(half - base) < 1e-3 * base
    torch.testing.assert_close(x1, x0.flip(-2), atol=1e-3 * float(x0.max()), rtol=0)
    torch.testing.assert_close(x2, x0.flip(-2, -1), atol=1e-3 * float(x0.max()), rtol=0)
    assert reversed_order > base + 0.03 and no_resampling > base + 0.03


# ------------------------------------------------------------------- focus
def test_autofocus_on_the_spot_pattern(spots):
    best, table = focus_shear(spots.corrected(), spots.calibration)
    print(f"\nspot pattern focus: shear {best:.2f}; residual at 0: {table[0.0]:.4f}")
    assert abs(best - FOCUS["spots"]) < 1.0
    assert min(table.values()) < 0.9 * table[0.0]


@pytest.mark.slow
def test_autofocus_on_the_dof_helix(dof_helix):
    """The helical fibre stands off the calibrated depth: the calibrated centres (shear 0)
    explain the data worse than the refocused ones."""
    image = dof_helix.corrected()
    best, table = focus_shear(image, dof_helix.calibration, shears=[0.0, 4.0, 8.0], rows=6)
    print(f"\nDOF helix focus: shear {best:.2f}; residuals {table}")
    assert abs(best - FOCUS["dof_helix"]) < 1.5 and table[4.0] < table[0.0]


# ----------------------------------------------------------------- figures
@pytest.mark.slow
def test_helical_fibre_projection_is_one_connected_curve(dof_helix):
    cube = reconstruct(dof_helix, slice(20, 660, 4), FOCUS["dof_helix"])
    f = helix_figures(cube)
    share, length, width = f["largest_piece_share"], f["curve_length_px"], f["mean_width_px"]
    print(f"\nhelical fibre MIP: largest component holds {share:.1%} of the bright mass "
          f"({f['pieces']} components), curve length {length} px, mean width {width:.1f} px")
    assert share > 0.9
    assert length > 200 and width < 20          # a long thin curve, not a blob


@pytest.mark.slow
def test_straight_fibre_is_a_line_and_the_pulse_runs_along_it(linear):
    rows = slice(200, 400, 5)
    cube = reconstruct(linear, rows, FOCUS["linear"])
    f = straight_fibre_figures(cube)
    frames, _, c = pulse_track(cube)
    speed = float(np.polyfit(frames * rows.step, c, 1)[0])
    print(f"\nstraight fibre: angle {f['angle_deg']:.1f} deg, straightness RMS {f['straightness_rms_px']:.2f} px "
          f"(max {f['straightness_max_px']:.2f}), FWHM across {f['fwhm_px']:.0f} px; pulse: "
          f"{f['pulse_frames']} frames, Spearman {f['pulse_monotonicity']:.4f}, {speed:.2f} px per time row")
    assert abs(f["angle_deg"]) < 10 and f["straightness_rms_px"] < 2.0 and f["fwhm_px"] < 35
    assert f["pulse_monotonicity"] < -0.99                # right to left, monotonically


@pytest.mark.slow
def test_pulse_circles_the_end_on_helix_monotonically(des_helix):
    """The depth-sense camera looks down the helix axis: the pulse goes round the rings,
    so its angle about the rings' centre grows with time."""
    step = 10
    cube = reconstruct(des_helix, slice(30, 790, step), FOCUS["des_helix"])
    frames, r, c = pulse_track(cube, rel=0.2)
    mip = cube.max(0) * central(cube.shape[-1])
    rr, cc = np.nonzero(mip >= 0.3 * mip.max())
    angle = np.unwrap(np.arctan2(-(r - rr.mean()), c - cc.mean()))
    rho = float(spearmanr(frames, angle)[0])
    turns = (angle[-1] - angle[0]) / (2 * np.pi)
    backwards = int((np.diff(angle) < -0.3).sum())
    print(f"\nend-on helix: {frames.size} frames, Spearman(time, angle) {rho:.3f}, {turns:.2f} turns, "
          f"{backwards} steps backwards")
    assert rho > 0.95 and turns > 1.2 and backwards <= 0.05 * frames.size


def test_spot_pattern_shows_a_3x3_grid(spots):
    calib = spots.calibration
    plain = reconstruct(spots, slice(0, 1), FOCUS["spots"], iterations=50)[0]
    sharp = reconstruct(spots, slice(0, 1), FOCUS["spots"], psf=calib.psf, iterations=50)[0]
    f_plain, f = spot_figures(plain), spot_figures(sharp)
    print(f"\nspot pattern: FISTA: {f_plain['spots']} spots, FISTA + Richardson-Lucy: {f['spots']} spots; "
          f"grid spread {f['grid_spread_px']:.0f} px, pitch mismatch {f['grid_pitch_mismatch']:.3f}")
    assert f["spots"] == 9
    assert f["grid_spread_px"] <= 4 and f["grid_pitch_mismatch"] < 0.15   # three lines of three, evenly spaced


@pytest.mark.slow
def test_raw_and_resampled_windows_agree(dof_helix):
    """The raw-pixel model (no interpolation) and the authors' resampled windows give the
    same picture."""
    rows = slice(100, 640, 20)
    raw = reconstruct(dof_helix, rows, FOCUS["dof_helix"]).max(0)
    res = reconstruct(dof_helix, rows, FOCUS["dof_helix"], resample_windows=True).max(0)
    reg = central(raw.shape[0])
    a, b = raw[reg] - raw[reg].mean(), res[reg] - res[reg].mean()
    ncc = float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))
    print(f"\nraw vs resampled windows: correlation of the projections {ncc:.3f}")
    assert ncc > 0.9


def test_calibration_of_another_kind_is_refused():
    with pytest.raises(ValueError, match="is a calibration file"):
        load_capture(DOF / "Calib_Res.mat")
    with pytest.raises(ValueError, match="holds no Calib_Res"):
        load_calibration(DOF / "HelicalFiber" / "HelicalFiber.mat")
