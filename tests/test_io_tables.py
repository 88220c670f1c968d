"""CSV and Parquet tables: streaming reads, exact round trips, atomic writes, clear failures."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from magalign.io.tables import (  # noqa: E402 - after the importorskip
    TABLE_FORMATS,
    numeric_columns,
    open_table,
    open_writer,
    table_format,
)

FORMATS = ["csv", "parquet"]


def awkward_values(n: int, seed: int = 0) -> np.ndarray:
    """float64 values across the whole range, with the special ones, for exact round trips."""
    rng = np.random.default_rng(seed)
    values = rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, size=n)
    special = [0.0, -0.0, 0.1, 1 / 3, 5e-324, 1.7976931348623157e308, np.inf, -np.inf, np.nan]
    values[: len(special)] = special
    return values


def write_csv(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return path


def read_all(path: Path, **options) -> pa.Table:
    with open_table(path, **options) as table:
        return pa.Table.from_batches(list(table.batches(float_columns=options.pop("floats", ()))))


def listing(folder: Path) -> list[str]:
    return sorted(os.listdir(folder))


# --- formats ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "kind"),
    [("a.csv", "csv"), ("a.CSV", "csv"), ("a.parquet", "parquet"), ("b.pq", "parquet")],
)
def test_table_format_from_the_extension(name, kind):
    assert table_format(name) == kind


def test_table_formats_table():
    assert TABLE_FORMATS == {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}


@pytest.mark.parametrize(
    ("name", "found"), [("a.xlsx", "extension '.xlsx'"), ("a", "no extension")]
)
def test_unknown_extension_lists_the_known_ones(name, found):
    with pytest.raises(
        ValueError,
        match=rf"^'{name}' has {found}; magalign reads and writes tables named "
        r"\.csv, \.parquet, \.pq\.$",
    ):
        table_format(name)


# --- round trips --------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", FORMATS)
def test_round_trip_is_exact_in_float64(tmp_path, kind):
    values = awkward_values(5000).reshape(-1, 2)
    table = pa.table(
        {
            "a": values[:, 0],
            "b": pa.array(values[:, 1], mask=np.arange(2500) % 7 == 0),
            "label": [f'row {index}, "quoted"' for index in range(2500)],
            "count": np.arange(2500, dtype=np.int64),
        }
    )
    path = tmp_path / f"data.{kind}"
    with open_writer(path, table.schema) as writer:
        for batch in table.to_batches(max_chunksize=700):
            writer.write_batch(batch)
        assert writer.rows_written == 2500
    with open_table(path, batch_rows=600) as reader:
        assert reader.column_names == ["a", "b", "label", "count"]
        assert reader.format == kind
        batches = list(reader.batches(float_columns=["a", "b"]))
        assert len(batches) > 1
        back = pa.Table.from_batches(batches)
        read_values = numeric_columns(back, ["a", "b"])
    expected = values.copy()
    expected[np.arange(2500) % 7 == 0, 1] = np.nan
    assert read_values.dtype == np.float64
    assert np.array_equal(read_values, expected, equal_nan=True)
    assert np.array_equal(np.signbit(read_values), np.signbit(expected))  # -0.0 kept
    assert back.column("label").to_pylist() == table.column("label").to_pylist()
    assert back.column("count").to_pylist() == list(range(2500))


def test_parquet_batches_have_batch_rows_rows(tmp_path):
    path = tmp_path / "data.parquet"
    pq.write_table(pa.table({"a": np.arange(1000.0)}), path)
    with open_table(path, batch_rows=300) as reader:
        assert [batch.num_rows for batch in reader.batches()] == [300, 300, 300, 100]


@pytest.mark.parametrize("kind", FORMATS)
def test_batches_read_the_columns_asked_for_in_that_order(tmp_path, kind):
    path = tmp_path / f"data.{kind}"
    table = pa.table({"a": [1.0, 2.0], "b": [3, 4], "c": ["x", "y"]})
    with open_writer(path, table.schema) as writer:
        writer.write_table(table)
    with open_table(path) as reader:
        (batch,) = reader.batches(["c", "a"])
    assert batch.schema.names == ["c", "a"]
    assert batch.column("a").to_pylist() == [1.0, 2.0]


@pytest.mark.parametrize("kind", FORMATS)
def test_unknown_column_is_refused_with_the_columns(tmp_path, kind):
    path = tmp_path / f"data.{kind}"
    table = pa.table({"a": [1.0], "b": [2.0]})
    with open_writer(path, table.schema) as writer:
        writer.write_table(table)
    with (
        open_table(path) as reader,
        pytest.raises(
            ValueError, match=rf"^No column 'q' in '.*data\.{kind}' \(columns: a, b\)\.$"
        ),
    ):
        next(reader.batches(["a", "q"]))


def test_csv_batches_all_have_the_schema_of_the_first_rows(tmp_path):
    # The note column is empty in the first block: read as text, it takes any later value.
    rows = ["a,note"] + [f"{index}," for index in range(100_000)] + ["5,late text"]
    path = tmp_path / "data.csv"
    path.write_text("\n".join(rows) + "\n")
    with open_table(path, batch_rows=1000) as reader:
        assert reader.schema.field("note").type == pa.string()
        batches = list(reader.batches())
    assert len(batches) > 2
    assert all(batch.schema.equals(reader.schema) for batch in batches)
    assert batches[-1].column("note").to_pylist()[-1] == "late text"


def test_csv_column_types_can_be_given(tmp_path):
    path = write_csv(tmp_path / "data.csv", "a,b\n001,2\n010,3\n")
    with open_table(path) as reader:
        (batch,) = reader.batches(column_types={"a": pa.string()})
    assert batch.column("a").to_pylist() == ["001", "010"]


def test_csv_missing_values_are_null(tmp_path):
    path = write_csv(tmp_path / "data.csv", "a,b\n1,\nNaN,2\nNA,inf\n")
    with open_table(path) as reader:
        (batch,) = reader.batches(float_columns=["a", "b"])
    values = numeric_columns(batch, ["a", "b"])
    assert np.array_equal(values, [[1, np.nan], [np.nan, 2], [np.nan, np.inf]], equal_nan=True)


def test_header_lines_before_the_column_names_are_skipped(tmp_path):
    path = write_csv(
        tmp_path / "logger.csv",
        """
        Fs,50.00
        Initialization time,60
        mx,my,mz
        6202,682,4812
        6177,682,4827
        """,
    )
    with open_table(path, skip_rows=2) as reader:
        assert reader.column_names == ["mx", "my", "mz"]
        (batch,) = reader.batches(float_columns=["mx", "my", "mz"])
    assert numeric_columns(batch, ["mx", "my", "mz"]).tolist() == [
        [6202, 682, 4812],
        [6177, 682, 4827],
    ]


def test_header_lines_not_skipped_say_how_to_skip_them(tmp_path):
    path = write_csv(tmp_path / "logger.csv", "Fs,50.00\nInitialization time,60\nmx,my,mz\n1,2,3\n")
    with pytest.raises(
        ValueError,
        match=r"^Cannot read '.*logger\.csv': line 3 has 3 fields, expected 2 as in the column "
        r"names \(line 1\): 'mx,my,mz'; if lines above the column names hold other text "
        r"\(a logger's header\), skip them \(`skip_rows`\)\.$",
    ):
        open_table(path)


def test_real_recording_header_is_skipped():
    path = Path(__file__).parents[2] / "shared" / "data" / "qmc5883l_raw_calibration_filtered.csv"
    if not path.exists():
        pytest.skip(f"real recording not available at {path}")
    with open_table(path, skip_rows=2) as reader:
        assert reader.column_names == ["mx", "my", "mz"]
        rows = sum(batch.num_rows for batch in reader.batches(float_columns=reader.column_names))
    assert rows == 22_745


# --- CSV problems -------------------------------------------------------------------------------


def test_ragged_row_names_its_line_and_field_counts(tmp_path):
    path = write_csv(tmp_path / "ragged.csv", "a,b,c\n1,2,3\n4,5\n6,7,8\n")
    with pytest.raises(
        ValueError,
        match=r"^Cannot read '.*ragged\.csv': line 3 has 2 fields, expected 3 as in the column "
        r"names \(line 1\): '4,5'",
    ):
        read_all(path)


def test_ragged_row_far_into_the_file(tmp_path):
    rows = ["a,b,c"] + [f"{i},{i},{i}" for i in range(150_000)] + ["1,2,3,4"]
    path = tmp_path / "ragged.csv"
    path.write_text("\n".join(rows) + "\n")
    with (
        open_table(path, batch_rows=1000) as reader,
        pytest.raises(
            ValueError,
            match=r"^Cannot read '.*ragged\.csv': line 150002 has 4 fields, expected 3 as in the "
            r"column names \(line 1\): '1,2,3,4'\.$",
        ),
    ):
        for _ in reader.batches():
            pass


def test_ragged_row_after_skipped_lines_counts_every_line(tmp_path):
    path = write_csv(tmp_path / "ragged.csv", "h1\nh2,3\na,b\n1,2\n3\n")
    with pytest.raises(
        ValueError,
        match=r"line 5 has 1 field, expected 2 as in the column names "
        r"\(line 3\)",
    ):
        read_all(path, skip_rows=2)


def test_non_numeric_sensor_value_names_the_column_and_line(tmp_path):
    path = write_csv(tmp_path / "bad.csv", "mx,my,mz\n1,2,3\n4,abc,6\n")
    with (
        open_table(path) as reader,
        pytest.raises(
            ValueError,
            match=r"^Cannot read '.*bad\.csv': line 3 holds 'abc' in column 'my', which is not a "
            r"number\.$",
        ),
    ):
        next(reader.batches(float_columns=["mx", "my", "mz"]))


def test_non_numeric_value_far_into_the_file(tmp_path):
    rows = ["t,mx"] + [f"{i},{i}.5" for i in range(80_000)] + ["1,1.2.3"]
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(rows) + "\n")
    with (
        open_table(path, skip_rows=0, batch_rows=2000) as reader,
        pytest.raises(
            ValueError, match=r"line 80002 holds '1\.2\.3' in column 'mx', which is not a number\."
        ),
    ):
        for _ in reader.batches(["mx"], float_columns=["mx"]):
            pass


def test_row_of_a_bad_value_is_found_when_pyarrow_does_not_say(tmp_path):
    # Older pyarrow reports no row in conversion errors: the reader then finds it itself.
    rows = ["t,mx"] + [f"{i},{i}" for i in range(30_000)] + ["1,zz"]
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    with open_table(path, skip_rows=0, batch_rows=1000) as reader:
        error = reader._csv_error(
            pa.ArrowInvalid("In CSV column #1: CSV conversion error to double: invalid value 'zz'"),
            ["mx"],
            20_000,
        )
    assert (
        str(error)
        == f"Cannot read {str(path)!r}: line 30002 holds 'zz' in column 'mx', which is not a "
        "number."
    )


def test_value_that_does_not_fit_the_inferred_type(tmp_path):
    rows = ["count,mx"] + [f"{i},{i}" for i in range(100_000)] + ["1.5,2"]
    path = tmp_path / "late.csv"
    path.write_text("\n".join(rows) + "\n")
    with (
        open_table(path) as reader,
        pytest.raises(
            ValueError,
            match=r"line 100002 holds '1\.5' in column 'count', which is not of the type "
            r"int64 that the first rows of the column suggest",
        ),
    ):
        for _ in reader.batches():
            pass


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", r"^'.*empty\.csv' is empty: no column names\.$"),
        (b"\n\n\n", r"^'.*empty\.csv' is empty: no column names\.$"),
        (b"mx,my,mz\n", r"^'.*empty\.csv' has column names but no rows\.$"),
        (b"PAR1\x15\x04\x15", r"is a Parquet file, not CSV; name it \.parquet\."),
        (bytes(range(256)) * 4, r"is not UTF-8 text: it holds NUL bytes .* binary, or UTF-16"),
        (b"a,b\n\xff\xfe,1\n", r"not UTF-8 text \(byte 0xff on line 2 .*looks like Latin-1"),
        (b"a,a,b\n1,2,3\n", r"has two columns named 'a'; column names must be unique\."),
    ],
)
def test_files_that_are_not_usable_csv(tmp_path, content, message):
    path = tmp_path / "empty.csv"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        open_table(path)


def test_skipping_more_lines_than_the_file_has(tmp_path):
    path = write_csv(tmp_path / "short.csv", "h1\nh2\n")
    with pytest.raises(
        ValueError,
        match=r"^'.*short\.csv' has fewer than 6 lines: nothing is left for the column names "
        r"after skipping 5 \(check `skip_rows`\)\.$",
    ):
        open_table(path, skip_rows=5)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(ValueError, match=r"^'.*missing\.csv' does not exist\.$"):
        open_table(tmp_path / "missing.csv")
    folder = tmp_path / "folder.parquet"
    folder.mkdir()
    with pytest.raises(
        ValueError, match=r"^'.*folder\.parquet' is a folder, not a PARQUET file\.$"
    ):
        open_table(folder)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root reads any file")
def test_unreadable_file(tmp_path):
    path = write_csv(tmp_path / "secret.csv", "a\n1\n")
    path.chmod(0)
    with pytest.raises(ValueError, match=r"^Cannot read '.*secret\.csv': Permission denied\.$"):
        open_table(path)


@pytest.mark.parametrize(
    ("value", "name"), [(-1, "skip_rows"), (1.5, "skip_rows"), (0, "batch_rows")]
)
def test_bad_reader_options(tmp_path, value, name):
    path = write_csv(tmp_path / "a.csv", "a\n1\n")
    with pytest.raises(ValueError, match=rf"Expected `{name}` to be a whole number"):
        open_table(path, **{name: value})


# --- Parquet problems ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", r"^'.*bad\.parquet' is empty\.$"),
        (b"a,b\n1,2\n", r"^'.*bad\.parquet' is not a Parquet file, or is damaged: .*magic bytes"),
    ],
)
def test_files_that_are_not_parquet(tmp_path, content, message):
    path = tmp_path / "bad.parquet"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        open_table(path)


def test_parquet_without_rows(tmp_path):
    path = tmp_path / "zero.parquet"
    pq.write_table(pa.table({"a": pa.array([], pa.float64())}), path)
    with pytest.raises(ValueError, match=r"^'.*zero\.parquet' has column names but no rows\.$"):
        open_table(path)


def test_parquet_refuses_skip_rows(tmp_path):
    path = tmp_path / "a.parquet"
    pq.write_table(pa.table({"a": [1.0]}), path)
    with pytest.raises(ValueError, match=r"`skip_rows` applies to CSV files only"):
        open_table(path, skip_rows=2)


def test_parquet_sensor_column_of_text_is_refused(tmp_path):
    path = tmp_path / "a.parquet"
    pq.write_table(pa.table({"mx": ["1", "2"], "my": [1, 2]}), path)
    with open_table(path) as reader:
        with pytest.raises(
            ValueError, match=r"^Column 'mx' of '.*a\.parquet' holds string values, not numbers\.$"
        ):
            next(reader.batches(float_columns=["mx"]))
        (batch,) = reader.batches(float_columns=["my"])
    assert batch.schema.field("my").type == pa.float64()


# --- numeric columns ----------------------------------------------------------------------------


def test_numeric_columns_converts_to_float64_with_nan_for_missing():
    batch = pa.record_batch(
        {
            "i": pa.array([1, None, 3], pa.int32()),
            "f": pa.array([0.5, 1.5, None]),
            "n": pa.nulls(3),
        }
    )
    values = numeric_columns(batch, ["f", "i", "n"])
    assert values.dtype == np.float64
    assert values.shape == (3, 3)
    assert np.array_equal(
        values, [[0.5, 1, np.nan], [1.5, np.nan, np.nan], [np.nan, 3, np.nan]], equal_nan=True
    )


def test_numeric_columns_refuses_text():
    with pytest.raises(ValueError, match=r"^Column 's' holds string values, not numbers\.$"):
        numeric_columns(pa.record_batch({"s": ["a"]}), ["s"])


# --- writer -------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", FORMATS)
def test_an_exception_inside_the_writer_leaves_no_file(tmp_path, kind):
    path = tmp_path / f"out.{kind}"
    table = pa.table({"a": np.arange(10.0)})

    class SimulatedFailureError(Exception):
        pass

    def write_then_fail():
        with open_writer(path, table.schema) as writer:
            writer.write_table(table)
            assert listing(tmp_path) != []  # the temporary file is there meanwhile
            raise SimulatedFailureError

    with pytest.raises(SimulatedFailureError):
        write_then_fail()
    assert listing(tmp_path) == []


def test_a_keyboard_interrupt_inside_the_writer_leaves_no_file(tmp_path):
    path = tmp_path / "out.csv"
    schema = pa.schema([("a", pa.float64())])
    with pytest.raises(KeyboardInterrupt), open_writer(path, schema):
        raise KeyboardInterrupt
    assert listing(tmp_path) == []


def test_a_killed_writer_leaves_nothing_under_the_output_name(tmp_path):
    path = tmp_path / "out.parquet"
    script = textwrap.dedent(
        f"""
        import os, signal
        import pyarrow as pa
        from magalign.io.tables import open_writer
        table = pa.table({{"a": [1.0, 2.0]}})
        with open_writer({str(path)!r}, table.schema) as writer:
            writer.write_table(table)
            os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    result = subprocess.run([sys.executable, "-c", script], check=False)
    assert result.returncode == -signal.SIGKILL
    assert not path.exists()
    # Only a temporary file, named apart from the output, may remain after a kill.
    assert all(name.endswith(".partial") for name in listing(tmp_path))


