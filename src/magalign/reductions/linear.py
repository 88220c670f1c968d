r"""The moments of a linear regression of the reference on the sensor, kept to every digit.

:class:`LinearMoments` serves direct least squares of every model. With the regressor
:math:`x = s` (linear) or :math:`x = [s, 1]` (affine) and the response :math:`r` (reference),
the sum of squares at coefficients :math:`C` (shape ``(3, k)``) is

.. math::

    S(C) = \sum_i w_i (r_i - C x_i)(r_i - C x_i)^T .

Written as the normal equations alone (:math:`\sum w x x^T`, :math:`\sum w r x^T`,
:math:`\sum w r r^T`), :math:`S` is the small difference of numbers of order
:math:`N B^2`, which loses about eight digits in a 50,000 nT field. The statistic therefore keeps
the residuals about an *anchor* :math:`C_0` close to the solution,
:math:`e_i = r_i - C_0 x_i`, and the exact identity, with :math:`\Delta = C - C_0`,

.. math::

    S(C) = E - \Delta P - P^T \Delta^T + \Delta G \Delta^T,
    \quad G = \sum w x x^T,\; P = \sum w x e^T,\; E = \sum w e e^T,

in which every term is small where the model fits. Two statistics merge by moving both to a
common anchor (the same identity, :math:`P' = P - G \Delta^T`) and adding; this is the
regression analogue of Chan, Golub and LeVeque's pairwise update of the variance [1]_.

A chunk of any length is read in blocks of :data:`BLOCK_ROWS` rows through one small work
buffer, so memory does not grow with the chunk either. Each block is copied into the buffer as
columns (one contiguous column per component of :math:`s` and of :math:`e`, the residuals formed
there in place) and a single matrix product of those columns with themselves adds the block to
:math:`G`, :math:`P` and :math:`E` at once: BLAS is several times faster on a few long columns
than on many short ``(3,)`` rows.

Where numba is installed, a chunk of more than ``KERNEL_MIN_ROWS`` rows is summed instead by a
compiled kernel (:mod:`magalign.reductions._kernels`): the same residuals about the same anchor,
formed in registers, and the same per-block sums, in parallel over blocks. The anchor check
below is then made on those sums block by block in row order; where it fires, the numpy loop
sums the chunk, so that the statistic is the same to rounding either way
(``docs/performance.md``; ``MAGALIGN_KERNELS=numpy`` keeps to numpy).

References
----------
.. [1] T. F. Chan, G. H. Golub, R. J. LeVeque, "Algorithms for computing the sample variance:
   analysis and recommendations", The American Statistician 37(3), 1983.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from types import ModuleType
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import solve_scaled, symmetric
from magalign.reductions._blocks import BLOCK_ROWS, Columns, gemm, row_blocks
from magalign.reductions._kernels import accepts, block_moments, compiled
from magalign.reductions.batches import FINE_BLOCK_ROWS, FINE_CHUNK_ROWS, RegressionBlocks

__all__ = ["POOR_ANCHOR_RATIO", "LinearMoments", "shift_anchor"]


class _LinearBlock(Columns):
    """The columns ``z = [1, c, s, e]`` of one block (``1`` and ``c`` where fitted), and views.

    ``c`` is the current of an interference fit, an exact regressor like the constant. The
    views are made once per buffer layout (the first block and a short last one), not for
    every block: the Python time per block is a few percent of its arithmetic.
    """

    __slots__ = (
        "current",
        "left",
        "products",
        "reference",
        "regressors",
        "residuals",
        "sensor",
        "weighted",
    )

    def __init__(
        self,
        buffer: NDArray[np.float64],
        weighted_buffer: NDArray[np.float64] | None,
        intercept: int,
        n: int,
        current: int = 0,
    ) -> None:
        first = intercept + current  # the exact regressors' columns, before s
        k = first + 3
        super().__init__(buffer, k + 3, n)
        if intercept:
            self.rows[0] = 1.0  # the constant regressor
        self.current = self.rows[intercept] if current else None  # a row to copy into
        self.sensor, self.reference = self.rows[first:k], self.rows[k:]  # rows to copy into
        self.regressors, self.residuals = self.matrix[:, :k], self.matrix[:, k:]
        # [c, s, e] (or [s, e]): the right factor of Σ w z [c, s, e]ᵀ. The constant's column
        # is left out (its products are Σ w z, in the constant's row), the current's is not.
        self.products = self.matrix[:, intercept:]
        # w z, the left factor when weighted (filled per block), else z itself.
        self.weighted = None if weighted_buffer is None else Columns(weighted_buffer, k + 3, n)
        self.left = self.matrix if self.weighted is None else self.weighted.matrix

    def weigh(self, weights: NDArray[np.float64]) -> None:
        """Fill the weighted columns ``w z`` from the columns as they are now."""
        if self.weighted is None:
            raise ValueError("These columns were laid out without weights.")
        np.multiply(self.rows, weights, out=self.weighted.rows)


def shift_anchor(
    gram: NDArray[np.float64],
    residual_regressor: NDArray[np.float64],
    residual: NDArray[np.float64],
    delta: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(P', E')`` about the anchor ``C0 + delta`` from ``(G, P, E)`` about ``C0``.

    With ``e' = e - delta @ x``: ``P' = P - G deltaᵀ`` and
    ``E' = E - delta P - Pᵀ deltaᵀ + delta G deltaᵀ`` (exact).
    """
    p = residual_regressor
    moved = residual - delta @ p - p.T @ delta.T + delta @ gram @ delta.T
    return p - gram @ delta.T, symmetric(moved)


