r"""The delay between two sensors' sampling instants, estimated jointly with their alignment.

While an array turns, the field each sensor sees changes by :math:`\dot s \approx |\omega| B`
per second (about 260 nT per sample at 30°/s and 100 Hz in a 50,000 nT field). Two sensors
read :math:`d` seconds apart then disagree by :math:`d\,\dot s`, which a fit of
``reference ≈ H @ sensor`` takes partly for a misalignment and leaves partly in the residual.

Resampling is :mod:`magalign.resample`: the not-a-knot cubic spline through the samples,
linear in the data, of fourth order in the spacing, never extrapolated.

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
time derivative taken from the same spline.

Search. Gauss-Newton alone converges fast only while the residual is small: its curvature
:math:`\sum \lVert g_i \rVert^2` leaves out :math:`-\sum e_i^T H Y''(i - \tau)`, which a large
residual correlated with the signal's second derivative (a lab field that is not uniform, an
upsampled stream) makes comparable, and its steps then cover a few percent of the way each. So
:func:`fit_delay` is global first: the best whole-sample lag within ``max_delay_samples``, then
the profile :math:`P(\tau) = \min_H S(\tau, H)` on a grid of 0.05 samples 1.5 samples either
side of it, every grid point's alignment moments gathered in one pass (for the rotation,
:math:`P = \sum \lVert r \rVert^2 + \sum \lVert Y \rVert^2 - 2\,(\sigma_1 + \sigma_2 \pm
\sigma_3)` of :math:`\sum r Y^T`, Wahba's problem [7]_; for the linear models the residual of the
normal equations). The vertex of a parabola through the least grid point and its neighbours
starts Newton steps on the profile, with the exact curvature in :math:`\tau` (below) and
bisection inside the grid's bracket, which converge whatever the residual.

Upsampled streams. A sensor read more often than it samples repeats its samples, or inserts
interpolated ones: :func:`fit_delay` counts the rows equal to their predecessor and those at the
midpoint of their neighbours (a held midpoint's neighbour being the next distinct row), and
reports the apparent native rate, the stream's rate times the fraction of rows that are new.
Where under 90% are new, the noise on the stream's samples is not white, so neither the
correction :math:`v(\varphi)` below nor the sandwich holds: the profile is averaged over one
sampling interval (20 consecutive grid points), which removes every part of it periodic in
:math:`\tau` (the resampled noise's and the interpolation pattern's) and leaves the smooth bowl,
whose vertex is the delay; its error is the jackknife below, and a warning says so.

Passes. Every pass reads the recording through windows of rows with their neighbours
(:func:`magalign.reductions.sources.windows`), so that any source streams: one pass counts the
rows, sums the sensor's fourth differences and its repeated and interpolated rows, one fits
every whole-sample lag at once, one gathers the fine grid's moments per segment
(:class:`magalign.reductions.delay.ProfileSums`), and each Newton step makes two, the alignment
at the current delay, then the sums of :class:`magalign.reductions.delay.DelaySums` at it. The
spline through each window's samples agrees with the one through every sample to far below
rounding (:mod:`magalign.resample`).

Uncertainty. With :math:`A = \sum J_i^T J_i` (its delay entry the exact curvature
:math:`\sum \lVert g_i \rVert^2 - \sum e_i^T H Y''_i - \tfrac12 n\, v''(\varphi)\, T_s`, whose
noise parts cancel in expectation, :math:`v` and :math:`T_s` as below) and the residuals'
long-run covariance :math:`\Omega`, the covariance of :math:`(p, \tau)` is the sandwich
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

Segments. On real recordings the residual is correlated over far longer than the few lags
above (a field that is not uniform along the path), and the delay estimated on separate
stretches of one recording moves by more than the sandwich allows. The kept rows are split into
:math:`K` contiguous segments (8 to 16, of at least 200 rows); the profile is a sum over rows,
so the profile without segment :math:`k` comes from the same pass, and its vertex
:math:`\hat\tau_{(k)}` gives the delete-one-segment jackknife variance [8]_

.. math::

    \hat\sigma^2_J = \frac{K - 1}{K} \sum_k \left(\hat\tau_{(k)} - \bar\tau\right)^2,

which holds for residuals correlated over less than a segment. Where the sandwich holds,
:math:`\hat\sigma^2_J \approx \sigma^2 \chi^2_{K-1}/(K - 1)`; the jackknife is reported
(``stderr_kind``) when it exceeds the sandwich's variance by more than the upper 1% point of
that distribution, or when the stream is upsampled, else the sandwich; the joint covariance's
delay row and column are scaled to it. White noise thus keeps the sandwich on 99% of
recordings, and the error over repeated recordings stays calibrated.

A delay is told from a misalignment only through the *changes* of the turning axis in the
sensor frame: for a turn about a fixed axis at a steady rate,
:math:`s(t + d) = \exp(-d [\omega]_\times) s(t)` is a constant rotation, which the alignment
absorbs. Such recordings are refused.

References
----------
.. [4] G. H. Golub, V. Pereyra, "Separable nonlinear least squares: the variable projection
   method and its applications", Inverse Problems 19(2), 2003.
.. [5] W. K. Newey, K. D. West, "A simple, positive semi-definite, heteroskedasticity and
   autocorrelation consistent covariance matrix", Econometrica 55(3), 1987.
.. [6] P. Hall, J. W. Kay, D. M. Titterington, "Asymptotically optimal difference-based
   estimation of variance in nonparametric regression", Biometrika 77(3), 1990.
.. [7] G. Wahba, "A least squares estimate of satellite attitude", SIAM Review 7(3), 1965.
.. [8] H. R. Künsch, "The jackknife and the bootstrap for general stationary observations",
   Annals of Statistics 17(3), 1989.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from magalign._linalg import symmetric, unit_diagonal_scale
from magalign._validation import (
    as_choice,
    as_count,
    as_name,
    as_positive,
    as_unit,
    as_vectors,
    require_same_rows,
)
from magalign.calibration.alignment import Alignment
from magalign.calibration.delay import DelayFit
from magalign.errors import CalibrationWarning, DegenerateDataError, option
from magalign.estimators.alignment import fit_alignment_source, solve_alignment
from magalign.models import ALIGNMENT_MODELS, DEFAULT_ALIGNMENT_MODEL, by_row_order
from magalign.reductions.alignment import AlignmentMoments
from magalign.reductions.delay import DelaySums, DifferenceSums, ProfileSums, StreamSums
from magalign.reductions.engine import Joint, reduce
from magalign.reductions.partitioned import is_lazy
from magalign.reductions.sources import (
    DEFAULT_CHUNK_ROWS,
    ArraySource,
    Chunk,
    ChunkSource,
    Window,
    windows,
)
from magalign.resample import SPLINE_HALO, spline
from magalign.rotation import GENERATORS, turn_information, turn_to_euler

__all__ = ["DELAY_BLOCK_ROWS", "fit_delay", "fit_delay_source", "resampled_noise_gains"]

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
_MAXIMUM_ITERATIONS = 40

# The fine grid: 20 delays a sample (0.05 samples apart, so that 20 consecutive ones span one
# sampling interval), 1.5 samples either side of the best whole-sample lag.
_FINE_STEPS_PER_SAMPLE = 20
_FINE_HALF_STEPS = 30

# A stream is upsampled when fewer than this fraction of its rows are new (neither a repeat of
# the row before nor the midpoint of their neighbours): white noise makes a repeat or a
# midpoint improbable (MIDPOINT_RELATIVE_TOLERANCE), and a sensor read a tenth more often than
# it samples makes 9% repeats.
_UPSAMPLED_NEW_FRACTION = 0.9

# The jackknife over segments: between 8 and 16 contiguous segments of at least 200 rows. Each
# left-out estimate uses (K - 1)/K of the rows, so short segments cost little precision; but
# residuals correlated over longer than a segment go unseen.
_SEGMENTS_MAX = 16
_SEGMENTS_MIN = 8
_SEGMENT_ROWS_MIN = 200

# Where the sandwich holds, the jackknife's variance is about sandwich² χ²(K - 1)/(K - 1): the
# jackknife is reported when it exceeds the upper 1% point of that, so that white noise
# switches to it on 1% of recordings.
_JACKKNIFE_FALSE_SWITCH = 0.01

# Order of the differences from which the sensor's own noise is estimated: the k-th difference
# of white noise has variance C(2k, k) σ², while that of a field B turning at ω is about
# B (ω h)^k, 4e-5 nT for 50,000 nT at 30°/s and 100 Hz (0.8 nT at 360°/s).
_NOISE_DIFFERENCE_ORDER = 4

# Half-width of the sample grid on which the cardinal spline's weights are computed: they decay
# by 0.27 per sample, so the weights beyond 20 samples (below 1e-11) are left out.
_CARDINAL_HALF_WIDTH = 20

# Rows interpolated at a time: the spline through a window holds 4 × 3 coefficients a row, so
# 65,536 rows cost about 6 MiB however long the recording.
DELAY_BLOCK_ROWS = 1 << 16


def fit_delay(
    reference: ArrayLike,
    sensor: ArrayLike,
    *,
    rate_hz: float = 1.0,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    max_delay_samples: float = 5.0,
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
) -> DelayFit:
    r"""Estimate a constant delay of ``sensor``'s sampling instants, jointly with the alignment.

    Minimises :math:`\sum_i \lVert r_i - H\, Y(i - \tau) \rVert^2` over the delay :math:`\tau`
    and the alignment :math:`H` (of ``model``), with :math:`Y` the spline of :func:`resample`
    through the sensor's rows: a whole-sample search, the profile on a grid of 0.05 samples,
    then Newton steps on :math:`\tau` with the alignment refitted at each (module notes). It
    reports repeated or interpolated rows of the sensor's stream and its apparent native rate,
    and a standard error that reflects the spread between segments of the recording where
    that exceeds the white-noise one.

    Parameters
    ----------
    reference : array_like
        Readings of the reference sensor, shape ``(N, 3)``, in ``unit``, at a constant sampling
        rate.
    sensor : array_like
        Readings of the sensor, shape ``(N, 3)``, in ``unit``, row for row with ``reference``,
        at the same rate but possibly a constant fraction or a few samples later or earlier.
    rate_hz : float, optional
        Sampling rate of both, Hz; used only to express the delay in seconds. Default 1.
    model : {"linear", "affine", "rotation"}, optional
        Alignment model, as for :func:`magalign.fit_alignment` (least squares); default
        ``"linear"``, as there.
    max_delay_samples : float, optional
        Largest delay searched, either sign, in samples (> 0). That many rows plus one are
        left out at each end, so that the shifted sensor stays inside its sampled span.
    unit, reference_name, sensor_name : str, optional
        As for :func:`magalign.fit_alignment`: recorded in the alignment.
    chunk_rows : int, optional
        Rows per chunk of each pass (at most :data:`DELAY_BLOCK_ROWS` at a time are
        interpolated).

    Returns
    -------
    DelayFit
        The delay in samples and seconds with its standard error, and the alignment at it.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or length, NaN or inf, an unknown model, a rate or a
        search range that is not a positive number, or too few rows left after trimming; for
        Dask arrays (no Dask engine: its passes need neighbouring rows together).
    DegenerateDataError
        If the readings do not excite the alignment (as for :func:`magalign.fit_alignment`),
        or the delay cannot be told from a misalignment (a turn about a fixed axis at a steady
        rate, or no turning).

    Warns
    -----
    CalibrationWarning
        If the estimate reaches ``±max_delay_samples``, the steps do not converge, the noise
        is too large beside the change of the field per sample for the standard error to hold,
        or the sensor's stream is upsampled (repeated or interpolated rows); and for the
        alignment's own warnings.

    Examples
    --------
    >>> import magalign as ma
    >>> sim = ma.simulate_turning(3000, rate_hz=100.0, delay_samples=0.3, noise=1.0, rng=0)
    >>> fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=100.0, model="rotation")
    >>> bool(abs(fit.delay_samples - 0.3) < 5 * fit.stderr_samples)
    True
    """
    as_choice(model, "model", ALIGNMENT_MODELS)
    if is_lazy(reference) or is_lazy(sensor):
        # Refused rather than gathered silently: its passes need neighbouring rows together.
        raise ValueError(
            "fit_delay has no Dask engine (its spline and lagged products need neighbouring "
            "rows across partitions); compute the arrays first, or fit "
            "fit_delay_source(DaskSource(...)), which reads the partitions here one at a time."
        )
    reference_array = as_vectors(reference, "reference")
    sensor_array = as_vectors(sensor, "sensor")
    require_same_rows(reference_array, sensor_array, ("reference", "sensor"))
    return fit_delay_source(
        ArraySource({"reference": reference_array, "sensor": sensor_array}),
        rate_hz=rate_hz,
        model=model,
        max_delay_samples=max_delay_samples,
        unit=unit,
        reference_name=reference_name,
        sensor_name=sensor_name,
        chunk_rows=chunk_rows,
    )


def fit_delay_source(
    source: ChunkSource,
    *,
    rate_hz: float = 1.0,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    max_delay_samples: float = 5.0,
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
) -> DelayFit:
    """:func:`fit_delay` of the rows of any source of chunks, by passes over windows of rows.

    Parameters
    ----------
    source : ChunkSource
        Chunks holding ``"reference"`` and ``"sensor"`` readings ``(m, 3)``, finite, every row
        of the recording in order (a row left out would break the constant rate).
    rate_hz, model, max_delay_samples, unit, reference_name, sensor_name, chunk_rows
        As for :func:`fit_delay`.

    Returns
    -------
    DelayFit
    """
    as_choice(model, "model", ALIGNMENT_MODELS)
    rate = as_positive(rate_hz, "rate_hz", "a sampling rate > 0 in Hz")
    limit = as_positive(max_delay_samples, "max_delay_samples", "a number of samples > 0")
    block = min(as_count(chunk_rows, "chunk_rows"), DELAY_BLOCK_ROWS)
    unit = as_unit(unit)
    reference_name = as_name(reference_name, "reference_name")
    sensor_name = as_name(sensor_name, "sensor_name")
    first_pass = reduce(
        _noise_and_stream, windows(source, block, before=_NOISE_DIFFERENCE_ORDER, after=2)
    )
    count = 0 if first_pass is None else first_pass.parts[0].rows
    margin = int(np.ceil(limit)) + 1
    if first_pass is None or count - 2 * margin < _MINIMUM_DELAY_ROWS:
        raise ValueError(
            f"fit_delay needs at least {_MINIMUM_DELAY_ROWS} rows besides the {margin} left out "
            f"at each end for {option('max_delay_samples', f'{limit:g}')}, i.e. "
            f"{_MINIMUM_DELAY_ROWS + 2 * margin} samples; got {count}."
        )
    noise_sums: DifferenceSums = first_pass.parts[0]
    stream: StreamSums = first_pass.parts[1]
    sensor_noise = noise_sums.outer / (
        noise_sums.differences * math.comb(2 * _NOISE_DIFFERENCE_ORDER, _NOISE_DIFFERENCE_ORDER)
    )
    repeated = stream.repeated / stream.rows
    interpolated = stream.interpolated / stream.rows
    new_fraction = 1.0 - repeated - interpolated
    upsampled = new_fraction < _UPSAMPLED_NEW_FRACTION
    recording = _Recording(source, block, count, margin)

    def quiet_fit(delay: float) -> Alignment:
        # Warnings of the intermediate fits would repeat the final fit's; it emits them.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CalibrationWarning)
            return fit_alignment_source(
                recording.at_delay(delay), model=model, method="lstsq", chunk_rows=block
            )

    # 1. The whole-sample lag with the smallest residual (no interpolation needed there).
    whole = int(np.floor(limit))
    lags = np.arange(-whole, whole + 1)
    residuals = recording.lag_residuals(lags, model)
    start = float(lags[int(np.argmin(residuals))])
    # Refuse a recording whose delay is not determined before searching for it (raises).
    at_start = quiet_fit(start)
    _delay_system(model, at_start, recording.sums(at_start, start), start, sensor_noise)

    # 2. The profile on a fine grid around it, for all rows and for each segment (one pass).
    kept = count - 2 * margin
    segments = min(_SEGMENTS_MAX, kept // _SEGMENT_ROWS_MIN)
    if segments < _SEGMENTS_MIN:
        segments = 1
    edges = margin + (kept * np.arange(segments + 1)) // segments
    steps = np.arange(-_FINE_HALF_STEPS, _FINE_HALF_STEPS + 1) / _FINE_STEPS_PER_SAMPLE
    grid = start + steps
    grid = grid[np.abs(grid) <= limit + 1e-12]
    profile_sums = recording.profile(grid, edges)
    # For white noise on the sensor's samples, the resampled noise's variance v(φ) is known and
    # taken off (module notes); in an upsampled stream it is not white, and the profile is
    # averaged over one sampling interval instead, which removes any part periodic in τ.
    noise_trace = None if upsampled else sensor_noise
    box = _FINE_STEPS_PER_SAMPLE if upsampled else 1
    everything = np.ones(segments, dtype=bool)
    profile = _profile(model, profile_sums, everything, grid, noise_trace)
    delay, index, interior = _vertex(grid, profile, box)
    at_limit = abs(delay) >= limit - 1e-12 or (
        not interior and abs(grid[0 if index == 0 else -1]) >= limit - 1e-12
    )
    if at_limit:
        delay = float(np.clip(np.sign(delay) * limit if not interior else delay, -limit, limit))

    # 3. Refinement. The profile's exact derivative and curvature come from the residuals
    # (module notes): Newton steps, kept inside the grid's bracket by bisection, converge
    # whatever the size of the residual.
    converged = interior and not at_limit
    iterations = 0
    if not upsampled and interior and not at_limit:
        low = float(grid[max(index - 1, 0)])
        high = float(grid[min(index + 1, len(grid) - 1)])
        converged = False
        while iterations < _MAXIMUM_ITERATIONS:
            iterations += 1
            alignment = quiet_fit(delay)
            system = _delay_system(
                model, alignment, recording.sums(alignment, delay), delay, sensor_noise
            )
            if system.profile_gradient > 0.0:
                low = delay  # the profile falls towards larger delays
            else:
                high = delay
            proposal = delay + system.step
            if not low < proposal < high:
                proposal = 0.5 * (low + high)
            moved = proposal - delay
            delay = proposal
            tolerance = max(
                _STEP_TOLERANCE_STDERR * np.sqrt(max(system.covariance[-1, -1], 0.0)),
                _STEP_TOLERANCE_SAMPLES,
            )
            if abs(moved) <= tolerance or high - low <= tolerance:
                converged = True
                break

    alignment = fit_alignment_source(
        recording.at_delay(delay),
        model=model,
        method="lstsq",  # the profile is least squares' (module notes)
        unit=unit,
        reference_name=reference_name,
        sensor_name=sensor_name,
        chunk_rows=block,
    )
    system = _delay_system(model, alignment, recording.sums(alignment, delay), delay, sensor_noise)
    covariance = system.covariance
    sandwich = float(np.sqrt(max(covariance[-1, -1], 0.0)))

    # 4. The delay's error: the jackknife over segments where the segments disagree by more
    # than the sandwich allows (or the stream's noise model does not hold), else the sandwich.
    jackknife = math.nan
    kind = "sandwich"
    if segments > 1:
        left_out = np.array(
            [
                _vertex(
                    grid,
                    _profile(model, profile_sums, np.arange(segments) != k, grid, noise_trace),
                    box,
                )[0]
                for k in range(segments)
            ]
        )
        jackknife = float(
            np.sqrt((segments - 1) / segments * np.sum((left_out - left_out.mean()) ** 2))
        )
        if upsampled or jackknife**2 > _jackknife_threshold(segments) * sandwich**2:
            kind = f"jackknife over {segments} segments"
            if sandwich > 0.0:
                covariance = _rescale_last(covariance, jackknife / sandwich)
            else:
                covariance = covariance.copy()
                covariance[-1, -1] = jackknife**2
    stderr = float(np.sqrt(max(covariance[-1, -1], 0.0)))

    notes = []
    if upsampled:
        error = (
            f"its standard error is the spread between {segments} segments (jackknife)"
            if segments > 1
            else "too few rows for a jackknife over segments: its standard error assumes white "
            "noise and is likely understated"
        )
        notes.append(
            f"The sensor's stream is upsampled: {repeated:.0%} of its rows repeat the row before "
            f"and {interpolated:.0%} are midpoints of their neighbours, a native rate of about "
            f"{rate * new_fraction:.4g} Hz in the {rate:.4g} Hz stream. Its noise is not white at "
            f"the stream's rate, so the delay is the minimum of the fit's residual averaged over "
            f"a sampling interval and {error}; a delay finer than the native interval (about "
            f"{1.0 / max(new_fraction, 1e-9):.2g} samples) rests on the interpolation: record "
            "the sensor at its native rate to resolve it."
        )
    elif system.noise_share > _NOISE_SHARE_WARNING:
        notes.append(
            f"The sensor noise makes up {system.noise_share:.0%} of the energy of its readings' "
            "change from sample to sample: the delay's standard error is understated (by about "
            "10% at 25%, a third at 55%); turn the array faster."
        )
    if at_limit:
        converged = False
        notes.append(
            f"The delay reached the end of the search range, "
            f"{option('max_delay_samples', f'{limit:g}')}: the best fit may lie beyond it; "
            f"raise {option('max_delay_samples')}."
        )
    elif not interior:
        notes.append(
            "The fit's residual has its least value at the edge of the fine grid searched around "
            f"the best whole-sample lag ({start:+g} samples): the residual has more than one "
            "minimum in the delay; check the recording, or give a smaller "
            f"{option('max_delay_samples')}."
        )
    elif not converged:
        notes.append(
            f"The delay did not converge in {_MAXIMUM_ITERATIONS} Newton steps; the estimate may "
            "be off by more than its standard error."
        )
    for note in notes:
        warnings.warn(note, CalibrationWarning, stacklevel=2)
    return DelayFit(
        delay_samples=delay,
        delay_seconds=delay / rate,
        stderr_samples=stderr,
        alignment=alignment,
        iterations=iterations,
        converged=converged,
        rate_hz=rate,
        covariance=covariance,
        noise_share=system.noise_share,
        warnings=tuple(notes),
        stderr_kind=kind,
        sandwich_stderr_samples=sandwich,
        jackknife_stderr_samples=jackknife,
        segments=segments if segments > 1 else 0,
        repeated_fraction=repeated,
        interpolated_fraction=interpolated,
        native_rate_hz=rate * new_fraction,
    )


def _noise_and_stream(window: Window) -> Joint:
    """The sensor's difference sums and its stream counts over one window's own rows."""
    values = window["sensor"]
    lead = window.core.start
    own = window.stop - window.start
    differences = DifferenceSums.from_rows(values[: window.core.stop], own, _NOISE_DIFFERENCE_ORDER)
    first = min(lead, 1)
    stream = StreamSums.from_rows(values[lead - first :], first, own)
    return Joint((differences, stream))


@functools.cache
def _jackknife_threshold(segments: int) -> float:
    """Upper ``1 - _JACKKNIFE_FALSE_SWITCH`` quantile of ``χ²(K - 1) / (K - 1)``."""
    from scipy.stats import chi2

    return float(chi2.isf(_JACKKNIFE_FALSE_SWITCH, segments - 1) / (segments - 1))


def _rescale_last(covariance: NDArray[np.float64], factor: float) -> NDArray[np.float64]:
    """``covariance`` with the last parameter's standard error multiplied by ``factor``."""
    scale = np.ones(covariance.shape[0])
    scale[-1] = factor
    return np.asarray(covariance * scale[:, None] * scale[None, :], dtype=np.float64)


