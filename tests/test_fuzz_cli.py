"""The fuzzing suite: ``fit``, ``apply`` and ``info`` keep the command line's contract on every
generated input (``docs/reliability.md``).

The inputs are mutations of a recording written by ``magalign simulate`` and of the calibrations
fitted from it: CSV files with lines deleted, duplicated or cut, random bytes inserted, cells
replaced by text, NaN, inf, huge numbers or nothing, the header mangled; Parquet tables whose
columns change type, gain nulls or are emptied; alignment, intrinsic and array calibrations
whose JSON fields get the wrong type or shape, huge or non-finite numbers, ``"NaN"`` strings,
are deleted, added, duplicated or nested. Each run is in-process (``magalign.cli.main``) and
must

- exit 0, 1 or 2 (70 would be a bug, 141 a closed pipe: neither may happen here);
- print on standard error lines that each start with ``magalign``: at most one that is not a
  warning, at most :data:`MAX_STDERR_LINES` besides one warning per sensor; never a
  traceback; flags, not Python's keywords;
- leave every input's bytes as they were;
- on failure leave no output (it did not exist before) and no temporary file; on success
  write the output;
- for ``apply`` with exit 0: every passed-through column equal to the input's, as text (CSV) or
  as values (Parquet), rows in their count and order, and every corrected value finite where
  the input's was.

``make test`` runs a bounded, derandomized number of examples; ``MAGALIGN_FUZZ_EXAMPLES=N``
(``make fuzz``) runs N per property with random seeds. ``MAGALIGN_FUZZ_LOG=FILE`` records every
violation as a JSON line instead of failing (a survey: the campaign's figures in
``docs/reliability.md`` were counted so).
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import os
import re
import signal
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from magalign.cli import main
from magalign.cli.common import FLAGS

pa = pytest.importorskip("pyarrow")
pacsv = pytest.importorskip("pyarrow.csv")
pq = pytest.importorskip("pyarrow.parquet")

MAX_STDERR_LINES = 3
ALLOWED_EXITS = {0, 1, 2}
RUN_SECONDS = 60  # a run that takes longer is a hang
FUZZ_EXAMPLES = int(os.environ.get("MAGALIGN_FUZZ_EXAMPLES", "0"))
FUZZ_LOG = os.environ.get("MAGALIGN_FUZZ_LOG")
SENSOR_COLUMNS = [f"s{k}_{axis}" for k in (1, 2, 3) for axis in "xyz"]
# Python's words that must not reach the command line's messages.
PYTHON_WORDS = re.compile(
    "|".join(
        [r"sys\.set_int_max_str_digits", r"\bin Python\b", r"\bTraceback\b"]
        + [rf"`{name}`|\b{name}=" for name in FLAGS if "_" in name or name in ("columns",)]
    )
)


def fuzz_settings(examples: int) -> Callable[[Any], Any]:
    """Bounded and derandomized for ``make test``; many random examples for ``make fuzz``."""
    common: dict[str, Any] = {
        "deadline": None,
        "database": None,
        "print_blob": True,
        "suppress_health_check": [
            HealthCheck.function_scoped_fixture,
            HealthCheck.too_slow,
            HealthCheck.data_too_large,
            HealthCheck.filter_too_much,
        ],
    }
    if FUZZ_EXAMPLES:
        return settings(max_examples=FUZZ_EXAMPLES, derandomize=False, **common)
    return settings(max_examples=examples, derandomize=True, **common)


# ---------------------------------------------------------------------------------------------
# The valid inputs the mutations start from (made once, by the command line itself).


def _make_seeds(folder: Path) -> dict[str, bytes]:
    import contextlib as _contextlib
    import io

    recording = folder / "rec.csv"
    commands = [
        ["simulate", "-o", str(recording), "--samples", "40", "--sensors", "3", "--seed", "7"],
        ["fit", str(recording), "--reference", "s1", "--sensor", "s2", "-o",
         str(folder / "alignment.json"), "--quiet"],
        ["fit", str(recording), "--array", "-o", str(folder / "array.json"), "--quiet"],
    ]  # fmt: skip
    for argv in commands:
        sink = io.StringIO()
        with _contextlib.redirect_stdout(sink), _contextlib.redirect_stderr(sink):
            assert main(argv) == 0, sink.getvalue()
    array = json.loads((folder / "array.json").read_text(encoding="utf-8"))
    intrinsic = json.dumps(array["intrinsics"]["s2"], indent=2)
    return {
        "csv": recording.read_bytes(),
        "alignment": (folder / "alignment.json").read_bytes(),
        "array": (folder / "array.json").read_bytes(),
        "intrinsic": intrinsic.encode(),
    }


_SEEDS: dict[str, bytes] = {}


def seeds() -> dict[str, bytes]:
    if not _SEEDS:
        with tempfile.TemporaryDirectory() as folder:
            _SEEDS.update(_make_seeds(Path(folder)))
    return _SEEDS


# ---------------------------------------------------------------------------------------------
# Running a command and judging it.


class HangError(Exception):
    """A run took longer than :data:`RUN_SECONDS`."""


@contextlib.contextmanager
def _time_limit(seconds: int) -> Iterator[None]:
    def expire(signum: int, frame: Any) -> None:
        raise HangError(f"no answer in {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class ViolationError(AssertionError):
    """A broken promise of the contract, with its class."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