# A block whose residuals about the anchor have a mean square this many times that of the data
# before it met an anchor that does not fit it (the first rows did not determine the solution:
# a stationary start, a turn about one axis, zero weights). Summed as they are, such residuals
# would cost digits when the statistic is moved to the solution; instead the anchor is moved to
# the solution so far and the block's residuals corrected before they are squared. Noise that
# merely grows (a motor switched on) stays far below this ratio.
POOR_ANCHOR_RATIO = 1e4
# Residual mean squares below this fraction of the field's mean square count as exact data.
_EXACT_RESIDUAL_FRACTION = 1e-20


def _residual_level(residual: NDArray[np.float64], weight: float) -> float:
    """Mean square residual per sample, ``trace(E) / Σ w``, nT²."""
    return float(np.trace(residual)) / weight


def _rebase_sums(
    sums: NDArray[np.float64],
    intercept: int,
    weight: float,
    delta: NDArray[np.float64],
    current: int = 0,
) -> None:
    """Move the sums of :func:`_linear_sums` to residuals about ``C0 + delta``, in place."""
    first = intercept + current
    k = first + 3
    lead = current  # the current's column comes before those of s and e
    gram, residual_regressor = _regression_blocks(sums, intercept, weight, current)
    residual_regressor, residual = shift_anchor(
        gram, residual_regressor, sums[k:, lead + 3 :], delta
    )
    sums[first:k, lead + 3 :] = residual_regressor[:3]
    sums[k:, lead : lead + 3] = residual_regressor[:3].T
    if intercept:
        sums[0, lead + 3 :] = residual_regressor[3]
    if current:
        sums[intercept, 4:] = residual_regressor[k - 1]
        sums[k:, 0] = residual_regressor[k - 1]
    sums[k:, lead + 3 :] = residual


