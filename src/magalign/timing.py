r"""Sensors read at different instants: resampling onto a common time base, and delay estimates.

While an array turns, the field each sensor sees changes by :math:`\dot s \approx |\omega| B`
per second (about 260 nT per sample at 30°/s and 100 Hz in a 50,000 nT field). Two sensors
read :math:`d` seconds apart then disagree by :math:`d\,\dot s`, which a fit of
``reference ≈ H @ sensor`` takes partly for a misalignment and leaves partly in the residual.

Resampling. :func:`resample` carries readings taken at a sensor's own instants onto other
instants with the *not-a-knot cubic spline* through the samples, component by component
(:class:`scipy.interpolate.CubicSpline`, [1]_). The field seen by a turning sensor is smooth (a
sum of sinusoids at the turning rates), and for a function with four continuous derivatives the
interpolation error is of fourth order in the spacing :math:`h`,

.. math::

    \lVert f - S f \rVert_\infty \le K h^4 \lVert f^{(4)} \rVert_\infty ,

with :math:`K = 5/384` for a spline with exact end slopes [2]_; the not-a-knot ends, which need
no slopes, have a constant of the same order [1]_ (measured here on sinusoids: about
:math:`2.2 \times 5/384` within a few samples of the ends, :math:`0.2 \times 5/384` in the
interior, so that :math:`K = 2.5 \times 5/384 \approx 1/30` holds throughout). Cubic
polynomials are reproduced exactly. For a field of magnitude :math:`B` turning at
:math:`\omega`, :math:`\lVert f^{(4)} \rVert \lesssim B \omega^4`, so the error is about
:math:`\tfrac{5}{384} B (\omega h)^4` away from the ends: 5e-7 nT at 30°/s and 0.01 nT at
360°/s, for 50,000 nT sampled at 100 Hz. The spline is linear in the data, so noise stays
Gaussian and zero-mean after resampling; a shape-preserving interpolant (PCHIP, [3]_) is not: it
flattens every local extremum of the noisy data, where a turning sensor's components peak, and
is only of third order. Targets outside the sampled span are never extrapolated.

Delay. The sensor's row :math:`j` is taken :math:`\tau` samples after the reference's row
:math:`j`, so that with :math:`Y` the spline through the sensor's rows (in sample units),
:math:`r_i \approx H\, Y(i - \tau)` (Eq. 2). :func:`fit_delay` minimises

.. math::

    S(\tau, H) = \sum_i \lVert r_i - H\, Y(i - \tau) \rVert^2

by variable projection [4]_: at each :math:`\tau` the alignment is fitted by
:func:`magalign.fit_alignment` (least squares, any model), and a Gauss-Newton step solves the
linearised problem in the alignment's parameters :math:`p` and :math:`\tau` jointly,

.. math::

    e_i \approx J_{p,i}\, \delta p - g_i\, \delta\tau, \qquad g_i = H\, Y'(i - \tau),

with :math:`J_{p,i} = -[u_i]_\times` (:math:`u_i = H Y(i - \tau)`) for a small turn of a
rotation and :math:`J_{p,i} = I_3 \otimes x_i^T` (:math:`x = Y` or :math:`[Y, 1]`) for the
linear and affine models; the delay thus enters linearly to first order, through the sensor's
time derivative taken from the same spline. It starts from the best whole-sample lag within
``max_delay_samples`` and converges in three to five steps, as the model is nearly linear in
:math:`\tau` while the delay is short beside the time the array takes to turn.

Uncertainty. With :math:`A = \sum J_i^T J_i` and the residuals' long-run covariance
:math:`\Omega`, the covariance of :math:`(p, \tau)` is the sandwich
:math:`A^{-1} \left(\sum J_i^T \Omega J_i\right) A^{-1}`. :math:`\Omega` is not the residuals'
covariance :math:`\Sigma`: resampling at a fraction of a sample mixes neighbouring noise
samples, and the resampled noise is correlated over a few samples (the spline's weights decay
by :math:`2 - \sqrt 3 \approx 0.27` per sample); its variance drops (to 0.83 of the original
at 0.3 samples, 0.76 at 0.5) while its low-frequency level, which the slowly varying
:math:`J_i` see, does not. So :math:`\Omega = \sum_{|L| \le K} \Gamma_L` sums the residuals'
autocovariances :math:`\Gamma_L` over :math:`K` lags ([5]_, with a truncated window), which
:math:`\Sigma = \Gamma_0` alone would understate by 4% in standard error at 0.3 samples.

The same mixing biases the plain least-squares delay. The resampled sensor noise has variance
:math:`v(\varphi) = \sum_j w_j(\varphi)^2` (:math:`w_j` the spline's weights at the fraction
:math:`\varphi` of a sample), so that
:math:`E\,S(\tau) = S_0(\tau) + n\,[\operatorname{tr}\Sigma_r + v(\varphi)\,T_s]` with
:math:`T_s = \operatorname{tr}(H \Sigma_s H^T)`: the noise pulls the minimum towards the
half-samples, where :math:`v` is least, by about
:math:`\tfrac12 |v'(\varphi)|\, T_s / \overline{\lVert g_\perp \rVert^2}` samples
(:math:`g_\perp` the part of :math:`g` that the alignment cannot absorb): 3e-5 samples at 0.3
samples, 1 nT and 260 nT per sample, a quarter of the standard error for 3000 samples, but
growing as the square of the noise and, against the standard error, as :math:`\sqrt n`.
:func:`fit_delay` therefore minimises :math:`S(\tau) - n\, v(\varphi)\, \hat T_s`, whose
expectation has its minimum at the true delay, with :math:`\hat\Sigma_s` estimated from the
sensor's own fourth differences [6]_, in which a smooth field hardly appears. Likewise the
spline's derivative carries noise of variance :math:`\sum_j w_j'(\varphi)^2\, T_s`, which is
taken off :math:`\sum \lVert g_i \rVert^2` in :math:`A` and in the sandwich, leaving the
signal's share. All this holds for white sensor noise, to first order in the noise over the
change of the field per sample: measured by Monte Carlo, the standard error is right within
the Monte Carlo's few percent while the noise makes up a tenth of the energy of :math:`Y'`
(30 nT against 260 nT per sample), understated by about 10% at a quarter (50 nT), when
:func:`fit_delay` warns, and by a third at a half (100 nT).

A delay is told from a misalignment only through the *changes* of the turning axis in the
sensor frame: for a turn about a fixed axis at a steady rate,
:math:`s(t + d) = \exp(-d [\omega]_\times) s(t)` is a constant rotation, which the alignment
absorbs. Such recordings are refused.

References
----------
.. [1] C. de Boor, "A Practical Guide to Splines", revised ed., Springer, 2001, ch. IV-V.
.. [2] C. A. Hall, W. W. Meyer, "Optimal error bounds for cubic spline interpolation",
   J. Approximation Theory 16(2), 1976.
.. [3] F. N. Fritsch, R. E. Carlson, "Monotone piecewise cubic interpolation", SIAM J.
   Numerical Analysis 17(2), 1980.
.. [4] G. H. Golub, V. Pereyra, "Separable nonlinear least squares: the variable projection
   method and its applications", Inverse Problems 19(2), 2003.
.. [5] W. K. Newey, K. D. West, "A simple, positive semi-definite, heteroskedasticity and
   autocorrelation consistent covariance matrix", Econometrica 55(3), 1987.
.. [6] P. Hall, J. W. Kay, D. M. Titterington, "Asymptotically optimal difference-based
   estimation of variance in nonparametric regression", Biometrika 77(3), 1990.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from magalign._validation import (
    as_choice,
    as_positive,
    as_times,
    as_vectors,
    require_increasing,
    require_same_rows,
)
from magalign.align import MODELS, fit_alignment
from magalign.calibration import Alignment
from magalign.errors import CalibrationWarning, DegenerateDataError
from magalign.rotation import euler_rate_matrix

__all__ = ["OUTSIDE", "DelayFit", "fit_delay", "resample"]

OUTSIDE = ("raise", "nan")
"""What :func:`resample` does with target times outside the sampled span."""

# Fewest samples for a genuine not-a-knot cubic: with three or two, scipy's spline falls back to
# a parabola or a line, of lower order than documented.
_MINIMUM_SPLINE_SAMPLES = 4

# Lags of the residuals' autocovariance summed into the long-run covariance. The resampled
# noise's autocorrelation falls by about 0.27 per lag (the spline's weights); beyond 4 lags what
# is left changes the delay's variance by under 0.5% even at a half-sample shift, while each
# added lag adds estimation noise to it.
_LONG_RUN_LAGS = 4

# Fewest rows left for the delay fit: about ten per autocovariance lag estimated.
_MINIMUM_DELAY_ROWS = 10 * (_LONG_RUN_LAGS + 1)

# Below this fraction of the delay's information left once the alignment has taken its share,
# the delay's standard error is more than 30 times what the same turning would give with an
# axis that wanders: the recording turned about one axis at a steady rate, and a constant
# misalignment mimics the delay.
_DELAY_SEPARATION_MIN = 1e-3

# Above this share of the sensor noise in the energy of the spline's time derivative, the
# delay's standard error (a first-order result) is understated: measured by Monte Carlo at
# 30°/s and 100 Hz, within the Monte Carlo's few percent at a share of 0.1, by about 10% at
# 0.25 and a third at 0.55 (docs/accuracy.md, "Time offsets").
_NOISE_SHARE_WARNING = 0.2

# From this share of the sensor noise in the energy of the spline's derivative on, a delay that
# cannot be determined is put down to the noise rather than to the motion.
_NOISE_DOMINATED_SHARE = 0.5

# Gauss-Newton stops once a step is below this fraction of the delay's standard error (later
# digits are noise), or below the absolute floor (noise-free data, a zero standard error).
_STEP_TOLERANCE_STDERR = 1e-3
_STEP_TOLERANCE_SAMPLES = 1e-9
_MAXIMUM_ITERATIONS = 20

# Order of the differences from which the sensor's own noise is estimated: the k-th difference
# of white noise has variance C(2k, k) σ², while that of a field B turning at ω is about
# B (ω h)^k, 4e-5 nT for 50,000 nT at 30°/s and 100 Hz (0.8 nT at 360°/s).
_NOISE_DIFFERENCE_ORDER = 4

# Half-width of the sample grid on which the cardinal spline's weights are computed: they decay
# by 0.27 per sample, so the weights beyond 20 samples (below 1e-11) are left out.
_CARDINAL_HALF_WIDTH = 20

# The Euler angles' part of the joint covariance is NaN this close to gimbal lock, as
# fit_alignment's covariance is None there.
_COVARIANCE_GIMBAL_COS_BETA = 1e-6

# Generators of the small rotations: [u]× = Σ_k u_k E_k.
_GENERATORS = np.array(
    [
        [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
    ]
)


def _spline(times: NDArray[np.float64], values: NDArray[np.float64]) -> CubicSpline:
    """The interpolant of the module: not-a-knot cubic spline per component, no extrapolation."""
    return CubicSpline(times, values, axis=0, bc_type="not-a-knot", extrapolate=False)


def resample(
    times: ArrayLike,
    values: ArrayLike,
    onto: ArrayLike,
    *,
    outside: str = "raise",
) -> NDArray[np.float64]:
    """Readings taken at a sensor's own instants, interpolated onto other instants.

    Interpolates each component with the not-a-knot cubic spline through the samples (see the
    module notes: error below ``h⁴ max|f''''| / 30`` for a smooth field, ``h`` the largest
    spacing; exact for cubic polynomials). Never extrapolates.

    Parameters
    ----------
    times : array_like
        Instants at which ``values`` were taken, shape ``(N,)``, strictly increasing, in any
        time unit (the same as ``onto``), at least 4 samples.
    values : array_like
        Readings, shape ``(N, 3)``, nT (any unit: the interpolation is linear in the data).
    onto : array_like
        Instants to interpolate at, shape ``(M,)``, in any order, same unit as ``times``.
    outside : {"raise", "nan"}, optional
        For targets outside ``[times[0], times[-1]]`` (ends included): refuse them (default),
        or return NaN in their rows.

    Returns
    -------
    numpy.ndarray
        Shape ``(M, 3)``: the readings at ``onto``, in the unit of ``values``.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or length, NaN or inf, times that are not strictly
        increasing, fewer than 4 samples, targets outside the span with ``outside="raise"``,
        or an unknown ``outside``.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.array([0.0, 0.01, 0.02, 0.03, 0.04])
    >>> values = np.stack([t, t**2, t**3], axis=1)
    >>> bool(np.allclose(resample(t, values, [0.015]), [[0.015, 0.015**2, 0.015**3]]))
    True
    """
    as_choice(outside, "outside", OUTSIDE)
    sample_times = as_times(times, "times")
    readings = as_vectors(values, "values")
    require_same_rows(sample_times, readings, ("times", "values"))
    targets = as_times(onto, "onto")
    if sample_times.size < _MINIMUM_SPLINE_SAMPLES:
        raise ValueError(
            f"Resampling needs at least {_MINIMUM_SPLINE_SAMPLES} samples for a cubic spline, "
            f"got {sample_times.size}."
        )
    require_increasing(sample_times, "times")
    beyond = (targets < sample_times[0]) | (targets > sample_times[-1])
    if outside == "raise" and beyond.any():
        first = int(np.argmax(beyond))
        raise ValueError(
            f"`onto` has {int(beyond.sum())} time(s) outside the sampled span "
            f"[{float(sample_times[0])!r}, {float(sample_times[-1])!r}] of `times`, the first at "
            f"index {first} (t={float(targets[first])!r}); trim `onto`, or pass outside='nan' "
            "to get NaN there."
        )
    result = _spline(sample_times, readings)(targets)
    result[beyond] = np.nan  # the spline returns NaN there already; this makes it explicit
    return result


@dataclass(frozen=True, eq=False)
class DelayFit:
    """A constant delay between two sensors' sampling instants, and the alignment at it.

    The sensor's row ``i`` was taken ``delay_seconds`` after the reference's row ``i``
    (``delay_samples`` sampling intervals; negative: before). A sensor whose output lags the
    field (a filter delay) shows a negative delay. To bring the sensor onto the reference's
    instants ``t``: ``resample(t + fit.delay_seconds, sensor, t)``, then
    ``fit.alignment.apply``.

    Attributes
    ----------
    delay_samples : float
        Estimated delay, in sampling intervals.
    delay_seconds : float
        The same, seconds (``delay_samples / rate_hz``).
    stderr_samples : float
        Standard error of ``delay_samples``, in sampling intervals: from the Jacobian of the
        joint fit and the residuals' long-run covariance (module notes), to first order in the
        noise over the change of the field per sample (a warning says when that is not
        small). It includes the loss from fitting the alignment at the same time.
    alignment : Alignment
        :func:`magalign.fit_alignment` on the reference's rows and the sensor resampled at the
        estimated delay (the first and last ``ceil(max_delay_samples) + 1`` rows left out).
        Its ``covariance`` is :func:`~magalign.fit_alignment`'s, conditional on the delay and
        for independent residuals; :attr:`covariance` here has the joint one.
    iterations : int
        Gauss-Newton steps taken after the whole-sample start.
    converged : bool
        Whether the last step fell below a thousandth of the standard error, with the delay
        inside ``±max_delay_samples``. When not, a :class:`CalibrationWarning` says why.
    rate_hz : float
        Sampling rate the seconds were computed with, Hz.
    covariance : numpy.ndarray
        Joint covariance of the alignment's parameters (in the order of
        ``alignment.parameter_names``: Euler angles in rad², or matrix entries and offset)
        and the delay (last, samples²), shape ``(P + 1, P + 1)``. Unlike the alignment's own, it
        includes the delay's uncertainty and the correlation of the resampled noise. The Euler
        angles' rows and columns are NaN at gimbal lock (``beta`` at ±90°).
    noise_share : float
        The sensor noise's expected share of the energy of the sensor's change from sample to
        sample (of ``Σ |H Y'|²``, module notes). The standard error is a first-order result
        that holds while this is small: a :class:`CalibrationWarning` is emitted above 0.2.
    """

    delay_samples: float
    delay_seconds: float
    stderr_samples: float
    alignment: Alignment
    iterations: int
    converged: bool
    rate_hz: float
    covariance: NDArray[np.float64]
    noise_share: float

    @property
    def stderr_seconds(self) -> float:
        """Standard error of :attr:`delay_seconds`, seconds."""
        return self.stderr_samples / self.rate_hz

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the parameters in :attr:`covariance`: the alignment's, then ``"delay"``."""
        return (*self.alignment.parameter_names, "delay")


def fit_delay(
    reference: ArrayLike,
    sensor: ArrayLike,
    *,
    rate_hz: float = 1.0,
    model: str = "rotation",
    max_delay_samples: float = 5.0,
) -> DelayFit:
    r"""Estimate a constant delay of ``sensor``'s sampling instants, jointly with the alignment.

    Minimises :math:`\sum_i \lVert r_i - H\, Y(i - \tau) \rVert^2` over the delay :math:`\tau`
    and the alignment :math:`H` (of ``model``), with :math:`Y` the spline of :func:`resample`
    through the sensor's rows: a whole-sample search, then Gauss-Newton steps on :math:`\tau`
    with the alignment refitted at each (module notes).

    Parameters
    ----------
    reference : array_like
        Readings of the reference sensor, shape ``(N, 3)``, nT, at a constant sampling rate.
    sensor : array_like
        Readings of the sensor, shape ``(N, 3)``, nT, row for row with ``reference``, at the same
        rate but possibly a constant fraction or a few samples later or earlier.
    rate_hz : float, optional
        Sampling rate of both, Hz; used only to express the delay in seconds. Default 1.
    model : {"linear", "affine", "rotation"}, optional
        Alignment model, as for :func:`magalign.fit_alignment` (least squares). Default
        ``"rotation"``.
    max_delay_samples : float, optional
        Largest delay searched, either sign, in samples (> 0). That many rows plus one are
        left out at each end, so that the shifted sensor stays inside its sampled span.

    Returns
    -------
    DelayFit
        The delay in samples and seconds with its standard error, and the alignment at it.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or length, NaN or inf, an unknown model, a rate or a
        search range that is not a positive number, or too few rows left after trimming.
    DegenerateDataError
        If the readings do not excite the alignment (as for :func:`magalign.fit_alignment`),
        or the delay cannot be told from a misalignment (a turn about a fixed axis at a steady
        rate, or no turning).

    Warns
    -----
    CalibrationWarning
        If the estimate reaches ``±max_delay_samples``, the steps do not converge, or the noise
        is too large beside the change of the field per sample for the standard error to hold;
        and for the alignment's own warnings.

    Examples
    --------
    >>> import magalign as ma
    >>> sim = ma.simulate_turning(3000, rate_hz=100.0, delay_samples=0.3, noise=1.0, rng=0)
    >>> fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=100.0)
    >>> bool(abs(fit.delay_samples - 0.3) < 5 * fit.stderr_samples)
    True
    """
    as_choice(model, "model", MODELS)
    reference_array = as_vectors(reference, "reference")
    sensor_array = as_vectors(sensor, "sensor")
    require_same_rows(reference_array, sensor_array, ("reference", "sensor"))
    rate = as_positive(rate_hz, "rate_hz", "a sampling rate > 0 in Hz")
    limit = as_positive(max_delay_samples, "max_delay_samples", "a number of samples > 0")
    count = reference_array.shape[0]
    margin = int(np.ceil(limit)) + 1
    if count - 2 * margin < _MINIMUM_DELAY_ROWS:
        raise ValueError(
            f"fit_delay needs at least {_MINIMUM_DELAY_ROWS} rows besides the {margin} left out "
            f"at each end for max_delay_samples={limit:g}, i.e. {_MINIMUM_DELAY_ROWS + 2 * margin}"
            f" samples; got {count}."
        )
    rows = np.arange(margin, count - margin)
    target = reference_array[rows]
    spline = _spline(np.arange(count, dtype=np.float64), sensor_array)
    sensor_noise = _noise_covariance(sensor_array)

    def quiet_fit(shifted: NDArray[np.float64]) -> Alignment:
        # Warnings of the intermediate fits would repeat the final fit's; it emits them.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CalibrationWarning)
            return fit_alignment(target, shifted, model=model)

    # Start: the whole-sample lag with the smallest residual (no interpolation needed there).
    whole = int(np.floor(limit))
    lags = np.arange(-whole, whole + 1)
    residuals = [np.sum(quiet_fit(sensor_array[rows - lag]).residual_rms ** 2) for lag in lags]
    delay = float(lags[int(np.argmin(residuals))])

    converged = False
    iterations = 0
    while iterations < _MAXIMUM_ITERATIONS:
        iterations += 1
        shifted, slope = spline(rows - delay), spline(rows - delay, 1)
        alignment = quiet_fit(shifted)
        step, covariance, _ = _gauss_newton(
            model, alignment, target, shifted, slope, delay, sensor_noise
        )
        moved = float(np.clip(delay + step, -limit, limit)) - delay
        delay += moved
        tolerance = max(
            _STEP_TOLERANCE_STDERR * np.sqrt(covariance[-1, -1]), _STEP_TOLERANCE_SAMPLES
        )
        if abs(moved) <= tolerance:
            converged = True
            break

    shifted, slope = spline(rows - delay), spline(rows - delay, 1)
    alignment = fit_alignment(target, shifted, model=model)
    _, covariance, noise_share = _gauss_newton(
        model, alignment, target, shifted, slope, delay, sensor_noise
    )
    if noise_share > _NOISE_SHARE_WARNING:
        warnings.warn(
            f"The sensor noise makes up {noise_share:.0%} of the energy of its readings' change "
            "from sample to sample: the delay's standard error is understated (by about 10% at "
            "25%, a third at 55%); turn the array faster.",
            CalibrationWarning,
            stacklevel=2,
        )
    if abs(delay) >= limit:
        converged = False
        warnings.warn(
            f"The delay reached the end of the search range, max_delay_samples={limit:g}: the "
            "best fit may lie beyond it; raise max_delay_samples.",
            CalibrationWarning,
            stacklevel=2,
        )
    elif not converged:
        warnings.warn(
            f"The delay did not converge in {_MAXIMUM_ITERATIONS} Gauss-Newton steps; the "
            "estimate may be off by more than its standard error.",
            CalibrationWarning,
            stacklevel=2,
        )
    return DelayFit(
        delay_samples=delay,
        delay_seconds=delay / rate,
        stderr_samples=float(np.sqrt(covariance[-1, -1])),
        alignment=alignment,
        iterations=iterations,
        converged=converged,
        rate_hz=rate,
        covariance=covariance,
        noise_share=noise_share,
    )


@functools.cache
def _cardinal_spline() -> CubicSpline:
    """The spline through unit impulses on a uniform grid of ``2 K + 1`` samples.

    Its value at ``K + φ`` is the vector of the weights ``w_j(φ)`` that the spline gives the
    samples around a point ``φ`` of a sample after one of them (away from the ends).
    """
    size = 2 * _CARDINAL_HALF_WIDTH + 1
    return CubicSpline(np.arange(size, dtype=np.float64), np.eye(size), axis=0)


def _resampled_noise_gains(fraction: float) -> tuple[float, float]:
    """``v'(φ)`` and ``Σ w_j'(φ)²`` of white noise resampled at ``φ`` of a sample, per sample.

    ``v(φ) = Σ w_j(φ)²`` is the variance of the resampled noise for unit noise on the samples,
    ``Σ w_j'(φ)²`` that of its time derivative (samples⁻²).
    """
    spline = _cardinal_spline()
    where = _CARDINAL_HALF_WIDTH + fraction
    weights, slopes = spline(where), spline(where, 1)
    return float(2.0 * np.dot(weights, slopes)), float(np.dot(slopes, slopes))


def _noise_covariance(readings: NDArray[np.float64]) -> NDArray[np.float64]:
    """The noise covariance of a smoothly varying signal from its k-th differences, ``(3, 3)``."""
    order = _NOISE_DIFFERENCE_ORDER
    differences = np.diff(readings, n=order, axis=0)
    return differences.T @ differences / (len(differences) * math.comb(2 * order, order))


def _long_run_covariance(residual: NDArray[np.float64], dof: int) -> NDArray[np.float64]:
    """``Σ_{|L| ≤ K} Γ_L`` of the residuals, ``(3, 3)`` nT²: their spectral level near zero."""
    omega = residual.T @ residual
    for lag in range(1, _LONG_RUN_LAGS + 1):
        gamma = residual[lag:].T @ residual[:-lag]
        omega += gamma + gamma.T
    return omega / max(dof, 1)


def _gauss_newton(
    model: str,
    alignment: Alignment,
    target: NDArray[np.float64],
    shifted: NDArray[np.float64],
    slope: NDArray[np.float64],
    delay: float,
    sensor_noise: NDArray[np.float64],
) -> tuple[float, NDArray[np.float64], float]:
    """The Gauss-Newton step of the delay, the joint covariance of ``(p, τ)``, the noise share.

    The step minimises ``S(τ) - n v(φ) tr(H Σ_s Hᵀ)`` (module notes), ``φ`` the fraction of a
    sample at which the sensor is resampled. The covariance is in the order of
    ``alignment.parameter_names`` then the delay. The noise share is the sensor noise's
    expected part of ``Σ |g|²``.
    """
    residual = target - shifted @ alignment.matrix.T - alignment.offset
    derivative = slope @ alignment.matrix.T  # g = H Y': the model's derivative is -g, nT/sample
    omega = _long_run_covariance(residual, alignment.degrees_of_freedom)
    if model == "rotation":
        turned = shifted @ alignment.matrix.T  # u = H Y
        scatter = turned.T @ turned
        cross = derivative.T @ turned  # Σ g uᵀ
        # J_p = -[u]×, J_τ = -g.
        a_pp = np.einsum("kl,kai,laj->ij", scatter, _GENERATORS, _GENERATORS)
        a_pt = np.einsum("kai,ak->i", _GENERATORS, cross)
        b_p = -np.einsum("kai,ak->i", _GENERATORS, residual.T @ turned)
        m_pp = np.einsum("kl,kai,ab,lbj->ij", scatter, _GENERATORS, omega, _GENERATORS)
        m_pt = np.einsum("kai,ab,bk->i", _GENERATORS, omega, cross)
    else:
        regressor = (
            shifted if model == "linear" else np.column_stack([shifted, np.ones(len(shifted))])
        )
        gram = regressor.T @ regressor
        cross = derivative.T @ regressor  # Σ g xᵀ, (3, k)
        # J_p = I₃ ⊗ xᵀ for the coefficients row by row, J_τ = -g.
        a_pp = np.kron(np.eye(3), gram)
        a_pt = -cross.ravel()
        b_p = (residual.T @ regressor).ravel()
        m_pp = np.kron(omega, gram)
        m_pt = -(omega @ cross).ravel()
    # The spline's derivative carries the sensor noise too: Σ g gᵀ less its expected share
    # n Σ w'(φ)² H Σ_s Hᵀ is the signal's alone, for the curvature and the score's variance.
    # And the noise's pull on the delay, ½ n v'(φ) tr(H Σ_s Hᵀ), is taken off the gradient
    # (x = i - τ, so that φ = frac(-τ) and dv/dτ = -v'(φ)).
    gain_slope, slope_gain = _resampled_noise_gains(float(np.mod(-delay, 1.0)))
    mapped_noise = len(residual) * alignment.matrix @ sensor_noise @ alignment.matrix.T
    total = derivative.T @ derivative
    slopes = total - slope_gain * mapped_noise
    noise_share = float(slope_gain * np.trace(mapped_noise) / np.trace(total))
    pull = 0.5 * gain_slope * np.trace(mapped_noise)
    size = a_pp.shape[0] + 1
    information = np.empty((size, size))
    information[:-1, :-1], information[:-1, -1], information[-1, :-1] = a_pp, a_pt, a_pt
    information[-1, -1] = np.trace(slopes)
    meat = np.empty((size, size))
    meat[:-1, :-1], meat[:-1, -1], meat[-1, :-1] = m_pp, m_pt, m_pt
    meat[-1, -1] = np.trace(omega @ slopes)
    gradient = np.append(b_p, -np.sum(derivative * residual) - pull)

    separation = 0.0
    if information[-1, -1] > 0.0:
        scale = 1.0 / np.sqrt(np.diag(information))
        inverse = np.linalg.inv(information * scale[:, None] * scale[None, :])
        inverse = inverse * scale[:, None] * scale[None, :]
        separation = 1.0 / (inverse[-1, -1] * information[-1, -1])
    if separation < _DELAY_SEPARATION_MIN and noise_share >= _NOISE_DOMINATED_SHARE:
        raise DegenerateDataError(
            "The delay is not determined: the sensor noise makes up "
            f"{min(noise_share, 1.0):.0%} of the energy of its readings' change from sample to "
            "sample (the array did not turn, or "
            "too slowly for this noise); record the array while turning it faster."
        )
    if separation < _DELAY_SEPARATION_MIN:
        raise DegenerateDataError(
            "The delay is not determined: the recording turned about one fixed axis at a steady "
            f"rate, so a delay looks like a constant misalignment (less than "
            f"{_DELAY_SEPARATION_MIN:g} of the delay's information is left once the alignment "
            "is fitted); turn the array about an axis that changes direction, e.g. tumble it."
        )
    step = float((inverse @ gradient)[-1])
    covariance = inverse @ meat @ inverse
    covariance = 0.5 * (covariance + covariance.T)
    return step, _in_parameter_order(model, alignment, covariance), noise_share


def _in_parameter_order(
    model: str, alignment: Alignment, covariance: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Covariance of the Gauss-Newton unknowns carried to ``alignment.parameter_names``."""
    size = covariance.shape[0]
    if model == "rotation":
        # Small turns δθ of R = exp([δθ]×) R̂ → Euler angles, as for fit_alignment; undefined
        # at gimbal lock, where the delay's variance still is.
        angles = alignment.euler
        result = covariance.copy()
        if abs(np.cos(angles[1])) < _COVARIANCE_GIMBAL_COS_BETA:
            result[:3, :] = np.nan
            result[:, :3] = np.nan
            result[-1, -1] = covariance[-1, -1]
            return result
        to_angles = np.linalg.inv(euler_rate_matrix(angles))
        result[:3, :3] = to_angles @ covariance[:3, :3] @ to_angles.T
        result[:3, -1] = result[-1, :3] = to_angles @ covariance[:3, -1]
        return result
    if model == "affine":
        # Coefficients row by row [h_k1, h_k2, h_k3, o_k] → the matrix row by row, then offset.
        order = [row * 4 + column for row in range(3) for column in range(3)]
        order += [row * 4 + 3 for row in range(3)] + [size - 1]
        return covariance[np.ix_(order, order)]
    return covariance
