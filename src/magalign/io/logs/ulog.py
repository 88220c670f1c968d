"""PX4 ULog files (``.ulg``) read into a :class:`~magalign.io.logs.content.LogContent`.

Read with pyulog's ``ULog(path, message_name_filter_list)``, which parses only the topics asked
for (the format: https://docs.px4.io/main/en/dev_log/ulog_file_format.html). What is read:

- ``sensor_mag``, every multi-instance: ``x, y, z`` (Gauss), ``device_id``, the sample's time
  ``timestamp_sample`` where logged (else ``timestamp``, the publication's), ``temperature``.
  Each is named ``magN`` after the ``CAL_MAGn`` parameters whose ``CAL_MAGn_ID`` is its device
  id, as PX4 matches them (``src/lib/sensor_calibration/Magnetometer.cpp``,
  ``Magnetometer::ParametersUpdate``, through ``calibration::FindCurrentCalibrationIndex`` of
  ``Utilities.cpp``): not by instance order. Where no ``CAL_MAGn_ID`` matches, the instance is
  named ``mag<instance>`` (if free) and a note says so.
- ``vehicle_attitude.q``: the quaternion from body (FRD) to earth (NED), Hamilton, scalar first.
- ``battery_status.current_a`` (instance 0), A.
- ``vehicle_gps_position``, or else ``sensor_gps``: ``lat``/``lon`` as 1e-7 degrees integers and
  ``alt`` in millimetres (to PX4 v1.14), or ``latitude_deg``/``longitude_deg`` and
  ``altitude_msl_m`` (float degrees and metres, from v1.15); ``fix_type`` (3 and above: 3D);
  ``time_utc_usec``.
- The ``CAL_MAG*`` and ``SENS_BOARD_*`` parameters: their values at the start, and every change.
- ``ver_sw_release`` (``0xMMmmppTT``: major, minor, patch, type) and ``ver_hw``: the version
  and the board.
"""

from __future__ import annotations

import os
import re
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

__all__ = ["ULOG_MAGIC", "read_ulog"]

ULOG_MAGIC = b"ULog\x01\x12\x35"
"""The first seven bytes of a ULog file (then a version byte and the start time)."""

MISSING_PACKAGE = "Reading PX4 logs needs pyulog: pip install 'magalign[px4]'"

TOPICS = ["sensor_mag", "vehicle_attitude", "battery_status", "vehicle_gps_position", "sensor_gps"]
"""The topics read; pyulog skips every other one."""

_PARAMETERS = ("CAL_MAG", "SENS_BOARD_")
# PX4's fix_type of a 3D fix (sensor_gps.msg: 3 = 3D, 4 = RTCM, 5 = RTK float, 6 = RTK fixed).
_FIX_3D = 3
# PX4 supports four magnetometer calibrations, CAL_MAG0 to CAL_MAG3.
_CALIBRATIONS = 4


def _ulog(path: str, captured: list[str]) -> Any:
    try:
        from pyulog import ULog
    except ImportError:
        raise ValueError(MISSING_PACKAGE) from None
    try:
        with captured_output(captured):
            return ULog(path, TOPICS, disable_str_exceptions=True)
    except Exception as error:  # pyulog raises bare Exceptions on a bad header
        raise ValueError(
            f"{path!r} is not a readable ULog file (pyulog: {' '.join(str(error).split())})."
        ) from None


def _seconds(values: NDArray[Any]) -> NDArray[np.float64]:
    return np.asarray(values, dtype=np.float64) / 1e6


def _ordered(times: NDArray[np.float64]) -> tuple[NDArray[np.intp], int]:
    """Indices in time order without repeated times, and how many were dropped."""
    order = np.argsort(times, kind="stable")
    keep = dedupe_times(times[order])
    return order[keep], int(times.size - np.count_nonzero(keep))