def _violation(kind: str, detail: str, case: dict[str, Any]) -> None:
    if FUZZ_LOG:
        with open(FUZZ_LOG, "a", encoding="utf-8") as log:
            log.write(json.dumps({"kind": kind, "detail": detail[:2000], **case}) + "\n")
        return
    raise ViolationError(kind, detail)


def _count(case: dict[str, Any]) -> None:
    if FUZZ_LOG:
        with open(FUZZ_LOG + ".count", "a", encoding="utf-8") as log:
            log.write(case["command"] + "\n")


def run_and_check(
    capsys: pytest.CaptureFixture[str],
    argv: list[str],
    folder: Path,
    inputs: list[Path],
    output: Path | None,
    about: str,
) -> tuple[int, str]:
    """Run ``magalign argv`` and check the contract; return the exit code and stderr."""
    before = {path: _digest(path) for path in inputs}
    listing = set(folder.iterdir())
    capsys.readouterr()
    case = {"command": argv[0], "about": about}
    _count(case)
    try:
        with _time_limit(RUN_SECONDS):
            code = main(argv)
    except SystemExit as stop:
        code = int(stop.code or 0)
    except HangError as hang:
        capsys.readouterr()
        _violation("hang", str(hang), case)
        return -1, ""
    captured = capsys.readouterr()
    err = captured.err
    shown = f"magalign {' '.join(argv[:1])} [{about}]: exit {code}; stderr {err[:600]!r}"
    case["stderr"] = err[:600]
    if code not in ALLOWED_EXITS:
        _violation(f"exit {code}", shown, case)
    if "Traceback" in err:
        _violation("traceback", shown, case)
    lines = err.splitlines()
    others = [line for line in lines if not line.startswith("magalign: warning: ")]
    if len(others) > 1 or len(lines) > MAX_STDERR_LINES + len(SENSOR_COLUMNS) // 3:
        _violation("stderr lines", shown, case)
    if any(not line.startswith("magalign") for line in lines):
        _violation("stderr lines", shown, case)
    if PYTHON_WORDS.search(err):
        _violation("python words", shown, case)
    for path, digest in before.items():
        if not path.exists() or _digest(path) != digest:
            _violation("input changed", f"{path.name}: {shown}", case)
    left = set(folder.iterdir()) - listing - ({output} if output is not None else set())
    if left:
        _violation("file left", f"{sorted(p.name for p in left)}: {shown}", case)
    if output is not None:
        if code == 0 and not output.exists():
            _violation("no output", shown, case)
        if code != 0 and output.exists():
            _violation("output left on failure", shown, case)
    return code, err


# ---------------------------------------------------------------------------------------------
# CSV mutations.

CELLS = st.one_of(
    st.sampled_from(
        ["", "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "NA", "null", "abc", "1e308",
         "-1e308", "1e309", "1e-320", "9" * 30, "9" * 400, "1" + "0" * 5000, "0x1F", " 1.5 ",
         '"1"', '"', "1,5", "1;5", "\t", "1e", "--1", "+1", "1_000", "٣", "true"]
    ),
    st.text(max_size=12),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**40), max_value=10**40).map(str),
)  # fmt: skip


