import numpy as np
import pytest
import torch

from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator, TiledAdjoint, tiled_adjoint_table
from lift_dl.phantoms import (ellipse_projections, random_ellipses, rasterize_ellipses,
                              shepp_logan_ellipses)


def geometries(n=32):
    base = dict(image_size=n)
    nonideal = dict(shifts=[0.3, -1.2, 0.0, 2.5, -0.7, 0.1, 1.0], psf=[0.1, 0.2, 0.4, 0.2, 0.1], shear=0.35)
    out = []
    for name in ["lift7_limited", "lift7_full", "lift7_dof", "lift7_depth"]:
        out.append(LiftGeometry.preset(name, **base))
        out.append(LiftGeometry.preset(name, **base, **nonideal))
        out.append(LiftGeometry.preset(name, **base, resampling=False, **nonideal))
    lim = LiftGeometry.preset("lift7_limited", **base, **nonideal)
    out += [lim.with_dove_prism(), lim.with_rotations(3),
            LiftGeometry.preset("uniform", image_size=n, n_views=64, angle_range=(0, 180), resampling=False)]
    return out


@pytest.mark.parametrize("g", geometries(), ids=lambda g: f"{g.name}-{g.fingerprint()[:6]}")
def test_adjointness_every_preset(g):
    op = LiftOperator(g)
    assert op.adjointness_error(dtype=torch.float64) < 1e-12
    assert op.adjointness_error(dtype=torch.float32) < 1e-5


@pytest.mark.parametrize("name", ["lift7_limited", "lift7_full"])
@pytest.mark.parametrize("resampling", [True, False])
@pytest.mark.parametrize("phantom", ["shepp_logan", "random0", "random1", "random2"])
def test_analytic_ellipse_projections(name, resampling, phantom):
    n = 128
    g = LiftGeometry.preset(name, image_size=n, resampling=resampling)
    e = shepp_logan_ellipses(n) if phantom == "shepp_logan" else random_ellipses(n, 6, seed=int(phantom[-1]))
    x = torch.from_numpy(rasterize_ellipses(e, n))
    y = LiftOperator(g).A(x).numpy()
    ya = ellipse_projections(e, g)
    assert np.linalg.norm(y - ya) / np.linalg.norm(ya) < 0.04


def test_analytic_with_shift_and_shear():
    # shifts and shear move the bin centres; the analytic reference follows bin_centers()
    g = LiftGeometry.preset("lift7_limited", image_size=128, shifts=[3.0, -2.5, 0, 1, 0, 0, -4], shear=0.8)
    e = random_ellipses(128, 6, seed=5)
    y = LiftOperator(g).A(torch.from_numpy(rasterize_ellipses(e, 128))).numpy()
    ya = ellipse_projections(e, g)
    assert np.linalg.norm(y - ya) / np.linalg.norm(ya) < 0.04


def test_off_centre_point_lands_where_analytic_says():
    # catches sign / flip / offset errors that symmetric phantoms hide
    g = LiftGeometry.preset("lift7_dof", image_size=64)
    e = np.array([[1.0, 6.0, 4.0, 17.0, 9.0, 30.0]])
    y = LiftOperator(g).A(torch.from_numpy(rasterize_ellipses(e, 64, 8))).numpy()
    ya = ellipse_projections(e, g)
    com = (y * np.arange(g.n_bins)).sum(1) / y.sum(1)
    com_a = (ya * np.arange(g.n_bins)).sum(1) / ya.sum(1)
    theta = g.view_angles()
    exact = (17.0 * np.cos(theta) + 9.0 * np.sin(theta)) / g.bin_spacing() + (g.n_bins - 1) / 2
    np.testing.assert_allclose(com, exact, atol=1e-6)      # centroid projects exactly
    np.testing.assert_allclose(com, com_a, atol=0.15)      # sampled analytic profile agrees
    assert np.all(np.abs(com - (g.n_bins - 1) / 2) > 5)  # truly off-centre in every view


def test_mass_is_conserved_per_view():
    g = LiftGeometry.preset("lift7_full", image_size=32)
    x = torch.rand(32, 32, dtype=torch.float64)
    y = LiftOperator(g).A(x)
    per_view = (y * torch.from_numpy(np.abs(g.bin_spacing()))[:, None]).sum(-1)
    np.testing.assert_allclose(per_view.numpy(), float(x.sum()), rtol=1e-12)


