r"""The statistic of the algebraic ellipsoid fit: the scatter of the quadric's design vector.

The readings :math:`x` of a sensor turned in a uniform field satisfy a quadric
:math:`z^T A z + 2 b^T z + d = 0`, linear in the ten coefficients
:math:`v = (a, b, c, f, g, h, p, q, r, d)` of the design vector

.. math::

    D(z) = (z_1^2, z_2^2, z_3^2, 2 z_2 z_3, 2 z_1 z_3, 2 z_1 z_2, 2 z_1, 2 z_2, 2 z_3, 1),

with :math:`z` the readings moved and scaled into a unit box. :class:`QuadricScatter` holds
:math:`S = \sum_i w_i D(z_i) D(z_i)^T` (10×10), the sufficient statistic of every algebraic fit
of the quadric (:mod:`magalign.estimators.intrinsic`). Each chunk gives its own, in the box of
its readings; two merge by moving both into the box of their union (an affine change of
coordinates, :math:`z' = \alpha z + \beta`, under which the design vector transforms linearly,
:math:`D(z') = T D(z)`, so :math:`S' = T S T^T`) and adding. The same scatter gives the mean
and covariance of the readings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import symmetric
from magalign.reductions.engine import NoHints

__all__ = ["SCATTER_BLOCK_ROWS", "QuadricScatter"]

# Rows per block of the design matrix: 65,536 × 10 float64 (5 MiB) and its weighted copy stay
# small whatever the chunk.
SCATTER_BLOCK_ROWS = 1 << 16
# Entries of the design vector: the six quadratic monomials (i, j) with their factors, the
# three linear ones (factor 2), and the constant.
_QUADRATIC = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
_QUADRATIC_FACTOR = (1.0, 1.0, 1.0, 2.0, 2.0, 2.0)


def _design(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """``D(z)`` for rows ``z`` of shape ``(m, 3)``: shape ``(m, 10)``."""
    x, y, w = z[:, 0], z[:, 1], z[:, 2]
    return np.stack(
        [
            x * x,
            y * y,
            w * w,
            2 * y * w,
            2 * x * w,
            2 * x * y,
            2 * x,
            2 * y,
            2 * w,
            np.ones_like(x),
        ],
        axis=1,
    )


def _design_map(alpha: float, beta: NDArray[np.float64]) -> NDArray[np.float64]:
    """``T`` with ``D(alpha z + beta) = T @ D(z)`` for every ``z`` (exact)."""
    transform = np.zeros((10, 10))
    for row, ((i, j), factor) in enumerate(zip(_QUADRATIC, _QUADRATIC_FACTOR, strict=True)):
        # factor (α z_i + β_i)(α z_j + β_j) = factor α² z_i z_j + factor α β_j z_i
        #                                     + factor α β_i z_j + factor β_i β_j
        transform[row, row] = alpha * alpha
        transform[row, 6 + i] += factor * alpha * beta[j] / 2.0
        transform[row, 6 + j] += factor * alpha * beta[i] / 2.0
        transform[row, 9] = factor * beta[i] * beta[j]
    for i in range(3):
        transform[6 + i, 6 + i] = alpha
        transform[6 + i, 9] = 2.0 * beta[i]
    transform[9, 9] = 1.0
    return transform


def _box_frame(
    low: NDArray[np.float64], high: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float]:
    """Centre and half-size of the smallest cube about the box ``[low, high]``."""
    centre = 0.5 * (low + high)
    scale = 0.5 * float(np.max(high - low))
    return centre, scale if scale > 0.0 else 1.0


@dataclass(frozen=True, eq=False)
class QuadricScatter(NoHints):
    r"""The scatter :math:`S = \sum w D(z) D(z)^T` of the quadric design vector of a recording.

    Readings :math:`x` enter as :math:`z = (x - \text{centre}) / \text{scale}`, coordinates in
    the cube about the box of the readings, so that every entry of :math:`D` is at most 2 in
    magnitude and :math:`S` keeps its digits whatever the offset and unit.

    Attributes
    ----------
    count : int
        Readings with a positive weight.
    low, high : numpy.ndarray
        Componentwise minimum and maximum of those readings, shape ``(3,)``, unit of the data.
    centre : numpy.ndarray
        Shape ``(3,)``, unit of the data: the middle of the box.
    scale : float
        Half the longest side of the box, unit of the data (1 where the box is a point).
    scatter : numpy.ndarray
        :math:`S`, shape ``(10, 10)``, dimensionless (times the weights' unit).
    """

    count: int
    low: NDArray[np.float64]
    high: NDArray[np.float64]
    centre: NDArray[np.float64]
    scale: float
    scatter: NDArray[np.float64]

    @classmethod
    def from_chunk(
        cls, readings: NDArray[np.float64], weights: NDArray[np.float64] | None = None
    ) -> QuadricScatter:
        """Statistic of one chunk: readings ``(m, 3)`` and optional weights ``(m,)``.

        The chunk is read in blocks of :data:`SCATTER_BLOCK_ROWS` rows, in the box of the
        whole chunk.
        """
        if weights is not None:
            keep = weights > 0.0
            readings, weights = readings[keep], weights[keep]
        if readings.shape[0] == 0:
            return cls(
                0, np.full(3, np.inf), np.full(3, -np.inf), np.zeros(3), 1.0, np.zeros((10, 10))
            )
        low, high = readings.min(axis=0), readings.max(axis=0)
        centre, scale = _box_frame(low, high)
        scatter = np.zeros((10, 10))
        for start in range(0, readings.shape[0], SCATTER_BLOCK_ROWS):
            stop = start + SCATTER_BLOCK_ROWS
            design = _design((readings[start:stop] - centre) / scale)
            weighted = design if weights is None else design * weights[start:stop, None]
            scatter += weighted.T @ design
        return cls(readings.shape[0], low, high, centre, scale, symmetric(scatter))

    def moved(self, centre: NDArray[np.float64], scale: float) -> NDArray[np.float64]:
        """The scatter in the coordinates ``(x - centre) / scale``."""
        transform = _design_map(self.scale / scale, (self.centre - centre) / scale)
        return symmetric(transform @ self.scatter @ transform.T)

    def merge(self, other: QuadricScatter) -> QuadricScatter:
        """Statistic of both chunks: both moved into the box of their union, and added."""
        if other.count == 0:
            return self
        if self.count == 0:
            return other
        low, high = np.minimum(self.low, other.low), np.maximum(self.high, other.high)
        centre, scale = _box_frame(low, high)
        scatter = self.moved(centre, scale) + other.moved(centre, scale)
        return QuadricScatter(self.count + other.count, low, high, centre, scale, scatter)

    __add__ = merge

    def is_finite(self) -> bool:
        """Whether every entry is finite (false after a NaN or inf in the data)."""
        return bool(np.isfinite(self.scatter).all() and np.isfinite(self.centre).all())

    @property
    def weight(self) -> float:
        """Sum of the weights."""
        return float(self.scatter[9, 9])

    def spread(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Mean ``(3,)`` and covariance ``(3, 3)`` of the readings, unit of the data (squared)."""
        weight = self.weight
        mean = self.scatter[6:9, 9] / (2.0 * weight)
        second = self.scatter[6:9, 6:9] / (4.0 * weight)
        covariance = second - np.outer(mean, mean)
        return self.centre + self.scale * mean, self.scale**2 * symmetric(covariance)
