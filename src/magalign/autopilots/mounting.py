r"""The mounting rotation of a compass, found from its alignment: a listed rotation and the rest.

An alignment ``reference ≈ H @ sensor + o`` carries the compass's readings into the
reference's frame (the body frame, where the reference is the autopilot's own frame). Its
rotation part is the polar factor :math:`Q` of :math:`H` (:math:`H = P Q`, :math:`P`
symmetric positive definite: the compass's own soft iron and gains), the rotation nearest to
:math:`H` (:func:`magalign.rotation.nearest_rotation`).

Both firmwares take a mounting rotation from a list (ArduPilot's ``enum Rotation`` in
``libraries/AP_Math/rotations.h``, set by ``COMPASS_ORIENTn``; PX4's ``enum Rotation`` in
``src/lib/conversion/rotation.h``, set by ``CAL_MAGn_ROT``), mostly in steps of 45°. The
nearest listed rotation :math:`L` is the one of smallest angle between :math:`Q` and
:math:`L`, and what is left is

.. math:: Q = E L, \qquad E = Q L^T,

a rotation applied *after* the listed one, about the reference's (body) axes. Its rotation
vector :math:`\epsilon = \log E` (axis times angle) carries a covariance from that of
:math:`H` by the delta method through the polar factor
(:func:`magalign.estimators.consistency.rotation_vector_covariance`); the rest is significant
where :math:`\epsilon^T \Sigma_\epsilon^{-1} \epsilon` is above the 0.999 quantile of
:math:`\chi^2_3` (:data:`magalign.estimators.consistency.SIGNIFICANCE_CHI2`).

The verdict names the listed rotation and the rest in words: "compass2 is mounted yaw 180°,
plus 2.3° ± 0.4° about x" where one axis holds at least :data:`DOMINANT_SHARE` of the rest's
squared angle, else its three components.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from magalign.calibration.alignment import Alignment
from magalign.estimators.consistency import (
    SIGNIFICANCE_CHI2,
    angle_stderr,
    mahalanobis,
    rotation_vector_covariance,
)
from magalign.rotation import euler_to_matrix, nearest_rotation

__all__ = [
    "DOMINANT_SHARE",
    "Listed",
    "Mounting",
    "find_mounting",
    "matrix_covariance",
    "mounting_of",
]

DOMINANT_SHARE = 0.8
"""An axis "dominates" the rest where it holds this share of its squared angle or more."""


class Listed(Protocol):
    """A firmware's listed rotation, as :mod:`magalign.autopilots.rotations` gives it."""

    @property
    def code(self) -> int:
        """The parameter's value."""

    @property
    def name(self) -> str:
        """The firmware's name of the rotation."""

    @property
    def roll(self) -> float:
        """Degrees."""

    @property
    def pitch(self) -> float:
        """Degrees."""

    @property
    def yaw(self) -> float:
        """Degrees."""

    @property
    def matrix(self) -> NDArray[np.float64]:
        """Shape ``(3, 3)``: body = matrix @ sensor."""


def angle_between(first: ArrayLike, second: ArrayLike) -> float:
    """The angle of the rotation ``first @ second.T``, radians."""
    relative = np.asarray(first, dtype=np.float64) @ np.asarray(second, dtype=np.float64).T
    return float(np.linalg.norm(Rotation.from_matrix(nearest_rotation(relative)).as_rotvec()))


def nearest(rotation: ArrayLike, listed: Iterable[Listed]) -> Listed:
    """The listed rotation of smallest angle from ``rotation``; the first of equals."""
    candidates = list(listed)
    if not candidates:
        raise ValueError("No listed rotations to choose from.")
    angles = [angle_between(rotation, item.matrix) for item in candidates]
    return candidates[int(np.argmin(np.round(angles, 12)))]


def describe(item: Listed) -> str:
    """A listed rotation in words: "yaw 180°", "roll 180°, yaw 90°", "without rotation"."""
    parts = [
        f"{axis} {_degrees(value)}°"
        for axis, value in (("roll", item.roll), ("pitch", item.pitch), ("yaw", item.yaw))
        if abs(value) > 1e-9
    ]
    return ", ".join(parts) if parts else "without rotation"


