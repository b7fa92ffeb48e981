"""The LIFT forward model A and its exact transpose A^T.

A is a sparse matrix built once per geometry: every pixel (a unit square) spreads
its value over the bins of every view with its exact footprint, i.e. the pixel's
projected profile (a trapezoid, the convolution of boxes of widths |cos theta| and
|sin theta|) averaged over each bin's width. That is the line integral of the
pixel-constant image averaged across the bin. Misalignment shifts and the refocus
shear move the bin centres; a per-lenslet PSF is a banded matrix applied after the
projection. ``A_adjoint`` uses the transposed matrix, so <Ax, y> = <x, A^T y> holds
to round-off by construction.

Two evaluation paths hold the same numbers:

* sparse CSR matmul (``A``, ``A_adjoint``): fast, batched over any leading dims. Batched
  results are frames-last in memory (like channels_last: logical shape (..., V, B) or
  (..., N, N), the frame index innermost), which is the layout the sparse product reads
  and writes fastest, so A^T of an A (and A of an A^T) reads its input without a copy.
  Such a result is not ``contiguous()``; ``reshape`` works, ``view`` may not. Results
  above 32 MB reuse memory that earlier results released (see ``_output_block``). On CPU
  a batched product runs in one part per torch thread on a pool of worker threads with
  one MKL thread each (see ``LiftOperator._matmul``); float32 batches of 32 frames or more
  run in numba instead (:mod:`lift_dl.spmm`, the same bits at about half the CPU time);
* a block-dense tiled transpose (``A_adjoint_dense``, :class:`TiledAdjoint`): every
  8 x 8 image tile reads only a short window of consecutive bins per view, so A^T is
  one gather of those windows and one batched matmul per tile. It uses gather, matmul
  and reshapes only, exports to ONNX (the DANN's adjoint layer) and is about ten times
  faster there than a per-pixel gather table.
"""
from __future__ import annotations

import itertools
import math
import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache, partial

import numpy as np
import scipy.sparse as sp
import torch
import warnings
from torch import nn

from .geometry import LiftGeometry

_FRAME_BLOCK = 32  # frames per staged block of a large CPU input (the product reads it ~20 times)
_SHARED_INPUT_BYTES = 8 << 20  # CPU inputs up to this size are read whole by every worker (cache-resident)
_PARALLEL_FRAMES = 64  # fewer frames run on the calling thread (FISTA's 32-frame blocks: hand-offs cost more)
_KERNEL_FRAMES = 32  # float32 CPU products of this many frames or more run in numba (lift_dl.spmm: 32-frame blocks)
_POOLED_BYTES = 32 << 20  # outputs this large reuse freed blocks (glibc unmaps them on free)
_SPARE_BYTES = 256 << 20  # at most this much freed output memory is kept for reuse
_TILE = 8  # image tile side (pixels) of the tiled transpose: 8 and 16 run alike, 8 stores half
_NARROW = 1e-6  # a box narrower than this (pixel units) is treated as a delta


def _box3(x: np.ndarray, widths: list[float]) -> np.ndarray:
    """Convolution of unit-area boxes of the given widths, evaluated at x."""
    ws = [w for w in widths if w > _NARROW]
    if not ws:
        raise ValueError("at least one box must have a width")
    ramp = {1: lambda u: (u > 0).astype(u.dtype), 2: lambda u: np.maximum(u, 0.0),
            3: lambda u: 0.5 * np.maximum(u, 0.0) ** 2}[len(ws)]
    total = np.zeros_like(x)
    for signs in np.ndindex(*([2] * len(ws))):
        e = [1 if s == 0 else -1 for s in signs]
        total += math.prod(e) * ramp(x + sum(ei * wi for ei, wi in zip(e, ws)) / 2)
    return total / math.prod(ws)


