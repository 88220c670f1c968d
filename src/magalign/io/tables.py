"""Tables on disk, CSV and Parquet, read and written in record batches through pyarrow.

Files of any size go through here without being held in memory: :func:`open_table` opens a
file and :meth:`TableReader.batches` streams it as ``pyarrow.RecordBatch`` objects of at most
about ``batch_rows`` rows (CSV: also at most about 256 KiB of text, where pyarrow's memory
and speed are best); :func:`open_writer` writes batches to a temporary file beside the output
and renames it into place only when every batch is written, so that an interrupted run leaves
nothing under the output's name (DESIGN.md §5).

The format follows the extension (:data:`TABLE_FORMATS`); a CSV file may be compressed,
named ``.csv.gz``, ``.csv.bz2`` or ``.csv.zst`` (:data:`~magalign.io._csvtext.COMPRESSIONS`),
read and written through a (de)compressing stream. CSV files are text with one row of
column names, optionally after ``skip_rows`` lines of other text (a logger's header: sample
rate, start time). Their fields are separated by ``delimiter``, by default the commonest of
``,`` ``;`` tab ``|`` in the column names (a warning says which when it is not ``,``); their
encoding is UTF-8 (with or without a byte-order mark) unless ``encoding`` says otherwise, read
through a decoder as the file streams; a file in another encoding is refused with a message that
names what it looks like (UTF-16, UTF-32, binary, Latin-1/Windows-1252). The column types of a
CSV file are inferred from its first block of rows (about 1 MiB of text) and then held for the
whole file, so that every batch has the schema :attr:`TableReader.schema`; columns empty in the
first block are read as text. Columns read as sensor values (``float_columns``) are always
float64, and columns read as ``pyarrow.string()`` (``column_types``) are their text exactly as in
the file, whatever it looks like. The usual spellings of missing values (empty, ``NA``, ``NaN``,
``null``, ...) are missing (null) in columns of numbers.

A block grows where a line does not fit in it (a field of megabytes, long lines above the column
names, a long column name), up to lines of 128 MiB. Only regular files are read: a pipe or
standard input cannot be read twice, and a CSV file is read at least twice (its column types,
then its rows; some fits make several passes), so they are refused at once. A file that does
not end with a line break, and whose last value looks cut short beside the one above it, is read
as it stands with an :class:`InputWarning` that names the line.

A drone log, an ArduPilot DataFlash log (``.bin``) or a PX4 ULog (``.ulg``), is a table too
(format ``"log"``): found from its extension and checked from its first bytes, read whole into
memory once by :func:`magalign.io.logs.read_log` (raw readings by default, in nT; ``log``, a
:class:`~magalign.io.logs.LogReading`, says otherwise) and given in batches of that table.
The CSV options are refused with a log, as with Parquet.

Every problem with a file is a one-line :class:`ValueError` that names the file and, where it
can, the line and column: missing or unreadable file, unknown extension, a file that is not CSV
or Parquet, a ragged CSV row, a value that is not a number in a sensor column, an empty or
header-only file, an output that exists.

pyarrow is imported inside the functions, so that ``import magalign`` does not load it.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import sys
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import atomic_path, check_outputs, write_failure
from magalign.errors import option
from magalign.io._csvtext import (
    COMPRESSIONS,
    LONGEST_LINE_BYTES,
    End,
    InputWarning,
    as_delimiter,
    as_encoding,
    compression,
    count_lines,
    csv_lines,
    delimiter_option,
    describe_delimiter,
    detect_delimiter,
    encoding_problem,
    longest_line,
    looks_cut,
    open_bytes,
    read_end,
    read_head,
)
from magalign.io.columns import list_columns
from magalign.io.datasets import is_dataset
from magalign.io.parquet_layout import (
    PARQUET_ROW_GROUP_BYTES,
    PARQUET_ROW_GROUP_ROWS,
    dictionary_columns,
)

if TYPE_CHECKING:
    import pyarrow as pa

    from magalign.io.logs.table import LogReading

__all__ = [
    "DEFAULT_BATCH_ROWS",
    "LOG_EXTENSIONS",
    "TABLE_FORMATS",
    "InputWarning",
    "TableReader",
    "TableWriter",
    "is_table_name",
    "numeric_columns",
    "open_table",
    "open_writer",
    "table_format",
    "use_streaming_memory_pool",
]

TABLE_FORMATS: dict[str, str] = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}
"""File extension (lower case) to table format."""

LOG_EXTENSIONS = (".bin", ".ulg")
"""Extensions (lower case) of the drone logs read as tables of format ``"log"`` (never written)."""

DEFAULT_BATCH_ROWS = 32_768
"""Rows per batch: large enough that per-batch Python work is negligible beside the data's,
small enough that what a path holds per batch stays small (a batch of a wide table, a hundred
float64 columns, is 25 MiB; the fits' temporaries are some 20 float64 values a row: measured,
the command line's fit of a sensor on its own clock peaked 105 MB above its baseline at
65,536 rows a batch, 67 MB at 32,768)."""

# Bytes read from the start of a CSV file to check it is text and to estimate its row length.
_SAMPLE_BYTES = 1 << 16
# Bounds of a CSV block, the unit pyarrow parses and converts at once (and infers the column
# types from, for the first block). Measured on a 400 MB file read into Parquet: blocks of
# 0.25 to 2 MiB run equally fast (about 180 MB/s), larger ones slower. pyarrow's pool peaks at
# about 40 blocks, whatever the columns read (measured on 2,000,000 rows of nine columns,
# 150 bytes a row: 5 MB at 128 KiB, 10 MB at 256 KiB, 20 MB at 512 KiB, 39 MB at 1 MiB).
# Below 64 KiB pyarrow's per-block work would show.
_MIN_BLOCK_BYTES = 1 << 16
_MAX_BLOCK_BYTES = 1 << 18
# The first block, which the column types are inferred from, may be larger: it is read once.
_MAX_FIRST_BLOCK_BYTES = 1 << 20
# A block grown for long lines holds the longest twice over, up to this (pyarrow's limit is 2 GiB).
_LARGEST_BLOCK_BYTES = 2 * LONGEST_LINE_BYTES + _MIN_BLOCK_BYTES
# A ragged row this early in a file is most likely a logger's header above the column names.
_HEADER_LINES_HINT = 10
# Characters of a row's text quoted in a message.
_QUOTED_CHARACTERS = 40

_RAGGED = re.compile(r"Row #(\d+): Expected (\d+) columns, got (\d+): (.*)", re.DOTALL)
_RAGGED_NO_ROW = re.compile(r"Expected (\d+) columns, got (\d+)", re.DOTALL)
_CONVERSION = re.compile(
    r"In CSV column #(\d+): (?:Row #(\d+): )?CSV conversion error to (\S+): "
    r"invalid value '(.*)'",
    re.DOTALL,
)
_NOT_UTF8 = re.compile(r"In CSV column #(\d+): (?:Row #(\d+): )?.*invalid UTF8", re.DOTALL)
_DECIMAL_COMMA = re.compile(r"[+-]?\d*,\d+([eE][+-]?\d+)?")
# pyarrow's complaint about a row longer than its block.
_STRADDLING = "straddl"
# The first bytes of a compressed file, and the name that reads it.
_MAGIC = ((b"\x1f\x8b", "gzip", ".csv.gz"), (b"\x28\xb5\x2f\xfd", "zstd", ".csv.zst"))
_BZIP2 = re.compile(rb"BZh[1-9]1AY&SY")
# What a file that is not a regular file is, by its mode.
_SPECIAL_FILES = (
    (stat.S_ISFIFO, "a named pipe"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def table_format(path: str | os.PathLike[str]) -> str:
    """The format of a table file, from its extension: ``"csv"``, ``"parquet"`` or ``"log"``.

    A compressed CSV file (``.csv.gz``, ``.csv.bz2``, ``.csv.zst``) is ``"csv"``; a drone log
    (``.bin``, ``.ulg``: :data:`LOG_EXTENSIONS`) is ``"log"``, read only.

    Raises
    ------
    ValueError
        For an extension not in :data:`TABLE_FORMATS`, another compressed file, or a codec
        this pyarrow lacks.
    """
    codec = compression(path)
    if codec is not None:
        import pyarrow as pa

        if Path(path).with_suffix("").suffix.lower() != ".csv":
            known = ", ".join(".csv" + suffix for suffix in COMPRESSIONS)
            raise ValueError(
                f"{_quoted(path)} is compressed; magalign reads compressed CSV files ({known}): "
                "decompress it, or name a compressed CSV file so."
            )
        if not pa.Codec.is_available(codec):
            raise ValueError(
                f"{_quoted(path)} is {codec}-compressed, which this installation of pyarrow "
                "cannot read: decompress it first (or save it as .csv.gz)."
            )
        return "csv"
    suffix = Path(path).suffix.lower()
    if suffix in LOG_EXTENSIONS:
        return "log"
    if suffix not in TABLE_FORMATS:
        known = ", ".join(TABLE_FORMATS)
        found = f"extension {suffix!r}" if suffix else "no extension"
        raise ValueError(
            f"{_quoted(path)} has {found}; magalign reads and writes tables named {known}."
        )
    return TABLE_FORMATS[suffix]


def is_table_name(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is named as a table: ``.csv``, ``.parquet``, ``.pq``, ``.csv.gz``, ..."""
    name = Path(path)
    if compression(name) is not None:
        return name.with_suffix("").suffix.lower() == ".csv"
    return name.suffix.lower() in TABLE_FORMATS