class _BlockLog:
    """The regressor rows of every block's sums, in row order, for :class:`RegressionBlocks`.

    Blocks are logged as raw stacked sums (a copy of a few dozen numbers per block) and turned
    into :class:`RegressionBlocks` once, when the anchor moves or the chunk ends.
    """

    __slots__ = (
        "coarse",
        "coarse_rows",
        "coarse_weights",
        "current",
        "done",
        "fine",
        "first",
        "intercept",
        "pending",
        "rows",
        "weights",
    )

    def __init__(self, intercept: int, fine: bool, current: int = 0) -> None:
        self.intercept = intercept
        self.current = current
        self.first = intercept + current
        self.fine = fine
        self.done: list[RegressionBlocks] = []
        self.pending: list[NDArray[np.float64]] = []
        self.rows: list[NDArray[np.int64]] = []
        self.weights: list[NDArray[np.float64]] = []
        self.coarse: list[NDArray[np.float64]] = []
        self.coarse_rows: list[int] = []
        self.coarse_weights: list[float] = []

    def add(
        self,
        block: _LinearBlock,
        block_sums: NDArray[np.float64],
        weights: NDArray[np.float64] | None,
        block_weight: float,
    ) -> None:
        """Log one block (in sub-blocks of :data:`FINE_BLOCK_ROWS` rows for a short chunk)."""
        k = self.first + 3
        if not self.fine:
            # A few numbers per 8192 rows: kept as they come, stacked once at the end.
            self.coarse.append(block_sums[:k].copy())
            self.coarse_rows.append(block.n)
            self.coarse_weights.append(block_weight)
            return
        # Σ over each sub-block of (w z)[s, e]ᵀ: one batched product of the block's columns.
        left = (block.rows if block.weighted is None else block.weighted.rows)[:k]
        right = block.rows[self.intercept :]
        width = right.shape[0]  # [c, s, e] or [s, e]
        starts = np.arange(0, block.n, FINE_BLOCK_ROWS)
        full = block.n // FINE_BLOCK_ROWS
        parts = []
        if full:
            span = full * FINE_BLOCK_ROWS
            a = left[:, :span].reshape(k, full, FINE_BLOCK_ROWS).transpose(1, 0, 2)
            b = right[:, :span].reshape(width, full, FINE_BLOCK_ROWS).transpose(1, 2, 0)
            parts.append(a @ b)
        if block.n % FINE_BLOCK_ROWS:
            tail = full * FINE_BLOCK_ROWS
            parts.append((left[:, tail:] @ right[:, tail:].T)[None])
        self.pending.append(np.concatenate(parts))
        self.rows.append(np.diff(np.append(starts, block.n)))
        if weights is None:
            self.weights.append(self.rows[-1].astype(np.float64))
        else:
            self.weights.append(np.add.reduceat(weights, starts))

    def _flush(self) -> None:
        if self.coarse:
            self.pending.append(np.stack(self.coarse))
            self.rows.append(np.array(self.coarse_rows, dtype=np.int64))
            self.weights.append(np.array(self.coarse_weights))
            self.coarse, self.coarse_rows, self.coarse_weights = [], [], []
        if self.pending:
            self.done.append(
                RegressionBlocks.from_sums(
                    np.concatenate(self.pending),
                    np.concatenate(self.rows),
                    np.concatenate(self.weights),
                    self.intercept,
                    current=self.current,
                )
            )
            self.pending, self.rows, self.weights = [], [], []

    def rebase(self, delta: NDArray[np.float64]) -> None:
        """Move every block logged so far to the anchor ``C0 + delta``."""
        self._flush()
        self.done = [part.rebased(delta) for part in self.done]

    def blocks(self) -> RegressionBlocks:
        """Every block logged, in row order."""
        self._flush()
        total = RegressionBlocks.empty(self.first + 3)
        for part in self.done:
            total = total.then(part)
        return total


