"""Noise model, simulation, the HDF5 dataset format, LiftDataset and SyntheticPairs."""
import os

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from lift_dl.data import (DatasetWriter, LiftDataset, NoiseModel, SyntheticPairs, make_source, read_info,
                          simulate, write_dataset)
from lift_dl.data.synthetic import dihedral
from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator

G = LiftGeometry.preset("lift7_limited", image_size=24)


@pytest.fixture(scope="module")
def op():
    return LiftOperator(G)


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


# ---------------------------------------------------------------------- noise
def test_poisson_noise_statistics_match_note_5_2():
    """Constant clean data c at K photons: noisy = Poisson(K) * c / K, so the mean
    stays c and the variance is c^2 / K; read noise adds (c/K)^2 sigma^2."""
    c, K = 2.5, 50.0
    clean = torch.full((400, 7, 30), c, dtype=torch.float64)
    y = NoiseModel(K).apply(clean, gen())
    assert y.mean().item() == pytest.approx(c, rel=0.01)
    assert y.var().item() == pytest.approx(c * c / K, rel=0.03)
    levels = np.unique(np.round(y.numpy() * K / c, 6))
    assert np.allclose(levels, np.round(levels))               # counts are integers in photon units
    r = NoiseModel(K, read_noise=5.0).apply(clean, gen())
    assert r.var().item() == pytest.approx(c * c / K + (c / K) ** 2 * 25, rel=0.03)
    b = NoiseModel(K, background=30.0).apply(clean, gen())
    assert b.mean().item() == pytest.approx(c, rel=0.01)       # background mean removed
    assert b.var().item() == pytest.approx((K + 30) * (c / K) ** 2, rel=0.03)


def test_photon_scale_is_per_sample_and_units_are_kept():
    clean = torch.rand(64, 7, 30, dtype=torch.float64, generator=gen(1)) * torch.logspace(
        -2, 2, 64, dtype=torch.float64)[:, None, None]
    y = NoiseModel(1e6).apply(clean, gen())
    # sample i is scaled to K photons per pixel on average: a pixel of value v has std sqrt(v * mean_i / K)
    sigma = (clean * clean.mean(dim=(1, 2), keepdim=True) / 1e6).sqrt()
    assert torch.all((y - clean).abs() <= 6 * sigma)
    rel = ((y - clean).norm(dim=(1, 2)) / clean.norm(dim=(1, 2)))
    assert rel.max() / rel.min() < 2                           # same SNR whatever the brightness


def test_photon_range_is_drawn_per_sample_log_uniform():
    nm = NoiseModel((10, 1000))
    k = nm.photon_levels(20000, gen()).numpy()
    assert k.min() >= 10 and k.max() <= 1000
    assert np.mean(k < 100) == pytest.approx(0.5, abs=0.02)    # median at the geometric mean
    assert nm.to_dict()["photons"] == [10.0, 1000.0]
    assert NoiseModel.from_dict(nm.to_dict()).photons == (10.0, 1000.0)


def test_noise_is_deterministic_and_noiseless_is_exact():
    clean = torch.rand(4, 7, 30)
    assert torch.equal(NoiseModel(20).apply(clean, gen(3)), NoiseModel(20).apply(clean, gen(3)))
    assert not torch.equal(NoiseModel(20).apply(clean, gen(3)), NoiseModel(20).apply(clean, gen(4)))
    assert torch.equal(NoiseModel(None).apply(clean, gen()), clean)


@pytest.mark.parametrize("kw", [{"photons": 20}, {"photons": (50, 130), "read_noise": 20.0, "view_gain": 0.25},
                                {"photons": (10, 300), "read_noise": 3.0, "background": 2.0, "view_gain": 0.1,
                                 "offset": 8.0, "view_shift": 0.5, "sensor_blur": 0.7}])
def test_apply_each_equals_each_sample_with_its_own_generator_bit_for_bit(kw):
    """The batched form SyntheticPairs uses: every option's draws come from the sample's own generator."""
    clean = torch.rand(5, 7, 30)
    nm = NoiseModel(**kw)
    each = nm.apply_each(clean, [gen(10 + j) for j in range(5)])
    alone = torch.cat([nm.apply(clean[j:j + 1], gen(10 + j)) for j in range(5)])
    assert torch.equal(each, alone)
    assert not torch.equal(each, nm.apply(clean, gen(10)))       # one generator for the batch draws otherwise
    with pytest.raises(ValueError, match="one generator per sample: 4 generators for 5 samples"):
        nm.apply_each(clean, [gen(j) for j in range(4)])


