"""The models magalign fits, their parameters, and the order in which they are reported.

Every estimate, covariance and calibration file lists its parameters in the order given here;
the functions below convert between that order and the layouts the solvers work in.

Alignment, ``reference ≈ H @ sensor (+ offset)`` (the paper's Eq. 2):

- ``"linear"``: ``h11 … h33``, the matrix row by row;
- ``"affine"``: the same, then the offset ``o1 o2 o3``;
- ``"rotation"``: the Euler angles ``alpha, beta, gamma`` of Eq. 1.

A fit with a current (``reference ≈ H @ sensor + offset + k · current``, linear and affine
models) appends the interference ``k1 k2 k3`` (:data:`INTERFERENCE_NAMES`) after them.

Intrinsic calibration, ``calibrated = M @ (raw - offset)``: the offset ``o1 o2 o3``, then the
independent entries of :math:`M`: the upper triangle row by row (``"ellipsoid"``), the diagonal
(``"diagonal"``), or the one gain (``"sphere"``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ALIGNMENT_MODELS",
    "DEFAULT_ALIGNMENT_MODEL",
    "DEFAULT_INTRINSIC_MODEL",
    "DEFAULT_METHOD",
    "INTERFERENCE_MODELS",
    "INTERFERENCE_NAMES",
    "INTRINSIC_MODELS",
    "INTRINSIC_PARAMETER_NAMES",
    "MATRIX_NAMES",
    "METHODS",
    "NOISE_MODELS",
    "PARAMETER_NAMES",
    "ROBUST_LOSSES",
    "alignment_parameter_names",
    "by_row_order",
    "intrinsic_matrix",
    "intrinsic_parameters",
]

MATRIX_NAMES = tuple(f"h{row}{column}" for row in (1, 2, 3) for column in (1, 2, 3))
PARAMETER_NAMES: dict[str, tuple[str, ...]] = {
    "linear": MATRIX_NAMES,
    "affine": (*MATRIX_NAMES, "o1", "o2", "o3"),
    "rotation": ("alpha", "beta", "gamma"),
}
"""Order of the estimated parameters (and of ``covariance``) for each alignment model."""

ALIGNMENT_MODELS = tuple(PARAMETER_NAMES)
"""Alignment models: a general matrix (9 parameters), plus an offset (12), a rotation (3)."""

INTERFERENCE_NAMES = ("k1", "k2", "k3")
"""The current interference ``k`` per reference axis, after the model's own parameters."""

INTERFERENCE_MODELS = ("linear", "affine")
"""The alignment models that fit a current's interference (a regression on the sensor)."""


def alignment_parameter_names(model: str, current: bool = False) -> tuple[str, ...]:
    """The parameter names of an alignment model, with ``k1 k2 k3`` where a current is fitted."""
    names = PARAMETER_NAMES[model]
    return (*names, *INTERFERENCE_NAMES) if current else names


DEFAULT_ALIGNMENT_MODEL = "linear"
"""The alignment model every estimator assumes unless told: the paper's (Table 1's ``H`` is
not a rotation). An array calibration aligns *calibrated* sensors and defaults to
``"rotation"`` instead (:func:`magalign.fit_array`)."""

METHODS = ("lstsq", "quadratic", "tls")
"""Estimation methods: direct least squares, the paper's squared-row estimator, and total
least squares (errors in variables, :mod:`magalign.estimators.tls`)."""

DEFAULT_METHOD = "tls"
"""The method every alignment fit uses unless told: errors in variables, with the noise ratio
measured from the data where it can be (:mod:`magalign.estimators.tls`). It reaches the
Cramér-Rao bound where least squares is biased (noisy sensors, many samples), and equals least
squares where the sensor is exact; for the rotation model it is Wahba's solution either way."""

NOISE_MODELS = ("measured", "equal (not measurable)", "declared", "sensor exact", "reference exact")
"""What an alignment fit assumed of the two sensors' noise (``Alignment.noise_model``): the
ratio measured from the sensors' own differences, equal because nothing could be measured, a
ratio given by the user, or one side exact (given, or least squares' own assumption)."""

