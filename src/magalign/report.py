"""Plain-text summaries of calibrations, separate from the fits (as lmfit's fit reports)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign.calibration._text import register_summary
from magalign.calibration.alignment import Alignment
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.body import GYRO_BIAS_NAMES, OFFSET_NAMES, BodyAlignment
from magalign.calibration.document import Fields
from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import option
from magalign.estimators.misfit import misfit_ratio, noise_multiple
from magalign.rotation import matrix_to_euler

__all__ = [
    "ADVICE_NOISE_MULTIPLE",
    "advice_lines",
    "alignment_summary",
    "array_summary",
    "intrinsic_summary",
    "reference_summary",
    "simulation_truth_summary",
    "write_html",
]

_DIRECTIONS = {
    "linear": "reference = H @ sensor",
    "affine": "reference = H @ sensor + offset",
    "rotation": "reference = R @ sensor",
}


def _matrix_lines(matrix: NDArray[np.float64], stderr: NDArray[np.float64] | None) -> list[str]:
    lines = []
    for row in range(3):
        cells = []
        for column in range(3):
            value = f"{matrix[row, column]:+.9f}"
            if stderr is not None:
                value += f" ± {stderr[3 * row + column]:.1e}"
            cells.append(value)
        lines.append("    [" + ",  ".join(cells) + "]")
    return lines


def _noise_line(alignment: Alignment) -> str | None:
    """What the fit assumed of the two sensors' noise, or None where it says nothing."""
    ratio, model = alignment.noise_ratio, alignment.noise_model
    if ratio is None or model is None:
        return None
    if alignment.method == "lstsq":
        return "  noise model: least squares, the sensor's readings taken as exact"
    if model in ("sensor exact", "reference exact"):
        text = f"{model} (declared)"
    elif math.isinf(ratio):
        text = f"the reference shows no noise ({model})"
    else:
        text = f"sensor ÷ reference noise {ratio:.3g}, {model}"
    unaffected = "; the rotation does not depend on it" if alignment.model == "rotation" else ""
    return f"  noise model: errors in variables, {text}{unaffected}"


def _goodness_line(alignment: Alignment) -> str | None:
    """The residual beside the field and the sensors' own noise (estimators.misfit)."""
    if alignment.field_rms is None or not alignment.field_rms > 0.0:
        return None
    share = misfit_ratio(alignment.residual_rms, alignment.field_rms)
    text = (
        f"  residual: {100 * share:.2g}% of the field ({alignment.field_rms:.4g} {alignment.unit})"
    )
    multiple = noise_multiple(
        alignment.residual_rms, alignment.reference_noise, alignment.sensor_noise
    )
    if multiple is not None:
        noise = f"{alignment.reference_noise:.3g} and {alignment.sensor_noise:.3g} {alignment.unit}"
        text += f", {multiple:.3g}× the sensors' own noise (reference and sensor {noise} per axis)"
    else:
        text += "; the sensors' own noise was not measurable (rows not in time order, or not white)"
    return text


ADVICE_NOISE_MULTIPLE = 10.0
"""A residual this many times the sensors' measured noise gets a summary's advice: a good
fit's residual is about 1× their noise; 10× is more than any noise estimate is off by."""


def advice_lines(alignment: Alignment) -> list[str]:
    """What to try where the residual is far above the sensors' own noise; empty otherwise.

    The rule rests on what the alignment records (its residual, the measured noise, its model
    and loss), not on per-sample residuals: each suggestion names the option and what in the
    data it answers.
    """
    multiple = noise_multiple(
        alignment.residual_rms, alignment.reference_noise, alignment.sensor_noise
    )
    if multiple is None or multiple < ADVICE_NOISE_MULTIPLE:
        return []
    lines = [
        f"  the residual is {multiple:.3g}× the sensors' noise: the model misses something in "
        "the data; try"
    ]
    if alignment.loss is None:
        lines.append(
            f"    {option('loss', repr('tukey'), flag_value='tukey')}: spikes or interference in "
            "a few rows pull every parameter of a least-squares fit; a robust loss sets them aside"
        )
    if alignment.model != "affine":
        lines.append(
            f"    {option('model', repr('affine'), flag_value='affine')}: a constant offset "
            "between the sensors (a bias, hard iron) that the model has no parameter for"
        )
    if alignment.delay_samples is None:
        lines.append(
            f"    {option('fit_delay')}: a lag between the two sensors' samples leaves a "
            "residual that grows with the turning rate"
        )
    return lines


