"""The ``magalign`` command line: the parser of every command, and the one error policy.

Results go to standard output, errors to standard error as one line. The exit codes
(:data:`EXIT_CODES`, ``docs/reliability.md``):

- 0: success;
- 1: the input was read, but its rows do not determine a calibration: too few usable rows
  (rows with missing values are skipped, so a column of NaN can leave none), every field
  direction in one plane, a fit that did not converge (:class:`~magalign.errors.FitError`,
  :class:`~magalign.errors.DegenerateDataError`);
- 2: bad input or usage: a file that cannot be read as a recording or a calibration (missing,
  malformed, the wrong type, a column that is not there), an option that makes no sense, an
  output that cannot be written;
- 70 (``EX_SOFTWARE`` of ``sysexits.h``): an unexpected error, that is a bug in magalign: one
  line that names it and asks for a report; its traceback only with ``--debug``;
- 130: interrupted (Ctrl-C);
- 141 (128 + ``SIGPIPE``, as the shell reports a program that a closed pipe ended): standard
  output was closed by its reader (``magalign info cal.json | head -1``): nothing is printed.

User errors never print a traceback; ``--debug`` (before or after the command) prints it for
every error.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings
from collections.abc import Sequence

from magalign._version import __version__
from magalign.cli import apply, demo, example, export, fit, info, report, simulate
from magalign.cli.common import EXIT_BAD_INPUT, EXIT_FIT_FAILED, EXIT_OK, FLAGS, Parser
from magalign.errors import (
    CalibrationWarning,
    DegenerateDataError,
    FitError,
    command_line_vocabulary,
    one_line,
)

__all__ = [
    "EXIT_BROKEN_PIPE",
    "EXIT_CODES",
    "EXIT_INTERRUPTED",
    "EXIT_SOFTWARE",
    "REPORT_HINT",
    "build_parser",
    "main",
]

DESCRIPTION = """\
magalign calibrates arrays of three-axis magnetometers: it estimates the misalignment between
sensors (reference ≈ H @ sensor + offset) from a recording of the array turned in a uniform
field, and corrects the data."""

EXIT_SOFTWARE = 70
"""An unexpected error: a bug in magalign (``EX_SOFTWARE`` of ``sysexits.h``)."""

EXIT_INTERRUPTED = 130
"""Interrupted by the user (Ctrl-C): the shell's code for SIGINT."""

EXIT_BROKEN_PIPE = 141
"""Standard output closed by its reader: the shell's code for a program ended by SIGPIPE."""

EXIT_CODES = {
    EXIT_OK: "success",
    EXIT_FIT_FAILED: "the data do not determine a calibration (too few usable rows, "
    "degenerate motion, no convergence)",
    EXIT_BAD_INPUT: "bad input or usage",
    EXIT_SOFTWARE: "an unexpected error: a bug in magalign, to be reported",
    EXIT_INTERRUPTED: "interrupted",
    EXIT_BROKEN_PIPE: "standard output closed by its reader",
}
"""Every exit code of the command line and what it means."""

REPORT_HINT = (
    "this is a bug in magalign: please report it, with the command and `--debug` output, to "
    "the magalign issue tracker"
)
"""Where an unexpected error sends the user (no address that could go stale)."""

EPILOG = (
    "exit codes: 0 success; 1 the data do not determine a calibration; 2 bad input or usage; "
    "70 an unexpected error (a bug: please report it); 130 interrupted; 141 standard output "
    "closed by its reader."
)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command."""
    parser = Parser(prog="magalign", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"magalign {__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="on an error, print its traceback too (for a bug report)",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for command in (demo, simulate, example, fit, apply, info, export, report):
        command.add_parser(commands)
    for subparser in commands.choices.values():
        # Also after the command; SUPPRESS keeps the value given before it.
        subparser.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS
        )
    return parser


def _say(message: str) -> None:
    """One line on standard error."""
    print(f"magalign: {one_line(message)}", file=sys.stderr)


def _quiet_stdout() -> None:
    """Point standard output at the null device, so that the exit's flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (AttributeError, OSError, ValueError):
        pass  # not a real file (run in-process): nothing will be flushed to the pipe


def _run(arguments: argparse.Namespace) -> int:
    """The command, its warnings once each, and standard output flushed."""
    with command_line_vocabulary(FLAGS), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", CalibrationWarning)
        code: int = arguments.handler(arguments)
    # Each warning once, as one line: the summary on standard output carries them too.
    for message in dict.fromkeys(str(warning.message) for warning in caught):
        _say(f"warning: {message}")
    sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit code.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 success, 1 data that determine no calibration, 2 bad input or usage, 70 an
        unexpected error (a bug), 130 interrupted, 141 standard output closed
        (:data:`EXIT_CODES`). Usage errors and ``--help`` exit through :class:`SystemExit`,
        as :mod:`argparse` does.
    """
    parser = build_parser()
    arguments = parser.parse_args(argv)
    if arguments.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    debug = bool(arguments.debug)
    try:
        return _run(arguments)
    except BaseException as error:
        if isinstance(error, SystemExit):
            raise
        if debug and not isinstance(error, BrokenPipeError):
            traceback.print_exc(file=sys.stderr)
        return _report(error)


def _report(error: BaseException) -> int:
    """The one line and the exit code of an error (module docstring)."""
    if isinstance(error, (FitError, DegenerateDataError)):
        # The data do not determine a calibration (DESIGN §9): exit 1, not a usage error.
        _say(f"fit failed: {error}")
        return EXIT_FIT_FAILED
    if isinstance(error, BrokenPipeError):
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    if isinstance(error, ValueError):
        _say(f"error: {error}")
        return EXIT_BAD_INPUT
    if isinstance(error, OSError):
        where = f" {error.filename!r}:" if error.filename else ""
        _say(f"error:{where} {error.strerror or error}")
        return EXIT_BAD_INPUT
    if isinstance(error, KeyboardInterrupt):
        _say("interrupted")
        return EXIT_INTERRUPTED
    if isinstance(error, MemoryError):
        _say(f"internal error: out of memory; {REPORT_HINT}")
        return EXIT_SOFTWARE
    if not isinstance(error, Exception):
        raise error  # GeneratorExit and the like: not ours to report
    detail = str(error)
    _say(f"internal error: {type(error).__name__}{': ' if detail else ''}{detail}; {REPORT_HINT}")
    return EXIT_SOFTWARE


if __name__ == "__main__":
    sys.exit(main())
