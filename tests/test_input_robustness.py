"""Inputs (issue 10): every valid input is read, every bad one refused in one line at once, and
the columns that are passed through come out byte for byte.

Each test is named after an item of the issue. Large inputs are generated in ``tmp_path``;
commands run in-process through ``magalign.cli.main`` except where a regression would hang (a
named pipe): those run as a process with a timeout.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import magalign as ma
from magalign.cli import main

pa = pytest.importorskip("pyarrow")
pacsv = pytest.importorskip("pyarrow.csv")
pq = pytest.importorskip("pyarrow.parquet")

from magalign.io._csvtext import csv_lines  # noqa: E402 - after the importorskip
from magalign.io.files import apply_file, fit_file  # noqa: E402
from magalign.io.sources import LARGEST_VALUE, FileSource  # noqa: E402
from magalign.io.tables import InputWarning, open_table  # noqa: E402

HEADER = "t,s1_x,s1_y,s1_z,s2_x,s2_y,s2_z"
# A process that reads a pipe which nobody writes would wait for ever: this long, then fail.
HANG_TIMEOUT_S = 60
ROWS = 300


def sensor_rows(n: int = ROWS, seed: int = 0) -> list[str]:
    """Data rows ``t,s1_x..s2_z`` of a turning pair, s2 rotated from s1, three decimals."""
    sim = ma.simulate(n, misalignment=[0.02, -0.01, 0.03], noise=1.0, rng=seed)
    return [
        f"{i},{','.join(f'{v:.3f}' for v in (*sim.reference[i], *sim.sensor[i]))}" for i in range(n)
    ]


def write_lines(path: Path, lines: list[str], *, newline_at_end: bool = True) -> Path:
    path.write_text("\n".join(lines) + ("\n" if newline_at_end else ""), encoding="utf-8")
    return path


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def fit_and_apply(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], *extra: str, out: str = "o.csv"
) -> tuple[Path, str]:
    """Fit s2 to s1 on ``data``, apply it to ``data``; both must succeed. The output, stderr."""
    cal, result = tmp_path / "cal.json", tmp_path / out
    fit = ["fit", str(data), "--reference", "s1", "--sensor", "s2", "-o", str(cal), "--quiet"]
    code, _, err_fit = run([*fit, *extra], capsys)
    assert code == 0, err_fit
    code, _, err_apply = run(
        ["apply", str(data), "-c", str(cal), "-o", str(result), "--quiet", *extra], capsys
    )
    assert code == 0, err_apply
    return result, err_fit + err_apply


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def good_calibration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    data = write_lines(tmp_path / "good.csv", [HEADER, *sensor_rows()])
    cal = tmp_path / "good-cal.json"
    code, _, err = run(
        ["fit", str(data), "--reference", "s1", "--sensor", "s2", "-o", str(cal)], capsys
    )
    assert code == 0, err
    return cal


# --- a hang: pipes and standard input ---------------------------------------------------------


def _run_process(argv: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "magalign", *argv],
        capture_output=True,
        text=True,
        timeout=HANG_TIMEOUT_S,
        stdin=subprocess.DEVNULL,
        check=False,
    )


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no named pipes here")
def test_apply_from_a_named_pipe_is_refused_at_once(tmp_path, capsys):
    cal = good_calibration(tmp_path, capsys)
    pipe = tmp_path / "stream.csv"
    os.mkfifo(pipe)  # nobody writes it: opening it for reading would wait for ever
    result = _run_process(["apply", str(pipe), "-c", str(cal), "-o", str(tmp_path / "out.csv")])
    assert result.returncode == 2, result.stderr
    line = one_error_line(result.stderr)
    assert "stream.csv' is a named pipe, not a regular file" in line
    assert "Save the stream to a .csv or .parquet file" in line
    assert not (tmp_path / "out.csv").exists()


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no named pipes here")
def test_fit_from_a_named_pipe_is_refused_at_once(tmp_path):
    pipe = tmp_path / "stream.csv"
    os.mkfifo(pipe)
    argv = ["fit", str(pipe), "--reference", "s1", "--sensor", "s2", "-o", str(tmp_path / "c.json")]
    result = _run_process(argv)
    assert result.returncode == 2, result.stderr
    assert "is a named pipe, not a regular file" in one_error_line(result.stderr)
    assert "lseek" not in result.stderr


def test_standard_input_is_refused_at_once(tmp_path, capsys):
    argv = ["fit", "-", "--reference", "s1", "--sensor", "s2", "-o", str(tmp_path / "c.json")]
    code, out, err = run(argv, capsys)
    assert (code, out) == (2, "")
    assert "Standard input ('-') is not read" in one_error_line(err)


def test_a_device_is_refused_at_once(tmp_path):
    link = tmp_path / "zeros.csv"
    link.symlink_to("/dev/zero")  # endless: reading it would never finish
    with pytest.raises(ValueError, match=r"zeros\.csv' is a character device, not a regular"):
        open_table(link)


# --- data changed silently --------------------------------------------------------------------


def test_integers_beyond_int64_pass_through_byte_for_byte(tmp_path, capsys):
    ids = [str(10**25 + 7 * i) for i in range(ROWS)]  # beyond int64: read as floats before
    lines = [f"id,{HEADER}"] + [f"{i},{row}" for i, row in zip(ids, sensor_rows(), strict=True)]
    data = write_lines(tmp_path / "ids.csv", lines)
    out, _ = fit_and_apply(data, tmp_path, capsys)
    written = out.read_text(encoding="utf-8").splitlines()
    assert [line.split(",")[0] for line in written] == ["id", *ids]
    # The reference sensor and the time are passed through too: their text is unchanged.
    assert [line.split(",")[:5] for line in written] == [line.split(",")[:5] for line in lines]
    # Into Parquet: the same text, as a string column.
    cal = tmp_path / "cal.json"
    parquet_out = tmp_path / "o.parquet"
    assert main(["apply", str(data), "-c", str(cal), "-o", str(parquet_out), "--quiet"]) == 0
    table = pq.read_table(parquet_out)
    assert table.schema.field("id").type == pa.string()
    assert table.column("id").to_pylist() == ids


def test_integers_beyond_int64_in_parquet_pass_through_unchanged(tmp_path, capsys):
    csv_data = write_lines(tmp_path / "rec.csv", [HEADER, *sensor_rows()])
    table = pacsv.read_csv(csv_data)
    big = pa.array([2**64 - 1 - i for i in range(ROWS)], pa.uint64())
    huge = pa.array([10**30 + i for i in range(ROWS)], pa.decimal128(38, 0))
    table = table.append_column("big", big).append_column("huge", huge)
    data = tmp_path / "rec.parquet"
    pq.write_table(table, data)
    out, _ = fit_and_apply(data, tmp_path, capsys, out="o.parquet")
    written = pq.read_table(out)
    assert written.column("big").equals(table.column("big"))
    assert written.column("huge").equals(table.column("huge"))
    assert (
        main(["apply", str(data), "-c", str(tmp_path / "cal.json"), "-o", str(tmp_path / "o.csv")])
        == 0
    )
    text = (tmp_path / "o.csv").read_text().splitlines()
    header = text[0].split(",")
    column = header.index("big")
    assert [line.split(",")[column] for line in text[1:]] == [str(v) for v in big.to_pylist()]


def test_passed_through_text_keeps_every_byte(tmp_path, capsys):
    # Values a type guess would change: leading zeros, trailing zeros, missing-value spellings,
    # spaces, quotes and commas inside quotes, non-ASCII text, a mixture of kinds.
    odd = ["007", "1.50", "NA", "", " x ", '"a,b"', '"say ""hi"""', "é∑", "1e5", "true", "-0"]
    rows = sensor_rows()
    lines = [f"note,{HEADER}"] + [f"{odd[i % len(odd)]},{row}" for i, row in enumerate(rows)]
    data = write_lines(tmp_path / "odd.csv", lines)
    out, _ = fit_and_apply(data, tmp_path, capsys)
    written = out.read_text(encoding="utf-8").splitlines()
    assert len(written) == len(lines)
    # The note (quoted as it was where it must be), the time and the reference: as they were.
    assert [line.rsplit(",", 7)[:5] for line in written] == [
        line.rsplit(",", 7)[:5] for line in lines
    ]


