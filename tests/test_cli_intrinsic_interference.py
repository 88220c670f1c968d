"""One compass, no other to align it to, whose reading moves with the motors' current.

A simulated flight (:func:`magalign.simulation.simulate_flight`) with one compass of known
offset, soft iron and current interference is written as ArduPilot logs it
(:func:`magalign.io.logs.simulated.write_flight_dataflash`: ``MAG`` corrected onboard by the
parameters in force and cut to whole mGauss), then ``magalign fit LOG --sensor compass1
--intrinsic ellipsoid --current current``, ``apply`` and ``export`` to both firmwares; the
exported parameters are replayed with the firmware models (:mod:`magalign.autopilots`) on the
compass's noise-free raw readings and compared with the truth, the body field.

The replay's bound: the error of the corrected reading along any direction ``a`` is
``a·e`` with ``e`` the parameters' error, and ``|a·e| <= sqrt(aᵀ C a) sqrt(eᵀ C⁻¹ e)`` for
every reading at once, with ``eᵀ C⁻¹ e`` chi-square with 12 degrees of freedom where the
covariance ``C`` is right. Its ``1 - FALSE_FAILURE`` quantile bounds every reading's error in
its own standard errors.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import magalign as ma
from magalign.autopilots.ardupilot import ArduPilotCompass
from magalign.autopilots.paramfiles import read_parameters
from magalign.autopilots.px4 import PX4Magnetometer
from magalign.cli import main
from magalign.io.logs.simulated import write_flight_dataflash
from magalign.models import intrinsic_matrix
from magalign.simulation import FlightCompass, simulate_flight

pytest.importorskip("pymavlink")

SEED = 20_261_218
NT_PER_MG = 100.0
NT_PER_GAUSS = 1e5
PLACE = (52.4556, 10.5586, 80.0)
FLOWN = "2025-09-01T10:00:00"
NOISE = 20.0  # nT per component
INTERFERENCE = np.array([300.0, -200.0, 500.0])  # nT per A: 3, -2, 5 mGauss per A
DISTORTION = np.array([[1.04, 0.02, -0.01], [0.02, 0.97, 0.015], [-0.01, 0.015, 1.01]])
OFFSET = np.array([-15_000.0, 9_000.0, 5_000.0])
# The onboard calibration in force while the log was recorded (not the truth): undone on reading.
IN_FORCE = {
    "COMPASS_OFS_X": -100.0,
    "COMPASS_OFS_Y": 60.0,
    "COMPASS_OFS_Z": -150.0,
    "COMPASS_DIA_X": 1.01,
    "COMPASS_DIA_Y": 0.99,
    "COMPASS_DIA_Z": 1.0,
    "COMPASS_EXTERNAL": 1.0,
    "COMPASS_ORIENT": 0.0,
    "COMPASS_DEV_ID": 592905.0,
    "COMPASS_MOTCT": 0.0,
}
FALSE_FAILURE = 1e-6
# Every reading's error within this many of its standard errors (module docstring).
Z_BOUND = float(np.sqrt(stats.chi2.ppf(1.0 - FALSE_FAILURE, 12)))
# The log cuts the corrected field toward zero to whole mGauss (100 nT): a step whose uniform
# error (29 nT RMS) is beside the noise; apply's output against the truth within 1.5 times the
# two together (the fit's own error is far smaller).
QUANTUM = 100.0
APPLY_RMS = 1.5 * float(np.hypot(NOISE, QUANTUM / np.sqrt(12.0)))


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    folder = tmp_path_factory.mktemp("own")
    compass = FlightCompass(
        "compass1",
        distortion=DISTORTION,
        offset=OFFSET,
        interference=INTERFERENCE,
        noise=NOISE,
    )
    flight = simulate_flight([compass], rng=SEED)
    log = folder / "flight.bin"
    write_flight_dataflash(log, flight, IN_FORCE, place=PLACE, utc=FLOWN)
    field = float(np.linalg.norm(flight.body_field[0]))
    return folder, log, flight, field


def _fit(folder: Path, log: Path, field: float) -> Path:
    out = folder / "own.json"
    command = ["fit", str(log), "--sensor", "compass1", "--intrinsic", "ellipsoid"]
    command += ["--current", "current", "--field", f"{field:.6f}", "-o", str(out), "--force"]
    assert main(command) == 0
    return out


def test_fit_recovers_the_interference(flown, capsys):
    folder, log, _, field = flown
    fit = ma.load(_fit(folder, log, field))
    assert isinstance(fit, ma.Intrinsic)
    assert fit.current_name == "current"
    assert fit.stderr is not None
    z = (fit.interference - INTERFERENCE) / fit.stderr[-3:]
    assert np.all(np.abs(z) < Z_BOUND), z
    printed = capsys.readouterr().out
    assert "calibrated = M @ (raw - offset - k · current)" in printed
    assert "current interference ('current'" in printed


def test_apply_removes_the_interference(flown, tmp_path):
    folder, log, flight, field = flown
    calibration = _fit(folder, log, field)
    out = tmp_path / "corrected.csv"
    assert main(["apply", str(log), "-c", str(calibration), "-o", str(out)]) == 0
    with out.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    corrected = np.array(
        [[float(row[f"compass1_{axis}"] or "nan") for axis in "xyz"] for row in rows]
    )
    assert corrected.shape == flight.body_field.shape
    good = np.isfinite(corrected).all(axis=1)
    assert good.sum() >= corrected.shape[0] - 2  # the first rows may have no current yet
    error = corrected[good] - flight.body_field[good]
    assert float(np.sqrt(np.mean(error**2))) < APPLY_RMS
    # Without the current's term the corrected field would be off by M k I: thousands of nT.
    assert float(np.max(np.abs(INTERFERENCE))) * float(flight.current.min()) > 10 * APPLY_RMS


def test_apply_refuses_a_missing_current_column(flown, tmp_path, capsys):
    folder, log, _, field = flown
    calibration = _fit(folder, log, field)
    capsys.readouterr()
    out = tmp_path / "x.csv"
    code = main(["apply", str(log), "-c", str(calibration), "-o", str(out), "--current", "amps"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "amps" in err
    assert len(err.splitlines()) == 1


def test_array_with_a_current_stays_refused(flown, tmp_path, capsys):
    _, log, _, _ = flown
    out = tmp_path / "x.json"
    assert main(["fit", str(log), "--array", "--current", "current", "-o", str(out)]) == 2
    assert "not --array yet" in capsys.readouterr().err


def _clean_raw(flight) -> np.ndarray:
    """The compass's raw readings without noise, nT."""
    compass = flight.compasses["compass1"]
    return (
        flight.body_field @ compass.distortion.T
        + compass.offset
        + np.outer(flight.current, compass.interference)
    )


