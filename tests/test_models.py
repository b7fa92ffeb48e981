import numpy as np
import pytest
import torch

from lift_dl.geometry import LiftGeometry
from lift_dl.models import DANN, AdjointLayer, UNet
from lift_dl.operator import LiftOperator

G32 = LiftGeometry.preset("lift7_limited", image_size=32)
SMALL = {"depth": 2, "base_width": 4}


def _sino(g=G32, n=3, seed=0):
    x = torch.rand(n, g.image_size, g.image_size, generator=torch.Generator().manual_seed(seed))
    return LiftOperator(g).A(x)


# ----------------------------------------------------------------------------- UNet
@pytest.mark.parametrize("depth,size", [(1, 8), (2, 24), (3, 32)])
def test_unet_shapes_and_gradients(depth, size):
    net = UNet(depth=depth, base_width=4)
    x = torch.randn(2, 1, size, size, requires_grad=True)
    out = net(x)
    assert out.shape == x.shape
    out.square().mean().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())


def test_unet_downscale_folds_pixels_into_channels():
    net = UNet(depth=2, base_width=4, downscale=4)
    assert net.multiple == 16 and net.down[0][0].in_channels == 16 and net.head.out_channels == 16
    x = torch.randn(2, 1, 32, 32, requires_grad=True)
    out = net(x)
    assert out.shape == x.shape
    out.square().mean().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    folded = torch.nn.functional.pixel_unshuffle(x.detach(), 4)
    torch.testing.assert_close(net(folded, folded=True), out.detach())   # same net, folded input
    torch.nn.init.zeros_(net.head.weight)
    torch.nn.init.zeros_(net.head.bias)
    torch.testing.assert_close(net(x), x)          # residual added back at full resolution
    with pytest.raises(ValueError, match="divisible by 16"):
        net(torch.randn(1, 1, 24, 24))


@pytest.mark.parametrize("downscale,channels,residual,stem,head",
                         [(1, 1, True, 3, 1), (4, 1, True, 3, 1), (2, 2, False, 3, 1), (4, 3, True, 1, 1),
                          (2, 1, True, 5, 1), (4, 1, True, 3, 3), (2, 2, False, 1, 5), (1, 1, True, 3, 3)])
@pytest.mark.parametrize("lo,hi", [(6, 6), (5, 6)])
def test_unet_forward_padded_is_pad_forward_crop(downscale, channels, residual, stem, head, lo, hi, one_torch_thread):
    """The padding and the pixel (un)shuffles folded into the first and last layers compute
    what padding, the U-net and cropping compute, to float64 rounding, gradients included,
    for every first- and last-convolution size (``stem_kernel``, ``head_kernel``)."""
    torch.manual_seed(0)
    net = UNet(depth=2, base_width=4, downscale=downscale, in_channels=channels, out_channels=channels,
               residual=residual, stem_kernel=stem, head_kernel=head).double()
    assert net.down[0][0].kernel_size == (stem, stem) and net.head.kernel_size == (head, head)
    net.train()
    net(torch.randn(3, channels, 16 * downscale, 16 * downscale, dtype=torch.float64))  # batch-norm statistics
    for p in net.parameters():
        torch.nn.init.normal_(p, std=0.5)     # no symmetric (zero) bias that could hide a misplaced tap
    size = 4 * downscale * 4 - lo - hi
    x = torch.randn(2, channels, size, size, dtype=torch.float64, requires_grad=True)
    for mode in (net.eval, net.train):
        mode()
        want = net(torch.nn.functional.pad(x, (lo, hi, lo, hi)))[..., lo:lo + size, lo:lo + size]
        got = net.forward_padded(x, lo, hi)
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10)
        gw = torch.autograd.grad(want.square().sum(), [x, net.head.bias, net.head.weight, net.down[0][0].weight])
        gg = torch.autograd.grad(got.square().sum(), [x, net.head.bias, net.head.weight, net.down[0][0].weight])
        for a, b in zip(gg, gw):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match=f"divisible by {net.multiple}"):
        net.forward_padded(x, lo + 1, hi)


def test_unet_stem_and_head_kernel_checks():
    for name in ("stem_kernel", "head_kernel"):
        for bad in (2, 0, 1.5, True):
            with pytest.raises(ValueError, match=name):
                UNet(depth=2, base_width=4, **{name: bad})


