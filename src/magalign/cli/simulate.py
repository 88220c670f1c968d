"""``magalign simulate``: a simulated recording of sensors turned together, and its truth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import check_outputs, write_text_atomically
from magalign.calibration.document import parse
from magalign.calibration.schema import numbers
from magalign.cli.common import EXIT_OK, euler_triplet, noise, positive_int
from magalign.demo import DEFAULT_NOISE, DEFAULT_SAMPLES
from magalign.io.files import write_sensors
from magalign.progress import ProgressLine
from magalign.simulation import simulate_sensors, truth_document

__all__ = ["add_parser", "run"]


def add_parser(commands: Any) -> None:
    """Add the ``simulate`` command."""
    command = commands.add_parser(
        "simulate",
        help="write a simulated recording of sensors turned in a uniform field, and its truth",
        description=(
            "Simulate K sensors mounted together and turned through N orientations over the "
            "sphere in a 50,000 nT field; sensor s1 is the reference, the others misaligned. "
            "The recording is written with columns t, s1_x, s1_y, s1_z, s2_x, ... in nT, and "
            "the true misalignments as JSON."
        ),
    )
    command.add_argument("-o", "--out", required=True, metavar="FILE", help=".csv or .parquet")
    command.add_argument("--truth", metavar="FILE.json", help="write the truth here")
    command.add_argument(
        "--samples",
        type=positive_int,
        default=DEFAULT_SAMPLES,
        metavar="N",
        help="number of orientations (default: %(default)s)",
    )
    command.add_argument(
        "--sensors",
        type=positive_int,
        default=2,
        metavar="K",
        help="number of sensors, at least 2 (default: %(default)s)",
    )
    given = command.add_mutually_exclusive_group()
    given.add_argument(
        "--misalignment-euler",
        type=euler_triplet,
        metavar="A,B,G",
        help="Euler angles Rz·Ry·Rx of every other sensor, radians (degrees with --degrees); "
        "default: random turns of up to 1° per axis",
    )
    given.add_argument(
        "--misalignment-matrix",
        metavar="FILE",
        help="a 3x3 matrix H (reference = H @ sensor) as JSON [[...], [...], [...]] or CSV",
    )
    command.add_argument("--degrees", action="store_true", help="the Euler angles are degrees")
    command.add_argument(
        "--noise",
        type=noise,
        default=DEFAULT_NOISE,
        metavar="NT",
        help="noise per component and sensor, nT (default: %(default)s)",
    )
    command.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="S",
        help="random seed, a whole number 0 or more: the same seed gives the same recording "
        "(default: %(default)s)",
    )
    command.add_argument(
        "--rate",
        type=float,
        default=100.0,
        metavar="HZ",
        help="sample rate of the time column t (default: %(default)s Hz)",
    )
    command.add_argument("--force", action="store_true", help="replace existing output files")
    command.add_argument("--quiet", action="store_true", help="no progress line on standard error")
    command.set_defaults(handler=run)


def _misalignment(arguments: argparse.Namespace) -> NDArray[np.float64] | None:
    """The matrix or angles of ``--misalignment-euler`` or ``--misalignment-matrix``."""
    if arguments.misalignment_euler is not None:
        angles = np.asarray(arguments.misalignment_euler)
        return np.deg2rad(angles) if arguments.degrees else angles
    if arguments.misalignment_matrix is None:
        return None
    path = Path(arguments.misalignment_matrix)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ValueError(f"Cannot read {str(path)!r}: {error.strerror}.") from None
    if text.lstrip("\ufeff \t\r\n")[:1] in ("[", "{"):
        # JSON, read as strictly as a calibration (bounded nesting, no huge integers).
        try:
            value = parse(text)
        except ValueError as error:
            raise ValueError(f"{str(path)!r} holds no 3x3 matrix: {error}") from None
        try:
            shape = np.array(value, dtype=float).shape
        except (TypeError, ValueError, OverflowError):
            shape = None  # not numbers: said below
        if shape is not None and shape != (3, 3):
            raise ValueError(f"{str(path)!r} holds a matrix of shape {shape}, not (3, 3).")
        try:
            return numbers("matrix", value, (3, 3))
        except ValueError as error:
            detail = str(error).removeprefix("Calibration field 'matrix' ")
            raise ValueError(f"{str(path)!r} holds no 3x3 matrix of numbers: it {detail}") from None
    try:
        matrix = np.loadtxt(path, delimiter=",", ndmin=2)
    except ValueError:
        raise ValueError(f"{str(path)!r} holds no 3x3 matrix (JSON or CSV).") from None
    if matrix.shape != (3, 3):
        raise ValueError(f"{str(path)!r} holds a matrix of shape {matrix.shape}, not (3, 3).")
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"{str(path)!r} holds a matrix with values that are not finite.")
    return np.asarray(matrix, dtype=np.float64)


def run(arguments: argparse.Namespace) -> int:
    """Write the recording and, with ``--truth``, its truth."""
    if arguments.sensors < 2:
        raise ValueError("`--sensors` must be at least 2: a reference and a sensor to align.")
    if not arguments.rate > 0.0:
        raise ValueError("`--rate` must be positive (samples per second).")
    if arguments.seed < 0:
        raise ValueError(f"`--seed` must be a whole number 0 or more, got {arguments.seed}.")
    # Check both outputs before writing either, so that a bad second one leaves nothing behind;
    # they are two files, and neither is the matrix read.
    check_outputs(
        [arguments.out, arguments.truth],
        inputs=[arguments.misalignment_matrix],
        force=arguments.force,
    )
    # Steps: simulate, write the recording, write the truth.
    progress = ProgressLine("simulate", enabled=not arguments.quiet, total=3, unit="steps")
    try:
        _simulate(arguments, progress)
    finally:
        progress.close()
    return EXIT_OK


def _simulate(arguments: argparse.Namespace, progress: ProgressLine) -> None:
    """Simulate and write, reporting each step done to ``progress``."""
    simulation = simulate_sensors(
        arguments.samples,
        count=arguments.sensors,
        misalignment=_misalignment(arguments),
        noise=arguments.noise,
        rng=arguments.seed,
    )
    progress(1)
    write_sensors(
        arguments.out,
        simulation.readings,
        extra={"t": np.arange(arguments.samples) / arguments.rate},
        force=arguments.force,
    )
    progress(2)
    if arguments.truth:
        truth = truth_document(simulation, noise=arguments.noise, seed=arguments.seed)
        text = json.dumps(truth, indent=2) + "\n"
        write_text_atomically(arguments.truth, text, replace=arguments.force)
    progress(3)
    progress.close()  # before the result on standard output
    print(
        f"wrote {arguments.out}: {arguments.samples} rows, sensors "
        + ", ".join(simulation.readings)
        + f" (reference {simulation.reference}), noise {arguments.noise:g} nT"
        + (f"; truth in {arguments.truth}" if arguments.truth else "")
    )
