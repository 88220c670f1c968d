"""Simulated drone logs written from arrays: ArduPilot DataFlash and PX4 ULog.

For examples and tests only (``magalign example`` writes one of each): the command line never
writes a log as a result, since a log is the autopilot's record, not a calibration's output.

DataFlash: ``FMT`` messages describe each type (ArduPilot's
``libraries/AP_Logger/LogStructure.h``: type, length, 4-character name, format string, column
names), then the messages, each ``0xA3 0x95 type`` and the packed fields; the formats below are
ArduPilot 4's (``MAG`` with its instance ``I``, ``libraries/AP_Compass/LogStructure.h``) and,
for ``layout="old"``, ArduPilot 3's ``MAG``/``MAG2``/``MAG3`` without it. Integer fields with a
multiplier (``c``: 0.01, ``L``: 1e-7, ``e``: 0.01) are stored rounded, as the firmware stores
them (https://ardupilot.org/dev/docs/code-overview-adding-a-new-log-message.html). ``MAG``
holds the field as ``Compass::Write_Compass_instance``
(``libraries/AP_Compass/AP_Compass_Logging.cpp``) logs it: corrected onboard and cast to int16,
toward zero.

ULog: the file format of https://docs.px4.io/main/en/dev_log/ulog_file_format.html (header,
``F`` formats, ``I`` information, ``P`` parameters, ``A`` subscriptions, ``D`` data, ``P``
again for a change during the log), written here directly (pyulog 1.3's ``ULog.write_ulog``
writes a ULog that was read, not one made from arrays). ``sensor_mag`` is raw, in Gauss, in
the sensor's frame (PX4's ``msg/SensorMag.msg``), as PX4 publishes it before ``CAL_MAGn_*``
apply (``calibration::Magnetometer::Correct``, ``src/lib/sensor_calibration/Magnetometer.hpp``).

Both writers build the whole file with numpy, message type by message type, so that a log of a
few hundred megabytes takes seconds. :func:`write_flight_dataflash` and
:func:`write_flight_ulog` write a :class:`magalign.simulation.Flight` as each firmware logs it.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign.autopilots.ardupilot import ArduPilotCompass
from magalign.simulation import Flight

__all__ = [
    "FORMATS",
    "NT_PER_GAUSS",
    "NT_PER_MGAUSS",
    "OLD_MAG",
    "TOPICS",
    "DataFlashLog",
    "ULogFile",
    "attitude_messages",
    "compass_messages",
    "current_messages",
    "gps_messages",
    "parameters_messages",
    "rcou_messages",
    "text_messages",
    "throttle_messages",
    "write_flight_dataflash",
    "write_flight_ulog",
]

NT_PER_MGAUSS = 100.0
"""nT in a milligauss: ArduPilot's compass unit."""

NT_PER_GAUSS = 1e5
"""nT in a gauss: PX4's ``sensor_mag`` unit."""

# DataFlash format characters: numpy type and multiplier (pymavlink DFReader.FORMAT_TO_STRUCT).
_DF_TYPES: dict[str, tuple[str, float | None]] = {
    "b": ("i1", None),
    "B": ("u1", None),
    "h": ("<i2", None),
    "H": ("<u2", None),
    "i": ("<i4", None),
    "I": ("<u4", None),
    "f": ("<f4", None),
    "d": ("<f8", None),
    "q": ("<i8", None),
    "Q": ("<u8", None),
    "n": ("S4", None),
    "N": ("S16", None),
    "Z": ("S64", None),
    "c": ("<i2", 0.01),
    "C": ("<u2", 0.01),
    "e": ("<i4", 0.01),
    "E": ("<u4", 0.01),
    "L": ("<i4", 1e-7),
    "M": ("u1", None),
}

