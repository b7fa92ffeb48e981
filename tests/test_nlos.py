"""NLOS through LIFT: renderer, wall cube, unwarp, phasor field (backprojection, fast RSD),
brute-force cross-checks on tiny grids, localisation, the CLI and its bad input."""
from __future__ import annotations

import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from lift_dl.cli import main as lift_main
from lift_dl.nlos import (C, PhasorSetup, VolumeGrid, WallSetup, backprojection, frames_to_wall, make_scene,
                          measure, nlos_geometry, reconstruct_lattice, render_transient, rsd, unwarp,
                          wall_to_frames)
from lift_dl.nlos.phasor import phasor_kernel, phasor_spectrum
from lift_dl.nlos.render import voxelize
from lift_dl.operator import LiftOperator


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _tiny(seed=0, gx=5, gy=4, t_len=90, dt=16e-12):
    """A random wall cube on a tiny lattice and a tiny volume on the same lattice."""
    rng = np.random.default_rng(seed)
    spacing = 0.05
    wall = rng.random((gx, gy, t_len))
    grid = VolumeGrid((3, 3, 4), (-0.07, -0.02, 0.2), spacing, 0.04)
    setup = PhasorSetup(dt=dt, t0=3.5, laser=(0.01, -0.02, 0.0), wavelength=0.12, cycles=3.0)
    origin = (-0.1, -0.08)
    return wall, spacing, origin, grid, setup


def _brute_field(wall, setup):
    """P(p, n) by direct convolution with the kernel, zero-padded far past the end."""
    kern = phasor_kernel(setup.wavelength_bins, setup.cycles)
    half = kern.size // 2
    return np.stack([np.pad(np.convolve(w, kern)[half:], (0, 400)) for w in wall.reshape(-1, wall.shape[-1])])


def test_backprojection_matches_brute_force_sum():
    wall, spacing, origin, grid, setup = _tiny()
    gx, gy, _ = wall.shape
    pos = np.array([[origin[0] + i * spacing, origin[1] + j * spacing, 0.0] for i in range(gx) for j in range(gy)])
    field = _brute_field(wall, setup)
    n_len = field.shape[1]
    expect, expect_cf = np.zeros(grid.shape), np.zeros(grid.shape)
    z, y, x = grid.axes()
    for kz in range(len(z)):
        for ky in range(len(y)):
            for kx in range(len(x)):
                v = np.array([x[kx], y[ky], z[kz]])
                total, power = 0j, 0.0
                for p, f in zip(pos, field):
                    r = np.linalg.norm(v - p)
                    tau = setup.t0 + (np.linalg.norm(v - np.array(setup.laser)) + r) / (C * setup.dt)
                    i0 = int(math.floor(tau))
                    val = 0j if not 0 <= i0 < n_len - 1 else f[i0] + (tau - i0) * (f[i0 + 1] - f[i0])
                    val *= v[2] / r                                          # cos theta at the wall point
                    total += val
                    power += abs(val) ** 2
                expect[kz, ky, kx] = abs(total)
                expect_cf[kz, ky, kx] = abs(total) ** 3 / (len(pos) * power)
    got = backprojection(torch.from_numpy(wall.reshape(-1, wall.shape[-1])), pos, (0, 0, 1), grid, setup).numpy()
    np.testing.assert_allclose(got, expect, rtol=1e-4, atol=1e-4 * expect.max())
    got_cf = backprojection(torch.from_numpy(wall.reshape(-1, wall.shape[-1])), pos, (0, 0, 1), grid, setup,
                            coherence=True).numpy()
    np.testing.assert_allclose(got_cf, expect_cf, rtol=1e-4, atol=1e-4 * expect_cf.max())


