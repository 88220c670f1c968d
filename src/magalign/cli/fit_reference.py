"""``magalign fit --attitude`` and ``--gyro``: a magnetometer aligned to a body or a gyroscope.

The reference is not another magnetometer but an attitude with the Earth's field
(``--attitude COLUMNS`` with ``--field-vector``, ``--location``/``--date`` or
``--fit-field``) or a gyroscope's angular rate (``--gyro COLUMNS``), built as a
:class:`magalign.estimators.references.Reference` and fitted by
:func:`~magalign.estimators.references.fit_to_reference`. The columns are read into memory (a
calibration turn of minutes is some megabytes). Rows with a value missing are left out and
counted; a fit that needs neighbouring rows (a delay, a gyroscope's field rate) uses the
longest run of complete rows, and says which.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import write_text_atomically
from magalign.attitude import ATTITUDE_CONVENTIONS, FRAMES
from magalign.calibration.body import BodyAlignment
from magalign.cli.common import (
    EXIT_OK,
    RATE_TOLERANCE,
    columns_of,
    east_north_up,
    table_options,
)
from magalign.errors import DegenerateDataError
from magalign.estimators.gravity import DipCheck, check_dip
from magalign.estimators.gyroscope_reference import GYRO_UNITS
from magalign.estimators.references import (
    AttitudeReference,
    GyroscopeReference,
    Reference,
    fit_to_reference,
)
from magalign.io.delayed import find_time_column
from magalign.io.recording import read_sensors
from magalign.io.tables import numeric_columns, open_table
from magalign.progress import ProgressLine
from magalign.report import reference_summary

__all__ = ["add_reference_options", "requested", "run_reference_fit"]

# The time column's steps may differ from their median by this fraction before the rows are
# not evenly sampled (a delay and a field's rate need a rate).
_EVEN_STEP_TOLERANCE = 0.01


def _column_list(text: str) -> tuple[str, ...]:
    names = tuple(part.strip() for part in text.split(","))
    if not all(names) or len(names) not in (3, 4):
        raise argparse.ArgumentTypeError(
            f"expected three or four column names separated by commas, got {text!r}"
        )
    return names


def add_reference_options(command: argparse.ArgumentParser) -> None:
    """The options of a reference that is not a magnetometer."""
    command.add_argument(
        "--attitude",
        type=_column_list,
        metavar="COLUMNS",
        help="align --sensor to the body whose attitude these columns hold (body to world): "
        "a quaternion qw,qx,qy,qz (see --attitude-convention) or roll,pitch,yaw; the "
        "reference is the Earth's field seen through it (--field-vector, --location with "
        "--date, or --fit-field)",
    )
    command.add_argument(
        "--attitude-convention",
        choices=ATTITUDE_CONVENTIONS,
        help="with --attitude: wxyz or xyzw (a quaternion, scalar first or last), rpy-deg or "
        "rpy-rad (roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll)); default: wxyz for four "
        "columns, rpy-deg for three",
    )
    command.add_argument(
        "--attitude-frame",
        choices=FRAMES,
        help="with --attitude: the world frame the attitude rotates into, ENU (east, north, up) "
        "or NED (north, east, down: the autopilots'); default: ENU",
    )
    command.add_argument(
        "--field-vector",
        type=east_north_up,
        metavar="E,N,U",
        help="with --attitude: the Earth's field as east, north, up, in --unit",
    )
    command.add_argument(
        "--fit-field",
        action="store_true",
        help="with --attitude: fit the Earth's field jointly with the alignment (its magnitude, "
        "dip and direction are reported with their errors)",
    )
    command.add_argument(
        "--gyro",
        type=_column_list,
        metavar="GX,GY,GZ",
        help="align --sensor to the gyroscope of these columns, from the field's rate of change "
        "while the sensor turns (no attitude or field needed; --rate or --time gives the rate)",
    )
    command.add_argument(
        "--gyro-unit",
        choices=GYRO_UNITS,
        help="with --gyro: the rates' unit, rad/s or deg/s (default: rad/s)",
    )
    command.add_argument(
        "--accel",
        type=_column_list,
        metavar="AX,AY,AZ",
        help="with --attitude or --gyro: an accelerometer's columns, for a check of the fit: "
        "held still in several orientations the field's dip below the horizon is the same in "
        "every rest; its spread is printed with and without the alignment (needs the rows' "
        "rate: --rate or the time column)",
    )
    command.add_argument(
        "--no-gyro-offset",
        action="store_true",
        help="with --gyro: do not fit the magnetometer's offset (for readings already "
        "calibrated; default: fit it, since an offset left in turns the rotation)",
    )
    command.add_argument(
        "--gyro-cutoff",
        type=float,
        metavar="HZ",
        help="with --gyro: the low-pass filter's cutoff applied to every term of the rate "
        "equation (default: a fraction of the rate); below the pattern of an upsampled "
        "magnetometer (a 100 Hz sensor in a faster stream)",
    )
    command.add_argument(
        "--no-gyro-bias",
        action="store_true",
        help="with --gyro: do not fit the gyroscope's bias (default: fit it)",
    )


def requested(arguments: argparse.Namespace) -> bool:
    """Whether the reference is an attitude or a gyroscope."""
    return bool(getattr(arguments, "attitude", None) or getattr(arguments, "gyro", None))


def check_reference_options(arguments: argparse.Namespace) -> None:
    """Refuse what does not go with an attitude or a gyroscope, before the file is read."""
    if arguments.sensor is None:
        raise ValueError("Name the magnetometer to align with --sensor NAME.")
    if arguments.attitude is not None:
        given = [
            name
            for name, value in (
                ("--field-vector", arguments.field_vector),
                ("--fit-field", arguments.fit_field),
                ("--location", arguments.location),
            )
            if value
        ]
        if not given:
            raise ValueError(
                "`--attitude` needs the Earth's field: --field-vector E,N,U, --location "
                "LAT,LON,ALT with --date, or --fit-field."
            )
        if arguments.field_vector is not None and len(given) > 1:
            raise ValueError(f"Give the field one way: {' or '.join(given)}, not both.")
        if arguments.location is not None and arguments.date is None:
            raise ValueError("`--location` and `--date` go together.")
        if arguments.field is not None and not arguments.fit_field:
            raise ValueError(
                "`--field` with --attitude is the magnitude a --fit-field of a linear or "
                "affine model keeps; give the field itself with --field-vector E,N,U."
            )
        convention = arguments.attitude_convention
        if convention in ("wxyz", "xyzw") and len(arguments.attitude) != 4:
            raise ValueError(f"A quaternion ({convention}) has four columns; --attitude has 3.")
        if convention in ("rpy-deg", "rpy-rad") and len(arguments.attitude) != 3:
            raise ValueError(f"Roll, pitch, yaw ({convention}) are three columns, not four.")
    if arguments.accel is not None and len(arguments.accel) != 3:
        raise ValueError("`--accel` names three columns, the specific force along x, y, z.")
    if arguments.gyro is not None and len(arguments.gyro) != 3:
        raise ValueError("`--gyro` names three columns, the rates about x, y, z.")
    if arguments.gyro is not None and arguments.model not in (None, "rotation"):
        raise ValueError("A gyroscope aligns a rotation only: drop --model or give rotation.")


def run_reference_fit(arguments: argparse.Namespace, unit: str, progress: ProgressLine) -> int:
    """Read the columns, fit the magnetometer to the reference, write and print the result."""
    reference_columns = tuple(arguments.attitude or arguments.gyro)
    accel_columns = tuple(arguments.accel or ())
    options = table_options(arguments)
    with open_table(arguments.data, **options) as table:
        names = table.column_names
    # The time column as --fit-delay finds it (--time, or t, time, time_s, timestamp).
    recording = read_sensors(
        arguments.data,
        sensors=[arguments.sensor],
        columns=columns_of(arguments),
        unit=unit,
        time=find_time_column(names, arguments.time, arguments.data),
        **options,
    )
    magnetometer = recording.sensors[arguments.sensor]
    wanted = reference_columns + accel_columns
    missing = [name for name in wanted if name not in recording.others.column_names]
    if missing:
        raise ValueError(
            f"No column {missing[0]!r} in {arguments.data!r} for the reference (columns: "
            f"{', '.join(recording.others.column_names) or 'none besides the sensor'})."
        )
    values = numeric_columns(recording.others, wanted)
    complete = np.all(np.isfinite(magnetometer), axis=1) & np.all(np.isfinite(values), axis=1)
    values, accelerometer = values[:, : len(reference_columns)], values[:, len(reference_columns) :]
    neighbours = bool(arguments.fit_delay or arguments.gyro)
    rows, note = _rows_used(complete, neighbours or bool(accel_columns))
    progress.expect(int(complete.size))
    rate = _rate(arguments, recording.time, rows) if neighbours or accel_columns else None
    reference = _reference(arguments, values[rows], reference_columns)
    fit_options: dict[str, Any] = {}
    if arguments.gyro is not None:
        fit_options["fit_delay"] = bool(arguments.fit_delay)
        fit_options["fit_offset"] = not arguments.no_gyro_offset
        if arguments.gyro_cutoff is not None:
            fit_options["cutoff_hz"] = arguments.gyro_cutoff
        if arguments.max_delay is not None:
            fit_options["max_delay_samples"] = arguments.max_delay
    else:
        if arguments.fit_delay and arguments.max_delay is not None:
            fit_options["max_delay_samples"] = arguments.max_delay
        if arguments.method is not None:
            fit_options["method"] = arguments.method
    fit = fit_to_reference(
        magnetometer[rows],
        reference,
        rate_hz=rate if neighbours else None,
        model=arguments.model,
        unit=unit,
        sensor_name=arguments.sensor,
        **fit_options,
    )
    progress(int(complete.size))
    alignment = fit.alignment  # it says what its reference was (BodyAlignment)
    write_text_atomically(arguments.out, alignment.to_json(), replace=arguments.force)
    if arguments.report:
        from magalign.cli.report import write_report

        write_report(arguments.report, arguments.data, alignment, arguments)
    skipped = int(complete.size - np.count_nonzero(rows))
    dip = None
    if accel_columns:
        assert rate is not None  # _rate refuses a recording without one
        dip = _dip_check(magnetometer[rows], accelerometer[rows], rate, fit)
    if arguments.output == "json":
        document = alignment.to_dict()
        document["rows"] = {
            "read": int(complete.size),
            "used": int(np.count_nonzero(rows)),
            "skipped": skipped,
        }
        document["reference"] = _reference_document(fit, reference)
        if dip is not None:
            document["dip_check"] = _dip_document(dip)
        print(json.dumps(document, indent=2))
    else:
        summary = reference_summary(
            fit, reference.describe(), rows_read=int(complete.size), rows_skipped=skipped
        )
        print(summary)
        if note:
            print(f"  {note}")
        if dip is not None:
            print(f"  check: {dip if isinstance(dip, str) else dip.summary()}")
        print(f"wrote {arguments.out}")
    return EXIT_OK


def _dip_check(
    magnetometer: NDArray[np.float64],
    accelerometer: NDArray[np.float64],
    rate: float,
    fit: BodyAlignment,
) -> DipCheck | str:
    """The dip at the accelerometer's rests, or why there is none to check (too few rests)."""
    try:
        return check_dip(magnetometer, accelerometer, rate_hz=rate, alignment=fit)
    except (ValueError, DegenerateDataError) as error:  # the fit stands; the check says why not
        return f"no dip check: {error}"


