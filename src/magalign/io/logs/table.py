"""A drone log as one table: the first compass's instants, every stream put onto them.

:func:`read_log` reads a DataFlash (``.bin``) or ULog (``.ulg``) file (:mod:`.dataflash`,
:mod:`.ulog`), undoes the onboard correction of the compasses with the parameters in force at
each sample unless ``as_logged`` (:mod:`.raw`), puts every stream onto the instants of the first
compass (:mod:`.timebase`) and gives an in-memory ``pyarrow.Table`` with the columns, in order:

``time`` (s, the log's clock); per compass ``NAME_x, NAME_y, NAME_z`` (:mod:`magalign.io.columns`'
convention, in ``unit``); ``current`` (A); ``throttle`` (0..1; ArduPilot only: PX4's is not
read); ``roll, pitch, yaw`` (degrees, the ZYX angles of the attitude, yaw in [-180, 180]);
``q0, q1, q2, q3`` (body to earth, Hamilton, scalar first); ``latitude, longitude`` (degrees),
``altitude`` (m); per compass ``NAME_health`` (1 or 0, ArduPilot) and ``NAME_temperature``
(°C, PX4). A column is there only where the log has the stream. No other column ends in an
axis letter, so the naming convention finds exactly the compasses.

A table is kept for its file (path, size and modification time checked), so that a fit of
several passes parses the log once.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from magalign._validation import as_unit
from magalign.errors import option
from magalign.io.logs.content import Compass, LogContent
from magalign.io.logs.timebase import OnBase, compass_onto, linear_onto, slerp_onto
from magalign.units import scale_between

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = [
    "LOG_FORMATS",
    "LogReading",
    "LogTable",
    "StreamReport",
    "clear_cache",
    "log_kind",
    "read_content",
    "read_log",
    "reading_for",
]

LOG_FORMATS: dict[str, str] = {".bin": "dataflash", ".ulg": "ulog"}
"""File extension (lower case) to log format."""

# Logs and tables kept in memory, most recent last: a fit's passes and a command's several
# readers (its table, raw or as logged, and the log's content for its GPS and parameters).
_CACHE_ENTRIES = 4
_CACHE: OrderedDict[tuple[Any, ...], Any] = OrderedDict()


@dataclass(frozen=True)
class LogReading:
    """How a drone log is read into a table.

    Attributes
    ----------
    as_logged : bool
        Take the compasses' values as logged (ArduPilot: after its onboard correction) instead
        of the sensor's raw readings (the default: the correction undone with the logged
        parameters). For PX4 from v1.11, whose ``sensor_mag`` is logged before calibration,
        both are the same.
    unit : str
        Unit of the compass columns (default nT); ``counts`` is refused when a log is read
        (:func:`read_log`): a log's readings have a physical unit.
    """

    as_logged: bool = False
    unit: str = "nT"

    def __post_init__(self) -> None:
        object.__setattr__(self, "unit", as_unit(self.unit))
        object.__setattr__(self, "as_logged", bool(self.as_logged))


@dataclass(frozen=True)
class StreamReport:
    """One stream of a log, as put on the table's instants.

    Attributes
    ----------
    name : str
        ``compass1``, ``mag0``, ``attitude``, ``current``, ``throttle``, ``gps``.
    source : str
        The log message it came from.
    samples : int
        Samples in the log (after repeated timestamps were dropped).
    rate_hz : float or None
        Median rate of its own timestamps.
    span_s : float
        Its last timestamp minus its first, seconds.
    rows_outside : int
        Table rows outside its span (NaN there).
    rows_unhealthy : int
        Table rows next to an unhealthy sample (NaN there; compasses only).
    samples_unhealthy : int
        Its own samples marked unhealthy.
    """

    name: str
    source: str
    samples: int
    rate_hz: float | None
    span_s: float
    rows_outside: int = 0
    rows_unhealthy: int = 0
    samples_unhealthy: int = 0

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON-ready values."""
        return {
            "name": self.name,
            "source": self.source,
            "samples": self.samples,
            "rate_hz": self.rate_hz,
            "span_s": self.span_s,
            "rows_outside": self.rows_outside,
            "rows_unhealthy": self.rows_unhealthy,
            "samples_unhealthy": self.samples_unhealthy,
        }


@dataclass(frozen=True)
class LogTable:
    """A log read into one table.

    Attributes
    ----------
    table : pyarrow.Table
        The columns of the module notes.
    content : LogContent
        The streams as logged, on their own clocks.
    reading : LogReading
        How it was read.
    raw : bool
        Whether the compass columns are the sensor's raw readings (the correction undone, or
        logged before it).
    streams : dict of str to StreamReport
        Per stream, by name.
    notes : list of str
        What was met on the way (the reader's notes, the correction's).
    """

    table: pa.Table
    content: LogContent
    reading: LogReading
    raw: bool
    streams: dict[str, StreamReport]
    notes: list[str] = field(default_factory=list)

    @property
    def compass_names(self) -> list[str]:
        """The compasses, in the firmware's numbering."""
        return [compass.name for compass in self.content.compasses]


