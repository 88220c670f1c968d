"""``magalign info``: a calibration file summarised."""

from __future__ import annotations

import argparse
import json
from typing import Any

from magalign.calibration.alignment import Alignment
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.document import load, read_json
from magalign.cli.common import EXIT_OK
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
        help="summarise a calibration file (or the truth file of magalign simulate)",
        description=(
            "Print a calibration file's contents: an alignment, an intrinsic or an array "
            "calibration, or the truth that `magalign simulate --truth` wrote."
        ),
    )
    command.add_argument(
        "calibration",
        metavar="CAL.json",
        help="a calibration written by `magalign fit`, or a truth file of `magalign simulate`",
    )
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


def run(arguments: argparse.Namespace) -> int:
    """Print the summary."""
    truth = _simulation_truth(arguments.calibration)
    if truth is not None:
        if arguments.output == "json":
            print(json.dumps(truth, indent=2))
        else:
            print(f"{arguments.calibration}: {SIMULATION_TRUTH_TYPE}")
            print(simulation_truth_summary(truth))
        return EXIT_OK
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