def numeric_columns(batch: pa.RecordBatch | pa.Table, names: Sequence[str]) -> NDArray[np.float64]:
    """Columns of a batch or table as one float64 array, missing values NaN.

    Parameters
    ----------
    batch : pyarrow.RecordBatch or pyarrow.Table
        The data.
    names : sequence of str
        Columns to take, of integer, floating-point or decimal type.

    Returns
    -------
    numpy.ndarray
        Shape ``(n_rows, len(names))``, float64, a new array.

    Raises
    ------
    ValueError
        For a column of another type (text, dates, ...).
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    values = np.empty((batch.num_rows, len(names)), dtype=np.float64)
    for index, name in enumerate(names):
        column = batch.column(name)
        _require_numeric_type(name, column.type, None)
        if column.type != pa.float64():
            column = pc.cast(column, pa.float64())
        if column.null_count:
            column = pc.fill_null(column, np.nan)
        values[:, index] = column.to_numpy()
    return values


def _require_numeric_type(name: str, kind: Any, path: Path | None) -> None:
    import pyarrow as pa

    if not (
        pa.types.is_integer(kind)
        or pa.types.is_floating(kind)
        or pa.types.is_decimal(kind)
        or pa.types.is_null(kind)
    ):
        where = f" of {_quoted(path)}" if path is not None else ""
        raise ValueError(f"Column {name!r}{where} holds {kind} values, not numbers.")


class TableReader:
    """An open CSV or Parquet table, read in record batches; made by :func:`open_table`.

    Use it as a context manager, or call :meth:`close`.

    Attributes
    ----------
    path : pathlib.Path
        The file.
    format : str
        ``"csv"``, ``"parquet"`` or ``"log"``.
    column_names : list of str
        The columns, in the file's order.
    schema : pyarrow.Schema
        The columns' types; every batch of :meth:`batches` has these (for the columns asked
        for), except ``float_columns``, which are float64. For CSV, inferred from the first
        block of rows.
    skip_rows : int
        Lines skipped before the column names (CSV).
    batch_rows : int
        Rows per batch (CSV: at most as many, and about 256 KiB of text at most: batches follow
        blocks of text).
    delimiter : str
        The field delimiter (CSV; ``","`` for Parquet).
    encoding : str or None
        The encoding the file is decoded from (CSV), None for UTF-8.
    """

    def __init__(
        self,
        path: Path,
        kind: str,
        schema: pa.Schema,
        *,
        skip_rows: int,
        batch_rows: int,
        block_bytes: int,
        parquet: Any = None,
        delimiter: str = ",",
        encoding: str | None = None,
        log: Any = None,
    ):
        self.path = path
        self.format = kind
        self.schema = schema
        self.column_names: list[str] = list(schema.names)
        self.skip_rows = skip_rows
        self.batch_rows = batch_rows
        self.delimiter = delimiter
        self.encoding = encoding
        self._block_bytes = block_bytes
        self._parquet = parquet
        self.log = log  # a drone log's magalign.io.logs.LogTable (format "log")
        self._end: End | None = None  # the last lines of a CSV file without a final line break

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"<TableReader {self.format} {os.fspath(self.path)!r}, "
            f"{len(self.column_names)} columns>"
        )

    def close(self) -> None:
        """Release the file (batches are no longer available)."""
        if self._parquet is not None:
            self._parquet.close()
            self._parquet = None
        self.log = None

    def batches(
        self,
        columns: Sequence[str] | None = None,
        *,
        float_columns: Sequence[str] = (),
        column_types: Mapping[str, pa.DataType] | None = None,
    ) -> Iterator[pa.RecordBatch]:
        """Stream the table as record batches, in file order, reading only ``columns``.

        Parameters
        ----------
        columns : sequence of str, optional
            Columns to read, in the order wanted in the batches; all, in the file's order, by
            default.
        float_columns : sequence of str, optional
            Columns (among those read) whose values must be numbers; they come as float64, with
            missing values null. In a CSV file a value that is not a number there is an error
            that names its line.
        column_types : mapping of str to pyarrow.DataType, optional
            Types for columns read, in place of those of :attr:`schema` (CSV: read as such,
            e.g. ``pyarrow.string()`` to pass a column through as its text; Parquet: cast).
            ``float_columns`` take precedence.

        Yields
        ------
        pyarrow.RecordBatch
            Non-empty batches of at most about :attr:`batch_rows` rows (Parquet: exactly that
            many but the last; CSV: fewer where 256 KiB of text holds fewer rows).

        Raises
        ------
        ValueError
            For an unknown column (at once), or a problem in the file met while reading it.
        """
        wanted = self._columns(columns)
        floats = list(float_columns)
        unknown = [name for name in floats if name not in wanted]
        if unknown:
            raise ValueError(
                f"`float_columns` {', '.join(map(repr, unknown))} are not among the columns read."
            )
        overrides = dict(column_types or {})
        unknown = [name for name in overrides if name not in wanted]
        if unknown:
            raise ValueError(
                f"`column_types` {', '.join(map(repr, unknown))} are not among the columns read."
            )
        if self.format == "parquet":
            return self._parquet_batches(wanted, floats, overrides)
        if self.format == "log":
            return self._log_batches(wanted, overrides)
        return self._csv_batches(wanted, floats, overrides)

    numeric_columns = staticmethod(numeric_columns)

    def _columns(self, columns: Sequence[str] | None) -> list[str]:
        if columns is None:
            return list(self.column_names)
        wanted = list(columns)
        known = set(self.column_names)
        missing = [name for name in wanted if name not in known]
        if missing:
            raise ValueError(
                f"No column {missing[0]!r} in {_quoted(self.path)} "
                f"(columns: {list_columns(self.column_names)})."
            )
        if len(set(wanted)) != len(wanted):
            raise ValueError(f"Columns asked for twice: {', '.join(wanted)}.")
        return wanted

    def _parquet_batches(
        self, wanted: list[str], floats: list[str], overrides: dict[str, Any]
    ) -> Iterator[pa.RecordBatch]:
        import pyarrow as pa

        if self._parquet is None:
            raise ValueError(f"{_quoted(self.path)} is closed.")
        for name in floats:
            _require_numeric_type(name, self.schema.field(name).type, self.path)
        casts = {**overrides, **{name: pa.float64() for name in floats}}
        casts = {name: kind for name, kind in casts.items() if self.schema.field(name).type != kind}
        return self._parquet_stream(wanted, casts)

    def _parquet_stream(self, wanted: list[str], casts: dict[str, Any]) -> Iterator[pa.RecordBatch]:
        import pyarrow as pa
        import pyarrow.compute as pc

        try:
            for batch in self._parquet.iter_batches(batch_size=self.batch_rows, columns=wanted):
                if batch.num_rows == 0:
                    continue
                if batch.schema.names != wanted:
                    batch = batch.select(wanted)
                if casts:
                    arrays = [
                        pc.cast(column, casts[name]) if name in casts else column
                        for name, column in zip(wanted, batch.columns, strict=True)
                    ]
                    batch = pa.RecordBatch.from_arrays(arrays, names=wanted)
                yield batch
        except (pa.ArrowException, OSError) as error:
            raise ValueError(f"Cannot read {_quoted(self.path)}: {_one_line(error)}.") from None

    def _log_batches(
        self, wanted: list[str], overrides: dict[str, Any]
    ) -> Iterator[pa.RecordBatch]:
        """Batches of a drone log's table, already in memory; every column is float64."""
        import pyarrow as pa
        import pyarrow.compute as pc

        if self.log is None:
            raise ValueError(f"{_quoted(self.path)} is closed.")
        table = self.log.table.select(wanted)
        for batch in table.to_batches(max_chunksize=self.batch_rows):
            if batch.num_rows == 0:
                continue
            if overrides:
                arrays = [
                    pc.cast(column, overrides[name]) if name in overrides else column
                    for name, column in zip(wanted, batch.columns, strict=True)
                ]
                batch = pa.RecordBatch.from_arrays(arrays, names=wanted)
            yield batch

    def _csv_batches(
        self, wanted: list[str], floats: list[str], overrides: dict[str, Any]
    ) -> Iterator[pa.RecordBatch]:
        import pyarrow as pa
        import pyarrow.csv as csv

        # The types found at opening, so that every batch has the same schema.
        types = {name: self.schema.field(name).type for name in wanted}
        types.update(overrides)
        types.update({name: pa.float64() for name in floats})
        convert = csv.ConvertOptions(include_columns=wanted, column_types=types)
        rows = 0
        try:
            for batch in self._csv_stream(convert):
                rows += batch.num_rows
                yield batch
        except pa.ArrowInvalid as error:
            raise self._csv_error(error, floats, rows) from None
        except (pa.ArrowException, OSError) as error:
            raise ValueError(_unreadable(self.path, error)) from None

    def _csv_stream(self, convert: Any, limit: int | None = None) -> Iterator[pa.RecordBatch]:
        """The file's non-empty batches of at most :attr:`batch_rows` rows, in order.

        Where a row does not fit in pyarrow's block (a field of megabytes), the block grows to
        hold the file's longest line twice over and the file is read again from the start,
        the rows already given skipped: every row comes once, in order. ``limit``: at most so
        many rows (the rest is not read).
        """
        import pyarrow as pa
        import pyarrow.csv as csv

        given = 0
        while True:
            seen = 0
            try:
                with pa.input_stream(str(self.path)) as stream:
                    reader = csv.open_csv(
                        stream,
                        read_options=self._read_options(),
                        parse_options=self._parse_options(),
                        convert_options=convert,
                    )
                    for batch in reader:
                        if seen + batch.num_rows <= given:
                            seen += batch.num_rows
                            continue
                        if seen < given:
                            batch = batch.slice(given - seen)
                        seen = given
                        for start in range(0, batch.num_rows, self.batch_rows):
                            part = batch.slice(start, self.batch_rows)
                            seen += part.num_rows
                            given += part.num_rows
                            yield part
                            if limit is not None and given >= limit:
                                return
                return
            except pa.ArrowInvalid as error:
                if _STRADDLING not in str(error):
                    raise
                self._grow_block()

    def _grow_block(self) -> None:
        """A block that holds the longest line twice over (or four times the last one)."""
        if self._block_bytes >= _LARGEST_BLOCK_BYTES:
            raise ValueError(
                f"Cannot read {_quoted(self.path)}: a row is longer than "
                f"{LONGEST_LINE_BYTES >> 20} MiB, more than magalign reads as one row."
            )
        longest = longest_line(self.path)
        if longest > LONGEST_LINE_BYTES:
            raise ValueError(
                f"Cannot read {_quoted(self.path)}: a line is {longest / (1 << 20):.0f} MiB "
                f"long, more than the {LONGEST_LINE_BYTES >> 20} MiB magalign reads as one line."
            )
        grown = max(4 * self._block_bytes, 2 * longest + _MIN_BLOCK_BYTES)
        self._block_bytes = min(grown, _LARGEST_BLOCK_BYTES)

    def _read_options(self) -> Any:
        import pyarrow.csv as csv

        # One thread: pyarrow then knows the line of a ragged row, and measured no slower.
        return csv.ReadOptions(
            skip_rows=self.skip_rows,
            block_size=self._block_bytes,
            use_threads=False,
            encoding=self.encoding or "utf8",
        )

    def _parse_options(self) -> Any:
        import pyarrow.csv as csv

        return csv.ParseOptions(delimiter=self.delimiter)

    def line_of(self, row: int) -> str:
        """Where the 0-based data row ``row`` is, for a message: ``"line 12"`` or ``"row 11"``.

        CSV lines count from 1 with the lines skipped and the column names, and assume one line
        a row (no blank lines, no line breaks inside quoted fields).
        """
        if self.format == "csv":
            return f"line {self.skip_rows + 2 + row}"
        if self.format == "log" and self.log is not None and row < self.log.table.num_rows:
            time = self.log.table.column("time")[row].as_py()
            return f"row {row + 1} (time {time:.6f} s)"
        if self.format == "parquet" and hasattr(self._parquet, "line_of"):  # a dataset
            return str(self._parquet.line_of(row))
        return f"row {row + 1}"

    def _csv_error(self, error: Exception, floats: list[str], rows_before: int) -> ValueError:
        """A one-line message for pyarrow's complaint about this CSV file."""
        text = str(error)
        where = _quoted(self.path)
        ragged = _RAGGED.search(text)
        if ragged:
            line, expected, got, row_text = ragged.groups()
            hint = ""
            if int(line) <= self.skip_rows + _HEADER_LINES_HINT:
                hint = (
                    "; if lines above the column names hold other text (a logger's header), "
                    f"skip them ({option('skip_rows')})"
                )
            elif self._end is not None and row_text.strip() == self._end.last.strip():
                hint = (
                    "; it is the last line, and the file ends there without a line break: "
                    "it looks cut short"
                )
            return ValueError(
                f"Cannot read {where}: line {line} has {_fields(got)}, expected {expected} as in "
                f"the column names (line {self.skip_rows + 1}): "
                f"{_excerpt(row_text)}{hint}."
            )
        ragged = _RAGGED_NO_ROW.search(text)
        if ragged:
            expected, got = ragged.groups()
            return ValueError(
                f"Cannot read {where}: a row has {_fields(got)}, expected {expected} as in the "
                "column names."
            )
        conversion = _CONVERSION.search(text)
        if conversion:
            index, line, kind, value = conversion.groups()
            name = self.column_names[int(index)] if int(index) < len(self.column_names) else "?"
            if line is None:
                # Older pyarrow names no row: find it by reading the column again, as text.
                row = self._find_value(name, value, rows_before)
                line = None if row is None else str(self.skip_rows + 2 + row)
            place = f"line {line} " if line is not None else ""
            if name in floats:
                hint = ""
                if _DECIMAL_COMMA.fullmatch(value.strip()):
                    hint = (
                        "; numbers are read with a decimal point, the fields separated by "
                        f"{describe_delimiter(self.delimiter)}"
                    )
                return ValueError(
                    f"Cannot read {where}: {place}holds {value!r} in column {name!r}, which "
                    f"is not a number{hint}."
                )
            return ValueError(
                f"Cannot read {where}: {place}holds {value!r} in column {name!r}, which is "
                f"not of the type {kind} that the first rows of the column suggest (a CSV "
                "column's type is inferred from its first rows)."
            )
        not_utf8 = _NOT_UTF8.search(text)
        if not_utf8:
            index, line = not_utf8.groups()
            name = self.column_names[int(index)] if int(index) < len(self.column_names) else "?"
            place = f"line {line}" if line is not None else "a line"
            return ValueError(
                f"Cannot read {where}: {place} is not UTF-8 text (in column {name!r}); give the "
                f"file's encoding, e.g. {option('encoding', repr('cp1252'), flag_value='cp1252')}."
            )
        if "Could not skip initial" in text:
            return ValueError(
                f"{where} has fewer than {self.skip_rows + 1} lines: nothing is left for the "
                f"column names after skipping {self.skip_rows} (check {option('skip_rows')})."
            )
        if "Empty CSV file" in text:
            if self.skip_rows:
                return ValueError(
                    f"{where} has nothing after the {self.skip_rows} lines skipped: no column "
                    "names."
                )
            return ValueError(f"{where} is empty: no column names.")
        return ValueError(f"Cannot read {where}: {_one_line(error)}.")

    def _find_value(self, name: str, value: str, start: int) -> int | None:
        """The 0-based data row of the first ``value`` in column ``name`` at or after ``start``.

        Only for messages: pyarrow names the bad value but not its row, so the column is read
        again as text. ``None`` if that fails.
        """
        import pyarrow as pa
        import pyarrow.compute as pc
        import pyarrow.csv as csv

        convert = csv.ConvertOptions(include_columns=[name], column_types={name: pa.string()})
        rows = 0
        try:
            for batch in self._csv_stream(convert):
                if rows + batch.num_rows > start:
                    hits = pc.equal(batch.column(0), value)
                    index = int(pc.index(hits, True).as_py())
                    if index >= 0 and rows + index >= start:
                        return rows + index
                rows += batch.num_rows
        except (pa.ArrowException, OSError, ValueError):
            return None
        return None


