"""The command line's contract: its exit codes, its one-line messages and their vocabulary.

0 success; 1 the data do not determine a calibration; 2 bad input or usage; 70 an unexpected
error (a bug), one line asking for a report, its traceback only with ``--debug``; 130
interrupted; 141 standard output closed by its reader, silently (``docs/reliability.md``).
Library messages name options with :func:`magalign.errors.option`, which the command line maps
to flags through :data:`magalign.cli.common.FLAGS`: every name used has a flag (or is listed
here as Python-only), and the library never spells a flag itself.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import magalign
from magalign.cli import main
from magalign.cli.common import FLAGS
from magalign.errors import MESSAGE_CHARACTERS, command_line_vocabulary, one_line, option

SOURCE = Path(magalign.__file__).parent
CORPUS = Path(__file__).parent / "malformed"
DOCS = Path(__file__).parent.parent / "docs" / "reliability.md"
main_of = sys.modules["magalign.cli.main"]

# Keyword names that library messages may name in Python's words on the command line too,
# because no flag sets them (none today; a name added here needs a reason).
PYTHON_ONLY: dict[str, str] = {
    "angle_limit_degrees": "compare_compasses / compare_headings, no command yet",
    "scale_limit": "compare_compasses, no command yet",
    "rest_seconds": "check_dip, no command yet",
    "time_ordered": "fit_to_attitude; the command line refuses --unordered with --attitude",
}

# Calls of option() whose name is a variable: the module and the names it can take.
DYNAMIC_OPTION_NAMES = {
    "io/files.py": {"reference", "sensor", "time", "sensor_time"},
    "io/tables.py": {"skip_rows", "delimiter"},
    "resample.py": {"sensor_time"},
}

# Library string literals that still spell a flag, to be replaced by option(): module -> flag.
# Each entry must still be there (so that the list shrinks as they are fixed).
SPELLED_FLAGS_KNOWN: dict[str, set[str]] = {}

REPORT = re.compile(
    r"^magalign: internal error: \w+(: .*)?; this is a bug in magalign: please report it, with "
    r"the command and `--debug` output, to the magalign issue tracker\n$"
)


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    captured = capsys.readouterr()
    return int(code or 0), captured.out, captured.err


def _raising(error: BaseException):
    def handler(arguments):
        raise error

    return handler


@pytest.fixture
def calibration(tmp_path: Path) -> Path:
    return CORPUS / "good-cal.json"


# ---------------------------------------------------------------------------------------------
# Unexpected errors: exit 70, one line, the traceback only with --debug.


@pytest.mark.parametrize(
    "error",
    [
        TypeError("unhashable type: 'list'"),
        OverflowError("int too large to convert to float"),
        RecursionError("maximum recursion depth exceeded"),
        KeyError("matrix"),
        AssertionError(),
        MemoryError(),
    ],
    ids=lambda error: type(error).__name__,
)
def test_an_unexpected_error_is_one_line_asking_for_a_report_with_exit_70(
    error, calibration, capsys, monkeypatch
):
    monkeypatch.setattr("magalign.cli.info.run", _raising(error))
    code, _, err = _run(["info", str(calibration)], capsys)
    assert code == main_of.EXIT_SOFTWARE == 70
    assert "Traceback" not in err
    assert err.count("\n") == 1, err
    if isinstance(error, MemoryError):
        assert err.startswith("magalign: internal error: out of memory; this is a bug"), err
    else:
        assert REPORT.match(err), err
        assert type(error).__name__ in err


@pytest.mark.parametrize(
    "argv",
    [["--debug", "info", "CAL"], ["info", "CAL", "--debug"]],
    ids=["before-the-command", "after-the-command"],
)
def test_debug_prints_the_traceback_then_the_one_line(argv, calibration, capsys, monkeypatch):
    monkeypatch.setattr("magalign.cli.info.run", _raising(TypeError("unhashable type: 'list'")))
    argv = [str(calibration) if token == "CAL" else token for token in argv]
    code, _, err = _run(argv, capsys)
    assert code == 70
    assert err.startswith("Traceback (most recent call last):"), err
    assert "TypeError: unhashable type: 'list'" in err
    assert REPORT.match(err.splitlines(keepends=True)[-1]), err


def test_debug_shows_the_traceback_of_a_user_error_too(tmp_path, capsys):
    code, _, err = _run(["--debug", "info", str(tmp_path / "missing.json")], capsys)
    assert code == 2
    assert "Traceback" in err
    assert err.splitlines()[-1].startswith("magalign: error: ")


def test_without_debug_a_user_error_has_no_traceback(tmp_path, capsys):
    code, _, err = _run(["info", str(tmp_path / "missing.json")], capsys)
    assert code == 2
    assert err.count("\n") == 1
    assert "Traceback" not in err


def test_an_interruption_exits_130(calibration, capsys, monkeypatch):
    monkeypatch.setattr("magalign.cli.info.run", _raising(KeyboardInterrupt()))
    code, _, err = _run(["info", str(calibration)], capsys)
    assert (code, err) == (130, "magalign: interrupted\n")


def test_the_unexpected_error_report_names_no_address():
    """No URL that could go stale: the tracker is named, not linked."""
    assert "http" not in main_of.REPORT_HINT
    assert "magalign issue tracker" in main_of.REPORT_HINT
    assert "--debug" in main_of.REPORT_HINT


# ---------------------------------------------------------------------------------------------
# A closed standard output: exit 141, nothing on standard error.


class _ClosedPipe:
    """A standard output whose reader has gone."""

    def write(self, text: str) -> int:
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self) -> None:
        raise BrokenPipeError(32, "Broken pipe")


def test_a_broken_pipe_exits_141_quietly_in_process(calibration, capsys, monkeypatch):
    capsys.readouterr()
    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    code = main(["info", str(calibration)])
    monkeypatch.undo()
    assert code == main_of.EXIT_BROKEN_PIPE == 141
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("output", ["text", "json"])
def test_a_broken_pipe_exits_141_quietly(output, calibration):
    """``magalign info cal.json | head -c0``: the reader is gone before anything is written."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        result = subprocess.run(
            [sys.executable, "-m", "magalign", "info", str(calibration), "--output", output],
            stdout=write_end,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            timeout=120,
            check=False,
        )
    finally:
        os.close(write_end)
    assert result.returncode == 141, result.stderr
    assert result.stderr == ""


