"""Fit from and apply to files of any size, streaming: constant memory, no row lost.

:func:`fit_file` reads only the two sensors' columns, batch by batch, through the one pass of
:func:`magalign.estimators.alignment.reduce_alignment`; rows with a missing or non-finite
value are skipped and counted. :func:`sensor_source` gives any estimator a file's sensors as a
:class:`~magalign.io.sources.FileSource`, read again for every pass.
:func:`apply_file` corrects every batch and writes it at once, all other columns written
through unchanged, the row count and order kept; the output appears under its name only when
complete (:func:`magalign.io.tables.open_writer`).

Passed through unchanged means: from Parquet, the same values of the same type; from CSV, the
same text, field for field (the other columns are read as text, never converted, so an integer
beyond int64 or a column whose values change kind halfway through comes out as it went in). A
CSV output holds that text as it was, quoted only where it must be, with ``,`` between fields
and line feeds between rows; a Parquet output holds it as text columns (``string``): magalign
does not guess the types of columns it does not use. A Parquet column that CSV cannot hold (a
list, a struct, a map) is refused before anything is written, with the advice to write Parquet.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from magalign._validation import as_unit
from magalign.calibration.alignment import Alignment
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.document import load
from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import CalibrationWarning, option
from magalign.estimators.alignment import difference_rms, reduce_alignment, solve_alignment
from magalign.io.columns import convention_columns, list_columns, sensor_columns
from magalign.io.datasets import DatasetWriter, input_files, is_dataset, open_dataset_writer
from magalign.io.logs.table import LogReading, reading_for
from magalign.io.sources import FileSource
from magalign.io.tables import (
    DEFAULT_BATCH_ROWS,
    TableReader,
    TableWriter,
    numeric_columns,
    open_table,
    open_writer,
)
from magalign.models import DEFAULT_ALIGNMENT_MODEL, DEFAULT_METHOD
from magalign.units import scale_between

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = [
    "ApplyReport",
    "FitReport",
    "apply_file",
    "fit_file",
    "fit_source",
    "sensor_source",
    "write_columns",
    "write_sensors",
]

Progress = Callable[[int], None]
"""Called with the number of rows processed so far."""


@dataclass(frozen=True)
class FitReport:
    """What :func:`fit_file` read.

    Attributes
    ----------
    rows_read : int
        Data rows in the file.
    rows_used : int
        Rows whose six sensor values were all finite.
    rows_skipped : int
        Rows with a missing, NaN or infinite sensor value, left out of the fit.
    residual_rms_before : numpy.ndarray
        RMS of ``reference - sensor`` per component over the rows used, in the data's unit:
        the misalignment that the calibration removes.
    """

    rows_read: int
    rows_used: int
    rows_skipped: int
    residual_rms_before: NDArray[np.float64]


@dataclass(frozen=True)
class ApplyReport:
    """What :func:`apply_file` wrote.

    Attributes
    ----------
    rows_read, rows_written : int
        Data rows in and out (equal unless ``drop_invalid``).
    rows_invalid : int
        Rows whose sensor values were missing or non-finite (or, for an alignment with an
        interference, the current): left missing in the output, or dropped with
        ``drop_invalid``.
    rows_outside : int
        Rows where a sensor shifted by its calibration's delay has no value: their instant lies
        outside the span of its shifted samples (at the recording's ends). Left missing in the
        output, never dropped.
    current_name : str or None
        The column whose current the calibration's interference was corrected with; None where
        the calibration holds no interference.
    rows_current_missing : int
        Of ``rows_invalid``, those whose sensor values were there but the current was missing
        or non-finite: the interference cannot be corrected there, so the sensor's corrected
        values are left missing like those of a row without them (or dropped).
    """

    rows_read: int
    rows_written: int
    rows_invalid: int
    rows_outside: int = 0
    current_name: str | None = None
    rows_current_missing: int = 0


def fit_file(
    path: str | os.PathLike[str],
    *,
    reference: str,
    sensor: str,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    method: str = DEFAULT_METHOD,
    noise_ratio: float | None = None,
    unit: str = "nT",
    columns: Mapping[str, Sequence[str]] | None = None,
    skip_rows: int = 0,
    progress: Progress | None = None,
    time_ordered: bool = True,
    delimiter: str | None = None,
    encoding: str | None = None,
    log: LogReading | None = None,
) -> tuple[Alignment, FitReport]:
    """Fit ``reference ≈ H @ sensor (+ offset)`` to two sensors of a CSV or Parquet file.

    Streams the file once, through the same pass as :func:`magalign.fit_alignment`.

    Parameters
    ----------
    path : str or os.PathLike
        The recording (``.csv``, ``.parquet``).
    reference, sensor : str
        Sensor names, found by the naming convention of :mod:`magalign.io.columns` or in
        ``columns``.
    model, method : str
        As for :func:`magalign.fit_alignment`.
    noise_ratio : float, optional
        As for :func:`magalign.fit_alignment` (``method="tls"``; default: measured).
    unit : str, optional
        Unit of the sensor columns; the calibration is made and recorded in it.
    columns : mapping, optional
        Explicit column triplets by sensor name, e.g. ``{"s1": ("bx1", "by1", "bz1")}``.
    skip_rows : int, optional
        Lines before the header row.
    progress : callable, optional
        Called with the number of rows read so far.
    time_ordered : bool, optional
        As for :func:`magalign.fit_alignment`: whether the file's rows are in time order.
    delimiter, encoding : str, optional
        CSV only: how the text is read (:func:`magalign.io.tables.open_table`).
    log : LogReading, optional
        A drone log only: raw or as logged (its unit is ``unit``).

    Returns
    -------
    (Alignment, FitReport)
    """
    unit = as_unit(unit)
    log = reading_for(path, log, unit)
    roles = {"reference": reference, "sensor": sensor}
    with sensor_source(
        path,
        roles,
        columns=columns,
        skip_rows=skip_rows,
        progress=progress,
        delimiter=delimiter,
        encoding=encoding,
        log=log,
    ) as source:
        return fit_source(
            source,
            model=model,
            method=method,
            noise_ratio=noise_ratio,
            unit=unit,
            reference_name=reference,
            sensor_name=sensor,
            time_ordered=time_ordered,
        )


def fit_source(
    source: Any,
    *,
    model: str,
    method: str,
    noise_ratio: float | None,
    unit: str,
    reference_name: str,
    sensor_name: str,
    time_ordered: bool,
) -> tuple[Alignment, FitReport]:
    """:func:`fit_file` of an open source of a file's rows: one pass, the RMS before from it.

    Parameters
    ----------
    source : FileSource or a source that counts its rows likewise
        Open; its chunks hold ``"reference"`` and ``"sensor"``, and it has ``rows_read``,
        ``rows_used`` and ``rows_skipped`` after a pass (a file read on a cluster has too).
    model, method, noise_ratio, unit, time_ordered :
        As for :func:`fit_file`.
    reference_name, sensor_name : str
        The sensors' names, recorded in the result.

    Returns
    -------
    (Alignment, FitReport)
    """
    moments = reduce_alignment(source, model=model, method=method)
    alignment = solve_alignment(
        moments,
        model=model,
        method=method,
        noise_ratio=noise_ratio,
        unit=unit,
        reference_name=reference_name,
        sensor_name=sensor_name,
        time_ordered=time_ordered,
    )
    report = FitReport(
        rows_read=source.rows_read,
        rows_used=source.rows_used,
        rows_skipped=source.rows_skipped,
        residual_rms_before=difference_rms(moments),
    )
    return alignment, report


def sensor_source(
    path: str | os.PathLike[str],
    roles: Mapping[str, str],
    *,
    columns: Mapping[str, Sequence[str]] | None = None,
    single: Mapping[str, str] | None = None,
    skip_rows: int = 0,
    progress: Progress | None = None,
    batch_rows: int = DEFAULT_BATCH_ROWS,
    refuse_missing: str | None = None,
    delimiter: str | None = None,
    encoding: str | None = None,
    log: LogReading | None = None,
) -> FileSource:
    """A file's sensors, by role, as a source of chunks (the naming convention or ``columns``).

    Parameters
    ----------
    path : str or os.PathLike
        The recording.
    roles : mapping of str to str
        The name of each array in the chunks and the sensor it holds, e.g.
        ``{"reference": "mag1", "sensor": "mag2"}``.
    columns : mapping, optional
        Explicit column triplets by sensor name.
    single : mapping of str to str, optional
        Arrays of one column each (a time), by name.
    skip_rows : int, optional
        Lines before the header row.
    progress : callable, optional
        Called with the number of rows read so far in each pass.
    batch_rows : int, optional
        Rows per batch read from the file.
    refuse_missing : str, optional
        Refuse rows with a missing value, for this reason (:class:`FileSource`).
    delimiter, encoding : str, optional
        CSV only: how the text is read (:func:`magalign.io.tables.open_table`).
    log : LogReading, optional
        A drone log only: raw or as logged, and the unit of its compass columns.

    Returns
    -------
    FileSource

    Raises
    ------
    ValueError
        For a sensor the file does not hold, two roles that name the same sensor's columns,
        or a problem with the file.
    """
    with open_table(
        path, skip_rows=skip_rows, delimiter=delimiter, encoding=encoding, log=log
    ) as table:
        names = table.column_names
    triplets = {role: sensor_columns(names, name, columns) for role, name in roles.items()}
    seen: dict[frozenset[str], str] = {}
    for role, triplet in triplets.items():
        key = frozenset(triplet)
        if key in seen:
            first = seen[key]
            raise ValueError(f"{option(first)} and {option(role)} name the same sensor; name two.")
        seen[key] = role
    arrays: dict[str, Sequence[str]] = dict(triplets)
    for role, column in (single or {}).items():
        if column not in names:
            raise ValueError(
                f"No column {column!r} ({option(role)}) in {os.fspath(path)!r}; found "
                f"{list_columns(names)}."
            )
        arrays[role] = [column]
    return FileSource(
        path,
        arrays=arrays,
        skip_rows=skip_rows,
        progress=progress,
        batch_rows=batch_rows,
        refuse_missing=refuse_missing,
        delimiter=delimiter,
        encoding=encoding,
        log=log,
    )


def _calibration_of(calibration: object) -> Alignment | ArrayCalibration | Intrinsic:
    """A calibration, read from its file where it is given by path."""
    if isinstance(calibration, str | os.PathLike):
        calibration = load(calibration)
    if not isinstance(calibration, Alignment | ArrayCalibration | Intrinsic):
        raise ValueError(
            f"Expected {option('calibration')} to be an alignment, an intrinsic or an array "
            f"calibration, or the path of its file; got {type(calibration).__name__}."
        )
    return calibration


Corrector = Callable[[NDArray[np.float64], NDArray[np.float64] | None], NDArray[np.float64]]
"""A sensor's raw values ``(m, 3)``, finite, and the current at them ``(m,)`` (None: no
interference) to its corrected values ``(m, 3)``."""


def _correctors(
    calibration: Alignment | ArrayCalibration | Intrinsic, data_unit: str | None
) -> dict[str, Corrector]:
    """For each sensor the calibration corrects, a map from its raw values to corrected ones.

    Values come and go in the data's unit (the calibration's ``apply`` with ``unit=``); the
    current is only an alignment's or an intrinsic calibration's (its interference), None for
    an array's.
    """
    if isinstance(calibration, ArrayCalibration):
        if data_unit is not None:
            scale_between(data_unit, calibration.unit)  # refuses counts against nT, at once
        unit_magnitude = [
            name for name, part in calibration.intrinsics.items() if part.field is None
        ]
        if unit_magnitude and (data_unit or calibration.unit) != "counts":
            warnings.warn(
                f"The array calibration was fitted to unit magnitude (no {option('field')}): "
                f"the corrected columns of {', '.join(map(repr, unit_magnitude))} are in units "
                f"of the field's magnitude, near 1, not in {data_unit or calibration.unit}; "
                f"refit with {option('field')} for values in {data_unit or calibration.unit}.",
                CalibrationWarning,
                stacklevel=3,
            )

        def corrector(name: str) -> Corrector:
            def correct(
                values: NDArray[np.float64], current: NDArray[np.float64] | None
            ) -> NDArray[np.float64]:
                return calibration.apply({name: values}, unit=data_unit)[name]

            return correct

        return {name: corrector(name) for name in calibration.sensors}
    if calibration.sensor_name is None:
        raise ValueError(
            "The calibration names no sensor (it was not fitted on a file); "
            "fit it with `magalign fit` to record the sensor's name."
        )
    if isinstance(calibration, Intrinsic):
        intrinsic, name = calibration, calibration.sensor_name
        intrinsic.in_unit(data_unit)  # refuses counts against nT, at once
        if intrinsic.field is None:
            warnings.warn(
                f"The calibration of {name!r} was fitted to unit magnitude "
                f"(no {option('field')}): its corrected columns are in units of the field's "
                f"magnitude, near 1, not in {data_unit or intrinsic.unit}; refit with "
                f"{option('field')} for values in {data_unit or intrinsic.unit}.",
                CalibrationWarning,
                stacklevel=3,
            )
        return {
            name: lambda values, current: intrinsic.apply(values, unit=data_unit, current=current)
        }
    alignment = calibration
    alignment.offset_in(data_unit)  # refuses counts against nT, at once
    return {
        calibration.sensor_name: lambda values, current: alignment.apply(
            values, unit=data_unit, current=current
        )
    }


def _current_of(
    calibration: Alignment | ArrayCalibration | Intrinsic,
    names: Sequence[str],
    current: str | None,
    path: str,
) -> str | None:
    """The column of the current to correct the interference with; None: no interference."""
    fitted = calibration.current_name if isinstance(calibration, Alignment | Intrinsic) else None
    if fitted is None:
        if current is not None:
            raise ValueError(
                f"The calibration was fitted without a current, so {option('current')} "
                f"{current!r} has no interference to correct; drop it, or refit with "
                f"{option('current')}."
            )
        return None
    column = fitted if current is None else current
    if column in names:
        return column
    if current is None:
        raise ValueError(
            f"The calibration corrects the interference of the current {fitted!r}, but "
            f"{path!r} has no column {fitted!r}; name the current column with "
            f"{option('current')} (found {list_columns(names)})."
        )
    raise ValueError(
        f"No column {current!r} ({option('current')}) in {path!r}; found {list_columns(names)}."
    )


def _current_values(
    batch: pa.RecordBatch, column: str, table: TableReader, first_row: int
) -> NDArray[np.float64]:
    """A batch's current as float64, ``(m,)``, missing values NaN, whether numbers or text.

    ``first_row``: the batch's first data row in ``table``, for a message.

    A CSV file's current is read as its text, to be written back unchanged: it is read here as
    the CSV reader reads numbers for the fit (blanks around it ignored, its null spellings
    missing), so that a row the fit left out is one whose corrected values are missing here.
    """
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as csv

    values = batch.column(column)
    if not (pa.types.is_string(values.type) or pa.types.is_large_string(values.type)):
        return numeric_columns(batch, [column])[:, 0]
    trimmed = pc.utf8_trim_whitespace(values)
    nulls = pa.array(csv.ConvertOptions().null_values, type=values.type)
    trimmed = pc.if_else(pc.is_in(trimmed, value_set=nulls), None, trimmed)
    try:
        numbers = pc.cast(trimmed, pa.float64())
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        text = trimmed.to_pylist()
        row = next((index for index, value in enumerate(text) if not _is_number(value)), 0)
        raise ValueError(
            f"The current column {column!r} holds {text[row]!r} at "
            f"{table.line_of(first_row + row)}, which is no number; fix that value, or name "
            f"another column with {option('current')}."
        ) from None
    return numeric_columns(pa.record_batch([numbers], names=[column]), [column])[:, 0]


def _is_number(text: str | None) -> bool:
    if text is None:
        return True
    try:
        float(text)
    except ValueError:
        return False
    return "_" not in text


def _delay_of(
    calibration: object, names: Sequence[str], time: str | None, shift_delay: bool, path: str
) -> tuple[float, str] | None:
    """The delay to shift the sensor by, seconds, and the time column; None: no shift."""
    from magalign.io.delayed import find_time_column

    if not isinstance(calibration, Alignment) or calibration.delay_samples is None:
        return None
    if not shift_delay:
        return None
    no_delay = option("shift_delay", "False", flag_value="").rstrip()
    seconds = calibration.delay_seconds
    if seconds is None:
        raise ValueError(
            f"The calibration holds a delay of {calibration.delay_samples:.4g} samples but not "
            "the sampling rate, so it cannot be put in seconds; refit it with "
            f"{option('rate_hz', 'HZ')} or a time column, or give {no_delay} to apply the "
            "alignment alone."
        )
    column = find_time_column(names, time, path)
    if column is None:
        raise ValueError(
            f"The calibration holds a delay of {seconds:.6g} s, and shifting the sensor by it "
            f"needs the rows' times, but {path!r} has no time column; name it with "
            f"{option('time', 'COL')}, or give {no_delay} to apply the alignment alone."
        )
    return seconds, column


def _delayed(
    batches: Iterable[pa.RecordBatch],
    calibration: object,
    delayed: tuple[float, str] | None,
    triplets: Mapping[str, Sequence[str]],
) -> Iterator[tuple[pa.RecordBatch, NDArray[np.float64] | None, NDArray[np.bool_]]]:
    """The batches, with the sensor shifted by the delay where there is one (else None)."""
    from magalign.io.delayed import shifted_batches

    if delayed is None or not isinstance(calibration, Alignment):
        for batch in batches:
            yield batch, None, np.zeros(batch.num_rows, dtype=bool)
        return
    seconds, column = delayed
    triplet = triplets[str(calibration.sensor_name)]
    yield from shifted_batches(batches, seconds, column, triplet)


# Rows corrected by one call of a calibration's apply. OpenBLAS multiplies an (m, 3) block by a
# 3x3 matrix on several threads from m * 3 * 3 = 262,144 (m about 29,000) on; on a busy machine
# those threads cost more than the product (measured on 2 shared processors under load: 5 to
# 39 ms a batch of 65,536 rows on two threads, 0.3 to 3 ms on one), so a batch is corrected in
# slices below that size.
_CORRECT_ROWS = 16_384


def _in_slices(
    corrector: Corrector, values: NDArray[np.float64], current: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """``corrector`` of ``values`` ``(m, 3)`` (and ``current`` ``(m,)``), a slice at a time."""
    if len(values) <= _CORRECT_ROWS:
        return corrector(values, current)
    result = np.empty_like(values)
    for start in range(0, len(values), _CORRECT_ROWS):
        part = slice(start, start + _CORRECT_ROWS)
        result[part] = corrector(values[part], None if current is None else current[part])
    return result


def apply_file(
    path: str | os.PathLike[str],
    calibration: Alignment | ArrayCalibration | Intrinsic | str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    unit: str | None = None,
    columns: Mapping[str, Sequence[str]] | None = None,
    skip_rows: int = 0,
    keep_original: bool = False,
    drop_invalid: bool = False,
    force: bool = False,
    progress: Progress | None = None,
    delimiter: str | None = None,
    encoding: str | None = None,
    time: str | None = None,
    shift_delay: bool = True,
    log: LogReading | None = None,
    current: str | None = None,
) -> ApplyReport:
    """Correct the calibrated sensors of a file into the reference frame, writing a new file.

    Each corrected sensor's three columns are replaced, under the same names and in the same
    places, by the calibration's correction of their values; every other column is written
    through unchanged, in the same order, row for row (from a CSV file: its text, field for
    field; see the module docstring). A sensor's values that are missing or non-finite in a row
    stay missing there (or the row is dropped with ``drop_invalid``). An alignment fitted with
    a current (:attr:`~magalign.Alignment.current_name`) also removes its interference with
    the current of each row (:meth:`magalign.Alignment.apply` with ``current=``): where a
    row's current is missing or non-finite, so are the sensor's corrected values, as above.

    Parameters
    ----------
    path : str or os.PathLike
        The recording to correct; never modified.
    calibration : Alignment, ArrayCalibration, Intrinsic, str or os.PathLike
        An alignment or an intrinsic calibration with ``sensor_name`` set (as written by
        ``magalign fit``), which corrects that sensor (``matrix @ (raw - offset)`` for an
        intrinsic one); or an array calibration, which corrects every sensor it names; or the
        path of a calibration file holding one (read with :func:`magalign.load`).
    out : str or os.PathLike
        Output file; its extension chooses the format. Written atomically. From a dataset (a
        folder or a glob of Parquet files), a folder of parts ``part-00000.parquet``, ... in
        the order of the rows (:class:`magalign.io.datasets.DatasetWriter`).
    unit : str, optional
        Unit of the data (default: the calibration's). A physical unit other than the
        calibration's is converted; ``counts`` against a physical unit is refused.
    columns : mapping, optional
        Explicit column triplets by sensor name.
    skip_rows : int, optional
        Lines before the header row.
    keep_original : bool, optional
        Also keep the uncorrected values, as ``<column>_uncorrected`` beside the corrected ones.
    drop_invalid : bool, optional
        Drop rows with a missing or non-finite value of a corrected sensor (counted).
    force : bool, optional
        Replace an existing ``out``.
    progress : callable, optional
        Called with the number of rows processed so far.
    delimiter, encoding : str, optional
        CSV only: how the text of ``path`` is read (:func:`magalign.io.tables.open_table`).
        A CSV output is UTF-8, ``,``-separated.
    time : str, optional
        The rows' time column, seconds (default: the one named as in
        :data:`magalign.io.delayed.TIME_COLUMNS`). Used for an alignment that holds a delay.
    shift_delay : bool, optional
        For an alignment that holds a delay (``delay_samples``): first resample the sensor onto
        the reference's instants, ``resample(t + delay_seconds, sensor, t)``, streaming
        (:mod:`magalign.io.delayed`), then correct it (default); False: correct without shifting.
    log : LogReading, optional
        ``path`` a drone log only: raw or as logged; its table is read in ``unit`` (default:
        the calibration's) and written with the corrected sensors (never as a log).
    current : str, optional
        For an alignment or an intrinsic calibration fitted with a current: the column holding
        it, in the unit of the fitted current (default: the calibration's ``current_name``,
        where the data have that column; a drone log's is ``current``, A). Refused for a
        calibration without one. The column itself is written through unchanged.

    Returns
    -------
    ApplyReport

    Raises
    ------
    ValueError
        For a problem with the file or the calibration, or a column that the output's format
        cannot hold (a Parquet list column written to CSV), before anything is written; for
        an alignment holding a delay (unless ``shift_delay=False``), a file without a time
        column or a delay without its rate; times missing or not increasing; for an alignment
        fitted with a current, data without its column (or ``current`` not among them), or a
        current value that is no number; ``current`` given for a calibration without one.

    Warns
    -----
    CalibrationWarning
        For an intrinsic calibration fitted to unit magnitude (no field): the corrected columns
        are then in units of the field's magnitude, not in the unit of the data.
    """
    import pyarrow as pa

    calibration = _calibration_of(calibration)
    data_unit = None if unit is None else as_unit(unit)
    correctors = _correctors(calibration, data_unit)
    log = reading_for(path, log, data_unit or str(calibration.unit))
    rows_read = rows_written = rows_invalid = rows_outside = rows_current_missing = 0
    with open_table(
        path, skip_rows=skip_rows, delimiter=delimiter, encoding=encoding, log=log
    ) as table:
        triplets = {name: sensor_columns(table.column_names, name, columns) for name in correctors}
        current_column = _current_of(calibration, table.column_names, current, os.fspath(path))
        delayed = _delay_of(calibration, table.column_names, time, shift_delay, os.fspath(path))
        owner = {column: name for name, triplet in triplets.items() for column in triplet}
        # A CSV file's other columns as their text: passed through, never converted.
        text = {
            name: pa.string()
            for name in table.column_names
            if table.format == "csv" and name not in owner
        }
        schema = pa.schema(
            [
                field.with_type(text[field.name]) if field.name in text else field
                for field in table.schema
            ]
        )
        output_fields = []
        for field in schema:
            if field.name in owner:
                output_fields.append(pa.field(field.name, pa.float64()))
                if keep_original:
                    output_fields.append(pa.field(f"{field.name}_uncorrected", pa.float64()))
            else:
                output_fields.append(field)
        output_schema = pa.schema(output_fields)
        # A dataset in, a dataset out: part-00000.parquet, ... (magalign.io.datasets).
        writer_of: Callable[..., TableWriter | DatasetWriter]
        writer_of = open_dataset_writer if is_dataset(path) else open_writer
        with writer_of(out, output_schema, force=force, inputs=input_files(path)) as writer:
            batches = table.batches(float_columns=list(owner), column_types=text)
            for batch, shifted, outside in _delayed(batches, calibration, delayed, triplets):
                corrected, valid = {}, {}
                amps = None
                if current_column is not None:
                    amps = _current_values(batch, current_column, table, rows_read)
                for name, triplet in triplets.items():
                    values = numeric_columns(batch, triplet) if shifted is None else shifted
                    good = np.isfinite(values).all(axis=1)
                    if amps is not None:  # only one sensor's calibration has a current
                        without = good & ~np.isfinite(amps)
                        rows_current_missing += int(np.count_nonzero(without))
                        good &= ~without
                    valid[name] = good
                    if good.all():
                        corrected[name] = _in_slices(correctors[name], values, amps)
                    else:  # correct the valid rows only: an array calibration refuses NaN
                        corrected[name] = np.full_like(values, np.nan)
                        if good.any():
                            corrected[name][good] = _in_slices(
                                correctors[name], values[good], None if amps is None else amps[good]
                            )
                # A shifted sensor's rows outside its span are no invalid input: kept, counted.
                every = np.logical_and.reduce(list(valid.values())) | outside
                rows_outside += int(np.count_nonzero(outside))
                rows_read += batch.num_rows
                rows_invalid += int(np.count_nonzero(~every))
                arrays = []
                for field in schema:
                    column = batch.column(field.name)
                    if field.name in owner:
                        name = owner[field.name]
                        component = triplets[name].index(field.name)
                        arrays.append(pa.array(corrected[name][:, component], mask=~valid[name]))
                        if keep_original:
                            arrays.append(column)
                    else:
                        arrays.append(column)
                output = pa.RecordBatch.from_arrays(arrays, schema=output_schema)
                if drop_invalid and not every.all():
                    output = output.filter(pa.array(every))
                rows_written += output.num_rows
                writer.write_batch(output)
                if progress is not None:
                    progress(rows_read)
    return ApplyReport(
        rows_read, rows_written, rows_invalid, rows_outside, current_column, rows_current_missing
    )


def write_columns(
    path: str | os.PathLike[str],
    columns: Mapping[str, NDArray[np.float64]],
    *,
    force: bool = False,
) -> None:
    """Write equal-length 1-D arrays as the columns of a CSV or Parquet file, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; its extension chooses the format.
    columns : mapping of str to numpy.ndarray
        Column name to values, in the order given.
    force : bool, optional
        Replace an existing file.
    """
    import pyarrow as pa

    table = pa.table({name: pa.array(values) for name, values in columns.items()})
    with open_writer(path, table.schema, force=force) as writer:
        for batch in table.to_batches(max_chunksize=1 << 16):
            writer.write_batch(batch)


def write_sensors(
    path: str | os.PathLike[str],
    readings: Mapping[str, NDArray[np.float64]],
    *,
    extra: Mapping[str, NDArray[np.float64]] | None = None,
    force: bool = False,
) -> None:
    """Write sensors' ``(N, 3)`` readings as ``NAME_x, NAME_y, NAME_z`` columns, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; its extension chooses the format.
    readings : mapping of str to numpy.ndarray
        Readings by sensor name, all of the same length.
    extra : mapping of str to numpy.ndarray, optional
        Other columns (a time column, say), written first.
    force : bool, optional
        Replace an existing file.
    """
    write_columns(path, {**(extra or {}), **convention_columns(readings)}, force=force)
