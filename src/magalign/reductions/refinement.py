r"""The statistic of the intrinsic refinement: one Gauss-Newton pass's sums, at given parameters.

The refinement of :mod:`magalign.estimators.intrinsic` minimises
:math:`\sum_i w_i r_i^2` with :math:`r_i = \lVert M (x_i - o) \rVert - F`. At parameters
:math:`\theta` one pass over the readings gives :math:`J^T W J`, :math:`J^T W r` and
:math:`\sum w r^2` (with :math:`u = M (x - o) / \lVert M (x - o) \rVert`,
:math:`\partial r / \partial o = -u^T M` and :math:`\partial r / \partial M_{jk} = u_j (x - o)_k`),
all sums that merge by addition; and which cells of an equal-area grid on the sphere of
directions the calibrated readings fall into, for the coverage.

With a current :math:`c` (a motor's, whose wires add :math:`k c` to the raw reading, ArduPilot's
compassmot) the residual is :math:`r_i = \lVert M (x_i - o - k c_i) \rVert - F`, the
parameters gain the three of :math:`k` after the matrix's, and
:math:`\partial r / \partial k = -c\, u^T M`: the offset's columns times the current.

The same sums are kept per block of consecutive rows (:class:`RefinementBlocks`): the normal
matrix :math:`N_b = J_b^T W_b J_b` and gradient :math:`g_b = J_b^T W_b r_b` of each block, from
which the fit forms a covariance that holds when the residuals are correlated in time (the
delete-one-batch jackknife of :mod:`magalign.estimators.long_run`). They cost nothing more than
the totals: the products are formed block by block in one batched product, and the totals are
their sum. Memory stays bounded: past :data:`~magalign.reductions.batches.MAX_BLOCKS` blocks,
neighbours are summed pairwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import symmetric
from magalign.models import INTRINSIC_PARAMETER_NAMES, intrinsic_matrix
from magalign.reductions._blocks import BLOCK_ROWS
from magalign.reductions.batches import (
    FINE_BLOCK_ROWS,
    FINE_CHUNK_ROWS,
    MAX_BLOCKS,
    equal_row_batches,
)
from magalign.reductions.engine import NoHints

__all__ = [
    "COVERAGE_CELLS",
    "REFINEMENT_BLOCK_ROWS",
    "RefinementBlocks",
    "RefinementSums",
    "cells_hit",
    "jacobian",
]

# Rows per block: the Jacobian of a block (65,536 × 10 float64, 5 MiB) and its few temporaries
# stay small whatever the chunk. A multiple of the rows of the blocks kept for the long-run
# covariance (FINE_BLOCK_ROWS, BLOCK_ROWS), so that those never straddle two of these.
REFINEMENT_BLOCK_ROWS = 1 << 16
# Coverage of the sphere of directions: the calibrated directions fall into the cells of an
# equal-area grid of 10 bands of equal height in z (equal areas, by Archimedes' hat-box theorem)
# by 10 sectors of longitude.
COVERAGE_BANDS = 10
COVERAGE_SECTORS = 10
COVERAGE_CELLS = COVERAGE_BANDS * COVERAGE_SECTORS
# Upper-triangular entries (row, column) of the ellipsoid's matrix, in parameter order.
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def jacobian(
    model: str,
    directions: NDArray[np.float64],
    centred: NDArray[np.float64],
    matrix: NDArray[np.float64],
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """``∂r/∂θ``, shape ``(m, p)``, for unit calibrated directions ``u`` and ``d = x - o``.

    Written into the first ``p`` columns of ``out`` where given (shape ``(m, p + k)``).
    """
    u, d = directions, centred
    if out is None:
        out = np.empty((u.shape[0], len(INTRINSIC_PARAMETER_NAMES[model])))
    np.matmul(u, -matrix, out=out[:, :3])  # ∂r/∂o = -uᵀ M
    if model == "sphere":
        np.einsum("ij,ij->i", u, d, out=out[:, 3])
    elif model == "diagonal":
        np.multiply(u, d, out=out[:, 3:6])
    else:
        for column, (j, k) in enumerate(_UPPER, start=3):
            np.multiply(u[:, j], d[:, k], out=out[:, column])
            if j != k:
                out[:, column] += u[:, k] * d[:, j]
    return out[:, : len(INTRINSIC_PARAMETER_NAMES[model])]


@dataclass(frozen=True, eq=False)
class RefinementBlocks:
    r"""The sums of consecutive blocks of rows, in row order, at the parameters of one pass.

    Blocks of :data:`~magalign.reductions.batches.FINE_BLOCK_ROWS` rows in a chunk of at most
    :data:`~magalign.reductions.batches.FINE_CHUNK_ROWS` rows, of
    :data:`~magalign.reductions._blocks.BLOCK_ROWS` in a longer one (counted among the rows of
    positive weight).

    Attributes
    ----------
    rows : numpy.ndarray
        Readings per block, shape ``(M,)``, int64.
    weight : numpy.ndarray
        :math:`\sum_b w` per block, shape ``(M,)``.
    products : numpy.ndarray
        :math:`[J_b, r_b]^T W_b [J_b, r_b]` per block, shape ``(M, p + 1, p + 1)``: the normal
        matrix :math:`N_b` in ``[:, :p, :p]``, the gradient :math:`g_b` in ``[:, :p, p]``, the
        cost :math:`\sum_b w r^2` in ``[:, p, p]`` (unit of the data squared).
    """

    rows: NDArray[np.int64]
    weight: NDArray[np.float64]
    products: NDArray[np.float64]

    @property
    def count(self) -> int:
        """Number of blocks ``M``."""
        return int(self.rows.size)

    @property
    def normal(self) -> NDArray[np.float64]:
        """:math:`N_b`, shape ``(M, p, p)``."""
        return self.products[:, :-1, :-1]

    @property
    def gradient(self) -> NDArray[np.float64]:
        """:math:`g_b`, shape ``(M, p)``."""
        return self.products[:, :-1, -1]

    def then(self, other: RefinementBlocks) -> RefinementBlocks:
        """These blocks followed by ``other``'s, coarsened to stay bounded."""
        joined = RefinementBlocks(
            np.concatenate([self.rows, other.rows]),
            np.concatenate([self.weight, other.weight]),
            np.concatenate([self.products, other.products]),
        )
        while joined.count > MAX_BLOCKS:
            joined = joined.grouped(np.arange(0, joined.count, 2))
        return joined

    def grouped(self, starts: NDArray[np.int64]) -> RefinementBlocks:
        """Consecutive blocks summed into groups beginning at the block indices ``starts``."""
        return RefinementBlocks(
            np.add.reduceat(self.rows, starts),
            np.add.reduceat(self.weight, starts),
            np.add.reduceat(self.products, starts, axis=0),
        )

    def batches(self, count: int) -> NDArray[np.int64]:
        """Start index of each of about ``count`` batches of consecutive blocks, equal in rows.

        Fewer batches where there are fewer blocks; every batch holds at least one block.
        """
        return equal_row_batches(self.rows, count)


