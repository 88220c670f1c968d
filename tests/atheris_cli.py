"""Coverage-guided fuzzing of the command line with atheris (optional; ``make fuzz`` runs it when
``import atheris`` works, and skips it otherwise).

Each input is split by its first byte into a calibration file for ``info`` and ``apply``, or a
recording for ``fit`` and ``apply``; the run must keep the contract of
``docs/reliability.md``: exit 0, 1 or 2, one error line, no traceback, the input unchanged. A
violation raises, which atheris reports with the input that caused it. Run::

    python tests/atheris_cli.py -max_total_time=600 -rss_limit_mb=4096 [CORPUS_FOLDER]

Not collected by pytest (its name does not start with ``test_``).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import sys
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports(include=["magalign"]):
    from magalign.cli import main

HEADER = b"t,s1_x,s1_y,s1_z,s2_x,s2_y,s2_z\n"
ALIGNMENT = b"""{"type": "alignment", "format_version": 1, "model": "linear", "unit": "nT",
"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "offset": [0, 0, 0]}"""


def _run(argv: list[str], inputs: list[Path]) -> None:
    before = {path: hashlib.sha256(path.read_bytes()).hexdigest() for path in inputs}
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as stop:
            code = int(stop.code or 0)
    text = err.getvalue()
    lines = [line for line in text.splitlines() if not line.startswith("magalign: warning: ")]
    if code not in (0, 1, 2) or "Traceback" in text or len(lines) > 1:
        raise AssertionError(f"magalign {argv[0]}: exit {code}; stderr {text[:1000]!r}")
    for path, digest in before.items():
        if hashlib.sha256(path.read_bytes()).hexdigest() != digest:
            raise AssertionError(f"magalign {argv[0]} changed its input {path.name}")


def one_input(data: bytes) -> None:
    """One fuzzed input: a calibration (first byte even) or a recording (odd)."""
    if not data:
        return
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        recording, calibration = folder / "data.csv", folder / "cal.json"
        if data[0] % 2 == 0:
            calibration.write_bytes(data[1:])
            rows = b"".join(b"%d,%d,%d,%d,%d,%d,%d\n" % ((i,) * 7) for i in range(5))
            recording.write_bytes(HEADER + rows)
            _run(["info", str(calibration)], [calibration])
        else:
            recording.write_bytes(HEADER + data[1:])
            calibration.write_bytes(ALIGNMENT)
            fit = ["fit", str(recording), "--reference", "s1", "--sensor", "s2", "--quiet"]
            _run([*fit, "-o", str(folder / "fit.json")], [recording])
        out = ["-o", str(folder / "out.csv"), "--quiet"]
        _run(["apply", str(recording), "-c", str(calibration), *out], [recording, calibration])


if __name__ == "__main__":
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()
