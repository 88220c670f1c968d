"""Bad input gets a clear answer: the command line on every case of the malformed corpus.

The corpus is ``tests/malformed/``: small text files (CSV, calibrations, a ``.parquet`` that is
really text) and ``cases.json``, which lists for each case the command line, the exit code and a
regular expression that the one-line message on standard error must match. Parquet files that
must really be Parquet are made at test time in ``tmp_path`` (see :data:`GENERATORS`).

Each case runs ``magalign.cli.main`` in-process (fast), or a real ``python -m magalign``
process where the case says ``"via": "subprocess"``, and must

- exit with the expected code (2 for bad input or usage);
- print exactly one non-empty line on stderr, without a traceback, that starts with
  ``magalign`` and matches the case's ``stderr`` pattern (and not its ``forbid`` pattern);
- print nothing on stdout (no result for a failed command);
- leave no temporary ``.partial`` file, keep the files of ``unchanged`` byte for byte and not
  create those of ``absent``.

A case with ``xfail`` fails today because of a known problem in ``src/`` (the reason says which);
it is run as a strict xfail, so that the fix shows up as an unexpected pass.
"""

from __future__ import annotations

import hashlib
import json
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from magalign.cli import main

pa = pytest.importorskip("pyarrow")
pacsv = pytest.importorskip("pyarrow.csv")
pq = pytest.importorskip("pyarrow.parquet")

CORPUS = Path(__file__).parent / "malformed"
CASES: list[dict] = json.loads((CORPUS / "cases.json").read_text(encoding="utf-8"))["cases"]
# Corpus files that are not inputs of a case.
NOT_INPUTS = {"cases.json"}
MINIMUM_CORPUS_FILES = 30
# The shape of every error line: "magalign: error: ...", "magalign fit: error: ...",
# "magalign: fit failed: ...".
ERROR_LINE = re.compile(r"magalign( [a-z]+)?: (error|fit failed): \S")
SUBPROCESS_TIMEOUT = 120


def _good_table() -> pa.Table:
    return pacsv.read_csv(CORPUS / "good.csv")


def _parquet_good(path: Path) -> None:
    pq.write_table(_good_table(), path)


def _parquet_string_column(path: Path) -> None:
    table = _good_table()
    index = table.schema.get_field_index("s2_y")
    text = table.column("s2_y").cast(pa.string())
    pq.write_table(table.set_column(index, "s2_y", text), path)


def _parquet_zero_rows(path: Path) -> None:
    pq.write_table(_good_table().slice(0, 0), path)


