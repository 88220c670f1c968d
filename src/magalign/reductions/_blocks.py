"""Blocks of rows held as columns: the work buffers the moment statistics are built in.

BLAS is slow on products of skinny ``(m, 3)`` arrays of rows (even viewed as ``(m/2, 6)``
rows), and numpy cannot write residuals next to a copy of the sensor rows without slow strided
loops. Each block of rows is therefore copied into a work buffer as *columns*: the buffer is a
C-ordered ``(k, m)`` array, i.e. the Fortran-ordered ``(m, k)`` matrix ``Z`` whose ``k``
columns are contiguous. On ``Z``, scipy's Fortran BLAS forms residuals in place (one dgemm with
``beta = 1``, rounded like ``r - C0 @ x``) and ``ZᵀZ``, every cross product of the block at once
(one more dgemm). The two transposing copies are the passes that read the inputs from memory.
(numpy's own ``Zᵀ @ Z`` would call syrk, which is slower here than dgemm.)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas

__all__ = ["BLOCK_ROWS", "Columns", "gemm", "row_blocks"]

# Rows per block of a statistic: a block of both inputs and its work buffer (about 0.8 MiB)
# stay in the processor's L2 cache between the few passes over them, and the Python overhead
# per block (a handful of calls) stays small beside the work. Larger blocks fall out of cache.
BLOCK_ROWS = 8_192


def gemm(
    alpha: float,
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    beta: float,
    c: NDArray[np.float64],
    *,
    trans_a: int = 0,
) -> None:
    """``c ← alpha · op(a) @ b + beta · c`` in place, for Fortran-ordered float64 arrays."""
    result = blas.dgemm(alpha, a, b, beta, c, trans_a=trans_a, overwrite_c=1)
    if result is not c:  # f2py works on a copy of an array it cannot use as is; never expected
        c[...] = result


class Columns:
    """One block of ``n`` rows held as the columns of a Fortran-ordered ``(n, k)`` matrix.

    ``rows`` is the C-ordered ``(k, n)`` view (row ``i`` is column ``i``, contiguous) and
    ``matrix`` the ``(n, k)`` view that BLAS reads; both share ``buffer``'s first ``k n``
    entries.
    """

    __slots__ = ("matrix", "n", "rows")

    def __init__(self, buffer: NDArray[np.float64], k: int, n: int) -> None:
        self.n = n
        self.rows = buffer[: k * n].reshape(k, n)
        self.matrix = self.rows.T


def row_blocks(m: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of the blocks of ``BLOCK_ROWS`` rows that cover ``m`` rows."""
    return [(start, min(start + BLOCK_ROWS, m)) for start in range(0, m, BLOCK_ROWS)]
