"""The progress line: percentage and time left where the total is known, on a terminal only.

Issue 11 ("Expected and missing"): long work says how far it is and how long is left, on standard
error, only on a terminal, never with ``--quiet``, at most four times a second, cleared at the
end; ``simulate`` and ``demo`` too.
"""

from __future__ import annotations

import io
import re

import numpy as np
import pytest

import magalign as ma
from magalign.cli import main
from magalign.io.files import write_columns, write_sensors
from magalign.progress import ProgressLine, expected_rows, format_duration

pytestmark = pytest.mark.filterwarnings("ignore::magalign.CalibrationWarning")

PAIR = ("--reference", "ref", "--sensor", "sen")
TIME_LEFT = re.compile(r"\d+:\d\d(:\d\d)? left")


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


class Clock:
    """A fake monotonic clock that moves ``step`` seconds at each reading."""

    def __init__(self, step: float) -> None:
        self.now = 0.0
        self.step = step

    def __call__(self) -> float:
        self.now += self.step
        return self.now


def frames(text: str) -> list[str]:
    """The successive contents of the line (what follows each carriage return)."""
    return [frame for frame in text.split("\r") if frame.strip()]


def test_the_line_reaches_100_percent_with_time_left_and_is_cleared():
    stream = Terminal()
    line = ProgressLine("fit", stream=stream, total=1_000_000, clock=Clock(0.5))
    for rows in range(0, 1_000_001, 100_000):
        line(rows)
    line.close()
    shown = frames(stream.getvalue())
    assert shown, "nothing drawn"
    assert "fit: " in shown[0]
    assert "%" in shown[0]
    assert all(TIME_LEFT.search(frame) for frame in shown), shown
    assert "100 %" in shown[-1]
    assert not any("100 %" in frame for frame in shown[:-1])  # 99 % at most until the end
    # Elapsed 0.5 s a reading: halfway through after a few seconds, as many left.
    half = next(frame for frame in shown if " 50 %" in frame)
    assert re.search(r"0:0[2-4] left", half), half
    # Cleared: the stream ends with a carriage return after blanks as wide as the line.
    ending = stream.getvalue().rsplit("\r", 2)
    assert ending[-1] == ""
    assert ending[-2].strip() == ""
    assert len(ending[-2]) >= max(len(frame) for frame in shown)


def test_time_left_is_formatted_as_minutes_or_hours():
    assert format_duration(5) == "0:05"
    assert format_duration(65.4) == "1:05"
    assert format_duration(3 * 3600 + 62) == "3:01:02"
    assert format_duration(-3) == "0:00"


def test_not_a_terminal_or_quiet_writes_nothing():
    for stream, enabled in ((io.StringIO(), True), (Terminal(), False)):
        line = ProgressLine("apply", stream=stream, enabled=enabled, total=10, clock=Clock(1.0))
        for rows in range(11):
            line(rows)
        line.close()
        assert stream.getvalue() == ""


def test_forced_writes_to_a_stream_that_is_no_terminal():
    stream = io.StringIO()
    line = ProgressLine("apply", stream=stream, total=10, force=True, clock=Clock(1.0))
    for rows in range(11):
        line(rows)
    line.close()
    assert "100 %" in stream.getvalue()


def test_updates_are_throttled_to_four_a_second():
    stream = Terminal()
    clock = Clock(0.01)  # a report every 10 ms for 5 s
    line = ProgressLine("fit", stream=stream, total=500, clock=clock)
    for rows in range(500):
        line(rows)
    drawn = frames(stream.getvalue())
    # Nothing the first second, then at most 4 a second for the 4 seconds left.
    assert 10 <= len(drawn) <= 17, len(drawn)
    assert not any(f"{rows} of" in "".join(drawn) for rows in range(1, 90))


def test_a_short_run_draws_nothing():
    stream = Terminal()
    line = ProgressLine("fit", stream=stream, total=100, clock=Clock(0.001))
    for rows in range(101):
        line(rows)
    line.close()
    assert stream.getvalue() == ""


def test_each_pass_says_its_number_and_its_own_percentage():
    stream = Terminal()
    line = ProgressLine("fit", stream=stream, total=1_000, unit="rows", clock=Clock(0.5))
    for _ in range(3):
        for rows in range(0, 1_001, 100):
            line(rows)
    line.close()
    shown = frames(stream.getvalue())
    assert any(frame.startswith("fit: pass 3, ") for frame in shown)
    assert any(re.match(r"fit: pass 2, \d+ % ", frame) for frame in shown)
    first = shown[: next(i for i, frame in enumerate(shown) if "pass 2" in frame)]
    assert first
    assert not any("pass" in frame for frame in first)
    assert line.passes == 3


