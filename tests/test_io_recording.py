"""Whole recordings read into memory: sensors in nT, time, other columns, the real file."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

import magalign  # noqa: E402 - after the importorskip
from magalign.io import UNITS, Recording, find_sensors, open_table, open_writer, read_sensors  # noqa: E402

REAL_FILE = Path(__file__).parents[2] / "shared" / "data" / "qmc5883l_raw_calibration_filtered.csv"
FORMATS = ["csv", "parquet"]


def write(path: Path, table: pa.Table) -> Path:
    with open_writer(path, table.schema) as writer:
        writer.write_table(table)
    return path


def two_sensor_table(n: int = 200, seed: int = 0) -> tuple[pa.Table, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    reference = rng.normal(size=(n, 3)) * 40.0
    sensor = rng.normal(size=(n, 3)) * 40.0
    table = pa.table(
        {
            "Time": np.arange(n) / 50.0,
            "ref_x": reference[:, 0],
            "ref_y": reference[:, 1],
            "ref_z": reference[:, 2],
            "temperature": rng.normal(size=n),
            "s.X": sensor[:, 0],
            "s.Y": sensor[:, 1],
            "s.Z": sensor[:, 2],
            "label": [f"r{index}" for index in range(n)],
        }
    )
    return table, reference, sensor


@pytest.mark.parametrize("kind", FORMATS)
def test_read_sensors_by_the_convention(tmp_path, kind):
    table, reference, sensor = two_sensor_table()
    path = write(tmp_path / f"rec.{kind}", table)
    recording = read_sensors(path)
    assert list(recording.sensors) == ["ref", "s"]
    assert recording.columns == {"ref": ("ref_x", "ref_y", "ref_z"), "s": ("s.X", "s.Y", "s.Z")}
    for name, expected in (("ref", reference), ("s", sensor)):
        values = recording.sensors[name]
        assert values.dtype == np.float64
        assert values.shape == (200, 3)
        assert np.array_equal(values, expected)
    assert recording.unit == "nT"
    assert recording.field_unit == "nT"
    assert recording.n_samples == 200
    assert recording.time_column == "Time"
    assert np.array_equal(recording.time, np.arange(200) / 50.0)
    assert recording.others.column_names == ["temperature", "label"]
    assert recording.others.column("label").to_pylist() == table.column("label").to_pylist()
    assert recording.others.column("temperature").equals(table.column("temperature"))


@pytest.mark.parametrize(
    ("unit", "canonical"), [("uT", "uT"), ("µT", "uT"), ("gauss", "G"), ("mG", "mG"), ("T", "T")]
)
def test_physical_units_are_converted_to_nanotesla(tmp_path, unit, canonical):
    table, reference, _ = two_sensor_table()
    path = write(tmp_path / "rec.parquet", table)
    recording = read_sensors(path, unit=unit)
    assert recording.unit == canonical
    assert recording.field_unit == "nT"
    assert np.array_equal(recording.sensors["ref"], reference * UNITS[canonical])


def test_counts_stay_counts(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("mx,my,mz\n6202,682,4812\n6177,682,4827\n")
    recording = read_sensors(path, unit="counts")
    assert recording.unit == "counts"
    assert recording.field_unit == "counts"
    assert recording.sensors["m"].tolist() == [[6202, 682, 4812], [6177, 682, 4827]]
    assert recording.time is None
    assert recording.time_column is None
    assert recording.others.num_columns == 0


def test_unknown_unit_is_refused(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("mx,my,mz\n1,2,3\n")
    with pytest.raises(ValueError, match=r"Unknown unit 'nanotesla'; expected one of nT"):
        read_sensors(path, unit="nanotesla")


def test_missing_values_are_kept_as_nan(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("mx,my,mz\n1,,3\nNaN,5,6\n7,8,inf\n")
    values = read_sensors(path).sensors["m"]
    assert np.array_equal(values, [[1, np.nan, 3], [np.nan, 5, 6], [7, 8, np.inf]], equal_nan=True)


def test_pick_sensors_by_name(tmp_path):
    table, _, sensor = two_sensor_table()
    path = write(tmp_path / "rec.csv", table)
    recording = read_sensors(path, sensors=["S"])
    assert list(recording.sensors) == ["S"]  # keyed by the name asked for
    assert recording.columns == {"S": ("s.X", "s.Y", "s.Z")}
    assert np.array_equal(recording.sensors["S"], sensor)
    # The other sensor's columns are "other" columns now, untouched.
    assert recording.others.column_names == ["ref_x", "ref_y", "ref_z", "temperature", "label"]
    assert list(read_sensors(path, sensors="ref").sensors) == ["ref"]


def test_explicit_triplets(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("bx1,by1,bz1,t\n1,2,3,0.0\n4,5,6,0.1\n")
    recording = read_sensors(path, sensors={"s1": ("bx1", "by1", "bz1")})
    assert recording.sensors["s1"].tolist() == [[1, 2, 3], [4, 5, 6]]
    assert recording.time_column == "t"
    assert recording.time.tolist() == [0.0, 0.1]


@pytest.mark.parametrize(
    ("sensors", "message"),
    [
        (["nope"], r"No sensor 'nope' in the data; found sensors: ref, s"),
        (["ref", "ref"], r"`sensors` names a sensor twice: ref, ref\."),
        ([], r"`sensors` is empty"),
        ({}, r"`sensors` is empty"),
        ({"s1": ("ref_x", "ref_y", "nope")}, r"Column 'nope' of sensor 's1' is not in the data"),
    ],
)
def test_bad_sensor_choices(tmp_path, sensors, message):
    table, _, _ = two_sensor_table()
    path = write(tmp_path / "rec.csv", table)
    with pytest.raises(ValueError, match=message):
        read_sensors(path, sensors=sensors)


def test_no_sensor_in_the_file_says_how_to_name_them(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(
        ValueError,
        match=r"^No sensors in '.*rec\.csv': no columns are named NAME_x, NAME_y, NAME_z .*"
        r"\(columns: a, b, c\)\. Name the columns so, or give them explicitly, "
        r"e\.g\. sensors=\{'s1': \('bx', 'by', 'bz'\)\}\.$",
    ):
        read_sensors(path)


def test_non_numeric_sensor_value(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("t,mx,my,mz,note\n0,1,2,3,a\n1,4,five,6,b\n")
    with pytest.raises(
        ValueError, match=r"line 3 holds 'five' in column 'my', which is not a number\."
    ):
        read_sensors(path)


@pytest.mark.parametrize("name", ["time", "TIME", "t", "T", "timestamp", "TimeStamp"])
def test_time_column_is_found_by_name(tmp_path, name):
    path = tmp_path / "rec.csv"
    path.write_text(f"mx,my,mz,{name}\n1,2,3,10\n4,5,6,11\n")
    recording = read_sensors(path)
    assert recording.time_column == name
    assert recording.time.dtype == np.float64
    assert recording.time.tolist() == [10.0, 11.0]
    assert recording.others.num_columns == 0


def test_first_time_column_in_file_order_wins(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("timestamp,mx,my,mz,t\n5,1,2,3,10\n")
    recording = read_sensors(path)
    assert recording.time_column == "timestamp"
    assert recording.others.column_names == ["t"]


def test_time_column_by_name_and_errors(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("clock,mx,my,mz\n1.5,1,2,3\n2.5,4,5,6\n")
    assert read_sensors(path).time is None
    recording = read_sensors(path, time="Clock")
    assert recording.time_column == "clock"
    assert recording.time.tolist() == [1.5, 2.5]
    with pytest.raises(
        ValueError,
        match=r"^No time column 'when' in '.*rec\.csv' \(columns: clock, mx, my, mz\)\.$",
    ):
        read_sensors(path, time="when")
    with pytest.raises(ValueError, match=r"Column 'mx' cannot be both the time and a sensor's"):
        read_sensors(path, time="mx")


def test_time_of_dates_and_times(tmp_path):
    times = pa.array(np.array(["2024-05-01T12:00:00", "2024-05-01T12:00:01"], "datetime64[ms]"))
    table = pa.table({"time": times, "mx": [1.0, 2.0], "my": [3.0, 4.0], "mz": [5.0, 6.0]})
    recording = read_sensors(write(tmp_path / "rec.parquet", table))
    assert recording.time.dtype == np.dtype("datetime64[ms]")
    assert recording.time[1] - recording.time[0] == np.timedelta64(1, "s")


def test_header_lines_are_skipped(tmp_path):
    path = tmp_path / "logger.csv"
    path.write_text("Fs,50.00\nInitialization time,60\nmx,my,mz\n6202,682,4812\n6177,682,4827\n")
    recording = read_sensors(path, unit="counts", skip_rows=2)
    assert recording.sensors["m"].tolist() == [[6202, 682, 4812], [6177, 682, 4827]]
    with pytest.raises(ValueError, match=r"skip them \(`skip_rows`\)"):
        read_sensors(path)


def test_the_real_recording():
    if not REAL_FILE.exists():
        pytest.skip(f"real recording not available at {REAL_FILE}")
    recording = read_sensors(REAL_FILE, unit="counts", skip_rows=2)
    assert list(recording.sensors) == ["m"]
    assert recording.columns == {"m": ("mx", "my", "mz")}
    values = recording.sensors["m"]
    assert values.shape == (22_745, 3)
    assert values[:2].tolist() == [[6202, 682, 4812], [6177, 682, 4827]]
    assert np.isfinite(values).all()
    with open_table(REAL_FILE, skip_rows=2) as table:
        assert find_sensors(table.column_names) == {"m": ("mx", "my", "mz")}


def test_recording_is_frozen(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("mx,my,mz\n1,2,3\n")
    recording = read_sensors(path)
    assert isinstance(recording, Recording)
    with pytest.raises(dataclasses.FrozenInstanceError):
        recording.unit = "uT"  # type: ignore[misc]
    assert "1 samples, sensors m" in repr(recording)


def test_read_sensors_is_public():
    assert magalign.read_sensors is read_sensors
    assert magalign.Recording is Recording
    assert {"read_sensors", "Recording"} <= set(magalign.__all__)


def test_import_magalign_does_not_import_pyarrow():
    code = "import magalign, sys; assert 'pyarrow' not in sys.modules, 'pyarrow imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