def _parquet_truncated(path: Path) -> None:
    sink = pa.BufferOutputStream()
    pq.write_table(_good_table(), sink)
    data = sink.getvalue().to_pybytes()
    path.write_bytes(data[: len(data) // 2])


GENERATORS: dict[str, Callable[[Path], None]] = {
    "parquet_good": _parquet_good,
    "parquet_string_column": _parquet_string_column,
    "parquet_zero_rows": _parquet_zero_rows,
    "parquet_truncated": _parquet_truncated,
}


def _fill(text: str, tmp: Path) -> str:
    return text.replace("{corpus}", str(CORPUS)).replace("{tmp}", str(tmp))


def _argv(command: str, tmp: Path) -> list[str]:
    return [_fill(token, tmp) for token in shlex.split(command)]


def _run_in_process(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as stop:  # argparse's usage errors
        code = stop.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _run_subprocess(argv: list[str]) -> tuple[int, str, str]:
    result = subprocess.run(
        [sys.executable, "-m", "magalign", *argv],
        capture_output=True,
        text=True,
        timeout=SUBPROCESS_TIMEOUT,
        stdin=subprocess.DEVNULL,
        check=False,
    )
    return result.returncode, result.stdout, result.stderr


def _set_up(steps: list[dict], tmp: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for step in steps:
        if "mkdir" in step:
            Path(_fill(step["mkdir"], tmp)).mkdir(parents=True)
        elif "write" in step:
            Path(_fill(step["write"], tmp)).write_text(step["text"], encoding="utf-8")
        elif "copy" in step:
            shutil.copyfile(CORPUS / step["copy"], _fill(step["to"], tmp))
        elif "symlink" in step:
            Path(_fill(step["symlink"], tmp)).symlink_to(_fill(step["target"], tmp))
        elif "generate" in step:
            GENERATORS[step["generate"]](Path(_fill(step["to"], tmp)))
        elif "run" in step:
            code, _, err = _run_in_process(_argv(step["run"], tmp), capsys)
            assert code == 0, f"set-up command {step['run']!r} failed: {err}"
        else:
            raise AssertionError(f"unknown set-up step {step!r}")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _params() -> list:
    params = []
    for case in CASES:
        marks = []
        if "xfail" in case:
            marks.append(pytest.mark.xfail(strict=True, reason=case["xfail"]))
        params.append(pytest.param(case, id=case["id"], marks=marks))
    return params


@pytest.mark.parametrize("case", _params())
def test_malformed_input_gets_one_clear_line(case, tmp_path, capsys):
    _set_up(case.get("setup", []), tmp_path, capsys)
    unchanged = {Path(_fill(name, tmp_path)) for name in case.get("unchanged", [])}
    before = {path: _digest(path) for path in unchanged}
    argv = _argv(case["command"], tmp_path)
    if case.get("via", "main") == "subprocess":
        code, out, err = _run_subprocess(argv)
    else:
        code, out, err = _run_in_process(argv, capsys)
    shown = f"magalign {shlex.join(argv)}\nexit {code}\nstdout: {out!r}\nstderr: {err!r}"
    assert code == case["exit"], shown
    assert "Traceback" not in err, shown
    assert err.endswith("\n"), shown
    assert err.count("\n") == 1, f"stderr is not exactly one line\n{shown}"
    assert ERROR_LINE.match(err), shown
    assert re.search(case["stderr"], err), f"stderr does not match {case['stderr']!r}\n{shown}"
    if "forbid" in case:
        assert not re.search(case["forbid"], err), f"stderr matches {case['forbid']!r}\n{shown}"
    assert out == "", shown
    leftovers = [path.name for path in tmp_path.rglob("*.partial")]
    assert not leftovers, f"temporary files left behind: {leftovers}\n{shown}"
    for path, digest in before.items():
        assert _digest(path) == digest, f"{path.name} was changed\n{shown}"
    for name in case.get("absent", []):
        assert not Path(_fill(name, tmp_path)).exists(), f"{name} was written\n{shown}"


def _corpus_files() -> set[str]:
    return {path.name for path in CORPUS.iterdir() if path.is_file()} - NOT_INPUTS


def _referenced_files() -> set[str]:
    """Corpus file names that the cases use (in a command, a set-up step, or as a control)."""
    text = json.dumps(CASES)
    names = set(re.findall(r"\{corpus\}/([\w.-]+)", text))
    names |= {step["copy"] for case in CASES for step in case.get("setup", []) if "copy" in step}
    return names


def test_the_corpus_is_large_and_every_file_is_used():
    files = _corpus_files()
    assert len(files) >= MINIMUM_CORPUS_FILES
    referenced = _referenced_files()
    unused = files - referenced - {"good.csv", "good-cal.json"}
    assert not unused, f"corpus files no case uses: {sorted(unused)}"
    missing = {name for name in referenced - files if not name.startswith("no-such-")}
    assert not missing, f"cases name corpus files that do not exist: {sorted(missing)}"


def test_cases_have_unique_readable_ids_and_known_keys():
    ids = [case["id"] for case in CASES]
    assert len(ids) == len(set(ids))
    keys = {"id", "about", "command", "exit", "stderr", "forbid", "setup", "via"}
    keys |= {"unchanged", "absent", "xfail"}
    for case in CASES:
        assert re.fullmatch(r"[a-z0-9]+(-[a-z0-9]+)*", case["id"]), case["id"]
        assert set(case) <= keys, case["id"]
        assert case.get("via", "main") in ("main", "subprocess"), case["id"]
        re.compile(case["stderr"])


# The rotation fit to the planar turn (noise-free along z) warns that its covariance is singular.
@pytest.mark.filterwarnings("ignore::magalign.errors.CalibrationWarning")
def test_the_good_inputs_of_the_corpus_are_accepted(tmp_path, capsys):
    """The controls: the files the malformed cases start from work, so each case fails for its
    own reason."""
    commands = [
        "fit {corpus}/good.csv --reference s1 --sensor s2 -o {tmp}/cal.json",
        "apply {corpus}/good.csv -c {corpus}/good-cal.json -o {tmp}/out.parquet",
        "info {corpus}/good-cal.json",
        "fit {corpus}/logger-header.csv --skip-rows 2 --unit counts --reference a --sensor b "
        "-o {tmp}/counts.json",
        "simulate -o {tmp}/rec.csv --samples 50",
        "fit {corpus}/planar-turn.csv --reference s1 --sensor s2 --model rotation "
        "-o {tmp}/rotation.json",
    ]
    for command in commands:
        argv = _argv(command, tmp_path)
        code, _, err = _run_in_process(argv, capsys)
        assert code == 0, f"magalign {shlex.join(argv)}: {err}"
    assert pq.read_table(tmp_path / "out.parquet").num_rows == _good_table().num_rows
