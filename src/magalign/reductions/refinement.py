r"""The statistic of the intrinsic refinement: one Gauss-Newton pass's sums, at given parameters.

The refinement of :mod:`magalign.estimators.intrinsic` minimises
:math:`\sum_i w_i r_i^2` with :math:`r_i = \lVert M (x_i - o) \rVert - F`. At parameters
:math:`\theta` one pass over the readings gives :math:`J^T W J`, :math:`J^T W r` and
:math:`\sum w r^2` (with :math:`u = M (x - o) / \lVert M (x - o) \rVert`,
:math:`\partial r / \partial o = -u^T M` and :math:`\partial r / \partial M_{jk} = u_j (x - o)_k`),
all sums that merge by addition; and which cells of an equal-area grid on the sphere of
directions the calibrated readings fall into, for the coverage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import symmetric
from magalign.models import INTRINSIC_PARAMETER_NAMES, intrinsic_matrix
from magalign.reductions.engine import NoHints

__all__ = [
    "COVERAGE_CELLS",
    "REFINEMENT_BLOCK_ROWS",
    "RefinementSums",
    "cells_hit",
    "jacobian",
]

# Rows per block: the Jacobian of a block (65,536 × 10 float64, 5 MiB) and its few temporaries
# stay small whatever the chunk.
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
    """

    count: int
    weight: float
    cost: float
    residual_sum: float
    normal: NDArray[np.float64]
    gradient: NDArray[np.float64]
    hits: NDArray[np.bool_]

    @classmethod
    def from_chunk(
        cls,
        readings: NDArray[np.float64],
        weights: NDArray[np.float64] | None,
        *,
        model: str,
        parameters: NDArray[np.float64],
        target: float,
    ) -> RefinementSums:
        """Sums over one chunk of readings ``(m, 3)`` and optional weights ``(m,)``.

        The chunk is read in blocks of :data:`REFINEMENT_BLOCK_ROWS` rows.
        """
        if weights is not None:
            keep = weights > 0.0
            readings, weights = readings[keep], weights[keep]
        offset, matrix = parameters[:3], intrinsic_matrix(model, parameters[3:])
        n_parameters = len(INTRINSIC_PARAMETER_NAMES[model])
        products = np.zeros((n_parameters + 1, n_parameters + 1))
        residual_sum = 0.0
        hits = np.zeros(COVERAGE_CELLS, dtype=bool)
        for start in range(0, readings.shape[0], REFINEMENT_BLOCK_ROWS):
            stop = start + REFINEMENT_BLOCK_ROWS
            centred = readings[start:stop] - offset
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
            np.subtract(magnitude, target, out=columns[:, n_parameters])
            weighted = columns if weights is None else columns * weights[start:stop, None]
            products += weighted.T @ columns
            residual_sum += float(weighted[:, -1].sum())
            hits |= cells_hit(directions[magnitude > 0])
        products = symmetric(products)
        return cls(
            count=readings.shape[0],
            weight=float(readings.shape[0] if weights is None else weights.sum()),
            cost=float(products[-1, -1]),
            residual_sum=residual_sum,
            normal=products[:-1, :-1].copy(),
            gradient=products[:-1, -1].copy(),
            hits=hits,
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
        )

    __add__ = merge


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