def test_the_output_appears_only_on_close(tmp_path):
    path = tmp_path / "out.csv"
    table = pa.table({"a": [1.0]})
    writer = open_writer(path, table.schema)
    writer.write_table(table)
    assert not path.exists()
    writer.close()
    assert path.exists()
    assert listing(tmp_path) == ["out.csv"]
    writer.close()  # a second close does nothing
    with pytest.raises(ValueError, match=r"^Output '.*out\.csv' is already closed\.$"):
        writer.write_table(table)


def test_abort_discards_the_output(tmp_path):
    path = tmp_path / "out.csv"
    writer = open_writer(path, pa.schema([("a", pa.float64())]))
    writer.abort()
    assert listing(tmp_path) == []


def test_existing_output_is_refused_without_force(tmp_path):
    path = write_csv(tmp_path / "out.csv", "old\n")
    schema = pa.schema([("a", pa.float64())])
    with pytest.raises(
        ValueError, match=r"^Output '.*out\.csv' exists; pass `force` to replace it\.$"
    ):
        open_writer(path, schema)
    assert path.read_text() == "old\n"
    with open_writer(path, schema, force=True) as writer:
        writer.write_table(pa.table({"a": [2.0]}))
    assert path.read_text() == "a\n2\n"


def test_the_input_is_never_overwritten(tmp_path, monkeypatch):
    source = write_csv(tmp_path / "in.csv", "a\n1\n")
    schema = pa.schema([("a", pa.float64())])
    monkeypatch.chdir(tmp_path)
    link = tmp_path / "link.csv"
    link.symlink_to(source)
    hard = tmp_path / "hard.csv"
    os.link(source, hard)
    for output in (source, "in.csv", tmp_path / "sub" / ".." / "in.csv", link, hard):
        with pytest.raises(
            ValueError,
            match=r"^Output '.*' is the input file; write the output "
            r"to another file \(the input is never overwritten\)\.$",
        ):
            open_writer(output, schema, force=True, inputs=[source])
    assert source.read_text() == "a\n1\n"


