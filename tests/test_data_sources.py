"""Image sources: rasterisers, synthetic digits and garments, real IDX files, mixes."""
import struct

import numpy as np
import pytest
import torch

from lift_dl.data import make_source, structure_stats
from lift_dl.data.digits import draw_digits, render_digits
from lift_dl.data.garments import draw_garments, render_garments
from lift_dl.data.render import display, draw_strokes, fill_polygons, spline_matrix
from lift_dl.data.synthetic import dihedral


# ------------------------------------------------------------------ rasterisers
def test_fill_polygons_area_is_exact_for_axis_aligned_and_slanted_shapes():
    square = torch.tensor([[[3.25, 4.5], [11.75, 4.5], [11.75, 13.0], [3.25, 13.0]]])
    tri = torch.tensor([[[2.0, 2.0], [20.0, 5.0], [6.0, 19.0]]])
    cov = fill_polygons(torch.cat([square, torch.cat([tri, tri[:, -1:]], 1)]), 24, subrows=8)
    assert cov.min() >= 0 and cov.max() <= 1
    assert cov[0].sum().item() == pytest.approx(8.5 * 8.5, abs=1e-4)
    area = 0.5 * abs((20 - 2) * (19 - 2) - (6 - 2) * (5 - 2))
    assert cov[1].sum().item() == pytest.approx(area, rel=2e-3)
    # Non-zero winding: the orientation does not matter.
    assert torch.allclose(fill_polygons(square.flip(1), 24, 8), cov[:1], atol=1e-6)


def test_draw_strokes_line_is_centred_with_width_following_sigma():
    x = torch.linspace(4, 24, 60)
    pts = torch.stack([x, torch.full_like(x, 14.0), torch.zeros_like(x)], -1)[None].repeat(2, 1, 1)
    sigma = torch.tensor([[0.7], [1.4]]).expand(2, 60)
    img = draw_strokes(pts, sigma, 28)
    profile = img[:, :, 14]                                   # across the line at x = 14.5
    assert profile.argmax(1).tolist() == [13, 13] or profile.argmax(1).tolist() == [14, 14]
    assert torch.allclose(profile[:, :14].flip(1)[:, :8], profile[:, 14:][:, :8], atol=0.05)  # symmetric
    widths = profile.sum(1)
    assert widths[1] / widths[0] == pytest.approx(2.0, rel=0.15)
    assert img[:, 14, :2].max() == 0                          # nothing beyond the stroke's ends
    pad = pts.clone()
    pad[..., 2] = -1                                          # padding points draw nothing
    assert draw_strokes(pad, sigma, 28).max() == 0


def test_spline_matrix_interpolates_control_points():
    ctrl = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 1.0], [4.0, 4.0]])
    M = spline_matrix(4, 5)
    pts = M @ ctrl
    assert np.allclose(pts[::5], ctrl)                         # passes through every control point
    assert np.allclose(M.sum(1), 1)                            # affine: translation commutes
    closed = spline_matrix(4, 5, closed=True) @ ctrl
    assert np.allclose(closed[0], closed[-1])


def test_display_identity_and_mass_scaling():
    canvas = torch.rand(3, 28, 28)
    same = display(canvas, 28, torch.ones(3), torch.zeros(3, 2))
    assert torch.allclose(same, canvas, atol=1e-6)
    ones = display(torch.ones(1, 28, 28), 112, torch.tensor([4.0]), torch.zeros(1, 2))
    assert torch.allclose(ones[0, 2:-2, 2:-2], torch.ones(108, 108), atol=1e-6)
    delta = torch.zeros(2, 28, 28)
    delta[:, 9, 17] = 1.0
    big = display(delta, 112, torch.tensor([4.0, 0.5]), torch.zeros(2, 2))
    assert big[0].sum().item() == pytest.approx(16.0, abs=1e-4)   # one canvas pixel = 4 x 4 pixels
    assert big[1].sum().item() == pytest.approx(0.25, abs=1e-4)   # shrinking by 2 keeps the mean
    shifted = display(canvas, 40, torch.ones(3), torch.tensor([[5.0, 7.0]]).repeat(3, 1))
    assert torch.allclose(shifted[:, 7:35, 5:33], canvas, atol=1e-6) and shifted[:, :7].abs().max() == 0


