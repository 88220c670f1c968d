r"""Rotations chained through a middle frame, and two estimates of one rotation compared.

A magnetometer is aligned to an optical tracker's body frame directly, or through the
gyroscope: magnetometer to gyroscope, then gyroscope to optical. With :math:`R_i` carrying
frame A into B and :math:`R_o` carrying B into C, the chain carries A into C,
:math:`R = R_o R_i`.

Errors. An estimate's error is a small turn on the left, :math:`\hat R = \exp([\delta]_\times)
R` (:mod:`magalign.rotation`), whose covariance follows from that of the Euler angles
:math:`C_e` as :math:`C_\delta = T C_e T^T` (:func:`magalign.rotation.euler_rate_matrix`). For
the chain,

.. math::

    \exp([\delta_o]_\times) R_o \exp([\delta_i]_\times) R_i
    = \exp([\delta_o]_\times) \exp([R_o \delta_i]_\times) R_o R_i ,

so that to first order, for independent errors, :math:`\delta = \delta_o + R_o \delta_i` and
:math:`C_\delta = C_o + R_o C_i R_o^T`; in the chain's Euler angles :math:`T^{-1} C_\delta
T^{-T}` (:func:`magalign.rotation.turn_to_euler`).

Comparison. Two estimates :math:`R_1, R_2` of one rotation differ by
:math:`D = R_1 R_2^T = \exp([\varphi]_\times)`, a turn in the frame both carry into. With
:math:`R_1 = \exp([\delta_1]) \bar R_1` and the same for the second, :math:`D = \exp([\delta_1])
\exp(-[D \delta_2]) \bar D`, and the turn's error is :math:`J_l(\varphi)^{-1} (\delta_1 - D
\delta_2)`, :math:`J_l` the left Jacobian of SO(3) [1]_ (the identity to first order in
:math:`\varphi`). Its covariance :math:`C_\varphi` gives the Mahalanobis distance
:math:`d^2 = \varphi^T C_\varphi^{-1} \varphi`, distributed as :math:`\chi^2(3)` where the two
estimates agree and their errors are independent and as stated.

Both assume independent errors: two estimates from the same recording share its noise (an
optical attitude used by both paths), and then agree better than the distance says.

References
----------
.. [1] T. D. Barfoot, *State Estimation for Robotics*, Cambridge University Press, 2017,
   section 7.1.3 (the left Jacobian of SO(3)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from magalign._linalg import symmetric
from magalign._validation import as_matrix
from magalign.calibration.alignment import Alignment
from magalign.calibration.body import BodyAlignment
from magalign.calibration.delay import DelayFit
from magalign.errors import option
from magalign.rotation import (
    euler_rate_matrix,
    matrix_to_euler,
    nearest_rotation,
    skew,
    turn_to_euler,
)

__all__ = ["RotationDifference", "RotationEstimate", "chain_rotations", "rotation_difference"]

_EULER_NAMES = ("alpha", "beta", "gamma")

# A rotation given as a matrix must be one to this accuracy (the fits' are to rounding).
_ORTHOGONALITY_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class RotationEstimate:
    """A rotation with the covariance of its Euler angles (magalign.rotation's Z-Y-X).

    Attributes
    ----------
    matrix : numpy.ndarray
        The rotation, ``(3, 3)``.
    covariance : numpy.ndarray
        Covariance of the Euler angles ``alpha, beta, gamma``, rad², ``(3, 3)``.
    """

    matrix: NDArray[np.float64]
    covariance: NDArray[np.float64]

    @property
    def euler(self) -> NDArray[np.float64]:
        """``[alpha, beta, gamma]``, rad, ``(3,)``."""
        return matrix_to_euler(self.matrix)

    @property
    def euler_degrees(self) -> NDArray[np.float64]:
        """The Euler angles in degrees, ``(3,)``."""
        return np.degrees(self.euler)

    @property
    def stderr_degrees(self) -> NDArray[np.float64]:
        """Standard errors of the Euler angles, degrees, ``(3,)``."""
        return np.degrees(np.sqrt(np.clip(np.diag(self.covariance), 0.0, None)))

    @property
    def turn_covariance(self) -> NDArray[np.float64]:
        r"""Covariance of the small turn on the left, :math:`T C_e T^T`, rad², ``(3, 3)``."""
        rate = euler_rate_matrix(self.euler)
        return symmetric(rate @ self.covariance @ rate.T)

    def __repr__(self) -> str:
        angles = ", ".join(
            f"{value:+.3f} ± {error:.3f}"
            for value, error in zip(self.euler_degrees, self.stderr_degrees, strict=True)
        )
        return f"<RotationEstimate: angles ({angles})°>"


@dataclass(frozen=True, eq=False)
class RotationDifference:
    r"""How two estimates of one rotation differ: :math:`R_1 R_2^T` as a small turn.

    Attributes
    ----------
    turn : numpy.ndarray
        The rotation vector :math:`\varphi` of :math:`R_1 R_2^T`, rad, ``(3,)``, in the frame both
        rotations carry into.
    covariance : numpy.ndarray
        Its covariance, rad², ``(3, 3)``, for independent errors of the two.
    """

    turn: NDArray[np.float64]
    covariance: NDArray[np.float64]

    @property
    def turn_degrees(self) -> NDArray[np.float64]:
        """:attr:`turn` in degrees, ``(3,)``."""
        return np.degrees(self.turn)

    @property
    def angle_degrees(self) -> float:
        """The angle of the turn, degrees."""
        return float(np.degrees(np.linalg.norm(self.turn)))

    @property
    def stderr_degrees(self) -> NDArray[np.float64]:
        """Standard errors of the turn's components, degrees, ``(3,)``."""
        return np.degrees(np.sqrt(np.clip(np.diag(self.covariance), 0.0, None)))

    @property
    def z_scores(self) -> NDArray[np.float64]:
        """Each component of the turn in its standard error, ``(3,)``."""
        return np.asarray(self.turn / np.sqrt(np.diag(self.covariance)), dtype=np.float64)

    @property
    def mahalanobis_squared(self) -> float:
        r""":math:`d^2 = \varphi^T C_\varphi^{-1} \varphi`, :math:`\chi^2(3)` where they agree."""
        return float(self.turn @ np.linalg.solve(self.covariance, self.turn))

    @property
    def mahalanobis(self) -> float:
        """:math:`d`, the turn in its errors."""
        return math.sqrt(self.mahalanobis_squared)

    @property
    def p_value(self) -> float:
        r"""Upper-tail probability of :attr:`mahalanobis_squared` under :math:`\chi^2(3)`."""
        return float(chi2.sf(self.mahalanobis_squared, 3))

    def summary(self) -> str:
        """One line: the turn between the two, its errors, and the distance with its p-value."""
        turn = ", ".join(
            f"{value:+.3f} ± {error:.3f}"
            for value, error in zip(self.turn_degrees, self.stderr_degrees, strict=True)
        )
        return (
            f"the two rotations differ by {self.angle_degrees:.3f}° (turn ({turn})°); "
            f"Mahalanobis distance {self.mahalanobis:.2f} (p = {self.p_value:.2g}, χ² of 3 "
            "degrees of freedom)"
        )


RotationLike = RotationEstimate | Alignment | DelayFit | BodyAlignment | tuple[ArrayLike, ArrayLike]
"""What :func:`chain_rotations` and :func:`rotation_difference` take: a rotation estimate."""


def as_rotation_estimate(value: RotationLike, name: str = "rotation") -> RotationEstimate:
    r"""A rotation with its Euler angles' covariance, from a fit's result or a pair.

    Parameters
    ----------
    value : RotationEstimate, Alignment, DelayFit, BodyAlignment or (matrix, covariance)
        An :class:`Alignment` of the rotation model (its covariance); a :class:`BodyAlignment`
        whose alignment is one (the marginal of the joint covariance, which holds the delay's
        and the field's share); a :class:`DelayFit` of the rotation model (its alignment's
        covariance, conditional on the delay and the jackknife over batches where the
        residuals are correlated in time, plus the delay's share
        :math:`\Sigma_{p\tau} \Sigma_{\tau\tau}^{-1} \Sigma_{\tau p}` from the joint
        covariance, whose angle block is the sandwich over a few lags only and understates
        the error of residuals correlated over longer); or a rotation matrix ``(3, 3)`` with
        the covariance of its Euler angles, rad², ``(3, 3)``.
    name : str, optional
        The argument's name in messages.

    Returns
    -------
    RotationEstimate

    Raises
    ------
    ValueError
        For an alignment of another model, one without a covariance, a matrix that is not a
        rotation, a covariance that is not symmetric, finite and positive semi-definite, or a
        rotation within
        reach of gimbal lock (``beta`` at ±90°), where Euler angles' errors mean nothing.
    """
    matrix: ArrayLike
    covariance: ArrayLike
    if isinstance(value, RotationEstimate):
        matrix, covariance = value.matrix, value.covariance
    elif isinstance(value, Alignment | DelayFit | BodyAlignment):
        alignment = value.alignment if isinstance(value, DelayFit | BodyAlignment) else value
        if alignment.model != "rotation":
            raise ValueError(
                f"`{name}` is a {alignment.model!r} alignment; chaining needs one of the rotation "
                f"model (fit it with {option('model', repr('rotation'), flag_value='rotation')})."
            )
        joint = alignment.covariance if isinstance(value, Alignment) else value.covariance
        if joint is None or (isinstance(value, DelayFit) and alignment.covariance is None):
            raise ValueError(
                f"`{name}` has no covariance (gimbal lock, or a fit without errors): its "
                "errors cannot be carried along."
            )
        names = alignment.parameter_names if isinstance(value, Alignment) else value.parameter_names
        index = [names.index(angle) for angle in _EULER_NAMES]
        matrix, covariance = alignment.matrix, np.asarray(joint)[np.ix_(index, index)]
        if isinstance(value, DelayFit) and alignment.covariance is not None:
            covariance = _with_delay_share(np.asarray(joint), alignment.covariance)
    else:
        matrix, covariance = value
    rotation = as_matrix(matrix, f"{name} matrix")
    if np.max(np.abs(rotation @ rotation.T - np.eye(3))) > _ORTHOGONALITY_TOLERANCE or (
        np.linalg.det(rotation) < 0.0
    ):
        raise ValueError(f"`{name}` is not a rotation matrix (orthogonal, determinant +1).")
    errors = as_matrix(covariance, f"{name} covariance")
    if np.max(np.abs(errors - errors.T)) > 1e-9 * max(float(np.max(np.abs(errors))), 1e-300):
        raise ValueError(f"The covariance of `{name}` is not symmetric.")
    eigenvalues = np.linalg.eigvalsh(symmetric(errors))
    if eigenvalues[0] < -1e-9 * max(float(eigenvalues[-1]), 1e-300):
        raise ValueError(
            f"The covariance of `{name}` is not positive semi-definite (an eigenvalue of "
            f"{eigenvalues[0]:.3g}): it is no covariance."
        )
    rotation = nearest_rotation(rotation)
    if turn_to_euler(matrix_to_euler(rotation)) is None:
        raise ValueError(
            f"`{name}` is at gimbal lock (beta at ±90°): its Euler angles' covariance does not "
            "describe its error; give the rotation in another frame's angles."
        )
    return RotationEstimate(matrix=rotation, covariance=symmetric(errors))


def chain_rotations(outer: RotationLike, inner: RotationLike) -> RotationEstimate:
    r"""The rotation ``outer @ inner`` with its errors carried to first order (module notes).

    Parameters
    ----------
    outer : RotationEstimate, Alignment, DelayFit, BodyAlignment or (matrix, covariance)
        :math:`R_o`, carrying frame B into C (:func:`as_rotation_estimate`).
    inner : same
        :math:`R_i`, carrying frame A into B.

    Returns
    -------
    RotationEstimate
        :math:`R_o R_i` (A into C), with the covariance of its Euler angles
        :math:`T^{-1} (C_o + R_o C_i R_o^T) T^{-T}` for independent errors.

    Raises
    ------
    ValueError
        As for :func:`as_rotation_estimate`, and where the chain is at gimbal lock.

    Examples
    --------
    >>> import numpy as np
    >>> import magalign as ma
    >>> from magalign.estimators.chain import chain_rotations
    >>> small = np.diag(np.radians([0.1, 0.1, 0.1]) ** 2)
    >>> turn = (ma.euler_to_matrix(10.0, 0.0, 0.0, degrees=True), small)
    >>> np.round(chain_rotations(turn, turn).euler_degrees, 6) + 0.0
    array([20.,  0.,  0.])
    """
    first = as_rotation_estimate(outer, "outer")
    second = as_rotation_estimate(inner, "inner")
    matrix = nearest_rotation(first.matrix @ second.matrix)
    turn = first.turn_covariance + first.matrix @ second.turn_covariance @ first.matrix.T
    to_euler = turn_to_euler(matrix_to_euler(matrix))
    if to_euler is None:
        raise ValueError(
            "The chained rotation is at gimbal lock (beta at ±90°): its Euler angles' covariance "
            "does not describe its error; compare it with rotation_difference instead."
        )
    return RotationEstimate(matrix=matrix, covariance=symmetric(to_euler @ turn @ to_euler.T))


def rotation_difference(first: RotationLike, second: RotationLike) -> RotationDifference:
    r"""How far apart two estimates of one rotation are, in their errors (module notes).

    Parameters
    ----------
    first, second : RotationEstimate, Alignment, DelayFit, BodyAlignment or (matrix, covariance)
        Two estimates of the rotation from one frame into another
        (:func:`as_rotation_estimate`), with independent errors.

    Returns
    -------
    RotationDifference
        :math:`R_1 R_2^T` as a rotation vector, its covariance
        :math:`J_l^{-1} (C_1 + D C_2 D^T) J_l^{-T}`, z-scores and the Mahalanobis distance with
        its :math:`\chi^2(3)` p-value.

    Raises
    ------
    ValueError
        As for :func:`as_rotation_estimate`.
    """
    one = as_rotation_estimate(first, "first")
    two = as_rotation_estimate(second, "second")
    difference = one.matrix @ two.matrix.T
    turn = np.asarray(Rotation.from_matrix(difference).as_rotvec(), dtype=np.float64)
    spread = one.turn_covariance + difference @ two.turn_covariance @ difference.T
    jacobian_inverse = _left_jacobian_inverse(turn)
    return RotationDifference(
        turn=turn, covariance=symmetric(jacobian_inverse @ spread @ jacobian_inverse.T)
    )


def _with_delay_share(
    joint: NDArray[np.float64], conditional: NDArray[np.float64]
) -> NDArray[np.float64]:
    r"""The angles' covariance given the delay, plus the delay's share of the marginal one.

    For a joint Gaussian, :math:`\Sigma_{pp} = \Sigma_{p|\tau} + \Sigma_{p\tau}
    \Sigma_{\tau\tau}^{-1} \Sigma_{\tau p}`; the delay is the joint's last parameter.
    """
    across = joint[:3, -1]
    delay = float(joint[-1, -1])
    share = np.outer(across, across) / delay if delay > 0.0 else np.zeros((3, 3))
    return np.asarray(conditional + share, dtype=np.float64)


def _left_jacobian_inverse(turn: NDArray[np.float64]) -> NDArray[np.float64]:
    r"""The inverse of the left Jacobian of SO(3) at a rotation vector (Barfoot, Eq. 7.93).

    :math:`J_l(\varphi)^{-1} = I - \tfrac12 [\varphi]_\times + (1/\theta^2 - (1 + \cos\theta)
    / (2 \theta \sin\theta)) [\varphi]_\times^2`, :math:`\theta = |\varphi|`.
    """
    angle = float(np.linalg.norm(turn))
    cross = skew(turn)
    if angle < 1e-6:  # the series: 1/12 + θ²/720
        factor = 1.0 / 12.0 + angle**2 / 720.0
    else:
        factor = 1.0 / angle**2 - (1.0 + math.cos(angle)) / (2.0 * angle * math.sin(angle))
    return np.asarray(np.eye(3) - 0.5 * cross + factor * cross @ cross, dtype=np.float64)
