"""ArduPilot DataFlash logs (``.bin``) read into a :class:`~magalign.io.logs.content.LogContent`.

A DataFlash log is self-describing: each message starts with the bytes ``0xA3 0x95`` and a type
byte, and ``FMT`` messages give each type's name, length, struct format and field names
(ArduPilot ``libraries/AP_Logger/LogStructure.h``; the messages are documented at
https://ardupilot.org/copter/docs/logmessages.html). pymavlink's reader
(``pymavlink.DFReader.DFReader_binary``, the reader behind ``mavutil.mavlink_connection``)
parses the ``FMT`` messages and indexes where every message starts; the messages kept here
(:data:`KEPT`) are then decoded together, one numpy structured view per type, with the
format's multipliers as pymavlink applies them (``DFReader.FORMAT_TO_STRUCT``). Decoding
message by message through ``recv_match`` with a type filter gives the same values about 40
times slower (measured: 3.1 s against 0.08 s for 228,000 messages of an 8 MB log).

What is read:

- ``MAG`` with its instance field ``I`` (ArduPilot 4: ``libraries/AP_Compass/LogStructure.h``,
  ``log_MAG``: ``TimeUS, I, MagX, MagY, MagZ, OfsX, OfsY, OfsZ, MOX, MOY, MOZ, Health, S``),
  or the older ``MAG``, ``MAG2``, ``MAG3`` without it. Instance 0 is ``compass1``, as the
  parameters number it (``COMPASS_OFS_X`` is compass1's, ``COMPASS_OFS2_X`` compass2's).
  Field and offsets in milligauss, cast to int16 as logged (truncated toward zero:
  ``Compass::Write_Compass_instance``, ``libraries/AP_Compass/AP_Compass_Logging.cpp``): a
  value read as logged carries up to 1 mGauss of that cut, and raw readings are recovered from
  the middle of each unit (:func:`magalign.io.logs.raw.untruncated`). ``Health`` 0 marks a
  sample the firmware did not trust.
- ``PARM``: every parameter with the time it was logged (changes during the log included).
- ``ATT``: roll, pitch, yaw (degrees), turned into the body-to-NED quaternion
  ``Rz(yaw) Ry(pitch) Rx(roll)`` (ArduPilot's 321 Euler angles).
- ``BAT`` (instance 0) or the older ``CURR``: current, A.
- ``CTUN.ThO`` (throttle out, 0..1), or else ``RCOU`` (mean of C1..C4, 1000..2000 µs as 0..1).
- ``GPS`` (instance 0): ``Status`` (3 and above: a 3D fix), ``Lat``/``Lng`` (degrees),
  ``Alt`` (m), ``GWk`` and ``GMS`` (GPS week and milliseconds of the week).
- ``VER`` and ``MSG``: the firmware's version string and the board.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign.io.logs._quiet import captured_output
from magalign.io.logs.content import (
    Compass,
    GpsFixes,
    LogContent,
    ParameterLog,
    Series,
    dedupe_times,
)

__all__ = ["DATAFLASH_MAGIC", "KEPT", "read_dataflash"]

DATAFLASH_MAGIC = b"\xa3\x95"
"""The two bytes every DataFlash message starts with."""

KEPT = ("MAG", "MAG2", "MAG3", "PARM", "ATT", "BAT", "CURR", "CTUN", "RCOU", "GPS", "VER", "MSG")
"""The message types decoded; every other type is only indexed (by pymavlink), never read."""

MISSING_PACKAGE = "Reading ArduPilot logs needs pymavlink: pip install 'magalign[ardupilot]'"

# Struct characters of DFReader.FORMAT_TO_STRUCT as numpy types (little-endian, packed).
_NUMPY = {
    "b": "i1",
    "B": "u1",
    "h": "<i2",
    "H": "<u2",
    "i": "<i4",
    "I": "<u4",
    "f": "<f4",
    "d": "<f8",
    "q": "<i8",
    "Q": "<u8",
    "e": "<f2",
}
# GPS time: week 0 began 1980-01-06 00:00 UTC; GPS time runs ahead of UTC by the leap seconds
# since then, 18 s from 2017 (the date is what the field model needs; a second does not matter).
_GPS_EPOCH_UNIX = 315_964_800.0
_GPS_LEAP_SECONDS = 18.0
_WEEK_SECONDS = 604_800.0
# RCOU's PWM range taken for throttle 0..1 (ArduPilot's MOT_PWM_MIN/MAX defaults).
_PWM_MIN, _PWM_MAX = 1000.0, 2000.0
# The fields of MAG read (the rest, such as S, the sample's time in ms, are not).
_MAG_FIELDS = frozenset(
    [
        "TimeUS",
        "TimeMS",
        "MagX",
        "MagY",
        "MagZ",
        "OfsX",
        "OfsY",
        "OfsZ",
        "Health",
        "MOX",
        "MOY",
        "MOZ",
        "MOfsX",
        "MOfsY",
        "MOfsZ",
    ]
)
# ArduPilot's GPS Status of a 3D fix (AP_GPS::GPS_OK_FIX_3D).
_FIX_3D = 3


def _dataflash_reader(path: str) -> Any:
    try:
        from pymavlink import DFReader
    except ImportError:
        raise ValueError(MISSING_PACKAGE) from None
    captured: list[str] = []
    try:
        with captured_output(captured):
            reader = DFReader.DFReader_binary(path, zero_time_base=True)
    except Exception as error:  # pymavlink raises bare Exceptions for a damaged FMT
        raise ValueError(
            f"{path!r} is not a readable DataFlash log (pymavlink: {' '.join(str(error).split())})."
        ) from None
    reader.captured_text = "".join(captured)
    return reader


def _decode(reader: Any, data: NDArray[np.uint8], name: str) -> dict[str, NDArray[Any]] | None:
    """Every message of type ``name`` as arrays by field, multipliers applied; None if absent."""
    from pymavlink.DFReader import FORMAT_TO_STRUCT

    type_id = reader.name_to_id.get(name)
    if type_id is None or not reader.counts[type_id]:
        return None
    fmt = reader.formats[type_id]
    offsets = np.asarray(reader.offsets[type_id], dtype=np.int64)
    offsets = offsets[offsets + fmt.len <= data.size]  # a message cut short at the end
    if not offsets.size:
        return None
    fields: list[tuple[str, str]] = []
    multipliers: dict[str, float] = {}
    for column, code in zip(fmt.columns, fmt.format, strict=False):
        struct_code, multiplier, _ = FORMAT_TO_STRUCT[code]
        if struct_code in _NUMPY:
            fields.append((column, _NUMPY[struct_code]))
        else:  # "4s", "16s", "64s": bytes
            fields.append((column, f"S{int(struct_code[:-1])}"))
        if multiplier is not None:
            multipliers[column] = multiplier
    dtype = np.dtype(fields)
    if dtype.itemsize != fmt.len - 3:
        raise ValueError(
            f"the FMT of {name} says {fmt.len - 3} bytes but its format "
            f"{fmt.format!r} holds {dtype.itemsize}: the log is damaged."
        )
    # Each message's bytes gathered as one row of a sliding window: no index array per byte.
    windows = np.lib.stride_tricks.sliding_window_view(data, dtype.itemsize)
    records = np.ascontiguousarray(windows[offsets + 3]).view(dtype).reshape(-1)
    result: dict[str, NDArray[Any]] = {}
    for column in fmt.columns:
        values = records[column]
        if column in multipliers:
            # As pymavlink: dividing by 1e2 or 1e7 is more exact than multiplying by 1e-2.
            multiplier = multipliers[column]
            values = values / (1.0 / multiplier) if 0.0 < multiplier < 1.0 else values * multiplier
        result[column] = values
    return result


def _times(message: Mapping[str, NDArray[Any]]) -> NDArray[np.float64]:
    """A message's time, seconds: ``TimeUS`` (or ``TimeMS`` in the oldest logs)."""
    if "TimeUS" in message:
        return np.asarray(message["TimeUS"], dtype=np.float64) / 1e6
    if "TimeMS" in message:
        return np.asarray(message["TimeMS"], dtype=np.float64) / 1e3
    raise ValueError("a message without TimeUS or TimeMS")