def log_kind(path: str | os.PathLike[str]) -> str | None:
    """``"dataflash"`` or ``"ulog"`` for a file named as a log, else None (by extension)."""
    return LOG_FORMATS.get(Path(path).suffix.lower())


def _check_head(path: Path, kind: str) -> None:
    """Refuse a file whose first bytes are not those of its kind of log."""
    from magalign.io.logs.dataflash import DATAFLASH_MAGIC
    from magalign.io.logs.ulog import ULOG_MAGIC

    try:
        with path.open("rb") as handle:
            head = handle.read(len(ULOG_MAGIC))
    except OSError as error:
        raise ValueError(f"Cannot read {os.fspath(path)!r}: {error.strerror}.") from None
    if not head:
        raise ValueError(f"{os.fspath(path)!r} is empty.")
    if kind == "dataflash" and not head.startswith(DATAFLASH_MAGIC):
        other = " (it is a ULog: name it .ulg)" if head.startswith(ULOG_MAGIC) else ""
        raise ValueError(
            f"{os.fspath(path)!r} is not an ArduPilot DataFlash log: it does not start with "
            f"the bytes A3 95{other}."
        )
    if kind == "ulog" and not head.startswith(ULOG_MAGIC):
        other = " (it is a DataFlash log: name it .bin)" if head.startswith(DATAFLASH_MAGIC) else ""
        raise ValueError(
            f"{os.fspath(path)!r} is not a PX4 ULog file: it does not start with 'ULog'{other}."
        )


def _rate(times: NDArray[np.float64]) -> float | None:
    if times.size < 2:
        return None
    step = float(np.median(np.diff(times)))
    return None if step <= 0 else 1.0 / step


def _report(
    name: str, source: str, times: NDArray[np.float64], on_base: OnBase | None, bad: int = 0
) -> StreamReport:
    return StreamReport(
        name=name,
        source=source,
        samples=int(times.size),
        rate_hz=_rate(times),
        span_s=float(times[-1] - times[0]) if times.size else 0.0,
        rows_outside=0 if on_base is None else on_base.outside,
        rows_unhealthy=0 if on_base is None else on_base.unhealthy,
        samples_unhealthy=bad,
    )


def _build(content: LogContent, reading: LogReading) -> LogTable:
    import pyarrow as pa

    from magalign.io.logs.raw import raw_readings

    notes = list(content.notes)
    if reading.as_logged:
        values = [compass.values for compass in content.compasses]
        raw = content.sensor_raw
    else:
        values, correction_notes = raw_readings(content)
        notes += correction_notes
        raw = True
    base_compass = content.compasses[0]
    base = base_compass.times
    columns: dict[str, Any] = {"time": base}
    streams: dict[str, StreamReport] = {}
    for index, (compass, readings) in enumerate(zip(content.compasses, values, strict=True)):
        on_base = compass_onto(base, compass.times, readings, compass.healthy, is_base=index == 0)
        scaled = on_base.values * scale_between(compass.unit, reading.unit)
        for axis, component in zip("xyz", scaled.T, strict=True):
            columns[f"{compass.name}_{axis}"] = component
        streams[compass.name] = _report(
            compass.name,
            compass.source,
            compass.times,
            on_base,
            int(np.count_nonzero(~compass.healthy)),
        )
    if content.current is not None:
        on_base = linear_onto(base, content.current.times, content.current.values)
        columns["current"] = on_base.values
        streams["current"] = _report(
            "current", content.current.source, content.current.times, on_base
        )
    if content.throttle is not None:
        on_base = linear_onto(base, content.throttle.times, content.throttle.values)
        columns["throttle"] = on_base.values
        streams["throttle"] = _report(
            "throttle", content.throttle.source, content.throttle.times, on_base
        )
    if content.attitude is not None:
        on_base = slerp_onto(base, content.attitude.times, content.attitude.values)
        columns.update(_attitude_columns(on_base.values))
        streams["attitude"] = _report(
            "attitude", content.attitude.source, content.attitude.times, on_base
        )
    gps = content.gps
    if gps is not None:
        fixed = gps.fix_3d & np.isfinite(gps.latitude) & np.isfinite(gps.longitude)
        place = np.stack([gps.latitude, gps.longitude, gps.altitude], axis=1)[fixed]
        on_base = linear_onto(base, gps.times[fixed], place)
        for name, component in zip(
            ("latitude", "longitude", "altitude"), on_base.values.T, strict=True
        ):
            columns[name] = component
        streams["gps"] = _report("gps", gps.source, gps.times[fixed], on_base)
    for compass in content.compasses:
        if content.firmware == "ArduPilot":
            health = linear_onto(base, compass.times, compass.healthy.astype(np.float64))
            # Healthy only where both samples around the instant are (1.0 after the line).
            columns[f"{compass.name}_health"] = np.where(
                np.isnan(health.values), np.nan, np.floor(health.values)
            )
        if compass.temperature is not None and np.isfinite(compass.temperature).any():
            temperature = linear_onto(base, compass.times, compass.temperature)
            columns[f"{compass.name}_temperature"] = temperature.values
    table = pa.table(
        {name: pa.array(np.asarray(v, dtype=np.float64)) for name, v in columns.items()}
    )
    return LogTable(table, content, reading, raw, streams, notes)


