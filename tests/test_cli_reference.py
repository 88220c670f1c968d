"""``magalign fit --attitude`` and ``--gyro`` on the example IMU (``magalign example``'s imu.csv).

The IMU's magnetometer is turned from the body by known angles, 8 ms late, its gyroscope
biased (magalign.cli.example: IMU_*); every path recovers them within a few of its stated
errors, writes an alignment that ``apply`` uses, and refuses what does not go with it in one
line, exit 2.
"""

from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

import magalign as ma
from magalign.attitude import field_in_body
from magalign.cli import example
from magalign.cli.main import main
from magalign.io.files import write_sensors

QUATERNION = "qw,qx,qy,qz"
GYRO = "gyro_x,gyro_y,gyro_z"
# The example's field (the flight's place and date) as east, north, up, nT.
FIELD = example.FLIGHT_FIELD_NED[[1, 0, 2]] * np.array([1.0, 1.0, -1.0])
FIELD_TEXT = ",".join(f"{value:.1f}" for value in FIELD)
# Estimates within this many of their stated standard errors (a test of the errors too).
SIGMAS = 4.0


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("imu")
    assert main(["example", str(folder / "x")]) == 0
    return folder / "x"


def _fit_json(capsys, data, tmp_path, *arguments):
    out = tmp_path / "cal.json"
    capsys.readouterr()
    code = main(["fit", str(data / "imu.csv"), "--sensor", "mag", *arguments, "-o", str(out)])
    assert code == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out), ma.load(out)


def _within(values, truth, errors):
    values, truth, errors = (np.asarray(x, dtype=float) for x in (values, truth, errors))
    assert np.all(np.abs(values - truth) < SIGMAS * errors), (values, truth, errors)


def test_attitude_with_the_fitted_field_and_delay(capsys, data, tmp_path):
    document, alignment = _fit_json(
        capsys, data, tmp_path, "--attitude", QUATERNION, "--fit-field", "--fit-delay",
        "--time", "t", "--output", "json",
    )  # fmt: skip
    reference = document["reference"]
    names = reference["parameter_names"]
    assert names == ["alpha", "beta", "gamma", "field_east", "field_north", "field_up", "delay"]
    values, errors = np.array(reference["parameters"]), np.array(reference["stderr"])
    _within(np.rad2deg(values[:3]), example.IMU_MISALIGNMENT_DEG, np.rad2deg(errors[:3]))
    _within(values[3:6], FIELD, errors[3:6])
    _within(values[6], example.IMU_DELAY_S, errors[6])
    assert reference["kind"] == "attitude"
    assert alignment.reference_kind == "attitude"
    assert alignment.reference_field_source == "fitted"
    assert np.allclose(alignment.reference_field, values[3:6])
    assert alignment.delay_seconds == pytest.approx(values[6])
    assert document["rows"] == {"read": 6000, "used": 6000, "skipped": 0}


def test_attitude_with_a_given_field_and_the_text_summary(capsys, data, tmp_path):
    out = tmp_path / "given.json"
    code = main(
        ["fit", str(data / "imu.csv"), "--sensor", "mag", "--attitude", QUATERNION,
         "--field-vector", FIELD_TEXT, "--fit-delay", "--rate", "100", "-o", str(out)]
    )  # fmt: skip
    text = capsys.readouterr().out
    assert code == 0
    assert "Reference: the attitude 'qw,qx,qy,qz' (wxyz, body to ENU)" in text
    assert "delay of the magnetometer" in text
    alignment = ma.load(out)
    _within(
        np.rad2deg(alignment.euler), example.IMU_MISALIGNMENT_DEG, alignment.euler_stderr_degrees
    )
    assert alignment.reference_field_source == "given"


def test_gyroscope_with_bias_and_delay(capsys, data, tmp_path):
    document, alignment = _fit_json(
        capsys, data, tmp_path, "--gyro", GYRO, "--fit-delay", "--time", "t", "--output", "json"
    )
    reference = document["reference"]
    names = reference["parameter_names"]
    values, errors = np.array(reference["parameters"]), np.array(reference["stderr"])
    _within(np.rad2deg(values[:3]), example.IMU_MISALIGNMENT_DEG, np.rad2deg(errors[:3]))
    bias = [names.index(name) for name in ("bias_x", "bias_y", "bias_z")]
    _within(values[bias], example.IMU_GYRO_BIAS, errors[bias])
    delay = names.index("delay")
    _within(values[delay], example.IMU_DELAY_S, errors[delay])
    assert alignment.reference_kind == "gyroscope"
    assert alignment.model == "rotation"


def test_the_calibration_applies_into_the_body_frame(capsys, data, tmp_path):
    _, alignment = _fit_json(
        capsys, data, tmp_path, "--attitude", QUATERNION, "--fit-field", "--output", "json"
    )
    corrected = tmp_path / "corrected.csv"
    assert main(["apply", str(data / "imu.csv"), "-c", str(tmp_path / "cal.json"),
                 "-o", str(corrected)]) == 0  # fmt: skip
    with open(corrected, newline="", encoding="utf-8") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 6000
    mag = np.array([[float(row[f"mag_{a}"]) for a in "xyz"] for row in rows])
    attitude = np.array([[float(row[c]) for c in QUATERNION.split(",")] for row in rows])
    seen = field_in_body(attitude, alignment.reference_field)
    # Corrected, the magnetometer reads the field seen through the attitude, to its residual.
    residual = np.sqrt(np.mean(np.sum((mag - seen) ** 2, axis=1)))
    assert residual < 2.0 * np.sqrt(np.sum(np.square(alignment.residual_rms)))


