"""One API shape: the same keywords and defaults everywhere, one unit policy, one vocabulary.

Each test here pins one of the inconsistencies issue 8 found, so that it cannot come back.
"""

from __future__ import annotations

import inspect
import json

import numpy as np
import pytest

import magalign as ma
from magalign.cli import main
from magalign.errors import command_line_vocabulary, option
from magalign.io.recording import read_sensors
from magalign.report import array_summary

pytestmark = pytest.mark.filterwarnings("ignore::magalign.CalibrationWarning")

FITS = (
    ma.fit_alignment,
    ma.fit_alignment_robust,
    ma.fit_intrinsic,
    ma.fit_intrinsic_robust,
    ma.fit_array,
    ma.fit_delay,
    ma.crlb,
)


def keyword_defaults(function):
    return {
        name: parameter.default
        for name, parameter in inspect.signature(function).parameters.items()
        if parameter.kind is inspect.Parameter.KEYWORD_ONLY
    }


def test_every_alignment_model_default_is_the_same():
    defaults = {function.__name__: keyword_defaults(function).get("model") for function in FITS}
    alignment = {
        name: value
        for name, value in defaults.items()
        if name in ("fit_alignment", "fit_alignment_robust", "fit_delay", "crlb")
    }
    assert set(alignment.values()) == {"linear"}, alignment


def test_one_word_for_the_robust_loss():
    for function in FITS[:5]:
        options = keyword_defaults(function)
        assert "loss" in options, function.__name__
        assert "robust" not in options, function.__name__


def test_every_fit_takes_its_unit_and_options_by_keyword():
    for function in (ma.fit_alignment, ma.fit_intrinsic, ma.fit_array, ma.fit_delay):
        parameters = inspect.signature(function).parameters.values()
        positional = [p.name for p in parameters if p.kind is not inspect.Parameter.KEYWORD_ONLY]
        assert len(positional) <= 2, (function.__name__, positional)  # data first
        assert keyword_defaults(function)["unit"] == "nT", function.__name__
        assert "chunk_rows" in keyword_defaults(function), function.__name__


def test_fit_alignment_records_unit_and_names_without_patching():
    sim = ma.simulate(300, noise=0.01, rng=0)
    fit = ma.fit_alignment(
        sim.reference / 1000.0,
        sim.sensor / 1000.0,
        unit="µT",
        reference_name="mag1",
        sensor_name="mag2",
    )
    assert (fit.unit, fit.reference_name, fit.sensor_name) == ("uT", "mag1", "mag2")


def test_the_robust_keyword_validates_like_the_plain_fit():
    raw = ma.simulate_array(600, sensors=2, noise=0.5, rng=1).readings["s2"]
    for loss in (None, "huber"):
        with pytest.raises(ValueError, match=r"Expected `unit` to be a unit name"):
            ma.fit_intrinsic(raw, field=50_000.0, unit="", loss=loss)
        with pytest.raises(ValueError, match=r"Unknown unit 'microtesla'"):
            ma.fit_intrinsic(raw, field=50_000.0, unit="microtesla", loss=loss)


def test_the_robust_keyword_keeps_what_it_set_aside():
    rng = np.random.default_rng(2)
    sim = ma.simulate(1000, misalignment=[0.01, 0.0, 0.0], noise=1.0, rng=3)
    reference = sim.reference.copy()
    reference[rng.choice(1000, 50, replace=False)] += 1000.0
    fit = ma.fit_alignment(reference, sim.sensor, model="rotation", loss="tukey")
    full = ma.fit_alignment_robust(reference, sim.sensor, model="rotation", loss="tukey")
    assert fit.loss == "tukey"
    assert fit.n_outliers == full.n_outliers == int(full.outliers.sum()) >= 50
    again = ma.Alignment.from_json(fit.to_json())
    assert (again.loss, again.n_outliers) == ("tukey", fit.n_outliers)


def test_a_unit_spelled_otherwise_is_recorded_canonically_and_loads(tmp_path):
    raw = ma.simulate_array(800, sensors=2, noise=0.5, rng=4).readings["s2"] / 1000.0
    fit = ma.fit_intrinsic(raw, field=50.0, unit="µT")
    assert fit.unit == "uT"
    ma.save(fit, tmp_path / "cal.json")
    assert ma.load(tmp_path / "cal.json").unit == "uT"