def test_a_column_name_that_begins_with_u_feff_keeps_it(tmp_path, capsys):
    # A blank line, then a header whose first name begins with U+FEFF (a byte-order mark that
    # is not at the start of the file): first in the output it would be read as the output's
    # byte-order mark, and the name would lose it. Written quoted, it comes back whole.
    lines = [f"\ufeffnote,{HEADER}"] + [f"{i},{row}" for i, row in enumerate(sensor_rows())]
    data = tmp_path / "bom-inside.csv"
    data.write_text("\n" + "\n".join(lines) + "\n", encoding="utf-8")
    out, _ = fit_and_apply(data, tmp_path, capsys)
    with open_table(out) as table:
        assert table.column_names[0] == "\ufeffnote"
    (tmp_path / "again").mkdir()
    again, _ = fit_and_apply(out, tmp_path / "again", capsys)
    with open_table(again) as table:
        assert table.column_names[0] == "\ufeffnote"


def test_cut_last_number_is_reported_with_its_line(tmp_path, capsys):
    rows = sensor_rows()
    rows[-1] = rows[-1][: rows[-1].rindex(".") + 1]  # "...,-15270." : cut after the point
    data = write_lines(tmp_path / "cut.csv", [HEADER, *rows], newline_at_end=False)
    _, err = fit_and_apply(data, tmp_path, capsys)
    warning = [line for line in err.splitlines() if "looks cut short" in line]
    assert len(warning) == 2, err  # once for fit, once for apply
    assert f"on line {ROWS + 1}, looks cut short" in warning[0]
    assert "column 's2_z'" in warning[0]
    assert warning[0].startswith("magalign: warning: ")


