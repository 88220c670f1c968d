"""``magalign apply --current COL``: an alignment fitted with a current, applied with the data's.

The corrected values must be those of :meth:`magalign.Alignment.apply` with the current of each
row; a row whose current is missing keeps its row with missing corrected values, as a row whose
sensor values are missing does (or goes, with ``--drop-invalid``); the current column itself is
written through unchanged; the calibration and the data must agree on whether there is a
current, refused in one line otherwise (exit 2).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

import magalign as ma
from magalign.cli import main
from magalign.io.files import apply_file, write_sensors
from magalign.io.tables import numeric_columns

SEED = 20_261_218
N = 2_000
INTERFERENCE = np.array([1.5, -0.8, 2.2])  # nT per ampere, the sensor's axes
OFFSET_NT = np.array([40.0, -25.0, 15.0])
# The output holds float64 values as the shortest text that reads back to them (CSV) or as
# they are (Parquet); the same rows corrected in batches instead of at once may differ in the
# last bit of a matrix product, nothing more.
SAME_VALUES_RTOL = 1e-12
MISSING_CURRENT_ROWS = [5, 6, 700, N - 1]
# The residual of the corrected log against the reference, over the same rows as the fit's
# residual RMS: equal to it but for rows the fit left out (none here but the one at the end).
RESIDUAL_SLACK = 0.05
MISSING_SENSOR_ROWS = [3, 900]


def write_data(path: Path, *, current_name: str = "current", missing: bool = True):
    """Two sensors and a current, some of its values and some of the sensor's missing."""
    sim = ma.simulate(N, noise=2.0, offset=OFFSET_NT, rng=SEED, interference=INTERFERENCE)
    current = np.array(sim.current, dtype=np.float64)
    sensor = np.array(sim.sensor, dtype=np.float64)
    if missing:
        current[MISSING_CURRENT_ROWS] = np.nan
        sensor[MISSING_SENSOR_ROWS, 1] = np.nan
    write_sensors(
        path,
        {"a": sim.reference, "b": sensor},
        extra={"t": np.arange(N) / 50.0, current_name: current},
    )
    return sensor, current


def run(capsys, *arguments: str) -> tuple[int, str, str]:
    code = main(list(arguments))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def fit(capsys, tmp_path: Path, data: Path, current: str | None = "current") -> Path:
    cal = tmp_path / ("cal_current.json" if current else "cal_plain.json")
    extra = ("--current", current) if current else ()
    code, _, err = run(
        capsys, "fit", str(data), "--reference", "a", "--sensor", "b", "--model", "affine",
        "-o", str(cal), "--force", "--quiet", *extra,
    )  # fmt: skip
    assert code == 0, err
    return cal


def read_output(path: Path) -> pa.Table:
    if path.suffix == ".csv":
        return pacsv.read_csv(path)
    return pq.read_table(path)


def expected(cal: ma.Alignment, sensor, current):
    """Alignment.apply on the rows with every value, NaN on the others."""
    good = np.isfinite(sensor).all(axis=1) & np.isfinite(current)
    out = np.full_like(sensor, np.nan)
    out[good] = cal.apply(sensor[good], current=current[good])
    return out, good


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_apply_removes_the_interference_with_each_rows_current(tmp_path, capsys, suffix):
    data = tmp_path / f"flight{suffix}"
    sensor, current = write_data(data)
    cal_path = fit(capsys, tmp_path, data)
    cal = ma.load(cal_path)
    assert cal.current_name == "current"
    out = tmp_path / f"out{suffix}"
    code, stdout, err = run(capsys, "apply", str(data), "-c", str(cal_path), "-o", str(out))
    assert code == 0, err
    table = read_output(out)
    assert table.num_rows == N
    corrected = numeric_columns(table, ["b_x", "b_y", "b_z"])
    want, good = expected(cal, sensor, current)
    np.testing.assert_allclose(corrected[good], want[good], rtol=SAME_VALUES_RTOL, atol=0.0)
    assert np.isnan(corrected[~good]).all()
    # The interference is really removed: without it the values differ by k · current.
    without = cal.apply(sensor[good], current=np.zeros(good.sum()))
    assert np.abs(corrected[good] - without).max() > 10.0 * np.abs(INTERFERENCE).min()
    # The current column is passed through: the same values, missing where they were.
    passed = numeric_columns(table, ["current"])[:, 0]
    np.testing.assert_array_equal(np.isnan(passed), np.isnan(current))
    np.testing.assert_array_equal(passed[~np.isnan(passed)], current[~np.isnan(current)])
    invalid = len(MISSING_CURRENT_ROWS) + len(MISSING_SENSOR_ROWS)
    assert f"{N} of {N} rows" in stdout
    assert "its interference removed with the current 'current'" in stdout
    assert (
        f"{invalid} rows with missing or non-finite values kept with missing corrected values "
        f"({len(MISSING_CURRENT_ROWS)} of them for want of a current)"
    ) in stdout


