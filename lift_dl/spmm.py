"""``LiftOperator``'s float32 CPU products in numba, 32 frames at a time: the same bits as MKL's
CSR products at about half their CPU time (MKL's general product does not know that every frame
block is 32 wide; see docs/operator.md for the figures).

Both kernels take the matrix ``M`` (rows, cols) of ``out = M @ frames`` as one CSR triple
(``indptr``, ``indices``, ``data``): :func:`scatter` the CSR of ``M^T`` (the columns of ``M``),
:func:`gather` the CSR of ``M``, so A and A^T both run from A^T's CSR (21 bins per pixel at
7 views). A block of 32 frames is one 32-float vector per pixel or bin, held in registers by the
LLVM intrinsics below (numba's own loops neither vectorise these short rows nor keep the vector
out of memory):

* :func:`scatter` (A): per block, every pixel's vector is added, once per bin it reaches, into a
  (rows, 32) accumulator that stays in L2 (232 kB at 7 x 259 bins), then copied into the
  result's columns. The input is transposed 16 pixels at a time into a small buffer on the way
  (no staged copy of the whole block);
* :func:`gather` (A^T): the block's bins are staged side by side (232 kB), and every pixel sums
  its bins' vectors in registers and writes them once.

Sums run in the CSR order with separate multiplies and adds (no FMA), as MKL's do. Compiled on
the first call (``cache=True``: a few seconds once per machine, then loaded from
``__pycache__``); ``nogil``, so the operator's worker threads run parts of one product side by
side. No ``parallel=True``: numba's threading layer is not involved.
"""
from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

WIDTH = 32  # frames per block: one vector of this many float32 per pixel or bin
_PIXELS = 16  # pixels of a frames-first input transposed at a time (16 x 32 floats: L1)


def _vector_at(context, builder, aryty, ary, row, col):
    """Pointer to the WIDTH-float vector at ``ary[row, col:col + WIDTH]`` (2-D float32, C-contiguous)."""
    a = context.make_array(aryty)(context, builder, ary)
    stride = cgutils.unpack_tuple(builder, a.strides)[0]
    i8 = ir.IntType(8).as_pointer()
    off = builder.add(builder.mul(row, stride), builder.mul(col, ir.Constant(row.type, 4)))
    ptr = builder.gep(builder.bitcast(a.data, i8), [off], inbounds=True)
    return builder.bitcast(ptr, ir.VectorType(ir.FloatType(), WIDTH).as_pointer())


def _typed(*arrays) -> bool:
    """The intrinsics' operands: float32 vectors in C-contiguous 2-D arrays, then the CSR's indices
    (any integer) and values (float32) in 1-D ones; anything else fails numba's typing."""
    *vectors, indices, data = arrays
    return (all(isinstance(a, types.Array) and a.dtype == types.float32 and a.ndim == 2 and a.layout == "C"
                for a in vectors)
            and isinstance(indices, types.Array) and isinstance(indices.dtype, types.Integer)
            and isinstance(data, types.Array) and data.dtype == types.float32)


def _entries(context, builder, sig, args, first: int):
    """The CSR slice ``lo:hi`` of the intrinsics' arguments ``(indices, data, lo, hi)`` from
    position ``first``: a loop body helper ``(p) -> (index as int64, value)``."""
    ity, dty = sig.args[first], sig.args[first + 1]
    ia = context.make_array(ity)(context, builder, args[first])
    da = context.make_array(dty)(context, builder, args[first + 1])
    lo = context.cast(builder, args[first + 2], sig.args[first + 2], types.int64)
    hi = context.cast(builder, args[first + 3], sig.args[first + 3], types.int64)

    def entry(p):
        index = builder.load(builder.gep(ia.data, [p], inbounds=True))
        return (context.cast(builder, index, ity.dtype, types.int64),
                builder.load(builder.gep(da.data, [p], inbounds=True)))
    return lo, hi, entry


def _splat(builder, value):
    vec = ir.VectorType(ir.FloatType(), WIDTH)
    one = builder.insert_element(ir.Constant(vec, ir.Undefined), value, ir.Constant(ir.IntType(32), 0))
    return builder.shuffle_vector(one, ir.Constant(vec, ir.Undefined),
                                  ir.Constant(ir.VectorType(ir.IntType(32), WIDTH), [0] * WIDTH))


@intrinsic
def _add_to_rows(typingctx, acc, src, row, col, indices, data, lo, hi):
    """``acc[indices[p], :] += data[p] * src[row, col:col + WIDTH]`` for p in lo:hi, the source
    vector loaded once (acc (R, WIDTH), src: see :func:`_typed`)."""
    if not _typed(acc, src, indices, data):
        return None
    sig = types.void(acc, src, row, col, indices, data, lo, hi)

    def codegen(context, builder, sig, args):
        i64 = ir.IntType(64)
        r = context.cast(builder, args[2], sig.args[2], types.int64)
        c = context.cast(builder, args[3], sig.args[3], types.int64)
        v = builder.load(_vector_at(context, builder, sig.args[1], args[1], r, c), align=4)
        lo, hi, entry = _entries(context, builder, sig, args, 4)
        with cgutils.for_range_slice(builder, lo, hi, ir.Constant(i64, 1), inc=True) as (p, _):
            index, value = entry(p)
            ptr = _vector_at(context, builder, sig.args[0], args[0], index, ir.Constant(i64, 0))
            total = builder.fadd(builder.fmul(_splat(builder, value), v), builder.load(ptr, align=4))
            builder.store(total, ptr, align=4)
        return context.get_dummy_value()
    return sig, codegen