def _text(value: Any) -> str:
    return bytes(value).split(b"\0", 1)[0].decode("utf-8", "replace")


def _compass(
    name: str, instance: int, message: Mapping[str, NDArray[Any]], source: str, device: int | None
) -> Compass:
    times = _times(message)
    order = np.argsort(times, kind="stable")
    times = times[order]
    keep = dedupe_times(times)
    pick = order[keep]

    def triple(*columns: str) -> NDArray[np.float64]:
        if not all(column in message for column in columns):
            return np.zeros((pick.size, 3))
        result = np.empty((pick.size, 3))
        for index, column in enumerate(columns):
            result[:, index] = message[column][pick]
        return result

    healthy = (
        np.asarray(message["Health"])[pick] != 0
        if "Health" in message
        else np.ones(pick.size, dtype=bool)
    )
    motor = ("MOX", "MOY", "MOZ") if "MOX" in message else ("MOfsX", "MOfsY", "MOfsZ")
    return Compass(
        name=name,
        instance=instance,
        times=times[keep],
        values=triple("MagX", "MagY", "MagZ"),
        unit="mG",
        healthy=healthy,
        device_id=device,
        logged={"ofs": triple("OfsX", "OfsY", "OfsZ"), "motor": triple(*motor)},
        source=source,
        duplicates=int(times.size - pick.size),
    )