def test_psf_is_a_convolution_along_bins():
    psf = [0.05, 0.25, 0.4, 0.2, 0.1]
    g0 = LiftGeometry.preset("lift7_limited", image_size=24)
    g1 = LiftGeometry.preset("lift7_limited", image_size=24, psf=psf)
    x = torch.rand(24, 24, dtype=torch.float64)
    y0, y1 = LiftOperator(g0).A(x).numpy(), LiftOperator(g1).A(x).numpy()
    for v in range(7):
        np.testing.assert_allclose(y1[v], np.convolve(y0[v], psf, mode="same"), atol=1e-12)


def test_integer_shift_rolls_the_projection():
    g0 = LiftGeometry.preset("lift7_limited", image_size=24)
    g1 = LiftGeometry.preset("lift7_limited", image_size=24, shifts=[2, 0, 0, 0, 0, 0, -3])
    x = torch.rand(24, 24, dtype=torch.float64)
    y0, y1 = LiftOperator(g0).A(x), LiftOperator(g1).A(x)
    torch.testing.assert_close(y1[0, 2:], y0[0, :-2])
    torch.testing.assert_close(y1[6, :-3], y0[6, 3:])
    torch.testing.assert_close(y1[3], y0[3])


def test_leading_dims_and_dtypes():
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    op = LiftOperator(g)
    x = torch.rand(2, 3, 16, 16, dtype=torch.float64)
    y = op.A(x)
    assert y.shape == (2, 3, 7, g.n_bins) and y.dtype == torch.float64
    torch.testing.assert_close(y[1, 2], op.A(x[1, 2]))
    y32 = op.A(x.float())
    assert y32.dtype == torch.float32
    torch.testing.assert_close(y32.double(), y, rtol=1e-5, atol=1e-5)
    z = op.A_adjoint(y)
    assert z.shape == x.shape
    big = torch.rand(130, 16, 16, dtype=torch.float64)  # more frames than one cache block
    torch.testing.assert_close(op.A(big)[129], op.A(big[129]))
    torch.testing.assert_close(op.A_adjoint(op.A(big))[70], op.A_adjoint(op.A(big[70])))


@pytest.mark.parametrize("frames", [20, 130])      # one block, and blocks with a remainder
@pytest.mark.parametrize("layout", ["frames_first", "frames_last", "strided"])
def test_any_memory_layout_gives_the_matrix_product(layout, frames):
    """Inputs in any memory layout give M @ x per frame; batched outputs are frames-last
    in memory, so A^T reads A's output as it is."""
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    op = LiftOperator(g)
    base = torch.rand(2 * frames, 256, dtype=torch.float64)
    x2d = {"frames_first": base[:frames], "frames_last": base.t().contiguous().t()[:frames],
           "strided": base[::2]}[layout]
    x = x2d.reshape(frames, 16, 16)
    y = op.A(x)
    np.testing.assert_allclose(y.reshape(frames, -1).numpy(), (op.matrix @ x2d.numpy().T).T, rtol=1e-12, atol=1e-12)
    assert y.reshape(frames, -1).t().is_contiguous()
    z = op.A_adjoint(y)
    np.testing.assert_allclose(z.reshape(frames, -1).numpy(),
                               (op.matrix.T @ y.reshape(frames, -1).numpy().T).T, rtol=1e-12, atol=1e-12)
    assert z.reshape(frames, -1).t().is_contiguous()