def test_cut_last_row_with_fields_missing_is_refused_as_cut(tmp_path, capsys):
    rows = sensor_rows()
    rows[-1] = ",".join(rows[-1].split(",")[:4]) + ",-52"
    data = write_lines(tmp_path / "cut.csv", [HEADER, *rows], newline_at_end=False)
    argv = ["fit", str(data), "--reference", "s1", "--sensor", "s2", "-o", str(tmp_path / "c.json")]
    code, _, err = run(argv, capsys)
    assert code == 2
    line = one_error_line(err)
    assert f"line {ROWS + 1} has 5 fields, expected 7" in line
    assert "it is the last line, and the file ends there without a line break" in line


def test_whole_last_line_without_a_line_break_is_read_quietly(tmp_path):
    data = write_lines(tmp_path / "whole.csv", [HEADER, *sensor_rows()], newline_at_end=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", InputWarning)
        with open_table(data) as table:
            rows = sum(batch.num_rows for batch in table.batches())
    assert rows == ROWS


# --- valid input refused ----------------------------------------------------------------------


def test_five_megabyte_field_is_read(tmp_path, capsys):
    field = "x" * 5_000_000
    rows = sensor_rows()
    lines = [f"note,{HEADER}"] + [f"{field if i == 5 else 'n'},{row}" for i, row in enumerate(rows)]
    data = write_lines(tmp_path / "field.csv", lines)
    out, _ = fit_and_apply(data, tmp_path, capsys)
    written = out.read_text().splitlines()
    assert len(written) == ROWS + 1
    assert written[6].startswith(field + ",")


def test_long_field_deep_in_the_file_keeps_every_row_once_in_order(tmp_path):
    # The block grows when pyarrow meets the long row: the file is read again from the start
    # and the rows already given are skipped.
    n = 60_000
    lines = ["i,note"] + [f"{i},{'y' * 3_000_000 if i == n - 10 else 'n'}" for i in range(n)]
    data = write_lines(tmp_path / "deep.csv", lines)
    with open_table(data, batch_rows=4096) as table:
        batches = list(table.batches(["i"], float_columns=["i"]))
    values = np.concatenate([batch.column(0).to_numpy() for batch in batches])
    np.testing.assert_array_equal(values, np.arange(n))
    assert max(batch.num_rows for batch in batches) <= 4096


def test_three_megabyte_line_before_the_header_is_skipped(tmp_path, capsys):
    lines = ["# " + "h" * 3_000_000, HEADER, *sensor_rows()]
    data = write_lines(tmp_path / "logger.csv", lines)
    out, _ = fit_and_apply(data, tmp_path, capsys, "--skip-rows", "1")
    assert out.read_text().splitlines()[0] == HEADER


def test_two_megabyte_column_name_is_read(tmp_path, capsys):
    name = "n" * 2_000_000
    lines = [f"{name},{HEADER}"] + [f"1,{row}" for row in sensor_rows()]
    data = write_lines(tmp_path / "name.csv", lines)
    out, _ = fit_and_apply(data, tmp_path, capsys)
    assert out.read_text().splitlines()[0] == f"{name},{HEADER}"
    # A message that lists the columns cuts the name: still one short line.
    argv = ["fit", str(data), "--reference", "s9", "--sensor", "s2", "-o", str(tmp_path / "x.json")]
    code, _, err = run(argv, capsys)
    assert code == 2
    assert len(one_error_line(err)) < 1000


def test_column_that_changes_type_after_the_first_mebibyte_passes_through(tmp_path, capsys):
    rows = sensor_rows(20_000)  # about 1.3 MB: the first block holds only whole numbers
    lines = [f"tag,{HEADER}"] + [
        f"{i if i < 19_000 else 'late-' + str(i)},{row}" for i, row in enumerate(rows)
    ]
    data = write_lines(tmp_path / "late.csv", lines)
    out, _ = fit_and_apply(data, tmp_path, capsys)
    written = out.read_text().splitlines()
    assert [line.split(",")[0] for line in written] == [line.split(",")[0] for line in lines]


def test_parquet_list_column_written_to_csv_is_json_text(tmp_path, capsys):
    table = pacsv.read_csv(write_lines(tmp_path / "rec.csv", [HEADER, *sensor_rows()]))
    tags = [[i, i + 1] if i % 7 else None for i in range(ROWS)]
    table = table.append_column("tags", pa.array(tags))
    table = table.append_column("where", pa.array([{"a": i, "b": "x,y"} for i in range(ROWS)]))
    data = tmp_path / "rec.parquet"
    pq.write_table(table, data)
    cal = good_calibration(tmp_path, capsys)
    out = tmp_path / "out.csv"
    assert main(["apply", str(data), "-c", str(cal), "-o", str(out), "--quiet"]) == 0
    # Each nested value is its JSON, as text (quoted where it holds a comma); nulls are empty.
    written = pacsv.read_csv(
        out,
        convert_options=pacsv.ConvertOptions(
            column_types={"tags": pa.string()}, strings_can_be_null=True
        ),
    )
    expected = [None if value is None else json.dumps(value) for value in tags]
    assert written.column("tags").to_pylist() == expected
    assert [json.loads(text) for text in written.column("where").to_pylist()] == [
        {"a": i, "b": "x,y"} for i in range(ROWS)
    ]
    # Into Parquet it passes through as it was.
    kept = tmp_path / "out.parquet"
    assert main(["apply", str(data), "-c", str(cal), "-o", str(kept), "--quiet"]) == 0
    assert pq.read_table(kept).column("tags").equals(table.column("tags"))


# --- messages ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("delimiter", "said"), [(";", "';'"), ("\t", "tab"), ("|", "'|'")])
def test_semicolon_and_tab_separated_files_are_read_and_said(tmp_path, capsys, delimiter, said):
    lines = [line.replace(",", delimiter) for line in [HEADER, *sensor_rows()]]
    data = write_lines(tmp_path / "other.csv", lines)
    out, err = fit_and_apply(data, tmp_path, capsys)
    assert f"is read as {said}-separated" in err
    assert out.read_text().splitlines()[1].split(",")[:4] == lines[1].split(delimiter)[:4]
    # Given explicitly: no warning.
    flag = "tab" if delimiter == "\t" else delimiter
    (tmp_path / "given").mkdir()
    _, err = fit_and_apply(data, tmp_path / "given", capsys, "--delimiter", flag)
    assert "separated" not in err


def test_delimiter_option_is_checked(tmp_path, capsys):
    data = write_lines(tmp_path / "rec.csv", [HEADER, *sensor_rows()])
    argv = ["fit", str(data), "--reference", "s1", "--sensor", "s2", "-o", str(tmp_path / "c.json")]
    code, _, err = run([*argv, "--delimiter", "ab"], capsys)
    assert code == 2
    assert "Expected `--delimiter` to be one character" in one_error_line(err)
    parquet = tmp_path / "rec.parquet"
    pq.write_table(pacsv.read_csv(data), parquet)
    with pytest.raises(ValueError, match=r"^`delimiter` applies to CSV files only"):
        open_table(parquet, delimiter=";")


def test_comma_given_for_a_semicolon_file_hints_the_delimiter(tmp_path, capsys):
    data = write_lines(
        tmp_path / "semi.csv", [line.replace(",", ";") for line in [HEADER, *sensor_rows()]]
    )
    argv = ["fit", str(data), "--reference", "s1", "--sensor", "s2", "-o", str(tmp_path / "c.json")]
    code, _, err = run([*argv, "--delimiter", ","], capsys)
    assert code == 2
    assert "The column names hold ';'" in one_error_line(err)
    assert "(--delimiter ';')" in err


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (("a,b\n1,2\n" * 5).encode("utf-16"), r"is UTF-16 text \(it starts with a UTF-16 byte"),
        (("a,b\n1,2\n" * 5).encode("utf-32"), r"is UTF-32 text \(it starts with a UTF-32 byte"),
        (
            ("a,b\n1,2\n" * 5).encode("utf-16-le"),
            r"holds NUL bytes \(the first on line 1\), so "
            r"it is binary, or UTF-16",
        ),
        (
            "température,b\n1,2\n".encode("latin-1"),
            r"\(byte 0xe9 on line 1 is not UTF-8\); it "
            r"looks like Latin-1/Windows-1252: read it with encoding='cp1252'",
        ),
    ],
    ids=["utf-16", "utf-32", "nul-bytes", "latin-1"],
)
def test_encodings_that_are_not_utf8_are_named(tmp_path, content, message):
    path = tmp_path / "text.csv"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        open_table(path)