def test_structure_stats_analytic():
    img = np.zeros((2, 10, 10))
    img[0, :, 5:] = 1.0                                       # one vertical step
    s = structure_stats(img[:1])
    assert s["tv_mean"] == pytest.approx(10 / 100)
    assert s["edge_density_mean"] == pytest.approx(20 / 100)   # the two columns beside the step
    assert structure_stats(img[1:])["tv_mean"] == 0
    with pytest.raises(ValueError, match="NaN"):
        structure_stats(np.full((1, 4, 4), np.nan))
    with pytest.raises(ValueError, match="shape"):
        structure_stats(np.zeros((4, 4)))


# -------------------------------------------------------------- synthetic ones
@pytest.mark.parametrize("name", ["mnist_style", "fashion_style", "mix"])
def test_synthetic_sources_shapes_range_classes_and_determinism(name):
    src = make_source(name, 40)
    img, lab = src.sample(160, np.random.default_rng(7))
    assert img.shape == (160, 40, 40) and img.dtype == np.float32 and lab.dtype == np.int64
    assert img.min() >= 0 and img.max() <= 1 and img.max() > 0.9
    assert set(lab.tolist()) == set(range(src.n_classes)) and len(src.class_names) == src.n_classes
    again, lab2 = src.sample(160, np.random.default_rng(7))
    assert np.array_equal(img, again) and np.array_equal(lab, lab2)
    other, _ = src.sample(20, np.random.default_rng(8))
    assert not np.array_equal(img[:20], other)
    assert (img.reshape(160, -1).max(1) > 0.15).all()         # no blank frames


@pytest.mark.parametrize("name", ["mnist_style", "fashion_style"])
def test_display_keeps_the_canvas_inside_its_window(name):
    """The 28-pixel canvas spans display_scale * N, shifted by at most display_shift * N;
    outside that window the frame is dark, as around an image on a monitor."""
    src = make_source(name, 50, display_scale=(0.5, 0.6), display_shift=0.04)
    img, _ = src.sample(40, np.random.default_rng(3))
    half = (0.6 / 2 + 0.04) * 50                              # 17 pixels around the centre
    lo, hi = int(np.floor(25 - half)), int(np.ceil(25 + half))
    outside = np.ones((50, 50), bool)
    outside[lo:hi, lo:hi] = False
    assert img[:, outside].max() == 0 and img[:, ~outside].max() > 0.5


def test_sample_each_depends_on_each_generator_only():
    for name in ("mnist_style", "fashion_style", "mix"):
        src = make_source(name, 32)
        a, la = src.sample_each([np.random.default_rng(s) for s in (1, 2, 3)])
        b, lb = src.sample_each([np.random.default_rng(s) for s in (9, 2)])
        assert np.array_equal(a[1], b[1]) and la[1] == lb[1]
        assert not np.array_equal(a[0], b[0])


def test_digit_canvases_are_mnist_like():
    """MNIST's canvas: digit box 20 px, centre of mass at the centre, mean ink 0.1307."""
    p = draw_digits(600, np.random.default_rng(0))
    c = render_digits(p).numpy()
    s = structure_stats(c)
    assert 0.09 < s["pixel_mean"] < 0.18 and 0.25 < s["pixel_std"] < 0.38
    rows = np.arange(28)
    mass = c.sum((1, 2))
    cy, cx = (c.sum(2) * rows).sum(1) / mass, (c.sum(1) * rows).sum(1) / mass
    assert np.median(np.abs(cy - 13.5)) <= 0.5 and np.median(np.abs(cx - 13.5)) <= 0.5
    ink = c > 0.1
    height = ink.any(2).sum(1)
    width = ink.any(1).sum(1)
    assert np.median(np.maximum(height, width)) == pytest.approx(20, abs=2)
    frame = np.ones((28, 28), bool)
    frame[1:-1, 1:-1] = False
    assert c[:, frame].max() < 0.05                            # strokes are never cut off


