r"""The accelerometer at rest: the angle between gravity and the field as a check of an alignment.

Held still, an accelerometer reads the specific force :math:`a = -g`, a vector of magnitude
:math:`g_0` pointing up, and a magnetometer aligned to it reads the Earth's field :math:`m` in
the same frame. The field's dip below the horizon,

.. math::

    \delta = \operatorname{atan2}\!\big(-m \cdot \hat u,\ \lVert m - (m \cdot \hat u)\,\hat u
    \rVert\big), \qquad \hat u = a / \lVert a \rVert,

does not depend on the orientation: in a uniform field it is the same in every rest. Its spread
over rests in several orientations is therefore a check, needing neither attitude nor field,
of the magnetometer's alignment to the accelerometer (a misalignment by a small turn
:math:`\theta` moves the dip by up to :math:`|\theta|`, by an amount that changes with the
orientation), of its calibration (an offset or scale error does likewise), and of
disturbances (a magnet near one rest moves that rest's dip alone).

Rests. With :math:`w` the rows of ``rest_seconds``, a window of :math:`w` consecutive rows is
still where its accelerometer's standard deviation (the root of the three axes' variances) is
under ``still_tolerance`` times gravity, its mean magnitude within ``gravity_tolerance`` of
gravity, and, with a gyroscope, its mean rate under ``rate_tolerance``. Gravity :math:`g_0` is
the median magnitude over the windows that pass the first test. A rest is a run of rows covered
by overlapping still windows, at least :math:`w` rows, less :math:`\lfloor w / 8 \rfloor` rows
at either end: where the motion stops and starts a row may pass as still by chance, and one
such row moves a rest's mean by far more than its noise.

Errors. Within a rest the readings are noisy and, on real sensors, correlated over a few
samples (an upsampled stream, a tremor). Each rest is cut into batches of
:math:`L = \max(1, \lfloor w / 4 \rfloor)` rows and the dip computed from each batch's means;
the long-run variance of one row's dip,

.. math::

    \Omega = \frac{\sum_i \sum_b L\, (\delta_{ib} - \bar\delta_i)^2}{\sum_i (B_i - 1)},

pooled over the rests (batch means, [1]_), gives each rest's standard error
:math:`\sigma_i = \sqrt{\Omega / n_i}` for its :math:`n_i` rows. Because the dip is the same
for any common rotation of both sensors, a tremor that turns them together adds nothing to it.
This holds for noise correlated over less than a batch, and for noise of the same level in
every rest.

Verdict. With the weighted mean :math:`\bar\delta`, the statistic
:math:`\chi^2 = \sum_i (\delta_i - \bar\delta)^2 / \sigma_i^2` has :math:`k - 1` degrees of
freedom for :math:`k` rests whose dips differ by noise alone. Where its upper-tail probability
is under ``significance``, the spread is not noise: if leaving out the one rest farthest from
the others makes the rest consistent, that rest points to a disturbance; otherwise the spread
is spread over the orientations, as a misalignment (or a calibration error of either sensor,
or a field that changes from place to place) makes it.

References
----------
.. [1] G. S. Fishman, "Grouping observations in digital simulation", Management Science 24(5),
   1978 (the method of batch means).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from magalign._validation import as_positive, as_vectors, require_same_rows
from magalign.calibration.alignment import Alignment
from magalign.calibration.body import BodyAlignment
from magalign.errors import DegenerateDataError, option

__all__ = ["MINIMUM_RESTS", "DipCheck", "check_dip", "dip_angles"]

MINIMUM_RESTS = 3
"""Fewest rests a check of the dip needs: two give one difference and no spread to judge."""

# Below this angle between the rests' up and field directions, a misalignment by a small turn
# moves every rest's dip by nearly the same amount (by less than the turn times the angle in
# radians, a sixth of it at 10°), and a consistent dip says little of the alignment.
_ORIENTATION_SPAN_MIN_DEG = 10.0

# The part of a window left out at either end of a rest (module notes).
_EDGE_FRACTION = 8

# Batches per shortest rest for the long-run variance: four leave three degrees of freedom in a
# rest of rest_seconds, while a batch still spans a quarter of it (0.125 s by default, beyond
# the few samples over which a sensor's own noise is correlated).
_BATCHES_PER_REST = 4


@dataclass(frozen=True, eq=False)
class DipCheck:
    """The field's dip below the horizon in each rest of an accelerometer, and its spread.

    Attributes
    ----------
    starts, stops : numpy.ndarray
        The rests' first and one-past-last rows, ``(k,)``, int.
    dip_degrees : numpy.ndarray
        The dip in each rest, ``(k,)``, degrees (positive: the field points below the horizon),
        from the magnetometer after the alignment where one was given.
    stderr_degrees : numpy.ndarray
        Standard error of each rest's dip from the noise within the rests, ``(k,)``, degrees.
    up : numpy.ndarray
        The direction of the accelerometer's reading (up) in each rest, unit vectors, ``(k, 3)``,
        in the accelerometer's frame.
    field_direction : numpy.ndarray
        The direction of the (aligned) field in each rest, unit vectors, ``(k, 3)``, in the
        accelerometer's frame.
    gravity : float
        The accelerometer's magnitude at rest, in its unit (the median over still windows).
    rate_hz : float
        Sampling rate of the rows, Hz.
    raw_dip_degrees : numpy.ndarray or None
        The dip in each rest from the magnetometer as read, without the alignment, ``(k,)``;
        None where no alignment was given.
    raw_stderr_degrees : numpy.ndarray or None
        Its standard errors, ``(k,)``; None where no alignment was given.
    significance : float
        The upper-tail probability of :attr:`chi_square` below which the spread is not put
        down to noise.
    """

    starts: NDArray[np.int64]
    stops: NDArray[np.int64]
    dip_degrees: NDArray[np.float64]
    stderr_degrees: NDArray[np.float64]
    up: NDArray[np.float64]
    field_direction: NDArray[np.float64]
    gravity: float
    rate_hz: float
    raw_dip_degrees: NDArray[np.float64] | None = None
    raw_stderr_degrees: NDArray[np.float64] | None = None
    significance: float = 0.01

    def __repr__(self) -> str:
        return (
            f"<DipCheck: {self.rests} rests, dip {self.mean_degrees:.3f}° ± "
            f"{self.spread_degrees:.3f}° spread, p = {self.p_value:.2g}>"
        )

    @property
    def rests(self) -> int:
        """Number of rests found."""
        return int(self.starts.size)

    @property
    def mean_degrees(self) -> float:
        """Mean dip over the rests, degrees."""
        return float(np.mean(self.dip_degrees))

    @property
    def spread_degrees(self) -> float:
        """Standard deviation of the dip over the rests (``ddof=1``), degrees."""
        return float(np.std(self.dip_degrees, ddof=1))

    @property
    def raw_spread_degrees(self) -> float | None:
        """:attr:`spread_degrees` without the alignment; None where none was given."""
        if self.raw_dip_degrees is None:
            return None
        return float(np.std(self.raw_dip_degrees, ddof=1))

    @property
    def chi_square(self) -> float:
        r""":math:`\sum_i (\delta_i - \bar\delta)^2 / \sigma_i^2` about the weighted mean."""
        return _chi_square(self.dip_degrees, self.stderr_degrees)

    @property
    def raw_chi_square(self) -> float | None:
        """:attr:`chi_square` without the alignment; None where none was given."""
        if self.raw_dip_degrees is None or self.raw_stderr_degrees is None:
            return None
        return _chi_square(self.raw_dip_degrees, self.raw_stderr_degrees)

    @property
    def degrees_of_freedom(self) -> int:
        """``rests - 1``: those of :attr:`chi_square` where the dips differ by noise alone."""
        return self.rests - 1

    @property
    def p_value(self) -> float:
        r"""Upper-tail probability of :attr:`chi_square` under :math:`\chi^2(k - 1)`."""
        return float(chi2.sf(self.chi_square, self.degrees_of_freedom))

    @property
    def z_scores(self) -> NDArray[np.float64]:
        """Each rest's dip against the weighted mean of the others, in its errors, ``(k,)``."""
        z = np.empty(self.rests)
        for index in range(self.rests):
            others = np.arange(self.rests) != index
            weights = 1.0 / np.square(self.stderr_degrees[others])
            mean = float(np.sum(weights * self.dip_degrees[others]) / np.sum(weights))
            spread = math.hypot(self.stderr_degrees[index], math.sqrt(1.0 / np.sum(weights)))
            z[index] = (self.dip_degrees[index] - mean) / spread
        return z

    @property
    def up_span_degrees(self) -> float:
        """The largest angle between two rests' up directions, degrees."""
        return _span(self.up)

    @property
    def field_span_degrees(self) -> float:
        """The largest angle between two rests' field directions, degrees.

        A check of the alignment needs rests whose field or up directions are far apart: a
        misalignment by a small turn moves the dip by the same amount in rests where both
        are close (a heading changed on a level table turns the field about up, and shows a
        tilt of the magnetometer, not a turn about the vertical).
        """
        return _span(self.field_direction)

    @property
    def explained_by_noise(self) -> bool:
        """Whether :attr:`p_value` is at least :attr:`significance`."""
        return self.p_value >= self.significance

    @property
    def disturbed_rest(self) -> int | None:
        """The rest whose dip alone makes the spread more than noise, or None.

        The rest farthest from the others (largest ``|z|``), where the others' spread is
        noise at :attr:`significance` without it. With three rests this only says that two
        agree and the third does not.
        """
        if self.explained_by_noise:
            return None
        worst = int(np.argmax(np.abs(self.z_scores)))
        keep = np.arange(self.rests) != worst
        rest = _chi_square(self.dip_degrees[keep], self.stderr_degrees[keep])
        if chi2.sf(rest, self.rests - 2) >= self.significance:
            return worst
        return None

    def summary(self) -> str:
        """One line: the dip's mean and spread, against the noise, and what the spread says."""
        line = (
            f"dip of the field at {self.rests} rests: {self.mean_degrees:.3f}° mean, "
            f"{self.spread_degrees:.3f}° spread (noise alone: about "
            f"{float(np.sqrt(np.mean(np.square(self.stderr_degrees)))):.2g}° a rest; "
            f"χ² {self.chi_square:.3g} on {self.degrees_of_freedom} degrees of freedom, "
            f"p = {self.p_value:.2g}); up directions up to {self.up_span_degrees:.0f}° apart, "
            f"field directions {self.field_span_degrees:.0f}°"
        )
        raw = self.raw_spread_degrees
        if raw is not None:
            line += f"; without the alignment {raw:.3f}° spread"
        if self.explained_by_noise:
            span = max(self.up_span_degrees, self.field_span_degrees)
            if span < _ORIENTATION_SPAN_MIN_DEG:
                return line + (
                    f": the spread is noise, but the rests' orientations are within {span:.0f}° "
                    "of each other, too close to show a misalignment: only the field's constancy "
                    "is checked."
                )
            return line + ": the spread is noise, alignment and field consistent."
        disturbed = self.disturbed_rest
        if disturbed is not None:
            return line + (
                f": rest {disturbed + 1} (rows {int(self.starts[disturbed])}-"
                f"{int(self.stops[disturbed])}) is {self.z_scores[disturbed]:+.1f} errors from "
                "the others, which agree: a disturbance of the field (a magnet or iron nearby) "
                "there."
            )
        return line + (
            ": the spread is more than noise over the orientations: a misalignment of the "
            "magnetometer to the accelerometer, an error of either's calibration, or a field "
            "that changes from place to place."
        )