def test_writer_refuses_a_missing_folder_an_unknown_extension_and_a_folder(tmp_path):
    schema = pa.schema([("a", pa.float64())])
    with pytest.raises(ValueError, match=r"the folder '.*nowhere' does not exist\."):
        open_writer(tmp_path / "nowhere" / "out.csv", schema)
    with pytest.raises(ValueError, match=r"has extension '\.txt'"):
        open_writer(tmp_path / "out.txt", schema)
    (tmp_path / "dir.csv").mkdir()
    with pytest.raises(ValueError, match=r"^Cannot write '.*dir\.csv': it is a folder\.$"):
        open_writer(tmp_path / "dir.csv", schema, force=True)


@pytest.mark.parametrize("kind", FORMATS)
def test_data_of_another_schema_are_refused_and_nothing_written(tmp_path, kind):
    path = tmp_path / f"out.{kind}"
    with (
        pytest.raises(
            ValueError,
            match=r"^Data for '.*' have the columns b: double, not a: double\.$",
        ),
        open_writer(path, pa.schema([("a", pa.float64())])) as writer,
    ):
        writer.write_table(pa.table({"b": [1.0]}))
    assert listing(tmp_path) == []


def test_csv_header_is_quoted_only_where_needed(tmp_path):
    path = tmp_path / "out.csv"
    table = pa.table({"mx": [1.5], "a,b": [2.0], 'say "hi"': ["x y"], " pad": [3]})
    with open_writer(path, table.schema) as writer:
        writer.write_table(table)
    assert path.read_text().splitlines() == ['mx,"a,b","say ""hi"""," pad"', "1.5,2,x y,3"]
    with open_table(path) as reader:
        assert reader.column_names == ["mx", "a,b", 'say "hi"', " pad"]


