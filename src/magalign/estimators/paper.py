r"""The paper's estimator (Eq. 5-8): least squares on the squared row equations.

Each row of Eq. 4, :math:`B_{1x} = h_{11} B_{2x} + h_{12} B_{2y} + h_{13} B_{2z}`, is squared
(Eq. 5) into an equation linear in six unknowns,

.. math::

    B_{1x}^2 = \sum_{k=1}^{6} a_k b_k, \qquad
    b = (B_{2x}^2, B_{2y}^2, B_{2z}^2, B_{2x}B_{2y}, B_{2x}B_{2z}, B_{2y}B_{2z}),
    \qquad a = (h_{11}^2, h_{12}^2, h_{13}^2, 2h_{11}h_{12}, 2h_{11}h_{13}, 2h_{12}h_{13})

(Eq. 6), solved through the normal equations :math:`G_1 G_1^T a = G_1 y_1` (Eq. 8), and
likewise for the other two rows. The paper's Eq. 5 and Eq. 7 carry index slips; Eq. 6 is the
statement implemented here.

The row follows from :math:`a` only up to its sign, and the paper's route
:math:`h_{11} = \sqrt{a_1}` fails where :math:`h_{11} \le 0` or :math:`h_{11} \approx 0` (a
turn of 90° about z has :math:`h_{11} = 0`). Here the row is recovered from the rank-1 symmetric
matrix that :math:`a` defines,

.. math::

    A = \begin{bmatrix} a_1 & a_4/2 & a_5/2 \\ a_4/2 & a_2 & a_6/2 \\ a_5/2 & a_6/2 & a_3
        \end{bmatrix} = h h^T,

as :math:`h = \sqrt{\lambda_1} v_1` from its largest eigenpair (the best rank-1 approximation
when noise makes :math:`A` full rank), with the sign for which :math:`h \cdot \sum B_1 B_2`
is positive: the one whose predicted component correlates positively with the measured one.

Squaring multiplies the noise by the signal: this estimator is kept to reproduce the paper and
to compare against, never as the default (its RMS error is about 1.4 times that of direct least
squares at 1 nT in a 50,000 nT field).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import solve_scaled, symmetric
from magalign.errors import DegenerateDataError, FitError
from magalign.reductions.quadratic import QuadraticMoments

__all__ = ["covariance", "solve_squared_rows"]

# The six products are determined by readings over the sphere with a condition number of about
# 10 after scaling; beyond 1e12 the solve keeps fewer than four significant digits.
MAXIMUM_PRODUCT_CONDITION = 1e12


def solve_squared_rows(
    quadratic: QuadraticMoments, cross: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Matrix ``H`` by the paper's method (Eq. 6-8), each row's sign fixed by the data.

    Parameters
    ----------
    quadratic : QuadraticMoments
        The normal equations ``G₁G₁ᵀ`` and ``G₁y`` of all three rows.
    cross : numpy.ndarray
        ``Σ w reference sensorᵀ``, shape ``(3, 3)``, nT², which fixes each row's sign.

    Returns
    -------
    numpy.ndarray
        ``H``, shape ``(3, 3)``.

    Raises
    ------
    DegenerateDataError
        If the six quadratic products are not determined by the readings.
    FitError
        If a row's matrix ``A`` has no positive eigenvalue (no real row fits the squares).
    """
    scale = 1.0 / np.sqrt(np.diag(quadratic.gram))
    condition = np.linalg.cond(quadratic.gram * scale[:, None] * scale[None, :])
    if not condition < MAXIMUM_PRODUCT_CONDITION:
        raise DegenerateDataError(
            "The readings do not determine the six quadratic products of the paper's method "
            f"(condition {condition:.3g}); turn the array through more orientations."
        )
    a = solve_scaled(quadratic.gram, quadratic.cross)  # Eq. 8, one column per row
    rows = np.empty((3, 3))
    for row in range(3):
        eigenvalues, eigenvectors = np.linalg.eigh(_rank_one_matrix(a[:, row]))
        if not eigenvalues[-1] > 0.0:
            raise FitError(
                f"The paper's method found no real solution for row {row + 1} of the matrix "
                "(the fitted squares are not positive); use method='lstsq'."
            )
        h = np.sqrt(eigenvalues[-1]) * eigenvectors[:, -1]
        rows[row] = h if h @ cross[row] >= 0.0 else -h
    return rows