def _decimals(stderr: float | None) -> int:
    """Decimals that show a standard error to two significant digits (1 to 3 of them)."""
    if stderr is None or not stderr > 0 or not math.isfinite(stderr):
        return 1
    return max(1, min(3, 1 - math.floor(math.log10(stderr))))


def _degrees(value: float) -> str:
    return f"{value:.0f}" if abs(value - round(value)) < 1e-9 else f"{value:g}"


@dataclass(frozen=True)
class Mounting:
    r"""A compass's mounting rotation: the nearest listed one and the rest beyond it.

    Attributes
    ----------
    sensor_name : str or None
        The compass, where known.
    firmware : str
        The firmware whose list was used (``"ardupilot"``, ``"px4"``).
    rotation : numpy.ndarray
        :math:`Q`, shape ``(3, 3)``: the rotation part of the alignment's matrix.
    listed : Listed
        :math:`L`, the nearest rotation of the firmware's list.
    rest_degrees : numpy.ndarray
        Shape ``(3,)``: the rotation vector of :math:`E = Q L^T` (axis times angle, degrees)
        about the reference's (body) axes: :math:`Q = E L`, the rest applied after :math:`L`.
    rest_covariance : numpy.ndarray or None
        Covariance of :attr:`rest_degrees`, shape ``(3, 3)``, degrees²; None for a matrix
        given without a covariance.
    significance : float or None
        :math:`\epsilon^T \Sigma_\epsilon^{-1} \epsilon`, dimensionless; None without a
        covariance.
    """

    sensor_name: str | None
    firmware: str
    rotation: NDArray[np.float64]
    listed: Listed
    rest_degrees: NDArray[np.float64]
    rest_covariance: NDArray[np.float64] | None
    significance: float | None

    @property
    def rest_angle_degrees(self) -> float:
        """The rest's angle, degrees."""
        return float(np.linalg.norm(self.rest_degrees))

    @property
    def rest_stderr_degrees(self) -> NDArray[np.float64] | None:
        """Standard errors of the rest's three components, degrees; None without covariance."""
        if self.rest_covariance is None:
            return None
        return np.sqrt(np.clip(np.diag(self.rest_covariance), 0.0, None))

    @property
    def rest_angle_stderr_degrees(self) -> float | None:
        """Standard error of the rest's angle, degrees; None without covariance."""
        if self.rest_covariance is None:
            return None
        return angle_stderr(self.rest_degrees, self.rest_covariance)

    @property
    def significant(self) -> bool:
        """Whether the rest is significantly different from no rotation.

        Without a covariance: whether it is above float rounding, 1e-6°.
        """
        if self.significance is None:
            return self.rest_angle_degrees > 1e-6
        return self.significance > SIGNIFICANCE_CHI2

    def verdict(self) -> str:
        """The mounting in words: "compass2 is mounted yaw 180°, plus 2.3° ± 0.4° about x"."""
        who = self.sensor_name or "the compass"
        head = f"{who} is mounted {describe(self.listed)}"
        angle = self.rest_angle_degrees
        stderr = self.rest_angle_stderr_degrees
        if stderr is not None and not self.significant:
            d = _decimals(stderr)
            return f"{head} (the rest, {angle:.{d}f}° ± {stderr:.{d}f}°, is not significant)"
        if stderr is None and angle < 0.005:
            return head
        share = np.square(self.rest_degrees) / max(angle**2, 1e-300)
        axis = int(np.argmax(share))
        if share[axis] >= DOMINANT_SHARE:
            value = float(self.rest_degrees[axis])
            sign = "" if value >= 0 else "−"
            d = _decimals(stderr)
            spread = "" if stderr is None else f" ± {stderr:.{d}f}°"
            return f"{head}, plus {abs(value):.{d}f}°{spread} about {sign}{'xyz'[axis]}"
        errors = self.rest_stderr_degrees
        d = _decimals(None if errors is None else float(np.min(errors)))
        components = ", ".join(f"{value:+.{d}f}°" for value in self.rest_degrees)
        spread = "" if errors is None else " ± (" + ", ".join(f"{e:.{d}f}°" for e in errors) + ")"
        return f"{head}, plus ({components}){spread} about x, y, z"