def test_rsd_matches_brute_force_sum():
    wall, spacing, origin, grid, setup = _tiny(1)
    spec, k, length = phasor_spectrum(torch.from_numpy(wall), setup, pad=200)
    # the same spectrum by a direct DFT of the directly convolved field
    kern = phasor_kernel(setup.wavelength_bins, setup.cycles)
    full = np.stack([np.convolve(w, kern) for w in wall.reshape(-1, wall.shape[-1])])   # from tau = -half
    n = np.arange(full.shape[1]) - kern.size // 2
    direct = full @ np.exp(-2j * np.pi * np.outer(n, k.numpy()) / length)
    np.testing.assert_allclose(spec.numpy().reshape(direct.shape), direct, rtol=1e-8, atol=1e-8 * abs(direct).max())
    gx, gy, _ = wall.shape
    z, y, x = grid.axes()
    expect = np.zeros(grid.shape)
    omega = 2 * np.pi * k.numpy() / length
    sp = spec.numpy()
    for kz in range(len(z)):
        for ky in range(len(y)):
            for kx in range(len(x)):
                v = np.array([x[kx], y[ky], z[kz]])
                acc = np.zeros(len(omega), complex)
                for i in range(gx):
                    for j in range(gy):
                        r = np.linalg.norm(v - np.array([origin[0] + i * spacing, origin[1] + j * spacing, 0]))
                        acc += v[2] / r * sp[i, j] * np.exp(1j * omega * r / (C * setup.dt))
                dl = np.linalg.norm(v - np.array(setup.laser)) / (C * setup.dt)
                expect[kz, ky, kx] = abs((acc * np.exp(1j * omega * (setup.t0 + dl))).sum() / length)
    got = rsd(spec, k, length, origin, spacing, grid, setup).numpy()
    np.testing.assert_allclose(got, expect, rtol=1e-4, atol=1e-4 * expect.max())


def _point_sim(grid=24, depth=0.45, offset=(0.09, -0.06), dt=10e-12):
    wall = WallSetup(wall_size=0.8, grid=grid, dt=dt, n_bins=420)
    cube = render_transient(make_scene("point", depth, offset=offset), wall).float()
    vol = wall.volume(depth, 16)
    setup = PhasorSetup(dt=dt, t0=0.0, laser=wall.laser3, wavelength=6 * wall.spacing)
    return wall, cube, vol, setup


def test_point_is_localised_within_one_voxel_and_methods_agree():
    wall, cube, vol, setup = _point_sim()
    a0 = float(wall.axis()[0])
    vols = {m: reconstruct_lattice(cube, wall.spacing, (a0, a0), vol, setup, m).numpy()
            for m in ("rsd", "backprojection")}
    z, y, x = vol.axes()
    for m, v in vols.items():
        kz, ky, kx = np.unravel_index(v.argmax(), v.shape)
        assert abs(x[kx] - 0.09) <= vol.voxel and abs(y[ky] + 0.06) <= vol.voxel, m
        assert abs(z[kz] - 0.45) <= vol.dz, m
    corr = np.corrcoef(vols["rsd"].ravel(), vols["backprojection"].ravel())[0, 1]
    assert corr >= 0.95, corr


def test_renderer_arrival_time_and_falloff():
    wall = WallSetup(wall_size=0.8, grid=8, dt=5e-12, n_bins=800)
    sc = make_scene("point", 0.3, offset=(0.05, 0.0))
    cube = render_transient(sc, wall, jitter_fwhm=0.0).numpy()
    pos = wall.positions()
    s = np.array([0.05, 0.0, 0.3])
    r1 = np.linalg.norm(s)
    r2 = np.linalg.norm(pos - s, axis=-1)
    tau = (r1 + r2) / (C * wall.dt)
    centroid = (cube * np.arange(800)).sum(-1) / cube.sum(-1)
    np.testing.assert_allclose(centroid, tau, atol=1e-6)
    cos_l, cos_s_in = 0.3 / r1, 0.3 / r1
    expect = cos_l * cos_s_in / r1 ** 2 * (0.3 / r2) * (0.3 / r2) / r2 ** 2
    np.testing.assert_allclose(cube.sum(-1), expect, rtol=1e-10)
    blurred = render_transient(sc, wall).numpy()                          # jitter keeps the energy
    np.testing.assert_allclose(blurred.sum(-1), expect, rtol=1e-6)


