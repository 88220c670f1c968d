"""``magalign fit --current COL``: the interference of a current column, from the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

import magalign as ma
from magalign.cli import main
from magalign.io.files import write_sensors

SEED = 20_261_217
N = 3_000
# nT per ampere at the sensor, in its own axes (wires a few centimetres away).
INTERFERENCE = np.array([1.2, -0.6, 1.8])
OFFSET_NT = np.array([30.0, -20.0, 10.0])
# Two-sided normal quantile at a false-failure rate of 1e-6 per axis: one estimate's error in
# its own standard errors.
Z_LIMIT = stats.norm.isf(0.5e-6)
MISSING_ROWS = 37


def write_log(path, *, current=None, missing=0):
    sim = ma.simulate(N, noise=2.0, offset=OFFSET_NT, rng=SEED, interference=INTERFERENCE)
    values = sim.current if current is None else current
    values = np.array(values, dtype=np.float64)
    values[:missing] = np.nan  # no current logged yet: rows to skip and count
    write_sensors(path, {"a": sim.reference, "b": sim.sensor}, extra={"current": values})
    return sim


def fit_command(tmp_path, data, *extra):
    return [
        "fit",
        str(data),
        "--reference",
        "a",
        "--sensor",
        "b",
        "--model",
        "affine",
        "-o",
        str(tmp_path / "cal.json"),
        "--force",
        *extra,
    ]


@pytest.mark.parametrize("method", ["lstsq", "tls"])
def test_fit_with_a_current_column_recovers_the_interference(tmp_path, capsys, method):
    data = tmp_path / "flight.csv"
    sim = write_log(data, missing=MISSING_ROWS)
    code = main(
        fit_command(tmp_path, data, "--current", "current", "--method", method, "--output", "json")
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["current_name"] == "current"
    assert report["rows"]["skipped"] == MISSING_ROWS
    assert report["rows"]["used"] == N - MISSING_ROWS
    fitted = ma.load(tmp_path / "cal.json")
    assert fitted.stderr is not None
    error = np.abs(fitted.interference - sim.truth.interference)
    assert np.all(error < Z_LIMIT * fitted.stderr[-3:])
    assert fitted.parameter_names[-3:] == ("k1", "k2", "k3")


def test_the_text_summary_shows_the_interference(tmp_path, capsys):
    data = tmp_path / "flight.csv"
    write_log(data)
    assert main(fit_command(tmp_path, data, "--current", "current")) == 0
    out = capsys.readouterr().out
    assert "current interference ('current', nT per unit of it): k1 " in out
    assert "at the largest current seen" in out


def test_a_robust_fit_takes_the_current_too(tmp_path, capsys):
    data = tmp_path / "flight.csv"
    sim = write_log(data)
    code = main(fit_command(tmp_path, data, "--current", "current", "--robust", "huber"))
    assert code == 0
    fitted = ma.load(tmp_path / "cal.json")
    assert fitted.loss == "huber"
    assert fitted.stderr is not None
    assert np.all(
        np.abs(fitted.interference - sim.truth.interference) < Z_LIMIT * fitted.stderr[-3:]
    )


def test_a_missing_current_column_exits_2(tmp_path, capsys):
    data = tmp_path / "flight.csv"
    write_log(data)
    assert main(fit_command(tmp_path, data, "--current", "throttle")) == 2
    assert "throttle" in capsys.readouterr().err


def test_a_constant_current_exits_1(tmp_path, capsys):
    data = tmp_path / "flight.csv"
    write_log(data, current=np.full(N, 15.0))
    assert main(fit_command(tmp_path, data, "--current", "current")) == 1
    err = capsys.readouterr().err
    assert "does not vary" in err
    assert "--current" in err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--fit-delay",), "`--current` does not go with --fit-delay yet"),
        (("--model", "rotation"), "use --model affine"),
        (("--method", "quadratic"), "use --method tls"),
    ],
)
def test_paths_without_a_current_refuse_it_in_one_line(tmp_path, capsys, extra, message):
    data = tmp_path / "flight.csv"
    write_log(data)
    assert main([*fit_command(tmp_path, data, "--current", "current"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1


def test_array_and_intrinsic_refuse_a_current(tmp_path, capsys):
    data = tmp_path / "flight.csv"
    write_log(data)
    out = ["-o", str(tmp_path / "cal.json"), "--force"]
    assert main(["fit", str(data), "--array", "--current", "current", *out]) == 2
    assert "not --array yet" in capsys.readouterr().err
    one = ["fit", str(data), "--sensor", "b", "--intrinsic", "ellipsoid", "--current", "current"]
    # One sensor's own calibration fits the current's interference now.
    assert main([*one, *out]) == 0
    assert ma.load(tmp_path / "cal.json").current_name == "current"