def _dip_document(dip: DipCheck | str) -> dict[str, Any]:
    """What ``--output json`` says of the dip check."""
    if isinstance(dip, str):
        return {"rests": 0, "note": dip}
    return {
        "rests": dip.rests,
        "dip_degrees": [float(value) for value in dip.dip_degrees],
        "stderr_degrees": [float(value) for value in dip.stderr_degrees],
        "spread_degrees": dip.spread_degrees,
        "spread_without_alignment_degrees": dip.raw_spread_degrees,
        "p_value": dip.p_value,
        "summary": dip.summary(),
    }


def _rows_used(complete: NDArray[np.bool_], neighbours: bool) -> tuple[NDArray[np.bool_], str]:
    """The rows to fit: every complete one, or the longest run of them where order matters."""
    if not np.any(complete):
        raise ValueError("No row has every value of the sensor and the reference.")
    if not neighbours or bool(np.all(complete)):
        return complete, ""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], complete.astype(np.int8), [0]])))
    starts, stops = edges[0::2], edges[1::2]
    best = int(np.argmax(stops - starts))
    rows = np.zeros_like(complete)
    rows[starts[best] : stops[best]] = True
    note = (
        f"rows {starts[best]}-{stops[best] - 1} used: the longest run without a missing value "
        f"({starts.size} runs; the fit needs neighbouring rows)"
    )
    return rows, note