def open_table(
    path: str | os.PathLike[str],
    *,
    skip_rows: int = 0,
    batch_rows: int = DEFAULT_BATCH_ROWS,
    delimiter: str | None = None,
    encoding: str | None = None,
    log: LogReading | None = None,
) -> TableReader:
    """Open a CSV or Parquet table, or a drone log, for reading in batches.

    Reads only the start of the file (CSV: the lines up to the column names and the first block
    of rows, for the column types, and the last 64 KiB; Parquet: the footer).

    Parameters
    ----------
    path : str or os.PathLike
        A ``.csv``, ``.parquet`` or ``.pq`` file, or a compressed CSV file (``.csv.gz``,
        ``.csv.bz2``, ``.csv.zst``), decompressed as it streams; or a drone log, ArduPilot
        DataFlash (``.bin``) or PX4 ULog (``.ulg``), read whole by
        :func:`magalign.io.logs.read_log` (kept in memory for the next opening).
    skip_rows : int, optional
        CSV only: lines before the column names to skip (e.g. 2 for a logger that writes
        ``Fs,50.00`` and ``Initialization time,60`` above ``mx,my,mz``).
    batch_rows : int, optional
        Rows per batch of :meth:`TableReader.batches` (CSV: at most as many).
    delimiter : str, optional
        CSV only: the character between fields (``"tab"`` for a tab, or the tab itself). By default
        the commonest of ``,`` ``;`` tab ``|`` in the line of column names, with an
        :class:`InputWarning` that says so when it is not ``,``.
    encoding : str, optional
        CSV only: the file's text encoding, any Python codec (``"cp1252"``, ``"latin-1"``,
        ``"utf-16"``), decoded as the file streams. By default UTF-8, with or without a
        byte-order mark.
    log : LogReading, optional
        Drone logs only: raw readings or as logged, and their unit (default:
        ``LogReading()``, raw, nT). Ignored for a CSV or Parquet file.

    Returns
    -------
    TableReader

    Raises
    ------
    ValueError
        For a missing, unreadable, empty or header-only file, one that is not a regular file (a
        pipe, a device), an unknown extension, a file that is not of its format or encoding, a
        ragged CSV row among the first, or repeated column names.

    Warns
    -----
    InputWarning
        For a delimiter found rather than given, other than ``,``; for a CSV file without a
        final line break whose last value looks cut short.
    """
    if isinstance(skip_rows, bool) or int(skip_rows) != skip_rows or skip_rows < 0:
        raise ValueError(
            f"Expected {option('skip_rows')} to be a whole number >= 0, got {skip_rows!r}."
        )
    if isinstance(batch_rows, bool) or int(batch_rows) != batch_rows or batch_rows < 1:
        raise ValueError(f"Expected `batch_rows` to be a whole number >= 1, got {batch_rows!r}.")
    given_delimiter = as_delimiter(delimiter)
    codec = as_encoding(encoding)
    file_path = Path(path)
    if is_dataset(file_path):  # a folder of Parquet files, or a glob (magalign.io.datasets)
        options = {"skip_rows": skip_rows, "delimiter": delimiter, "encoding": encoding}
        return _open_dataset(file_path, int(batch_rows), options)
    _require_regular_file(file_path)
    kind = table_format(file_path)
    if not file_path.exists():
        raise ValueError(f"{_quoted(path)} does not exist.")
    if file_path.is_dir():
        raise ValueError(f"{_quoted(path)} is a folder, not a {kind.upper()} file.")
    if kind == "parquet":
        for name, value in (("skip_rows", skip_rows), ("delimiter", delimiter)):
            if value:
                raise ValueError(
                    f"{option(name)} applies to CSV files only; {_quoted(path)} is a Parquet file."
                )
        if encoding is not None:
            raise ValueError(
                f"{option('encoding')} applies to CSV files only; {_quoted(path)} is a "
                "Parquet file."
            )
        return _open_parquet(file_path, int(batch_rows))
    if kind == "log":
        for name, value in (("skip_rows", skip_rows), ("delimiter", delimiter)):
            if value:
                raise ValueError(
                    f"{option(name)} applies to CSV files only; {_quoted(path)} is a drone log."
                )
        if encoding is not None:
            raise ValueError(
                f"{option('encoding')} applies to CSV files only; {_quoted(path)} is a drone log."
            )
        return _open_log(file_path, int(batch_rows), log)
    return _open_csv(file_path, int(skip_rows), int(batch_rows), given_delimiter, codec)


