"""A recording's time column: found by name, its sampling rate, and a sensor shifted by a delay.

A fitted delay (:attr:`magalign.Alignment.delay_samples`) says that the sensor's row ``i`` was
taken ``d`` seconds after the reference's. To bring the sensor onto the reference's instants
``t`` the sensor's readings, taken at ``t + d``, are interpolated at ``t``: the semantics of
``magalign.resample(t + d, sensor, t)`` (:mod:`magalign.resample`: the not-a-knot cubic spline,
never extrapolated). :class:`DelayShift` does it batch by batch for a file of any size, each
batch interpolated by the spline through the samples around it (:data:`SPLINE_HALO` on each
side), held back only until the samples after it have been read: every row comes out, once,
in order; a row whose instant lies outside the span of the shifted samples gets no value
(missing) and is counted.

:func:`find_time_column` names the time column: the one given, or the only column whose name is
one of :data:`TIME_COLUMNS` (letter case aside). :func:`sampling_rate` is the rate of a time
column from the median interval between its rows, refused where the rows are not evenly
sampled.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from typing import TYPE_CHECKING, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from magalign.errors import option
from magalign.io.columns import list_columns
from magalign.io.logs.table import LogReading
from magalign.io.tables import numeric_columns, open_table
from magalign.resample import SPLINE_HALO, local_spline

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = [
    "EVEN_FRACTION",
    "EVEN_TOLERANCE",
    "TIME_COLUMNS",
    "DelayShift",
    "column_times",
    "find_time_column",
    "sampling_rate",
    "shifted_batches",
]

TIME_COLUMNS = ("t", "time", "time_s", "timestamp")
"""Names (letter case aside) of a column taken as the rows' time in seconds when none is given."""

EVEN_TOLERANCE = 0.1
"""Relative distance from the median interval within which an interval counts as even."""

EVEN_FRACTION = 0.01
"""Largest fraction of intervals that may be uneven for the rows to count as evenly sampled."""

# Fewest samples for a genuine not-a-knot cubic (magalign.resample).
_MINIMUM_SPLINE_SAMPLES = 4

Item = TypeVar("Item")


def find_time_column(names: Sequence[str], given: str | None, path: str) -> str | None:
    """The time column of a file: ``given``, or the only column named as in :data:`TIME_COLUMNS`.

    Parameters
    ----------
    names : sequence of str
        The file's column names.
    given : str or None
        The column named by the user (``time=``, ``--time``).
    path : str
        The file, for messages.

    Returns
    -------
    str or None
        The column; None where none is given or found.

    Raises
    ------
    ValueError
        For a given column the file does not hold, or two columns that could be the time.
    """
    if given is not None:
        if given not in names:
            raise ValueError(
                f"No column {given!r} ({option('time')}) in {path!r}; found {list_columns(names)}."
            )
        return given
    found = [name for name in names if name.lower() in TIME_COLUMNS]
    if len(found) > 1:
        raise ValueError(
            f"{path!r} has several time columns ({', '.join(map(repr, found))}); name one with "
            f"{option('time')}."
        )
    return found[0] if found else None