def test_unwarp_moves_each_series_by_the_camera_path():
    rng = np.random.default_rng(3)
    pos = rng.uniform(-0.5, 0.5, (4, 5, 3)) * np.array([1, 1, 0])
    cam, laser, dt = np.array([0.8, -0.3, -1.4]), np.zeros(3), 20e-12
    t = np.arange(400.0)
    centre = 200.0
    shift = (np.linalg.norm(pos - cam, axis=-1) - np.linalg.norm(laser - cam)) / (C * dt)
    assert np.abs(shift).max() < 150
    raw = np.exp(-0.5 * ((t - centre - shift[..., None]) / 10.0) ** 2)
    out = unwarp(torch.from_numpy(raw), pos, cam, laser, dt).numpy()
    expect = np.exp(-0.5 * ((t - centre) / 10.0) ** 2)
    np.testing.assert_allclose(out, np.broadcast_to(expect, out.shape), atol=3e-3)
    with pytest.raises(ValueError, match="does not match the wall cube"):
        unwarp(torch.from_numpy(raw), pos[:3], cam, laser, dt)


def test_wall_frames_round_trip_and_orientation():
    wall = torch.zeros(16, 16, 3)
    wall[12, 3, 1] = 1.0                                                  # x index 12 (right), y index 3 (low)
    frames = wall_to_frames(wall)
    r, c = np.unravel_index(int(frames[1].argmax()), (16, 16))
    assert (r, c) == (12, 12)                                             # right and low in the image
    assert torch.equal(frames_to_wall(frames), wall)
    assert np.array_equal(frames_to_wall(wall_to_frames(wall.numpy())), wall.numpy())


def test_nlos_geometry_samples_0_180_by_camera_turns():
    for n in (7, 14, 21, 28):
        g = nlos_geometry(n, 32)
        assert g.n_views == n
        np.testing.assert_allclose(np.sort(np.asarray(g.angles_deg)), 180.0 * np.arange(n) / n, atol=1e-9)
        assert g.resampling
    with pytest.raises(ValueError, match="multiple of 7"):
        nlos_geometry(10, 32)


def test_measure_poisson_is_seeded_and_scaled():
    g = nlos_geometry(14, 16)
    wall = torch.rand(16, 16, 5, dtype=torch.float64)
    y1, s1 = measure(g, wall, 200.0, torch.Generator().manual_seed(4))
    y2, _ = measure(g, wall, 200.0, torch.Generator().manual_seed(4))
    assert torch.equal(y1, y2)
    clean = LiftOperator(g).A(wall_to_frames(wall)) * s1
    assert abs(float(clean.max()) - 200.0) < 1e-6
    assert abs(float(y1.sum()) / float(clean.sum()) - 1) < 0.02
    with pytest.raises(ValueError, match="does not match the camera"):
        measure(nlos_geometry(14, 20), wall, 200.0, torch.Generator())


def test_bad_phasor_input():
    with pytest.raises(ValueError, match="behind"):
        VolumeGrid((4, 4, 4), (0.0, 0.0, -0.1), 0.01)
    wall, spacing, origin, grid, setup = _tiny()
    short = PhasorSetup(dt=setup.dt, t0=0.0, laser=setup.laser, wavelength=1.5 * spacing)
    with pytest.raises(ValueError, match="below 2 wall-sample spacings"):
        reconstruct_lattice(wall, spacing, origin, grid, short)
    coarse = PhasorSetup(dt=300e-12, t0=0.0, laser=setup.laser, wavelength=0.12)
    with pytest.raises(ValueError, match="at least 2"):
        reconstruct_lattice(wall, spacing, origin, grid, coarse)
    with pytest.raises(ValueError, match="behind"):
        make_scene("point", -0.2)
    bad = wall.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        reconstruct_lattice(bad, spacing, origin, grid, setup)


def test_voxelize_puts_the_point_in_its_voxel():
    vol = VolumeGrid((5, 6, 7), (-0.03, -0.02, 0.1), 0.01)
    gt = voxelize(make_scene("point", 0.12, offset=(0.0, 0.01)), vol)
    assert gt.shape == (5, 6, 7) and np.unravel_index(gt.argmax(), gt.shape) == (2, 3, 3)


