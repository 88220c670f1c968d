r"""Each sensor's own white noise, from differences of consecutive rows, in the fit's one pass.

An errors-in-variables fit (:mod:`magalign.estimators.tls`) needs the ratio of the two
sensors' noise levels, and a goodness-of-fit figure needs the noise itself: the residual of a
fit that describes the data is about the noise, not about the field. Neither can be read from
the residuals of the fit (they mix both sensors' noise with any misfit). The sensors' own
high-frequency content gives them [1]_ [2]_: for rows in time order, the :math:`k`-th difference
:math:`\Delta^k x_i = \sum_{j=0}^{k} (-1)^{k-j} \binom{k}{j} x_{i+j}` of a smooth field is small
(of order the field's change per sample to the :math:`k`-th power), while that of white noise
of variance :math:`\sigma^2` has variance :math:`\binom{2k}{k} \sigma^2`. So

.. math::

    \hat\sigma^2 = \frac{1}{n} \sum_i \frac{(\Delta^4 x_i)^2}{\binom{8}{4}}

on each axis of each sensor (:data:`NOISE_ORDER`). With weights (relative inverse noise
variances: sample :math:`i` has variance :math:`\sigma^2 / w_i`) each squared difference is
divided by its own variance in units of :math:`\sigma^2`, :math:`\sum_j c_j^2 / w_{i+j}`, so
that :math:`\hat\sigma^2` is the unit-weight variance the weighted fit assumes; a difference
that spans a row of zero weight is left out.

**Within a chunk, on its first rows.** A difference spans :math:`k + 1` consecutive rows; it is
taken only inside one chunk, never across two (a chunk boundary loses :math:`k` differences
and introduces none), so that the statistic merges by addition like every other. To keep a
fit of millions of rows as fast as before, only the first :data:`NOISE_ROWS_PER_CHUNK` rows of
each chunk are differenced: the estimate then depends (slightly) on how the rows are chunked.
With the default chunks of a million rows that is 400,000 differences per hundred million
rows, and 4096 for any recording of up to a million: more than the ratio needs (it enters the
fit as a correction of a bias, so that 1.5 % of it leaves 3 % of that bias).

**When it measures noise.** Rows that are not in time order (a table sorted by something else,
simulated orientations drawn at random) have differences of the size of the field; rows at a
rate too low for the motion, or noise that is not white (a sensor's own filter, samples
repeated to fill a faster stream) make the differences of different orders disagree.
:attr:`DifferenceNoise.measurable` is false, with :attr:`DifferenceNoise.reason` saying why,
where

- fewer than :data:`MINIMUM_DIFFERENCES` differences were taken;
- a sensor's differences are more than :data:`MAXIMUM_NOISE_SHARE` of its mean square reading
  (white noise that large leaves no calibration to speak of; shuffled rows give about 1);
- a sensor's 4th and 6th differences (:data:`CHECK_ORDER`) give noise variances whose ratio
  departs from 1 by more than :func:`ratio_tolerance` (white noise gives 1 within a few tenths
  of a percent; a signal leaking into the differences, or coloured noise, does not), unless
  that sensor's noise is negligible beside the other's (:data:`NEGLIGIBLE_SHARE`: its level
  then hardly matters, and an exact sensor's differences are rounding and signal);
- neither sensor shows any noise at all (exact data: no ratio to measure).

Shuffled rows whose field barely changes direction can pass these checks; both sensors then
see the same spread of the field and the "ratio" comes out near 1, the fit's assumption where
nothing is measured.

Public API
----------
:class:`DifferenceNoise` (``AlignmentMoments.noise`` of :mod:`magalign.reductions.alignment`):

- ``reference_variance``, ``sensor_variance``: per-axis white-noise variance of each sensor,
  shape ``(3,)``, in the data's unit squared (nT²); NaN where no difference was taken;
- ``reference_sigma``, ``sensor_sigma``: RMS over the axes, ``sqrt(mean(variance))``, in the
  data's unit (nT);
- ``count``: the number of 4th differences used (each gives one value per axis and sensor);
- ``measurable`` and ``reason``: whether the differences measure the noise, and why not;
- ``noise_ratio``: :math:`\sigma_s / \sigma_r` where measurable (``inf`` for a reference
  without noise), else None.

References
----------
.. [1] J. von Neumann, R. H. Kent, H. R. Bellinson, B. I. Hart, "The mean square successive
   difference", Annals of Mathematical Statistics 12(2), 1941.
.. [2] P. Hall, J. W. Kay, D. M. Titterington, "Asymptotically optimal difference-based
   estimation of variance in nonparametric regression", Biometrika 77(3), 1990.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.engine import NoHints

__all__ = [
    "CHECK_ORDER",
    "EXACT_SHARE",
    "MAXIMUM_NOISE_SHARE",
    "MINIMUM_DIFFERENCES",
    "NEGLIGIBLE_SHARE",
    "NOISE_ORDER",
    "NOISE_ROWS_PER_CHUNK",
    "DifferenceNoise",
    "ratio_tolerance",
]

NOISE_ORDER = 4
"""Order of the differences the noise is estimated from: a smooth field's 4th difference is its
change per sample to the 4th power (3e-5 nT for 50,000 nT turned at 30°/s read at 100 Hz)."""
CHECK_ORDER = 6
"""Order of the differences that check the estimate: white noise gives the same variance."""
NOISE_ROWS_PER_CHUNK = 4_096
"""Rows differenced at the start of each chunk (module notes): 4096 rows give the variance of
each axis to 3.6 % and the noise ratio to 1.5 % (one standard deviation), in about 0.1 ms, a
percent of the pass over a chunk of a million rows (more rows fall out of the processor's cache,
and cost ten times as much)."""
MINIMUM_DIFFERENCES = 100
"""Fewer differences than this measure nothing: the ratio would be known to no better than
15 %, and the consistency check would pass almost anything."""
MAXIMUM_NOISE_SHARE = 0.05
"""A sensor whose noise variance (summed over the axes) exceeds this share of its mean square
reading has noise of a quarter of the field per component: no fit resolves anything there, and
rows out of time order give about 1. Below it the differences are taken to be noise."""
NEGLIGIBLE_SHARE = 1e-3
"""A sensor whose noise variance is below this share of the other's is all but exact: the fit
hardly depends on its level (the ratio enters as its square), so its differences are not
checked."""
EXACT_SHARE = 1e-16
"""A sensor whose noise variance is below this share of its mean square reading counts as exact
(noise below 1e-8 of the field: rounding, or a smooth field's own differences): its noise is 0."""
_WHITE_TOLERANCE_SIGMAS = 5.0
_SIDES = ("reference", "sensor")
_COLOURED_TOLERANCE = 0.05


def _difference_coefficients(order: int) -> NDArray[np.float64]:
    """``c_j = (-1)^(k-j) C(k, j)``: ``Δ^k x_i = Σ_j c_j x_{i+j}``."""
    return np.array(
        [(-1.0) ** (order - j) * math.comb(order, j) for j in range(order + 1)], dtype=np.float64
    )


_NOISE_COEFFICIENTS = _difference_coefficients(NOISE_ORDER)
_CHECK_COEFFICIENTS = _difference_coefficients(CHECK_ORDER)
_NOISE_GAIN = float(math.comb(2 * NOISE_ORDER, NOISE_ORDER))  # Σ c_j² = C(2k, k)
_CHECK_GAIN = float(math.comb(2 * CHECK_ORDER, CHECK_ORDER))


def _log_ratio_variance() -> float:
    r"""Variance of ``log(σ̂²_4 / σ̂²_6)`` times the number of differences, for white noise.

    For Gaussian white noise the sums of squares of two filtered sequences have
    :math:`\operatorname{Cov}(\sum a^2, \sum b^2) \approx 2 n \sigma^4 \sum_l \gamma_{ab}(l)^2`
    with :math:`\gamma_{ab}` the cross-correlation of the filters' coefficients.
    """
    a, b = _NOISE_COEFFICIENTS, _CHECK_COEFFICIENTS
    aa = np.correlate(a, a, "full") / _NOISE_GAIN
    bb = np.correlate(b, b, "full") / _CHECK_GAIN
    ab = np.correlate(a, b, "full") / np.sqrt(_NOISE_GAIN * _CHECK_GAIN)
    return float(2.0 * (np.sum(aa**2) + np.sum(bb**2) - 2.0 * np.sum(ab**2)))


_LOG_RATIO_VARIANCE = _log_ratio_variance()  # 0.162


def ratio_tolerance(count: int) -> float:
    """How far ``σ̂²_4 / σ̂²_6`` of one sensor may depart from 1 for its noise to count as white.

    Five standard deviations of the ratio for white Gaussian noise, pooled over three axes of
    ``count`` differences each (0.36 % at 4096 differences), plus 5 % for noise that is white
    enough: the ratio enters the fit as its square, and 5 % of it leaves a twentieth of the
    bias of least squares.
    """
    spread = math.sqrt(_LOG_RATIO_VARIANCE / (3.0 * max(count, 1)))
    return _WHITE_TOLERANCE_SIGMAS * spread + _COLOURED_TOLERANCE


def _squared_sums(
    differences: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    gain: float,
    inverse_weights: NDArray[np.float64] | None,
) -> tuple[NDArray[np.float64], int]:
    """``Σ_i (Δ^k x_i)² / v_i`` per row of ``differences`` (6, n), ``v_i`` their variance.

    Returns the sums and how many differences they hold.
    """
    count = differences.shape[1]
    if count == 0:
        return np.zeros(differences.shape[0]), 0
    if inverse_weights is None:
        return np.einsum("ij,ij->i", differences, differences) / gain, count
    # Σ_j c_j² / w_{i+j}: infinite where the difference spans a row of zero weight.
    variance = np.convolve(inverse_weights, coefficients**2, mode="valid")
    usable = np.isfinite(variance)
    scaled = differences[:, usable] / np.sqrt(variance[usable])
    return np.einsum("ij,ij->i", scaled, scaled), int(np.count_nonzero(usable))


@dataclass(frozen=True, eq=False)
class DifferenceNoise(NoHints):
    r"""Sums of the squared differences of both sensors' consecutive rows (module notes).

    Use the properties; the fields are the mergeable sums behind them.

    Attributes
    ----------
    count : int
        4th differences taken (each gives one value per axis of each sensor).
    check_count : int
        6th differences taken.
    rows : int
        Rows with a positive weight among those differenced.
    noise_sums : numpy.ndarray
        :math:`\sum (\Delta^4 x)^2 / v`, shape ``(6,)``: the reference's three axes, then the
        sensor's; in the data's unit squared.
    check_sums : numpy.ndarray
        The same for the 6th differences, shape ``(6,)``.
    squares : numpy.ndarray
        :math:`\sum x^2` of the rows differenced (positive weight only), shape ``(6,)``.
    """

    count: int
    check_count: int
    rows: int
    noise_sums: NDArray[np.float64]
    check_sums: NDArray[np.float64]
    squares: NDArray[np.float64]

    @classmethod
    def from_chunk(
        cls,
        reference: NDArray[np.float64],
        sensor: NDArray[np.float64],
        weights: NDArray[np.float64] | None = None,
    ) -> DifferenceNoise:
        """Sums of one chunk's first :data:`NOISE_ROWS_PER_CHUNK` rows, in their order.

        Parameters
        ----------
        reference, sensor : numpy.ndarray
            Readings ``(m, 3)`` of the chunk, row for row, in time order.
        weights : numpy.ndarray, optional
            Non-negative weights ``(m,)``: relative inverse noise variances of both sensors.
        """
        rows = min(len(sensor), NOISE_ROWS_PER_CHUNK)
        both = np.empty((6, rows))  # one contiguous row per axis: the differences are fast
        both[:3] = reference[:rows].T
        both[3:] = sensor[:rows].T
        inverse = None
        used_rows = rows
        if weights is not None:
            chunk_weights = weights[:rows]
            positive = chunk_weights > 0.0
            inverse = np.full(rows, np.inf)
            np.divide(1.0, chunk_weights, out=inverse, where=positive)
            used_rows = int(np.count_nonzero(positive))
            squares = np.einsum("ij,ij->i", both[:, positive], both[:, positive])
        else:
            squares = np.einsum("ij,ij->i", both, both)
        noise_differences = np.diff(both, n=NOISE_ORDER, axis=1)
        check_differences = np.diff(noise_differences, n=CHECK_ORDER - NOISE_ORDER, axis=1)
        noise_sums, count = _squared_sums(
            noise_differences, _NOISE_COEFFICIENTS, _NOISE_GAIN, inverse
        )
        check_sums, check_count = _squared_sums(
            check_differences, _CHECK_COEFFICIENTS, _CHECK_GAIN, inverse
        )
        return cls(count, check_count, used_rows, noise_sums, check_sums, squares)

    def merge(self, other: DifferenceNoise) -> DifferenceNoise:
        """Sums of both."""
        return DifferenceNoise(
            self.count + other.count,
            self.check_count + other.check_count,
            self.rows + other.rows,
            self.noise_sums + other.noise_sums,
            self.check_sums + other.check_sums,
            self.squares + other.squares,
        )

    def is_finite(self) -> bool:
        """Whether every sum is finite."""
        return bool(
            np.isfinite(self.noise_sums).all()
            and np.isfinite(self.check_sums).all()
            and np.isfinite(self.squares).all()
        )

    def _variances(self) -> NDArray[np.float64]:
        if self.count == 0:
            return np.full(6, np.nan)
        return np.asarray(self.noise_sums / self.count, dtype=np.float64)

    @property
    def reference_variance(self) -> NDArray[np.float64]:
        """The reference's white-noise variance on each axis, ``(3,)``, unit² (NaN: none)."""
        return self._variances()[:3]

    @property
    def sensor_variance(self) -> NDArray[np.float64]:
        """The sensor's white-noise variance on each axis, ``(3,)``, unit² (NaN: none)."""
        return self._variances()[3:]

    @property
    def reference_sigma(self) -> float:
        """The reference's noise standard deviation, RMS over the axes, in the data's unit."""
        return float(np.sqrt(np.mean(self.reference_variance)))

    @property
    def sensor_sigma(self) -> float:
        """The sensor's noise standard deviation, RMS over the axes, in the data's unit."""
        return float(np.sqrt(np.mean(self.sensor_variance)))

    def _totals(self) -> tuple[list[float], list[float]]:
        """Each sensor's noise variance summed over the axes, and its mean square reading.

        A variance below :data:`EXACT_SHARE` of the mean square reading is 0.
        """
        variances = self._variances()
        totals, mean_squares = [], []
        for part, squares in zip(np.split(variances, 2), np.split(self.squares, 2), strict=True):
            mean_square = float(np.sum(squares)) / max(self.rows, 1)
            total = float(np.sum(part))
            totals.append(0.0 if total <= EXACT_SHARE * mean_square else total)
            mean_squares.append(mean_square)
        return totals, mean_squares

    @property
    def reason(self) -> str | None:
        """Why the differences do not measure the noise, in one sentence; None where they do."""
        if min(self.count, self.check_count) < MINIMUM_DIFFERENCES:
            return (
                f"only {self.count} differences of consecutive rows were taken, fewer than "
                f"{MINIMUM_DIFFERENCES}"
            )
        totals, mean_squares = self._totals()
        if not max(totals) > 0.0:
            return "neither sensor shows any noise (exact readings)"
        for side, name in enumerate(_SIDES):
            share = totals[side] / mean_squares[side] if mean_squares[side] > 0.0 else math.inf
            if share > MAXIMUM_NOISE_SHARE:
                return (
                    f"the {name}'s differences between consecutive rows are {share:.0%} of its "
                    "mean square reading: the rows are not in time order, or it sees no field"
                )
        tolerance = ratio_tolerance(self.check_count)
        checks = np.split(self.check_sums, 2)
        for side, name in enumerate(_SIDES):
            if totals[side] <= NEGLIGIBLE_SHARE * totals[1 - side]:
                continue
            check = float(np.sum(checks[side])) / self.check_count
            ratio = totals[side] / check if check > 0.0 else math.inf
            if not abs(ratio - 1.0) <= tolerance:
                return (
                    f"the {name}'s 4th and 6th differences give noise variances in the ratio "
                    f"{ratio:.3g}, not 1 as white noise does (within {tolerance:.2g}): the "
                    "field changes too fast between rows, or the noise is not white"
                )
        return None

    @property
    def measurable(self) -> bool:
        """Whether the differences measure both sensors' white noise (:attr:`reason`)."""
        return self.reason is None

    @property
    def noise_ratio(self) -> float | None:
        """``σ_s / σ_r`` from the measured variances, dimensionless.

        ``inf`` for a reference without noise; None where not :attr:`measurable`.
        """
        if not self.measurable:
            return None
        (reference, sensor), _ = self._totals()
        return math.inf if reference == 0.0 else math.sqrt(sensor / reference)
