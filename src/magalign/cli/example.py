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
- ``tumble.csv``: ``t`` and ``mag``, one raw sensor tumbled (its own intrinsic calibration);
- ``imu.csv``: an IMU tumbled by hand for 60 s and held still :data:`IMU_RESTS` times
  (:func:`magalign.imu_simulation.simulate_imu`):
  ``t``, its attitude ``qw, qx, qy, qz`` (body to ENU, 0.05° of error), the magnetometer
  ``mag`` (misaligned by :data:`IMU_MISALIGNMENT_DEG` from the body, 50 nT of noise, its rows
  :data:`IMU_DELAY_S` late), the gyroscope ``gyro`` (rad/s, biased by :data:`IMU_GYRO_BIAS`)
  and the accelerometer ``acc`` (m/s²), in the field of :data:`FLIGHT_PLACE` on
  :data:`FLIGHT_UTC`'s date (``fit --attitude``, ``fit --gyro``).

A drone with two compasses is flown through a compass dance, 2 minutes at 25 Hz in the
Earth's field at a real place and date (:data:`FLIGHT_PLACE`, :data:`FLIGHT_UTC`), and its log
written as each autopilot writes it (:mod:`magalign.io.logs.simulated`; the compasses' truth is
:data:`FLIGHT_COMPASSES`, the same for every seed, which draws the noise):

- ``flight.bin``: ArduPilot 4 DataFlash: ``MAG`` of ``compass1`` (external: offsets and soft
  iron) and ``compass2`` (internal: offsets, soft iron, motor-current interference, mounted
  yaw 180° plus a few degrees), corrected by the onboard calibration in force (``PARM``, not the
  truth) and cut to int16 mGauss as ArduPilot logs it; ``ATT``, ``BAT`` current, ``CTUN``
  throttle and ``GPS`` fixes (``info``, ``fit --array``, ``fit --current``, ``export``);
- ``flight.ulg``: PX4 v1.14 ULog of the same flight: ``sensor_mag`` instances ``mag0``
  (compass1) and ``mag1`` (compass2), raw in Gauss, with ``vehicle_attitude``,
  ``battery_status`` and ``vehicle_gps_position``.

Writing a log is for examples and tests: ``apply`` never writes one.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import atomic_path, check_outputs
from magalign.cli.common import EXIT_OK, non_negative_int
from magalign.imu_simulation import simulate_imu
from magalign.io.files import write_sensors
from magalign.io.logs.simulated import write_flight_dataflash, write_flight_ulog
from magalign.rotation import euler_to_matrix
from magalign.simulation import (
    Flight,
    FlightCompass,
    simulate_array,
    simulate_flight,
    simulate_turning,
)

