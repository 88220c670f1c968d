r"""A magnetometer aligned to a gyroscope: the rotation, delay and gyro bias from any tumbling.

A field fixed in the world, seen from a body turning at :math:`\omega`, turns the other way:
:math:`\dot m = -\omega \times m` in any frame fixed to the body. The magnetometer and the
gyroscope see the same turning in their own frames, so the rotation :math:`H` carrying the
magnetometer's vectors into the gyroscope's frame follows from the magnetometer's time
derivative and the rates alone, without an attitude or the field's direction (the idea of Wu et
al. [1]_; Huang, Hendeby & Skog [2]_ fit it jointly with the trajectory). With the gyroscope
reading :math:`\omega_g = \omega + b` in its frame and the magnetometer's offset :math:`o` (hard
iron: :math:`m_{true} = m - o`), in the gyroscope's frame (:math:`H (a \times c) = H a \times H
c`), at the magnetometer's row :math:`i`

.. math::

    r_i = H \dot m_i + \big(\omega_g(t_i + \tau) - b\big) \times H (m_i - o) = 0 , \qquad (1)

with :math:`m_i` the magnetometer's reading, :math:`\dot m_i` the derivative at :math:`t_i = i /
f_s` of the not-a-knot cubic spline through its rows (:func:`magalign.resample.spline`),
:math:`\omega_g(\cdot)` the same spline through the gyroscope's rows, and :math:`\tau` the
delay: the magnetometer's row :math:`i` was taken :math:`\tau` after the gyroscope's row
:math:`i` (the sign of :class:`magalign.DelayFit`; a magnetometer whose output lags shows a
negative :math:`\tau`).

Delay. It is the gyroscope that is interpolated, not the magnetometer: the spline's derivative
of white noise :math:`\sigma` has a variance of order :math:`(\sigma f_s)^2`, and at a
fractional delay a variance that depends on the fraction of a sample (the interpolation's
weights), which would pull the least-squares delay towards the fractions where it is least: at
50 nT, 100 Hz and 1 rad/s by a tenth of a sample, forty times its standard error, even after the
filter below. At its own instants the magnetometer's noise is the same on every row. The
gyroscope's noise, interpolated, is small beside its rate and is filtered.

Filter. Every term of (1) is passed through the same linear, symmetric low-pass filter
:math:`F` (a Blackman-windowed sinc :data:`TAPS_PER_CUTOFF` periods of its cutoff long, by
default cut off at :data:`CUTOFF_FRACTION` of the sampling rate) before the fit: (1) holds term
by term for constant :math:`H, b, o, \tau`, so :math:`F r = 0` is the same model, with the
filtered products :math:`F[\omega_{g,j} m_k]` in place of :math:`\omega_g m^T`. It removes the
derivative's noise above the motion's frequencies (most of its variance), the interpolated
gyroscope noise's dependence on the fraction of a sample, and a resampled stream's pattern (a
magnetometer read at 100 Hz inside a 285.7 Hz stream, whose held and interpolated rows leave a
pattern at 14.3 Hz: lower ``cutoff_hz`` below it).

Initial estimate. For a fixed :math:`\tau`, (1) multiplied by :math:`H^T` is linear in
:math:`G = H^T`, :math:`c = H^T b`, :math:`L = [o]_\times G` and :math:`d = c \times o`:
:math:`F\dot m + F[(G\omega_g) \times m] - c \times Fm + L\,F\omega_g + d = 0`. It is solved by
linear least squares at every whole-sample delay within ``max_delay_samples``; the best lag and
its neighbours' residuals give a parabola's vertex, :math:`G^T` is projected onto the nearest
rotation, and :math:`b = H c`, :math:`[o]_\times = L G^{-1}`.

Fit. Gauss-Newton on (1) (:func:`magalign.estimators.row_fit.fit_rows`) in a small turn
:math:`\delta\theta` (:math:`H = \exp([\delta\theta]_\times) H_0`), the offset, the bias and the
delay (seconds), on the rows more than ``ceil(max_delay_samples) + 2`` samples plus half the
filter from either end. Residuals are in the magnetometer's unit per second.

Uncertainty. The filtered residual is correlated over the filter's length, and its largest part,
the derivative of the magnetometer's noise, has almost no power at the low frequencies the
parameters see (summed against a slowly changing Jacobian it nearly cancels): the
independent-residual sandwich overstates the errors many times. The reported covariance is
always the delete-one-batch jackknife over consecutive batches
(:mod:`magalign.estimators.long_run`), which measures the scores' own long-run covariance
whatever their correlation, its batches ramped into each other (:func:`_jackknife`): the
derivative's noise sums over a sharply cut batch to the noise at its two ends, which the
jackknife would count as independent from batch to batch. Measured on 200 simulations (4000
rows at 100 Hz, 50 nT, 1 rad/s RMS, ten parameters), the mean of :math:`e^T C^{-1} e` is that of
Hotelling's :math:`T^2` for the jackknife's 31 degrees of freedom (15.5) within its spread.

Errors in variables. The magnetometer's noise enters the regressors :math:`m_i` as well as
:math:`\dot m_i`; at the spline's knots the two are uncorrelated (the derivative's weights are
odd), leaving a bias of second order in the noise over the field: measured, none at 300 nT, 300
Hz and 3 rad/s (under a fifth of the standard errors, within the Monte Carlo's own); at 700 nT,
100 Hz and 1.3 rad/s (a noisy magnetometer turned slowly) a fifth to two fifths of the standard
errors on some parameters.

References
----------
.. [1] Y. Wu, D. Zou, P. Liu, W. Yu, "Dynamic magnetometer calibration and alignment to inertial
   sensors by Kalman filtering", IEEE Trans. Control Systems Technology, 2018;
   arXiv:1612.01044.
.. [2] C. Huang, G. Hendeby, I. Skog, "Joint magnetometer-IMU calibration via maximum a
   posteriori estimation", 2025; arXiv:2505.16662.
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.signal import fftconvolve
from scipy.spatial.transform import Rotation

from magalign._linalg import symmetric, unit_diagonal_scale
from magalign._validation import (
    as_choice,
    as_name,
    as_positive,
    as_unit,
    as_vectors,
    require_same_rows,
)
from magalign.calibration.alignment import Alignment
from magalign.calibration.body import GYRO_BIAS_NAMES, OFFSET_NAMES, BodyAlignment
from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import CalibrationWarning, DegenerateDataError, option
from magalign.estimators.long_run import (
    BATCHES,
    MIN_BATCHES,
    choose,
    jackknife_covariance,
    newton_deltas,
)
from magalign.estimators.row_fit import fit_rows
from magalign.resample import spline
from magalign.rotation import matrix_to_euler, nearest_rotation, skews, turn_to_euler

__all__ = [
    "CUTOFF_FRACTION",
    "GYRO_UNITS",
    "OFFSET_NAMES",
    "TAPS_PER_CUTOFF",
    "fit_to_gyroscope",
]

# Rows per block of the linear start's design: some megabytes, whatever the recording's length.
_LINEAR_ROWS = 8192

# The Levi-Civita symbol ε_abc: (a × b)_i = ε_ijk a_j b_k.
_EPSILON = np.zeros((3, 3, 3))
for _a, _b, _c in itertools.permutations(range(3)):
    _EPSILON[_a, _b, _c] = np.linalg.det(np.eye(3)[[_a, _b, _c]])

GYRO_UNITS = ("rad/s", "deg/s")
"""Units of the gyroscope's rates that :func:`fit_to_gyroscope` takes."""


