"""``magalign export``: a calibration of one compass as an autopilot's parameter file.

ArduPilot's ``.parm`` (Mission Planner, MAVProxy) or QGroundControl's ``.params`` (PX4),
through :func:`magalign.autopilots.export.export_parameters`: the file's comments say what was
fitted, from which calibration, in which frame and with what approximation; standard output
gets the mounting verdict and the parameters.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

from magalign._atomic import check_outputs
from magalign.autopilots.export import Export, export_parameters
from magalign.autopilots.paramfiles import read_parameters, write_parameters
from magalign.calibration.document import load
from magalign.cli.common import EXIT_OK, choices_help, non_negative_int
from magalign.io.logs import log_kind, read_content

__all__ = ["add_parser", "run"]

FORMATS = {
    "ardupilot": "ArduPilot's COMPASS_* parameters, a .parm file (milligauss)",
    "px4": "PX4's CAL_MAGn_* parameters, a QGroundControl .params file (gauss)",
}


def add_parser(commands: Any) -> None:
    """Add the ``export`` command."""
    command = commands.add_parser(
        "export",
        help="write a compass's calibration as ArduPilot or PX4 parameters",
        description=(
            "Write one compass's calibration (an alignment, an intrinsic calibration, or one "
            "sensor of an array calibration) as the autopilot's parameters: offsets, soft-iron "
            "matrix, mounting rotation and motor interference, split the way the firmware "
            "applies them, in its units, its bounds checked. Prints the mounting found and "
            "the parameters."
        ),
    )
    command.add_argument("calibration", metavar="CAL.json", help="a calibration of magalign fit")
    command.add_argument(
        "--format",
        dest="firmware",
        required=True,
        choices=tuple(FORMATS),
        help=choices_help("the autopilot", FORMATS),
    )
    command.add_argument(
        "--instance",
        type=non_negative_int,
        metavar="N",
        help="the compass's number in the parameters: ArduPilot 1-3, PX4 0-3 (default: from "
        "the sensor's name, compass2 -> 2, mag1 -> 1)",
    )
    command.add_argument(
        "--sensor",
        metavar="NAME",
        help="the compass of an array calibration (default: none; required for an array)",
    )
    command.add_argument(
        "--reference-parameters",
        metavar="FILE",
        help="the parameters in force (.parm, .params, or a log's, .bin, .ulg): an alignment is "
        "composed with its "
        "reference's correction, and the compass's own internal/external setting is read "
        "(default: the reference taken as uncorrected, the compass external)",
    )
    command.add_argument(
        "--approximate",
        action="store_true",
        help="accept a rotation the firmware cannot hold, approximated by its nearest listed "
        "rotation with an error above 1 degree (default: refused)",
    )
    command.add_argument(
        "-o", "--out", required=True, metavar="FILE", help="parameter file to write"
    )
    command.add_argument("--force", action="store_true", help="replace an existing FILE")
    command.set_defaults(handler=run)


def _comments(export: Export, arguments: argparse.Namespace) -> list[str]:
    source = os.path.basename(arguments.calibration)
    lines = [
        f"Written by magalign export from {source}, for {export.firmware} compass "
        f"{export.instance}.",
        *export.comments,
        f"Rotation: {export.rotation}.",
    ]
    if export.mounting is not None:
        lines.append(f"Mounting: {export.mounting.verdict()}.")
    if arguments.reference_parameters:
        lines.append(
            f"Parameters in force read from {os.path.basename(arguments.reference_parameters)}."
        )
    return lines


def _parameters_in_force(path: str) -> dict[str, float]:
    """A parameter file's values, or a log's.

    Of a log, each parameter's last value logged: in force at the log's end, which is what the
    vehicle flies with next.
    """
    if log_kind(path) is None:
        return read_parameters(path)
    logged = read_content(path).parameters
    return {name: float(logged.final(name) or 0.0) for name in logged.names}


def run(arguments: argparse.Namespace) -> int:
    """Export, write, print."""
    inputs = [arguments.calibration, arguments.reference_parameters]
    check_outputs([arguments.out], inputs=inputs, force=arguments.force)
    calibration = load(arguments.calibration)
    parameters = None
    if arguments.reference_parameters:
        parameters = _parameters_in_force(arguments.reference_parameters)
    export = export_parameters(
        calibration,
        firmware=arguments.firmware,
        instance=arguments.instance,
        sensor=arguments.sensor,
        reference_parameters=parameters,
        approximate=arguments.approximate,
    )
    write_parameters(
        arguments.out,
        export.parameters,
        firmware=export.firmware,
        comments=_comments(export, arguments),
        force=arguments.force,
    )
    if export.mounting is not None:
        print(export.mounting.verdict())
    if export.mounting_note is not None:
        print(
            f"  ({export.mounting_note.replace('reference parameters', '--reference-parameters')})"
        )
    for caveat in export.caveats:
        print(f"note: {caveat}")
    if export.approximation_degrees:
        print(f"approximated: up to {export.approximation_degrees:.3f}° in direction")
    width = max(len(name) for name in export.parameters)
    for name, value in export.parameters.items():
        print(f"{name:<{width}}  {value:.7g}")
    print(f"wrote {arguments.out}")
    return EXIT_OK