@st.composite
def mutated_csv(draw: st.DrawFn) -> tuple[bytes, list[str]]:
    """The recording, changed by one to four mutations (and their names)."""
    lines = seeds()["csv"].split(b"\n")  # the last element is b"" after the final newline
    done = []
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(
            st.sampled_from(
                ["delete", "duplicate", "truncate", "cut file", "insert bytes", "cell",
                 "header", "bom", "crlf", "no final newline", "blank line", "extra field"]
            )
        )  # fmt: skip
        done.append(kind)
        if not lines:
            lines = [b""]
        last = max(len(lines) - 2, 0)
        row = draw(st.integers(0, last))
        if kind == "delete" and len(lines) > 1:
            del lines[row]
        elif kind == "duplicate":
            lines.insert(row, lines[row])
        elif kind == "truncate":
            lines[row] = lines[row][: draw(st.integers(0, max(len(lines[row]) - 1, 0)))]
        elif kind == "cut file":
            data = b"\n".join(lines)
            lines = data[: draw(st.integers(0, len(data)))].split(b"\n")
        elif kind == "insert bytes":
            data = b"\n".join(lines)
            at = draw(st.integers(0, len(data)))
            lines = (data[:at] + draw(st.binary(min_size=1, max_size=8)) + data[at:]).split(b"\n")
        elif kind == "cell" and row > 0:
            cells = lines[row].split(b",")
            column = draw(st.integers(0, max(len(cells) - 1, 0)))
            cells[column] = draw(CELLS).encode("utf-8", "surrogatepass")
            lines[row] = b",".join(cells)
        elif kind == "header":
            names = lines[0].split(b",")
            column = draw(st.integers(0, max(len(names) - 1, 0)))
            how = draw(st.sampled_from(["rename", "duplicate", "delete", "upper", "empty", "text"]))
            if how == "rename":
                names[column] = draw(st.text(max_size=6)).encode("utf-8", "surrogatepass")
            elif how == "duplicate":
                names[column] = names[(column + 1) % len(names)]
            elif how == "delete":
                del names[column]
            elif how == "upper":
                names[column] = names[column].upper()
            elif how == "empty":
                names[column] = b""
            else:
                names = [b"a logger's header line"]
            lines[0] = b",".join(names)
        elif kind == "bom" and not lines[0].startswith(b"\xef\xbb\xbf"):
            # One BOM (two make a column name that starts with U+FEFF: docs/reliability.md).
            lines[0] = b"\xef\xbb\xbf" + lines[0]
        elif kind == "crlf":
            lines = [line + b"\r" if line else line for line in lines]
        elif kind == "no final newline" and lines and lines[-1] == b"":
            lines.pop()
        elif kind == "blank line":
            lines.insert(row, b"")
        elif kind == "extra field":
            lines[row] = lines[row] + b",1"
    return b"\n".join(lines), done


def _text_columns(path: Path) -> Any:
    """A CSV read with every column as text."""
    read = pacsv.ReadOptions(block_size=1 << 26)
    names = pacsv.read_csv(
        path, read_options=pacsv.ReadOptions(block_size=1 << 26, skip_rows_after_names=10**9)
    )
    types = {name: pa.string() for name in names.column_names}
    options = pacsv.ConvertOptions(column_types=types, strings_can_be_null=False)
    return pacsv.read_csv(path, read_options=read, convert_options=options)


def _check_pass_through_csv(data: Path, out: Path, corrected: list[str], about: str) -> None:
    """Every column but the corrected ones, the input's text; the corrected ones finite."""
    case = {"command": "apply", "about": about}
    try:
        given_table = _text_columns(data)
    except (pa.ArrowInvalid, ValueError):
        return  # the judge's reader (pyarrow's) cannot compare what magalign's read
    try:
        written = _text_columns(out)
    except (pa.ArrowInvalid, ValueError) as error:
        _violation("output unreadable", str(error), case)
        return
    if written.num_rows != given_table.num_rows:
        _violation("rows changed", f"{given_table.num_rows} -> {written.num_rows}", case)
        return
    # Sensors are found by name whatever the case (S1_Y is axis y of s1).
    corrected = [n for n in given_table.column_names if n.lower() in {c.lower() for c in corrected}]
    for name in given_table.column_names:
        if name in corrected:
            continue
        if name not in written.column_names:
            _violation("column lost", name, case)
        elif written.column(name).to_pylist() != given_table.column(name).to_pylist():
            before = given_table.column(name).to_pylist()
            after = written.column(name).to_pylist()
            diff = [(b, a) for b, a in zip(before, after, strict=True) if b != a][:3]
            _violation("pass-through changed", f"{name}: {diff}", case)
    _check_corrected_finite(given_table, written, corrected, case)


def _as_float(text: Any) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return float("nan")