def _rate(
    arguments: argparse.Namespace, time: NDArray[Any] | None, rows: NDArray[np.bool_]
) -> float:
    """The rows' sampling rate, Hz: ``--rate``, else the time column's, checked for evenness."""
    if time is None or not np.issubdtype(np.asarray(time).dtype, np.number):
        if arguments.rate is None:
            raise ValueError(
                "The fit needs the sampling rate: give --rate HZ, or name a time column in "
                "seconds with --time COL."
            )
        return float(arguments.rate)
    steps = np.diff(np.asarray(time, dtype=np.float64)[rows])
    median = float(np.median(steps)) if steps.size else float("nan")
    if not median > 0.0:
        raise ValueError("The time column does not increase: give --rate HZ instead.")
    uneven = np.abs(steps - median) > _EVEN_STEP_TOLERANCE * median
    if np.any(uneven):
        raise ValueError(
            f"The rows are not evenly sampled: {np.count_nonzero(uneven)} steps of the time "
            f"column differ from its median {median:.6g} s by more than 1%; resample them "
            "first (magalign.resample)."
        )
    measured = 1.0 / median
    if arguments.rate is not None and abs(arguments.rate - measured) > RATE_TOLERANCE * measured:
        raise ValueError(
            f"`--rate` {arguments.rate:g} Hz disagrees with the time column, which gives "
            f"{measured:.6g} Hz; drop --rate."
        )
    return measured if arguments.rate is None else float(arguments.rate)


