"""``magalign apply``: a recording corrected with a calibration, streamed, every row kept."""

from __future__ import annotations

import argparse
from typing import Any

from magalign._atomic import check_outputs
from magalign.calibration.alignment import Alignment
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.document import load
from magalign.calibration.intrinsic import Intrinsic
from magalign.cli.cluster import add_cluster_options, applier, writes_dataset
from magalign.cli.common import (
    EXIT_OK,
    add_data_options,
    columns_of,
    progress_line,
    table_options,
)
from magalign.io.datasets import check_dataset_output
from magalign.io.tables import use_streaming_memory_pool
from magalign.progress import expected_rows

__all__ = ["add_parser", "run"]


def add_parser(commands: Any) -> None:
    """Add the ``apply`` command."""
    command = commands.add_parser(
        "apply",
        help="correct a recording into the reference frame with a calibration",
        description=(
            "Correct every row of the calibrated sensor into the reference sensor's frame, "
            "streaming the file: the sensor's columns are replaced under the same names, all "
            "other columns are written through unchanged, rows keep their count and order. "
            "The output is complete or absent: it is written to a temporary file and moved into "
            "place; it is never an input, an existing file is replaced only with --force, and a "
            "device or named pipe is refused."
        ),
    )
    command.add_argument(
        "data",
        metavar="DATA",
        help="recording (.csv or .parquet, or a drone log: ArduPilot .bin, PX4 .ulg)",
    )
    command.add_argument(
        "-c",
        "--calibration",
        required=True,
        metavar="CAL.json",
        help="an alignment, an intrinsic (one sensor's own) or an array calibration, as "
        "magalign fit writes it",
    )
    command.add_argument(
        "-o",
        "--out",
        required=True,
        metavar="OUT",
        help="output file; .csv or .parquet by its extension; from a dataset (a folder or a "
        "glob of Parquet files) or on a cluster, a folder of part-00000.parquet, ... in the "
        "input's order",
    )
    command.add_argument("--force", action="store_true", help="replace an existing OUT")
    command.add_argument(
        "--unit",
        metavar="UNIT",
        help="unit of the data: nT, uT, mG, G, T or counts (default: the calibration's); the "
        "offsets are converted between physical units, counts against a physical unit refused",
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
    command.add_argument(
        "--time",
        metavar="COL",
        help="the rows' time column, seconds, for a calibration that holds a delay (default: "
        "a column named t, time, time_s or timestamp)",
    )
    command.add_argument(
        "--no-delay",
        action="store_true",
        help="apply the alignment without shifting the sensor by the calibration's delay "
        "(default: where the calibration holds one, the sensor is first resampled onto the "
        "reference's instants by cubic spline, which needs the rows' times)",
    )
    command.add_argument(
        "--current",
        metavar="COL",
        help="for a calibration fitted with a current (fit --current): the column of the data "
        "holding it, in the fitted current's unit, whose interference is removed (default: the "
        "calibration's own current column; a row without a current is kept with missing "
        "corrected values, like one without the sensor's)",
    )
    add_cluster_options(command)
    add_data_options(command)
    command.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Correct the recording into ``--out``."""
    # Neither input is ever the output, --force or not (magalign._atomic: the output contract).
    inputs = [arguments.data, arguments.calibration]
    if writes_dataset(arguments):  # a folder of parts (magalign.io.datasets)
        check_dataset_output(arguments.out, inputs=inputs, force=arguments.force)
    else:
        check_outputs([arguments.out], inputs=inputs, force=arguments.force)
    use_streaming_memory_pool()  # this process's pyarrow pool: the leanest for streaming
    calibration = load(arguments.calibration)
    if not isinstance(calibration, Alignment | ArrayCalibration | Intrinsic):
        raise ValueError(
            f"{arguments.calibration!r} holds a {calibration.TYPE!r}, which apply cannot use."
        )
    progress = progress_line("apply", arguments)
    progress.expect(expected_rows(arguments.data))
    try:
        report = applier(arguments)(  # apply_file, or on a cluster (magalign.cli.cluster)
            arguments.data,
            calibration,
            arguments.out,
            unit=arguments.unit,
            columns=columns_of(arguments),
            **table_options(arguments),
            keep_original=arguments.keep_original,
            drop_invalid=arguments.drop_invalid,
            force=arguments.force,
            progress=progress,
            time=arguments.time,
            shift_delay=not arguments.no_delay,
            current=arguments.current,
        )
    finally:
        progress.close()
    invalid = ""
    if report.rows_invalid:
        fate = "dropped" if arguments.drop_invalid else "kept with missing corrected values"
        invalid = f"; {report.rows_invalid} rows with missing or non-finite values {fate}"
        if report.rows_current_missing:
            invalid += f" ({report.rows_current_missing} of them for want of a current)"
    if isinstance(calibration, ArrayCalibration):
        what = f"sensors {', '.join(calibration.sensors)} corrected into the frame of " + repr(
            calibration.reference
        )
    elif isinstance(calibration, Intrinsic):
        what = f"sensor {calibration.sensor_name!r} calibrated on its own"
    else:
        what = (
            f"sensor {calibration.sensor_name!r} corrected into the frame of "
            f"{calibration.reference_name!r}"
        )
    if report.current_name is not None:
        what += f", its interference removed with the current {report.current_name!r}"
    if isinstance(calibration, Alignment) and calibration.delay_seconds is not None:
        if arguments.no_delay:
            what += f", its delay of {calibration.delay_seconds:.6g} s not applied (--no-delay)"
        else:
            what += f", shifted by its delay of {calibration.delay_seconds:.6g} s"
            if report.rows_outside:
                what += (
                    f"; {report.rows_outside} rows at the ends, whose shifted instant lies "
                    "outside the recording, kept with missing corrected values"
                )
    print(
        f"wrote {arguments.out}: {report.rows_written} of {report.rows_read} rows, {what}{invalid}"
    )
    return EXIT_OK
