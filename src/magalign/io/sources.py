"""A CSV or Parquet file, or a drone log, as a source of chunks: the rows asked for, every pass.

:class:`FileSource` is the file side of :class:`magalign.reductions.sources.ChunkSource`: each
call of :meth:`~FileSource.chunks` streams the file once more, batch by batch, reading only the
columns asked for, as named float64 arrays (``(m, 3)`` for a sensor, ``(m,)`` for a single
column such as a time). A row with a missing or non-finite value in any of them is skipped and
counted, never silently: :attr:`~FileSource.rows_skipped`, of which
:attr:`~FileSource.rows_at_start` and :attr:`~FileSource.rows_at_end` are the runs before the
first complete row and after the last (a drone log's later compasses have no value outside
their span of the first compass's instants). Values stay in the file's unit; whoever fits them
records it.

A fit that needs evenly sampled rows (the delay fit) gives ``refuse_missing``: the runs at the
start and end are then still skipped, since the rows between them keep their constant rate, but
a missing row between complete ones, which would join rows that are not neighbours, is refused.

A finite value too large for the fits' sums is refused with its line and column: the sums hold
products of up to four values (the squared rows of the paper's method, the intrinsic fit's
quadratic terms), so a magnitude above :data:`LARGEST_VALUE` (about 8e73, in any unit; no
magnetometer reads anything near it) could overflow them, over up to 2**40 rows.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from magalign.errors import DegenerateDataError
from magalign.io.logs.table import LogReading
from magalign.io.tables import DEFAULT_BATCH_ROWS, TableReader, numeric_columns, open_table
from magalign.reductions.sources import Chunk

__all__ = ["LARGEST_VALUE", "FileSource"]

LARGEST_VALUE = float((np.finfo(np.float64).max / 2.0**42) ** 0.25)
"""The largest magnitude read into a fit: 2**40 fourth powers of it sum to a finite number
(with a factor 4 to spare for rounding and products of several columns)."""

Progress = Callable[[int], None]
"""Called with the number of rows read so far in the current pass."""


class FileSource:
    """The rows of a file's columns, in chunks, skipping rows with a missing value.

    Use it as a context manager (the file stays open between passes), or call :meth:`close`.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.csv``, ``.parquet`` or ``.pq`` file.
    arrays : mapping of str to sequence of str
        The name of each array of the chunks and the columns it is made of: three for a
        sensor (x, y, z), one for a single column.
    skip_rows : int, optional
        CSV only: lines before the column names.
    progress : callable, optional
        Called with the rows read so far in each pass.
    batch_rows : int, optional
        Rows per batch read from the file (:func:`magalign.io.tables.open_table`).
    delimiter, encoding : str, optional
        CSV only: how the text is read (:func:`magalign.io.tables.open_table`).
    log : LogReading, optional
        For a drone log (``.bin``, ``.ulg``): raw or as logged, and the unit of its compass
        columns (:func:`magalign.io.tables.open_table`).
    refuse_missing : str, optional
        Why no row between complete rows may be left out (``"the delay fit needs evenly
        sampled rows"``): a pass that meets a row with a missing value after a complete row and
        before another then ends with a :class:`ValueError` that says so, how many and where
        the first is; the runs before the first complete row and after the last are skipped
        and counted all the same. By default every such row is skipped and counted.

    Attributes
    ----------
    names : tuple of str
        The arrays' names.
    passes : int
        Passes completed.
    rows_read, rows_used : int
        Rows of the file, and those with every value finite, in the last complete pass.
    rows_at_start, rows_at_end : int
        Of the rows skipped in the last complete pass, those before the first complete row and
        those after the last (every row, at the start, where none is complete).

    Raises
    ------
    ValueError
        For a file that cannot be opened, or a column that is not there (names checked at
        once; values as they are read), a value beyond :data:`LARGEST_VALUE` (with its line),
        at the end of a pass that found no usable row, and with ``refuse_missing`` at the end
        of a pass that found a missing row between complete ones.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        arrays: Mapping[str, Sequence[str]],
        skip_rows: int = 0,
        progress: Progress | None = None,
        batch_rows: int = DEFAULT_BATCH_ROWS,
        refuse_missing: str | None = None,
        delimiter: str | None = None,
        encoding: str | None = None,
        log: LogReading | None = None,
    ) -> None:
        self.path = path
        self.refuse_missing = refuse_missing
        self.arrays = {name: list(columns) for name, columns in arrays.items()}
        self.names = tuple(self.arrays)
        self.progress = progress
        self.passes = 0
        self.rows_read = 0
        self.rows_used = 0
        self.rows_at_start = 0
        self.rows_at_end = 0
        self._columns = [column for columns in self.arrays.values() for column in columns]
        self._table: TableReader | None = open_table(
            path,
            skip_rows=skip_rows,
            batch_rows=batch_rows,
            delimiter=delimiter,
            encoding=encoding,
            log=log,
        )
        try:
            self._table.batches(columns=self._columns)  # checks the names, reads nothing
        except ValueError:
            self.close()
            raise

    def __enter__(self) -> FileSource:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the file."""
        if self._table is not None:
            self._table.close()
            self._table = None

    @property
    def rows_skipped(self) -> int:
        """Rows with a missing, NaN or infinite value, left out (last complete pass)."""
        return self.rows_read - self.rows_used

    def chunks(self, chunk_rows: int) -> Iterator[Chunk]:
        """One pass over the file: a chunk per batch of rows (at most ``chunk_rows``)."""
        if self._table is None:
            raise ValueError(f"{os.fspath(self.path)!r} is closed.")
        table = self._table
        read = used = 0
        gaps = _Gaps()
        for batch in table.batches(columns=self._columns, float_columns=self._columns):
            values = numeric_columns(batch, self._columns)
            valid = np.isfinite(values).all(axis=1)
            self._refuse_huge(table, values, valid, read)
            gaps.add(valid, read)
            read += len(values)
            if not valid.all():
                values = values[valid]
            if self.progress is not None:
                self.progress(read)
            for start in range(0, len(values), chunk_rows):
                part = values[start : start + chunk_rows]
                yield Chunk(self._split(part), None, used)
                used += len(part)
        self.passes += 1
        self.rows_read, self.rows_used = read, used
        self.rows_at_start, self.rows_at_end = gaps.leading, gaps.pending
        if self.refuse_missing is not None and gaps.inside:
            where = table.line_of(gaps.first_inside)
            raise ValueError(
                f"{self.refuse_missing}; {gaps.inside} have missing or non-finite values between "
                f"the first and last complete rows (the first: {where}), which only rows at the "
                "very start or end may have: fill or cut them first."
            )
        if used == 0:
            # Rows that were read but hold no usable value: the data, not the file, are at
            # fault (exit 1 on the command line, like too few rows).
            raise DegenerateDataError(
                f"No usable rows in {os.fspath(self.path)!r}: {read} read, {read} with a "
                "missing or non-finite value in the columns used."
            )

    def _refuse_huge(self, table: TableReader, values: Any, valid: Any, first_row: int) -> None:
        """Refuse a value beyond :data:`LARGEST_VALUE` in a row that would be used, by line."""
        magnitude = np.abs(np.where(valid[:, None], values, 0.0))
        if not len(values) or magnitude.max() <= LARGEST_VALUE:
            return
        row, column = np.argwhere(magnitude > LARGEST_VALUE)[0]
        where = table.line_of(first_row + int(row))
        raise ValueError(
            f"Cannot fit {os.fspath(self.path)!r}: {where} holds {float(values[row, column])!r} in "
            f"column {self._columns[column]!r}; readings beyond {LARGEST_VALUE:.1e} are too "
            "large to be summed in float64; check the unit, or that line."
        )

    def _split(self, values: Any) -> dict[str, Any]:
        """The columns of a block of rows as the named arrays (contiguous copies)."""
        arrays = {}
        index = 0
        for name, columns in self.arrays.items():
            width = len(columns)
            block = values[:, index : index + width]
            arrays[name] = np.ascontiguousarray(block if width > 1 else block[:, 0])
            index += width
        return arrays


class _Gaps:
    """Where a pass's rows with a missing value lie, batch by batch.

    Before the first complete row (``leading``), between complete rows (``inside``, the first
    of them ``first_inside``), or after the last one seen so far (``pending``: the trailing
    run once the pass has ended).
    """

    def __init__(self) -> None:
        self.leading = 0
        self.inside = 0
        self.pending = 0
        self.first_inside = -1
        self._seen_valid = False

    def add(self, valid: Any, first_row: int) -> None:
        """Count a batch's rows, ``valid`` ``(m,)`` bool, the first of them row ``first_row``."""
        complete = np.flatnonzero(valid)
        if not complete.size:
            if self._seen_valid:
                self.pending += len(valid)
            else:
                self.leading += len(valid)
            return
        first, last = int(complete[0]), int(complete[-1])
        if self._seen_valid:
            if self.pending or first:
                self._inside_at(first_row - self.pending)
            self.inside += self.pending + first
        else:
            self.leading += first
        # Between this batch's first and last complete rows.
        between = (last - first + 1) - complete.size
        if between:
            missing = np.flatnonzero(~valid[first : last + 1])
            self._inside_at(first_row + first + int(missing[0]))
            self.inside += between
        self.pending = len(valid) - 1 - last
        self._seen_valid = True

    def _inside_at(self, row: int) -> None:
        if self.first_inside < 0:
            self.first_inside = row
