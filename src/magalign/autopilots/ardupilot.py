r"""How ArduPilot corrects a compass reading, and the parameters it takes for it.

A reading passes through ``AP_Compass_Backend::accumulate_sample``
(``libraries/AP_Compass/AP_Compass_Backend.cpp``) in this order:

1. ``rotate_field``: the driver's fixed rotation and ``MAG_BOARD_ORIENTATION`` (both part of
   what this module calls *raw*), then ``AHRS_ORIENTATION`` for an internal compass or
   ``COMPASS_ORIENTn`` for an external one (a custom code: the matrix of its roll, pitch and
   yaw, :data:`magalign.autopilots.rotations.CUSTOM`). Call this rotation :math:`R`.
2. ``publish_raw_field``: the rotated, uncorrected sample goes to the onboard calibrator.
3. ``correct_field``: with :math:`o` = ``COMPASS_OFSn``, :math:`s` = ``COMPASS_SCALEn`` (used
   only where ``Compass::have_scale_factor`` holds, 1/1.5 <= s <= 1.5, else 1), the symmetric
   soft-iron matrix :math:`W` of ``COMPASS_DIAn`` (diagonal) and ``COMPASS_ODIn``
   (``[[DIA_X, ODI_X, ODI_Y], [ODI_X, DIA_Y, ODI_Z], [ODI_Y, ODI_Z, DIA_Z]]``), and the motor
   term :math:`m\,u` (``COMPASS_MOTn`` times the throttle 0-1 for ``COMPASS_MOTCT`` = 1, or
   the battery current in A for 2):

   .. math::

       B = W\,\bigl(s\,(R\,r + o)\bigr) + m\,u .

   The offsets are **added**, in the rotated (vehicle) frame; the motor term is added after
   the matrix ("to match the way that the motor compensation values are calculated, as they
   are calculated based on final field outputs", the source says). A zero ``COMPASS_DIAn`` is
   taken as (1, 1, 1).

All in milligauss. The logger's ``MAG`` message holds :math:`B` (``MagX/Y/Z``), :math:`o`
(``OfsX/Y/Z``) and :math:`m\,u` (``MOX/MOY/MOZ``) as int16 milligauss, the cast truncating
toward zero (a real ArduCopter 4.6.2 log has ``COMPASS_OFS_Z`` = -204.84 and ``OfsZ`` = -204);
the log reader takes the middle of each unit (:func:`magalign.io.logs.raw.untruncated`), so that
a reading recovered from a log carries up to half a mGauss of that truncation, and no bias.

*Raw* here is the reading as the compass driver hands it to the frontend: before
``COMPASS_ORIENTn`` (or ``AHRS_ORIENTATION``) and before any calibration. A driver's own fixed
rotation (``set_rotation``, e.g. ``ROTATION_YAW_270`` of an AK09916 inside an ICM20948) and a
board's ``MAG_BOARD_ORIENTATION`` are part of raw. The per-motor compensation
(``COMPASS_PMOT*``) and a heater's offset (``HAL_HEATER_MAG_OFFSET``) are not modelled.

The field published (and logged) is ``drain_accumulated_samples``'s mean of the corrected
samples since the last read; the correction being affine, that is the correction of the mean
raw sample (for a constant motor input). A driver may pass a per-axis ``scaling`` to
``drain_accumulated_samples`` (``AP_Compass_HMC5843::read``, its self-test gains), which
multiplies the *corrected* field; that factor is not modelled.

Documentation: https://ardupilot.org/copter/docs/common-compass-calibration-in-mission-planner.html,
https://ardupilot.org/copter/docs/common-compass-setup-advanced.html and the parameter list
https://ardupilot.org/copter/docs/parameters.html (``COMPASS_*``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign.autopilots.rotations import CUSTOM, firmware_matrix, listed_rotation
from magalign.errors import option

__all__ = [
    "CALIBRATOR_DIAGONAL",
    "CALIBRATOR_OFFDIAGONAL",
    "MOTOR_LIMIT",
    "OFFSETS_MAX_DEFAULT",
    "SCALE_FACTOR",
    "ArduPilotCompass",
    "BoundViolation",
]

OFFSETS_MAX_DEFAULT = 1800.0
"""``COMPASS_OFFS_MAX`` default, mGauss (``AP_COMPASS_OFFSETS_MAX_DEFAULT``, ``AP_Compass.cpp``)."""

CALIBRATOR_DIAGONAL = (0.2, 5.0)
"""Open interval of each ``COMPASS_DIAn`` the calibrator accepts
(``CompassCalibrator::fit_acceptable``, ``CompassCalibrator.cpp``)."""

CALIBRATOR_OFFDIAGONAL = 1.0
"""Bound on ``|COMPASS_ODIn|`` the calibrator accepts (``fit_acceptable``: "absolute of
sine/cosine output cannot be greater than 1")."""

SCALE_FACTOR = (1.0 / 1.5, 1.5)
"""``COMPASS_MIN_SCALE_FACTOR``, ``COMPASS_MAX_SCALE_FACTOR`` (``CompassCalibrator.h``, 1/1.5 and
1.5 since ArduPilot pull request 15745, "raise max scale factor and make symmetric", November
2020; 0.85 and 1.4 before): the closed interval in which ``Compass::have_scale_factor`` lets
``correct_field`` apply ``COMPASS_SCALEn``, and that ``CompassCalibrator::fix_radius`` accepts;
outside it (0 included) the scale is ignored."""

MOTOR_LIMIT = 1000.0
"""``COMPASS_MOTn_*`` ``@Range: -1000 1000`` (mGauss/A, or mGauss at full throttle)."""

MOTOR_TYPES = {0: "disabled", 1: "throttle", 2: "current"}
"""``COMPASS_MOTCT``: ``AP_COMPASS_MOT_COMP_DISABLED``, ``_THROTTLE``, ``_CURRENT``."""

# Custom rotations of AHRS_ORIENTATION in 4.1 and older (AP_AHRS, converted to ROTATION_CUSTOM_1
# by AP_AHRS::init since 4.2).
_AHRS_CUSTOM_OLD = ("AHRS_CUSTOM_ROLL", "AHRS_CUSTOM_PIT", "AHRS_CUSTOM_YAW")

_AXES = ("X", "Y", "Z")
# The attributes' meaning, for messages.
_WHAT = {
    "offsets": "offsets",
    "diagonals": "diagonals",
    "offdiagonals": "off-diagonals",
    "motor": "motor coefficients",
    "scales": "scales",
    "compensation": "compensation coefficients",
}


@dataclass(frozen=True)
class BoundViolation:
    """A parameter value outside a firmware's bound.

    Attributes
    ----------
    parameter : str
        The firmware's parameter name, e.g. ``"COMPASS_DIA2_X"``.
    value : float
        Its value.
    bound : str
        The bound in words, e.g. ``"0.2 < value < 5"``.
    source : str
        Where the bound comes from (file and function, or the parameter's documented range).
    consequence : str
        What the firmware does with a value outside it.
    """

    parameter: str
    value: float
    bound: str
    source: str
    consequence: str

    def message(self) -> str:
        """The violation as one line."""
        return (
            f"{self.parameter} = {self.value:.6g} is outside {self.bound} ({self.source}): "
            f"{self.consequence}."
        )


def _suffix(instance: int) -> str:
    return "" if instance == 1 else str(instance)


def _vector(value: ArrayLike, name: str) -> NDArray[np.float64]:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"The {name} must be 3 finite numbers; got {value!r}.")
    return array


