"""Every path of ``magalign fit`` streams, gives the Python API's result, and keeps the unit.

The plain alignment, ``--robust``, ``--time/--sensor-time``, ``--fit-delay`` and ``--array``
each read a file through the same estimators as the arrays in Python; each records the unit of
the data (``--unit``), whichever path fitted it. Every ``--help`` names every choice.
"""

from __future__ import annotations

import argparse
import io
import json
import re

import numpy as np
import pytest

import magalign as ma
from magalign.cli import build_parser, main
from magalign.io.files import write_sensors
from magalign.progress import ProgressLine

pytestmark = pytest.mark.filterwarnings("ignore::magalign.CalibrationWarning")

RATE_HZ = 100.0
# The file holds the arrays' values to the digit (Parquet float64), and both read them through
# the same passes: the results agree to rounding.
SAME_ATOL = 1e-10


@pytest.fixture
def pair(tmp_path):
    """A turning pair in µT, with 5 % spikes on the reference, and its own clock for the sensor."""
    sim = ma.simulate_turning(3000, rate_hz=RATE_HZ, delay_samples=0.0, noise=1.0, rng=11)
    reference, sensor = sim.reference / 1000.0, sim.sensor / 1000.0
    times = np.arange(3000) / RATE_HZ
    path = tmp_path / "pair.parquet"
    write_sensors(path, {"a": reference, "b": sensor}, extra={"t": times, "t_b": times + 0.001})
    return path, reference, sensor, times


def fit(tmp_path, capsys, data, *options):
    out = tmp_path / "cal.json"
    arguments = ["fit", str(data), *options, "-o", str(out), "--force", "--output", "json"]
    assert main(arguments) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out), ma.load(out)


def test_the_plain_fit_records_the_unit(tmp_path, capsys, pair):
    data, reference, sensor, _ = pair
    report, cal = fit(tmp_path, capsys, data, "--reference", "a", "--sensor", "b", "--unit", "uT")
    expected = ma.fit_alignment(reference, sensor, unit="uT")
    assert cal.unit == report["unit"] == "uT"
    np.testing.assert_allclose(cal.matrix, expected.matrix, rtol=0, atol=SAME_ATOL)


def test_the_robust_fit_streams_and_records_the_unit(tmp_path, capsys, pair):
    data, reference, sensor, _ = pair
    report, cal = fit(
        tmp_path, capsys, data, "--reference", "a", "--sensor", "b", "--unit", "uT",
        "--robust", "huber", "--model", "affine",
    )  # fmt: skip
    expected = ma.fit_alignment_robust(reference, sensor, model="affine", unit="uT")
    assert cal.unit == "uT"
    assert cal.loss == "huber"
    assert report["outliers"] == cal.n_outliers == expected.n_outliers
    np.testing.assert_allclose(cal.matrix, expected.result.matrix, rtol=0, atol=SAME_ATOL)
    np.testing.assert_allclose(cal.offset, expected.result.offset, rtol=0, atol=SAME_ATOL)


def test_a_sensor_with_its_own_clock_is_resampled_and_keeps_the_unit(tmp_path, capsys, pair):
    data, reference, sensor, times = pair
    report, cal = fit(
        tmp_path, capsys, data, "--reference", "a", "--sensor", "b", "--unit", "uT",
        "--time", "t", "--sensor-time", "t_b",
    )  # fmt: skip
    resampled = ma.resample(times + 0.001, sensor, times, outside="nan")
    inside = np.isfinite(resampled).all(axis=1)
    expected = ma.fit_alignment(reference[inside], resampled[inside], unit="uT")
    assert cal.unit == "uT"
    assert report["rows"]["skipped"] == int((~inside).sum()) == 1
    np.testing.assert_allclose(cal.matrix, expected.matrix, rtol=0, atol=1e-9)