def _attitude_columns(quaternions: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """``roll, pitch, yaw`` (degrees, the ZYX angles of the turn) and ``q0..q3``."""
    from scipy.spatial.transform import Rotation

    angles = np.full((quaternions.shape[0], 3), np.nan)
    finite = np.isfinite(quaternions).all(axis=1)
    if finite.any():
        turn = Rotation.from_quat(np.roll(quaternions[finite], -1, axis=1))
        angles[finite] = turn.as_euler("ZYX", degrees=True)[:, ::-1]
    columns = {"roll": angles[:, 0], "pitch": angles[:, 1], "yaw": angles[:, 2]}
    columns.update({f"q{index}": quaternions[:, index] for index in range(4)})
    return columns


def _read_content(file_path: Path) -> LogContent:
    kind = log_kind(file_path)
    if kind is None:
        raise ValueError(
            f"{os.fspath(file_path)!r} is not named as a drone log; magalign reads ArduPilot "
            "DataFlash logs named .bin and PX4 ULog files named .ulg."
        )
    if not file_path.exists():
        raise ValueError(f"{os.fspath(file_path)!r} does not exist.")
    if file_path.is_dir():
        raise ValueError(f"{os.fspath(file_path)!r} is a folder, not a log.")
    _check_head(file_path, kind)
    if kind == "dataflash":
        from magalign.io.logs.dataflash import read_dataflash

        return read_dataflash(file_path)
    from magalign.io.logs.ulog import read_ulog

    return read_ulog(file_path)


def _file_key(file_path: Path) -> tuple[Any, ...]:
    """What identifies a file's contents here: its real path, size and modification time."""
    try:
        status = file_path.stat()
    except OSError:
        return ()
    return (os.path.realpath(file_path), status.st_size, status.st_mtime_ns)


def _cached(key: tuple[Any, ...], make: Any) -> Any:
    if key and key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    value = make()
    if key:
        _CACHE[key] = value
        while len(_CACHE) > _CACHE_ENTRIES:
            _CACHE.popitem(last=False)
    return value


def read_content(path: str | os.PathLike[str]) -> LogContent:
    """A log's streams as logged (:mod:`.dataflash` or :mod:`.ulog`, by extension and content).

    Kept in memory for the file (path, size and modification time checked).

    Raises
    ------
    ValueError
        For a file not named ``.bin`` or ``.ulg``, missing, empty, not of its kind, damaged
        beyond reading, or without a compass; without the reader's package.
    """
    file_path = Path(path)
    key = _file_key(file_path)
    content: LogContent = _cached(
        (*key, "content") if key else (), lambda: _read_content(file_path)
    )
    return content


def read_log(path: str | os.PathLike[str], log: LogReading | None = None) -> LogTable:
    """Read a drone log into one table (module notes), or take it from memory.

    Parameters
    ----------
    path : str or os.PathLike
        An ArduPilot DataFlash log (``.bin``) or a PX4 ULog (``.ulg``).
    log : LogReading, optional
        How: raw or as logged, and the unit (default: raw, nT).

    Returns
    -------
    LogTable

    Raises
    ------
    ValueError
        For a file that is not a readable log of its kind, or holds no compass.
    """
    reading = LogReading() if log is None else log
    if reading.unit == "counts":
        raise ValueError(
            f"A drone log's compasses are in a physical unit (mGauss, Gauss): give "
            f"{option('unit')} as nT, uT, mG, G or T, not counts."
        )
    file_path = Path(path)
    key = _file_key(file_path)
    table: LogTable = _cached(
        (*key, reading) if key else (), lambda: _build(read_content(file_path), reading)
    )
    return table


def reading_for(
    path: str | os.PathLike[str], log: LogReading | None, unit: str | None = None
) -> LogReading | None:
    """How to read ``path``: ``log`` in ``unit`` for a drone log; ``log`` as given otherwise.

    A function that fits or summarises in a unit asks for the log's table in that unit.
    """
    if log_kind(path) is None:
        return log
    reading = LogReading() if log is None else log
    return reading if unit is None else replace(reading, unit=unit)


def clear_cache() -> None:
    """Forget the tables kept in memory."""
    _CACHE.clear()


def compass_of(content: LogContent, name: str) -> Compass | None:
    """The compass named ``name``, or None."""
    return next((compass for compass in content.compasses if compass.name == name), None)
