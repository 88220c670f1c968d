r"""How well a recording excites the alignment parameters, and what is missing where it does not.

An alignment is determined only by readings whose field directions span what the model needs:

- ``"linear"``: the second moment :math:`M = \sum w s s^T / \sum w` of the sensor readings must
  have full rank: a field direction the sensor never saw leaves the matrix column that maps it
  undetermined (all readings in one plane: the column of the plane's normal).
- ``"affine"``: the same for the *spread* about the mean,
  :math:`\sum w (s - \bar s)(s - \bar s)^T / \sum w`; a direction along which the readings did
  not vary cannot be told apart from the offset (a turn about one axis only).
- ``"rotation"``: two non-parallel field directions suffice; only readings that all point one
  way leave the rotation about that direction undetermined.

The figure used is the ratio of the RMS field along the weakest direction to that along the
strongest, :math:`\sqrt{\lambda_{min} / \lambda_{max}}`. That ratio compares the readings
with themselves; :func:`require_motion` compares them with the noise: along the weakest
direction (the smallest eigenvalue, the middle one for the rotation) the readings must vary
beyond the sensor's own noise :math:`\sigma` by :data:`MOTION_TO_NOISE` times it,
:math:`\lambda - \sigma^2 \geq (k \sigma)^2`, or the fit is refused: a still recording has a
spread of :math:`\sigma` in every direction and an affine "fit" to it returns the field as the
offset. Below
:data:`DEGENERATE_EXCITATION_RATIO` a fit is refused with :class:`DegenerateDataError`; below
:data:`WEAK_EXCITATION_RATIO` it is made with a :class:`CalibrationWarning`. The condition
number reported with a fit is :math:`\lambda_{max} / \lambda_{min}` of the same matrix (of the
rotation's information matrix :math:`\operatorname{tr}(M) I - M` for the rotation model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import symmetric
from magalign.errors import DegenerateDataError

__all__ = [
    "DEGENERATE_EXCITATION_RATIO",
    "MOTION_TO_NOISE",
    "WEAK_EXCITATION_RATIO",
    "Excitation",
    "assess",
    "direction_name",
    "turn_advice",
]

# Along a direction seen with less than 0.1% of the strongest RMS field (50 nT of a 50,000 nT
# field), a 1 nT noise already makes the column uncertain by a few percent: no usable estimate.
DEGENERATE_EXCITATION_RATIO = 1e-3
# Below 10% the parameters are determined but their errors are ten times those of a full turn.
WEAK_EXCITATION_RATIO = 0.1

# The readings must vary along their weakest direction by at least this many times the sensor's
# own noise (RMS per axis), beyond the noise itself: a recording that never moved has a spread
# equal to its noise along every direction, which the ratio above cannot tell from a full turn.
MOTION_TO_NOISE = 1.0

_AXES = ("x", "y", "z")
_COLUMN_OF_AXIS = {0: "h11, h21, h31", 1: "h12, h22, h32", 2: "h13, h23, h33"}


@dataclass(frozen=True)
class Excitation:
    """Result of :func:`assess`.

    Attributes
    ----------
    condition_number : float
        ``λmax / λmin`` of the excitation matrix of the model (dimensionless, >= 1).
    ratio : float
        ``sqrt(λmin / λmax)``: RMS field along the weakest direction over the strongest.
    warnings : tuple of str
        Messages for a weakly excited recording.
    """

    condition_number: float
    ratio: float
    warnings: tuple[str, ...]


def direction_name(direction: NDArray[np.float64]) -> tuple[str, int | None]:
    """Describe a unit vector of the sensor frame; the axis index where it is nearly one."""
    axis = int(np.argmax(np.abs(direction)))
    if abs(direction[axis]) > 0.99:
        return f"the sensor's {_AXES[axis]} axis", axis
    sign = np.sign(direction[axis])
    x, y, z = direction * sign
    return f"the direction ({x:.2f}, {y:.2f}, {z:.2f}) of the sensor's frame", None


def turn_advice(axis: int | None, what: str = "array") -> str:
    """What to do about readings that miss a direction: turn ``what`` about the other axes.

    Parameters
    ----------
    axis : int or None
        The sensor axis (0, 1, 2) the readings hardly vary along, or None for a direction
        that is no axis.
    what : str, optional
        What is turned: ``"array"`` or ``"sensor"``.
    """
    if axis is None:
        return f"turn the {what} about more than one axis so that the field sweeps every direction"
    others = " or ".join(name for index, name in enumerate(_AXES) if index != axis)
    return f"turn the {what} about its {others} axis as well, so that the field sweeps all axes"


def assess(
    second_moment: NDArray[np.float64],
    mean: NDArray[np.float64],
    model: str,
    *,
    unit: str = "nT",
) -> Excitation:
    """Check that the readings excite every parameter of ``model``.

    Parameters
    ----------
    second_moment : numpy.ndarray
        ``Σ w s sᵀ / Σ w`` of the sensor readings, shape ``(3, 3)``, unit of the data squared.
    mean : numpy.ndarray
        ``Σ w s / Σ w``, shape ``(3,)``, unit of the data.
    model : str
        ``"linear"``, ``"affine"`` or ``"rotation"``.
    unit : str, optional
        Unit of the readings, for the messages.

    Returns
    -------
    Excitation
        Condition number, weakest-to-strongest ratio and warnings.

    Raises
    ------
    DegenerateDataError
        If a parameter is not determined; the message names it and the motion that is missing.
    """
    matrix = second_moment - np.outer(mean, mean) if model == "affine" else second_moment
    eigenvalues, eigenvectors = np.linalg.eigh(symmetric(matrix))
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    strongest = eigenvalues[-1]
    if not strongest > 0.0:
        raise DegenerateDataError(
            "The sensor readings are all zero: nothing can be determined; record the array "
            "while turning it in a field."
        )
    if model == "rotation":
        return _assess_rotation(matrix, eigenvalues, eigenvectors)
    ratio = float(np.sqrt(eigenvalues[0] / strongest))
    weakest_name, axis = direction_name(eigenvectors[:, 0])
    rms = np.sqrt(eigenvalues)
    if model == "affine":
        seen = (
            f"the sensor's readings hardly varied along {weakest_name} (spread {rms[0]:.3g} "
            f"{unit} RMS against {rms[-1]:.3g} {unit} along the strongest direction)"
        )
        lost = "the offset and the matrix column for that direction cannot be told apart"
    else:
        seen = (
            f"the field seen by the sensor had hardly any component along {weakest_name} "
            f"({rms[0]:.3g} {unit} RMS against {rms[-1]:.3g} {unit} along the strongest "
            "direction)"
        )
        lost = "the matrix column for that direction cannot be determined"
    if axis is not None:
        lost += f" ({_COLUMN_OF_AXIS[axis]})"
    advice = turn_advice(axis)
    if ratio < DEGENERATE_EXCITATION_RATIO:
        raise DegenerateDataError(
            f"The recording does not excite the {model} model: {seen}, so {lost}; {advice}."
        )
    warnings: tuple[str, ...] = ()
    if ratio < WEAK_EXCITATION_RATIO:
        warnings = (f"Weak excitation: {seen}; that column is poorly determined; {advice}.",)
    return Excitation(float(strongest / eigenvalues[0]), ratio, warnings)


def _assess_rotation(
    second_moment: NDArray[np.float64],
    eigenvalues: NDArray[np.float64],
    eigenvectors: NDArray[np.float64],
) -> Excitation:
    # Readings along a single direction leave the turn about it free: the middle eigenvalue of
    # M measures the spread away from the dominant direction.
    ratio = float(np.sqrt(eigenvalues[1] / eigenvalues[2]))
    dominant, _ = direction_name(eigenvectors[:, 2])
    message = (
        f"every reading of the sensor pointed along {dominant}, so the rotation about that "
        "direction cannot be determined; turn the array so that the field is seen from at "
        "least two different directions"
    )
    if ratio < DEGENERATE_EXCITATION_RATIO:
        raise DegenerateDataError(f"The recording does not excite the rotation model: {message}.")
    information = np.trace(second_moment) * np.eye(3) - second_moment
    information_eigenvalues = np.linalg.eigvalsh(information)  # all >= λ2 > 0 here
    condition = float(information_eigenvalues[-1] / information_eigenvalues[0])
    warnings: tuple[str, ...] = ()
    if ratio < WEAK_EXCITATION_RATIO:
        warnings = (f"Weak excitation: nearly {message}.",)
    return Excitation(condition, ratio, warnings)


def require_motion(
    second_moment: NDArray[np.float64],
    mean: NDArray[np.float64],
    model: str,
    noise: float,
    *,
    unit: str = "nT",
) -> None:
    """Refuse readings that vary along some needed direction by no more than their noise.

    Parameters
    ----------
    second_moment, mean : numpy.ndarray
        As for :func:`assess`.
    model : str
        ``"linear"``, ``"affine"`` or ``"rotation"``.
    noise : float
        The sensor's white noise per axis (standard deviation), in ``unit``: from its
        sample-to-sample differences (:mod:`magalign.reductions.noise`) or the fit's residual.
    unit : str, optional
        Unit of the readings, for the message.

    Raises
    ------
    DegenerateDataError
        If the variation beyond the noise along the weakest direction is below
        :data:`MOTION_TO_NOISE` times the noise.
    """
    if not noise > 0.0:
        return
    matrix = second_moment - np.outer(mean, mean) if model == "affine" else second_moment
    eigenvalues, eigenvectors = np.linalg.eigh(symmetric(matrix))
    index = 1 if model == "rotation" else 0
    excess = max(float(eigenvalues[index]) - noise**2, 0.0)
    if np.sqrt(excess) >= MOTION_TO_NOISE * noise:
        return
    name, axis = direction_name(eigenvectors[:, index])
    if model == "rotation":
        name = f"every direction but {direction_name(eigenvectors[:, 2])[0]}"
    raise DegenerateDataError(
        f"The sensor's readings vary along {name} by only {np.sqrt(excess):.3g} {unit} RMS "
        f"beyond their own noise ({noise:.3g} {unit}): the recording does not move enough to "
        f"determine the {model} model; {turn_advice(axis if model != 'rotation' else None)}."
    )
