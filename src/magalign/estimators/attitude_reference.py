r"""A magnetometer aligned to a body whose attitude is known, against the Earth's field.

The reference is not a second magnetometer but the body's attitude :math:`R(t)` (body to
world, :mod:`magalign.attitude`) and the world's field :math:`m_E`: the body sees
:math:`R(t)^T m_{world}`, and the magnetometer's readings :math:`m_t` are mapped into the
body's frame by the alignment,

.. math::

    r_t(\theta) = R(t_t + \tau)^T P\, m_E - \big(H\, m_t + o\big), \qquad
    \min_\theta \sum_t \lVert r_t \rVert^2 ,

with :math:`H` a rotation (3 parameters), a general matrix (9) or a matrix and an offset
:math:`o` (12), :math:`P` the map from east, north, up to the world frame's coordinates
(``"ENU"`` or ``"NED"``), and :math:`\tau` the delay where a rate is given: the
magnetometer's row :math:`i` taken :math:`\tau` seconds after the attitude's row :math:`i`
(the sign of :class:`magalign.DelayFit`; a magnetometer whose output lags shows a negative
delay), so that the attitude is read between its samples, by the cubic spline of its matrices'
entries (:mod:`magalign.resample`; orthogonal to fourth order in the step), and the first and
last ``ceil(max_delay_samples) + 1`` rows are left out. The attitude is interpolated rather
than the magnetometer because the spline's resampled noise has a variance that depends on the
fraction of a sample it is read at (:mod:`magalign.estimators.delay`), which pulls a plain
least-squares delay towards the half-samples: several standard errors for a magnetometer of
50 nT noise turning at 1 rad/s, measured; an attitude is far less noisy than that, and the
magnetometer's own noise then enters every row unresampled and independent. Where the
attitude's own noise is not small (over 5% of the residual's variance, measured from the
fourth differences of :math:`R_t^T P m_E`), the same pull is taken off as
:func:`magalign.fit_delay` does for its sensor: Newton steps minimise
:math:`S - n\, v(\varphi) T` with the exact curvature in :math:`\tau`, and the sandwich's
middle sums the scores' autocovariances over 4 lags with the delay's column smoothed to its
signal (the resampled noise's derivative left out). Measured with an attitude noise of 0.1°
(100 nT across the field) and a magnetometer of 1 nT, the delay's pull of 4 standard errors
is gone, and its stated error is within a quarter of the spread (understated by about that
much with the field fitted too).

The field is given, taken from the IGRF at a place and date
(:func:`magalign.geomagnetic.field_vector`), or fitted with the alignment. Given and without a
rate, :math:`R_t^T P m_E` is an ordinary reference and the fit is
:func:`magalign.fit_alignment` (for a rotation, Wahba's, with the covariance below rather than
that of one residual covariance for all rows: an attitude's errors lie across the field the
body sees, and turn with it). Otherwise the problem is solved by Gauss-Newton over rows
(:func:`magalign.estimators.row_fit.fit_rows`), with a rotation's unknown a small turn
:math:`\delta\theta` of :math:`H = \exp([\delta\theta]_\times) H_0`, whose Jacobian is
:math:`\partial r_t / \partial \delta\theta = [H m_t]_\times J_l(\delta\theta)` (:math:`J_l`
the left Jacobian of SO(3)), the field's :math:`\partial r_t / \partial m_E = R^T P` and the
delay's :math:`\partial r_t / \partial \tau = \dot R(t_t + \tau)^T P m_E`. The start is the
alternating solution: the field as the mean of :math:`R_t H m_t` (the world-frame
magnetometer), the rotation by Wahba's problem at that field, repeated until neither changes;
then, with a rate, :func:`magalign.fit_delay` against that field (its whole-sample search and
fine grid find the delay's basin).

A linear or affine :math:`H` scales with the field: :math:`(cH, c\, m_E)` fits as well as
:math:`(H, m_E)`, so the field's magnitude is not identifiable with them. It is then fixed (to
``field_magnitude``, or the IGRF's magnitude at ``location`` and ``date``) and only its
direction is fitted, by two parameters of a tangent plane; the reported east, north, up carry
the rank-2 covariance of that direction. The same holds after an intrinsic calibration, whose
readings have the target magnitude by construction.

Covariance. Where the residuals are correlated in time (real recordings: a field not quite
uniform, the attitude's own errors) the reported covariance is the delete-one-batch jackknife
over consecutive batches of rows, else the sandwich for independent rows
(:mod:`magalign.estimators.long_run`); ``covariance_kind`` says which.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import (
    as_choice,
    as_field_magnitude,
    as_name,
    as_positive,
    as_unit,
    as_vectors,
)
from magalign.attitude import FRAMES, rotation_matrices, world_vector
from magalign.calibration.body import FIELD_NAMES, BodyAlignment
from magalign.calibration.delay import DelayFit
from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import CalibrationWarning, DegenerateDataError, option
from magalign.estimators.alignment import fit_alignment
from magalign.estimators.delay import fit_delay, resampled_noise_gains
from magalign.estimators.intrinsic import fit_intrinsic
from magalign.estimators.row_fit import RowFit, fit_rows
from magalign.models import ALIGNMENT_MODELS, DEFAULT_METHOD, alignment_parameter_names
from magalign.resample import spline
from magalign.rotation import matrix_to_euler, nearest_rotation, skew, skews, turn_to_euler
from magalign.units import scale_between

__all__ = ["ATTITUDE_MODELS", "INVERTED_RATIO", "MINIMUM_INFORMATION", "fit_to_attitude"]

ATTITUDE_MODELS = (*ALIGNMENT_MODELS, "intrinsic")
"""Models of :func:`fit_to_attitude`: the alignment's, and an intrinsic fit then a rotation."""

INVERTED_RATIO = 3.0
"""The fitted-field residual with the attitudes conjugated this many times smaller than with
them as given says they were given world to body: a body to world attitude turned the wrong
way leaves a residual of the order of the field, the right way the sensor's noise."""

