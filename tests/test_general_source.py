"""`source=general`: the broad procedural training distribution (lift_dl/data/general.py)."""
import os

import numpy as np
import pytest
import torch

from lift_dl.data.general import DEFAULT_WEIGHTS, FAMILIES, fbm
from lift_dl.data.sources import GeneralSource, make_source

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_shapes_range_labels_and_determinism():
    s = make_source("general", 32)
    a, la = s.sample(24, np.random.default_rng(3))
    b, lb = s.sample(24, np.random.default_rng(3))
    assert a.shape == (24, 32, 32) and a.dtype == np.float32 and la.dtype == np.int64
    assert a.min() >= 0 and a.max() <= 1 and (a.reshape(24, -1).max(1) > 0).mean() > 0.9
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(la, lb)
    assert not np.array_equal(a, s.sample(24, np.random.default_rng(4))[0])
    assert len(s.class_names) == int(s.offsets[-1]) + s.families["garments"].n_classes


def test_sample_each_depends_on_its_own_generator_only():
    s = GeneralSource(32)
    rngs = lambda seeds: [np.random.default_rng(k) for k in seeds]   # noqa: E731
    many, labels = s.sample_each(rngs(range(12)))
    alone, lab1 = s.sample_each(rngs([5]))
    np.testing.assert_array_equal(many[5], alone[0])
    assert labels[5] == lab1[0]
    np.testing.assert_array_equal(many, s.sample_each(rngs(range(12)))[0])


def test_every_family_appears_with_its_weight():
    s = GeneralSource(32)
    _, labels = s.sample(700, np.random.default_rng(0))
    share = np.bincount(s.family_of(labels), minlength=len(FAMILIES)) / 700
    for k, f in enumerate(FAMILIES):
        p = DEFAULT_WEIGHTS[f]
        assert abs(share[k] - p) < 4 * np.sqrt(p * (1 - p) / 700), (f, share[k], p)
    only = GeneralSource(32, weights={"textures": 1.0, "shapes": 0.0})
    assert (only.family_of(only.sample(20, np.random.default_rng(1))[1]) == FAMILIES.index("textures")).all()


@pytest.mark.parametrize("family", FAMILIES)
def test_each_family_renders_alone(family):
    s = GeneralSource(32, weights={family: 1.0}, contrast=(1.0, 1.0), background_p=0.0, invert=0.0, full_frame=1.0)
    img, labels = s.sample(6, np.random.default_rng(2))
    assert img.shape == (6, 32, 32) and img.min() >= 0 and img.max() <= 1
    assert (s.family_of(labels) == FAMILIES.index(family)).all()
    assert (img.reshape(6, -1).max(1) > 0.05).mean() >= 0.5             # something is drawn
    assert not np.allclose(img[0], img[1])


def test_look_contrast_background_and_whole_frame():
    lit = GeneralSource(32, contrast=(0.5, 0.5), background=(0.2, 0.2), background_p=1.0, full_frame=1.0, invert=0.0)
    img, _ = lit.sample(16, np.random.default_rng(0))
    assert img.max() <= 0.5 + 1e-6 and img.min() >= 0.5 * 0.2 - 1e-6    # the corners are lit
    dark = GeneralSource(32, weights={"fields": 1.0}, background_p=0.0, full_frame=0.0, invert=0.0)
    d, _ = dark.sample(32, np.random.default_rng(0))
    r = np.hypot(*np.meshgrid(np.arange(32) - 15.5, np.arange(32) - 15.5, indexing="ij"))
    # a disc support of radius <= 0.75 N around a point within 0.1 N of the centre
    assert (d[:, r > 0.75 * 32 + 0.1 * 32 * np.sqrt(2) + 1] == 0).all() and (d[:, r < 4] > 0).mean() > 0.5
    inv = GeneralSource(32, weights={"points": 1.0}, invert=1.0, contrast=(1, 1), background_p=0.0, full_frame=1.0)
    assert np.median(inv.sample(8, np.random.default_rng(0))[0]) > 0.9     # dark spots on a bright frame


def test_fbm_spectrum_sets_the_roughness():
    noise = torch.randn(8, 64, 64, generator=torch.Generator().manual_seed(0))
    rough, smooth = fbm(noise, torch.full((8,), 1.0)), fbm(noise, torch.full((8,), 4.0))
    for f in (rough, smooth):
        assert torch.allclose(f.flatten(1).amin(1), torch.zeros(8)) and torch.allclose(f.flatten(1).amax(1), torch.ones(8))
    tv = lambda x: (x.diff(dim=-1).abs().mean() + x.diff(dim=-2).abs().mean()).item()   # noqa: E731
    assert tv(rough) > 4 * tv(smooth)