def test_rows_without_a_current_are_dropped_with_drop_invalid(tmp_path, capsys):
    data = tmp_path / "flight.parquet"
    sensor, current = write_data(data)
    cal_path = fit(capsys, tmp_path, data)
    out = tmp_path / "out.parquet"
    code, stdout, err = run(
        capsys, "apply", str(data), "-c", str(cal_path), "-o", str(out), "--drop-invalid"
    )
    assert code == 0, err
    want, good = expected(ma.load(cal_path), sensor, current)
    table = read_output(out)
    assert table.num_rows == good.sum() == N - 6
    corrected = numeric_columns(table, ["b_x", "b_y", "b_z"])
    np.testing.assert_allclose(corrected, want[good], rtol=SAME_VALUES_RTOL, atol=0.0)
    np.testing.assert_array_equal(numeric_columns(table, ["t"])[:, 0], np.flatnonzero(good) / 50.0)
    assert f"wrote {out}: {N - 6} of {N} rows" in stdout


def test_current_names_another_column_of_the_data(tmp_path, capsys):
    fitted = tmp_path / "fitted.csv"
    write_data(fitted, missing=False)
    cal_path = fit(capsys, tmp_path, fitted)
    other = tmp_path / "other.csv"  # the same flight, its current logged under another name
    sensor, current = write_data(other, current_name="bat_amps", missing=False)
    out = tmp_path / "out.csv"
    code, _, err = run(
        capsys, "apply", str(other), "-c", str(cal_path), "-o", str(out), "--current", "bat_amps"
    )
    assert code == 0, err
    want, _ = expected(ma.load(cal_path), sensor, current)
    corrected = numeric_columns(read_output(out), ["b_x", "b_y", "b_z"])
    np.testing.assert_allclose(corrected, want, rtol=SAME_VALUES_RTOL, atol=0.0)
    # Without --current the calibration's own column is looked for, and is not there.
    code, _, err = run(capsys, "apply", str(other), "-c", str(cal_path), "-o", str(out), "--force")
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert re.search(r"interference of the current 'current', but .* has no column 'current'; "
                     r"name the current column with `--current`", err), err  # fmt: skip


def test_the_calibration_and_the_data_must_agree_on_a_current(tmp_path, capsys):
    data = tmp_path / "flight.csv"
    write_data(data, missing=False)
    plain = fit(capsys, tmp_path, data, current=None)
    with_current = fit(capsys, tmp_path, data)
    out = tmp_path / "out.csv"
    cases = [
        (plain, ("--current", "current"), r"fitted without a current, so `--current` 'current'"),
        (with_current, ("--current", "amps"), r"No column 'amps' \(`--current`\) in"),
    ]
    for cal, extra, message in cases:
        code, _, err = run(capsys, "apply", str(data), "-c", str(cal), "-o", str(out), *extra)
        assert code == 2, err
        assert len(err.strip().splitlines()) == 1, err
        assert re.search(message, err), err
        assert not out.exists()
    # A calibration without a current applies as before, the current column passed through.
    code, stdout, err = run(capsys, "apply", str(data), "-c", str(plain), "-o", str(out))
    assert code == 0, err
    assert "interference" not in stdout


def test_a_current_that_is_no_number_is_refused_with_its_line(tmp_path, capsys):
    data = tmp_path / "flight.csv"
    write_data(data, missing=False)
    cal_path = fit(capsys, tmp_path, data)
    lines = data.read_text().splitlines()
    header = lines[0].split(",")
    column = header.index("current")
    fields = lines[1234].split(",")
    fields[column] = "12;5A"  # one field, not a number
    lines[1234] = ",".join(fields)
    # Missing spellings the CSV reader knows, with blanks around them, are missing currents.
    for line, text in ((10, " NA "), (11, ""), (12, " 3.25 ")):
        fields = lines[line].split(",")
        fields[column] = text
        lines[line] = ",".join(fields)
    broken = tmp_path / "broken.csv"
    broken.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out.csv"
    code, _, err = run(capsys, "apply", str(broken), "-c", str(cal_path), "-o", str(out))
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert "The current column 'current' holds '12;5A' at line 1235, which is no number" in err
    assert not out.exists()
    # With that one value mended, the rest reads as the fit reads it.
    fields = lines[1234].split(",")
    fields[column] = "12.5"
    lines[1234] = ",".join(fields)
    broken.write_text("\n".join(lines) + "\n")
    code, stdout, err = run(capsys, "apply", str(broken), "-c", str(cal_path), "-o", str(out))
    assert code == 0, err
    assert "2 rows with missing or non-finite values" in stdout
    table = read_output(out)
    corrected = numeric_columns(table, ["b_x", "b_y", "b_z"])
    # Text lines 10, 11, 12 are data rows 9, 10, 11.
    assert np.isnan(corrected[[9, 10]]).all()
    assert np.isfinite(corrected[11]).all()
    # Passed through as text, untouched (blanks and all).
    assert lines[12].split(",")[column] == " 3.25 "
    output_lines = out.read_text().splitlines()
    assert output_lines[12].split(",")[column].strip('"') == " 3.25 "