def _profile(
    model: str,
    sums: ProfileSums,
    chosen: NDArray[np.bool_],
    grid: NDArray[np.float64],
    sensor_noise: NDArray[np.float64] | None,
) -> NDArray[np.float64]:
    """The residual sum of the best alignment at each delay of ``grid``, over chosen segments.

    ``S(τ) - n v(φ) tr(H Σ_s Hᵀ)`` where ``sensor_noise`` (``Σ_s``) is given, else ``S(τ)``.
    """
    gram = sums.gram[:, chosen].sum(axis=1)
    cross = sums.cross[:, chosen].sum(axis=1)
    reference_square = float(sums.reference_square[chosen].sum())
    rows = int(sums.count[chosen].sum())
    if model == "rotation":
        b = cross[:, :, :3]
        u, singular, vt = np.linalg.svd(b)
        sign = np.sign(np.linalg.det(u) * np.linalg.det(vt))
        sign[sign == 0] = 1.0
        explained = singular[:, 0] + singular[:, 1] + sign * singular[:, 2]
        residual = reference_square + np.trace(gram[:, :3, :3], axis1=1, axis2=2) - 2 * explained
        matrix = u * np.stack([np.ones_like(sign), np.ones_like(sign), sign], axis=1)[:, None, :]
        matrix = matrix @ vt
    else:
        k = 3 if model == "linear" else 4
        g, b = gram[:, :k, :k], cross[:, :, :k]
        scale = 1.0 / np.sqrt(np.einsum("gii->gi", g))
        scaled = g * scale[:, :, None] * scale[:, None, :]
        coefficients = np.linalg.solve(scaled, (b * scale[:, None, :]).transpose(0, 2, 1))
        coefficients = coefficients.transpose(0, 2, 1) * scale[:, None, :]  # C = B G⁻¹
        residual = reference_square - np.einsum("gij,gij->g", coefficients, b)
        matrix = coefficients[:, :, :3]
    if sensor_noise is None:
        return np.asarray(residual, dtype=np.float64)
    mapped = np.einsum("gij,jk,gik->g", matrix, sensor_noise, matrix)
    variance = np.array([_resampled_noise_variance(float(np.mod(-t, 1.0))) for t in grid])
    return np.asarray(residual - rows * variance * mapped, dtype=np.float64)


