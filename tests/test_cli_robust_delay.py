"""``magalign fit --robust`` and ``--fit-delay`` from the command line."""

from __future__ import annotations

import json
import re

import numpy as np

import magalign as ma
from magalign.cli import main
from magalign.io.files import write_sensors


def write_pair(path, reference, sensor, **extra):
    write_sensors(path, {"a": reference, "b": sensor}, extra=extra)


def test_fit_delay_recovers_the_injected_delay(tmp_path, capsys):
    sim = ma.simulate_turning(3000, rate_hz=100.0, delay_samples=0.3, noise=1.0, rng=3)
    data = tmp_path / "turn.csv"
    write_pair(data, sim.reference, sim.sensor)
    assert (
        main(
            [
                "fit",
                str(data),
                "--reference",
                "a",
                "--sensor",
                "b",
                "--fit-delay",
                "--rate",
                "100",
                "-o",
                str(tmp_path / "cal.json"),
                "--output",
                "json",
            ]
        )
        == 0
    )
    report = json.loads(capsys.readouterr().out)
    assert abs(report["delay_samples"] - 0.3) < 4 * report["delay_stderr_samples"]
    assert report["delay_seconds"] == report["delay_samples"] / 100.0
    assert ma.load(tmp_path / "cal.json").sensor_name == "b"
    # The stream is the sensor's own (no repeated or interpolated rows), and the error says
    # what kind it is.
    assert report["repeated_fraction"] == 0.0
    assert report["interpolated_fraction"] < 0.01
    kind = report["delay_stderr_kind"]
    assert kind == "sandwich" or kind.startswith("jackknife over")


def test_rows_out_of_time_order_are_declared(tmp_path, capsys):
    sim = ma.simulate_turning(6000, rate_hz=100.0, noise=5.0, rng=4)
    data = tmp_path / "turn.csv"
    write_pair(data, sim.reference, sim.sensor)
    common = ["fit", str(data), "--reference", "a", "--sensor", "b", "--model", "rotation"]
    out = ["-o", str(tmp_path / "cal.json"), "--force", "--output", "json"]
    assert main([*common, *out]) == 0
    ordered = json.loads(capsys.readouterr().out)
    assert main([*common, "--unordered", *out]) == 0
    unordered = json.loads(capsys.readouterr().out)
    assert unordered["covariance_kind"] == "independent (rows not in time order)"
    # In time order the white noise of each sensor is measured from its differences.
    assert ordered["covariance_kind"] == "independent"
    assert abs(ordered["reference_noise"] - 5.0) < 0.5
    assert unordered["reference_noise"] is None
    assert main([*common, "--unordered", "--fit-delay", *out]) == 2
    assert "drop --unordered" in capsys.readouterr().err


def test_fit_robust_reports_the_spikes(tmp_path, capsys):
    sim = ma.simulate(2000, misalignment=[0.01, 0.0, 0.0], noise=1.0, rng=4)
    reference = sim.reference.copy()
    reference[::20] += 1000.0  # 5 % spikes, all the same way: Huber would keep a small bias
    data = tmp_path / "spiky.parquet"
    write_pair(data, reference, sim.sensor)
    cal = tmp_path / "cal.json"
    assert (
        main(
            [
                "fit",
                str(data),
                "--reference",
                "a",
                "--sensor",
                "b",
                "--robust",
                "tukey",
                "--model",
                "rotation",
                "-o",
                str(cal),
            ]
        )
        == 0
    )
    judged = re.search(r"(\d+) samples judged outliers", capsys.readouterr().out)
    # Every one of the 100 spikes, and a clean sample beyond 4.7 sigma once in ~10,000.
    assert judged is not None
    assert 100 <= int(judged.group(1)) <= 102
    fit = ma.load(cal)
    assert np.all(np.abs(fit.euler - [0.01, 0.0, 0.0]) < 5 * fit.stderr)
    assert (
        main(
            [
                "fit",
                str(data),
                "--reference",
                "a",
                "--sensor",
                "b",
                "--robust",
                "huber",
                "--fit-delay",
                "-o",
                str(tmp_path / "x.json"),
            ]
        )
        == 2
    )
    assert "not both" in capsys.readouterr().err


def test_sensor_with_its_own_clock_is_resampled_before_the_fit(tmp_path, capsys):
    sim = ma.simulate_turning(2000, rate_hz=100.0, delay_samples=0.4, noise=0.5, rng=5)
    times = np.arange(2000) / 100.0
    data = tmp_path / "clocks.parquet"
    # The sensor read 0.4 samples (4 ms) after the reference.
    write_pair(data, sim.reference, sim.sensor, t_ref=times, t_mag=times + 0.004)
    plain, fixed = tmp_path / "plain.json", tmp_path / "fixed.json"
    assert (
        main(
            [
                "fit",
                str(data),
                "--reference",
                "a",
                "--sensor",
                "b",
                "--model",
                "rotation",
                "-o",
                str(plain),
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
                "a",
                "--sensor",
                "b",
                "--model",
                "rotation",
                "--time",
                "t_ref",
                "--sensor-time",
                "t_mag",
                "-o",
                str(fixed),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    # The last reference instant lies beyond the sensor's span: counted as such, not as missing.
    assert "1 outside the sensor's time span" in out
    assert "missing or non-finite" not in out
    # The lag made the turning pair look misaligned; resampled, the residual is the noise.
    assert ma.load(plain).residual_rms.max() > 10 * ma.load(fixed).residual_rms.max()
    assert ma.load(fixed).residual_rms.max() < 1.0