def dip_angles(magnetometer: ArrayLike, accelerometer: ArrayLike) -> NDArray[np.float64]:
    r"""The field's dip below the plane normal to the accelerometer's reading, degrees, ``(N,)``.

    :math:`\delta = \operatorname{atan2}(-m \cdot \hat u, \lVert m - (m \cdot \hat u) \hat u
    \rVert)` with :math:`\hat u = a / \lVert a \rVert` (module notes): at rest the accelerometer
    reads up, and a field pointing below the horizon has a positive dip.

    Parameters
    ----------
    magnetometer : array_like
        Field, ``(N, 3)`` or ``(3,)``, any unit, in the accelerometer's frame.
    accelerometer : array_like
        Specific force, ``(N, 3)`` or ``(3,)``, any unit.

    Returns
    -------
    numpy.ndarray
        Shape ``(N,)`` (or a 0-d array for single vectors), degrees.
    """
    m = np.asarray(magnetometer, dtype=np.float64)
    a = np.asarray(accelerometer, dtype=np.float64)
    up = a / np.linalg.norm(a, axis=-1, keepdims=True)
    vertical = np.sum(m * up, axis=-1)
    horizontal = np.linalg.norm(m - vertical[..., None] * up, axis=-1)
    return np.asarray(np.degrees(np.arctan2(-vertical, horizontal)), dtype=np.float64)