def projection_matrix(g: LiftGeometry) -> sp.csr_matrix:
    """A as a float64 CSR matrix of shape (views * bins, N * N)."""
    n = g.image_size
    c = np.arange(n) - (n - 1) / 2
    X = np.tile(c, n)                 # pixel j = r * N + c, row-major
    Y = np.repeat(-c, n)
    rows, cols, vals = [], [], []
    spacing, offsets = g.bin_spacing(), g.bin_offsets()
    cb = (g.n_bins - 1) / 2
    for v, theta in enumerate(g.view_angles()):
        ca, sa, dt = abs(math.cos(theta)), abs(math.sin(theta)), float(spacing[v])
        t = X * math.cos(theta) + Y * math.sin(theta)
        beta = t / dt + cb + offsets[v]                     # continuous bin index of pixel j
        half = (ca + sa + abs(dt)) / (2 * abs(dt))          # kernel half-support in bins
        k = np.arange(-int(math.ceil(half)) - 1, int(math.ceil(half)) + 2)
        b = np.floor(beta)[:, None] + k[None, :]
        w = _box3((beta[:, None] - b) * abs(dt), [ca, sa, abs(dt)])
        keep = (w > 0) & (b >= 0) & (b < g.n_bins)
        jj = np.broadcast_to(np.arange(n * n)[:, None], b.shape)
        rows.append(v * g.n_bins + b[keep].astype(np.int64))
        cols.append(jj[keep])
        vals.append(w[keep])
    shape = (g.n_views * g.n_bins, n * n)
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape)
    psf = g.psf_array()
    if psf is not None:
        A = (_psf_matrix(psf, g.n_bins) @ A).tocsr()
    measured, support = g.measured_mask(), g.support_mask()   # M A m: a calibrated camera's masks
    if measured is not None:
        A = (sp.diags(measured.reshape(-1).astype(np.float64)) @ A).tocsr()
    if support is not None:
        A = (A @ sp.diags(support.reshape(-1).astype(np.float64))).tocsr()
    A.eliminate_zeros()
    A.sort_indices()
    return A


def _psf_matrix(psf: np.ndarray, n_bins: int) -> sp.csr_matrix:
    """Block-diagonal 'same' convolution along the bins, one kernel per view."""
    half = psf.shape[1] // 2
    offsets = list(range(-half, half + 1))     # y[b] = sum_d psf[half + d] x[b - d]
    blocks = [sp.diags([np.full(n_bins - abs(k), row[half - k]) for k in offsets], offsets,
                       shape=(n_bins, n_bins)) for row in psf]
    return sp.block_diag(blocks, format="csr")


@lru_cache(maxsize=16)
def _cached_matrix(g: LiftGeometry) -> sp.csr_matrix:
    return projection_matrix(g)


