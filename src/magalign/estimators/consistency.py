r"""Naming the compass that disagrees: pairwise angles and scales, or headings against attitude.

Two ways to tell which of several compasses on one body is wrong.

**Three or more compasses** (:func:`compare_compasses`). Every pair is fitted,
``first ≈ H @ second + o`` (:func:`magalign.fit_alignment`, model ``"affine"``), on readings
taken row for row. The rotation part of :math:`H` is its polar factor :math:`Q`
(:math:`H = P Q`, :math:`P` symmetric positive definite; :math:`Q` is the rotation nearest to
:math:`H`, :func:`magalign.rotation.nearest_rotation`), and the pair's angle is that of
:math:`Q`, :math:`\theta = \lVert \phi \rVert` with :math:`\phi = \log Q` its rotation vector;
the pair's scale ratio is the geometric mean of :math:`H`'s singular values,
:math:`\lvert \det H \rvert^{1/3}`. The covariance of :math:`\phi` follows from that of
:math:`H` by the delta method, :math:`\Sigma_\phi = J \Sigma_H J^T` with :math:`J =
\partial \phi / \partial \operatorname{vec} H` (central differences through the polar factor,
:func:`rotation_vector_covariance`), and the angle's standard error is
:math:`\sqrt{\hat\phi^T \Sigma_\phi \hat\phi}`.

A pair *disagrees* when its rotation is both significant and large: its Mahalanobis distance
:math:`\phi^T \Sigma_\phi^{-1} \phi` is above the 0.999 quantile of :math:`\chi^2_3`
(:data:`SIGNIFICANCE_CHI2`: a pair that truly agrees is called different once in a thousand)
and :math:`\theta` is above ``angle_limit_degrees`` (default :data:`ANGLE_LIMIT_DEGREES`); or
its scale ratio is off 1 by more than ``scale_limit`` (default :data:`SCALE_LIMIT`) and by
more than :data:`SIGNIFICANCE_Z` standard errors. The compass at fault is the one whose pairs
all disagree while the pairs among the others all agree; where no single compass explains the
disagreements, none is named.

The absolute limits are stricter than ArduPilot's own pre-arm check, which only catches gross
errors: ``Compass::consistent()`` (``libraries/AP_Compass/AP_Compass.cpp``, called by
``AP_Arming::compass_checks`` in ``libraries/AP_Arming/AP_Arming.cpp``, "Compasses
inconsistent") compares each compass's corrected field with the primary's and fails at an angle
of ``AP_COMPASS_MAX_XYZ_ANG_DIFF`` = 90° in 3D, ``AP_COMPASS_MAX_XY_ANG_DIFF`` = 60° in the
horizontal plane, or a horizontal difference of ``AP_COMPASS_MAX_XY_LENGTH_DIFF`` = 200 mGauss
(``libraries/AP_Compass/AP_Compass.h``). A compass mounted 10° off passes those checks and
gives a heading up to 10° wrong: :data:`ANGLE_LIMIT_DEGREES` is the error this module calls
worth acting on.

**Two compasses and an attitude** (:func:`compare_headings`). Each compass's reading in the
body frame (corrected, as the autopilot uses it) is levelled by the attitude's roll and pitch,
:math:`m_h = R_y(\theta) R_x(\phi) m` (NED, :math:`R = R_z(\psi) R_y(\theta) R_x(\phi)` body to
earth), and its magnetic heading is :math:`\operatorname{atan2}(-m_{h,y}, m_{h,x})` plus the
declination. Its difference from the attitude's yaw is summarised by the circular mean
:math:`\bar d = \operatorname{atan2}(\overline{\sin d}, \overline{\cos d})` and the circular
standard deviation :math:`\sqrt{-2 \ln \bar R}` (:math:`\bar R` the mean resultant length).
The compass farther from the attitude is named where the two differ significantly and by more
than the limit. Where the attitude's yaw was itself estimated from these compasses (an EKF
fusing them, the usual case), it leans towards them: the comparison is weaker, and the summary
says so.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from magalign.errors import option
from magalign.estimators.alignment import fit_alignment
from magalign.rotation import nearest_rotation

__all__ = [
    "ANGLE_LIMIT_DEGREES",
    "SCALE_LIMIT",
    "SIGNIFICANCE_CHI2",
    "SIGNIFICANCE_Z",
    "SPREAD_RATIO",
    "CompassConsistency",
    "HeadingAgreement",
    "HeadingConsistency",
    "PairAgreement",
    "compare_compasses",
    "compare_headings",
    "polar_rotation_vector",
    "rotation_vector_covariance",
]

SIGNIFICANCE_CHI2 = 16.266
"""The 0.999 quantile of :math:`\\chi^2_3`: a rotation vector this far (in its own standard
errors) from zero is called significant, wrongly once in a thousand pairs that agree."""

SIGNIFICANCE_Z = 3.29
"""The two-sided 0.999 quantile of the standard normal, for one number (a scale ratio)."""

ANGLE_LIMIT_DEGREES = 2.0
"""Default absolute limit on a pair's angle, degrees: a mounting error that gives a heading
error of up to 2°, about what a calibrated compass's heading is trusted to; well below ArduPilot's
gross 60° / 90° checks (module docstring)."""

SCALE_LIMIT = 0.05
"""Default absolute limit on a pair's scale ratio's departure from 1 (5 %): 25 mGauss on a
500 mGauss field, an eighth of ArduPilot's 200 mGauss horizontal-length check."""