# ArduPilot 4 formats (LogStructure.h), and ArduPilot 3's compass layout.
FORMATS: dict[str, tuple[str, str]] = {
    "MAG": ("QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
    "PARM": ("QNff", "TimeUS,Name,Value,Default"),
    "ATT": ("QffffffB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF"),
    "BAT": ("QBfffffcfBBB", "TimeUS,Inst,Volt,VoltR,Curr,CurrTot,EnrgTot,Temp,Res,RemPct,H,SH"),
    "CTUN": (
        "Qffffffefffhh",
        "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt",
    ),
    "RCOU": ("QHHHHHHHHHHHHHH", "TimeUS," + ",".join(f"C{n}" for n in range(1, 15))),
    "GPS": ("QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U"),
    "MSG": ("QZ", "TimeUS,Message"),
}
OLD_MAG = ("QhhhhhhhhhBI", "TimeUS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOfsX,MOfsY,MOfsZ,Health,S")


def _df_dtype(format_: str, columns: str) -> tuple[np.dtype[Any], dict[str, float]]:
    names = columns.split(",")
    fields = [(name, _DF_TYPES[code][0]) for name, code in zip(names, format_, strict=True)]
    multipliers: dict[str, float] = {}
    for name, code in zip(names, format_, strict=True):
        multiplier = _DF_TYPES[code][1]
        if multiplier is not None:
            multipliers[name] = multiplier
    return np.dtype([("head", "u1", (3,)), *fields]), multipliers


def _interleave(blocks: list[NDArray[np.uint8]], times: list[NDArray[np.int64]]) -> bytes:
    """Rows of byte blocks ``(rows, size)`` merged in the order of their times (stable)."""
    if not blocks:
        return b""
    every = np.concatenate(times)
    which = np.concatenate([np.full(len(t), i) for i, t in enumerate(times)])
    row = np.concatenate([np.arange(len(t)) for t in times])
    lengths = np.concatenate(
        [np.full(len(t), b.shape[1]) for t, b in zip(times, blocks, strict=True)]
    )
    order = np.lexsort((row, which, every))
    starts = np.zeros(order.size, dtype=np.int64)
    starts[1:] = np.cumsum(lengths[order])[:-1]
    position = np.empty(order.size, dtype=np.int64)
    position[order] = starts
    body = np.zeros(int(lengths.sum()), dtype=np.uint8)
    for index, block in enumerate(blocks):
        mine = np.flatnonzero(which == index)
        at = position[mine]
        body[at[:, None] + np.arange(block.shape[1])] = block[row[mine]]
    return body.tobytes()


@dataclass
class DataFlashLog:
    """A DataFlash log being assembled: :meth:`add` a message type's columns, then :meth:`write`.

    Attributes
    ----------
    layout : str
        ``"instance"`` (ArduPilot 4: one ``MAG`` with an instance field) or ``"old"``
        (ArduPilot 3: ``MAG``, ``MAG2``, ``MAG3``).
    """

    layout: str = "instance"
    _formats: dict[str, tuple[str, str]] = field(default_factory=dict)
    _messages: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    def add(self, name: str, columns: Mapping[str, Any]) -> None:
        """Messages of type ``name``, one per row of the columns (``TimeUS`` in microseconds).

        Columns not given are zeros; a scalar is repeated on every row.
        """
        if name not in self._formats:
            if name in ("MAG", "MAG2", "MAG3") and self.layout == "old":
                self._formats[name] = OLD_MAG
            else:
                self._formats[name] = FORMATS[name]
        self._messages.append((name, dict(columns)))

    def write(self, path: str | os.PathLike[str]) -> None:
        """Write the log: every FMT, then the messages in the order of their ``TimeUS``."""
        types = {name: 0x81 + index for index, name in enumerate(self._formats)}
        header_parts = [_fmt_message(0x80, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")]
        dtypes: dict[str, tuple[np.dtype[Any], dict[str, float]]] = {}
        for name, (format_, names) in self._formats.items():
            dtype, multipliers = _df_dtype(format_, names)
            dtypes[name] = (dtype, multipliers)
            # A message's length counts its three header bytes, as the dtype here does.
            header_parts.append(_fmt_message(types[name], dtype.itemsize, name, format_, names))
        blocks: list[NDArray[np.uint8]] = []
        times: list[NDArray[np.int64]] = []
        for name, columns in self._messages:
            dtype, multipliers = dtypes[name]
            rows = len(np.atleast_1d(columns["TimeUS"]))
            records = np.zeros(rows, dtype=dtype)
            records["head"] = (0xA3, 0x95, types[name])
            for column, values in columns.items():
                if column in multipliers:
                    values = np.round(np.asarray(values, dtype=np.float64) / multipliers[column])
                elif np.issubdtype(dtype[column], np.integer):
                    values = np.round(np.asarray(values, dtype=np.float64))
                records[column] = values
            blocks.append(records.view(np.uint8).reshape(rows, dtype.itemsize))
            times.append(np.asarray(columns["TimeUS"], dtype=np.int64))
        with open(path, "wb") as handle:
            handle.write(b"".join(header_parts))
            handle.write(_interleave(blocks, times))


def _fmt_message(type_id: int, length: int, name: str, format_: str, columns: str) -> bytes:
    return struct.pack(
        "<BBBBB4s16s64s",
        0xA3,
        0x95,
        0x80,
        type_id,
        length,
        name.encode(),
        format_.encode(),
        columns.encode(),
    )


def parameters_messages(log: DataFlashLog, changes: Sequence[tuple[float, str, float]]) -> None:
    """``PARM`` messages: one per ``(time_s, name, value)``, its default the same value.

    Parameters
    ----------
    log : DataFlashLog
        The log being assembled.
    changes : sequence of (float, str, float)
        When (s), which parameter (up to 16 characters), its value (stored as float32).
    """
    if not changes:
        return
    log.add(
        "PARM",
        {
            "TimeUS": np.array([round(t * 1e6) for t, _, _ in changes], dtype=np.int64),
            "Name": np.array([n.encode() for _, n, _ in changes], dtype="S16"),
            "Value": np.array([v for _, _, v in changes], dtype=np.float32),
            "Default": np.array([v for _, _, v in changes], dtype=np.float32),
        },
    )


def compass_messages(
    log: DataFlashLog,
    instance: int,
    times_s: np.ndarray[Any, Any],
    field_mg: np.ndarray[Any, Any],
    *,
    offsets: Any = (0.0, 0.0, 0.0),
    motor: Any = None,
    health: Any = None,
) -> None:
    """``MAG`` messages (or ``MAG``/``MAG2``/``MAG3`` in the old layout) for one compass.

    The field, offsets and motor offsets (mGauss) are cut toward zero to whole numbers, as
    ArduPilot's ``Compass::Write_Compass_instance`` casts them to int16; ``S`` (the sample's
    time, ms) is the message's time.

    Parameters
    ----------
    log : DataFlashLog
        The log being assembled.
    instance : int
        ArduPilot's instance, from 0 (``compass1`` in its parameters).
    times_s : numpy.ndarray
        Shape ``(N,)``, s.
    field_mg : numpy.ndarray
        The field as logged (corrected onboard), shape ``(N, 3)``, mGauss.
    offsets : array_like, optional
        ``COMPASS_OFSn`` in force, shape ``(3,)`` or ``(N, 3)``, mGauss.
    motor : array_like, optional
        The motor compensation applied, shape ``(3,)`` or ``(N, 3)``, mGauss; zeros if None.
    health : array_like, optional
        Shape ``(N,)``, 1 healthy (the default) or 0.
    """
    rows = len(times_s)
    field_mg = np.trunc(np.asarray(field_mg, dtype=np.float64))
    motor = np.zeros((rows, 3)) if motor is None else np.trunc(np.broadcast_to(motor, (rows, 3)))
    offsets = np.broadcast_to(np.asarray(offsets, dtype=np.float64), (rows, 3))
    health = np.ones(rows) if health is None else np.asarray(health)
    time_us = np.round(np.asarray(times_s) * 1e6).astype(np.int64)
    columns: dict[str, Any] = {
        "TimeUS": time_us,
        "MagX": field_mg[:, 0],
        "MagY": field_mg[:, 1],
        "MagZ": field_mg[:, 2],
        "OfsX": np.trunc(offsets[:, 0]),
        "OfsY": np.trunc(offsets[:, 1]),
        "OfsZ": np.trunc(offsets[:, 2]),
        "Health": health,
        "S": (time_us // 1000) & 0xFFFFFFFF,
    }
    if log.layout == "old":
        columns.update({"MOfsX": motor[:, 0], "MOfsY": motor[:, 1], "MOfsZ": motor[:, 2]})
        log.add("MAG" if instance == 0 else f"MAG{instance + 1}", columns)
    else:
        columns.update({"I": np.full(rows, instance), "MOX": motor[:, 0]})
        columns.update({"MOY": motor[:, 1], "MOZ": motor[:, 2]})
        log.add("MAG", columns)


def attitude_messages(log: DataFlashLog, times_s: Any, roll: Any, pitch: Any, yaw: Any) -> None:
    """``ATT`` messages: times ``(N,)`` s; roll, pitch, yaw ``(N,)`` degrees (yaw 0..360)."""
    log.add(
        "ATT",
        {"TimeUS": np.round(np.asarray(times_s) * 1e6), "Roll": roll, "Pitch": pitch, "Yaw": yaw},
    )


def current_messages(log: DataFlashLog, times_s: Any, current: Any) -> None:
    """``BAT`` messages of instance 0: times ``(N,)`` s, the current ``(N,)`` A."""
    log.add("BAT", {"TimeUS": np.round(np.asarray(times_s) * 1e6), "Curr": current, "Inst": 0})


def throttle_messages(log: DataFlashLog, times_s: Any, throttle: Any) -> None:
    """``CTUN`` messages: times ``(N,)`` s, the throttle out ``ThO`` ``(N,)``, 0..1."""
    log.add("CTUN", {"TimeUS": np.round(np.asarray(times_s) * 1e6), "ThO": throttle})


def rcou_messages(log: DataFlashLog, times_s: Any, pwm: Any) -> None:
    """``RCOU`` messages: times ``(N,)`` s, outputs C1..C4 all ``pwm`` (µs, scalar or ``(N,)``)."""
    columns = {"TimeUS": np.round(np.asarray(times_s) * 1e6)}
    columns.update({f"C{n}": pwm for n in range(1, 5)})
    log.add("RCOU", columns)


def gps_messages(
    log: DataFlashLog,
    times_s: Any,
    latitude: Any,
    longitude: Any,
    altitude: Any,
    *,
    status: Any = 3,
    week: Any = 2380,
    milliseconds: Any = 0,
) -> None:
    """``GPS`` messages of instance 0, 12 satellites.

    Parameters
    ----------
    log : DataFlashLog
        The log being assembled.
    times_s : array_like
        Shape ``(N,)``, s.
    latitude, longitude : array_like
        Shape ``(N,)``, degrees (stored in 1e-7 degrees).
    altitude : array_like
        Shape ``(N,)``, m above mean sea level (stored in cm).
    status : int or array_like, optional
        Fix status: 3 a 3D fix.
    week, milliseconds : int or array_like, optional
        GPS time: week since 1980-01-06 and milliseconds of the week.
    """
    rows = len(np.atleast_1d(times_s))
    log.add(
        "GPS",
        {
            "TimeUS": np.round(np.asarray(times_s) * 1e6),
            "I": np.zeros(rows),
            "Status": np.broadcast_to(status, rows),
            "GWk": np.broadcast_to(week, rows),
            "GMS": np.broadcast_to(milliseconds, rows),
            "Lat": latitude,
            "Lng": longitude,
            "Alt": altitude,
            "NSats": np.full(rows, 12),
        },
    )


def text_messages(log: DataFlashLog, entries: Sequence[tuple[float, str]]) -> None:
    """``MSG`` messages: ``(time_s, text)``, text up to 64 characters (the version, the board)."""
    log.add(
        "MSG",
        {
            "TimeUS": np.array([round(t * 1e6) for t, _ in entries]),
            "Message": np.array([text.encode() for _, text in entries], dtype="S64"),
        },
    )


# ---------------------------------------------------------------------------------------------
# ULog

_ULOG_TYPES = {
    "uint8_t": "u1",
    "int8_t": "i1",
    "bool": "u1",
    "uint16_t": "<u2",
    "int16_t": "<i2",
    "uint32_t": "<u4",
    "int32_t": "<i4",
    "uint64_t": "<u8",
    "int64_t": "<i8",
    "float": "<f4",
    "double": "<f8",
}

TOPICS: dict[str, list[tuple[str, str]]] = {
    "sensor_mag": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("uint32_t", "device_id"),
        ("float", "x"),
        ("float", "y"),
        ("float", "z"),
        ("float", "temperature"),
        ("uint32_t", "error_count"),
        ("bool", "is_external"),
    ],
    "vehicle_attitude": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("float", "q[0]"),
        ("float", "q[1]"),
        ("float", "q[2]"),
        ("float", "q[3]"),
    ],
    "battery_status": [("uint64_t", "timestamp"), ("float", "voltage_v"), ("float", "current_a")],
    "vehicle_gps_position": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "time_utc_usec"),
        ("int32_t", "lat"),
        ("int32_t", "lon"),
        ("int32_t", "alt"),
        ("uint8_t", "fix_type"),
    ],
    "sensor_gps": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "time_utc_usec"),
        ("double", "latitude_deg"),
        ("double", "longitude_deg"),
        ("double", "altitude_msl_m"),
        ("uint8_t", "fix_type"),
    ],
}