def _parameters(ulog: Any) -> ParameterLog:
    start = float(ulog.start_timestamp) / 1e6
    changes = [
        (start, name, float(value))
        for name, value in ulog.initial_parameters.items()
        if name.startswith(_PARAMETERS)
    ]
    changes += [
        (float(time) / 1e6, name, float(value))
        for time, name, value in ulog.changed_parameters
        if name.startswith(_PARAMETERS)
    ]
    changes.sort(key=lambda change: change[0])
    return ParameterLog(changes)


def _calibration_index(parameters: ParameterLog, device_id: int) -> int | None:
    for index in range(_CALIBRATIONS):
        if device_id and parameters.initial(f"CAL_MAG{index}_ID") == device_id:
            return index
    return None


def _compasses(ulog: Any, parameters: ParameterLog, notes: list[str]) -> list[Compass]:
    datasets = sorted(
        (d for d in ulog.data_list if d.name == "sensor_mag"), key=lambda d: d.multi_id
    )
    matched: list[tuple[int | None, Any, int]] = []
    for dataset in datasets:
        ids = np.asarray(dataset.data["device_id"])
        device = int(ids[0]) if ids.size else 0
        matched.append((_calibration_index(parameters, device), dataset, device))
    taken = {index for index, _, _ in matched if index is not None}
    found: list[Compass] = []
    for index, dataset, device in matched:
        if index is None:
            index = dataset.multi_id if dataset.multi_id not in taken else None
            if index is None:
                index = min(set(range(_CALIBRATIONS + len(matched))) - taken)
            taken.add(index)
            notes.append(
                f"sensor_mag {dataset.multi_id} (device id {device}): no CAL_MAGn_ID matches it; "
                f"named mag{index}, with no calibration parameters"
            )
        data = dataset.data
        clock = data["timestamp_sample"] if "timestamp_sample" in data else data["timestamp"]
        times = _seconds(clock)
        pick, dropped = _ordered(times)
        values = np.stack([np.asarray(data[c], dtype=np.float64)[pick] for c in "xyz"], axis=1)
        temperature = (
            np.asarray(data["temperature"], dtype=np.float64)[pick]
            if "temperature" in data
            else None
        )
        found.append(
            Compass(
                name=f"mag{index}",
                instance=int(dataset.multi_id),
                times=times[pick],
                values=values,
                unit="G",
                healthy=np.ones(pick.size, dtype=bool),
                device_id=device or None,
                temperature=temperature,
                source=f"sensor_mag {dataset.multi_id}",
                duplicates=dropped,
            )
        )
    found.sort(key=lambda compass: int(compass.name[3:]))
    return found


def _dataset(ulog: Any, name: str) -> Any:
    candidates = [d for d in ulog.data_list if d.name == name]
    return min(candidates, key=lambda d: d.multi_id) if candidates else None


def _attitude(ulog: Any) -> Series | None:
    dataset = _dataset(ulog, "vehicle_attitude")
    if dataset is None:
        return None
    data = dataset.data
    clock = data["timestamp_sample"] if "timestamp_sample" in data else data["timestamp"]
    times = _seconds(clock)
    pick, _ = _ordered(times)
    q = np.stack([np.asarray(data[f"q[{i}]"], dtype=np.float64)[pick] for i in range(4)], axis=1)
    return Series(times[pick], q, "vehicle_attitude.q")


def _current(ulog: Any) -> Series | None:
    dataset = _dataset(ulog, "battery_status")
    if dataset is None or "current_a" not in dataset.data:
        return None
    times = _seconds(dataset.data["timestamp"])
    pick, _ = _ordered(times)
    current = np.asarray(dataset.data["current_a"], dtype=np.float64)[pick]
    return Series(times[pick], current, f"battery_status {dataset.multi_id} current_a")


