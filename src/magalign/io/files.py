"""Fit from and apply to files of any size, streaming: constant memory, no row lost.

:func:`fit_file` reads only the two sensors' columns, batch by batch, through the reduction of
:mod:`magalign.moments`; rows with a missing or non-finite value are skipped and counted.
:func:`apply_file` corrects every batch and writes it at once, all other columns written
through unchanged, the row count and order kept; the output appears under its name only when
complete (:func:`magalign.io.tables.open_writer`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign.align import alignment_moments, solve_alignment
from magalign.array import ArrayCalibration
from magalign.calibration import Alignment
from magalign.io.columns import convention_columns, sensor_columns
from magalign.io.tables import numeric_columns, open_table, open_writer
from magalign.moments import reduce_chunks
from magalign.units import normalise_unit, scale_between

__all__ = ["ApplyReport", "FitReport", "apply_file", "fit_file", "write_columns", "write_sensors"]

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
        Rows whose sensor values were missing or non-finite: left missing in the output, or
        dropped with ``drop_invalid``.
    """

    rows_read: int
    rows_written: int
    rows_invalid: int


def fit_file(
    path: str | os.PathLike[str],
    *,
    reference: str,
    sensor: str,
    model: str = "linear",
    method: str = "lstsq",
    unit: str = "nT",
    columns: Mapping[str, Sequence[str]] | None = None,
    skip_rows: int = 0,
    progress: Progress | None = None,
) -> tuple[Alignment, FitReport]:
    """Fit ``reference ≈ H @ sensor (+ offset)`` to two sensors of a CSV or Parquet file.

    Parameters
    ----------
    path : str or os.PathLike
        The recording (``.csv``, ``.parquet``).
    reference, sensor : str
        Sensor names, found by the naming convention of :mod:`magalign.io.columns` or in
        ``columns``.
    model, method : str
        As for :func:`magalign.fit_alignment`.
    unit : str, optional
        Unit of the sensor columns; the calibration is made and recorded in it.
    columns : mapping, optional
        Explicit column triplets by sensor name, e.g. ``{"s1": ("bx1", "by1", "bz1")}``.
    skip_rows : int, optional
        Lines before the header row.
    progress : callable, optional
        Called with the number of rows read so far.

    Returns
    -------
    (Alignment, FitReport)
    """
    unit = normalise_unit(unit)
    from_chunk = alignment_moments(model, method)
    with open_table(path, skip_rows=skip_rows) as table:
        reference_columns = sensor_columns(table.column_names, reference, columns)
        sensor_columns_ = sensor_columns(table.column_names, sensor, columns)
        if set(reference_columns) == set(sensor_columns_):
            raise ValueError("`--reference` and `--sensor` name the same sensor; name two.")
        counts = {"read": 0, "used": 0}
        before = np.zeros(3)

        def chunks() -> Iterator[tuple[NDArray, NDArray, None]]:
            nonlocal before
            wanted = [*reference_columns, *sensor_columns_]
            for batch in table.batches(columns=wanted, float_columns=wanted):
                values = numeric_columns(batch, wanted)
                valid = np.isfinite(values).all(axis=1)
                counts["read"] += len(values)
                if not valid.all():
                    values = values[valid]
                counts["used"] += len(values)
                reference_values = np.ascontiguousarray(values[:, :3])
                sensor_values = np.ascontiguousarray(values[:, 3:])
                before += np.sum((reference_values - sensor_values) ** 2, axis=0)
                if progress is not None:
                    progress(counts["read"])
                if len(values):
                    yield reference_values, sensor_values, None

        with np.errstate(over="ignore", invalid="ignore"):  # non-finite sums: reported below
            moments = reduce_chunks(from_chunk, chunks())
    skipped = counts["read"] - counts["used"]
    if moments is None:
        raise ValueError(
            f"No usable rows in {os.fspath(path)!r}: {counts['read']} read, {skipped} with a "
            "missing or non-finite sensor value."
        )
    if not moments.is_finite():
        raise ValueError("The readings are too large to be summed in float64; check the unit.")
    alignment = solve_alignment(
        moments,
        model=model,
        method=method,
        unit=unit,
        reference_name=reference,
        sensor_name=sensor,
    )
    report = FitReport(
        rows_read=counts["read"],
        rows_used=counts["used"],
        rows_skipped=skipped,
        residual_rms_before=np.sqrt(before / max(counts["used"], 1)),
    )
    return alignment, report


