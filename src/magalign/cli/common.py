"""What every command of the command line shares: the parser, exit codes, option types, options.

Each command lives in a module of its own (``demo``, ``simulate``, ``fit``, ``apply``,
``info``) with an ``add_parser(commands)`` and a ``run(arguments)``; the options several
commands take are added here, once. :data:`FLAGS` names each library keyword by the flag that
sets it, so that a library message read on the command line names the flag
(:func:`magalign.errors.option`).
"""

from __future__ import annotations

import argparse
import math
from typing import Any, NoReturn

from magalign._validation import as_noise
from magalign.io.columns import Triplet, parse_sensor_option
from magalign.progress import ProgressLine

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_FIT_FAILED",
    "EXIT_OK",
    "FLAGS",
    "RATE_TOLERANCE",
    "Parser",
    "add_data_options",
    "choices_help",
    "columns_of",
    "east_north_up",
    "euler_triplet",
    "location",
    "noise",
    "positive_int",
    "progress_line",
    "table_options",
]

EXIT_OK, EXIT_FIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

RATE_TOLERANCE = 0.01
"""A rate given (``--rate``) and the time column's may differ by this fraction of the latter."""

FLAGS = {
    "columns": "--columns",
    "skip_rows": "--skip-rows",
    "delimiter": "--delimiter",
    "encoding": "--encoding",
    "as_logged": "--as-logged",
    "current": "--current",
    "firmware": "--format",
    "instance": "--instance",
    "reference_parameters": "--reference-parameters",
    "approximate": "--approximate",
    "unit": "--unit",
    "reference": "--reference",
    "sensor": "--sensor",
    "model": "--model",
    "method": "--method",
    "noise_ratio": "--exact",
    "loss": "--robust",
    "field": "--field",
    "fit_delay": "--fit-delay",
    "calibration": "--calibration",
    "rate_hz": "--rate",
    "max_delay_samples": "--max-delay",
    "time": "--time",
    "sensor_time": "--sensor-time",
    "shift_delay": "--no-delay",
    "force": "--force",
    "noise": "--noise",
    "samples": "--samples",
    "seed": "--seed",
    "half_life": "--half-life",
    "forgetting": "--forgetting",
    "convention": "--attitude-convention",
    "location": "--location",
    "date": "--date",
    "field_magnitude": "--field",
    "cutoff_hz": "--gyro-cutoff",
}
"""The flag of each keyword argument that library messages name."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line and exit with code 2."""

    def error(self, message: str) -> NoReturn:
        """Exit with code 2 and one line that points to ``--help``."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def choices_help(text: str, choices: dict[str, str], default: str | None = None) -> str:
    """A help text that names every choice and what it means, and the default."""
    listed = "; ".join(f"{name}: {meaning}" for name, meaning in choices.items())
    tail = "" if default is None else f" (default: {default})"
    return f"{text}: {listed}{tail}"


def _whole_number(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def positive_int(text: str) -> int:
    """An option's whole number of at least 1."""
    value = _whole_number(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number of at least 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """An option's whole number of at least 0 (a seed)."""
    value = _whole_number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {value}")
    return value


def noise(text: str) -> float:
    """An option's noise standard deviation, nT (:func:`magalign._validation.as_noise`)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of nT, got {text!r}") from None
    try:
        return as_noise(value, "noise")
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite noise >= 0 nT, got {text!r}") from None


def _three_numbers(text: str) -> tuple[float, float, float] | None:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        return None
    return (values[0], values[1], values[2]) if len(values) == 3 else None


def euler_triplet(text: str) -> tuple[float, float, float]:
    """Three Euler angles ``A,B,G``."""
    values = _three_numbers(text)
    if values is None:
        raise argparse.ArgumentTypeError(f"expected three angles A,B,G, got {text!r}")
    return values


def location(text: str) -> tuple[float, float, float]:
    """A place ``LAT,LON,ALT`` (degrees, degrees, metres)."""
    values = _three_numbers(text)
    if values is None:
        raise argparse.ArgumentTypeError(
            f"expected LAT,LON,ALT (degrees, degrees, metres), got {text!r}"
        )
    return values


def east_north_up(text: str) -> tuple[float, float, float]:
    """A field ``E,N,U``: its east, north and up components, finite."""
    values = _three_numbers(text)
    if values is None or not all(math.isfinite(value) for value in values):
        raise argparse.ArgumentTypeError(f"expected three numbers E,N,U, got {text!r}")
    return values


def _column_mapping(text: str) -> tuple[str, Triplet]:
    try:
        return parse_sensor_option(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_data_options(command: argparse.ArgumentParser) -> None:
    """How a recording's columns (or a drone log's) are read: the options of every reader.

    ``--columns``, ``--skip-rows``, ``--delimiter``, ``--encoding``, ``--as-logged``, ``--quiet``.
    """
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
    command.add_argument(
        "--delimiter",
        metavar="CHAR",
        help="CSV: the character between fields, e.g. ';', '|' or tab (written tab or \\t); "
        "default: the commonest of , ; tab | in the header row, said when it is not ','",
    )
    command.add_argument(
        "--encoding",
        metavar="NAME",
        help="CSV: the text encoding, e.g. cp1252 (Windows), latin-1, utf-16; decoded as the "
        "file streams (default: UTF-8, with or without a byte-order mark)",
    )
    command.add_argument(
        "--as-logged",
        action="store_true",
        help="drone log (.bin, .ulg): take the compasses' values as logged, after the "
        "autopilot's onboard correction (default: the raw readings, the correction undone with "
        "the logged parameters; the same for PX4 from v1.12, which logs them raw)",
    )
    command.add_argument("--quiet", action="store_true", help="no progress line on standard error")


def columns_of(arguments: argparse.Namespace) -> dict[str, Triplet] | None:
    """The explicit sensor columns of ``--columns``, or None."""
    return dict(arguments.columns) or None


def table_options(arguments: argparse.Namespace) -> dict[str, Any]:
    """How the recording is read: ``skip_rows``, ``delimiter``, ``encoding`` and ``log``.

    ``log`` (:class:`magalign.io.logs.LogReading`) says how a drone log is read: raw or
    ``--as-logged``, in the command's ``--unit`` where it has one (else nT).
    """
    from magalign.io.logs.table import LogReading

    unit = getattr(arguments, "unit", None)
    return {
        "skip_rows": arguments.skip_rows,
        "delimiter": arguments.delimiter,
        "encoding": arguments.encoding,
        "log": LogReading(
            as_logged=bool(getattr(arguments, "as_logged", False)),
            unit="nT" if unit is None else unit,
        ),
    }


def progress_line(label: str, arguments: argparse.Namespace) -> ProgressLine:
    """The progress line of a command, silent with ``--quiet``."""
    return ProgressLine(label, enabled=not arguments.quiet)