def _gps(ulog: Any) -> GpsFixes | None:
    for name in ("vehicle_gps_position", "sensor_gps"):
        dataset = _dataset(ulog, name)
        if dataset is not None:
            break
    else:
        return None
    data = dataset.data
    times = _seconds(data["timestamp"])
    pick, _ = _ordered(times)

    def column(field: str, scale: float = 1.0) -> NDArray[np.float64]:
        return np.asarray(data[field], dtype=np.float64)[pick] * scale

    if "latitude_deg" in data:  # PX4 v1.15 and later: float64 degrees, metres
        latitude, longitude = column("latitude_deg"), column("longitude_deg")
        # Some versions log the height above the ellipsoid only.
        height = "altitude_msl_m" if "altitude_msl_m" in data else "altitude_ellipsoid_m"
        altitude = column(height) if height in data else np.full(pick.size, np.nan)
    else:  # int32 1e-7 degrees, int32 millimetres
        latitude, longitude = column("lat", 1e-7), column("lon", 1e-7)
        altitude = column("alt", 1e-3)
    utc = column("time_utc_usec", 1e-6) if "time_utc_usec" in data else np.full(pick.size, 0.0)
    return GpsFixes(
        times=times[pick],
        latitude=latitude,
        longitude=longitude,
        altitude=altitude,
        fix_3d=column("fix_type") >= _FIX_3D,
        utc_seconds=np.where(utc > 0, utc, np.nan),
        source=name,
    )


def _version(ulog: Any) -> tuple[str, tuple[int, int, int] | None]:
    info = ulog.msg_info_dict
    release = info.get("ver_sw_release")
    number = None
    if isinstance(release, int) and release > 0:
        number = ((release >> 24) & 0xFF, (release >> 16) & 0xFF, (release >> 8) & 0xFF)
    else:
        branch = str(info.get("ver_sw_branch", ""))
        match = re.search(r"v(\d+)\.(\d+)\.(\d+)", branch)
        if match:
            number = (int(match[1]), int(match[2]), int(match[3]))
    text = "PX4" if number is None else "PX4 v{}.{}.{}".format(*number)
    software = info.get("ver_sw")
    if software:
        text += f" ({str(software)[:8]})"
    return text, number


def _sensor_raw(number: tuple[int, int, int] | None) -> bool:
    from magalign.autopilots.px4 import sensor_mag_is_raw

    return bool(sensor_mag_is_raw(None if number is None else "v{}.{}.{}".format(*number)))


def read_ulog(path: str | os.PathLike[str]) -> LogContent:
    """Read a PX4 ULog's magnetometers, parameters and other streams, as logged.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.ulg`` file.

    Returns
    -------
    LogContent
        Magnetometers in Gauss, times in seconds of the log's clock (microseconds since boot).

    Raises
    ------
    ValueError
        Without pyulog; for a file that pyulog cannot read, or that holds no ``sensor_mag``.
    """
    name = os.fspath(path)
    captured: list[str] = []
    ulog = _ulog(name, captured)
    notes: list[str] = []
    said = [line.strip() for line in "".join(captured).splitlines() if line.strip()]
    if ulog.file_corruption or said:
        first = f" (the first of {len(said)} lines: {said[0]})" if said else ""
        notes.append(f"pyulog found damaged data in the file and skipped it{first}")
    parameters = _parameters(ulog)
    compasses = _compasses(ulog, parameters, notes)
    if not compasses:
        if ulog.file_corruption:
            raise ValueError(
                f"{name!r} is damaged: pyulog skipped damaged data and found no sensor_mag topic "
                "in the rest."
            )
        raise ValueError(
            f"{name!r} holds no magnetometer: no sensor_mag topic was logged (PX4 logs it with "
            "SDLOG_PROFILE's sensor comparison or high-rate options)."
        )
    version, number = _version(ulog)
    return LogContent(
        path=name,
        firmware="PX4",
        version=version,
        board=str(ulog.msg_info_dict.get("ver_hw", "")),
        compasses=compasses,
        attitude=_attitude(ulog),
        current=_current(ulog),
        throttle=None,
        gps=_gps(ulog),
        parameters=parameters,
        sensor_raw=_sensor_raw(number),
        version_number=number,
        notes=notes,
    )
