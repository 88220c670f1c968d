r"""The Cramér-Rao lower bound of the alignment parameters, both sensors noisy.

The model is the functional errors-in-variables model of :mod:`magalign.estimators.tls`: at sample
:math:`i` the sensor sees the true field :math:`s^0_i` (unknown) and reads
:math:`s_i = s^0_i + n_{s,i}`, the reference reads :math:`r_i = H s^0_i + o + n_{r,i}`, with
independent Gaussian noise of standard deviations :math:`\sigma_s` and :math:`\sigma_r` on
every component. The parameters are those of the model (``PARAMETER_NAMES[model]``) and the
:math:`3N` nuisance components of the :math:`s^0_i`.

**The bound.** Per sample, the mean of :math:`y_i = [s_i; r_i]` is :math:`[s^0_i; H s^0_i + o]`
with noise covariance :math:`Q = \operatorname{diag}(\sigma_s^2 I, \sigma_r^2 I)`. Removing the
nuisance from the Fisher information (its Schur complement) projects each sample's information
onto the residual :math:`r - H s - o`, annihilated by :math:`A = [-H, I]`, of covariance

.. math::

    \Sigma = A Q A^T = \sigma_r^2 I + \sigma_s^2 H H^T ,

so that the information of the parameters :math:`\theta` is

.. math::

    J = \sum_i D_i^T \Sigma^{-1} D_i, \qquad D_i = \partial (H s^0_i + o) / \partial \theta,

and the bound is :math:`\operatorname{Cov}(\hat\theta) \succeq J^{-1}` for any unbiased
estimate [1]_. In closed form:

- linear and affine: :math:`J^{-1} = \Sigma \otimes G^{-1}`, :math:`G = \sum x x^T` with
  :math:`x = s^0` or :math:`[s^0, 1]` (matrix row by row, then the offset);
- rotation, :math:`R = \exp([\delta\theta]_\times) R_0`: :math:`\Sigma = (\sigma_r^2 +
  \sigma_s^2) I` and the information of the small turn is :math:`J_\theta = \sum_i
  [u_i]_\times^T \Sigma^{-1} [u_i]_\times = (\operatorname{tr} U\, I - U) / (\sigma_r^2 +
  \sigma_s^2)` with :math:`u_i = R_0 s^0_i` and :math:`U = \sum u u^T`; the Euler angles'
  bound is :math:`T^{-1} J_\theta^{-1} T^{-T}` with :math:`T` of
  :func:`magalign.rotation.euler_rate_matrix`. Readings spread evenly over the sphere of
  radius :math:`F` have :math:`U = N F^2 I / 3`, so each component of the turn has the bound
  :math:`3 (\sigma_r^2 + \sigma_s^2) / (2 N F^2)`.

**Which bound this is, and when it is exact.** The expression is the one that the first-order
"effective residual covariance" argument gives (sensor noise entering the residual as
:math:`-H n_s`), but for Gaussian noise it is not an approximation: because the mean of
:math:`y_i` is linear in :math:`s^0_i`, the Schur complement above is exact at every noise
level, and :math:`\Sigma \otimes G_0^{-1}` *is* the errors-in-variables Cramér-Rao bound of the
functional model, given the noise-free readings. Two things are approximate:

- the readings: given the measured ones instead, :math:`G` exceeds :math:`G_0` by
  :math:`N \sigma_s^2 I` on average, and the bound is understated by the relative amount
  :math:`3 \sigma_s^2 / F^2` (3e-4 at a noise of 1% of the field);
- attainment: with the sensor exact (:math:`\sigma_s = 0`) the bound of the linear and affine
  models is attained by least squares exactly, at any :math:`N` (Gauss-Markov). With
  :math:`\sigma_s > 0` the number of nuisance parameters grows with :math:`N`, and even the
  maximum-likelihood estimate (``method="tls"``, or Wahba's for the rotation) exceeds the
  bound by a relative amount of order
  :math:`\sigma_s^2 \sigma_r^2 / ((\sigma_r^2 + \sigma_s^2) F^2 / 3)`, 1.5e-4 at 1% of the
  field [2]_ [3]_. Both are far below what a Monte Carlo of a few thousand trials resolves.

References
----------
.. [1] S. M. Kay, *Fundamentals of Statistical Signal Processing: Estimation Theory*,
   Prentice Hall, 1993, ch. 3 (the vector bound, its Gaussian form, nuisance parameters).
.. [2] L. J. Gleser, "Estimation in a multivariate errors in variables regression model: large
   sample results", Annals of Statistics 9(1), 1981.
.. [3] W. A. Fuller, *Measurement Error Models*, Wiley, 1987, §1.3 (the variance of the
   maximum-likelihood slope with the ratio of the noise variances known).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._linalg import inverse_scaled, symmetric
from magalign._validation import as_choice, as_matrix, as_noise, as_vectors
from magalign.calibration.document import ParameterEstimate
from magalign.estimators.excitation import assess
from magalign.models import ALIGNMENT_MODELS, DEFAULT_ALIGNMENT_MODEL, PARAMETER_NAMES, by_row_order
from magalign.rotation import matrix_to_euler, turn_information, turn_to_euler

__all__ = ["Bound", "crlb"]

# A matrix given for the rotation model must be a rotation to this accuracy (|Hᵀ H - I| and
# |det H - 1|): a fitted or Euler-built rotation is one to rounding, and 1e-6 still admits one
# written to seven significant digits.
ROTATION_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class Bound(ParameterEstimate):
    """The Cramér-Rao lower bound of one recording's alignment parameters.

    Attributes
    ----------
    model : str
        ``"linear"``, ``"affine"`` or ``"rotation"``.
    covariance : numpy.ndarray or None
        The bound on the covariance of any unbiased estimate, shape ``(p, p)``, in the order
        of :attr:`parameter_names` (``PARAMETER_NAMES[model]``): the matrix row by row
        (dimensionless²), then the offset (nT²); or the Euler angles ``alpha, beta, gamma``
        (rad²) for the rotation model. ``None`` for Euler angles at gimbal lock (``beta`` at
        ±90°), where they do not describe a small turn; :attr:`turn_covariance` still does.
    turn_covariance : numpy.ndarray or None
        Rotation model: the bound on the small turn ``δθ`` of ``R = exp([δθ]×) R₀`` (the
        rotation vector, in the reference frame), shape ``(3, 3)``, rad². None otherwise.
    residual_covariance : numpy.ndarray
        ``Σ = σ_r² I + σ_s² H Hᵀ``, shape ``(3, 3)``, nT²: the covariance of
        ``reference - H @ sensor - offset`` at the true parameters.
    n_samples : int
        Number of readings the bound is for.
    """

    model: str
    covariance: NDArray[np.float64] | None
    turn_covariance: NDArray[np.float64] | None
    residual_covariance: NDArray[np.float64]
    n_samples: int

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the parameters, in the order of :attr:`covariance`."""
        return PARAMETER_NAMES[self.model]


