"""The ``magalign`` command line.

Results go to standard output, errors to standard error as one line. Exit codes: 0 success,
2 bad input or usage, 1 a fit that failed on valid input. User errors never print a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from magalign._version import __version__
from magalign.errors import FitError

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
    return parser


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
        return arguments.handler(arguments)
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
