"""``magalign info DATA``: a recording summarised (sensors, rows, time, magnitude, coverage)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from magalign.cli.main import main
from magalign.io.survey import survey
from magalign.io.tables import open_table


def _write(path: Path, columns: dict[str, np.ndarray]) -> Path:
    names = list(columns)
    table = np.column_stack([columns[name] for name in names])
    header = ",".join(names)
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.6f")
    return path


def _tumble(n: int, seed: int = 0) -> np.ndarray:
    """Field ``(n, 3)`` nT, 50 000 nT in directions spread over the whole sphere."""
    directions = np.random.default_rng(seed).normal(size=(n, 3))
    return np.asarray(50_000.0 * directions / np.linalg.norm(directions, axis=1, keepdims=True))


def _turn(n: int) -> np.ndarray:
    """Field ``(n, 3)`` nT seen while turning about z: the direction traces one circle."""
    angle = np.linspace(0.0, 4.0 * np.pi, n)
    return 50_000.0 * np.column_stack(
        [0.866 * np.cos(angle), 0.866 * np.sin(angle), np.full(n, 0.5)]
    )


def _recording(path: Path, n: int = 2000) -> Path:
    tumble, turn = _tumble(n), _turn(n)
    return _write(
        path,
        {
            "t": np.arange(n) / 100.0,
            **{f"a_{axis}": tumble[:, index] for index, axis in enumerate("xyz")},
            **{f"b_{axis}": turn[:, index] for index, axis in enumerate("xyz")},
        },
    )


def test_summary_sensors_rows_rate_and_coverage(tmp_path: Path) -> None:
    result = survey(_recording(tmp_path / "rec.csv"))
    assert [sensor.name for sensor in result.sensors] == ["a", "b"]
    assert result.sensors[0].columns == ("a_x", "a_y", "a_z")
    assert result.rows == 2000
    assert result.time_column == "t"
    assert result.rate_hz == pytest.approx(100.0)
    assert result.span_s == pytest.approx(19.99)
    tumble, turn = result.sensors
    assert tumble.coverage > 0.95
    assert turn.coverage < 0.15
    assert tumble.magnitude_mean == pytest.approx(50_000.0, abs=0.01)
    assert tumble.magnitude_std < 0.01
    assert tumble.rows_missing == 0


def test_one_pass_over_batches_agrees_with_whole_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Many small batches give what one batch gives (running sums, merged medians)."""
    path = _recording(tmp_path / "rec.csv", n=500)
    from magalign.io import survey as module

    original = open_table

    def small(*args: object, **kwargs: object) -> object:
        return original(*args, batch_rows=7, **kwargs)  # type: ignore[arg-type]

    whole = survey(path)
    monkeypatch.setattr(module, "open_table", small)
    pieces = survey(path)
    assert pieces.rows == whole.rows
    assert pieces.rate_hz == pytest.approx(whole.rate_hz)
    assert pieces.span_s == pytest.approx(whole.span_s)
    for left, right in zip(pieces.sensors, whole.sensors, strict=True):
        assert left.coverage == right.coverage
        assert left.magnitude_mean == pytest.approx(right.magnitude_mean)
        assert left.magnitude_std == pytest.approx(right.magnitude_std, abs=1e-6)


def test_missing_values_counted_per_sensor(tmp_path: Path) -> None:
    path = _recording(tmp_path / "rec.csv", n=50)
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[1] = ""  # a_x of one row
    lines[5] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    result = survey(path)
    assert [sensor.rows_missing for sensor in result.sensors] == [1, 0]
    assert result.rows == 50


def test_cli_text_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _recording(tmp_path / "rec.csv")
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr()
    assert "2000 rows, 2 sensors" in text.out
    assert "rate 100 Hz" in text.out
    assert "a (a_x, a_y, a_z)" in text.out
    assert text.err == ""
    assert main(["info", str(path), "--output", "json", "--unit", "uT"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["type"] == "recording"
    assert document["rows"] == 2000
    assert document["unit"] == "uT"
    assert document["rate_hz"] == pytest.approx(100.0)
    assert [sensor["name"] for sensor in document["sensors"]] == ["a", "b"]
    assert document["sensors"][0]["coverage"] > 0.95
    assert document["sensors"][1]["coverage"] < 0.15


def test_parquet_and_named_time_column(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    n = 300
    field = _tumble(n)
    path = tmp_path / "rec.parquet"
    pq.write_table(
        pa.table(
            {
                "clock": np.arange(n) / 50.0,
                **{f"m{axis}": field[:, index] for index, axis in enumerate("xyz")},
            }
        ),
        path,
    )
    result = survey(path)
    assert result.time_column is None
    assert result.rate_hz is None
    assert main(["info", str(path), "--time", "clock", "--output", "json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["format"] == "parquet"
    assert document["time_column"] == "clock"
    assert document["rate_hz"] == pytest.approx(50.0)
    assert document["sensors"][0]["columns"] == ["mx", "my", "mz"]


def test_example_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["example", str(tmp_path)]) == 0
    capsys.readouterr()
    assert main(["info", str(tmp_path / "turning.csv"), "--output", "json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert [sensor["name"] for sensor in document["sensors"]] == ["mag1", "mag2"]
    assert document["rate_hz"] == pytest.approx(100.0)


@pytest.mark.parametrize(
    ("content", "name", "message"),
    [
        ("one,two,three\n1,2,3\n", "plain.txt", "neither a calibration file"),
        ("time,bx1,by1,bz1\n0,1,2,3\n", "no-sensor.csv", "holds no sensor"),
    ],
)
def test_neither_recording_nor_calibration(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, name: str, message: str
) -> None:
    path = tmp_path / name
    path.write_text(content)
    assert main(["info", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert message in captured.err
    assert len(captured.err.strip().splitlines()) == 1


def test_calibration_files_unchanged(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    calibration = Path(__file__).parent / "malformed" / "good-cal.json"
    assert main(["info", str(calibration), "--output", "json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["type"] == json.loads(calibration.read_text())["type"] == "alignment"
    assert main(["info", str(calibration)]) == 0
    assert "alignment, format version" in capsys.readouterr().out.splitlines()[0]
    bad = tmp_path / "bad.json"
    bad.write_text("not json")
    assert main(["info", str(bad)]) == 2
    assert "Calibration file is not valid JSON" in capsys.readouterr().err


def test_huge_value_refused_with_its_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _recording(tmp_path / "rec.csv", n=20)
    lines = path.read_text().splitlines()
    cells = lines[4].split(",")
    cells[5] = "1e200"  # b_y of the row on line 5
    lines[4] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert "line 5 holds 1e+200 in column 'b_y'" in err
    assert len(err.strip().splitlines()) == 1


def test_reading_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    field = _tumble(40)
    path = tmp_path / "logger.csv"
    body = "\n".join(",".join(f"{value:.3f}" for value in row) for row in field)
    path.write_text(f"Fs,100\nunits,nT\nq,r,s\n{body}\n")
    assert main(["info", str(path), "--skip-rows", "2", "--columns", "m=q,r,s"]) == 0
    assert "m (q, r, s)" in capsys.readouterr().out
    calibration = Path(__file__).parent / "malformed" / "good-cal.json"
    assert main(["info", str(calibration), "--columns", "m=q,r,s"]) == 2
    assert "`--columns` applies to recordings" in capsys.readouterr().err