def _device_id(parameters: ParameterLog, instance: int) -> int | None:
    suffix = "" if instance == 0 else str(instance + 1)
    value = parameters.final(f"COMPASS_DEV_ID{suffix}")
    return None if value is None or value == 0 else int(value)


def _compasses(
    messages: Mapping[str, dict[str, NDArray[Any]] | None], parameters: ParameterLog
) -> list[Compass]:
    found: list[Compass] = []
    mag = messages.get("MAG")
    if mag is not None and "I" in mag:
        for instance in sorted({int(value) for value in np.unique(mag["I"])}):
            rows = np.asarray(mag["I"]) == instance
            part = {column: values[rows] for column, values in mag.items() if column in _MAG_FIELDS}
            found.append(
                _compass(
                    f"compass{instance + 1}",
                    instance,
                    part,
                    f"MAG I={instance}",
                    _device_id(parameters, instance),
                )
            )
        return found
    for instance, name in enumerate(("MAG", "MAG2", "MAG3")):
        message = messages.get(name)
        if message is not None:
            found.append(
                _compass(
                    f"compass{instance + 1}",
                    instance,
                    message,
                    name,
                    _device_id(parameters, instance),
                )
            )
    return found


def _parameters(message: Mapping[str, NDArray[Any]] | None) -> ParameterLog:
    if message is None:
        return ParameterLog()
    times = _times(message)
    names = [_text(value) for value in message["Name"]]
    values = np.asarray(message["Value"], dtype=np.float64)
    order = np.argsort(times, kind="stable")
    return ParameterLog((times[i], names[i], values[i]) for i in order)


def _first_instance(message: dict[str, NDArray[Any]] | None, field: str) -> Any:
    """The rows of instance 0 (``I`` or ``Inst``), or all rows where there is no instance."""
    if message is None or field not in message:
        return message
    rows = np.asarray(message[field]) == 0
    return {column: values[rows] for column, values in message.items()}


def _series(
    message: Mapping[str, NDArray[Any]] | None, values: NDArray[Any] | None, source: str
) -> Series | None:
    if message is None or values is None or not len(values):
        return None
    times = _times(message)
    order = np.argsort(times, kind="stable")
    times = times[order]
    keep = dedupe_times(times)
    return Series(times[keep], np.asarray(values, dtype=np.float64)[order][keep], source)


def _attitude(message: Mapping[str, NDArray[Any]] | None) -> Series | None:
    if message is None or not {"Roll", "Pitch", "Yaw"} <= set(message):
        return None
    from scipy.spatial.transform import Rotation

    angles = np.stack(
        [np.asarray(message[c], dtype=np.float64) for c in ("Yaw", "Pitch", "Roll")], axis=1
    )
    # ArduPilot's attitude is the 321 (yaw, pitch, roll) rotation from body to NED.
    xyzw = Rotation.from_euler("ZYX", angles, degrees=True).as_quat()
    return _series(message, np.roll(xyzw, 1, axis=1), "ATT Roll, Pitch, Yaw")


def _throttle(
    messages: Mapping[str, dict[str, NDArray[Any]] | None], notes: list[str]
) -> Series | None:
    ctun = messages.get("CTUN")
    if ctun is not None and "ThO" in ctun:
        values = np.asarray(ctun["ThO"], dtype=np.float64)
        return _series(ctun, values, "CTUN.ThO")
    rcou = messages.get("RCOU")
    channels = [f"C{n}" for n in range(1, 5)]
    if rcou is not None and all(c in rcou for c in channels):
        pwm = np.mean([np.asarray(rcou[c], dtype=np.float64) for c in channels], axis=0)
        values = np.clip((pwm - _PWM_MIN) / (_PWM_MAX - _PWM_MIN), 0.0, 1.0)
        notes.append(
            "throttle from RCOU (no CTUN.ThO): the mean of C1-C4, 1000-2000 us taken as 0-1"
        )
        return _series(rcou, values, "RCOU C1-C4 mean")
    return None


