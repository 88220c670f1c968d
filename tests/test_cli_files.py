"""Files in, corrected files out: simulate → fit → apply from the command line and from Python."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import magalign as ma
from magalign.cli import main
from magalign.io.columns import convention_columns
from magalign.io.files import apply_file, fit_file, write_columns

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pacsv = pytest.importorskip("pyarrow.csv")

# Exact data: the matrix comes back to rounding of the normal equations (~1e-15), written to
# CSV by pyarrow's shortest round-trip text; 1e-9 leaves room for both.
EXACT_ATOL = 1e-9
# 1 nT on each sensor: the corrected difference reference − sensor has the noise of both,
# sqrt(1 + |h_k|²) ≈ sqrt(2) nT per component for a near-identity H; allow 5 % (sampling
# spread of an RMS over 2000 rows is 1.6 %).
NOISE_NT = 1.0
FLOOR_RTOL = 0.05


def read(path):
    path = str(path)
    return pq.read_table(path) if path.endswith(".parquet") else pacsv.read_csv(path)


def components(table, name):
    return np.column_stack([table.column(f"{name}_{axis}").to_numpy() for axis in "xyz"])


@pytest.mark.parametrize("extension", [".csv", ".parquet"])
def test_round_trip_from_the_command_line_is_exact(tmp_path, extension, capsys):
    data, truth_path = tmp_path / f"rec{extension}", tmp_path / "truth.json"
    cal, out = tmp_path / "cal.json", tmp_path / f"out{extension}"
    assert (
        main(
            [
                "simulate",
                "-o",
                str(data),
                "--truth",
                str(truth_path),
                "--noise",
                "0",
                "--samples",
                "500",
                "--seed",
                "4",
            ]
        )
        == 0
    )
    assert main(["fit", str(data), "--reference", "s1", "--sensor", "s2", "-o", str(cal)]) == 0
    summary = capsys.readouterr().out
    assert "RMS reference − sensor before" in summary
    assert main(["apply", str(data), "-c", str(cal), "-o", str(out)]) == 0
    truth = json.loads(truth_path.read_text())
    fitted = ma.load(cal)
    np.testing.assert_allclose(fitted.matrix, truth["sensors"]["s2"]["matrix"], atol=EXACT_ATOL)
    assert (fitted.reference_name, fitted.sensor_name, fitted.unit) == ("s1", "s2", "nT")
    original, corrected = read(data), read(out)
    assert corrected.column_names == original.column_names
    assert corrected.num_rows == original.num_rows
    np.testing.assert_array_equal(corrected.column("t"), original.column("t"))
    np.testing.assert_array_equal(components(corrected, "s1"), components(original, "s1"))
    np.testing.assert_allclose(
        components(corrected, "s2"), components(original, "s1"), rtol=0, atol=1e-6
    )


def test_round_trip_with_noise_reaches_the_noise_floor(tmp_path):
    data, cal, out = tmp_path / "rec.parquet", tmp_path / "cal.json", tmp_path / "out.parquet"
    assert (
        main(
            [
                "simulate",
                "-o",
                str(data),
                "--noise",
                str(NOISE_NT),
                "--samples",
                "2000",
                "--misalignment-euler",
                "0.8,-0.5,0.3",
                "--degrees",
                "--seed",
                "1",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "fit",
                str(data),
                "--reference",
                "s1",
                "--sensor",
                "s2",
                "--model",
                "rotation",
                "-o",
                str(cal),
                "--output",
                "json",
            ]
        )
        == 0
    )
    assert main(["apply", str(data), "-c", str(cal), "-o", str(out)]) == 0
    corrected = read(out)
    difference = components(corrected, "s1") - components(corrected, "s2")
    rms = np.sqrt(np.mean(difference**2, axis=0))
    np.testing.assert_allclose(rms, np.sqrt(2.0) * NOISE_NT, rtol=FLOOR_RTOL)
    fitted = ma.load(cal)
    np.testing.assert_allclose(
        np.rad2deg(fitted.euler), [0.8, -0.5, 0.3], atol=5 * np.rad2deg(fitted.stderr.max())
    )


def test_python_api_round_trip(tmp_path):
    sim = ma.simulate(
        800, misalignment=[0.01, -0.02, 0.015], offset=[5.0, -3.0, 2.0], noise=0.0, rng=2
    )
    data = tmp_path / "rec.csv"
    write_columns(
        data,
        {
            "ref_x": sim.reference[:, 0],
            "ref_y": sim.reference[:, 1],
            "ref_z": sim.reference[:, 2],
            "mag_x": sim.sensor[:, 0],
            "mag_y": sim.sensor[:, 1],
            "mag_z": sim.sensor[:, 2],
        },
    )
    alignment, report = fit_file(data, reference="ref", sensor="mag", model="affine")
    assert report.rows_read == report.rows_used == 800
    np.testing.assert_allclose(alignment.matrix, sim.truth.matrix, atol=EXACT_ATOL)
    np.testing.assert_allclose(alignment.offset, sim.truth.offset, atol=1e-6)
    result = apply_file(data, alignment, tmp_path / "out.parquet")
    assert (result.rows_read, result.rows_written, result.rows_invalid) == (800, 800, 0)
    np.testing.assert_allclose(
        components(read(tmp_path / "out.parquet"), "mag"), sim.reference, atol=1e-6
    )


def make_recording_with_gaps(tmp_path):
    sim = ma.simulate(300, misalignment=[0.01, 0.0, 0.0], noise=0.5, rng=5)
    readings = {"a": sim.reference.copy(), "b": sim.sensor.copy()}
    columns = {"t": np.arange(300.0), **convention_columns(readings)}
    columns["b_y"][[10, 20]] = np.nan
    columns["a_z"][30] = np.inf
    data = tmp_path / "gaps.parquet"
    write_columns(data, columns)
    return data


def test_fit_skips_and_reports_invalid_rows(tmp_path, capsys):
    data = make_recording_with_gaps(tmp_path)
    assert (
        main(
            [
                "fit",
                str(data),
                "--reference",
                "a",
                "--sensor",
                "b",
                "-o",
                str(tmp_path / "cal.json"),
            ]
        )
        == 0
    )
    assert "300 read, 297 used, 3 skipped" in capsys.readouterr().out
    assert ma.load(tmp_path / "cal.json").n_samples == 297


def test_apply_keeps_invalid_rows_missing_unless_dropped(tmp_path, capsys):
    data = make_recording_with_gaps(tmp_path)
    cal = tmp_path / "cal.json"
    assert main(["fit", str(data), "--reference", "a", "--sensor", "b", "-o", str(cal)]) == 0
    kept = tmp_path / "kept.parquet"
    assert main(["apply", str(data), "-c", str(cal), "-o", str(kept), "--keep-original"]) == 0
    table = read(kept)
    assert table.num_rows == 300
    assert table.column("b_x").null_count == 2  # rows 10 and 20 (b_y missing)
    np.testing.assert_array_equal(table.column("t").to_numpy(), np.arange(300.0))
    np.testing.assert_array_equal(table.column("b_x_uncorrected"), read(data).column("b_x"))
    dropped = tmp_path / "dropped.csv"
    assert main(["apply", str(data), "-c", str(cal), "-o", str(dropped), "--drop-invalid"]) == 0
    assert "2 rows with missing or non-finite values dropped" in capsys.readouterr().out
    assert read(dropped).num_rows == 298


def test_outputs_are_never_overwritten_without_force(tmp_path, capsys):
    data = make_recording_with_gaps(tmp_path)
    cal = tmp_path / "cal.json"
    assert main(["fit", str(data), "--reference", "a", "--sensor", "b", "-o", str(cal)]) == 0
    out = tmp_path / "out.parquet"
    out.write_text("keep me")
    assert main(["apply", str(data), "-c", str(cal), "-o", str(out)]) == 2
    assert out.read_text() == "keep me"
    assert "--force" in capsys.readouterr().err
    before = data.read_bytes()
    assert main(["apply", str(data), "-c", str(cal), "-o", str(data), "--force"]) == 2
    assert data.read_bytes() == before
    assert main(["apply", str(data), "-c", str(cal), "-o", str(out), "--force"]) == 0
    assert read(out).num_rows == 300


def test_unit_of_the_calibration_is_converted_or_refused(tmp_path, capsys):
    sim = ma.simulate(400, misalignment=[0.0, 0.01, 0.0], offset=[100.0, 0.0, 0.0], rng=6)
    micro = convention_columns({"a": sim.reference / 1e3, "b": sim.sensor / 1e3})
    data_ut, data_nt = tmp_path / "ut.csv", tmp_path / "nt.csv"
    write_columns(data_ut, micro)
    write_columns(data_nt, {name: values * 1e3 for name, values in micro.items()})
    cal = tmp_path / "cal.json"
    assert (
        main(
            [
                "fit",
                str(data_ut),
                "--reference",
                "a",
                "--sensor",
                "b",
                "--model",
                "affine",
                "--unit",
                "uT",
                "-o",
                str(cal),
            ]
        )
        == 0
    )
    fitted = ma.load(cal)
    assert fitted.unit == "uT"
    np.testing.assert_allclose(fitted.offset, [0.1, 0.0, 0.0], atol=1e-9)
    out = tmp_path / "out.csv"
    assert main(["apply", str(data_nt), "-c", str(cal), "-o", str(out), "--unit", "nT"]) == 0
    np.testing.assert_allclose(components(read(out), "b"), sim.reference, atol=1e-6)
    capsys.readouterr()
    assert (
        main(
            [
                "apply",
                str(data_nt),
                "-c",
                str(cal),
                "-o",
                str(tmp_path / "x.csv"),
                "--unit",
                "counts",
            ]
        )
        == 2
    )
    assert "counts" in capsys.readouterr().err


def test_info_summarises_a_calibration(tmp_path, capsys):
    sim = ma.simulate(300, misalignment=[0.01, 0.02, 0.03], noise=1.0, rng=7)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    ma.save(fit, tmp_path / "cal.json")
    assert main(["info", str(tmp_path / "cal.json")]) == 0
    text = capsys.readouterr().out
    assert "rotation model" in text
    assert "Euler angles" in text
    assert main(["info", str(tmp_path / "cal.json"), "--output", "json"]) == 0
    assert ma.Alignment.from_dict(json.loads(capsys.readouterr().out)) == fit


def test_interrupted_apply_leaves_no_output(tmp_path):
    """An apply stopped midway (in-process) leaves neither the output nor a temporary file."""
    data = make_recording_with_gaps(tmp_path)
    alignment, _ = fit_file(data, reference="a", sensor="b")
    out = tmp_path / "out.parquet"

    def interrupt(rows: int) -> None:
        raise KeyboardInterrupt

    before = set(os.listdir(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        apply_file(data, alignment, out, progress=interrupt)
    assert set(os.listdir(tmp_path)) == before


def test_killed_apply_leaves_no_file_under_the_final_name(tmp_path):
    """SIGKILL in the middle of a large apply: the output name never holds a partial file."""
    rows = 4_000_000
    rng = np.random.default_rng(8)
    columns = {f"{name}_{axis}": rng.normal(0.0, 3e4, rows) for name in "ab" for axis in "xyz"}
    data = tmp_path / "big.csv"
    write_columns(data, columns)
    sim = ma.simulate(100, misalignment=[0.01, 0.0, 0.0], rng=9)
    calibration = ma.fit_alignment(sim.reference, sim.sensor)
    calibration = type(calibration).from_dict(
        {**calibration.to_dict(), "reference_name": "a", "sensor_name": "b"}
    )
    cal = tmp_path / "cal.json"
    ma.save(calibration, cal)
    out = tmp_path / "out.parquet"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "magalign",
            "apply",
            str(data),
            "-c",
            str(cal),
            "-o",
            str(out),
            "--quiet",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            partial = [name for name in os.listdir(tmp_path) if name.endswith(".partial")]
            if partial and os.path.getsize(tmp_path / partial[0]) > 0:
                break
            if process.poll() is not None:
                break
            time.sleep(0.01)
        assert process.poll() is None, "apply finished before it could be interrupted"
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert not out.exists()