SPREAD_RATIO = 2.0
"""A compass whose heading difference from the attitude's yaw spreads this many times wider than
the other's (and wider by more than the angle limit) is named: its error changes with the
attitude, as a mounting turned about a tilted axis, or soft iron left uncorrected, makes it."""

_STEP = 1e-7
"""Relative step of the central differences through the polar factor (of the matrix's norm):
about the cube root of float64's precision, where the truncation and rounding errors balance."""

_COMPASS_NAME = re.compile(r"^compass([1-9])$")
_MAG_NAME = re.compile(r"^mag([0-9])$")


def polar_rotation_vector(matrix: ArrayLike) -> NDArray[np.float64]:
    """The rotation vector of the polar factor of ``matrix``, radians.

    Parameters
    ----------
    matrix : array_like
        Shape ``(3, 3)``, with a positive determinant.

    Returns
    -------
    numpy.ndarray
        Shape ``(3,)``: axis times angle (radians) of the rotation :math:`Q` nearest to the
        matrix, :math:`H = P Q = Q P'` with :math:`P, P'` symmetric positive definite.
    """
    rotation = nearest_rotation(np.asarray(matrix, dtype=np.float64))
    return np.asarray(Rotation.from_matrix(rotation).as_rotvec(), dtype=np.float64)


