r"""A calibration of one compass, as an autopilot's parameters.

**What a calibration means as a map of raw readings.** Each calibration carries a compass's
raw reading :math:`r` (in the calibration's unit, in the frame the firmware's correction takes
it) to a corrected one, an affine map with an optional current (or throttle) term:

.. math:: y = A\,r + b + k\,c .

- an :class:`~magalign.Intrinsic`: :math:`y = M (r - o)`, so :math:`A = M`, :math:`b = -M o`,
  in the compass's own axes: it holds no mounting rotation, so the one in force is kept
  (:math:`A = R M`, exact in both firmwares; none without ``reference_parameters``); fitted
  with a current, :math:`y = M (r - o - k_i c)`, so :math:`k = -M k_i` (:math:`-R M k_i`
  turned), which ArduPilot's ``COMPASS_MOTn`` takes as it is and PX4's ``CAL_MAGn_XCOMP``
  as :math:`A^{-1} k = -k_i`;
- an :class:`~magalign.Alignment` of the compass to a reference: :math:`y = H r + o + k c`, the
  map that carries its raw readings into the reference's frame. What the firmware makes of the
  reference is the reference's own corrected output, so where the reference's parameters in
  force are given (``reference_parameters``: a parameter file's or a log's), the map is composed
  with them, :math:`y = A_r (H r + o + k c) + b_r + k_r c`; without them the reference is taken
  as uncorrected (its raw frame is the body frame). The file's comments say which;
- one sensor of an :class:`~magalign.ArrayCalibration`: :math:`y = A_k M_k (r - o_k)` (plus
  the alignment's offset and interference), in the reference sensor's calibrated frame, turned
  by the reference's mounting rotation in force where ``reference_parameters`` give it; the
  reference's own parameters are those of its intrinsic calibration, exported the same way.

**How each firmware applies it** (:mod:`magalign.autopilots.ardupilot`,
:mod:`magalign.autopilots.px4`):

- ArduPilot, ``AP_Compass_Backend::rotate_field`` then ``correct_field``
  (``libraries/AP_Compass/AP_Compass_Backend.cpp``): :math:`y = W s (R r + o_{AP}) + m c`,
  :math:`W` symmetric (``COMPASS_DIAn`` on its diagonal, ``COMPASS_ODIn`` off it), :math:`s` =
  ``COMPASS_SCALEn`` (written 1), :math:`R` = ``COMPASS_ORIENTn``, offsets **added** in the
  rotated frame, the motor term ``COMPASS_MOTn`` added last. So :math:`A = P Q` with
  :math:`P = W s` symmetric positive definite and :math:`Q = R` a rotation: the *left* polar
  decomposition; :math:`o_{AP} = R A^{-1} b` (the raw reading of a zero field, rotated and
  negated) and :math:`m = k`.
- PX4, ``calibration::Magnetometer::Correct`` (``src/lib/sensor_calibration/Magnetometer.hpp``):
  :math:`y = R S ((r + p\,c) - o_{PX4})`, :math:`S` symmetric (``CAL_MAGn_XSCALE``… on its
  diagonal, ``CAL_MAGn_XODIAG``… off it), :math:`R` = ``CAL_MAGn_ROT``; so :math:`A = Q P` with
  :math:`Q = R`, :math:`P = S`: the *right* polar decomposition; :math:`o_{PX4} = -A^{-1} b` and
  :math:`p = A^{-1} k`.

Both polar factors share the rotation :math:`Q`, the rotation nearest to :math:`A`
(:func:`magalign.rotation.nearest_rotation`). It is written as

1. the nearest listed rotation :math:`L` of the firmware where :math:`Q` is not significantly
   different from it (:mod:`magalign.autopilots.mounting`: the rest :math:`Q L^T` within the
   0.999 quantile of :math:`\chi^2_3` in its own standard errors, from the alignment's
   covariance; without a covariance, within float rounding, 1e-6°); the symmetric factor is then
   recomputed for :math:`L`, :math:`P = \operatorname{sym}(A L^T)` (ArduPilot) or
   :math:`\operatorname{sym}(L^T A)` (PX4), and the small remaining error is stated;
2. else the firmware's custom angles where it has them (ArduPilot's ``COMPASS_ORIENTn`` = 102
   with ``CUST_ROT2_ROLL/PITCH/YAW``, ``AP_CustomRotations``; 101 where the parameters in force
   give 102 to another compass or the board), exactly;
3. else (PX4, which has no custom mounting angles for a magnetometer) the nearest listed
   rotation with the symmetric factor recomputed, and the remaining error of the whole map
   stated in degrees (:func:`map_error_degrees`); refused above
   :data:`APPROXIMATION_LIMIT_DEGREES` unless ``approximate=True``.

An internal ArduPilot compass is rotated by ``AHRS_ORIENTATION``, the whole board's rotation,
not by ``COMPASS_ORIENTn``: its rotation is fixed, and case 3 applies with it.

Units: ArduPilot's parameters are in milligauss, PX4's in gauss
(:func:`magalign.units.scale_between`); a calibration in counts has no physical scale and is
refused, as is one fitted to unit magnitude (an intrinsic fit without ``field``). The
interference is in the calibration's unit per unit of the current (amperes) or of the throttle
(0-1), which the calibration's ``current_name`` tells apart.

Every value is checked against the firmware's bounds (the model's ``violations()``); the first
outside is refused in one line naming it, its value, the bound and why the fit needs such a
value (:class:`ExportError`, a :class:`ValueError`). Finally the firmware model's own affine
map is compared with the one intended: the exported parameters, applied as the firmware's
source applies them, reproduce magalign's correction.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from magalign.autopilots.ardupilot import ArduPilotCompass, BoundViolation
from magalign.autopilots.mounting import Mounting, matrix_covariance, mounting_of
from magalign.autopilots.px4 import PX4Magnetometer
from magalign.autopilots.rotations import CUSTOM, firmware_matrix, listed_rotations
from magalign.calibration.alignment import Alignment
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import option
from magalign.rotation import matrix_to_euler, nearest_rotation
from magalign.units import normalise_unit, scale_between

__all__ = [
    "APPROXIMATION_LIMIT_DEGREES",
    "FIRMWARE_UNITS",
    "INSTANCES",
    "CompassMap",
    "Export",
    "ExportError",
    "compass_map",
    "export_parameters",
    "instance_from_name",
    "map_error_degrees",
]

APPROXIMATION_LIMIT_DEGREES = 1.0
"""The largest error of the whole map, degrees, that an export approximates without
``approximate=True``: a heading error of up to 1°, below what a compass heading is trusted to
in flight (magalign's own consistency check calls 2° worth acting on)."""

FIRMWARE_UNITS = {"ardupilot": "mG", "px4": "G"}
"""The unit of each firmware's compass parameters: ArduPilot milligauss, PX4 gauss."""

INSTANCES = {"ardupilot": (1, 2, 3), "px4": (0, 1, 2, 3)}
"""The compass numbers of each firmware's parameters (``COMPASS_OFS2_X``, ``CAL_MAG1_XOFF``)."""

CUSTOM_CODES = (102, 101)
"""ArduPilot's custom rotations a compass is given, in order of preference:
``ROTATION_CUSTOM_2``, the code ``Compass::init`` gives an old custom compass rotation
(``AP_Compass.cpp``), leaving ``ROTATION_CUSTOM_1`` to the board (``AP_AHRS::init``); then
``ROTATION_CUSTOM_1`` where the parameters in force already give 102 to another compass or the
board. Each code's angles are shared by whatever is set to it."""

_REPLAY_TOLERANCE = 1e-9
"""Relative agreement required between the firmware model's map and the one intended: far
below float32's 6e-8 (what the firmware computes in), far above float64 rounding of a few
3×3 products."""

_NAMES = {"ardupilot": re.compile(r"^compass([1-9])$"), "px4": re.compile(r"^mag([0-9])$")}

_LABELS = {"ardupilot": "ArduPilot", "px4": "PX4"}


class ExportError(ValueError):
    """A calibration that the firmware's parameters cannot hold (one line: what, why, fix)."""


def instance_from_name(firmware: str, name: str | None) -> int | None:
    """The compass number a sensor's name gives: ``compass2`` → 2 (ArduPilot), ``mag1`` → 1 (PX4).

    Returns None for a name that does not follow the firmware's numbering.
    """
    if name is None:
        return None
    match = _NAMES[firmware].match(name)
    return int(match.group(1)) if match else None


@dataclass(frozen=True)
class CompassMap:
    r"""A calibration as the map of a compass's raw readings, :math:`y = A r + b + k c`.

    Attributes
    ----------
    matrix : numpy.ndarray
        :math:`A`, shape ``(3, 3)``, dimensionless.
    offset : numpy.ndarray
        :math:`b`, shape ``(3,)``, in :attr:`unit`.
    interference : numpy.ndarray
        :math:`k`, shape ``(3,)``, in :attr:`unit` per unit of the current (A) or of the
        throttle (0-1); zeros where none was fitted.
    compensation : str or None
        ``"current"`` or ``"throttle"`` where :math:`k` was fitted, else None.
    unit : str
        The calibration's unit.
    sensor_name, reference_name : str or None
        The compass, and the frame its corrected readings are in.
    covariance : numpy.ndarray or None
        Covariance of :math:`A`'s entries row by row, ``(9, 9)``, where the calibration gives
        one for its rotation (an alignment); None otherwise.
    frame : str
        Which frame :math:`y` is in, in words, for the file's comments.
    """

    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    interference: NDArray[np.float64]
    compensation: str | None
    unit: str
    sensor_name: str | None
    reference_name: str | None
    covariance: NDArray[np.float64] | None
    frame: str


def _compensation(current_name: str | None) -> str | None:
    if current_name is None:
        return None
    return "throttle" if "thr" in current_name.casefold() else "current"


def _physical(unit: str) -> str:
    canonical = normalise_unit(unit)
    if canonical == "counts":
        raise ExportError(
            "The calibration is in counts, which have no physical scale, and autopilots take "
            "milligauss (ArduPilot) or gauss (PX4): fit again on readings in a physical unit."
        )
    return canonical


def _unit_magnitude(name: str | None) -> ExportError:
    who = f" of {name}" if name else ""
    return ExportError(
        f"The intrinsic calibration{who} was fitted to unit magnitude (no field), so its "
        f"corrected readings have no physical scale: fit again with {option('field')}."
    )


def compass_map(calibration: Any, *, sensor: str | None = None) -> CompassMap:
    """The map of a compass's raw readings that a calibration describes.

    Parameters
    ----------
    calibration : Intrinsic, Alignment or ArrayCalibration
        The calibration.
    sensor : str, optional
        The compass of an array calibration (required there); for another calibration, its
        sensor's name if given (checked).

    Returns
    -------
    CompassMap

    Raises
    ------
    ExportError
        For counts, a calibration to unit magnitude, an array without ``sensor`` or a sensor
        it does not hold.
    """
    if isinstance(calibration, ArrayCalibration):
        return _array_map(calibration, sensor)
    if (
        isinstance(calibration, (Alignment, Intrinsic))
        and sensor is not None
        and calibration.sensor_name not in (None, sensor)
    ):
        raise ExportError(
            f"The calibration is of {calibration.sensor_name!r}, not {sensor!r}; leave out "
            f"{option('sensor')} or name its sensor."
        )
    if isinstance(calibration, Intrinsic):
        unit = _physical(calibration.unit)
        if calibration.field is None:
            raise _unit_magnitude(calibration.sensor_name)
        compensation = _compensation(calibration.current_name)
        # y = M (r - o - k c): the current's term in the corrected frame is -M k.
        return CompassMap(
            matrix=calibration.matrix.copy(),
            offset=-calibration.matrix @ calibration.offset,
            interference=(
                -calibration.matrix @ calibration.interference
                if compensation is not None
                else np.zeros(3)
            ),
            compensation=compensation,
            unit=unit,
            sensor_name=calibration.sensor_name or sensor,
            reference_name=None,
            covariance=None,
            frame="the compass's own axes (an intrinsic calibration holds no mounting rotation)",
        )
    if isinstance(calibration, Alignment):
        unit = _physical(calibration.unit)
        covariance = matrix_covariance(calibration)
        compensation = _compensation(calibration.current_name)
        return CompassMap(
            matrix=calibration.matrix.copy(),
            offset=calibration.offset.copy(),
            interference=(
                calibration.interference.copy() if compensation is not None else np.zeros(3)
            ),
            compensation=compensation,
            unit=unit,
            sensor_name=calibration.sensor_name or sensor,
            reference_name=calibration.reference_name,
            covariance=covariance,
            frame=_alignment_frame(calibration),
        )
    raise ExportError(
        f"Cannot export a {type(calibration).__name__}: an intrinsic calibration, an alignment "
        "or an array calibration exports."
    )


def _alignment_frame(alignment: Alignment) -> str:
    """The frame an alignment's corrected readings are in, as the export's comments say it."""
    name = alignment.reference_name or "(unnamed)"
    if alignment.reference_kind == "attitude":
        return f"the body frame of the attitude {name} (the vehicle's, if it is the autopilot's)"
    if alignment.reference_kind == "gyroscope":
        return f"the frame of the gyroscope {name} (the IMU's)"
    return f"the frame of the reference {name}, taken as uncorrected"


def _array_map(calibration: ArrayCalibration, sensor: str | None) -> CompassMap:
    if sensor is None:
        raise ExportError(
            f"An array calibration holds {len(calibration.sensors)} compasses "
            f"({', '.join(calibration.sensors)}); choose one with {option('sensor')}."
        )
    if sensor not in calibration.intrinsics:
        raise ExportError(
            f"The array calibration has no compass {sensor!r}; it has "
            f"{', '.join(calibration.sensors)}."
        )
    unit = _physical(calibration.unit)
    intrinsic = calibration.intrinsics[sensor]
    if intrinsic.field is None:
        raise _unit_magnitude(sensor)
    m, o = intrinsic.matrix, intrinsic.offset
    frame = f"the calibrated frame of the array's reference {calibration.reference}"
    if sensor == calibration.reference:
        return CompassMap(m.copy(), -m @ o, np.zeros(3), None, unit, sensor, None, None, frame)
    alignment = calibration.alignments[sensor]
    a = alignment.matrix
    covariance = matrix_covariance(alignment)
    if covariance is not None:
        # vec(A M) = (I ⊗ Mᵀ) vec(A), rows stacked: the intrinsic matrix taken as exact.
        lift = np.kron(np.eye(3), m.T)
        covariance = lift @ covariance @ lift.T
    compensation = _compensation(alignment.current_name)
    # The alignment was fitted on calibrated readings, in the array's unit.
    return CompassMap(
        matrix=a @ m,
        offset=alignment.offset_in(unit) - a @ m @ o,
        interference=(alignment.interference_in(unit) if compensation is not None else np.zeros(3)),
        compensation=compensation,
        unit=unit,
        sensor_name=sensor,
        reference_name=calibration.reference,
        covariance=covariance,
        frame=frame,
    )


def map_error_degrees(intended: NDArray[np.float64], written: NDArray[np.float64]) -> float:
    r"""The largest angle between two linear maps' outputs over every field direction, degrees.

    The angle between :math:`A v` and :math:`A' v` is that between :math:`d` and
    :math:`E d` for :math:`d = A v`, :math:`E = A' A^{-1}`. Its maximum over directions is
    searched on 2000 directions spread evenly over the sphere (a Fibonacci lattice, about 4.5°
    apart), then refined from the best of them by Nelder-Mead over the two angles of the
    direction, to a relative 1e-8.

    Both firmwares' offsets keep the raw reading of a zero field (module docstring), so the
    whole affine map's error in direction is this, with :math:`v` the raw reading less that of
    a zero field.

    Parameters
    ----------
    intended, written : numpy.ndarray
        Shape ``(3, 3)``: the calibration's :math:`A` and the exported :math:`A'`.

    Returns
    -------
    float
        Degrees; 0 for equal maps (to rounding).
    """
    relative = written @ np.linalg.inv(intended)

    def angle(directions: NDArray[np.float64]) -> NDArray[np.float64]:
        mapped = directions @ relative.T
        cosine = np.sum(mapped * directions, axis=-1)
        sine = np.linalg.norm(np.cross(directions, mapped), axis=-1)
        return np.asarray(np.arctan2(sine, cosine), dtype=np.float64)

    directions = _fibonacci(2000)
    angles = angle(directions)
    best = directions[int(np.argmax(angles))]
    start = np.array([math.acos(max(-1.0, min(1.0, best[2]))), math.atan2(best[1], best[0])])

    def negative(point: NDArray[np.float64]) -> float:
        polar, azimuth = point
        d = np.array(
            [
                math.sin(polar) * math.cos(azimuth),
                math.sin(polar) * math.sin(azimuth),
                math.cos(polar),
            ]
        )
        return -float(angle(d[None, :])[0])

    refined = minimize(negative, start, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 0})
    return float(np.degrees(max(float(np.max(angles)), -float(refined.fun))))