CUTOFF_FRACTION = 0.1
"""The low-pass filter's default cutoff, a fraction of the sampling rate (module notes)."""

TAPS_PER_CUTOFF = 5.0
"""The filter's length in periods of its cutoff: a Blackman window's transition is about 5.5 /
taps of the rate wide, so the filter passes up to about half the cutoff and stops from about
one and a half times it."""

# The rates must vary along their second direction (the one a turn about one axis lacks) by
# this fraction of the first, beyond the gyroscope's own noise, or the rotation about the first
# is not determined; below WEAK it is, but with errors ten times those of a full tumble.
_DEGENERATE_RATE_RATIO = 1e-2
_WEAK_RATE_RATIO = 0.1
# Below this many times the gyroscope's own noise (RMS per axis), the sensor did not turn.
_MOTION_TO_NOISE = 10.0
# The jackknife's batches ramp into each other over this many filter lengths (:func:`_jackknife`):
# long beside the filtered noise's correlation; measured on 200 simulations of 4000 rows, a ramp
# of one filter length left the errors 5-10 % too large, two gave a mean normalised error within
# its spread of Hotelling's, three 5 % above it.
_RAMP_FILTER_LENGTHS = 2
# The k-th difference of white noise has variance C(2k, k) σ²; a smooth rate hardly appears.
_DIFFERENCE_ORDER = 4
# A stream is upsampled when fewer than this fraction of its rows are new (neither a repeat of
# the row before nor the midpoint of their neighbours, to this relative tolerance): as
# magalign.estimators.delay judges it.
_UPSAMPLED_NEW_FRACTION = 0.9
_MIDPOINT_TOLERANCE = 1e-9
# Gauss-Newton steps allowed: a residual that is a large part of the signal (a field that is
# not uniform, an upsampled magnetometer) makes each step cover a small part of the way.
_MAX_ITERATIONS = 200