def _rank_one_matrix(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """The matrix ``A`` of Eq. 6 from ``a = (a1 … a6)``: ``h hᵀ`` for an exact row."""
    a1, a2, a3, a4, a5, a6 = a
    return np.array([[a1, a4 / 2, a5 / 2], [a4 / 2, a2, a6 / 2], [a5 / 2, a6 / 2, a3]])


def _row_jacobian(h: NDArray[np.float64]) -> NDArray[np.float64]:
    """``∂h/∂a`` (3, 6) of the rank-1 recovery at ``h``.

    From ``δ(h hᵀ) = δA`` on the rank-1 matrices: ``δh = δA h / |h|² - h (hᵀ δA h) / (2 |h|⁴)``.
    """
    norm2 = float(h @ h)
    columns = []
    for index in range(6):
        change = _rank_one_matrix(np.eye(6)[index])
        moved = change @ h
        columns.append(moved / norm2 - h * (h @ moved) / (2.0 * norm2**2))
    return np.array(columns).T


def covariance(
    quadratic: QuadraticMoments, matrix: NDArray[np.float64], noise: NDArray[np.float64]
) -> NDArray[np.float64]:
    r"""First-order covariance of the paper's estimate of ``H`` (row by row, ``h11 … h33``).

    With :math:`e_i = r_i - H s_i` the residual (covariance :math:`\Sigma`, both sensors'
    noise included), the squared row equation carries the error
    :math:`y_{ik} - a_k^T b_i \approx 2 (h_k \cdot s_i) e_{ik}`, so that, with
    :math:`G = \sum w b b^T`,

    .. math::

        \operatorname{Cov}(a_k, a_l) = 4 \Sigma_{kl}\, G^{-1}
            \Big[\sum_i w_i\, b_i b_i^T (h_k \cdot s_i)(h_l \cdot s_i)\Big] G^{-1},

    in which :math:`(h_k \cdot s)(h_l \cdot s) = \sum_m c_{klm} b_m` is linear in the products,
    so the bracket needs only the third moments of :math:`b`. The row follows by the Jacobian
    of its rank-1 recovery (:func:`_row_jacobian`). The heteroscedastic weight
    :math:`(h_k \cdot s)^2` is why the estimator is less efficient than direct least squares.

    Parameters
    ----------
    quadratic : QuadraticMoments
        The moments of the fit.
    matrix : numpy.ndarray
        The estimate ``H`` (3, 3).
    noise : numpy.ndarray
        Residual covariance ``Σ`` (3, 3) per sample, nT².

    Returns
    -------
    numpy.ndarray
        (9, 9), in the order of ``PARAMETER_NAMES["linear"]``.
    """
    inverse = np.linalg.inv(quadratic.gram)
    # (h_k·s)(h_l·s) = sᵀ h_k h_lᵀ s = Σ_m c_m b_m, with b = (x², y², z², xy, xz, yz).
    rows = []
    for k in range(3):
        for l in range(3):  # noqa: E741 - the paper's row indices
            outer = np.outer(matrix[k], matrix[l])
            c = np.array(
                [
                    outer[0, 0],
                    outer[1, 1],
                    outer[2, 2],
                    outer[0, 1] + outer[1, 0],
                    outer[0, 2] + outer[2, 0],
                    outer[1, 2] + outer[2, 1],
                ]
            )
            rows.append(np.tensordot(c, quadratic.third, axes=(0, 0)))
    bracket = np.array(rows).reshape(3, 3, 6, 6)
    jacobians = [_row_jacobian(matrix[k]) for k in range(3)]
    result = np.empty((9, 9))
    for k in range(3):
        for l in range(3):  # noqa: E741
            coefficients = 4.0 * noise[k, l] * inverse @ bracket[k, l] @ inverse
            block = jacobians[k] @ coefficients @ jacobians[l].T
            result[3 * k : 3 * k + 3, 3 * l : 3 * l + 3] = block
    return symmetric(result)
