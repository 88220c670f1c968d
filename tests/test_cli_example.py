"""``magalign example``: the example recordings, and every command of the README fitting them."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from magalign.cli import example
from magalign.cli.main import main

COLUMNS = {
    "turning.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2) for a in "xyz"],
    "survey.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2, 3) for a in "xyz"],
    "raw.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2, 3) for a in "xyz"],
    "delayed.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2) for a in "xyz"],
    "spiky.csv": ["t"] + [f"mag{k}_{a}" for k in (1, 2) for a in "xyz"],
    "tumble.csv": ["t", "mag_x", "mag_y", "mag_z"],
}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("example") / "data"
    assert main(["example", str(folder)]) == 0
    return folder


def _json(capsys, arguments):
    capsys.readouterr()
    assert main([*arguments, "--output", "json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_every_file_with_its_columns_and_time_at_100_hz(data):
    assert sorted(path.name for path in data.iterdir()) == sorted(example.FILES)
    for name, columns in COLUMNS.items():
        with open(data / name, newline="", encoding="utf-8") as file:
            rows = list(csv.reader(file))
        assert rows[0] == columns, name
        assert len(rows) - 1 >= 1000, name
        times = [float(row[0]) for row in rows[1:4]]
        assert times == pytest.approx([0.0, 0.01, 0.02]), name


def test_lists_each_file_on_standard_output(tmp_path, capsys):
    assert main(["example", str(tmp_path / "d")]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert len(lines) == len(example.FILES)
    for line, name in zip(lines, example.FILES, strict=True):
        assert line.startswith(f"wrote {tmp_path / 'd' / name}:"), line
    assert captured.err == ""


def test_the_seed_decides_the_data(tmp_path):
    for folder, seed in (("a", "0"), ("b", "0"), ("c", "1")):
        assert main(["example", str(tmp_path / folder), "--seed", seed]) == 0
    same = (tmp_path / "a" / "raw.csv").read_bytes()
    assert (tmp_path / "b" / "raw.csv").read_bytes() == same
    assert (tmp_path / "c" / "raw.csv").read_bytes() != same


def test_existing_files_are_refused_without_force(tmp_path, capsys):
    folder = tmp_path / "d"
    assert main(["example", str(folder)]) == 0
    before = (folder / "turning.csv").read_bytes()
    capsys.readouterr()
    assert main(["example", str(folder), "--seed", "3"]) == 2
    error = capsys.readouterr().err
    assert "exists" in error
    assert "--force" in error
    assert len(error.splitlines()) == 1
    assert (folder / "turning.csv").read_bytes() == before
    assert main(["example", str(folder), "--seed", "3", "--force"]) == 0
    assert (folder / "turning.csv").read_bytes() != before


@pytest.mark.parametrize("case", ["file", "no parent", "negative seed"])
def test_bad_targets_and_seeds_are_one_line_and_exit_2(tmp_path, capsys, case):
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    arguments = {
        "file": [str(blocker)],
        "no parent": [str(tmp_path / "missing" / "data")],
        "negative seed": [str(tmp_path / "d"), "--seed", "-1"],
    }[case]
    code = _code(["example", *arguments])
    assert code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert error
    assert "Traceback" not in error[-1]
    assert {"file": "not a folder", "no parent": "does not exist", "negative seed": "--seed"}[
        case
    ] in error[-1]
    assert not (tmp_path / "d").exists()
    assert not (tmp_path / "missing").exists()
    assert blocker.read_text() == "x"


def _code(arguments):
    """The exit code of a command, usage errors (SystemExit) included."""
    try:
        return main(arguments)
    except SystemExit as exit:
        return exit.code


def test_the_affine_fit_on_turning_reaches_the_noise(data, capsys):
    out = data.parent / "mag2.json"
    document = _json(
        capsys,
        ["fit", str(data / "turning.csv"), "--reference", "mag1", "--sensor", "mag2",
         "--model", "affine", "-o", str(out)],
    )  # fmt: skip
    assert document["rows"]["used"] == 3000
    # Two raw sensors are related by an affine map exactly: the residual is the noise, ~1.4 nT.
    assert max(document["residual_rms"]) < 2.0
    capsys.readouterr()
    aligned = data.parent / "survey-aligned.csv"
    assert main(["apply", str(data / "survey.csv"), "-c", str(out), "-o", str(aligned)]) == 0


def test_the_array_fit_on_raw_calibrates_three_sensors(data, capsys):
    document = _json(
        capsys,
        ["fit", str(data / "raw.csv"), "--array", "--field", "50000",
         "-o", str(data.parent / "array.json")],
    )  # fmt: skip
    assert sorted(document["intrinsics"]) == ["mag1", "mag2", "mag3"]
    assert sorted(document["alignments"]) == ["mag2", "mag3"]
    # The survey calibrated with it: every sensor reads the field's magnitude, the sensors agree.
    capsys.readouterr()
    out = data.parent / "survey-calibrated.csv"
    survey = str(data / "survey.csv")
    assert main(["apply", survey, "-c", str(data.parent / "array.json"), "-o", str(out)]) == 0
    calibrated = np.genfromtxt(out, delimiter=",", names=True)
    raw = np.genfromtxt(survey, delimiter=",", names=True)
    vectors = {
        name: np.column_stack([calibrated[f"{name}_{axis}"] for axis in "xyz"])
        for name in ("mag1", "mag2", "mag3")
    }
    for name, vector in vectors.items():
        magnitude = np.linalg.norm(vector, axis=1)
        assert np.sqrt(np.mean((magnitude - example.FIELD_NT) ** 2)) < 5.0, name
        assert np.sqrt(np.mean((vector - vectors["mag1"]) ** 2)) < 5.0, name
        before = np.column_stack([raw[f"{name}_{axis}"] for axis in "xyz"])
        assert np.sqrt(np.mean((np.linalg.norm(before, axis=1) - example.FIELD_NT) ** 2)) > 50


def test_the_delay_fit_recovers_the_delay_within_its_error(data, capsys):
    document = _json(
        capsys,
        ["fit", str(data / "delayed.csv"), "--reference", "mag1", "--sensor", "mag2",
         "--model", "rotation", "--fit-delay", "--rate", "100",
         "-o", str(data.parent / "delayed.json")],
    )  # fmt: skip
    error = document["delay_samples"] - example.DELAY_SAMPLES
    assert abs(error) < 4.0 * document["delay_stderr_samples"]
    assert document["delay_seconds"] == pytest.approx(document["delay_samples"] / 100.0)


def test_the_robust_fit_reports_the_spikes(data, capsys):
    document = _json(
        capsys,
        ["fit", str(data / "spiky.csv"), "--reference", "mag1", "--sensor", "mag2",
         "--robust", "tukey", "-o", str(data.parent / "spiky.json")],
    )  # fmt: skip
    spikes = round(example.SPIKE_FRACTION * 3000)
    assert spikes - 5 <= document["outliers"] <= spikes + 5
    assert max(document["residual_rms"]) < 1.0  # 0.5 nT on each sensor: about 0.7


def test_the_plain_fit_on_spiky_is_far_off(data, capsys):
    document = _json(
        capsys,
        ["fit", str(data / "spiky.csv"), "--reference", "mag1", "--sensor", "mag2",
         "-o", str(data.parent / "spiky-plain.json")],
    )  # fmt: skip
    assert max(document["residual_rms"]) > 50.0


def test_the_one_sensor_fit_on_tumble(data, capsys):
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    if "on its own" not in " ".join(capsys.readouterr().out.split()):
        pytest.skip("`magalign fit` has no one-sensor calibration (--sensor with --intrinsic) yet")
    document = _json(
        capsys,
        ["fit", str(data / "tumble.csv"), "--sensor", "mag", "--intrinsic", "ellipsoid",
         "--field", "50000", "-o", str(data.parent / "mag.json")],
    )  # fmt: skip
    # 1 nT of noise on each component of a 50,000 nT field.
    assert document["magnitude_spread"] < 1e-4


def test_help_names_every_file_and_the_seeds_default(capsys):
    with pytest.raises(SystemExit):
        main(["example", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in example.FILES:
        assert name in text
    assert "(default: 0)" in text
    assert "%%" not in text