def _vertex(
    grid: NDArray[np.float64], profile: NDArray[np.float64], box: int
) -> tuple[float, int, bool]:
    """The least point of a profile on a uniform grid: the vertex of a parabola through it.

    With ``box > 1`` the profile is first averaged over ``box`` consecutive points (one sampling
    interval). Returns the point, the index of the least grid value, and whether that index is
    inside the grid (not at an end).
    """
    centres = grid
    values = profile
    if box > 1 and len(profile) >= box + 4:
        values = np.convolve(profile, np.ones(box) / box, mode="valid")
        centres = grid[: len(values)] + 0.5 * (grid[box - 1] - grid[0])
    index = int(np.argmin(values))
    last = len(values) - 1
    if index == 0 or index == last:
        return (
            float(centres[index]),
            index if box == 1 else (0 if index == 0 else len(grid) - 1),
            False,
        )
    half = 2 if 2 <= index <= last - 2 else 1
    around = slice(index - half, index + half + 1)
    spacing = centres[1] - centres[0]
    offsets = (centres[around] - centres[index]) / spacing
    curvature, slope, _ = np.polyfit(offsets, values[around], 2)
    vertex = float(centres[index])
    if curvature > 0.0:
        vertex += float(np.clip(-slope / (2.0 * curvature), -1.0, 1.0)) * spacing
    if box > 1:
        index = int(np.argmin(np.abs(grid - vertex)))
    return vertex, index, True