@pytest.mark.parametrize("encoding", ["cp1252", "utf-16", "latin-1"])
def test_encoding_option_reads_the_file_and_writes_utf8(tmp_path, capsys, encoding):
    lines = [f"lieu,{HEADER}"] + [f"Zürich café,{row}" for row in sensor_rows()]
    data = tmp_path / "enc.csv"
    data.write_bytes(("\n".join(lines) + "\n").encode(encoding))
    out, _ = fit_and_apply(data, tmp_path, capsys, "--encoding", encoding)
    written = out.read_text(encoding="utf-8").splitlines()
    assert [line.split(",")[0] for line in written] == [line.split(",")[0] for line in lines]


def test_bytes_not_utf8_after_the_first_block_name_their_line(tmp_path):
    rows = sensor_rows(2_000)
    body = "\n".join([f"note,{HEADER}"] + [f"n,{row}" for row in rows]).encode()
    data = tmp_path / "late.csv"
    data.write_bytes(body + b"\ncaf\xe9," + rows[0].encode() + b"\n")
    with (
        open_table(data) as table,
        pytest.raises(ValueError, match=r"line 2002 is not UTF-8 text \(in column 'note'\)"),
    ):
        for _ in table.batches(column_types={"note": pa.string()}):
            pass


def test_one_huge_value_names_its_row(tmp_path, capsys):
    rows = sensor_rows()
    fields = rows[100].split(",")
    fields[5] = "1e200"  # s2_y
    rows[100] = ",".join(fields)
    data = write_lines(tmp_path / "huge.csv", [HEADER, *rows])
    argv = ["fit", str(data), "--reference", "s1", "--sensor", "s2", "-o", str(tmp_path / "c.json")]
    code, _, err = run(argv, capsys)
    assert code == 2
    line = one_error_line(err)
    assert "line 102 holds 1e+200 in column 's2_y'" in line
    assert "too large to be summed in float64; check the unit" in line
    # In Parquet: the row.
    parquet = tmp_path / "huge.parquet"
    pq.write_table(pacsv.read_csv(data), parquet)
    with pytest.raises(ValueError, match=r"row 101 holds 1e\+200 in column 's2_y'"):
        fit_file(parquet, reference="s1", sensor="s2")
    # The bound itself: fourth powers of it summed over 2**40 rows stay finite.
    assert np.isfinite(2.0**40 * LARGEST_VALUE**4)
    assert LARGEST_VALUE > 1e70


