"""Small dense linear algebra shared by the estimators: scaled solves and inverses.

The normal matrices of magalign's fits mix quantities of very different sizes (nT² beside a
dimensionless 1 in the affine model; an offset in the data's unit beside gains near 1 in the
intrinsic one). Scaled to a unit diagonal first, they are solved and inverted with the digits
their conditioning allows, not those their units leave.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["inverse_scaled", "solve_scaled", "symmetric", "unit_diagonal_scale"]


def symmetric(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(A + Aᵀ) / 2``: the symmetric part, to remove the rounding of a product."""
    return 0.5 * (matrix + matrix.T)


def unit_diagonal_scale(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """``1 / sqrt(diag A)``, 0 where the diagonal is not positive: ``D A D`` has a unit diagonal."""
    diagonal = np.diag(matrix).copy()
    positive = diagonal > 0.0
    return np.where(positive, 1.0 / np.sqrt(np.where(positive, diagonal, 1.0)), 0.0)


def solve_scaled(
    matrix: NDArray[np.float64], rhs: NDArray[np.float64], *, damping: float = 0.0
) -> NDArray[np.float64]:
    """Solve ``(A + damping · diag A) x = rhs`` for a symmetric positive semi-definite ``A``.

    Solved in unit-diagonal scaling, where ``damping`` is Marquardt's: ``D A D + damping I``.
    A singular system gets its minimum-norm least-squares solution, which still satisfies the
    equations where they are consistent.

    Parameters
    ----------
    matrix : numpy.ndarray
        ``A``, shape ``(k, k)``.
    rhs : numpy.ndarray
        Shape ``(k,)`` or ``(k, n)``.
    damping : float, optional
        Marquardt's damping, >= 0.

    Returns
    -------
    numpy.ndarray
        ``x``, the shape of ``rhs``.
    """
    scale = unit_diagonal_scale(matrix)
    row_scale = scale if rhs.ndim == 1 else scale[:, None]
    scaled = matrix * scale[:, None] * scale[None, :]
    if damping:
        scaled = scaled + damping * np.eye(matrix.shape[0])
    scaled_rhs = rhs * row_scale
    try:
        solution = np.linalg.solve(scaled, scaled_rhs)
    except np.linalg.LinAlgError:
        solution = np.linalg.lstsq(scaled, scaled_rhs, rcond=None)[0]
    finite_system = np.isfinite(scaled).all() and np.isfinite(scaled_rhs).all()
    if finite_system and not np.all(np.isfinite(solution)):
        solution = np.linalg.lstsq(scaled, scaled_rhs, rcond=None)[0]
    # A system that is not finite (NaN in the data) stays so: the caller finds the NaN for
    # its message, and LAPACK is not asked to factor it.
    return solution * row_scale


def inverse_scaled(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of a symmetric positive-definite matrix, inverted in unit-diagonal scaling.

    Raises
    ------
    numpy.linalg.LinAlgError
        If the matrix is singular.
    """
    scale = 1.0 / np.sqrt(np.diag(matrix))
    inverse = np.linalg.inv(matrix * scale[:, None] * scale[None, :])
    return symmetric(inverse * scale[:, None] * scale[None, :])
