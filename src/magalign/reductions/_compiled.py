r"""The compiled kernels (numba): the linear moments' block sums and the affine map of rows.

Imported only by :mod:`magalign.reductions._kernels`, and only when a kernel is used: this
module imports numba at its top. Each kernel is compiled for one signature of arrays of any
layout (C, Fortran or strided views alike, read-only or not), once per machine
(``cache=True``: later processes load the machine code from numba's cache).

**Block moments.** For each block of rows, in parallel over blocks (``numba.prange``: each
thread sums its own blocks), the kernel forms the columns ``z = [1, c, s, e]`` of
:mod:`magalign.reductions.linear` tile by tile (:data:`TILE` rows held in a small local
buffer, in the L1 cache), the residuals about the anchor in registers,

.. math::

    e_i = r_i - (H_0 s_i + o_0 + k_0 c_i),

and adds every distinct product :math:`\sum w z_a z_b` of the tile to the block's sums
(:data:`MOMENT_WIDTH` numbers, laid out as :data:`MOMENTS`). The residuals are formed without
reassociation (only the fusing of a multiply and an add, which rounds once instead of twice),
so that they keep the digits the anchor is there to keep; only the sums of products over a
tile may be reassociated, which lets the compiler keep several partial sums in vector
registers. Nothing assumes finite data: a NaN or inf gives non-finite sums, as on the numpy
path.

**Affine map.** ``y = M (x - p - c q) + u + c v`` row by row, in parallel over blocks of rows:
an :class:`~magalign.calibration.alignment.Alignment` has ``p = q = 0``, an
:class:`~magalign.calibration.intrinsic.Intrinsic` ``u = v = 0``. It also reports whether any
reading was not finite, so that the inputs are read once.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange
from numba.types import Array, float64, int64, void  # type: ignore[attr-defined]

__all__ = ["MOMENTS", "MOMENT_WIDTH", "TILE", "affine_map", "block_moments"]

TILE = 128
"""Rows per tile: the tile's columns (7 of them, twice with weights) stay in the L1 cache."""

MOMENTS = {
    "weight": 0,  # Σ w
    "s": 1,  # Σ w s_i, i = 0..2
    "e": 4,  # Σ w e_i
    "ss": 7,  # Σ w s_i s_j, (i, j) = 00, 01, 02, 11, 12, 22
    "se": 13,  # Σ w s_i e_j, i major
    "ee": 22,  # Σ w e_i e_j, as "ss"
    "c": 28,  # Σ w c
    "cc": 29,  # Σ w c²
    "cs": 30,  # Σ w c s_j
    "ce": 33,  # Σ w c e_j
}
"""Where each sum lies in a block's row of :func:`block_moments`' output."""
MOMENT_WIDTH = 36

# One signature per kernel, compiled once: arrays of any layout; the inputs typed read-only so
# that read-only arrays (memory maps, Arrow buffers) are taken as well as writable ones.
_ROWS = Array(float64, 2, "A", readonly=True)
_COLUMN = Array(float64, 1, "A", readonly=True)
_OUT = Array(float64, 2, "A")
_INDICES = Array(int64, 1, "A")
_SUMS = {"contract", "reassoc"}  # sums of products: any order, no assumption of finite values
_EXACT = {"contract"}  # the residuals: a fused multiply-add at most


@njit(nogil=True, cache=True, fastmath=_SUMS)
def _symmetric(l0, l1, l2, z0, z1, z2, n):  # type: ignore[no-untyped-def]
    """``Σ l_i`` and ``Σ l_i z_j`` (i <= j) over ``n`` rows, with ``l = w z``."""
    a0 = a1 = a2 = p00 = p01 = p02 = p11 = p12 = p22 = 0.0
    for j in range(n):
        u0 = l0[j]
        u1 = l1[j]
        u2 = l2[j]
        v0 = z0[j]
        v1 = z1[j]
        v2 = z2[j]
        a0 += u0
        a1 += u1
        a2 += u2
        p00 += u0 * v0
        p01 += u0 * v1
        p02 += u0 * v2
        p11 += u1 * v1
        p12 += u1 * v2
        p22 += u2 * v2
    return a0, a1, a2, p00, p01, p02, p11, p12, p22


@njit(nogil=True, cache=True, fastmath=_SUMS)
def _cross(l0, l1, l2, z0, z1, z2, n):  # type: ignore[no-untyped-def]
    """``Σ l_i z_j`` for every ``i, j`` over ``n`` rows, ``i`` major."""
    p00 = p01 = p02 = p10 = p11 = p12 = p20 = p21 = p22 = 0.0
    for j in range(n):
        u0 = l0[j]
        u1 = l1[j]
        u2 = l2[j]
        v0 = z0[j]
        v1 = z1[j]
        v2 = z2[j]
        p00 += u0 * v0
        p01 += u0 * v1
        p02 += u0 * v2
        p10 += u1 * v0
        p11 += u1 * v1
        p12 += u1 * v2
        p20 += u2 * v0
        p21 += u2 * v1
        p22 += u2 * v2
    return p00, p01, p02, p10, p11, p12, p20, p21, p22