@pytest.mark.parametrize("kw,msg", [
    ({"photons": -5}, "photons must be"), ({"photons": 0}, "photons must be"),
    ({"photons": (100, 10)}, "photons must be"), ({"photons": float("nan")}, "photons must be"),
    ({"photons": 10, "read_noise": -1}, "read_noise"), ({"read_noise": 2.0}, "needs a photon level"),
    ({"photons": 10, "background": float("inf")}, "background"),
])
def test_noise_model_rejects_bad_settings(kw, msg):
    with pytest.raises(ValueError, match=msg):
        NoiseModel(**kw)


def test_noise_apply_rejects_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        NoiseModel(10).apply(torch.tensor([[1.0, float("nan")]]), gen())
    with pytest.raises(ValueError, match="sample axis"):
        NoiseModel(10).apply(torch.ones(5), gen())
    with pytest.raises(ValueError, match="unknown noise option"):
        NoiseModel.from_dict({"photon": 3})


def test_simulate_sinograms_and_sensor_lines(op):
    x = torch.rand(3, 24, 24)
    assert torch.equal(simulate(op, x, None, gen()), op.A(x))
    sino, lines = simulate(op, x.numpy(), NoiseModel(100), gen(), sensor_lines=True)
    assert sino.shape == (3, G.n_views, G.n_bins) and lines.shape == (3, G.sensor_length)
    assert torch.allclose(sino, G.sensor_to_sinogram(lines))
    clean_lines = G.sinogram_to_sensor(op.A(x))
    assert ((lines - clean_lines).norm() / clean_lines.norm()).item() < 0.3
    with pytest.raises(ValueError, match="floating"):
        simulate(op, np.ones((2, 24, 24), np.uint8), None, gen())
    with pytest.raises(ValueError, match=r"\(n, N, N\)"):
        simulate(op, torch.rand(24, 24), None, gen())
    with pytest.raises(ValueError, match="NaN"):
        simulate(op, torch.full((1, 24, 24), float("inf")), None, gen())


# ----------------------------------------------------------------- files
def _arrays(n=10, seed=0):
    rng = np.random.default_rng(seed)
    img = rng.random((n, 24, 24), dtype=np.float32)
    meas = rng.random((n, G.n_views, G.n_bins), dtype=np.float32)
    return img, meas, rng.integers(0, 10, n)


def test_write_and_read_round_trip(tmp_path):
    img, meas, lab = _arrays()
    path = write_dataset(tmp_path / "d.h5", img, meas, lab, G, {"noise": {"photons": 5}, "seed": 3}, split="val")
    info = read_info(path)
    assert info["fingerprint"] == G.fingerprint() and info["geometry"] == G
    assert info["split"] == "val" and info["noise"] == {"photons": 5} and info["seed"] == 3
    assert info["n_samples"] == 10 and info["format_version"] == 1 and not info["has_sensor_lines"]
    with h5py.File(path) as f:
        assert f["images"].chunks == (1, 24, 24) and f["measurements"].chunks == (1, G.n_views, G.n_bins)
        assert f["labels"].dtype == np.int64
    ds = LiftDataset(path, geometry=G, with_labels=True)
    m, x, y = ds[4]
    assert m.dtype == torch.float32 and m.shape == (G.n_views, G.n_bins) and x.shape == (24, 24)
    assert np.array_equal(m.numpy(), meas[4]) and np.array_equal(x.numpy(), img[4]) and y.item() == lab[4]
    assert np.array_equal(ds[-1][1].numpy(), img[-1])
    items = ds.__getitems__([7, 2, 7, 0])                      # unsorted, repeated
    assert [int(t[2]) for t in items] == [lab[7], lab[2], lab[7], lab[0]]
    assert np.array_equal(items[2][1].numpy(), img[7])
    with pytest.raises(IndexError):
        ds[10]
    assert os.stat(path).st_mode & 0o044                      # readable like any other file