@intrinsic
def _sum_of_rows(typingctx, out, row, col, src, scol, indices, data, lo, hi):
    """``out[row, col:col + WIDTH] = sum of data[p] * src[indices[p], scol:scol + WIDTH]`` for p in
    lo:hi, in that order, summed in registers (arrays: see :func:`_typed`)."""
    if not _typed(out, src, indices, data):
        return None
    sig = types.void(out, row, col, src, scol, indices, data, lo, hi)

    def codegen(context, builder, sig, args):
        i64 = ir.IntType(64)
        vec = ir.VectorType(ir.FloatType(), WIDTH)
        sc = context.cast(builder, args[4], sig.args[4], types.int64)
        lo, hi, entry = _entries(context, builder, sig, args, 5)
        total = cgutils.alloca_once_value(builder, ir.Constant(vec, [0.0] * WIDTH))   # a register after mem2reg
        with cgutils.for_range_slice(builder, lo, hi, ir.Constant(i64, 1), inc=True) as (p, _):
            index, value = entry(p)
            v = builder.load(_vector_at(context, builder, sig.args[3], args[3], index, sc), align=4)
            builder.store(builder.fadd(builder.load(total), builder.fmul(_splat(builder, value), v)), total)
        r = context.cast(builder, args[1], sig.args[1], types.int64)
        c = context.cast(builder, args[2], sig.args[2], types.int64)
        builder.store(builder.load(total), _vector_at(context, builder, sig.args[0], args[0], r, c), align=4)
        return context.get_dummy_value()
    return sig, codegen


@njit(cache=True, nogil=True)
def _stage(src, frames_first, f0, k, j0, m, part):
    """``part[:m, :k]`` = frames ``f0:f0 + k`` of columns ``j0:j0 + m`` of ``src``, side by side."""
    if frames_first:
        for f in range(k):
            row = src[f0 + f, j0:j0 + m]
            for jj in range(m):
                part[jj, f] = row[jj]
    else:
        for jj in range(m):
            row, dst = src[j0 + jj, f0:f0 + k], part[jj]
            for f in range(k):
                dst[f] = row[f]


@njit(cache=True, nogil=True)
def scatter(src, frames_first, indptr, indices, data, out, lo, hi):
    """Frames ``lo:hi`` of ``out = M @ frames`` into ``out[:, lo:hi]``, ``M`` by its columns.

    src: float32 (T, cols) C-contiguous if ``frames_first``, else (cols, T); indptr (cols + 1,),
    indices, data: the CSR of ``M^T`` (int32 / float32); out: float32 (rows, T) C-contiguous."""
    cols, rows = indptr.size - 1, out.shape[0]
    acc = np.empty((rows, WIDTH), np.float32)
    part = np.zeros((_PIXELS, WIDTH), np.float32)
    for f0 in range(lo, hi, WIDTH):
        k = min(WIDTH, hi - f0)
        acc[:] = 0
        part[:] = 0
        for j0 in range(0, cols, _PIXELS):
            m = min(_PIXELS, cols - j0)
            _stage(src, frames_first, f0, k, j0, m, part)
            for jj in range(m):
                _add_to_rows(acc, part, jj, 0, indices, data, indptr[j0 + jj], indptr[j0 + jj + 1])
        for r in range(rows):
            o, a = out[r], acc[r]
            for f in range(k):
                o[f0 + f] = a[f]


@njit(cache=True, nogil=True)
def gather(src, frames_first, indptr, indices, data, out, lo, hi):
    """Frames ``lo:hi`` of ``out = M @ frames`` into ``out[:, lo:hi]``, ``M`` by its rows.

    src: float32 (T, cols) C-contiguous if ``frames_first``, else (cols, T); indptr (rows + 1,),
    indices, data: the CSR of ``M`` (int32 / float32); out: float32 (rows, T) C-contiguous."""
    rows = indptr.size - 1
    cols = src.shape[1] if frames_first else src.shape[0]
    block = np.zeros((cols, WIDTH), np.float32)
    last = np.empty((1, WIDTH), np.float32)
    for f0 in range(lo, hi, WIDTH):
        k = min(WIDTH, hi - f0)
        if k < WIDTH:
            block[:] = 0
        _stage(src, frames_first, f0, k, 0, cols, block)
        for r in range(rows):
            if k == WIDTH:
                _sum_of_rows(out, r, f0, block, 0, indices, data, indptr[r], indptr[r + 1])
            else:
                _sum_of_rows(last, 0, 0, block, 0, indices, data, indptr[r], indptr[r + 1])
                o = out[r]
                for f in range(k):
                    o[f0 + f] = last[0, f]