def check_dip(
    magnetometer: ArrayLike,
    accelerometer: ArrayLike,
    *,
    rate_hz: float,
    alignment: Alignment | BodyAlignment | None = None,
    gyroscope: ArrayLike | None = None,
    rest_seconds: float = 0.5,
    still_tolerance: float = 0.02,
    gravity_tolerance: float = 0.05,
    rate_tolerance: float = 0.05,
    significance: float = 0.01,
) -> DipCheck:
    """Find the rests of a recording and check that the field's dip is the same in each.

    Parameters
    ----------
    magnetometer : array_like
        Readings, ``(N, 3)``, any unit, in the magnetometer's frame (carried into the
        accelerometer's by ``alignment``) or already in the accelerometer's.
    accelerometer : array_like
        Specific force, ``(N, 3)``, any unit (m/s² or g), row for row with the magnetometer.
    rate_hz : float
        Sampling rate of the rows, Hz.
    alignment : Alignment or BodyAlignment, optional
        Carries the magnetometer into the accelerometer's (the IMU's) frame: ``apply`` is
        used. The dips are then also computed without it, for comparison.
    gyroscope : array_like, optional
        Angular rate, ``(N, 3)``, rad/s: where given, a rest must also turn by less than
        ``rate_tolerance``.
    rest_seconds : float, optional
        Shortest rest, seconds (the window of the tests, module notes).
    still_tolerance : float, optional
        Largest standard deviation of the accelerometer over a still window, as a fraction of
        gravity (0.02: 0.2 m/s²).
    gravity_tolerance : float, optional
        Largest departure of a still window's mean magnitude from gravity, as a fraction of it.
    rate_tolerance : float, optional
        Largest magnitude of a still window's mean angular rate, rad/s.
    significance : float, optional
        Upper-tail probability of the statistic below which the spread is not noise.

    Returns
    -------
    DipCheck

    Raises
    ------
    ValueError
        For arrays of the wrong shape or length, not finite, or tolerances that are not
        positive numbers.
    DegenerateDataError
        Where fewer than three rests are found.
    """
    rate = as_positive(rate_hz, "rate_hz", "a sampling rate > 0 in Hz")
    seconds = as_positive(rest_seconds, "rest_seconds", "a duration > 0 in seconds")
    still = as_positive(still_tolerance, "still_tolerance", "a fraction of gravity > 0")
    near = as_positive(gravity_tolerance, "gravity_tolerance", "a fraction of gravity > 0")
    turning = as_positive(rate_tolerance, "rate_tolerance", "an angular rate > 0 in rad/s")
    level = as_positive(significance, "significance", "a probability in (0, 1)")
    if level >= 1.0:
        raise ValueError(f"Expected `significance` to be a probability in (0, 1), got {level!r}.")
    field = as_vectors(magnetometer, "magnetometer")
    force = as_vectors(accelerometer, "accelerometer")
    require_same_rows(field, force, ("magnetometer", "accelerometer"))
    rate_rows = None
    if gyroscope is not None:
        rate_rows = as_vectors(gyroscope, "gyroscope")
        require_same_rows(field, rate_rows, ("magnetometer", "gyroscope"))
    window = max(2, round(seconds * rate))
    starts, stops, gravity = _rests(force, rate_rows, window, still, near, turning)
    if starts.size < MINIMUM_RESTS:
        raise DegenerateDataError(
            f"check_dip found {starts.size} rest(s) of at least "
            f"{option('rest_seconds', f'{seconds:g}')} ({window} rows), and needs "
            f"{MINIMUM_RESTS}: hold the sensor still in several orientations for {seconds:g} s "
            "each."
        )
    batch = max(1, window // _BATCHES_PER_REST)
    aligned = field if alignment is None else np.asarray(alignment.apply(field), dtype=np.float64)
    dips, errors = _rest_dips(aligned, force, starts, stops, batch)
    raw_dips = raw_errors = None
    if alignment is not None:
        raw_dips, raw_errors = _rest_dips(field, force, starts, stops, batch)
    up = np.array([force[a:b].mean(axis=0) for a, b in zip(starts, stops, strict=True)])
    seen = np.array([aligned[a:b].mean(axis=0) for a, b in zip(starts, stops, strict=True)])
    return DipCheck(
        starts=starts,
        stops=stops,
        dip_degrees=dips,
        stderr_degrees=errors,
        up=up / np.linalg.norm(up, axis=1, keepdims=True),
        field_direction=seen / np.linalg.norm(seen, axis=1, keepdims=True),
        gravity=gravity,
        rate_hz=rate,
        raw_dip_degrees=raw_dips,
        raw_stderr_degrees=raw_errors,
        significance=level,
    )


def _window_means(values: NDArray[np.float64], window: int) -> NDArray[np.float64]:
    """Means of every ``window`` consecutive rows, ``(N - window + 1, ...)``, by cumulative sums."""
    sums = np.cumsum(np.concatenate([np.zeros((1, *values.shape[1:])), values]), axis=0)
    return np.asarray((sums[window:] - sums[:-window]) / window, dtype=np.float64)


def _rests(
    force: NDArray[np.float64],
    rate_rows: NDArray[np.float64] | None,
    window: int,
    still: float,
    near: float,
    turning: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64], float]:
    """The rests' first and one-past-last rows and gravity (module notes)."""
    empty = np.zeros(0, dtype=np.int64)
    if force.shape[0] < window:
        return empty, empty, math.nan
    # About the median, so that the cumulative sums of squares keep the noise's digits.
    centred = force - np.median(force, axis=0)
    mean = _window_means(centred, window)
    variance = _window_means(np.square(centred), window) - np.square(mean)
    deviation = np.sqrt(np.clip(np.sum(variance, axis=1), 0.0, None))
    magnitude = _window_means(np.linalg.norm(force, axis=1)[:, None], window)[:, 0]
    provisional = float(np.median(np.linalg.norm(force, axis=1)))
    quiet = deviation <= still * provisional
    if not np.any(quiet):
        return empty, empty, provisional
    gravity = float(np.median(magnitude[quiet]))
    quiet &= deviation <= still * gravity
    quiet &= np.abs(magnitude - gravity) <= near * gravity
    if rate_rows is not None:
        quiet &= np.linalg.norm(_window_means(rate_rows, window), axis=1) <= turning
    # Runs of still windows' starts s..e cover rows s..e + window - 1; overlapping runs merge.
    edges = np.flatnonzero(np.diff(np.concatenate([[0], quiet.astype(np.int8), [0]])))
    first, last = edges[0::2], edges[1::2] - 1 + window
    merged_first: list[int] = []
    merged_stop: list[int] = []
    for a, b in zip(first.tolist(), last.tolist(), strict=True):
        if merged_stop and a <= merged_stop[-1]:
            merged_stop[-1] = max(merged_stop[-1], b)
        else:
            merged_first.append(a)
            merged_stop.append(b)
    edge = window // _EDGE_FRACTION
    return (
        np.asarray(merged_first, dtype=np.int64) + edge,
        np.asarray(merged_stop, dtype=np.int64) - edge,
        gravity,
    )


