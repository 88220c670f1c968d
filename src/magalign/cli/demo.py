"""``magalign demo``: the paper's experiment reproduced (Table 1, Figure 3)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from magalign import demo
from magalign._atomic import check_outputs
from magalign.cli.common import EXIT_OK, noise, positive_int
from magalign.demo import DEFAULT_NOISE, DEFAULT_SAMPLES, DEFAULT_SEED, DEMO_STEPS, run_demo
from magalign.progress import ProgressLine

# The files the demo writes into its folder, replacing earlier ones (there is no --force).
_FILES = (
    demo.CSV_NAME,
    demo.MARKDOWN_NAME,
    demo.FIGURE_NAME,
    demo.CALIBRATION_NAME,
    demo.PAPER_CALIBRATION_NAME,
)

__all__ = ["add_parser", "run"]


def add_parser(commands: Any) -> None:
    """Add the ``demo`` command."""
    command = commands.add_parser(
        "demo",
        help="reproduce the paper's experiment (Table 1, Figure 3) and compare with least squares",
        description=(
            "Simulate the paper's §3 experiment (Table 1's misalignment, a sensor pair turned "
            "over the sphere in a 50,000 nT field), estimate the matrix with the paper's method "
            "and with direct least squares, print the comparison and write table1.csv, "
            "table1.md, figure3.png and the calibrations into the output folder."
        ),
    )
    command.add_argument(
        "--out", default="magalign-demo", metavar="DIR", help="output folder (default: %(default)s)"
    )
    command.add_argument(
        "--noise",
        type=noise,
        default=DEFAULT_NOISE,
        metavar="NT",
        help="noise standard deviation per component and sensor, nT (default: %(default)s)",
    )
    command.add_argument(
        "--samples",
        type=positive_int,
        default=DEFAULT_SAMPLES,
        metavar="N",
        help="number of orientations (default: %(default)s)",
    )
    command.add_argument(
        "--seed",
        type=int,
        default=DEFAULT_SEED,
        metavar="S",
        help="random seed (default: %(default)s)",
    )
    command.add_argument("--quiet", action="store_true", help="no progress line on standard error")
    command.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Run the demo into ``--out``."""
    folder = Path(arguments.out)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"Cannot write into {arguments.out!r}: it is a file, not a folder.")
    if folder.is_dir():  # before any work: no device or pipe under a demo file's name
        check_outputs([folder / name for name in _FILES], force=True)
    progress = ProgressLine("demo", enabled=not arguments.quiet, total=DEMO_STEPS, unit="steps")

    def report(done: int) -> None:
        progress(done)
        if done == DEMO_STEPS:  # cleared before the demo's last lines on standard output
            progress.close()

    try:
        run_demo(
            arguments.out,
            noise=arguments.noise,
            samples=arguments.samples,
            seed=arguments.seed,
            progress=report,
        )
    finally:
        progress.close()
    return EXIT_OK