def test_writer_output_has_ordinary_permissions(tmp_path):
    path = tmp_path / "out.parquet"
    with open_writer(path, pa.schema([("a", pa.float64())])) as writer:
        writer.write_table(pa.table({"a": [1.0]}))
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_unreadable_file_even_as_root(tmp_path, monkeypatch):
    path = write_csv(tmp_path / "secret.csv", "a\n1\n")

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "open", refuse)
    with pytest.raises(ValueError, match=r"^Cannot read '.*secret\.csv': Permission denied\.$"):
        open_table(path)


def test_parquet_column_types_cast(tmp_path):
    path = tmp_path / "a.parquet"
    pq.write_table(pa.table({"a": [1, 2], "b": [0.5, 1.5]}), path)
    with open_table(path) as reader:
        (batch,) = reader.batches(column_types={"a": pa.string()})
    assert batch.column("a").to_pylist() == ["1", "2"]


def test_unknown_columns_are_refused_before_any_reading(tmp_path):
    path = write_csv(tmp_path / "a.csv", "a,b\n1,2\n")
    with open_table(path) as reader:
        with pytest.raises(ValueError, match=r"`float_columns` 'c' are not among the columns read"):
            reader.batches(["a"], float_columns=["c"])
        with pytest.raises(ValueError, match=r"`column_types` 'b' are not among the columns read"):
            reader.batches(["a"], column_types={"b": pa.string()})
        with pytest.raises(ValueError, match=r"Columns asked for twice: a, a\."):
            reader.batches(["a", "a"])
        (batch,) = reader.batches()
        assert reader.numeric_columns(batch, ["b", "a"]).tolist() == [[2.0, 1.0]]


def test_small_batches_are_gathered_into_large_parquet_row_groups(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from magalign.io.tables import PARQUET_ROW_GROUP_ROWS, open_writer

    schema = pa.schema([("x", pa.float64())])
    batch = pa.RecordBatch.from_arrays([pa.array(np.arange(7_000.0))], schema=schema)
    count = PARQUET_ROW_GROUP_ROWS // 7_000 + 2  # a little more than one row group's worth
    with open_writer(tmp_path / "out.parquet", schema) as writer:
        for _ in range(count):
            writer.write_batch(batch)
    metadata = pq.ParquetFile(tmp_path / "out.parquet").metadata
    assert metadata.num_rows == 7_000 * count
    assert metadata.num_row_groups == 2
