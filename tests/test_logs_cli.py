"""The command line on drone logs: ``info LOG``, ``fit LOG``, ``apply LOG``, and their refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from scipy.spatial.transform import Rotation

import logwriters as lw
from magalign import load
from magalign.cli.main import main
from magalign.io.logs import clear_cache

# compass2 is compass1 turned by this (ZYX Euler angles, degrees).
MOUNTING_DEG = (30.0, -10.0, 5.0)
# Readings are int16 mGauss cut toward zero (within 1 mGauss, 0.58 rms on each axis) of a
# 500 mGauss field, over 6000 rows: the rotation's standard error is about
# 0.58 / 500 / sqrt(6000) rad = 9e-4 degrees; 0.01 degrees is ten of them.
ANGLE_TOLERANCE_DEG = 0.01


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    captured = capsys.readouterr()
    return int(code or 0), captured.out, captured.err


@pytest.fixture(autouse=True)
def _fresh_cache() -> None:
    clear_cache()


def _tumble_log(path: Path) -> Rotation:
    """Two compasses tumbling through every direction, compass2 turned by MOUNTING_DEG."""
    times = np.arange(0.0, 60.0, 0.01)
    turn = Rotation.from_euler("ZYX", np.stack([0.7 * times, 0.45 * times, 0.3 * times], 1))
    field = turn.inv().apply(np.array([200.0, 30.0, 450.0]))
    mounting = Rotation.from_euler("ZYX", MOUNTING_DEG, degrees=True)
    log = lw.DataFlashLog()
    lw.compass_messages(log, 0, times, field)
    lw.compass_messages(log, 1, times, mounting.inv().apply(field))
    lw.current_messages(log, times[::10], np.full(times[::10].size, 4.0))
    # Calibrations that change nothing: raw and as logged are the same readings.
    zero = [f"COMPASS_OFS{n}_{axis}" for n in ("", "2") for axis in "XYZ"]
    lw.parameters_messages(log, [(0.0, name, 0.0) for name in zero])
    log.write(path)
    return mounting


def test_info_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "tumble.bin"
    _tumble_log(path)
    code, out, _ = _run(["info", str(path)], capsys)
    assert code == 0
    assert "compass1 (MAG I=0)" in out
    assert "compass2 (MAG I=1)" in out
    code, out, _ = _run(["info", str(path), "--output", "json", "--unit", "mG"], capsys)
    document = json.loads(out)
    assert [c["name"] for c in document["compasses"]] == ["compass1", "compass2"]
    assert document["unit"] == "mG"
    magnitude = float(np.linalg.norm([200.0, 30.0, 450.0]))
    assert document["compasses"][0]["magnitude_mean"] == pytest.approx(magnitude, abs=1.0)
    assert document["compasses"][0]["coverage"] > 0.5


def test_fit_log_recovers_the_mounting(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "tumble.bin"
    mounting = _tumble_log(path)
    out = tmp_path / "cal.json"
    argv = ["fit", str(path), "--reference", "compass1", "--sensor", "compass2"]
    code, _, err = _run([*argv, "--model", "rotation", "-o", str(out)], capsys)
    assert code == 0, err
    fit = load(out)
    error = Rotation.from_matrix(fit.matrix) * mounting.inv()
    assert np.degrees(error.magnitude()) < ANGLE_TOLERANCE_DEG
    code, _, err = _run([*argv, "--as-logged", "-o", str(tmp_path / "b.json")], capsys)
    assert code == 0, err


def test_apply_log_writes_the_corrected_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import pyarrow.parquet as pq

    path = tmp_path / "tumble.bin"
    _tumble_log(path)
    calibration = tmp_path / "cal.json"
    argv = ["fit", str(path), "--reference", "compass1", "--sensor", "compass2"]
    assert _run([*argv, "--model", "rotation", "-o", str(calibration)], capsys)[0] == 0
    out = tmp_path / "corrected.parquet"
    code, _, err = _run(["apply", str(path), "-c", str(calibration), "-o", str(out)], capsys)
    assert code == 0, err
    table = pq.read_table(out)
    assert table.column_names[:7] == ["time"] + [f"compass{n}_{a}" for n in (1, 2) for a in "xyz"]
    reference = np.stack([table.column(f"compass1_{a}").to_numpy() for a in "xyz"], 1)
    corrected = np.stack([table.column(f"compass2_{a}").to_numpy() for a in "xyz"], 1)
    # Both in nT now: 100 nT a mGauss, and under 1 mGauss of int16 cut in each compass.
    assert np.sqrt(np.mean((reference - corrected) ** 2)) < 100.0
    code, _, err = _run(
        ["apply", str(path), "-c", str(calibration), "-o", str(tmp_path / "out.bin")], capsys
    )
    assert code == 2
    assert "reads but does not write" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--skip-rows", "2"], "`--skip-rows` applies to CSV files only"),
        (["--delimiter", ";"], "`--delimiter` applies to CSV files only"),
        (["--encoding", "cp1252"], "`--encoding` applies to CSV files only"),
        (["--unit", "counts"], "physical unit"),
    ],
)
def test_fit_refuses_csv_options_and_counts_with_a_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    path = tmp_path / "tumble.bin"
    _tumble_log(path)
    argv = ["fit", str(path), "--reference", "compass1", "--sensor", "compass2"]
    code, _, err = _run([*argv, *extra, "-o", str(tmp_path / "c.json")], capsys)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1


def test_missing_compass_and_damaged_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "tumble.bin"
    _tumble_log(path)
    code, _, err = _run(
        ["fit", str(path), "--reference", "compass1", "--sensor", "compass3", "-o", "x.json"],
        capsys,
    )
    assert code == 2
    assert "compass3" in err
    assert len(err.strip().splitlines()) == 1
    damaged = tmp_path / "damaged.bin"
    damaged.write_bytes(b"\x00\x01" + path.read_bytes()[2:200])
    for argv in (
        ["info", str(damaged)],
        ["fit", str(damaged), "--reference", "compass1", "--sensor", "compass2", "-o", "x"],
    ):
        code, _, err = _run(argv, capsys)
        assert code == 2
        assert "not an ArduPilot DataFlash log" in err
        assert len(err.strip().splitlines()) == 1
    nomag = tmp_path / "nomag.bin"
    log = lw.DataFlashLog()
    lw.current_messages(log, np.arange(0.0, 1.0, 0.1), np.ones(10))
    log.write(nomag)
    code, _, err = _run(["info", str(nomag)], capsys)
    assert code == 2
    assert "holds no compass" in err