def test_shapes_are_flat_inside_and_not_ellipses():
    s = GeneralSource(64).families["shapes"]
    p = s.draw(8, np.random.default_rng(0))
    img = s.frames(p)
    # piecewise constant: most pixels sit on one of a few values
    for frame, count in zip(img, p["count"]):
        vals, n = torch.unique((frame * 1000).round(), return_counts=True)
        assert n[n > 20].sum() > 0.85 * frame.numel() and (n > 20).sum() <= 2 ** count + 1
    # a smooth shape, its turn and aspect undone, is no circle: never an ellipse
    xy = s.vertices(p) - torch.from_numpy(p["centre"]).float()[..., None, :] - 32
    c, sn = (torch.from_numpy(f(p["turn"])).float()[..., None] for f in (np.cos, np.sin))
    aspect = torch.from_numpy(p["aspect"]).float()[..., None]
    x, y = (c * xy[..., 0] + sn * xy[..., 1]) / aspect, (-sn * xy[..., 0] + c * xy[..., 1]) * aspect
    r = torch.hypot(x, y)
    smooth = torch.from_numpy(p["smooth"])
    assert (r.amax(-1) / r.amin(-1))[smooth].min() > 1.1


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="unknown general famil"):
        GeneralSource(32, weights={"photos": 1.0})
    with pytest.raises(ValueError, match="full_frame must be a probability"):
        GeneralSource(32, full_frame=1.5)
    with pytest.raises(ValueError, match="contrast and background must lie in"):
        GeneralSource(32, contrast=(0.5, 2.0))
    with pytest.raises(ValueError, match="unknown option"):
        make_source("general", 32, field=0.5)


def test_experiment_lpd_general_builds_training_pairs():
    from hydra import compose, initialize_config_dir

    from lift_dl.data.synthetic import SyntheticPairs
    from lift_dl.geometry import LiftGeometry

    configs = os.path.join(os.path.dirname(__file__), "..", "configs")
    with initialize_config_dir(config_dir=os.path.abspath(configs), version_base=None):
        cfg = compose("train", overrides=["experiment=lpd_general"])
    assert cfg.model.name == "unrolled" and cfg.source.name == "general"
    from lift_dl.train.loop import initialiser_steps
    total = cfg.trainer.max_epochs * cfg.data.n_train // cfg.data.batch_size
    assert (initialiser_steps(cfg, total), total) == (2000, 5000)      # 2000 initialiser + 3000 joint steps
    shares = GeneralSource(32, weights=dict(cfg.source.weights)).options["weights"]
    assert shares["shapes"] == pytest.approx(0.5) and shares["digits"] == pytest.approx(0.1)   # flat shapes doubled
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    ds = SyntheticPairs(g, dict(cfg.source), {"photons": 100}, length=8, seed=0, with_labels=True)
    y, x, lab = ds.batch(range(8))
    assert y.shape == (8, g.n_views, g.n_bins) and x.shape == (8, 32, 32) and torch.isfinite(y).all()
    np.testing.assert_array_equal(x.numpy(), ds.batch(range(8))[1].numpy())


def test_experiment_lpd_general_long_continues_the_recipe_and_needs_its_checkpoint(tmp_path):
    """experiment=lpd_general_long: lpd_general's model with 3 TV stages (at 10 x the rate) and its data,
    3000 joint steps at the recipe's joint rate (5e-4) after a warm-up, fresh pairs (seed 3) on the recipe's
    val/test files (data.seed 0); without trainer.init_from it is refused before any work, naming the key."""
    from hydra import compose, initialize_config_dir

    from lift_dl.train.loop import check_config, initialiser_steps, phase_learning_rate

    configs = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "configs"))
    start = tmp_path / "best.ckpt"
    start.write_bytes(b"")
    with initialize_config_dir(config_dir=configs, version_base=None):
        recipe = compose("train", overrides=["experiment=lpd_general"])
        bare = compose("train", overrides=["experiment=lpd_general_long"])
        cfg = compose("train", overrides=["experiment=lpd_general_long", f"trainer.init_from={start}"])
    assert cfg.source == recipe.source and cfg.trainer.image_loss == "frame_db"
    assert cfg.model.unrolled.tv_stages == 3 and dict(cfg.trainer.lr_ratios) == {"tv_stages": 10}
    recipe.model.unrolled.tv_stages = 3
    assert cfg.model == recipe.model
    total = cfg.trainer.max_epochs * cfg.data.n_train // cfg.data.batch_size
    assert (initialiser_steps(cfg, total), total, cfg.seed, cfg.data.seed) == (0, 3000, 3, 0)
    joint = recipe.optim.optimizer.lr * recipe.trainer.joint_lr_ratio
    assert phase_learning_rate(cfg, cfg.optim.warmup_steps - 1, total) == pytest.approx(joint)
    assert phase_learning_rate(cfg, 0, total) < 0.02 * joint and phase_learning_rate(cfg, total - 1, total) < 1e-9
    check_config(cfg)
    with pytest.raises(ValueError, match="trainer.init_from must be null or an existing checkpoint file, got 'required"):
        check_config(bare)