def sampling_rate(
    path: str | os.PathLike[str],
    column: str,
    *,
    skip_rows: int = 0,
    delimiter: str | None = None,
    encoding: str | None = None,
    log: LogReading | None = None,
) -> float:
    """The sampling rate of evenly sampled rows, Hz, from their time column (one pass over it).

    The rate is one over the median interval between successive rows, the median taken over the
    batches' medians (constant memory). The rows count as evenly sampled where at most
    :data:`EVEN_FRACTION` of the intervals lie farther than :data:`EVEN_TOLERANCE` from their
    batch's median and the batches' medians agree within it.

    Parameters
    ----------
    path : str or os.PathLike
        The recording.
    column : str
        Its time column, seconds.
    skip_rows : int, optional
        Lines before the header row.
    delimiter, encoding : str, optional
        CSV only: how the text is read.
    log : LogReading, optional
        A drone log only: how it is read (its ``time`` column is the first compass's).

    Returns
    -------
    float
        Hz.

    Raises
    ------
    ValueError
        For a missing or non-finite time, times that do not increase, fewer than two rows, or
        rows that are not evenly sampled (the message gives the spread of the intervals).
    """
    medians: list[float] = []
    counts: list[int] = []
    uneven = 0
    smallest, largest = np.inf, -np.inf
    last: float | None = None
    with open_table(
        path, skip_rows=skip_rows, delimiter=delimiter, encoding=encoding, log=log
    ) as table:
        for batch in table.batches([column], float_columns=[column]):
            times = numeric_columns(batch, [column])[:, 0]
            if not np.isfinite(times).all():
                raise ValueError(
                    f"The time column {column!r} has a missing or non-finite value; fill or drop "
                    "those rows first."
                )
            joined = times if last is None else np.concatenate([[last], times])
            if joined.size:
                last = float(joined[-1])
            steps = np.diff(joined)
            if steps.size == 0:
                continue
            if (steps <= 0.0).any():
                raise ValueError(
                    f"The times of {column!r} must increase from row to row; sort the rows or "
                    "drop repeated time stamps first."
                )
            median = float(np.median(steps))
            medians.append(median)
            counts.append(int(steps.size))
            uneven += int(np.count_nonzero(np.abs(steps - median) > EVEN_TOLERANCE * median))
            smallest, largest = min(smallest, float(steps.min())), max(largest, float(steps.max()))
    if not counts:
        raise ValueError(f"The time column {column!r} needs two rows or more to give a rate.")
    order = np.argsort(medians)
    cumulative = np.cumsum(np.asarray(counts)[order])
    interval = float(np.asarray(medians)[order][np.searchsorted(cumulative, cumulative[-1] / 2)])
    total = int(cumulative[-1])
    drifting = any(abs(median - interval) > EVEN_TOLERANCE * interval for median in medians)
    if uneven > EVEN_FRACTION * total or drifting:
        raise ValueError(
            f"The rows are not evenly sampled by {column!r}: intervals from {smallest:.6g} to "
            f"{largest:.6g} s (median {interval:.6g} s), {uneven} of {total} beyond "
            f"{EVEN_TOLERANCE:.0%} of the median; resample the sensor onto the reference's "
            f"instants with {option('sensor_time')}, or give {option('rate_hz')} for rows known "
            "to be even."
        )
    return 1.0 / interval