def test_expected_rows_of_parquet_and_csv(tmp_path):
    rng = np.random.default_rng(1)
    columns = {f"a_{axis}": rng.normal(0.0, 3e4, 50_000) for axis in "xyz"}
    parquet = tmp_path / "a.parquet"
    write_columns(parquet, columns)
    assert expected_rows(parquet) == 50_000
    csv = tmp_path / "a.csv"
    write_columns(csv, columns)
    estimate = expected_rows(csv)
    assert estimate is not None
    assert abs(estimate - 50_001) < 0.02 * 50_001
    small = tmp_path / "small.csv"
    small.write_text("a,b\n1,2\n3,4")
    assert expected_rows(small) == 3
    assert expected_rows(tmp_path / "missing.csv") is None
    gz = tmp_path / "a.csv.gz"
    gz.write_bytes(b"\x1f\x8b" + bytes(100))
    assert expected_rows(gz) is None


@pytest.fixture
def terminal_stderr(monkeypatch) -> Terminal:
    """Standard error as a terminal, and a clock that moves 2 s a reading: every report drawn."""
    stream = Terminal()
    # pytest sets sys.stderr again when the test starts: the progress line's own look-up.
    monkeypatch.setattr("magalign.progress._stderr", lambda: stream)
    monkeypatch.setattr("magalign.progress._monotonic", Clock(2.0))
    return stream


def pair_file(tmp_path, rows: int = 40_000):
    sim = ma.simulate(rows, misalignment=[0.01, -0.02, 0.005], noise=5.0, rng=3)
    data = tmp_path / "pair.csv"
    write_sensors(data, {"ref": sim.reference, "sen": sim.sensor})
    return data


@pytest.mark.parametrize("robust", [False, True])
def test_fit_shows_progress_on_a_terminal_and_nothing_on_stdout(
    tmp_path, terminal_stderr, capsys, robust
):
    data = pair_file(tmp_path)
    out = tmp_path / "cal.json"
    extra = ["--robust", "huber"] if robust else []
    code = main(["fit", str(data), *PAIR, "-o", str(out), *extra])
    assert code == 0
    shown = frames(terminal_stderr.getvalue())
    lines = [frame for frame in shown if frame.startswith("fit: ")]
    assert lines
    assert "100 %" in lines[-1]
    assert TIME_LEFT.search(lines[-1])
    if robust:
        assert any("pass 2" in frame for frame in lines)
    assert "\r" not in capsys.readouterr().out


def test_fit_quiet_shows_nothing(tmp_path, terminal_stderr):
    data = pair_file(tmp_path)
    out = tmp_path / "cal.json"
    assert main(["fit", str(data), *PAIR, "-o", str(out), "--quiet"]) == 0
    assert "%" not in terminal_stderr.getvalue()


def test_apply_shows_progress(tmp_path, terminal_stderr):
    data = pair_file(tmp_path)
    cal = tmp_path / "cal.json"
    assert main(["fit", str(data), *PAIR, "-o", str(cal), "--quiet"]) == 0
    out = tmp_path / "out.parquet"
    assert main(["apply", str(data), "--calibration", str(cal), "-o", str(out)]) == 0
    lines = [f for f in frames(terminal_stderr.getvalue()) if f.startswith("apply: ")]
    assert lines
    assert "100 %" in lines[-1]


def test_simulate_shows_steps_and_quiet_silences_them(tmp_path, terminal_stderr, capsys):
    out = tmp_path / "sim.csv"
    assert (
        main(["simulate", "-o", str(out), "--samples", "200", "--truth", str(tmp_path / "t.json")])
        == 0
    )
    lines = [f for f in frames(terminal_stderr.getvalue()) if f.startswith("simulate: ")]
    assert lines
    assert "100 % (3 of 3 steps)" in lines[-1]
    assert "\r" not in capsys.readouterr().out
    terminal_stderr.truncate(0)
    terminal_stderr.seek(0)
    quiet = tmp_path / "quiet.csv"
    assert main(["simulate", "-o", str(quiet), "--samples", "200", "--quiet"]) == 0
    assert "simulate: " not in terminal_stderr.getvalue()


def test_demo_shows_steps(tmp_path, terminal_stderr, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--samples", "60"]) == 0
    lines = [f for f in frames(terminal_stderr.getvalue()) if f.startswith("demo: ")]
    assert lines
    assert "100 % (2 of 2 steps)" in lines[-1]
    assert "\r" not in capsys.readouterr().out
