"""magalign beside the autopilot world's own tool, pymavlink's ``magfit_WMM.py``, on one log.

A simulated flight (``tests/flight.py``: yaw turning, rolls to ±150°, pitches to ±70°, a motor
current from 4 to 34 A) is written as an ArduPilot DataFlash log
(``magalign.io.logs.simulated``) with two compasses whose truth is known:

- compass1, external (a GPS mast): offsets, soft iron, no current interference;
- compass2, internal (beside the power wires): offsets, soft iron, current interference, and a
  mounting of yaw 180° (``COMPASS_ORIENT2 = 4`` in force) plus a few degrees that the list of
  45° steps cannot hold.

Both tools then fit the same log:

- ``magfit_WMM.py --elliptical`` (offsets, scale, diagonals, off-diagonals against the World
  Magnetic Model's field turned by the log's attitude), with ``--cmot`` for compass2;
- magalign: compass1's intrinsic calibration (ellipsoid, to the same field magnitude), then
  compass2's affine alignment to compass1 with the current as a regressor, exported with
  compass1's exported parameters as the reference's (``export --reference-parameters``).

Each tool's parameters are replayed exactly as the firmware applies them
(:class:`magalign.autopilots.ardupilot.ArduPilotCompass`) on the raw readings, and the
corrected field compared with the simulation's true body field: its RMS error (mGauss) and the
RMS heading error (degrees, from the horizontal field after the true tilt). The field the
simulation uses is pymavlink's own expected field at the log's place, so that magfit_WMM's
model holds exactly.

Run: ``.venv/bin/python benchmarks/bench_magfit.py [--seconds 160] [--rate 10] [--reduce 1]``
(needs ``magalign[ardupilot]``; magfit_WMM takes a minute or two: it is pure Python).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import magalign as ma
from flight import PLACE, SimulatedCompass, fly, soft_iron, turned
from magalign.autopilots.ardupilot import ArduPilotCompass
from magalign.autopilots.export import export_parameters
from magalign.io.logs import read_log
from magalign.io.logs.simulated import write_flight_dataflash

NT_PER_MG = 100.0
ORIENT_YAW_180 = 4

EXTERNAL = SimulatedCompass(
    "compass1",
    distortion=soft_iron((1.04, 0.97, 1.01), 0.02),
    offset=np.array([12_000.0, -8_000.0, 20_000.0]),
    noise=20.0,
)
INTERNAL = SimulatedCompass(
    "compass2",
    mounting=turned(180.0, (2.0, -1.5, 3.0)),
    distortion=soft_iron((0.95, 1.05, 1.02), -0.03),
    offset=np.array([-15_000.0, 9_000.0, 5_000.0]),
    interference=np.array([300.0, -200.0, 500.0]),  # nT per A
    noise=20.0,
)
IN_FORCE = {
    **{
        f"COMPASS_{kind}{suffix}_{axis}": value
        for suffix in ("", "2")
        for axis in "XYZ"
        for kind, value in (("OFS", 0.0), ("DIA", 1.0), ("ODI", 0.0), ("MOT", 0.0))
    },
    "COMPASS_EXTERNAL": 1.0,
    "COMPASS_ORIENT": 0.0,
    "COMPASS_DEV_ID": 592905.0,
    "COMPASS_EXTERN2": 1.0,
    "COMPASS_ORIENT2": float(ORIENT_YAW_180),
    "COMPASS_DEV_ID2": 658945.0,
    "COMPASS_MOTCT": 0.0,
    "AHRS_ORIENTATION": 0.0,
    "AHRS_EKF_TYPE": 3.0,
    "AHRS_TRIM_X": 0.0,
    "AHRS_TRIM_Y": 0.0,
    "AHRS_TRIM_Z": 0.0,
}


def earth_field() -> np.ndarray:
    """pymavlink's expected field (north, east, down) at the log's place, nT."""
    from pymavlink import mavextra

    field = mavextra.expected_earth_field_lat_lon(PLACE[0], PLACE[1])
    return np.array([field.x, field.y, field.z]) * NT_PER_MG


def write_log(path: Path, flight) -> None:
    """The flight as ArduPilot 3 logs it (MAG, MAG2: the layout magfit_WMM reads)."""
    write_flight_dataflash(
        path, flight, IN_FORCE, place=PLACE, utc="2025-08-17T10:00:00", gps_every=10,
        slow_every=1, layout="old",
    )  # fmt: skip


def magfit_wmm(log: Path, mag: int, cmot: bool, reduce: int) -> tuple[dict[str, float], float]:
    """Run pymavlink's magfit_WMM.py on the log; its parameters and its run time, seconds."""
    arguments = [sys.executable, "-m", "pymavlink.tools.magfit_WMM", "--elliptical"]
    arguments += ["--mag", str(mag), "--att-source", "ATT", "--reduce", str(reduce)]
    arguments += ["--save-params", "--save-plot", "--max-diag", "1.5", "--min-diag", "0.6"]
    if cmot:
        arguments.append("--cmot")
    started = time.perf_counter()
    done = subprocess.run(
        [*arguments, str(log)],
        capture_output=True,
        text=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
        check=False,
    )
    elapsed = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"magfit_WMM failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    saved = log.with_name(log.stem + f"-magfit-mag-{mag}.param")
    parameters = {}
    for line in saved.read_text().splitlines():
        name, value = line.split()
        parameters[name] = float(value)
    return parameters, elapsed