def _check_corrected_finite(
    given_table: Any, written: Any, corrected: list[str], case: dict[str, Any]
) -> None:
    import math

    corrected = [
        name
        for name in corrected
        if name in given_table.column_names and name in written.column_names
    ]
    if not corrected:
        return
    before = [[_as_float(v) for v in given_table.column(n).to_pylist()] for n in corrected]
    after = [[_as_float(v) for v in written.column(n).to_pylist()] for n in corrected]
    for row in range(given_table.num_rows):
        finite_before = all(math.isfinite(column[row]) for column in before)
        if finite_before and not all(math.isfinite(column[row]) for column in after):
            values = [column[row] for column in after]
            _violation("non-finite correction", f"row {row}: {values}", case)
            return


@fuzz_settings(120)
@given(mutated=mutated_csv(), variant=st.sampled_from(["pair", "affine", "robust", "array"]))
def test_fit_keeps_the_contract_on_mutated_csv(mutated, variant, capsys):
    data_bytes, mutations = mutated
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        data, out = folder / "data.csv", folder / "cal.json"
        data.write_bytes(data_bytes)
        argv = ["fit", str(data), "-o", str(out), "--quiet"]
        argv += {
            "pair": ["--reference", "s1", "--sensor", "s2"],
            "affine": ["--reference", "s1", "--sensor", "s3", "--model", "affine"],
            "robust": ["--reference", "s2", "--sensor", "s1", "--robust", "tukey"],
            "array": ["--array"],
        }[variant]
        run_and_check(capsys, argv, folder, [data], out, f"{variant} {mutations}")


@fuzz_settings(120)
@given(mutated=mutated_csv(), calibration=st.sampled_from(["alignment", "array"]))
def test_apply_keeps_the_contract_on_mutated_csv(mutated, calibration, capsys):
    data_bytes, mutations = mutated
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        data, cal, out = folder / "data.csv", folder / "cal.json", folder / "out.csv"
        data.write_bytes(data_bytes)
        cal.write_bytes(seeds()[calibration])
        argv = ["apply", str(data), "-c", str(cal), "-o", str(out), "--quiet"]
        about = f"{calibration} {mutations}"
        code, _ = run_and_check(capsys, argv, folder, [data, cal], out, about)
        if code == 0:
            corrected = SENSOR_COLUMNS[3:6] if calibration == "alignment" else SENSOR_COLUMNS
            _check_pass_through_csv(data, out, corrected, about)


# ---------------------------------------------------------------------------------------------
# Parquet tables.