@njit(nogil=True, cache=True, fastmath=_SUMS)
def _line(lc, zc, z0, z1, z2, z3, z4, z5, n):  # type: ignore[no-untyped-def]
    """``Σ l_c``, ``Σ l_c c`` and ``Σ l_c z_j`` for the six columns ``[s, e]``."""
    a = cc = p0 = p1 = p2 = p3 = p4 = p5 = 0.0
    for j in range(n):
        u = lc[j]
        a += u
        cc += u * zc[j]
        p0 += u * z0[j]
        p1 += u * z1[j]
        p2 += u * z2[j]
        p3 += u * z3[j]
        p4 += u * z4[j]
        p5 += u * z5[j]
    return a, cc, p0, p1, p2, p3, p4, p5


@njit(nogil=True, cache=True, fastmath=_SUMS)
def _total(w, n):  # type: ignore[no-untyped-def]
    """``Σ w`` over ``n`` rows."""
    a = 0.0
    for j in range(n):
        a += w[j]
    return a


@njit(
    void(_ROWS, _ROWS, _COLUMN, _COLUMN, _ROWS, int64, int64, int64, _OUT, _INDICES, _INDICES),
    parallel=True,
    nogil=True,
    cache=True,
    fastmath=_EXACT,
)
def block_moments(  # type: ignore[no-untyped-def]
    reference,
    sensor,
    current,
    weights,
    coefficients,
    intercept,
    lead,
    block_rows,
    out,
    counts,
    threads,
):
    """Every distinct ``Σ w z_a z_b`` of each block of ``block_rows`` rows (module notes).

    Parameters
    ----------
    reference, sensor : (m, 3) float64
        The rows, any layout.
    current : (m,) or (0,) float64
        The current where ``lead`` is 1, else empty.
    weights : (m,) or (0,) float64
        Weights, or empty for none.
    coefficients : (first + 3, 3) float64
        ``C0ᵀ`` with rows in the order ``[1, c, s]`` (``first = intercept + lead``).
    intercept, lead : int
        1 where the constant, the current, are regressors.
    block_rows : int
        Rows per block; block ``b`` holds rows ``b * block_rows`` up to the next.
    out : (blocks, MOMENT_WIDTH) float64
        Written: each block's sums, laid out as :data:`MOMENTS` (those of ``c`` where
        ``lead``).
    counts, threads : (blocks,) int64
        Written: rows of positive weight per block, and the thread that summed it.
    """
    m = sensor.shape[0]
    first = intercept + lead
    weighted = weights.shape[0] > 0
    h00 = coefficients[first, 0]
    h01 = coefficients[first, 1]
    h02 = coefficients[first, 2]
    h10 = coefficients[first + 1, 0]
    h11 = coefficients[first + 1, 1]
    h12 = coefficients[first + 1, 2]
    h20 = coefficients[first + 2, 0]
    h21 = coefficients[first + 2, 1]
    h22 = coefficients[first + 2, 2]
    o0 = coefficients[0, 0] if intercept else 0.0
    o1 = coefficients[0, 1] if intercept else 0.0
    o2 = coefficients[0, 2] if intercept else 0.0
    k0 = coefficients[intercept, 0] if lead else 0.0
    k1 = coefficients[intercept, 1] if lead else 0.0
    k2 = coefficients[intercept, 2] if lead else 0.0
    for b in prange(out.shape[0]):
        start = b * block_rows
        stop = min(start + block_rows, m)
        sums = np.zeros(MOMENT_WIDTH)
        z = np.zeros((7, TILE))
        zs0, zs1, zs2, ze0, ze1, ze2, zc = z[0], z[1], z[2], z[3], z[4], z[5], z[6]
        w_z = np.zeros((7, TILE)) if weighted else z
        ls0, ls1, ls2, le0, le1, le2, lc = w_z[0], w_z[1], w_z[2], w_z[3], w_z[4], w_z[5], w_z[6]
        count = 0
        for tile in range(start, stop, TILE):
            n = min(TILE, stop - tile)
            if lead:
                for j in range(n):
                    i = tile + j
                    s0 = sensor[i, 0]
                    s1 = sensor[i, 1]
                    s2 = sensor[i, 2]
                    c = current[i]
                    zs0[j] = s0
                    zs1[j] = s1
                    zs2[j] = s2
                    zc[j] = c
                    ze0[j] = reference[i, 0] - (s0 * h00 + s1 * h10 + s2 * h20 + o0 + c * k0)
                    ze1[j] = reference[i, 1] - (s0 * h01 + s1 * h11 + s2 * h21 + o1 + c * k1)
                    ze2[j] = reference[i, 2] - (s0 * h02 + s1 * h12 + s2 * h22 + o2 + c * k2)
            else:
                for j in range(n):
                    i = tile + j
                    s0 = sensor[i, 0]
                    s1 = sensor[i, 1]
                    s2 = sensor[i, 2]
                    zs0[j] = s0
                    zs1[j] = s1
                    zs2[j] = s2
                    ze0[j] = reference[i, 0] - (s0 * h00 + s1 * h10 + s2 * h20 + o0)
                    ze1[j] = reference[i, 1] - (s0 * h01 + s1 * h11 + s2 * h21 + o1)
                    ze2[j] = reference[i, 2] - (s0 * h02 + s1 * h12 + s2 * h22 + o2)
            if weighted:
                tile_weights = weights[tile : tile + n]
                for j in range(n):
                    w = tile_weights[j]
                    count += w != 0.0
                    ls0[j] = w * zs0[j]
                    ls1[j] = w * zs1[j]
                    ls2[j] = w * zs2[j]
                    le0[j] = w * ze0[j]
                    le1[j] = w * ze1[j]
                    le2[j] = w * ze2[j]
                    lc[j] = w * zc[j]
                sums[0] += _total(tile_weights, n)
            else:
                count += n
                sums[0] += n
            part = _symmetric(ls0, ls1, ls2, zs0, zs1, zs2, n)
            for x in range(3):
                sums[1 + x] += part[x]
            for x in range(6):
                sums[7 + x] += part[3 + x]
            part = _symmetric(le0, le1, le2, ze0, ze1, ze2, n)
            for x in range(3):
                sums[4 + x] += part[x]
            for x in range(6):
                sums[22 + x] += part[3 + x]
            cross = _cross(ls0, ls1, ls2, ze0, ze1, ze2, n)
            for x in range(9):
                sums[13 + x] += cross[x]
            if lead:
                line = _line(lc, zc, zs0, zs1, zs2, ze0, ze1, ze2, n)
                for x in range(8):
                    sums[28 + x] += line[x]
        for x in range(MOMENT_WIDTH):
            out[b, x] = sums[x]
        counts[b] = count
        threads[b] = numba.get_thread_id()  # type: ignore[attr-defined]


