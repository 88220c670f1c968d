r"""How PX4 corrects a magnetometer reading, and the parameters it takes for it.

``calibration::Magnetometer::Correct`` (``src/lib/sensor_calibration/Magnetometer.hpp``), which
``sensors::VehicleMagnetometer::Run``
(``src/modules/sensors/vehicle_magnetometer/VehicleMagnetometer.cpp``) applies to each
``sensor_mag`` report:

.. math::

    B = R\,\bigl(S\,((r + p\,c) - o)\bigr),

with :math:`r` the ``sensor_mag`` reading (Gauss), :math:`o` = ``CAL_MAGn_XOFF/YOFF/ZOFF``
(**subtracted**, in the sensor's frame), :math:`S` the symmetric matrix with
``CAL_MAGn_XSCALE/YSCALE/ZSCALE`` on its diagonal and ``CAL_MAGn_XODIAG/YODIAG/ZODIAG`` as its
(0, 1), (0, 2), (1, 2) entries (``Magnetometer::set_offdiagonal``), :math:`c` =
``CAL_MAGn_XCOMP/YCOMP/ZCOMP`` and :math:`p` the power ``UpdatePower`` sets: the throttle 0-1
for ``CAL_MAG_COMP_TYP`` = 1, the battery current **in kA** (``current_a * 0.001``) for 2
(``battery_status`` instance 0) and 3 (instance 1), 0 otherwise. The compensation is added in
the sensor's frame, before the offsets. :math:`R` is ``Magnetometer::set_rotation``'s
``Dcmf(GetSensorLevelAdjustment()) * get_rot_matrix(rotation)``: the board's level adjustment
``SENS_BOARD_X_OFF/Y_OFF/Z_OFF`` (degrees, roll/pitch/yaw, applied to every magnetometer,
internal or external) times ``CAL_MAGn_ROT`` for an external magnetometer, or
``SENS_BOARD_ROT`` for an internal one (``CAL_MAGn_ROT`` = -1).

*Raw* here is ``sensor_mag``: what the driver publishes through ``PX4Magnetometer::update``,
already turned by the driver's own rotation (its ``-R`` option) but before any ``CAL_MAG*``
value, from PX4 v1.12 on (:func:`sensor_mag_is_raw`).

Documentation: https://docs.px4.io/main/en/advanced_config/parameter_reference.html
(``CAL_MAGn_*``, ``CAL_MAG_COMP_TYP``, ``SENS_BOARD_*``),
https://docs.px4.io/main/en/config/compass.html and
https://docs.px4.io/main/en/advanced_config/compass_power_compensation.html.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign.autopilots.ardupilot import (
    _WHAT,
    BoundViolation,
    _ones,
    _per_row,
    _readings,
    _vector,
    _zeros,
)
from magalign.autopilots.rotations import firmware_matrix, listed_rotation

__all__ = [
    "COMPENSATION_TYPES",
    "MAX_OFFSET",
    "RAW_SENSOR_MAG_SINCE",
    "PX4Magnetometer",
    "sensor_mag_is_raw",
]

MAX_OFFSET = 1.3
"""``MAG_MAX_OFFSET_LEN``, Gauss (``src/modules/commander/mag_calibration.cpp``): "an offset
larger than ~1.3 Ga means the mag will saturate in some directions"; the calibration warns."""

COMPENSATION_TYPES = {
    0: "disabled",
    1: "throttle",
    2: "current (battery 0)",
    3: "current (battery 1)",
}
"""``CAL_MAG_COMP_TYP`` (``src/modules/sensors/sensor_params_mag.yaml``)."""

RAW_SENSOR_MAG_SINCE = (1, 12)
"""The first PX4 release whose ``sensor_mag`` holds readings before ``CAL_MAG*``."""

_AXES = ("X", "Y", "Z")
_PRIORITY_RANGE = (0, 100)


