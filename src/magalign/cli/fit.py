"""``magalign fit``: a calibration from a recording, streamed in constant memory on every path.

One command, seven ways to fit, each streaming the file through the same estimators as the
Python API:

- the alignment of ``--sensor`` to ``--reference`` (the default): one pass;
- ``--current COL``: the same, with the interference of a current column (rows with the
  current missing skipped and counted); with ``--robust`` too, and with ``--intrinsic`` (one
  sensor's own calibration), not yet with the other paths below;
- ``--robust LOSS``: reweighted passes that set spikes aside;
- ``--time T --sensor-time T``: the sensor resampled onto the reference's instants on the fly;
- ``--fit-delay``: a constant delay of the sensor, jointly with the alignment;
- ``--array``: every sensor's intrinsic calibration, and its alignment to the reference;
- ``--sensor NAME --intrinsic MODEL`` (no ``--reference``): one sensor's own calibration.

Which options go with which path is declared once (:data:`_OWNED`, :data:`_CONFLICTS`), and
checked before the file is read. Every path fits in the unit of the data (``--unit``) and
records it; no flag changes the model or the unit behind the user's back: the defaults are
the ones ``--help`` states.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import check_outputs, write_text_atomically
from magalign._validation import as_unit
from magalign.calibration.alignment import Alignment
from magalign.calibration.document import CalibrationDocument
from magalign.cli.cluster import (
    ClusterSource,
    add_cluster_options,
    cluster_source,
    requested,
)
from magalign.cli.common import (
    EXIT_OK,
    RATE_TOLERANCE,
    add_data_options,
    choices_help,
    columns_of,
    location,
    progress_line,
    table_options,
)
from magalign.cli.fit_reference import (
    add_reference_options,
    check_reference_options,
    run_reference_fit,
)
from magalign.cli.fit_reference import requested as reference_requested
from magalign.estimators.alignment import fit_alignment_robust_source, fit_alignment_source
from magalign.estimators.array import DEFAULT_ARRAY_ALIGNMENT_MODEL, fit_array_source
from magalign.estimators.delay import fit_delay_source
from magalign.estimators.intrinsic import fit_intrinsic_robust_source, fit_intrinsic_source
from magalign.io.columns import find_sensors, list_columns
from magalign.io.datasets import input_files
from magalign.io.files import fit_file, fit_source, sensor_source
from magalign.io.logs import log_kind
from magalign.io.sources import FileSource
from magalign.io.tables import open_table, use_streaming_memory_pool
from magalign.models import (
    ALIGNMENT_MODELS,
    DEFAULT_ALIGNMENT_MODEL,
    DEFAULT_INTRINSIC_MODEL,
    DEFAULT_METHOD,
    INTRINSIC_MODELS,
    METHODS,
    ROBUST_LOSSES,
)
from magalign.progress import ProgressLine, expected_rows
from magalign.reductions.engine import NoHints, reduce
from magalign.reductions.sources import DEFAULT_CHUNK_ROWS, Chunk, ChunkSource
from magalign.report import alignment_summary, array_summary, intrinsic_summary
from magalign.resample import ResampledSource
from magalign.units import scale_between

__all__ = ["add_parser", "run"]

_MODEL_CHOICES = {
    "linear": "a general 3x3 matrix, 9 parameters (the paper's)",
    "affine": "the matrix and an offset, 12",
    "rotation": "a rotation, 3 (sensors already calibrated)",
}
_METHOD_CHOICES = {
    "tls": "errors in variables, both sensors noisy, their noise ratio measured from the "
    "rows' own differences where they are in time order (else equal; see --exact)",
    "lstsq": "direct least squares, the sensor taken as exact",
    "quadratic": "the paper's squared-row estimator (Eq. 5-8, linear model only)",
}
_EXACT_CHOICES = {
    "sensor": "the sensor has no noise (the fit is least squares)",
    "reference": "the reference has no noise (an optical attitude, a survey fluxgate: the "
    "fit is the reverse regression)",
}
# The noise ratio σ_sensor / σ_reference that each --exact declares.
_EXACT_RATIOS = {"sensor": 0.0, "reference": math.inf}
_INTRINSIC_CHOICES = {
    "ellipsoid": "offset and a symmetric matrix (gains, non-orthogonality, soft iron), 9",
    "diagonal": "offset and three gains, 6",
    "sphere": "offset and one gain, 4",
}
_LOSS_CHOICES = {
    "huber": "down-weights large residuals",
    "tukey": "gives gross outliers no weight at all",
}
_DEFAULT_MAX_DELAY = 5.0

# Options that only one path of `fit` uses, with the flag that chooses the path. `one_sensor`
# (see _DERIVED) is --intrinsic without --array: one sensor's own calibration.
_OWNED = (
    (("field", "location", "date"), ("array", "intrinsic", "attitude")),
    (("rate", "max_delay"), ("fit_delay", "gyro")),
    (("field_vector", "fit_field", "attitude_convention", "attitude_frame"), ("attitude",)),
    (("accel",), ("attitude", "gyro")),
    (("gyro_unit", "no_gyro_bias", "no_gyro_offset", "gyro_cutoff"), ("gyro",)),
    (("every", "half_life", "forgetting"), ("follow",)),
)
_ONE_SENSOR = "`--intrinsic` without --array calibrates --sensor on its own"
# Pairs of options that exclude each other, and why, in the order they are checked.
_CONFLICTS = (
    *(
        (first, second, f"`--{first}` aligns to {what}; {why}")
        for first, what in (("attitude", "a body's attitude"), ("gyro", "a gyroscope"))
        for second, why in (
            ("reference", "drop --reference (the magnetometer to align is --sensor)."),
            ("gyro", "give --attitude or --gyro, not both."),
            ("array", "drop --array (it calibrates every sensor to one of them)."),
            ("intrinsic", "calibrate the sensor first (`fit --intrinsic`, `apply`), then align."),
            ("robust", "--robust does not go with it yet."),
            ("current", "--current does not go with it yet."),
            ("sensor_time", "put the rows on one clock first (magalign.resample)."),
            ("cluster", "its columns are read into memory here; drop --workers or --scheduler."),
            ("exact", "drop --exact."),
            ("unordered", "drop --unordered: its fit needs rows in time order."),
            ("follow", "--follow does not go with it yet."),
            ("report", "the HTML report shows a magnetometer or an attitude; drop --report."),
        )
        if first != second and (first, second) != ("attitude", "report")
    ),
    ("array", "sensor", "`--sensor` does not go with --array, which calibrates every sensor."),
    ("array", "method", "`--array` aligns by the default method only; drop --method."),
    ("array", "exact", "`--exact` does not go with --array; drop it."),
    ("array", "fit_delay", "`--fit-delay` does not go with --array."),
    ("array", "sensor_time", "`--time` and `--sensor-time` do not go with --array."),
    ("robust", "fit_delay", "Give --robust or --fit-delay, not both."),
    ("array", "current", "`--current` is fitted with one sensor's alignment, not --array yet."),
    ("fit_delay", "current", "`--current` does not go with --fit-delay yet; drop one."),
    (
        "sensor_time",
        "current",
        "`--current` does not go with --sensor-time yet (the current is not resampled).",
    ),
    (
        "fit_delay",
        "sensor_time",
        "`--fit-delay` fits a constant lag on one time base; drop --sensor-time.",
    ),
    ("fit_delay", "exact", "`--exact` does not go with --fit-delay; drop it."),
    (
        "cluster",
        "fit_delay",
        "`--fit-delay` needs neighbouring rows in one process; drop --workers or --scheduler "
        "(the file streams here in constant memory).",
    ),
    (
        "cluster",
        "sensor_time",
        "`--sensor-time` resamples neighbouring rows in one process; drop --workers or "
        "--scheduler (the file streams here in constant memory).",
    ),
    (
        "fit_delay",
        "unordered",
        "`--fit-delay` needs rows in time order; drop --unordered.",
    ),
    (
        "sensor_time",
        "unordered",
        "`--sensor-time` resamples rows in time order; drop --unordered.",
    ),
    (
        "one_sensor",
        "reference",
        f"{_ONE_SENSOR}: drop --reference (or give --array to calibrate every sensor and "
        "align it to the reference).",
    ),
    ("one_sensor", "model", f"{_ONE_SENSOR}; --model is an alignment's: drop it."),
    ("one_sensor", "method", f"{_ONE_SENSOR}; --method is an alignment's: drop it."),
    ("one_sensor", "exact", f"{_ONE_SENSOR}; --exact is an alignment's: drop it."),
    ("one_sensor", "fit_delay", f"{_ONE_SENSOR}; `--fit-delay` needs a reference: drop it."),
    ("one_sensor", "time", f"{_ONE_SENSOR}; `--time` needs a reference: drop it."),
    ("one_sensor", "sensor_time", f"{_ONE_SENSOR}; `--sensor-time` needs a reference: drop it."),
)
# An option counts as given when it differs from this (None or False otherwise).
_UNSET = {"method": DEFAULT_METHOD}
# Options that no flag sets, given by the flags that choose a path.
_DERIVED = {
    "one_sensor": lambda arguments: bool(arguments.intrinsic and not arguments.array),
    "cluster": requested,  # --workers or --scheduler (magalign.cli.cluster)
}


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_parser(commands: Any) -> None:
    """Add the ``fit`` command."""
    command = commands.add_parser(
        "fit",
        help="estimate the alignment of a sensor to a reference (or calibrate a whole array)",
        description=(
            "Fit reference ≈ H @ sensor (+ offset) to two sensors of a CSV or Parquet "
            "recording of the array turned in a uniform field; or, with --array, calibrate "
            "every sensor from raw readings. Every path streams the file in constant memory. "
            "The calibration is made and recorded in the unit of the data (--unit); a summary "
            "is printed and the calibration written as JSON."
        ),
    )
    command.add_argument(
        "data", metavar="DATA", help="recording (.csv or .parquet); - with --follow: standard input"
    )
    command.add_argument(
        "--reference", metavar="NAME", help="reference sensor (with --array: the first found)"
    )
    command.add_argument(
        "--sensor",
        metavar="NAME",
        help="sensor to align (or, with --intrinsic and no --reference, to calibrate on its own; "
        "not with --array)",
    )
    command.add_argument(
        "--model",
        choices=ALIGNMENT_MODELS,
        help=choices_help(
            "alignment model",
            _MODEL_CHOICES,
            f"{DEFAULT_ALIGNMENT_MODEL}, or {DEFAULT_ARRAY_ALIGNMENT_MODEL} with --array",
        ),
    )
    command.add_argument(
        "--method",
        choices=METHODS,
        help=choices_help("estimation method", _METHOD_CHOICES, DEFAULT_METHOD),
    )
    command.add_argument(
        "--exact",
        choices=tuple(_EXACT_CHOICES),
        help=choices_help(
            "with --method tls: declare one side free of noise instead of measuring the ratio",
            _EXACT_CHOICES,
        ),
    )
    command.add_argument(
        "--unit",
        default="nT",
        metavar="UNIT",
        help="unit of the sensor columns: nT, uT, mG, G, T or counts; the calibration is made "
        "and recorded in it (default: %(default)s)",
    )
    command.add_argument(
        "--robust",
        choices=ROBUST_LOSSES,
        help=choices_help(
            "fit with a robust loss, so that spikes do not move the estimate, and report the "
            "outliers",
            _LOSS_CHOICES,
        ),
    )
    command.add_argument(
        "--time",
        metavar="COL",
        help="with --sensor-time: the reference's time column, seconds (with --fit-delay or "
        "--gyro: the rows' time, for their rate)",
    )
    command.add_argument(
        "--sensor-time",
        metavar="COL",
        help="the sensor's own time column, seconds: its readings are resampled onto the "
        "reference's instants (--time) by cubic spline before the fit; rows outside the "
        "sensor's span are skipped and counted",
    )
    command.add_argument(
        "--current",
        metavar="COL",
        help="a column of motor current (or throttle, e.g. current or throttle in a drone "
        "log's table): fit its interference k as well, reference ≈ H @ sensor + offset + "
        "k · current, per axis with its standard error (models linear and affine, methods "
        "lstsq and tls); with --sensor S --intrinsic MODEL, the one compass's own "
        "calibrated = M @ (raw - offset - k · current); not with --array, --fit-delay or "
        "--sensor-time; rows with a missing current are skipped and counted",
    )
    command.add_argument(
        "--unordered",
        action="store_true",
        help="the rows are not in time order (gathered from several recordings, or sorted "
        "by something else): the standard errors take the residuals as independent and the "
        "sensors' noise is not measured from their differences (default: rows in time "
        "order, their residuals tested for correlation in time)",
    )
    command.add_argument(
        "--fit-delay",
        action="store_true",
        help="estimate a constant delay of the sensor behind the reference jointly with the "
        "alignment (of --model), and store it in the calibration for apply; rows must be "
        "evenly sampled (their rate from --rate or the time column)",
    )
    command.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="with --fit-delay or --gyro: the sample rate, to give the delay in seconds "
        "(default: from the time column, --time or one named t, time, time_s or timestamp: "
        "one over the median interval; without either the delay is given in samples only)",
    )
    command.add_argument(
        "--max-delay",
        type=float,
        metavar="N",
        help=f"with --fit-delay: the largest delay searched, in samples "
        f"(default: {_DEFAULT_MAX_DELAY:g})",
    )
    command.add_argument(
        "--array",
        action="store_true",
        help="calibrate every sensor found from raw readings (intrinsic calibration, then "
        "alignment to the reference)",
    )
    command.add_argument(
        "--intrinsic",
        choices=INTRINSIC_MODELS,
        help=choices_help(
            "model of each sensor's own errors, with --array; without it, --sensor's own "
            "calibration, no reference",
            _INTRINSIC_CHOICES,
        )
        + f" (with --array, default: {DEFAULT_INTRINSIC_MODEL}; without it, required)",
    )
    command.add_argument(
        "--field",
        type=float,
        metavar="NT",
        help="with --array or --intrinsic: the local field magnitude in nT (in counts for "
        "--unit counts); default: for a drone log with GPS fixes, the IGRF field at its first "
        "fix (needs magalign[igrf]), else calibrate to unit magnitude; with --attitude "
        "--fit-field and a linear or affine model, the magnitude kept while the field's "
        "direction is fitted",
    )
    command.add_argument(
        "--location",
        type=location,
        metavar="LAT,LON,ALT",
        help="with --array or --intrinsic, instead of --field: the IGRF field magnitude at this "
        "place (degrees, degrees, metres) on --date; with --attitude, the IGRF field vector "
        "there; needs magalign[igrf]",
    )
    command.add_argument("--date", metavar="YYYY-MM-DD", help="the date for --location")
    command.add_argument(
        "-o", "--out", required=True, metavar="CAL.json", help="calibration file to write"
    )
    command.add_argument("--force", action="store_true", help="replace an existing CAL.json")
    command.add_argument(
        "--report",
        metavar="FILE",
        help="also write an HTML page of the calibration against the recording "
        "(as `magalign report`); --force replaces it too",
    )
    command.add_argument(
        "--output",
        choices=("text", "json"),
        default="text",
        help="what standard output gets: text, a summary; json, the calibration and the rows "
        "read (default: text)",
    )
    command.add_argument(
        "--follow",
        action="store_true",
        help="DATA is - (standard input): fit the rows of a CSV stream as they arrive, print "
        "the estimate and its coverage every --every seconds on standard error, and write the "
        "calibration at the end of the input or Ctrl-C (docs/online.md)",
    )
    command.add_argument(
        "--every",
        type=float,
        metavar="SECONDS",
        help="with --follow: seconds between two progress lines (default: 1)",
    )
    command.add_argument(
        "--half-life",
        type=float,
        metavar="ROWS",
        help="with --follow: forget old rows exponentially, a row's weight halving every ROWS "
        "rows (default: every row counts alike)",
    )
    command.add_argument(
        "--forgetting",
        type=float,
        metavar="LAMBDA",
        help="with --follow: the same given as the factor per row, 0 < LAMBDA < 1 "
        "(1 - 1/N keeps about the last N rows)",
    )
    add_reference_options(command)
    add_cluster_options(command)
    add_data_options(command)
    command.set_defaults(handler=run)


def _noise_ratio(arguments: argparse.Namespace) -> float | None:
    """The noise ratio ``--exact`` declares; None: measured."""
    return None if arguments.exact is None else _EXACT_RATIOS[arguments.exact]


def _given(arguments: argparse.Namespace, name: str) -> bool:
    if name in _DERIVED:
        return _DERIVED[name](arguments)
    value = getattr(arguments, name)
    return value not in (None, False, _UNSET.get(name))


def _check_options(arguments: argparse.Namespace) -> None:
    """Refuse options that do not go with the chosen path, before anything is read."""
    if arguments.fit_delay and arguments.method not in (None, "lstsq"):
        # The delay's profile is least squares' (magalign.estimators.delay), whatever the default.
        raise ValueError("`--fit-delay` refits by least squares; drop --method.")
    for first, second, message in _CONFLICTS:
        if _given(arguments, first) and _given(arguments, second):
            raise ValueError(message)
    for names, owners in _OWNED:
        if not any(_given(arguments, owner) for owner in owners) and any(
            _given(arguments, name) for name in names
        ):
            flags = [f"`{_flag(name)}`" for name in names]
            listed = ", ".join(flags[:-1]) + f" and {flags[-1]}"
            raise ValueError(f"{listed} go with {' or '.join(map(_flag, owners))}.")
    if _given(arguments, "one_sensor") and arguments.sensor is None:
        raise ValueError(f"{_ONE_SENSOR}: name it with --sensor NAME.")
    if (
        not arguments.array
        and not arguments.intrinsic
        and not reference_requested(arguments)
        and (arguments.sensor is None or arguments.reference is None)
    ):
        raise ValueError(
            "`fit` needs --reference and --sensor (or --array to calibrate every sensor)."
        )
    if not arguments.fit_delay and (arguments.time is None) != (arguments.sensor_time is None):
        raise ValueError("`--time` and `--sensor-time` go together: the two sensors' clocks.")
    if arguments.rate is not None and not arguments.rate > 0.0:
        raise ValueError("`--rate` must be positive (samples per second).")


def run(arguments: argparse.Namespace) -> int:
    """Fit by the path the options choose, write the calibration, print the summary."""
    if arguments.follow:
        if reference_requested(arguments):
            raise ValueError("`--attitude` and `--gyro` do not go with --follow yet.")
        from magalign.cli.follow import run_follow

        return run_follow(arguments)
    # Before the fit, not after it; never the recording (magalign._atomic: the output contract).
    outputs = [arguments.out] + ([arguments.report] if arguments.report else [])
    check_outputs(outputs, inputs=input_files(arguments.data), force=arguments.force)
    _check_options(arguments)
    if reference_requested(arguments):
        check_reference_options(arguments)
    use_streaming_memory_pool()  # this process's pyarrow pool: the leanest for streaming
    unit = as_unit(arguments.unit)
    progress = progress_line("fit", arguments)
    progress.expect(expected_rows(arguments.data))
    try:
        if reference_requested(arguments):
            return run_reference_fit(arguments, unit, progress)
        if arguments.array:
            return _fit_array(arguments, unit, progress)
        if arguments.intrinsic:
            return _fit_intrinsic(arguments, unit, progress)
        if arguments.fit_delay:
            return _fit_delay(arguments, unit, progress)
        if arguments.robust or arguments.sensor_time or arguments.current:
            return _fit_streamed(arguments, unit, progress)
        return _fit_alignment(arguments, unit, progress)
    finally:
        progress.close()


def _save(calibration: CalibrationDocument, arguments: argparse.Namespace) -> None:
    """Write the calibration to ``--out``; an existing one (even new) only with ``--force``."""
    write_text_atomically(arguments.out, calibration.to_json(), replace=arguments.force)
    if arguments.report:
        from magalign.cli.report import write_report

        write_report(arguments.report, arguments.data, calibration, arguments)


def _print_document(document: dict[str, Any], rows: tuple[int, int, int], **extra: Any) -> None:
    read, used, skipped = rows
    document["rows"] = {"read": read, "used": used, "skipped": skipped}
    document.update(extra)
    print(json.dumps(document, indent=2))


def _fit_alignment(arguments: argparse.Namespace, unit: str, progress: ProgressLine) -> int:
    """The plain path: one pass of the alignment moments (on a cluster, where the rows are)."""
    options: dict[str, Any] = {
        "model": arguments.model or DEFAULT_ALIGNMENT_MODEL,
        "method": arguments.method or DEFAULT_METHOD,
        "noise_ratio": _noise_ratio(arguments),
        "unit": unit,
        "time_ordered": not arguments.unordered,
    }
    if requested(arguments):  # the same pass where the rows are (magalign.cli.cluster)
        with _pair_source(arguments, progress) as source:
            alignment, report = fit_source(
                source,
                reference_name=arguments.reference,
                sensor_name=arguments.sensor,
                **options,
            )
    else:
        alignment, report = fit_file(
            arguments.data,
            reference=arguments.reference,
            sensor=arguments.sensor,
            columns=columns_of(arguments),
            **table_options(arguments),
            progress=progress,
            **options,
        )
    _save(alignment, arguments)
    rows = (report.rows_read, report.rows_used, report.rows_skipped)
    if arguments.output == "json":
        before = report.residual_rms_before.tolist()
        _print_document(alignment.to_dict(), rows, residual_rms_before=before)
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


def _pair_source(
    arguments: argparse.Namespace, progress: ProgressLine, **options: Any
) -> FileSource | ClusterSource:
    single: dict[str, str] = {}
    if arguments.sensor_time is not None:
        single = {"time": arguments.time, "sensor_time": arguments.sensor_time}
    if arguments.current is not None:
        single["current"] = arguments.current
    file = sensor_source(
        arguments.data,
        {"reference": arguments.reference, "sensor": arguments.sensor},
        columns=columns_of(arguments),
        single=single or None,
        **table_options(arguments),
        progress=progress,
        **options,
    )
    return cluster_source(file, arguments)  # the file itself without --workers or --scheduler


def _fit_streamed(arguments: argparse.Namespace, unit: str, progress: ProgressLine) -> int:
    """``--robust``, ``--sensor-time``, ``--current``: several passes, resampled rows, a current."""
    options: dict[str, Any] = {
        "model": arguments.model or DEFAULT_ALIGNMENT_MODEL,
        "method": arguments.method or DEFAULT_METHOD,
        "noise_ratio": _noise_ratio(arguments),
        "unit": unit,
        "reference_name": arguments.reference,
        "sensor_name": arguments.sensor,
        "time_ordered": not arguments.unordered,
    }
    if arguments.current is not None:
        options.update(current=True, current_name=arguments.current)
    notes: list[str] = []
    extra: dict[str, Any] = {}
    with _pair_source(arguments, progress) as file:
        source: ChunkSource = file
        resampled = None
        if arguments.sensor_time is not None:
            resampled = ResampledSource(file)
            source = resampled
            notes.append(
                f"  {arguments.sensor!r} resampled onto the instants of {arguments.reference!r}"
            )
        if arguments.robust:
            robust = fit_alignment_robust_source(source, loss=arguments.robust, **options)
            alignment: Alignment = robust.result
            extra = {"outliers": robust.n_outliers, "robust_iterations": robust.iterations}
            notes.append(f"  {robust.iterations} reweighted passes")
        else:
            alignment = fit_alignment_source(source, **options)
        before = _difference_rms(source)
    outside = 0 if resampled is None else resampled.rows_outside
    skipped = file.rows_skipped + outside
    rows = (file.rows_read, file.rows_used - outside, skipped)
    _save(alignment, arguments)
    if arguments.output == "json":
        if outside:
            extra["rows_outside_sensor_time"] = outside
        _print_document(alignment.to_dict(), rows, residual_rms_before=before.tolist(), **extra)
    else:
        print(
            alignment_summary(
                alignment,
                rows_read=file.rows_read,
                rows_skipped=file.rows_skipped,
                rows_outside=outside,
                residual_rms_before=before,
            )
        )
        for note in notes:
            print(note)
        print(f"wrote {arguments.out}")
    return EXIT_OK


def _difference_rms(source: ChunkSource) -> NDArray[np.float64]:
    """RMS of ``reference - sensor`` per component over a source's rows, ``(3,)``.

    The misalignment before the fit, as the plain path reports it; one more pass (on a
    cluster, where the partitions are: :func:`magalign.reductions.engine.reduce`).
    """
    total = reduce(_SquaredDifference.of_chunk, source, chunk_rows=DEFAULT_CHUNK_ROWS)
    if total is None:
        return np.zeros(3)
    return np.sqrt(total.sums / max(total.count, 1))


@dataclasses.dataclass(frozen=True)
class _SquaredDifference(NoHints):
    """Sums of ``(reference - sensor)**2`` per component ``(3,)`` over ``count`` rows."""

    sums: NDArray[np.float64]
    count: int

    @classmethod
    def of_chunk(cls, chunk: Chunk) -> _SquaredDifference:
        difference = chunk["reference"] - chunk["sensor"]
        return cls(np.sum(np.square(difference), axis=0), chunk.rows)

    def merge(self, other: _SquaredDifference) -> _SquaredDifference:
        return _SquaredDifference(self.sums + other.sums, self.count + other.count)


def _fit_delay(arguments: argparse.Namespace, unit: str, progress: ProgressLine) -> int:
    """``--fit-delay``: the delay and the alignment at it, from passes over windows of rows."""
    rate = _delay_rate(arguments)
    # Runs of rows missing at the start and end (a log's later compass begins after the first
    # one) are skipped and counted: the rows between keep their rate. A gap between is refused.
    with _pair_source(
        arguments, progress, refuse_missing="`--fit-delay` needs evenly sampled rows"
    ) as file:
        delay = fit_delay_source(
            file,
            rate_hz=1.0 if rate is None else rate,  # without a rate: samples only, below
            model=arguments.model or DEFAULT_ALIGNMENT_MODEL,
            max_delay_samples=(
                _DEFAULT_MAX_DELAY if arguments.max_delay is None else arguments.max_delay
            ),
            unit=unit,
            reference_name=arguments.reference,
            sensor_name=arguments.sensor,
        )
    # The calibration holds the delay, for apply to shift the sensor by (its rate: None unknown).
    alignment = dataclasses.replace(
        delay.alignment,
        delay_samples=delay.delay_samples,
        delay_stderr_samples=delay.stderr_samples,
        delay_rate_hz=rate,
    )
    _save(alignment, arguments)
    rows = (file.rows_read, file.rows_used, file.rows_skipped)
    if arguments.output == "json":
        _print_document(
            alignment.to_dict(),
            rows,
            delay_seconds=alignment.delay_seconds,
            delay_stderr_kind=delay.stderr_kind,
            native_rate_hz=None if rate is None else delay.native_rate_hz,
            repeated_fraction=delay.repeated_fraction,
            interpolated_fraction=delay.interpolated_fraction,
            rows_skipped_at_start=file.rows_at_start,
            rows_skipped_at_end=file.rows_at_end,
        )
    else:
        print(
            alignment_summary(alignment, rows_read=file.rows_read, rows_skipped=file.rows_skipped)
        )
        if file.rows_skipped:
            print(
                f"  skipped: {file.rows_at_start} rows at the start and {file.rows_at_end} at "
                "the end with a sensor's value missing (outside its span); the rows between "
                "are evenly sampled"
            )
        if rate is None:
            print(
                f"  delay of the sensor: {delay.delay_samples:+.4g} ± {delay.stderr_samples:.2g} "
                f"samples; give --rate HZ (or a time column, --time COL) for seconds "
                f"({delay.stderr_kind}; stream: {delay.repeated_fraction:.0%} repeated, "
                f"{delay.interpolated_fraction:.0%} interpolated rows)"
            )
            print("  the calibration holds the delay in samples: apply needs it in seconds")
        else:
            print(f"  {delay.summary()}")
            print(
                "  the calibration holds the alignment at that delay, and the delay: apply "
                "shifts the sensor by it (--no-delay: not)"
            )
        print(f"wrote {arguments.out}")
    return EXIT_OK


def _delay_rate(arguments: argparse.Namespace) -> float | None:
    """The rows' sampling rate, Hz: ``--rate``, checked against the time column; None: unknown."""
    from magalign.io.delayed import find_time_column, sampling_rate

    options = table_options(arguments)
    with open_table(arguments.data, **options) as table:
        names = table.column_names
    column = find_time_column(names, arguments.time, arguments.data)
    if column is None:
        return None if arguments.rate is None else float(arguments.rate)
    measured = sampling_rate(arguments.data, column, **options)
    if arguments.rate is not None and abs(arguments.rate - measured) > RATE_TOLERANCE * measured:
        raise ValueError(
            f"`--rate` {arguments.rate:g} Hz disagrees with the time column {column!r}, which "
            f"gives {measured:.6g} Hz; drop --rate, or name another time column with --time."
        )
    return measured if arguments.rate is None else float(arguments.rate)