# ---------------------------------------------------------------------------------------------
# 1 for data that determine no calibration, 2 for bad input.


def test_all_nan_columns_are_a_failed_fit_with_exit_1(tmp_path, capsys):
    """Rows read but none usable (every sensor value missing or NaN): the data, not the file."""
    data = tmp_path / "nan.csv"
    rows = "\n".join(f"{i},nan,nan,nan,{i},{i + 1},{i + 2}" for i in range(20))
    data.write_text(f"t,s1_x,s1_y,s1_z,s2_x,s2_y,s2_z\n{rows}\n", encoding="utf-8")
    for extra in ([], ["--robust", "huber"]):
        argv = ["fit", str(data), "--reference", "s1", "--sensor", "s2", "--quiet"]
        code, _, err = _run([*argv, "-o", str(tmp_path / "cal.json"), *extra], capsys)
        assert code == 1, err
        assert err.startswith("magalign: fit failed: No usable rows"), err
        assert not (tmp_path / "cal.json").exists()
    code, _, err = _run(
        ["fit", str(data), "--array", "--quiet", "-o", str(tmp_path / "array.json")], capsys
    )
    assert code == 1, err


def test_too_few_rows_and_degenerate_motion_exit_1(tmp_path, capsys):
    for name, pattern in [
        ("two-rows.csv", "needs at least 3 samples"),
        ("planar-turn.csv", "does not excite"),
    ]:
        argv = ["fit", str(CORPUS / name), "--reference", "s1", "--sensor", "s2", "--quiet"]
        code, _, err = _run([*argv, "-o", str(tmp_path / "cal.json")], capsys)
        assert code == 1, err
        assert err.startswith("magalign: fit failed: "), err
        assert pattern in err, err


def test_a_file_without_rows_is_bad_input_with_exit_2(tmp_path, capsys):
    """No rows at all is not a recording: exit 2, for fit as for apply."""
    argv = ["fit", str(CORPUS / "header-only.csv"), "--reference", "s1", "--sensor", "s2"]
    code, _, err = _run([*argv, "-o", str(tmp_path / "cal.json")], capsys)
    assert code == 2, err


def test_a_usage_error_exits_2(capsys):
    code, _, err = _run(["fit"], capsys)
    assert code == 2, err
    assert err.count("\n") == 1, err
    code, _, err = _run([], capsys)
    assert code == 2