def _frames_last(x2d: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """Copy frames-first (B, cols) into a contiguous (cols, B) ``out`` through a 3-D view:
    torch copies a 2-D transpose on one thread, this on all of them (3x faster on 2 cores)."""
    n, cols = x2d.shape
    inner = math.gcd(cols, 64)
    out.view(cols // inner, inner, n).copy_(x2d.reshape(n, cols // inner, inner).permute(1, 2, 0))
    return out


def frames_last(x: torch.Tensor) -> torch.Tensor:
    """``x`` (F, ...) with the frame index innermost in memory: the layout in which ``A`` and
    ``A_adjoint`` return their batched results and read their input without a copy.
    ``x`` itself when it already is (or F == 1), else one copy; shape unchanged."""
    flat = x.reshape(x.shape[0], -1)
    if flat.t().is_contiguous():
        return x
    return _frames_last(flat, x.new_empty(flat.shape[1], flat.shape[0])).t().reshape(x.shape)


_pools: dict = {}
_pools_lock = threading.Lock()
_thread = threading.local()  # per thread: whether it is a worker, its staging buffer


def _workers(threads: int) -> ThreadPoolExecutor:
    """A pool of ``threads`` threads whose torch ops (MKL's sparse product included) run on one
    OpenMP / MKL thread each, so parts of one product run side by side with no OpenMP team
    waiting on another (torch releases the GIL inside its ops). One pool per process and
    thread count: a forked child makes its own."""
    key = (os.getpid(), threads)
    with _pools_lock:
        pool = _pools.get(key)
        if pool is None:
            ready = threading.Barrier(threads)

            def start():
                _thread.worker = True
                torch.get_num_threads()       # torch's once-per-thread set-up first (it would undo the next)
                torch.set_num_threads(1)      # this thread's OpenMP and MKL only ...
                ready.wait()
            pool = ThreadPoolExecutor(threads, thread_name_prefix="lift-operator")
            for f in [pool.submit(start) for _ in range(threads)]:   # each blocks: one per thread
                f.result()
            torch.set_num_threads(threads)   # ... but it also set the default of new threads: restore
            _pools.clear()
            _pools[key] = pool
    return pool


def _run(parts: list) -> None:
    """Call every function of ``parts``: side by side on the worker pool, or here when only one
    (or when this thread is itself a worker)."""
    if len(parts) == 1 or getattr(_thread, "worker", False):
        for part in parts:
            part()
        return
    inference = torch.is_inference_mode_enabled()   # thread-local: the caller's, for its tensors
    for f in [_workers(len(parts)).submit(_as_caller, part, inference) for part in parts]:
        f.result()


def _as_caller(part, inference: bool) -> None:
    with torch.inference_mode(inference), torch.no_grad():   # out= products: no autograd in parts
        part()


def _split(n: int, parts: int, block: int) -> list[tuple[int, int]]:
    """``range(n)`` cut into at most ``parts`` consecutive non-empty ranges of about equal
    length, whole multiples of ``block`` where a range holds more than one block."""
    per = -(-n // parts)
    if per > block:
        per = -(-per // block) * block
    return [(lo, min(n, lo + per)) for lo in range(0, n, per)]


def _product(M: torch.Tensor, src: torch.Tensor, out: torch.Tensor) -> None:
    """``out = M @ src`` (CPU CSR ``M``, strided ``src`` and ``out``) by MKL straight into ``out``:
    ``addmm`` with ``beta=0`` ignores ``out``'s old values (NaN included). ``torch.mm(..., out=)``
    gives the same bits at 1.3x the CPU time (A^T at T = 1000: 47.5 against 35.6 us per frame)."""
    torch.addmm(out, M, src, beta=0, out=out)


def _staging(numel: int, dtype: torch.dtype) -> torch.Tensor:
    """This thread's reusable flat buffer of at least ``numel`` elements."""
    buf = getattr(_thread, "staging", None)
    if buf is None or buf.dtype != dtype or buf.numel() < numel:
        buf = _thread.staging = torch.empty(numel, dtype=dtype)
    return buf[:numel]


def _row_parts(M: torch.Tensor, parts: int) -> list[tuple[int, int, torch.Tensor]]:
    """CPU CSR ``M`` cut into at most ``parts`` row ranges of about equal non-zeros:
    ``(r0, r1, M[r0:r1])``, the values and column indices shared with ``M``."""
    crow, col, val = M.crow_indices(), M.col_indices(), M.values()
    bounds = np.searchsorted(crow.numpy(), np.linspace(0, int(crow[-1]), parts + 1)[1:-1])
    cuts = sorted({0, M.shape[0], *bounds.tolist()})
    out = []
    for r0, r1 in zip(cuts[:-1], cuts[1:]):
        a, b = int(crow[r0]), int(crow[r1])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "sparse CSR is beta": we use mm only
            out.append((r0, r1, torch.sparse_csr_tensor(crow[r0:r1 + 1] - a, col[a:b], val[a:b],
                                                        size=(r1 - r0, M.shape[1]), check_invariants=False)))
    return out


_spare: list[torch.Tensor] = []
_spare_lock = threading.RLock()  # reentrant: a finalizer may run inside the lock (GC)


def _output_block(rows: int, cols: int, dtype: torch.dtype) -> torch.Tensor:
    """An uninitialised (rows, cols) CPU tensor for a batched result.

    glibc returns every freed block above 32 MB to the kernel, and faulting 65 MB back in
    costs a quarter to a third of a 1000-frame A^T. Such outputs therefore take a block that an
    earlier output has released: the tensor's storage holds a NumPy view of the block,
    and when the last tensor on it dies, the block is free again. Peak memory is
    unchanged; at most 256 MB of freed blocks stay allocated for reuse."""
    nbytes = rows * cols * dtype.itemsize
    if nbytes < _POOLED_BYTES:
        return torch.empty(rows, cols, dtype=dtype)
    with _spare_lock:
        block = next((b for b in _spare if b.numel() == nbytes), None)
        if block is not None:
            _spare.remove(block)
    if block is None:
        block = torch.empty(nbytes, dtype=torch.uint8)   # torch aligns it for vector stores
    handle = block.numpy()                # lives exactly as long as the tensor's storage
    weakref.finalize(handle, _release, block).atexit = False
    return torch.frombuffer(handle, dtype=dtype).view(rows, cols)


def _release(block: torch.Tensor) -> None:
    """Keep a freed output block, newest first, within ``_SPARE_BYTES``."""
    with _spare_lock:
        _spare.insert(0, block)
        while sum(b.numel() for b in _spare) > _SPARE_BYTES:
            _spare.pop()


class _SparseLinear(torch.autograd.Function):
    """y = M x for x (B, cols); the gradient uses the stored transpose."""

    @staticmethod
    def forward(ctx, x, op, transpose):
        ctx.op, ctx.transpose = op, transpose
        return op._matmul(x, transpose)

    @staticmethod
    def backward(ctx, grad):
        return _SparseLinear.apply(grad, ctx.op, not ctx.transpose), None, None


class LiftOperator(nn.Module):
    """Linear LIFT physics: ``A`` (..., N, N) -> (..., views, bins) and its transpose.

    Args:
        geometry: the camera.

    Shape:
        ``A``: (..., N, N) -> (..., V, B); ``A_adjoint``: (..., V, B) -> (..., N, N).
        Leading dims broadcast; float32 and float64 (float16 and bfloat16 are computed in
        float32; complex input is refused); differentiable in both directions.
    """

    def __init__(self, geometry: LiftGeometry):
        """Build (or reuse from a per-process cache) the sparse matrix of ``geometry``."""
        super().__init__()
        if not isinstance(geometry, LiftGeometry):
            raise TypeError(f"LiftOperator needs a LiftGeometry, got {type(geometry).__name__}")
        self.geometry = geometry
        self.matrix = _cached_matrix(geometry)
        self._torch_mats: dict = {}
        self._row_parts: dict = {}
        self._tiled: dict = {}

    # ------------------------------------------------------------- internals
    def _mats(self, device, dtype):
        key = (str(device), dtype)
        if key not in self._torch_mats:
            index = np.int32 if self.matrix.nnz < 2**31 - 1 else np.int64

            def to_torch(m):
                m = m.tocsr()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # "sparse CSR is beta": we use mm only
                    return torch.sparse_csr_tensor(   # int32 indices: MKL's own, no per-call cast
                        torch.from_numpy(m.indptr.astype(index)),
                        torch.from_numpy(m.indices.astype(index)),
                        torch.from_numpy(m.data).to(dtype), size=m.shape, device=device,
                        check_invariants=False)
            self._torch_mats[key] = (to_torch(self.matrix), to_torch(self.matrix.T))
        return self._torch_mats[key]

    def _matmul(self, x2d: torch.Tensor, transpose: bool) -> torch.Tensor:
        """(B, cols) -> (B, rows), returned frames-last in memory (a transposed view of a
        contiguous (rows, B), like channels_last), so one operator's output feeds the next
        with no transpose. On CPU a product of 64 frames or more is cut into
        ``torch.get_num_threads()`` parts that run side by side, one thread each (see
        ``_workers``); fewer frames (FISTA's 32-frame blocks) run here, where hand-offs to the
        workers would cost more than they save on a loaded machine. Either way:

        * an input of at most 8 MB, frames-last or the smaller side (at N=128: A^T of up to
          1150 frames, A of up to 128 frames-last): every part reads all of it frames-last
          (after one 2-D transpose copy if it is frames-first) and writes its own rows of
          the result (one product call: A^T of 1000 frames costs the same written in one
          65 MB call or in 16 MB pieces);
        * a larger input: every part takes whole frames, 32 at a time staged in a contiguous
          (cols, 32) buffer (MKL reading the strided block: 1.8x the CPU time), and writes its columns
          of the result.

        A float32 CPU input of at least 32 frames, contiguous frames-first or frames-last, skips
        both: every part runs :mod:`lift_dl.spmm`'s kernel on its frames (A: ``scatter``, A^T:
        ``gather``, both from A^T's CSR), which gives MKL's bits at about half its CPU time."""
        mats = self._mats(x2d.device, x2d.dtype)
        M = mats[1 if transpose else 0]
        n = x2d.shape[0]
        if n == 1:
            return torch.mv(M, x2d[0])[None]       # one frame: SpMV avoids the matmul set-up
        if x2d.is_cuda:
            return torch.sparse.mm(M, x2d.t()).t()
        rows, cols = M.shape
        out = _output_block(rows, n, x2d.dtype)
        parts = 1 if getattr(_thread, "worker", False) or n < _PARALLEL_FRAMES else max(1, torch.get_num_threads())
        src = x2d.t()                              # (cols, n)
        if (x2d.dtype == torch.float32 and x2d.device.type == "cpu" and n >= _KERNEL_FRAMES
                and (x2d.is_contiguous() or src.is_contiguous())):
            from . import spmm                     # here: numba's import and first compile only when used
            first = x2d.is_contiguous()
            At = mats[1]                           # A^T's CSR: A's columns, A^T's rows
            kernel = partial(spmm.gather if transpose else spmm.scatter, (x2d if first else src).detach().numpy(),
                             first, At.crow_indices().numpy(), At.col_indices().numpy(), At.values().numpy(),
                             out.numpy())
            _run([partial(kernel, lo, hi) for lo, hi in _split(n, parts, spmm.WIDTH)])
            return out.t()
        if cols * n * x2d.element_size() <= _SHARED_INPUT_BYTES and (src.is_contiguous() or cols < rows):
            src = src.contiguous()                 # a 2-D transpose copy if frames-first
            key = (x2d.dtype, transpose, parts)
            if key not in self._row_parts:
                self._row_parts[key] = _row_parts(M, parts)
            _run([partial(_product, piece, src, out[r0:r1]) for r0, r1, piece in self._row_parts[key]])
        else:
            def frames(lo: int, hi: int) -> None:
                for i in range(lo, hi, _FRAME_BLOCK):
                    k = min(_FRAME_BLOCK, hi - i)
                    block = _staging(cols * k, x2d.dtype).view(cols, k).copy_(src[:, i:i + k])
                    _product(M, block, out[:, i:i + k])
            _run([partial(frames, lo, hi) for lo, hi in _split(n, parts, _FRAME_BLOCK)])
        return out.t()

    def _check(self, x: torch.Tensor, tail: tuple[int, ...], what: str) -> torch.Tensor:
        if not isinstance(x, torch.Tensor):
            x = torch.as_tensor(x)
        if x.dim() < len(tail) or tuple(x.shape[-len(tail):]) != tail:
            raise ValueError(f"{what} must end in shape {tail} for geometry "
                             f"{self.geometry.name} ({self.geometry.fingerprint()}), got {tuple(x.shape)}")
        from .recon._checks import as_float_tensor  # here: lift_dl.recon imports this module
        return as_float_tensor(x, what)  # float16/bfloat16 computed in float32, complex refused

    # ---------------------------------------------------------------- public
    @property
    def image_shape(self) -> tuple[int, int]:
        return (self.geometry.image_size, self.geometry.image_size)

    @property
    def data_shape(self) -> tuple[int, int]:
        return (self.geometry.n_views, self.geometry.n_bins)

    def A(self, x: torch.Tensor) -> torch.Tensor:
        """Project images (..., N, N) to sinograms (..., views, bins)."""
        x = self._check(x, self.image_shape, "image")
        lead = x.shape[:-2]
        y = _SparseLinear.apply(x.reshape(-1, x.shape[-1] * x.shape[-2]), self, False)
        return y.reshape(*lead, *self.data_shape)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:
        """Back-project sinograms (..., views, bins) to images (..., N, N), exact A^T."""
        y = self._check(y, self.data_shape, "sinogram")
        lead = y.shape[:-2]
        x = _SparseLinear.apply(y.reshape(-1, y.shape[-1] * y.shape[-2]), self, True)
        return x.reshape(*lead, *self.image_shape)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.A(x)

    def A_adjoint_dense(self, y: torch.Tensor) -> torch.Tensor:
        """Same as ``A_adjoint`` through :class:`TiledAdjoint` (ONNX-exportable ops only)."""
        y = self._check(y, self.data_shape, "sinogram")
        key = (str(y.device), y.dtype)
        if key not in self._tiled:
            self._tiled[key] = TiledAdjoint(self.geometry, dtype=y.dtype).to(y.device)
        return self._tiled[key](y)

    def norm(self, max_iter: int = 200, tol: float = 1e-7) -> float:
        """Largest eigenvalue of A^T A (the Lipschitz constant of the data term's
        gradient), by power iteration in float64; cached per geometry."""
        return _operator_norm(self.geometry, max_iter, tol)

    def adjointness_error(self, batch: int = 4, dtype=torch.float64, seed: int = 0) -> float:
        """|<Ax,y> - <x,A^T y>| / (|Ax| |y|) for random x, y."""
        gen = torch.Generator().manual_seed(seed)
        x = torch.randn(batch, *self.image_shape, generator=gen, dtype=dtype)
        y = torch.randn(batch, *self.data_shape, generator=gen, dtype=dtype)
        ax = self.A(x)
        lhs, rhs = (ax * y).sum(), (x * self.A_adjoint(y)).sum()
        return float((lhs - rhs).abs() / (ax.norm() * y.norm()))

    def extra_repr(self) -> str:
        g = self.geometry
        return (f"{g.name}: N={g.image_size}, views={g.n_views}, bins={g.n_bins}, "
                f"nnz={self.matrix.nnz}, fingerprint={g.fingerprint()}")


def tiled_adjoint_table(g: LiftGeometry, tile: int = _TILE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A^T of ``g`` cut into image tiles of ``tile x tile`` pixels.

    Returns ``(index, weight, windows)``: ``windows`` (V,) int64 the window length of every
    view (the most consecutive bins one tile's pixels touch in it: views whose rays run
    near the tiles' columns need fewer), K = ``windows.sum()``; ``index`` (tiles, K) int64
    holds, per tile, the flat sinogram positions of its window in every view, view after
    view; ``weight`` (tiles, K, tile * tile) float64 holds the matching block of A^T. Tiles
    run row-major over the image padded to a multiple of ``tile``; pixels of the padding
    have zero weight.
    """
    A = _cached_matrix(g).tocoo()
    n, V, B = g.image_size, g.n_views, g.n_bins
    per_side = -(-n // tile)
    r, c = A.col // n, A.col % n
    tile_id = (r // tile) * per_side + c // tile
    pixel = (r % tile) * tile + c % tile
    view, b = A.row // B, A.row % B
    key = tile_id * V + view
    lo = np.full(per_side * per_side * V, B, np.int64)
    hi = np.full(per_side * per_side * V, -1, np.int64)
    np.minimum.at(lo, key, b)
    np.maximum.at(hi, key, b)
    windows = np.maximum((hi - lo).reshape(-1, V).max(0) + 1, 1)
    first = np.concatenate([[0], np.cumsum(windows)[:-1]])          # a view's first column in K
    start = np.clip(np.where(hi < 0, 0, lo), 0, B - np.tile(windows, per_side * per_side))   # inside the view
    index = np.concatenate([v * B + start.reshape(-1, V)[:, v:v + 1] + np.arange(windows[v]) for v in range(V)], 1)
    weight = np.zeros((per_side * per_side, int(windows.sum()), tile * tile))
    weight[tile_id, first[view] + (b - start[key]), pixel] = A.data
    return index, weight, windows


def _as(weight: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``weight`` in ``x``'s dtype, the tensor itself when it already is: an exported graph
    that uses it K times then holds one initializer, not K cast copies."""
    return weight if weight.dtype == x.dtype else weight.to(x.dtype)


class TiledAdjoint(nn.Module):
    """Exact ``A^T`` as a gather of bin windows and one batched matmul per image tile.

    Frames ride along the last axis inside (the small sinogram is transposed, not the
    gathered windows). Tiles that no pixel's footprint reaches (the corners outside the
    lenslets' disc) are left out of the gather and the matmul; one gather of the tiles' pixel
    rows (``tile`` pixels x all frames each) puts them in image order, leaving the padding rows
    out (rows of the one all-zero tile kept fill the left-out tiles), and one 2-D transpose
    brings the frames to the front. With ``fold=f`` the output is the pixel-unshuffled image
    (what the U-net of a DANN with ``downscale=f`` takes): where the tiles cover the image
    exactly the blocks' rows are stored in that order and one reshuffle with runs of
    ``tile / fold`` pixels places them, so it costs nothing extra.

    Args:
        geometry: the camera.
        tile: tile side in pixels.
        dtype: dtype of the stored blocks.
        fold: pixel-unshuffle factor of the output (1: the image).
        scale: a constant the blocks are multiplied by (``scale * A^T``, no pass over the output).

    Shape:
        (..., V, B) -> (..., N, N); with ``fold=f > 1``: (M, f*f, N/f, N/f), M = frames.
    """

    def __init__(self, geometry: LiftGeometry, tile: int = _TILE, dtype=torch.float32, fold: int = 1,
                 scale: float = 1.0):
        super().__init__()
        n, t, f = geometry.image_size, int(tile), int(fold)
        if f < 1 or n % f:
            raise ValueError(f"fold must be a positive divisor of the image size {n}, got {fold}")
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number, got {scale}")
        index, weight, _ = tiled_adjoint_table(geometry, t)
        weight = weight * float(scale)
        # Blocks are built in the fold order when the tiles cover the image exactly;
        # otherwise as plain tiles, cropped and unshuffled after.
        self.block_fold = f if n % t == 0 and t % f == 0 else 1
        k = t // self.block_fold
        tiles, window = weight.shape[:2]
        rows = weight.reshape(tiles, window, k, self.block_fold, k, self.block_fold)   # row = i*f + a, col = j*f + b
        rows = rows.transpose(0, 3, 5, 2, 4, 1).reshape(tiles, t * t, window)          # rows in (a, b, i, j) order
        if self.block_fold == 1:
            side = -(-n // t)
            live = np.flatnonzero(np.abs(rows).sum((1, 2)) > 0)
            slot = np.full(tiles, len(live))                                           # left out: the zero tile
            slot[live] = np.arange(len(live))
            r = np.arange(n)
            runs = slot[(r // t)[:, None] * side + np.arange(side)] * t + (r % t)[:, None]   # (N, side): the tile row
            # (of the kept blocks) at image row r, tile column j
            index = np.concatenate([index[live], index[:1]])
            rows = np.concatenate([rows[live], np.zeros_like(rows[:1])])
            self.register_buffer("runs", torch.from_numpy(runs.reshape(-1)), persistent=False)
        self.geometry, self.tile, self.fold = geometry, t, f
        self.register_buffer("index", torch.from_numpy(index), persistent=False)
        self.register_buffer("weight", torch.from_numpy(np.ascontiguousarray(rows)).to(dtype), persistent=False)

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        g = self.geometry
        return self.from_columns(y.reshape(-1, g.n_views * g.n_bins).t(), y.shape[:-2])

    def from_columns(self, columns: torch.Tensor, lead: tuple[int, ...]) -> torch.Tensor:
        """``A^T`` of M frames stored frames-last: ``columns`` (V * B, M) -> (*lead, N, N)
        (``lead`` the frames' shape, M = its product), or with ``fold=f > 1`` (M, f*f, N/f, N/f)."""
        t, n, bf = self.tile, self.geometry.image_size, self.block_fold
        blocks = torch.matmul(_as(self.weight, columns), columns[self.index])     # (tiles, t * t, M)
        side = -(-n // t)
        if bf > 1:
            k = t // bf
            frames = blocks.reshape(-1, blocks.shape[-1]).t()                      # (M, tiles * t * t)
            cells = frames.reshape(-1, side, side, bf, bf, k, k).permute(0, 3, 4, 1, 5, 2, 6)
            return cells.reshape(-1, bf * bf, n // bf, n // bf)
        # tile rows (t pixels x M frames) in image order, one gather of long rows, then one 2-D transpose;
        # reshapes to constant shapes (-1 the frames) stay views in onnxruntime (a computed one copies)
        rows = blocks.reshape(self.weight.shape[0] * t, -1).index_select(0, self.runs)   # (N * side, t * M)
        pixels = rows.reshape(n, side * t, -1)
        if side * t != n:
            pixels = pixels[:, :n]
        frames = pixels.reshape(n * n, -1).t()                                     # (M, N * N)
        if self.fold > 1:
            return nn.functional.pixel_unshuffle(frames.reshape(-1, 1, n, n), self.fold)
        return frames.reshape(-1, *lead[1:], n, n)


@lru_cache(maxsize=64)
def _operator_norm(g: LiftGeometry, max_iter: int, tol: float) -> float:
    A = _cached_matrix(g)
    rng = np.random.default_rng(0)
    v = rng.standard_normal(A.shape[1])
    v /= np.linalg.norm(v)
    lam = 0.0
    for _ in range(max_iter):
        w = A.T @ (A @ v)
        new = float(np.linalg.norm(w))
        if new == 0.0:
            return 0.0
        v = w / new
        if abs(new - lam) <= tol * new:
            lam = new
            break
        lam = new
    return lam



def tiled_forward_table(g: LiftGeometry, tile: int = _TILE, fold: int = 1,
                        groups: int = 3) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], np.ndarray]:
    """A of ``g`` as the transpose of :func:`tiled_adjoint_table`'s blocks.

    Returns ``(pixels, weight, sums, order)``: ``pixels`` (tiles * tile * tile,) int64, the flat
    input position of every tile pixel (input pixel-unshuffled by ``fold``; pixels of the
    padding point at 0, their weight is zero); ``weight`` (tiles, K, tile * tile)
    float64, a tile's contributions to its bin windows; ``sums``, up to ``groups`` arrays
    (entries_k, L_k) int64: the sinogram entries sorted by how many (tile, window entry)
    contributions they add up, cut into groups, each padded to its own longest with an all-zero
    contribution; ``order`` (V * B,) the place of every sinogram entry in the groups' rows.
    """
    n, f = g.image_size, int(fold)
    index, weight, _ = tiled_adjoint_table(g, tile)
    side, k = -(-n // tile), n // f
    r = (np.arange(side)[:, None, None, None] * tile + np.arange(tile)[None, None, :, None])
    c = (np.arange(side)[None, :, None, None] * tile + np.arange(tile)[None, None, None, :])
    r, c = np.broadcast_arrays(r, c)                                    # (side, side, tile, tile)
    inside = (r < n) & (c < n)
    pixels = np.where(inside, ((r % f) * f + c % f) * k * k + (r // f) * k + c // f, 0).reshape(-1)
    live = np.abs(weight).sum(-1).reshape(-1) > 0                       # window entries any pixel reaches
    if live.all():                                                      # keep one all-zero entry to pad with
        weight = np.concatenate([weight, np.zeros_like(weight[:, :1])], axis=1)
        index = np.concatenate([index, index[:, :1]], axis=1)
        live = np.abs(weight).sum(-1).reshape(-1) > 0
    zero = int(np.flatnonzero(~live)[0])
    pos = np.flatnonzero(live)
    pos = pos[np.argsort(index.reshape(-1)[pos], kind="stable")]
    target = index.reshape(-1)[pos]
    counts = np.bincount(target, minlength=g.n_views * g.n_bins)
    lists = np.full((len(counts), max(int(counts.max()), 1)), zero, np.int64)
    lists[target, np.arange(len(pos)) - (np.cumsum(counts) - counts)[target]] = pos
    # group boundaries (count thresholds) that gather the fewest padded rows
    by_count = np.argsort(-counts, kind="stable")
    ranked = np.maximum(counts[by_count], 1)
    cuts = np.flatnonzero(np.diff(ranked)) + 1                          # where the count drops
    best = (ranked[0] * len(ranked), ())
    for m in range(1, min(groups, len(cuts) + 1)):
        for chosen in itertools.combinations(cuts, m):
            b = (0, *chosen)
            cost = sum(int(ranked[lo]) * (hi - lo) for lo, hi in zip(b, (*chosen, len(ranked))))
            best = min(best, (cost, chosen))
    bounds = (0, *best[1], len(ranked))
    sums = [lists[by_count[lo:hi], :ranked[lo]] for lo, hi in zip(bounds[:-1], bounds[1:])]
    order = np.empty(len(counts), np.int64)
    order[by_count] = np.arange(len(counts))
    return pixels, weight, sums, order


class TiledForward(nn.Module):
    """Exact ``A`` as the transpose of :class:`TiledAdjoint`'s blocks: one gather of tile
    pixels, one batched matmul per image tile (its contributions to its bin windows) and
    one gather-sum of the contributions every bin gets (in a few groups of bins with about as
    many contributions, so little of the gather is padding).

    Gather, matmul, reduce-sum and reshapes only (no scatter, no sparse op), so it exports
    to ONNX like :class:`TiledAdjoint`; frames ride along the last axis inside (two 2-D
    transposes, no high-rank one).

    Args:
        geometry: the camera.
        tile: image tile side in pixels.
        dtype: dtype of the stored blocks.
        fold: the input is the pixel-unshuffled image (the output of :class:`TiledAdjoint`
            with the same ``fold``); only the gather indices differ, so it costs nothing.

    Shape:
        (..., N, N) -> (..., V, B); with ``fold=f > 1``: (M, f*f, N/f, N/f) -> (M, V, B).
    """

    def __init__(self, geometry: LiftGeometry, tile: int = _TILE, dtype=torch.float32, fold: int = 1):
        super().__init__()
        n, f = geometry.image_size, int(fold)
        if f < 1 or n % f:
            raise ValueError(f"fold must be a positive divisor of the image size {n}, got {fold}")
        pixels, weight, sums, order = tiled_forward_table(geometry, int(tile), f)
        self.geometry, self.tile, self.fold, self.groups = geometry, int(tile), f, len(sums)
        self.register_buffer("pixels", torch.from_numpy(pixels), persistent=False)
        self.register_buffer("weight", torch.from_numpy(weight).to(dtype), persistent=False)
        for j, group in enumerate(sums):
            self.register_buffer(f"sums{j}", torch.from_numpy(np.ascontiguousarray(group)), persistent=False)
        self.register_buffer("order", torch.from_numpy(order), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g, n, t = self.geometry, self.geometry.image_size, self.tile
        lead = x.shape[:-2] if self.fold == 1 else x.shape[:-3]
        columns = x.reshape(-1, n * n).t()                                          # (N * N, M)
        cells = columns[self.pixels].reshape(self.weight.shape[0], t * t, -1)       # (tiles, t * t, M)
        parts = torch.matmul(_as(self.weight, x), cells)                            # (tiles, K, M)
        flat = parts.reshape(-1, parts.shape[-1])
        sums = [flat[getattr(self, f"sums{j}")].sum(1) for j in range(self.groups)]
        sino = torch.cat(sums)[self.order]                                          # (V * B, M)
        return sino.t().reshape(*lead, g.n_views, g.n_bins)