def _linear_sums(
    reference: NDArray[np.float64],
    sensor: NDArray[np.float64],
    weights: NDArray[np.float64] | None,
    intercept: bool,
    anchor: NDArray[np.float64] | None,
    residual_level: float | None,
    current: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], int, float, RegressionBlocks]:
    """Cross products of ``z = [1, c, s, e]`` over all rows (``1``, ``c`` where fitted), anchor.

    Returns ``(sums, anchor, count, weight, blocks)``: ``sums`` is ``Σ w z [c, s, e]ᵀ`` (``c``
    only with a current), shape ``(k + 3, 6)`` or ``(k + 3, 7)`` with ``k`` regressors (its
    first row holds ``Σ w c``, ``Σ w s`` and ``Σ w e`` in the affine case), taken about
    ``anchor``; ``blocks`` the same regression sums per block of
    rows (:mod:`magalign.reductions.batches`). Without an anchor, the least-squares solution of
    the first block with weight is the anchor. A block that the anchor does not fit (see
    :data:`POOR_ANCHOR_RATIO`, judged against ``residual_level`` or the blocks before it) moves
    the anchor to the solution of all rows so far.
    """
    m = sensor.shape[0]
    kernels = compiled(m) if m and accepts(reference, sensor, weights, current) else None
    if kernels is not None:
        summed = _compiled_sums(
            kernels, reference, sensor, weights, intercept, anchor, residual_level, current
        )
        if summed is not None:
            return summed
    constant = 1 if intercept else 0  # the constant regressor's column, first
    lead = 0 if current is None else 1  # the current's column, next (and first of the right)
    first = constant + lead  # the exact regressors' columns, before s
    k = first + 3
    size = (first + 6) * min(m, BLOCK_ROWS)
    buffer = np.empty(size)
    weighted_buffer = None if weights is None else np.empty(size)
    sums = np.zeros((first + 6, 6 + lead), order="F")
    block_sums = np.zeros_like(sums)
    flat_block_sums = block_sums.reshape(-1, order="F")  # a view: block_sums is F-ordered
    traces = np.zeros((2, sums.size))  # selectors of the diagonals of E and of Σ w s sᵀ
    rows = sums.shape[0]
    for index in range(3):
        # E[i, i] at (k + i, lead + 3 + i); Σ w s sᵀ at (first + i, lead + i).
        traces[0, (lead + 3 + index) * rows + k + index] = 1.0
        traces[1, (lead + index) * rows + first + index] = 1.0
    residual_trace = 0.0
    count, weight = 0, 0.0
    coefficients = None if anchor is None else _residual_map(anchor, constant, lead)
    block = None
    block_weights = None
    log = _BlockLog(constant, fine=m <= FINE_CHUNK_ROWS, current=lead)
    for start, stop in row_blocks(m):
        if weights is not None:
            block_weights = weights[start:stop]
            block_weight = float(np.sum(block_weights))
        else:
            block_weight = float(stop - start)
        if not block_weight > 0.0:
            continue  # adds nothing, and must not choose the anchor
        if block is None or block.n != stop - start:  # the first block, and a short last one
            block = _LinearBlock(buffer, weighted_buffer, constant, stop - start, lead)
        _load_block(block, reference, sensor, current, start)
        if coefficients is None:
            # No anchor given: the least-squares solution of this first block.
            anchor = _block_solution(block, block_weights, block_weight, block_sums)
            coefficients = _residual_map(anchor, constant, lead)
        gemm(-1.0, block.regressors, coefficients, 1.0, block.residuals)
        _block_products(block, block_weights, block_sums)
        # trace(E) and trace(Σ w s sᵀ) of the block in one small product (np.trace thrice per
        # block cost a tenth of the whole fit).
        block_trace, field_trace = traces @ flat_block_sums
        level = residual_trace / weight if weight > 0.0 else residual_level
        if level is not None and (
            block_trace
            > POOR_ANCHOR_RATIO * level * block_weight + _EXACT_RESIDUAL_FRACTION * field_trace
        ):
            # Move the anchor to the solution of everything so far, this block included, and
            # correct this block's residuals before they are squared: e ← e - Δ x.
            total_gram, total_regressor = _regression_blocks(
                sums + block_sums, constant, weight + block_weight, lead
            )
            delta = solve_scaled(total_gram, total_regressor).T
            _rebase_sums(sums, constant, weight, delta, lead)
            log.rebase(delta)
            anchor = cast(NDArray[np.float64], anchor) + delta  # set with the coefficients
            coefficients = _residual_map(anchor, constant, lead)
            delta_map = _residual_map(delta, constant, lead)
            gemm(-1.0, block.regressors, delta_map, 1.0, block.residuals)
            _block_products(block, block_weights, block_sums)
            residual_trace = float(np.trace(sums[k:, lead + 3 :]))
            block_trace = traces[0] @ flat_block_sums
        sums += block_sums
        log.add(block, block_sums, block_weights, block_weight)
        residual_trace += block_trace
        weight += block_weight
        count += stop - start if block_weights is None else int(np.count_nonzero(block_weights))
    if anchor is None:  # no rows with weight at all
        anchor = np.zeros((3, k))
    return sums, np.asarray(anchor, dtype=np.float64), count, weight, log.blocks()