def _reference(
    arguments: argparse.Namespace, values: NDArray[np.float64], columns: tuple[str, ...]
) -> Reference:
    name = ",".join(columns)
    if arguments.gyro is not None:
        return GyroscopeReference(
            values,
            unit=arguments.gyro_unit or "rad/s",
            fit_bias=not arguments.no_gyro_bias,
            name=name,
        )
    convention = arguments.attitude_convention or ("wxyz" if len(columns) == 4 else "rpy-deg")
    field: Any = arguments.field_vector
    if arguments.fit_field:
        field = "fit"
    return AttitudeReference(
        values,
        convention=convention,
        frame=arguments.attitude_frame or "ENU",
        field=field,
        location=arguments.location,
        date=arguments.date,
        field_magnitude=arguments.field,
        name=name,
    )


def _reference_document(fit: BodyAlignment, reference: Reference) -> dict[str, Any]:
    """What ``--output json`` says of the reference and of what was fitted with it."""

    def listed(value: NDArray[np.float64] | None) -> list[float] | None:
        return None if value is None else [float(number) for number in np.ravel(value)]

    stderr = fit.stderr
    return {
        "kind": reference.kind,
        "description": reference.describe(),
        "parameter_names": list(fit.parameter_names),
        "parameters": listed(fit.parameters),
        "stderr": listed(stderr),
        "covariance_kind": fit.covariance_kind,
        "field": listed(fit.field),
        "field_source": fit.field_source,
        "field_magnitude": None if fit.field is None else fit.magnitude,
        "dip_degrees": None if fit.field is None else fit.dip_degrees,
        "gyro_bias": listed(fit.gyro_bias),
        "delay_seconds": fit.delay_seconds,
        "delay_stderr_seconds": fit.delay_stderr_seconds,
        "residual_rms": listed(fit.residual_rms),
        "residual_unit": fit.residual_unit,
        "warnings": list(fit.warnings),
    }
