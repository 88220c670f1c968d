"""The fitted delay in seconds from the file's time column, stored in the calibration, applied.

``magalign fit --fit-delay`` takes the rate from the time column (``--time`` or one named as in
``TIME_COLUMNS``), refuses a ``--rate`` that disagrees with it and rows that are not evenly
sampled, and without either gives the delay in samples only (never "at 1 Hz"). The calibration
holds the delay (``delay_samples``, ``delay_stderr_samples``, ``delay_rate_hz``); ``magalign
apply`` resamples the sensor onto the reference's instants before the alignment, streaming, every
row kept in order; without a time column it refuses (exit 2) unless ``--no-delay``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

import magalign as ma
from magalign.cli import main
from magalign.io.delayed import DelayShift, sampling_rate
from magalign.io.files import apply_file, write_sensors

RATE = 100.0
ROWS = 3000
MISALIGNMENT = [0.02, -0.01, 0.03]


def _read(path: Path) -> dict[str, np.ndarray]:
    table = pq.read_table(path) if path.suffix == ".parquet" else pacsv.read_csv(path)
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def _recording(tmp_path: Path, delay_samples: float, suffix: str = ".csv", *, time: bool = True):
    delayed = ma.simulate_turning(
        ROWS, rate_hz=RATE, delay_samples=delay_samples, misalignment=MISALIGNMENT, rng=3
    )
    truth = ma.simulate_turning(ROWS, rate_hz=RATE, misalignment=MISALIGNMENT, rng=3)
    path = tmp_path / f"rec{suffix}"
    extra = {"time": np.arange(ROWS) / RATE, "index": np.arange(ROWS, dtype=float)}
    write_sensors(
        path, {"s1": delayed.reference, "s2": delayed.sensor}, extra=extra if time else None
    )
    return path, truth


def _fit(path: Path, out: Path, *extra: str) -> int:
    return main(
        [
            "fit", str(path), "--reference", "s1", "--sensor", "s2", "--model", "rotation",
            "--fit-delay", "-o", str(out), "--quiet", *extra,
        ]
    )  # fmt: skip


def test_fit_delay_takes_the_rate_from_the_time_column_and_stores_the_delay(tmp_path, capsys):
    path, _ = _recording(tmp_path, 3.3)
    out = tmp_path / "cal.json"
    assert _fit(path, out) == 0
    text = capsys.readouterr().out
    assert "at 100 Hz" in text
    assert "at 1 Hz" not in text
    document = json.loads(out.read_text("utf-8"))
    assert document["delay_samples"] == pytest.approx(3.3, abs=1e-3)
    assert document["delay_rate_hz"] == pytest.approx(RATE, rel=1e-9)
    assert document["delay_stderr_samples"] > 0.0
    loaded = ma.load(out)
    assert loaded.delay_seconds == pytest.approx(0.033, abs=1e-5)


def test_fit_delay_without_time_or_rate_is_in_samples_and_never_at_1_hz(tmp_path, capsys):
    path, _ = _recording(tmp_path, 2.0, time=False)
    out = tmp_path / "cal.json"
    assert _fit(path, out) == 0
    text = capsys.readouterr().out
    assert "Hz" not in text.split("delay of the sensor")[1].splitlines()[0]
    assert "samples; give --rate HZ" in text
    document = json.loads(out.read_text("utf-8"))
    assert document["delay_rate_hz"] is None
    assert ma.load(out).delay_seconds is None
    # apply cannot put it in seconds: refused, not ignored
    code = main(["apply", str(path), "-c", str(out), "-o", str(tmp_path / "o.csv"), "--quiet"])
    assert code == 2
    assert "--rate HZ" in capsys.readouterr().err


def test_rate_that_disagrees_with_the_time_column_is_refused_naming_both(tmp_path, capsys):
    path, _ = _recording(tmp_path, 1.0)
    assert _fit(path, tmp_path / "cal.json", "--rate", "50") == 2
    err = capsys.readouterr().err
    assert "50 Hz" in err
    assert "100 Hz" in err
    assert err.count("\n") == 1
    assert _fit(path, tmp_path / "cal.json", "--rate", "100.5") == 0  # within 1 %


def test_unevenly_sampled_time_column_is_refused_naming_the_spread(tmp_path, capsys):
    rng = np.random.default_rng(4)
    times = np.cumsum(rng.uniform(0.005, 0.015, ROWS))
    sim = ma.simulate_turning(ROWS, rng=4)
    path = tmp_path / "uneven.csv"
    write_sensors(path, {"s1": sim.reference, "s2": sim.sensor}, extra={"t": times})
    with pytest.raises(
        ValueError, match=r"not evenly sampled by 't': intervals from .* `sensor_time`"
    ):
        sampling_rate(path, "t")
    assert _fit(path, tmp_path / "cal.json") == 2
    assert "--sensor-time" in capsys.readouterr().err


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
@pytest.mark.parametrize("delay_samples", [3.3, -2.6])
def test_apply_shifts_a_delayed_recording_onto_the_undelayed_truth(
    tmp_path, capsys, suffix, delay_samples
):
    path, truth = _recording(tmp_path, delay_samples, suffix)
    calibration = tmp_path / "cal.json"
    assert _fit(path, calibration) == 0
    out = tmp_path / f"out{suffix}"
    assert main(["apply", str(path), "-c", str(calibration), "-o", str(out), "--quiet"]) == 0
    said = capsys.readouterr().out
    written, given = _read(out), _read(path)
    # every row, in order, the other columns unchanged
    np.testing.assert_array_equal(written["index"], np.arange(ROWS))
    np.testing.assert_array_equal(written["time"], given["time"])
    corrected = np.stack([written[f"s2_{axis}"] for axis in "xyz"], axis=1).astype(float)
    expected = ma.load(calibration).apply(truth.sensor)
    missing = np.isnan(corrected).any(axis=1)
    # only a few rows at one end, where the shifted instant leaves the recording
    ends = int(np.ceil(abs(delay_samples)))
    assert missing.sum() == ends
    assert missing[:ends].all() if delay_samples > 0 else missing[-ends:].all()
    assert f"{ends} rows at the ends" in said
    # the sensor at the reference's instants, to the spline's error (and the fitted delay's)
    assert np.abs(corrected[~missing] - expected[~missing]).max() < 1e-3
    # without the shift the delayed sensor is far from the truth: the test can fail
    unshifted = ma.load(calibration).apply(_read_sensor(given))
    assert np.abs(unshifted - expected).max() > 10.0


def _read_sensor(columns: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack([columns[f"s2_{axis}"] for axis in "xyz"], axis=1).astype(float)


def test_shift_in_small_batches_is_the_resampling_of_the_whole(tmp_path):
    delayed = ma.simulate_turning(ROWS, delay_samples=-4.2, rng=5)
    times = np.arange(ROWS) / RATE
    whole = ma.resample(times - 0.042, delayed.sensor, times, outside="nan")
    for rows in (7, 64, 5000):
        shift: DelayShift[int] = DelayShift(-0.042)
        done = []
        for start in range(0, ROWS, rows):
            stop = start + rows
            done += shift.push(start, times[start:stop], delayed.sensor[start:stop])
        done += shift.finish()
        assert [item for item, _, _ in done] == list(range(0, ROWS, rows))
        values = np.concatenate([value for _, value, _ in done])
        np.testing.assert_allclose(values, whole, rtol=0, atol=1e-9)
        assert shift.rows_outside == int(np.isnan(whole).any(axis=1).sum()) == 5


def test_apply_without_a_time_column_refuses_unless_no_delay(tmp_path, capsys):
    path, _ = _recording(tmp_path, 2.0)
    calibration = tmp_path / "cal.json"
    assert _fit(path, calibration) == 0
    bare = tmp_path / "bare.csv"
    sim = ma.simulate_turning(ROWS, delay_samples=2.0, misalignment=MISALIGNMENT, rng=3)
    write_sensors(bare, {"s1": sim.reference, "s2": sim.sensor})
    out = tmp_path / "out.csv"
    capsys.readouterr()
    assert main(["apply", str(bare), "-c", str(calibration), "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no time column" in err
    assert "--time COL" in err
    assert "--no-delay" in err
    assert err.count("\n") == 1
    assert not out.exists()
    code = main(["apply", str(bare), "-c", str(calibration), "-o", str(out), "--no-delay"])
    assert code == 0
    assert "not applied (--no-delay)" in capsys.readouterr().out
    np.testing.assert_allclose(
        _read_sensor(_read(out)), ma.load(calibration).apply(sim.sensor), rtol=1e-12
    )
    # the column named: the same as found
    renamed = tmp_path / "renamed.csv"
    when = {"when": np.arange(ROWS) / RATE}
    write_sensors(renamed, {"s1": sim.reference, "s2": sim.sensor}, extra=when)
    shifted = tmp_path / "r.csv"
    argv = ["apply", str(renamed), "-c", str(calibration), "-o", str(shifted), "--quiet"]
    assert main([*argv, "--time", "when"]) == 0
    assert "shifted by its delay" in capsys.readouterr().out


def test_apply_file_refuses_times_that_go_back(tmp_path):
    path, _ = _recording(tmp_path, 2.0)
    calibration = tmp_path / "cal.json"
    assert _fit(path, calibration) == 0
    sim = ma.simulate_turning(ROWS, delay_samples=2.0, rng=3)
    times = np.arange(ROWS) / RATE
    times[100] = times[99]
    bad = tmp_path / "bad.csv"
    write_sensors(bad, {"s1": sim.reference, "s2": sim.sensor}, extra={"time": times})
    with pytest.raises(ValueError, match="must increase"):
        apply_file(bad, ma.load(calibration), tmp_path / "o.csv")
    assert not (tmp_path / "o.csv").exists()


def test_old_calibration_without_delay_fields_loads_without_a_delay(tmp_path):
    sim = ma.simulate(300, noise=1.0, rng=6)
    fit = ma.fit_alignment(sim.reference, sim.sensor, method="lstsq")
    document = fit.to_dict()
    for name in ("delay_samples", "delay_stderr_samples", "delay_rate_hz"):
        assert document.pop(name) is None
    loaded = ma.Alignment.from_dict(document)
    assert loaded.delay_samples is None
    assert loaded.delay_seconds is None


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"delay_samples": "3"}, r"'delay_samples' must be a number"),
        ({"delay_samples": 1e12}, r"'delay_samples' must be from"),
        ({"delay_samples": 1.0, "delay_stderr_samples": -1.0}, r"must be >= 0"),
        ({"delay_samples": 1.0, "delay_rate_hz": 0.0}, r"'delay_rate_hz' must be > 0"),
        ({"delay_rate_hz": 100.0}, r"'delay_samples' is null or absent"),
    ],
)
def test_delay_fields_are_typed_and_range_checked(changes, message):
    sim = ma.simulate(300, noise=1.0, rng=7)
    document = ma.fit_alignment(sim.reference, sim.sensor, method="lstsq").to_dict()
    document.update(changes)
    with pytest.raises(ValueError, match=message):
        ma.Alignment.from_dict(document)
    round_trip = dict(document, delay_samples=2.5, delay_stderr_samples=0.1, delay_rate_hz=50.0)
    loaded = ma.Alignment.from_dict(round_trip)
    assert ma.Alignment.from_dict(loaded.to_dict()).delay_seconds == 0.05