@pytest.mark.parametrize(
    ("arguments", "needle"),
    [
        (["--attitude", QUATERNION], "needs the Earth's field"),
        (["--attitude", QUATERNION, "--fit-field", "--reference", "mag"], "drop --reference"),
        (["--attitude", QUATERNION, "--fit-field", "--gyro", GYRO], "not both"),
        (["--attitude", "qw,qx,qy", "--fit-field", "--attitude-convention", "wxyz"], "four"),
        (["--attitude", QUATERNION, "--field-vector", FIELD_TEXT, "--fit-field"], "one way"),
        (["--attitude", "qw,qx,nope,qz", "--fit-field"], "No column 'nope'"),
        (["--gyro", GYRO, "--rate", "50"], "disagrees with the time column"),
        (["--gyro", GYRO, "--rate", "100", "--model", "linear"], "rotation only"),
        (["--fit-field", "--reference", "mag"], "go with --attitude"),
        (["--gyro-unit", "deg/s", "--reference", "mag"], "go with --gyro"),
        (["--attitude", QUATERNION, "--fit-field", "--robust", "huber"], "--robust"),
        (["--gyro", GYRO, "--follow"], "--follow"),
    ],
)
def test_what_does_not_go_is_refused_in_one_line(capsys, data, tmp_path, arguments, needle):
    capsys.readouterr()
    code = main(
        ["fit", str(data / "imu.csv"), "--sensor", "mag", *arguments, "-o",
         str(tmp_path / "no.json")]
    )  # fmt: skip
    error = capsys.readouterr().err
    assert code == 2
    assert len(error.strip().splitlines()) == 1, error
    assert needle in error
    assert not (tmp_path / "no.json").exists()


def test_the_html_report_builds_the_attitudes_reference_again(capsys, data, tmp_path):
    calibration, page = tmp_path / "body.json", tmp_path / "body.html"
    code = main(
        ["fit", str(data / "imu.csv"), "--sensor", "mag", "--attitude", QUATERNION,
         "--fit-field", "-o", str(calibration), "--report", str(page)]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    html = page.read_text(encoding="utf-8")
    assert "<h2>Verdict:" in html
    # The residual after is the fit's (about 100 nT of 50,000), not the raw difference's.
    text = re.sub(r"<[^>]+>", " ", html)
    share = re.search(r"misfit\s*:\s*residual ([0-9.]+)% of the field", text)
    assert share is not None
    assert float(share.group(1)) < 1.0
    again = tmp_path / "again.html"
    assert main(["report", str(data / "imu.csv"), "-c", str(calibration), "-o", str(again)]) == 0
    assert "Verdict:" in again.read_text(encoding="utf-8")
    # Without the attitude's columns the page cannot be built, and says why in one line.
    alignment = ma.load(calibration)
    document = alignment.to_dict()
    document["reference_name"] = "qw,qx,qy,nope"
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps(document), encoding="utf-8")
    capsys.readouterr()
    code = main(
        ["report", str(data / "imu.csv"), "-c", str(broken), "-o", str(tmp_path / "x.html")]
    )
    error = capsys.readouterr().err
    assert code == 2
    assert "No column 'nope'" in error
    assert len(error.strip().splitlines()) == 1


def test_the_accelerometer_checks_the_alignment_at_the_rests(capsys, data, tmp_path):
    document, _ = _fit_json(
        capsys, data, tmp_path, "--attitude", QUATERNION, "--fit-field", "--fit-delay",
        "--accel", "acc_x,acc_y,acc_z", "--output", "json",
    )  # fmt: skip
    dip = document["dip_check"]
    assert dip["rests"] == example.IMU_RESTS
    # Aligned, the dip is the same at every rest to the noise; unaligned it spreads by the
    # misalignment's degrees, whose turn moves it with the orientation.
    assert dip["p_value"] > 0.001
    assert dip["spread_without_alignment_degrees"] > 20.0 * dip["spread_degrees"]
    assert np.mean(dip["dip_degrees"]) == pytest.approx(
        np.degrees(np.arctan2(-FIELD[2], np.hypot(FIELD[0], FIELD[1]))), abs=0.05
    )


def test_too_few_rests_are_said_and_the_fit_stands(capsys, tmp_path):
    # An IMU that never stops: the check says why there is none, the fit is written.
    imu = ma.simulate_imu(3000, rng=3)
    moving = tmp_path / "moving.csv"
    attitude = {f"q{axis}": imu.attitude[:, k] for k, axis in enumerate("wxyz")}
    write_sensors(
        moving,
        {"mag": imu.magnetometer, "acc": imu.accelerometer},
        extra={"t": imu.time, **attitude},
    )
    out = tmp_path / "moving.json"
    code = main(
        ["fit", str(moving), "--sensor", "mag", "--attitude", QUATERNION, "--fit-field",
         "--accel", "acc_x,acc_y,acc_z", "-o", str(out)]
    )  # fmt: skip
    text = capsys.readouterr().out
    assert code == 0
    assert "check: no dip check:" in text
    assert "hold the sensor still" in text
    assert out.exists()