class _Recording:
    """The rows of a delay fit, read in windows of rows with their neighbours.

    The reference's rows ``[margin, count - margin)`` are fitted, the sensor's around them
    interpolated.
    """

    def __init__(self, source: ChunkSource, block: int, count: int, margin: int) -> None:
        self.source = source
        self.block = block
        self.count = count
        self.margin = margin

    def _windows(self, after: int = 0) -> Iterator[tuple[Window, int, int]]:
        """Windows with their kept rows ``[low, high)`` (indices among all rows)."""
        context = self.margin + SPLINE_HALO
        for window in windows(self.source, self.block, before=context, after=context + after):
            low = max(window.start, self.margin)
            high = min(window.stop, self.count - self.margin)
            if high > low:
                yield window, low, high

    def _curve(self, window: Window) -> CubicSpline:
        """The spline through the window's sensor rows, over their row indices."""
        first = window.start - window.core.start
        samples = np.arange(first, first + len(window["sensor"]), dtype=np.float64)
        return spline(samples, window["sensor"])

    def _target(self, window: Window, low: int, high: int) -> NDArray[np.float64]:
        first = window.start - window.core.start
        return window["reference"][low - first : high - first]

    def at_delay(self, delay: float) -> _Chunks:
        """The reference's kept rows and the sensor interpolated at ``delay``, as a source."""

        def chunks(chunk_rows: int) -> Iterator[Chunk]:
            start = 0
            for window, low, high in self._windows():
                shifted = self._curve(window)(np.arange(low, high, dtype=np.float64) - delay)
                yield Chunk(
                    {"reference": self._target(window, low, high), "sensor": shifted}, None, start
                )
                start += high - low

        return _Chunks(("reference", "sensor"), chunks)

    def lag_residuals(self, lags: NDArray[np.int64], model: str) -> list[float]:
        """The sum of squared residuals of the alignment at each whole-sample lag: one pass."""
        intercept = model == "affine"

        def of_window(item: tuple[Window, int, int]) -> Joint:
            window, low, high = item
            first = window.start - window.core.start
            target = self._target(window, low, high)
            parts = []
            for lag in lags:
                shifted = window["sensor"][low - lag - first : high - lag - first]
                parts.append(
                    AlignmentMoments.from_chunk(
                        target, shifted, intercept=intercept, quadratic=False
                    )
                )
            return Joint(tuple(parts))

        joint = reduce(of_window, self._windows())
        if joint is None:
            raise ValueError("No rows to fit the delay on.")
        residuals = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CalibrationWarning)
            for moments in joint.parts:
                fit = solve_alignment(moments, model=model, method="lstsq")
                residuals.append(float(np.sum(fit.residual_rms**2)))
        return residuals

    def profile(self, grid: NDArray[np.float64], edges: NDArray[np.int64]) -> ProfileSums:
        """The moments of the alignment at every delay of ``grid``, per segment: one pass.

        Segment ``k`` holds the kept rows ``[edges[k], edges[k + 1])``.
        """
        segments = len(edges) - 1

        def of_window(item: tuple[Window, int, int]) -> ProfileSums:
            window, low, high = item
            curve = self._curve(window)
            rows = np.arange(low, high, dtype=np.float64)
            first = int(np.searchsorted(edges, low, side="right")) - 1
            last = int(np.searchsorted(edges, high - 1, side="right")) - 1
            pieces = [
                (k, max(int(edges[k]), low) - low, min(int(edges[k + 1]), high) - low)
                for k in range(max(first, 0), min(last, segments - 1) + 1)
            ]
            return ProfileSums.from_rows(
                self._target(window, low, high),
                (curve(rows - delay) for delay in grid),
                pieces,
                grid=len(grid),
                segments=segments,
            )

        sums = reduce(of_window, self._windows())
        if sums is None:
            raise ValueError("No rows to fit the delay on.")
        return sums

    def sums(self, alignment: Alignment, delay: float) -> DelaySums:
        """The sums of one Gauss-Newton step at ``delay`` and ``alignment``: one pass."""

        def of_window(item: tuple[Window, int, int]) -> DelaySums:
            window, low, high = item
            end = min(high + _LONG_RUN_LAGS, self.count - self.margin)
            points = np.arange(low, end, dtype=np.float64) - delay
            curve = self._curve(window)
            shifted, slope = curve(points), curve(points, 1)
            curvature = curve(points[: high - low], 2)
            target = self._target(window, low, end)
            residual = target - shifted @ alignment.matrix.T - alignment.offset
            return DelaySums.from_rows(
                shifted, slope, residual, curvature, own_rows=high - low, lags=_LONG_RUN_LAGS
            )

        sums = reduce(of_window, self._windows(after=_LONG_RUN_LAGS))
        if sums is None:
            raise ValueError("No rows to fit the delay on.")
        return sums