def test_dataloader_workers_read_the_file(tmp_path):
    img, meas, lab = _arrays(32)
    path = write_dataset(tmp_path / "d.h5", img, meas, lab, G)
    ds = LiftDataset(path, geometry=G)
    ds[0]                                                     # the parent's open handle must not leak
    seen = torch.cat([x for _, x in DataLoader(ds, batch_size=8, num_workers=2)])
    assert torch.equal(seen, torch.from_numpy(img))


def test_dataset_refuses_another_camera_naming_both_fingerprints(tmp_path):
    img, meas, lab = _arrays()
    path = write_dataset(tmp_path / "d.h5", img, meas, lab, G)
    other = LiftGeometry.preset("lift7_full", image_size=24)
    with pytest.raises(ValueError, match=f"{G.fingerprint()}.*{other.fingerprint()}"):
        LiftDataset(path, geometry=other)


@pytest.mark.parametrize("change,msg", [
    (lambda a: a.update(images=a["images"].astype(np.int32)), "images must be a floating"),
    (lambda a: a.update(labels=a["labels"].astype(np.float32)), "labels must be an integer"),
    (lambda a: a.update(images=a["images"] * 2), r"\[0, 1\]"),
    (lambda a: a["measurements"].__setitem__((0, 0, 0), np.nan), "NaN"),
    (lambda a: a.update(measurements=a["measurements"][:, :3]), "measurements must be"),
    (lambda a: a.update(labels=a["labels"][:4]), "labels must be"),
])
def test_write_rejects_bad_arrays_and_leaves_nothing(tmp_path, change, msg):
    img, meas, lab = _arrays()
    a = {"images": img, "measurements": meas, "labels": lab}
    change(a)
    with pytest.raises(ValueError, match=msg):
        write_dataset(tmp_path / "d.h5", a["images"], a["measurements"], a["labels"], G)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_writes_keep_the_last_good_file(tmp_path):
    img, meas, lab = _arrays()
    path = write_dataset(tmp_path / "d.h5", img, meas, lab, G)
    before = path.read_bytes()
    with pytest.raises(KeyboardInterrupt):
        with DatasetWriter(path, 10, G) as w:
            w.append(img[:5], meas[:5], lab[:5])
            raise KeyboardInterrupt
    with pytest.raises(ValueError, match="5 of 10 samples written"):
        with DatasetWriter(path, 10, G) as w:
            w.append(img[:5], meas[:5], lab[:5])
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["d.h5"]
    with pytest.raises(ValueError, match="at least one sample"):
        DatasetWriter(tmp_path / "e.h5", 0, G)
    with pytest.raises(ValueError, match="do not fit"):
        with DatasetWriter(tmp_path / "e.h5", 3, G) as w:
            w.append(img[:5], meas[:5], lab[:5])
    assert [p.name for p in tmp_path.iterdir()] == ["d.h5"]


def test_corrupt_truncated_and_foreign_files_are_clear_errors(tmp_path):
    img, meas, lab = _arrays()
    good = write_dataset(tmp_path / "d.h5", img, meas, lab, G)
    data = good.read_bytes()
    (tmp_path / "trunc.h5").write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match="corrupt or truncated"):
        LiftDataset(tmp_path / "trunc.h5")
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(ValueError, match="not a readable HDF5"):
        read_info(tmp_path / "text.h5")
    with pytest.raises(FileNotFoundError, match="missing.h5"):
        LiftDataset(tmp_path / "missing.h5")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["images"] = img
    with pytest.raises(ValueError, match=r"missing dataset\(s\) \['measurements', 'labels'\]"):
        read_info(tmp_path / "other.h5")

    def edit(name, fn):
        p = tmp_path / name
        p.write_bytes(data)
        with h5py.File(p, "r+") as f:
            fn(f)
        return p

    p = edit("f64.h5", lambda f: (f.__delitem__("images"), f.create_dataset("images", data=img.astype(np.float64))))
    with pytest.raises(ValueError, match="dtype float64, expected float32"):
        read_info(p)
    p = edit("ver.h5", lambda f: f.attrs.__setitem__("format_version", 99))
    with pytest.raises(ValueError, match="format_version 99"):
        read_info(p)
    p = edit("geo.h5", lambda f: f.attrs.__setitem__("geometry", "{broken"))
    with pytest.raises(ValueError, match="geometry attribute"):
        read_info(p)
    p = edit("shape.h5", lambda f: (f.__delitem__("labels"), f.create_dataset("labels", data=lab[:3])))
    with pytest.raises(ValueError, match=r"'labels' has shape \(3,\)"):
        read_info(p)