def test_apply_file_takes_the_current_column_by_keyword(tmp_path, capsys):
    data = tmp_path / "flight.parquet"
    sensor, current = write_data(data, current_name="amps")
    cal = ma.load(fit(capsys, tmp_path, data, current="amps"))
    report = apply_file(data, cal, tmp_path / "out.parquet", current="amps")
    assert report.current_name == "amps"
    assert report.rows_current_missing == len(MISSING_CURRENT_ROWS)
    assert report.rows_invalid == len(MISSING_CURRENT_ROWS) + len(MISSING_SENSOR_ROWS)
    want, good = expected(cal, sensor, current)
    corrected = numeric_columns(read_output(tmp_path / "out.parquet"), ["b_x", "b_y", "b_z"])
    np.testing.assert_allclose(corrected[good], want[good], rtol=SAME_VALUES_RTOL, atol=0.0)
    # Its default is the calibration's own column.
    again = apply_file(data, cal, tmp_path / "again.parquet")
    assert again == report
    plain = ma.load(fit(capsys, tmp_path, data, current=None))
    with pytest.raises(ValueError, match=r"fitted without a current, so `current` 'amps'"):
        apply_file(data, plain, tmp_path / "never.parquet", current="amps")


def write_flight_log(path: Path) -> None:
    """A DataFlash log of two compasses, the second disturbed by the motors' current."""
    from flight import SimulatedCompass, fly, soft_iron
    from logwriters import DataFlashLog, compass_messages, current_messages, parameters_messages
    from magalign.autopilots.ardupilot import ArduPilotCompass

    reference = SimulatedCompass("compass1", offset=np.array([5_000.0, -3_000.0, 8_000.0]))
    sensor = SimulatedCompass(
        "compass2",
        distortion=soft_iron((0.98, 1.02, 1.0), 0.01),
        offset=np.array([-4_000.0, 2_000.0, 1_000.0]),
        interference=np.array([250.0, -150.0, 400.0]),  # nT per A
    )
    flight = fly([reference, sensor], seconds=60.0, rate_hz=20.0, rng=4)
    parameters = {
        "COMPASS_OFS_X": 0.0,
        "COMPASS_OFS_Y": 0.0,
        "COMPASS_OFS_Z": 0.0,
        "COMPASS_OFS2_X": 0.0,
        "COMPASS_OFS2_Y": 0.0,
        "COMPASS_OFS2_Z": 0.0,
        "COMPASS_MOTCT": 0.0,
    }
    log = DataFlashLog()
    parameters_messages(log, [(0.0, name, value) for name, value in parameters.items()])
    for instance, name in ((0, "compass1"), (1, "compass2")):
        onboard = ArduPilotCompass.from_parameters(parameters, instance + 1)
        logged = onboard.correct(flight.raw[name] / 100.0)  # mGauss
        compass_messages(log, instance, flight.time, logged, offsets=onboard.offsets)
    current_messages(log, flight.time[::2], flight.current[::2])
    log.write(path)


def test_a_drone_log_is_applied_with_its_current(tmp_path, capsys):
    pytest.importorskip("pymavlink")
    from magalign.io.logs.table import LogReading
    from magalign.io.tables import open_table

    log = tmp_path / "flight.bin"
    write_flight_log(log)
    cal_path = tmp_path / "cal.json"
    code, _, err = run(
        capsys, "fit", str(log), "--reference", "compass1", "--sensor", "compass2",
        "--model", "affine", "--current", "current", "-o", str(cal_path), "--quiet",
    )  # fmt: skip
    assert code == 0, err
    cal = ma.load(cal_path)
    out = tmp_path / "corrected.csv"
    code, stdout, err = run(capsys, "apply", str(log), "-c", str(cal_path), "-o", str(out))
    assert code == 0, err
    assert "its interference removed with the current 'current'" in stdout
    with open_table(log, log=LogReading(unit=cal.unit)) as table:
        names = ["compass2_x", "compass2_y", "compass2_z", "current"]
        rows = np.concatenate([numeric_columns(batch, names) for batch in table.batches(names)])
    want, good = expected(cal, rows[:, :3], rows[:, 3])
    # The current is logged at half the compasses' rate and never extrapolated: the last
    # compass row lies past its last sample.
    assert 0 < (~good).sum() < 3
    corrected = numeric_columns(read_output(out), ["compass2_x", "compass2_y", "compass2_z"])
    assert len(corrected) == len(rows)
    np.testing.assert_allclose(corrected[good], want[good], rtol=SAME_VALUES_RTOL, atol=0.0)
    assert np.isnan(corrected[~good]).all()
    # Corrected into compass1's frame, the current's field removed: what remains is the noise.
    reference = numeric_columns(read_output(out), ["compass1_x", "compass1_y", "compass1_z"])
    residual = np.sqrt(np.mean((corrected[good] - reference[good]) ** 2))
    assert residual < cal.residual_rms.max() * (1.0 + RESIDUAL_SLACK)