__all__ = [
    "DEFAULT_SEED",
    "DELAY_SAMPLES",
    "FIELD_NT",
    "FILES",
    "FLIGHT_COMPASSES",
    "FLIGHT_FIELD_NED",
    "FLIGHT_PLACE",
    "FLIGHT_RATE_HZ",
    "FLIGHT_SECONDS",
    "FLIGHT_UTC",
    "IMU_DELAY_S",
    "IMU_GYRO_BIAS",
    "IMU_MISALIGNMENT_DEG",
    "IMU_RESTS",
    "RATE_HZ",
    "SPIKE_FRACTION",
    "add_parser",
    "example_flight",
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

FLIGHT_SECONDS = 120.0
"""Length of the simulated drone flight, s."""

FLIGHT_RATE_HZ = 25.0
"""Rate of the flight's compasses and attitude, Hz (ArduPilot's ``MAG`` logs at 10-25 Hz)."""

FLIGHT_PLACE = (52.4556, 10.5586, 80.0)
"""Where the flight is: latitude, longitude (degrees), altitude (m); a field near Braunschweig."""

FLIGHT_UTC = "2025-08-17T10:00:00"
"""When the flight starts, UTC (GPS week 2380), inside IGRF-14's years (1900-2030)."""

FLIGHT_FIELD_NED = np.array([18_743.0, 1_393.8, 46_179.5])
"""The Earth's field at :data:`FLIGHT_PLACE` on :data:`FLIGHT_UTC`'s date (north, east, down),
nT: IGRF-14's main field there (ppigrf 2.1's ``igrf``), so that the field the log's GPS fixes
give agrees with the one simulated."""


def _mounting(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """Body from sensor, from roll, pitch, yaw in degrees (``Rz(yaw) @ Ry(pitch) @ Rx(roll)``)."""
    return euler_to_matrix(*np.deg2rad([yaw, pitch, roll]))


FLIGHT_COMPASSES = (
    FlightCompass(
        "compass1",  # external, mounted straight: offsets and soft iron
        distortion=np.array([[1.03, 0.02, -0.01], [0.02, 0.98, 0.006], [-0.01, 0.006, 1.01]]),
        offset=np.array([12_000.0, -8_000.0, 20_000.0]),
        noise=20.0,
    ),
    FlightCompass(
        "compass2",  # internal, turned round on the board, near the power wires
        mounting=_mounting(2.0, -1.5, 183.0),
        distortion=np.array([[0.95, -0.03, 0.015], [-0.03, 1.05, -0.009], [0.015, -0.009, 1.02]]),
        offset=np.array([-15_000.0, 9_000.0, 5_000.0]),
        interference=np.array([150.0, -100.0, 250.0]),  # nT per A: 1.5, -1.0, 2.5 mGauss per A
        noise=20.0,
    ),
)
"""The truth of the flight's compasses (nT, nT per A): :class:`FlightCompass`."""

# The onboard calibration in force while the flight was logged, as an earlier calibration left
# it (not the truth): ArduPilot's parameters (mGauss) and PX4's (Gauss).
_ARDUPILOT_IN_FORCE: dict[str, float] = {
    "COMPASS_OFS_X": -100.0,
    "COMPASS_OFS_Y": 60.0,
    "COMPASS_OFS_Z": -150.0,
    "COMPASS_DIA_X": 1.01,
    "COMPASS_DIA_Y": 0.99,
    "COMPASS_DIA_Z": 1.0,
    "COMPASS_ODI_X": 0.01,
    "COMPASS_ODI_Y": 0.0,
    "COMPASS_ODI_Z": -0.01,
    "COMPASS_EXTERNAL": 1.0,
    "COMPASS_ORIENT": 0.0,
    "COMPASS_DEV_ID": 592905.0,
    "COMPASS_OFS2_X": 40.0,
    "COMPASS_OFS2_Y": -20.0,
    "COMPASS_OFS2_Z": 10.0,
    "COMPASS_EXTERN2": 0.0,
    "COMPASS_ORIENT2": 0.0,
    "COMPASS_DEV_ID2": 658945.0,
    "COMPASS_MOTCT": 0.0,
    "AHRS_ORIENTATION": 0.0,
}
# What GCS_MAVLINK::send_banner logs first: the firmware's version, then the board.
_ARDUPILOT_BANNER = ("ArduCopter V4.5.7 (2a5f8b49)", "CubeOrange 00350023 3231510A 33383939")
_PX4_IN_FORCE: dict[str, float | int] = {
    "CAL_MAG_COMP_TYP": 0,
    "SENS_BOARD_ROT": 0,
    "CAL_MAG0_ID": 396809,
    "CAL_MAG0_ROT": 0,
    "CAL_MAG0_XOFF": -0.1,
    "CAL_MAG0_YOFF": 0.06,
    "CAL_MAG0_ZOFF": -0.15,
    "CAL_MAG1_ID": 396825,
    "CAL_MAG1_ROT": -1,
    "CAL_MAG1_XOFF": 0.04,
    "CAL_MAG1_YOFF": -0.02,
    "CAL_MAG1_ZOFF": 0.01,
}
_LOGS = {
    "flight.bin": "ArduPilot 4 DataFlash, compass1 and compass2: info, fit --array, export",
    "flight.ulg": "PX4 v1.14 ULog, mag0 and mag1: info, fit --array, export --format px4",
}

IMU_MISALIGNMENT_DEG = (3.0, -1.5, 0.8)
"""The magnetometer of ``imu.csv`` turned from the body by these Euler angles, degrees
(``body = H @ mag``, :func:`magalign.euler_to_matrix`)."""

IMU_DELAY_S = -0.008
"""The magnetometer's rows of ``imu.csv`` show the field of 8 ms before (a lagging filter)."""

IMU_GYRO_BIAS = (0.01, -0.005, 0.002)
"""The gyroscope's bias in ``imu.csv``, rad/s."""

IMU_RESTS = 6
"""Times the IMU of ``imu.csv`` is held still for 1.5 s (for the dip check, ``--accel``)."""

_IMU = {"imu.csv": "fit --attitude, fit --gyro"}
_IMU_SECONDS = 60.0

FILES = (*_PLAN, *_IMU, *_LOGS)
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
            "--robust tukey), tumble.csv (one raw sensor mag tumbled: its own calibration) and "
            "imu.csv (an IMU tumbled: attitude qw..qz, magnetometer mag a few degrees off the "
            "body and 8 ms late, gyroscope gyro with a bias, accelerometer acc: fit --attitude, "
            "fit --gyro); "
            "and the drone logs of a 2-minute compass dance at 25 Hz with two compasses "
            "(compass1 external, compass2 internal with motor-current interference, mounted "
            "yaw 180 degrees plus a few): flight.bin (ArduPilot 4 DataFlash, as logged: "
            "corrected onboard by the parameters in force) and flight.ulg (PX4 v1.14 ULog, "
            "raw, mag0 and mag1), for info, fit and export. "
            "Each file written is listed on standard output."
        ),
    )
    command.add_argument("dir", metavar="DIR", help="folder to write into (created if missing)")
    command.add_argument(
        "--seed",
        type=non_negative_int,
        default=DEFAULT_SEED,
        metavar="S",
        help="random seed of the noise and the sensors' errors (of the flight's compasses, "
        "whose errors are fixed, the noise only), a whole number >= 0 (default: %(default)s)",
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
    for name, target in zip(_PLAN, targets[: len(_PLAN)], strict=True):
        readings = recordings[name]
        rows = len(next(iter(readings.values())))
        write_sensors(target, readings, extra={"t": np.arange(rows) / RATE_HZ}, force=force)
        lines.append(
            f"wrote {target}: {rows} rows at {RATE_HZ:g} Hz, sensors {', '.join(readings)} "
            f"in nT (for {_PLAN[name][3]})"
        )
    lines.append(_write_imu(path / "imu.csv", seed, force=force))
    lines.extend(_write_flight(path, seed, force=force))
    return lines


def _write_imu(target: Path, seed: int, *, force: bool) -> str:
    """Tumble the IMU of ``imu.csv`` in the flight's field and write its streams."""
    east_north_up = FLIGHT_FIELD_NED[[1, 0, 2]] * np.array([1.0, 1.0, -1.0])
    imu = simulate_imu(
        round(_IMU_SECONDS * RATE_HZ),
        rate_hz=RATE_HZ,
        misalignment=IMU_MISALIGNMENT_DEG,
        delay=IMU_DELAY_S,
        gyro_bias=IMU_GYRO_BIAS,
        field=east_north_up,
        attitude_noise=np.deg2rad(0.05),
        rests=IMU_RESTS,
        rest_seconds=1.5,
        rng=seed,
    )
    attitude = {f"q{axis}": imu.attitude[:, k] for k, axis in enumerate("wxyz")}
    write_sensors(
        target,
        {"mag": imu.magnetometer, "gyro": imu.gyroscope, "acc": imu.accelerometer},
        extra={"t": imu.time, **attitude},
        force=force,
    )
    return (
        f"wrote {target}: {imu.time.size} rows at {RATE_HZ:g} Hz, attitude qw..qz, sensors "
        f"mag (nT), gyro (rad/s), acc (m/s²) (for {_IMU['imu.csv']})"
    )


def example_flight(seed: int = DEFAULT_SEED) -> Flight:
    """The flight that ``flight.bin`` and ``flight.ulg`` log, its raw readings in nT.

    Parameters
    ----------
    seed : int, optional
        Seed of the compasses' noise (their errors are :data:`FLIGHT_COMPASSES`).

    Returns
    -------
    magalign.simulation.Flight
        :data:`FLIGHT_SECONDS` at :data:`FLIGHT_RATE_HZ` in :data:`FLIGHT_FIELD_NED`.
    """
    # Its own stream of the seed, so that the recordings of the CSV files do not change with it.
    return simulate_flight(
        list(FLIGHT_COMPASSES),
        seconds=FLIGHT_SECONDS,
        rate_hz=FLIGHT_RATE_HZ,
        field=FLIGHT_FIELD_NED,
        rng=np.random.default_rng([seed, 1]),
    )


def _write_flight(folder: Path, seed: int, *, force: bool) -> list[str]:
    """Fly the compass dance and write its logs; one line per log written."""
    flight = example_flight(seed)
    lines = []
    for name, what in _LOGS.items():
        target = folder / name
        with atomic_path(target, replace=force) as partial:
            if name.endswith(".bin"):
                write_flight_dataflash(
                    partial, flight, _ARDUPILOT_IN_FORCE, place=FLIGHT_PLACE, utc=FLIGHT_UTC,
                    texts=_ARDUPILOT_BANNER,
                )  # fmt: skip
            else:
                ids = [int(_PX4_IN_FORCE[f"CAL_MAG{n}_ID"]) for n in range(2)]
                write_flight_ulog(
                    partial, flight, _PX4_IN_FORCE, place=FLIGHT_PLACE, utc=FLIGHT_UTC,
                    device_ids=ids,
                )  # fmt: skip
        lines.append(
            f"wrote {target}: {flight.time.size} readings at {FLIGHT_RATE_HZ:g} Hz ({what})"
        )
    return lines


def run(arguments: argparse.Namespace) -> int:
    """Write the examples into ``DIR`` and list them on standard output."""
    for line in write_examples(arguments.dir, seed=arguments.seed, force=arguments.force):
        print(line)
    return EXIT_OK