def test_large_outputs_reuse_released_blocks_only():
    """Outputs above 32 MB take memory an earlier output released, never a live one's."""
    from lift_dl import operator
    g = LiftGeometry.preset("lift7_limited", image_size=128)
    op = LiftOperator(g)
    y = op.A(torch.rand(520, 128, 128))            # A^T of 520 frames: 34 MB
    first = op.A_adjoint(y)
    expected = (op.matrix.T @ y.reshape(520, -1).numpy().T.astype(np.float64)).T
    np.testing.assert_allclose(first.reshape(520, -1).numpy(), expected, rtol=1e-4, atol=1e-3)
    held = first.data_ptr()
    second = op.A_adjoint(y)                       # first is alive: other memory
    assert second.data_ptr() != held
    torch.testing.assert_close(second, first)
    del first
    assert any(b.data_ptr() == held for b in operator._spare)
    third = op.A_adjoint(2 * y)                    # first's block, released, is reused
    assert third.data_ptr() == held
    torch.testing.assert_close(third, 2 * second)
    assert sum(b.numel() for b in operator._spare) <= operator._SPARE_BYTES


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_product_overwrites_whatever_the_output_holds(dtype):
    """The sparse product writes its result over ``out``'s old contents (reused output
    blocks are uninitialised: NaN and Inf there must not leak in), into a contiguous
    ``out`` and into a strided column slice (the frames cut)."""
    from lift_dl.operator import _product
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    op = LiftOperator(g)
    M = op._mats(torch.device("cpu"), dtype)[0]
    src = torch.rand(256, 5, dtype=dtype)
    expected = op.matrix @ src.double().numpy()
    whole = torch.full((M.shape[0], 5), float("nan"), dtype=dtype)
    wide = torch.full((M.shape[0], 9), float("inf"), dtype=dtype)
    _product(M, src, whole)
    _product(M, src, wide[:, 2:7])
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    np.testing.assert_allclose(whole.double().numpy(), expected, rtol=tol, atol=tol)
    assert torch.equal(wide[:, 2:7], whole)
    assert torch.isinf(wide[:, :2]).all() and torch.isinf(wide[:, 7:]).all()   # only its columns