def _current(messages: Mapping[str, dict[str, NDArray[Any]] | None]) -> Series | None:
    for name, instance in (("BAT", "Inst"), ("CURR", "Inst")):
        message = _first_instance(messages.get(name), instance)
        if message is not None and "Curr" in message:
            return _series(message, np.asarray(message["Curr"]), f"{name}.Curr")
    return None


def _gps(messages: Mapping[str, dict[str, NDArray[Any]] | None]) -> GpsFixes | None:
    message = _first_instance(messages.get("GPS"), "I")
    if message is None or not {"Lat", "Lng", "Alt", "Status"} <= set(message):
        return None
    times = _times(message)
    order = np.argsort(times, kind="stable")
    times = times[order]
    keep = dedupe_times(times)
    pick = order[keep]

    def column(name: str) -> NDArray[np.float64]:
        return np.asarray(message[name], dtype=np.float64)[pick]

    if "GWk" in message and "GMS" in message:
        week, milliseconds = column("GWk"), column("GMS")
        utc = _GPS_EPOCH_UNIX + week * _WEEK_SECONDS + milliseconds / 1e3 - _GPS_LEAP_SECONDS
        utc = np.where(week > 0, utc, np.nan)
    else:
        utc = np.full(pick.size, np.nan)
    return GpsFixes(
        times=times[keep],
        latitude=column("Lat"),
        longitude=column("Lng"),
        altitude=column("Alt"),
        fix_3d=column("Status") >= _FIX_3D,
        utc_seconds=utc,
        source="GPS",
    )


def _version(messages: Mapping[str, dict[str, NDArray[Any]] | None]) -> tuple[str, str]:
    version = board = ""
    ver = messages.get("VER")
    if ver is not None and "FWS" in ver and len(ver["FWS"]):
        version = _text(ver["FWS"][0])
    texts = [_text(value) for value in (messages.get("MSG") or {}).get("Message", [])]
    for index, text in enumerate(texts):
        if not version and text.startswith(("Ardu", "Rover", "Blimp", "AntennaTracker")):
            version = text
        # The banner (GCS_MAVLINK::send_banner, libraries/GCS_MAVLink/GCS_Common.cpp): the
        # firmware string, the RTOS's version, then get_system_id: the board's name and serial.
        if text.startswith(("ChibiOS:", "NuttX:")) and index + 1 < len(texts):
            board = texts[index + 1].split(" ")[0]
    return version, board


def _version_number(version: str) -> tuple[int, int, int] | None:
    import re

    match = re.search(r"V(\d+)\.(\d+)\.(\d+)", version)
    return None if match is None else (int(match[1]), int(match[2]), int(match[3]))


def read_dataflash(path: str | os.PathLike[str]) -> LogContent:
    """Read an ArduPilot DataFlash log's compasses, parameters and other streams, as logged.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.bin`` DataFlash log.

    Returns
    -------
    LogContent
        Compasses in milligauss, times in seconds of the log's clock (``TimeUS``).

    Raises
    ------
    ValueError
        Without pymavlink; for a file that does not start as a DataFlash log, that pymavlink
        cannot index, or that holds no compass.
    """
    name = os.fspath(path)
    reader = _dataflash_reader(name)
    try:
        data = np.frombuffer(reader.data_map, dtype=np.uint8)
        messages = {kind: _decode(reader, data, kind) for kind in KEPT}
        del data
    finally:
        with contextlib.suppress(Exception):
            reader.close()
    notes: list[str] = []
    skipped = [line for line in reader.captured_text.splitlines() if line.strip()]
    if skipped:
        notes.append(
            f"pymavlink skipped damaged data ({len(skipped)} lines of complaint, the first: "
            f"{skipped[0].strip()})"
        )
    parameters = _parameters(messages["PARM"])
    compasses = _compasses(messages, parameters)
    if not compasses:
        raise ValueError(
            f"{name!r} holds no compass: no MAG message (is COMPASS_ENABLE set, and LOG_BITMASK "
            "logging compasses?)."
        )
    version, board = _version(messages)
    return LogContent(
        path=name,
        firmware="ArduPilot",
        version=version,
        board=board,
        compasses=compasses,
        attitude=_attitude(messages["ATT"]),
        current=_current(messages),
        throttle=_throttle(messages, notes),
        gps=_gps(messages),
        parameters=parameters,
        sensor_raw=False,
        version_number=_version_number(version),
        notes=notes,
    )