def test_cli_simulate_and_reconstruct(tmp_path, capsys):
    sim = tmp_path / "sim.h5"
    assert lift_main(["nlos", "simulate", "--scene", "point", "--depth", "0.35", "--wall-size", "0.6",
                      "--grid", "16", "--views", "14", "--photons", "500", "--dt", "16",
                      "--output", str(sim)]) == 0
    with h5py.File(sim) as fh:
        t_len = fh["wall"].shape[2]
        assert fh["wall"].shape == (16, 16, t_len) and fh["wall"].dtype == np.float32
        assert fh["hidden"].shape == (16, 16, 16)
        g = json.loads(fh.attrs["geometry"])
        assert fh["measurements"].shape[:2] == (t_len, 14) and len(g["angles_deg"]) == 14
        assert fh.attrs["dt_s"] == pytest.approx(16e-12) and fh["positions"].shape == (16, 16, 3)
    out, png = tmp_path / "hidden.h5", tmp_path / "m.png"
    assert lift_main(["nlos", "reconstruct", "--input", str(sim), "--wall", "fista", "--method", "rsd",
                      "--iterations", "20", "--output", str(out), "--montage", str(png)]) == 0
    with h5py.File(out) as fh:
        vol = np.asarray(fh["volume"])
        assert vol.shape == (16, 16, 16) and fh["mip"].shape == (16, 16)
        assert fh.attrs["method"] == "rsd" and fh.attrs["voxel_size_m"] == pytest.approx(0.6 / 16)
        origin = fh.attrs["origin_m"]
    z = origin[2] + 0.6 / 16 * np.arange(16)
    kz, ky, kx = np.unravel_index(vol.argmax(), vol.shape)
    assert abs(z[kz] - 0.35) <= 0.6 / 16 and {ky, kx} <= {7, 8}           # the point at x = y = 0
    assert png.stat().st_size > 0
    capsys.readouterr()
    # bad input: a wall that is not the simulation's, a non-simulation file; nothing is written
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as fh:
        fh["wall"] = np.zeros((4, 4, 4))
    assert lift_main(["nlos", "reconstruct", "--input", str(bad), "--output", str(tmp_path / "x.h5")]) == 2
    assert "not an NLOS simulation" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()


def test_bad_nlos_mat_without_calibration_fields(tmp_path, capsys):
    from scipy.io import savemat
    path = tmp_path / "nocalib.mat"
    savemat(path, {"image_t": np.ones((8, 64)), "Calib_Res": {"Angle": np.arange(7.0) * 10 + 50,
                                                           "sub_img_cnt": np.arange(7.0) * 8 + 4,
                                                           "Reg_Size": 8.0}})
    assert lift_main(["nlos", "reconstruct", "--input", str(path), "--output", str(tmp_path / "h.h5")]) == 2
    err = capsys.readouterr().err
    assert "lacks the NLOS field(s)" in err and "grid_pos" in err
    assert not (tmp_path / "h.h5").exists()


def test_sweep_writes_table_csv_and_plot(tmp_path):
    from lift_dl.nlos.sweep import COLUMNS, sweep, write_sweep
    rows, mips = sweep("letter_T", [7, 14], [50.0, 5000.0], depth=0.3, wall_size=0.6, grid=16, dt=20e-12,
                       iterations=10, progress=False)
    assert len(rows) == 6 and all(set(COLUMNS) == set(r) for r in rows)
    score = {(r["acquisition"], r["views"], r["photons"]): r for r in rows}
    for acq, n in (("PS", 0), ("LIFT", 7), ("LIFT", 14)):
        assert score[(acq, n, 5000.0)]["wall_psnr"] > score[(acq, n, 50.0)]["wall_psnr"]   # more photons help
    assert score[("LIFT", 14, 5000.0)]["wall_psnr"] > score[("LIFT", 7, 5000.0)]["wall_psnr"]  # more views help
    files = write_sweep(tmp_path / "out", rows, mips, "test")
    text = (tmp_path / "out" / "nlos_sweep.csv").read_text().splitlines()
    assert text[0].split(",") == list(COLUMNS) and len(text) == 7
    assert all(Path(f).stat().st_size > 0 for f in files.values())
    with pytest.raises(ValueError, match="multiple of 7"):
        sweep("letter_T", [10], [100.0], grid=16)