def _require_regular_file(path: Path) -> None:
    """Refuse standard input, pipes, devices and sockets: a table is read more than once."""
    if os.fspath(path) == "-" and not path.exists():
        raise ValueError(
            "Standard input ('-') is not read: a recording is read more than once (its columns, "
            "then its rows; some fits make several passes). Save it to a .csv or .parquet file "
            "and give that file."
        )
    try:
        mode = path.stat().st_mode
    except OSError:
        return  # a missing file: said below
    for test, what in _SPECIAL_FILES:
        if test(mode):
            raise ValueError(
                f"{_quoted(path)} is {what}, not a regular file: a recording is read more than "
                "once (its columns, then its rows; some fits make several passes), which a "
                "stream cannot be. Save the stream to a .csv or .parquet file and give that file."
            )


def _open_log(path: Path, batch_rows: int, log: LogReading | None) -> TableReader:
    from magalign.io.logs.table import read_log

    content = read_log(path, log)
    return TableReader(
        path,
        "log",
        content.table.schema,
        skip_rows=0,
        batch_rows=batch_rows,
        block_bytes=0,
        log=content,
    )


def _open_dataset(path: Path, batch_rows: int, csv_options: dict[str, Any]) -> TableReader:
    """A dataset (a folder or a glob of Parquet files) as one Parquet table."""
    from magalign.io.datasets import open_dataset

    for name, value in csv_options.items():
        if value:
            raise ValueError(
                f"{option(name)} applies to CSV files only; {_quoted(path)} is a Parquet dataset."
            )
    dataset = open_dataset(path, buffer_size=PARQUET_READ_BUFFER_BYTES)  # as _open_parquet
    return TableReader(
        path,
        "parquet",
        dataset.schema_arrow,
        skip_rows=0,
        batch_rows=batch_rows,
        block_bytes=0,
        parquet=dataset,
    )


