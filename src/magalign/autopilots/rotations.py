r"""Each firmware's list of mounting rotations, and how it rotates a vector by one.

Both firmwares name a rotation by roll, pitch and yaw in degrees and rotate a vector ``v`` as

.. math::

    v' = R_z(\psi)\, R_y(\theta)\, R_x(\phi)\, v,

the 321 (yaw, pitch, roll) convention of ArduPilot's ``Matrix3<T>::from_euler``
(``libraries/AP_Math/matrix3.cpp``) and of PX4's ``matrix::Dcm<Type>(const Euler<Type> &)``
(``src/lib/matrix/matrix/Dcm.hpp``): roll first, about x, then pitch about y, then yaw about z,
all about the fixed axes. It is :func:`magalign.rotation.euler_to_matrix` with its angles in the
order yaw, pitch, roll, and scipy's ``Rotation.from_euler("xyz", [roll, pitch, yaw])``.

Sources
-------
- ArduPilot: ``libraries/AP_Math/rotations.h`` (``enum Rotation``, codes 0-43 and the custom
  codes 100-102) and ``libraries/AP_Math/vector3.cpp`` (``Vector3<T>::rotate``, one explicit
  case per code). Every case is the 321 product of the angles in its name, except
  ``ROTATION_ROLL_90_PITCH_68_YAW_293`` (38), an explicit matrix of a rotation the header
  describes as "roll 90, pitch 68.8, yaw 293.3"; its matrix here is the explicit one.
  ``ROTATION_PITCH_7`` (41) uses ``sin 7°`` and ``cos 7°`` written out. The compass's
  ``COMPASS_ORIENTn`` documents 0-40, 42, 43 and 100-102 (``AP_Compass.cpp``); 41 is accepted
  by ``Vector3<T>::rotate`` all the same and is listed here.
- PX4: ``src/lib/conversion/rotation.h`` (``enum Rotation`` and ``rot_lookup[]``, 0-47) and
  ``rotation.cpp`` (``get_rot_matrix``: ``Dcmf{Eulerf{roll, pitch, yaw}}`` of the table's whole
  degrees). ``CAL_MAGn_ROT`` takes these codes, ``-1`` for an internal magnetometer
  (``src/lib/sensor_calibration/Magnetometer.cpp``, ``ParametersUpdate``).

Codes 0-37, 39 and 40 are the same rotation in both firmwares. Code 38 is not: PX4 builds it
from the whole degrees (90, 68, 293) of its table, ArduPilot uses the matrix of
(90, 68.8, 293.3); the two differ by about 0.8°. Codes from 41 on mean different rotations
(ArduPilot 41 is pitch 7°, PX4 41 is roll 270° yaw 180°).

The firmwares compute in single precision; the matrices here are the exact values the firmware
rounds (0, ±1, ±√½ and the written-out constants), so a firmware's rotated vector agrees with
``matrix @ v`` to about 1e-7 relative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign.errors import option
from magalign.rotation import nearest_rotation

__all__ = [
    "CUSTOM",
    "FIRMWARES",
    "CustomRotation",
    "ListedRotation",
    "firmware_matrix",
    "listed_rotation",
    "listed_rotations",
    "nearest_listed",
    "rotation_angle",
]

FIRMWARES = ("ardupilot", "px4")
"""The firmwares modelled here, by the names every function of this package takes."""

# Entries of an exact listed matrix: the 321 product of multiples of 45° has only these, up to
# rounding of order 1e-16; snapping them makes the matrices exact.
_EXACT_ENTRIES = (0.0, 1.0, -1.0, 0.5, -0.5, math.sqrt(0.5), -math.sqrt(0.5))
_SNAP = 1e-12

# ArduPilot's ROTATION_ROLL_90_PITCH_68_YAW_293, written out in Vector3<T>::rotate
# (libraries/AP_Math/vector3.cpp) as the rows of the matrix it multiplies by.
_ARDUPILOT_38 = (
    (0.14303897231223747232853327204793, 0.36877648650320382639478111741482,
     -0.91844638134308709265241077446262),
    (-0.33213277779664740485543461545603, -0.85628942146641884303193137384369,
     -0.39554550256296522325882847326284),
    (-0.93232380121551217122544130688766, 0.36162457008209242248497616856184,
     0.00000000000000002214311861220361),
)  # fmt: skip

# ArduPilot enum Rotation (libraries/AP_Math/rotations.h): code, name, roll, pitch, yaw.
_ARDUPILOT = (
    (0, "ROTATION_NONE", 0, 0, 0),
    (1, "ROTATION_YAW_45", 0, 0, 45),
    (2, "ROTATION_YAW_90", 0, 0, 90),
    (3, "ROTATION_YAW_135", 0, 0, 135),
    (4, "ROTATION_YAW_180", 0, 0, 180),
    (5, "ROTATION_YAW_225", 0, 0, 225),
    (6, "ROTATION_YAW_270", 0, 0, 270),
    (7, "ROTATION_YAW_315", 0, 0, 315),
    (8, "ROTATION_ROLL_180", 180, 0, 0),
    (9, "ROTATION_ROLL_180_YAW_45", 180, 0, 45),
    (10, "ROTATION_ROLL_180_YAW_90", 180, 0, 90),
    (11, "ROTATION_ROLL_180_YAW_135", 180, 0, 135),
    (12, "ROTATION_PITCH_180", 0, 180, 0),
    (13, "ROTATION_ROLL_180_YAW_225", 180, 0, 225),
    (14, "ROTATION_ROLL_180_YAW_270", 180, 0, 270),
    (15, "ROTATION_ROLL_180_YAW_315", 180, 0, 315),
    (16, "ROTATION_ROLL_90", 90, 0, 0),
    (17, "ROTATION_ROLL_90_YAW_45", 90, 0, 45),
    (18, "ROTATION_ROLL_90_YAW_90", 90, 0, 90),
    (19, "ROTATION_ROLL_90_YAW_135", 90, 0, 135),
    (20, "ROTATION_ROLL_270", 270, 0, 0),
    (21, "ROTATION_ROLL_270_YAW_45", 270, 0, 45),
    (22, "ROTATION_ROLL_270_YAW_90", 270, 0, 90),
    (23, "ROTATION_ROLL_270_YAW_135", 270, 0, 135),
    (24, "ROTATION_PITCH_90", 0, 90, 0),
    (25, "ROTATION_PITCH_270", 0, 270, 0),
    (26, "ROTATION_PITCH_180_YAW_90", 0, 180, 90),
    (27, "ROTATION_PITCH_180_YAW_270", 0, 180, 270),
    (28, "ROTATION_ROLL_90_PITCH_90", 90, 90, 0),
    (29, "ROTATION_ROLL_180_PITCH_90", 180, 90, 0),
    (30, "ROTATION_ROLL_270_PITCH_90", 270, 90, 0),
    (31, "ROTATION_ROLL_90_PITCH_180", 90, 180, 0),
    (32, "ROTATION_ROLL_270_PITCH_180", 270, 180, 0),
    (33, "ROTATION_ROLL_90_PITCH_270", 90, 270, 0),
    (34, "ROTATION_ROLL_180_PITCH_270", 180, 270, 0),
    (35, "ROTATION_ROLL_270_PITCH_270", 270, 270, 0),
    (36, "ROTATION_ROLL_90_PITCH_180_YAW_90", 90, 180, 90),
    (37, "ROTATION_ROLL_90_YAW_270", 90, 0, 270),
    (38, "ROTATION_ROLL_90_PITCH_68_YAW_293", 90, 68.8, 293.3),
    (39, "ROTATION_PITCH_315", 0, 315, 0),
    (40, "ROTATION_ROLL_90_PITCH_315", 90, 315, 0),
    (41, "ROTATION_PITCH_7", 0, 7, 0),
    (42, "ROTATION_ROLL_45", 45, 0, 0),
    (43, "ROTATION_ROLL_315", 315, 0, 0),
)

# PX4 enum Rotation and rot_lookup[] (src/lib/conversion/rotation.h): code, name, roll, pitch,
# yaw, the table's whole degrees.
_PX4 = (
    *(entry for entry in _ARDUPILOT[:38]),
    (38, "ROTATION_ROLL_90_PITCH_68_YAW_293", 90, 68, 293),
    _ARDUPILOT[39],
    _ARDUPILOT[40],
    (41, "ROTATION_ROLL_270_YAW_180", 270, 0, 180),
    (42, "ROTATION_ROLL_270_YAW_270", 270, 0, 270),
    (43, "ROTATION_PITCH_90_YAW_180", 0, 90, 180),
    (44, "ROTATION_PITCH_9_YAW_180", 0, 9, 180),
    (45, "ROTATION_PITCH_45", 0, 45, 0),
    (46, "ROTATION_ROLL_270_YAW_225", 270, 0, 225),
    (47, "ROTATION_ROLL_270_YAW_315", 270, 0, 315),
)


def _firmware_name(firmware: str) -> str:
    name = str(firmware).strip().lower()
    if name not in FIRMWARES:
        raise ValueError(
            f"Unknown firmware {firmware!r}; {option('firmware')} is one of "
            f"{', '.join(repr(known) for known in FIRMWARES)}."
        )
    return name


def firmware_matrix(
    roll: float, pitch: float, yaw: float, *, degrees: bool = True
) -> NDArray[np.float64]:
    r"""The matrix both firmwares rotate a vector by for roll, pitch and yaw.

    :math:`R = R_z(\psi) R_y(\theta) R_x(\phi)`, written out as ArduPilot's
    ``Matrix3<T>::from_euler`` (``libraries/AP_Math/matrix3.cpp``) and PX4's
    ``matrix::Dcm<Type>(const Euler<Type> &)`` (``src/lib/matrix/matrix/Dcm.hpp``) write it;
    a vector is rotated as ``R @ v``.

    Parameters
    ----------
    roll, pitch, yaw : float
        The angles about x, y and z; degrees, or radians with ``degrees=False``.
    degrees : bool, optional
        Whether the angles are in degrees (default True, as the firmwares' parameters).

    Returns
    -------
    numpy.ndarray
        Shape ``(3, 3)``, a rotation.
    """
    angles = [float(roll), float(pitch), float(yaw)]
    if not all(math.isfinite(angle) for angle in angles):
        raise ValueError(f"Rotation angles must be finite; got roll, pitch, yaw = {angles}.")
    if degrees:
        angles = [math.radians(angle) for angle in angles]
    r, p, y = angles
    cp, sp = math.cos(p), math.sin(p)
    cr, sr = math.cos(r), math.sin(r)
    cy, sy = math.cos(y), math.sin(y)
    # Rows a, b, c of Matrix3<T>::from_euler.
    return np.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ],
        dtype=np.float64,
    )


def _snapped(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """The matrix with entries within rounding of 0, ±1/2, ±√½ or ±1 set to them exactly."""
    result = matrix.copy()
    for exact in _EXACT_ENTRIES:
        result[np.abs(result - exact) < _SNAP] = exact
    return result


@dataclass(frozen=True)
class ListedRotation:
    """One rotation of a firmware's list, as its parameters name it.

    Attributes
    ----------
    firmware : str
        ``"ardupilot"`` or ``"px4"``.
    code : int
        The parameter's value: ``COMPASS_ORIENTn`` / ``AHRS_ORIENTATION`` (ArduPilot),
        ``CAL_MAGn_ROT`` / ``SENS_BOARD_ROT`` (PX4).
    name : str
        The firmware's enum name, e.g. ``"ROTATION_ROLL_180_YAW_90"``.
    roll, pitch, yaw : float
        Degrees. For ArduPilot's code 38 the angles its header gives (90, 68.8, 293.3); the
        matrix is the firmware's written-out one, which these angles reproduce to double
        precision.
    """

    firmware: str
    code: int
    name: str
    roll: float
    pitch: float
    yaw: float

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The rotation as the firmware applies it, shape ``(3, 3)``: ``v_rotated = matrix @ v``."""
        return _matrix(self.firmware, self.code).copy()

    def describe(self) -> str:
        """In words, e.g. ``"ROTATION_YAW_90 (code 2: roll 0°, pitch 0°, yaw 90°)"``."""
        return (
            f"{self.name} (code {self.code}: roll {self.roll:g}°, pitch {self.pitch:g}°, "
            f"yaw {self.yaw:g}°)"
        )


@cache
def _matrix(firmware: str, code: int) -> NDArray[np.float64]:
    if firmware == "ardupilot" and code == 38:
        return np.array(_ARDUPILOT_38, dtype=np.float64)
    entry = next(row for row in _table(firmware) if row[0] == code)
    return _snapped(firmware_matrix(entry[2], entry[3], entry[4]))


def _table(firmware: str) -> tuple[tuple[int, str, float, float, float], ...]:
    return _ARDUPILOT if firmware == "ardupilot" else _PX4


@cache
def listed_rotations(firmware: str) -> tuple[ListedRotation, ...]:
    """Every rotation of ``firmware``'s list that a compass may be set to, by code.

    Parameters
    ----------
    firmware : str
        ``"ardupilot"`` (codes 0-43) or ``"px4"`` (codes 0-47). The custom codes (ArduPilot
        100-102) are not listed: see :data:`CUSTOM`.

    Returns
    -------
    tuple of ListedRotation
        In the order of their codes.
    """
    name = _firmware_name(firmware)
    return tuple(
        ListedRotation(name, code, enum, float(roll), float(pitch), float(yaw))
        for code, enum, roll, pitch, yaw in _table(name)
    )


def listed_rotation(firmware: str, code: int) -> ListedRotation:
    """The rotation ``code`` of ``firmware``'s list.

    Parameters
    ----------
    firmware : str
        ``"ardupilot"`` or ``"px4"``.
    code : int
        The parameter's value.

    Returns
    -------
    ListedRotation

    Raises
    ------
    ValueError
        For a code not on the list, naming the valid ones (and :data:`CUSTOM` for the custom
        codes).
    """
    rotations = listed_rotations(firmware)
    try:
        number = int(code)
    except (TypeError, ValueError):
        number = None
    if number is not None and float(number) == float(code):
        for rotation in rotations:
            if rotation.code == number:
                return rotation
    valid = f"{rotations[0].code}-{rotations[-1].code}"
    custom = [entry.code for entry in CUSTOM[rotations[0].firmware]]
    hint = (
        f"; {', '.join(str(c) for c in custom)} are custom rotations (see CUSTOM)" if custom else ""
    )
    raise ValueError(
        f"{code!r} is not a rotation of {rotations[0].firmware}'s list; the listed codes are "
        f"{valid}{hint}."
    )


def rotation_angle(matrix: ArrayLike) -> float:
    """The angle of a rotation matrix, in degrees, in [0, 180].

    Parameters
    ----------
    matrix : array_like
        Shape ``(3, 3)``, a rotation (not checked).

    Returns
    -------
    float
        ``arccos((trace - 1) / 2)``, in degrees, computed through the skew part for accuracy
        near 0.
    """
    m = np.asarray(matrix, dtype=np.float64)
    cosine = (np.trace(m) - 1.0) / 2.0
    skew = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0
    sine = float(np.linalg.norm(skew))
    return math.degrees(math.atan2(sine, float(cosine)))


def nearest_listed(firmware: str, matrix: ArrayLike) -> tuple[ListedRotation, float]:
    """The listed rotation nearest to ``matrix``, and the angle of what remains.

    The remainder is on the left: ``matrix ≈ rest @ listed.matrix`` with
    ``rest = matrix @ listed.matrix.T``, a rotation applied after the listed one (in the
    rotated frame, the vehicle's). The nearest listed rotation is the one whose remainder has
    the smallest angle (the angle is the same on either side).

    Parameters
    ----------
    firmware : str
        ``"ardupilot"`` or ``"px4"``.
    matrix : array_like
        Shape ``(3, 3)``. A matrix that is not a rotation is projected onto the nearest one
        first (:func:`magalign.rotation.nearest_rotation`).

    Returns
    -------
    tuple of (ListedRotation, float)
        The rotation, and the remainder's angle in degrees.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError(f"A mounting matrix must be 3 x 3 and finite; got shape {m.shape}.")
    rotation = nearest_rotation(m)
    best: tuple[ListedRotation, float] | None = None
    for listed in listed_rotations(firmware):
        angle = rotation_angle(rotation @ listed.matrix.T)
        if best is None or angle < best[1]:
            best = (listed, angle)
    assert best is not None
    return best


@dataclass(frozen=True)
class CustomRotation:
    """How a firmware takes a custom roll, pitch and yaw for a compass.

    Attributes
    ----------
    firmware : str
        ``"ardupilot"``.
    code : int
        The value of ``COMPASS_ORIENTn`` (or ``AHRS_ORIENTATION``) that selects it.
    roll, pitch, yaw : str
        The parameters holding the angles, degrees, in the 321 convention of
        :func:`firmware_matrix`.
    enable : str or None
        The parameter that must be 1 for the custom rotations to exist, if any.
    since : str or None
        The first firmware version with it.
    until : str or None
        The last firmware version with it, or None while it is current.
    source : str
        Where the firmware defines and applies it.
    """

    firmware: str
    code: int
    roll: str
    pitch: str
    yaw: str
    enable: str | None
    since: str | None
    until: str | None
    source: str


CUSTOM: dict[str, tuple[CustomRotation, ...]] = {
    # AP_CustomRotations (libraries/AP_CustomRotations/AP_CustomRotations.cpp, group CUST_ROT of
    # AP_Vehicle, parameters ROLL/PITCH/YAW in AP_CustomRotations_params.cpp): the matrix is
    # Matrix3f::from_euler(roll, pitch, yaw), applied by Vector3<T>::rotate for codes 101 and
    # 102. Compass::init converts an old COMPASS_ORIENTn = 100 to 102 ("PARAMETER_CONVERSION -
    # Added: Nov-2021"), and AHRS_ORIENTATION = 100 to 101.
    "ardupilot": (
        CustomRotation(
            "ardupilot", 101, "CUST_ROT1_ROLL", "CUST_ROT1_PITCH", "CUST_ROT1_YAW",
            "CUST_ROT_ENABLE", "4.2", None,
            "libraries/AP_CustomRotations/AP_CustomRotations.cpp",
        ),
        CustomRotation(
            "ardupilot", 102, "CUST_ROT2_ROLL", "CUST_ROT2_PITCH", "CUST_ROT2_YAW",
            "CUST_ROT_ENABLE", "4.2", None,
            "libraries/AP_CustomRotations/AP_CustomRotations.cpp",
        ),
        # ROTATION_CUSTOM (100) of 4.1 and older: COMPASS_CUS_ROLL/PIT/YAW (AP_Compass.cpp,
        # indices 49-51, kept there as the source of the conversion), the matrix from_euler of
        # them applied in AP_Compass_Backend::rotate_field.
        CustomRotation(
            "ardupilot", 100, "COMPASS_CUS_ROLL", "COMPASS_CUS_PIT", "COMPASS_CUS_YAW",
            None, None, "4.1",
            "libraries/AP_Compass/AP_Compass_Backend.cpp (rotate_field)",
        ),
    ),
    # PX4 has none for a magnetometer: CAL_MAGn_ROT takes only the codes of rotation.h
    # (Magnetometer::ParametersUpdate resets any other to 0). The only continuous angles are
    # SENS_BOARD_X_OFF/Y_OFF/Z_OFF, the whole board's level adjustment, which
    # Magnetometer::set_rotation applies to every magnetometer, internal or external.
    "px4": (),
}  # fmt: skip
"""Each firmware's custom mounting rotations for a compass (empty for PX4, which has none)."""
