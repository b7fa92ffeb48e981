"""The numba products of ``lift_dl.spmm`` (A and A^T of float32 CPU batches of 32 frames or more)
against float32 sums in CSR order and MKL's path of ``LiftOperator`` (the one float64, small
batches and strided inputs keep)."""
import numpy as np
import pytest
import torch

from lift_dl import operator, spmm
from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator


def _mkl(monkeypatch):
    """Route every product of the next calls through MKL (as before the numba kernels)."""
    monkeypatch.setattr(operator, "_KERNEL_FRAMES", 1 << 30)


def _layouts(x2d):
    return {"frames_first": x2d, "frames_last": x2d.t().contiguous().t()}


def _csr_order(M, frames):
    """``M @ frames^T`` (rows, T) in float32, every row summed in CSR order with separate
    multiplies and adds (the kernels' order; MKL's too on the machine this was written on)."""
    M = M.tocsr()
    M.sort_indices()
    length = np.diff(M.indptr)
    acc = np.zeros((M.shape[0], frames.shape[0]), np.float32)
    for k in range(int(length.max())):
        live = np.flatnonzero(length > k)
        p = M.indptr[live] + k
        acc[live] += M.data[p].astype(np.float32)[:, None] * frames[:, M.indices[p]].T
    return acc


@pytest.mark.parametrize("frames", [32, 45, 97])            # one block, a tail, several blocks and a tail
@pytest.mark.parametrize("layout", ["frames_first", "frames_last"])
@pytest.mark.parametrize("size", [32, 13])                  # 13: 169 pixels, not whole 16-pixel groups
def test_kernels_sum_in_csr_order(frames, layout, size, monkeypatch):
    """A and A^T through the kernels: bit for bit the CSR-order float32 sums, from either input
    layout, results frames-last; MKL's path agrees to float32 round-off."""
    g = LiftGeometry.preset("lift7_limited", image_size=size, shear=0.3, psf=[0.2, 0.6, 0.2])
    op = LiftOperator(g)
    gen = torch.Generator().manual_seed(frames)
    x2d, y2d = torch.rand(frames, size * size, generator=gen) - 0.3, torch.randn(frames, 7 * g.n_bins, generator=gen)
    x = _layouts(x2d)[layout].reshape(frames, size, size)
    y = _layouts(y2d)[layout].reshape(frames, 7, g.n_bins)
    a, at = op.A(x), op.A_adjoint(y)
    assert a.reshape(frames, -1).t().is_contiguous() and at.reshape(frames, -1).t().is_contiguous()
    assert np.array_equal(a.reshape(frames, -1).t().numpy(), _csr_order(op.matrix, x2d.numpy()))
    assert np.array_equal(at.reshape(frames, -1).t().numpy(), _csr_order(op.matrix.T, y2d.numpy()))
    _mkl(monkeypatch)
    torch.testing.assert_close(op.A(x), a, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(op.A_adjoint(y), at, rtol=1e-6, atol=1e-6)


def test_kernels_run_where_they_should(monkeypatch):
    """float32 batches of >= 32 contiguous frames (either way) take the kernels; fewer frames,
    float64 and strided inputs keep MKL's path (and give the same numbers)."""
    calls = []
    for name in ("scatter", "gather"):
        real = getattr(spmm, name)
        monkeypatch.setattr(spmm, name, lambda *a, _real=real, _name=name: calls.append(_name) or _real(*a))
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    op = LiftOperator(g)
    x = torch.rand(64, 16, 16)
    y = op.A(x)
    op.A_adjoint(y)
    assert sorted(set(calls)) == ["gather", "scatter"]     # one call per part
    calls.clear()
    strided = torch.rand(128, 16, 16)[::2]
    small, double = op.A(x[:31]), op.A(x.double())
    at_strided = op.A_adjoint(torch.rand(64, 7, 2 * g.n_bins)[..., ::2])
    assert calls == []
    np.testing.assert_allclose(small.reshape(31, -1).numpy(), (op.matrix @ x[:31].reshape(31, -1).double().numpy().T).T,
                               rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(op.A(strided), op.A(strided.contiguous()))
    assert at_strided.shape == (64, 16, 16) and double.dtype == torch.float64


def test_kernels_keep_non_finite_values_in_their_frame():
    """The zero-padded frames of a tail block and the other frames of a block take nothing
    from a frame's Inf or NaN; that frame gets them where A (A^T) reaches."""
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    op = LiftOperator(g)
    x = torch.rand(40, 16, 16)
    x[3, 4, 5], x[37, 0, 0] = float("inf"), float("nan")
    a = op.A(x).reshape(40, -1)
    bad = np.zeros(op.matrix.shape[0], bool)
    bad[op.matrix[:, 4 * 16 + 5].nonzero()[0]] = True
    assert torch.isfinite(a[np.r_[0:3, 4:37, 38:40]]).all()
    assert not torch.isfinite(a[3, bad]).any() and torch.isfinite(a[3, ~bad]).all()
    assert torch.isnan(a[37, op.matrix[:, 0].nonzero()[0]]).all()
    y = torch.rand(33, 7, g.n_bins)
    y[32, 2, 10] = float("inf")
    at = op.A_adjoint(y).reshape(33, -1)
    assert torch.isfinite(at[:32]).all() and torch.isinf(at[32]).sum() == op.matrix[2 * g.n_bins + 10].nnz


@pytest.mark.parametrize("kernel", ["scatter", "gather"])
def test_kernels_write_only_their_frames(kernel):
    """A call for frames lo:hi writes out[:, lo:hi] whole (whatever it held: reused output blocks
    are uninitialised) and nothing else, from either input layout."""
    g = LiftGeometry.preset("lift7_limited", image_size=16)
    op = LiftOperator(g)
    M = op.matrix if kernel == "scatter" else op.matrix.T
    At = op.matrix.T.tocsr()
    arrays = At.indptr.astype(np.int32), At.indices.astype(np.int32), At.data.astype(np.float32)
    rng = np.random.default_rng(0)
    frames = rng.random((70, M.shape[1]), dtype=np.float32)
    expected = (M @ frames.T.astype(np.float64))
    for first in (True, False):
        src = frames if first else np.ascontiguousarray(frames.T)
        out = np.full((M.shape[0], 70), np.nan, np.float32)
        getattr(spmm, kernel)(src, first, *arrays, out, 5, 61)
        np.testing.assert_allclose(out[:, 5:61], expected[:, 5:61], rtol=1e-5, atol=1e-5)
        assert np.isnan(out[:, :5]).all() and np.isnan(out[:, 61:]).all()


def test_float32_adjointness_and_fista_unchanged_through_the_kernels(monkeypatch):
    """<Ax, y> = <x, A^T y> to float32 round-off on 64-frame batches; FISTA-TV (32-frame blocks,
    frames-last) gives what it gives with MKL's products (the same bits where MKL sums in CSR
    order without FMA, as on the machine this was written on)."""
    from lift_dl.recon import fista
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    op = LiftOperator(g)
    gen = torch.Generator().manual_seed(1)
    x, y = torch.randn(64, 32, 32, generator=gen), torch.randn(64, 7, g.n_bins, generator=gen)
    ax = op.A(x)
    assert float(((ax * y).sum() - (x * op.A_adjoint(y)).sum()).abs() / (ax.norm() * y.norm())) < 1e-5
    data = op.A(torch.rand(40, 32, 32, generator=gen))
    ours, _ = fista(op, data, max_iter=15, tol=0.0)
    _mkl(monkeypatch)
    theirs, _ = fista(op, data, max_iter=15, tol=0.0)
    torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-6)


def test_kernels_parts_at_any_thread_count():
    """The frames cut into one part per thread (>= 64 frames) gives the same bits at 1, 2 and 3 threads."""
    g = LiftGeometry.preset("lift7_limited", image_size=32)
    op = LiftOperator(g)
    x = torch.rand(150, 32, 32)
    threads = torch.get_num_threads()
    results = []
    try:
        for t in (1, 2, 3):
            torch.set_num_threads(t)
            y = op.A(x)
            results.append((y, op.A_adjoint(y)))
    finally:
        torch.set_num_threads(threads)
    for y, z in results[1:]:
        assert torch.equal(y, results[0][0]) and torch.equal(z, results[0][1])


def test_kernels_refuse_other_dtypes_and_take_int64_indices():
    """float64 arrays fail numba's typing (no silent reinterpretation); int64 CSR indices (a
    matrix of 2**31 non-zeros or more) give the same result as int32."""
    from numba.core.errors import TypingError
    g = LiftGeometry.preset("lift7_limited", image_size=8)
    At = LiftOperator(g).matrix.T.tocsr()
    frames = np.random.default_rng(0).random((33, 64), dtype=np.float32)
    out32, out64 = (np.empty((At.shape[1], 33), np.float32) for _ in range(2))
    spmm.scatter(frames, True, At.indptr.astype(np.int32), At.indices.astype(np.int32), At.data.astype(np.float32),
                 out32, 0, 33)
    spmm.scatter(frames, True, At.indptr, At.indices.astype(np.int64), At.data.astype(np.float32), out64, 0, 33)
    assert np.array_equal(out32, out64)
    with pytest.raises(TypingError):
        spmm.scatter(frames.astype(np.float64), True, At.indptr, At.indices, At.data, out32.astype(np.float64), 0, 33)