def _open_parquet(path: Path, batch_rows: int) -> TableReader:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if path.stat().st_size == 0:
        raise ValueError(f"{_quoted(path)} is empty.")
    try:
        # pre_buffer=False: stream row groups as read (the default buffers ahead, so memory
        # grows with the file). buffer_size: read each column chunk through a buffer of that
        # size, where pyarrow otherwise reads a row group's whole column chunks at once, so
        # that memory grows with the file's row groups (8 MiB a column at 2**20 rows).
        parquet = pq.ParquetFile(str(path), pre_buffer=False, buffer_size=PARQUET_READ_BUFFER_BYTES)
    except PermissionError as error:
        raise ValueError(f"Cannot read {_quoted(path)}: {error.strerror}.") from None
    except (pa.ArrowException, OSError) as error:
        raise ValueError(
            f"{_quoted(path)} is not a Parquet file, or is damaged: {_one_line(error)}."
        ) from None
    schema = parquet.schema_arrow
    reader = TableReader(
        path, "parquet", schema, skip_rows=0, batch_rows=batch_rows, block_bytes=0, parquet=parquet
    )
    try:
        _require_unique(schema.names, path)
        if parquet.metadata.num_rows == 0:
            raise ValueError(f"{_quoted(path)} has column names but no rows.")
    except ValueError:
        reader.close()
        raise
    return reader


