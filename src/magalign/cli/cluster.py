"""``--scheduler ADDRESS`` and ``--workers N``: ``fit`` and ``apply`` on a Dask cluster.

Without either flag nothing here runs: a file or a dataset streams through this process in
constant memory (:class:`magalign.io.sources.FileSource`). With one, the command runs on a
cluster of the ``distributed`` package: a running scheduler's (``--scheduler
tcp://host:8786``), or a local cluster of ``N`` worker processes that the command starts and
closes (``--workers N``). The data must be Parquet, a file or a dataset
(:mod:`magalign.io.datasets`) that every worker can read under the same path; a CSV file or a
drone log is refused with the fix (convert it to Parquet, or drop the flag).

``fit``: the rows are read on the workers, in partitions of whole row groups
(:data:`PARTITION_ROWS` at most, never across files, in the order of the dataset), rows with a
missing or non-finite value left out and counted as the file path does; the columns go to
:meth:`magalign.reductions.dask.DaskSource.from_dataframe`, and every pass of the estimator
reduces the partitions where they are and merges their statistics in a tree, only the
statistics (kilobytes) coming back. The rows are regrouped on the grid of
:data:`GRID_ROWS`, the rows per batch of the file path, so that without missing values the
calibration equals the one made without a cluster to rounding. ``--fit-delay`` and
``--sensor-time`` need neighbouring rows in one process and are refused with a cluster.

``apply``: every file of the dataset (or the one file) is corrected by one task, on a worker,
by :func:`magalign.io.files.apply_file` itself (so every column passes through exactly as it
does without a cluster), into ``part-00000.parquet``, ... of a temporary folder that is
renamed onto the output when every part is written (:func:`magalign.io.datasets.finish_dataset`).
A calibration holding a delay is refused (shifting the sensor needs the rows on both sides of a
part's ends) unless ``--no-delay``.

dask and distributed are imported inside the functions (``pip install 'magalign[dask]'``).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import logging
import os
import shutil
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from magalign.calibration.alignment import Alignment
from magalign.errors import DegenerateDataError, one_line
from magalign.io.datasets import (
    dataset_files,
    finish_dataset,
    is_dataset,
    part_name,
    temporary_folder,
)
from magalign.io.files import ApplyReport, apply_file
from magalign.io.sources import LARGEST_VALUE, FileSource
from magalign.io.tables import DEFAULT_BATCH_ROWS, numeric_columns, table_format
from magalign.reductions.sources import Chunk

__all__ = [
    "CONNECT_TIMEOUT",
    "GRID_ROWS",
    "MISSING_PACKAGES",
    "PARTITION_ROWS",
    "ClusterSource",
    "add_cluster_options",
    "applier",
    "apply_on_cluster",
    "cluster_source",
    "connect",
    "requested",
    "writes_dataset",
]

MISSING_PACKAGES = "needs dask and distributed: pip install 'magalign[dask]'"
"""The end of the one line that says a cluster flag cannot run here."""

CONNECT_TIMEOUT = "10s"
"""How long ``--scheduler`` waits for the scheduler to answer."""

PARTITION_ROWS = 1 << 20
"""Rows per partition read by a worker, at most (whole row groups, so a larger row group is a
partition of its own): about 50 MB for two sensors, the memory a worker holds per task."""

GRID_ROWS = DEFAULT_BATCH_ROWS
"""The chunk grid of a fit on a cluster: the rows per batch of the file path, whose batches
are its chunks, so that both cut the rows alike and give the same calibration."""


def add_cluster_options(command: argparse.ArgumentParser) -> None:
    """``--scheduler ADDRESS`` and ``--workers N``, one or the other."""
    group = command.add_mutually_exclusive_group()
    group.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on the Dask cluster of a running scheduler (e.g. tcp://host:8786): the data, "
        "a Parquet file or dataset every worker can read under the same path, are read and "
        "reduced on its workers; needs magalign[dask] (default: no cluster, the data "
        "streamed by this process)",
    )
    group.add_argument(
        "--workers",
        type=_worker_count,
        metavar="N",
        help="as --scheduler, on a local cluster of N worker processes started for this command "
        "and closed at its end; needs magalign[dask] (default: no cluster)",
    )


def _worker_count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number of at least 1, got {value}")
    return value


def requested(arguments: argparse.Namespace) -> bool:
    """Whether the command is to run on a cluster."""
    return (
        getattr(arguments, "scheduler", None) is not None
        or getattr(arguments, "workers", None) is not None
    )


def writes_dataset(arguments: argparse.Namespace) -> bool:
    """Whether ``apply`` writes a dataset (a folder of parts): on a cluster, or from a dataset."""
    return requested(arguments) or is_dataset(arguments.data)


def _flag(arguments: argparse.Namespace) -> str:
    return "--scheduler" if getattr(arguments, "scheduler", None) is not None else "--workers"


def _require_parquet(path: str, flag: str) -> None:
    """Refuse, before a cluster starts, data that workers cannot read by row groups."""
    if is_dataset(path):
        return
    kind = table_format(path)
    if kind != "parquet":
        what = "a drone log" if kind == "log" else "CSV"
        raise ValueError(
            f"{flag} reads Parquet files on the workers, and {path!r} is {what}: convert it to "
            "Parquet (one file, or a folder of them), or drop the flag to stream it here."
        )


def _optional(name: str, flag: str) -> Any:
    """An optional package, imported here; missing, the one line that says how to install it."""
    try:
        return importlib.import_module(name)
    except ImportError:
        raise ValueError(f"`{flag}` {MISSING_PACKAGES}") from None


class Connection:
    """A ``distributed.Client``, and the local cluster it was started with (``--workers``)."""

    def __init__(self, client: Any, cluster: Any | None) -> None:
        self.client = client
        self.cluster = cluster

    def close(self) -> None:
        """Close the client, and a local cluster with it."""
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def connect(arguments: argparse.Namespace) -> Connection:
    """The client of ``--scheduler`` or of a new local cluster of ``--workers`` processes.

    Raises
    ------
    ValueError
        Without dask and distributed, or for a scheduler that cannot be reached: one line each.
    """
    flag = _flag(arguments)
    distributed = _optional("distributed", flag)
    _optional("dask", flag)
    if arguments.workers is not None:
        cluster = distributed.LocalCluster(
            n_workers=arguments.workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",  # a free port: None means the default, 8787, maybe taken
            # A worker's failure reaches the command as its exception, said in one line.
            silence_logs=logging.CRITICAL,
        )
        return Connection(distributed.Client(cluster), cluster)
    address = arguments.scheduler
    try:
        client = distributed.Client(address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError, TypeError) as error:
        raise ValueError(
            f"Cannot reach a Dask scheduler at {address!r} ({one_line(str(error), 200)}); start "
            "one (`dask scheduler`, then `dask worker ADDRESS` on each machine) and give its "
            "address, or give --workers N for a local cluster."
        ) from None
    return Connection(client, None)


def _pieces(path: str) -> tuple[list[tuple[str, tuple[int, ...]]], int]:
    """The partitions of a Parquet file or dataset, ``(file, row groups)`` in order, and rows."""
    import pyarrow.parquet as pq

    files = dataset_files(path) if is_dataset(path) else [Path(path)]
    pieces: list[tuple[str, tuple[int, ...]]] = []
    total = 0
    for file in files:
        metadata = pq.read_metadata(str(file))
        total += int(metadata.num_rows)
        groups: list[int] = []
        rows = 0
        for index in range(metadata.num_row_groups):
            size = int(metadata.row_group(index).num_rows)
            if groups and rows + size > PARTITION_ROWS:
                pieces.append((os.path.abspath(file), tuple(groups)))
                groups, rows = [], 0
            groups.append(index)
            rows += size
        if groups:
            pieces.append((os.path.abspath(file), tuple(groups)))
    return pieces, total


def _read_piece(piece: tuple[str, tuple[int, ...]], used: Sequence[str]) -> Any:
    """On a worker: a partition's columns as float64, rows with a non-finite value left out."""
    import pyarrow.parquet as pq

    pd: Any = importlib.import_module("pandas")
    file, groups = piece
    columns = list(used)
    with pq.ParquetFile(file) as parquet:
        table = parquet.read_row_groups(list(groups), columns=list(columns))
    values = numeric_columns(table, columns)
    valid = np.asarray(np.isfinite(values).all(axis=1))
    magnitude = np.abs(np.where(valid.reshape(-1, 1), values, 0.0))
    if magnitude.size and magnitude.max() > LARGEST_VALUE:
        row, column = np.argwhere(magnitude > LARGEST_VALUE)[0]
        raise ValueError(
            f"Cannot fit {file!r}: row {int(row) + 1} of its row groups {list(groups)} holds "
            f"{float(values[row, column])!r} in column {columns[column]!r}; readings beyond "
            f"{LARGEST_VALUE:.1e} are too large to be summed in float64; check the unit."
        )
    return pd.DataFrame(values[valid], columns=columns)