def _interference_lines(
    alignment: Alignment | Intrinsic, stderr: NDArray[np.float64] | None
) -> list[str]:
    """The current's interference per axis with its standard error, and its largest effect."""
    if alignment.current_name is None:
        return []
    unit = alignment.unit
    k = alignment.interference
    errors = None if stderr is None else stderr[-3:]
    axes = []
    for axis, value in enumerate(k):
        error = "" if errors is None else f" ± {errors[axis]:.2g}"
        axes.append(f"k{axis + 1} {value:+.4g}{error}")
    lines = [
        f"  current interference ({alignment.current_name!r}, {unit} per unit of it): "
        + ", ".join(axes)
    ]
    peak = alignment.current_peak
    if peak is not None and peak > 0.0:
        change = k * peak
        lines.append(
            f"  at the largest current seen ({peak:.4g}) it adds ("
            + ", ".join(f"{value:+.4g}" for value in change)
            + f") {unit}, {float(np.linalg.norm(change)):.4g} {unit} in all"
        )
    return lines


def _covariance_line(result: Alignment | Intrinsic) -> str:
    """Which noise model the standard errors rest on, and what the samples are worth."""
    kind = result.covariance_kind
    effective = result.effective_samples
    if effective is not None and effective < result.n_samples:
        return (
            f"  standard errors: {kind} (residuals correlated in time; the samples are worth "
            f"about {effective:.0f} independent ones)"
        )
    if kind.startswith("jackknife"):
        return f"  standard errors: {kind}"
    return f"  standard errors: residuals taken as {kind}"


def _reference_line(alignment: Alignment) -> str:
    """What an attitude's or a gyroscope's reference was, from the calibration alone."""
    if alignment.reference_kind == "gyroscope":
        return "a gyroscope's frame (H carries the sensor into it)"
    text = "a body's frame, from its attitude and the Earth's field (H carries the sensor into it)"
    if alignment.reference_field is not None:
        east, north, up = alignment.reference_field
        text += (
            f"; the field ({east:.6g}, {north:.6g}, {up:.6g}) {alignment.unit} east, north, up, "
            f"{alignment.reference_field_source}"
        )
    return text


