"""Parquet datasets: a folder of Parquet files, or a glob of them, read and written as one table.

A survey too large for one file is usually a *dataset*: a folder of Parquet files
(``survey/part-00000.parquet``, ...) or the files a glob names (``'survey/*.parquet'``, quoted
so that the shell does not expand it). Every command that reads a table reads a dataset where
it reads a file (:func:`magalign.io.tables.open_table` hands it here), streaming it file after
file, batch by batch, in constant memory and without Dask.

Which files, in which order:

- a folder: the ``.parquet`` and ``.pq`` files directly in it; names beginning with ``.`` or
  ``_`` are left out (pyarrow's and Dask's convention: ``_metadata``, ``_SUCCESS``, and the
  temporary files of a write in progress), and so are files of other extensions (a
  ``README.txt``). A subfolder holding Parquet files (a Hive-partitioned dataset,
  ``year=2024/``) is refused, naming it, rather than left out: give a glob that names those
  files (``'survey/*/*.parquet'``).
- a glob: the files it matches (:func:`glob.glob`, ``**`` for any depth), again without names
  beginning with ``.`` or ``_``; a match that is a folder or not a Parquet file is refused.
- in the *natural order* of their paths: runs of digits compare as numbers, the rest as text,
  so ``part-2`` comes before ``part-10`` (as a person and a numbered writer mean it), and
  ``a/part-9`` before ``b/part-1``. The rows of the dataset are those of its files in that
  order, each file's rows in its own order.

Every file must have the columns of the first, with the same types (their order may differ);
a file that does not is refused when the dataset is opened, in one line that names the file
and the column. Only the footers are read at opening.

:class:`DatasetWriter` writes a dataset: ``part-00000.parquet``, ``part-00001.parquet``, ... in
the order of the rows, into a temporary folder beside the output that is renamed into place
when every part is written (``magalign apply`` of a dataset, or on a cluster). An existing
output is replaced only with ``force``, and only if it holds nothing but such parts: a folder
of other files is never removed.

pyarrow is imported inside the functions, so that ``import magalign`` does not load it.
"""

from __future__ import annotations

import bisect
import contextlib
import glob
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

from magalign._atomic import write_failure
from magalign.errors import option
from magalign.io.parquet_layout import (
    PARQUET_ROW_GROUP_BYTES,
    PARQUET_ROW_GROUP_ROWS,
    dictionary_columns,
)

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = [
    "DATASET_EXTENSIONS",
    "PART_ROWS",
    "DatasetWriter",
    "ParquetDataset",
    "check_dataset_output",
    "dataset_files",
    "finish_dataset",
    "input_files",
    "is_dataset",
    "natural_key",
    "open_dataset",
    "open_dataset_writer",
    "part_name",
    "temporary_folder",
]

DATASET_EXTENSIONS = (".parquet", ".pq")
"""Extensions (lower case) of the files a folder's dataset is made of."""

PART_ROWS = 1 << 22
"""Rows per part written by :class:`DatasetWriter` (about 100 MB of float64 for three sensors):
few enough files for a file system, small enough that a worker reads one part at a time."""

_GLOB_CHARACTERS = frozenset("*?[")
# Endings of the files magalign reads (tables, compressed CSV, drone logs).
_FILE_SUFFIXES = frozenset({".csv", ".parquet", ".pq", ".gz", ".bz2", ".zst", ".bin", ".ulg"})
_HIDDEN_PREFIXES = (".", "_")
_PART = re.compile(r"part-\d{5,}\.parquet")
_DIGITS = re.compile(r"(\d+)")


def _quoted(path: str | os.PathLike[str]) -> str:
    return repr(os.fspath(path))


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()).rstrip(".")


def part_name(index: int) -> str:
    """The name of a dataset's part ``index`` (from 0): ``part-00000.parquet``."""
    return f"part-{index:05d}.parquet"


def natural_key(text: str) -> tuple[tuple[int, int, str], ...]:
    """A sort key that orders runs of digits as numbers: ``part-2`` before ``part-10``.

    Parameters
    ----------
    text : str
        A file's path.

    Returns
    -------
    tuple
        Comparable keys, one per run of digits or of other characters.
    """
    return tuple(
        (1, int(piece), piece) if piece.isdigit() else (0, 0, piece)
        for piece in _DIGITS.split(text)
        if piece
    )


