"""A recording summarised in one streaming pass: what ``magalign info DATA`` prints.

The sensors are found as :func:`magalign.fit` finds them (:func:`magalign.io.columns.
find_sensors`), the time column as ``fit --fit-delay`` finds it
(:func:`magalign.io.delayed.find_time_column`). Memory stays constant: each batch adds to
running sums, a histogram of directions and the median interval of its rows.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign._validation import as_unit
from magalign.errors import option
from magalign.io.columns import CONVENTION, find_sensors, list_columns
from magalign.io.delayed import column_times, find_time_column
from magalign.io.logs.table import LogReading, reading_for
from magalign.io.sources import LARGEST_VALUE
from magalign.io.tables import TableReader, numeric_columns, open_table
from magalign.reductions.refinement import COVERAGE_CELLS, cells_hit

__all__ = ["RecordingSurvey", "SensorSurvey", "survey"]


@dataclass
class SensorSurvey:
    """One sensor of a recording, summarised.

    Attributes
    ----------
    name : str
        The sensor.
    columns : (str, str, str)
        Its x, y, z columns.
    rows_missing : int
        Rows where one of its three values is missing or not finite.
    magnitude_mean, magnitude_std : float
        Mean and standard deviation of the field magnitude over the other rows, in the unit of
        the recording (NaN where no row is complete).
    coverage : float
        Fraction of the equal-area cells of directions (the grid of
        :func:`magalign.reductions.refinement.cells_hit`) that the field's direction visits.
    """

    name: str
    columns: tuple[str, str, str]
    rows_missing: int = 0
    magnitude_mean: float = float("nan")
    magnitude_std: float = float("nan")
    coverage: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """The fields, JSON-ready (NaN as None)."""
        return {
            "name": self.name,
            "columns": list(self.columns),
            "rows_missing": self.rows_missing,
            "magnitude_mean": _finite(self.magnitude_mean),
            "magnitude_std": _finite(self.magnitude_std),
            "coverage": self.coverage,
        }


@dataclass
class RecordingSurvey:
    """A recording, summarised by :func:`survey`.

    Attributes
    ----------
    path : str
        The file.
    format : str
        ``"csv"`` or ``"parquet"``.
    rows : int
        Rows of data.
    unit : str
        Unit of the sensor columns (that of the magnitudes).
    sensors : list of SensorSurvey
        In the order of their x columns.
    time_column : str or None
        The time column, seconds, if one is named or found.
    interval_s : float or None
        Median interval between successive times, s (None without a time column or two times).
    span_s : float or None
        Last time minus first, s.
    """

    path: str
    format: str
    rows: int
    unit: str
    sensors: list[SensorSurvey] = field(default_factory=list)
    time_column: str | None = None
    interval_s: float | None = None
    span_s: float | None = None

    @property
    def rate_hz(self) -> float | None:
        """One over the median interval, Hz (None where there is none)."""
        if self.interval_s is None or not self.interval_s > 0.0:
            return None
        return 1.0 / self.interval_s

    def to_dict(self) -> dict[str, Any]:
        """The summary, JSON-ready."""
        return {
            "type": "recording",
            "path": self.path,
            "format": self.format,
            "rows": self.rows,
            "unit": self.unit,
            "time_column": self.time_column,
            "rate_hz": self.rate_hz,
            "interval_s": self.interval_s,
            "span_s": self.span_s,
            "coverage_cells": COVERAGE_CELLS,
            "sensors": [sensor.to_dict() for sensor in self.sensors],
        }

    def summary(self) -> str:
        """The summary as lines of text."""
        count = len(self.sensors)
        lines = [
            f"{self.path}: recording ({self.format}), {self.rows} rows, {count} "
            f"sensor{'' if count == 1 else 's'}"
        ]
        if self.time_column is None:
            lines.append(f"time: no time column (name one with {option('time')})")
        else:
            rate = self.rate_hz
            span = "" if self.span_s is None else f", span {self.span_s:.6g} s"
            shown = (
                "no rate (fewer than two increasing times)"
                if rate is None
                else (f"rate {rate:.6g} Hz (median interval {self.interval_s:.6g} s)")
            )
            lines.append(f"time: column {self.time_column!r}, {shown}{span}")
        for sensor in self.sensors:
            magnitude = (
                "no complete row"
                if not np.isfinite(sensor.magnitude_mean)
                else f"|B| {sensor.magnitude_mean:.6g} ± {sensor.magnitude_std:.3g} {self.unit}"
            )
            lines.append(
                f"  {sensor.name} ({', '.join(sensor.columns)}): {magnitude}, directions cover "
                f"{sensor.coverage:.0%} of {COVERAGE_CELLS} cells, {sensor.rows_missing} rows "
                "missing"
            )
        return "\n".join(lines)


class _Moments:
    """Running count, mean and spread of values, shifted by the first for accuracy."""

    def __init__(self) -> None:
        self.count = 0
        self.shift = 0.0
        self.total = 0.0
        self.squares = 0.0

    def add(self, values: np.ndarray[Any, np.dtype[np.float64]]) -> None:
        if values.size == 0:
            return
        if self.count == 0:
            self.shift = float(values[0])
        centred = values - self.shift
        self.count += int(values.size)
        self.total += float(centred.sum())
        self.squares += float(np.dot(centred, centred))

    def mean_std(self) -> tuple[float, float]:
        if self.count == 0:
            return float("nan"), float("nan")
        mean = self.total / self.count
        variance = max(self.squares / self.count - mean * mean, 0.0)
        return self.shift + mean, float(np.sqrt(variance))


def survey(
    path: str | os.PathLike[str],
    *,
    time: str | None = None,
    unit: str = "nT",
    columns: Mapping[str, Sequence[str]] | None = None,
    skip_rows: int = 0,
    delimiter: str | None = None,
    encoding: str | None = None,
    log: LogReading | None = None,
) -> RecordingSurvey:
    """Summarise a recording in one pass over its rows (constant memory).

    Parameters
    ----------
    path : str or os.PathLike
        A CSV or Parquet recording whose sensor columns follow the naming convention
        (:mod:`magalign.io.columns`).
    time : str, optional
        Its time column, seconds; by default the one column named as in
        :data:`magalign.io.delayed.TIME_COLUMNS`, if any.
    unit : str, optional
        Unit of the sensor columns, for the magnitudes (which are not converted).
    columns : mapping of str to three str, optional
        Explicit sensor columns, ``{"s1": ("bx1", "by1", "bz1")}``, in place of the convention.
    skip_rows : int, optional
        CSV only: lines before the column names.
    delimiter, encoding : str, optional
        CSV only: how the text is read.
    log : LogReading, optional
        A drone log only: raw or as logged (its compass columns are read in ``unit``).

    Returns
    -------
    RecordingSurvey

    Raises
    ------
    ValueError
        For a file that cannot be read as a table, one without sensor columns, an unknown unit
        or time column, or a value that is no number or beyond
        :data:`magalign.io.sources.LARGEST_VALUE`.
    """
    unit = as_unit(unit)
    shown = os.fspath(path)
    log = reading_for(path, log, unit)
    with open_table(
        path, skip_rows=skip_rows, delimiter=delimiter, encoding=encoding, log=log
    ) as table:
        names = table.column_names
        sensors = find_sensors(names, columns)
        if not sensors:
            raise ValueError(
                f"{shown!r} holds no sensor: no columns are named {CONVENTION} (columns: "
                f"{list_columns(names)}); name the columns so to summarise it."
            )
        time_column = find_time_column(names, time, shown)
        wanted = [column for triplet in sensors.values() for column in triplet]
        read = wanted if time_column is None or time_column in wanted else [*wanted, time_column]
        moments = {name: _Moments() for name in sensors}
        hits = {name: np.zeros(COVERAGE_CELLS, dtype=bool) for name in sensors}
        missing = dict.fromkeys(sensors, 0)
        rows = 0
        first: float | None = None
        last: float | None = None
        medians: list[float] = []
        counts: list[int] = []
        for batch in table.batches(read, float_columns=wanted):
            for name, triplet in sensors.items():
                values = numeric_columns(batch, triplet)
                finite = np.asarray(np.isfinite(values).all(axis=1), dtype=bool)
                _refuse_huge(table, values, finite, rows, triplet)
                missing[name] += int(np.count_nonzero(~finite))
                magnitude = np.linalg.norm(values[finite], axis=1)
                moments[name].add(magnitude)
                nonzero = magnitude > 0.0
                if nonzero.any():
                    hits[name] |= cells_hit(values[finite][nonzero] / magnitude[nonzero, None])
            times = np.zeros(0)
            if time_column is not None:
                times = column_times(batch, time_column)
                times = times[np.isfinite(times)]
            if times.size:
                if first is None:
                    first = float(times[0])
                joined = times if last is None else np.concatenate([[last], times])
                last = float(times[-1])
                steps = np.diff(joined)
                if steps.size:
                    medians.append(float(np.median(steps)))
                    counts.append(int(steps.size))
            rows += batch.num_rows
    if rows == 0:
        raise ValueError(f"{shown!r} holds no rows of data.")
    interval: float | None = None
    if counts:
        order = np.argsort(medians)
        cumulative = np.cumsum(np.asarray(counts)[order])
        position = int(np.searchsorted(cumulative, cumulative[-1] / 2))
        interval = float(np.asarray(medians)[order][position])
    span = None if first is None or last is None else last - first
    surveys = []
    for name, triplet in sensors.items():
        mean, std = moments[name].mean_std()
        surveys.append(
            SensorSurvey(
                name=name,
                columns=triplet,
                rows_missing=missing[name],
                magnitude_mean=mean,
                magnitude_std=std,
                coverage=float(np.count_nonzero(hits[name])) / COVERAGE_CELLS,
            )
        )
    return RecordingSurvey(
        path=shown,
        format=table.format,
        rows=rows,
        unit=unit,
        sensors=surveys,
        time_column=time_column,
        interval_s=interval,
        span_s=span,
    )


def _refuse_huge(
    table: TableReader,
    values: NDArray[np.float64],
    finite: NDArray[np.bool_],
    first_row: int,
    triplet: Sequence[str],
) -> None:
    """Refuse a reading beyond :data:`LARGEST_VALUE` (its square would overflow), by line."""
    magnitude = np.abs(np.where(finite[:, None], values, 0.0))
    if not len(values) or magnitude.max() <= LARGEST_VALUE:
        return
    row, column = np.argwhere(magnitude > LARGEST_VALUE)[0]
    raise ValueError(
        f"Cannot summarise {os.fspath(table.path)!r}: {table.line_of(first_row + int(row))} holds "
        f"{float(values[row, column])!r} in column {triplet[column]!r}; readings beyond "
        f"{LARGEST_VALUE:.1e} are too large for float64 sums; check the unit, or that line."
    )


def _finite(value: float) -> float | None:
    return value if np.isfinite(value) else None