def alignment_summary(
    alignment: Alignment,
    *,
    rows_read: int | None = None,
    rows_skipped: int | None = None,
    residual_rms_before: NDArray[np.float64] | None = None,
    rows_outside: int | None = None,
) -> str:
    """Human summary of an alignment: matrix, angles, residuals, condition and warnings.

    Parameters
    ----------
    alignment : Alignment
        The calibration.
    rows_read, rows_skipped : int, optional
        Row counts of the file it was fitted on.
    residual_rms_before : numpy.ndarray, optional
        RMS of ``reference - sensor`` per component before correction, ``(3,)``, in the
        data's unit.
    rows_outside : int, optional
        Rows outside the sensor's own time span (resampled onto the reference's instants),
        counted apart from the missing or non-finite ones.

    Returns
    -------
    str
        Several lines, no trailing newline.
    """
    unit = alignment.unit
    pair = ""
    if alignment.sensor_name is not None or alignment.reference_name is not None:
        pair = f" of {alignment.sensor_name!r} to {alignment.reference_name!r}"
    lines = [
        f"Alignment{pair}: {alignment.model} model, method {alignment.method!r}, "
        f"{_DIRECTIONS[alignment.model]}"
        + ("" if alignment.current_name is None else " + k · current"),
    ]
    if alignment.reference_kind in ("attitude", "gyroscope"):
        lines.append(f"  the reference: {_reference_line(alignment)}")
    noise = _noise_line(alignment)
    if noise is not None:
        lines.append(noise)
    outliers = alignment.n_outliers if alignment.loss is not None else None
    aside = "" if outliers is None else f", {outliers} set aside as outliers"
    if rows_read is not None:
        skipped = "" if not rows_skipped else f", {rows_skipped} skipped (missing or non-finite)"
        if rows_outside:
            skipped += f", {rows_outside} outside the sensor's time span"
        # Huber keeps its outliers at a small weight, Tukey at none: the rows used are the
        # others either way, so that the two losses count alike.
        used = rows_read - (rows_skipped or 0) - (rows_outside or 0) - (outliers or 0)
        lines.append(f"  rows: {rows_read} read, {used} used{aside}{skipped}")
    else:
        used = alignment.n_samples
        if outliers is not None and alignment.loss != "tukey":
            used -= outliers
        lines.append(f"  samples used: {used}{aside}")
    stderr = alignment.stderr
    matrix_stderr = stderr if alignment.model in ("linear", "affine") else None
    lines.append("  matrix H" + (" (± standard error)" if matrix_stderr is not None else "") + ":")
    lines += _matrix_lines(alignment.matrix, matrix_stderr)
    if alignment.model == "affine":
        offset = ", ".join(f"{value:+.4f}" for value in alignment.offset)
        offset_error = ""
        if stderr is not None:
            offset_error = " ± (" + ", ".join(f"{value:.2g}" for value in stderr[9:12]) + ")"
        lines.append(f"  offset: ({offset}){offset_error} {unit}")
    lines += _interference_lines(alignment, stderr)
    angles = np.rad2deg(alignment.euler)
    names = ("alpha", "beta", "gamma")
    angle_text = ", ".join(
        f"{name} {value:+.5f}°" for name, value in zip(names, angles, strict=True)
    )
    if alignment.model == "rotation" and stderr is not None:
        errors = np.rad2deg(stderr)
        angle_text = ", ".join(
            f"{name} {value:+.5f}° ± {error:.1e}°"
            for name, value, error in zip(names, angles, errors, strict=True)
        )
    qualifier = "" if alignment.model == "rotation" else " (of the nearest rotation)"
    lines.append(f"  Euler angles Rz·Ry·Rx{qualifier}: {angle_text}")
    if residual_rms_before is not None:
        before = ", ".join(f"{value:.4g}" for value in residual_rms_before)
        lines.append(f"  RMS reference − sensor before: ({before}) {unit}")
    after = ", ".join(f"{value:.4g}" for value in alignment.residual_rms)
    if alignment.reference_kind == "gyroscope":
        # The residual of dm/dt = -ω × m, not of a field: per second, and no field to judge it by.
        lines.append(f"  RMS residual of the field's rate of change: ({after}) {unit}/s")
    else:
        lines.append(f"  RMS reference − corrected after: ({after}) {unit}")
    fit_line = _goodness_line(alignment)
    if fit_line is not None:
        lines.append(fit_line)
    lines += advice_lines(alignment)
    lines.append(_covariance_line(alignment))
    coverage = ""
    if alignment.excitation_ratio is not None:
        coverage = f"; coverage {alignment.excitation_ratio:.3f} (least-seen ÷ best-seen direction)"
    lines.append(
        f"  excitation condition number: {alignment.condition_number:.3g} (1 is ideal){coverage}"
    )
    if alignment.loss is not None:
        weight = "no weight" if alignment.loss == "tukey" else "a reduced weight"
        lines.append(
            f"  robust {alignment.loss} fit: {alignment.n_outliers} samples judged outliers "
            f"and set aside (given {weight})"
        )
    for warning in alignment.warnings:
        lines.append(f"  warning: {warning}")
    return "\n".join(lines)