# -------------------------------------------------------------- on the fly
def test_synthetic_pairs_are_deterministic_per_index(op):
    ds = SyntheticPairs(G, "mnist_style", NoiseModel(50), length=100, seed=4, with_labels=True)
    m, x, y = ds.batch([3, 17, 3])
    m1, x1, y1 = ds[17]
    assert torch.equal(x[1], x1) and torch.equal(m[1], m1) and y[1] == y1
    assert torch.equal(x[0], x[2]) and torch.equal(m[0], m[2])
    assert not torch.equal(x[0], x[1])
    other = SyntheticPairs(G, make_source("mnist_style", 24), {"photons": 50}, length=100, seed=5)
    assert not torch.equal(other[3][1], x[0])
    ds.set_epoch(1)
    assert not torch.equal(ds[3][1], x[0])
    ds.set_epoch(0)
    assert torch.equal(ds[3][1], x[0])
    clean = SyntheticPairs(G, "fashion_style", None, length=10, seed=0)
    mc, xc = clean.batch([1, 2])
    assert torch.equal(mc, op.A(xc))                           # noiseless: exactly A x
    noisy = ((m[1] - op.A(x[1])).norm() / op.A(x[1]).norm()).item()
    assert 0.01 < noisy < 0.5                                  # 50 photons: a few % noise


def test_synthetic_pairs_in_a_dataloader_match_direct_access():
    ds = SyntheticPairs(G, {"name": "mix"}, NoiseModel(100), length=24, seed=1)
    got = list(DataLoader(ds, batch_size=8, shuffle=False, num_workers=2))
    want = ds.batch(list(range(24)))
    assert torch.equal(torch.cat([b[0] for b in got]), want[0])
    assert torch.equal(torch.cat([b[1] for b in got]), want[1])


def test_scene_reuse_measures_each_scene_under_distinct_dihedral_transforms(op):
    """scene_reuse=4: items 4s..4s+3 show scene s (the scene item s of scene_reuse=1 shows), the first
    as drawn, the others rotated / flipped, each measured as A of its own image with its own noise."""
    plain = SyntheticPairs(G, "mnist_style", None, length=16, seed=2, with_labels=True)
    reuse = SyntheticPairs(G, "mnist_style", None, length=16, seed=2, with_labels=True, scene_reuse=4)
    m, x, lab = reuse.batch(range(16))
    _, scenes, scene_lab = plain.batch(range(4))
    assert torch.equal(m, op.A(x)) and torch.equal(lab, scene_lab.repeat_interleave(4))
    for s in range(4):
        got = [next(d for d in range(8) if torch.equal(x[4 * s + j], torch.from_numpy(dihedral(scenes[s].numpy(), d).copy())))
               for j in range(4)]
        assert got[0] == 0 and len(set(got)) == 4            # as drawn, then three distinct other transforms
    noisy = SyntheticPairs(G, "mnist_style", NoiseModel(50), length=16, seed=2, scene_reuse=4)
    mn, xn = noisy.batch(range(16))
    assert torch.equal(xn, x)
    alone = noisy.batch([6, 13])                             # an item never depends on its batch mates
    assert torch.equal(alone[0], mn[[6, 13]]) and torch.equal(alone[1], xn[[6, 13]])
    assert not torch.equal(mn[0] - m[0], mn[1] - m[1])       # each copy its own noise
    again = SyntheticPairs(G, "mnist_style", NoiseModel(50), length=16, seed=2, scene_reuse=4).batch(range(16))
    assert torch.equal(again[0], mn)                         # a function of the seed
    other = SyntheticPairs(G, "mnist_style", NoiseModel(50), length=16, seed=3, scene_reuse=4).batch(range(16))
    assert not torch.equal(other[1], xn)
    noisy.set_epoch(1)
    assert not torch.equal(noisy.batch([0])[1], xn[:1])


FAMILY_MIX = {"name": "mix", "components": [{"name": "transient", "weight": 0.4}, {"name": "mnist_style", "weight": 0.3},
                                            {"name": "fashion_style", "weight": 0.3}]}   # labels 0-5, 6-15, 16-25


