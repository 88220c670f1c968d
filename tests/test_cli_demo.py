"""The main job from the command line: ``magalign demo`` writes every file it promises."""

from __future__ import annotations

import csv
import io
import subprocess
import sys

import numpy as np
import pytest

import magalign as ma
from magalign.cli import main
from magalign.demo import PAPER_ACCURACY, run_demo

EXPECTED_FILES = (
    "table1.csv",
    "table1.md",
    "figure3.png",
    "calibration.json",
    "calibration-paper-method.json",
)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_demo_subprocess_writes_all_files(tmp_path):
    """``python -m magalign demo`` runs as a fresh process and writes all its outputs."""
    out = tmp_path / "demo"
    completed = subprocess.run(
        [sys.executable, "-m", "magalign", "demo", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert completed.returncode == 0, completed.stderr
    for name in EXPECTED_FILES:
        assert (out / name).stat().st_size > 0, name
    assert (out / "figure3.png").read_bytes()[:8] == PNG_SIGNATURE
    assert "Verdict" in completed.stdout
    assert "1 nT" in completed.stdout  # the default noise is stated
    assert completed.stderr == ""


def test_demo_tables_match_truth_and_fit(tmp_path):
    result = run_demo(tmp_path, samples=500, noise=1.0, seed=3, stream=io.StringIO())
    rows = list(csv.DictReader((tmp_path / "table1.csv").open()))
    assert [row["parameter"] for row in rows] == list(ma.PARAMETER_NAMES["linear"])
    truth = np.array([float(row["true"]) for row in rows])
    np.testing.assert_array_equal(truth, ma.TABLE1_MATRIX.ravel())
    lstsq = np.array([float(row["lstsq_estimate"]) for row in rows])
    np.testing.assert_array_equal(lstsq, result.lstsq.matrix.ravel())
    errors = np.array([float(row["paper_abs_error"]) for row in rows])
    np.testing.assert_allclose(errors, np.abs(result.paper.matrix - ma.TABLE1_MATRIX).ravel())
    saved = ma.load(tmp_path / "calibration.json")
    assert saved == result.lstsq
    assert ma.load(tmp_path / "calibration-paper-method.json").method == "quadratic"
    markdown = (tmp_path / "table1.md").read_text()
    assert "| True |" in markdown
    assert result.verdict in markdown


def test_demo_verdict_follows_the_errors(tmp_path):
    # At 1 nT both methods reach the paper's 1e-4; at 2000 nT of noise neither does.
    quiet = run_demo(tmp_path / "a", samples=500, noise=1.0, seed=0, stream=io.StringIO())
    assert quiet.lstsq_error < PAPER_ACCURACY
    assert "OUTSIDE" not in quiet.verdict
    noisy = run_demo(tmp_path / "b", samples=500, noise=2000.0, seed=0, stream=io.StringIO())
    assert noisy.lstsq_error > PAPER_ACCURACY
    assert "OUTSIDE" in noisy.verdict


def test_demo_options_reach_the_simulation(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--samples", "300", "--noise", "0.5"]) == 0
    saved = ma.load(tmp_path / "calibration.json")
    assert saved.n_samples == 300
    assert "0.5 nT" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["demo", "--samples", "0"], "at least 1"),
        (["demo", "--samples", "many"], "whole number"),
        (["demo", "--noise", "-1"], "noise"),
        (["demo", "--bogus"], "unrecognized arguments"),
        (["nonsense"], "invalid choice"),
    ],
)
def test_bad_usage_is_one_line_and_exit_2(arguments, message, capsys):
    with pytest.raises(SystemExit) as raised:
        main(arguments)
    assert raised.value.code == 2
    error = capsys.readouterr().err
    assert message in error
    assert "Traceback" not in error
    assert len(error.strip().splitlines()) == 1


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "demo" in capsys.readouterr().err


def test_unwritable_output_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["demo", "--out", str(blocker / "sub"), "--samples", "50"]) == 2
    error = capsys.readouterr().err
    assert error.startswith("magalign: error:")
    assert "Traceback" not in error