def _rest_dips(
    field: NDArray[np.float64],
    force: NDArray[np.float64],
    starts: NDArray[np.int64],
    stops: NDArray[np.int64],
    batch: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each rest's dip from its means, and its standard error by pooled batch means, degrees."""
    dips = np.empty(starts.size)
    rows = np.empty(starts.size)
    squares = 0.0
    freedom = 0
    for index, (a, b) in enumerate(zip(starts.tolist(), stops.tolist(), strict=True)):
        dips[index] = float(dip_angles(field[a:b].mean(axis=0), force[a:b].mean(axis=0)))
        rows[index] = b - a
        count = (b - a) // batch
        end = a + count * batch
        field_batches = field[a:end].reshape(count, batch, 3).mean(axis=1)
        force_batches = force[a:end].reshape(count, batch, 3).mean(axis=1)
        batch_dips = dip_angles(field_batches, force_batches)
        squares += batch * float(np.sum(np.square(batch_dips - batch_dips.mean())))
        freedom += count - 1
    long_run = squares / freedom
    return dips, np.sqrt(long_run / rows)


def _chi_square(dips: NDArray[np.float64], errors: NDArray[np.float64]) -> float:
    weights = 1.0 / np.square(errors)
    mean = float(np.sum(weights * dips) / np.sum(weights))
    return float(np.sum(weights * np.square(dips - mean)))


def _span(directions: NDArray[np.float64]) -> float:
    cosines = np.clip(directions @ directions.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(np.min(cosines))))