def reference_summary(
    fit: BodyAlignment,
    description: str | None = None,
    *,
    rows_read: int | None = None,
    rows_skipped: int | None = None,
) -> str:
    """Human summary of a magnetometer aligned to an attitude, a gyroscope or a magnetometer.

    The alignment's own summary (:func:`alignment_summary`), then what was fitted with it:
    the Earth's field (magnitude, dip, direction), the gyroscope's bias, the delay, each with
    its standard error from the joint covariance.

    Parameters
    ----------
    fit : BodyAlignment
        The result of :func:`magalign.fit_to_attitude`, :func:`magalign.fit_to_gyroscope` or
        :func:`magalign.estimators.references.fit_to_reference`.
    description : str, optional
        One line of what the reference is (``Reference.describe()``).
    rows_read, rows_skipped : int, optional
        Row counts of the file it was fitted on.

    Returns
    -------
    str
        Several lines, no trailing newline.
    """
    unit = fit.alignment.unit
    if description is None:
        name = fit.alignment.reference_name
        description = f"the {fit.reference}" + ("" if name is None else f" {name!r}")
    lines = [f"Reference: {description}"]
    if fit.intrinsic is not None:
        lines.append(intrinsic_summary(fit.intrinsic))
    lines.append(alignment_summary(fit.alignment, rows_read=rows_read, rows_skipped=rows_skipped))
    names = fit.parameter_names
    stderr = fit.stderr

    def error(name: str, scale: float = 1.0) -> str:
        if stderr is None or name not in names:
            return ""
        return f" ± {scale * stderr[names.index(name)]:.2g}"

    if fit.field is not None:
        east, north, up = fit.field
        lines.append(
            f"  Earth's field ({fit.field_source}): east {east:.6g}{error('field_east')}, "
            f"north {north:.6g}{error('field_north')}, up {up:.6g}{error('field_up')} {unit}"
        )
        if fit.field_covariance is not None:
            lines.append(
                f"    magnitude {fit.magnitude:.6g} ± {fit.magnitude_stderr:.2g} {unit}, dip "
                f"{fit.dip_degrees:+.3f}° ± {fit.dip_stderr_degrees:.2g}°, direction "
                f"{fit.declination_degrees:+.2f}° ± {fit.declination_stderr_degrees:.2g}° east "
                "of the world's north"
            )
        else:
            lines.append(
                f"    magnitude {fit.magnitude:.6g} {unit}, dip {fit.dip_degrees:+.3f}°, "
                f"direction {fit.declination_degrees:+.2f}° east of the world's north"
            )
    if fit.magnetometer_offset is not None:
        axes = ", ".join(
            f"{value:+.5g}{error(name)}"
            for value, name in zip(fit.magnetometer_offset, OFFSET_NAMES, strict=True)
        )
        lines.append(
            f"  magnetometer offset (fitted with the rotation, not in the calibration): ({axes}) "
            f"{unit}"
        )
    if fit.gyro_bias is not None:
        axes = ", ".join(
            f"{axis} {np.degrees(value):+.4f}{error(name, float(np.degrees(1.0)))}"
            for axis, value, name in zip("xyz", fit.gyro_bias, GYRO_BIAS_NAMES, strict=True)
        )
        lines.append(f"  gyroscope bias: {axes} °/s")
    if fit.delay_seconds is not None:
        delay_error = fit.delay_stderr_seconds
        shown = "" if delay_error is None else f" ± {1e3 * delay_error:.2g}"
        rate = "" if fit.rate_hz is None else f" at {fit.rate_hz:.6g} Hz"
        lines.append(
            f"  delay of the magnetometer: {1e3 * fit.delay_seconds:+.4g}{shown} ms{rate} "
            "(its row taken that long after the reference's; negative: it lags)"
        )
    if fit.reference != "magnetometer":
        residual = ", ".join(f"{value:.4g}" for value in fit.residual_rms)
        lines.append(
            f"  joint fit: {fit.n_samples} samples, residual RMS ({residual}) "
            f"{fit.residual_unit}; standard errors: {fit.covariance_kind}"
            + ("" if fit.converged else "; NOT CONVERGED")
        )
    for warning in fit.warnings:
        lines.append(f"  warning: {warning}")
    return "\n".join(lines)