MINIMUM_INFORMATION = 1e-4
"""Below this least eigenvalue of the joint information scaled to a unit diagonal, a
combination of the parameters is known a hundred times worse than each alone would be: the
motion does not determine it (turns about one world axis with a fitted field, a steady turn
about one axis with a delay), and the fit is refused. The noise alone leaves such a
combination about (noise / field)² of information (1e-6 for 50 nT in 50,000 nT), while the
tumbling simulations and the BROAD trials have 0.01-0.4. The covariance cannot be trusted
there: along a combination the motion does not determine, the residuals and the scores are
orthogonal row by row, and both the sandwich and the jackknife see no spread at all."""

# Alternations of the start (field as the mean world-frame reading, rotation by Wahba's
# problem): they converge linearly, to a change of a micro-radian within a few tens.
_ALTERNATIONS = 60
_ALTERNATION_TOLERANCE = 1e-9
# The reference's noise from its differences of this order (Hall, Kay, Titterington 1990, as
# magalign.estimators.delay measures the sensor's), and the Gauss-Newton steps that take the
# resampled noise's pull off the delay (each a few percent of the last).
_NOISE_DIFFERENCE_ORDER = 4
_DEBIAS_STEPS = 4
# Lags of the scores' autocovariance in a delay fit's sandwich, as magalign.estimators.delay.
_LAGS = 4
_SMOOTHING_ROWS = 15
_NOISY_REFERENCE_SHARE = 0.05


