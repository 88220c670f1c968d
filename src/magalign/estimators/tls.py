r"""Errors-in-variables alignment: both sensors noisy (``method="tls"``).

Least squares (:mod:`magalign.estimators.alignment`) treats the sensor's readings as exact
regressors. Both sensors of an array are noisy, and the model is the *functional*
errors-in-variables model [1]_:
the true field seen by the sensor at sample :math:`i`, :math:`s^0_i`, is an unknown (nuisance)
parameter, and

.. math::

    s_i = s^0_i + n_{s,i}, \qquad r_i = H s^0_i + o + n_{r,i}, \qquad
    n_s \sim \mathcal N(0, \sigma_s^2 I), \quad n_r \sim \mathcal N(0, \sigma_r^2 I),

independent from sample to sample (``o = 0`` for the linear model).

**Least squares is biased.** Its normal equations converge to
:math:`\hat H_{LS} \to H G_0 (G_0 + N\sigma_s^2 I)^{-1}` with :math:`G_0 = \sum s^0 s^{0T}`
(regression dilution). For readings spread over the sphere of radius :math:`F`,
:math:`G_0 = N F^2 I / 3` and every entry shrinks by the factor :math:`1 - 3\sigma_s^2 / F^2`:
3e-4 at a noise of 1% of the field (MEMS sensors), which is 0.4 standard errors at
:math:`N = 1000` and grows as :math:`\sqrt N`; the standard error shrinks and the bias does not.

**Maximum likelihood.** Minimising the log-likelihood over each nuisance :math:`s^0_i` leaves
the residual :math:`r_i - H s_i - o`, whose covariance is
:math:`\Sigma(H) = \sigma_r^2 I + \sigma_s^2 H H^T`; with the noise ratio
:math:`\kappa = \sigma_s / \sigma_r` known, the estimate minimises

.. math::

    L(H, o) = \operatorname{tr}\!\left[(I + \kappa^2 H H^T)^{-1} S(H, o)\right], \qquad
    S(H, o) = \sum_i w_i (r_i - H s_i - o)(r_i - H s_i - o)^T .

This is total least squares [2]_ [3]_: the true points :math:`y^0 = [s^0; r^0]` lie in the
subspace annihilated by :math:`A = [-H, I]`, and with :math:`M = \sum w y y^T` and the noise
covariance :math:`Q` of :math:`y`, :math:`L = \operatorname{tr}[(A Q A^T)^{-1} A M A^T]`. Its
minimum over all :math:`3 \times 6` matrices :math:`A` has :math:`A^T` spanned by the three
generalised eigenvectors of smallest eigenvalue of

.. math::

    M w = \lambda Q w, \qquad W = [w_1, w_2, w_3] = \begin{bmatrix} W_s \\ W_r \end{bmatrix},
    \qquad H = -W_r^{-T} W_s^T .

**Digits.** :math:`M` in :math:`[s, r]` holds numbers of order :math:`N F^2` whose small
differences are the answer. The eigenproblem is therefore posed in the coordinates
:math:`y' = [s; e]` with :math:`e = r - C_0 s` the residuals about the anchor :math:`C_0` of
:class:`magalign.reductions.linear.LinearMoments`: a unit triangular change of basis, under which
:math:`M' = \begin{bmatrix} G & P \\ P^T & E \end{bmatrix}` is exactly the statistic the
reduction holds, :math:`Q' = \begin{bmatrix} \kappa^2 I & -\kappa^2 C_0^T \\ -\kappa^2 C_0 &
I + \kappa^2 C_0 C_0^T \end{bmatrix}` (in units of :math:`\sigma_r^2`), and the solution is
:math:`H = C_0 + \Delta` with :math:`\Delta = -W_e^{-T} W_s^T`. :math:`\sum r r^T` is never
formed, and the estimate keeps every digit at any signal-to-noise ratio.

**Affine model.** For a given :math:`H` the likelihood's offset is
:math:`o = \bar r - H \bar s`; put back, the problem is the same on the moments about the
means (the Schur complement of the constant regressor), and then
:math:`o = o_0 + \bar e - \Delta \bar s`.

**Current.** A fit with a current :math:`c` (``reference ≈ H s + o + k c``,
:mod:`magalign.estimators.alignment`) has one more exact regressor, known without noise like
the constant: total least squares with some columns known exactly [3]_ (the mixed LS-TLS
problem). For a given :math:`H` the likelihood's exact coefficients
:math:`b = [o, k]` are the least squares of :math:`r - H s` on the exact regressors
:math:`x = [1, c]`; put back, the problem is the same on the moments of :math:`s` and
:math:`e` with :math:`x` partialled out (the Schur complement of the exact block
:math:`G_{xx}`: :math:`G - G_{sx} G_{xx}^{-1} G_{xs}`, likewise for :math:`P` and :math:`E`),
and then :math:`b = b_0 + (P_x - G_{xs} \Delta^T)^T G_{xx}^{-1}`. The offset alone is the
case :math:`x = 1`.

**Rotation model.** :math:`\Sigma(R) = (\sigma_r^2 + \sigma_s^2) I` for every rotation, so
:math:`L \propto \operatorname{tr} S(R)`: Wahba's least squares is already the maximum
likelihood with isotropic noise on both sensors, for any noise ratio, and ``method="tls"``
returns the same rotation as ``method="lstsq"``.

**Weights** :math:`w_i` divide both sensors' noise variances at sample :math:`i` by
:math:`w_i` (the ratio stays :math:`\kappa`); the weighted moments then give the weighted
maximum likelihood.

**Uncertainty.** To first order in noise over field the estimate's covariance is
:math:`\operatorname{Cov}(\operatorname{vec} H) = \Sigma \otimes G^{-1}`, the Cramér-Rao bound
of the functional model (:mod:`magalign.estimators.bound`), with :math:`\Sigma` estimated as
:math:`S(\hat H, \hat o) / \nu`. Gleser [4]_ shows the estimate consistent and asymptotically
normal; its covariance exceeds this one by a relative amount of order
:math:`\sigma_s^2 \sigma_r^2 / (\sigma_{\mathrm{eff}}^2 F^2)`, about 1.5e-4 at a noise of 1% of
the field.

References
----------
.. [1] W. A. Fuller, *Measurement Error Models*, Wiley, 1987, ch. 1 and 4.
.. [2] G. H. Golub, C. F. Van Loan, "An analysis of the total least squares problem", SIAM J.
   Numerical Analysis 17(6), 1980.
.. [3] S. Van Huffel, J. Vandewalle, *The Total Least Squares Problem: Computational Aspects and
   Analysis*, SIAM, 1991 (several right-hand sides; correlated and scaled noise).
.. [4] L. J. Gleser, "Estimation in a multivariate errors in variables regression model: large
   sample results", Annals of Statistics 9(1), 1981.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from magalign._validation import as_noise_ratio
from magalign.errors import FitError
from magalign.reductions.linear import LinearMoments

__all__ = ["DEFAULT_NOISE_RATIO", "solve_reverse_regression", "solve_total_least_squares"]

DEFAULT_NOISE_RATIO = 1.0
"""Sensor noise over reference noise assumed by ``method="tls"`` where it is neither declared
nor measurable (:mod:`magalign.reductions.noise`): two sensors of one type."""

# The block W_e of the three smallest generalised eigenvectors must be invertible for H to
# exist. It is close to orthogonal while the noise is small against the field; a condition
# number beyond 1e10 means the noise is comparable to the field along some direction, and the
# digits of H that would come out are not worth reporting.
_MAXIMUM_BLOCK_CONDITION = 1e10


def _centred(
    linear: LinearMoments,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(G, P, E)`` of the sensor block: about the means for the affine model, else as held.

    With the constant regressor last (``x = [s, 1]``), the moments about the means are the
    Schur complement of its entry: ``G - g gᵀ / W`` with ``g = Σ w s``, and likewise for
    ``P`` and ``E`` with ``Σ w e``.
    """
    gram, cross, residual = linear.gram, linear.residual_regressor, linear.residual
    if linear.current:
        return _partialled(linear)
    if not linear.intercept:
        return gram, cross, residual
    total = linear.weight
    sensor_sum, residual_sum = gram[:3, 3], cross[3]
    return (
        gram[:3, :3] - np.outer(sensor_sum, sensor_sum) / total,
        cross[:3] - np.outer(sensor_sum, residual_sum) / total,
        residual - np.outer(residual_sum, residual_sum) / total,
    )


