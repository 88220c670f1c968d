"""One sensor's own calibration from the command line: ``fit --sensor NAME --intrinsic MODEL``.

Without ``--reference`` (and without ``--array``), ``fit`` streams the sensor's columns through
:func:`magalign.fit_intrinsic_source` and writes an intrinsic calibration, which ``apply``
applies (``calibrated = M @ (raw - offset)`` on that sensor's columns) and ``info`` summarises.
The result is the Python API's to rounding. Without ``--field`` the calibrated readings are of
unit magnitude: ``fit`` says so in its summary and ``apply`` warns on standard error that the
columns it writes are in units of the field's magnitude, not in the unit of the data.

The shipped QMC5883L recording (one sensor, raw counts; see tests/test_intrinsic_real.py) is
fitted and applied from the command line too, where the data folder is present.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pytest

import magalign as ma
from magalign.cli import main
from magalign.io.files import apply_file, write_sensors

FIELD_NT = 50_000.0
ROWS = 3000
# The file holds the arrays' values to the digit (Parquet float64), and both read them through
# the same passes: the results agree to rounding.
SAME_ATOL = 1e-9
REAL = Path(__file__).resolve().parents[2] / "shared" / "data"
RECORDING = REAL / "qmc5883l_raw_calibration_filtered.csv"
REAL_HEADER_LINES = 2  # "Fs,50.00" and "Initialization time,60" before the header mx,my,mz


def raw_readings(rng: int = 3) -> np.ndarray:
    """A sensor tumbled in a 50,000 nT field, with gains, soft iron, an offset and noise."""
    generator = np.random.default_rng(rng)
    directions = generator.standard_normal((ROWS, 3))
    field = FIELD_NT * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    distortion = np.array([[1.05, 0.02, -0.01], [0.02, 0.97, 0.03], [-0.01, 0.03, 1.01]])
    offset = np.array([800.0, -350.0, 120.0])
    return field @ distortion.T + offset + generator.normal(0.0, 20.0, (ROWS, 3))


@pytest.fixture
def recording(tmp_path):
    readings = raw_readings()
    path = tmp_path / "raw.parquet"
    write_sensors(path, {"m": readings}, extra={"t": np.arange(ROWS) / 10.0})
    return path, readings


def run(capsys, *arguments: str) -> tuple[int, str, str]:
    code = main(list(arguments))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def magnitudes(path: Path, columns: tuple[str, str, str]) -> np.ndarray:
    table = pacsv.read_csv(path)
    values = np.column_stack([table.column(name).to_numpy() for name in columns])
    return np.linalg.norm(values, axis=1)


def test_fit_apply_and_info_give_the_library_calibration(tmp_path, capsys, recording):
    data, readings = recording
    cal, out = tmp_path / "m.json", tmp_path / "out.csv"
    code, stdout, err = run(
        capsys, "fit", str(data), "--sensor", "m", "--intrinsic", "ellipsoid", "--field", "5e4",
        "-o", str(cal), "--quiet",
    )  # fmt: skip
    assert code == 0, err
    assert "Intrinsic calibration: ellipsoid model" in stdout
    assert "unit magnitude" not in stdout
    fitted = ma.load(cal)
    expected = ma.fit_intrinsic(readings, field=FIELD_NT, model="ellipsoid", sensor_name="m")
    assert isinstance(fitted, ma.Intrinsic)
    assert fitted.sensor_name == "m"
    assert fitted.field == FIELD_NT
    assert fitted.unit == "nT"
    np.testing.assert_allclose(fitted.offset, expected.offset, rtol=0, atol=SAME_ATOL * 1e3)
    np.testing.assert_allclose(fitted.matrix, expected.matrix, rtol=0, atol=SAME_ATOL)

    code, stdout, err = run(capsys, "apply", str(data), "-c", str(cal), "-o", str(out), "--quiet")
    assert code == 0, err
    assert err == ""  # a field was given: nothing to warn about
    assert stdout.count("\n") == 1
    assert "calibrated on its own" in stdout
    corrected = pacsv.read_csv(out)
    values = np.column_stack([corrected.column(f"m_{axis}").to_numpy() for axis in "xyz"])
    np.testing.assert_allclose(values, expected.apply(readings), rtol=0, atol=1e-6)
    assert np.abs(np.linalg.norm(values, axis=1) / FIELD_NT - 1.0).max() < 0.01
    np.testing.assert_array_equal(corrected.column("t").to_numpy(), np.arange(ROWS) / 10.0)

    code, stdout, err = run(capsys, "info", str(cal))
    assert code == 0, err
    assert "intrinsic" in stdout
    assert "ellipsoid model" in stdout


@pytest.mark.parametrize("model", ["ellipsoid", "diagonal", "sphere"])
def test_json_output_is_the_calibration_and_the_rows(tmp_path, capsys, recording, model):
    data, readings = recording
    cal = tmp_path / "m.json"
    code, stdout, err = run(
        capsys, "fit", str(data), "--sensor", "m", "--intrinsic", model, "--unordered",
        "--output", "json", "-o", str(cal), "--quiet",
    )  # fmt: skip
    assert code == 0, err
    document = json.loads(stdout)  # only the document on standard output
    assert document["type"] == "intrinsic"
    assert document["model"] == model
    assert document["field"] is None
    assert document["rows"] == {"read": ROWS, "used": ROWS, "skipped": 0}
    assert document["covariance_kind"].startswith("independent")  # --unordered
    expected = ma.fit_intrinsic(readings, model=model, time_ordered=False)
    np.testing.assert_allclose(document["matrix"], expected.matrix, rtol=1e-9, atol=0)


def test_without_a_field_apply_warns_that_the_values_are_not_in_nt(tmp_path, capsys, recording):
    data, _ = recording
    cal, out = tmp_path / "m.json", tmp_path / "out.csv"
    code, stdout, err = run(
        capsys, "fit", str(data), "--sensor", "m", "--intrinsic", "sphere", "-o", str(cal),
        "--quiet",
    )  # fmt: skip
    assert code == 0, err
    assert "in units of the field's magnitude, not nT" in stdout
    code, stdout, err = run(capsys, "apply", str(data), "-c", str(cal), "-o", str(out), "--quiet")
    assert code == 0, err
    assert err.count("\n") == 1
    assert re.search(r"warning: .*in units of the field's magnitude, near 1, not in nT", err)
    assert "--field" in err
    assert "warning" not in stdout
    assert abs(np.median(magnitudes(out, ("m_x", "m_y", "m_z"))) - 1.0) < 0.05


def test_apply_file_takes_an_intrinsic_calibration_and_warns_without_a_field(tmp_path, recording):
    data, readings = recording
    fitted = ma.fit_intrinsic(readings, sensor_name="m")
    with pytest.warns(ma.CalibrationWarning, match="units of the field's magnitude"):
        report = apply_file(data, fitted, tmp_path / "out.csv")
    assert report.rows_written == ROWS
    named = ma.fit_intrinsic(readings, field=FIELD_NT, sensor_name="m")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ma.CalibrationWarning)
        apply_file(data, named, tmp_path / "out2.csv")


def test_the_robust_fit_sets_spikes_aside(tmp_path, capsys):
    readings = raw_readings(rng=5)
    spiked = readings.copy()
    spiked[::40] += 20_000.0  # 2.5 % spikes
    data = tmp_path / "spiky.csv"
    write_sensors(data, {"m": spiked})
    cal = tmp_path / "m.json"
    code, stdout, err = run(
        capsys, "fit", str(data), "--sensor", "m", "--intrinsic", "ellipsoid", "--field", "5e4",
        "--robust", "tukey", "--output", "json", "-o", str(cal), "--quiet",
    )  # fmt: skip
    assert code == 0, err
    document = json.loads(stdout)
    assert document["outliers"] >= ROWS // 40
    clean = ma.fit_intrinsic(readings, field=FIELD_NT)
    np.testing.assert_allclose(ma.load(cal).offset, clean.offset, rtol=0, atol=5.0)


def test_a_single_sensor_given_array_is_told_the_one_sensor_command(tmp_path, capsys, recording):
    data, _ = recording
    code, stdout, err = run(capsys, "fit", str(data), "--array", "-o", str(tmp_path / "x.json"))
    assert code == 2
    assert stdout == ""
    assert err.count("\n") == 1
    assert "--sensor m --intrinsic MODEL" in err


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--sensor", "m", "--reference", "m"], r"drop --reference \(or give --array"),
        ([], r"name it with --sensor NAME"),
        (["--sensor", "nosuch"], r"nosuch"),
        (["--sensor", "m", "--fit-delay"], r"`--fit-delay` needs a reference"),
        (["--sensor", "m", "--method", "lstsq"], r"--method is an alignment's"),
        (["--sensor", "m", "--model", "rotation"], r"--model is an alignment's"),
        (["--sensor", "m", "--exact", "sensor"], r"--exact is an alignment's"),
        (["--sensor", "m", "--time", "t", "--sensor-time", "t"], r"needs a reference"),
        (["--sensor", "m", "--rate", "10"], r"`--rate` and `--max-delay` go with --fit-delay"),
    ],
)
def test_refusals_are_one_line_usage_errors(tmp_path, capsys, recording, options, message):
    data, _ = recording
    out = tmp_path / "x.json"
    code, stdout, err = run(
        capsys, "fit", str(data), "--intrinsic", "ellipsoid", *options, "-o", str(out)
    )
    assert code == 2, err
    assert stdout == ""
    assert err.count("\n") == 1, err
    assert re.search(message, err), err
    assert not out.exists()


def test_a_field_without_intrinsic_or_array_names_both(tmp_path, capsys, recording):
    data, _ = recording
    code, _, err = run(
        capsys, "fit", str(data), "--sensor", "m", "--reference", "m", "--field", "5e4",
        "-o", str(tmp_path / "x.json"),
    )  # fmt: skip
    assert code == 2
    assert "go with --array or --intrinsic" in err


@pytest.mark.skipif(not RECORDING.exists(), reason=f"{RECORDING} is not there")
def test_the_qmc5883l_recording_works_from_the_command_line(tmp_path, capsys):
    cal, out = tmp_path / "m.json", tmp_path / "calibrated.csv"
    options = ("--skip-rows", str(REAL_HEADER_LINES), "--quiet")
    code, stdout, err = run(
        capsys, "fit", str(RECORDING), "--sensor", "m", "--intrinsic", "ellipsoid",
        "--unit", "counts", "-o", str(cal), *options,
    )  # fmt: skip
    assert code == 0, err
    counts = np.loadtxt(RECORDING, delimiter=",", skiprows=REAL_HEADER_LINES + 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.CalibrationWarning)
        expected = ma.fit_intrinsic(counts, model="ellipsoid", unit="counts")
    fitted = ma.load(cal)
    assert isinstance(fitted, ma.Intrinsic)
    assert fitted.unit == "counts"
    assert fitted.magnitude_spread == pytest.approx(expected.magnitude_spread, rel=1e-9)

    code, _, err = run(capsys, "apply", str(RECORDING), "-c", str(cal), "-o", str(out), *options)
    assert code == 0, err
    assert "not in counts" in err  # calibrated to unit magnitude: said
    magnitude = magnitudes(out, ("mx", "my", "mz"))
    spread = float(magnitude.std() / magnitude.mean())
    library = np.linalg.norm(expected.apply(counts), axis=1)
    assert spread == pytest.approx(float(library.std() / library.mean()), rel=1e-9)
    assert spread < 0.05  # the raw counts spread by 9.7 %

    code, stdout, err = run(capsys, "info", str(cal))
    assert code == 0, err
    assert "Intrinsic calibration: ellipsoid model" in stdout