@njit(
    void(_ROWS, _ROWS, _COLUMN, _COLUMN, _COLUMN, _COLUMN, _COLUMN, _OUT, int64, _INDICES),
    parallel=True,
    nogil=True,
    cache=True,
    fastmath=_EXACT,
)
def affine_map(  # type: ignore[no-untyped-def]
    values, matrix, before, after, current, before_current, after_current, out, block_rows, bad
):
    """``out ← M (x - p - c q) + u + c v`` for every row ``x`` of ``values`` (module notes).

    Parameters
    ----------
    values : (m, 3) float64
        The readings, any layout.
    matrix : (3, 3) float64
        ``M``.
    before, after : (3,) float64
        ``p`` and ``u``.
    current : (m,) or (0,) float64
        ``c``, or empty for none.
    before_current, after_current : (3,) float64
        ``q`` and ``v`` (ignored without a current).
    out : (m, 3) float64
        Written: the mapped rows.
    block_rows : int
        Rows per block of work.
    bad : (blocks,) int64
        Written: 1 for a block with a reading that is not finite, else 0.
    """
    m = values.shape[0]
    with_current = current.shape[0] > 0
    m00 = matrix[0, 0]
    m01 = matrix[0, 1]
    m02 = matrix[0, 2]
    m10 = matrix[1, 0]
    m11 = matrix[1, 1]
    m12 = matrix[1, 2]
    m20 = matrix[2, 0]
    m21 = matrix[2, 1]
    m22 = matrix[2, 2]
    p0, p1, p2 = before[0], before[1], before[2]
    u0, u1, u2 = after[0], after[1], after[2]
    q0, q1, q2 = before_current[0], before_current[1], before_current[2]
    v0, v1, v2 = after_current[0], after_current[1], after_current[2]
    for b in prange(bad.shape[0]):
        start = b * block_rows
        stop = min(start + block_rows, m)
        check = 0.0  # x - x is 0 for a finite x, NaN for NaN or inf: a NaN stays
        for i in range(start, stop):
            x0 = values[i, 0]
            x1 = values[i, 1]
            x2 = values[i, 2]
            check += (x0 - x0) + (x1 - x1) + (x2 - x2)
            c = current[i] if with_current else 0.0
            d0 = x0 - p0 - c * q0
            d1 = x1 - p1 - c * q1
            d2 = x2 - p2 - c * q2
            out[i, 0] = m00 * d0 + m01 * d1 + m02 * d2 + u0 + c * v0
            out[i, 1] = m10 * d0 + m11 * d1 + m12 * d2 + u1 + c * v1
            out[i, 2] = m20 * d0 + m21 * d1 + m22 * d2 + u2 + c * v2
        bad[b] = 0 if check == 0.0 else 1