def test_the_exit_codes_are_documented_in_help_and_reliability_notes(capsys):
    code, out, _ = _run(["--help"], capsys)
    assert code == 0
    text = " ".join(out.split())
    notes = DOCS.read_text(encoding="utf-8")
    for number in main_of.EXIT_CODES:
        assert re.search(rf"\b{number}\b", text), f"--help does not name exit code {number}"
        assert re.search(rf"^\| {number} \|", notes, re.MULTILINE), f"exit {number} undocumented"


# ---------------------------------------------------------------------------------------------
# Messages: one line, and the command line's vocabulary.


def test_one_line_joins_lines_and_keeps_both_ends_of_a_long_message():
    assert one_line("a\nb\r\nc\rd") == "a b c d"
    long = "start " + "x" * 10 * MESSAGE_CHARACTERS + " the fix"
    shown = one_line(long)
    assert shown.startswith("start ")
    assert shown.endswith(" the fix")
    assert len(shown) < MESSAGE_CHARACTERS + 100
    assert "characters not shown" in shown


def test_control_characters_quoted_from_a_file_are_escaped_not_printed():
    """A column name holding \\x1e or \\x85 (line breaks to str.splitlines and some terminals)
    or an escape sequence was printed raw; it is shown escaped, on one line."""
    shown = one_line("columns: t, s1_x, \x1c\x97, \x1b[31mred, a\u2028b, tab\there, é")
    assert shown == ("columns: t, s1_x, \\x1c\\x97, \\x1b[31mred, a\\u2028b, tab\\x09here, é")
    assert len(shown.splitlines()) == 1


def test_a_column_name_with_control_characters_gives_one_line(tmp_path, capsys):
    data = tmp_path / "data.csv"
    data.write_bytes(b"t,s1_x,s1_y,\x1c\x1e\x1b[2J,s2_x,s2_y,s2_z\n" + b"1,2,3,4,5,6,7\n" * 5)
    argv = ["fit", str(data), "--reference", "s1", "--sensor", "s2", "--quiet"]
    code, _, err = _run([*argv, "-o", str(tmp_path / "cal.json")], capsys)
    assert code == 2, err
    assert len(err.splitlines()) == 1, repr(err)
    assert "\x1b" not in err
    assert "\\x1c\\x1e\\x1b[2J" in err, err


def test_a_message_of_several_lines_is_printed_as_one(calibration, capsys, monkeypatch):
    monkeypatch.setattr("magalign.cli.info.run", _raising(ValueError("first\nsecond\nthird")))
    code, _, err = _run(["info", str(calibration)], capsys)
    assert (code, err) == (2, "magalign: error: first second third\n")


def _library_modules() -> list[Path]:
    return [path for path in SOURCE.rglob("*.py") if "cli" not in path.relative_to(SOURCE).parts]


def _option_calls() -> list[tuple[str, int, ast.expr]]:
    calls = []
    for path in _library_modules():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        module = path.relative_to(SOURCE).as_posix()
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id == "option"
                and node.args
            ):
                calls.append((module, node.lineno, node.args[0]))
    return calls


def test_every_option_the_library_names_has_a_flag():
    """A name without a flag would reach the command line in Python's words (``skip_rows``)."""
    calls = _option_calls()
    assert len(calls) >= 15, "the scan finds the library's option() calls"
    missing, dynamic = [], set()
    for module, line, argument in calls:
        if isinstance(argument, ast.Constant) and isinstance(argument.value, str):
            names = {argument.value}
        else:
            assert module in DYNAMIC_OPTION_NAMES, (
                f"{module}:{line} calls option() with a computed name: list the names it can "
                "take in DYNAMIC_OPTION_NAMES"
            )
            names = DYNAMIC_OPTION_NAMES[module]
            dynamic.add(module)
        missing += [f"{module}:{line}: {name}" for name in names if name not in FLAGS | PYTHON_ONLY]
    assert not missing, f"option names without a flag in cli.common.FLAGS: {missing}"
    assert dynamic == set(DYNAMIC_OPTION_NAMES), "DYNAMIC_OPTION_NAMES lists a call now gone"


def test_every_flag_names_a_real_option_of_the_command_line():
    """FLAGS maps to flags that exist: each one appears in some command's --help."""
    helps = ""
    parser = main_of.build_parser()
    for action in parser._subparsers._group_actions[0].choices.values():  # type: ignore[union-attr]
        helps += action.format_help()
    for name, flag in FLAGS.items():
        assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", helps), (name, flag)


