"""The ``magalign`` command line.

Results go to standard output, errors to standard error as one line. Exit codes: 0 success,
2 bad input or usage, 1 a fit that failed on valid input. User errors never print a traceback.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence

from magalign._version import __version__
from magalign.errors import CalibrationWarning, FitError

__all__ = ["main"]

EXIT_OK, EXIT_FIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

DESCRIPTION = """\
magalign calibrates arrays of three-axis magnetometers: it estimates the misalignment between
sensors (reference ≈ H @ sensor + offset) from a recording of the array turned in a uniform
field, and corrects the data."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line and exit with code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number of at least 1, got {value}")
    return value


def _noise(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of nT, got {text!r}") from None
    if not value >= 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite noise >= 0 nT, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The parser of every sub-command."""
    from magalign import demo

    parser = _Parser(prog="magalign", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"magalign {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    run = commands.add_parser(
        "demo",
        help="reproduce the paper's experiment (Table 1, Figure 3) and compare with least squares",
        description=(
            "Simulate the paper's §3 experiment (Table 1's misalignment, a sensor pair turned "
            "over the sphere in a 50,000 nT field), estimate the matrix with the paper's method "
            "and with direct least squares, print the comparison and write table1.csv, "
            "table1.md, figure3.png and the calibrations into the output folder."
        ),
    )
    run.add_argument(
        "--out", default="magalign-demo", metavar="DIR", help="output folder (default: %(default)s)"
    )
    run.add_argument(
        "--noise",
        type=_noise,
        default=demo.DEFAULT_NOISE,
        metavar="NT",
        help="noise standard deviation per component and sensor, nT (default: %(default)s)",
    )
    run.add_argument(
        "--samples",
        type=_positive_int,
        default=demo.DEFAULT_SAMPLES,
        metavar="N",
        help="number of orientations (default: %(default)s)",
    )
    run.add_argument(
        "--seed",
        type=int,
        default=demo.DEFAULT_SEED,
        metavar="S",
        help="random seed (default: %(default)s)",
    )
    run.set_defaults(handler=_run_demo)
    _add_simulate(commands)
    _add_fit(commands)
    _add_apply(commands)
    _add_info(commands)
    return parser


def _euler_triplet(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected three angles A,B,G, got {text!r}")
    return values  # type: ignore[return-value]


def _location(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(
            f"expected LAT,LON,ALT (degrees, degrees, metres), got {text!r}"
        )
    return values  # type: ignore[return-value]


def _column_mapping(text: str) -> tuple[str, tuple[str, str, str]]:
    from magalign.io.columns import parse_sensor_option

    try:
        return parse_sensor_option(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _add_data_options(command: argparse.ArgumentParser) -> None:
    command.add_argument(
        "--columns",
        action="append",
        type=_column_mapping,
        default=[],
        metavar="NAME=X,Y,Z",
        help="give a sensor's three columns explicitly (repeatable), e.g. s1=bx1,by1,bz1; "
        "otherwise sensors are found by name: NAME_x, NAME_y, NAME_z (or NAMEx, NAME.x)",
    )
    command.add_argument(
        "--skip-rows",
        type=int,
        default=0,
        metavar="N",
        help="lines before the header row to skip (default: 0)",
    )
    command.add_argument("--quiet", action="store_true", help="no progress line on standard error")


def _add_simulate(commands: argparse._SubParsersAction) -> None:
    from magalign import demo

    command = commands.add_parser(
        "simulate",
        help="write a simulated recording of sensors turned in a uniform field, and its truth",
        description=(
            "Simulate K sensors mounted together and turned through N orientations over the "
            "sphere in a 50,000 nT field; sensor s1 is the reference, the others misaligned. "
            "The recording is written with columns t, s1_x, s1_y, s1_z, s2_x, ... in nT, and "
            "the true misalignments as JSON."
        ),
    )
    command.add_argument("-o", "--out", required=True, metavar="FILE", help=".csv or .parquet")
    command.add_argument("--truth", metavar="FILE.json", help="write the truth here")
    command.add_argument(
        "--samples",
        type=_positive_int,
        default=demo.DEFAULT_SAMPLES,
        metavar="N",
        help="number of orientations (default: %(default)s)",
    )
    command.add_argument(
        "--sensors",
        type=_positive_int,
        default=2,
        metavar="K",
        help="number of sensors, at least 2 (default: %(default)s)",
    )
    given = command.add_mutually_exclusive_group()
    given.add_argument(
        "--misalignment-euler",
        type=_euler_triplet,
        metavar="A,B,G",
        help="Euler angles Rz·Ry·Rx of every other sensor, radians (degrees with --degrees); "
        "default: random turns of up to 1° per axis",
    )
    given.add_argument(
        "--misalignment-matrix",
        metavar="FILE",
        help="a 3x3 matrix H (reference = H @ sensor) as JSON [[...], [...], [...]] or CSV",
    )
    command.add_argument("--degrees", action="store_true", help="the Euler angles are degrees")
    command.add_argument(
        "--noise",
        type=_noise,
        default=demo.DEFAULT_NOISE,
        metavar="NT",
        help="noise per component and sensor, nT (default: %(default)s)",
    )
    command.add_argument("--seed", type=int, default=0, metavar="S", help="random seed")
    command.add_argument(
        "--rate",
        type=float,
        default=100.0,
        metavar="HZ",
        help="sample rate of the time column t (default: %(default)s Hz)",
    )
    command.add_argument("--force", action="store_true", help="replace existing output files")
    command.set_defaults(handler=_run_simulate)


def _add_fit(commands: argparse._SubParsersAction) -> None:
    from magalign.align import METHODS, MODELS

    command = commands.add_parser(
        "fit",
        help="estimate the alignment of a sensor to a reference sensor from a recording",
        description=(
            "Fit reference ≈ H @ sensor (+ offset) to two sensors of a CSV or Parquet "
            "recording of the array turned in a uniform field, streaming the file; print a "
            "summary and write the calibration as JSON."
        ),
    )
    command.add_argument("data", metavar="DATA", help="recording (.csv or .parquet)")
    command.add_argument(
        "--reference", metavar="NAME", help="reference sensor (with --array: the first found)"
    )
    command.add_argument("--sensor", metavar="NAME", help="sensor to align (not with --array)")
    command.add_argument(
        "--array",
        action="store_true",
        help="calibrate every sensor found from raw readings (intrinsic calibration, then "
        "alignment to the reference); reads the recording into memory",
    )
    command.add_argument(
        "--intrinsic",
        choices=("sphere", "diagonal", "ellipsoid"),
        default="ellipsoid",
        help="with --array: model of each sensor's own errors (default: %(default)s)",
    )
    command.add_argument(
        "--field",
        type=float,
        metavar="NT",
        help="with --array: the local field magnitude in nT (in counts for --unit counts); "
        "default: calibrate to unit magnitude",
    )
    command.add_argument(
        "--location",
        type=_location,
        metavar="LAT,LON,ALT",
        help="with --array, instead of --field: the IGRF field magnitude at this place "
        "(degrees, degrees, metres) on --date; needs magalign[igrf]",
    )
    command.add_argument("--date", metavar="YYYY-MM-DD", help="the date for --location")
    command.add_argument(
        "--robust",
        choices=("huber", "tukey"),
        help="fit with a robust loss, so that spikes do not move the estimate; reports the "
        "outliers; reads the two sensors into memory",
    )
    command.add_argument(
        "--fit-delay",
        action="store_true",
        help="estimate a constant delay of the sensor behind the reference jointly with the "
        "alignment (rows must be evenly sampled at --rate); reads the two sensors into memory",
    )
    command.add_argument(
        "--time",
        metavar="COL",
        help="with --sensor-time: the reference's time column, seconds",
    )
    command.add_argument(
        "--sensor-time",
        metavar="COL",
        help="the sensor's own time column, seconds: its readings are resampled onto the "
        "reference's instants (--time) by cubic spline before the fit; rows outside the "
        "sensor's span are skipped and counted; reads the two sensors into memory",
    )
    command.add_argument(
        "--rate",
        type=float,
        default=1.0,
        metavar="HZ",
        help="sample rate for --fit-delay, to give the delay in seconds (default: %(default)s)",
    )
    command.add_argument(
        "--max-delay",
        type=float,
        default=5.0,
        metavar="N",
        help="largest delay --fit-delay searches, in samples (default: %(default)s)",
    )
    command.add_argument(
        "--model",
        choices=MODELS,
        default=None,
        help="linear (9 parameters), affine (12) or rotation (3); "
        "default: linear, or rotation with --array",
    )
    command.add_argument(
        "--method",
        choices=METHODS,
        default="lstsq",
        help="direct least squares, or the paper's squared-row estimator "
        "(linear model only); default: %(default)s",
    )
    command.add_argument(
        "--unit",
        default="nT",
        metavar="UNIT",
        help="unit of the sensor columns: nT, uT, mG, G, T or counts (default: %(default)s)",
    )
    command.add_argument(
        "-o", "--out", required=True, metavar="CAL.json", help="calibration file to write"
    )
    command.add_argument("--force", action="store_true", help="replace an existing CAL.json")
    command.add_argument(
        "--output",
        choices=("text", "json"),
        default="text",
        help="summary on standard output as text or JSON (default: text)",
    )
    _add_data_options(command)
    command.set_defaults(handler=_run_fit)


def _add_apply(commands: argparse._SubParsersAction) -> None:
    command = commands.add_parser(
        "apply",
        help="correct a recording into the reference frame with a calibration",
        description=(
            "Correct every row of the calibrated sensor into the reference sensor's frame, "
            "streaming the file: the sensor's columns are replaced under the same names, all "
            "other columns are written through unchanged, rows keep their count and order. "
            "The output is complete or absent: it is written to a temporary file and renamed."
        ),
    )
    command.add_argument("data", metavar="DATA", help="recording (.csv or .parquet)")
    command.add_argument("-c", "--calibration", required=True, metavar="CAL.json")
    command.add_argument(
        "-o",
        "--out",
        required=True,
        metavar="OUT",
        help="output file; .csv or .parquet by its extension",
    )
    command.add_argument("--force", action="store_true", help="replace an existing OUT")
    command.add_argument(
        "--unit", metavar="UNIT", help="unit of the data (default: the calibration's)"
    )
    command.add_argument(
        "--keep-original",
        action="store_true",
        help="keep the uncorrected values as <column>_uncorrected",
    )
    command.add_argument(
        "--drop-invalid",
        action="store_true",
        help="drop rows whose sensor values are missing or not finite "
        "(default: keep them, with the corrected values left missing)",
    )
    _add_data_options(command)
    command.set_defaults(handler=_run_apply)


def _add_info(commands: argparse._SubParsersAction) -> None:
    command = commands.add_parser("info", help="summarise a calibration file")
    command.add_argument("calibration", metavar="CAL.json")
    command.add_argument("--output", choices=("text", "json"), default="text")
    command.set_defaults(handler=_run_info)


def _refuse_existing(path: str, force: bool) -> None:
    from pathlib import Path

    if Path(path).is_dir():
        raise ValueError(f"Output {path!r} is a folder; give a file name.")
    if Path(path).exists() and not force:
        raise ValueError(f"Output {path!r} exists; pass --force to replace it.")


def _misalignment(arguments: argparse.Namespace) -> object:
    import json

    import numpy as np

    if arguments.misalignment_euler is not None:
        angles = np.asarray(arguments.misalignment_euler)
        return np.deg2rad(angles) if arguments.degrees else angles
    if arguments.misalignment_matrix is None:
        return None
    from pathlib import Path

    path = Path(arguments.misalignment_matrix)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ValueError(f"Cannot read {str(path)!r}: {error.strerror}.") from None
    try:
        matrix = np.array(json.loads(text), dtype=float)
    except (json.JSONDecodeError, TypeError, ValueError):
        try:
            matrix = np.loadtxt(path, delimiter=",", ndmin=2)
        except ValueError:
            raise ValueError(f"{str(path)!r} holds no 3x3 matrix (JSON or CSV).") from None
    if matrix.shape != (3, 3):
        raise ValueError(f"{str(path)!r} holds a matrix of shape {matrix.shape}, not (3, 3).")
    return matrix


def _run_simulate(arguments: argparse.Namespace) -> int:
    import json

    import numpy as np

    from magalign._atomic import require_folder, write_text_atomically
    from magalign.io.files import write_sensors
    from magalign.rotation import matrix_to_euler
    from magalign.simulation import simulate_sensors

    if arguments.sensors < 2:
        raise ValueError("`--sensors` must be at least 2: a reference and a sensor to align.")
    if not arguments.rate > 0.0:
        raise ValueError("`--rate` must be positive (samples per second).")
    # Check both outputs before writing either, so that a bad second one leaves nothing behind.
    for path in filter(None, (arguments.out, arguments.truth)):
        _refuse_existing(path, arguments.force)
        require_folder(path)
    simulation = simulate_sensors(
        arguments.samples,
        count=arguments.sensors,
        misalignment=_misalignment(arguments),
        noise=arguments.noise,
        rng=arguments.seed,
    )
    write_sensors(
        arguments.out,
        simulation.readings,
        extra={"t": np.arange(arguments.samples) / arguments.rate},
        force=arguments.force,
    )
    truth = {
        "type": "simulation_truth",
        "format_version": 1,
        "direction": "reference = matrix @ sensor + offset",
        "unit": "nT",
        "reference": simulation.reference,
        "field": simulation.truths[next(iter(simulation.truths))].field.tolist(),
        "noise": arguments.noise,
        "seed": arguments.seed,
        "sensors": {
            name: {
                "matrix": truth.matrix.tolist(),
                "offset": truth.offset.tolist(),
                "euler_degrees": np.rad2deg(matrix_to_euler(truth.matrix)).tolist(),
            }
            for name, truth in simulation.truths.items()
        },
    }
    if arguments.truth:
        write_text_atomically(arguments.truth, json.dumps(truth, indent=2) + "\n")
    print(
        f"wrote {arguments.out}: {arguments.samples} rows, sensors "
        + ", ".join(simulation.readings)
        + f" (reference {simulation.reference}), noise {arguments.noise:g} nT"
        + (f"; truth in {arguments.truth}" if arguments.truth else "")
    )
    return EXIT_OK


def _columns(arguments: argparse.Namespace) -> dict[str, tuple[str, str, str]] | None:
    return dict(arguments.columns) or None


def _run_fit(arguments: argparse.Namespace) -> int:
    import json

    from magalign._atomic import require_folder
    from magalign.calibration import save
    from magalign.io.files import fit_file
    from magalign.progress import ProgressLine
    from magalign.report import alignment_summary

    _refuse_existing(arguments.out, arguments.force)
    require_folder(arguments.out)  # before the fit, not after it
    if arguments.array:
        return _run_fit_array(arguments)
    if any(value is not None for value in (arguments.field, arguments.location, arguments.date)):
        raise ValueError("`--field`, `--location` and `--date` go with --array.")
    if arguments.sensor is None or arguments.reference is None:
        raise ValueError(
            "`fit` needs --reference and --sensor (or --array to calibrate every sensor)."
        )
    if arguments.robust or arguments.fit_delay or arguments.sensor_time or arguments.time:
        return _run_fit_in_memory(arguments)
    progress = ProgressLine("fit", enabled=not arguments.quiet)
    try:
        alignment, report = fit_file(
            arguments.data,
            reference=arguments.reference,
            sensor=arguments.sensor,
            model=arguments.model or "linear",
            method=arguments.method,
            unit=arguments.unit,
            columns=_columns(arguments),
            skip_rows=arguments.skip_rows,
            progress=progress,
        )
    finally:
        progress.close()
    save(alignment, arguments.out)
    if arguments.output == "json":
        document = alignment.to_dict()
        document["rows"] = {
            "read": report.rows_read,
            "used": report.rows_used,
            "skipped": report.rows_skipped,
        }
        document["residual_rms_before"] = report.residual_rms_before.tolist()
        print(json.dumps(document, indent=2))
    else:
        print(
            alignment_summary(
                alignment,
                rows_read=report.rows_read,
                rows_skipped=report.rows_skipped,
                residual_rms_before=report.residual_rms_before,
            )
        )
        print(f"wrote {arguments.out}")
    return EXIT_OK


def _time_columns(recording: object, names: list[str]) -> list[object]:
    """The named time columns of a recording as float64 arrays, seconds."""
    import numpy as np

    from magalign.io.tables import numeric_columns

    result = []
    for name in names:
        if name == recording.time_column:
            result.append(np.asarray(recording.time, dtype=np.float64))
        elif name in recording.others.column_names:
            result.append(numeric_columns(recording.others, [name])[:, 0])
        else:
            columns = [recording.time_column, *recording.others.column_names]
            found = ", ".join(str(column) for column in columns if column)
            raise ValueError(f"No time column {name!r} in the data; found {found}.")
    return result


def _run_fit_in_memory(arguments: argparse.Namespace) -> int:
    """``fit --robust``, ``--fit-delay``, ``--sensor-time``: the two sensors in memory."""
    import dataclasses
    import json

    import numpy as np

    from magalign.calibration import save
    from magalign.io.recording import read_sensors
    from magalign.report import alignment_summary

    if arguments.robust and arguments.fit_delay:
        raise ValueError("Give --robust or --fit-delay, not both.")
    if arguments.fit_delay and arguments.sensor_time:
        raise ValueError("`--fit-delay` fits a constant lag on one time base; drop --sensor-time.")
    if arguments.method != "lstsq":
        raise ValueError("`--robust` and `--fit-delay` refit by least squares; drop --method.")
    if not arguments.rate > 0.0:
        raise ValueError("`--rate` must be positive (samples per second).")
    recording = read_sensors(
        arguments.data,
        sensors=_columns(arguments) or [arguments.reference, arguments.sensor],
        unit=arguments.unit,
        skip_rows=arguments.skip_rows,
    )
    if arguments.reference == arguments.sensor:
        raise ValueError("`--reference` and `--sensor` name the same sensor; name two.")
    reference = recording.sensors[arguments.reference]
    sensor = recording.sensors[arguments.sensor]
    if (arguments.time is None) != (arguments.sensor_time is None):
        raise ValueError("`--time` and `--sensor-time` go together: the two sensors' clocks.")
    if arguments.sensor_time is not None:
        from magalign.timing import resample

        clocks = _time_columns(recording, [arguments.time, arguments.sensor_time])
        # Onto the reference's instants; outside the sensor's span: NaN, skipped below.
        sensor = resample(clocks[1], sensor, clocks[0], outside="nan")
    valid = np.isfinite(reference).all(axis=1) & np.isfinite(sensor).all(axis=1)
    extra: dict[str, object] = {}
    if arguments.fit_delay:
        from magalign.timing import fit_delay

        if not valid.all():
            raise ValueError(
                f"`--fit-delay` needs evenly sampled rows; {int((~valid).sum())} have missing "
                "or non-finite values: fill or cut them first."
            )
        delay = fit_delay(
            reference,
            sensor,
            rate_hz=arguments.rate,
            model=arguments.model or "rotation",
            max_delay_samples=arguments.max_delay,
        )
        alignment = delay.alignment
        extra = {
            "delay_samples": delay.delay_samples,
            "delay_seconds": delay.delay_seconds,
            "delay_stderr_samples": delay.stderr_samples,
        }
        note = (
            f"  delay of the sensor: {delay.delay_samples:+.5f} ± {delay.stderr_samples:.1e} "
            f"samples ({delay.delay_seconds:+.3e} s at {arguments.rate:g} Hz); the calibration "
            "holds the alignment at that delay (apply does not shift rows)"
        )
    elif arguments.robust is None:
        from magalign.align import fit_alignment

        alignment = fit_alignment(
            reference[valid], sensor[valid], model=arguments.model or "linear"
        )
        note = f"  {arguments.sensor!r} resampled onto the instants of {arguments.reference!r}"
    else:
        from magalign.robust import fit_alignment_robust

        robust = fit_alignment_robust(
            reference[valid],
            sensor[valid],
            model=arguments.model or "linear",
            loss=arguments.robust,
        )
        alignment = robust.result
        extra = {"outliers": int(robust.outliers.sum()), "robust_iterations": robust.iterations}
        note = (
            f"  robust {arguments.robust} fit: {int(robust.outliers.sum())} samples judged "
            f"outliers, {robust.iterations} reweighted passes"
        )
    alignment = dataclasses.replace(
        alignment,
        unit=recording.field_unit,
        reference_name=arguments.reference,
        sensor_name=arguments.sensor,
    )
    save(alignment, arguments.out)
    skipped = int((~valid).sum())
    if arguments.output == "json":
        document = alignment.to_dict()
        document["rows"] = {"read": len(valid), "used": int(valid.sum()), "skipped": skipped}
        document.update(extra)
        print(json.dumps(document, indent=2))
    else:
        print(alignment_summary(alignment, rows_read=len(valid), rows_skipped=skipped))
        print(note)
        print(f"wrote {arguments.out}")
    return EXIT_OK


def _run_fit_array(arguments: argparse.Namespace) -> int:
    import json

    import numpy as np

    from magalign.array import fit_array
    from magalign.calibration import save
    from magalign.io.recording import read_sensors
    from magalign.report import array_summary

    if arguments.sensor is not None:
        raise ValueError("`--sensor` does not go with --array, which calibrates every sensor.")
    if arguments.method != "lstsq":
        raise ValueError("`--array` aligns by least squares only; drop --method.")
    recording = read_sensors(
        arguments.data,
        sensors=_columns(arguments),
        unit=arguments.unit,
        skip_rows=arguments.skip_rows,
    )
    names = list(recording.sensors)
    if len(names) < 2:
        raise ValueError(
            f"`--array` needs two or more sensors; found {', '.join(names) or 'none'}."
        )
    reference = arguments.reference or names[0]
    field = arguments.field
    if arguments.location is not None or arguments.date is not None:
        from magalign.geomagnetic import field_magnitude

        if field is not None:
            raise ValueError("Give either --field or --location with --date, not both.")
        if arguments.location is None or arguments.date is None:
            raise ValueError("`--location` and `--date` go together.")
        if recording.field_unit == "counts":
            raise ValueError("A field from --location is in nT; it cannot scale data in counts.")
        field = field_magnitude(*arguments.location, arguments.date)
        print(f"IGRF field magnitude at {arguments.location} on {arguments.date}: {field:.1f} nT")
    valid = np.logical_and.reduce(
        [np.isfinite(values).all(axis=1) for values in recording.sensors.values()]
    )
    readings = {name: values[valid] for name, values in recording.sensors.items()}
    calibration = fit_array(
        readings,
        reference=reference,
        field=field,
        intrinsic=arguments.intrinsic,
        alignment=arguments.model or "rotation",
        unit=recording.field_unit,
    )
    save(calibration, arguments.out)
    skipped = int(np.count_nonzero(~valid))
    if arguments.output == "json":
        document = calibration.to_dict()
        document["rows"] = {"read": len(valid), "used": int(valid.sum()), "skipped": skipped}
        print(json.dumps(document, indent=2))
    else:
        print(array_summary(calibration, rows_read=len(valid), rows_skipped=skipped))
        print(f"wrote {arguments.out}")
    return EXIT_OK


def _run_apply(arguments: argparse.Namespace) -> int:
    from magalign.array import ArrayCalibration
    from magalign.calibration import Alignment, load
    from magalign.io.files import apply_file
    from magalign.progress import ProgressLine

    calibration = load(arguments.calibration)
    if not isinstance(calibration, Alignment | ArrayCalibration):
        raise ValueError(
            f"{arguments.calibration!r} holds a {calibration.TYPE!r}, which apply cannot use."
        )
    progress = ProgressLine("apply", enabled=not arguments.quiet)
    try:
        report = apply_file(
            arguments.data,
            calibration,
            arguments.out,
            unit=arguments.unit,
            columns=_columns(arguments),
            skip_rows=arguments.skip_rows,
            keep_original=arguments.keep_original,
            drop_invalid=arguments.drop_invalid,
            force=arguments.force,
            progress=progress,
        )
    finally:
        progress.close()
    invalid = ""
    if report.rows_invalid:
        fate = "dropped" if arguments.drop_invalid else "kept with missing corrected values"
        invalid = f"; {report.rows_invalid} rows with missing or non-finite values {fate}"
    if isinstance(calibration, ArrayCalibration):
        what = f"sensors {', '.join(calibration.sensors)} corrected into the frame of " + repr(
            calibration.reference
        )
    else:
        what = (
            f"sensor {calibration.sensor_name!r} corrected into the frame of "
            f"{calibration.reference_name!r}"
        )
    print(
        f"wrote {arguments.out}: {report.rows_written} of {report.rows_read} rows, {what}{invalid}"
    )
    return EXIT_OK


def _run_info(arguments: argparse.Namespace) -> int:
    import json

    from magalign.array import ArrayCalibration
    from magalign.calibration import Alignment, load
    from magalign.report import alignment_summary, array_summary, intrinsic_summary

    calibration = load(arguments.calibration)
    if arguments.output == "json":
        print(json.dumps(calibration.to_dict(), indent=2))
        return EXIT_OK
    print(
        f"{arguments.calibration}: {calibration.TYPE}, format version {calibration.FORMAT_VERSION}"
    )
    if isinstance(calibration, ArrayCalibration):
        print(array_summary(calibration))
    elif isinstance(calibration, Alignment):
        print(alignment_summary(calibration))
    else:
        print(intrinsic_summary(calibration))
    return EXIT_OK


def _run_demo(arguments: argparse.Namespace) -> int:
    from magalign.demo import run_demo

    run_demo(arguments.out, noise=arguments.noise, samples=arguments.samples, seed=arguments.seed)
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit code.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 success, 1 a fit that failed, 2 bad input or usage.
    """
    parser = build_parser()
    arguments = parser.parse_args(argv)
    if arguments.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CalibrationWarning)
            code = arguments.handler(arguments)
        # Each warning once, as one line: the summary on standard output carries them too.
        for message in dict.fromkeys(str(warning.message) for warning in caught):
            print(f"magalign: warning: {message}", file=sys.stderr)
        return code
    except FitError as error:
        print(f"magalign: fit failed: {error}", file=sys.stderr)
        return EXIT_FIT_FAILED
    except ValueError as error:
        print(f"magalign: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as error:
        where = f" {error.filename!r}" if error.filename else ""
        print(f"magalign: error:{where} {error.strerror or error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("magalign: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