@dataclass(frozen=True)
class PX4Magnetometer:
    """One magnetometer's calibration, as PX4 names it: CAL_MAG0_* … CAL_MAG3_* (mag0..mag3).

    Attributes
    ----------
    index : int
        0 to 3, the ``n`` of ``CAL_MAGn_``.
    device_id : int
        ``CAL_MAGn_ID``.
    offsets : numpy.ndarray
        ``CAL_MAGn_XOFF/YOFF/ZOFF``, Gauss, **subtracted** in the sensor's frame.
    scales : numpy.ndarray
        ``CAL_MAGn_XSCALE/YSCALE/ZSCALE``, the matrix's diagonal.
    offdiagonals : numpy.ndarray
        ``CAL_MAGn_XODIAG/YODIAG/ZODIAG``: its (0, 1), (0, 2) and (1, 2) entries.
    rotation : int
        ``CAL_MAGn_ROT``; -1 for an internal magnetometer (which takes ``board_rotation``).
    custom_euler : None
        PX4 has no custom rotation for a magnetometer (see
        :data:`magalign.autopilots.rotations.CUSTOM`); kept for symmetry with ArduPilot and
        refused if given.
    compensation : numpy.ndarray
        ``CAL_MAGn_XCOMP/YCOMP/ZCOMP``: Gauss at full throttle, or Gauss per kA.
    compensation_type : int
        ``CAL_MAG_COMP_TYP``: 0 off, 1 throttle, 2 current of battery 0, 3 of battery 1.
    priority : int or None
        ``CAL_MAGn_PRIO`` (0 disables the magnetometer), or None for the firmware's default.
    board_rotation : int
        ``SENS_BOARD_ROT``.
    board_offsets : tuple of float
        ``SENS_BOARD_X_OFF/Y_OFF/Z_OFF``, degrees.
    """

    index: int = 0
    device_id: int = 0
    offsets: NDArray[np.float64] = field(default_factory=_zeros)
    scales: NDArray[np.float64] = field(default_factory=_ones)
    offdiagonals: NDArray[np.float64] = field(default_factory=_zeros)
    rotation: int = -1
    custom_euler: tuple[float, float, float] | None = None
    compensation: NDArray[np.float64] = field(default_factory=_zeros)
    compensation_type: int = 0
    priority: int | None = None
    board_rotation: int = 0
    board_offsets: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.index not in (0, 1, 2, 3):
            raise ValueError(
                f"PX4 numbers its magnetometer calibrations 0 to 3 (CAL_MAG0_ to CAL_MAG3_); got "
                f"{self.index!r}."
            )
        for name in ("offsets", "scales", "offdiagonals", "compensation"):
            object.__setattr__(self, name, _vector(getattr(self, name), _WHAT[name]))
        board = tuple(float(angle) for angle in _vector(self.board_offsets, "SENS_BOARD_X/Y/Z_OFF"))
        object.__setattr__(self, "board_offsets", board)
        if self.custom_euler is not None:
            raise ValueError(
                "PX4 has no custom rotation for a magnetometer: use a CAL_MAGn_ROT code (or "
                "SENS_BOARD_X/Y/Z_OFF for the whole board)."
            )
        if self.compensation_type not in COMPENSATION_TYPES:
            raise ValueError(f"CAL_MAG_COMP_TYP is 0, 1, 2 or 3; got {self.compensation_type!r}.")

    # -- parameters ----------------------------------------------------------------------

    def names(self) -> dict[str, str]:
        """Parameter names by attribute: ``"offsets_x"`` -> ``"CAL_MAG0_XOFF"`` for mag0."""
        n = self.index
        names: dict[str, str] = {"device_id": f"CAL_MAG{n}_ID"}
        for group, suffix in (
            ("offsets", "OFF"),
            ("scales", "SCALE"),
            ("offdiagonals", "ODIAG"),
            ("compensation", "COMP"),
        ):
            for axis in _AXES:
                names[f"{group}_{axis.lower()}"] = f"CAL_MAG{n}_{axis}{suffix}"
        names["rotation"] = f"CAL_MAG{n}_ROT"
        names["priority"] = f"CAL_MAG{n}_PRIO"
        names["compensation_type"] = "CAL_MAG_COMP_TYP"
        names["board_rotation"] = "SENS_BOARD_ROT"
        for axis in _AXES:
            names[f"board_offsets_{axis.lower()}"] = f"SENS_BOARD_{axis}_OFF"
        return names

    def parameters(self) -> dict[str, float]:
        """Every value under PX4's names, in a stable order.

        Returns
        -------
        dict of str to float
            ``CAL_MAGn_ID``, ``_XOFF``…, ``_XSCALE``…, ``_XODIAG``…, ``_XCOMP``…, ``_ROT``,
            ``_PRIO`` (if set), ``CAL_MAG_COMP_TYP``, ``SENS_BOARD_ROT``,
            ``SENS_BOARD_X/Y/Z_OFF``. The int32 parameters (``ID``, ``ROT``, ``PRIO``,
            ``COMP_TYP``, ``SENS_BOARD_ROT``) are whole numbers; :data:`INT32_PARAMETERS` of
            :mod:`magalign.autopilots.paramfiles` types them in a ``.params`` file.
        """
        names = self.names()
        values: dict[str, float] = {names["device_id"]: float(self.device_id)}
        for group in ("offsets", "scales", "offdiagonals", "compensation"):
            vector = getattr(self, group)
            for i, axis in enumerate(_AXES):
                values[names[f"{group}_{axis.lower()}"]] = float(vector[i])
        values[names["rotation"]] = float(self.rotation)
        if self.priority is not None:
            values[names["priority"]] = float(self.priority)
        values[names["compensation_type"]] = float(self.compensation_type)
        values[names["board_rotation"]] = float(self.board_rotation)
        for i, axis in enumerate(_AXES):
            values[names[f"board_offsets_{axis.lower()}"]] = self.board_offsets[i]
        return values

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, float], index: int) -> PX4Magnetometer:
        """The calibration ``index`` of a parameter set (a ULog's parameters, a ``.params`` file).

        Parameters
        ----------
        parameters : mapping of str to float
            PX4's parameters by name; a missing one takes the attribute's default.
        index : int
            0 to 3.

        Returns
        -------
        PX4Magnetometer
        """
        template = cls(index=index)
        names = template.names()

        def get(key: str, default: float) -> float:
            return float(parameters.get(names[key], default))

        def vector(group: str, default: ArrayLike) -> NDArray[np.float64]:
            values = np.asarray(default, dtype=np.float64)
            return np.array(
                [get(f"{group}_{axis.lower()}", values[i]) for i, axis in enumerate(_AXES)]
            )

        priority = parameters.get(names["priority"])
        return cls(
            index=index,
            device_id=int(get("device_id", template.device_id)),
            offsets=vector("offsets", template.offsets),
            scales=vector("scales", template.scales),
            offdiagonals=vector("offdiagonals", template.offdiagonals),
            rotation=int(get("rotation", template.rotation)),
            compensation=vector("compensation", template.compensation),
            compensation_type=int(get("compensation_type", template.compensation_type)),
            priority=None if priority is None else int(priority),
            board_rotation=int(get("board_rotation", template.board_rotation)),
            board_offsets=tuple(vector("board_offsets", template.board_offsets)),
        )

    # -- the correction --------------------------------------------------------------------

    @property
    def internal(self) -> bool:
        """Whether this is an internal magnetometer (``CAL_MAGn_ROT`` = -1)."""
        return self.rotation == -1

    @property
    def mounting(self) -> NDArray[np.float64]:
        """``Dcmf(GetSensorLevelAdjustment()) * get_rot_matrix(rotation)``, ``(3, 3)``."""
        code = self.board_rotation if self.internal else self.rotation
        name = "SENS_BOARD_ROT" if self.internal else f"CAL_MAG{self.index}_ROT"
        try:
            listed = listed_rotation("px4", code).matrix
        except ValueError as error:
            raise ValueError(f"{name} = {code}: {error}") from None
        level = firmware_matrix(*self.board_offsets)
        return np.asarray(level @ listed, dtype=np.float64)

    @property
    def scale_matrix(self) -> NDArray[np.float64]:
        """The symmetric matrix of the scales and off-diagonals, ``(3, 3)``.

        ``Magnetometer::set_scale`` keeps the previous (identity) diagonal unless all three
        scales are positive and finite; this property follows it.
        """
        s = self.scales if np.all(self.scales > 0.0) else np.ones(3)
        o = self.offdiagonals
        return np.array([[s[0], o[0], o[1]], [o[0], s[1], o[2]], [o[1], o[2], s[2]]])

    def _power(self, rows: int, power: ArrayLike | None) -> NDArray[np.float64]:
        if self.compensation_type == 0 or not np.any(self.compensation):
            return np.zeros(rows)
        if power is None:
            what = "throttle 0-1" if self.compensation_type == 1 else "battery current in kA"
            raise ValueError(
                f"CAL_MAG_COMP_TYP = {self.compensation_type} compensates by the {what}; give "
                "it for each reading."
            )
        return _per_row(power, rows, "power (throttle or kA)")

    def affine(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The correction as ``B = A @ r + b + k * p``.

        Returns
        -------
        A : numpy.ndarray
            ``(3, 3)``: :math:`R S`.
        b : numpy.ndarray
            ``(3,)``, Gauss: :math:`-R S o`.
        k : numpy.ndarray
            ``(3,)``: :math:`R S c` per unit of the power (throttle 0-1, or kA); zeros for
            ``compensation_type`` 0.
        """
        a = self.mounting @ self.scale_matrix
        b = -a @ self.offsets
        k = a @ self.compensation if self.compensation_type != 0 else np.zeros(3)
        return a, b, k

    def correct(self, raw: ArrayLike, *, power: ArrayLike | None = None) -> NDArray[np.float64]:
        """The field PX4 makes of ``sensor_mag`` readings: ``Magnetometer::Correct``.

        Parameters
        ----------
        raw : array_like
            ``(N, 3)`` or ``(3,)``, Gauss.
        power : float or array_like, optional
            ``UpdatePower``'s value, one or one per reading: throttle 0-1
            (``compensation_type`` 1) or battery current in kA (2, 3).

        Returns
        -------
        numpy.ndarray
            The shape of ``raw``, Gauss: ``vehicle_magnetometer.magnetometer_ga``.
        """
        readings, single = _readings(raw, "raw readings")
        p = self._power(len(readings), power)
        compensated = readings + p[:, None] * self.compensation[None, :]
        shifted = compensated - self.offsets
        scaled = shifted @ self.scale_matrix.T
        result = np.asarray(scaled @ self.mounting.T, dtype=np.float64)
        return result[0] if single else result

    def raw_from(
        self, corrected: ArrayLike, *, power: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """The ``sensor_mag`` readings a corrected field came from: the inverse of :meth:`correct`.

        Parameters
        ----------
        corrected : array_like
            ``(N, 3)`` or ``(3,)``, Gauss.
        power : float or array_like, optional
            As for :meth:`correct`.

        Returns
        -------
        numpy.ndarray
            The shape of ``corrected``, Gauss.
        """
        values, single = _readings(corrected, "corrected readings")
        p = self._power(len(values), power)
        scale = self.scale_matrix
        if abs(np.linalg.det(scale)) < 1e-12:
            raise ValueError(
                f"The matrix of CAL_MAG{self.index}_XSCALE… and _XODIAG… is singular; the raw "
                "readings cannot be recovered."
            )
        unrotated = values @ self.mounting
        shifted = np.linalg.solve(scale, unrotated.T).T
        result = shifted + self.offsets - p[:, None] * self.compensation[None, :]
        result = np.asarray(result, dtype=np.float64)
        return result[0] if single else result

    # -- bounds ----------------------------------------------------------------------------

    def violations(self) -> list[BoundViolation]:
        """Every value outside a bound of PX4.

        Returns
        -------
        list of BoundViolation
            Empty if every value is accepted.
        """
        names = self.names()
        found: list[BoundViolation] = []
        for i, axis in enumerate(_AXES):
            value = float(self.offsets[i])
            if not abs(value) <= MAX_OFFSET:
                found.append(
                    BoundViolation(
                        names[f"offsets_{axis.lower()}"], value, f"|value| <= {MAX_OFFSET:g} G",
                        "MAG_MAX_OFFSET_LEN, check_calibration_result in mag_calibration.cpp",
                        "the calibration warns that the magnetometer will saturate",
                    )
                )  # fmt: skip
        for i, axis in enumerate(_AXES):
            value = float(self.scales[i])
            if not value > 0.0:
                found.append(
                    BoundViolation(
                        names[f"scales_{axis.lower()}"], value, "value > 0",
                        "Magnetometer::set_scale; check_calibration_result",
                        "PX4 ignores all three scales and keeps the identity",
                    )
                )  # fmt: skip
        code = self.board_rotation if self.internal else self.rotation
        name = names["board_rotation"] if self.internal else names["rotation"]
        try:
            listed_rotation("px4", code)
        except ValueError:
            found.append(
                BoundViolation(
                    name, float(code), "-1 (internal) or a code of rotation.h (0-47)",
                    "Magnetometer::ParametersUpdate",
                    "PX4 resets it to 0 (no rotation)",
                )
            )  # fmt: skip
        if self.priority is not None:
            low, high = _PRIORITY_RANGE
            if not low <= self.priority <= high:
                found.append(
                    BoundViolation(
                        names["priority"], float(self.priority), f"{low} <= value <= {high}",
                        "Magnetometer::ParametersUpdate",
                        "PX4 resets it to the default priority",
                    )
                )  # fmt: skip
        return found

    def check(self) -> None:
        """Refuse, in one line, the first value outside a PX4 bound.

        The bounds: offsets within ``MAG_MAX_OFFSET_LEN`` (1.3 G, ``mag_calibration.cpp``),
        scales positive (``Magnetometer::set_scale``), the rotation a code of ``rotation.h``
        (or -1 for internal), the priority 0-100 (``Magnetometer::ParametersUpdate``).

        Raises
        ------
        ValueError
            Naming the parameter, its value, the bound and where the bound comes from.
        """
        found = self.violations()
        if found:
            raise ValueError(found[0].message())


_VERSION = re.compile(r"v?(\d+)\.(\d+)")


def _release(version: str) -> tuple[int, int] | None:
    """(major, minor) of a version tag (``"v1.14.0"``) or of ``ver_sw_release`` (0xAABBCCTT)."""
    text = version.strip()
    match = _VERSION.match(text)
    if match:
        return int(match.group(1)), int(match.group(2))
    try:
        number = int(text, 0)
    except ValueError:
        return None
    if number <= 0:
        return None
    # ver_sw_release: major, minor, patch, type in bytes 3..0 (ULog "ver_sw_release" info).
    return (number >> 24) & 0xFF, (number >> 16) & 0xFF


def sensor_mag_is_raw(version: str | None) -> bool:
    """Whether a ULog's ``sensor_mag`` holds readings before ``CAL_MAG*``.

    Up to v1.11 the drivers applied the calibration themselves: ``PX4Magnetometer::update``
    (``src/lib/drivers/magnetometer/PX4Magnetometer.cpp``) took offsets and scales through the
    ``MAGIOCSSCALE`` ioctl and published ``sensor_mag.x = (raw * sensitivity * scaling -
    offset) * scale``, keeping the uncalibrated value in ``x_raw``. From v1.12 the drivers
    publish ``sensor_mag`` uncalibrated and the ``sensors`` module's ``VehicleMagnetometer``
    applies ``calibration::Magnetometer::Correct`` (``src/lib/sensor_calibration/``, new in
    that release) to publish ``vehicle_magnetometer``. The ``VehicleMagnetometer`` work item was
    held back until after v1.11 (PX4 pull requests 14397 and 15235); two real logs agree: in a
    v1.11 log ``vehicle_magnetometer`` is ``sensor_mag`` turned by ``CAL_MAGn_ROT`` alone, in a
    v1.12 one it is ``Correct`` of ``sensor_mag`` (``tests/test_autopilot_px4.py``).

    Parameters
    ----------
    version : str or None
        The ULog's ``ver_sw_release`` (an integer 0xAABBCCTT, decimal or ``0x`` hex) or a
        version tag such as ``"v1.13.2"``. None or an unreadable value: taken as a current
        release (True).

    Returns
    -------
    bool
    """
    if version is None:
        return True
    release = _release(str(version))
    if release is None:
        return True
    return release >= RAW_SENSOR_MAG_SINCE