def _stated_error(fit: ma.Intrinsic, raw: np.ndarray, current: np.ndarray) -> np.ndarray:
    """The standard error of each component of each corrected reading, nT, ``(N, 3)``.

    From the fit's covariance through the map's Jacobian in its parameters (central
    differences: the map is linear in the offset and k, quadratic nowhere).
    """
    assert fit.covariance is not None

    def corrected(parameters: np.ndarray) -> np.ndarray:
        matrix = intrinsic_matrix("ellipsoid", parameters[3:9])
        return (raw - parameters[:3] - np.outer(current, parameters[9:])) @ matrix.T

    theta = fit.parameters
    steps = 1e-6 * np.maximum(np.abs(theta), 1.0)
    columns = []
    for index, step in enumerate(steps):
        shift = np.zeros_like(theta)
        shift[index] = step
        columns.append((corrected(theta + shift) - corrected(theta - shift)) / (2 * step))
    jacobian = np.stack(columns, axis=-1)  # (N, 3, p)
    variance = np.einsum("nip,pq,niq->ni", jacobian, fit.covariance, jacobian)
    return np.asarray(np.sqrt(variance))


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_export_replays_to_the_truth(flown, tmp_path, capsys, firmware):
    folder, log, flight, field = flown
    calibration = _fit(folder, log, field)
    fit = ma.load(calibration)
    suffix = ".parm" if firmware == "ardupilot" else ".params"
    out = tmp_path / f"own{suffix}"
    command = ["export", str(calibration), "--format", firmware, "-o", str(out)]
    if firmware == "px4":
        command += ["--instance", "0"]
    capsys.readouterr()
    assert main(command) == 0
    written = read_parameters(out)
    raw = _clean_raw(flight)
    if firmware == "ardupilot":
        assert written["COMPASS_MOTCT"] == 2
        # In the corrected frame, mGauss per A: -M k.
        motor = np.array([written[f"COMPASS_MOT_{axis}"] for axis in "XYZ"])
        np.testing.assert_allclose(
            motor, -fit.matrix @ fit.interference / NT_PER_MG, rtol=1e-6, atol=1e-6
        )
        compass = ArduPilotCompass.from_parameters({**IN_FORCE, **written}, 1)
        replayed = compass.correct(raw / NT_PER_MG, current=flight.current) * NT_PER_MG
    else:
        assert written["CAL_MAG_COMP_TYP"] == 2
        # On the raw reading, Gauss per kA: -k.
        compensation = np.array([written[f"CAL_MAG0_{axis}COMP"] for axis in "XYZ"])
        np.testing.assert_allclose(
            compensation, -fit.interference * 1000.0 / NT_PER_GAUSS, rtol=1e-6, atol=1e-9
        )
        magnetometer = PX4Magnetometer.from_parameters(written, 0)
        power = flight.current / 1000.0  # UpdatePower: the battery current in kA
        replayed = magnetometer.correct(raw / NT_PER_GAUSS, power=power) * NT_PER_GAUSS
    # The firmware's own correction is magalign's (to the parameter file's float32 digits) ...
    np.testing.assert_allclose(
        replayed, fit.apply(raw, current=flight.current), rtol=0, atol=1e-5 * field
    )
    # ... and reproduces the truth within the fit's stated errors.
    z = (replayed - flight.body_field) / _stated_error(fit, raw, flight.current)
    assert float(np.max(np.abs(z))) < Z_BOUND


