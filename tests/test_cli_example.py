"""``magalign example``: the example recordings, and every command of the README fitting them."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from magalign.cli import example
from magalign.cli.main import main

COLUMNS = {
    "turning.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2) for a in "xyz"],
    "survey.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2, 3) for a in "xyz"],
    "raw.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2, 3) for a in "xyz"],
    "delayed.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2) for a in "xyz"],
    "spiky.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2) for a in "xyz"],
    "tumble.csv": ["t", "mag_x", "mag_y", "mag_z"],
    "imu.csv": ["t", "qw", "qx", "qy", "qz"]
    + [f"{name}_{a}" for name in ("mag", "gyro", "acc") for a in "xyz"],
}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("example") / "data"
    assert main(["example", str(folder)]) == 0
    return folder


def _json(capsys, arguments):
    capsys.readouterr()
    assert main([*arguments, "--output", "json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_every_file_with_its_columns_and_time_at_100_hz(data):
    assert sorted(path.name for path in data.iterdir()) == sorted(example.FILES)
    for name, columns in COLUMNS.items():
        with open(data / name, newline="", encoding="utf-8") as file:
            rows = list(csv.reader(file))
        assert rows[0] == columns, name
        assert len(rows) - 1 >= 1000, name
        times = [float(row[0]) for row in rows[1:4]]
        assert times == pytest.approx([0.0, 0.01, 0.02]), name


def test_lists_each_file_on_standard_output(tmp_path, capsys):
    assert main(["example", str(tmp_path / "d")]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert len(lines) == len(example.FILES)
    for line, name in zip(lines, example.FILES, strict=True):
        assert line.startswith(f"wrote {tmp_path / 'd' / name}:"), line
    assert captured.err == ""


def test_the_seed_decides_the_data(tmp_path):
    for folder, seed in (("a", "0"), ("b", "0"), ("c", "1")):
        assert main(["example", str(tmp_path / folder), "--seed", seed]) == 0
    same = (tmp_path / "a" / "raw.csv").read_bytes()
    assert (tmp_path / "b" / "raw.csv").read_bytes() == same
    assert (tmp_path / "c" / "raw.csv").read_bytes() != same


def test_existing_files_are_refused_without_force(tmp_path, capsys):
    folder = tmp_path / "d"
    assert main(["example", str(folder)]) == 0
    before = (folder / "turning.csv").read_bytes()
    capsys.readouterr()
    assert main(["example", str(folder), "--seed", "3"]) == 2
    error = capsys.readouterr().err
    assert "exists" in error
    assert "--force" in error
    assert len(error.splitlines()) == 1
    assert (folder / "turning.csv").read_bytes() == before
    assert main(["example", str(folder), "--seed", "3", "--force"]) == 0
    assert (folder / "turning.csv").read_bytes() != before


@pytest.mark.parametrize("case", ["file", "no parent", "negative seed"])
def test_bad_targets_and_seeds_are_one_line_and_exit_2(tmp_path, capsys, case):
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    arguments = {
        "file": [str(blocker)],
        "no parent": [str(tmp_path / "missing" / "data")],
        "negative seed": [str(tmp_path / "d"), "--seed", "-1"],
    }[case]
    code = _code(["example", *arguments])
    assert code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert error
    assert "Traceback" not in error[-1]
    assert {"file": "not a folder", "no parent": "does not exist", "negative seed": "--seed"}[
        case
    ] in error[-1]
    assert not (tmp_path / "d").exists()
    assert not (tmp_path / "missing").exists()
    assert blocker.read_text() == "x"


def _code(arguments):
    """The exit code of a command, usage errors (SystemExit) included."""
    try:
        return main(arguments)
    except SystemExit as exit:
        return exit.code


def test_the_affine_fit_on_turning_reaches_the_noise(data, capsys):
    out = data.parent / "mag2.json"
    document = _json(
        capsys,
        ["fit", str(data / "turning.csv"), "--reference", "mag1", "--sensor", "mag2",
         "--model", "affine", "-o", str(out)],
    )  # fmt: skip
    assert document["rows"]["used"] == 3000
    # Two raw sensors are related by an affine map exactly: the residual is the noise, ~1.4 nT.
    assert max(document["residual_rms"]) < 2.0
    capsys.readouterr()
    aligned = data.parent / "survey-aligned.csv"
    assert main(["apply", str(data / "survey.csv"), "-c", str(out), "-o", str(aligned)]) == 0


def test_the_array_fit_on_raw_calibrates_three_sensors(data, capsys):
    document = _json(
        capsys,
        ["fit", str(data / "raw.csv"), "--array", "--field", "50000",
         "-o", str(data.parent / "array.json")],
    )  # fmt: skip
    assert sorted(document["intrinsics"]) == ["mag1", "mag2", "mag3"]
    assert sorted(document["alignments"]) == ["mag2", "mag3"]
    # The survey calibrated with it: every sensor reads the field's magnitude, the sensors agree.
    capsys.readouterr()
    out = data.parent / "survey-calibrated.csv"
    survey = str(data / "survey.csv")
    assert main(["apply", survey, "-c", str(data.parent / "array.json"), "-o", str(out)]) == 0
    calibrated = np.genfromtxt(out, delimiter=",", names=True)
    raw = np.genfromtxt(survey, delimiter=",", names=True)
    vectors = {
        name: np.column_stack([calibrated[f"{name}_{axis}"] for axis in "xyz"])
        for name in ("mag1", "mag2", "mag3")
    }
    for name, vector in vectors.items():
        magnitude = np.linalg.norm(vector, axis=1)
        assert np.sqrt(np.mean((magnitude - example.FIELD_NT) ** 2)) < 5.0, name
        assert np.sqrt(np.mean((vector - vectors["mag1"]) ** 2)) < 5.0, name
        before = np.column_stack([raw[f"{name}_{axis}"] for axis in "xyz"])
        assert np.sqrt(np.mean((np.linalg.norm(before, axis=1) - example.FIELD_NT) ** 2)) > 50


def test_the_delay_fit_recovers_the_delay_within_its_error(data, capsys):
    document = _json(
        capsys,
        ["fit", str(data / "delayed.csv"), "--reference", "mag1", "--sensor", "mag2",
         "--model", "rotation", "--fit-delay", "--rate", "100",
         "-o", str(data.parent / "delayed.json")],
    )  # fmt: skip
    error = document["delay_samples"] - example.DELAY_SAMPLES
    assert abs(error) < 4.0 * document["delay_stderr_samples"]
    assert document["delay_seconds"] == pytest.approx(document["delay_samples"] / 100.0)


def test_the_robust_fit_reports_the_spikes(data, capsys):
    document = _json(
        capsys,
        ["fit", str(data / "spiky.csv"), "--reference", "mag1", "--sensor", "mag2",
         "--robust", "tukey", "-o", str(data.parent / "spiky.json")],
    )  # fmt: skip
    spikes = round(example.SPIKE_FRACTION * 3000)
    assert spikes - 5 <= document["outliers"] <= spikes + 5
    assert max(document["residual_rms"]) < 1.0  # 0.5 nT on each sensor: about 0.7


def test_the_plain_fit_on_spiky_is_far_off(data, capsys):
    document = _json(
        capsys,
        ["fit", str(data / "spiky.csv"), "--reference", "mag1", "--sensor", "mag2",
         "-o", str(data.parent / "spiky-plain.json")],
    )  # fmt: skip
    assert max(document["residual_rms"]) > 50.0


def test_the_one_sensor_fit_on_tumble(data, capsys):
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    if "on its own" not in " ".join(capsys.readouterr().out.split()):
        pytest.skip("`magalign fit` has no one-sensor calibration (--sensor with --intrinsic) yet")
    document = _json(
        capsys,
        ["fit", str(data / "tumble.csv"), "--sensor", "mag", "--intrinsic", "ellipsoid",
         "--field", "50000", "-o", str(data.parent / "mag.json")],
    )  # fmt: skip
    # 1 nT of noise on each component of a 50,000 nT field.
    assert document["magnitude_spread"] < 1e-4


def test_help_names_every_file_and_the_seeds_default(capsys):
    with pytest.raises(SystemExit):
        main(["example", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in example.FILES:
        assert name in text
    assert "(default: 0)" in text
    assert "%%" not in text


# ---------------------------------------------------------------------------------------------
# The drone logs: flight.bin and flight.ulg

NT_PER_MGAUSS = 100.0
# A logged MAG component is the onboard-corrected field cut toward zero to whole mGauss (less
# than 1 mGauss off); undoing the logged soft iron (rows of its inverse sum below 1.05) keeps the
# raw reading within 1.05 mGauss, plus float32 rounding: 110 nT.
RAW_FROM_LOGGED_NT = 110.0
# |z| of one estimate against the truth: 15 parameters of the affine fit with current, each
# normal if the stated errors are right, so a bound of 4.5 fails a correct fit with probability
# below 1e-4.
Z_LIMIT = 4.5
# The logs stay small, so that the examples and the README's commands stay quick: 3000 readings
# of two compasses and the attitude take under 0.5 MB in either format.
LOG_BYTES = 600_000


def test_the_logs_are_small_and_seeded(data, tmp_path):
    for name in ("flight.bin", "flight.ulg"):
        assert (data / name).stat().st_size < LOG_BYTES, name
    assert main(["example", str(tmp_path / "other"), "--seed", "1"]) == 0
    assert (tmp_path / "other" / "flight.bin").read_bytes() != (data / "flight.bin").read_bytes()
    # The CSV recordings do not change with the flight's stream of the seed.
    assert main(["example", str(tmp_path / "same")]) == 0
    assert (tmp_path / "same" / "raw.csv").read_bytes() == (data / "raw.csv").read_bytes()


def test_the_flight_field_is_igrfs_at_its_place_and_date():
    pytest.importorskip("ppigrf")
    from magalign.geomagnetic import field_magnitude

    latitude, longitude, altitude = example.FLIGHT_PLACE
    magnitude = field_magnitude(latitude, longitude, altitude, example.FLIGHT_UTC[:10])
    # FLIGHT_FIELD_NED is IGRF's, written to 0.1-1 nT.
    assert np.linalg.norm(example.FLIGHT_FIELD_NED) == pytest.approx(magnitude, abs=1.0)


def test_mag_holds_the_onboard_corrected_field_and_raw_undoes_it(data):
    pytest.importorskip("pymavlink")
    from magalign.autopilots.ardupilot import ArduPilotCompass
    from magalign.io.logs import read_log
    from magalign.io.logs.table import LogReading

    flight = example.example_flight()
    raw = read_log(data / "flight.bin")
    logged = read_log(data / "flight.bin", LogReading(as_logged=True))
    log = raw.content.parameters
    parameters = {name: log.initial(name) for name in log.names}
    for instance, name in ((1, "compass1"), (2, "compass2")):
        columns = [f"{name}_{axis}" for axis in "xyz"]
        table = np.column_stack([raw.table[c].to_numpy() for c in columns])
        as_logged = np.column_stack([logged.table[c].to_numpy() for c in columns])
        assert np.abs(table - flight.raw[name]).max() < RAW_FROM_LOGGED_NT, name
        onboard = ArduPilotCompass.from_parameters(parameters, instance)
        expected = np.trunc(onboard.correct(flight.raw[name] / NT_PER_MGAUSS)) * NT_PER_MGAUSS
        np.testing.assert_allclose(as_logged, expected, atol=1e-6 * NT_PER_MGAUSS)
        # The parameters in force are not the truth: the logged field is far from the raw one.
        assert np.abs(as_logged - flight.raw[name]).max() > 10 * RAW_FROM_LOGGED_NT


def test_the_array_fit_of_flight_bin_finds_compass2_mounted_yaw_180(data, capsys):
    pytest.importorskip("pymavlink")
    import magalign as ma
    from magalign.autopilots.mounting import find_mounting

    out = data.parent / "flight-array.json"
    document = _json(capsys, ["fit", str(data / "flight.bin"), "--array", "-o", str(out)])
    assert sorted(document["alignments"]) == ["compass2"]
    mounting = find_mounting(ma.load(out).alignments["compass2"], firmware="ardupilot")
    assert mounting.listed.name == "ROTATION_YAW_180"
    assert "compass2 is mounted yaw 180" in mounting.verdict()
    capsys.readouterr()
    parm = data.parent / "compass2.parm"
    assert main(["export", str(out), "--format", "ardupilot", "--sensor", "compass2",
                 "-o", str(parm)]) == 0  # fmt: skip
    assert "compass2 is mounted yaw 180" in capsys.readouterr().out
    assert "COMPASS_ORIENT2" in parm.read_text()


def test_the_interference_fit_of_flight_bin_recovers_the_truth(data, capsys):
    pytest.importorskip("pymavlink")
    import magalign as ma

    out = data.parent / "flight-compass2.json"
    code = main(["fit", str(data / "flight.bin"), "--reference", "compass1", "--sensor",
                 "compass2", "--model", "affine", "--current", "current", "-o", str(out),
                 "--quiet"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    alignment = ma.load(out)
    # raw1 = D1 b + o1 and raw2 = D2 M2ᵀ b + o2 + k2 I give raw1 = H raw2 + o + k I.
    reference, sensor = example.FLIGHT_COMPASSES
    matrix = reference.distortion @ sensor.mounting @ np.linalg.inv(sensor.distortion)
    offset = reference.offset - matrix @ sensor.offset
    interference = reference.interference - matrix @ sensor.interference
    truth = np.concatenate([matrix.ravel(), offset, interference])
    z = (np.asarray(alignment.parameters) - truth) / alignment.stderr
    assert np.all(np.abs(z) < Z_LIMIT), z


def test_the_array_fit_of_flight_ulg_finds_mag1_turned_round(data, capsys):
    pytest.importorskip("pyulog")
    import magalign as ma
    from magalign.autopilots.mounting import find_mounting

    out = data.parent / "flight-px4.json"
    document = _json(capsys, ["fit", str(data / "flight.ulg"), "--array", "-o", str(out)])
    assert sorted(document["alignments"]) == ["mag1"]
    mounting = find_mounting(ma.load(out).alignments["mag1"], firmware="px4")
    assert mounting.listed.name == "ROTATION_YAW_180"
    capsys.readouterr()
    # PX4 holds listed rotations only: the few degrees beyond yaw 180 are refused, in one line,
    # unless the approximation is accepted, and then stated.
    params = data.parent / "mag1.params"
    export = ["export", str(out), "--format", "px4", "--sensor", "mag1", "-o", str(params)]
    assert main(export) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1
    assert "ROTATION_YAW_180" in error
    assert "--approximate" in error
    assert not params.exists()
    assert main([*export, "--approximate"]) == 0
    assert "CAL_MAG1_ROT" in params.read_text()
