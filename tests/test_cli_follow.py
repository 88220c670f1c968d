"""``magalign fit - --follow``: a CSV stream on standard input, fitted as its rows arrive.

The command runs as a subprocess fed through a pipe: by a slow writer (progress lines appear
while rows still arrive; SIGINT ends the stream and writes the calibration of the rows read),
or all at once (the end of input does the same). The calibration written equals the batch fit
of the same rows; a stream that never determines a fit writes nothing and exits 1.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import magalign as ma
from magalign.cli import main

pytestmark = pytest.mark.filterwarnings(
    "ignore::magalign.CalibrationWarning", "ignore::magalign.MisfitWarning"
)

EXACT = 1e-12  # the online fit is the batch fit to float64 rounding (tests/test_online.py)
HEADER = "t,s1_x,s1_y,s1_z,s2_x,s2_y,s2_z\n"
COMMAND = [sys.executable, "-m", "magalign", "fit", "-", "--follow"]
PAIR = ["--reference", "s1", "--sensor", "s2"]
# Seconds the whole exchange may take on a loaded machine before the test gives up.
TIMEOUT = 60.0


def stream_rows(n, seed):
    sim = ma.simulate_turning(n, rate_hz=100.0, noise=1.0, rng=seed)
    table = np.column_stack([np.arange(n) / 100.0, sim.reference, sim.sensor])
    return table, [",".join(repr(float(value)) for value in row) + "\n" for row in table]


def relative(a, b):
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


def rows_read(stdout):
    match = re.search(r"rows: (\d+) read, (\d+) used(?:, (\d+) skipped)?", stdout)
    assert match, stdout
    return int(match.group(1)), int(match.group(2)), int(match.group(3) or 0)


def environment():
    source = Path(ma.__file__).resolve().parents[1]
    return {**os.environ, "PYTHONPATH": str(source)}


def test_sigint_writes_the_calibration_of_the_rows_read(tmp_path):
    table, lines = stream_rows(3000, seed=1)
    out = tmp_path / "cal.json"
    process = subprocess.Popen(
        [*COMMAND, *PAIR, "--method", "lstsq", "--every", "0.2", "-o", str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=environment(),
    )
    assert process.stdin is not None
    assert process.stderr is not None
    progress: list[str] = []
    estimates = threading.Event()

    def read_progress():
        for line in process.stderr:
            progress.append(line)
            if sum("Euler" in seen for seen in progress) >= 2:
                estimates.set()

    def write_slowly():
        try:
            process.stdin.write(HEADER)
            for start in range(0, len(lines), 50):  # 50 rows every 50 ms: 3 s in all
                process.stdin.writelines(lines[start : start + 50])
                process.stdin.flush()
                time.sleep(0.05)
        except (BrokenPipeError, OSError, ValueError):
            pass  # the command has stopped reading: SIGINT came first

    reader = threading.Thread(target=read_progress, daemon=True)
    writer = threading.Thread(target=write_slowly, daemon=True)
    reader.start()
    writer.start()
    assert estimates.wait(TIMEOUT), "".join(progress)
    process.send_signal(signal.SIGINT)
    stdout = process.stdout.read() if process.stdout else ""
    assert process.wait(TIMEOUT) == 0, "".join(progress) + stdout
    reader.join(TIMEOUT)
    assert "stream ended: interrupted (SIGINT)" in stdout
    read, used, skipped = rows_read(stdout)
    assert (used, skipped) == (read, 0)
    assert 0 < read < len(lines)  # stopped while rows were still coming
    # Every progress line is plain text: no carriage returns or escape sequences.
    assert not any("\r" in line or "\x1b" in line for line in progress)
    calibration = ma.load(out)
    batch = ma.fit_alignment(table[:read, 1:4], table[:read, 4:7], method="lstsq")
    assert relative(calibration.matrix, batch.matrix) < EXACT
    assert relative(calibration.covariance, batch.covariance) < EXACT
    assert relative(calibration.residual_rms, batch.residual_rms) < EXACT


def test_the_end_of_input_writes_the_calibration_and_counts_bad_rows(tmp_path):
    table, lines = stream_rows(2000, seed=2)
    bad = ["1.0,2.0,three,4,5,6,7\n", "1,2,3\n", "0.5,nan,1,2,3,4,5\n"]
    text = HEADER + "".join(lines[:700]) + "".join(bad) + "".join(lines[700:])
    out = tmp_path / "cal.json"
    done = subprocess.run(
        [*COMMAND, *PAIR, "--model", "affine", "-o", str(out)],
        input=text,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        env=environment(),
    )
    assert done.returncode == 0, done.stderr
    assert rows_read(done.stdout) == (2003, 2000, 3)
    assert "stream ended: the end of the input" in done.stdout
    calibration = ma.load(out)
    batch = ma.fit_alignment(table[:, 1:4], table[:, 4:7], model="affine")  # tls, noise measured
    assert calibration.noise_model == batch.noise_model == "measured"
    assert relative(calibration.matrix, batch.matrix) < EXACT
    # The offset is near zero here: its rounding is that of the field's magnitude.
    assert np.max(np.abs(calibration.offset - batch.offset)) < EXACT * batch.field_rms
    assert relative(calibration.covariance, batch.covariance) < EXACT


def test_a_stream_that_determines_nothing_writes_nothing_and_exits_1(tmp_path):
    _, lines = stream_rows(3, seed=3)
    out = tmp_path / "cal.json"
    done = subprocess.run(
        [*COMMAND, *PAIR, "-o", str(out)],
        input=HEADER + "".join(lines),
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        env=environment(),
    )
    assert done.returncode == 1, done.stderr
    assert re.search(r"fit failed: .*needs at least \d+ samples", done.stderr)
    assert "Traceback" not in done.stderr
    assert not out.exists()


def test_one_sensors_calibration_followed(tmp_path):
    raw = ma.simulate_array(3000, sensors=2, noise=100.0, rng=4).readings["s2"]
    text = "s2_x,s2_y,s2_z\n" + "".join(",".join(map(repr, map(float, row))) + "\n" for row in raw)
    out = tmp_path / "cal.json"
    done = subprocess.run(
        [
            *COMMAND,
            "--sensor",
            "s2",
            "--intrinsic",
            "ellipsoid",
            "--field",
            "50000",
            "-o",
            str(out),
        ],
        input=text,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        env=environment(),
    )
    assert done.returncode == 0, done.stderr
    calibration = ma.load(out)
    batch = ma.fit_intrinsic(raw, field=50_000.0)
    # The linearised refinement's distance from the batch fit (magalign.online).
    assert np.max(np.abs(calibration.offset - batch.offset) / batch.stderr[:3]) < 0.05


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--robust", "huber"], r"`--robust` does not go with --follow"),
        (["--fit-delay"], r"`--fit-delay` does not go with --follow"),
        (["--array"], r"`--array` does not go with --follow"),
        (["--every", "0"], r"`--every` must be a positive number"),
        (["--half-life", "-2"], r"positive number of rows"),
    ],
)
def test_follow_refuses_what_it_cannot_do(tmp_path, capsys, extra, message):
    code = main(["fit", "-", "--follow", *PAIR, *extra, "-o", str(tmp_path / "c.json")])
    error = capsys.readouterr().err
    assert code == 2, error
    assert re.search(message, error), error
    assert len(error.strip().splitlines()) == 1


def test_follow_reads_standard_input_only_and_its_options_need_it(tmp_path, capsys):
    data = tmp_path / "rec.csv"
    data.write_text(HEADER)
    out = str(tmp_path / "c.json")
    assert main(["fit", str(data), "--follow", *PAIR, "-o", out]) == 2
    assert "give DATA as -" in capsys.readouterr().err
    assert main(["fit", str(data), *PAIR, "--every", "1", "-o", out]) == 2
    assert "go with --follow" in capsys.readouterr().err