class ClusterSource:
    """A file's or dataset's columns read and reduced on a cluster, with the file path's counts.

    Made by :func:`cluster_source` from the :class:`~magalign.io.sources.FileSource` that
    would have read them here (its columns, found by the naming convention or ``--columns``).
    A :class:`~magalign.reductions.partitioned.PartitionedSource`: every pass of
    :func:`magalign.reductions.engine.reduce` runs where the partitions are.

    Attributes
    ----------
    names : tuple of str
        The arrays' names.
    rows_read, rows_used, rows_skipped : int
        Rows of the data, those with every value used finite, and the others (left out).
    rows_at_start, rows_at_end : int
        Always 0: runs at the ends are not told apart on a cluster.
    """

    def __init__(self, file: FileSource, connection: Connection) -> None:
        from magalign.reductions.dask import DaskSource

        dd: Any = importlib.import_module("dask.dataframe")
        pd: Any = importlib.import_module("pandas")

        self.file = file
        self.connection = connection
        self.names = file.names
        self.rows_at_start = self.rows_at_end = 0
        arrays = {name: list(columns) for name, columns in file.arrays.items()}
        columns = [column for group in arrays.values() for column in group]
        pieces, self.rows_read = _pieces(os.fspath(file.path))
        meta = pd.DataFrame({column: np.empty(0) for column in columns})
        # Every partition reads every column used, whatever columns a later step selects:
        # a row is left out where any of them is missing, as the file path does.
        read = functools.partial(_read_piece, used=tuple(columns))
        frame = dd.from_map(read, pieces, meta=meta, enforce_metadata=False)
        # One pass counts the rows of every partition (DaskSource needs them): the rows used.
        single = {name: group[0] if len(group) == 1 else group for name, group in arrays.items()}
        self.source = DaskSource.from_dataframe(frame, arrays=single)
        self.rows_used = self.source.rows
        if self.rows_used == 0:
            raise DegenerateDataError(
                f"No usable rows in {os.fspath(file.path)!r}: {self.rows_read} read, "
                f"{self.rows_read} with a missing or non-finite value in the columns used."
            )

    @property
    def rows_skipped(self) -> int:
        """Rows with a missing, NaN or infinite value, left out."""
        return self.rows_read - self.rows_used

    def __enter__(self) -> ClusterSource:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the cluster's client (and a local cluster) and the file."""
        self.connection.close()
        self.file.close()

    def chunks(self, chunk_rows: int) -> Iterator[Chunk]:
        """One pass read here, partition after partition (reductions go through map_reduce)."""
        return self.source.chunks(min(chunk_rows, GRID_ROWS))

    def map_reduce(self, from_chunk: Callable[..., Any], chunk_rows: int) -> Any:
        """One pass reduced on the workers, on the grid of :data:`GRID_ROWS` rows."""
        return self.source.map_reduce(from_chunk, min(chunk_rows, GRID_ROWS))


