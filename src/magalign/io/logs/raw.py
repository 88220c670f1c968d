"""The sensor's raw readings from the logged ones: the onboard correction undone.

ArduPilot logs its compasses after its correction (``MAG.MagX`` is the corrected field), with
the offsets and motor offsets it applied (``OfsX``, ``MOX``); the parameters in force at each
sample (``PARM``, changes during the log included) give the rest. The correction is undone by
:meth:`magalign.autopilots.ardupilot.ArduPilotCompass.raw_from`, in the firmware's order, one
stretch of samples per set of parameters in force. PX4 logs ``sensor_mag`` before its
calibration from v1.12 (:func:`magalign.autopilots.px4.sensor_mag_is_raw`): nothing to undo;
up to v1.11 its drivers applied offsets and scales, undone here (:func:`_px4`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from magalign.errors import option
from magalign.io.logs.content import Compass, LogContent, Series

__all__ = ["raw_readings"]

# The parameters of ArduPilot's compass correction (AP_Compass; AP_AHRS's board orientation and
# custom angles; AP_CustomRotations' CUST_ROT* from 4.2).
ARDUPILOT_PREFIXES = ("COMPASS_", "AHRS_", "CUST_ROT")
# Names of the custom angles, whichever compass uses them.
_CUSTOM_ANGLES = ("COMPASS_CUS_", "AHRS_CUSTOM_", "CUST_ROT")
# MAG.OfsX is the offset cast to int16 mGauss (truncated toward zero, Compass::
# Write_Compass_instance in libraries/AP_Compass/AP_Compass_Logging.cpp):
# under a unit from the parameter, with a little to spare for its float32 storage.
OFFSET_ROUNDING = 1.0 + 1e-3


def untruncated(logged: NDArray[np.float64]) -> NDArray[np.float64]:
    """The mean field behind whole mGauss cut toward zero, as ``MAG.MagX`` logs it.

    ArduPilot logs ``(int16_t)field``: a logged ``t > 0`` came from ``[t, t + 1)``, ``t < 0``
    from ``(t - 1, t]``, ``0`` from ``(-1, 1)``. Taking ``t`` itself biases every component by
    half a unit toward zero (50 nT), which an offset cannot absorb (its sign follows the
    component's); the middle of each interval, ``t + sign(t) / 2``, leaves the cut's uniform
    scatter (0.29 mGauss RMS) and no bias where the field varies over many units.
    """
    return logged + 0.5 * np.sign(logged)


def _at(series: Series | None, times: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """A scalar stream at a compass's instants, by straight lines; NaN outside its span."""
    if series is None or not series.times.size:
        return None
    values = np.interp(times, series.times, series.values)
    values[(times < series.times[0]) | (times > series.times[-1])] = np.nan
    return values


def _ardupilot(content: LogContent, compass: Compass) -> tuple[NDArray[np.float64], list[str]]:
    from magalign.autopilots.ardupilot import ArduPilotCompass

    parameters = content.parameters
    # ArduPilot numbers its compasses' parameters from 1: MAG.I 0 is COMPASS_OFS_X's.
    instance = compass.instance + 1
    own = set(ArduPilotCompass(instance=instance).names().values()) - {
        ArduPilotCompass(instance=instance).names()["device_id"]
    }
    names = [name for name in parameters.names if name in own or name.startswith(_CUSTOM_ANGLES)]
    offsets = ArduPilotCompass(instance=instance).names()["offsets_x"]
    if offsets not in parameters:
        raise ValueError(
            f"{content.path!r} logs no {offsets} (no PARM of {compass.name}'s calibration): its "
            f"onboard correction cannot be undone; read the values as logged "
            f"({option('as_logged')})."
        )
    changes = parameters.change_times(names)
    # Stretches of samples with the same parameters in force: [start, next change).
    stretch = np.searchsorted(changes, compass.times, side="right")
    current = _at(content.current, compass.times)
    throttle = _at(content.throttle, compass.times)
    raw = np.empty_like(compass.values)
    differ = 0
    for index in np.unique(stretch):
        rows = stretch == index
        first = float(compass.times[rows][0])
        model = ArduPilotCompass.from_parameters(
            parameters.in_force(ARDUPILOT_PREFIXES, first), instance
        )
        logged_offsets = compass.logged.get("ofs")
        if logged_offsets is not None:
            # MAG.OfsX holds the offsets applied, cast to whole mGauss.
            apart = np.abs(logged_offsets[rows] - model.offsets).max(initial=0.0)
            if apart > OFFSET_ROUNDING:
                differ += int(np.count_nonzero(rows))
        # MOX..MOZ are cut the same way, but are the motor offsets the firmware added.
        motor = compass.logged.get("motor", np.zeros_like(compass.values))[rows]
        raw[rows] = model.raw_from(
            untruncated(compass.values[rows]),
            motor_offsets=untruncated(motor),
            current=None if current is None else current[rows],
            throttle=None if throttle is None else throttle[rows],
        )
    notes = []
    if differ:
        notes.append(
            f"{compass.name}: at {differ} samples the logged offsets (MAG.OfsX..Z) differ from "
            "the COMPASS_OFS parameters in force by over 1 mGauss (offsets learned in flight, "
            "COMPASS_LEARN?); the parameters were used"
        )
    if changes.size and np.unique(stretch).size > 1:
        notes.append(
            f"{compass.name}: parameters changed during the log; each stretch undone with the "
            f"values in force ({np.unique(stretch).size} stretches)"
        )
    return raw, notes


def raw_readings(content: LogContent) -> tuple[list[NDArray[np.float64]], list[str]]:
    """Each compass's raw readings ``(N, 3)``, in its logged unit, and notes on the way.

    Raises
    ------
    ValueError
        For a compass whose calibration parameters the log does not hold (then only
        ``as_logged`` reads it), or parameters the firmware's model refuses
        (:mod:`magalign.autopilots`).
    """
    if content.sensor_raw:
        return [compass.values for compass in content.compasses], []
    readings: list[NDArray[np.float64]] = []
    notes: list[str] = []
    for compass in content.compasses:
        if content.firmware == "ArduPilot":
            raw, said = _ardupilot(content, compass)
        else:
            raw, said = _px4(content, compass)
        readings.append(raw)
        notes += said
    return readings, notes


def _px4(content: LogContent, compass: Compass) -> tuple[NDArray[np.float64], list[str]]:
    """Up to v1.11 PX4's drivers published ``sensor_mag`` as ``(raw - offset) * scale``.

    (:func:`magalign.autopilots.px4.sensor_mag_is_raw`: ``PX4Magnetometer::update`` of
    ``src/lib/drivers/magnetometer/PX4Magnetometer.cpp``, offsets and scales only, after the
    driver's rotation.) Undone by :meth:`PX4Magnetometer.raw_from` with those two parts alone:
    no rotation, off-diagonals or power compensation, which that version applied later or not.
    """
    from magalign.autopilots.px4 import PX4Magnetometer

    index = int(compass.name[3:])
    parameters = content.parameters
    prefix = f"CAL_MAG{index}_"
    if compass.device_id is None or parameters.initial(prefix + "ID") != compass.device_id:
        raise ValueError(
            f"{content.path!r}: {compass.source} (device id {compass.device_id}) matches no "
            f"CAL_MAGn_ID, so the calibration {content.version} applied to it cannot be undone; "
            f"read the values as logged ({option('as_logged')})."
        )
    names = [prefix + f"{axis}{kind}" for axis in "XYZ" for kind in ("OFF", "SCALE")]
    changes = parameters.change_times(names)
    stretch = np.searchsorted(changes, compass.times, side="right")
    raw = np.empty_like(compass.values)
    for number in np.unique(stretch):
        rows = stretch == number
        in_force = parameters.in_force((prefix,), float(compass.times[rows][0]))
        full = PX4Magnetometer.from_parameters(in_force, index)
        driver = PX4Magnetometer(index=index, offsets=full.offsets, scales=full.scales, rotation=0)
        raw[rows] = driver.raw_from(compass.values[rows])
    notes = [
        f"{compass.name}: {content.version} logs sensor_mag after the driver's offsets and "
        "scales; undone with CAL_MAG" + str(index) + "_*OFF and *SCALE"
    ]
    return raw, notes