def mounting_of(
    matrix: ArrayLike,
    listed: Sequence[Listed],
    *,
    firmware: str,
    covariance: ArrayLike | None = None,
    sensor_name: str | None = None,
) -> Mounting:
    """The mounting of a compass whose readings ``matrix`` carries into the body frame.

    Parameters
    ----------
    matrix : array_like
        :math:`H`, shape ``(3, 3)``, with a positive determinant: body ≈ H @ sensor.
    listed : sequence of Listed
        The firmware's listed rotations.
    firmware : str
        The firmware's name, recorded.
    covariance : array_like, optional
        Covariance of :math:`H`'s entries row by row, shape ``(9, 9)``.
    sensor_name : str, optional
        The compass's name, for the verdict.

    Returns
    -------
    Mounting

    Raises
    ------
    ValueError
        For a matrix that is not ``(3, 3)`` and finite, or whose determinant is not positive
        (a reflection: an axis of the compass reversed, which no mounting rotation undoes).
    """
    h = np.asarray(matrix, dtype=np.float64)
    if h.shape != (3, 3) or not np.all(np.isfinite(h)):
        raise ValueError(f"Expected a finite (3, 3) matrix, got shape {h.shape}.")
    determinant = float(np.linalg.det(h))
    if not determinant > 0:
        raise ValueError(
            f"The matrix's determinant is {determinant:.3g}: it reverses an axis (a "
            "reflection), which no mounting rotation undoes; check the compass's axis signs."
        )
    q = nearest_rotation(h)
    chosen = nearest(q, listed)
    if covariance is None:
        rest = Rotation.from_matrix(nearest_rotation(q @ chosen.matrix.T)).as_rotvec()
        rest_covariance = None
        significance = None
    else:
        rest, phi_covariance = rotation_vector_covariance(h, covariance, after=chosen.matrix)
        significance = mahalanobis(rest, phi_covariance)
        rest_covariance = np.rad2deg(np.rad2deg(phi_covariance))
    return Mounting(
        sensor_name=sensor_name,
        firmware=firmware,
        rotation=q,
        listed=chosen,
        rest_degrees=np.rad2deg(np.asarray(rest, dtype=np.float64)),
        rest_covariance=rest_covariance,
        significance=significance,
    )


def matrix_covariance(alignment: Alignment) -> NDArray[np.float64] | None:
    r"""Covariance of an alignment's matrix entries row by row, ``(9, 9)``; None where unknown.

    For the linear and affine models it is the leading block of :attr:`Alignment.covariance`.
    For the rotation model, whose covariance is over the Euler angles :math:`e`, it is
    :math:`J \Sigma_e J^T` with :math:`J = \partial \operatorname{vec} H / \partial e`
    (central differences of :func:`magalign.rotation.euler_to_matrix`).
    """
    if alignment.covariance is None:
        return None
    if alignment.model != "rotation":
        return np.asarray(alignment.covariance[:9, :9], dtype=np.float64)
    angles = alignment.euler
    step = 1e-7  # radians: the cube root of float64's precision, central differences
    jacobian = np.empty((9, 3))
    for index in range(3):
        delta = np.zeros(3)
        delta[index] = step
        forward = euler_to_matrix(*(angles + delta))
        backward = euler_to_matrix(*(angles - delta))
        jacobian[:, index] = ((forward - backward) / (2.0 * step)).ravel()
    return np.asarray(jacobian @ alignment.covariance @ jacobian.T, dtype=np.float64)


def find_mounting(alignment: Alignment | ArrayLike, *, firmware: str) -> Mounting:
    """The mounting of a compass from its alignment to the body frame (or a plain matrix).

    Parameters
    ----------
    alignment : Alignment or array_like
        The compass's alignment to the reference (its matrix's covariance, the leading 9×9
        block, gives the rest's standard error), or a ``(3, 3)`` matrix alone.
    firmware : {"ardupilot", "px4"}
        Whose list of rotations to use.

    Returns
    -------
    Mounting
    """
    from magalign.autopilots.rotations import listed_rotations

    listed = listed_rotations(firmware)
    if isinstance(alignment, Alignment):
        return mounting_of(
            alignment.matrix,
            listed,
            firmware=firmware,
            covariance=matrix_covariance(alignment),
            sensor_name=alignment.sensor_name,
        )
    return mounting_of(alignment, listed, firmware=firmware)