def _ulog_format_text(name: str, fields: list[tuple[str, str]]) -> str:
    parts: list[str] = []
    for kind, column in fields:
        if column.endswith("]"):  # q[0]..q[3] are one array field
            base = column.split("[")[0]
            if column.endswith("[0]"):
                count = sum(1 for _, c in fields if c.startswith(base + "["))
                parts.append(f"{kind}[{count}] {base}")
            continue
        parts.append(f"{kind} {column}")
    return f"{name}:" + "".join(part + ";" for part in parts)


def _ulog_message(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def _ulog_key_value(kind: str, key: str, value: Any) -> bytes:
    if kind.startswith("char"):
        data = str(value).encode()
        kind = f"char[{len(data)}]"
    elif kind == "int32_t":
        data = struct.pack("<i", int(value))
    elif kind == "uint32_t":
        data = struct.pack("<I", int(value))
    else:
        data = struct.pack("<f", float(value))
    text = f"{kind} {key}".encode()
    return struct.pack("<B", len(text)) + text + data


@dataclass
class ULogFile:
    """A ULog being assembled: :meth:`add` rows of a topic instance, then :meth:`write`.

    Attributes
    ----------
    info : dict of str to (str, value)
        ``I`` messages: key, its type (``"uint32_t"``, ``"char[N]"``...) and value.
    parameters : dict of str to float or int
        ``P`` messages before the data: ints as ``int32_t``, floats as ``float``.
    changes : list of (float, str, float or int)
        ``P`` messages among the data: when (s of the log's clock), which, the new value.
    """

    info: dict[str, tuple[str, Any]] = field(default_factory=dict)
    parameters: dict[str, float | int] = field(default_factory=dict)
    changes: list[tuple[float, str, float | int]] = field(default_factory=list)
    _data: list[tuple[str, int, dict[str, Any]]] = field(default_factory=list)

    def add(self, topic: str, instance: int, columns: Mapping[str, Any]) -> None:
        """Rows of ``topic`` instance ``instance`` (``timestamp`` in microseconds)."""
        self._data.append((topic, instance, dict(columns)))

    def write(self, path: str | os.PathLike[str], *, start_us: int = 1_000_000) -> int:
        """Write the file: header, definitions, then the data in the order of their timestamps.

        Returns the bytes before the data (what a longer synthetic file repeats only once).
        """
        head = b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", start_us)
        parts = [head, _ulog_message(b"B", bytes(8 * 5))]  # flag bits: none set
        topics = sorted({topic for topic, _, _ in self._data})
        for topic in topics:
            parts.append(_ulog_message(b"F", _ulog_format_text(topic, TOPICS[topic]).encode()))
        for key, (kind, value) in self.info.items():
            parts.append(_ulog_message(b"I", _ulog_key_value(kind, key, value)))
        for key, value in self.parameters.items():
            kind = "int32_t" if isinstance(value, int) else "float"
            parts.append(_ulog_message(b"P", _ulog_key_value(kind, key, value)))
        blocks, times = [], []
        for msg_id, (topic, instance, columns) in enumerate(self._data):
            name = topic.encode()
            parts.append(_ulog_message(b"A", struct.pack("<BH", instance, msg_id) + name))
            fields = TOPICS[topic]
            dtype = np.dtype(
                [("size", "<u2"), ("kind", "u1"), ("id", "<u2")]
                + [(column, _ULOG_TYPES[kind]) for kind, column in fields]
            )
            rows = len(columns["timestamp"])
            records = np.zeros(rows, dtype=dtype)
            records["size"] = dtype.itemsize - 3
            records["kind"] = ord("D")
            records["id"] = msg_id
            for column, values in columns.items():
                records[column] = values
            blocks.append(records.view(np.uint8).reshape(rows, dtype.itemsize))
            times.append(np.asarray(columns["timestamp"], dtype=np.int64))
        for time, key, value in self.changes:
            kind = "int32_t" if isinstance(value, int) else "float"
            message = np.frombuffer(
                _ulog_message(b"P", _ulog_key_value(kind, key, value)), dtype=np.uint8
            )
            blocks.append(message.reshape(1, -1))
            times.append(np.array([round(time * 1e6)], dtype=np.int64))
        head_bytes = b"".join(parts)
        with open(path, "wb") as handle:
            handle.write(head_bytes)
            handle.write(_interleave(blocks, times))
        return len(head_bytes)


# ---------------------------------------------------------------------------------------------
# A simulated flight as each firmware logs it

_GPS_EPOCH = np.datetime64("1980-01-06T00:00:00", "s")
# GPS time runs ahead of UTC by the leap seconds since 1980: 18 since 2017-01-01.
_GPS_LEAP_SECONDS = 18


def _gps_week_and_ms(utc: np.datetime64) -> tuple[int, int]:
    """GPS week and milliseconds of the week of a UTC instant (after 2017, 18 leap seconds)."""
    seconds = int((utc - _GPS_EPOCH) / np.timedelta64(1, "s")) + _GPS_LEAP_SECONDS
    week, rest = divmod(seconds, 7 * 86_400)
    return week, rest * 1000


def write_flight_dataflash(
    path: str | os.PathLike[str],
    flight: Flight,
    parameters: Mapping[str, float],
    *,
    place: tuple[float, float, float],
    utc: str,
    gps_every: int = 25,
    slow_every: int = 2,
    texts: Sequence[str] = (),
    layout: str = "instance",
) -> None:
    """Write a flight as ArduPilot 4 logs it: ``MAG`` holds the field corrected onboard.

    Compass ``i`` of ``flight.raw`` (in order) is ArduPilot's instance ``i`` (``compass{i+1}``
    in its parameters): ``MAG`` logs ``Compass::Write_Compass_instance``'s values, the raw
    reading corrected by the parameters in force (:meth:`ArduPilotCompass.correct`, the
    current and throttle given) and cut toward zero to int16 mGauss, with the offsets in force.
    ``PARM`` logs every parameter at the start, ``ATT`` the attitude at every reading, ``BAT``
    the current and ``CTUN`` the throttle at every ``slow_every``-th, ``GPS`` a 3D fix at
    ``place`` at every ``gps_every``-th.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.bin`` file to write (replaced if it exists).
    flight : magalign.simulation.Flight
        The flight; its raw readings in nT.
    parameters : mapping of str to float
        The ``COMPASS_*`` parameters in force while logging (mGauss), written as ``PARM``.
    place : tuple of float
        Latitude and longitude (degrees), altitude (m) of every GPS fix.
    utc : str
        The UTC instant of the flight's start, ISO 8601 (``"2025-08-17T10:00:00"``), logged as
        GPS week and milliseconds of the week.
    gps_every, slow_every : int, optional
        Every how many readings a GPS fix, and a current and throttle, are logged.
    texts : sequence of str, optional
        ``MSG`` texts logged at the start, as the firmware's banner (its version, the board).
    layout : {"instance", "old"}, optional
        ArduPilot 4's one ``MAG`` with its instance ``I`` (default), or ArduPilot 3's ``MAG``,
        ``MAG2``, ``MAG3``, the layout that tools written for it still expect.
    """
    log = DataFlashLog(layout=layout)
    if texts:
        text_messages(log, [(0.0, text) for text in texts])
    parameters_messages(log, [(0.0, name, value) for name, value in parameters.items()])
    for instance, raw in enumerate(flight.raw.values()):
        onboard = ArduPilotCompass.from_parameters(parameters, instance + 1)
        corrected = onboard.correct(
            raw / NT_PER_MGAUSS, current=flight.current, throttle=flight.throttle
        )
        compass_messages(log, instance, flight.time, np.trunc(corrected), offsets=onboard.offsets)
    roll, pitch, yaw = flight.euler_degrees.T
    attitude_messages(log, flight.time, roll, pitch, yaw)
    slow = slice(None, None, slow_every)
    current_messages(log, flight.time[slow], flight.current[slow])
    throttle_messages(log, flight.time[slow], flight.throttle[slow])
    fixes = flight.time[::gps_every]
    week, start_ms = _gps_week_and_ms(np.datetime64(utc, "s"))
    ones = np.ones(fixes.size)
    latitude, longitude, altitude = place
    gps_messages(
        log, fixes, latitude * ones, longitude * ones, altitude * ones,
        week=week, milliseconds=start_ms + np.round(fixes * 1000.0),
    )  # fmt: skip
    log.write(path)


def write_flight_ulog(
    path: str | os.PathLike[str],
    flight: Flight,
    parameters: Mapping[str, float | int],
    *,
    place: tuple[float, float, float],
    utc: str,
    device_ids: Sequence[int],
    version: int = 0x010E00FF,
    gps_every: int = 25,
    slow_every: int = 2,
    stagger_us: int = 3_000,
) -> None:
    """Write a flight as PX4 logs it: ``sensor_mag`` raw, in Gauss, each at its own instants.

    Compass ``i`` of ``flight.raw`` (in order) is ``sensor_mag`` instance ``i`` with device id
    ``device_ids[i]``, sampled ``i * stagger_us`` after the flight's instants;
    ``vehicle_attitude`` logs the attitude at every reading, ``battery_status`` the current
    at every ``slow_every``-th, ``vehicle_gps_position`` a 3D fix at ``place`` at every
    ``gps_every``-th. The log's clock starts at 1 s.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.ulg`` file to write (replaced if it exists).
    flight : magalign.simulation.Flight
        The flight; its raw readings in nT.
    parameters : mapping of str to float or int
        The parameters in force (``CAL_MAGn_*``, ``SENS_BOARD_ROT``...); ints are written as
        ``int32`` and floats as ``float``, as PX4 declares them.
    place : tuple of float
        Latitude and longitude (degrees), altitude above mean sea level (m) of every fix.
    utc : str
        The UTC instant of the flight's start, ISO 8601, logged as ``time_utc_usec``.
    device_ids : sequence of int
        Each compass's device id, as ``sensor_mag.device_id`` and its ``CAL_MAGn_ID``.
    version : int, optional
        ``ver_sw_release``: ``0xAABBCCTT`` for vA.B.C (``TT`` 0xFF a release); v1.14.0.
    gps_every, slow_every, stagger_us : int, optional
        Every how many readings a GPS fix and a current are logged; how much later each
        compass is sampled than the one before it, µs.
    """
    start_us = 1_000_000
    ulog = ULogFile()
    ulog.info["ver_sw_release"] = ("uint32_t", version)
    ulog.info["sys_name"] = ("char[3]", "PX4")
    ulog.parameters.update(parameters)
    stamps = np.round(flight.time * 1e6).astype(np.int64) + start_us
    for index, raw in enumerate(flight.raw.values()):
        own = stamps + stagger_us * index
        gauss = raw / NT_PER_GAUSS
        ulog.add(
            "sensor_mag",
            index,
            {
                "timestamp": own,
                "timestamp_sample": own,
                "device_id": np.full(own.size, device_ids[index]),
                "x": gauss[:, 0],
                "y": gauss[:, 1],
                "z": gauss[:, 2],
                "temperature": np.full(own.size, 25.0),
            },
        )
    quaternion = flight.attitude.as_quat(scalar_first=True)
    attitude = {f"q[{axis}]": quaternion[:, axis] for axis in range(4)}
    ulog.add("vehicle_attitude", 0, {"timestamp": stamps, "timestamp_sample": stamps, **attitude})
    slow = stamps[::slow_every]
    ulog.add(
        "battery_status",
        0,
        {
            "timestamp": slow,
            "voltage_v": np.full(slow.size, 15.8),
            "current_a": flight.current[::slow_every],
        },
    )
    fixes = stamps[::gps_every]
    epoch_us = int((np.datetime64(utc, "us") - np.datetime64(0, "us")) / np.timedelta64(1, "us"))
    latitude, longitude, altitude = place
    ulog.add(
        "vehicle_gps_position",
        0,
        {
            "timestamp": fixes,
            "time_utc_usec": epoch_us + (fixes - start_us),
            "lat": np.full(fixes.size, round(latitude * 1e7)),
            "lon": np.full(fixes.size, round(longitude * 1e7)),
            "alt": np.full(fixes.size, round(altitude * 1e3)),
            "fix_type": np.full(fixes.size, 3),
        },
    )
    ulog.write(path)
