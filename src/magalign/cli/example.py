"""``magalign example``: realistic recordings to try every command on, written into a folder.

One array of three raw sensors (``mag1``, ``mag2``, ``mag3``: offsets, gains,
non-orthogonality, soft iron and a misalignment each, 1 nT of noise) is recorded turning
smoothly at 100 Hz in a 50,000 nT field; two calibrated pairs show a delay and spikes, and
one sensor alone is tumbled for its own calibration:

- ``turning.csv``: ``t`` and ``mag1``, ``mag2`` of the array, 30 s (``fit --model affine``);
- ``survey.csv``: ``t`` and the three sensors, 100 s turning slowly (``apply``);
- ``raw.csv``: ``t`` and the three sensors tumbled, 50 s (``fit --array --field 50000``);
- ``delayed.csv``: a calibrated pair, ``mag2`` sampled 0.3 of a sample after ``mag1``
  (``fit --fit-delay --rate 100``);
- ``spiky.csv``: a calibrated pair, 5 % of ``mag2``'s rows hit by 1000 nT spikes
  (``fit --robust tukey``);
- ``tumble.csv``: ``t`` and ``mag``, one raw sensor tumbled (its own intrinsic calibration).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import check_outputs
from magalign.cli.common import EXIT_OK, non_negative_int
from magalign.io.files import write_sensors
from magalign.simulation import simulate_array, simulate_turning

__all__ = [
    "DEFAULT_SEED",
    "DELAY_SAMPLES",
    "FIELD_NT",
    "FILES",
    "RATE_HZ",
    "SPIKE_FRACTION",
    "add_parser",
    "run",
    "write_examples",
]

DEFAULT_SEED = 0
"""The seed of the noise and of the sensors' errors unless ``--seed`` says otherwise."""

RATE_HZ = 100.0
"""Sample rate of every example's time column ``t``, Hz."""

FIELD_NT = 50_000.0
"""Magnitude of the uniform field, nT."""

DELAY_SAMPLES = 0.3
"""How much later than ``mag1`` the sensor ``mag2`` of ``delayed.csv`` is sampled, samples."""

SPIKE_FRACTION = 0.05
"""Fraction of the rows of ``spiky.csv`` whose ``mag2`` reading carries a spike."""

_SPIKE_NT = 1000.0
_NOISE_NT = 1.0  # raw sensors
_PAIR_NOISE_NT = 0.5  # calibrated pairs
_SOFT_IRON = 0.02  # symmetric soft-iron terms drawn in ±this
_PAIR_EULER_DEG = (0.5, -0.3, 0.2)  # the calibrated pairs' misalignment, Rz·Ry·Rx

# File name: (rows, turning rate °/s, precession °/s, what it is for).
_PLAN: dict[str, tuple[int, float, float, str]] = {
    "turning.csv": (3000, 30.0, 10.0, "fit --model affine"),
    "survey.csv": (10_000, 6.0, 2.0, "apply"),
    "raw.csv": (5000, 45.0, 13.0, "fit --array --field 50000"),
    "delayed.csv": (3000, 30.0, 10.0, "fit --fit-delay --rate 100"),
    "spiky.csv": (3000, 30.0, 10.0, "fit --robust tukey"),
    "tumble.csv": (3000, 45.0, 13.0, "one sensor's own calibration"),
}

FILES = tuple(_PLAN)
"""The files ``magalign example`` writes, in order."""


def add_parser(commands: Any) -> None:
    """Add the ``example`` command."""
    command = commands.add_parser(
        "example",
        help="write example recordings to try every command on",
        description=(
            "Write simulated recordings, in nT with a time column t at 100 Hz, into DIR "
            "(created if missing): turning.csv (two raw sensors mag1, mag2 of an array turned "
            "smoothly: fit --model affine), survey.csv (the array's three sensors, longer: "
            "apply), raw.csv (the three sensors tumbled: fit --array --field 50000), "
            "delayed.csv (a calibrated pair, mag2 0.3 of a sample late: fit --fit-delay "
            "--rate 100), spiky.csv (a calibrated pair, 5 % of mag2's rows spiked: fit "
            "--robust tukey) and tumble.csv (one raw sensor mag tumbled: its own calibration). "
            "Each file written is listed on standard output."
        ),
    )
    command.add_argument("dir", metavar="DIR", help="folder to write into (created if missing)")
    command.add_argument(
        "--seed",
        type=non_negative_int,
        default=DEFAULT_SEED,
        metavar="S",
        help="random seed of the noise and the sensors' errors, a whole number >= 0 "
        "(default: %(default)s)",
    )
    command.add_argument("--force", action="store_true", help="replace existing example files")
    command.set_defaults(handler=run)