def errors(compass: ArduPilotCompass, flight, name: str) -> tuple[float, float]:
    """RMS field error (mGauss) and RMS heading error (degrees) of the firmware's correction."""
    raw = flight.raw[name] / NT_PER_MG
    corrected = compass.correct(raw, current=flight.current)
    truth = flight.body_field / NT_PER_MG
    field_rms = float(np.sqrt(np.mean(np.sum((corrected - truth) ** 2, axis=1))))
    level = flight.attitude.apply  # body to earth, with the true attitude

    def heading(body: np.ndarray) -> np.ndarray:
        earth = level(body)
        return np.degrees(np.arctan2(earth[:, 1], earth[:, 0]))

    difference = (heading(corrected) - heading(truth) + 180.0) % 360.0 - 180.0
    return field_rms, float(np.sqrt(np.mean(difference**2)))


def main() -> None:
    """Fit the log with both tools and print their parameters and errors side by side."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=160.0)
    parser.add_argument("--rate", type=float, default=10.0)
    parser.add_argument("--reduce", type=int, default=1)
    parser.add_argument("--seed", type=int, default=7)
    options = parser.parse_args()

    earth = earth_field()
    flight = fly(
        [EXTERNAL, INTERNAL], seconds=options.seconds, rate_hz=options.rate, rng=options.seed,
        earth=earth,
    )  # fmt: skip
    magnitude = float(np.linalg.norm(earth))
    with tempfile.TemporaryDirectory() as folder:
        log = Path(folder) / "flight.bin"
        write_log(log, flight)
        theirs = {}
        for mag, cmot in ((1, False), (2, True)):
            theirs[mag] = magfit_wmm(log, mag, cmot, options.reduce)

        started = time.perf_counter()
        table = read_log(log).table
        columns = {name: table.column(name).to_numpy() for name in table.column_names}
        rows = np.isfinite(columns["compass2_x"]) & np.isfinite(columns["current"])
        raw = {
            name: np.column_stack([columns[f"{name}_{axis}"][rows] for axis in "xyz"])
            for name in ("compass1", "compass2")
        }
        intrinsic = ma.fit_intrinsic(raw["compass1"], model="ellipsoid", field=magnitude)
        first = export_parameters(intrinsic, firmware="ardupilot", instance=1)
        alignment = ma.fit_alignment(
            raw["compass1"], raw["compass2"], model="affine", current=columns["current"][rows],
            current_name="current", sensor_name="compass2", reference_name="compass1",
        )  # fmt: skip
        second = export_parameters(
            alignment, firmware="ardupilot", instance=2, reference_parameters=first.parameters
        )
        ours_seconds = time.perf_counter() - started

    print(f"Simulated flight: {flight.time.size} samples per compass at {options.rate:g} Hz, ")
    print(f"field {magnitude:.0f} nT; compass2 mounted yaw 180° plus (2.0, -1.5, 3.0)° about")
    print("x, y, z; its interference (3, -2, 5) mGauss/A.\n")
    header = f"{'':10} {'tool':12} {'field RMS':>10} {'heading RMS':>12} {'time':>8}"
    print(header)
    print("-" * len(header))
    for mag, ours in ((1, first), (2, second)):
        name = f"compass{mag}"
        parameters, seconds = theirs[mag]
        wmm = ArduPilotCompass.from_parameters({**IN_FORCE, **parameters}, mag)
        for tool, compass, elapsed in (
            ("magfit_WMM", wmm, seconds),
            ("magalign", ours.compass, ours_seconds),
        ):
            field_rms, heading_rms = errors(compass, flight, name)
            print(f"{name:10} {tool:12} {field_rms:8.2f} mG {heading_rms:10.3f}° {elapsed:7.1f} s")
    print("\nParameters (mGauss; motor terms mGauss per A), beside the truth:")
    print(f"  {'':16} {'truth':>10} {'magfit_WMM':>10} {'magalign':>10}")
    for mag, ours in ((1, first), (2, second)):
        parameters, _ = theirs[mag]
        truth = true_parameters(flight.compasses[f"compass{mag}"], mag)
        keys = [key for key in truth if key in parameters or key in ours.parameters]
        keys += sorted((set(parameters) | set(ours.parameters)) - set(keys))
        for key in keys:
            row = [truth.get(key), parameters.get(key), ours.parameters.get(key)]
            shown = " ".join("{:>10}".format("-" if v is None else f"{v:.3f}") for v in row)
            print(f"  {key:16} {shown}")


def true_parameters(compass: SimulatedCompass, instance: int) -> dict[str, float]:
    """The ArduPilot parameters that correct a simulated compass exactly (mGauss, degrees).

    The body field is ``M D⁻¹ (raw − o − k c)`` (``tests/flight.py``), which ArduPilot writes as
    ``W (R raw + OFS) + MOT c`` with ``R = M`` and the symmetric ``W = M D⁻¹ Mᵀ``.
    """
    from scipy.spatial.transform import Rotation

    suffix = "" if instance == 1 else str(instance)
    mounting, inverse = compass.mounting, np.linalg.inv(compass.distortion)
    soft = mounting @ inverse @ mounting.T
    offsets = -mounting @ compass.offset / NT_PER_MG
    motor = -mounting @ inverse @ compass.interference / NT_PER_MG
    values: dict[str, float] = {}
    for index, axis in enumerate("XYZ"):
        values[f"COMPASS_OFS{suffix}_{axis}"] = float(offsets[index])
        values[f"COMPASS_DIA{suffix}_{axis}"] = float(soft[index, index])
        values[f"COMPASS_MOT{suffix}_{axis}"] = float(motor[index])
    for (row, column), axis in zip(((0, 1), (0, 2), (1, 2)), "XYZ", strict=True):
        values[f"COMPASS_ODI{suffix}_{axis}"] = float(soft[row, column])
    if not np.allclose(mounting, np.eye(3)):
        # A mounting off the list is ArduPilot's ROTATION_CUSTOM_2 (CUST_ROT2_*), which the
        # export takes unless the parameters in force give it to another compass.
        yaw, pitch, roll = Rotation.from_matrix(mounting).as_euler("ZYX", degrees=True)
        values.update({"CUST_ROT2_ROLL": roll, "CUST_ROT2_PITCH": pitch, "CUST_ROT2_YAW": yaw})
    return values


if __name__ == "__main__":
    main()