def test_option_names_flags_on_the_command_line_and_keywords_in_python():
    for name in FLAGS:
        assert option(name) == f"`{name}`"
        with command_line_vocabulary(FLAGS):
            assert option(name) == f"`{FLAGS[name]}`"
            assert option(name, "2") == f"{FLAGS[name]} 2"


def _string_literals(tree: ast.AST) -> list[tuple[int, str]]:
    docstrings = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docstrings.add(id(body[0].value))
    return [
        (node.lineno, node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant)
        and isinstance(node.value, str)
        and id(node) not in docstrings
    ]


def test_the_library_never_spells_a_flag():
    """Messages name options with option(); a literal ``--skip-rows`` would speak CLI to Python
    callers (and ``skip_rows, --skip-rows`` both languages at once)."""
    flags = set(FLAGS.values())
    found: dict[str, set[str]] = {}
    for path in _library_modules():
        module = path.relative_to(SOURCE).as_posix()
        for _, text in _string_literals(ast.parse(path.read_text(encoding="utf-8"))):
            for flag in re.findall(r"(?<![\w-])--[a-z][a-z-]*", text):
                if flag in flags:
                    found.setdefault(module, set()).add(flag)
    unexpected = {
        module: spelled - SPELLED_FLAGS_KNOWN.get(module, set())
        for module, spelled in found.items()
        if spelled - SPELLED_FLAGS_KNOWN.get(module, set())
    }
    assert not unexpected, f"library strings that spell a flag (use option()): {unexpected}"
    stale = {
        module: spelled - found.get(module, set())
        for module, spelled in SPELLED_FLAGS_KNOWN.items()
        if spelled - found.get(module, set())
    }
    assert not stale, f"fixed: remove from SPELLED_FLAGS_KNOWN: {stale}"


def test_info_on_json_nested_100000_deep_is_one_line_not_a_crash(tmp_path, capsys):
    """``info`` looks for a simulation's truth before loading: a RecursionError there was a
    traceback (exit 1, then 70); the nesting is now judged by the calibration loader."""
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000, encoding="utf-8")
    code, out, err = _run(["info", str(deep)], capsys)
    assert code == 2, err
    assert err.startswith("magalign: error: "), err
    assert err.count("\n") == 1, err
    assert out == ""


def test_an_integer_of_5000_digits_is_not_answered_with_python_advice(tmp_path, capsys):
    """Python's own message ("use sys.set_int_max_str_digits() to increase the limit") reached
    the command line; the field is named instead."""
    document = json.loads((CORPUS / "good-cal.json").read_text(encoding="utf-8"))
    huge = "1" + "0" * 5000
    matrix = json.dumps(document["matrix"])
    text = json.dumps(document).replace(matrix, matrix.replace("[[", f"[[{huge}, ", 1), 1)
    cal = tmp_path / "cal.json"
    cal.write_text(text, encoding="utf-8")
    code, _, err = _run(["info", str(cal)], capsys)
    assert code == 2, err
    assert "sys." not in err
    assert "set_int_max_str_digits" not in err
    assert "'matrix'" in err, err


def test_a_recording_without_sensors_is_told_the_flag_not_the_keyword(capsys, tmp_path):
    """The Python-only hint (``sensors={'s1': ...}``, "in Python: ...") is not printed."""
    argv = ["fit", str(CORPUS / "no-triplet.csv"), "--reference", "s1", "--sensor", "s2"]
    code, _, err = _run([*argv, "-o", str(tmp_path / "cal.json")], capsys)
    assert code == 2, err
    assert "--columns s1=bx,by,bz" in err, err
    for python in ("sensors=", "columns=", "in Python", "{'s1'"):
        assert python not in err, err


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("[" * 100_000, "more than 32 deep"),
        ("[[1, 0, 0], [0, 1, 0], [0, 0, " + "9" * 400 + "]]", "integer of 400 digits"),
        ('[[1, 0, 0], [0, 1, 0], [0, 0, "1"]]', "matrix"),
        ("1,0,0\n0,1,0\n0,0,inf\n", "not finite"),
    ],
    ids=["nested", "huge-integer", "text", "infinite-csv"],
)
def test_a_malformed_misalignment_matrix_for_simulate_is_bad_input(tmp_path, capsys, text, said):
    matrix = tmp_path / "matrix.json"
    matrix.write_text(text)
    code = main(["simulate", "-o", str(tmp_path / "out.csv"), "--misalignment-matrix", str(matrix)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert said in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out.csv").exists()