@cache
def _moment_index(intercept: int, current: int) -> NDArray[np.intp]:
    """Where each entry of the sums ``Σ w z [c, s, e]ᵀ`` lies in a block's kernel moments.

    The sums are those of :func:`_linear_sums`, shape ``(k + 3, 6 + current)``; the moments
    the distinct products laid out as ``_compiled.MOMENTS`` (called on the compiled path only).
    """
    from magalign.reductions._compiled import MOMENTS

    triangle = {(0, 0): 0, (0, 1): 1, (0, 2): 2, (1, 1): 3, (1, 2): 4, (2, 2): 5}
    names = [("1", 0)] * intercept + [("c", 0)] * current
    names += [("s", axis) for axis in range(3)] + [("e", axis) for axis in range(3)]

    def position(row: tuple[str, int], column: tuple[str, int]) -> int:
        (a, i), (b, j) = row, column
        if a == "1":
            return int(MOMENTS[b]) + (0 if b == "c" else j)
        if a == "c" or b == "c":
            other, axis = (b, j) if a == "c" else (a, i)
            return int(MOMENTS["cc"]) if other == "c" else int(MOMENTS["c" + other]) + axis
        if a == b:
            return int(MOMENTS[a + b]) + triangle[min(i, j), max(i, j)]
        s_axis, e_axis = (i, j) if a == "s" else (j, i)
        return int(MOMENTS["se"]) + 3 * s_axis + e_axis

    return np.array([[position(row, column) for column in names[intercept:]] for row in names])