class _Chunks:
    """A source made of a function that yields chunks (one pass per call)."""

    def __init__(self, names: tuple[str, ...], chunks: Callable[[int], Iterator[Chunk]]) -> None:
        self.names = names
        self._chunks = chunks

    def chunks(self, chunk_rows: int) -> Iterator[Chunk]:
        return self._chunks(chunk_rows)


@functools.cache
def _cardinal_spline() -> CubicSpline:
    """The spline through unit impulses on a uniform grid of ``2 K + 1`` samples.

    Its value at ``K + φ`` is the vector of the weights ``w_j(φ)`` that the spline gives the
    samples around a point ``φ`` of a sample after one of them (away from the ends).
    """
    size = 2 * _CARDINAL_HALF_WIDTH + 1
    return CubicSpline(np.arange(size, dtype=np.float64), np.eye(size), axis=0)


def _resampled_noise_variance(fraction: float) -> float:
    """``v(φ) = Σ w_j(φ)²``: the variance of unit white noise resampled at ``φ`` of a sample."""
    weights = _cardinal_spline()(_CARDINAL_HALF_WIDTH + fraction)
    return float(np.dot(weights, weights))


def resampled_noise_gains(fraction: float) -> tuple[float, float, float]:
    """``v'(φ)``, ``Σ w_j'(φ)²`` and ``v''(φ)`` of white noise resampled at ``φ`` of a sample.

    ``v(φ) = Σ w_j(φ)²`` is the variance of the resampled noise for unit noise on the samples,
    ``Σ w_j'(φ)²`` that of its time derivative (samples⁻²), and
    ``v''(φ) = 2 Σ (w_j'² + w_j w_j'')``.
    """
    spline = _cardinal_spline()
    where = _CARDINAL_HALF_WIDTH + fraction
    weights, slopes, curvatures = spline(where), spline(where, 1), spline(where, 2)
    slope_gain = float(np.dot(slopes, slopes))
    return (
        float(2.0 * np.dot(weights, slopes)),
        slope_gain,
        float(2.0 * (slope_gain + np.dot(weights, curvatures))),
    )