def _array_field(arguments: argparse.Namespace, unit: str) -> float | None:
    """The field magnitude in the unit of the data, from ``--field`` or IGRF."""
    field = arguments.field
    if arguments.location is not None or arguments.date is not None:
        if field is not None:
            raise ValueError("Give either --field or --location with --date, not both.")
        if arguments.location is None or arguments.date is None:
            raise ValueError("`--location` and `--date` go together.")
        if unit == "counts":
            raise ValueError("A field from --location is in nT; it cannot scale data in counts.")
        from magalign.geomagnetic import field_magnitude  # the optional extra magalign[igrf]

        latitude, longitude, altitude = arguments.location
        field = field_magnitude(latitude, longitude, altitude, arguments.date)
        # A note, not a result: standard output may be the JSON document (--output json).
        print(
            f"IGRF field magnitude at {arguments.location} on {arguments.date}: {field:.1f} nT",
            file=sys.stderr,
        )
    elif field is None and unit != "counts" and log_kind(arguments.data) is not None:
        field = _log_field(arguments.data)
    if field is None or unit == "counts":
        return None if field is None else float(field)
    return float(field) * scale_between("nT", unit)


def _log_field(path: str) -> float | None:
    """The IGRF field magnitude at a drone log's first good GPS fix, nT, said on standard error."""
    from magalign.io.logs import log_field

    try:
        fix = log_field(path)
    except ValueError as error:  # the model package missing, or a date beyond its years
        print(
            f"No field from the log's GPS ({error}); calibrating to unit magnitude.",
            file=sys.stderr,
        )
        return None
    if fix is None:
        return None
    print(
        f"IGRF field magnitude at the log's first GPS fix ({fix.latitude:.5f}, "
        f"{fix.longitude:.5f}, {fix.altitude:.0f} m) on {fix.date}: {fix.magnitude_nt:.1f} nT "
        "(--field to give another)",
        file=sys.stderr,
    )
    return fix.magnitude_nt