@dataclass(frozen=True, eq=False)
class RefinementSums(NoHints):
    r"""One pass of the refinement at parameters :math:`\theta`: sums that merge by addition.

    Attributes
    ----------
    count : int
        Readings with a positive weight.
    weight : float
        :math:`\sum w`.
    cost : float
        :math:`\sum w r^2`, unit of the data squared (1 where the target is unit magnitude).
    residual_sum : float
        :math:`\sum w r`.
    normal : numpy.ndarray
        :math:`J^T W J`, shape ``(p, p)``.
    gradient : numpy.ndarray
        :math:`J^T W r`, shape ``(p,)``.
    hits : numpy.ndarray
        Boolean, shape ``(COVERAGE_CELLS,)``: which cells of directions the calibrated readings
        fell into.
    blocks : RefinementBlocks
        The same sums per block of consecutive rows, in row order (those of chunks merged in
        the order of their rows).
    current_peak : float
        The largest magnitude of the current among the readings of positive weight, in its
        unit; 0 without a current.
    """

    count: int
    weight: float
    cost: float
    residual_sum: float
    normal: NDArray[np.float64]
    gradient: NDArray[np.float64]
    hits: NDArray[np.bool_]
    blocks: RefinementBlocks
    current_peak: float = 0.0

    @classmethod
    def from_chunk(
        cls,
        readings: NDArray[np.float64],
        weights: NDArray[np.float64] | None,
        *,
        model: str,
        parameters: NDArray[np.float64],
        target: float,
        current: NDArray[np.float64] | None = None,
    ) -> RefinementSums:
        """Sums over one chunk of readings ``(m, 3)`` and optional weights ``(m,)``.

        With a ``current`` ``(m,)``, ``parameters`` end with the interference ``k`` ``(3,)``
        (raw unit per current unit), taken off the readings before the offset. The chunk is
        read in blocks of :data:`REFINEMENT_BLOCK_ROWS` rows.
        """
        if weights is not None:
            keep = weights > 0.0
            readings, weights = readings[keep], weights[keep]
            if current is not None:
                current = current[keep]
        n_model = len(INTRINSIC_PARAMETER_NAMES[model])
        offset, matrix = parameters[:3], intrinsic_matrix(model, parameters[3:n_model])
        n_parameters = n_model if current is None else n_model + 3
        interference = parameters[n_model : n_model + 3]
        # Blocks of the long-run covariance: fine in a chunk short enough that its blocks are
        # few (FINE_CHUNK_ROWS / FINE_BLOCK_ROWS = 1024), coarse in a longer one.
        block_rows = FINE_BLOCK_ROWS if readings.shape[0] <= FINE_CHUNK_ROWS else BLOCK_ROWS
        parts: list[NDArray[np.float64]] = []
        residual_sum = 0.0
        hits = np.zeros(COVERAGE_CELLS, dtype=bool)
        for start in range(0, readings.shape[0], REFINEMENT_BLOCK_ROWS):
            stop = start + REFINEMENT_BLOCK_ROWS
            centred = readings[start:stop] - offset
            if current is not None:
                centred -= np.multiply.outer(current[start:stop], interference)
            calibrated = centred @ matrix.T
            magnitude = np.sqrt(np.einsum("ij,ij->i", calibrated, calibrated))
            # A reading exactly at the offset has no direction: its residual is -F, its
            # gradient 0.
            directions = np.divide(
                calibrated,
                magnitude[:, None],
                out=np.zeros_like(calibrated),
                where=magnitude[:, None] > 0,
            )
            # The columns [J, r], so that one matrix product gives JᵀWJ, JᵀWr and rᵀWr
            # together (separate BLAS calls on a busy machine cost more in threading than in
            # arithmetic).
            columns = np.empty((centred.shape[0], n_parameters + 1))
            jacobian(model, directions, centred, matrix, out=columns)
            if current is not None:  # ∂r/∂k = c ∂r/∂o
                np.multiply(
                    columns[:, :3], current[start:stop, None], out=columns[:, n_model:n_parameters]
                )
            np.subtract(magnitude, target, out=columns[:, n_parameters])
            weighted = columns if weights is None else columns * weights[start:stop, None]
            parts.append(_block_products(weighted, columns, block_rows))
            residual_sum += float(weighted[:, -1].sum())
            hits |= cells_hit(directions[magnitude > 0])
        m = readings.shape[0]
        if parts:
            block_products = np.concatenate(parts)
        else:
            block_products = np.zeros((0, n_parameters + 1, n_parameters + 1))
        starts = np.arange(0, m, block_rows)
        rows = np.diff(np.append(starts, m)).astype(np.int64)
        block_weight = rows.astype(np.float64) if weights is None else _block_sums(weights, starts)
        products = symmetric(block_products.sum(axis=0))
        return cls(
            count=m,
            weight=float(m if weights is None else weights.sum()),
            cost=float(products[-1, -1]),
            residual_sum=residual_sum,
            normal=products[:-1, :-1].copy(),
            gradient=products[:-1, -1].copy(),
            hits=hits,
            blocks=RefinementBlocks(rows, block_weight, block_products),
            current_peak=(
                float(np.max(np.abs(current))) if current is not None and current.size else 0.0
            ),
        )

    def merge(self, other: RefinementSums) -> RefinementSums:
        """Sums of both chunks."""
        return RefinementSums(
            self.count + other.count,
            self.weight + other.weight,
            self.cost + other.cost,
            self.residual_sum + other.residual_sum,
            self.normal + other.normal,
            self.gradient + other.gradient,
            self.hits | other.hits,
            self.blocks.then(other.blocks),
            max(self.current_peak, other.current_peak),
        )

    __add__ = merge


