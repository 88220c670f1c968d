r"""The statistic of the paper's estimator (Eq. 7-8): normal equations of the squared rows.

Each squared reference component is regressed on the six quadratic products of the sensor's
components (Eq. 6); the third moments of those products give the estimate's first-order
covariance (:func:`magalign.estimators.paper.covariance`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import symmetric
from magalign.reductions._blocks import BLOCK_ROWS, Columns, gemm, row_blocks
from magalign.reductions.engine import NoHints

__all__ = ["QuadraticMoments"]


@dataclass(frozen=True, eq=False)
class QuadraticMoments(NoHints):
    """Normal equations of the paper's estimator (Eq. 7-8), for all three rows at once.

    Attributes
    ----------
    count : int
        Samples with a positive weight.
    gram : numpy.ndarray
        ``G₁G₁ᵀ = Σ w b bᵀ`` of the products ``b`` of Eq. 6, shape ``(6, 6)``, nT⁴.
    cross : numpy.ndarray
        ``G₁y = Σ w b yᵀ`` with ``y`` the squared reference components, shape ``(6, 3)``, nT⁴.
    third : numpy.ndarray
        ``Σ w b_j b_l b_m``, shape ``(6, 6, 6)``, nT⁶: the third moments of the products, which
        give the first-order covariance of the estimate
        (:func:`magalign.estimators.paper.covariance`).
    """

    count: int
    gram: NDArray[np.float64]
    cross: NDArray[np.float64]
    third: NDArray[np.float64]

    @classmethod
    def from_chunk(
        cls,
        reference: NDArray[np.float64],
        sensor: NDArray[np.float64],
        weights: NDArray[np.float64] | None = None,
    ) -> QuadraticMoments:
        """Statistic of one chunk of validated ``(m, 3)`` arrays and optional ``(m,)`` weights."""
        reference = np.asarray(reference, dtype=np.float64)
        sensor = np.asarray(sensor, dtype=np.float64)
        m = sensor.shape[0]
        weighted = weights is not None
        rows = min(m, BLOCK_ROWS)
        sensor_buffer = np.empty(3 * rows)
        # Columns b = (B2x², B2y², B2z², B2x·B2y, B2x·B2z, B2y·B2z) of Eq. 6, then y = r².
        buffer = np.empty(9 * rows)
        weighted_buffer = np.empty(6 * rows) if weighted else buffer
        normal = np.zeros((6, 9), order="F")  # [Σ w b bᵀ, Σ w b yᵀ]
        third = np.zeros((6, 6, 6))
        count = 0 if weighted else m
        columns = sensor_columns = weighted_columns = Columns(buffer, 9, 0)
        for start, stop in row_blocks(m):
            if columns.n != stop - start:  # the first block, and a short last one
                columns = Columns(buffer, 9, stop - start)
                sensor_columns = Columns(sensor_buffer, 3, stop - start)
                weighted_columns = Columns(weighted_buffer, 6, stop - start)
            s, b = sensor_columns.rows, columns.rows
            np.copyto(s, sensor[start:stop].T)
            np.multiply(s, s, out=b[:3])
            np.multiply(s[0], s[1:], out=b[3:5])
            np.multiply(s[1], s[2], out=b[5])
            block_reference = reference[start:stop].T
            np.multiply(block_reference, block_reference, out=b[6:])
            left = columns.matrix[:, :6]
            if weights is not None:
                block_weights = weights[start:stop]
                count += int(np.count_nonzero(block_weights > 0.0))
                np.multiply(b[:6], block_weights, out=weighted_columns.rows)
                left = weighted_columns.matrix
            gemm(1.0, left, columns.matrix, 1.0, normal, trans_a=1)
            products = b[:6]
            weighted_products = weighted_columns.rows if weighted else products
            for index in range(6):
                third[index] += (weighted_products * products[index]) @ products.T
        gram = normal[:, :6]
        return cls(count, symmetric(gram), np.ascontiguousarray(normal[:, 6:]), third)

    def is_finite(self) -> bool:
        """Whether every moment is finite."""
        return bool(
            np.isfinite(self.gram).all()
            and np.isfinite(self.cross).all()
            and np.isfinite(self.third).all()
        )

    def merge(self, other: QuadraticMoments) -> QuadraticMoments:
        """Statistic of both chunks together."""
        return QuadraticMoments(
            self.count + other.count,
            self.gram + other.gram,
            self.cross + other.cross,
            self.third + other.third,
        )

    __add__ = merge
