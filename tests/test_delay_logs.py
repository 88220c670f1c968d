"""``magalign fit --fit-delay`` on drone logs and files whose first or last rows are missing.

A drone log is read as a table on the first compass's instants (:mod:`magalign.io.logs.table`):
the second compass, resampled onto them and never extrapolated, has no value in the rows before
its first sample or after its last. Those runs at the very start and end of the rows are left
out of the delay fit and counted (the rows that remain are still evenly sampled); a row missing
inside the rows would break the constant rate, and is still refused, in one line.

The synthetic DataFlash log holds a flight read at 200 Hz: ``compass1`` logged every tenth
instant (20 Hz), ``compass2`` every tenth instant too but 15 ms later, each of its readings the
field ``LEAD_S`` seconds after its own timestamp. So on ``compass1``'s instants, ``compass2``
row ``i`` holds the field at ``(i + LEAD_S * 20) / 20`` s: a delay of ``LEAD_S * 20`` samples in
the convention of :func:`magalign.simulate_turning` and :func:`magalign.fit_delay`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

import magalign as ma
from flight import SimulatedCompass, fly, soft_iron, turned
from logwriters import DataFlashLog, compass_messages, parameters_messages
from magalign.cli import main
from magalign.io.files import sensor_source, write_columns, write_sensors

NT_PER_MG = 100.0
FINE_RATE_HZ = 200.0
STEP = 10  # fine instants per logged sample: 20 Hz logs
LOG_RATE_HZ = FINE_RATE_HZ / STEP
SECOND_START = 3  # compass2 logged 3 fine instants (15 ms) after compass1
LEAD = 16  # fine instants: compass2 reads the field 80 ms after its timestamp
LEAD_S = LEAD / FINE_RATE_HZ
DELAY_SAMPLES = LEAD_S * LOG_RATE_HZ  # 1.6 samples at 20 Hz
# |z| of the fitted delay against the truth: normal if the stated error is right, so a bound of
# 4.5 fails a correct fit with probability below 1e-5.
Z_LIMIT = 4.5

REFERENCE = SimulatedCompass(
    "compass1",
    distortion=soft_iron((1.02, 0.99, 1.01), 0.01),
    offset=np.array([8_000.0, -5_000.0, 12_000.0]),
    noise=20.0,
)
SENSOR = SimulatedCompass(
    "compass2",
    mounting=turned(90.0, (1.5, -2.0, 1.0)),
    distortion=soft_iron((0.97, 1.03, 1.0), -0.02),
    offset=np.array([-6_000.0, 4_000.0, 3_000.0]),
    noise=20.0,
)
# The onboard calibration in force while the log was recorded: undone on reading.
PARAMETERS = {
    "COMPASS_OFS_X": 30.0,
    "COMPASS_OFS_Y": -20.0,
    "COMPASS_OFS_Z": 10.0,
    "COMPASS_DEV_ID": 592905.0,
    "COMPASS_ORIENT": 0.0,
    "COMPASS_EXTERNAL": 1.0,
    "COMPASS_OFS2_X": -15.0,
    "COMPASS_OFS2_Y": 25.0,
    "COMPASS_OFS2_Z": 5.0,
    "COMPASS_DEV_ID2": 658945.0,
    "COMPASS_ORIENT2": 0.0,
    "COMPASS_EXTERN2": 0.0,
    "AHRS_ORIENTATION": 0.0,
    "COMPASS_MOTCT": 0.0,
}


def write_delayed_log(path: Path, *, seconds: float = 90.0, cut_end: int = 0, rng: int = 7):
    """A DataFlash log whose ``compass2`` leads by ``LEAD_S`` and starts 15 ms after compass1.

    ``cut_end`` more of compass2's last samples are left out (a longer trailing run); returns
    the flight.
    """
    from magalign.autopilots.ardupilot import ArduPilotCompass

    flight = fly([REFERENCE, SENSOR], seconds=seconds, rate_hz=FINE_RATE_HZ, rng=rng)
    log = DataFlashLog()
    parameters_messages(log, [(0.0, name, value) for name, value in PARAMETERS.items()])
    first = np.arange(0, flight.time.size, STEP)
    second = np.arange(SECOND_START, flight.time.size - LEAD, STEP)
    if cut_end:
        second = second[:-cut_end]
    for instance, name, instants, source in (
        (0, "compass1", first, first),
        (1, "compass2", second, second + LEAD),
    ):
        onboard = ArduPilotCompass.from_parameters(PARAMETERS, instance + 1)
        logged = onboard.correct(flight.raw[name][source] / NT_PER_MG)
        compass_messages(log, instance, flight.time[instants], logged, offsets=onboard.offsets)
    log.write(path)
    return flight


def run(capsys, *arguments: str) -> tuple[int, str, str]:
    code = main(list(arguments))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_a_log_whose_second_compass_starts_later_fits_its_delay(tmp_path, capsys):
    pytest.importorskip("pymavlink")
    log = tmp_path / "delayed.bin"
    write_delayed_log(log)
    cal = tmp_path / "delay.json"
    code, out, err = run(
        capsys, "fit", str(log), "--reference", "compass1", "--sensor", "compass2",
        "--fit-delay", "--model", "affine", "-o", str(cal), "--output", "json",
    )  # fmt: skip
    assert code == 0, err
    report = json.loads(out)
    z = (report["delay_samples"] - DELAY_SAMPLES) / report["delay_stderr_samples"]
    assert abs(z) < Z_LIMIT, report
    assert report["delay_seconds"] == pytest.approx(report["delay_samples"] / LOG_RATE_HZ)
    # compass2 has no value on compass1's first instant (it starts 15 ms later) nor on its last
    # (its last sample is LEAD + 7 fine instants before compass1's): one row at each end.
    rows = report["rows"]
    assert rows["skipped"] == 2
    assert rows["used"] == rows["read"] - 2
    assert ma.load(cal).delay_seconds == pytest.approx(report["delay_seconds"])


def test_a_longer_trailing_run_is_skipped_and_said_in_the_summary(tmp_path, capsys):
    pytest.importorskip("pymavlink")
    log = tmp_path / "short_second.bin"
    cut = 25  # compass2 stops 25 samples (1.25 s) early: 26 rows at the end have no value
    write_delayed_log(log, cut_end=cut, rng=8)
    code, out, err = run(
        capsys, "fit", str(log), "--reference", "compass1", "--sensor", "compass2",
        "--fit-delay", "--model", "affine", "-o", str(tmp_path / "cal.json"),
    )  # fmt: skip
    assert code == 0, err
    assert f"skipped: 1 rows at the start and {cut + 1} at the end" in out
    assert re.search(rf"rows: 1800 read, {1800 - cut - 2} used, {cut + 2} skipped", out), out


def pair_columns(sim, *, t):
    columns = {"t": t}
    for name, values in (("a", sim.reference), ("b", sim.sensor)):
        for axis, component in zip("xyz", values.T, strict=True):
            columns[f"{name}_{axis}"] = component.copy()
    return columns


def fit_json(capsys, data: Path, out: Path, *extra: str) -> tuple[int, dict, str]:
    code, stdout, err = run(
        capsys, "fit", str(data), "--reference", "a", "--sensor", "b", "--fit-delay",
        "-o", str(out), "--force", "--output", "json", *extra,
    )  # fmt: skip
    return code, (json.loads(stdout) if code == 0 else {}), err


def test_csv_rows_missing_at_the_ends_give_the_fit_of_the_rows_between(tmp_path, capsys):
    rate = 100.0
    sim = ma.simulate_turning(3000, rate_hz=rate, delay_samples=0.4, noise=1.0, rng=11)
    t = np.arange(3000) / rate
    columns = pair_columns(sim, t=t)
    # The sensor's first 7 rows and the reference's last 4 missing (one value is enough).
    for axis in "xyz":
        columns[f"b_{axis}"][:7] = np.nan
    columns["a_z"][-4:] = np.nan
    ends = tmp_path / "ends.csv"
    write_columns(ends, columns)
    between = tmp_path / "between.csv"
    write_columns(between, {name: values[7:-4] for name, values in columns.items()})

    code, with_ends, err = fit_json(capsys, ends, tmp_path / "ends.json")
    assert code == 0, err
    code, cut, err = fit_json(capsys, between, tmp_path / "between.json")
    assert code == 0, err
    assert with_ends["rows"] == {"read": 3000, "used": 2989, "skipped": 11}
    assert (with_ends["rows_skipped_at_start"], with_ends["rows_skipped_at_end"]) == (7, 4)
    assert cut["rows"]["skipped"] == 0
    # The same rows, in the same order: the same fit, to rounding (of a matrix near the identity:
    # its small elements to rounding of 1, since the two files' batches may split elsewhere).
    assert with_ends["delay_samples"] == pytest.approx(cut["delay_samples"], rel=1e-12)
    np.testing.assert_allclose(with_ends["matrix"], cut["matrix"], rtol=1e-12, atol=1e-14)
    z = (with_ends["delay_samples"] - 0.4) / with_ends["delay_stderr_samples"]
    assert abs(z) < Z_LIMIT


def test_a_missing_row_between_complete_rows_is_refused_in_one_line(tmp_path, capsys):
    sim = ma.simulate_turning(1000, rate_hz=100.0, delay_samples=0.4, noise=1.0, rng=12)
    columns = pair_columns(sim, t=np.arange(1000) / 100.0)
    columns["b_x"][:3] = np.nan  # a run at the start: accepted
    columns["a_y"][[500, 501, 740]] = np.nan  # three rows inside: refused
    data = tmp_path / "gap.csv"
    write_columns(data, columns)
    code, _, err = fit_json(capsys, data, tmp_path / "gap.json")
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    # Data row 500 is line 502 (the column names on line 1).
    assert re.search(
        r"`--fit-delay` needs evenly sampled rows; 3 have missing or non-finite values between "
        r"the first and last complete rows \(the first: line 502\)",
        err,
    ), err
    assert not (tmp_path / "gap.json").exists()


@pytest.mark.parametrize("batch_rows", [1, 2, 3, 5, 1000])
def test_runs_are_told_apart_across_batches(tmp_path, batch_rows):
    rng = np.random.default_rng(5)
    values = rng.normal(size=(20, 3))
    missing = {0, 1, 2, 6, 7, 11, 17, 18, 19}  # 3 leading, 6 and 7 and 11 inside, 3 trailing
    for row in missing:
        values[row, row % 3] = np.nan
    path = tmp_path / "runs.parquet"
    write_sensors(path, {"m": values})
    source = sensor_source(path, {"readings": "m"}, batch_rows=batch_rows)
    with source:
        rows = np.concatenate([chunk["readings"] for chunk in source.chunks(4)])
    assert (source.rows_at_start, source.rows_at_end, source.rows_skipped) == (3, 3, 9)
    np.testing.assert_array_equal(rows, np.delete(values, sorted(missing), axis=0))
    refusing = sensor_source(path, {"readings": "m"}, batch_rows=batch_rows, refuse_missing="no")
    with refusing, pytest.raises(ValueError, match=r"^no; 3 have .* \(the first: row 7\)"):
        list(refusing.chunks(4))


@pytest.mark.parametrize("missing", [[], [0, 1], [18, 19], [0, 19], list(range(20))])
def test_runs_only_at_the_ends_are_accepted(tmp_path, missing):
    values = np.random.default_rng(6).normal(size=(20, 3))
    values[missing, 1] = np.inf
    path = tmp_path / "ends.parquet"
    write_sensors(path, {"m": values})
    with sensor_source(path, {"readings": "m"}, batch_rows=3, refuse_missing="no") as source:
        if len(missing) == 20:  # no complete row: every row counts as leading, and none is used
            with pytest.raises(ma.DegenerateDataError, match="No usable rows"):
                list(source.chunks(7))
            return
        rows = np.concatenate([chunk["readings"] for chunk in source.chunks(7)])
    leading = sum(1 for row in missing if row < 10)
    assert (source.rows_at_start, source.rows_at_end) == (leading, len(missing) - leading)
    np.testing.assert_array_equal(rows, np.delete(values, missing, axis=0))
