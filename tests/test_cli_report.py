"""``magalign report`` and ``fit --report``: the HTML page from the command line."""

from __future__ import annotations

import re

import pytest

from magalign.cli.main import main

# The pages of the example recordings (3,000 to 12,000 rows): small, whatever the sensors.
SIZE_LIMIT = 500_000


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("report") / "data"
    assert main(["example", str(folder)]) == 0
    return folder


def _page(path) -> str:
    text = path.read_text(encoding="utf-8")
    assert path.stat().st_size < SIZE_LIMIT
    assert 'id="verdict"' in text
    assert 'id="sphere"' in text
    return text


def test_fit_array_writes_its_report(data, tmp_path, capsys):
    calibration, page = tmp_path / "raw.json", tmp_path / "raw.html"
    arguments = ["fit", str(data / "raw.csv"), "--array", "--field", "50000", "--quiet"]
    assert main([*arguments, "-o", str(calibration), "--report", str(page)]) == 0
    text = _page(page)
    assert 'id="pairs"' in text  # three sensors: the pairwise table
    assert all(f"mag{k}" in text for k in (1, 2, 3))


def test_report_of_an_alignment_with_figures(data, tmp_path, capsys):
    calibration, page = tmp_path / "turning.json", tmp_path / "turning.html"
    fit = ["fit", str(data / "turning.csv"), "--reference", "mag1", "--sensor", "mag2"]
    assert main([*fit, "--model", "affine", "-o", str(calibration), "--quiet"]) == 0
    capsys.readouterr()
    figures = tmp_path / "figures"
    command = ["report", str(data / "turning.csv"), "-c", str(calibration), "-o", str(page)]
    assert main([*command, "--figures", str(figures)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{page}: ")
    assert out.strip().split(": ", 1)[1] in ("pass", "usable with caveats", "fail")
    _page(page)
    assert sorted(p.name for p in figures.iterdir()) == [
        "mag2_figure3.png",
        "mag2_histograms.png",
        "mag2_magnitude.png",
    ]
    # An existing page is kept without --force, and the refusal is one line with code 2.
    assert main(command) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main([*command, "--force"]) == 0
    # So are existing figures, refused before anything is written: the page is not replaced.
    other = tmp_path / "other.html"
    before = (figures / "mag2_figure3.png").read_bytes()
    again = ["report", str(data / "turning.csv"), "-c", str(calibration), "-o", str(other)]
    assert main([*again, "--figures", str(figures)]) == 2
    assert "--force" in capsys.readouterr().err
    assert not other.exists()
    assert (figures / "mag2_figure3.png").read_bytes() == before
    assert main([*again, "--figures", str(figures), "--force"]) == 0
    assert not [p.name for p in figures.iterdir() if ".partial" in p.name]


def test_report_of_a_drone_log_has_a_heading(data, tmp_path, capsys):
    calibration, page = tmp_path / "flight.json", tmp_path / "flight.html"
    assert (
        main(["fit", str(data / "flight.bin"), "--array", "-o", str(calibration), "--quiet"]) == 0
    )
    assert main(["report", str(data / "flight.bin"), "-c", str(calibration), "-o", str(page)]) == 0
    text = _page(page)
    assert 'id="heading"' in text  # the log's table holds roll, pitch and yaw
    # Each compass's heading, in the array's frame, is nearer the log's yaw once calibrated
    # (compass2 is mounted turned 180°: before, its heading is off by about that).
    found = re.findall(
        r"(compass\d): heading error \(°\), RMS ([\d.]+) before, ([\d.]+) after", text
    )
    assert {name for name, _, _ in found} == {"compass1", "compass2"}
    assert all(float(after) < float(before) for _, before, after in found)


def test_report_of_a_px4_log_leaves_out_missing_rows(data, tmp_path, capsys):
    calibration, page = tmp_path / "px4.json", tmp_path / "px4.html"
    fit = ["fit", str(data / "flight.ulg"), "--array", "-o", str(calibration), "--quiet"]
    assert main([*fit, "--report", str(page)]) == 0
    assert "with a missing value left out" in _page(page)


def test_intrinsic_report(data, tmp_path, capsys):
    calibration, page = tmp_path / "tumble.json", tmp_path / "tumble.html"
    fit = ["fit", str(data / "tumble.csv"), "--intrinsic", "ellipsoid", "--sensor", "mag"]
    assert main([*fit, "--quiet", "--field", "50000", "-o", str(calibration)]) == 0
    assert main(["report", str(data / "tumble.csv"), "-c", str(calibration), "-o", str(page)]) == 0
    assert "mag" in _page(page)


def test_sensor_missing_from_the_data_is_one_line(data, tmp_path, capsys):
    calibration = tmp_path / "raw.json"
    fit = ["fit", str(data / "raw.csv"), "--array", "--field", "50000", "--quiet"]
    assert main([*fit, "-o", str(calibration)]) == 0
    capsys.readouterr()
    page = tmp_path / "x.html"
    command = ["report", str(data / "turning.csv"), "-c", str(calibration), "-o", str(page)]
    assert main(command) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1
    assert "mag3" in error
    assert "--columns" in error
    assert not page.exists()


def test_the_page_is_never_the_recording(data, tmp_path, capsys):
    recording = tmp_path / "copy.csv"
    recording.write_bytes((data / "turning.csv").read_bytes())
    calibration = tmp_path / "c.json"
    fit = ["fit", str(recording), "--reference", "mag1", "--sensor", "mag2", "--quiet"]
    assert main([*fit, "-o", str(calibration)]) == 0
    before = recording.read_bytes()
    command = ["report", str(recording), "-c", str(calibration), "-o", str(recording)]
    assert main([*command, "--force"]) == 2
    assert recording.read_bytes() == before