def test_the_delay_fit_uses_the_model_its_help_states(tmp_path, capsys, pair):
    data, reference, sensor, _ = pair
    report, cal = fit(
        tmp_path, capsys, data, "--reference", "a", "--sensor", "b", "--unit", "uT",
        "--fit-delay", "--rate", "100",
    )  # fmt: skip
    expected = ma.fit_delay(reference, sensor, rate_hz=RATE_HZ, unit="uT")
    assert cal.model == expected.alignment.model == "linear"  # the default, as for fit
    assert cal.unit == "uT"
    assert abs(report["delay_samples"] - expected.delay_samples) < 1e-9
    help_text = build_parser()._subparsers._group_actions[0].choices["fit"].format_help()
    assert "default: linear" in " ".join(help_text.split())


def test_the_array_fit_streams_and_records_the_unit(tmp_path, capsys):
    sim = ma.simulate_array(2000, sensors=3, noise=0.3, rng=12)
    readings = {name: values / 1000.0 for name, values in sim.readings.items()}
    data = tmp_path / "array.csv"
    write_sensors(data, readings)
    _, cal = fit(tmp_path, capsys, data, "--array", "--unit", "uT", "--field", "50000")
    expected = ma.fit_array(readings, reference="s1", field=50.0, unit="uT")
    assert {part.unit for part in cal.intrinsics.values()} == {"uT"}
    assert {part.unit for part in cal.alignments.values()} == {"uT"}
    for name in ("s1", "s2", "s3"):
        assert cal.intrinsics[name].field == pytest.approx(50.0)  # --field is in nT
        np.testing.assert_allclose(
            cal.intrinsics[name].offset, expected.intrinsics[name].offset, rtol=0, atol=1e-9
        )
    corrected = cal.apply(sim.readings, unit="nT")
    np.testing.assert_allclose(np.linalg.norm(corrected["s3"], axis=1), 50_000.0, rtol=2e-4)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--rate", "100"], r"`--rate` and `--max-delay` go with --fit-delay"),
        (["--intrinsic", "sphere"], r"`--intrinsic` without --array .*: drop --reference"),
        (["--fit-delay", "--method", "tls"], r"`--fit-delay` refits by least squares"),
        (["--robust", "tukey", "--method", "quadratic"], r"`--robust` reweights least squares"),
    ],
)
def test_options_of_another_path_are_refused(tmp_path, capsys, pair, options, message):
    data = pair[0]
    arguments = ["fit", str(data), "--reference", "a", "--sensor", "b", *options]
    assert main([*arguments, "-o", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert re.search(message, err), err


def actions_with_choices(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command in action.choices.values():
                yield from actions_with_choices(command)
        elif action.choices:
            yield parser.prog, action, parser.format_help()


def test_every_help_names_every_choice():
    found = list(actions_with_choices(build_parser()))
    assert len(found) >= 6  # fit: model, method, robust, intrinsic, output; info: output
    for command, action, help_text in found:
        flat = " ".join(help_text.split())
        for choice in action.choices:
            assert f"{choice}:" in flat or f"{{{','.join(action.choices)}}}" in flat, (
                command,
                action.dest,
                choice,
            )
        if action.help:  # and says what each one means, not only its name
            described = " ".join(action.help.split())
            assert all(choice in described for choice in action.choices), (command, action.dest)


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_progress_line_counts_passes(monkeypatch):
    clock = iter(np.arange(0.0, 100.0, 0.5))
    monkeypatch.setattr("magalign.progress.time.monotonic", lambda: float(next(clock)))
    stream = Terminal()
    line = ProgressLine("fit", stream=stream)
    for rows in (10, 2_000_000, 4_000_000, 1_000_000, 3_000_000):  # a second pass from 1M
        line(rows)
    line.close()
    shown = stream.getvalue()
    assert "pass 2, 3.00 M rows" in shown
    assert line.passes == 2
    assert "pass" not in shown.split("\r")[2]  # the first pass says no pass number