def _fibonacci(n: int) -> NDArray[np.float64]:
    index = np.arange(n) + 0.5
    z = 1.0 - 2.0 * index / n
    azimuth = math.pi * (1.0 + math.sqrt(5.0)) * index
    radius = np.sqrt(1.0 - z * z)
    return np.column_stack([radius * np.cos(azimuth), radius * np.sin(azimuth), z])


def _symmetric(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray((matrix + matrix.T) / 2.0, dtype=np.float64)


@dataclass(frozen=True)
class Export:
    """A calibration as one compass's parameters of one firmware.

    Attributes
    ----------
    firmware : str
        ``"ardupilot"`` or ``"px4"``.
    instance : int
        The compass's number in the firmware's parameters.
    parameters : dict of str to float
        The values to write, by the firmware's names, in the firmware's units.
    comments : tuple of str
        What was fitted, from what, in which frame, and any approximation: for the file.
    rotation : str
        The rotation written, in words (a listed one's name and code, or the custom angles).
    approximation_degrees : float
        The largest angle between the firmware's corrected reading and magalign's over every
        field direction (:func:`map_error_degrees`), degrees; 0 where the map is exact.
    mounting : Mounting or None
        The mounting verdict (:mod:`magalign.autopilots.mounting`) where the map has a
        rotation to speak of (an alignment), else None.
    compass : object
        The firmware model with these parameters (:class:`ArduPilotCompass` or
        :class:`PX4Magnetometer`), which replays the firmware on raw readings in its unit:
        ``correct(raw, current=amperes)`` (ArduPilot), ``correct(raw, power=kiloamperes)``
        (PX4), or ``throttle=`` / ``power=`` the throttle 0-1.
    mounting_note : str or None
        What the verdict is measured against, where that is not a calibrated frame: a linear
        or affine alignment to a reference taken as uncorrected carries the reference's own
        soft iron in its rotation part; composed with the reference's parameters in force,
        the error is the fit's alone (None otherwise).
    caveats : tuple of str
        What the parameters assume of settings they do not write (an ArduPilot compass set
        external, for its COMPASS_ORIENTn to act), where the parameters in force were not
        given; also in :attr:`comments`.
    """

    firmware: str
    instance: int
    parameters: dict[str, float]
    comments: tuple[str, ...]
    rotation: str
    approximation_degrees: float
    mounting: Mounting | None
    compass: Any
    mounting_note: str | None = None
    caveats: tuple[str, ...] = ()


def _firmware(firmware: str) -> str:
    name = str(firmware).strip().lower()
    if name not in FIRMWARE_UNITS:
        raise ExportError(
            f"Unknown firmware {firmware!r}; {option('firmware')} is 'ardupilot' or 'px4'."
        )
    return name


def _instance(firmware: str, instance: int | None, name: str | None) -> int:
    valid = INSTANCES[firmware]
    listed = ", ".join(str(number) for number in valid)
    if instance is None:
        instance = instance_from_name(firmware, name)
        if instance is None:
            raise ExportError(
                f"Which compass is this in {_LABELS[firmware]}'s parameters? Its name "
                f"{name!r} does not say; give {option('instance')} ({listed})."
            )
        if instance not in valid:
            raise ExportError(
                f"{name!r} would be compass number {instance}, but {_LABELS[firmware]} numbers "
                f"its compasses {listed}; give {option('instance')}."
            )
        return instance
    if isinstance(instance, bool) or not isinstance(instance, (int, np.integer)):
        raise ExportError(f"Expected {option('instance')} to be a whole number, got {instance!r}.")
    if int(instance) not in valid:
        raise ExportError(
            f"{_LABELS[firmware]} numbers its compasses {listed}; got "
            f"{option('instance', str(instance))}."
        )
    return int(instance)


def _compose(
    target: CompassMap,
    firmware: str,
    parameters: Mapping[str, float],
) -> CompassMap:
    """The map followed by the reference's own correction in force (module docstring)."""
    reference = instance_from_name(firmware, target.reference_name)
    if reference is None or reference not in INSTANCES[firmware]:
        # Not one of the firmware's compasses (the body frame itself, say): nothing to compose.
        numbering = "compass1 … compass3" if firmware == "ardupilot" else "mag0 … mag3"
        return replace(
            target,
            frame=f"{target.frame} (not one of {_LABELS[firmware]}'s compasses, {numbering}, "
            "so no parameters of it are composed)",
        )
    model = _model_class(firmware).from_parameters(parameters, reference)
    a_r, b_r, k_r = model.affine()
    kind = _model_compensation(firmware, model)
    factor = scale_between(FIRMWARE_UNITS[firmware], target.unit)
    compensation = target.compensation
    if kind is not None and np.any(k_r):
        if compensation is not None and compensation != kind:
            raise ExportError(
                f"The reference's parameters compensate by {kind}, the calibration by "
                f"{compensation}: the firmware takes one kind for every compass."
            )
        compensation = kind
    covariance = None
    if target.covariance is not None:
        lift = np.kron(a_r, np.eye(3))  # vec(A_r H) = (A_r ⊗ I) vec(H), rows stacked
        covariance = lift @ target.covariance @ lift.T
    return replace(
        target,
        matrix=a_r @ target.matrix,
        offset=a_r @ target.offset + b_r * factor,
        interference=a_r @ target.interference + _compensation_per_ampere(firmware, model) * factor,
        compensation=compensation,
        covariance=covariance,
        frame=f"the body frame, through the reference {target.reference_name}'s own "
        "parameters in force (composed)",
    )


def _turned(target: CompassMap, rotation: NDArray[np.float64], words: str) -> CompassMap:
    """The map followed by a rotation in force, ``R (A r + b + k c)``: its frame the body's.

    An intrinsic calibration (and an array, in its reference's axes) holds no mounting
    rotation; keeping the one in force makes :math:`A = R M`, whose symmetric factor
    :math:`R M R^T` (ArduPilot) or :math:`M` (PX4) is exact with the same rotation.
    """
    if np.allclose(rotation, np.eye(3), rtol=0, atol=1e-12):
        return target
    covariance = None
    if target.covariance is not None:
        lift = np.kron(rotation, np.eye(3))  # vec(R A) = (R ⊗ I) vec(A), rows stacked
        covariance = lift @ target.covariance @ lift.T
    return replace(
        target,
        matrix=rotation @ target.matrix,
        offset=rotation @ target.offset,
        interference=rotation @ target.interference,
        covariance=covariance,
        frame=f"{target.frame}, turned into the body frame by {words}",
    )


def _array_turned(
    target: CompassMap,
    calibration: ArrayCalibration,
    firmware: str,
    parameters: Mapping[str, float] | None,
) -> CompassMap:
    """An array's map turned by its reference compass's mounting rotation in force."""
    reference = instance_from_name(firmware, calibration.reference)
    if parameters is None or reference is None or reference not in INSTANCES[firmware]:
        return target
    model = _own_model(firmware, reference, parameters)
    words = f"the mounting rotation in force of the array's reference {calibration.reference}"
    return _turned(target, model.mounting, words)


def _model_class(firmware: str) -> Any:
    return ArduPilotCompass if firmware == "ardupilot" else PX4Magnetometer


def _model_compensation(firmware: str, model: Any) -> str | None:
    if firmware == "ardupilot":
        return {1: "throttle", 2: "current"}.get(int(model.motor_type))
    return {1: "throttle", 2: "current", 3: "current"}.get(int(model.compensation_type))


def _compensation_per_ampere(firmware: str, model: Any) -> NDArray[np.float64]:
    """A firmware model's interference term per ampere (or per unit throttle).

    PX4's ``UpdatePower`` gives the current in kA (``current_a * 0.001``), ArduPilot takes A.
    """
    _, _, k = model.affine()
    if firmware == "px4" and _model_compensation(firmware, model) == "current":
        return np.asarray(k / 1000.0, dtype=np.float64)
    return np.asarray(k, dtype=np.float64)


def _rotation_text(firmware: str, code: int | None, euler: tuple[float, float, float]) -> str:
    roll, pitch, yaw = euler
    angles = f"roll {roll:.4f}°, pitch {pitch:.4f}°, yaw {yaw:.4f}°"
    if code is None:
        return f"custom: {angles}"
    name = next(item.name for item in listed_rotations(firmware) if item.code == code)
    return f"{name} (code {code})"


def export_parameters(
    calibration: Any,
    *,
    firmware: str,
    instance: int | None = None,
    sensor: str | None = None,
    reference_parameters: Mapping[str, float] | None = None,
    approximate: bool = False,
) -> Export:
    """A calibration of one compass as a firmware's parameters (module docstring).

    Parameters
    ----------
    calibration : Intrinsic, Alignment or ArrayCalibration
        The calibration (an array's compass chosen by ``sensor``).
    firmware : {"ardupilot", "px4"}
        Whose parameters.
    instance : int, optional
        The compass's number: ArduPilot 1-3, PX4 0-3. Default: from the sensor's name
        (``compass2`` → 2, ``mag1`` → 1).
    sensor : str, optional
        The compass of an array calibration.
    reference_parameters : mapping of str to float, optional
        The parameters in force (a parameter file's, a log's): an alignment is composed with
        its reference's correction, and this compass's own ``COMPASS_EXTERNn`` and
        ``AHRS_ORIENTATION`` (ArduPilot) or ``CAL_MAGn_ROT`` (PX4, -1 internal) say how the
        firmware rotates it. Default: the reference uncorrected, the compass external.
    approximate : bool, optional
        Accept a rotation the firmware cannot hold, approximated by its nearest listed one
        with an error above :data:`APPROXIMATION_LIMIT_DEGREES` (default False: refused).

    Returns
    -------
    Export

    Raises
    ------
    ExportError
        A :class:`ValueError`, in one line: an unknown firmware, an instance out of range,
        a calibration in counts or to unit magnitude, a reflection, a rotation the firmware
        cannot hold (without ``approximate``), a value outside the firmware's bounds.
    """
    firmware = _firmware(firmware)
    target = compass_map(calibration, sensor=sensor)
    number = _instance(firmware, instance, target.sensor_name)
    comments = [_origin(calibration, target)]
    own = _own_model(firmware, number, reference_parameters)
    if reference_parameters is not None and isinstance(calibration, Alignment):
        target = _compose(target, firmware, reference_parameters)
    elif isinstance(calibration, Intrinsic):
        target = _turned(target, own.mounting, "this compass's mounting rotation in force")
    elif isinstance(calibration, ArrayCalibration):
        target = _array_turned(target, calibration, firmware, reference_parameters)
    comments.append(f"Corrected readings are in {target.frame}.")
    scale = scale_between(target.unit, FIRMWARE_UNITS[firmware])
    a = target.matrix
    b = target.offset * scale
    k = target.interference * scale
    determinant = float(np.linalg.det(a))
    if not determinant > 0:
        raise ExportError(
            f"The calibration's matrix has determinant {determinant:.3g}: it reverses an axis "
            "of the compass (a reflection), which no mounting rotation undoes; check the "
            "readings' axis signs."
        )
    mounting = None
    if target.covariance is not None or isinstance(calibration, Alignment):
        mounting = mounting_of(
            a,
            listed_rotations(firmware),
            firmware=firmware,
            covariance=target.covariance,
            sensor_name=target.sensor_name,
        )
    build = _ardupilot if firmware == "ardupilot" else _px4
    compass, written, rotation, notes = build(own, a, b, k, target, mounting, reference_parameters)
    error = map_error_degrees(a, written)
    comments.extend(notes)
    if error > APPROXIMATION_LIMIT_DEGREES and not approximate:
        raise ExportError(
            f"{_LABELS[firmware]} cannot hold this rotation: the nearest it can, {rotation}, "
            f"leaves an error of {error:.2f}° (above {APPROXIMATION_LIMIT_DEGREES:g}°); accept "
            f"it with {_approximate_option()}."
        )
    if error > 1e-6:
        comments.append(
            f"The rotation is approximated by {rotation}: the firmware's corrected reading "
            f"differs from magalign's by up to {error:.3f}° in direction."
        )
    _check_bounds(compass, firmware, target)
    # Both firmwares' offsets keep the raw reading of a zero field: b' = A' A⁻¹ b.
    _replay(
        compass,
        written,
        written @ np.linalg.solve(a, b),
        _compensation_per_ampere(firmware, compass),
        k,
    )
    parameters = _written_parameters(firmware, compass, target)
    if target.compensation is not None:
        comments.append(
            f"Interference compensated by {target.compensation} "
            f"({'per ampere' if target.compensation == 'current' else 'at full throttle'}); "
            "the compensation type is one setting for every compass."
        )
    caveats: list[str] = []
    turned_by_orientation = isinstance(compass, ArduPilotCompass) and compass.orientation != 0
    external = compass.names()["external"] if isinstance(compass, ArduPilotCompass) else ""
    if turned_by_orientation and external not in (reference_parameters or {}):
        # rotate_field: an internal compass turns with AHRS_ORIENTATION, never COMPASS_ORIENTn.
        caveats.append(
            f"Assumes compass{number} is set external ({external} 1, or 2 to keep it so): "
            f"ArduPilot turns an internal compass with AHRS_ORIENTATION alone and ignores "
            f"{compass.names()['orientation']}; the parameters in force "
            f"({option('reference_parameters')}) say which it is."
        )
    given = option("reference_parameters")
    if isinstance(calibration, Intrinsic) and reference_parameters is None:
        # An intrinsic calibration holds no mounting: the rotation in force is kept, and
        # without the parameters in force the only one known is none.
        rotation_name = compass.names()["orientation" if firmware == "ardupilot" else "rotation"]
        caveats.append(
            f"Writes {rotation_name} = {_rotation_value(compass)}, the mounting in force being "
            "unknown: right for a compass mounted straight; otherwise give the parameters in "
            f"force ({given}), so that its mounting is kept."
        )
    elif isinstance(calibration, ArrayCalibration) and reference_parameters is None:
        caveats.append(
            f"Takes the array's reference {calibration.reference} as mounted straight (its "
            f"axes the vehicle's), its mounting in force being unknown; otherwise give the "
            f"parameters in force ({given}), so that the corrected readings are the vehicle's."
        )
    note = None
    raw_reference = reference_parameters is None and isinstance(calibration, Alignment)
    if mounting is not None and isinstance(calibration, Alignment) and not raw_reference:
        note = (
            "its error is this fit's alone: the reference's parameters in force are taken as exact"
        )
    elif mounting is not None and raw_reference and calibration.model != "rotation":
        # H = D_ref Rᵀ_ref R D⁻¹: its polar factor is the mounting only where D_ref = 1.
        reference = calibration.reference_name or "the reference"
        given = option("reference_parameters")
        note = (
            f"measured against {reference}'s readings as fitted, uncorrected: its own soft iron "
            f"is in this rotation; give its calibration in force ({given}) or fit the array, "
            "for the mounting alone"
        )
    if note is not None:
        comments.append(f"About the mounting verdict: {note}.")
    return Export(
        firmware=firmware,
        instance=number,
        parameters=parameters,
        comments=(*comments, *caveats),
        rotation=rotation,
        approximation_degrees=error if error > 1e-6 else 0.0,
        mounting=mounting,
        compass=compass,
        mounting_note=note,
        caveats=tuple(caveats),
    )


def _rotation_value(compass: ArduPilotCompass | PX4Magnetometer) -> int:
    """The rotation code a compass's parameters write (COMPASS_ORIENTn or CAL_MAGn_ROT)."""
    if isinstance(compass, ArduPilotCompass):
        return compass.orientation
    return compass.rotation


def _approximate_option() -> str:
    """``approximate=True`` from Python, ``--approximate`` (a switch) from the command line."""
    return option("approximate", "True").removesuffix(" True")


def _origin(calibration: Any, target: CompassMap) -> str:
    kind = type(calibration).__name__
    who = target.sensor_name or "the compass"
    if isinstance(calibration, Alignment):
        return (
            f"magalign {kind} ({calibration.model}, {calibration.method}) of {who} to "
            f"{target.reference_name or 'its reference'}, {calibration.n_samples} samples, "
            f"in {calibration.unit}."
        )
    if isinstance(calibration, Intrinsic):
        return (
            f"magalign {kind} ({calibration.model}) of {who}, {calibration.n_samples} readings, "
            f"in {calibration.unit}, to a field of {calibration.field:g} {calibration.unit}."
        )
    return f"magalign {kind} of {who} in the array of reference {target.reference_name}."


def _own_model(firmware: str, number: int, parameters: Mapping[str, float] | None) -> Any:
    """The compass's model as the parameters in force set it (its rotation's kind), or new.

    A new one is external (its own mounting rotation written): ArduPilot's default, and PX4's
    CAL_MAGn_ROT = 0 rather than -1 (internal, turned with the board).
    """
    if firmware == "ardupilot":
        if parameters is None:
            return ArduPilotCompass(instance=number)
        return ArduPilotCompass.from_parameters(parameters, number)
    if parameters is None:
        return PX4Magnetometer(index=number, rotation=0)
    return PX4Magnetometer.from_parameters(parameters, number)


def _listed_or_custom(
    firmware: str, mounting: Mounting | None, q: NDArray[np.float64]
) -> tuple[int | None, NDArray[np.float64]]:
    """The code and matrix to write.

    The listed rotation where within tolerance, else custom (code None) where the firmware has
    it, else the listed one (an approximation).
    """
    if mounting is None:
        mounting = mounting_of(q, listed_rotations(firmware), firmware=firmware)
    listed = mounting.listed
    if not mounting.significant or not CUSTOM[firmware]:
        return listed.code, listed.matrix
    return None, q


def _custom_euler(q: NDArray[np.float64]) -> tuple[tuple[float, float, float], NDArray[np.float64]]:
    """Roll, pitch, yaw (degrees) of ``q`` in the firmware's 321 convention, and their matrix."""
    yaw, pitch, roll = np.rad2deg(matrix_to_euler(q))
    euler = (float(roll), float(pitch), float(yaw))
    return euler, firmware_matrix(*euler)


def _free_custom_code(instance: int, in_force: Mapping[str, float] | None) -> int | None:
    """The custom rotation code no other compass (nor the board) uses in the parameters."""
    used: dict[int, str] = {}
    for other in INSTANCES["ardupilot"]:
        name = "COMPASS_ORIENT" + ("" if other == 1 else str(other))
        if other != instance and in_force is not None and name in in_force:
            used.setdefault(int(in_force[name]), name)
    if in_force is not None and "AHRS_ORIENTATION" in in_force:
        used.setdefault(int(in_force["AHRS_ORIENTATION"]), "AHRS_ORIENTATION")
    for code in CUSTOM_CODES:
        if code not in used:
            return code
    return None


def _ardupilot(
    own: ArduPilotCompass,
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    k: NDArray[np.float64],
    target: CompassMap,
    mounting: Mounting | None,
    in_force: Mapping[str, float] | None,
) -> tuple[ArduPilotCompass, NDArray[np.float64], str, list[str]]:
    """ArduPilot's parameters: A = W R (left polar), offsets R A⁻¹ b, motor k."""
    notes: list[str] = []
    q = nearest_rotation(a)
    custom: tuple[float, float, float] | None = None
    if own.external:
        code, rotation = _listed_or_custom("ardupilot", mounting, q)
        if code is None:
            code = _free_custom_code(own.instance, in_force)
            if code is None:
                # Both custom rotations belong to others: the nearest listed one, approximated.
                found = mounting_of(q, listed_rotations("ardupilot"), firmware="ardupilot")
                code, rotation = found.listed.code, found.listed.matrix
                notes.append(
                    "Both of ArduPilot's custom rotations (101, 102) are used by another "
                    "compass or the board in the parameters in force: the nearest listed "
                    "rotation is written instead."
                )
            else:
                custom, rotation = _custom_euler(q)
                n = code - 100
                notes.append(
                    f"COMPASS_ORIENT{own.instance} = {code} (ROTATION_CUSTOM_{n}) takes the "
                    f"custom roll, pitch and yaw of CUST_ROT{n}_*; anything else set to {code} "
                    "shares them."
                )
        orientation, board = code, own.board_orientation
        text = _rotation_text("ardupilot", None if custom else code, custom or (0, 0, 0))
    else:
        # An internal compass turns with the board (AHRS_ORIENTATION): its rotation is fixed.
        orientation, board = own.orientation, own.board_orientation
        rotation = own.mounting
        text = f"AHRS_ORIENTATION = {board} (the compass is internal)"
        notes.append(
            f"compass{own.instance} is internal: the firmware rotates it by AHRS_ORIENTATION, "
            "the board's rotation, which this export leaves as it is."
        )
    w = _symmetric(a @ rotation.T)
    written = w @ rotation
    offsets = rotation @ np.linalg.solve(a, b)
    compass = replace(
        own,
        offsets=offsets,
        diagonals=np.diag(w).copy(),
        offdiagonals=np.array([w[0, 1], w[0, 2], w[1, 2]]),
        scale=1.0,
        orientation=int(orientation),
        custom_euler=custom,
        motor=k.copy(),
        motor_type={None: 0, "throttle": 1, "current": 2}[target.compensation],
        board_orientation=int(board),
    )
    return compass, written, text, notes


def _px4(
    own: PX4Magnetometer,
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    k: NDArray[np.float64],
    target: CompassMap,
    mounting: Mounting | None,
    in_force: Mapping[str, float] | None,
) -> tuple[PX4Magnetometer, NDArray[np.float64], str, list[str]]:
    """PX4's parameters: A = R S (right polar), offsets −A⁻¹ b, compensation (R S)⁻¹ k."""
    notes: list[str] = []
    # Magnetometer::set_rotation: the board's level adjustment, then CAL_MAGn_ROT.
    level = firmware_matrix(*own.board_offsets)
    if own.internal:
        rotation = own.mounting
        code = -1
        text = f"SENS_BOARD_ROT = {own.board_rotation} (the magnetometer is internal)"
        notes.append(
            f"mag{own.index} is internal (CAL_MAG{own.index}_ROT = -1): PX4 rotates it by "
            "SENS_BOARD_ROT, the board's rotation, which this export leaves as it is."
        )
    else:
        if mounting is not None and np.any(own.board_offsets):
            mounting = mounting_of(level.T @ a, listed_rotations("px4"), firmware="px4")
        listed_code, listed = _listed_or_custom("px4", mounting, level.T @ nearest_rotation(a))
        code = int(listed_code) if listed_code is not None else 0
        rotation = level @ listed
        text = _rotation_text("px4", code, (0, 0, 0))
    s = _symmetric(rotation.T @ a)
    written = rotation @ s
    # UpdatePower gives the current in kA: the coefficient per kA is 1000 times that per A.
    per_power = k * (1000.0 if target.compensation == "current" else 1.0)
    compass = replace(
        own,
        offsets=np.asarray(-np.linalg.solve(a, b), dtype=np.float64),
        scales=np.diag(s).copy(),
        offdiagonals=np.array([s[0, 1], s[0, 2], s[1, 2]]),
        rotation=code,
        compensation=np.asarray(np.linalg.solve(written, per_power), dtype=np.float64),
        compensation_type={None: 0, "throttle": 1, "current": 2}[target.compensation],
    )
    return compass, written, text, notes


_WHY = (
    ("OFS", "the fit puts {who}'s zero-field reading {value:.4g} {unit} from zero: a magnet or "
     "steel next to the compass, or readings in the wrong unit"),
    ("XOFF|YOFF|ZOFF", "the fit puts {who}'s zero-field reading {value:.4g} {unit} from zero: a "
     "magnet or steel next to the compass, or readings in the wrong unit"),
    ("DIA|SCALE", "the fit scales {who}'s {axis} axis by {value:.4g}, which suggests the wrong "
     "unit or a fit to another field's magnitude"),
    ("ODIAG|ODI", "the fit couples {who}'s axes by {value:.4g}: strong soft iron next to the "
     "compass, or a recording that did not determine the fit"),
    ("MOT|COMP", "the fit's interference is {value:.4g} {unit} per unit of the {what}: check the "
     "current's unit (amperes) and that it is the motors' current"),
)  # fmt: skip


def _check_bounds(compass: Any, firmware: str, target: CompassMap) -> None:
    found: list[BoundViolation] = list(compass.violations())
    if not found:
        return
    first = found[0]
    name = first.parameter
    axis = name[-1].lower() if name[-1] in "XYZ" else "every"
    for pattern, why in _WHY:
        if re.search(pattern, name):
            reason = why.format(
                who=target.sensor_name or "the compass",
                axis=axis,
                value=first.value,
                unit=FIRMWARE_UNITS[firmware],
                what=target.compensation or "current",
            )
            break
    else:  # pragma: no cover - every bounded parameter has a reason above
        reason = first.consequence
    raise ExportError(
        f"{name} = {first.value:.4g} is outside {_LABELS[firmware]}'s {first.bound} "
        f"({first.source}): {reason}."
    )


def _replay(
    compass: Any,
    written: NDArray[np.float64],
    b: NDArray[np.float64],
    k_model: NDArray[np.float64],
    k: NDArray[np.float64],
) -> None:
    """The firmware model's own map is the one intended (else a bug: not the user's input)."""
    a_model, b_model, _ = compass.affine()
    scale = max(float(np.linalg.norm(b)), 1.0)
    if not (
        np.allclose(a_model, written, rtol=0, atol=_REPLAY_TOLERANCE)
        and np.allclose(b_model, b, rtol=0, atol=_REPLAY_TOLERANCE * scale)
        and np.allclose(k_model, k, rtol=0, atol=_REPLAY_TOLERANCE * max(scale, 1.0))
    ):
        raise RuntimeError(
            "The firmware model's correction differs from the exported map: a bug in the export."
        )


def _written_parameters(firmware: str, compass: Any, target: CompassMap) -> dict[str, float]:
    """The calibration's parameters only: not the device id, not the board's rotation."""
    values = dict(compass.parameters())
    names = compass.names()
    drop = {names["device_id"]}
    if firmware == "ardupilot":
        drop |= {names["board_orientation"], names["external"]}
        if not compass.external:
            drop.add(names["orientation"])
        if target.compensation is None:
            drop.add(names["motor_type"])
    else:
        drop |= {names["board_rotation"], names["priority"]}
        drop |= {names[f"board_offsets_{axis}"] for axis in "xyz"}
        if compass.internal:
            drop.add(names["rotation"])
        if target.compensation is None:
            drop.add(names["compensation_type"])
    return {name: value for name, value in values.items() if name not in drop}