def _correctors(
    calibration: Alignment | ArrayCalibration, data_unit: str | None
) -> dict[str, Callable[[NDArray[np.float64]], NDArray[np.float64]]]:
    """For each sensor the calibration corrects, a map from its raw values to corrected ones.

    Values come and go in the data's unit: an alignment's offset is scaled to it; an array
    calibration's readings are scaled to its unit and back (a calibration to unit magnitude,
    ``field=None``, gives magnitudes near 1 whatever the unit).
    """
    if isinstance(calibration, ArrayCalibration):
        units = {part.unit for part in calibration.intrinsics.values()}
        unit_of_fit = units.pop() if len(units) == 1 else "nT"
        into_fit = scale_between(data_unit or unit_of_fit, unit_of_fit)

        def corrector(name: str) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
            def correct(values: NDArray[np.float64]) -> NDArray[np.float64]:
                return calibration.apply({name: values * into_fit})[name] / into_fit

            return correct

        return {name: corrector(name) for name in calibration.sensors}
    if calibration.sensor_name is None:
        raise ValueError(
            "The calibration names no sensor (it was not fitted on a file); "
            "fit it with `magalign fit` to record the sensor's name."
        )
    offset = calibration.offset * scale_between(calibration.unit, data_unit or calibration.unit)
    return {calibration.sensor_name: lambda values: values @ calibration.matrix.T + offset}


def apply_file(
    path: str | os.PathLike[str],
    calibration: Alignment | ArrayCalibration,
    out: str | os.PathLike[str],
    *,
    unit: str | None = None,
    columns: Mapping[str, Sequence[str]] | None = None,
    skip_rows: int = 0,
    keep_original: bool = False,
    drop_invalid: bool = False,
    force: bool = False,
    progress: Progress | None = None,
) -> ApplyReport:
    """Correct the calibrated sensors of a file into the reference frame, writing a new file.

    Each corrected sensor's three columns are replaced, under the same names and in the same
    places, by the calibration's correction of their values; every other column is written
    through unchanged, in the same order, row for row. A sensor's values that are missing or
    non-finite in a row stay missing there (or the row is dropped with ``drop_invalid``).

    Parameters
    ----------
    path : str or os.PathLike
        The recording to correct; never modified.
    calibration : Alignment or ArrayCalibration
        An alignment with ``sensor_name`` set (as written by ``magalign fit``), which corrects
        that sensor; or an array calibration, which corrects every sensor it names.
    out : str or os.PathLike
        Output file; its extension chooses the format. Written atomically.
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

    Returns
    -------
    ApplyReport
    """
    import pyarrow as pa

    data_unit = None if unit is None else normalise_unit(unit)
    correctors = _correctors(calibration, data_unit)
    rows_read = rows_written = rows_invalid = 0
    with open_table(path, skip_rows=skip_rows) as table:
        triplets = {name: sensor_columns(table.column_names, name, columns) for name in correctors}
        owner = {column: name for name, triplet in triplets.items() for column in triplet}
        schema = table.schema
        output_fields = []
        for field in schema:
            if field.name in owner:
                output_fields.append(pa.field(field.name, pa.float64()))
                if keep_original:
                    output_fields.append(field.with_name(f"{field.name}_uncorrected"))
            else:
                output_fields.append(field)
        output_schema = pa.schema(output_fields)
        with open_writer(out, output_schema, force=force, inputs=[path]) as writer:
            for batch in table.batches(float_columns=list(owner)):
                corrected, valid = {}, {}
                for name, triplet in triplets.items():
                    values = numeric_columns(batch, triplet)
                    valid[name] = good = np.isfinite(values).all(axis=1)
                    if good.all():
                        corrected[name] = correctors[name](values)
                    else:  # correct the valid rows only: an array calibration refuses NaN
                        corrected[name] = np.full_like(values, np.nan)
                        corrected[name][good] = correctors[name](values[good])
                every = np.logical_and.reduce(list(valid.values()))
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
    return ApplyReport(rows_read, rows_written, rows_invalid)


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