def test_scene_transforms_family_keeps_each_copy_in_its_family(op):
    """scene_transforms="family", scene_reuse=3: a transient scene's copies are three distinct dihedral
    transforms of it (the same ones "all" draws), a garment's the scene, its left-right mirror and a fresh
    garment, a digit's the digit and two fresh digits, each fresh scene a function of (seed, epoch, item)."""
    kw = dict(noise=None, length=96, seed=4, with_labels=True, scene_reuse=3)
    fam = SyntheticPairs(G, FAMILY_MIX, scene_transforms="family", **kw)
    m, x, lab = fam.batch(range(96))
    _, xa, laba = SyntheticPairs(G, FAMILY_MIX, **kw).batch(range(96))      # the default: "all"
    assert torch.equal(m, op.A(x)) and torch.equal(x[0::3], xa[0::3]) and torch.equal(lab[0::3], laba[0::3])
    seen = set()
    for s in range(32):
        first, copies = x[3 * s].numpy(), x[3 * s + 1:3 * s + 3]
        if not first.any():
            continue
        match = [[d for d in range(8) if np.array_equal(c.numpy(), dihedral(first, d))] for c in copies]
        kind = ("transient", "digit", "garment")[int(np.searchsorted([6, 16], int(lab[3 * s]), side="right"))]
        seen.add(kind)
        if kind == "transient":
            assert all(match) and torch.equal(lab[3 * s:3 * s + 3], lab[3 * s].repeat(3))
            assert torch.equal(copies, xa[3 * s + 1:3 * s + 3])     # the transforms "all" draws for it
        elif kind == "garment":
            assert 5 in match[0] and not match[1] and 16 <= lab[3 * s + 2] <= 25
        else:
            assert not match[0] and not match[1] and all(6 <= int(v) <= 15 for v in lab[3 * s + 1:3 * s + 3])
            assert not torch.equal(copies[0], copies[1])
    assert seen == {"transient", "digit", "garment"}
    alone = fam.batch([5, 40, 41])                                       # an item never depends on its batch mates
    assert torch.equal(alone[1], x[[5, 40, 41]]) and torch.equal(alone[2], lab[[5, 40, 41]])
    assert torch.equal(SyntheticPairs(G, FAMILY_MIX, scene_transforms="family", **kw).batch(range(96))[1], x)
    fam.set_epoch(1)
    assert not torch.equal(fam.batch(range(96))[1], x)


def test_dihedral_transforms():
    a = np.arange(12.0).reshape(1, 3, 4)
    assert np.array_equal(dihedral(a, 0), a) and np.array_equal(dihedral(a, 1), np.rot90(a, 1, (-2, -1)))
    assert np.array_equal(dihedral(a, 4), a.transpose(0, 2, 1))
    sq = np.arange(9.0).reshape(3, 3)
    assert len({dihedral(sq, d).tobytes() for d in range(8)}) == 8   # the 8 elements are distinct


def test_synthetic_pairs_errors():
    with pytest.raises(ValueError, match="N=24"):
        SyntheticPairs(G, make_source("mnist_style", 32), None, 10)
    with pytest.raises(ValueError, match="length"):
        SyntheticPairs(G, "mnist_style", None, 0)
    with pytest.raises(ValueError, match="unknown image source"):
        SyntheticPairs(G, "mnist_like", None, 10)
    with pytest.raises(ValueError, match="photons"):
        SyntheticPairs(G, "mnist_style", {"photons": -1}, 10)
    with pytest.raises(IndexError):
        SyntheticPairs(G, "mnist_style", None, 10)[10]
    for bad in (0, 9, True, 1.5):
        with pytest.raises(ValueError, match="scene_reuse must be an integer in 1..8"):
            SyntheticPairs(G, "mnist_style", None, 12, scene_reuse=bad)
    with pytest.raises(ValueError, match="length=10 must be a multiple of scene_reuse=4"):
        SyntheticPairs(G, "mnist_style", None, 10, scene_reuse=4)
    with pytest.raises(ValueError, match=r"scene_transforms must be one of \('all', 'family'\) .*got 'isotropic'"):
        SyntheticPairs(G, "mnist_style", None, 12, scene_reuse=2, scene_transforms="isotropic")
