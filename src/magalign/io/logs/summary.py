"""A drone log summarised for ``magalign info LOG``: its firmware, sensors and other streams.

Per compass: its name, device id in words (:func:`magalign.autopilots.devices.decode_device_id`),
rate and span of its own timestamps, samples, unhealthy samples and table rows outside its span,
the calibration parameters in force at its first sample (and whether they changed), the mean and
spread of the field's magnitude, and the coverage of directions as :mod:`magalign.io.survey`
measures it for a recording (the fraction of :data:`~magalign.reductions.refinement.COVERAGE_CELLS`
equal-area cells its readings visit). Then the attitude, current and throttle streams and the
GPS: its fixes and the first good one's place and date. Last, whether the compasses agree as the
autopilot corrects them, and which one is at fault (:mod:`magalign.io.logs.agreement`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magalign.errors import option
from magalign.io.logs.agreement import CompassAgreement, compass_agreement
from magalign.io.logs.content import Compass, LogContent
from magalign.io.logs.field import first_fix
from magalign.io.logs.table import LogReading, LogTable, read_log
from magalign.reductions.refinement import COVERAGE_CELLS, cells_hit

__all__ = ["CompassSummary", "LogSummary", "summarise_log"]


@dataclass(frozen=True)
class CompassSummary:
    """One compass of a log (see the module notes)."""

    name: str
    source: str
    device_id: int | None
    device: str
    samples: int
    rate_hz: float | None
    span_s: float
    samples_unhealthy: int
    rows_unhealthy: int
    rows_outside: int
    parameters: dict[str, Any]
    parameters_changed: bool
    magnitude_mean: float | None
    magnitude_std: float | None
    coverage: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return dict(self.__dict__)


@dataclass(frozen=True)
class LogSummary:
    """A drone log summarised (see the module notes)."""

    path: str
    firmware: str
    version: str
    board: str
    reading: str
    unit: str
    rows: int
    compasses: list[CompassSummary]
    streams: dict[str, dict[str, Any]]
    first_fix: dict[str, Any] | None
    fixes: int
    notes: list[str] = field(default_factory=list)
    agreement: CompassAgreement | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return {
            "path": self.path,
            "type": "log",
            "firmware": self.firmware,
            "version": self.version,
            "board": self.board,
            "reading": self.reading,
            "unit": self.unit,
            "rows": self.rows,
            "compasses": [compass.to_dict() for compass in self.compasses],
            "streams": self.streams,
            "gps_fixes": self.fixes,
            "first_fix": self.first_fix,
            "notes": list(self.notes),
            "agreement": None if self.agreement is None else self.agreement.to_dict(),
        }

    def summary(self) -> str:
        """The summary as ``magalign info`` prints it."""
        lines = [
            f"{self.path}: {self.firmware} log, {self.version or 'version not logged'}"
            + (f", board {self.board}" if self.board else ""),
            f"  compasses: {self.reading}",
            f"  table: {self.rows} rows on the instants of {self.compasses[0].name}",
        ]
        for compass in self.compasses:
            rate = "rate unknown" if compass.rate_hz is None else f"{compass.rate_hz:.4g} Hz"
            lines.append(
                f"  {compass.name} ({compass.source}): {compass.device}; {compass.samples} "
                f"samples, {rate}, {compass.span_s:.4g} s"
            )
            lines.append(
                f"    unhealthy: {compass.samples_unhealthy} samples ({compass.rows_unhealthy} "
                f"rows); rows outside its span: {compass.rows_outside}"
            )
            if compass.magnitude_mean is not None:
                lines.append(
                    f"    |B| {compass.magnitude_mean:.6g} ± {compass.magnitude_std:.3g} "
                    f"{self.unit}; directions: {compass.coverage:.0%} of {COVERAGE_CELLS} cells"
                )
            changed = " (changed during the log: each stretch undone with its own)"
            lines.append(
                "    parameters: "
                + _parameters_text(compass.parameters)
                + (changed if compass.parameters_changed else "")
            )
        for name, stream in self.streams.items():
            rate = "" if stream["rate_hz"] is None else f", {stream['rate_hz']:.4g} Hz"
            lines.append(
                f"  {name} ({stream['source']}): {stream['samples']} samples{rate}, rows outside "
                f"its span: {stream['rows_outside']}"
            )
        if self.first_fix is None:
            lines.append(f"  GPS: {self.fixes} 3D fixes; no fix with a UTC time")
        else:
            fix = self.first_fix
            lines.append(
                f"  GPS: {self.fixes} 3D fixes; first at {fix['latitude']:.7f}, "
                f"{fix['longitude']:.7f}, {fix['altitude']:.1f} m on {fix['date']} "
                f"(t = {fix['time_s']:.3f} s)"
            )
        if self.agreement is not None:
            first, *rest = self.agreement.text.splitlines()
            lines.append(f"  agreement, as the autopilot corrects them: {first}")
            lines += [f"    {line.strip()}" for line in rest]
        lines += [f"  note: {note}" for note in self.notes]
        return "\n".join(lines)


def _parameters_text(parameters: dict[str, Any]) -> str:
    parts = []
    for name, value in parameters.items():
        if isinstance(value, list):
            parts.append(f"{name} ({', '.join(f'{v:.4g}' for v in value)})")
        else:
            parts.append(f"{name} {value:.4g}" if isinstance(value, float) else f"{name} {value}")
    return "; ".join(parts) if parts else "none logged"


def _device(content: LogContent, compass: Compass) -> str:
    if compass.device_id is None:
        return "device id not logged"
    from magalign.autopilots.devices import decode_device_id

    words = decode_device_id(compass.device_id, content.firmware.lower()).describe()
    return f"{words} (id {compass.device_id})"


def _ardupilot_parameters(content: LogContent, compass: Compass) -> tuple[dict[str, Any], bool]:
    from magalign.autopilots.ardupilot import ArduPilotCompass
    from magalign.io.logs.raw import ARDUPILOT_PREFIXES

    first = float(compass.times[0]) if compass.times.size else 0.0
    in_force = content.parameters.in_force(ARDUPILOT_PREFIXES, first)
    model = ArduPilotCompass.from_parameters(in_force, compass.instance + 1)
    names = model.names()
    changed = any(content.parameters.changed(name) for name in names.values())
    values: dict[str, Any] = {
        "offsets": [float(v) for v in model.offsets],
        "diagonals": [float(v) for v in model.diagonals],
        "offdiagonals": [float(v) for v in model.offdiagonals],
        "scale": float(model.scale),
        "external": bool(model.external),
        "orientation": int(model.orientation if model.external else model.board_orientation),
        "motor": [float(v) for v in model.motor],
        "motor_type": int(model.motor_type),
    }
    return values, changed


def _px4_parameters(content: LogContent, compass: Compass) -> tuple[dict[str, Any], bool]:
    from magalign.autopilots.px4 import PX4Magnetometer

    index = int(compass.name[3:])
    if content.parameters.initial(f"CAL_MAG{index}_ID") != compass.device_id:
        return {}, False
    first = float(compass.times[0]) if compass.times.size else 0.0
    in_force = content.parameters.in_force(("CAL_MAG", "SENS_BOARD_"), first)
    model = PX4Magnetometer.from_parameters(in_force, index)
    changed = any(content.parameters.changed(name) for name in model.names().values())
    values: dict[str, Any] = {
        "offsets": [float(v) for v in model.offsets],
        "scales": [float(v) for v in model.scales],
        "offdiagonals": [float(v) for v in model.offdiagonals],
        "rotation": int(model.rotation if not model.internal else model.board_rotation),
        "internal": bool(model.internal),
        "compensation": [float(v) for v in model.compensation],
        "compensation_type": int(model.compensation_type),
    }
    return values, changed


def _magnitude(table: LogTable, name: str) -> tuple[float | None, float | None, float]:
    values = np.stack([table.table.column(f"{name}_{axis}").to_numpy() for axis in "xyz"], axis=1)
    values = values[np.isfinite(values).all(axis=1)]
    if not len(values):
        return None, None, 0.0
    magnitude = np.linalg.norm(values, axis=1)
    nonzero = magnitude > 0
    hit = cells_hit(values[nonzero] / magnitude[nonzero, None]) if nonzero.any() else None
    coverage = 0.0 if hit is None else float(np.count_nonzero(hit)) / COVERAGE_CELLS
    return float(magnitude.mean()), float(magnitude.std()), coverage


def summarise_log(path: str | os.PathLike[str], log: LogReading | None = None) -> LogSummary:
    """Summarise a drone log (module notes).

    Parameters
    ----------
    path : str or os.PathLike
        An ArduPilot DataFlash log (``.bin``) or a PX4 ULog (``.ulg``).
    log : LogReading, optional
        Raw or as logged, and the unit of the magnitudes (default: raw, nT).

    Returns
    -------
    LogSummary

    Raises
    ------
    ValueError
        For a file that is not a readable log (:func:`magalign.io.logs.read_log`).
    """
    table = read_log(path, log)
    content = table.content
    compasses = []
    for compass in content.compasses:
        if content.firmware == "ArduPilot":
            parameters, changed = _ardupilot_parameters(content, compass)
        else:
            parameters, changed = _px4_parameters(content, compass)
        stream = table.streams[compass.name]
        mean, std, coverage = _magnitude(table, compass.name)
        compasses.append(
            CompassSummary(
                name=compass.name,
                source=compass.source,
                device_id=compass.device_id,
                device=_device(content, compass),
                samples=stream.samples,
                rate_hz=stream.rate_hz,
                span_s=stream.span_s,
                samples_unhealthy=stream.samples_unhealthy,
                rows_unhealthy=stream.rows_unhealthy,
                rows_outside=stream.rows_outside,
                parameters=parameters,
                parameters_changed=changed,
                magnitude_mean=mean,
                magnitude_std=std,
                coverage=coverage,
            )
        )
    streams = {
        name: report.to_dict()
        for name, report in table.streams.items()
        if name not in {compass.name for compass in content.compasses}
    }
    gps = content.gps
    fixes = 0 if gps is None else int(np.count_nonzero(gps.fix_3d))
    fix = first_fix(gps)
    first = None
    if fix is not None:
        latitude, longitude, altitude, date, time_s = fix
        first = {
            "latitude": latitude,
            "longitude": longitude,
            "altitude": altitude,
            "date": date.isoformat(),
            "time_s": time_s,
        }
    return LogSummary(
        path=os.fspath(path),
        firmware=content.firmware,
        version=content.version,
        board=content.board,
        reading=_reading_words(table),
        unit=table.reading.unit,
        rows=table.table.num_rows,
        compasses=compasses,
        streams=streams,
        first_fix=first,
        fixes=fixes,
        notes=list(table.notes),
        agreement=compass_agreement(os.fspath(path), table.reading),
    )


def _reading_words(table: LogTable) -> str:
    content = table.content
    if content.sensor_raw:
        return (
            f"raw: {content.version} logs sensor_mag before its calibration, so raw and "
            f"{option('as_logged')} coincide"
        )
    if table.reading.as_logged:
        return f"as logged, after the onboard correction ({option('as_logged')})"
    return "raw: the onboard correction undone with the logged parameters"