def test_each_synthetic_class_is_distinct_and_varied():
    """A nearest-class-mean classifier trained on one set recognises most of a held-out
    set (the classes are what they say), while samples of a class still vary."""
    for draw, render in ((draw_digits, render_digits), (draw_garments, render_garments)):
        train_lab = np.repeat(np.arange(10), 60)
        xtr = render(draw(600, np.random.default_rng(0), labels=train_lab)).reshape(600, -1).numpy()
        means = np.stack([xtr[train_lab == k].mean(0) for k in range(10)])
        test_lab = np.repeat(np.arange(10), 20)
        xte = render(draw(200, np.random.default_rng(1), labels=test_lab)).reshape(200, -1).numpy()
        pred = ((xte[:, None] - means[None]) ** 2).sum(-1).argmin(1)
        assert (pred == test_lab).mean() > 0.6
        spread = np.stack([xtr[train_lab == k].std(0).mean() for k in range(10)])
        assert (spread > 0.05).all()


def test_sources_span_a_range_of_structure():
    d = structure_stats(make_source("mnist_style", 28, display_scale=1, display_shift=0)
                        .sample(400, np.random.default_rng(0))[0])
    f = structure_stats(make_source("fashion_style", 28, display_scale=1, display_shift=0)
                        .sample(400, np.random.default_rng(0))[0])
    for s in (d, f):
        assert s["tv_std"] / s["tv_mean"] > 0.1 and s["edge_density_std"] / s["edge_density_mean"] > 0.1
    assert 0.18 < f["pixel_mean"] < 0.36                     # FashionMNIST: 0.2860
    assert f["pixel_mean"] > d["pixel_mean"]


def test_mix_weights_offsets_and_bad_options():
    mix = make_source("mix", 32, components={"mnist_style": 3, "fashion_style": 1})
    assert (mix.draw(4000, np.random.default_rng(0))["component"] == 0).mean() == pytest.approx(0.75, abs=0.02)
    _, lab = mix.sample(100, np.random.default_rng(0))
    assert lab.min() < 10 <= lab.max()
    assert mix.class_names[10] == "fashion_style:t-shirt/top"
    only = make_source("mix", 32, components=[{"name": "fashion_style", "weight": 1.0},
                                              {"name": "mnist_style", "weight": 0.0}])
    assert (only.draw(200, np.random.default_rng(0))["component"] == 0).all()
    with pytest.raises(ValueError, match="weights"):
        make_source("mix", 32, components={"mnist_style": -1})
    with pytest.raises(ValueError, match="unknown image source 'nope'"):
        make_source("mix", 32, components={"nope": 1})


def test_make_source_errors():
    with pytest.raises(ValueError, match=r"unknown image source 'digits'.*mnist_style"):
        make_source("digits", 32)
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['colour'\]"):
        make_source("mnist_style", 32, colour=1)
    src = make_source("mnist_style", 32)
    for n in (0, -3, 2.5):
        with pytest.raises(ValueError, match="positive integer"):
            src.sample(n, np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        src.sample(2, 0)
    with pytest.raises(ValueError, match="image_size"):
        make_source("fashion_style", 4)
    with pytest.raises(ValueError, match="display_scale"):
        make_source("mnist_style", 32, display_scale=(1.0, 0.5))


def test_static_evaluation_images():
    from skimage.data import shepp_logan_phantom
    from skimage.transform import resize
    img, lab = make_source("shepp_logan", 64).sample(3, np.random.default_rng(0))
    ref = resize(shepp_logan_phantom(), (64, 64), order=1, anti_aliasing=True)
    assert img.shape == (3, 64, 64) and np.allclose(img[2], ref, atol=1e-6) and (lab == 0).all()
    cam, _ = make_source("cameraman", 40).sample(1, np.random.default_rng(0))
    assert cam.shape == (1, 40, 40) and 0.2 < cam.mean() < 0.8


# ------------------------------------------------------------------ real IDX
def _write_idx(folder, prefix, images, labels):
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f"{prefix}-images-idx3-ubyte", "wb") as f:
        f.write(struct.pack(">IIII", 0x803, *images.shape) + images.astype(np.uint8).tobytes())
    with open(folder / f"{prefix}-labels-idx1-ubyte", "wb") as f:
        f.write(struct.pack(">II", 0x801, len(labels)) + labels.astype(np.uint8).tobytes())