def test_robust_fit_with_a_current(flown, tmp_path, capsys):
    _, log, _, field = flown
    out = tmp_path / "robust.json"
    command = ["fit", str(log), "--sensor", "compass1", "--intrinsic", "ellipsoid"]
    command += ["--current", "current", "--field", f"{field:.6f}", "--robust", "huber"]
    assert main([*command, "-o", str(out)]) == 0
    fit = ma.load(out)
    assert fit.loss == "huber"
    assert fit.stderr is not None
    assert np.all(np.abs(fit.interference - INTERFERENCE) < Z_BOUND * fit.stderr[-3:])
    assert "reweighted passes" in capsys.readouterr().out


# simulate_flight's current follows its throttle exactly: 4 A + 30 A per 0.6 of throttle above
# 0.05, so the interference per unit of throttle is k times this many amperes.
AMPERES_PER_THROTTLE = 30.0 / 0.6


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_a_throttle_exports_as_throttle_compensation(flown, tmp_path, firmware):
    _, log, flight, field = flown
    calibration = tmp_path / "throttle.json"
    command = ["fit", str(log), "--sensor", "compass1", "--intrinsic", "ellipsoid"]
    command += ["--current", "throttle", "--field", f"{field:.6f}", "-o", str(calibration)]
    assert main(command) == 0
    fit = ma.load(calibration)
    assert fit.current_name == "throttle"
    assert fit.stderr is not None
    z = (fit.interference - AMPERES_PER_THROTTLE * INTERFERENCE) / fit.stderr[-3:]
    assert np.all(np.abs(z) < Z_BOUND), z
    out = tmp_path / ("own.parm" if firmware == "ardupilot" else "own.params")
    command = ["export", str(calibration), "--format", firmware, "-o", str(out)]
    assert main([*command, "--instance", "1" if firmware == "ardupilot" else "0"]) == 0
    written = read_parameters(out)
    raw = _clean_raw(flight)
    if firmware == "ardupilot":
        assert written["COMPASS_MOTCT"] == 1
        compass = ArduPilotCompass.from_parameters({**IN_FORCE, **written}, 1)
        replayed = compass.correct(raw / NT_PER_MG, throttle=flight.throttle) * NT_PER_MG
    else:
        assert written["CAL_MAG_COMP_TYP"] == 1
        magnetometer = PX4Magnetometer.from_parameters(written, 0)
        replayed = magnetometer.correct(raw / NT_PER_GAUSS, power=flight.throttle) * NT_PER_GAUSS
    np.testing.assert_allclose(
        replayed, fit.apply(raw, current=flight.throttle), rtol=0, atol=1e-5 * field
    )