class DelayShift(Generic[Item]):
    """A sensor's readings, taken ``delay`` seconds after each row's time, brought onto it.

    Fed batches in file order with :meth:`push` and closed with :meth:`finish`; each returns the
    batches now complete, in order, each with the sensor's values at its rows' instants (module
    notes). A batch is held until :data:`SPLINE_HALO` shifted samples follow its last instant.

    Parameters
    ----------
    delay : float
        Seconds: the sensor's row ``i`` was taken at ``t[i] + delay``.

    Attributes
    ----------
    rows_outside : int
        Rows so far whose instant lies outside the span of the shifted samples (given NaN).
    """

    def __init__(self, delay: float) -> None:
        self.delay = float(delay)
        self.rows_outside = 0
        self._times = np.empty(0)  # the shifted instants of the samples held, and their values
        self._values = np.empty((0, 3))
        self._first: float | None = None
        self._last_time = -np.inf
        self._pending: list[tuple[Item, NDArray[np.float64], NDArray[np.bool_]]] = []

    def push(
        self, item: Item, times: NDArray[np.float64], values: NDArray[np.float64]
    ) -> list[tuple[Item, NDArray[np.float64], NDArray[np.bool_]]]:
        """Add a batch: its rows' times ``(m,)`` (s) and raw readings ``(m, 3)`` (NaN: missing).

        Returns
        -------
        list of (item, numpy.ndarray, numpy.ndarray)
            The batches now complete, each with the sensor at its instants, ``(m, 3)`` (NaN where
            the raw reading was missing or the instant is outside the samples' span), and which
            of its rows are outside that span, ``(m,)`` bool.

        Raises
        ------
        ValueError
            For a missing or non-finite time, or times that do not increase.
        """
        if times.size:
            if not np.isfinite(times).all():
                raise ValueError(
                    "The time column has a missing or non-finite value; a delay needs every "
                    "row's time (fill or drop those rows first)."
                )
            steps = np.diff(np.concatenate([[self._last_time], times]))
            if (steps <= 0.0).any():
                raise ValueError(
                    "The times must increase from row to row to shift the sensor by a delay; "
                    "sort the rows or drop repeated time stamps first."
                )
            self._last_time = float(times[-1])
        valid = np.asarray(np.isfinite(values).all(axis=1), dtype=np.bool_)
        shifted = times[valid] + self.delay
        if shifted.size and self._first is None:
            self._first = float(shifted[0])
        self._times = np.concatenate([self._times, shifted])
        self._values = np.concatenate([self._values, values[valid]])
        self._pending.append((item, times, valid))
        done = []
        while self._pending:
            head, head_times, head_valid = self._pending[0]
            if head_times.size:
                after = np.searchsorted(self._times, head_times[-1], side="right")
                if after + SPLINE_HALO > len(self._times):
                    break
            self._pending.pop(0)
            done.append((head, *self._at(head_times, head_valid, ended=False)))
            if head_times.size:  # later instants are larger: keep only what they may need
                keep = np.searchsorted(self._times, head_times[-1], side="left") - SPLINE_HALO - 1
                keep = max(int(keep), 0)
                self._times, self._values = self._times[keep:], self._values[keep:]
        return done

    def finish(self) -> list[tuple[Item, NDArray[np.float64], NDArray[np.bool_]]]:
        """The batches still held, the recording having ended (see :meth:`push`)."""
        done = [(item, *self._at(times, valid, ended=True)) for item, times, valid in self._pending]
        self._pending = []
        return done

    def _at(
        self, targets: NDArray[np.float64], valid: NDArray[np.bool_], *, ended: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The sensor at ``targets`` and which targets lie outside the samples' span."""
        result = np.full((targets.size, 3), np.nan)
        if self._first is None:
            inside = np.zeros(targets.size, dtype=bool)
        else:
            inside = targets >= self._first
            if ended:
                inside &= targets <= self._times[-1]
        outside = ~inside & valid
        self.rows_outside += int(np.count_nonzero(outside))
        if not inside.any():
            return result, outside
        if len(self._times) < _MINIMUM_SPLINE_SAMPLES:
            raise ValueError(
                f"Shifting the sensor by its delay needs at least {_MINIMUM_SPLINE_SAMPLES} rows "
                f"with its values, got {len(self._times)}."
            )
        # A block at a time (magalign.resample.local_spline): one spline through a whole
        # batch held some 20 MB at 65,536 rows.
        result[inside] = local_spline(self._times, self._values, targets[inside])
        result[~valid] = np.nan  # a missing reading stays missing in its row
        return result, outside


def column_times(batch: pa.RecordBatch, column: str) -> NDArray[np.float64]:
    """A batch's time column as float64 seconds, ``(m,)``, whether numbers or their text.

    Raises
    ------
    ValueError
        For a value that is no number (a missing one is NaN, refused by :class:`DelayShift`).
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    values = batch.column(column)
    if pa.types.is_string(values.type) or pa.types.is_large_string(values.type):
        values = pc.if_else(pc.equal(pc.utf8_trim_whitespace(values), ""), None, values)
        try:
            values = pc.cast(values, pa.float64())
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as error:
            raise ValueError(
                f"The time column {column!r} holds a value that is no number of seconds; name "
                f"the time column with {option('time')}."
            ) from error
    return numeric_columns(pa.record_batch([values], names=[column]), [column])[:, 0]


def shifted_batches(
    batches: Iterable[pa.RecordBatch],
    delay: float,
    column: str,
    triplet: Sequence[str],
) -> Iterator[tuple[pa.RecordBatch, NDArray[np.float64], NDArray[np.bool_]]]:
    """Each batch, in order, with one sensor's readings shifted onto its rows' instants.

    Parameters
    ----------
    batches : iterable of pyarrow.RecordBatch
        The file's batches, in order, holding ``column`` and the sensor's ``triplet``.
    delay : float
        Seconds: the sensor's row ``i`` was taken at ``t[i] + delay`` (:class:`DelayShift`).
    column : str
        The time column, seconds.
    triplet : sequence of str
        The sensor's three columns.

    Yields
    ------
    (pyarrow.RecordBatch, numpy.ndarray, numpy.ndarray)
        The batch, the sensor at its instants ``(m, 3)`` (NaN: missing), and which of its rows
        lie outside the span of the shifted samples ``(m,)``.
    """
    shift: DelayShift[pa.RecordBatch] = DelayShift(delay)
    for batch in batches:
        yield from shift.push(batch, column_times(batch, column), numeric_columns(batch, triplet))
    yield from shift.finish()