def test_huge_value_in_a_row_left_out_is_not_refused(tmp_path):
    rows = sensor_rows()
    fields = rows[10].split(",")
    fields[1], fields[5] = "NaN", "1e200"  # the row is skipped for its NaN
    rows[10] = ",".join(fields)
    data = write_lines(tmp_path / "skipped.csv", [HEADER, *rows])
    arrays = {"a": ["s1_x", "s1_y", "s1_z"], "b": ["s2_x", "s2_y", "s2_z"]}
    with FileSource(data, arrays=arrays) as source:
        for _ in source.chunks(1000):
            pass
    assert (source.rows_read, source.rows_skipped) == (ROWS, 1)


# --- the CSV writer ---------------------------------------------------------------------------


def test_csv_lines_write_every_type_as_pyarrows_writer_does(tmp_path):
    batch = pa.record_batch(
        {
            "f": pa.array([0.1, 1e20, None, float("inf"), 5e-324]),
            "i": pa.array([1, -2, None, 3, 2**63 - 1]),
            "u": pa.array([2**64 - 1] * 5, pa.uint64()),
            "b": pa.array([True, False, None, True, True]),
            "ts": pa.array([1, 2, 3, None, 5], pa.timestamp("ms")),
            "d": pa.array([1] * 5, pa.date32()),
            "dec": pa.array([1] * 5, pa.decimal128(5, 2)),
        }
    )
    ours = bytes(csv_lines(batch))
    sink = pa.BufferOutputStream()
    pacsv.write_csv(batch, sink, pacsv.WriteOptions(include_header=False, quoting_style="none"))
    assert ours == sink.getvalue().to_pybytes()


def test_csv_lines_quote_text_only_where_needed():
    batch = pa.record_batch({"s": pa.array(["plain", "a,b", 'q"q', "line\nbreak", "", None])})
    assert bytes(csv_lines(batch)) == b'plain\n"a,b"\n"q""q"\n"line\nbreak"\n""\n\n'
    # Without missing values an empty text is an empty field, as it was read.
    assert bytes(csv_lines(pa.record_batch({"s": ["", "x"]}))) == b"\nx\n"


def test_apply_file_passes_csv_text_through_in_the_library_too(tmp_path):
    ids = [str(2**70 + i) for i in range(ROWS)]
    lines = [f"id,{HEADER}"] + [f"{i},{row}" for i, row in zip(ids, sensor_rows(), strict=True)]
    data = write_lines(tmp_path / "ids.csv", lines)
    alignment, _ = fit_file(data, reference="s1", sensor="s2")
    report = apply_file(data, alignment, tmp_path / "out.csv")
    assert report.rows_written == ROWS
    written = (tmp_path / "out.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in written[1:]] == ids
