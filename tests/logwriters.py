"""Writers of synthetic drone logs for the tests: ArduPilot DataFlash and PX4 ULog, from arrays.

DataFlash: ``FMT`` messages describe each type (``libraries/AP_Logger/LogStructure.h``: type,
length, 4-character name, format string, column names), then the messages, each
``0xA3 0x95 type`` and the packed fields; the formats below are ArduPilot 4's (``MAG`` with its
instance ``I``, ``libraries/AP_Compass/LogStructure.h``) and, for ``layout="old"``, ArduPilot
3's ``MAG``/``MAG2``/``MAG3`` without it. Integer fields with a multiplier (``c``: 0.01,
``L``: 1e-7, ``e``: 0.01) are stored rounded, as the firmware stores them.

ULog: the file format of https://docs.px4.io/main/en/dev_log/ulog_file_format.html (header,
``F`` formats, ``I`` information, ``P`` parameters, ``A`` subscriptions, ``D`` data, ``P``
again for a change during the log), written here directly (pyulog 1.3's ``ULog.write_ulog``
writes a ULog that was read, not one made from arrays).

Both writers build the whole file with numpy, message type by message type, so that a log of a
few hundred megabytes takes seconds.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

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
    multipliers = {
        name: _DF_TYPES[code][1]
        for name, code in zip(names, format_, strict=True)
        if _DF_TYPES[code][1] is not None
    }
    return np.dtype([("head", "u1", (3,)), *fields]), multipliers  # type: ignore[misc]


@dataclass
class DataFlashLog:
    """A DataFlash log being assembled: :meth:`add` a message type's columns, then :meth:`write`."""

    layout: str = "instance"
    _formats: dict[str, tuple[str, str]] = field(default_factory=dict)
    _messages: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    def add(self, name: str, columns: Mapping[str, Any]) -> None:
        """Messages of type ``name``, one per row of the columns (``TimeUS`` in microseconds)."""
        if name not in self._formats:
            if name in ("MAG", "MAG2", "MAG3") and self.layout == "old":
                self._formats[name] = OLD_MAG
            else:
                self._formats[name] = FORMATS[name]
        self._messages.append((name, dict(columns)))

    def write(self, path: str | Path) -> None:
        """Write the log: every FMT, then the messages in the order of their ``TimeUS``."""
        types = {name: 0x81 + index for index, name in enumerate(self._formats)}
        header_parts = [_fmt_message(0x80, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")]
        dtypes = {}
        for name, (format_, columns) in self._formats.items():
            dtype, multipliers = _df_dtype(format_, columns)
            dtypes[name] = (dtype, multipliers)
            # A message's length counts its three header bytes, as the dtype here does.
            header_parts.append(_fmt_message(types[name], dtype.itemsize, name, format_, columns))
        blocks, times = [], []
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
        order_time = np.concatenate(times) if times else np.zeros(0, dtype=np.int64)
        which = np.concatenate([np.full(len(t), i) for i, t in enumerate(times)]) if times else []
        row = np.concatenate([np.arange(len(t)) for t in times]) if times else []
        lengths = np.concatenate(
            [np.full(len(t), b.shape[1]) for t, b in zip(times, blocks, strict=False)]
        )
        order = np.lexsort((row, which, order_time))
        starts = np.zeros(order.size, dtype=np.int64)
        starts[1:] = np.cumsum(lengths[order])[:-1]
        body = np.zeros(int(lengths.sum()), dtype=np.uint8)
        position = np.empty(order.size, dtype=np.int64)
        position[order] = starts
        for index, block in enumerate(blocks):
            mine = np.flatnonzero(which == index)
            at = position[mine]
            body[at[:, None] + np.arange(block.shape[1])] = block[row[mine]]
        with open(path, "wb") as handle:
            handle.write(b"".join(header_parts))
            handle.write(body.tobytes())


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
    """``PARM`` messages for ``(time_s, name, value)``."""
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
    ArduPilot's ``Compass::Write_Compass_instance`` casts them to int16.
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
    """``ATT`` messages, degrees."""
    log.add(
        "ATT",
        {"TimeUS": np.round(np.asarray(times_s) * 1e6), "Roll": roll, "Pitch": pitch, "Yaw": yaw},
    )


def current_messages(log: DataFlashLog, times_s: Any, current: Any) -> None:
    """``BAT`` messages of instance 0, A."""
    log.add("BAT", {"TimeUS": np.round(np.asarray(times_s) * 1e6), "Curr": current, "Inst": 0})


def throttle_messages(log: DataFlashLog, times_s: Any, throttle: Any) -> None:
    """``CTUN`` messages with ``ThO``, 0..1."""
    log.add("CTUN", {"TimeUS": np.round(np.asarray(times_s) * 1e6), "ThO": throttle})


def rcou_messages(log: DataFlashLog, times_s: Any, pwm: Any) -> None:
    """``RCOU`` messages, C1..C4 all ``pwm`` (µs)."""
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
    """``GPS`` messages of instance 0: degrees, metres, fix status, GPS week and ms of week."""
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
    """``MSG`` messages (the firmware's version, the board...)."""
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
    """A ULog being assembled: :meth:`add` rows of a topic instance, then :meth:`write`."""

    info: dict[str, tuple[str, Any]] = field(default_factory=dict)
    parameters: dict[str, float | int] = field(default_factory=dict)
    changes: list[tuple[float, str, float | int]] = field(default_factory=list)
    _data: list[tuple[str, int, dict[str, Any]]] = field(default_factory=list)

    def add(self, topic: str, instance: int, columns: Mapping[str, Any]) -> None:
        """Rows of ``topic`` instance ``instance`` (``timestamp`` in microseconds)."""
        self._data.append((topic, instance, dict(columns)))

    def write(self, path: str | Path, *, start_us: int = 1_000_000) -> int:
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
        every = np.concatenate(times)
        which = np.concatenate([np.full(len(t), i) for i, t in enumerate(times)])
        row = np.concatenate([np.arange(len(t)) for t in times])
        lengths = np.concatenate(
            [np.full(len(t), b.shape[1]) for t, b in zip(times, blocks, strict=False)]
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
        head_bytes = b"".join(parts)
        with open(path, "wb") as handle:
            handle.write(head_bytes)
            handle.write(body.tobytes())
        return len(head_bytes)