def intrinsic_summary(intrinsic: Intrinsic) -> str:
    """Human summary of one sensor's intrinsic calibration."""
    target = (
        "unit magnitude" if intrinsic.field is None else f"{intrinsic.field:g} {intrinsic.unit}"
    )
    offset = ", ".join(f"{value:+.3f}" for value in intrinsic.offset)
    removed = "offset" if intrinsic.current_name is None else "offset - k · current"
    lines = [
        f"Intrinsic calibration: {intrinsic.model} model, calibrated = M @ (raw - {removed}), "
        f"to {target}",
        f"  samples used: {intrinsic.n_samples}; converged: {intrinsic.converged} "
        f"after {intrinsic.iterations} iteration(s)",
        f"  offset: ({offset}) {intrinsic.unit}",
        "  matrix M:",
        *_matrix_lines(intrinsic.matrix, None),
        f"  relative spread of the calibrated magnitude: {intrinsic.magnitude_spread:.3e}",
        f"  coverage of the sphere of directions: {intrinsic.coverage:.0%}",
        f"  condition number: {intrinsic.condition_number:.3g}",
        _covariance_line(intrinsic),
        *_interference_lines(intrinsic, intrinsic.stderr),
    ]
    lines += [f"  warning: {warning}" for warning in intrinsic.warnings]
    return "\n".join(lines)


def array_summary(
    calibration: ArrayCalibration,
    *,
    rows_read: int | None = None,
    rows_skipped: int | None = None,
) -> str:
    """Per-sensor table of an array calibration: offsets, gains, spread, coverage, angles."""
    lines = [
        f"Array calibration: {len(calibration.sensors)} sensors, reference "
        f"{calibration.reference!r}"
    ]
    if rows_read is not None:
        skipped = "" if not rows_skipped else f", {rows_skipped} skipped (missing or non-finite)"
        lines.append(f"  rows: {rows_read} read{skipped}")
    gains = {
        name: np.linalg.svd(calibration.intrinsics[name].matrix)[1] for name in calibration.sensors
    }
    unit_magnitude = calibration.intrinsics[calibration.reference].field is None
    # Calibrated to unit magnitude, M's gains are 1/|B| (2e-5 per nT): shown beside their
    # median, so that a sensor's difference from the others reads in its leading digits.
    scale = float(np.median(np.concatenate(list(gains.values())))) if unit_magnitude else 1.0
    if not scale > 0.0:
        scale = 1.0
    rows = [
        [
            "sensor",
            "model",
            f"offset x, y, z ({calibration.unit})",
            "gains ÷ median" if unit_magnitude else "gains",
            "spread",
            "cover",
            "alignment α, β, γ (°)",
            "± (°)",
        ]
    ]
    for name in calibration.sensors:
        intrinsic = calibration.intrinsics[name]
        offset = ", ".join(f"{value:+.2f}" for value in intrinsic.offset)
        gain = ", ".join(f"{value / scale:.5f}" for value in gains[name])
        if name == calibration.reference:
            angles, error = "reference", ""
        else:
            alignment = calibration.alignments[name]
            angles = ", ".join(f"{value:+.4f}" for value in np.rad2deg(alignment.euler))
            # Only a rotation's parameters are angles; a matrix's errors are no degrees.
            degrees = alignment.euler_stderr_degrees
            error = "" if degrees is None else f"{degrees.max():.1e}"
            if alignment.model != "rotation":
                angles += " *"
        rows.append(
            [
                name,
                intrinsic.model,
                offset,
                gain,
                f"{intrinsic.magnitude_spread:.2e}",
                f"{intrinsic.coverage:.0%}",
                angles,
                error,
            ]
        )
    widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
    # Names and models to the left, numbers to the right, each column as wide as its widest cell.
    table = [
        "  "
        + "  ".join(
            cell.ljust(width) if column < 2 else cell.rjust(width)
            for column, (cell, width) in enumerate(zip(row, widths, strict=True))
        ).rstrip()
        for row in rows
    ]
    lines += [table[0], "  " + "-" * (sum(widths) + 2 * (len(widths) - 1)), *table[1:]]
    warnings = [
        f"  warning ({name}): {text}"
        for name in calibration.sensors
        for text in calibration.intrinsics[name].warnings
    ]
    warnings += [
        f"  warning ({name}): {text}"
        for name, alignment in calibration.alignments.items()
        for text in alignment.warnings
    ]
    loss = calibration.intrinsics[calibration.reference].loss
    if loss is not None:
        counts = []
        for name in calibration.sensors:
            count = f"{name} {calibration.intrinsics[name].n_outliers}"
            if name in calibration.alignments:
                count += f"/{calibration.alignments[name].n_outliers}"
            counts.append(count)
        lines.append(
            f"  robust {loss} fit: samples judged outliers (intrinsic/alignment): "
            + ", ".join(counts)
        )
    parts: list[Alignment | Intrinsic] = [*calibration.intrinsics.values()]
    parts += calibration.alignments.values()
    kinds = sorted({part.covariance_kind for part in parts})
    lines.append(
        "  standard errors: "
        + "; ".join(kinds)
        + (
            " (residuals correlated in time)"
            if any(k.startswith("jackknife") for k in kinds)
            else ""
        )
    )
    gain_note = (
        f"gains are the singular values of M over their median, {scale:.4g} per "
        f"{calibration.unit} (calibrated to unit magnitude: no field given)"
        if unit_magnitude
        else "gains are the singular values of M"
    )
    lines.append(
        "  spread: relative spread of the calibrated magnitude (0 for readings on a sphere); "
        "cover: share of the sphere of directions the recording visited"
    )
    lines.append(
        f"  {gain_note}"
        + (
            "; * angles of the rotation nearest to a fitted matrix (its errors are the "
            "matrix entries', shown by `magalign info --output json`)"
            if any(part.model != "rotation" for part in calibration.alignments.values())
            else ""
        )
    )
    return "\n".join(lines + warnings)


