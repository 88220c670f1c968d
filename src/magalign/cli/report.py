"""``magalign report``: one self-contained HTML page of a calibration against its recording."""

from __future__ import annotations

import argparse
import os
from typing import Any

from magalign._atomic import check_outputs
from magalign._validation import as_unit
from magalign.calibration.alignment import Alignment
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.document import CalibrationDocument, load
from magalign.calibration.intrinsic import Intrinsic
from magalign.cli.common import EXIT_OK, add_data_options, columns_of, table_options
from magalign.report import write_html

__all__ = ["add_parser", "run", "write_report"]


def add_parser(commands: Any) -> None:
    """Add the ``report`` command."""
    command = commands.add_parser(
        "report",
        help="write an HTML page that shows a calibration against its recording",
        description=(
            "Write one self-contained HTML page (no network needed to open it) of a "
            "calibration against a recording (CSV, Parquet or a drone log): the verdict and its "
            "reasons, the coverage of directions on a sphere to turn, the residuals before and "
            "after, the field magnitude, histograms, and the numbers; for an array, the angles "
            "and scales between every pair of sensors. Plots are decimated; every statistic "
            "uses all rows."
        ),
    )
    command.add_argument("data", metavar="DATA", help="recording (.csv, .parquet, .bin, .ulg)")
    command.add_argument(
        "-c",
        "--calibration",
        required=True,
        metavar="CAL.json",
        help="the calibration of `magalign fit`",
    )
    command.add_argument(
        "-o", "--out", required=True, metavar="report.html", help="the HTML page to write"
    )
    command.add_argument(
        "--figures", metavar="DIR", help="also write the figures as PNG into this folder"
    )
    command.add_argument(
        "--unit",
        metavar="UNIT",
        help="unit of the sensor columns: nT, uT, mG, G, T or counts (default: the calibration's)",
    )
    command.add_argument("--force", action="store_true", help="replace an existing page")
    add_data_options(command)
    command.set_defaults(handler=run)


def write_report(
    path: str, data: str, calibration: CalibrationDocument, arguments: argparse.Namespace
) -> str:
    """Write the page of ``calibration`` against ``data``; the overall verdict.

    Shared by ``report`` and ``fit --report``: the data are read with the command's options.
    """
    if not isinstance(calibration, Alignment | ArrayCalibration | Intrinsic):
        raise ValueError(f"a {calibration.TYPE!r} has no report; give a calibration of `fit`.")
    unit = getattr(arguments, "unit", None)
    options = table_options(arguments)
    return write_html(
        path,
        data,
        calibration,
        unit=as_unit(unit) if unit is not None else calibration.unit,
        figures=getattr(arguments, "figures", None),
        force=bool(arguments.force),
        columns=columns_of(arguments),
        **options,
    )


def check_figures(calibration: CalibrationDocument, arguments: argparse.Namespace) -> None:
    """Refuse, before any work, PNG figures that exist (without --force) or are inputs."""
    folder = getattr(arguments, "figures", None)
    if folder is None:
        return
    from magalign.html.page import figure_paths

    if not os.path.exists(folder):
        return  # made by the figures' writer; nothing in it to replace
    if not os.path.isdir(folder):
        raise ValueError(f"--figures {folder!r} is a file, not a folder; name a folder.")
    sensors = getattr(calibration, "sensors", None)
    if sensors is None:  # an alignment or intrinsic: its sensor's name, as the page uses it
        sensors = [getattr(calibration, "sensor_name", None) or "sensor"]
    check_outputs(
        figure_paths(folder, list(sensors)),
        inputs=[arguments.data, arguments.calibration],
        force=arguments.force,
    )


def run(arguments: argparse.Namespace) -> int:
    """Write the report and print its verdict."""
    check_outputs(
        [arguments.out], inputs=[arguments.data, arguments.calibration], force=arguments.force
    )
    calibration = load(arguments.calibration)
    check_figures(calibration, arguments)
    verdict = write_report(arguments.out, arguments.data, calibration, arguments)
    print(f"{arguments.out}: {verdict}")
    return EXIT_OK