def _open_csv(
    path: Path, skip_rows: int, batch_rows: int, delimiter: str | None, encoding: str | None
) -> TableReader:
    import pyarrow as pa

    try:
        with open_bytes(path) as handle:
            sample = handle.read(_SAMPLE_BYTES)
        if not sample:
            raise ValueError(f"{_quoted(path)} is empty: no column names.")
        if sample.startswith(b"PAR1"):
            raise ValueError(f"{_quoted(path)} is a Parquet file, not CSV; name it .parquet.")
        if compression(path) is None:
            _refuse_compressed(sample, path)
        problem = encoding_problem(sample, path, encoding)
        if problem:
            raise ValueError(problem)
        head = read_head(path, skip_rows, encoding)
        end = read_end(path, encoding)
    except OSError as error:
        raise ValueError(_unreadable(path, error)) from None
    if delimiter is None:
        delimiter = "," if head.header is None else detect_delimiter(head.header)
        if delimiter != ",":
            warnings.warn(
                f"{_quoted(path)} is read as {describe_delimiter(delimiter)}-separated, the "
                f"delimiter of its column names (give {delimiter_option(delimiter)} to say so).",
                InputWarning,
                stacklevel=3,
            )
    # The first block must hold the lines skipped and the column names, with rows to spare.
    header_bytes = 2 * head.utf8_bytes + _MIN_BLOCK_BYTES
    block_bytes = max(
        _block_bytes(sample, skip_rows, batch_rows, _MAX_FIRST_BLOCK_BYTES), header_bytes
    )
    # The schema is set below, once the first block has been read through this reader's options.
    reader = TableReader(
        path,
        "csv",
        pa.schema([]),
        skip_rows=skip_rows,
        batch_rows=batch_rows,
        block_bytes=min(block_bytes, _LARGEST_BLOCK_BYTES),
        delimiter=delimiter,
        encoding=encoding,
    )
    reader._end = end
    first_block = reader._block_bytes
    schema, has_rows = _first_block(reader)
    if reader._block_bytes == first_block:  # not grown for long lines: the rows' own size
        reading = _block_bytes(sample, skip_rows, batch_rows, _MAX_BLOCK_BYTES)
        reader._block_bytes = min(max(reading, header_bytes), first_block)
    _require_unique(schema.names, path)
    if not has_rows:
        raise ValueError(f"{_quoted(path)} has column names but no rows.")
    if end is not None and end.above:
        _warn_if_cut(reader, end, schema.names)
    # A column empty in the first block has no type yet; text holds whatever comes later.
    schema = pa.schema(
        [
            field.with_type(pa.string()) if pa.types.is_null(field.type) else field
            for field in schema
        ]
    )
    reader.schema = schema
    reader.column_names = list(schema.names)
    return reader


def _refuse_compressed(sample: bytes, path: Path) -> None:
    """Refuse a compressed file whose name does not say so, naming the name that reads it."""
    found = [(codec, name) for magic, codec, name in _MAGIC if sample.startswith(magic)]
    if _BZIP2.match(sample):
        found.append(("bz2", ".csv.bz2"))
    for codec, name in found:
        raise ValueError(
            f"{_quoted(path)} is {codec}-compressed, not CSV text; name it {name} to read it."
        )


def _unreadable(path: Path, error: Exception) -> str:
    """A one-line message for a file that cannot be read (or decompressed)."""
    codec = compression(path)
    reason = getattr(error, "strerror", None)
    if reason or codec is None:
        return f"Cannot read {_quoted(path)}: {reason or _one_line(error)}."
    return (
        f"Cannot read {_quoted(path)}: it is not {codec}-compressed, or is damaged or truncated "
        f"({_one_line(error)})."
    )


