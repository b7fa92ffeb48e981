"""Per-spot depth by data consistency (issue 13, SpotPattern): the focus measure, and
``lift depth --spots`` on the synthetic scenes."""
import json

import h5py
import numpy as np
import pytest
import torch

from lift_dl.cli import main as lift
from lift_dl.geometry import LiftGeometry
from lift_dl.lightfield.depth import find_spots, spot_consistency
from lift_dl.lightfield.refocus import sheared_geometry, sinogram_planes
from lift_dl.lightfield.simulate import make_scene, simulate, write_simulation
from lift_dl.operator import LiftOperator


def test_consistency_is_one_for_the_true_slice_at_the_true_shear():
    """Data from a point at shear 1; slices = the true image at every plane: only the true
    plane's re-projection is the data (cosine 1), the others fall short."""
    g = LiftGeometry.preset("lift7_depth", 32)
    image, _, layers = make_scene("point", 32, depth=1.0)
    y = LiftOperator(sheared_geometry(g, 1.0)).A(torch.from_numpy(image.astype(np.float32))).numpy()
    shears = [-1.0, 0.0, 1.0, 2.0]
    planes = sinogram_planes("fbp", g, shears)
    stack = np.repeat(image[None], 4, 0)
    spot = find_spots(image, 1, spacing=5)
    score = spot_consistency(planes, y, stack, spot, window=15)[:, 0]
    assert score[2] == pytest.approx(1.0, abs=1e-5) and np.all(score[[0, 1, 3]] < 0.9)
    with pytest.raises(ValueError, match="window must be a positive odd integer"):
        spot_consistency(planes, y, stack, spot, window=4)


def _spots_run(tmp_path, scene, **scene_args):
    g = LiftGeometry.preset("lift7_depth", 64)
    sim = simulate(scene, g, **scene_args)
    src, out = tmp_path / f"{scene}.h5", tmp_path / f"{scene}_d.h5"
    write_simulation(src, sim)
    n_spots = 9 if scene == "slanted_dots" else 1
    assert lift(["depth", "--input", str(src), "--method", "fista", "--fusion", "argmax", "--no-stack",
                 "--spots", str(n_spots), "--output", str(out), "--montage", str(tmp_path / "m.png")]) == 0
    assert (tmp_path / "m.png").stat().st_size > 0
    fh = h5py.File(out, "r")
    assert ("spot_plane" in fh.attrs) == (n_spots >= 3)
    return sim, fh["spots"][0], json.loads(fh.attrs.get("spot_plane", "null"))


def test_slanted_dots_spot_depths_follow_the_plane(tmp_path):
    sim, spots, fit = _spots_run(tmp_path, "slanted_dots")
    dots = find_spots(sim["image"], 9)
    gap = np.linalg.norm(spots[:, None, :2] - dots[None], axis=-1)      # (found, true)
    assert np.all(gap.min(1) <= 4) and len(set(gap.argmin(1))) == 9     # each dot found once
    r, c = dots[gap.argmin(1)].T
    true = sim["depth"][r, c]
    r2 = 1 - np.sum((spots[:, 2] - true) ** 2) / np.sum((true - true.mean()) ** 2)
    assert r2 >= 0.95 and np.sqrt(np.mean((spots[:, 2] - true) ** 2)) <= 1.5
    assert fit["rms_fraction"] <= 0.15 and fit["tilt"] > 2.0


def test_point_spot_depth_within_one_step(tmp_path):
    _, spots, _ = _spots_run(tmp_path, "point", depth=1.7)
    assert abs(spots[0, 2] - 1.7) <= 1.0


def test_bad_spot_options(tmp_path, capsys):
    g = LiftGeometry.preset("lift7_depth", 32)
    src = tmp_path / "s.h5"
    write_simulation(src, simulate("point", g))
    assert lift(["depth", "--input", str(src), "--output", str(tmp_path / "d.h5"), "--spots", "-1"]) == 2
    assert "spots must be a nonnegative integer" in capsys.readouterr().err
