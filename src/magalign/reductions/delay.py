r"""The statistics of the delay fit: the sensor's own noise, and one Gauss-Newton pass's sums.

The delay fit of :mod:`magalign.estimators.delay` needs, besides alignment moments, two sums
over the rows that depend on their neighbours, and so are taken over windows of rows
(:func:`magalign.reductions.sources.windows`):

- :class:`DifferenceSums`: :math:`\sum_i \Delta^k s_i (\Delta^k s_i)^T` of the sensor's
  :math:`k`-th differences, from which its white-noise covariance follows (in a smooth field the
  differences are the noise's);
- :class:`DelaySums`: at a delay :math:`\tau` and an alignment :math:`(H, o)`, with
  :math:`Y = Y(i - \tau)` the spline through the sensor's rows, :math:`Y'` its derivative,
  :math:`x = [Y, 1]` and the residual :math:`e = r - H Y - o`, the sums
  :math:`\sum x x^T`, :math:`\sum Y' x^T`, :math:`\sum e x^T`, :math:`\sum Y' Y'^T`,
  :math:`\sum Y' e^T` and the residuals' lagged products :math:`\sum_i e_i e_{i+L}^T` for
  :math:`L = 0 … K`. Every quantity of the Gauss-Newton step and the sandwich covariance is a
  linear map of these, whatever the alignment model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.engine import NoHints

__all__ = ["DelaySums", "DifferenceSums"]


@dataclass(frozen=True, eq=False)
class DifferenceSums(NoHints):
    r"""Sums of the outer products of a signal's :math:`k`-th differences, and the row count.

    Attributes
    ----------
    rows : int
        Rows of the signal seen.
    differences : int
        Differences summed (``rows - k``).
    outer : numpy.ndarray
        :math:`\sum \Delta^k s (\Delta^k s)^T`, shape ``(3, 3)``.
    """

    rows: int
    differences: int
    outer: NDArray[np.float64]

    @classmethod
    def from_rows(cls, values: NDArray[np.float64], own_rows: int, order: int) -> DifferenceSums:
        """Sums of the differences ending in the last ``own_rows`` rows of ``values``.

        ``values`` holds those rows after up to ``order`` rows before them (fewer at the start
        of the signal): each difference is counted by the chunk its last row belongs to.
        """
        differences = np.diff(values, n=order, axis=0)
        return cls(own_rows, len(differences), differences.T @ differences)

    def merge(self, other: DifferenceSums) -> DifferenceSums:
        """Sums of both."""
        return DifferenceSums(
            self.rows + other.rows,
            self.differences + other.differences,
            self.outer + other.outer,
        )


@dataclass(frozen=True, eq=False)
class DelaySums(NoHints):
    r"""One Gauss-Newton pass of the delay fit at a delay and an alignment (module notes).

    Attributes
    ----------
    count : int
        Rows summed.
    regressor : numpy.ndarray
        :math:`\sum x x^T` with :math:`x = [Y, 1]`, shape ``(4, 4)``.
    slope_regressor : numpy.ndarray
        :math:`\sum Y' x^T`, shape ``(3, 4)``.
    residual_regressor : numpy.ndarray
        :math:`\sum e x^T`, shape ``(3, 4)``.
    slope : numpy.ndarray
        :math:`\sum Y' Y'^T`, shape ``(3, 3)``.
    slope_residual : numpy.ndarray
        :math:`\sum Y' e^T`, shape ``(3, 3)``.
    lagged : numpy.ndarray
        :math:`\sum_i e_i e_{i+L}^T` for :math:`L = 0 … K`, shape ``(K + 1, 3, 3)``.
    """

    count: int
    regressor: NDArray[np.float64]
    slope_regressor: NDArray[np.float64]
    residual_regressor: NDArray[np.float64]
    slope: NDArray[np.float64]
    slope_residual: NDArray[np.float64]
    lagged: NDArray[np.float64]

    @classmethod
    def from_rows(
        cls,
        shifted: NDArray[np.float64],
        slope: NDArray[np.float64],
        residual: NDArray[np.float64],
        *,
        own_rows: int,
        lags: int,
    ) -> DelaySums:
        """Sums over the first ``own_rows`` rows, the lagged products reaching further.

        Parameters
        ----------
        shifted, slope, residual : numpy.ndarray
            :math:`Y`, :math:`Y'` and :math:`e` of the chunk's own rows, followed by up to
            ``lags`` rows after them (the next rows of the recording, as far as it goes),
            ``(m, 3)`` each.
        own_rows : int
            The chunk's own rows, at the start of the arrays.
        lags : int
            :math:`K`.
        """
        y, d, e = shifted[:own_rows], slope[:own_rows], residual[:own_rows]
        x = np.column_stack([y, np.ones(own_rows)])
        lagged = np.empty((lags + 1, 3, 3))
        for lag in range(lags + 1):
            pairs = min(own_rows, len(residual) - lag)
            lagged[lag] = residual[:pairs].T @ residual[lag : lag + pairs]
        return cls(own_rows, x.T @ x, d.T @ x, e.T @ x, d.T @ d, d.T @ e, lagged)

    def merge(self, other: DelaySums) -> DelaySums:
        """Sums of both."""
        return DelaySums(
            self.count + other.count,
            self.regressor + other.regressor,
            self.slope_regressor + other.slope_regressor,
            self.residual_regressor + other.residual_regressor,
            self.slope + other.slope,
            self.slope_residual + other.slope_residual,
            self.lagged + other.lagged,
        )