def _long_run_covariance(sums: DelaySums, dof: int) -> NDArray[np.float64]:
    """``Σ_{|L| ≤ K} Γ_L`` of the residuals, ``(3, 3)``: their spectral level near zero."""
    omega = sums.lagged[0].copy()
    for lag in range(1, _LONG_RUN_LAGS + 1):
        omega += sums.lagged[lag] + sums.lagged[lag].T
    return np.asarray(omega / max(dof, 1), dtype=np.float64)


@dataclass(frozen=True)
class _DelaySystem:
    """The linearised delay fit at one delay and alignment (:func:`_delay_system`).

    Attributes
    ----------
    step : float
        Newton step of the delay, samples.
    profile_gradient : float
        ``-½ dP/dτ`` of the profile ``P(τ) = min_p S(τ, p) - n v(φ) T_s``: positive where the
        profile falls towards larger delays.
    covariance : numpy.ndarray
        Sandwich covariance of the alignment's parameters (``alignment.parameter_names``) and
        the delay.
    noise_share : float
        The sensor noise's expected part of ``Σ |g|²``.
    """

    step: float
    profile_gradient: float
    covariance: NDArray[np.float64]
    noise_share: float


def _delay_system(
    model: str,
    alignment: Alignment,
    sums: DelaySums,
    delay: float,
    sensor_noise: NDArray[np.float64],
) -> _DelaySystem:
    """The Newton step of the delay, the joint covariance of ``(p, τ)``, the noise share.

    The step minimises ``S(τ) - n v(φ) tr(H Σ_s Hᵀ)`` (module notes), ``φ`` the fraction of a
    sample at which the sensor is resampled, with the exact curvature in the delay (the
    Gauss-Newton one for the alignment's parameters). The covariance is in the order of
    ``alignment.parameter_names`` then the delay.
    """
    h = alignment.matrix
    omega = _long_run_covariance(sums, alignment.degrees_of_freedom)
    a_pp: NDArray[Any]
    a_pt: NDArray[Any]
    b_p: NDArray[Any]
    m_pp: NDArray[Any]
    m_pt: NDArray[Any]
    if model == "rotation":
        scatter = h @ sums.regressor[:3, :3] @ h.T  # Σ u uᵀ, u = H Y
        cross = h @ sums.slope_regressor[:, :3] @ h.T  # Σ g uᵀ, g = H Y'
        residual_turned = sums.residual_regressor[:, :3] @ h.T  # Σ e uᵀ
        # J_p = -[u]×, J_τ = -g.
        a_pp = turn_information(scatter)
        a_pt = np.einsum("kai,ak->i", GENERATORS, cross)
        b_p = -np.einsum("kai,ak->i", GENERATORS, residual_turned)
        m_pp = turn_information(scatter, omega)
        m_pt = np.einsum("kai,ab,bk->i", GENERATORS, omega, cross)
    else:
        k = 3 if model == "linear" else 4
        gram = sums.regressor[:k, :k]
        cross = h @ sums.slope_regressor[:, :k]  # Σ g xᵀ, (3, k)
        # J_p = I₃ ⊗ xᵀ for the coefficients row by row, J_τ = -g.
        a_pp = np.kron(np.eye(3), gram)
        a_pt = -cross.ravel()
        b_p = sums.residual_regressor[:, :k].ravel()
        m_pp = np.kron(omega, gram)
        m_pt = -(omega @ cross).ravel()
    # The spline's derivative carries the sensor noise too: Σ g gᵀ less its expected share
    # n Σ w'(φ)² H Σ_s Hᵀ is the signal's alone, for the curvature and the score's variance.
    # And the noise's pull on the delay, ½ n v'(φ) tr(H Σ_s Hᵀ), is taken off the gradient
    # (x = i - τ, so that φ = frac(-τ) and dv/dτ = -v'(φ)).
    gain_slope, slope_gain, variance_curvature = resampled_noise_gains(float(np.mod(-delay, 1.0)))
    mapped_noise = sums.count * h @ sensor_noise @ h.T
    total = h @ sums.slope @ h.T  # Σ g gᵀ
    slopes = total - slope_gain * mapped_noise
    noise_share = float(slope_gain * np.trace(mapped_noise) / np.trace(total))
    pull = 0.5 * gain_slope * np.trace(mapped_noise)
    size = a_pp.shape[0] + 1
    information = np.empty((size, size))
    information[:-1, :-1], information[:-1, -1], information[-1, :-1] = a_pp, a_pt, a_pt
    information[-1, -1] = np.trace(slopes)  # Gauss-Newton's, the signal's share
    meat = np.empty((size, size))
    meat[:-1, :-1], meat[:-1, -1], meat[-1, :-1] = m_pp, m_pt, m_pt
    meat[-1, -1] = np.trace(omega @ slopes)
    # Σ g·e = Σ eᵀ H Y' = tr(H Σ Y' eᵀ).
    gradient = np.append(b_p, -np.trace(h @ sums.slope_residual) - pull)

    # Whether the delay is determined at all is judged on the Gauss-Newton information (the
    # signal's share of Σ |g|², which does not depend on the residual).
    separation = 0.0
    inverse = np.zeros((size, size))
    if information[-1, -1] > 0.0:
        inverse = _scaled_inverse(information)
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
    # The step and the sandwich's bread use the exact curvature of S(τ) - n v(φ) T_s in τ:
    # ½ d²/dτ² = Σ |g|² - Σ eᵀ H Y'' - ½ n v''(φ) T_s (the noise's expected parts cancel).
    # Gauss-Newton keeps only the first term, right for small residuals; a large residual
    # correlated with Y'' (an upsampled stream, a field that is not uniform) makes the second
    # comparable, and Gauss-Newton steps then crawl (a few percent of the way each).
    exact = information.copy()
    exact[-1, -1] = (
        np.trace(total)
        - np.trace(h @ sums.curvature_residual)
        - 0.5 * variance_curvature * np.trace(mapped_noise)
    )
    exact_inverse = _scaled_inverse(exact) if exact[-1, -1] > 0.0 else inverse
    if not exact_inverse[-1, -1] > 0.0:
        exact_inverse = inverse  # the profile is not convex here: Gauss-Newton's curvature
    step = float((exact_inverse @ gradient)[-1])
    covariance = symmetric(exact_inverse @ meat @ exact_inverse)
    # With the alignment at its best for this delay (its gradient zero), the step is the
    # profile's gradient over the profile's curvature 1 / inverse[-1, -1].
    profile_gradient = step / exact_inverse[-1, -1]
    return _DelaySystem(
        step,
        float(profile_gradient),
        _in_parameter_order(model, alignment, covariance),
        noise_share,
    )