def simulation_truth_summary(document: Mapping[str, Any]) -> str:
    """Human summary of the truth of a simulated recording (``magalign simulate --truth``).

    Raises
    ------
    ValueError
        For a document whose fields are missing or malformed.
    """
    fields = Fields(document)
    reference = fields.typed("reference", str)
    sensors = fields.required("sensors")
    if not isinstance(sensors, Mapping):
        raise ValueError("Simulation truth field 'sensors' must be an object.")
    noise = document.get("noise")
    lines = [
        f"Simulated recording: reference {reference!r}, {len(sensors)} other sensor(s)"
        + ("" if noise is None else f", noise {noise} nT per component"),
    ]
    for name, truth in sensors.items():
        part = Fields(truth if isinstance(truth, Mapping) else {})
        matrix = part.array("matrix", (3, 3))
        offset = part.array("offset", (3,))
        angles = ", ".join(f"{value:+.5f}°" for value in np.rad2deg(matrix_to_euler(matrix)))
        lines.append(f"  {name}: reference = H @ {name} + offset; Euler angles {angles}")
        lines += _matrix_lines(matrix, None)
        lines.append("    offset: (" + ", ".join(f"{value:+.4f}" for value in offset) + ") nT")
    return "\n".join(lines)


def write_html(path: Any, data: Any, calibration: Any, **options: Any) -> str:
    """Write one self-contained HTML report; see :func:`magalign.html.page.write_html`.

    Imported on first use, so that the text summaries do not load the page's code.
    """
    from magalign.html.page import write_html as write_page

    return write_page(path, data, calibration, **options)


# Each result's summary() is the text above (magalign.calibration._text).
register_summary("Alignment", alignment_summary)
register_summary("Intrinsic", intrinsic_summary)
register_summary("ArrayCalibration", array_summary)
register_summary("BodyAlignment", reference_summary)