def _partialled(
    linear: LinearMoments,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(G, P, E)`` of the sensor block with the exact regressors ``[1, c]`` partialled out.

    The Schur complement of the exact block ``G_xx`` (the constant and the current, after
    ``s`` in ``x = [s, 1, c]``), in its unit-diagonal scaling: the current's unit is free.
    """
    gram, cross, residual = linear.gram, linear.residual_regressor, linear.residual
    mixed, exact = gram[:3, 3:], gram[3:, 3:]
    cross_s, cross_x = cross[:3], cross[3:]
    scale = 1.0 / np.sqrt(np.diag(exact))
    inverse = np.linalg.inv(exact * np.outer(scale, scale)) * np.outer(scale, scale)
    return (
        gram[:3, :3] - mixed @ inverse @ mixed.T,
        cross_s - mixed @ inverse @ cross_x,
        residual - cross_x.T @ inverse @ cross_x,
    )


def solve_total_least_squares(
    linear: LinearMoments, *, noise_ratio: float = DEFAULT_NOISE_RATIO
) -> NDArray[np.float64]:
    """Maximum-likelihood coefficients of ``reference ≈ C @ x`` with both sensors noisy.

    Parameters
    ----------
    linear : LinearMoments
        Merged moments of all chunks, with (affine model) or without (linear model) the
        constant regressor.
    noise_ratio : float, optional
        ``κ = σ_s / σ_r``, the sensor's noise standard deviation over the reference's
        (dimensionless, >= 0). Default 1: sensors of one type. 0 is ordinary least squares
        (an exact sensor); ``inf`` the reverse regression (an exact reference,
        :func:`solve_reverse_regression`).

    Returns
    -------
    numpy.ndarray
        ``C``, shape ``(3, k)``: ``H`` (``k = 3``), or ``[H, o]`` with the offset in nT
        (``k = 4``).

    Raises
    ------
    FitError
        If the noise is comparable to the field, so that no well-determined ``H`` exists.
    """
    kappa = as_noise_ratio(noise_ratio)
    if kappa == 0.0:
        return linear.solution()  # Q is singular; the criterion is least squares
    if kappa == math.inf:
        return solve_reverse_regression(linear)
    gram, cross, residual = _centred(linear)
    anchor = linear.anchor[:, :3]
    k2 = kappa * kappa
    joint = np.block([[gram, cross], [cross.T, residual]])  # M' = Σ w [s; e][s; e]ᵀ
    noise = np.block(
        [[k2 * np.eye(3), -k2 * anchor.T], [-k2 * anchor, np.eye(3) + k2 * anchor @ anchor.T]]
    )  # Q' / σ_r²
    _, smallest = scipy.linalg.eigh(joint, noise, subset_by_index=[0, 2])
    sensor_block, residual_block = smallest[:3], smallest[3:]
    condition = np.linalg.cond(residual_block)
    if not condition < _MAXIMUM_BLOCK_CONDITION:
        raise FitError(
            "The errors-in-variables fit has no well-determined solution (the noise is "
            f"comparable to the field along some direction: condition {condition:.3g}); "
            "check the noise level, or use method='lstsq'."
        )
    delta = -np.linalg.solve(residual_block.T, sensor_block.T)
    return _with_offset(linear, delta)


def solve_reverse_regression(linear: LinearMoments) -> NDArray[np.float64]:
    r"""Maximum-likelihood coefficients of ``reference ≈ C @ x`` with an exact reference.

    With :math:`\sigma_r = 0` the sensor is the noisy side: :math:`s = H^{-1}(r - o) + n_s`,
    whose maximum-likelihood estimate is the least squares of the sensor on the reference,
    :math:`s \approx A r + b`, and then :math:`H = A^{-1}`, :math:`o = -A^{-1} b` (the
    likelihood does not depend on how it is parametrised). In the statistic's coordinates
    (:math:`r = C_0 s + e`, moments :math:`G, P, E` about the means for the affine model),
    :math:`H = (\sum r r^T)(\sum s r^T)^{-1}` becomes, with :math:`\Delta = H - C_0`,

    .. math::

        \Delta = (P^T C_0^T + E)(G C_0^T + P)^{-1},

    whose every term but :math:`G C_0^T` is small: no digit is lost at any signal-to-noise
    ratio. It is the limit of :func:`solve_total_least_squares` as the noise ratio grows.

    Parameters
    ----------
    linear : LinearMoments
        As for :func:`solve_total_least_squares`.

    Returns
    -------
    numpy.ndarray
        ``C``, shape ``(3, k)``, as for :func:`solve_total_least_squares`.

    Raises
    ------
    FitError
        If ``Σ s rᵀ`` is singular (the readings do not determine the map).
    """
    gram, cross, residual = _centred(linear)
    anchor = linear.anchor[:, :3]
    mixed = gram @ anchor.T + cross  # Σ s rᵀ (about the means)
    condition = np.linalg.cond(mixed)
    if not condition < _MAXIMUM_BLOCK_CONDITION:
        raise FitError(
            "The reverse regression (an exact reference) has no well-determined solution "
            f"(the sensor-reference cross moments have condition {condition:.3g}); check the "
            "excitation, or declare the noise differently."
        )
    delta = np.asarray(
        np.linalg.solve(mixed.T, (cross.T @ anchor.T + residual).T).T, dtype=np.float64
    )
    return _with_offset(linear, delta)


def _with_offset(linear: LinearMoments, delta: NDArray[np.float64]) -> NDArray[np.float64]:
    """``C = C_0 + Δ``, and for the affine model the likelihood's offset at that ``H``."""
    coefficients = linear.anchor.copy()
    coefficients[:, :3] += delta
    if linear.current:
        # b = b0 + (P_x - G_xs Δᵀ)ᵀ G_xx⁻¹: the exact regressors' least squares at that H.
        exact = linear.gram[3:, 3:]
        scale = 1.0 / np.sqrt(np.diag(exact))
        right = linear.residual_regressor[3:] - linear.gram[3:, :3] @ delta.T
        change = np.linalg.solve(exact * np.outer(scale, scale), right * scale[:, None])
        coefficients[:, 3:] += (change * scale[:, None]).T
        return coefficients
    if linear.intercept:
        # o = o0 + ē - Δ s̄ (the offset of the likelihood for the estimated H).
        coefficients[:, 3] += (linear.residual_regressor[3] - delta @ linear.gram[:3, 3]) / (
            linear.weight
        )
    return coefficients
