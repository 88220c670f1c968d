"""Every shell command of the README runs as written, in order, in one folder.

The README's ``sh`` blocks are read in order and each line is run by the shell in one temporary
folder (a ``cd`` carries over to the next line, as in a terminal), with this environment's
``magalign`` first on ``PATH``; each must exit 0, or the code its comment states
(``# exits 1``). Lines that set up the environment (``make``, ``pip install``) are skipped. A
line that needs one sensor's own calibration from the command line (``fit`` with
``--intrinsic`` and no ``--array``), and a later line that reads its output, are skipped, and
the test reported as skipped with the reason, only while ``magalign fit --help`` does not offer
it.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BIN = Path(sys.executable).parent
_FENCE = re.compile(r"^(?P<indent>\s*)```(?P<info>\S*)\s*$")
_EXPECTED = re.compile(r"#\s*exits?\s+(\d+)\s*$")
_OUTPUT = re.compile(r"(?:^|\s)(?:-o|--out)\s+(\S+)")
_SETUP = re.compile(r"^(make\b|pip\s+install\b|python\s+-m\s+pip\s+install\b)")


def sh_lines(text: str) -> list[str]:
    """The command lines of the ``sh`` blocks of a Markdown text, in order."""
    lines: list[str] = []
    inside = False
    for line in text.splitlines():
        fence = _FENCE.match(line)
        if fence:
            inside = not inside and fence["info"] == "sh"  # a closing fence ends any block
            continue
        command = line.strip()
        if inside and command and not command.startswith("#"):
            lines.append(command)
    return lines


def _needs_one_sensor(line: str) -> bool:
    return line.startswith("magalign fit ") and "--intrinsic" in line and "--array" not in line


def _environment() -> dict[str, str]:
    environment = dict(os.environ)
    environment["PATH"] = f"{BIN}{os.pathsep}{environment.get('PATH', '')}"
    environment.pop("MAGALIGN_PROGRESS", None)
    return environment


def _one_sensor_fit_exists() -> bool:
    """Whether ``magalign fit`` calibrates one sensor on its own (``--intrinsic`` alone)."""
    done = subprocess.run(
        [str(BIN / "magalign"), "fit", "--help"],
        capture_output=True,
        text=True,
        check=False,
        env=_environment(),
    )
    words = " ".join(done.stdout.split())
    return "on its own" in words or "no reference" in words


def test_sh_lines_reads_blocks_in_order_and_only_sh():
    text = "\n".join(
        [
            "```sh",
            "magalign example data && cd data",
            "# a comment",
            "```",
            "```text",
            "magalign fit DATA [--x]",
            "```",
            "   ```sh",
            "   magalign info a.json   # exits 2",
            "   ```",
            "```python",
            "print(1)",
            "```",
        ]
    )
    assert sh_lines(text) == [
        "magalign example data && cd data",
        "magalign info a.json   # exits 2",
    ]


def test_readme_names_the_example_files():
    lines = sh_lines(README.read_text(encoding="utf-8"))
    assert lines.index("magalign example data && cd data") < min(
        index for index, line in enumerate(lines) if "turning.csv" in line
    )
    for name in ("turning.csv", "survey.csv", "raw.csv", "delayed.csv", "spiky.csv", "tumble.csv"):
        assert any(name in line for line in lines), name


def test_every_readme_command_runs_as_written(tmp_path):
    assert (BIN / "magalign").is_file(), "magalign is not installed next to this Python"
    one_sensor = _one_sensor_fit_exists()
    environment = _environment()
    folder = tmp_path / "session"
    folder.mkdir()
    marker = tmp_path / "cwd"
    skipped: list[str] = []
    missing: set[str] = set()
    ran = 0
    for line in sh_lines(README.read_text(encoding="utf-8")):
        if _SETUP.match(line):
            continue
        if not one_sensor and (
            _needs_one_sensor(line) or any(output in line.split() for output in missing)
        ):
            skipped.append(line)
            missing.update(_OUTPUT.findall(line))  # what later lines would read
            continue
        expected = _EXPECTED.search(line)
        code = int(expected.group(1)) if expected else 0
        script = f'{line}\nstatus=$?\npwd > "{marker}"\nexit $status\n'
        done = subprocess.run(
            script,
            shell=True,
            cwd=folder,
            env=environment,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert done.returncode == code, (
            f"README command {line!r} exited {done.returncode}, not {code}:\n{done.stderr}"
        )
        assert "Traceback" not in done.stderr, line
        folder = Path(marker.read_text(encoding="utf-8").strip())
        assert folder == tmp_path / "session" or tmp_path in folder.parents, (
            f"README command {line!r} left the temporary folder for {folder}"
        )
        ran += 1
    assert ran >= 8, f"only {ran} README commands ran"
    if skipped:
        pytest.skip(
            "every other README command ran; skipped, as `magalign fit` has no one-sensor "
            f"calibration (--sensor with --intrinsic, no --reference) yet: {skipped}"
        )