def _first_block(reader: TableReader) -> tuple[pa.Schema, bool]:
    """The schema pyarrow infers from the first block, and whether the file has a data row.

    The block grows, as in :meth:`TableReader._csv_stream`, where a row does not fit in it.
    """
    import pyarrow as pa
    import pyarrow.csv as csv

    while True:
        try:
            with pa.input_stream(str(reader.path)) as stream:
                streaming = csv.open_csv(
                    stream,
                    read_options=reader._read_options(),
                    parse_options=reader._parse_options(),
                )
                schema = streaming.schema
                has_rows = any(batch.num_rows for batch in _first_batches(streaming))
            return schema, has_rows
        except pa.ArrowInvalid as error:
            if _STRADDLING in str(error):
                reader._grow_block()
                continue
            raise reader._csv_error(error, [], 0) from None
        except (pa.ArrowException, OSError) as error:
            raise ValueError(_unreadable(reader.path, error)) from None


def _first_batches(streaming: Any) -> Iterator[Any]:
    """The batches of a reader up to the first non-empty one."""
    for batch in streaming:
        yield batch
        if batch.num_rows:
            return


def _warn_if_cut(reader: TableReader, end: End, names: Sequence[str]) -> None:
    """Warn where the last line, without its line break, ends in a value that looks cut."""
    last = end.last.split(reader.delimiter)
    above = end.above.split(reader.delimiter)
    if '"' in end.last + end.above or len(last) != len(names) or len(above) != len(names):
        return  # quoted fields, or a ragged row that reading refuses with its line
    if not looks_cut(last[-1], above[-1]):
        return
    line = count_lines(reader.path)
    warnings.warn(
        f"{_quoted(reader.path)} ends without a line break, and its last value, "
        f"{last[-1].strip()!r} in column {names[-1]!r} on line {line}, looks cut short beside "
        f"the one above it ({above[-1].strip()!r}): the file may be truncated. The row is read "
        "as it stands; check the end of the file.",
        InputWarning,
        stacklevel=4,
    )


def _block_bytes(sample: bytes, skip_rows: int, batch_rows: int, largest: int) -> int:
    """CSV block size for batches of about ``batch_rows`` rows, within the bounds above."""
    lines = sample.split(b"\n")[skip_rows + 1 : -1]  # data rows wholly inside the sample
    row_bytes = (sum(len(line) + 1 for line in lines) / len(lines)) if lines else 64.0
    return int(min(max(batch_rows * row_bytes, _MIN_BLOCK_BYTES), largest))


# The buffer through which a Parquet column chunk is read (pyarrow's ``buffer_size``). Measured
# on row groups of 2**20 rows, six columns read in batches of 65,536 rows: 64 KiB to 1 MiB read
# as fast as whole column chunks, and pyarrow's pool peaks at 22 MB instead of 78 MB.
PARQUET_READ_BUFFER_BYTES = 1 << 16


def use_streaming_memory_pool() -> str:
    """Make jemalloc pyarrow's memory pool, where this pyarrow has it; the pool's name.

    For a process that streams files of any size, the command line's: pyarrow's usual pool,
    mimalloc, keeps more resident than jemalloc for the same batches (measured streaming six
    float64 columns of 2,000,000 Parquet rows into a fit's chunks: 79 MB above the process's
    baseline with mimalloc, 59 MB with jemalloc). Called before pyarrow is first imported, it
    sets ``ARROW_DEFAULT_MEMORY_POOL`` (unless set), which pyarrow's C++ parts read once and
    use for their own buffers too; later, it sets only the pool that pyarrow's Python calls
    use (72 MB in the measurement above). The pool is the whole process's, so the library
    never calls this; buffers already allocated stay with the pool that made them. Where
    jemalloc is missing, or the variable names another pool (the user's choice), the pool is
    left as it is.
    """
    chosen = os.environ.get(_POOL_VARIABLE)
    if chosen is not None and chosen != "jemalloc":
        return chosen
    if "pyarrow" not in sys.modules and sys.platform == "linux":  # jemalloc in its wheels
        os.environ[_POOL_VARIABLE] = "jemalloc"
    import pyarrow as pa

    try:
        pool = pa.jemalloc_memory_pool()
    except NotImplementedError:  # a build of pyarrow without it
        return str(pa.default_memory_pool().backend_name)
    pa.set_memory_pool(pool)
    return str(pool.backend_name)


# The variable that chooses the pool of pyarrow's C++ parts, read when pyarrow is first used.
_POOL_VARIABLE = "ARROW_DEFAULT_MEMORY_POOL"