def _rotation(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    departure = max(
        float(np.abs(matrix.T @ matrix - np.eye(3)).max()), abs(np.linalg.det(matrix) - 1.0)
    )
    if departure > ROTATION_TOLERANCE:
        raise ValueError(
            "Expected `matrix` to be a rotation for model='rotation' (orthogonal, determinant "
            f"+1), but it departs from one by {departure:.3g}; pass "
            "magalign.nearest_rotation(matrix), or use model='linear'."
        )
    return matrix


def crlb(
    sensor: ArrayLike,
    *,
    noise: float,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    reference_noise: float | None = None,
    matrix: ArrayLike | None = None,
) -> Bound:
    r"""Cramér-Rao lower bound of the alignment parameters for one recording.

    Parameters
    ----------
    sensor : array_like
        The sensor's readings, shape ``(N, 3)``, nT: the noise-free ones where known (a
        simulation), else the measured ones, which understate the bound by about
        ``3 noise² / F²`` relatively (see :mod:`magalign.estimators.bound`).
    noise : float
        Standard deviation of the sensor's noise on each component, ``σ_s``, nT.
    model : {"linear", "affine", "rotation"}, optional
        The model whose parameters are bounded (``PARAMETER_NAMES[model]``). Default
        ``"linear"``, as for :func:`magalign.fit_alignment`.
    reference_noise : float, optional
        Standard deviation of the reference's noise on each component, ``σ_r``, nT. Default:
        ``noise`` (two sensors of one type).
    matrix : array_like, optional
        ``H``, shape ``(3, 3)``: the true or estimated map (``reference ≈ H @ sensor``); a
        rotation for ``model="rotation"``. Default: the identity. The bound depends on it
        through ``Σ = σ_r² I + σ_s² H Hᵀ`` and, for the rotation, through the Euler angles.

    Returns
    -------
    Bound
        The bound on the covariance, its standard errors, and for the rotation the bound on
        the turn vector.

    Raises
    ------
    ValueError
        For readings of the wrong shape, a negative noise, noise levels that leave ``Σ``
        singular (both zero, or an exact reference and a singular ``H``), or a ``matrix``
        that is not a rotation for ``model="rotation"``.
    DegenerateDataError
        If the readings do not excite every parameter of ``model`` (the bound is infinite).

    Examples
    --------
    >>> import numpy as np
    >>> import magalign as ma
    >>> octahedron = 50_000.0 * np.vstack([np.eye(3), -np.eye(3)])  # even over the sphere
    >>> bound = ma.crlb(np.tile(octahedron, (100, 1)), noise=1.0, model="rotation")
    >>> bool(np.allclose(bound.stderr, np.sqrt(3 * 2.0 / (2 * 600 * 50_000.0**2))))
    True
    """
    as_choice(model, "model", ALIGNMENT_MODELS)
    readings = as_vectors(sensor, "sensor")
    sigma_s = as_noise(noise, "noise")
    sigma_r = sigma_s if reference_noise is None else as_noise(reference_noise, "reference_noise")
    h = np.eye(3) if matrix is None else as_matrix(matrix, "matrix")
    if model == "rotation":
        h = _rotation(h)
    n = readings.shape[0]
    minimum = 2 if model == "rotation" else (4 if model == "affine" else 3)
    if n < minimum:
        raise ValueError(
            f"The {model} model needs at least {minimum} readings for a finite bound, got {n}."
        )
    gram = readings.T @ readings
    mean = readings.mean(axis=0)
    assess(gram / n, mean, model)  # raises DegenerateDataError for an infinite bound

    residual = sigma_r**2 * np.eye(3) + sigma_s**2 * (h @ h.T)
    try:
        residual_information = np.linalg.inv(np.linalg.cholesky(residual))
    except np.linalg.LinAlgError:
        raise ValueError(
            "The noise levels leave the residual covariance σ_r² I + σ_s² H Hᵀ singular (both "
            "zero, or an exact reference and a singular matrix): the bound is zero along some "
            "direction; give `noise` and `reference_noise` > 0."
        ) from None
    weight = residual_information.T @ residual_information  # Σ⁻¹

    if model == "rotation":
        # D_i = ∂(exp([δθ]×) R₀ s_i)/∂δθ = -[u_i]× with u_i = R₀ s_i, and [u]× = Σ_k u_k E_k
        # for the generators E_k = [e_k]×: J = Σ_kl U_kl E_kᵀ Σ⁻¹ E_l with U = Σ u uᵀ.
        turn = inverse_scaled(turn_information(h @ gram @ h.T, weight))
        to_angles = turn_to_euler(matrix_to_euler(h))
        covariance = None if to_angles is None else symmetric(to_angles @ turn @ to_angles.T)
        return Bound(model, covariance, turn, residual, n)

    # D_i = ∂(H s_i + o)/∂θ = I ⊗ x_iᵀ for θ = vec(C) row by row, C = H or [H, o] and
    # x = s or [s, 1]: J = Σ⁻¹ ⊗ G, G = Σ x xᵀ; then the offsets after the matrix.
    if model == "affine":
        total = readings.sum(axis=0)
        gram = np.block([[gram, total[:, None]], [total[None, :], np.array([[float(n)]])]])
    information = np.kron(weight, gram)  # index: row * k + regressor
    order = by_row_order(model)
    information = information[np.ix_(order, order)]
    return Bound(model, inverse_scaled(information), None, residual, n)