def test_gradcheck_both_ways():
    g = LiftGeometry.preset("lift7_limited", image_size=8, n_bins=13, psf=[0.25, 0.5, 0.25], shear=0.2)
    op = LiftOperator(g)
    x = torch.rand(2, 8, 8, dtype=torch.float64, requires_grad=True)
    y = torch.rand(2, 7, 13, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(op.A, (x,))
    assert torch.autograd.gradcheck(op.A_adjoint, (y,))
    assert torch.autograd.gradgradcheck(op.A, (x,))


def test_dense_adjoint_matches_sparse():
    g = LiftGeometry.preset("lift7_full", image_size=32, psf=[0.2, 0.6, 0.2], shifts=[0.5] * 7)
    op = LiftOperator(g)
    y = torch.randn(3, 7, g.n_bins, dtype=torch.float64)
    torch.testing.assert_close(op.A_adjoint_dense(y), op.A_adjoint(y), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("size,tile", [(32, 16), (30, 8), (20, 16)])
def test_tiled_adjoint_is_the_transpose_at_any_size(size, tile):
    """Image sizes that are not a multiple of the tile pad and crop correctly."""
    g = LiftGeometry.preset("lift7_limited", image_size=size, shear=0.3, shifts=[0.7, -0.4, 0, 0, 0, 0.2, 1.1])
    op = LiftOperator(g)
    index, weight, windows = tiled_adjoint_table(g, tile)
    side, k = -(-size // tile), int(windows.sum())
    assert windows.shape == (7,) and index.shape == (side * side, k) and weight.shape == (side * side, k, tile * tile)
    assert windows.min() < windows.max()                    # views nearer the tile columns need fewer bins
    assert np.count_nonzero(weight) == op.matrix.nnz        # every entry of A in exactly one block
    y = torch.randn(2, 3, 7, g.n_bins, dtype=torch.float64)
    torch.testing.assert_close(TiledAdjoint(g, tile, torch.float64)(y), op.A_adjoint(y), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("size", [60, 64])                  # 60: tiles overhang the image
def test_tiled_adjoint_leaves_out_tiles_no_pixel_reaches(size):
    """A camera that sees the inscribed disc only (a calibrated capture camera): the corner tiles
    are left out of the gather and the matmul, one zero tile fills them, and the image is still
    A^T's to float64 rounding, also through the frames-last entry with the frames' shape and with
    the constant ``scale`` folded into the blocks."""
    g = LiftGeometry.preset("lift7_depth", image_size=size, support_disc=True, shear=0.3)
    op = LiftOperator(g)
    t = TiledAdjoint(g, dtype=torch.float64)
    assert t.weight.shape[0] - 1 < (-(-size // 8)) ** 2 and float(t.weight[-1].abs().max()) == 0
    y = torch.randn(2, 3, 7, g.n_bins, dtype=torch.float64)
    want = op.A_adjoint(y)
    torch.testing.assert_close(t(y), want, rtol=1e-12, atol=1e-12)
    scaled = TiledAdjoint(g, dtype=torch.float64, scale=0.37)
    columns = y.reshape(-1, 7 * g.n_bins).t()                                   # (V * B, M), frames last
    torch.testing.assert_close(scaled.from_columns(columns, (2, 3)), 0.37 * want, rtol=1e-12, atol=1e-12)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="scale must be a positive number"):
            TiledAdjoint(g, scale=bad)


@pytest.mark.parametrize("size,folds", [(32, (2, 4, 8)), (36, (2, 4))])   # 36: tiles overhang the image
def test_tiled_adjoint_folded_output_is_the_unshuffled_image(size, folds):
    g = LiftGeometry.preset("lift7_full", image_size=size)
    y = torch.randn(3, 7, g.n_bins, dtype=torch.float64)
    image = TiledAdjoint(g, dtype=torch.float64)(y)
    for f in folds:
        folded = TiledAdjoint(g, dtype=torch.float64, fold=f)(y)
        torch.testing.assert_close(folded, torch.nn.functional.pixel_unshuffle(image[:, None], f))
    with pytest.raises(ValueError, match="fold must be a positive divisor"):
        TiledAdjoint(g, fold=5)


def test_dense_adjoint_exports_to_onnx(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    g = LiftGeometry.preset("lift7_depth", image_size=60, support_disc=True)   # not a multiple of the tile,
    op = LiftOperator(g)                                                        # corner tiles left out
    path = tmp_path / "adjoint.onnx"
    y = torch.randn(4, 7, g.n_bins)
    torch.onnx.export(TiledAdjoint(g), (y,), str(path), input_names=["y"], output_names=["x"],
                      dynamic_axes={"y": {0: "frames"}, "x": {0: "frames"}}, dynamo=False)
    import onnx
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    assert "MatMul" in {n.op_type for n in model.graph.node}
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    y2 = torch.randn(9, 7, g.n_bins)
    out = sess.run(None, {"y": y2.numpy()})[0]
    np.testing.assert_allclose(out, op.A_adjoint(y2).numpy(), atol=1e-5, rtol=1e-5)


def test_norm_is_largest_eigenvalue():
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    op = LiftOperator(g)
    A = op.matrix.toarray()
    assert op.norm() == pytest.approx(np.linalg.eigvalsh(A.T @ A)[-1], rel=1e-5)
    assert op.norm() is not None and LiftOperator(g).norm() == op.norm()  # cached per geometry


def test_table_memory_n128_and_n512_works():
    g = LiftGeometry.preset("lift7_limited", image_size=128)
    op = LiftOperator(g)
    x = torch.rand(128, 128)
    op.A_adjoint(op.A(x))
    op.A_adjoint_dense(op.A(x))
    tiled = op._tiled[("cpu", torch.float32)]
    m = op.matrix
    sparse_bytes = 2 * (m.data.nbytes + m.indices.nbytes + m.indptr.nbytes)   # scipy + transpose view
    torch_bytes = sum(t.values().nbytes + t.col_indices().nbytes + t.crow_indices().nbytes
                      for t in op._mats("cpu", torch.float32))
    total = sparse_bytes + torch_bytes + tiled.index.nbytes + tiled.weight.nbytes
    assert total < 50e6, total
    g512 = LiftGeometry.preset("lift7_limited", image_size=512)
    op512 = LiftOperator(g512)
    y = op512.A(torch.ones(512, 512))
    assert torch.isfinite(y).all() and y.shape == (7, g512.n_bins)


def test_bad_inputs():
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    op = LiftOperator(g)
    with pytest.raises(ValueError, match=r"image must end in shape \(16, 16\)"):
        op.A(torch.zeros(15, 16))
    with pytest.raises(ValueError, match="sinogram must end in shape"):
        op.A_adjoint(torch.zeros(7, g.n_bins + 1))
    with pytest.raises(TypeError, match="needs a LiftGeometry"):
        LiftOperator({"image_size": 16})
    assert op.A(torch.ones(16, 16, dtype=torch.int64)).dtype == torch.float32


@pytest.mark.parametrize("layout", ["frames_first", "frames_last"])
@pytest.mark.parametrize("frames", [2, 70, 1100])   # rows cut / frames cut (A of 70 at N=64, A^T of 1100)
def test_parallel_parts_give_the_same_product_at_any_thread_count(layout, frames, monkeypatch):
    """The CPU product cut into parts (rows or frames, one per thread)
    gives M @ x, bit for bit the same at 1, 2 and 3 threads."""
    from lift_dl import operator
    monkeypatch.setattr(operator, "_SHARED_INPUT_BYTES", 1 << 20)   # both paths at small sizes
    monkeypatch.setattr(operator, "_PARALLEL_FRAMES", 2)            # in parts from 2 frames on
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    op = LiftOperator(g)
    base = torch.rand(frames, 1024, dtype=torch.float64)
    x2d = base if layout == "frames_first" else base.t().contiguous().t()
    y2d = torch.rand(frames, 7 * g.n_bins, dtype=torch.float64)
    y2d = y2d if layout == "frames_first" else y2d.t().contiguous().t()
    threads = torch.get_num_threads()
    results = []
    try:
        for t in (1, 2, 3):
            torch.set_num_threads(t)
            results.append((op.A(x2d.reshape(frames, 32, 32)), op.A_adjoint(y2d.reshape(frames, 7, g.n_bins))))
            assert torch.get_num_threads() == t
    finally:
        torch.set_num_threads(threads)
    a, at = results[0]
    np.testing.assert_allclose(a.reshape(frames, -1).numpy(), (op.matrix @ x2d.numpy().T).T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(at.reshape(frames, -1).numpy(), (op.matrix.T @ y2d.numpy().T).T, rtol=1e-12, atol=1e-12)
    for a2, at2 in results[1:]:
        assert torch.equal(a2, a) and torch.equal(at2, at)
        assert a2.reshape(frames, -1).t().is_contiguous() and at2.reshape(frames, -1).t().is_contiguous()


def test_parallel_parts_keep_thread_settings_modes_and_fork():
    """The worker threads leave the caller's thread count (and new threads' default) as it
    was, follow inference mode, and a forked child makes its own pool (the parent's threads
    are not in it) instead of waiting on it forever."""
    import multiprocessing
    import threading
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    op = LiftOperator(g)
    x = torch.rand(70, 16, 16)                     # at least 64 frames: in parts
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        y = op.A(x)
        assert torch.get_num_threads() == 2
        from lift_dl.operator import _workers     # its threads run one OpenMP / MKL thread each
        assert [f.result() for f in [_workers(2).submit(torch.get_num_threads) for _ in range(4)]] == [1] * 4
        seen = []
        t = threading.Thread(target=lambda: seen.append(torch.get_num_threads()))
        t.start()
        t.join()
        assert seen == [2]
        with torch.inference_mode():
            yi = op.A(x)
        assert yi.is_inference() and torch.equal(yi, y)
        with multiprocessing.get_context("fork").Pool(1) as pool:
            child = pool.apply_async(_child_product, (g, x)).get(timeout=60)
        np.testing.assert_array_equal(child, y.numpy())
    finally:
        torch.set_num_threads(threads)


def _child_product(g, x):
    torch.set_num_threads(2)
    return LiftOperator(g).A(x).numpy().copy()   # a tensor would travel through torch's shared memory


def test_bench_operator_rows_hold_wall_and_cpu_times():
    from lift_dl.bench import bench_operator
    rows = bench_operator(image_size=16, frames=(1, 5), skimage_frames=2, repeat=2)
    assert [r["T"] for r in rows] == [1, 5]
    for r in rows:
        assert r["ours_A_us"] > 0 and r["ours_AT_us"] > 0 and r["ours_cpu_us"] > 0
        assert r["ratio"] == pytest.approx((r["skimage_radon_us"] + r["skimage_iradon_us"])
                                           / (r["ours_A_us"] + r["ours_AT_us"]))


def test_cpu_seconds_counts_the_other_threads():
    """``cpu_seconds`` adds up every thread's CPU time, not only the caller's."""
    import threading
    import time
    from lift_dl.bench import cpu_seconds
    done, spent = threading.Event(), []

    def spin():
        c0 = time.thread_time()
        while time.thread_time() - c0 < 0.05:   # 50 ms of this thread's own CPU
            pass
        spent.append(time.thread_time() - c0)
        done.wait()                              # alive (counted) but idle

    worker = threading.Thread(target=spin)
    c0 = cpu_seconds()
    worker.start()
    while not spent:
        time.sleep(0.005)
    c1 = cpu_seconds()
    c2 = cpu_seconds()
    done.set()
    worker.join()
    assert c1 - c0 >= spent[0]
    assert c2 >= c1                              # never runs backwards while the threads live