def _smooth(
    rows: int, turn: float, precession: float, *, delay: float = 0.0, misalignment: Any = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Noise-free fields (nT) seen by a reference and a sensor turning together, ``(rows, 3)``."""
    turning = simulate_turning(
        rows,
        rate_hz=RATE_HZ,
        turn_rate_deg_s=turn,
        precession_deg_s=precession,
        delay_samples=delay,
        misalignment=misalignment,
        field=FIELD_NT,
    )
    return turning.reference, turning.sensor


def _raw_sensors(generator: np.random.Generator) -> dict[str, tuple[Any, Any]]:
    """Each raw sensor's map ``A`` and offset ``o`` (nT): ``raw = A @ field + o``."""
    array = simulate_array(3, sensors=3, rng=generator)  # only its sensors' errors are used
    sensors: dict[str, tuple[Any, Any]] = {}
    for index, truth in enumerate(array.truth.values(), start=1):
        upper = generator.uniform(-_SOFT_IRON, _SOFT_IRON, (3, 3))
        soft = np.eye(3) + (upper + upper.T) / 2.0
        sensors[f"mag{index}"] = (soft @ truth.distortion @ truth.misalignment.T, truth.offset)
    sensors["mag"] = sensors["mag1"]
    return sensors


def _read(
    field: NDArray[np.float64], sensor: tuple[Any, Any], generator: np.random.Generator
) -> NDArray[np.float64]:
    matrix, offset = sensor
    noisy = field @ matrix.T + offset + generator.normal(0.0, _NOISE_NT, field.shape)
    return np.asarray(noisy, dtype=np.float64)


def _recordings(seed: int) -> dict[str, dict[str, NDArray[np.float64]]]:
    """Every example's sensor readings by file name, ``(rows, 3)`` each in nT."""
    generator = np.random.default_rng(seed)
    raw = _raw_sensors(generator)
    out: dict[str, dict[str, NDArray[np.float64]]] = {}
    for name in ("turning.csv", "survey.csv", "raw.csv", "tumble.csv"):
        rows, turn, precession, _ = _PLAN[name]
        field, _ = _smooth(rows, turn, precession)
        names = {"turning.csv": ("mag1", "mag2"), "tumble.csv": ("mag",)}.get(
            name, ("mag1", "mag2", "mag3")
        )
        out[name] = {sensor: _read(field, raw[sensor], generator) for sensor in names}
    pair = np.deg2rad(_PAIR_EULER_DEG)
    for name, delay in (("delayed.csv", DELAY_SAMPLES), ("spiky.csv", 0.0)):
        rows, turn, precession, _ = _PLAN[name]
        reference, sensor = _smooth(rows, turn, precession, delay=delay, misalignment=pair)
        reference = reference + generator.normal(0.0, _PAIR_NOISE_NT, reference.shape)
        sensor = sensor + generator.normal(0.0, _PAIR_NOISE_NT, sensor.shape)
        if name == "spiky.csv":
            hit = generator.choice(rows, size=round(SPIKE_FRACTION * rows), replace=False)
            kick = generator.standard_normal((hit.size, 3))
            sensor[hit] += _SPIKE_NT * kick / np.linalg.norm(kick, axis=1, keepdims=True)
        out[name] = {"mag1": reference, "mag2": sensor}
    return out


def write_examples(
    folder: str | Path, *, seed: int = DEFAULT_SEED, force: bool = False
) -> list[str]:
    """Write every example recording into ``folder`` (created if missing).

    Parameters
    ----------
    folder : str or os.PathLike
        The folder; its parent must exist.
    seed : int, optional
        Seed of the noise and of the sensors' errors.
    force : bool, optional
        Replace existing example files.

    Returns
    -------
    list of str
        One line per file written: its path, rows, sensors and the command it is for.

    Raises
    ------
    ValueError
        For a folder that is a file or cannot be made, or an example file that exists
        (without ``force``) or cannot be written; nothing is written then.
    """
    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise ValueError(f"Cannot write into {str(folder)!r}: it is a file, not a folder.")
    created = False
    if not path.exists():
        if not path.parent.is_dir():
            raise ValueError(
                f"Cannot make {str(folder)!r}: the folder {str(path.parent)!r} does not exist."
            )
        try:
            path.mkdir()
        except OSError as error:
            raise ValueError(f"Cannot make {str(folder)!r}: {error.strerror}.") from None
        created = True
    targets = [path / name for name in FILES]
    try:
        check_outputs(targets, force=force)
    except ValueError:
        if created:
            path.rmdir()
        raise
    recordings = _recordings(seed)
    lines = []
    for name, target in zip(FILES, targets, strict=True):
        readings = recordings[name]
        rows = len(next(iter(readings.values())))
        write_sensors(target, readings, extra={"t": np.arange(rows) / RATE_HZ}, force=force)
        lines.append(
            f"wrote {target}: {rows} rows at {RATE_HZ:g} Hz, sensors {', '.join(readings)} "
            f"in nT (for {_PLAN[name][3]})"
        )
    return lines


def run(arguments: argparse.Namespace) -> int:
    """Write the examples into ``DIR`` and list them on standard output."""
    for line in write_examples(arguments.dir, seed=arguments.seed, force=arguments.force):
        print(line)
    return EXIT_OK