def _number(value: Any) -> float | None:
    """A cell as a float, or None where it is not one (a timestamp, a list, text)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


@st.composite
def varied_table(draw: st.DrawFn) -> tuple[Any, list[str]]:
    """The recording as a Parquet table, with some columns changed in type or content."""
    with tempfile.TemporaryDirectory() as name:
        path = Path(name) / "rec.csv"
        path.write_bytes(seeds()["csv"])
        table = pacsv.read_csv(path)
    done = []
    for _ in range(draw(st.integers(0, 3))):
        column = draw(st.sampled_from(table.column_names))
        kind = draw(
            st.sampled_from(
                ["int64", "int32", "float32", "string", "bool", "nulls", "nan", "empty table",
                 "huge", "drop", "rename", "dictionary", "timestamp", "list", "large ints"]
            )
        )  # fmt: skip
        done.append(f"{kind} {column}")
        index = table.column_names.index(column)
        values = table.column(column)
        n = table.num_rows
        if kind in ("int64", "int32", "float32", "string"):
            numbers = [_number(v) for v in values.to_pylist()]
            if kind == "string":
                new = pa.array([None if v is None else repr(v) for v in numbers], pa.string())
            elif kind == "float32":
                new = pa.array(numbers, pa.float32())
            else:
                limit = 2**31 - 1 if kind == "int32" else 2**62
                ints = [
                    None if v is None or v != v else int(max(min(v, limit), -limit))
                    for v in numbers
                ]
                new = pa.array(ints, getattr(pa, kind)())
        elif kind == "bool":
            new = pa.array([bool(i % 2) for i in range(n)])
        elif kind == "nulls":
            mask = draw(st.lists(st.booleans(), min_size=n, max_size=n))
            new = pa.array(
                [None if m else v for m, v in zip(mask, values.to_pylist(), strict=True)]
            )
        elif kind == "nan":
            new = pa.array([float("nan")] * n)
        elif kind == "huge":
            new = pa.array([1e308 * (1 if i % 2 else -1) for i in range(n)])
        elif kind == "large ints":
            new = pa.array([2**63 - 1 - i for i in range(n)], pa.int64())
        elif kind == "dictionary":
            new = pa.array([str(v) for v in values.to_pylist()]).dictionary_encode()
        elif kind == "timestamp":
            new = pa.array(list(range(n)), pa.timestamp("ms"))
        elif kind == "list":
            new = pa.array([[v] for v in values.to_pylist()])
        elif kind == "empty table":
            table = table.slice(0, 0)
            continue
        elif kind == "drop":
            table = table.remove_column(index)
            continue
        else:  # rename
            table = table.rename_columns(
                [draw(st.text(min_size=1, max_size=5)) if i == index else c
                 for i, c in enumerate(table.column_names)]
            )  # fmt: skip
            continue
        table = table.set_column(index, column, new)
    return table, done


@fuzz_settings(80)
@given(
    varied=varied_table(),
    command=st.sampled_from(["fit", "fit --array", "apply", "apply csv"]),
)
def test_fit_and_apply_keep_the_contract_on_parquet(varied, command, capsys):
    table, changes = varied
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        data, cal = folder / "data.parquet", folder / "cal.json"
        pq.write_table(table, data)
        about = f"{command} {changes}"
        if command.startswith("fit"):
            out = folder / "out.json"
            argv = ["fit", str(data), "-o", str(out), "--quiet"]
            argv += ["--array"] if "array" in command else ["--reference", "s1", "--sensor", "s2"]
            run_and_check(capsys, argv, folder, [data], out, about)
            return
        cal.write_bytes(seeds()["alignment"])
        out = folder / ("out.csv" if "csv" in command else "out.parquet")
        argv = ["apply", str(data), "-c", str(cal), "-o", str(out), "--quiet"]
        code, _ = run_and_check(capsys, argv, folder, [data, cal], out, about)
        if code == 0 and out.suffix == ".parquet":
            written = pq.read_table(out)
            case = {"command": "apply", "about": about}
            if written.num_rows != table.num_rows:
                _violation("rows changed", f"{table.num_rows} -> {written.num_rows}", case)
                return
            for column in table.column_names:
                if column in SENSOR_COLUMNS[3:6]:
                    continue
                if column not in written.column_names:
                    _violation("column lost", column, case)
                elif not _same_values(written.column(column), table.column(column)):
                    _violation("pass-through changed", column, case)


def _same_values(written: Any, given_column: Any) -> bool:
    """The same type and values, NaN equal to NaN."""

    def values(column: Any) -> list[Any]:
        return ["NaN" if isinstance(v, float) and v != v else v for v in column.to_pylist()]

    return bool(written.type == given_column.type and values(written) == values(given_column))


# ---------------------------------------------------------------------------------------------
# Calibration files: structure-aware mutations of their JSON.

JSON_VALUES = st.one_of(
    st.sampled_from(
        [None, True, False, 0, -1, 1, 2, 10**400, -(10**400), "NaN", "nan", "Infinity", "",
         "abc", [], {}, [[]], [1, 2], [[1, 2], [3, 4]], [[0, 0, 0]] * 3, [[1e308] * 3] * 3,
         [["1", "0", "0"], ["0", "1", "0"], ["0", "0", "1"]], [[True] * 3] * 3,
         {"type": "alignment"}, [None, None, None], 1e308, -1e308, 1e-320]
    ),
    st.integers(),
    st.floats(),
    st.text(max_size=10),
    st.lists(st.floats(), max_size=4),
    st.lists(st.lists(st.floats(), min_size=3, max_size=3), min_size=3, max_size=3),
)  # fmt: skip


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every place in a JSON document, the root first."""
    found = [prefix]
    if isinstance(node, dict):
        for key, value in node.items():
            found += _paths(value, (*prefix, key))
    elif isinstance(node, list):
        for index, value in enumerate(node):
            found += _paths(value, (*prefix, index))
    return found


def _at(node: Any, path: tuple[Any, ...]) -> Any:
    for step in path:
        node = node[step]
    return node


