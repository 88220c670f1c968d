"""A whole recording read into memory: each sensor's readings, the time, the other columns.

:func:`read_sensors` is for recordings that fit in memory (a calibration turn of a few minutes
is about a megabyte per sensor); files of any size are streamed through
:mod:`magalign.io.tables` instead. Sensor columns are found by the naming convention of
:mod:`magalign.io.columns` or given explicitly, and readings in a physical unit are converted
to nanotesla, the library's unit (DESIGN.md §4).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from magalign._validation import as_unit
from magalign.io.columns import CONVENTION, Triplet, find_sensors, list_columns, sensor_columns
from magalign.io.logs.table import LogReading, reading_for
from magalign.io.tables import numeric_columns, open_table
from magalign.units import UNITS

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = ["TIME_COLUMNS", "Recording", "read_columns", "read_sensors"]

TIME_COLUMNS = ("time", "t", "timestamp")
"""Names (compared without regard to case) of the column taken as time when none is named."""


@dataclass(frozen=True, eq=False)
class Recording:
    """The sensors of a recording, read by :func:`read_sensors`.

    Attributes
    ----------
    sensors : dict of str to numpy.ndarray
        Each sensor's readings, shape ``(N, 3)``, float64, one row per sample and the columns
        x, y, z. In nT, converted from :attr:`unit`, except for ``unit="counts"``: counts have no
        physical scale and stay counts (see :attr:`field_unit`). Missing values are NaN.
    unit : str
        The unit the data were declared in (canonical spelling, e.g. ``"uT"``), as in the file.
    time : numpy.ndarray or None
        Shape ``(N,)``: the time column as float64 (missing values NaN) if it holds numbers, as
        ``datetime64`` if it holds dates and times, else as the values read. ``None`` where the
        recording has no time column.
    others : pyarrow.Table
        Every other column (neither a sensor's nor the time), untouched, in the file's order.
    columns : dict of str to (str, str, str)
        The x, y, z column names of each sensor.
    time_column : str or None
        The name of the time column, if any.
    """

    sensors: dict[str, NDArray[np.float64]]
    unit: str
    time: NDArray[Any] | None
    others: pa.Table
    columns: dict[str, Triplet]
    time_column: str | None = None

    @property
    def field_unit(self) -> str:
        """The unit of :attr:`sensors`: ``"nT"``, or ``"counts"`` for data in counts."""
        return "counts" if self.unit == "counts" else "nT"

    @property
    def n_samples(self) -> int:
        """Rows in the recording (``N``)."""
        return len(next(iter(self.sensors.values())))

    def __repr__(self) -> str:
        names = ", ".join(self.sensors)
        return (
            f"Recording({self.n_samples} samples, sensors {names}, unit {self.unit!r}, "
            f"time {self.time_column!r}, {self.others.num_columns} other columns)"
        )


def read_sensors(
    path: str | os.PathLike[str],
    *,
    sensors: Sequence[str] | Mapping[str, Sequence[str]] | None = None,
    columns: Mapping[str, Sequence[str]] | None = None,
    unit: str = "nT",
    time: str | None = None,
    skip_rows: int = 0,
    delimiter: str | None = None,
    encoding: str | None = None,
    log: LogReading | None = None,
) -> Recording:
    """Read the sensors of a CSV or Parquet recording into memory.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.csv``, ``.parquet`` or ``.pq`` file.
    sensors : sequence of str, or mapping of str to three str, optional
        Which sensors: by default every sensor the naming convention finds
        (:mod:`magalign.io.columns`); a list of names picks some of them (keyed in the result
        by the names given); a mapping ``{"s1": ("bx1", "by1", "bz1")}`` gives the columns
        explicitly, in place of the convention.
    columns : mapping of str to three str, optional
        The same mapping, under the name :func:`magalign.io.files.fit_file` gives it; not with
        a mapping in ``sensors``.
    unit : str, optional
        The unit of the sensor columns (:mod:`magalign.units`); readings are converted from
        it to nT, except counts, which stay counts.
    time : str, optional
        The time column. By default the first column named ``time``, ``t`` or ``timestamp``
        (without regard to case) that is not a sensor's, if there is one.
    skip_rows : int, optional
        CSV only: lines before the column names to skip.
    delimiter, encoding : str, optional
        CSV only: how the text is read (:func:`magalign.io.tables.open_table`).
    log : LogReading, optional
        A drone log only: raw or as logged (its compass columns are read in ``unit``).

    Returns
    -------
    Recording

    Raises
    ------
    ValueError
        For a problem with the file (:func:`magalign.io.tables.open_table`), an unknown unit, a
        sensor or time column that is not there, no sensor at all, or a sensor column that does
        not hold numbers. Missing values are no error: they are NaN, for the fit to handle.
    """
    unit = as_unit(unit)
    if columns is not None:
        if isinstance(sensors, Mapping):
            raise ValueError("Give the sensors' columns in `sensors` or in `columns`, not both.")
        picked = [sensors] if isinstance(sensors, str) else list(sensors or columns)
        missing = [name for name in picked if name not in columns]
        if missing:
            raise ValueError(f"`columns` gives no columns for {', '.join(missing)}.")
        sensors = {name: columns[name] for name in picked}
    log = reading_for(path, log, unit)
    with open_table(
        path, skip_rows=skip_rows, delimiter=delimiter, encoding=encoding, log=log
    ) as table:
        names = table.column_names
        triplets = _choose_sensors(names, sensors, path)
        sensor_names = {column for triplet in triplets.values() for column in triplet}
        time_column = _choose_time(names, time, sensor_names, path)
        floats = [name for name in names if name in sensor_names]
        data = _read_all(table, floats)

    factor = UNITS[unit]
    readings = {}
    for name, triplet in triplets.items():
        values = numeric_columns(data, triplet)
        if factor is not None and factor != 1.0:
            values *= factor
        readings[name] = values
    time_values = None if time_column is None else _time_values(data.column(time_column))
    others = data.select(
        [name for name in names if name not in sensor_names and name != time_column]
    )
    return Recording(
        sensors=readings,
        unit=unit,
        time=time_values,
        others=others,
        columns=triplets,
        time_column=time_column,
    )


def read_columns(
    path: str | os.PathLike[str],
    names: Sequence[str],
    *,
    skip_rows: int = 0,
    delimiter: str | None = None,
    encoding: str | None = None,
    log: LogReading | None = None,
) -> NDArray[np.float64]:
    """Some numeric columns of a recording, read into memory as they are (no unit converted).

    For columns that are no sensor's: an attitude, a gyroscope's rates.

    Parameters
    ----------
    path : str or os.PathLike
        A CSV, Parquet or drone-log recording (:func:`magalign.io.tables.open_table`).
    names : sequence of str
        The columns, in the order wanted.
    skip_rows, delimiter, encoding, log
        How the recording is read, as for :func:`read_sensors`.

    Returns
    -------
    numpy.ndarray
        ``(N, len(names))``, float64; missing values NaN.

    Raises
    ------
    ValueError
        For a column that is not there (the columns are listed) or does not hold numbers.
    """
    log = reading_for(path, log, "nT")
    with open_table(
        path, skip_rows=skip_rows, delimiter=delimiter, encoding=encoding, log=log
    ) as table:
        columns = table.column_names
        missing = [name for name in names if name not in columns]
        if missing:
            raise ValueError(
                f"No column {missing[0]!r} in {os.fspath(path)!r} (columns: "
                f"{list_columns(columns)})."
            )
        data = _read_all(table, list(names))
    return numeric_columns(data, list(names))


def _choose_sensors(
    names: list[str],
    sensors: Sequence[str] | Mapping[str, Sequence[str]] | None,
    path: str | os.PathLike[str],
) -> dict[str, Triplet]:
    if isinstance(sensors, Mapping):
        if not sensors:
            raise ValueError("`sensors` is empty; give at least one sensor, or pass None for all.")
        return find_sensors(names, sensors)
    if sensors is None:
        found = find_sensors(names)
        if not found:
            raise ValueError(
                f"No sensors in {os.fspath(path)!r}: no columns are named {CONVENTION} "
                f"(columns: {list_columns(names)}). Name the columns so, or give them "
                "explicitly, e.g. sensors={'s1': ('bx', 'by', 'bz')}."
            )
        return found
    picked = [sensors] if isinstance(sensors, str) else list(sensors)
    if not picked:
        raise ValueError("`sensors` is empty; name at least one sensor, or pass None for all.")
    if len(set(picked)) != len(picked):
        raise ValueError(f"`sensors` names a sensor twice: {', '.join(picked)}.")
    return {name: sensor_columns(names, name) for name in picked}


def _choose_time(
    names: list[str], time: str | None, sensor_names: set[str], path: str | os.PathLike[str]
) -> str | None:
    if time is None:
        for name in names:
            if name.casefold() in TIME_COLUMNS and name not in sensor_names:
                return name
        return None
    if time in names:
        match = time
    else:
        folded = [name for name in names if name.casefold() == time.casefold()]
        if len(folded) != 1:
            raise ValueError(
                f"No time column {time!r} in {os.fspath(path)!r} (columns: {list_columns(names)})."
            )
        match = folded[0]
    if match in sensor_names:
        raise ValueError(f"Column {match!r} cannot be both the time and a sensor's column.")
    return match


def _read_all(table: Any, floats: list[str]) -> pa.Table:
    """Every batch of an open table, as one table."""
    import pyarrow as pa

    return pa.Table.from_batches(list(table.batches(float_columns=floats)))


def _time_values(column: Any) -> NDArray[Any]:
    """A time column as numpy: float64 numbers (NaN missing), datetime64, or as read."""
    import pyarrow as pa

    kind = column.type
    if pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_decimal(kind):
        return numeric_columns(pa.table({"time": column}), ["time"])[:, 0]
    return np.asarray(column.to_numpy())