def _block_products(
    weighted: NDArray[np.float64], columns: NDArray[np.float64], block_rows: int
) -> NDArray[np.float64]:
    """``Σ_b (w [J, r])ᵀ [J, r]`` of each block of ``block_rows`` rows, ``(M, p + 1, p + 1)``.

    One batched product over the whole blocks (as fast as one product of all the rows), one
    more for a last partial block.
    """
    m, k = columns.shape
    full = m // block_rows
    span = full * block_rows
    parts = []
    if full:
        left = weighted[:span].reshape(full, block_rows, k).transpose(0, 2, 1)
        parts.append(np.matmul(left, columns[:span].reshape(full, block_rows, k)))
    if span < m:
        parts.append((weighted[span:].T @ columns[span:])[None])
    return np.concatenate(parts) if parts else np.zeros((0, k, k))


def _block_sums(values: NDArray[np.float64], starts: NDArray[np.int64]) -> NDArray[np.float64]:
    """Sums of ``values`` over the blocks beginning at ``starts`` (none where there are none)."""
    if starts.size == 0:
        return np.zeros(0)
    return np.asarray(np.add.reduceat(values, starts), dtype=np.float64)


def cells_hit(directions: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which cells of the equal-area grid the unit ``directions`` ``(m, 3)`` fall into."""
    band = np.minimum(
        ((directions[:, 2] + 1.0) * (COVERAGE_BANDS / 2.0)).astype(np.int64), COVERAGE_BANDS - 1
    )
    longitude = np.arctan2(directions[:, 1], directions[:, 0])  # [-π, π]
    sector = np.minimum(
        ((longitude + np.pi) * (COVERAGE_SECTORS / (2.0 * np.pi))).astype(np.int64),
        COVERAGE_SECTORS - 1,
    )
    hits = np.zeros(COVERAGE_CELLS, dtype=bool)
    hits[np.clip(band, 0, COVERAGE_BANDS - 1) * COVERAGE_SECTORS + sector] = True
    return hits
