"""Do a log's compasses agree, as the autopilot corrects them? Naming the one at fault.

An autopilot that says "compasses inconsistent" does not say which. Here each compass is taken
as the firmware uses it, its raw readings corrected with the parameters in force
(:meth:`magalign.autopilots.ardupilot.ArduPilotCompass.correct`, as ArduPilot logs them in
``MAG``; :meth:`magalign.autopilots.px4.PX4Magnetometer.correct`, as PX4's
``vehicle_magnetometer`` would hold them), and then:

- three or more compasses are compared pairwise (:func:`magalign.estimators.consistency.
  compare_compasses`: the angle and scale ratio of each pair, and the one whose pairs all
  disagree);
- two compasses and an attitude: each one's tilt-compensated heading against the attitude's yaw
  (:func:`~magalign.estimators.consistency.compare_headings`), with the declination the
  firmware uses (ArduPilot ``COMPASS_DEC``, radians; PX4 ``EKF2_MAG_DECL``, degrees).

A recording that does not turn the vehicle enough cannot say (a pairwise fit needs several
orientations): the answer is then why not, not a verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign.io.logs.content import LogContent
from magalign.io.logs.table import LogReading, LogTable, read_log
from magalign.units import scale_between

__all__ = ["CompassAgreement", "compass_agreement"]

# The prefixes of each firmware's compass parameters (ArduPilot's board orientation and custom
# rotations included; PX4's board rotation and level offsets).
_PREFIXES = {"ArduPilot": ("COMPASS_", "AHRS_", "CUST_ROT"), "PX4": ("CAL_MAG", "SENS_BOARD_")}
# At least this many rows with every compass finite before a comparison is tried: each pairwise
# affine fit has 12 parameters per component.
_LEAST_ROWS = 30


@dataclass(frozen=True)
class CompassAgreement:
    """How a log's compasses agree, in words.

    Attributes
    ----------
    kind : str
        ``"pairwise"`` (three or more compasses), ``"headings"`` (two and an attitude) or
        ``"none"`` (nothing to compare, or too little motion).
    outlier : str or None
        The compass named as the one at fault, where one is.
    text : str
        The verdict and what to do, or why there is none.
    """

    kind: str
    outlier: str | None
    text: str

    def to_dict(self) -> dict[str, str | None]:
        """JSON-ready values."""
        return {"kind": self.kind, "outlier": self.outlier, "text": self.text}


def _corrected(table: LogTable, content: LogContent) -> dict[str, NDArray[np.float64]]:
    """Each compass as its firmware corrects it, on the table's rows, in the table's unit.

    With the parameters in force at the table's first row: a calibration changed during the
    log (rare, and said by ``info``'s parameters line) is judged as it was at the start.
    """
    from magalign.autopilots.ardupilot import ArduPilotCompass
    from magalign.autopilots.px4 import PX4Magnetometer

    columns = table.table
    start = float(columns.column("time").to_numpy()[0])
    parameters = content.parameters.in_force(_PREFIXES.get(content.firmware, ()), start)
    # The firmware's parameters are in its own unit: mGauss (ArduPilot), Gauss (PX4).
    own = "mG" if content.firmware == "ArduPilot" else "G"
    to_own = scale_between(table.reading.unit, own)
    readings = {}
    for compass in content.compasses:
        raw = np.stack([columns.column(f"{compass.name}_{a}").to_numpy() for a in "xyz"], axis=1)
        raw = raw * to_own
        if content.firmware == "ArduPilot":
            model = ArduPilotCompass.from_parameters(parameters, compass.instance + 1)
            current = _column(table, "current")
            throttle = _column(table, "throttle")
            corrected = model.correct(raw, current=current, throttle=throttle)
        else:
            corrected = PX4Magnetometer.from_parameters(parameters, int(compass.name[3:])).correct(
                raw
            )
        readings[compass.name] = corrected / to_own
    return readings


def _column(table: LogTable, name: str) -> NDArray[np.float64] | None:
    if name not in table.table.column_names:
        return None
    values = table.table.column(name).to_numpy(zero_copy_only=False).astype(np.float64)
    return None if not np.isfinite(values).any() else np.nan_to_num(values)


def _declination(content: LogContent) -> float:
    """The declination the firmware adds to a magnetic heading, degrees (0 if not logged)."""
    parameters = content.parameters
    if content.firmware == "ArduPilot":
        return math.degrees(parameters.initial("COMPASS_DEC", 0.0) or 0.0)
    return parameters.initial("EKF2_MAG_DECL", 0.0) or 0.0


def compass_agreement(path: str, log: LogReading | None = None) -> CompassAgreement:
    """Whether a log's compasses agree as the autopilot corrects them (module notes).

    Parameters
    ----------
    path : str
        An ArduPilot DataFlash log (``.bin``) or a PX4 ULog (``.ulg``).
    log : LogReading, optional
        The unit to read in (the comparison is made on raw readings corrected with the
        parameters in force, whatever ``as_logged`` says).

    Returns
    -------
    CompassAgreement

    Raises
    ------
    ValueError
        For a file that is not a readable log.
    """
    from magalign.estimators.consistency import compare_compasses, compare_headings

    unit = "nT" if log is None else log.unit
    try:
        table = read_log(path, LogReading(unit=unit))
    except ValueError as error:  # raw readings unavailable (no calibration logged)
        return CompassAgreement("none", None, f"not compared: {error}")
    content = table.content
    if len(content.compasses) < 2:
        return CompassAgreement("none", None, "one compass: nothing to compare it with")
    readings = _corrected(table, content)
    attitude = None
    if {"roll", "pitch", "yaw"} <= set(table.table.column_names):
        attitude = np.stack([table.table.column(a).to_numpy() for a in ("roll", "pitch", "yaw")], 1)
    finite = np.all([np.isfinite(values).all(axis=1) for values in readings.values()], axis=0)
    if len(readings) == 2:
        if attitude is None:
            return CompassAgreement(
                "none", None, "two compasses and no attitude: no third opinion to name one"
            )
        finite &= np.isfinite(attitude).all(axis=1)
    rows = int(np.count_nonzero(finite))
    if rows < _LEAST_ROWS:
        return CompassAgreement(
            "none", None, f"not compared: {rows} rows with every compass, {_LEAST_ROWS} needed"
        )
    chosen = {name: values[finite] for name, values in readings.items()}
    try:
        if len(chosen) >= 3 or attitude is None:  # two compasses without one returned above
            pairs = compare_compasses(chosen, unit=unit)
            return CompassAgreement("pairwise", pairs.outlier, pairs.summary())
        headings = compare_headings(
            chosen, attitude[finite], declination_degrees=_declination(content)
        )
        return CompassAgreement("headings", headings.outlier, headings.summary())
    except ValueError as error:  # too little motion for a pairwise fit, say
        return CompassAgreement("none", None, f"not compared: {error}")