def test_apply_converts_the_offset_between_physical_units():
    sim = ma.simulate(500, offset=[300.0, -200.0, 100.0], noise=0.1, rng=5)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model="affine")  # in nT
    in_nt = fit.apply(sim.sensor)
    np.testing.assert_allclose(fit.apply(sim.sensor / 1000.0, unit="uT"), in_nt / 1000.0)
    np.testing.assert_allclose(fit.apply(sim.sensor / 100.0, unit="mG"), in_nt / 100.0)
    with pytest.raises(ValueError, match=r"Cannot convert between 'nT' and 'counts'"):
        fit.apply(sim.sensor, unit="counts")
    counts = ma.fit_alignment(sim.reference, sim.sensor, model="affine", unit="counts")
    with pytest.raises(ValueError, match=r"Cannot convert between 'counts' and 'nT'"):
        counts.apply(sim.sensor, unit="nT")


def test_intrinsic_and_array_apply_convert_too():
    sim = ma.simulate_array(2000, sensors=2, noise=0.2, rng=6)
    array = ma.fit_array(sim.readings, reference="s1", field=50_000.0)
    in_nt = array.apply(sim.readings)
    in_ut = array.apply({name: values / 1000.0 for name, values in sim.readings.items()}, unit="uT")
    for name in in_nt:
        np.testing.assert_allclose(in_ut[name], in_nt[name] / 1000.0, rtol=1e-12)
    unit_magnitude = ma.fit_intrinsic(sim.readings["s2"])  # field None: of unit magnitude
    np.testing.assert_allclose(
        unit_magnitude.apply(sim.readings["s2"] / 1000.0, unit="uT"),
        unit_magnitude.apply(sim.readings["s2"]),
        rtol=1e-12,
    )
    with pytest.raises(ValueError, match=r"counts have no physical scale"):
        array.apply(sim.readings, unit="counts")


def test_results_share_a_vocabulary():
    sim = ma.simulate_turning(1500, rate_hz=100.0, delay_samples=0.2, noise=1.0, rng=7)
    results = [
        ma.fit_alignment(sim.reference, sim.sensor),
        ma.fit_intrinsic(ma.simulate_array(500, sensors=2, rng=8).readings["s2"]),
        ma.fit_delay(sim.reference, sim.sensor, rate_hz=100.0),
    ]
    for result in results:
        assert len(result.parameter_names) == len(result.parameters) == len(result.stderr)
        assert result.covariance.shape == (len(result.parameters),) * 2
        assert isinstance(result.warnings, tuple)
        assert np.all(np.asarray(result.residual_rms) > 0)


def test_library_messages_name_keywords_and_the_command_line_names_flags(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(ValueError, match=r"e\.g\. sensors=\{'s1'") as caught:
        read_sensors(path)
    assert "--" not in str(caught.value)  # no flag, and no flag that does not exist
    assert option("skip_rows", "2") == "skip_rows=2"
    with command_line_vocabulary({"skip_rows": "--skip-rows"}):
        assert option("skip_rows", "2") == "--skip-rows 2"
        assert option("unit") == "`unit`"  # a name the command line has no flag for
    assert option("skip_rows") == "`skip_rows`"  # the vocabulary ends with the block


def test_the_array_report_gives_no_degrees_for_a_matrix():
    sim = ma.simulate_array(1500, sensors=3, noise=0.3, rng=9)
    rotation = ma.fit_array(sim.readings, reference="s1", field=50_000.0)
    linear = ma.fit_array(sim.readings, reference="s1", field=50_000.0, alignment_model="linear")
    rotation_rows = [line for line in array_summary(rotation).splitlines() if "s2 " in line]
    linear_rows = [line for line in array_summary(linear).splitlines() if "s2 " in line]
    assert "e-" in rotation_rows[0].split()[-1]  # the rotation's angle errors, in degrees
    assert linear_rows[0].rstrip().endswith("*")  # the nearest rotation's angles; no ± (°)
    assert "a fitted matrix" in array_summary(linear)


def test_info_reads_the_truth_that_simulate_writes(tmp_path, capsys):
    data, truth = tmp_path / "rec.csv", tmp_path / "truth.json"
    assert main(["simulate", "-o", str(data), "--truth", str(truth), "--samples", "50"]) == 0
    capsys.readouterr()
    assert main(["info", str(truth)]) == 0
    out = capsys.readouterr().out
    matrix = np.array(json.loads(truth.read_text())["sensors"]["s2"]["matrix"])
    assert "simulation_truth" in out
    assert f"{matrix[0, 0]:+.9f}" in out
    assert main(["info", str(truth), "--output", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["type"] == "simulation_truth"
    assert main(["apply", str(data), "-c", str(truth), "-o", str(tmp_path / "o.csv")]) == 2