def _compiled_sums(
    kernels: ModuleType,
    reference: NDArray[np.float64],
    sensor: NDArray[np.float64],
    weights: NDArray[np.float64] | None,
    intercept: bool,
    anchor: NDArray[np.float64] | None,
    residual_level: float | None,
    current: NDArray[np.float64] | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], int, float, RegressionBlocks] | None:
    """:func:`_linear_sums` by the compiled kernel; None where the numpy loop must do it.

    The kernel sums every block about one anchor, in parallel; the anchor check of
    :data:`POOR_ANCHOR_RATIO` is then made block by block in row order, as the loop makes it.
    Where it fires (the anchor does not fit a block), or no row has weight, the numpy loop
    sums the chunk instead, so that what follows is the same.
    """
    m = sensor.shape[0]
    constant = 1 if intercept else 0
    lead = 0 if current is None else 1
    first = constant + lead
    k = first + 3
    if anchor is None:
        # The least-squares solution of the first block with weight, as the loop finds it.
        for start, stop in row_blocks(m):
            block_weights = None if weights is None else weights[start:stop]
            weight = float(stop - start if block_weights is None else np.sum(block_weights))
            if weight > 0.0:
                size = (first + 6) * (stop - start)
                block = _LinearBlock(
                    np.empty(size),
                    None if weights is None else np.empty(size),
                    constant,
                    stop - start,
                    lead,
                )
                _load_block(block, reference, sensor, current, start)
                solved = np.zeros((first + 6, 6 + lead), order="F")
                anchor = _block_solution(block, block_weights, weight, solved)
                break
        else:
            return None
    fine = m <= FINE_CHUNK_ROWS
    coefficients = _residual_map(anchor, constant, lead)
    moments, counts, _ = block_moments(
        kernels,
        reference,
        sensor,
        current,
        weights,
        coefficients,
        constant,
        FINE_BLOCK_ROWS if fine else BLOCK_ROWS,
    )
    at = kernels.MOMENTS
    group_starts = np.arange(0, moments.shape[0], BLOCK_ROWS // FINE_BLOCK_ROWS if fine else 1)
    # The sums of each block of BLOCK_ROWS rows, which the anchor check is made on.
    grouped = np.add.reduceat(moments, group_starts, axis=0) if fine else moments
    block_weight = grouped[:, at["weight"]]
    used = np.flatnonzero(block_weight > 0.0)
    if used.size == 0:
        return None
    weight_used = block_weight[used]
    diagonal = [0, 3, 5]  # (0, 0), (1, 1), (2, 2) of the upper triangles
    residual_traces = grouped[used][:, [at["ee"] + i for i in diagonal]].sum(axis=1)
    field_traces = grouped[used][:, [at["ss"] + i for i in diagonal]].sum(axis=1)
    weight_before = np.concatenate([[0.0], np.cumsum(weight_used)[:-1]])
    trace_before = np.concatenate([[0.0], np.cumsum(residual_traces)[:-1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        level = np.where(
            weight_before > 0.0,
            trace_before / np.where(weight_before > 0.0, weight_before, 1.0),
            np.nan if residual_level is None else residual_level,
        )
        poor = residual_traces > (
            POOR_ANCHOR_RATIO * level * weight_used + _EXACT_RESIDUAL_FRACTION * field_traces
        )
    if poor.any():
        return None
    index = _moment_index(constant, lead)
    sums = np.asfortranarray(grouped[used].sum(axis=0)[index])
    count = int(counts.sum())
    weight = float(np.sum(weight_used))
    if fine:
        # Every sub-block of the blocks used, as the loop logs them.
        group_of = np.repeat(
            np.arange(group_starts.size), np.diff(np.append(group_starts, moments.shape[0]))
        )
        logged_blocks = np.flatnonzero(np.isin(group_of, used))
        logged = moments[logged_blocks]
        rows = np.minimum(FINE_BLOCK_ROWS, m - FINE_BLOCK_ROWS * logged_blocks)
    else:
        logged = moments[used]
        rows = np.minimum(BLOCK_ROWS, m - BLOCK_ROWS * used)
    log = RegressionBlocks.from_sums(
        logged[:, index[:k]],
        rows.astype(np.int64),
        logged[:, at["weight"]],
        constant,
        current=lead,
    )
    return (
        sums,
        np.asarray(anchor, dtype=np.float64),
        count,
        weight,
        RegressionBlocks.empty(k).then(log),
    )


def _load_block(
    block: _LinearBlock,
    reference: NDArray[np.float64],
    sensor: NDArray[np.float64],
    current: NDArray[np.float64] | None,
    start: int,
) -> None:
    """Copy the block's rows from ``start`` into its columns (``r`` where ``e`` will be)."""
    stop = start + block.n
    np.copyto(block.sensor, sensor[start:stop].T)
    if current is not None and block.current is not None:
        np.copyto(block.current, current[start:stop])
    np.copyto(block.reference, reference[start:stop].T)  # becomes e = r - C0 x in place


def _block_solution(
    block: _LinearBlock,
    weights: NDArray[np.float64] | None,
    weight: float,
    out: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The least-squares ``C`` ``(3, k)`` of one block whose columns still hold ``r``.

    From the block's own normal equations, summed into ``out`` (overwritten).
    """
    current = 0 if block.current is None else 1
    intercept = block.rows.shape[0] - 6 - current
    _block_products(block, weights, out)
    gram, cross = _regression_blocks(out, intercept, weight, current)
    return solve_scaled(gram, cross).T


def _block_products(
    block: _LinearBlock, weights: NDArray[np.float64] | None, out: NDArray[np.float64]
) -> None:
    """``out ← Σ w z [c, s, e]ᵀ`` over one block whose columns hold ``z = [1, c, s, e]``."""
    if weights is not None:
        block.weigh(weights)
    gemm(1.0, block.left, block.products, 0.0, out, trans_a=1)


def _residual_map(
    anchor: NDArray[np.float64], intercept: int, current: int = 0
) -> NDArray[np.float64]:
    """``C0ᵀ`` with its rows in the order of the columns ``[1, c, s]``; Fortran order.

    ``anchor`` is ``[H, o, k]`` (the offset ``o`` and the interference ``k`` where fitted).
    """
    anchor = np.asarray(anchor, dtype=np.float64)
    first = intercept + current
    coefficients = np.empty((first + 3, 3), order="F")
    coefficients[first:] = anchor[:, :3].T
    if intercept:
        coefficients[0] = anchor[:, 3]
    if current:
        coefficients[intercept] = anchor[:, first + 2]
    return coefficients


def _regression_blocks(
    sums: NDArray[np.float64], intercept: int, weight: float, current: int = 0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(Σ w x xᵀ, Σ w x yᵀ)`` with ``x = [s, 1, c]`` from the sums of ``z = [1, c, s, y]``.

    ``sums`` is ``Σ w z [c, s, y]ᵀ`` as built by :func:`_linear_sums` (``y`` is ``r`` or
    ``e``); the constant ``1`` and the current ``c`` are there where fitted.
    """
    first = intercept + current
    lead = current
    k = first + 3
    gram = np.empty((k, k))
    block = sums[first:k, lead : lead + 3]
    gram[:3, :3] = symmetric(block)
    cross = np.empty((k, 3))
    cross[:3] = sums[first:k, lead + 3 :]
    if intercept:
        gram[:3, 3] = gram[3, :3] = sums[0, lead : lead + 3]
        gram[3, 3] = weight
        cross[3] = sums[0, lead + 3 :]
    if current:
        last = k - 1  # the current's regressor, after s and the constant
        gram[:3, last] = gram[last, :3] = sums[intercept, 1:4]  # Σ w c s
        gram[last, last] = sums[intercept, 0]  # Σ w c²
        if intercept:
            gram[3, last] = gram[last, 3] = sums[0, 0]  # Σ w c
        cross[last] = sums[intercept, 4:]
    return gram, cross


@dataclass(frozen=True, eq=False)
class LinearMoments:
    """Sufficient statistics of ``reference ≈ C @ x`` with ``x = [sensor, 1, current]``.

    The constant ``1`` (the affine model's offset) and the ``current`` (an interference fit's,
    any unit) are there where fitted; both are exact regressors, known without noise.

    Attributes
    ----------
    intercept : bool
        Whether the regressor carries a constant 1 (the affine model's offset).
    count : int
        Samples with a positive weight.
    weight : float
        Sum of the weights (``count`` when unweighted).
    gram : numpy.ndarray
        ``G = Σ w x xᵀ``, shape ``(k, k)`` with ``k = 3, 4`` or ``5``; nT² (and nT, 1, the
        current's unit).
    anchor : numpy.ndarray
        ``C0``, shape ``(3, k)``: the coefficients the residuals below are taken about.
    residual : numpy.ndarray
        ``E = Σ w e eᵀ`` with ``e = reference - C0 @ x``, shape ``(3, 3)``, nT².
    residual_regressor : numpy.ndarray
        ``P = Σ w x eᵀ``, shape ``(k, 3)``.
    blocks : RegressionBlocks or None
        ``(G_b, P_b)`` of consecutive blocks of rows about the same anchor, in row order, for
        a covariance that holds when residuals are correlated in time
        (:mod:`magalign.reductions.batches`); None where not gathered.
    current : bool
        Whether the regressor ends with a current (interference fit).
    current_sum : float
        ``Σ w c``, the current's weighted sum (the spread of a linear model's current is
        judged from it); 0 without one.
    current_peak : float
        The largest magnitude of the current over the rows, in its unit; 0 without one.
    """

    intercept: bool
    count: int
    weight: float
    gram: NDArray[np.float64]
    anchor: NDArray[np.float64]
    residual: NDArray[np.float64]
    residual_regressor: NDArray[np.float64]
    blocks: RegressionBlocks | None = None
    current: bool = False
    current_sum: float = 0.0
    current_peak: float = 0.0

    @classmethod
    def from_chunk(
        cls,
        reference: NDArray[np.float64],
        sensor: NDArray[np.float64],
        weights: NDArray[np.float64] | None = None,
        *,
        intercept: bool,
        anchor: NDArray[np.float64] | None = None,
        residual_level: float | None = None,
        current: NDArray[np.float64] | None = None,
    ) -> LinearMoments:
        """Statistic of one chunk of validated ``(m, 3)`` arrays and optional ``(m,)`` weights.

        Parameters
        ----------
        reference, sensor : numpy.ndarray
            Float64 arrays of shape ``(m, 3)``, nT, of any length and memory layout: they are
            read block by block and never copied whole.
        weights : numpy.ndarray, optional
            Non-negative weights, shape ``(m,)``.
        intercept : bool
            Regress on ``[sensor, 1]`` (affine) instead of ``sensor``.
        anchor : numpy.ndarray, optional
            Coefficients ``(3, k)`` to take the residuals about, usually the solution of an
            earlier chunk (see :meth:`hints`). Without it the least-squares solution of the
            chunk's first block (of :data:`BLOCK_ROWS` rows: the whole of a shorter chunk) is
            found first, which costs one more product over that block only. A block that the
            anchor does not fit moves it (see :data:`POOR_ANCHOR_RATIO`).
        residual_level : float, optional
            Mean square residual per sample about ``anchor`` of the data it came from, nT²:
            what the chunk's first block is judged against.
        current : numpy.ndarray, optional
            A current (or throttle), shape ``(m,)``, finite, any unit: one more exact
            regressor after the constant, for the interference ``k`` of
            ``reference ≈ H @ sensor + o + k · current``.
        """
        reference = np.asarray(reference, dtype=np.float64)
        sensor = np.asarray(sensor, dtype=np.float64)
        if current is not None:
            current = np.asarray(current, dtype=np.float64)
        sums, anchor, count, weight, blocks = _linear_sums(
            reference, sensor, weights, intercept, anchor, residual_level, current
        )
        constant = 1 if intercept else 0
        lead = 0 if current is None else 1
        gram, residual_regressor = _regression_blocks(sums, constant, weight, lead)
        residual = sums[constant + lead + 3 :, lead + 3 :]
        if current is None:
            return cls(
                intercept,
                count,
                weight,
                gram,
                anchor,
                symmetric(residual),
                residual_regressor,
                blocks,
            )
        peak = float(np.max(np.abs(current))) if current.size else 0.0
        total = float(np.sum(current) if weights is None else np.dot(weights, current))
        return cls(
            intercept,
            count,
            weight,
            gram,
            anchor,
            symmetric(residual),
            residual_regressor,
            blocks,
            True,
            total,
            peak,
        )

    def is_finite(self) -> bool:
        """Whether every moment is finite (false after a NaN or inf in the data)."""
        return all(
            bool(np.isfinite(value).all())
            for value in (self.gram, self.anchor, self.residual, self.residual_regressor)
        )

    def hints(self, previous: Mapping[str, Any]) -> Mapping[str, Any]:
        """Keyword arguments for later chunks: share this anchor, so that merging is a sum.

        Also the mean square residual about it, against which a later chunk judges whether the
        anchor fits its data; taken when the anchor is new (``previous`` otherwise). Empty while
        the statistic does not determine a solution (no weight yet, or fewer samples than
        regressors).
        """
        if not (self.weight > 0.0 and self.count > self.gram.shape[0]):
            return {}
        if previous.get("anchor") is self.anchor:
            return previous
        return {
            "anchor": self.anchor,
            "residual_level": _residual_level(self.residual, self.weight),
        }

    def rebased(self, anchor: NDArray[np.float64]) -> LinearMoments:
        """The same statistic with its residuals taken about another ``anchor`` ``(3, k)``."""
        delta = anchor - self.anchor
        residual_regressor, residual = shift_anchor(
            self.gram, self.residual_regressor, self.residual, delta
        )
        return LinearMoments(
            self.intercept,
            self.count,
            self.weight,
            self.gram,
            anchor,
            residual,
            residual_regressor,
            None if self.blocks is None else self.blocks.rebased(delta),
            self.current,
            self.current_sum,
            self.current_peak,
        )

    def merge(self, other: LinearMoments) -> LinearMoments:
        """Statistic of both chunks together: a sum, once both share one anchor.

        Statistics about different anchors are both moved to the solution of the two together
        first: moving residuals *towards* the solution keeps every sum small, while moving one
        statistic to the other's anchor could take it far from its data and lose digits.
        """
        if other.intercept != self.intercept:
            raise ValueError("Cannot merge moments of regressions with and without an intercept.")
        if other.current != self.current:
            raise ValueError("Cannot merge moments of regressions with and without a current.")
        first, second = self, other
        if not (other.anchor is self.anchor or np.array_equal(other.anchor, self.anchor)):
            gram = self.gram + other.gram
            cross = self.cross + other.cross
            target = solve_scaled(gram, cross.T).T
            first, second = self.rebased(target), other.rebased(target)
        return LinearMoments(
            self.intercept,
            self.count + other.count,
            self.weight + other.weight,
            first.gram + second.gram,
            first.anchor,
            first.residual + second.residual,
            first.residual_regressor + second.residual_regressor,
            None
            if first.blocks is None or second.blocks is None
            else first.blocks.then(second.blocks),
            self.current,
            self.current_sum + other.current_sum,
            max(self.current_peak, other.current_peak),
        )

    __add__ = merge

    @property
    def cross(self) -> NDArray[np.float64]:
        """``Σ w reference xᵀ``, shape ``(3, k)``."""
        return self.anchor @ self.gram + self.residual_regressor.T

    def solution(self) -> NDArray[np.float64]:
        """Least-squares coefficients ``C``, shape ``(3, k)``: solve ``C G = Σ w r xᵀ``."""
        return self.anchor + solve_scaled(self.gram, self.residual_regressor).T

    def residual_at(self, coefficients: NDArray[np.float64]) -> NDArray[np.float64]:
        """``S(C) = Σ w (r - C x)(r - C x)ᵀ`` for any coefficients ``(3, k)``, in nT²."""
        return self.rebased(np.asarray(coefficients, dtype=np.float64)).residual
