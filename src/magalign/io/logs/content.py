"""What a drone log holds for calibration, as logged: each stream on its own clock.

The readers (:mod:`~magalign.io.logs.dataflash`, :mod:`~magalign.io.logs.ulog`) fill a
:class:`LogContent`: every magnetometer as a :class:`Compass` (its own timestamps, its values in
the firmware's unit, its health and device id), the scalar streams as :class:`Series`, the GPS
fixes as :class:`GpsFixes` and the parameters with their changes as :class:`ParameterLog`.
Nothing here is resampled or corrected: :mod:`~magalign.io.logs.table` does both.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["Compass", "GpsFixes", "LogContent", "ParameterLog", "Series"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Compass:
    """One magnetometer's samples, as logged.

    Attributes
    ----------
    name : str
        ``compass1``... (ArduPilot's parameter numbering) or ``mag0``... (PX4's ``CAL_MAGn``).
    instance : int
        The firmware's instance: ArduPilot's ``MAG.I`` (0 for ``compass1``), PX4's
        ``sensor_mag`` multi-instance number.
    times : numpy.ndarray
        Shape ``(N,)``, seconds on the log's clock, increasing.
    values : numpy.ndarray
        Shape ``(N, 3)``, the logged field in :attr:`unit` (body axes as logged).
    unit : str
        ``"mG"`` (ArduPilot) or ``"G"`` (PX4).
    healthy : numpy.ndarray
        Shape ``(N,)``, bool: ArduPilot's ``Health`` (all True where not logged).
    device_id : int or None
        The firmware's device id (ArduPilot ``COMPASS_DEV_IDn``, PX4 ``sensor_mag.device_id``).
    temperature : numpy.ndarray or None
        Shape ``(N,)``, degrees Celsius, where logged (PX4).
    logged : mapping of str to numpy.ndarray
        Other per-sample fields the correction needs: ArduPilot's logged offsets
        ``ofs`` and motor offsets ``motor`` (each ``(N, 3)``, mGauss).
    source : str
        The log message it came from (``"MAG I=0"``, ``"MAG2"``, ``"sensor_mag 1"``).
    duplicates : int
        Samples dropped because their timestamp repeated the one before.
    """

    name: str
    instance: int
    times: FloatArray
    values: FloatArray
    unit: str
    healthy: NDArray[np.bool_]
    device_id: int | None = None
    temperature: FloatArray | None = None
    logged: Mapping[str, FloatArray] = field(default_factory=dict)
    source: str = ""
    duplicates: int = 0


@dataclass(frozen=True)
class Series:
    """A stream other than a compass, on its own clock.

    Attributes
    ----------
    times : numpy.ndarray
        Shape ``(N,)``, seconds, increasing.
    values : numpy.ndarray
        Shape ``(N,)`` or ``(N, k)``.
    source : str
        Where it came from, in words (``"BAT.Curr"``, ``"RCOU C1-C4"``...).
    """

    times: FloatArray
    values: FloatArray
    source: str


@dataclass(frozen=True)
class GpsFixes:
    """GPS samples: place, fix and UTC time.

    Attributes
    ----------
    times : numpy.ndarray
        Shape ``(N,)``, seconds on the log's clock.
    latitude, longitude : numpy.ndarray
        Shape ``(N,)``, degrees.
    altitude : numpy.ndarray
        Shape ``(N,)``, metres above mean sea level (as the receiver reports it).
    fix_3d : numpy.ndarray
        Shape ``(N,)``, bool: a 3D fix (ArduPilot ``Status >= 3``, PX4 ``fix_type >= 3``).
    utc_seconds : numpy.ndarray
        Shape ``(N,)``, seconds since 1970-01-01 UTC; NaN where the receiver gave no time.
    source : str
        The log message.
    """

    times: FloatArray
    latitude: FloatArray
    longitude: FloatArray
    altitude: FloatArray
    fix_3d: NDArray[np.bool_]
    utc_seconds: FloatArray
    source: str


class ParameterLog:
    """Parameters and their changes during a log.

    Each name holds its values in log order with the times they were logged; the value in force
    at a time is the last one logged at or before it, and before the first one logged, that
    first value (the firmware logs its parameters as the log starts, before any sample).
    """

    def __init__(self, changes: Iterable[tuple[float, str, float]] = ()) -> None:
        times: dict[str, list[float]] = {}
        values: dict[str, list[float]] = {}
        for time, name, value in changes:
            times.setdefault(name, []).append(float(time))
            values.setdefault(name, []).append(float(value))
        self._times = {name: np.asarray(t, dtype=np.float64) for name, t in times.items()}
        self._values = {name: np.asarray(v, dtype=np.float64) for name, v in values.items()}

    def __contains__(self, name: object) -> bool:
        return name in self._values

    def __len__(self) -> int:
        return len(self._values)

    @property
    def names(self) -> list[str]:
        """Every name logged, in the order first logged."""
        return list(self._values)

    def initial(self, name: str, default: float | None = None) -> float | None:
        """The first value logged of ``name``, or ``default``."""
        values = self._values.get(name)
        return default if values is None else float(values[0])

    def final(self, name: str, default: float | None = None) -> float | None:
        """The last value logged of ``name``, or ``default``."""
        values = self._values.get(name)
        return default if values is None else float(values[-1])

    def changed(self, name: str) -> bool:
        """Whether ``name`` took more than one value during the log."""
        values = self._values.get(name)
        return values is not None and bool(np.any(values != values[0]))

    def change_times(self, names: Iterable[str]) -> FloatArray:
        """Sorted times at which any of ``names`` took a new value (not their first logging)."""
        found: list[FloatArray] = []
        for name in names:
            values = self._values.get(name)
            if values is None or len(values) < 2:
                continue
            differs = np.concatenate([[False], values[1:] != values[:-1]])
            found.append(self._times[name][differs])
        if not found:
            return np.empty(0)
        return np.unique(np.concatenate(found))

    def at(self, name: str, time: float, default: float | None = None) -> float | None:
        """The value of ``name`` in force at ``time`` (seconds), or ``default``."""
        values = self._values.get(name)
        if values is None:
            return default
        index = int(np.searchsorted(self._times[name], time, side="right")) - 1
        return float(values[max(index, 0)])

    def in_force(self, prefixes: Iterable[str], time: float) -> dict[str, float]:
        """Every parameter whose name starts with one of ``prefixes``, as in force at ``time``."""
        starts = tuple(prefixes)
        result: dict[str, float] = {}
        for name in self._values:
            if name.startswith(starts):
                value = self.at(name, time)
                if value is not None:
                    result[name] = value
        return result


@dataclass(frozen=True)
class LogContent:
    """A log's streams as logged, each on its own clock (seconds).

    Attributes
    ----------
    path : str
        The file.
    firmware : str
        ``"ArduPilot"`` or ``"PX4"``.
    version : str
        The firmware's version in words (``"ArduCopter V4.6.2 (1ebd4d99)"``, ``"PX4 v1.11.2"``).
    board : str
        The board, where the log names it.
    compasses : list of Compass
        In the firmware's numbering.
    attitude : Series or None
        Quaternion ``(N, 4)``, body to earth (NED), Hamilton, scalar first.
    current : Series or None
        Battery current, A.
    throttle : Series or None
        Throttle, 0 to 1.
    gps : GpsFixes or None
    parameters : ParameterLog
    sensor_raw : bool
        Whether the compasses were logged before the onboard correction (PX4 from v1.11).
    version_number : tuple of int or None
        ``(major, minor, patch)`` where known.
    notes : list of str
        What the reader met and said nothing about elsewhere (no match for a device id...).
    """

    path: str
    firmware: str
    version: str
    board: str
    compasses: list[Compass]
    attitude: Series | None
    current: Series | None
    throttle: Series | None
    gps: GpsFixes | None
    parameters: ParameterLog
    sensor_raw: bool = False
    version_number: tuple[int, int, int] | None = None
    notes: list[str] = field(default_factory=list)


def dedupe_times(times: FloatArray) -> NDArray[np.bool_]:
    """Which samples to keep: each whose time is above every one before (drops repeats).

    A log's timestamps can repeat (two messages in one scheduler tick) or, rarely, step back
    (a clock reset); a spline needs strictly increasing times.
    """
    if times.size == 0:
        return np.ones(0, dtype=bool)
    running = np.maximum.accumulate(times)
    keep = np.ones(times.size, dtype=bool)
    keep[1:] = times[1:] > running[:-1]
    return keep