def _scaled_inverse(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of a symmetric matrix, computed with its diagonal scaled to one."""
    scale = unit_diagonal_scale(matrix)
    inverse = np.linalg.inv(matrix * scale[:, None] * scale[None, :])
    return np.asarray(inverse * scale[:, None] * scale[None, :], dtype=np.float64)


def _in_parameter_order(
    model: str, alignment: Alignment, covariance: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Covariance of the Gauss-Newton unknowns carried to ``alignment.parameter_names``."""
    size = covariance.shape[0]
    if model == "rotation":
        # Small turns δθ of R = exp([δθ]×) R̂ → Euler angles, as for fit_alignment; undefined
        # at gimbal lock, where the delay's variance still is.
        result = covariance.copy()
        to_angles = turn_to_euler(alignment.euler)
        if to_angles is None:
            result[:3, :] = np.nan
            result[:, :3] = np.nan
            result[-1, -1] = covariance[-1, -1]
            return result
        result[:3, :3] = to_angles @ covariance[:3, :3] @ to_angles.T
        result[:3, -1] = result[-1, :3] = to_angles @ covariance[:3, -1]
        return result
    # Coefficients row by row [h_k1, h_k2, h_k3, (o_k)] → the parameter order, then the delay.
    order = [*by_row_order(model), size - 1]
    return covariance[np.ix_(order, order)]
