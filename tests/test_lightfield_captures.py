"""The light field on the authors' captures (../shared/lift-data; skipped when absent)."""
import os
from pathlib import Path

import numpy as np
import pytest

from lift_dl.io import load_capture
from lift_dl.lightfield import focus as fm
from lift_dl.lightfield.calibration import calibration_shears
from lift_dl.lightfield.refocus import capture_planes, focal_stack

DATA = Path(os.environ.get("LIFT_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "lift-data"))
if not (DATA / "LIF").is_dir():
    pytest.skip(f"the LIFT captures are not at {DATA} (set LIFT_DATA to their folder)", allow_module_level=True)
LIF = DATA / "LIF"


@pytest.mark.slow
def test_dof_helical_fibre_refocus_only_shifts_the_image():
    """Supplementary Fig. 4: across the calibrated depth range the DOF camera's refocused
    helix (time-integrated) is the same image, shifted along y."""
    cap = load_capture(LIF / "DOF_Ver" / "HelicalFiber" / "HelicalFiber.mat", LIF / "DOF_Ver" / "Calib_Res.mat")
    line = cap.corrected().sum(0, keepdims=True)
    cal = calibration_shears(cap.calibration)
    shears = np.linspace(cal.min(), cal.max(), 3)
    planes = capture_planes("fista", cap.calibration, line.shape[1], shears, support="disc", iterations=20)
    stack = next(focal_stack(planes, line, progress=False))[0]
    shifts = fm.phase_correlation(stack, stack[1])
    assert abs(shifts[0, 0] - shifts[2, 0]) > 8                        # it does move (rows)
    assert np.all(np.abs(shifts[:, 1]) < 2)                            # along y only
    inner = fm.disc_taper(stack.shape[-1]) == 1
    assert np.all(fm.ncc(stack, stack[1], inner)[[0, 2]] < 0.95)       # unregistered: different
    assert np.all(fm.ncc(fm.coregister(stack, shifts), stack[1], inner) >= 0.9)
    # the shift Eq. 8 predicts for the DOF lenslets (least squares over the views)
    from lift_dl.io.capture import CaptureLayout
    from lift_dl.lightfield.refocus import lenslet_offsets
    g = CaptureLayout(cap.calibration, line.shape[1]).geometry
    predicted = [fm.predicted_shift(g, lenslet_offsets(g, s - shears[1]))[1] for s in shears]
    assert shifts[:, 0] == pytest.approx(predicted, abs=1.5)


def test_calibrated_shears_and_range_of_the_depth_sense_camera():
    from lift_dl.io.capture import load_calibration
    from lift_dl.lightfield.calibration import check_in_range
    calib = load_calibration(LIF / "DeSense_Ver" / "Calib_Res.mat")
    s = calibration_shears(calib)
    assert s.shape == (6,) and np.all(np.diff(s) < 0) and abs(s[2]) < 0.1   # column 2 is sub_img_cnt's depth
    with pytest.raises(ValueError, match="outside the depth range"):
        check_in_range([s.min() - 2], calib)


def test_b_opt_cross_check():
    from lift_dl.io.capture import load_calibration
    from lift_dl.lightfield.calibration import b_opt_report, read_b_opt
    path = LIF / "DeSense_Ver" / "Calib_Res.mat"
    rep = b_opt_report(read_b_opt(path), load_calibration(path))
    assert rep["b_opt"][2] == pytest.approx(rep["paper_accuracy_mm"], rel=0.05)   # ~2 mm, Note 3.4
    d = np.array(rep["depth_if_D_a"])
    assert np.all(np.diff(d) > 0) and 100 < d.min() < d.max() < 115       # the README's 103..113 mm


def _spot_pattern(tmp_path, method, focus="consistency"):
    import json

    import h5py
    from lift_dl.cli import main as lift
    d = LIF / "DeSense_Ver"
    out = tmp_path / f"spots_{method}.h5"
    assert lift(["depth", "--input", str(d / "SpotPattern" / "SpotPattern.mat"), "--calibration",
                 str(d / "Calib_Res.mat"), "--method", method, "--shears=-3.4:2.0:0.6", "--spots", "9",
                 "--spot-focus", focus, "--no-stack", "--output", str(out)]) == 0
    with h5py.File(out, "r") as fh:
        return fh["spots"][0], json.loads(fh.attrs["spot_plane"])


def test_spot_pattern_spots_on_the_grid_and_closer_to_a_plane(tmp_path):
    """The 9 spots on their 3 x 3 grid (rows and columns ~31 px apart); per-spot data
    consistency puts them within 19.8 % of their range of a plane (README), against 23-25 %
    with the image focus measure. The issue's 15 % is not reached."""
    spots, fit = _spot_pattern(tmp_path, "fista")
    rows, cols = (np.sort(spots[:, a]).reshape(3, 3) for a in (0, 1))
    assert np.all(np.ptp(rows, 1) < 8) and np.all(np.ptp(cols, 1) < 8)
    assert np.all(np.abs(np.diff(rows.mean(1)) - 31) < 6) and np.all(np.abs(np.diff(cols.mean(1)) - 31) < 6)
    assert fit["rms_fraction"] <= 0.21


@pytest.mark.slow
def test_spot_pattern_fitted_depths_lie_on_a_slanted_plane(tmp_path):
    """Issue 13's check with ``--spot-focus fit`` (position and shear fitted to all views,
    with the views' offsets self-calibrated): RMS residual of a plane <= 15 % of the spots'
    depth range, and a tilt several times that residual (README: 13.3 %, tilt 0.73)."""
    spots, fit = _spot_pattern(tmp_path, "fista", "fit")
    rows, cols = (np.sort(spots[:, a]).reshape(3, 3) for a in (0, 1))
    assert np.all(np.ptp(rows, 1) < 8) and np.all(np.ptp(cols, 1) < 8)
    assert fit["rms_fraction"] <= 0.15 and fit["tilt"] > 4 * fit["rms"]
    assert np.all(spots[:, 2] > -3.4 + 0.2) and np.all(spots[:, 2] < 2.0)     # none at the range end