def _fit_intrinsic(arguments: argparse.Namespace, unit: str, progress: ProgressLine) -> int:
    """``--sensor NAME --intrinsic MODEL``: one sensor's own calibration, no reference."""
    field = _array_field(arguments, unit)
    options: dict[str, Any] = {
        "field": field,
        "model": arguments.intrinsic,
        "unit": unit,
        "sensor_name": arguments.sensor,
        "time_ordered": not arguments.unordered,
    }
    if arguments.current is not None:
        options.update(current=True, current_name=arguments.current)
    extra: dict[str, Any] = {}
    file_source = sensor_source(
        arguments.data,
        {"readings": arguments.sensor},
        columns=columns_of(arguments),
        single=None if arguments.current is None else {"current": arguments.current},
        **table_options(arguments),
        progress=progress,
    )
    with cluster_source(file_source, arguments) as file:
        if arguments.robust:
            robust = fit_intrinsic_robust_source(file, loss=arguments.robust, **options)
            intrinsic = robust.result
            extra = {"outliers": robust.n_outliers, "robust_iterations": robust.iterations}
        else:
            intrinsic = fit_intrinsic_source(file, **options)
    _save(intrinsic, arguments)
    rows = (file.rows_read, file.rows_used, file.rows_skipped)
    if arguments.output == "json":
        _print_document(intrinsic.to_dict(), rows, **extra)
    else:
        print(intrinsic_summary(intrinsic))
        print(f"  rows: {file.rows_read} read, {file.rows_skipped} skipped (missing or non-finite)")
        if extra:
            print(f"  {extra['robust_iterations']} reweighted passes")
        if field is None:
            print(
                "  calibrated to unit magnitude (no --field): apply writes the sensor's columns "
                f"in units of the field's magnitude, not {unit}"
            )
        print(f"wrote {arguments.out}")
    return EXIT_OK