class TableWriter:
    """A CSV or Parquet file being written; made by :func:`open_writer`.

    Batches go to a temporary file beside :attr:`path`, which is renamed onto :attr:`path` by
    :meth:`close` (or at the end of a ``with`` block without an exception). On an exception in
    the block, or :meth:`abort`, the temporary file is removed and :attr:`path` is untouched.

    Attributes
    ----------
    path : pathlib.Path
        The output file.
    format : str
        ``"csv"`` or ``"parquet"``.
    schema : pyarrow.Schema
        The columns every batch must have.
    rows_written : int
        Rows written so far.
    """

    def __init__(self, path: Path, kind: str, schema: pa.Schema):
        self.path = path
        self.format = kind
        self.schema = schema
        self.rows_written = 0
        self.replace = False  # whether closing may replace an existing file
        self._stack = contextlib.ExitStack()
        self._writer: Any = None
        self._pending: list[Any] = []  # Parquet batches gathered into the next row group
        self._pending_rows = self._pending_bytes = 0

    def _start(self) -> None:
        """Create the temporary file and the pyarrow writer on it."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        temporary = self._stack.enter_context(atomic_path(self.path, replace=self.replace))
        if self.format == "parquet":
            self._writer = pq.ParquetWriter(
                str(temporary), self.schema, use_dictionary=dictionary_columns(self.schema)
            )
            return
        sink = self._stack.enter_context(pa.OSFile(str(temporary), "wb"))
        codec = compression(self.path)
        if codec is not None:  # .csv.gz, ...: closed (and finished) before the file itself
            sink = self._stack.enter_context(pa.CompressedOutputStream(sink, codec))
        # The column names as a person writes them (pyarrow would quote every one).
        sink.write((",".join(_csv_field(name) for name in self.schema.names) + "\n").encode())
        self._writer = _CsvLines(sink)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __repr__(self) -> str:
        state = "open" if self._writer is not None else "closed"
        return f"<TableWriter {self.format} {os.fspath(self.path)!r}, {state}>"

    def write_batch(self, batch: pa.RecordBatch) -> None:
        """Append a record batch with the writer's schema."""
        self._write(batch, "write_batch")

    def write_table(self, table: pa.Table) -> None:
        """Append a table with the writer's schema."""
        self._write(table, "write_table")

    def _write(self, data: Any, method: str) -> None:

        if self._writer is None:
            raise ValueError(f"Output {_quoted(self.path)} is already closed.")
        if not data.schema.equals(self.schema):
            raise ValueError(
                f"Data for {_quoted(self.path)} have the columns {_describe(data.schema)}, "
                f"not {_describe(self.schema)}."
            )
        if self.format == "parquet":
            self._pending.extend(data.to_batches() if method == "write_table" else [data])
            self._pending_rows += data.num_rows
            self._pending_bytes += data.nbytes
            if (
                self._pending_rows >= PARQUET_ROW_GROUP_ROWS
                or self._pending_bytes >= PARQUET_ROW_GROUP_BYTES
            ):
                self._flush()
        else:
            self._call(method, data)
        self.rows_written += data.num_rows

    def _flush(self) -> None:
        """Write the gathered Parquet batches as one row group."""
        import pyarrow as pa

        if self._pending:
            table = pa.Table.from_batches(self._pending, schema=self.schema)
            self._pending, self._pending_rows, self._pending_bytes = [], 0, 0
            self._call("write_table", table, row_group_size=table.num_rows)

    def _call(self, method: str, data: Any, **options: Any) -> None:
        import pyarrow as pa

        try:
            getattr(self._writer, method)(data, **options)
        except (pa.ArrowException, OSError) as error:
            self.abort()
            raise write_failure(self.path, error) from None

    def close(self) -> None:
        """Finish the file and rename it onto :attr:`path`."""
        import pyarrow as pa

        if self._writer is None:
            return
        self._flush()
        writer, self._writer = self._writer, None
        try:
            writer.close()
        except (pa.ArrowException, OSError) as error:
            self._stack.__exit__(type(error), error, None)
            raise write_failure(self.path, error) from None
        self._stack.close()

    def abort(self) -> None:
        """Remove the temporary file; :attr:`path` is not touched."""
        self._pending = []
        writer, self._writer = self._writer, None
        if writer is not None:
            with contextlib.suppress(Exception):
                writer.close()
        # Leaving the stack as if by an exception: atomic_path then skips the rename.
        self._stack.__exit__(RuntimeError, RuntimeError("aborted"), None)


CSV_WRITE_ROWS = 8192
"""Rows turned into CSV text at once by :class:`TableWriter` (the text of a slice, then the
next): a few MB at ten columns, and few enough calls that their cost does not show."""


class _CsvLines:
    """What :class:`TableWriter` asks of pyarrow's CSV writer, fields as :func:`csv_lines` writes.

    Text comes out as it was read, quoted only where it must be.
    """

    def __init__(self, sink: Any):
        self._sink = sink

    def write_batch(self, batch: pa.RecordBatch) -> None:
        # A slice at a time: the text of a row is made twice over (its fields, then the line),
        # about 40 bytes a value each time, so that a whole batch of 65,536 rows and ten columns
        # would hold some 50 MB at once.
        for start in range(0, batch.num_rows, CSV_WRITE_ROWS):
            self._sink.write(csv_lines(batch.slice(start, CSV_WRITE_ROWS)))

    def write_table(self, table: pa.Table) -> None:
        for batch in table.to_batches():
            self.write_batch(batch)

    def close(self) -> None:
        """Nothing to finish: the file is closed with the writer's stack."""


def open_writer(
    path: str | os.PathLike[str],
    schema: pa.Schema,
    *,
    force: bool = False,
    inputs: Sequence[str | os.PathLike[str]] = (),
) -> TableWriter:
    """Open a CSV or Parquet file for writing record batches, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The output; its extension chooses the format (:data:`TABLE_FORMATS`).
    schema : pyarrow.Schema
        The columns of every batch to be written.
    force : bool, optional
        Replace an existing ``path``. Never an input.
    inputs : sequence of str or os.PathLike, optional
        Files being read; ``path`` may be none of them, even with ``force``.

    Returns
    -------
    TableWriter
        Use it as a context manager: the file appears under ``path`` when the block ends
        without an exception.

    Raises
    ------
    ValueError
        For an unknown extension, a missing folder, an existing output without ``force``, or
        an output that is an input.
    """
    import pyarrow as pa

    target = Path(path)
    kind = table_format(target)
    if kind == "log":
        raise ValueError(
            f"{_quoted(path)} is named as a drone log, which magalign reads but does not "
            f"write; name the output {', '.join(TABLE_FORMATS)}."
        )
    check_outputs([path], inputs=inputs, force=force)  # magalign._atomic: the output contract
    writer = TableWriter(target, kind, schema)
    writer.replace = force
    try:
        writer._start()
    except (pa.ArrowException, OSError) as error:
        writer.abort()
        raise write_failure(path, error) from None
    except BaseException:
        writer.abort()
        raise
    return writer


def _require_unique(names: Sequence[str], path: Path) -> None:
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ValueError(
                f"{_quoted(path)} has two columns named {name!r}; column names must be unique."
            )
        seen.add(name)


def _csv_field(text: str) -> str:
    """``text`` as a CSV field, quoted only where needed.

    A name that begins with U+FEFF is quoted too: first in a file, it would be read as the
    file's byte-order mark and lose the character.
    """
    if (
        any(character in text for character in ',"\r\n')
        or text != text.strip()
        or text.startswith("\ufeff")
    ):
        return '"' + text.replace('"', '""') + '"'
    return text


def _quoted(path: str | os.PathLike[str]) -> str:
    return repr(os.fspath(path))


def _one_line(error: BaseException) -> str:
    """An exception's message on one line, without a trailing full stop."""
    return " ".join(str(error).split()).rstrip(".")


def _fields(count: str) -> str:
    return "1 field" if count == "1" else f"{count} fields"


def _excerpt(text: str) -> str:
    text = text.strip()
    if len(text) > _QUOTED_CHARACTERS:
        text = text[:_QUOTED_CHARACTERS] + "..."
    return repr(text)


def _describe(schema: pa.Schema) -> str:
    """A schema on one line: ``name: type, ...``."""
    return ", ".join(f"{field.name}: {field.type}" for field in schema)