ROBUST_LOSSES = ("huber", "tukey")
"""Robust losses of the reweighted fits (:mod:`magalign.estimators.robust`)."""

_OFFSET_NAMES = ("o1", "o2", "o3")
INTRINSIC_PARAMETER_NAMES: dict[str, tuple[str, ...]] = {
    "ellipsoid": (*_OFFSET_NAMES, "m11", "m12", "m13", "m22", "m23", "m33"),
    "diagonal": (*_OFFSET_NAMES, "g1", "g2", "g3"),
    "sphere": (*_OFFSET_NAMES, "g"),
}
"""Order of the parameters (and of ``covariance``) of each intrinsic model: the offset, then the
matrix's independent entries (upper triangle row by row; the diagonal; the one gain)."""

INTRINSIC_MODELS = tuple(INTRINSIC_PARAMETER_NAMES)
"""Intrinsic models: symmetric matrix (9 parameters), diagonal (6), multiple of identity (4)."""

DEFAULT_INTRINSIC_MODEL = "ellipsoid"

# Upper-triangular entries (row, column) of the ellipsoid's matrix, in parameter order.
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def by_row_order(model: str, current: bool = False) -> list[int]:
    """Indices that put coefficients held row by row, ``[H | o | k]``, into parameter order.

    Solvers hold the affine model's coefficients as ``C = [H, o]`` (3 × 4), flattened row by
    row: ``h11 h12 h13 o1 h21 …``, and with a current ``C = [H, o, k]`` (3 × 5) or
    ``[H, k]`` (3 × 4). :func:`alignment_parameter_names` lists the matrix first, then the
    offset, then the interference. For the linear model without a current the two agree.

    Parameters
    ----------
    model : {"linear", "affine"}
        The model whose coefficients are reordered.
    current : bool, optional
        Whether the coefficients end with the interference ``k``.

    Returns
    -------
    list of int
        ``order`` such that ``flat[order]`` (or ``covariance[np.ix_(order, order)]``) is in
        the order of ``alignment_parameter_names(model, current)``.
    """
    if model != "affine" and not current:
        return list(range(9))
    width = 3 + (model == "affine") + current
    order = [row * width + column for row in range(3) for column in range(3)]
    if model == "affine":
        order += [row * width + 3 for row in range(3)]
    if current:
        order += [row * width + width - 1 for row in range(3)]
    return order


def intrinsic_matrix(model: str, gains: ArrayLike) -> NDArray[np.float64]:
    """The ``(3, 3)`` matrix of an intrinsic model from its matrix parameters.

    Parameters
    ----------
    model : {"ellipsoid", "diagonal", "sphere"}
        The intrinsic model.
    gains : array_like
        The parameters after the offset's three: 6, 3 or 1 of them.

    Returns
    -------
    numpy.ndarray
        ``M``, shape ``(3, 3)``.
    """
    values = np.asarray(gains, dtype=np.float64)
    if model == "sphere":
        return np.asarray(values[0] * np.eye(3), dtype=np.float64)
    if model == "diagonal":
        return np.diag(values)
    matrix = np.empty((3, 3))
    for value, (row, column) in zip(values, _UPPER, strict=True):
        matrix[row, column] = matrix[column, row] = value
    return matrix


def intrinsic_parameters(model: str, offset: ArrayLike, matrix: ArrayLike) -> NDArray[np.float64]:
    """The parameter vector of an intrinsic calibration, in ``INTRINSIC_PARAMETER_NAMES`` order.

    Parameters
    ----------
    model : {"ellipsoid", "diagonal", "sphere"}
        The intrinsic model.
    offset : array_like
        Shape ``(3,)``, unit of the data.
    matrix : array_like
        ``M``, shape ``(3, 3)``, of the model's structure.

    Returns
    -------
    numpy.ndarray
        Shape ``(p,)``: the offset, then the matrix's independent entries.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if model == "sphere":
        gains = m[:1, 0]
    elif model == "diagonal":
        gains = np.diag(m)
    else:
        gains = np.array([m[row, column] for row, column in _UPPER])
    return np.concatenate([np.asarray(offset, dtype=np.float64), gains])