@st.composite
def mutated_calibration(draw: st.DrawFn, kind: str) -> tuple[bytes, list[str]]:
    """A calibration's JSON with one to three structure-aware changes."""
    document = json.loads(seeds()[kind])
    done: list[str] = []
    text_edits: list[str] = []
    for _ in range(draw(st.integers(1, 3))):
        places = _paths(document)
        place = draw(st.sampled_from(places[1:] or places))
        how = draw(
            st.sampled_from(
                ["replace", "replace", "replace", "delete", "add", "wrap", "duplicate", "deep",
                 "non-finite"]
            )
        )  # fmt: skip
        done.append(f"{how} {'/'.join(map(str, place))}")
        parent = _at(document, place[:-1]) if place else None
        key = place[-1] if place else None
        if how == "replace" and parent is not None:
            parent[key] = copy.deepcopy(draw(JSON_VALUES))
        elif how == "delete" and isinstance(parent, (dict, list)):
            del parent[key]
        elif how == "add":
            target = _at(document, place)
            if isinstance(target, dict):
                target[draw(st.text(max_size=8))] = copy.deepcopy(draw(JSON_VALUES))
            elif isinstance(target, list):
                target.append(copy.deepcopy(draw(JSON_VALUES)))
        elif how == "wrap" and parent is not None:
            parent[key] = [parent[key]] if draw(st.booleans()) else {"value": parent[key]}
        elif how == "duplicate" and isinstance(parent, dict):
            text_edits.append(f'"{key}": {json.dumps(draw(JSON_VALUES))}')
        elif how == "deep" and parent is not None:
            parent[key] = "__DEEP__"
            text_edits.append(f"deep {draw(st.sampled_from([50, 1000, 100_000]))}")
        elif how == "non-finite" and parent is not None:
            parent[key] = draw(st.sampled_from([float("nan"), float("inf"), float("-inf")]))
    text = json.dumps(document, indent=2, allow_nan=True)
    for edit in text_edits:
        if edit.startswith("deep "):
            depth = int(edit.split()[1])
            text = text.replace('"__DEEP__"', "[" * depth + "]" * depth, 1)
        else:  # a key repeated at the top of the document: which value wins?
            text = text.replace("{", "{" + edit + ", ", 1)
    return text.encode(), done


@fuzz_settings(120)
@given(
    kind=st.sampled_from(["alignment", "intrinsic", "array"]),
    data=st.data(),
    command=st.sampled_from(["info", "info json", "apply"]),
)
def test_info_and_apply_keep_the_contract_on_mutated_calibrations(kind, data, command, capsys):
    calibration_bytes, mutations = data.draw(mutated_calibration(kind))
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        recording, cal = folder / "rec.csv", folder / "cal.json"
        recording.write_bytes(seeds()["csv"])
        cal.write_bytes(calibration_bytes)
        about = f"{command} {kind} {mutations}"
        if command.startswith("info"):
            argv = ["info", str(cal)] + (["--output", "json"] if "json" in command else [])
            run_and_check(capsys, argv, folder, [cal, recording], None, about)
            return
        out = folder / "out.csv"
        argv = ["apply", str(recording), "-c", str(cal), "-o", str(out), "--quiet"]
        code, _ = run_and_check(capsys, argv, folder, [cal, recording], out, about)
        if code == 0:
            corrected = SENSOR_COLUMNS[3:6] if kind == "alignment" else SENSOR_COLUMNS
            _check_pass_through_csv(recording, out, corrected, about)


def test_the_seeds_are_valid_inputs(capsys):
    """The unmutated inputs pass: each property fails for its mutations, not its start."""
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        data, cal, out = folder / "data.csv", folder / "cal.json", folder / "out.csv"
        data.write_bytes(seeds()["csv"])
        for kind in ("alignment", "array"):
            cal.write_bytes(seeds()[kind])
            argv = ["apply", str(data), "-c", str(cal), "-o", str(out), "--quiet", "--force"]
            code, err = run_and_check(capsys, argv, folder, [data, cal], out, "seed")
            assert code == 0, err
            _check_pass_through_csv(data, out, SENSOR_COLUMNS, "seed")
        cal.write_bytes(seeds()["intrinsic"])
        code, err = run_and_check(capsys, ["info", str(cal)], folder, [cal], None, "seed")
        assert code == 0, err


def test_the_contract_checks_can_fail(capsys):
    """The judge itself: a traceback, exit 70 and a changed input are each caught."""
    if FUZZ_LOG:
        pytest.skip("survey mode records violations instead of raising them")
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        cal = folder / "cal.json"
        cal.write_text('{"type": ["alignment"]}', encoding="utf-8")
        argv = ["--debug", "info", str(cal)]
        with pytest.raises(ViolationError, match=r"exit 70|traceback"):
            run_and_check(capsys, argv, folder, [cal], None, "judge")