def fake_idx(root, kind="MNIST", n_train=24, n_test=6):
    """Tiny IDX files: image i is a flat square of brightness 10 * (label + 1)."""
    for prefix, n in (("train", n_train), ("t10k", n_test)):
        lab = np.arange(n) % 10
        img = np.zeros((n, 28, 28), np.uint8)
        img[:, 8:20, 8:20] = (10 * (lab + 1))[:, None, None]
        _write_idx(root / kind / "raw", prefix, img, lab)
    return root


@pytest.mark.parametrize("name,kind", [("mnist", "MNIST"), ("fashion_mnist", "FashionMNIST")])
def test_real_idx_files_read_through_torchvision(tmp_path, name, kind):
    fake_idx(tmp_path, kind)
    src = make_source(name, 28, root=str(tmp_path), display_scale=1, display_shift=0)
    img, lab = src.sample(10, np.random.default_rng(0))
    assert np.allclose(img[:, 14, 14], 10 * (lab + 1) / 255, atol=1e-6)
    assert len(set(lab.tolist())) > 3
    # Splits keep their images apart: val is the train file's tail, test the t10k file.
    pools = {}
    for split in ("train", "val", "test"):
        s = src.for_split(split)
        pools[split] = set(s.draw(200, np.random.default_rng(0))["index"].tolist())
    assert pools["train"] == set(range(22)) and pools["val"] == {22, 23} and pools["test"] == set(range(6))


def test_sources_name_the_dihedral_transforms_that_keep_their_families(tmp_path):
    """symmetries: transient scenes all 8 (isotropic), garments and the left-right mirror (5), digits and
    fixed images the identity alone; a mix asks each label's component; real FashionMNIST shoes face left."""
    only = lambda *d: np.isin(np.arange(8), d)   # noqa: E731
    mix = make_source("mix", 24, components=[{"name": "transient", "weight": 1}, {"name": "mnist_style", "weight": 1},
                                             {"name": "fashion_style", "weight": 1}])
    sym = mix.symmetries(np.arange(26))                                  # labels 0-5, 6-15, 16-25
    assert sym[:6].all() and (sym[6:16] == only(0)).all() and (sym[16:] == only(0, 5)).all()
    pic = np.arange(12.0).reshape(3, 4)
    assert np.array_equal(dihedral(pic, 5), pic[:, ::-1]) and np.array_equal(dihedral(pic, 7), pic[::-1])
    assert (make_source("shepp_logan", 24).symmetries([0]) == only(0)).all()
    real = make_source("fashion_mnist", 28, root=str(fake_idx(tmp_path, "FashionMNIST")))
    assert real.symmetries(np.arange(10))[:, 5].tolist() == [True] * 5 + [False, True, False, True, False]
    assert (make_source("mnist", 28, root=str(fake_idx(tmp_path))).symmetries([3]) == only(0)).all()
    # a fresh sample of a label's family: a digit for a digit label, a garment for a garment label
    images, labels = mix.sample_like(np.array([7, 20, 2]), [np.random.default_rng(i) for i in range(3)])
    assert images.shape == (3, 24, 24) and 6 <= labels[0] <= 15 and 16 <= labels[1] <= 25 and labels[2] <= 5


def test_real_idx_missing_files_name_the_expected_paths(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"MNIST/raw/train-images-idx3-ubyte.*download=true"):
        make_source("mnist", 28, root=str(tmp_path))
    (tmp_path / "FashionMNIST" / "raw").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="t10k-labels-idx1-ubyte"):
        make_source("fashion_mnist", 28, root=str(tmp_path))


def test_real_idx_corrupt_file_is_a_clear_error(tmp_path):
    fake_idx(tmp_path)
    (tmp_path / "MNIST" / "raw" / "train-images-idx3-ubyte").write_bytes(b"\x00\x00\x08\x03garbage")
    src = make_source("mnist", 28, root=str(tmp_path))
    with pytest.raises(ValueError, match="could not read the mnist IDX files"):
        src.sample(2, np.random.default_rng(0))