def _zeros() -> NDArray[np.float64]:
    return np.zeros(3)


def _ones() -> NDArray[np.float64]:
    return np.ones(3)


def _readings(value: ArrayLike, name: str) -> tuple[NDArray[np.float64], bool]:
    """Readings as (N, 3) and whether a single (3,) reading was given."""
    array = np.asarray(value, dtype=np.float64)
    single = array.shape == (3,)
    if single:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"The {name} must have shape (N, 3) or (3,); got shape {array.shape}.")
    return array, single


def _per_row(value: ArrayLike, rows: int, name: str) -> NDArray[np.float64]:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim == 0:
        return np.full(rows, float(array))
    if array.shape != (rows,):
        raise ValueError(
            f"The {name} must be one number or one per reading ({rows}); got shape {array.shape}."
        )
    return array


@dataclass(frozen=True)
class ArduPilotCompass:
    """One compass's parameters, as ArduPilot names them: compass1..compass3 (instance 1..3).

    Attributes
    ----------
    instance : int
        1, 2 or 3: ``COMPASS_OFS_X`` for 1, ``COMPASS_OFS2_X`` for 2, ``COMPASS_OFS3_X`` for 3.
    offsets : numpy.ndarray
        ``COMPASS_OFSn_X/Y/Z``, mGauss, **added** to the rotated reading.
    diagonals : numpy.ndarray
        ``COMPASS_DIAn_X/Y/Z``.
    offdiagonals : numpy.ndarray
        ``COMPASS_ODIn_X/Y/Z``: the matrix's (x, y), (x, z) and (y, z) entries.
    scale : float
        ``COMPASS_SCALEn``; 0 = not set (any value outside :data:`SCALE_FACTOR` is ignored by
        the firmware, and by :meth:`correct`).
    orientation : int
        ``COMPASS_ORIENTn``, used for an external compass.
    custom_euler : tuple of float or None
        Roll, pitch, yaw in degrees of the custom rotation in force for this compass
        (``COMPASS_ORIENTn`` or ``AHRS_ORIENTATION`` = 100, 101 or 102), or None.
    motor : numpy.ndarray
        ``COMPASS_MOTn_X/Y/Z``: mGauss per A (``motor_type`` 2) or at full throttle (1).
    motor_type : int
        ``COMPASS_MOTCT``: 0 off, 1 throttle, 2 current.
    external : bool
        ``COMPASS_EXTERNAL`` / ``COMPASS_EXTERN2`` / ``COMPASS_EXTERN3`` (1 and 2, forced
        external, are both external).
    device_id : int
        ``COMPASS_DEV_ID`` / ``COMPASS_DEV_ID2`` / ``COMPASS_DEV_ID3``.
    board_orientation : int
        ``AHRS_ORIENTATION``: the rotation of an internal compass.
    """

    instance: int = 1
    offsets: NDArray[np.float64] = field(default_factory=_zeros)
    diagonals: NDArray[np.float64] = field(default_factory=_ones)
    offdiagonals: NDArray[np.float64] = field(default_factory=_zeros)
    scale: float = 0.0
    orientation: int = 0
    custom_euler: tuple[float, float, float] | None = None
    motor: NDArray[np.float64] = field(default_factory=_zeros)
    motor_type: int = 0
    external: bool = True
    device_id: int = 0
    board_orientation: int = 0

    def __post_init__(self) -> None:
        if self.instance not in (1, 2, 3):
            raise ValueError(
                f"ArduPilot numbers its compasses 1, 2 and 3; got {option('instance')} "
                f"{self.instance!r}."
            )
        for name in ("offsets", "diagonals", "offdiagonals", "motor"):
            object.__setattr__(self, name, _vector(getattr(self, name), _WHAT[name]))
        scale = float(self.scale)
        if not np.isfinite(scale):
            raise ValueError(f"COMPASS_SCALE must be finite; got {self.scale!r}.")
        object.__setattr__(self, "scale", scale)
        if self.custom_euler is not None:
            euler = tuple(float(angle) for angle in self.custom_euler)
            if len(euler) != 3 or not all(np.isfinite(euler)):
                raise ValueError(
                    f"A custom rotation is roll, pitch, yaw in degrees; got {self.custom_euler!r}."
                )
            object.__setattr__(self, "custom_euler", euler)
        if self.motor_type not in MOTOR_TYPES:
            raise ValueError(
                f"COMPASS_MOTCT is 0 (off), 1 (throttle) or 2 (current); got {self.motor_type!r}."
            )

    # -- parameters ----------------------------------------------------------------------

    def names(self) -> dict[str, str]:
        """Parameter names by attribute: ``"offsets_x"`` -> ``"COMPASS_OFS2_X"`` for compass2."""
        n = _suffix(self.instance)
        names: dict[str, str] = {}
        for group, prefix in (("offsets", "OFS"), ("diagonals", "DIA"), ("offdiagonals", "ODI")):
            for axis in _AXES:
                names[f"{group}_{axis.lower()}"] = f"COMPASS_{prefix}{n}_{axis}"
        names["scale"] = f"COMPASS_SCALE{n}"
        names["orientation"] = f"COMPASS_ORIENT{n}"
        names["external"] = "COMPASS_EXTERNAL" if self.instance == 1 else f"COMPASS_EXTERN{n}"
        names["device_id"] = f"COMPASS_DEV_ID{n}"
        for axis in _AXES:
            names[f"motor_{axis.lower()}"] = f"COMPASS_MOT{n}_{axis}"
        names["motor_type"] = "COMPASS_MOTCT"
        names["board_orientation"] = "AHRS_ORIENTATION"
        return names

    def _custom_code(self) -> int | None:
        code = self.orientation if self.external else self.board_orientation
        return code if code in (100, 101, 102) else None

    def _custom_names(self, code: int) -> tuple[str, str, str, str | None]:
        if code == 100 and not self.external:
            return (*_AHRS_CUSTOM_OLD, None)
        entry = next(item for item in CUSTOM["ardupilot"] if item.code == code)
        return entry.roll, entry.pitch, entry.yaw, entry.enable

    def parameters(self) -> dict[str, float]:
        """Every value under ArduPilot's names for this instance, in a stable order.

        Returns
        -------
        dict of str to float
            ``COMPASS_OFSn_X/Y/Z``, ``COMPASS_DIAn_*``, ``COMPASS_ODIn_*``, ``COMPASS_SCALEn``,
            ``COMPASS_ORIENTn``, ``COMPASS_EXTERNAL``/``EXTERNn``, ``COMPASS_DEV_IDn``,
            ``COMPASS_MOTn_*``, ``COMPASS_MOTCT``, ``AHRS_ORIENTATION`` and, for a custom
            rotation in force, its enable switch and roll, pitch, yaw parameters.
        """
        names = self.names()
        values: dict[str, float] = {}
        for group in ("offsets", "diagonals", "offdiagonals"):
            vector = getattr(self, group)
            for i, axis in enumerate(_AXES):
                values[names[f"{group}_{axis.lower()}"]] = float(vector[i])
        values[names["scale"]] = self.scale
        values[names["orientation"]] = float(self.orientation)
        values[names["external"]] = 1.0 if self.external else 0.0
        values[names["device_id"]] = float(self.device_id)
        for i, axis in enumerate(_AXES):
            values[names[f"motor_{axis.lower()}"]] = float(self.motor[i])
        values[names["motor_type"]] = float(self.motor_type)
        values[names["board_orientation"]] = float(self.board_orientation)
        code = self._custom_code()
        if code is not None and self.custom_euler is not None:
            roll, pitch, yaw, enable = self._custom_names(code)
            if enable is not None:
                values[enable] = 1.0
            for name, angle in zip((roll, pitch, yaw), self.custom_euler, strict=True):
                values[name] = angle
        return values

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, float], instance: int) -> ArduPilotCompass:
        """The compass ``instance`` of a parameter set (a log's ``PARM``, a ``.parm`` file).

        Parameters
        ----------
        parameters : mapping of str to float
            ArduPilot's parameters by name; a missing one takes the attribute's default.
        instance : int
            1, 2 or 3.

        Returns
        -------
        ArduPilotCompass
        """
        template = cls(instance=instance)
        names = template.names()

        def get(key: str, default: float) -> float:
            value = parameters.get(names[key], default)
            return float(value)

        def vector(group: str, default: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.array(
                [get(f"{group}_{axis.lower()}", default[i]) for i, axis in enumerate(_AXES)]
            )

        external_value = parameters.get(names["external"])
        compass = cls(
            instance=instance,
            offsets=vector("offsets", template.offsets),
            diagonals=vector("diagonals", template.diagonals),
            offdiagonals=vector("offdiagonals", template.offdiagonals),
            scale=get("scale", template.scale),
            orientation=int(get("orientation", template.orientation)),
            motor=vector("motor", template.motor),
            motor_type=int(get("motor_type", template.motor_type)),
            external=template.external if external_value is None else float(external_value) != 0,
            device_id=int(get("device_id", template.device_id)),
            board_orientation=int(get("board_orientation", template.board_orientation)),
        )
        code = compass._custom_code()
        if code is None:
            return compass
        roll, pitch, yaw, _ = compass._custom_names(code)
        if all(name in parameters for name in (roll, pitch, yaw)):
            euler = (float(parameters[roll]), float(parameters[pitch]), float(parameters[yaw]))
            return cls(**{**compass.__dict__, "custom_euler": euler})
        return compass

    # -- the correction --------------------------------------------------------------------

    @property
    def mounting(self) -> NDArray[np.float64]:
        """The rotation ``rotate_field`` applies to this compass's raw readings, ``(3, 3)``."""
        code = self.orientation if self.external else self.board_orientation
        name = "COMPASS_ORIENT" + _suffix(self.instance) if self.external else "AHRS_ORIENTATION"
        if code in (100, 101, 102):
            if self.custom_euler is None:
                raise ValueError(
                    f"{name} = {code} is a custom rotation: its roll, pitch and yaw "
                    "(CUST_ROTn_ROLL/PITCH/YAW) are needed."
                )
            return firmware_matrix(*self.custom_euler)
        try:
            return listed_rotation("ardupilot", code).matrix
        except ValueError as error:
            raise ValueError(f"{name} = {code}: {error}") from None

    @property
    def scale_applied(self) -> float:
        """The factor ``correct_field`` applies: ``scale`` if ``have_scale_factor``, else 1."""
        low, high = SCALE_FACTOR
        return self.scale if low <= self.scale <= high else 1.0

    @property
    def soft_iron(self) -> NDArray[np.float64]:
        """The symmetric matrix of ``COMPASS_DIAn`` and ``COMPASS_ODIn``, ``(3, 3)``."""
        d = self.diagonals if np.any(self.diagonals != 0.0) else np.ones(3)
        o = self.offdiagonals
        return np.array([[d[0], o[0], o[1]], [o[0], d[1], o[2]], [o[1], o[2], d[2]]])

    def _motor_input(
        self, rows: int, current: ArrayLike | None, throttle: ArrayLike | None
    ) -> NDArray[np.float64]:
        """The motor term's input per reading: throttle (0-1), current (A), or zeros."""
        if self.motor_type == 0 or not np.any(self.motor):
            return np.zeros(rows)
        if self.motor_type == 1:
            if throttle is None:
                raise ValueError(
                    "COMPASS_MOTCT = 1 compensates by the throttle; give the throttle (0-1) of "
                    "each reading, or the logged motor offsets."
                )
            return _per_row(throttle, rows, "throttle")
        if current is None:
            raise ValueError(
                f"COMPASS_MOTCT = 2 compensates by the current; give {option('current')} (A) "
                "of each reading, or the logged motor offsets."
            )
        return _per_row(current, rows, "current")

    def affine(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The correction as ``B = A @ r + b + k * u``.

        Returns
        -------
        A : numpy.ndarray
            ``(3, 3)``: ``s W R``.
        b : numpy.ndarray
            ``(3,)``, mGauss: ``s W o``.
        k : numpy.ndarray
            ``(3,)``: ``COMPASS_MOTn`` per unit of the motor input (A for ``motor_type`` 2,
            throttle 0-1 for 1); zeros for ``motor_type`` 0.
        """
        w = self.soft_iron * self.scale_applied
        a = w @ self.mounting
        b = w @ self.offsets
        k = self.motor.copy() if self.motor_type != 0 else np.zeros(3)
        return a, b, k

    def correct(
        self,
        raw: ArrayLike,
        *,
        current: ArrayLike | None = None,
        throttle: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """The field the firmware makes of raw readings, in its order of operations.

        ``AP_Compass_Backend::rotate_field`` (the rotation), then ``correct_field``: offsets
        added, scale factor, soft-iron matrix, motor offset added.

        Parameters
        ----------
        raw : array_like
            ``(N, 3)`` or ``(3,)``, mGauss: readings as the driver hands them to the frontend.
        current : float or array_like, optional
            Battery current, A, one or one per reading (``motor_type`` 2).
        throttle : float or array_like, optional
            Throttle 0-1, one or one per reading (``motor_type`` 1).

        Returns
        -------
        numpy.ndarray
            The shape of ``raw``, mGauss: what ``MAG.MagX/Y/Z`` logs.
        """
        readings, single = _readings(raw, "raw readings")
        u = self._motor_input(len(readings), current, throttle)
        rotated = readings @ self.mounting.T
        shifted = rotated + self.offsets
        scaled = shifted * self.scale_applied
        field_ = scaled @ self.soft_iron.T
        motor = u[:, None] * self.motor[None, :] if self.motor_type != 0 else 0.0
        result = np.asarray(field_ + motor, dtype=np.float64)
        return result[0] if single else result

    def motor_offsets(
        self,
        rows: int,
        *,
        current: ArrayLike | None = None,
        throttle: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """The motor offset ``correct_field`` adds (``MAG.MOX/MOY/MOZ``), ``(rows, 3)``, mGauss."""
        u = self._motor_input(rows, current, throttle)
        if self.motor_type == 0:
            return np.zeros((rows, 3))
        return u[:, None] * self.motor[None, :]

    def raw_from(
        self,
        field: ArrayLike,
        *,
        motor_offsets: ArrayLike | None = None,
        current: ArrayLike | None = None,
        throttle: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """The raw readings a corrected field came from: the exact inverse of :meth:`correct`.

        Parameters
        ----------
        field : array_like
            ``(N, 3)`` or ``(3,)``, mGauss: the corrected field (``MAG.MagX/Y/Z``).
        motor_offsets : array_like, optional
            ``(N, 3)`` or ``(3,)``, mGauss: the motor offsets applied (``MAG.MOX/MOY/MOZ``).
            Without them they are computed from ``current`` or ``throttle``.
        current, throttle : float or array_like, optional
            As for :meth:`correct`, used when ``motor_offsets`` is not given.

        Returns
        -------
        numpy.ndarray
            The shape of ``field``, mGauss.

        Raises
        ------
        ValueError
            If the soft-iron matrix or the scale makes the correction singular.
        """
        values, single = _readings(field, "corrected field")
        if motor_offsets is not None:
            offsets, _ = _readings(motor_offsets, "motor offsets")
            if len(offsets) not in (1, len(values)):
                raise ValueError(
                    "The motor offsets must have one row or one per reading "
                    f"({len(values)}); got {len(offsets)}."
                )
            unmotored = values - offsets
        else:
            unmotored = values - self.motor_offsets(len(values), current=current, throttle=throttle)
        w = self.soft_iron * self.scale_applied
        if abs(np.linalg.det(w)) < 1e-12:
            names = self.names()
            raise ValueError(
                f"The soft-iron matrix of {names['diagonals_x'][:-2]}_* and "
                f"{names['offdiagonals_x'][:-2]}_* is singular; the raw readings cannot be "
                "recovered."
            )
        shifted = np.linalg.solve(w, unmotored.T).T
        rotated = shifted - self.offsets
        result = np.asarray(rotated @ self.mounting, dtype=np.float64)
        return result[0] if single else result

    # -- bounds ----------------------------------------------------------------------------

    def violations(self, *, offsets_max: float = OFFSETS_MAX_DEFAULT) -> list[BoundViolation]:
        """Every value outside a bound of the firmware.

        Parameters
        ----------
        offsets_max : float, optional
            ``COMPASS_OFFS_MAX`` in force, mGauss (default 1800, the firmware's default).

        Returns
        -------
        list of BoundViolation
            In the order of :meth:`parameters`; empty if every value is accepted.
        """
        names = self.names()
        found: list[BoundViolation] = []
        for i, axis in enumerate(_AXES):
            value = float(self.offsets[i])
            if not abs(value) < offsets_max:
                found.append(
                    BoundViolation(
                        names[f"offsets_{axis.lower()}"], value,
                        f"|value| < {offsets_max:g} (COMPASS_OFFS_MAX)",
                        "CompassCalibrator::fit_acceptable; AP_Compass.cpp COMPASS_OFFS_MAX",
                        "the onboard calibration and the arming check refuse it",
                    )
                )  # fmt: skip
        length = float(np.linalg.norm(self.offsets))
        if not found and not length <= offsets_max:
            found.append(
                BoundViolation(
                    names["offsets_x"][:-2] + "_*", length,
                    f"length <= {offsets_max:g} (COMPASS_OFFS_MAX)",
                    "AP_Arming compass checks, 'Compass offsets too high'",
                    "arming is refused",
                )
            )  # fmt: skip
        low, high = CALIBRATOR_DIAGONAL
        for i, axis in enumerate(_AXES):
            value = float(self.diagonals[i])
            if not low < value < high:
                found.append(
                    BoundViolation(
                        names[f"diagonals_{axis.lower()}"], value, f"{low:g} < value < {high:g}",
                        "CompassCalibrator::fit_acceptable",
                        "the onboard calibrator never produces it",
                    )
                )  # fmt: skip
        for i, axis in enumerate(_AXES):
            value = float(self.offdiagonals[i])
            if not abs(value) < CALIBRATOR_OFFDIAGONAL:
                found.append(
                    BoundViolation(
                        names[f"offdiagonals_{axis.lower()}"], value,
                        f"|value| < {CALIBRATOR_OFFDIAGONAL:g}",
                        "CompassCalibrator::fit_acceptable",
                        "the onboard calibrator never produces it",
                    )
                )  # fmt: skip
        low, high = SCALE_FACTOR
        if self.scale != 0.0 and not low <= self.scale <= high:
            found.append(
                BoundViolation(
                    names["scale"], self.scale, f"0 (not set) or {low:g} <= value <= {high:g}",
                    "Compass::have_scale_factor, COMPASS_MIN/MAX_SCALE_FACTOR in "
                    "CompassCalibrator.h",
                    "correct_field ignores it and applies no scale",
                )
            )  # fmt: skip
        for i, axis in enumerate(_AXES):
            value = float(self.motor[i])
            if not abs(value) <= MOTOR_LIMIT:
                found.append(
                    BoundViolation(
                        names[f"motor_{axis.lower()}"], value, f"|value| <= {MOTOR_LIMIT:g}",
                        "COMPASS_MOT_* @Range in AP_Compass.cpp",
                        "the parameter's documented range excludes it",
                    )
                )  # fmt: skip
        return found

    def check(self, *, offsets_max: float = OFFSETS_MAX_DEFAULT) -> None:
        """Refuse, in one line, the first value outside a firmware bound.

        The bounds: offsets within ``COMPASS_OFFS_MAX`` (each axis, as the calibrator; the
        vector's length, as the arming check), diagonals in (0.2, 5), off-diagonals in (-1, 1)
        (``CompassCalibrator::fit_acceptable``), the scale 0 or in [1/1.5, 1.5]
        (``Compass::have_scale_factor``), motor coefficients within the parameter's range
        +-1000. The rotation must be a listed or custom code (:attr:`mounting`).

        Parameters
        ----------
        offsets_max : float, optional
            ``COMPASS_OFFS_MAX`` in force, mGauss (default 1800).

        Raises
        ------
        ValueError
            Naming the parameter, its value, the bound and where the bound comes from.
        """
        found = self.violations(offsets_max=offsets_max)
        if found:
            raise ValueError(found[0].message())
        _ = self.mounting