def test_unet_head_kernel_reads_the_neighbouring_blocks():
    """A 3 x 3 head at downscale 4: same shapes; an output block depends on the features of the
    blocks around it (a 1 x 1 head: of its own block only); zero weights give the residual identity."""
    for head in (1, 3):
        torch.manual_seed(0)
        net = UNet(depth=2, base_width=4, downscale=4, head_kernel=head).eval()
        assert net.head.weight.shape == (16, 4, head, head)
        x = torch.randn(2, 1, 32, 32, requires_grad=True)
        out = net(x)
        assert out.shape == x.shape
        out.square().mean().backward()
        assert torch.isfinite(net.head.weight.grad).all() and net.head.weight.grad.abs().sum() > 0
        # which blocks of the head's input the output block (3, 3) (pixels 12-15) reads
        h = torch.zeros(1, 4, 8, 8, requires_grad=True)
        g, = torch.autograd.grad(torch.nn.functional.pixel_shuffle(net.head(h), 4)[..., 12:16, 12:16].sum(), h)
        rows, cols = g.abs().sum(dim=(0, 1, 3)).nonzero().flatten(), g.abs().sum(dim=(0, 1, 2)).nonzero().flatten()
        assert rows.tolist() == cols.tolist() == list(range(3 - head // 2, 4 + head // 2))
        torch.nn.init.zeros_(net.head.weight)
        torch.nn.init.zeros_(net.head.bias)
        y = torch.randn(2, 1, 32, 32)
        torch.testing.assert_close(net(y), y)


def test_unet_residual_output_is_input_plus_head():
    net = UNet(depth=2, base_width=4)
    torch.nn.init.zeros_(net.head.weight)
    torch.nn.init.zeros_(net.head.bias)
    x = torch.randn(2, 1, 16, 16)
    torch.testing.assert_close(net(x), x)
    plain = UNet(depth=2, base_width=4, residual=False)
    plain.load_state_dict(net.state_dict())
    assert plain(x).abs().max() == 0


def test_unet_bad_input():
    with pytest.raises(ValueError, match="divisible by 8"):
        UNet(depth=3)(torch.randn(1, 1, 20, 20))
    with pytest.raises(ValueError, match=r"expects \(B, 1, H, W\)"):
        UNet(depth=1)(torch.randn(1, 16, 16))
    with pytest.raises(ValueError, match="depth must be a positive integer"):
        UNet(depth=0)
    with pytest.raises(ValueError, match="in_channels == out_channels"):
        UNet(in_channels=2, out_channels=1)


# --------------------------------------------------------------------- AdjointLayer
def test_adjoint_layer_is_the_calibrated_matched_adjoint():
    layer = AdjointLayer(G32)
    op = LiftOperator(G32)
    y = torch.randn(4, G32.n_views, G32.n_bins)
    torch.testing.assert_close(layer.back_project(y), layer.calibration * op.A_adjoint(y), atol=1e-5, rtol=1e-5)
    # <b(y), x> = c <y, A x>: the layer is the transpose of the projector, not an approximation
    layer64 = layer.double()
    y64, x64 = y.double(), torch.randn(4, 32, 32, dtype=torch.float64)
    lhs = (layer64.back_project(y64) * x64).sum()
    rhs = layer.calibration * (y64 * op.A(x64)).sum()
    assert abs(float(lhs - rhs)) < 1e-6 * float(rhs.abs())
    # calibration: the back-projection of a flat image has mean one
    ones = op.A(torch.ones(32, 32, dtype=torch.float64))[None]
    assert abs(float(layer64.back_project(ones).mean()) - 1.0) < 1e-6


def test_adjoint_layer_sensor_line_equals_sinogram():
    layer = AdjointLayer(G32)
    y = _sino()
    line = G32.sinogram_to_sensor(y)
    assert line.shape == (3, G32.sensor_length)
    z1, s1 = layer(y)
    z2, s2 = layer(line)
    torch.testing.assert_close(z1, z2)
    torch.testing.assert_close(s1, s2)


def test_adjoint_layer_normalisation_removes_photon_level():
    layer = AdjointLayer(G32)
    y = _sino()
    z, s = layer(y)
    assert z.shape == (3, 1, 32, 32) and s.shape == (3, 1, 1, 1)
    torch.testing.assert_close(z.abs().mean(dim=(-2, -1)), torch.ones(3, 1))
    z10, s10 = layer(10 * y)
    torch.testing.assert_close(z10, z)
    torch.testing.assert_close(s10, 10 * s)
    z0, s0 = layer(torch.zeros_like(y))
    assert z0.abs().max() == 0 and s0.abs().max() == 0


def test_learned_view_weights_start_at_one_and_train():
    fixed, learned = AdjointLayer(G32), AdjointLayer(G32, learn_view_weights=True)
    assert list(fixed.parameters()) == []
    y = _sino()
    torch.testing.assert_close(learned(y)[0], fixed(y)[0])
    (learned.back_project(y) * torch.randn(3, 32, 32)).sum().backward()
    assert learned.view_logits.grad.abs().min() > 0


# ----------------------------------------------------------------------------- DANN
def test_dann_shapes_and_scale_equivariance():
    model = DANN(G32, SMALL)
    y = _sino(n=4)
    model.train()
    out = model(y)
    assert out.shape == (4, 32, 32)
    out.mean().backward()
    assert all(p.grad is not None for p in model.parameters())
    model.eval()
    with torch.no_grad():
        ref = model(y)
        torch.testing.assert_close(model(10 * y), 10 * ref, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(model(1e-3 * y), 1e-3 * ref, rtol=1e-4, atol=1e-9)
        assert model(torch.zeros_like(y)).abs().max() == 0
        assert model(y[0]).shape == (32, 32)
        assert model(y.reshape(2, 2, *y.shape[1:])).shape == (2, 2, 32, 32)
        torch.testing.assert_close(model(G32.sinogram_to_sensor(y)), ref)


def test_dann_refuses_other_geometries_input():
    model = DANN(G32, SMALL)
    other = LiftGeometry.preset("lift7_limited", image_size=48)
    with pytest.raises(ValueError, match=r"lift7_limited \(" + G32.fingerprint()):
        model(torch.zeros(2, other.n_views, other.n_bins))
    with pytest.raises(ValueError, match="sensor line"):
        model(torch.zeros(2, 5))
    bad = _sino()
    bad[1, 2, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN or Inf"):
        model(bad)
    with pytest.raises(ValueError, match="floating-point"):
        model(torch.zeros(2, G32.n_views, G32.n_bins, dtype=torch.int64))
    padded = DANN(LiftGeometry.preset("lift7_limited", image_size=36), {"depth": 3})   # padded to 40
    assert padded.padded_size == 40 and padded(torch.zeros(2, 7, padded.geometry.n_bins)).shape == (2, 36, 36)
    with pytest.raises(ValueError, match=r"unknown U-net option\(s\) \['dept'\]"):
        DANN(G32, {"dept": 2})


def test_dann_weights_carry_their_geometry():
    model = DANN(G32, SMALL)
    state = model.state_dict()
    clone = DANN.from_config(model.config())
    clone.load_state_dict(state)
    y = _sino()
    model.eval(), clone.eval()
    torch.testing.assert_close(clone(y), model(y))
    wrong = DANN(LiftGeometry.preset("lift7_full", image_size=32), SMALL)
    with pytest.raises(ValueError, match=f"trained for geometry lift7_limited \\({G32.fingerprint()}\\)"):
        wrong.load_state_dict(state)
    foreign = {k: v for k, v in state.items() if k != "geometry_record"}
    with pytest.raises(ValueError, match="no DANN geometry record"):
        clone.load_state_dict(foreign)


@pytest.mark.parametrize("unet", [SMALL, {**SMALL, "downscale": 4}, {**SMALL, "downscale": 4, "head_kernel": 3}])
def test_dann_exports_to_onnx_with_dynamic_batch(tmp_path, unet):
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = DANN(G32, unet, learn_view_weights=True)
    model.train()
    for _ in range(2):  # non-trivial batch-norm statistics
        model(_sino(n=4, seed=1))
    model.eval()
    path = tmp_path / "dann.onnx"
    y = _sino(n=2)
    torch.onnx.export(model, (y,), str(path), input_names=["y"], output_names=["x"],
                      dynamic_axes={"y": {0: "frames"}, "x": {0: "frames"}}, dynamo=False)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    y5 = _sino(n=5, seed=2)
    out = sess.run(None, {"y": y5.numpy()})[0]
    with torch.no_grad():
        ref = model(y5).numpy()
    assert out.shape == (5, 32, 32)
    assert np.abs(out - ref).max() <= 1e-4


def test_unet_config_fills_options_added_later():
    """Checkpoints written before an option existed still match a model built with its default."""
    from lift_dl.models.dann import unet_config
    old = {"depth": 2, "base_width": 4, "residual": True}
    assert unet_config(old) == DANN(G32, SMALL).config()["unet"] == {**old, "downscale": 1, "stem_kernel": 3,
                                                                          "head_kernel": 1}
    with pytest.raises(ValueError, match="unknown U-net option"):
        unet_config({"widht": 3})