def test_template_correlation_finds_the_rendered_letter():
    from lift_dl.nlos.hidden import template_correlation
    from lift_dl.nlos.render import letter_mask
    mip = np.zeros((40, 40))
    mip[8:28, 12:32] = np.flipud(letter_mask("N", 20))                   # y up, as a depth MIP
    own, other = (template_correlation(mip, c, sizes=(16, 20, 24)) for c in "NV")
    assert own["correlation"] > 0.99 and own["size"] == 20 and not own["mirrored"]
    assert other["correlation"] < own["correlation"] - 0.2


DATA = Path(__import__("os").environ.get("LIFT_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "lift-data"))
LETTER_N = DATA / "NLOS" / "raw_data_LetterN.mat"


@pytest.mark.slow
@pytest.mark.skipif(not LETTER_N.is_file(), reason=f"the NLOS captures are not at {DATA} (set LIFT_DATA)")
def test_authors_nlos_capture_reads_and_runs_end_to_end():
    from lift_dl.nlos.capture import correct_polynomial, load_nlos_capture, reconstruct_capture, wall_cube
    cap = load_nlos_capture(LETTER_N)
    assert cap.grid_pos.shape == (125, 125, 3) and cap.receive_delay == 100 and cap.poly is not None
    assert cap.calibration.image_size == 174 and cap.streak.shape == (1016, 1344)
    # the decoded polynomial is a mild correction: a bright column moves by 5-20 pixels (a tilt)
    probe = np.zeros((1016, 1344))
    probe[:, 700] = 1.0
    moved = correct_polynomial(probe, cap.poly)
    cols = (moved * np.arange(1344)).sum(1) / moved.sum(1)
    assert np.all(np.abs(cols[100:900] - 700) < 25)
    cube = wall_cube(cap, iterations=5, rows=(280, 296))
    # the whole streak window: rows 280:296 unwarped, each wall point's series moved by its own delay
    assert cube.shape == (125, 125, 1016) and np.isfinite(cube).all() and cube.max() > 0
    assert np.all(cube[..., 296 + 340:] == 0) and np.any(cube[..., :280] > 0) and np.any(cube[..., 296:] > 0)
    vol, grid, notes = reconstruct_capture(cap, method="rsd", voxel=0.03, shape=(6, 8, 8), depth_start=0.2,
                                           cube=cube)
    assert vol.shape == (6, 8, 8) and np.isfinite(vol).all() and notes["plane_rms_m"] < 0.05
    with pytest.raises(ValueError, match="does not match the wall cube"):
        reconstruct_capture(cap, cube=cube[:100], voxel=0.03, shape=(6, 8, 8))
    with pytest.raises(ValueError, match="time rows 900:2000 are empty or outside"):
        wall_cube(cap, rows=(900, 2000))


def test_capture_wall_frame_follows_the_grid():
    """The wall frame of a capture is pinned to the grid (y against the rows, z away from the
    camera, as the authors' voxels, x = y cross z against the columns), not to the plane's
    principal axes, which turn at random on a square grid."""
    from lift_dl.nlos.capture import wall_frame
    angle = math.radians(25.0)
    ax, ay = np.array([math.cos(angle), math.sin(angle), 0.0]), np.array([-math.sin(angle), math.cos(angle), 0.0])
    r, c = np.meshgrid(np.linspace(-0.5, 0.5, 11), np.linspace(-0.5, 0.5, 11), indexing="ij")
    grid = c[..., None] * ax + r[..., None] * ay + np.array([0.1, 0.0, 0.0])      # (11, 11, 3) on z = 0
    origin, rot = wall_frame(grid, np.array([0.3, 0.2, -1.5]))                 # camera at z < 0
    assert np.allclose(rot @ rot.T, np.eye(3)) and np.isclose(np.linalg.det(rot), 1.0)
    assert np.allclose(rot[2], [0, 0, 1]) and np.allclose(rot[1], -ay) and np.allclose(rot[0], -ax)
    local = (grid - origin) @ rot.T
    assert np.allclose(local[..., 2], 0.0) and np.all(np.diff(local[..., 1], axis=0) < 0)   # rows run down
    assert np.all(np.diff(local[..., 0], axis=1) < 0)


def test_wall_frames_are_cropped_to_the_grid_as_the_authors_do():
    """174 x 174 frames -> the 125 x 125 square inscribed in the disc: MATLAB rows/columns
    26..150 (1-based) about the centre pixel 88; another grid size is refused."""
    from lift_dl.nlos.capture import crop_to_grid
    frames = np.arange(2 * 174 * 174, dtype=np.float32).reshape(2, 174, 174)
    out = crop_to_grid(frames, 125)
    assert out.shape == (2, 125, 125)
    assert np.array_equal(out, frames[:, 25:150, 25:150])
    with pytest.raises(ValueError, match="does not match the 125-pixel crop"):
        crop_to_grid(frames, 124)


@pytest.mark.slow
@pytest.mark.parametrize("letter, other, rows", [("V", "N", (130, 410)), ("N", "V", (200, 480))])
def test_authors_letters_show_their_letter(letter, other, rows):
    """The authors' LetterV and LetterN end to end on their brightest rows (FISTA-TV, cropped
    frames, unwarp over the whole window, fast RSD at 8 mm): each depth MIP correlates better
    with its own letter than with the other, by 0.05 or more."""
    from lift_dl.nlos.capture import load_nlos_capture, reconstruct_capture
    from lift_dl.nlos.hidden import template_correlation
    path = DATA / "NLOS" / f"raw_data_Letter{letter}.mat"
    if not path.is_file():
        pytest.skip(f"the NLOS captures are not at {DATA} (set LIFT_DATA)")
    torch.set_num_threads(1)
    vol, grid, notes = reconstruct_capture(load_nlos_capture(path), method="rsd", voxel=0.008, shape=(36, 90, 90),
                                           depth_start=0.1, iterations=30, rows=rows)
    mip = vol.max(0)
    own, wrong = template_correlation(mip, letter), template_correlation(mip, other)
    assert own["correlation"] > wrong["correlation"] + 0.05, (own, wrong)


def test_capture_rsd_on_a_curved_wall_matches_the_exact_backprojection():
    """The letters' walls curve off their plane by a good part of the wavelength; fast RSD moves
    each series by its height (paraxial) and then agrees with the backprojection, which uses
    the exact 3D wall points: a point in front of a wall that sags 2.4 cm from centre to corner
    (lambda 4 cm)."""
    from lift_dl.nlos.capture import NlosCapture, reconstruct_capture, wall_frame
    g, dt = 32, 4.6e-12
    u = (np.arange(g) - (g - 1) / 2) * 0.01
    r, c = np.meshgrid(u, u, indexing="ij")
    # grid_pos[:, r, c]: x against the columns, y against the rows, the camera at z < 0, sag towards it
    grid_pos = np.stack([-c, -r, -0.5 * (r ** 2 + c ** 2)], -1)
    point, laser, camera = np.array([0.03, -0.02, 0.15]), np.zeros(3), np.array([0.3, 0.0, -1.5])
    delay = 20.0
    tau = (np.linalg.norm(point - laser) + np.linalg.norm(grid_pos - point, axis=-1)) / (C * dt) - delay
    cube = np.exp(-0.5 * ((np.arange(500) - tau[..., None]) / 3.0) ** 2).astype(np.float32)   # unwarped
    cap = NlosCapture(streak=np.zeros((500, 1)), calibration=None, grid_pos=grid_pos, camera=camera, laser=laser,
                      receive_delay=delay, poly=None, dt=dt)
    vols = {m: reconstruct_capture(cap, cube=cube, method=m, voxel=0.01, shape=(10, 16, 16), depth_start=0.1,
                                   wavelength_voxels=4.0) for m in ("rsd", "backprojection")}
    origin, rot = wall_frame(grid_pos, camera)
    local = (point - origin) @ rot.T
    for vol, grid, notes in vols.values():
        z, y, x = grid.axes()
        k = np.unravel_index(int(np.argmax(vol)), vol.shape)
        assert notes["plane_rms_m"] > 0.003
        assert np.allclose([x[k[2]], y[k[1]], z[k[0]]], local, atol=0.01), ([x[k[2]], y[k[1]], z[k[0]]], local)
    a, b = (vols[m][0].ravel() for m in ("rsd", "backprojection"))
    assert np.corrcoef(a, b)[0, 1] >= 0.95
