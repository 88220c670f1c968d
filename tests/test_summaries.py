"""Summaries that explain, and output that scripts can read (issue 11)."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

import magalign as ma
from magalign.cli import main
from magalign.demo import run_demo
from magalign.errors import CalibrationWarning
from magalign.io.files import apply_file, write_sensors
from magalign.report import alignment_summary, array_summary
from magalign.simulation import simulate, simulate_array

N, SPIKES = 2000, 100


@pytest.fixture(scope="module")
def spiky(tmp_path_factory):
    """A pair whose sensor has ``SPIKES`` rows of interference thousands of nT large."""
    folder = tmp_path_factory.mktemp("spiky")
    sim = simulate(N, misalignment=(0.01, 0.02, -0.01), noise=1.0, rng=1)
    rng = np.random.default_rng(1)
    sensor = sim.sensor.copy()
    rows = rng.choice(N, SPIKES, replace=False)
    sensor[rows] += rng.normal(0.0, 3000.0, (SPIKES, 3))
    path = folder / "spiky.csv"
    write_sensors(path, {"r": sim.reference, "s": sensor})
    return path


def _fit(path, out, *options):
    return main(["fit", str(path), "--reference", "r", "--sensor", "s", "-o", str(out), *options])


@pytest.mark.parametrize("loss", ["huber", "tukey"])
def test_robust_summaries_count_rows_alike_and_show_the_rms_before(spiky, tmp_path, capsys, loss):
    assert _fit(spiky, tmp_path / "cal.json", "--robust", loss) == 0
    out = capsys.readouterr().out
    outliers = ma.load(tmp_path / "cal.json").n_outliers
    assert outliers >= SPIKES * 0.9
    # Both losses: the rows used are those not set aside, whatever weight Huber leaves them.
    assert f"rows: {N} read, {N - outliers} used, {outliers} set aside as outliers" in out
    assert "RMS reference − sensor before:" in out
    assert "method 'tls'" in out
    assert "lstsq" not in out


def test_robust_json_carries_the_rms_before(spiky, tmp_path, capsys):
    assert _fit(spiky, tmp_path / "cal.json", "--robust", "tukey", "--output", "json") == 0
    document = json.loads(capsys.readouterr().out)
    assert len(document["residual_rms_before"]) == 3
    assert min(document["residual_rms_before"]) > 100.0  # the spikes, before any fit


def _alignment(tmp_path, capsys):
    sim = simulate(500, misalignment=(0.01, 0.02, -0.01), noise=1.0, rng=2)
    path = tmp_path / "pair.csv"
    write_sensors(path, {"r": sim.reference, "s": sim.sensor})
    assert _fit(path, tmp_path / "pair.json") == 0
    capsys.readouterr()
    return ma.load(tmp_path / "pair.json")


def test_a_residual_far_above_the_noise_says_what_to_try(tmp_path, capsys):
    alignment = _alignment(tmp_path, capsys)
    residual = float(np.sqrt(np.sum(np.square(alignment.residual_rms))))
    # Noise measured at 1/300 of what the residual is: the model misses something.
    noise = residual / 300.0 / np.sqrt(6.0)
    poor = dataclasses.replace(alignment, reference_noise=noise, sensor_noise=noise)
    text = alignment_summary(poor)
    assert "300× the sensors' noise" in text
    assert "loss='tukey'" in text
    assert "model='affine'" in text
    assert "`fit_delay`" in text
    # The same residual at the noise: nothing to try.
    good = dataclasses.replace(alignment, reference_noise=residual / np.sqrt(6.0))
    good = dataclasses.replace(good, sensor_noise=residual / np.sqrt(6.0))
    assert "try" not in alignment_summary(good)
    # A robust affine fit is not told to try what it already is.
    robust = dataclasses.replace(poor, loss="tukey", n_outliers=3, model="affine")
    text = alignment_summary(robust)
    assert "loss=" not in text
    assert "model='affine'" not in text
    # Nor a fit that already holds a delay to fit one.
    delayed = dataclasses.replace(poor, delay_samples=2.0, delay_rate_hz=10.0)
    assert "fit_delay" not in alignment_summary(delayed)


def test_the_advice_names_the_flags_on_the_command_line(tmp_path, capsys):
    alignment = _alignment(tmp_path, capsys)
    poor = dataclasses.replace(alignment, reference_noise=1e-3, sensor_noise=1e-3)
    ma.save(poor, tmp_path / "poor.json")
    assert main(["info", str(tmp_path / "poor.json")]) == 0
    out = capsys.readouterr().out
    assert "--robust tukey" in out
    assert "--model affine" in out
    assert "--fit-delay" in out


def test_the_array_table_is_aligned_explained_and_readable_without_a_field():
    sim = simulate_array(1500, sensors=3, noise=0.5, rng=3)
    calibration = ma.fit_array(sim.readings, reference="s1")
    text = array_summary(calibration)
    lines = text.splitlines()
    header = next(line for line in lines if line.lstrip().startswith("sensor"))
    rows = [line for line in lines if re.match(r"  s\d ", line)]
    assert len(rows) == 3
    # Every column's right edge (a number's last digit) sits under its header's right edge.
    for title in ("spread", "cover", "± (°)"):
        edge = header.index(title) + len(title)
        for row in rows[1:]:
            assert row[edge - 1] != " ", (title, row)
            assert edge == len(row) or row[edge] == " ", (title, row)
    assert "spread:" in text
    assert "cover:" in text
    # Gains of a unit-magnitude calibration (1/|B|, 2e-5 per nT) shown beside their median.
    assert "0.00002" not in text
    assert "over their median" in text
    gains = [float(value) for row in rows for value in re.findall(r"\b[01]\.\d{5}\b", row)]
    assert gains
    assert all(0.9 < value < 1.1 for value in gains)


def test_apply_warns_where_it_writes_unit_magnitude_into_physical_columns(tmp_path):
    sim = simulate_array(1500, sensors=2, noise=0.5, rng=3)
    path = tmp_path / "raw.csv"
    write_sensors(path, sim.readings)
    calibration = ma.fit_array(sim.readings, reference="s1")
    with pytest.warns(CalibrationWarning, match="unit magnitude"):
        apply_file(path, calibration, tmp_path / "out.csv")


def test_apply_file_takes_the_path_of_a_calibration(tmp_path, capsys):
    alignment = _alignment(tmp_path, capsys)
    out = tmp_path / "aligned.csv"
    report = apply_file(tmp_path / "pair.csv", str(tmp_path / "pair.json"), out)
    assert report.rows_written == 500
    expected = tmp_path / "expected.csv"
    apply_file(tmp_path / "pair.csv", alignment, expected)
    assert out.read_text() == expected.read_text()
    with pytest.raises(ValueError, match="calibration"):
        apply_file(tmp_path / "pair.csv", 3, tmp_path / "x.csv")


def test_the_demo_markdown_table_keeps_its_columns(tmp_path):
    run_demo(tmp_path, samples=50, stream=open(tmp_path / "log.txt", "w"))  # noqa: SIM115
    table = [
        line for line in (tmp_path / "table1.md").read_text().splitlines() if line.startswith("|")
    ]
    assert any("error" in line for line in table)
    # Unescaped pipes split a cell: count the separators that are not escaped.
    counts = {len(re.findall(r"(?<!\\)\|", line)) for line in table}
    assert counts == {11}


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--samples", "5"], r"at least 7 orientations.*--samples 7 or more"),
        (["--seed", "-1"], r"`--seed` must be a whole number 0 or more"),
    ],
)
def test_demo_refuses_what_it_cannot_run_naming_the_option(tmp_path, capsys, options, message):
    assert main(["demo", "--out", str(tmp_path / "demo"), *options]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert re.search(message, err), err


def test_simulate_refuses_a_negative_seed(tmp_path, capsys):
    assert main(["simulate", "-o", str(tmp_path / "x.csv"), "--seed", "-1"]) == 2
    assert "`--seed` must be a whole number 0 or more" in capsys.readouterr().err


@pytest.mark.parametrize("date", ["2036-01-01", "1850-06-01"])
def test_a_date_outside_the_igrf_model_is_refused_naming_its_range(tmp_path, capsys, date):
    pytest.importorskip("ppigrf")
    sim = simulate_array(300, sensors=2, noise=0.5, rng=3)
    path = tmp_path / "raw.csv"
    write_sensors(path, sim.readings)
    arguments = ["fit", str(path), "--array", "--location", "52,10,100", "--date", date]
    assert main([*arguments, "-o", str(tmp_path / "a.json")]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1
    assert re.search(r"holds dates from 1900-01-01 to 20\d\d-\d\d-\d\d", captured.err)
    assert "--field" in captured.err
    assert "nan" not in captured.err


def test_location_with_json_output_leaves_standard_output_to_the_json(tmp_path, capsys):
    pytest.importorskip("ppigrf")
    sim = simulate_array(1500, sensors=2, noise=0.5, field=49_700.0, rng=3)
    path = tmp_path / "raw.csv"
    write_sensors(path, sim.readings)
    arguments = ["fit", str(path), "--array", "--location", "52,10,100", "--date", "2025-06-01"]
    assert main([*arguments, "-o", str(tmp_path / "a.json"), "--output", "json"]) == 0
    captured = capsys.readouterr()
    json.loads(captured.out)  # nothing before or after the document
    assert "IGRF field magnitude" in captured.err


def _info_text(path, capsys):
    capsys.readouterr()
    assert main(["info", str(path)]) == 0
    lines = capsys.readouterr().out.rstrip("\n").splitlines()
    return "\n".join(lines[1:])  # after the file's name and type


def test_results_print_as_one_line_and_summarise_as_the_command_line(spiky, tmp_path, capsys):
    assert _fit(spiky, tmp_path / "cal.json", "--robust", "tukey") == 0
    alignment = ma.load(tmp_path / "cal.json")
    shown = repr(alignment)
    assert "\n" not in shown
    assert len(shown) < 200
    assert shown.startswith("<Alignment 's' to 'r': linear by 'tls', tukey")
    assert alignment.summary() == _info_text(tmp_path / "cal.json", capsys)

    sim = simulate_array(1500, sensors=3, noise=0.5, rng=3)
    array = ma.fit_array(sim.readings, reference="s1")
    ma.save(array, tmp_path / "array.json")
    assert array.summary() == _info_text(tmp_path / "array.json", capsys)
    intrinsic = array.intrinsics["s2"]
    for result in (array, intrinsic):
        assert "\n" not in repr(result)
        assert len(repr(result)) < 200
    assert repr(intrinsic).startswith("<Intrinsic 's2': ellipsoid to unit magnitude")
    assert intrinsic.summary().startswith("Intrinsic calibration: ellipsoid model")


def test_robust_and_delay_fits_print_as_one_line():
    sim = simulate(400, misalignment=(0.01, 0.02, -0.01), noise=1.0, rng=4)
    robust = ma.fit_alignment_robust(sim.reference, sim.sensor, loss="huber")
    assert "\n" not in repr(robust)
    assert repr(robust).startswith("<RobustFit huber:")
    assert robust.summary().endswith(f"  {robust.iterations} reweighted passes")
    assert robust.summary().startswith("Alignment: linear model")
    rng = np.random.default_rng(4)
    # A field turning smoothly, the sensor two samples behind.
    t = np.arange(600) / 10.0
    field = 50_000.0 * np.stack(
        [np.cos(0.3 * t) * np.cos(0.11 * t), np.sin(0.3 * t) * np.cos(0.11 * t), np.sin(0.11 * t)],
        axis=1,
    )
    delay = ma.fit_delay(
        field[2:] + rng.normal(0, 0.5, (598, 3)), field[:-2], rate_hz=10.0, max_delay_samples=5
    )
    shown = repr(delay)
    assert "\n" not in shown
    assert shown.startswith("<DelayFit: ")
    assert "samples" in shown