def cluster_source(file: FileSource, arguments: argparse.Namespace) -> FileSource | ClusterSource:
    """``file`` itself without a cluster; with ``--scheduler`` or ``--workers``, on the cluster.

    Raises
    ------
    ValueError
        For data that are not Parquet, dask missing, or a scheduler that cannot be reached.
    """
    if not requested(arguments):
        return file
    try:
        _require_parquet(os.fspath(file.path), _flag(arguments))
        connection = connect(arguments)
    except BaseException:
        file.close()
        raise
    try:
        return ClusterSource(file, connection)
    except BaseException:
        connection.close()
        file.close()
        raise


def _sum_reports(reports: Sequence[ApplyReport]) -> ApplyReport:
    current = next((report.current_name for report in reports if report.current_name), None)
    return ApplyReport(
        rows_read=sum(report.rows_read for report in reports),
        rows_written=sum(report.rows_written for report in reports),
        rows_invalid=sum(report.rows_invalid for report in reports),
        rows_outside=sum(report.rows_outside for report in reports),
        current_name=current,
        rows_current_missing=sum(report.rows_current_missing for report in reports),
    )


def apply_on_cluster(
    path: str,
    calibration: Any,
    out: str,
    *,
    arguments: argparse.Namespace,
    force: bool = False,
    progress: Any = None,
    shift_delay: bool = True,
    **options: Any,
) -> ApplyReport:
    """:func:`magalign.io.files.apply_file` of every file of ``path`` on a cluster, into a dataset.

    Parameters
    ----------
    path : str
        A Parquet file or dataset.
    calibration : Alignment, ArrayCalibration or Intrinsic
        As for :func:`~magalign.io.files.apply_file`.
    out : str
        The output folder (checked already: :func:`magalign.io.datasets.check_dataset_output`).
    arguments : argparse.Namespace
        The command's, for ``--scheduler`` or ``--workers``.
    force : bool, optional
        Replace an existing dataset magalign wrote.
    progress : callable, optional
        Called with the rows corrected, once every part is written.
    shift_delay : bool, optional
        False for ``--no-delay``; a calibration with a delay is refused otherwise.
    **options
        The other keyword arguments of :func:`~magalign.io.files.apply_file`.

    Returns
    -------
    ApplyReport
        The parts' counts, summed.
    """
    flag = _flag(arguments)
    _require_parquet(path, flag)
    if shift_delay and isinstance(calibration, Alignment) and calibration.delay_samples is not None:
        raise ValueError(
            f"The calibration holds a delay, and shifting the sensor by it needs the rows on both "
            f"sides of each part's ends, which {flag} does not bring together; apply it without "
            "a cluster, or give --no-delay to apply the alignment alone."
        )
    files = dataset_files(path) if is_dataset(path) else [Path(path)]
    connection = connect(arguments)
    target = Path(out)
    temporary = temporary_folder(target)
    try:
        dask: Any = importlib.import_module("dask")
        task = dask.delayed(apply_file, pure=False)
        tasks = [
            task(
                os.path.abspath(file),
                calibration,
                os.path.abspath(temporary / part_name(index)),
                shift_delay=shift_delay,
                **options,
            )
            for index, file in enumerate(files)
        ]
        reports: tuple[ApplyReport, ...] = dask.compute(*tasks)
        finish_dataset(temporary, target, replace=force)
    finally:
        shutil.rmtree(temporary, ignore_errors=True)
        connection.close()
    report = _sum_reports(reports)
    if progress is not None:
        progress(report.rows_read)
    return report


def applier(arguments: argparse.Namespace) -> Callable[..., ApplyReport]:
    """:func:`~magalign.io.files.apply_file`, or on a cluster :func:`apply_on_cluster`."""
    if not requested(arguments):
        return apply_file

    def on_cluster(path: str, calibration: Any, out: str, **options: Any) -> ApplyReport:
        return apply_on_cluster(path, calibration, out, arguments=arguments, **options)

    return on_cluster