def rotation_vector_covariance(
    matrix: ArrayLike,
    covariance: ArrayLike,
    *,
    after: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""A rotation vector through the polar factor and its covariance, by the delta method.

    The function is :math:`\phi(H) = \log(Q(H) L^T)`, :math:`Q` the polar factor of
    :math:`H` and :math:`L` a fixed rotation (``after``, default the identity): the rotation
    that remains after :math:`L`, about the axes of :math:`H`'s output frame, with
    :math:`Q = \exp([\phi]_\times) L`. Then :math:`\Sigma_\phi = J \Sigma_H J^T` with
    :math:`J = \partial \phi / \partial \operatorname{vec} H` by central differences.

    Parameters
    ----------
    matrix : array_like
        :math:`H`, shape ``(3, 3)``.
    covariance : array_like
        Covariance of :math:`H`'s entries row by row, shape ``(9, 9)`` (the leading block of
        an alignment's covariance).
    after : array_like, optional
        :math:`L`, a rotation, shape ``(3, 3)``.

    Returns
    -------
    phi : numpy.ndarray
        Shape ``(3,)``, radians.
    covariance : numpy.ndarray
        Shape ``(3, 3)``, radians².
    """
    h = np.asarray(matrix, dtype=np.float64)
    sigma = np.asarray(covariance, dtype=np.float64)
    listed = np.eye(3) if after is None else np.asarray(after, dtype=np.float64)

    def phi(value: NDArray[np.float64]) -> NDArray[np.float64]:
        rest = nearest_rotation(value) @ listed.T
        return np.asarray(Rotation.from_matrix(rest).as_rotvec(), dtype=np.float64)

    centre = phi(h)
    step = _STEP * max(float(np.linalg.norm(h)), 1.0)
    jacobian = np.empty((3, 9))
    for index in range(9):
        delta = np.zeros(9)
        delta[index] = step
        jacobian[:, index] = (phi(h + delta.reshape(3, 3)) - phi(h - delta.reshape(3, 3))) / (
            2.0 * step
        )
    return centre, jacobian @ sigma @ jacobian.T


def angle_stderr(phi: NDArray[np.float64], covariance: NDArray[np.float64]) -> float:
    """Standard error of ``|phi|``: along its axis, or the RMS of all three where it is zero."""
    angle = float(np.linalg.norm(phi))
    if angle < 1e-12:
        return float(np.sqrt(np.trace(covariance) / 3.0))
    axis = phi / angle
    return float(np.sqrt(max(float(axis @ covariance @ axis), 0.0)))


def mahalanobis(phi: NDArray[np.float64], covariance: NDArray[np.float64]) -> float:
    r""":math:`\phi^T \Sigma^{-1} \phi` (infinite where Σ is singular and φ is not zero)."""
    try:
        return float(phi @ np.linalg.solve(covariance, phi))
    except np.linalg.LinAlgError:
        return 0.0 if not np.any(phi) else math.inf


@dataclass(frozen=True)
class PairAgreement:
    r"""How two compasses agree: ``first ≈ H @ second + o``.

    Attributes
    ----------
    first, second : str
        The compasses' names.
    angle_degrees : float
        Angle of the rotation part of :math:`H`, degrees.
    angle_stderr_degrees : float
        Its standard error, degrees (delta method through the polar factor).
    rotation_vector_degrees : numpy.ndarray
        Shape ``(3,)``: axis times angle of the rotation part, degrees, in ``first``'s frame.
    significance : float
        :math:`\phi^T \Sigma_\phi^{-1} \phi`, dimensionless (:math:`\chi^2_3` where the
        pair agrees).
    scale_ratio : float
        Geometric mean of :math:`H`'s singular values: ``first``'s field over ``second``'s.
    scale_stderr : float
        Its standard error (delta method).
    disagrees : bool
        The angle or the scale is both significant and beyond its limit (module docstring).
    """

    first: str
    second: str
    angle_degrees: float
    angle_stderr_degrees: float
    rotation_vector_degrees: NDArray[np.float64]
    significance: float
    scale_ratio: float
    scale_stderr: float
    disagrees: bool


@dataclass(frozen=True)
class CompassConsistency:
    """Which of three or more compasses disagrees with the rest (:func:`compare_compasses`).

    Attributes
    ----------
    names : tuple of str
        The compasses, in the order given.
    pairs : tuple of PairAgreement
        Every pair, ``(names[i], names[j])`` with ``i < j``.
    outlier : str or None
        The compass whose pairs all disagree while the others' pairs agree; None where all
        agree or no single compass explains the disagreements.
    angle_limit_degrees : float
        The absolute angle limit used, degrees.
    scale_limit : float
        The absolute scale limit used (a fraction).
    """

    names: tuple[str, ...]
    pairs: tuple[PairAgreement, ...]
    outlier: str | None
    angle_limit_degrees: float
    scale_limit: float

    def pair(self, first: str, second: str) -> PairAgreement:
        """The agreement of two compasses, in either order."""
        for item in self.pairs:
            if {item.first, item.second} == {first, second}:
                return item
        raise ValueError(f"No pair of {first!r} and {second!r}; compasses: {self.names}.")

    def summary(self) -> str:
        """The verdict in words, with each pair's angle and scale ratio and what to do."""
        lines = []
        if self.outlier is not None:
            bad = [p for p in self.pairs if self.outlier in (p.first, p.second)]
            good = [p for p in self.pairs if self.outlier not in (p.first, p.second)]
            others = [name for name in self.names if name != self.outlier]
            worst = max(p.angle_degrees for p in bad)
            least = min(p.angle_degrees for p in bad)
            within = max(p.angle_degrees for p in good)
            scales = [abs(p.scale_ratio - 1.0) for p in bad]
            spread = (
                f"{_angle(least)}°"
                if worst - least < 0.05
                else f"{_angle(least)}° to {_angle(worst)}°"
            )
            rest = "the other two" if len(others) == 2 else f"the other {len(others)}"
            scale_text = ""
            if max(scales) > self.scale_limit:
                scale_text = f" and in scale by up to {100 * max(scales):.0f} %"
            lines.append(
                f"{self.outlier} disagrees with {rest} by {spread}{scale_text} (they agree "
                f"within {_angle(within)}°): {_advice(self.outlier)}."
            )
        elif not any(p.disagrees for p in self.pairs):
            lines.append(
                f"All {len(self.names)} compasses agree within "
                f"{_angle(max(p.angle_degrees for p in self.pairs))}° and "
                f"{100 * max(abs(p.scale_ratio - 1) for p in self.pairs):.1f} % in scale."
            )
        else:
            far = ", ".join(f"{p.first}-{p.second}" for p in self.pairs if p.disagrees)
            lines.append(
                f"No single compass explains the disagreements ({far}): check every "
                "compass's mounting rotation and calibration."
            )
        for p in self.pairs:
            d = _decimals(p.angle_stderr_degrees, 2)
            e = _decimals(p.scale_stderr, 4)
            lines.append(
                f"  {p.first} vs {p.second}: {p.angle_degrees:.{d}f}° ± "
                f"{p.angle_stderr_degrees:.{d}f}°, scale {p.scale_ratio:.{e}f} ± "
                f"{p.scale_stderr:.{e}f}{'  (disagree)' if p.disagrees else ''}"
            )
        return "\n".join(lines)


def _decimals(stderr: float, least: int) -> int:
    """Decimals that show a standard error to two significant digits (``least`` to 6)."""
    if not (math.isfinite(stderr) and stderr > 0):
        return least
    return max(least, min(6, 1 - math.floor(math.log10(stderr))))


def _angle(degrees: float) -> str:
    """An angle for a sentence: one decimal from 1° up, two below (0.04°, not 0.0°)."""
    return f"{degrees:.1f}" if degrees >= 0.95 else f"{degrees:.2f}"


def _advice(name: str) -> str:
    """What to do about a compass that disagrees, in its autopilot's parameters."""
    match = _COMPASS_NAME.match(name)
    if match:
        n = match.group(1)
        return f"check its COMPASS_ORIENT{n}, or disable it with COMPASS_USE{n} = 0"
    match = _MAG_NAME.match(name)
    if match:
        n = match.group(1)
        return f"check its CAL_MAG{n}_ROT, or disable it with CAL_MAG{n}_PRIO = 0"
    return "check its mounting rotation and calibration, or leave it out"


def _as_readings(readings: Mapping[str, ArrayLike]) -> dict[str, NDArray[np.float64]]:
    arrays = {}
    for name, values in readings.items():
        array = np.asarray(values, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] != 3:
            raise ValueError(
                f"Expected the readings of {name!r} to have shape (N, 3), got {array.shape}."
            )
        arrays[str(name)] = array
    rows = {array.shape[0] for array in arrays.values()}
    if len(rows) > 1:
        counts = ", ".join(f"{name} {array.shape[0]}" for name, array in arrays.items())
        raise ValueError(f"The compasses' readings must be row for row; rows: {counts}.")
    return arrays


def _pair(
    first: str,
    second: str,
    readings: Mapping[str, NDArray[np.float64]],
    unit: str,
    angle_limit: float,
    scale_limit: float,
) -> PairAgreement:
    fit = fit_alignment(
        readings[first],
        readings[second],
        model="affine",
        unit=unit,
        reference_name=first,
        sensor_name=second,
    )
    h = fit.matrix
    # An affine fit always has a covariance; zeros only keep the types whole.
    sigma = np.zeros((9, 9)) if fit.covariance is None else fit.covariance[:9, :9]
    phi, phi_covariance = rotation_vector_covariance(h, sigma)
    angle = math.degrees(float(np.linalg.norm(phi)))
    stderr = math.degrees(angle_stderr(phi, phi_covariance))
    distance = mahalanobis(phi, phi_covariance)
    # Scale ratio s = |det H|^(1/3): d s / d H = s/3 · H^-T.
    scale = abs(float(np.linalg.det(h))) ** (1.0 / 3.0)
    gradient = (scale / 3.0) * np.linalg.inv(h).T.ravel()
    scale_stderr = float(np.sqrt(max(float(gradient @ sigma @ gradient), 0.0)))
    turned = distance > SIGNIFICANCE_CHI2 and angle > angle_limit
    scaled = abs(scale - 1.0) > scale_limit and abs(scale - 1.0) > SIGNIFICANCE_Z * scale_stderr
    return PairAgreement(
        first=first,
        second=second,
        angle_degrees=angle,
        angle_stderr_degrees=stderr,
        rotation_vector_degrees=np.rad2deg(phi),
        significance=distance,
        scale_ratio=scale,
        scale_stderr=scale_stderr,
        disagrees=bool(turned or scaled),
    )


def compare_compasses(
    readings: Mapping[str, ArrayLike],
    *,
    unit: str = "nT",
    angle_limit_degrees: float = ANGLE_LIMIT_DEGREES,
    scale_limit: float = SCALE_LIMIT,
) -> CompassConsistency:
    """Which of three or more compasses disagrees with the rest.

    Parameters
    ----------
    readings : mapping of str to array_like
        Each compass's readings, shape ``(N, 3)``, row for row (taken together), in ``unit``:
        raw or calibrated, as long as all are alike. The recording must turn the body enough
        to determine each pair's affine fit (several orientations, not one axis only).
    unit : str, optional
        Unit of the readings (default ``"nT"``).
    angle_limit_degrees : float, optional
        A pair whose rotation is significant and above this angle disagrees (default
        :data:`ANGLE_LIMIT_DEGREES`).
    scale_limit : float, optional
        A pair whose scale ratio is significantly off 1 by more than this fraction disagrees
        (default :data:`SCALE_LIMIT`).

    Returns
    -------
    CompassConsistency
        Every pair's angle and scale, and the compass at fault where one is.

    Raises
    ------
    ValueError
        For fewer than three compasses, readings not ``(N, 3)`` or not row for row, or
        limits that are not positive.
    """
    arrays = _as_readings(readings)
    if len(arrays) < 3:
        raise ValueError(
            f"Naming the compass at fault takes three or more compasses, got {len(arrays)}; "
            "for two, compare each with the attitude's yaw (compare_headings)."
        )
    if not (math.isfinite(angle_limit_degrees) and angle_limit_degrees > 0):
        raise ValueError(
            f"Expected {option('angle_limit_degrees')} to be positive, got {angle_limit_degrees!r}."
        )
    if not (math.isfinite(scale_limit) and scale_limit > 0):
        raise ValueError(f"Expected {option('scale_limit')} to be positive, got {scale_limit!r}.")
    names = tuple(arrays)
    pairs = tuple(
        _pair(a, b, arrays, unit, angle_limit_degrees, scale_limit)
        for i, a in enumerate(names)
        for b in names[i + 1 :]
    )
    return CompassConsistency(
        names=names,
        pairs=pairs,
        outlier=_outlier(names, pairs),
        angle_limit_degrees=angle_limit_degrees,
        scale_limit=scale_limit,
    )


def _outlier(names: Sequence[str], pairs: Sequence[PairAgreement]) -> str | None:
    """The one compass whose pairs all disagree while all the others' pairs agree."""
    found = [
        name for name in names if all(p.disagrees == (name in (p.first, p.second)) for p in pairs)
    ]
    return found[0] if len(found) == 1 else None


@dataclass(frozen=True)
class HeadingAgreement:
    """One compass's heading against the attitude's yaw.

    Attributes
    ----------
    name : str
        The compass.
    mean_difference_degrees : float
        Circular mean of (compass heading − attitude yaw), degrees in (−180, 180].
    spread_degrees : float
        Circular standard deviation of the difference, degrees.
    stderr_degrees : float
        Standard error of the mean difference, degrees: the spread over √N (rows taken as
        independent, which overstates what correlated rows know).
    n_samples : int
        Rows used (those whose levelled horizontal field is not zero).
    """

    name: str
    mean_difference_degrees: float
    spread_degrees: float
    stderr_degrees: float
    n_samples: int


@dataclass(frozen=True)
class HeadingConsistency:
    """Two compasses' headings against an attitude (:func:`compare_headings`).

    Attributes
    ----------
    compasses : tuple of HeadingAgreement
        Each compass's agreement with the attitude.
    outlier : str or None
        The compass farther from the attitude, where the two differ significantly and by more
        than :attr:`angle_limit_degrees`, or whose difference wanders with the attitude (its
        spread above the other's by more than that limit and :data:`SPREAD_RATIO` times);
        else None.
    wanders : bool
        Whether the outlier was named for its spread rather than its mean.
    difference_degrees : float
        Circular difference of their mean differences (first − second), degrees.
    angle_limit_degrees : float
        The absolute limit used, degrees.
    yaw_from_compasses : bool
        Whether the attitude's yaw was estimated from these compasses (a weaker comparison).
    declination_degrees : float
        The declination added to each magnetic heading, degrees.
    """

    compasses: tuple[HeadingAgreement, ...]
    outlier: str | None
    wanders: bool
    difference_degrees: float
    angle_limit_degrees: float
    yaw_from_compasses: bool
    declination_degrees: float

    def summary(self) -> str:
        """The verdict in words, each compass's mean difference and spread, what to do."""
        first, second = self.compasses
        if self.outlier is not None and self.wanders:
            bad = first if self.outlier == first.name else second
            good = second if bad is first else first
            head = (
                f"{bad.name}'s heading wanders from the attitude's yaw by "
                f"{bad.spread_degrees:.1f}° as the vehicle turns, {good.name}'s by "
                f"{good.spread_degrees:.1f}°: {_advice(bad.name)}."
            )
        elif self.outlier is not None:
            bad = first if self.outlier == first.name else second
            good = second if bad is first else first
            head = (
                f"{bad.name}'s heading is {bad.mean_difference_degrees:+.1f}° off the "
                f"attitude's yaw, {good.name}'s {good.mean_difference_degrees:+.1f}°: "
                f"{_advice(bad.name)}."
            )
        else:
            head = (
                f"{first.name} and {second.name} agree on heading within "
                f"{abs(self.difference_degrees):.1f}°."
            )
        lines = [head]
        for item in self.compasses:
            d = _decimals(item.stderr_degrees, 2)
            lines.append(
                f"  {item.name}: {item.mean_difference_degrees:+.{d}f}° ± "
                f"{item.stderr_degrees:.{d}f}° from the attitude's yaw, spread "
                f"{item.spread_degrees:.2f}° over {item.n_samples} rows"
            )
        if self.yaw_from_compasses:
            lines.append(
                "  The attitude's yaw was estimated from these compasses, so it leans towards "
                "them: the comparison is weaker than against an independent heading."
            )
        return "\n".join(lines)


def _circular(angles: NDArray[np.float64]) -> tuple[float, float]:
    """Circular mean (radians, in (−π, π]) and circular standard deviation (radians)."""
    s, c = float(np.mean(np.sin(angles))), float(np.mean(np.cos(angles)))
    resultant = min(math.hypot(s, c), 1.0)
    # + 0.0 turns the -0.0 of a resultant of exactly 1 into 0.
    spread = math.sqrt(-2.0 * math.log(resultant)) + 0.0 if resultant > 0 else math.inf
    return math.atan2(s, c), spread


def tilt_compensated_heading(
    field: ArrayLike, roll: ArrayLike, pitch: ArrayLike
) -> NDArray[np.float64]:
    """Magnetic heading of a body-frame field levelled by roll and pitch (NED), radians.

    Parameters
    ----------
    field : array_like
        Shape ``(N, 3)``, the field in the body frame (x forward, y right, z down), any unit.
    roll, pitch : array_like
        Shape ``(N,)``, radians.

    Returns
    -------
    numpy.ndarray
        Shape ``(N,)``, radians in (−π, π]: ``atan2(-m_y, m_x)`` of ``R_y(pitch) R_x(roll) m``.
    """
    m = np.asarray(field, dtype=np.float64)
    phi = np.asarray(roll, dtype=np.float64)
    theta = np.asarray(pitch, dtype=np.float64)
    cr, sr, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    # R_x(roll) then R_y(pitch): the body's horizontal components in the level frame.
    y = cr * m[:, 1] - sr * m[:, 2]
    z = sr * m[:, 1] + cr * m[:, 2]
    x = cp * m[:, 0] + sp * z
    return np.asarray(np.arctan2(-y, x), dtype=np.float64)


def compare_headings(
    readings: Mapping[str, ArrayLike],
    attitude: ArrayLike,
    *,
    declination_degrees: float = 0.0,
    yaw_from_compasses: bool = True,
    angle_limit_degrees: float = ANGLE_LIMIT_DEGREES,
) -> HeadingConsistency:
    """Two compasses' headings against the attitude's yaw, and which one disagrees.

    Parameters
    ----------
    readings : mapping of str to array_like
        Two compasses' readings in the body frame (x forward, y right, z down), shape
        ``(N, 3)``, row for row with ``attitude``, any one unit: corrected readings, as the
        autopilot uses them.
    attitude : array_like
        Shape ``(N, 3)``: roll, pitch, yaw in degrees (NED, ``R = Rz(yaw) Ry(pitch) Rx(roll)``
        from body to earth), as ArduPilot's ``ATT`` logs them.
    declination_degrees : float, optional
        Added to each magnetic heading to make it true (default 0: the differences then hold
        minus the declination, alike for both compasses).
    yaw_from_compasses : bool, optional
        Whether the attitude's yaw was estimated from these compasses (default True, as an EKF
        fusing them does); the summary then says the comparison is weaker.
    angle_limit_degrees : float, optional
        The compasses disagree where their mean differences differ by more than this and by
        more than :data:`SIGNIFICANCE_Z` standard errors (default :data:`ANGLE_LIMIT_DEGREES`).

    Returns
    -------
    HeadingConsistency

    Raises
    ------
    ValueError
        For other than two compasses, arrays of the wrong shape or not row for row.
    """
    arrays = _as_readings(readings)
    if len(arrays) != 2:
        raise ValueError(
            f"Comparing headings with the attitude takes two compasses, got {len(arrays)}; "
            "for three or more, compare them pairwise (compare_compasses)."
        )
    angles = np.asarray(attitude, dtype=np.float64)
    rows = next(iter(arrays.values())).shape[0]
    if angles.shape != (rows, 3):
        raise ValueError(
            f"Expected `attitude` to have shape ({rows}, 3) (roll, pitch, yaw in degrees, row "
            f"for row with the readings), got {angles.shape}."
        )
    if not (math.isfinite(angle_limit_degrees) and angle_limit_degrees > 0):
        raise ValueError(
            f"Expected {option('angle_limit_degrees')} to be positive, got {angle_limit_degrees!r}."
        )
    roll, pitch, yaw = np.deg2rad(angles).T
    items = []
    for name, field in arrays.items():
        heading = tilt_compensated_heading(field, roll, pitch) + math.radians(declination_degrees)
        horizontal = np.hypot(field[:, 0], field[:, 1]) > 0
        mean, spread = _circular((heading - yaw)[horizontal])
        count = int(np.count_nonzero(horizontal))
        items.append(
            HeadingAgreement(
                name=name,
                mean_difference_degrees=math.degrees(mean),
                spread_degrees=math.degrees(spread),
                stderr_degrees=math.degrees(spread) / math.sqrt(max(count, 1)),
                n_samples=count,
            )
        )
    first, second = items
    difference = (
        first.mean_difference_degrees - second.mean_difference_degrees + 180.0
    ) % 360.0 - 180.0
    combined = math.hypot(first.stderr_degrees, second.stderr_degrees)
    outlier = None
    wanders = False
    if abs(difference) > angle_limit_degrees and abs(difference) > SIGNIFICANCE_Z * combined:
        far = max(items, key=lambda item: abs(item.mean_difference_degrees))
        outlier = far.name
    else:
        # A compass turned off its setting about a tilted axis, or with soft iron left in it,
        # errs by an angle that changes with the attitude: its mean may match, its spread not.
        wide, narrow = sorted(items, key=lambda item: item.spread_degrees, reverse=True)
        excess = wide.spread_degrees - narrow.spread_degrees
        if (
            excess > angle_limit_degrees
            and wide.spread_degrees > SPREAD_RATIO * narrow.spread_degrees
        ):
            outlier, wanders = wide.name, True
    return HeadingConsistency(
        compasses=(first, second),
        outlier=outlier,
        wanders=wanders,
        difference_degrees=difference,
        angle_limit_degrees=angle_limit_degrees,
        yaw_from_compasses=yaw_from_compasses,
        declination_degrees=declination_degrees,
    )
