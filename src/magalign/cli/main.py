"""The ``magalign`` command line: the parser of every command, and the one error policy.

Results go to standard output, errors to standard error as one line. Exit codes: 0 success,
2 bad input or usage, 1 data that do not determine a calibration (degenerate, too few rows) or
a fit that failed on valid input. User errors never print a traceback.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence

from magalign._version import __version__
from magalign.cli import apply, demo, fit, info, simulate
from magalign.cli.common import EXIT_BAD_INPUT, EXIT_FIT_FAILED, FLAGS, Parser
from magalign.errors import (
    CalibrationWarning,
    DegenerateDataError,
    FitError,
    command_line_vocabulary,
)

__all__ = ["build_parser", "main"]

DESCRIPTION = """\
magalign calibrates arrays of three-axis magnetometers: it estimates the misalignment between
sensors (reference ≈ H @ sensor + offset) from a recording of the array turned in a uniform
field, and corrects the data."""

# Interrupted by the user (Ctrl-C): the shell's code for SIGINT.
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command."""
    parser = Parser(prog="magalign", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"magalign {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for command in (demo, simulate, fit, apply, info):
        command.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit code.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 success, 1 data that determine no calibration or a fit that failed, 2 bad input or
        usage.
    """
    parser = build_parser()
    arguments = parser.parse_args(argv)
    if arguments.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    try:
        with command_line_vocabulary(FLAGS), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CalibrationWarning)
            code: int = arguments.handler(arguments)
        # Each warning once, as one line: the summary on standard output carries them too.
        for message in dict.fromkeys(str(warning.message) for warning in caught):
            print(f"magalign: warning: {message}", file=sys.stderr)
        return code
    except (FitError, DegenerateDataError) as error:
        # The data do not determine a calibration (DESIGN §9): exit 1, not a usage error.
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
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
