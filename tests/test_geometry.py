import json
import math

import numpy as np
import pytest
import yaml

from lift_dl.geometry import COS_MIN, LiftGeometry, author_angle_to_theta

PRESETS = ["lift7_limited", "lift7_full", "lift7_dof", "lift7_depth"]


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("n", [16, 64, 129])
def test_presets_any_size(name, n):
    g = LiftGeometry.preset(name, image_size=n)
    assert g.image_size == n and g.n_views == 7
    assert g.view_angles().shape == (7,)
    assert g.bin_centers().shape == (7, g.n_bins)
    # every view covers the image diagonal
    span = np.ptp(g.bin_centers(), axis=1)
    assert np.all(span >= math.sqrt(2) * n)


def test_limited_and_full_angles():
    lim = LiftGeometry.preset("lift7_limited", image_size=32)
    np.testing.assert_allclose(lim.angles_deg, np.linspace(-45, 45, 7))
    full = LiftGeometry.preset("lift7_full", image_size=32)
    np.testing.assert_allclose(full.angles_deg, np.arange(7) * 180 / 7)
    u = LiftGeometry.preset("uniform", image_size=64, n_views=64, angle_range=(0, 180))
    assert u.n_views == 64 and u.angles_deg[-1] < 180
    assert not u.resampling          # views at 87-93 deg: an ideal detector by default
    assert u == LiftGeometry.preset("uniform", image_size=64, n_views=64, angle_range=(0, 180), resampling=False)
    with pytest.raises(ValueError, match="cannot be recorded"):
        LiftGeometry.preset("uniform", image_size=64, n_views=64, angle_range=(0, 180), resampling=True)
    assert LiftGeometry.preset("uniform", image_size=64, n_views=9, angle_range=(-45, 45)).resampling
    assert full.resampling           # 7 views over [0, 180): the nearest to 90 deg is 77 deg


def test_author_angles_mapping():
    g = LiftGeometry.preset("lift7_dof", image_size=180)
    np.testing.assert_allclose(g.angles_deg, [a - 90 for a in (49.4, 60.6, 77.0, 87.1, 97.6, 113.2, 135.0)])
    assert author_angle_to_theta(90.0) == 0.0


def test_bin_centers_resampling_factor():
    g = LiftGeometry.preset("lift7_limited", image_size=32, n_bins=11)
    t = g.bin_centers()
    # sensor pitch projected onto t is cos(theta) * pitch (Supplementary Eq. 5)
    np.testing.assert_allclose(np.diff(t, axis=1), np.cos(g.view_angles())[:, None] * np.ones((1, 10)))
    np.testing.assert_allclose(t[:, 5], 0.0, atol=1e-12)
    off = LiftGeometry.preset("lift7_limited", image_size=32, n_bins=11, resampling=False)
    np.testing.assert_allclose(np.diff(off.bin_centers(), axis=1), 1.0)


def test_shift_and_shear_move_bins():
    base = LiftGeometry.preset("lift7_limited", image_size=32, n_bins=11, resampling=False)
    g = LiftGeometry.preset("lift7_limited", image_size=32, n_bins=11, resampling=False,
                            shifts=[1.5, 0, 0, 0, 0, 0, -2], shear=0.5)
    d = g.bin_centers() - base.bin_centers()
    expected = -(np.array([1.5, 0, 0, 0, 0, 0, -2]) + 0.5 * np.asarray(g.lenslet_positions))
    np.testing.assert_allclose(d, expected[:, None] * np.ones((1, 11)))


def test_point_bins_inverts_bin_centers():
    """A point at t = bin_centers[v, b] along view v's direction lies in bin b of that view,
    with resampling, misalignment shifts and a shear."""
    g = LiftGeometry.preset("lift7_limited", image_size=32, n_bins=11,
                            shifts=[1.5, 0, 0, 0.25, 0, 0, -2], shear=0.5)
    th, t = g.view_angles(), g.bin_centers()                                     # (V,), (V, B)
    b = g.point_bins(t * np.cos(th)[:, None], t * np.sin(th)[:, None])           # (V, B, V)
    views = np.arange(g.n_views)
    np.testing.assert_allclose(b[views, :, views], np.broadcast_to(np.arange(11.0), (g.n_views, 11)), atol=1e-12)


def test_dove_prism_and_rotation():
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    d = g.with_dove_prism()
    assert d.n_views == 14
    np.testing.assert_allclose(d.angles_deg[7:], np.array(g.angles_deg) + 90)
    # the lenslets keep their angle to the sensor: same resampling factor
    np.testing.assert_allclose(d.bin_spacing()[7:], g.bin_spacing())
    r = g.with_rotations(3)
    assert r.n_views == 21
    np.testing.assert_allclose(r.angles_deg[14:], np.array(g.angles_deg) + 120)