def _fit_array(arguments: argparse.Namespace, unit: str, progress: ProgressLine) -> int:
    """``--array``: every sensor calibrated and aligned, each part from passes of its own."""
    with open_table(arguments.data, **table_options(arguments)) as table:
        names = table.column_names
    triplets = find_sensors(names, columns_of(arguments))
    if len(triplets) == 1:
        only = next(iter(triplets))
        raise ValueError(
            f"`--array` needs two or more sensors; found only {only}: to calibrate it on its own, "
            f"use --sensor {only} --intrinsic MODEL (ellipsoid, diagonal or sphere) without "
            "--array."
        )
    if len(triplets) < 2:
        raise ValueError(
            f"`--array` needs two or more sensors; found {', '.join(triplets) or 'none'} "
            f"(columns: {list_columns(names)})."
        )
    reference = arguments.reference or next(iter(triplets))
    if reference not in triplets:
        raise ValueError(
            f"No sensor {reference!r} (--reference) in the data; found {', '.join(triplets)}."
        )
    field = _array_field(arguments, unit)
    file_source = FileSource(
        arguments.data, arrays=triplets, progress=progress, **table_options(arguments)
    )
    with cluster_source(file_source, arguments) as file:
        calibration = fit_array_source(
            file,
            reference=reference,
            field=field,
            intrinsic_model=arguments.intrinsic or DEFAULT_INTRINSIC_MODEL,
            alignment_model=arguments.model or DEFAULT_ARRAY_ALIGNMENT_MODEL,
            loss=arguments.robust,
            unit=unit,
            time_ordered=not arguments.unordered,
        )
    _save(calibration, arguments)
    rows = (file.rows_read, file.rows_used, file.rows_skipped)
    if arguments.output == "json":
        _print_document(calibration.to_dict(), rows)
    else:
        print(array_summary(calibration, rows_read=file.rows_read, rows_skipped=file.rows_skipped))
        print(f"wrote {arguments.out}")
    return EXIT_OK
