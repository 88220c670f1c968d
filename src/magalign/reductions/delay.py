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
  linear map of these, whatever the alignment model; with :math:`\sum Y'' e^T` (the
  spline's second derivative) they also give the exact curvature of the profile in :math:`\tau`;
- :class:`StreamSums`: how many of the sensor's rows repeat their predecessor exactly, and how
  many are the midpoint of their neighbours (an upsampled stream: a sensor sampling slower than
  the rate the rows come at, its samples held or interpolated in between);
- :class:`ProfileSums`: at each delay :math:`\tau_j` of a grid and for each of :math:`K`
  contiguous segments of the rows, the moments :math:`\sum \lVert r \rVert^2`,
  :math:`\sum x x^T` and :math:`\sum r x^T` of :math:`x = [Y(i - \tau_j), 1]`: the residual
  sum of the best alignment at every :math:`\tau_j` follows from them, for all the rows or for
  all but one segment (the jackknife), without another pass.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.engine import NoHints

__all__ = ["DelaySums", "DifferenceSums", "ProfileSums", "StreamSums"]

# A row is the midpoint of its neighbours when every component is within this fraction of the
# largest of the three rows' components: 1e-8 keeps midpoints written with eight significant
# digits, while white noise of 1 nT in a 50 µT field lands that close (0.5 mnT on all three
# components) on about 2e-9 of the rows.
MIDPOINT_RELATIVE_TOLERANCE = 1e-8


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
    curvature_residual : numpy.ndarray
        :math:`\sum Y'' e^T`, shape ``(3, 3)``.
    """

    count: int
    regressor: NDArray[np.float64]
    slope_regressor: NDArray[np.float64]
    residual_regressor: NDArray[np.float64]
    slope: NDArray[np.float64]
    slope_residual: NDArray[np.float64]
    lagged: NDArray[np.float64]
    curvature_residual: NDArray[np.float64]

    @classmethod
    def from_rows(
        cls,
        shifted: NDArray[np.float64],
        slope: NDArray[np.float64],
        residual: NDArray[np.float64],
        curvature: NDArray[np.float64],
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
        curvature : numpy.ndarray
            :math:`Y''` of the chunk's own rows, ``(own_rows, 3)`` or longer.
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
        c = curvature[:own_rows]
        return cls(own_rows, x.T @ x, d.T @ x, e.T @ x, d.T @ d, d.T @ e, lagged, c.T @ e)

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
            self.curvature_residual + other.curvature_residual,
        )


@dataclass(frozen=True, eq=False)
class StreamSums(NoHints):
    """Counts of a stream's rows that repeat their predecessor or interpolate their neighbours.

    Attributes
    ----------
    rows : int
        Rows seen.
    repeated : int
        Rows equal to the row before them in every component.
    interpolated : int
        Rows, not repeated, within :data:`MIDPOINT_RELATIVE_TOLERANCE` of the midpoint of the
        rows before and after them in every component.
    """

    rows: int
    repeated: int
    interpolated: int

    @classmethod
    def from_rows(cls, values: NDArray[np.float64], first: int, own_rows: int) -> StreamSums:
        """Counts over the rows ``values[first : first + own_rows]``.

        ``values`` holds those rows with up to one row before them (``first`` is 0 or 1: 0 at
        the start of the stream) and up to two after. A row's following neighbour is the next
        row, or the one after it where the next repeats the row (a held midpoint). A row without
        a neighbour on one side is not tested against it (the first row is new, the last is no
        midpoint).
        """
        rows = np.arange(first, first + own_rows)
        last = len(values) - 1
        current = values[rows]
        previous = values[np.maximum(rows - 1, 0)]
        repeated = (rows >= 1) & np.all(current == previous, axis=1)
        following = values[np.minimum(rows + 1, last)]
        held = np.all(following == current, axis=1) & (rows + 2 <= last)
        following[held] = values[np.minimum(rows + 2, last)][held]
        has_both = (rows >= 1) & (rows + 1 <= last)
        scale = np.maximum(
            np.abs(current).max(axis=1), np.maximum(np.abs(previous), np.abs(following)).max(axis=1)
        )
        midpoint = np.all(
            np.abs(current - 0.5 * (previous + following))
            <= MIDPOINT_RELATIVE_TOLERANCE * scale[:, None],
            axis=1,
        )
        interpolated = has_both & midpoint & ~repeated & ~np.all(following == current, axis=1)
        return cls(own_rows, int(repeated.sum()), int(interpolated.sum()))

    def merge(self, other: StreamSums) -> StreamSums:
        """Counts of both."""
        return StreamSums(
            self.rows + other.rows,
            self.repeated + other.repeated,
            self.interpolated + other.interpolated,
        )


@dataclass(frozen=True, eq=False)
class ProfileSums(NoHints):
    r"""Alignment moments at each delay of a grid, for each contiguous segment of the rows.

    With :math:`x = [Y(i - \tau_j), 1]` the sensor interpolated at the grid's delay
    :math:`\tau_j`, summed over the rows :math:`i` of segment :math:`k`.

    Attributes
    ----------
    count : numpy.ndarray
        Rows of each segment, shape ``(K,)``.
    reference_square : numpy.ndarray
        :math:`\sum \lVert r \rVert^2` of each segment, shape ``(K,)``, unit².
    gram : numpy.ndarray
        :math:`\sum x x^T`, shape ``(G, K, 4, 4)``.
    cross : numpy.ndarray
        :math:`\sum r x^T`, shape ``(G, K, 3, 4)``.
    """

    count: NDArray[np.int64]
    reference_square: NDArray[np.float64]
    gram: NDArray[np.float64]
    cross: NDArray[np.float64]

    @classmethod
    def from_rows(
        cls,
        reference: NDArray[np.float64],
        shifted: Iterable[NDArray[np.float64]],
        pieces: Sequence[tuple[int, int, int]],
        *,
        grid: int,
        segments: int,
    ) -> ProfileSums:
        """Sums of a chunk's rows.

        Parameters
        ----------
        reference : numpy.ndarray
            The reference's rows, ``(m, 3)``.
        shifted : iterable of numpy.ndarray
            The sensor interpolated at each delay of the grid onto the same rows, ``G`` arrays
            ``(m, 3)`` (made one at a time, so that only one is held).
        pieces : sequence of (int, int, int)
            ``(segment, start, stop)``: the rows ``[start, stop)`` of the chunk belong to
            ``segment``; together they cover the chunk.
        grid, segments : int
            ``G`` and ``K``.
        """
        count = np.zeros(segments, dtype=np.int64)
        reference_square = np.zeros(segments)
        for segment, start, stop in pieces:
            count[segment] += stop - start
            reference_square[segment] += float(np.sum(reference[start:stop] ** 2))
        gram = np.zeros((grid, segments, 4, 4))
        cross = np.zeros((grid, segments, 3, 4))
        for index, values in enumerate(shifted):
            x = np.column_stack([values, np.ones(len(values))])
            for segment, start, stop in pieces:
                part = x[start:stop]
                gram[index, segment] += part.T @ part
                cross[index, segment] += reference[start:stop].T @ part
        return cls(count, reference_square, gram, cross)

    def merge(self, other: ProfileSums) -> ProfileSums:
        """Sums of both."""
        return ProfileSums(
            self.count + other.count,
            self.reference_square + other.reference_square,
            self.gram + other.gram,
            self.cross + other.cross,
        )
