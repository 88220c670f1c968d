"""Drone logs end to end: simulate a flight, write the log, fit, export, replay the firmware.

A DataFlash log and a ULog are written with compasses whose truth is known (offsets, soft
iron, a mounting rotation off the autopilot's list, current interference), read back by
magalign, fitted, exported as the firmware's parameters, and those parameters applied exactly
as the firmware applies them (the models of :mod:`magalign.autopilots`). What the replayed
firmware computes must agree with the truth within the fit's stated standard errors.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magalign as ma
from flight import PLACE, SimulatedCompass, fly, soft_iron, turned
from magalign.autopilots.ardupilot import ArduPilotCompass
from magalign.autopilots.export import export_parameters
from magalign.autopilots.mounting import find_mounting
from magalign.autopilots.paramfiles import read_parameters
from magalign.autopilots.px4 import PX4Magnetometer
from magalign.cli import main
from magalign.io.logs.simulated import write_flight_dataflash, write_flight_ulog

pytest.importorskip("pymavlink")
pytest.importorskip("pyulog")

NT_PER_MG = 100.0
# When the simulated flights were flown: inside the IGRF model's years, for the field at the fix.
FLOWN = "2025-09-01T10:00:00"
# Relative slack on an export's stated approximation: its maximum over field directions is found
# numerically, and the parameter file rounds each value to float32 (6e-8 relative).
STATED_ANGLE_SLACK = 1e-3
NT_PER_GAUSS = 1e5
# |z| of one estimate against the truth: 27 and fewer parameters per test, each normal if the
# stated errors are right, so a bound of 4.5 fails a correct fit with probability below 2e-4.
Z_LIMIT = 4.5
# The angle of a mounting's rest beyond the listed rotation may be off by this many of its
# standard errors (three components: probability below 1e-4 for a correct error).
ANGLE_Z_LIMIT = 4.5

EXTERNAL = SimulatedCompass(
    "compass1",
    distortion=soft_iron((1.03, 0.98, 1.01), 0.02),
    offset=np.array([12_000.0, -8_000.0, 20_000.0]),
    noise=20.0,
)
INTERNAL = SimulatedCompass(
    "compass2",
    mounting=turned(180.0, (2.0, -1.5, 3.0)),
    distortion=soft_iron((0.95, 1.05, 1.02), -0.03),
    offset=np.array([-15_000.0, 9_000.0, 5_000.0]),
    interference=np.array([300.0, -200.0, 500.0]),  # nT per A: 3, -2, 5 mGauss per A
    noise=20.0,
)
# The onboard calibration in force while the log was recorded (not the truth): undone on reading.
LOGGED_COMPASS1 = {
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
}
LOGGED_COMPASS2 = {
    "COMPASS_OFS2_X": 40.0,
    "COMPASS_OFS2_Y": -20.0,
    "COMPASS_OFS2_Z": 10.0,
    "COMPASS_EXTERN2": 0.0,
    "COMPASS_ORIENT2": 0.0,
    "COMPASS_DEV_ID2": 658945.0,
    "AHRS_ORIENTATION": 0.0,
}


def write_dataflash(path: Path, flight) -> None:
    """The flight as ArduPilot logs it: MAG holds the onboard-corrected field, in mGauss."""
    parameters = {**LOGGED_COMPASS1, **LOGGED_COMPASS2, "COMPASS_MOTCT": 0.0}
    write_flight_dataflash(path, flight, parameters, place=PLACE, utc=FLOWN)


def truth_alignment(reference: SimulatedCompass, sensor: SimulatedCompass):
    """``raw_ref ≈ H raw_sensor + o + k current``, the truth of a pairwise fit of raw readings."""
    to_body = sensor.mounting @ np.linalg.inv(sensor.distortion)
    matrix = reference.distortion @ reference.mounting.T @ to_body
    offset = reference.offset - matrix @ sensor.offset
    interference = reference.interference - matrix @ sensor.interference
    return matrix, offset, interference


def run(capsys, *arguments: str) -> tuple[int, str, str]:
    code = main(list(arguments))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_dataflash_round_trip_with_current(tmp_path, capsys):
    flight = fly([EXTERNAL, INTERNAL], seconds=160.0, rate_hz=20.0, rng=3)
    log = tmp_path / "flight.bin"
    write_dataflash(log, flight)

    cal = tmp_path / "compass2.json"
    code, _, err = run(
        capsys, "fit", str(log), "--reference", "compass1", "--sensor", "compass2",
        "--model", "affine", "--current", "current", "-o", str(cal), "--quiet",
    )  # fmt: skip
    assert code == 0, err
    alignment = ma.load(cal)
    assert alignment.current_name == "current"

    parm = tmp_path / "compass2.parm"
    code, _, err = run(
        capsys, "export", str(cal), "--format", "ardupilot", "--instance", "2", "-o", str(parm)
    )
    assert code == 0, err
    exported = ArduPilotCompass.from_parameters(read_parameters(parm), 2)
    assert exported.motor_type == 2  # current

    # The firmware's map of compass2's raw readings, against the truth, in the fit's errors.
    matrix, offset, interference = truth_alignment(EXTERNAL, INTERNAL)
    A, b, k = exported.affine()  # mGauss in, mGauss out: A is unitless
    written = np.concatenate([A.ravel(), b * NT_PER_MG, k * NT_PER_MG])
    truth = np.concatenate([matrix.ravel(), offset, interference])
    z = (written - truth) / alignment.stderr
    assert np.all(np.abs(z) < Z_LIMIT), z

    # The replay reproduces magalign's own correction of the same raw readings.
    raw = flight.raw["compass2"]
    ours = alignment.apply(raw, current=flight.current)
    replayed = exported.correct(raw / NT_PER_MG, current=flight.current) * NT_PER_MG
    np.testing.assert_allclose(replayed, ours, rtol=1e-6, atol=1e-6 * np.abs(ours).max())


def test_dataflash_array_finds_a_mounting_off_the_list(tmp_path, capsys):
    # compass2 mounted yaw 180° plus a few degrees, no current: the array's rotation model.
    internal = SimulatedCompass(
        "compass2",
        mounting=INTERNAL.mounting,
        distortion=INTERNAL.distortion,
        offset=INTERNAL.offset,
        noise=20.0,
    )
    flight = fly([EXTERNAL, internal], seconds=160.0, rate_hz=20.0, rng=4)
    log = tmp_path / "flight.bin"
    write_dataflash(log, flight)
    cal = tmp_path / "array.json"
    code, _, err = run(capsys, "fit", str(log), "--array", "-o", str(cal), "--quiet")
    assert code == 0, err
    array = ma.load(cal)

    # The verdict: yaw 180 of ArduPilot's list, plus the rest, which must be the truth's
    # within its standard error (compass1 is mounted straight, so its frame is the body's).
    mounting = find_mounting(array.alignments["compass2"], firmware="ardupilot")
    assert mounting.listed.name == "ROTATION_YAW_180"
    true_rest = Rotation.from_matrix(internal.mounting @ mounting.listed.matrix.T)
    error = mounting.rest_degrees - np.degrees(true_rest.as_rotvec())
    z = error / np.sqrt(np.diag(mounting.rest_covariance))
    assert np.all(np.abs(z) < ANGLE_Z_LIMIT), (mounting.verdict(), z)
    assert "yaw 180" in mounting.verdict()

    parm = tmp_path / "compass2.parm"
    code, out, err = run(capsys, "export", str(cal), "--format", "ardupilot", "-o", str(parm),
                         "--sensor", "compass2")  # fmt: skip
    assert code == 0, err
    assert "yaw 180" in out
    exported = ArduPilotCompass.from_parameters(read_parameters(parm), 2)
    raw = flight.raw["compass2"]
    ours = array.apply({"compass2": raw})["compass2"]
    replayed = exported.correct(raw / NT_PER_MG) * NT_PER_MG
    np.testing.assert_allclose(replayed, ours, rtol=1e-6, atol=1e-6 * np.abs(ours).max())


def write_ulog(path: Path, flight, calibrations: dict[int, dict[str, float]]) -> None:
    """The flight as PX4 (v1.14) logs it: sensor_mag raw, in Gauss, each at its own instants."""
    parameters: dict[str, float] = {"CAL_MAG_COMP_TYP": 0, "SENS_BOARD_ROT": 0}
    for values in calibrations.values():
        parameters.update(values)
    ids = [int(calibrations[index][f"CAL_MAG{index}_ID"]) for index in sorted(calibrations)]
    write_flight_ulog(path, flight, parameters, place=PLACE, utc=FLOWN, device_ids=ids)


def test_ulog_array_round_trip(tmp_path, capsys):
    internal = SimulatedCompass(
        "mag0",
        distortion=soft_iron((1.02, 0.97, 1.04), 0.015),
        offset=np.array([-4_000.0, 6_000.0, 2_500.0]),
        noise=20.0,
    )
    # Mounted exactly as one of PX4's listed rotations: PX4 holds no custom angles.
    external = SimulatedCompass(
        "mag1",
        mounting=turned(90.0, (0.0, 0.0, 0.0)),
        distortion=soft_iron((0.96, 1.03, 0.99), -0.02),
        offset=np.array([3_000.0, -2_000.0, -5_000.0]),
        noise=20.0,
    )
    flight = fly([internal, external], seconds=160.0, rate_hz=20.0, rng=5)
    log = tmp_path / "flight.ulg"
    calibrations = {
        0: {"CAL_MAG0_ID": 396825, "CAL_MAG0_ROT": -1},
        1: {"CAL_MAG1_ID": 396809, "CAL_MAG1_ROT": 0},
    }
    write_ulog(log, flight, calibrations)

    cal = tmp_path / "array.json"
    code, out, err = run(
        capsys, "fit", str(log), "--array", "--reference", "mag0", "-o", str(cal), "--quiet"
    )
    assert code == 0, err
    assert "IGRF" in err  # the field from the log's GPS fix
    array = ma.load(cal)

    # The alignment's rotation against the truth: mag1's turn into mag0's frame.
    alignment = array.alignments["mag1"]
    error = Rotation.from_matrix(alignment.matrix @ external.mounting.T).as_rotvec()
    turn_covariance = rotation_vector_covariance(alignment)
    z = error / np.sqrt(np.diag(turn_covariance))
    assert np.all(np.abs(z) < ANGLE_Z_LIMIT), z

    params = tmp_path / "mag1.params"
    code, out, err = run(
        capsys, "export", str(cal), "--format", "px4", "--sensor", "mag1", "-o", str(params)
    )
    assert code == 0, err
    assert "yaw 90" in out.lower() or "YAW_90" in out

    # PX4 holds listed rotations only: the fitted rotation's small rest beyond yaw 90 (within
    # its error) is dropped, and the replayed firmware differs from magalign's correction by
    # at most the angle the export states.
    exported = PX4Magnetometer.from_parameters(read_parameters(params), 1)
    assert exported.rotation == 2  # ROTATION_YAW_90
    stated = export_parameters(array, firmware="px4", sensor="mag1").approximation_degrees
    assert stated < ANGLE_Z_LIMIT * np.degrees(np.sqrt(np.trace(turn_covariance)))
    raw = flight.raw["mag1"]
    ours = array.apply({"mag1": raw})["mag1"]
    replayed = exported.correct(raw / NT_PER_GAUSS) * NT_PER_GAUSS
    cosine = np.sum(replayed * ours, axis=1) / np.linalg.norm(replayed, axis=1)
    apart = np.degrees(np.arccos(np.clip(cosine / np.linalg.norm(ours, axis=1), -1.0, 1.0)))
    # The stated angle is a numerical maximum over directions, and the file holds float32s.
    assert apart.max() <= stated * (1 + STATED_ANGLE_SLACK) + 1e-6


def rotation_vector_covariance(alignment) -> np.ndarray:
    """Covariance of the small turn of a rotation alignment, from its Euler angles' (radians²)."""
    angles = np.asarray(alignment.parameters)
    step = 1e-7
    base = Rotation.from_matrix(ma.euler_to_matrix(*angles))
    jacobian = np.empty((3, 3))
    for column in range(3):
        moved = angles.copy()
        moved[column] += step
        turn = Rotation.from_matrix(ma.euler_to_matrix(*moved)) * base.inv()
        jacobian[:, column] = turn.as_rotvec() / step
    return jacobian @ alignment.covariance @ jacobian.T