@pytest.mark.parametrize("name", PRESETS)
def test_roundtrip_dict_json_yaml(name):
    g = LiftGeometry.preset(name, image_size=48, shifts=[0.1] * 7, psf=[0.25, 0.5, 0.25], shear=0.3)
    for h in (LiftGeometry.from_dict(g.to_dict()), LiftGeometry.from_json(g.to_json()),
              LiftGeometry.from_yaml(g.to_yaml())):
        assert h == g and h.fingerprint() == g.fingerprint()
    json.dumps(g.to_dict())  # plain types only
    yaml.safe_dump(g.to_dict())


def test_fingerprint_stable_and_sensitive():
    g = LiftGeometry.preset("lift7_limited", image_size=64)
    assert g.fingerprint() == LiftGeometry.preset("lift7_limited", image_size=64).fingerprint()
    assert len(g.fingerprint()) == 16
    others = [LiftGeometry.preset("lift7_limited", image_size=65),
              LiftGeometry.preset("lift7_full", image_size=64),
              LiftGeometry.preset("lift7_limited", image_size=64, resampling=False),
              LiftGeometry.preset("lift7_limited", image_size=64, shear=0.1)]
    assert len({o.fingerprint() for o in others} | {g.fingerprint()}) == 5


def test_from_config_transform():
    g = LiftGeometry.from_dict({"preset": "lift7_limited", "image_size": 32, "transform": "dove"})
    assert g.n_views == 14
    g = LiftGeometry.from_dict({"preset": "uniform", "image_size": 32, "n_views": 5,
                                "angle_range": [0, 180], "rotations": 2})
    assert g.n_views == 10
    with pytest.raises(ValueError, match="unknown geometry transform"):
        LiftGeometry.from_dict({"preset": "lift7_limited", "transform": "mirror"})
    with pytest.raises(ValueError, match="unknown geometry field"):
        LiftGeometry.from_dict({"image_size": 32, "angles_deg": [0], "colour": 3})


@pytest.mark.parametrize("kwargs,match", [
    (dict(image_size=4, angles_deg=[0.0]), "image_size must be >= 8"),
    (dict(image_size=32, angles_deg=[]), "at least one view"),
    (dict(image_size=32, angles_deg=[0.0, float("nan")]), "finite"),
    (dict(image_size=32, angles_deg=[0.0], shifts=[float("inf")]), "finite"),
    (dict(image_size=32, angles_deg=[0.0], pixel_pitch=0.0), "pixel_pitch"),
    (dict(image_size=32, angles_deg=[0.0, 10.0], shifts=[1.0]), "one per view"),
    (dict(image_size=32, angles_deg=[0.0], psf=[[0.5, 0.5]]), "odd taps"),
    (dict(image_size=32, angles_deg=[89.0]), "cannot be recorded"),
])
def test_refuses_bad_geometry(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LiftGeometry(**kwargs)


def test_cos_bound_edges():
    limit = math.degrees(math.acos(COS_MIN))
    LiftGeometry(image_size=16, angles_deg=[limit - 0.01])          # just inside: fine
    with pytest.raises(ValueError, match="cannot be recorded"):
        LiftGeometry(image_size=16, angles_deg=[-(limit + 0.01)])
    LiftGeometry(image_size=16, angles_deg=[90.0], resampling=False)  # ideal detector: any angle


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown geometry preset 'lift9'"):
        LiftGeometry.preset("lift9")


def test_sensor_layout_roundtrip_and_transpose():
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    rng = np.random.default_rng(0)
    sino = rng.standard_normal((3, g.n_views, g.n_bins))
    line = g.sinogram_to_sensor(sino)
    assert line.shape == (3, g.sensor_length) == (3, 7 * g.n_bins)
    np.testing.assert_allclose(g.sensor_to_sinogram(line), sino)
    # fractional centres: the two maps stay exact transposes
    h = LiftGeometry(image_size=16, angles_deg=[-20.0, 0.0, 20.0], n_bins=30,
                     sensor_centers=[20.3, 55.0, 88.75], sensor_length=110)
    line = rng.standard_normal((2, 110))
    sino = rng.standard_normal((2, 3, 30))
    lhs = (h.sensor_to_sinogram(line) * sino).sum()
    rhs = (line * h.sinogram_to_sensor(sino)).sum()
    assert abs(lhs - rhs) < 1e-10 * abs(lhs)
    with pytest.raises(ValueError, match="sensor line has 109 pixels"):
        h.sensor_to_sinogram(np.zeros(109))


def test_arrangements_for_ablation():
    make = lambda a: LiftGeometry.from_dict({"preset": "uniform", "image_size": 32, "n_views": 5, "arrangement": a})
    assert make("limited").angles_deg == (-45.0, -22.5, 0.0, 22.5, 45.0)
    np.testing.assert_allclose(make("full").angles_deg, np.arange(5) * 36.0)
    assert make("dove").n_views == 10 and make("rot3").n_views == 15
    with pytest.raises(ValueError, match="unknown arrangement 'half'"):
        make("half")
