"""``magalign info``: a calibration file, or a recording, summarised."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from magalign.calibration.alignment import Alignment
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.document import load, read_json
from magalign.cli.common import EXIT_OK, add_data_options, columns_of, table_options
from magalign.errors import option
from magalign.io.datasets import is_dataset
from magalign.io.tables import TABLE_FORMATS, table_format
from magalign.report import (
    alignment_summary,
    array_summary,
    intrinsic_summary,
    simulation_truth_summary,
)
from magalign.simulation import SIMULATION_TRUTH_TYPE

__all__ = ["add_parser", "run"]


def add_parser(commands: Any) -> None:
    """Add the ``info`` command."""
    command = commands.add_parser(
        "info",
        help="summarise a calibration file, a recording (CSV or Parquet) or a drone log",
        description=(
            "Print a calibration file's contents: an alignment, an intrinsic or an array "
            "calibration, or the truth that `magalign simulate --truth` wrote. Given a "
            "recording (.csv, .parquet), print its sensors, rows, time column and rate, and per "
            "sensor the field's magnitude and how much of the sphere of directions it covers "
            "(one pass over the file). Given a drone log (ArduPilot .bin, PX4 .ulg), print its "
            "firmware, version and board, and per compass its device, rate, span, samples, "
            "unhealthy samples, rows outside its span, the calibration parameters in force and "
            "its coverage of directions, then the attitude, current and GPS streams."
        ),
    )
    command.add_argument(
        "calibration",
        metavar="FILE",
        help="a calibration written by `magalign fit`, a truth file of `magalign simulate`, "
        "a recording or a drone log",
    )
    command.add_argument(
        "--time",
        metavar="COL",
        help="recording: its time column, seconds (default: a column named t, time, time_s "
        "or timestamp)",
    )
    command.add_argument(
        "--unit",
        metavar="UNIT",
        help="recording: unit of the sensor columns, for the magnitudes (default: nT)",
    )
    add_data_options(command)
    command.add_argument(
        "--output",
        choices=("text", "json"),
        default="text",
        help="text: a summary; json: the file's fields (default: %(default)s)",
    )
    command.set_defaults(handler=run)


def _simulation_truth(path: str) -> dict[str, Any] | None:
    """The truth document of ``magalign simulate``, or None for anything else."""
    try:
        document = read_json(path)  # read as load() reads: BOM, duplicate keys, depth, size
    except ValueError:
        return None  # load() below says what is wrong
    if isinstance(document, dict) and document.get("type") == SIMULATION_TRUTH_TYPE:
        return document
    return None


def _is_recording(path: str) -> bool:
    """Whether ``path`` is named as a table (``.csv``, ``.parquet``, ``.pq``, ...) or a dataset."""
    if is_dataset(path):  # a folder or a glob of Parquet files (magalign.io.datasets)
        return True
    try:
        table_format(path)
    except ValueError:
        return False
    return True


def _log(arguments: argparse.Namespace) -> int:
    """Print the summary of a drone log."""
    from magalign.io.logs.summary import summarise_log

    for name, present in (
        ("time", arguments.time is not None),
        ("columns", bool(arguments.columns)),
    ):
        if present:
            raise ValueError(
                f"{option(name)} applies to recordings (.csv, .parquet) only; "
                f"{arguments.calibration!r} is a drone log, whose compasses are named by the log."
            )
    options = table_options(arguments)
    for name in ("skip_rows", "delimiter", "encoding"):
        if options[name]:
            raise ValueError(
                f"{option(name)} applies to CSV files only; {arguments.calibration!r} is a drone "
                "log."
            )
    summary = summarise_log(arguments.calibration, options["log"])
    if arguments.output == "json":
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        print(summary.summary())
    return EXIT_OK


def _recording(arguments: argparse.Namespace) -> int:
    """Print the summary of a recording."""
    from magalign.io.survey import survey

    if not is_dataset(arguments.calibration) and table_format(arguments.calibration) == "log":
        return _log(arguments)

    summary = survey(
        arguments.calibration,
        time=arguments.time,
        unit="nT" if arguments.unit is None else arguments.unit,
        columns=columns_of(arguments),
        **table_options(arguments),
    )
    if arguments.output == "json":
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        print(summary.summary())
    return EXIT_OK


def run(arguments: argparse.Namespace) -> int:
    """Print the summary."""
    if _is_recording(arguments.calibration):
        return _recording(arguments)
    given = {
        "time": arguments.time is not None,
        "unit": arguments.unit is not None,
        "columns": bool(arguments.columns),
        "skip_rows": arguments.skip_rows != 0,
        "delimiter": arguments.delimiter is not None,
        "encoding": arguments.encoding is not None,
    }
    for name, present in given.items():
        if present:
            raise ValueError(
                f"{option(name)} applies to recordings (.csv, .parquet) only; "
                f"{arguments.calibration!r} is read as a calibration file."
            )
    truth = _simulation_truth(arguments.calibration)
    if truth is not None:
        if arguments.output == "json":
            print(json.dumps(truth, indent=2))
        else:
            print(f"{arguments.calibration}: {SIMULATION_TRUTH_TYPE}")
            print(simulation_truth_summary(truth))
        return EXIT_OK
    try:
        calibration = load(arguments.calibration)
    except ValueError as error:
        if Path(arguments.calibration).suffix.lower() == ".json" or "not valid JSON" not in str(
            error
        ):
            raise
        known = ", ".join(TABLE_FORMATS)
        raise ValueError(
            f"{arguments.calibration!r} is neither a calibration file (not valid JSON) nor a "
            f"recording (magalign reads tables named {known}); give a calibration written by "
            "`magalign fit` or a recording."
        ) from None
    if arguments.output == "json":
        print(json.dumps(calibration.to_dict(), indent=2))
        return EXIT_OK
    print(
        f"{arguments.calibration}: {calibration.TYPE}, format version {calibration.format_version}"
    )
    if isinstance(calibration, ArrayCalibration):
        print(array_summary(calibration))
    elif isinstance(calibration, Alignment):
        print(alignment_summary(calibration))
    else:
        print(intrinsic_summary(calibration))
    return EXIT_OK