def fit_to_attitude(
    magnetometer: ArrayLike,
    attitude: ArrayLike,
    *,
    convention: str = "wxyz",
    frame: str = "ENU",
    field: ArrayLike | str | None = None,
    location: Sequence[float] | None = None,
    date: dt.date | str | None = None,
    field_magnitude: float | None = None,
    rate_hz: float | None = None,
    max_delay_samples: float = 5.0,
    model: str = "rotation",
    method: str | None = None,
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
    time_ordered: bool = True,
) -> BodyAlignment:
    r"""Align a magnetometer to a body whose attitude is known, against the Earth's field.

    Fits ``body ≈ H @ magnetometer + offset`` from the field the body sees at each attitude,
    :math:`R_t^T m_{world}`, with :math:`R_t` the attitude's rotation (body to world) and the
    field :math:`m_E` given, from the IGRF, or fitted jointly (module notes):

    .. math::

        \min \sum_t \big\lVert R(t_t + \tau)^T m_{world}(m_E) - H\, m_t - o \big\rVert^2 .

    Parameters
    ----------
    magnetometer : array_like
        Readings, ``(N, 3)``, in ``unit``, in the magnetometer's frame, row for row with
        ``attitude``.
    attitude : array_like
        The body's attitude at each row, body to world (:mod:`magalign.attitude`):
        quaternions ``(N, 4)`` (``"wxyz"`` or ``"xyzw"``) or Euler angles roll, pitch, yaw
        ``(N, 3)`` (``"rpy-deg"``, ``"rpy-rad"``: :math:`R_z(\psi) R_y(\theta) R_x(\phi)`).
    convention : str, optional
        One of :data:`magalign.attitude.ATTITUDE_CONVENTIONS`; default ``"wxyz"``.
    frame : {"ENU", "NED"}, optional
        The world frame the attitude rotates into. The field is always given as east, north,
        up.
    field : array_like or "fit" or None, optional
        The world's field as east, north, up, ``(3,)``, in ``unit`` (``field_source`` "given");
        ``"fit"`` to fit it with the alignment; None (default) for the IGRF's at ``location``
        and ``date``.
    location : sequence of float, optional
        ``(latitude, longitude, altitude)``: degrees, degrees, metres above the WGS-84
        ellipsoid, for the IGRF (optional package ``ppigrf``). With ``field="fit"``, its
        magnitude fixes the fitted field's.
    date : datetime.date or str, optional
        The date, or ``"YYYY-MM-DD"``, for the IGRF.
    field_magnitude : float, optional
        With ``field="fit"``: the field's magnitude in ``unit``, fixed, so that only its
        direction is fitted (needed for the linear, affine and intrinsic models, where the
        magnitude scales with :math:`H` and cannot be fitted).
    rate_hz : float, optional
        The rows' sampling rate, Hz: fits the delay :math:`\tau` (seconds) too, the rows in
        time order at this constant rate. Default: no delay.
    max_delay_samples : float, optional
        Largest delay searched, either sign, in samples; ``ceil(max_delay_samples) + 1`` rows
        are left out at each end.
    model : {"rotation", "linear", "affine", "intrinsic"}, optional
        :math:`H` a rotation (default), a matrix, a matrix and an offset; or ``"intrinsic"``:
        the ellipsoid of :func:`magalign.fit_intrinsic` (to the field's magnitude), then a
        rotation of the calibrated readings (:attr:`BodyAlignment.intrinsic`). The rotation's
        covariance is then conditional on the intrinsic calibration (its errors are not
        propagated).
    method : str, optional
        For a given field without a delay, the method of :func:`magalign.fit_alignment`
        (default ``"tls"``); the fits with a delay or a fitted field are least squares
        (``"lstsq"``, the only one they take).
    unit : str, optional
        Unit of the readings and of ``field`` (default nT).
    reference_name, sensor_name : str, optional
        Names recorded in the alignment.
    time_ordered : bool, optional
        Whether the rows are in time order (default): the covariance is then tested for
        residuals correlated in time, and is the jackknife over batches where they are.

    Returns
    -------
    BodyAlignment
        The alignment (``body ≈ alignment.matrix @ magnetometer + offset``, the delay in its
        ``delay_samples`` where fitted), with the joint ``parameters`` and ``covariance`` in
        the order ``parameter_names``: Euler angles ``alpha, beta, gamma`` (rad; the turn's
        covariance carried to the angles) or matrix entries and offset; then ``field_east,
        field_north, field_up`` (``unit``) where the field was fitted; then ``"delay"``
        (seconds) where a rate was given. The covariance is that of the least-squares estimate
        over repeated recordings: the batch jackknife where the residuals are correlated in
        time, else the sandwich of independent rows (``covariance_kind``). For a given field
        and no rate it is :func:`magalign.fit_alignment`'s for a linear or affine map, the
        rows' sandwich or jackknife for a rotation; with a rate, that of the joint least
        squares of the alignment and the delay (started at :func:`magalign.fit_delay`'s
        estimate).

    Raises
    ------
    ValueError
        For arrays of the wrong shape or length, NaN or inf rows (drop them first; for a delay
        fit a contiguous stretch), an unknown model, convention, frame or method, no way to
        know the field, a fitted field whose magnitude cannot be fitted and is not given, or a
        delay with rows not in time order.
    DegenerateDataError
        If the motion does not determine the parameters: too little turning, or a combination
        of them known a hundred times worse than each alone (:data:`MINIMUM_INFORMATION`),
        as a field fitted from turns about one world axis only (its direction about that axis
        looks like a turn of the magnetometer) or a delay from a steady turn about one axis.

    Warns
    -----
    CalibrationWarning
        If the attitudes look inverted (world to body), the joint fit did not converge, the
        delay reached ``±max_delay_samples``, the magnetometer's stream is upsampled (repeated
        or interpolated rows), or the Euler angles' covariance cannot be given (gimbal lock);
        and the alignment's own warnings (excitation).
    MisfitWarning
        If the residual is a large part of the field (:mod:`magalign.estimators.misfit`).

    Examples
    --------
    >>> import magalign as ma
    >>> from magalign.estimators.attitude_reference import fit_to_attitude
    >>> sim = ma.simulate_imu(2000, misalignment=(2.0, -1.0, 0.5), rng=0)
    >>> fit = fit_to_attitude(sim.magnetometer, sim.attitude, field="fit")
    >>> bool(abs(fit.magnitude - 50_000.0) < 5 * fit.magnitude_stderr)
    True
    """
    model = as_choice(model, "model", ATTITUDE_MODELS)
    frame = as_choice(frame, "frame", FRAMES)
    unit = as_unit(unit)
    reference_name = as_name(reference_name, "reference_name")
    sensor_name = as_name(sensor_name, "sensor_name")
    readings = as_vectors(magnetometer, "magnetometer", check_finite=False)
    _require_finite_rows(readings, "magnetometer")
    matrices = rotation_matrices(attitude, convention)
    if matrices.shape[0] != readings.shape[0]:
        raise ValueError(
            f"`magnetometer` and `attitude` must have the same number of rows (one per "
            f"sample), got {readings.shape[0]} and {matrices.shape[0]}."
        )
    _require_finite_rows(matrices.reshape(-1, 9), "attitude")
    fitted_field = isinstance(field, str)
    if fitted_field and field != "fit":
        raise ValueError(
            f"Expected `field` to be east, north, up in {unit}, 'fit' or None, got {field!r}."
        )
    rate = None if rate_hz is None else as_positive(rate_hz, "rate_hz", "a sampling rate in Hz")
    limit = as_positive(max_delay_samples, "max_delay_samples", "a positive number of samples")
    if rate is not None and not time_ordered:
        raise ValueError(
            f"A delay needs the rows in time order at a constant rate: drop "
            f"{option('rate_hz')} or give the rows in order ({option('time_ordered', 'True')})."
        )
    if method is not None and (fitted_field or rate is not None) and method != "lstsq":
        raise ValueError(
            f"A fit with a delay or a fitted field is least squares: drop {option('method')} "
            f"or give {option('method', repr('lstsq'), flag_value='lstsq')}."
        )
    magnitude_given = as_field_magnitude(field_magnitude, "field_magnitude")
    if magnitude_given is not None and not fitted_field:
        raise ValueError(
            f"{option('field_magnitude')} fixes the magnitude of a fitted field: give it with "
            f"{option('field', repr('fit'), flag_value='fit')}, or give the field itself."
        )

    # --- The field: given, the IGRF's, or fitted (with its magnitude fixed where needed) -------
    known_field: NDArray[np.float64] | None = None
    source: str
    fixed_magnitude = magnitude_given
    if not fitted_field and field is not None:
        known_field = np.asarray(field, dtype=np.float64).reshape(-1)
        if known_field.shape != (3,) or not np.all(np.isfinite(known_field)):
            raise ValueError(
                f"Expected `field` to be a finite east, north, up in {unit}, shape (3,), got "
                f"{np.asarray(field).shape}."
            )
        if not np.linalg.norm(known_field) > 0.0:
            raise ValueError("The `field` given is zero: give the world's field, or 'fit'.")
        source = "given"
    elif location is not None or date is not None:
        igrf, source = _igrf(location, date, unit)
        if fitted_field:
            if fixed_magnitude is None:
                fixed_magnitude = float(np.linalg.norm(igrf))
        else:
            known_field = igrf
    elif not fitted_field:
        raise ValueError(
            f"The world's field is needed: give it ({option('field')} as east, north, up in "
            f"{unit}), a place and date for the IGRF ({option('location')} as (latitude, "
            f"longitude, altitude in m) with {option('date')}), or fit it "
            f"({option('field', repr('fit'), flag_value='fit')})."
        )
    if fitted_field:
        if fixed_magnitude is None:
            source = "fitted"
        elif magnitude_given is not None:
            source = f"fitted direction, magnitude {magnitude_given:.6g} {unit} given"
        else:
            source = f"fitted direction, magnitude of the {source}"
        if model != "rotation" and fixed_magnitude is None:
            raise ValueError(
                f"The {model} model scales with the field, so a fitted field's magnitude is not "
                f"determined: give {option('field_magnitude')} in {unit}, or "
                f"{option('location')} and {option('date')} for the IGRF's."
            )

    # --- The intrinsic calibration first, for the model "intrinsic" ---------------------------
    intrinsic: Intrinsic | None = None
    alignment_model = model
    if model == "intrinsic":
        target = float(np.linalg.norm(known_field)) if known_field is not None else fixed_magnitude
        intrinsic = fit_intrinsic(
            readings,
            field=target,
            model="ellipsoid",
            unit=unit,
            sensor_name=sensor_name,
            time_ordered=time_ordered,
        )
        readings = np.asarray(intrinsic.apply(readings), dtype=np.float64)
        alignment_model = "rotation"

    notes: list[str] = []
    inverted = _inversion_note(matrices, readings, frame)
    if inverted is not None:
        notes.append(inverted)
        warnings.warn(inverted, CalibrationWarning, stacklevel=2)

    context = _Context(
        unit, reference_name, sensor_name, intrinsic, frame, rate, source, time_ordered, convention
    )
    if known_field is not None:
        reference = np.einsum("tji,j->ti", matrices, world_vector(known_field, frame))
        if rate is None and alignment_model == "rotation":
            # Wahba's rotation with the sandwich of the rows (or their jackknife): an attitude's
            # errors lie across the field the body sees, so the residual's covariance turns
            # with the attitude, which the one 3×3 covariance of fit_alignment's rotation
            # misses (measured at 0.1° of attitude noise: NEES 3.8-4.4 for 3 angles, 2.9-3.4 here).
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", CalibrationWarning)  # the final fit emits them
                start = fit_alignment(reference, readings, model="rotation", method="lstsq")
            problem = _Problem(
                matrices, readings, frame, "rotation", known_field, None, None, limit
            )
            joint = problem.fit(problem.initial(start.matrix, start.offset, 0.0), time_ordered)
            return problem.result(
                joint,
                notes=notes,
                field=known_field,
                context=context,
            )
        if rate is None:
            alignment = fit_alignment(
                reference,
                readings,
                model=alignment_model,
                method=DEFAULT_METHOD if method is None else method,
                time_ordered=time_ordered,
                unit=unit,
                reference_name=reference_name,
                sensor_name=sensor_name,
            )
            return BodyAlignment.of_alignment(
                alignment,
                "attitude",
                field=known_field,
                field_source=source,
                intrinsic=intrinsic,
                frame=frame,
                convention=convention,
                warnings=tuple(notes),
            )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CalibrationWarning)  # of its errors, not used here
            delay = fit_delay(
                reference, readings, rate_hz=rate, model=alignment_model, max_delay_samples=limit
            )
        _note_upsampled(delay, notes)
        problem = _Problem(
            matrices, readings, frame, alignment_model, known_field, None, rate, limit
        )
        theta = problem.initial(delay.alignment.matrix, delay.alignment.offset, delay.delay_seconds)
        # From fit_delay's estimate, the joint least squares with the attitude interpolated
        # (module notes): unbiased, and its covariance holds for correlated residuals too.
        joint = problem.lagged(problem.debiased(problem.fit(theta, time_ordered), time_ordered))
        return problem.result(
            joint,
            notes=notes,
            field=known_field,
            context=context,
        )

    # --- The field fitted jointly ---------------------------------------------------------------
    matrix, east_north_up = _alternate(matrices, readings, frame, fixed_magnitude)
    offset = np.zeros(3)

    def reference_of(field_enu: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(np.einsum("tji,j->ti", matrices, world_vector(field_enu, frame)))

    def problem_at(field_enu: NDArray[np.float64]) -> _Problem:
        return _Problem(
            matrices,
            readings,
            frame,
            alignment_model,
            None,
            fixed_magnitude,
            rate,
            limit,
            field_enu,
        )

    if rate is None:
        if alignment_model != "rotation":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", CalibrationWarning)  # the final fit emits them
                start = fit_alignment(
                    reference_of(east_north_up), readings, model=alignment_model, method="lstsq"
                )
            matrix, offset = start.matrix, start.offset
        problem = problem_at(east_north_up)
        joint = problem.fit(problem.initial(matrix, offset, 0.0), time_ordered)
        return problem.result(
            joint,
            notes=notes,
            field=None,
            context=context,
        )

    # With a delay: fit_delay at the start's field for the delay's start, then the joint fit.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)  # the final fit emits them
        start_delay = fit_delay(
            reference_of(east_north_up),
            readings,
            rate_hz=rate,
            model=alignment_model,
            max_delay_samples=limit,
        )
    _note_upsampled(start_delay, notes)
    problem = problem_at(east_north_up)
    theta = problem.initial(
        start_delay.alignment.matrix, start_delay.alignment.offset, start_delay.delay_seconds
    )
    joint = problem.lagged(problem.debiased(problem.fit(theta, time_ordered), time_ordered))
    return problem.result(
        joint,
        notes=notes,
        field=None,
        context=context,
    )


@dataclass(frozen=True)
class _Context:
    """What the result records besides the estimate."""

    unit: str
    reference_name: str | None
    sensor_name: str | None
    intrinsic: Intrinsic | None
    frame: str
    rate_hz: float | None
    field_source: str
    time_ordered: bool
    convention: str


def _note_upsampled(delay: DelayFit, notes: list[str]) -> None:
    """Warn of a magnetometer whose stream repeats or interpolates rows (fit_delay's count)."""
    if not delay.upsampled:
        return
    note = (
        f"The magnetometer's stream is upsampled: {delay.repeated_fraction:.0%} of its rows "
        f"repeat the row before and {delay.interpolated_fraction:.0%} are midpoints of their "
        f"neighbours, a native rate of about {delay.native_rate_hz or math.nan:.4g} Hz. The "
        "delay is that of its rows on average (a held row is older than its instant), its "
        "residuals are correlated from row to row, and a delay finer than the native interval "
        "rests on the attitude's interpolation: record the magnetometer at its native rate to "
        "resolve it."
    )
    notes.append(note)
    warnings.warn(note, CalibrationWarning, stacklevel=3)


# --- Inputs -----------------------------------------------------------------------------------


def _require_finite_rows(array: NDArray[np.float64], name: str) -> None:
    bad = ~np.all(np.isfinite(array), axis=1)
    if bad.any():
        raise ValueError(
            f"`{name}` has {int(bad.sum())} row(s) that are not finite (NaN or inf), the first "
            f"row {int(np.flatnonzero(bad)[0])}: drop those rows of both arrays first (for a "
            "delay, fit a contiguous stretch of valid rows)."
        )


def _igrf(
    location: Sequence[float] | None, date: dt.date | str | None, unit: str
) -> tuple[NDArray[np.float64], str]:
    """The IGRF's east, north, up at ``location`` and ``date`` in ``unit``, and its source."""
    from magalign.geomagnetic import field_vector

    if location is None or date is None:
        raise ValueError(
            f"The IGRF's field needs both {option('location')} (latitude, longitude, altitude "
            f"in m) and {option('date')} (YYYY-MM-DD)."
        )
    place = np.asarray(location, dtype=np.float64).reshape(-1)
    if place.shape != (3,):
        raise ValueError(
            f"Expected {option('location')} as (latitude, longitude, altitude in m), got "
            f"{len(place)} numbers."
        )
    latitude, longitude, altitude = (float(value) for value in place)
    vector = field_vector(latitude, longitude, altitude, date) * scale_between("nT", unit)
    day = date if isinstance(date, str) else date.isoformat()
    return vector, f"IGRF at {latitude:g}, {longitude:g}, {altitude:g} m on {day}"


# --- The start: alternating field and rotation ------------------------------------------------


def _wahba(cross: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation maximising ``tr(Rᵀ B)`` for ``B = Σ b xᵀ`` (never a reflection)."""
    return nearest_rotation(cross)


def _alternate(
    matrices: NDArray[np.float64],
    readings: NDArray[np.float64],
    frame: str,
    magnitude: float | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The rotation and the field (east, north, up) of the alternating least squares (notes)."""
    # East, north, up → the world frame's coordinates (orthogonal).
    permutation = np.column_stack([world_vector(axis, frame) for axis in np.eye(3)])
    rotation = np.eye(3)
    world = np.zeros(3)
    for _ in range(_ALTERNATIONS):
        # The field: the mean world-frame reading (its magnitude fixed where given).
        world = np.einsum("tij,tj->i", matrices, readings @ rotation.T) / readings.shape[0]
        if magnitude is not None:
            world *= magnitude / np.linalg.norm(world)
        # The rotation at that field: Wahba's problem of R_tᵀ m_world against the readings.
        seen = np.einsum("tji,j->ti", matrices, world)
        updated = _wahba(seen.T @ readings)
        change = np.linalg.norm(updated - rotation)
        rotation = updated
        if change < _ALTERNATION_TOLERANCE:
            break
    return rotation, permutation.T @ world


def _inversion_note(
    matrices: NDArray[np.float64], readings: NDArray[np.float64], frame: str
) -> str | None:
    """A warning where the conjugated attitudes fit several times better (a field fitted)."""
    rms = []
    for candidate in (matrices, np.swapaxes(matrices, 1, 2)):
        rotation, east_north_up = _alternate(candidate, readings, frame, None)
        seen = np.einsum("tji,j->ti", candidate, world_vector(east_north_up, frame))
        rms.append(float(np.sqrt(np.mean(np.sum(np.square(seen - readings @ rotation.T), 1)))))
    as_given, conjugated = rms
    if not conjugated * INVERTED_RATIO < as_given:
        return None
    return (
        f"The attitudes look inverted (world to body): with them conjugated the residual of a "
        f"fitted field is {as_given / max(conjugated, 1e-300):.3g} times smaller "
        f"({conjugated:.3g} against {as_given:.3g} RMS). Conjugate them (negate the "
        "quaternions' x, y, z; transpose the matrices) or use an attitude that carries the "
        "body's coordinates into the world's."
    )


# --- The joint problem ------------------------------------------------------------------------


def _least_information(information: NDArray[np.float64]) -> float:
    """The least eigenvalue of the information scaled to a unit diagonal (1: orthogonal)."""
    diagonal = np.diag(information)
    if not np.all(diagonal > 0.0):
        return 0.0
    scale = 1.0 / np.sqrt(diagonal)
    return float(np.linalg.eigvalsh(information * scale[:, None] * scale[None, :])[0])


def _left_jacobian(turn: NDArray[np.float64]) -> NDArray[np.float64]:
    r"""The left Jacobian of SO(3), ``(3, 3)``.

    :math:`\exp([\phi + d\phi]_\times) = \exp([J_l(\phi)\, d\phi]_\times) \exp([\phi]_\times)`
    to first order.
    """
    angle = float(np.linalg.norm(turn))
    k = skew(turn)
    if angle < 1e-6:
        return np.asarray(np.eye(3) + 0.5 * k + k @ k / 6.0, dtype=np.float64)
    return np.asarray(
        np.eye(3)
        + (1.0 - math.cos(angle)) / angle**2 * k
        + (angle - math.sin(angle)) / angle**3 * (k @ k),
        dtype=np.float64,
    )


def _turn_matrix(turn: NDArray[np.float64]) -> NDArray[np.float64]:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_rotvec(turn).as_matrix(), dtype=np.float64)


class _Problem:
    """The residuals of the module notes over the kept rows, and the result they give."""

    def __init__(
        self,
        matrices: NDArray[np.float64],
        readings: NDArray[np.float64],
        frame: str,
        model: str,
        known_field: NDArray[np.float64] | None,
        magnitude: float | None,
        rate: float | None,
        limit: float,
        start_field: NDArray[np.float64] | None = None,
    ) -> None:
        self.model = model
        self.frame = frame
        self.rate = rate
        self.limit = limit
        self.known_field = known_field
        self.magnitude = magnitude
        count = readings.shape[0]
        # East, north, up → the world frame's coordinates.
        self.permutation = np.column_stack([world_vector(axis, frame) for axis in np.eye(3)])
        if rate is None:
            self.kept = slice(0, count)
            self.attitude_spline = None
        else:
            margin = math.ceil(limit) + 1
            if count - 2 * margin < 20:
                raise ValueError(
                    f"A delay fit needs at least {20 + 2 * margin} rows for "
                    f"{option('max_delay_samples', f'{limit:g}')}; got {count}."
                )
            self.kept = slice(margin, count - margin)
            # The attitude's matrices interpolated at the magnetometer's instants, entry by
            # entry (orthogonal to fourth order in the step), not the magnetometer's readings.
            self.attitude_spline = spline(np.arange(count) / rate, matrices.reshape(count, 9))
            self.times = np.arange(count)[self.kept] / rate
        self.readings = readings[self.kept]
        self.matrices = matrices[self.kept]
        self.n = self.readings.shape[0]
        self.alignment_size = {"rotation": 3, "linear": 9, "affine": 12}[model]
        if known_field is not None:
            self.field_size = 0
        elif magnitude is None:
            self.field_size = 3
        else:
            self.field_size = 2
        if start_field is not None:
            direction = start_field / np.linalg.norm(start_field)
            # An orthonormal pair across the start's direction: the tangent plane's axes.
            least_along = np.eye(3)[int(np.argmin(np.abs(direction)))]
            first = np.cross(direction, least_along)
            first /= np.linalg.norm(first)
            self.tangent = np.column_stack([first, np.cross(direction, first)])
            self.direction = direction
            self.start_field = start_field
        self.base = np.eye(3)
        self.delay_free = rate is not None
        self.size = self.alignment_size + self.field_size + int(self.delay_free)

    # The unknowns: the alignment's (a turn about ``base``, or entries), the field's, the delay.

    def initial(
        self, matrix: NDArray[np.float64], offset: NDArray[np.float64], delay_seconds: float
    ) -> NDArray[np.float64]:
        parts = []
        if self.model == "rotation":
            self.base = nearest_rotation(matrix)
            parts.append(np.zeros(3))
        else:
            parts.append(np.asarray(matrix, dtype=np.float64).ravel())
            if self.model == "affine":
                parts.append(np.asarray(offset, dtype=np.float64))
        if self.field_size == 3:
            parts.append(self.start_field)
        elif self.field_size == 2:
            parts.append(np.zeros(2))
        if self.delay_free:
            parts.append(np.array([delay_seconds]))
        return np.concatenate(parts)

    def _split(
        self, theta: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
        a = self.alignment_size
        f = a + self.field_size
        delay = float(theta[f]) if self.rate is not None else 0.0
        return theta[:a], theta[a:f], theta[f:], delay

    def matrix_and_offset(
        self, theta: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        alignment = theta[: self.alignment_size]
        if self.model == "rotation":
            return _turn_matrix(alignment) @ self.base, np.zeros(3)
        offset = alignment[9:12] if self.model == "affine" else np.zeros(3)
        return alignment[:9].reshape(3, 3), offset

    def field_and_gradient(
        self, theta: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The field east, north, up ``(3,)`` and its derivative by the field's unknowns."""
        _, part, _, _ = self._split(theta)
        if self.known_field is not None:
            return self.known_field, np.zeros((3, 0))
        if self.field_size == 3:
            return part, np.eye(3)
        assert self.magnitude is not None
        vector = self.direction + self.tangent @ part
        length = float(np.linalg.norm(vector))
        unit_vector = vector / length
        projector = (np.eye(3) - np.outer(unit_vector, unit_vector)) / length
        return self.magnitude * unit_vector, self.magnitude * projector @ self.tangent

    def attitudes(
        self, theta: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """The attitudes at the magnetometer's instants ``(n, 3, 3)``, and their rates."""
        if self.attitude_spline is None:
            return self.matrices, None
        at = self.times + self._split(theta)[3]
        return (
            np.asarray(self.attitude_spline(at), dtype=np.float64).reshape(-1, 3, 3),
            np.asarray(self.attitude_spline(at, 1), dtype=np.float64).reshape(-1, 3, 3),
        )

    def __call__(
        self, theta: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        matrix, offset = self.matrix_and_offset(theta)
        east_north_up, field_gradient = self.field_and_gradient(theta)
        values = self.readings
        attitudes, turning = self.attitudes(theta)
        mapped = values @ matrix.T
        world = self.permutation @ east_north_up
        seen = np.einsum("tji,j->ti", attitudes, world)
        residuals = seen - mapped - offset
        jacobian = np.empty((self.n, 3, self.size))
        a = self.alignment_size
        if self.model == "rotation":
            turn = theta[:3]
            jacobian[:, :, :3] = skews(mapped) @ _left_jacobian(turn)
        else:
            jacobian[:, :, :a] = 0.0
            for row in range(3):
                jacobian[:, row, 3 * row : 3 * row + 3] = -values
            if self.model == "affine":
                jacobian[:, :, 9:12] = -np.eye(3)
        f = a + self.field_size
        if self.field_size:
            jacobian[:, :, a:f] = np.einsum(
                "tji,jk->tik", attitudes, self.permutation @ field_gradient
            )
        if turning is not None:
            # r = R(t + τ)ᵀ m_world - H m: ∂r/∂τ = Ṙ(t + τ)ᵀ m_world.
            jacobian[:, :, f] = np.einsum("tji,j->ti", turning, world)
        return residuals, jacobian

    def reference_noise(self, theta: NDArray[np.float64]) -> float:
        r"""The trace of the reference's own noise covariance, ``unit²``, from its differences.

        Fourth differences of :math:`R_t^T P m_E` along the rows leave its white noise (the
        attitude's errors seen through the field) with the variance multiplied by
        :math:`\binom{8}{4} = 70`, and a smooth motion's change hardly at all (Hall, Kay and
        Titterington 1990, as :mod:`magalign.estimators.delay` measures its sensor's).
        """
        east_north_up, _ = self.field_and_gradient(theta)
        seen = np.einsum("tji,j->ti", self.matrices, self.permutation @ east_north_up)
        differences = np.diff(seen, n=_NOISE_DIFFERENCE_ORDER, axis=0)
        return float(np.mean(np.sum(np.square(differences), axis=1))) / math.comb(
            2 * _NOISE_DIFFERENCE_ORDER, _NOISE_DIFFERENCE_ORDER
        )

    def noisy_reference(self, joint: RowFit, noise: float) -> bool:
        """Whether the reference's own noise is a share of the residual worth correcting for.

        Below :data:`_NOISY_REFERENCE_SHARE` of the residual's variance (an attitude far more
        precise than the magnetometer, as simulated) the corrections of :meth:`debiased` and
        :meth:`lagged` change the delay by a small part of its error, while the lagged
        sandwich's own estimation noise would add some percent to the errors' spread.
        """
        residual = float(np.sum(np.square(joint.residual_rms)))
        return residual > 0.0 and noise > _NOISY_REFERENCE_SHARE * residual

    def debiased(self, joint: RowFit, time_ordered: bool) -> RowFit:
        r"""The least-squares estimate with the resampled noise's pull on the delay taken off.

        Read at a fraction :math:`\varphi` of a sample, the spline through the attitude's
        rows carries its noise with the variance :math:`v(\varphi) T` (:math:`T` the trace of
        the reference's noise covariance, :meth:`reference_noise`; :math:`v` of
        :mod:`magalign.estimators.delay`), least at the half-samples, so that
        :math:`E\,S(\tau) = S_0(\tau) + n\, v(\varphi) T`: the least-squares delay is
        pulled towards the half-samples. Gauss-Newton steps minimise :math:`S - n v T`
        instead, whose gradient in :math:`\tau` is that of :math:`S` less
        :math:`n T v'(\varphi) f_s` (:math:`\varphi = \tau f_s` modulo 1); the covariance
        is then the sandwich or the jackknife at that estimate.
        """
        if not self.delay_free or self.rate is None:
            return joint
        theta = joint.parameters.copy()
        noise = self.reference_noise(theta)
        if not self.noisy_reference(joint, noise):
            return joint
        assert self.attitude_spline is not None
        for _ in range(_DEBIAS_STEPS):
            residuals, jacobian = self(theta)
            information = np.einsum("tai,taj->ij", jacobian, jacobian)
            gradient = np.einsum("tai,ta->i", jacobian, residuals)
            delay = self._split(theta)[3]
            slope = resampled_noise_gains(float(np.mod(delay * self.rate, 1.0)))[0]
            gradient[-1] -= 0.5 * self.n * noise * slope * self.rate
            information[-1, -1] = self.delay_curvature(theta, residuals, information, noise)
            scale = 1.0 / np.sqrt(np.diag(information))
            step = -scale * np.linalg.solve(
                information * scale[:, None] * scale[None, :], gradient * scale
            )
            theta = theta + step
        # The covariance at the debiased estimate; converged as the fit it started from was.
        at = self.fit(theta, time_ordered, iterations=0)
        return dataclasses.replace(
            at, iterations=joint.iterations + _DEBIAS_STEPS, converged=joint.converged
        )

    def delay_curvature(
        self,
        theta: NDArray[np.float64],
        residuals: NDArray[np.float64],
        information: NDArray[np.float64],
        noise: float,
    ) -> float:
        r"""The exact curvature of :math:`\tfrac12 (S - n v T)` in the delay.

        :math:`\sum |\partial r/\partial\tau|^2 + \sum r \cdot \partial^2 r/\partial\tau^2 -
        \tfrac12 n T v''(\varphi) f_s^2`: Gauss-Newton's first term alone counts the
        resampled noise's derivative as signal, which overstates the delay's information
        (and halves each step towards the corrected estimate); its expected part cancels
        against the other two. Gauss-Newton's where this is not positive.
        """
        assert self.attitude_spline is not None
        assert self.rate is not None
        delay = self._split(theta)[3]
        curvature = resampled_noise_gains(float(np.mod(delay * self.rate, 1.0)))[2]
        world = self.permutation @ self.field_and_gradient(theta)[0]
        bending = np.asarray(self.attitude_spline(self.times + delay, 2)).reshape(-1, 3, 3)
        exact = (
            information[-1, -1]
            + float(np.sum(residuals * np.einsum("tji,j->ti", bending, world)))
            - 0.5 * self.n * noise * curvature * self.rate**2
        )
        return exact if exact > 0.0 else float(information[-1, -1])

    def lagged(self, joint: RowFit) -> RowFit:
        r"""The independent covariance with the scores' autocovariances over a few lags.

        The spline through the attitude's rows mixes each row's noise into its neighbours'
        (its weights fall by about 0.27 a sample), so that the scores
        :math:`s_t = J_t^T r_t` of a delay fit are correlated over a few rows, and more so
        where the resampled noise's derivative enters the delay's column: the middle of the
        sandwich is :math:`\sum_{|L| \le K} \sum_t s_t s_{t+L}^T` with :math:`K` =
        :data:`~magalign.estimators.delay`'s lags [5]_ of that module. Where the jackknife is
        reported (correlations longer than a few rows) it already holds them.
        """
        from scipy.signal import savgol_filter

        if not self.delay_free or joint.long_run.covariance is not None:
            return joint
        noise = self.reference_noise(joint.parameters)
        if not self.noisy_reference(joint, noise):
            return joint
        residuals, jacobian = self(joint.parameters)

        # The delay's column less the resampled noise's derivative: the signal's part, which
        # the score's variance is about (the noise's part has the expected share taken off
        # the curvature below).
        jacobian = jacobian.copy()
        jacobian[:, :, -1] = savgol_filter(
            jacobian[:, :, -1], _SMOOTHING_ROWS, 3, axis=0, mode="interp"
        )
        scores = np.einsum("tai,ta->ti", jacobian, residuals)
        meat = scores.T @ scores
        for lag in range(1, _LAGS + 1):
            product = scores[lag:].T @ scores[:-lag]
            meat += product + product.T
        information = joint.information.copy()
        information[-1, -1] = self.delay_curvature(joint.parameters, residuals, information, noise)
        scale = 1.0 / np.sqrt(np.diag(information))
        inverse = np.linalg.inv(information * scale[:, None] * scale[None, :])
        inverse *= scale[:, None] * scale[None, :]
        count, size = scores.shape
        correction = count / max(count - size / 3.0, 1.0)
        covariance = correction * inverse @ meat @ inverse
        return dataclasses.replace(joint, covariance=0.5 * (covariance + covariance.T))

    def fit(self, theta: NDArray[np.float64], time_ordered: bool, iterations: int = 50) -> RowFit:
        try:
            joint = fit_rows(self, theta, time_ordered=time_ordered, max_iterations=iterations)
        except np.linalg.LinAlgError:
            joint = None
        if joint is None or _least_information(joint.information) < MINIMUM_INFORMATION:
            raise DegenerateDataError(self._degenerate_message(joint))
        return joint

    def _degenerate_message(self, joint: RowFit | None) -> str:
        """What the rows do not determine, and the motion or the option that would."""
        parts = ["the rotation" if self.model == "rotation" else "the map"]
        if self.field_size:
            parts.append("the field's direction")
        if self.delay_free:
            parts.append("the delay")
        if joint is not None:
            scale = 1.0 / np.sqrt(np.diag(joint.information))
            _, vectors = np.linalg.eigh(joint.information * scale[:, None] * scale[None, :])
            weak = np.abs(vectors[:, 0])
            groups = [
                weak[: self.alignment_size],
                weak[self.alignment_size : self.alignment_size + self.field_size],
                weak[self.alignment_size + self.field_size :],
            ]
            parts = [part for part, group in zip(parts, groups, strict=False) if group.max() > 0.2]
        return (
            f"The attitudes do not tell {' from '.join(parts)}: turns about one world axis only "
            "cannot tell a fitted field's direction about it from a turn of the magnetometer, "
            "and a steady turn about one axis cannot tell a delay from a rotation; give the "
            f"field ({option('field')}, or {option('location')} and {option('date')}), or turn "
            "the body about more than one axis."
        )

    def result(
        self,
        joint: RowFit,
        *,
        notes: list[str],
        field: NDArray[np.float64] | None,
        context: _Context,
    ) -> BodyAlignment:
        converged, iterations = joint.converged, joint.iterations
        theta = joint.parameters
        matrix, offset = self.matrix_and_offset(theta)
        east_north_up, field_gradient = self.field_and_gradient(theta)
        values = self.readings
        attitudes, _ = self.attitudes(theta)
        delay = self._split(theta)[3]
        names = alignment_parameter_names(self.model)
        # The unknowns → the reported parameters: a turn → Euler angles, a direction → east,
        # north, up (rank 2), the delay as it is.
        reported: list[NDArray[np.float64]] = []
        blocks: list[NDArray[np.float64]] = []
        covariance_ok = True
        if self.model == "rotation":
            angles = matrix_to_euler(matrix)
            to_angles = turn_to_euler(angles)
            reported.append(angles)
            if to_angles is None:
                covariance_ok = False
                blocks.append(np.eye(3))
            else:
                blocks.append(to_angles @ _left_jacobian(theta[:3]))
        else:
            reported.append(theta[: self.alignment_size])
            blocks.append(np.eye(self.alignment_size))
        if self.known_field is None:
            names = names + FIELD_NAMES
            reported.append(east_north_up)
            blocks.append(field_gradient)
        if self.delay_free:
            names = (*names, "delay")
            reported.append(np.array([delay]))
            blocks.append(np.eye(1))
        rows = sum(block.shape[0] for block in blocks)
        carry = np.zeros((rows, self.size))
        row = column = 0
        for block in blocks:
            carry[row : row + block.shape[0], column : column + block.shape[1]] = block
            row += block.shape[0]
            column += block.shape[1]
        covariance: NDArray[np.float64] | None = carry @ joint.covariance @ carry.T
        if not covariance_ok:
            covariance = None
            note = (
                "The rotation is at gimbal lock (beta at ±90°): its Euler angles' covariance "
                "cannot be given."
            )
            notes.append(note)
            warnings.warn(note, CalibrationWarning, stacklevel=3)
        if self.delay_free and abs(delay) * (self.rate or 0.0) >= self.limit:
            note = (
                f"The delay reached the end of the search range, "
                f"{option('max_delay_samples', f'{self.limit:g}')}: raise it."
            )
            notes.append(note)
            warnings.warn(note, CalibrationWarning, stacklevel=3)
        if not converged:
            note = f"The joint fit did not converge in {iterations} Gauss-Newton steps."
            notes.append(note)
            warnings.warn(note, CalibrationWarning, stacklevel=3)
        reference = np.einsum("tji,j->ti", attitudes, self.permutation @ east_north_up)
        # The alignment at the joint estimate, for its excitation, misfit and residual figures.
        conditional = fit_alignment(
            reference,
            values,
            model=self.model,
            method="lstsq",
            unit=context.unit,
            reference_name=context.reference_name,
            sensor_name=context.sensor_name,
            time_ordered=context.time_ordered,
        )
        size = len(alignment_parameter_names(self.model))
        alignment_covariance = None if covariance is None else covariance[:size, :size]
        delay_fields: dict[str, float | None] = {}
        if self.delay_free and self.rate is not None:
            delay_variance = joint.covariance[-1, -1]
            delay_fields = {
                "delay_samples": delay * self.rate,
                "delay_stderr_samples": math.sqrt(max(delay_variance, 0.0)) * self.rate,
                "delay_rate_hz": self.rate,
            }
        alignment = dataclasses.replace(
            conditional,
            matrix=matrix,
            offset=offset,
            covariance=alignment_covariance,
            covariance_kind=joint.long_run.kind,
            effective_samples=joint.long_run.effective_samples,
            residual_rms=joint.residual_rms,
            **delay_fields,  # type: ignore[arg-type]
        )
        return BodyAlignment(
            alignment=alignment,
            reference="attitude",
            parameter_names=names,
            parameters=np.concatenate(reported),
            covariance=covariance,
            covariance_kind=joint.long_run.kind,
            effective_samples=joint.long_run.effective_samples,
            n_samples=self.n,
            residual_rms=joint.residual_rms,
            residual_unit=context.unit,
            field=east_north_up if field is None else field,
            field_source=context.field_source,
            delay_seconds=None if self.rate is None else delay,
            rate_hz=context.rate_hz,
            intrinsic=context.intrinsic,
            frame=context.frame,
            convention=context.convention,
            iterations=iterations,
            converged=converged,
            warnings=tuple(notes),
        )