def is_dataset(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a dataset: a folder, or a glob that is not itself a file's name.

    A folder named as a file (``x.csv``, ``x.parquet``) is a dataset only if it holds Parquet
    files (as a Dask or Spark output does); an empty one is refused by the readers as a folder.

    Parameters
    ----------
    path : str or os.PathLike
        What the user gave.

    Returns
    -------
    bool
    """
    text = os.fspath(path)
    if os.path.isdir(text):
        # A folder named as a file (``x.csv``, an empty ``x.parquet``) is a mistake that the
        # readers name as such; a folder of Parquet files is a dataset whatever its name.
        return Path(text).suffix.lower() not in _FILE_SUFFIXES or _holds_parquet(Path(text))
    return bool(_GLOB_CHARACTERS & set(text)) and not os.path.lexists(text)


def _holds_parquet(folder: Path) -> bool:
    try:
        return any(_is_parquet_name(entry) and not _hidden(entry) for entry in folder.iterdir())
    except OSError:
        return False


def _hidden(path: Path) -> bool:
    return path.name.startswith(_HIDDEN_PREFIXES)


def _is_parquet_name(path: Path) -> bool:
    return path.suffix.lower() in DATASET_EXTENSIONS


def dataset_files(path: str | os.PathLike[str]) -> list[Path]:
    """The files of a dataset, in the order its rows are read (module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        A folder of Parquet files, or a glob.

    Returns
    -------
    list of pathlib.Path
        At least one file.

    Raises
    ------
    ValueError
        For a folder without Parquet files or with a subfolder of them, a glob that matches
        nothing, a folder, or a file that is not named ``.parquet`` or ``.pq``.
    """
    text = os.fspath(path)
    if os.path.isdir(text):
        folder = Path(text)
        try:
            entries = sorted(folder.iterdir())
        except OSError as error:
            raise ValueError(f"Cannot read the folder {_quoted(path)}: {error.strerror}.") from None
        files = []
        for entry in entries:
            if _hidden(entry):
                continue
            if entry.is_dir():
                if any(_is_parquet_name(inner) for inner in entry.rglob("*")):
                    example = os.path.join(text, "*", "*.parquet")
                    raise ValueError(
                        f"The folder {_quoted(path)} holds Parquet files in its subfolder "
                        f"{_quoted(entry)}, which a folder's dataset does not read; give a glob "
                        f"that names every file, e.g. {_quoted(example)}."
                    )
                continue
            if _is_parquet_name(entry):
                files.append(entry)
        if not files:
            raise ValueError(
                f"The folder {_quoted(path)} holds no Parquet files (.parquet, .pq); give a "
                "folder of them, a glob, or a file."
            )
    else:
        matches = [Path(name) for name in glob.glob(text, recursive=True)]
        files = []
        for match in matches:
            if _hidden(match):
                continue
            if match.is_dir():
                raise ValueError(
                    f"{_quoted(path)} matches the folder {_quoted(match)}; a glob of a dataset "
                    "must match its Parquet files only (end it with *.parquet)."
                )
            if not _is_parquet_name(match):
                raise ValueError(
                    f"{_quoted(path)} matches {_quoted(match)}, which is not named .parquet or "
                    ".pq; a glob of a dataset must match its Parquet files only."
                )
            files.append(match)
        if not files:
            raise ValueError(
                f"{_quoted(path)} matches no file; check the folder and the pattern (quote it, "
                "so that the shell does not expand it)."
            )
    return sorted(files, key=lambda file: natural_key(os.fspath(file)))


def input_files(path: str | os.PathLike[str]) -> list[str | os.PathLike[str]]:
    """What a command reads from ``path``: the dataset's files and ``path``, or ``path`` alone.

    For the check that no output is an input (:func:`magalign._atomic.check_outputs`). A
    dataset that cannot be listed gives ``path`` alone: its reader says what is wrong.
    """
    if not is_dataset(path):
        return [path]
    try:
        return [path, *dataset_files(path)]
    except ValueError:
        return [path]


def _schema_difference(first: pa.Schema, other: pa.Schema) -> str | None:
    """How ``other`` differs from ``first`` in names and types, in words; None if it does not."""
    types = {field.name: field.type for field in first}
    theirs = {field.name: field.type for field in other}
    for name in first.names:
        if name not in theirs:
            return f"has no column {name!r}"
    for name in other.names:
        if name not in types:
            return f"has a column {name!r} that the first file has not"
    for name in first.names:
        if theirs[name] != types[name]:
            return f"holds column {name!r} as {theirs[name]}, the first file as {types[name]}"
    return None


class ParquetDataset:
    """The files of a dataset read as one Parquet file, one file open at a time.

    Made by :func:`open_dataset`; it has what :class:`magalign.io.tables.TableReader` asks of
    a ``pyarrow.parquet.ParquetFile``: :attr:`schema_arrow`, :meth:`iter_batches` and
    :meth:`close`, and :meth:`line_of` for messages.

    Attributes
    ----------
    path : str or os.PathLike
        The folder or glob, as given.
    files : tuple of pathlib.Path
        The files, in the order read.
    rows_per_file : tuple of int
        Rows of each file, from its footer.
    num_rows : int
        Rows of the dataset.
    schema_arrow : pyarrow.Schema
        The columns, as the first file has them.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        files: Sequence[Path],
        rows_per_file: Sequence[int],
        schema: pa.Schema,
        *,
        buffer_size: int = 0,
    ) -> None:
        self.path = path
        self.buffer_size = buffer_size
        self.files = tuple(files)
        self.rows_per_file = tuple(rows_per_file)
        self.num_rows = sum(self.rows_per_file)
        self.schema_arrow = schema
        self._starts = [0]
        for rows in self.rows_per_file[:-1]:
            self._starts.append(self._starts[-1] + rows)
        self._closed = False

    def __repr__(self) -> str:
        return f"<ParquetDataset {_quoted(self.path)}, {len(self.files)} files>"

    def close(self) -> None:
        """No file is held open between batches; later reads are refused."""
        self._closed = True

    def iter_batches(
        self, *, batch_size: int, columns: Sequence[str] | None = None
    ) -> Iterator[pa.RecordBatch]:
        """The rows of every file in turn, ``columns`` only, in batches of ``batch_size`` rows.

        As from one file of the same rows: every batch but the last holds ``batch_size`` rows,
        running on from one file into the next, so that a dataset is read in the same chunks
        as the file its parts were cut from (and a fit of it equals that file's to rounding).
        At most one batch of rows is held beyond the batch being given.

        Raises
        ------
        ValueError
            For a file that cannot be read, or whose columns changed since the dataset was
            opened; the message names the file.
        """
        import pyarrow as pa

        if self._closed:
            raise ValueError(f"{_quoted(self.path)} is closed.")
        pending: list[Any] = []  # the rows not yet given, fewer than batch_size
        held = 0
        for batch in self._file_batches(batch_size, columns):
            if not pending and batch.num_rows == batch_size:
                yield batch  # on the grid already: no copy
                continue
            pending.append(batch)
            held += batch.num_rows
            while held >= batch_size:
                rows = pa.Table.from_batches(pending).combine_chunks()
                yield rows.slice(0, batch_size).to_batches()[0]
                rest = rows.slice(batch_size)
                pending, held = rest.to_batches(), rest.num_rows
        if held:
            yield pa.Table.from_batches(pending).combine_chunks().to_batches()[0]

    def _file_batches(
        self, batch_size: int, columns: Sequence[str] | None
    ) -> Iterator[pa.RecordBatch]:
        """Every file's batches in turn, the columns in the order asked for."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        wanted = list(self.schema_arrow.names) if columns is None else list(columns)
        for file in self.files:
            try:
                # pre_buffer=False: row groups streamed as read, memory independent of the file.
                parquet = pq.ParquetFile(str(file), pre_buffer=False, buffer_size=self.buffer_size)
            except (pa.ArrowException, OSError) as error:
                raise ValueError(f"Cannot read {_quoted(file)}: {_one_line(error)}.") from None
            try:
                difference = _schema_difference(self.schema_arrow, parquet.schema_arrow)
                if difference is not None:
                    raise ValueError(
                        f"{_quoted(file)} changed since {_quoted(self.path)} was opened: it "
                        f"{difference}."
                    )
                try:
                    for batch in parquet.iter_batches(batch_size=batch_size, columns=wanted):
                        if batch.num_rows:
                            yield batch if batch.schema.names == wanted else batch.select(wanted)
                except (pa.ArrowException, OSError) as error:
                    raise ValueError(f"Cannot read {_quoted(file)}: {_one_line(error)}.") from None
            finally:
                parquet.close()

    def line_of(self, row: int) -> str:
        """Where the dataset's 0-based row ``row`` is: ``"row 5 of 'survey/part-2.parquet'"``."""
        index = max(0, bisect.bisect_right(self._starts, row) - 1)
        within = row - self._starts[index]
        return f"row {within + 1} of {_quoted(self.files[index])} (row {row + 1} of the dataset)"


def open_dataset(path: str | os.PathLike[str], *, buffer_size: int = 0) -> ParquetDataset:
    """Open a folder of Parquet files, or a glob, as one table; only the footers are read.

    Parameters
    ----------
    path : str or os.PathLike
        The folder or the glob (:func:`dataset_files`).
    buffer_size : int, optional
        Bytes of the buffer each column chunk is read through (0: pyarrow reads a row group's
        chunks whole), as :func:`magalign.io.tables.open_table` reads one file.

    Returns
    -------
    ParquetDataset

    Raises
    ------
    ValueError
        For no files (:func:`dataset_files`), a file that is not Parquet or is damaged, a file
        whose columns or types differ from the first's, or a dataset without rows; each in one
        line that names the file.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = dataset_files(path)
    schema: pa.Schema | None = None
    rows = []
    for file in files:
        try:
            metadata = pq.read_metadata(str(file))
            file_schema = metadata.schema.to_arrow_schema()
        except PermissionError as error:
            raise ValueError(f"Cannot read {_quoted(file)}: {error.strerror}.") from None
        except (pa.ArrowException, OSError) as error:
            raise ValueError(
                f"{_quoted(file)} (of {_quoted(path)}) is not a Parquet file, or is damaged: "
                f"{_one_line(error)}."
            ) from None
        if schema is None:
            schema = file_schema
            names = schema.names
            if len(set(names)) != len(names):
                twice = next(name for name in names if names.count(name) > 1)
                raise ValueError(
                    f"{_quoted(file)} has two columns named {twice!r}; column names must be unique."
                )
        else:
            difference = _schema_difference(schema, file_schema)
            if difference is not None:
                raise ValueError(
                    f"{_quoted(file)} does not match the first file of {_quoted(path)}, "
                    f"{_quoted(files[0])}: it {difference}; every file of a dataset must have "
                    "the same columns and types (rewrite it, or leave it out)."
                )
        rows.append(int(metadata.num_rows))
    if schema is None or sum(rows) == 0:
        raise ValueError(f"{_quoted(path)} has column names but no rows.")
    return ParquetDataset(path, files, rows, schema, buffer_size=buffer_size)


def _is_own_output(folder: Path) -> str | None:
    """The first entry of ``folder`` that is not a part of a dataset; None if every one is."""
    for entry in sorted(os.listdir(folder)):
        if entry.startswith("."):
            continue  # a write's temporary files
        if not _PART.fullmatch(entry) or not (folder / entry).is_file():
            return entry
    return None


def check_dataset_output(
    path: str | os.PathLike[str],
    *,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    force: bool = False,
) -> None:
    """Check a dataset to be written, before anything is read (as :func:`check_outputs` a file).

    Parameters
    ----------
    path : str or os.PathLike
        The output folder.
    inputs : iterable of str or os.PathLike
        What the command reads (a dataset's folder or glob is expanded to its files); the output
        may be none of them, nor hold any of them, even with ``force``.
    force : bool, optional
        Whether an existing output may be replaced (only a folder of ``part-NNNNN.parquet``).

    Raises
    ------
    ValueError
        For a name with glob characters, a missing parent folder, a file under the name, an
        existing folder without ``force`` or with other files in it, or an output that is or
        holds an input.
    """
    text = os.fspath(path)
    target = Path(text)
    if _GLOB_CHARACTERS & set(text):
        raise ValueError(f"Cannot write {_quoted(path)}: name the output folder without * ? [.")
    parent = Path(os.path.realpath(target)).parent
    if not parent.is_dir():
        raise ValueError(
            f"Cannot write {_quoted(path)}: the folder {_quoted(target.parent)} does not exist."
        )
    resolved = os.path.realpath(target)
    for given in inputs:
        if not given:
            continue
        if os.path.isdir(given) and resolved.startswith(os.path.realpath(given) + os.sep):
            raise ValueError(
                f"Output {_quoted(path)} lies in the input folder {_quoted(given)}, whose dataset "
                "it would join; write it to another folder."
            )
        for source in input_files(given):
            where = os.path.realpath(source)
            if where == resolved or where.startswith(resolved + os.sep):
                raise ValueError(
                    f"Output {_quoted(path)} is or holds the input {_quoted(source)}; write the "
                    "output to another folder (the input is never overwritten)."
                )
    if os.path.lexists(target):
        if not target.is_dir():
            raise ValueError(
                f"Cannot write {_quoted(path)}: it is a file, and a dataset is written as a "
                "folder of parts; name a folder."
            )
        if not force:
            raise ValueError(
                f"Output {_quoted(path)} exists; pass {option('force')} to replace it."
            )
        other = _is_own_output(target)
        if other is not None:
            raise ValueError(
                f"Cannot replace {_quoted(path)}: it holds {other!r}, which is not a part "
                "(part-NNNNN.parquet) of a dataset magalign wrote; remove it yourself, or name "
                "another folder."
            )
    if not os.access(parent, os.W_OK | os.X_OK):
        raise write_failure(path, PermissionError(13, "Permission denied"))


class DatasetWriter:
    """A Parquet dataset being written, part after part; made by :func:`open_dataset_writer`.

    Batches go to ``part-00000.parquet``, ``part-00001.parquet``, ... (a new part after
    ``part_rows`` rows) in a temporary folder beside :attr:`path`, renamed onto it by
    :meth:`close` (or at the end of a ``with`` block without an exception). On an exception,
    or :meth:`abort`, the temporary folder is removed and :attr:`path` is untouched.

    Attributes
    ----------
    path : pathlib.Path
        The output folder.
    format : str
        ``"dataset"``.
    schema : pyarrow.Schema
        The columns every batch must have.
    rows_written : int
        Rows written so far.
    parts : int
        Parts begun so far.
    """

    format = "dataset"

    def __init__(
        self, path: Path, schema: pa.Schema, *, part_rows: int = PART_ROWS, replace: bool = False
    ) -> None:
        self.path = path
        self.schema = schema
        self.part_rows = part_rows
        self.replace = replace
        self.rows_written = 0
        self.parts = 0
        self._part_rows_written = 0
        self._writer: Any = None
        self._pending: list[Any] = []
        self._pending_rows = self._pending_bytes = 0
        self.temporary = temporary_folder(path)
        self._open = True

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __repr__(self) -> str:
        return f"<DatasetWriter {_quoted(self.path)}, {self.parts} parts>"

    def part_path(self, index: int) -> Path:
        """Where part ``index`` is written until the dataset is complete."""
        return self.temporary / part_name(index)

    def write_batch(self, batch: pa.RecordBatch) -> None:
        """Append a record batch with the writer's schema."""
        self._write(batch.num_rows, batch.nbytes, [batch], batch.schema)

    def write_table(self, table: pa.Table) -> None:
        """Append a table with the writer's schema."""
        self._write(table.num_rows, table.nbytes, table.to_batches(), table.schema)

    def _write(self, rows: int, size: int, batches: list[Any], schema: pa.Schema) -> None:
        if not self._open:
            raise ValueError(f"Output {_quoted(self.path)} is already closed.")
        if not schema.equals(self.schema):
            raise ValueError(f"Data for {_quoted(self.path)} have other columns than its first.")
        if not rows:
            return
        self._pending.extend(batches)
        self._pending_rows += rows
        self._pending_bytes += size
        self.rows_written += rows
        if (
            self._pending_rows >= PARQUET_ROW_GROUP_ROWS
            or self._pending_bytes >= PARQUET_ROW_GROUP_BYTES
        ):
            self._flush()
        if self._part_rows_written + self._pending_rows >= self.part_rows:
            self._flush()
            self._end_part()

    def _flush(self) -> None:
        """Write the gathered batches as one row group of the current part."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not self._pending:
            return
        table = pa.Table.from_batches(self._pending, schema=self.schema)
        self._pending, self._pending_rows, self._pending_bytes = [], 0, 0
        try:
            if self._writer is None:
                self._writer = pq.ParquetWriter(
                    str(self.part_path(self.parts)),
                    self.schema,
                    use_dictionary=dictionary_columns(self.schema),
                )
                self.parts += 1
            self._writer.write_table(table, row_group_size=table.num_rows)
        except (pa.ArrowException, OSError) as error:
            self.abort()
            raise write_failure(self.path, error) from None
        self._part_rows_written += table.num_rows

    def _end_part(self) -> None:
        import pyarrow as pa

        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        self._part_rows_written = 0
        try:
            writer.close()
        except (pa.ArrowException, OSError) as error:
            self.abort()
            raise write_failure(self.path, error) from None

    def close(self) -> None:
        """Finish the last part and move the folder onto :attr:`path`."""
        if not self._open:
            return
        self._flush()
        self._end_part()
        if self.parts == 0:  # no rows: one empty part keeps the columns
            import pyarrow.parquet as pq

            pq.write_table(self.schema.empty_table(), str(self.part_path(0)))
            self.parts = 1
        self._open = False
        try:
            finish_dataset(self.temporary, self.path, replace=self.replace)
        except BaseException:
            shutil.rmtree(self.temporary, ignore_errors=True)
            raise

    def abort(self) -> None:
        """Remove the temporary folder; :attr:`path` is not touched."""
        self._open = False
        self._pending = []
        writer, self._writer = self._writer, None
        if writer is not None:
            with contextlib.suppress(Exception):
                writer.close()
        shutil.rmtree(self.temporary, ignore_errors=True)


def temporary_folder(path: str | os.PathLike[str]) -> Path:
    """A new empty folder beside ``path`` for its parts, hidden (``.NAME.PID.RANDOM.partial``).

    With the permissions of a new folder (``mkdtemp`` makes it private), since it becomes
    the output.
    """
    target = Path(path)
    folder = Path(
        tempfile.mkdtemp(
            prefix=f".{target.name}.{os.getpid()}.", suffix=".partial", dir=target.parent
        )
    )
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(folder, 0o777 & ~umask)
    return folder


def _fsync_folder(folder: Path) -> None:
    """Flush every file of ``folder``, then the folder itself, to the disk."""
    for entry in os.listdir(folder):
        descriptor = os.open(folder / entry, os.O_RDONLY)
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)
    with contextlib.suppress(OSError):
        descriptor = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)


def finish_dataset(temporary: Path, path: Path, *, replace: bool) -> None:
    """Move a complete dataset's temporary folder onto ``path``.

    Without ``replace``, an existing ``path`` is refused (it appeared since the check). With
    it, the old folder (checked to hold only parts) is first moved aside, the new one renamed
    into place, and the old one removed: ``path`` never holds a mixture of the two.

    Raises
    ------
    ValueError
        For an output that exists (without ``replace``) or cannot be written.
    """
    try:
        _fsync_folder(temporary)
        if os.path.lexists(path):
            if not replace:
                raise ValueError(
                    f"Output {_quoted(path)} exists; pass {option('force')} to replace it."
                )
            other = _is_own_output(path) if path.is_dir() else path.name
            if other is not None:
                raise ValueError(
                    f"Cannot replace {_quoted(path)}: it holds {other!r}, which is not a part of "
                    "a dataset magalign wrote."
                )
            aside = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
            os.replace(path, aside)  # onto the empty folder just made: atomic on POSIX
            os.rename(temporary, path)
            shutil.rmtree(aside, ignore_errors=True)
        else:
            os.rename(temporary, path)
    except OSError as error:
        raise write_failure(path, error) from None


def open_dataset_writer(
    path: str | os.PathLike[str],
    schema: pa.Schema,
    *,
    force: bool = False,
    inputs: Sequence[str | os.PathLike[str]] = (),
    part_rows: int = PART_ROWS,
) -> DatasetWriter:
    """Open a Parquet dataset for writing record batches, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The output folder (:func:`check_dataset_output`).
    schema : pyarrow.Schema
        The columns of every batch.
    force : bool, optional
        Replace an existing dataset magalign wrote.
    inputs : sequence of str or os.PathLike, optional
        What is being read; the output may not be or hold any of it.
    part_rows : int, optional
        Rows per part (:data:`PART_ROWS`).

    Returns
    -------
    DatasetWriter
        Use it as a context manager: the folder appears under ``path`` when the block ends
        without an exception.
    """
    check_dataset_output(path, inputs=inputs, force=force)
    try:
        return DatasetWriter(Path(path), schema, part_rows=part_rows, replace=force)
    except OSError as error:
        raise write_failure(path, error) from None
