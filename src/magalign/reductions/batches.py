r"""Regression sums of consecutive blocks of rows: what a long-run covariance is built from.

A fit's covariance from one residual covariance :math:`\Sigma` (``Σ ⊗ G⁻¹``) assumes residuals
independent from row to row. Real residuals are not: a field that is not quite uniform along
the path, or errors of a reference, stay correlated over hundreds of samples, and the
independent-residual covariance is then too small by the ratio of the long-run to the
one-sample variance of the scores. The scores of a regression are sums over rows, so their sums
over consecutive blocks of rows come from the same moments as the fit, block by block:
with :math:`G_b = \sum_{i \in b} w_i x_i x_i^T` and :math:`P_b = \sum_{i \in b} w_i x_i e_i^T`
about the anchor :math:`C_0`, the score of block :math:`b` at coefficients
:math:`C = C_0 + \Delta` is

.. math::

    S_b(C) = \sum_{i \in b} w_i x_i (r_i - C x_i)^T = P_b - G_b \Delta^T .

:class:`RegressionBlocks` keeps :math:`(G_b, P_b)` for every block, in row order, inside
:class:`~magalign.reductions.linear.LinearMoments`; the estimator groups them into batches and
forms the batch-means covariance (:mod:`magalign.estimators.long_run`). Memory stays bounded:
past :data:`MAX_BLOCKS` blocks, neighbours are summed pairwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "FINE_BLOCK_ROWS",
    "FINE_CHUNK_ROWS",
    "MAX_BLOCKS",
    "RegressionBlocks",
    "equal_row_batches",
]

# Blocks kept at most; beyond, pairs of neighbours are summed. Batches of a long-run covariance
# number a few dozen, so a few thousand blocks leave every batch boundary within a fraction of
# a percent of where it would fall at the finest grain.
MAX_BLOCKS = 4096
# A chunk of at most this many rows is summed in blocks of FINE_BLOCK_ROWS rows rather than the
# work buffer's 8192: a recording of a minute at a few hundred hertz needs batches of a
# thousand rows or so, and the extra products cost milliseconds at this size.
FINE_CHUNK_ROWS = 1 << 17
FINE_BLOCK_ROWS = 128


@dataclass(frozen=True, eq=False)
class RegressionBlocks:
    """``(G_b, P_b)`` of consecutive blocks of rows, about one anchor, in row order.

    Attributes
    ----------
    rows : numpy.ndarray
        Rows per block, shape ``(M,)``, int64.
    weight : numpy.ndarray
        ``Σ w`` per block, shape ``(M,)``.
    gram : numpy.ndarray
        ``G_b = Σ w x xᵀ``, shape ``(M, k, k)``.
    residual_regressor : numpy.ndarray
        ``P_b = Σ w x eᵀ`` with ``e = r - C0 x``, shape ``(M, k, 3)``.
    """

    rows: NDArray[np.int64]
    weight: NDArray[np.float64]
    gram: NDArray[np.float64]
    residual_regressor: NDArray[np.float64]

    @classmethod
    def empty(cls, k: int) -> RegressionBlocks:
        """No blocks, for regressors of length ``k``."""
        return cls(
            np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, k, k)), np.zeros((0, k, 3))
        )

    @classmethod
    def from_sums(
        cls,
        sums: NDArray[np.float64],
        rows: NDArray[np.int64],
        weight: NDArray[np.float64],
        first: int,
        *,
        current: int = 0,
    ) -> RegressionBlocks:
        """From stacked block sums ``Σ w z [c, s, e]ᵀ`` with ``z = [1, c, s]`` (where fitted).

        Parameters
        ----------
        sums : numpy.ndarray
            Shape ``(M, k, 6 + current)``: the regressor rows of each block's products
            (``k = first + current + 3``); the constant regressor's row first where ``first``
            is 1, then the current's row (and its column first) where ``current`` is 1.
        rows, weight : numpy.ndarray
            Rows and ``Σ w`` per block, shape ``(M,)``.
        first : int
            1 for the affine regressor ``[s, 1]`` (with the constant's row first in ``sums``),
            else 0.
        current : int, optional
            1 for a current regressor after the others (``x = [s, 1, c]``), else 0.
        """
        intercept = first
        first = intercept + current
        lead = current
        k = first + 3
        m = sums.shape[0]
        gram = np.empty((m, k, k))
        gram[:, :3, :3] = sums[:, first:k, lead : lead + 3]
        residual_regressor = np.empty((m, k, 3))
        residual_regressor[:, :3] = sums[:, first:k, lead + 3 :]
        if intercept:
            gram[:, :3, 3] = gram[:, 3, :3] = sums[:, 0, lead : lead + 3]
            gram[:, 3, 3] = weight
            residual_regressor[:, 3] = sums[:, 0, lead + 3 :]
        if current:
            last = k - 1
            gram[:, :3, last] = gram[:, last, :3] = sums[:, intercept, 1:4]
            gram[:, last, last] = sums[:, intercept, 0]
            if intercept:
                gram[:, 3, last] = gram[:, last, 3] = sums[:, 0, 0]
            residual_regressor[:, last] = sums[:, intercept, 4:]
        gram = 0.5 * (gram + np.swapaxes(gram, 1, 2))
        return cls(
            np.asarray(rows, dtype=np.int64), np.asarray(weight, float), gram, residual_regressor
        )

    @property
    def count(self) -> int:
        """Number of blocks ``M``."""
        return int(self.rows.size)

    def rebased(self, delta: NDArray[np.float64]) -> RegressionBlocks:
        """The same blocks about the anchor ``C0 + delta`` (``delta`` shape ``(3, k)``)."""
        moved = self.residual_regressor - self.gram @ np.asarray(delta, dtype=np.float64).T
        return RegressionBlocks(self.rows, self.weight, self.gram, moved)

    def then(self, other: RegressionBlocks) -> RegressionBlocks:
        """These blocks followed by ``other``'s (same anchor), coarsened to stay bounded."""
        joined = RegressionBlocks(
            np.concatenate([self.rows, other.rows]),
            np.concatenate([self.weight, other.weight]),
            np.concatenate([self.gram, other.gram]),
            np.concatenate([self.residual_regressor, other.residual_regressor]),
        )
        while joined.count > MAX_BLOCKS:
            joined = joined._pairs()
        return joined

    def _pairs(self) -> RegressionBlocks:
        """Neighbours summed pairwise (a last odd block kept alone)."""
        return self.grouped(np.arange(0, self.count, 2))

    def grouped(self, starts: NDArray[np.int64]) -> RegressionBlocks:
        """Consecutive blocks summed into groups beginning at the block indices ``starts``."""
        return RegressionBlocks(
            np.add.reduceat(self.rows, starts),
            np.add.reduceat(self.weight, starts),
            np.add.reduceat(self.gram, starts, axis=0),
            np.add.reduceat(self.residual_regressor, starts, axis=0),
        )

    def scores(
        self, coefficients: NDArray[np.float64], anchor: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``S_b(C) = P_b - G_b Δᵀ`` of every block at ``C = coefficients``, shape ``(M, k, 3)``.

        ``anchor`` is the anchor the blocks are about, ``(3, k)``.
        """
        delta = np.asarray(coefficients, dtype=np.float64) - anchor
        return np.asarray(self.residual_regressor - self.gram @ delta.T, dtype=np.float64)

    def batches(self, count: int) -> NDArray[np.int64]:
        """Start index of each of about ``count`` batches of consecutive blocks, equal in rows.

        Fewer batches where there are fewer blocks; every batch holds at least one block.
        """
        return equal_row_batches(self.rows, count)


def equal_row_batches(rows: NDArray[np.int64], count: int) -> NDArray[np.int64]:
    """Start index of each of about ``count`` batches of consecutive blocks, equal in rows.

    Parameters
    ----------
    rows : numpy.ndarray
        Rows per block, in row order, shape ``(M,)``.
    count : int
        Batches wanted.

    Returns
    -------
    numpy.ndarray
        Index of each batch's first block, increasing; fewer than ``count`` where there are
        fewer blocks (every batch holds at least one block), empty for no blocks.
    """
    if rows.size == 0:
        return np.zeros(0, dtype=np.int64)
    cumulative = np.cumsum(rows)
    targets = cumulative[-1] * np.arange(count) / count
    # The batch that should start at row t starts with the block that holds row t.
    starts = np.unique(np.searchsorted(cumulative, targets, side="right"))
    return np.asarray(starts[starts < rows.size], dtype=np.int64)