_DEGREES_PER_RADIAN = 180.0 / math.pi


class _LowPass:
    """The filter of the module notes: symmetric taps summing to 1, and the rows it keeps."""

    def __init__(self, cutoff_fraction: float) -> None:
        self.length = 2 * math.ceil(0.5 * TAPS_PER_CUTOFF / cutoff_fraction) + 1
        k = np.arange(self.length) - (self.length - 1) / 2.0
        window = np.blackman(self.length)
        taps = 2.0 * cutoff_fraction * np.sinc(2.0 * cutoff_fraction * k) * window
        self.taps = np.asarray(taps / taps.sum(), dtype=np.float64)
        self.ramp = _RAMP_FILTER_LENGTHS * self.length

    def __call__(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """``values`` ``(n, ...)`` filtered along the rows: the ``n - length + 1`` full rows."""
        shape = (self.length,) + (1,) * (values.ndim - 1)
        return np.asarray(
            fftconvolve(values, self.taps.reshape(shape), mode="valid", axes=0), dtype=np.float64
        )


def _crossed(products: NDArray[np.float64]) -> NDArray[np.float64]:
    """``ε_abc Q_bc`` of each row: ``ω × v`` from the products ``Q = ω vᵀ``."""
    return np.stack(
        [
            products[:, 1, 2] - products[:, 2, 1],
            products[:, 2, 0] - products[:, 0, 2],
            products[:, 0, 1] - products[:, 1, 0],
        ],
        axis=1,
    )


class _Series:
    """The filtered terms of (1) at one delay: the magnetometer's rows, the rates at ``t + τ``."""

    def __init__(
        self,
        fixed: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
        low_pass: _LowPass,
        rate_curve: CubicSpline,
        times: NDArray[np.float64],
        delay: float,
        derivatives: bool,
    ) -> None:
        field, self.field, self.slope = fixed  # the readings, and F m, F ṁ at the readings
        at = times + delay
        rates = np.asarray(rate_curve(at), dtype=np.float64)
        self.rates = low_pass(rates)
        # products[t, j, k] = F[ω_j m_k]
        self.products = low_pass(rates[:, :, None] * field[:, None, :])
        if derivatives:
            change = np.asarray(rate_curve(at, 1), dtype=np.float64)
            self.rate_change = low_pass(change)
            self.change_products = low_pass(change[:, :, None] * field[:, None, :])


def _residuals(
    series: _Series,
    matrix: NDArray[np.float64],
    offset: NDArray[np.float64],
    bias: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Filtered (1) at ``H, o, b``; also ``Q = F[ω (Hm)ᵀ]`` for the Jacobian."""
    turned = np.einsum("tbd,cd->tbc", series.products, matrix)
    shifted = matrix @ offset
    residuals = (
        series.slope @ matrix.T
        + _crossed(turned)
        - np.cross(series.rates, shifted)
        - np.cross(bias, series.field @ matrix.T)
        + np.cross(bias, shifted)
    )
    return residuals, turned


def _linear_system(
    series: _Series, fit_bias: bool, fit_offset: bool, rows: slice
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Design ``(3n, p)`` and target ``(3n,)`` of (1) times ``Hᵀ`` on ``rows``, in G, c, L, d."""
    products, field, rates = series.products[rows], series.field[rows], series.rates[rows]
    n = field.shape[0]
    blocks = [np.einsum("abc,tdc->tabd", _EPSILON, products).reshape(n, 3, 9)]
    if fit_bias:
        blocks.append(skews(field))  # -c × Fm = [Fm]× c
    if fit_offset:
        eye = np.eye(3)
        blocks.append(np.einsum("ae,td->taed", eye, rates).reshape(n, 3, 9))
        if fit_bias:
            blocks.append(np.broadcast_to(eye, (n, 3, 3)))
    design = np.concatenate(blocks, axis=2).reshape(3 * n, -1)
    return design, -series.slope[rows].reshape(-1)


def _solve_linear(
    series: _Series, fit_bias: bool, fit_offset: bool
) -> tuple[NDArray[np.float64], float]:
    """Least squares by the normal equations in unit-diagonal scaling; and the residual.

    The normal equations are summed over blocks of :data:`_LINEAR_ROWS` rows, so that the
    design (24 numbers per component and row) is never held whole.
    """
    count = series.field.shape[0]
    size = (
        9
        + (3 if fit_bias else 0)
        + (9 if fit_offset else 0)
        + (3 if fit_bias and fit_offset else 0)
    )
    normal = np.zeros((size, size))
    moment = np.zeros(size)
    energy = 0.0
    for start in range(0, count, _LINEAR_ROWS):
        design, target = _linear_system(
            series, fit_bias, fit_offset, slice(start, start + _LINEAR_ROWS)
        )
        # einsum rather than a matrix product: a threaded BLAS on a busy machine spins for
        # these thin products far longer than one thread computes them.
        block_normal = np.einsum("ij,ik->jk", design, design)
        block_moment = np.einsum("ij,i->j", design, target)
        normal += block_normal
        moment += block_moment
        energy += float(target @ target)
    scale = unit_diagonal_scale(normal)
    scaled = normal * scale[:, None] * scale[None, :]
    solution = np.linalg.lstsq(scaled, moment * scale, rcond=None)[0] * scale
    # At the least-squares solution the residual is |t|² - xᵀ Dᵀt (to rounding of |t|²).
    residual = max(energy - float(solution @ moment), 0.0)
    return np.asarray(solution, dtype=np.float64), residual


def _rate_noise(rates: NDArray[np.float64]) -> float:
    """The gyroscope's white noise per axis (RMS), from its fourth differences."""
    differences = np.diff(rates, n=_DIFFERENCE_ORDER, axis=0)
    if differences.size == 0:
        return 0.0
    variance = float(np.mean(np.square(differences))) / math.comb(
        2 * _DIFFERENCE_ORDER, _DIFFERENCE_ORDER
    )
    return math.sqrt(variance)


def _upsampling_note(readings: NDArray[np.float64], rate: float, cutoff: float) -> list[str]:
    """The warning for a magnetometer stream that repeats or interpolates its rows, if any."""
    steps = np.diff(readings, axis=0)
    repeated = float(np.mean(np.all(steps == 0.0, axis=1)))
    middle = readings[1:-1] - 0.5 * (readings[:-2] + readings[2:])
    scale = np.abs(readings[1:-1]).max(axis=1, initial=0.0) + 1.0
    interpolated = float(np.mean(np.all(np.abs(middle) <= _MIDPOINT_TOLERANCE * scale[:, None], 1)))
    new = 1.0 - repeated - interpolated
    if new >= _UPSAMPLED_NEW_FRACTION:
        return []
    return [
        f"The magnetometer's stream is upsampled: {repeated:.0%} of its rows repeat the row "
        f"before and {interpolated:.0%} are midpoints of their neighbours, a pattern whose "
        f"aliases reach down to a few Hz: {option('cutoff_hz', f'{cutoff:.3g}')} must lie below "
        "them and above the motion's frequencies (5 Hz suits a hand-held sensor read at 100 Hz "
        "in a 285.7 Hz stream)."
    ]


def _check_motion(rates: NDArray[np.float64], fit_bias: bool) -> list[str]:
    """Refuse rates that do not determine the rotation; the warnings of weak ones."""
    noise = _rate_noise(rates)
    spread = rates - rates.mean(axis=0) if fit_bias else rates
    moments = symmetric(spread.T @ spread / rates.shape[0])
    values = np.sort(np.linalg.eigvalsh(moments))[::-1]
    first = math.sqrt(max(values[0] - noise**2, 0.0))
    second = math.sqrt(max(values[1] - noise**2, 0.0))
    turn = "turn the sensor about more than one axis (a tumble)"
    if first <= _MOTION_TO_NOISE * noise or first == 0.0:
        raise DegenerateDataError(
            f"The gyroscope shows no turning (RMS rate {first:.3g} rad/s against its noise of "
            f"{noise:.3g} rad/s): the rotation is not determined; {turn}."
        )
    ratio = second / first
    if ratio < _DEGENERATE_RATE_RATIO:
        raise DegenerateDataError(
            f"The sensor turned about one axis only (rates along a second axis {ratio:.2g} of "
            f"the first): the rotation about that axis is not determined; {turn}."
        )
    if ratio < _WEAK_RATE_RATIO:
        return [
            f"The sensor turned mostly about one axis (rates along a second axis {ratio:.2g} "
            f"of the first): the rotation about it is weakly determined; {turn}."
        ]
    return []


def _batch_weights(count: int, batches: int, ramp: int) -> NDArray[np.float64]:
    """Each batch's weight on each row, ``(B, N)``, summing to 1 on every row.

    Consecutive batches whose weights ramp linearly over ``ramp`` rows about each boundary.
    """
    edges = np.linspace(0, count, batches + 1)
    rows = np.arange(count) + 0.5
    # Cumulative share of the rows up to each boundary, ramped: F_k(t) rises from 0 to 1 over
    # the ramp centred on the k-th boundary; batch b's weight is F_b(t) - F_{b+1}(t).
    rising = np.clip((rows[None, :] - edges[:, None]) / ramp + 0.5, 0.0, 1.0)
    rising[0] = 1.0
    rising[-1] = 0.0
    return np.asarray(rising[:-1] - rising[1:], dtype=np.float64)


def _jackknife(
    residuals: NDArray[np.float64],
    jacobian: NDArray[np.float64],
    independent: NDArray[np.float64],
    batches: int,
    ramp: int,
) -> tuple[NDArray[np.float64], float]:
    """The delete-one-batch jackknife over ramped batches, and the long-run factor ``T``.

    The residual's largest part, the derivative of the magnetometer's noise, sums over a batch
    to the noise at its two ends: cut sharply, each batch carries that as if it were
    independent of its neighbours', and the jackknife overstates the variance (by half at 250
    rows a batch); ramped over ``ramp`` rows, it is spread thin. The covariance is
    scaled by ``N / Σ w²`` so that it stays unbiased for independent scores (module notes).
    """
    count = residuals.shape[0]
    weights = _batch_weights(count, batches, ramp)
    information = np.einsum("tai,taj->ij", jacobian, jacobian)
    per_row = np.einsum("tai,taj->tij", jacobian, jacobian)
    batch_information = np.einsum("bt,tij->bij", weights, per_row)
    scores = np.einsum("tai,ta->ti", jacobian, residuals)
    batch_scores = np.einsum("bt,ti->bi", weights, scores)
    shares = weights.sum(axis=1) / count
    deltas = newton_deltas(information, batch_information, batch_scores, shares)
    overlap = count / float(np.sum(np.square(weights)))
    covariance = symmetric(overlap * jackknife_covariance(deltas))
    long_run = choose(independent, covariance, batches, count)
    factor = long_run.factor if long_run.factor is not None else math.nan
    return covariance, factor


def fit_to_gyroscope(
    magnetometer: ArrayLike,
    gyroscope: ArrayLike,
    *,
    rate_hz: float,
    gyro_unit: str = "rad/s",
    fit_bias: bool = True,
    fit_delay: bool = True,
    fit_offset: bool = True,
    max_delay_samples: float = 10.0,
    cutoff_hz: float | None = None,
    intrinsic: Intrinsic | None = None,
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
) -> BodyAlignment:
    r"""The rotation of a magnetometer into a gyroscope's frame, from the rates alone.

    Fits (1) of the module notes, :math:`H \dot m(t - \tau) + (\omega_g(t) - b) \times H (m(t -
    \tau) - o) = 0`, filtered, by linear least squares over whole-sample delays and then
    Gauss-Newton, with the jackknife covariance over batches (module notes; the idea of Wu et
    al. and of Huang, Hendeby & Skog 2025). No attitude and no field are needed: any recording
    in which the sensor tumbles, about more than one axis, will do.

    Assumptions: the field is uniform and static along the path; the magnetometer is calibrated
    (by ``intrinsic`` if given) up to an offset (fitted with ``fit_offset``), so that its
    readings of the field differ from the truth by a rotation only; the two sensors are rigidly
    mounted on one body; the delay and the gyroscope's bias are constant; both streams are
    sampled at ``rate_hz``, row for row.

    Parameters
    ----------
    magnetometer : array_like
        Readings ``(N, 3)`` in ``unit``, in the magnetometer's frame, at a constant rate.
    gyroscope : array_like
        Angular rates ``(N, 3)`` in ``gyro_unit``, in the gyroscope's frame, row for row with
        ``magnetometer``.
    rate_hz : float
        Sampling rate of both, Hz.
    gyro_unit : {"rad/s", "deg/s"}, optional
        Unit of ``gyroscope``. The bias is reported in rad/s either way.
    fit_bias : bool, optional
        Fit the gyroscope's constant bias :math:`b` (rad/s, :data:`GYRO_BIAS_NAMES`); else it
        is taken to be zero.
    fit_delay : bool, optional
        Fit the delay :math:`\tau` (seconds, ``"delay"``); else it is zero.
    fit_offset : bool, optional
        Fit the magnetometer's offset :math:`o` (its unit, its frame, ``o1 o2 o3`` placed after
        the angles): default True, since an offset left in biases the rotation through the
        cross product of (1) while the derivative cannot see it. Where ``intrinsic`` is given,
        the offset is what remains after it. :meth:`BodyAlignment.apply` subtracts it
        (``magnetometer_offset``) before the rotation; the alignment alone (a rotation, what
        the command line saves) does not hold it.
    max_delay_samples : float, optional
        Largest delay searched, either sign, in samples (> 0). ``ceil(max_delay_samples) + 2``
        rows and half the filter's taps are left out at each end.
    cutoff_hz : float, optional
        Cutoff of the low-pass filter applied to every term of (1), Hz (module notes); default
        :data:`CUTOFF_FRACTION` of ``rate_hz``, at most a quarter of it. Lower it below the
        lowest pattern a stream's resampling leaves (a magnetometer read at 100 Hz inside a
        285.7 Hz stream repeats and interpolates its rows, a pattern at 14.3 Hz) but above the
        motion's own frequencies.
    intrinsic : Intrinsic, optional
        The magnetometer's own calibration, applied to ``magnetometer`` first and recorded in
        the result.
    unit : str, optional
        Unit of ``magnetometer`` (and of the offset; residuals are in it per second).
    reference_name, sensor_name : str, optional
        Names of the gyroscope and the magnetometer, recorded in the alignment.

    Returns
    -------
    BodyAlignment
        ``reference="gyroscope"``; ``alignment.matrix`` is :math:`H` (``alignment.apply``
        carries magnetometer readings into the gyroscope's frame, model ``"rotation"``);
        parameters ``alpha, beta, gamma`` (rad), then ``o1 o2 o3`` (``unit``), ``bias_x,
        bias_y, bias_z`` (rad/s) and ``delay`` (s) where fitted, with their joint covariance.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or length, NaN or inf, an unknown ``gyro_unit``, a rate
        or a search range that is not a positive number, or too few rows.
    DegenerateDataError
        If the sensor did not turn, or turned about one axis only (the rotation about it, and
        the delay, are then not determined).

    Warns
    -----
    CalibrationWarning
        If the turning was mostly about one axis, the magnetometer's stream is upsampled
        (repeated or interpolated rows: lower ``cutoff_hz``), the delay reached
        ``±max_delay_samples``, the fit did not converge, or the Euler angles are at gimbal
        lock (no covariance).

    Examples
    --------
    >>> import magalign as ma
    >>> sim = ma.simulate_imu(6000, misalignment=(30.0, -10.0, 5.0), delay=-0.012, rng=1)
    >>> fit = ma.fit_to_gyroscope(sim.magnetometer, sim.gyroscope, rate_hz=sim.rate_hz)
    >>> bool(abs(fit.delay_seconds + 0.012) < 5 * fit.delay_stderr_seconds)
    True
    """
    rate = as_positive(rate_hz, "rate_hz", "a sampling rate > 0 in Hz")
    as_choice(gyro_unit, "gyro_unit", GYRO_UNITS)
    limit = as_positive(max_delay_samples, "max_delay_samples", "a number of samples > 0")
    unit = as_unit(unit)
    reference_name = as_name(reference_name, "reference_name")
    sensor_name = as_name(sensor_name, "sensor_name")
    readings = as_vectors(magnetometer, "magnetometer")
    rates = as_vectors(gyroscope, "gyroscope")
    require_same_rows(readings, rates, ("magnetometer", "gyroscope"))
    if intrinsic is not None:
        readings = np.asarray(intrinsic.apply(readings, unit=unit), dtype=np.float64)
    if gyro_unit == "deg/s":
        rates = rates / _DEGREES_PER_RADIAN
    cutoff = CUTOFF_FRACTION * rate if cutoff_hz is None else cutoff_hz
    cutoff = as_positive(cutoff, "cutoff_hz", "a frequency > 0 in Hz")
    if cutoff > 0.25 * rate:
        raise ValueError(
            f"Expected {option('cutoff_hz')} to be at most a quarter of the sampling rate "
            f"({0.25 * rate:g} Hz), got {cutoff:g}; lower it."
        )
    low_pass = _LowPass(cutoff / rate)
    margin = math.ceil(limit) + 2
    count = readings.shape[0]
    kept = count - 2 * margin - (low_pass.length - 1)
    needed = MIN_BATCHES * low_pass.ramp
    if kept < needed:
        raise ValueError(
            f"fit_to_gyroscope needs at least {needed + 2 * margin + low_pass.length - 1} rows "
            f"for {option('max_delay_samples', f'{limit:g}')} and a cutoff of {cutoff:.3g} Hz "
            f"({margin} left out at each end, the filter's {low_pass.length} taps, "
            f"{MIN_BATCHES} batches of {low_pass.ramp} rows); got {count}: record longer, or "
            f"raise {option('cutoff_hz')}."
        )
    notes = _check_motion(rates, fit_bias)
    notes += _upsampling_note(readings, rate, cutoff)

    times = np.arange(count) / rate
    rows = slice(margin, count - margin)
    # The magnetometer at its own instants (its derivative from the spline through them), the
    # gyroscope's spline at the magnetometer's instants (module notes, "Delay").
    field = readings[rows]
    slope = np.asarray(spline(times, readings)(times[rows], 1), dtype=np.float64)
    fixed = (field, low_pass(field), low_pass(slope))
    rate_curve = spline(times, rates)
    row_times = times[rows]

    def series(delay: float, derivatives: bool = False) -> _Series:
        return _Series(fixed, low_pass, rate_curve, row_times, delay, derivatives)

    # 1. Linear least squares at each whole-sample delay; the parabola through the best three.
    lags = np.arange(-math.floor(limit), math.floor(limit) + 1) if fit_delay else np.zeros(1)
    solutions = []
    costs = []
    for lag in lags:
        solution, cost = _solve_linear(series(lag / rate), fit_bias, fit_offset)
        solutions.append(solution)
        costs.append(cost)
    best = int(np.argmin(costs))
    delay0 = float(lags[best]) / rate
    if fit_delay and 0 < best < len(lags) - 1:
        low, middle, high = costs[best - 1], costs[best], costs[best + 1]
        curvature = low - 2.0 * middle + high
        if curvature > 0.0:
            delay0 += 0.5 * (low - high) / curvature / rate
    solution = solutions[best]
    transposed = solution[:9].reshape(3, 3)  # G = Hᵀ
    matrix0 = nearest_rotation(transposed.T)
    position = 9
    bias0 = np.zeros(3)
    offset0 = np.zeros(3)
    if fit_bias:
        bias0 = matrix0 @ solution[position : position + 3]
        position += 3
    if fit_offset:
        lifted = solution[position : position + 9].reshape(3, 3)  # [o]× G
        cross = lifted @ np.linalg.pinv(transposed)
        offset0 = 0.5 * np.array(
            [cross[2, 1] - cross[1, 2], cross[0, 2] - cross[2, 0], cross[1, 0] - cross[0, 1]]
        )

    # 2. Gauss-Newton on (1): θ = (δθ, o, b, τ) as fitted.
    sizes = {"turn": 3, "offset": 3 if fit_offset else 0, "bias": 3 if fit_bias else 0}
    sizes["delay"] = 1 if fit_delay else 0
    starts = dict(zip(sizes, np.cumsum([0, *list(sizes.values())[:-1]]).tolist(), strict=True))
    q = sum(sizes.values())

    def unpack(
        theta: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
        turn = Rotation.from_rotvec(theta[:3]).as_matrix() @ matrix0
        o = theta[starts["offset"] : starts["offset"] + 3] if fit_offset else np.zeros(3)
        b = theta[starts["bias"] : starts["bias"] + 3] if fit_bias else np.zeros(3)
        tau = float(theta[starts["delay"]]) if fit_delay else 0.0
        return turn, o, b, tau

    def model(theta: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        matrix, offset, bias, delay = unpack(theta)
        terms = series(delay, derivatives=fit_delay)
        residuals, turned = _residuals(terms, matrix, offset, bias)
        n = residuals.shape[0]
        jacobian = np.empty((n, 3, q))
        shifted = matrix @ offset
        rotated_field = terms.field @ matrix.T
        eye = np.eye(3)
        trace = np.einsum("tbb->t", turned)
        jacobian[:, :, 0:3] = (
            -skews(terms.slope @ matrix.T)
            + trace[:, None, None] * eye
            - turned.transpose(0, 2, 1)
            + skews(terms.rates) @ skews(shifted[None])[0]
            + skews(bias[None])[0] @ skews(rotated_field)
            - skews(bias[None])[0] @ skews(shifted[None])[0]
        )
        if fit_offset:
            k = starts["offset"]
            jacobian[:, :, k : k + 3] = -skews(terms.rates - bias) @ matrix
        if fit_bias:
            k = starts["bias"]
            jacobian[:, :, k : k + 3] = skews(rotated_field - shifted)
        if fit_delay:
            change_turned = np.einsum("tbd,cd->tbc", terms.change_products, matrix)
            jacobian[:, :, starts["delay"]] = _crossed(change_turned) - np.cross(
                terms.rate_change, shifted
            )
        return residuals, jacobian

    initial = np.zeros(q)
    if fit_offset:
        initial[starts["offset"] : starts["offset"] + 3] = offset0
    if fit_bias:
        initial[starts["bias"] : starts["bias"] + 3] = bias0
    if fit_delay:
        initial[starts["delay"]] = delay0
    fit = fit_rows(model, initial, max_iterations=_MAX_ITERATIONS)
    residuals, jacobian = model(fit.parameters)
    batches = min(BATCHES, residuals.shape[0] // low_pass.ramp)
    covariance, factor = _jackknife(
        residuals, jacobian, fit.independent_covariance, batches, low_pass.ramp
    )
    matrix, offset, bias, delay = unpack(fit.parameters)

    # 3. The small turn's covariance in Euler angles.
    angles = matrix_to_euler(matrix)
    to_euler = turn_to_euler(angles)
    reported: NDArray[np.float64] | None
    if to_euler is None:
        reported = None
        notes.append(
            "The rotation is at gimbal lock (beta = ±90°): its Euler angles have no covariance; "
            "the rotation matrix itself is fitted as well as elsewhere."
        )
    else:
        transform = np.eye(q)
        transform[:3, :3] = to_euler
        reported = symmetric(transform @ covariance @ transform.T)
    if fit_delay and abs(delay) * rate >= limit - 1e-9:
        notes.append(
            f"The delay reached the end of the search range, "
            f"{option('max_delay_samples', f'{limit:g}')}: the best fit may lie beyond it; "
            f"raise {option('max_delay_samples')}."
        )
    if not fit.converged:
        notes.append(
            f"The fit did not converge in {fit.iterations} Gauss-Newton steps; the estimate may "
            "be off by more than its standard error."
        )
    for note in notes:
        warnings.warn(note, CalibrationWarning, stacklevel=2)

    names = ["alpha", "beta", "gamma"]
    values = [angles]
    if fit_offset:
        names += list(OFFSET_NAMES)
        values.append(offset)
    if fit_bias:
        names += list(GYRO_BIAS_NAMES)
        values.append(bias)
    if fit_delay:
        names.append("delay")
        values.append(np.array([delay]))
    n = residuals.shape[0]
    residual_rms = fit.residual_rms
    effective = float(n) if not math.isfinite(factor) or factor <= 0 else min(n / factor, n)
    kind = f"jackknife over {batches} batches"
    delay_stderr = None
    if fit_delay:
        delay_stderr = float(np.sqrt(max(covariance[-1, -1], 0.0))) * rate
    alignment = Alignment(
        matrix=matrix,
        offset=np.zeros(3),
        model="rotation",
        method="lstsq",
        n_samples=n,
        residual_rms=residual_rms,
        covariance=None if reported is None else reported[:3, :3],
        condition_number=float(np.linalg.cond(fit.information[:3, :3])),
        degrees_of_freedom=max(n - q, 1),
        unit=unit,
        reference_name=reference_name,
        sensor_name=sensor_name,
        warnings=tuple(notes),
        covariance_kind=kind,
        effective_samples=effective,
        delay_samples=delay * rate if fit_delay else None,
        delay_stderr_samples=delay_stderr,
        delay_rate_hz=rate if fit_delay else None,
    )
    return BodyAlignment(
        alignment=alignment,
        reference="gyroscope",
        parameter_names=tuple(names),
        parameters=np.concatenate(values),
        covariance=reported,
        covariance_kind=kind,
        effective_samples=effective,
        n_samples=n,
        residual_rms=residual_rms,
        residual_unit=f"{unit}/s",
        gyro_bias=bias if fit_bias else None,
        magnetometer_offset=offset if fit_offset else None,
        delay_seconds=delay if fit_delay else None,
        rate_hz=rate,
        intrinsic=intrinsic,
        iterations=fit.iterations,
        converged=fit.converged,
        warnings=tuple(notes),
    )
