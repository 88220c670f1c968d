r"""Alignment of one sensor to a reference sensor: ``reference ≈ H @ sensor (+ offset)``.

Three models of the map (the paper's Eq. 2 and its premise):

- ``"linear"``, 9 parameters: :math:`r = H s`, a general matrix (Table 1's is not a rotation);
- ``"affine"``, 12 parameters: :math:`r = H s + o`;
- ``"rotation"``, 3 parameters: :math:`r = R s` with :math:`R \in SO(3)`, for two sensors that
  are each already orthogonal and equally scaled.

And three methods:

- ``"lstsq"`` (default), direct least squares of the model,
  :math:`\min \sum_i w_i \lVert r_i - H s_i - o \rVert^2`, linear in the parameters; for the
  rotation model it is Wahba's problem [1]_, solved by the SVD of
  :math:`B = \sum w_i r_i s_i^T = U S V^T` as :math:`R = U \operatorname{diag}(1, 1,
  \det U V^T) V^T`, never a reflection [2]_;
- ``"quadratic"``, the paper's estimator (Eq. 5-8, :mod:`magalign.paper`), linear model only;
- ``"tls"``, errors in variables (:mod:`magalign.eiv`): the maximum-likelihood estimate when both
  sensors are noisy, with the ratio of their noise levels known (equal by default), by total
  least squares of the same moments. Least squares takes the sensor's readings as exact and
  shrinks :math:`H` by about :math:`3\sigma_s^2 / F^2` (3e-4 at a noise of 1% of the field
  :math:`F`); this does not. For the rotation model Wahba's solution is already the maximum
  likelihood with isotropic noise on both sensors, and ``"tls"`` returns it.

Every fit is a reduction (:mod:`magalign.moments`): one pass over the data into fixed-size
moments, then a small solve in :func:`solve_alignment`, so that chunked files and distributed
collections fit with the same code.

Uncertainty. The residuals :math:`e_i = r_i - \hat H s_i - \hat o` are taken as independent,
zero-mean, with one 3×3 covariance :math:`\Sigma` estimated as :math:`S(\hat C) / \nu`
(:math:`\nu` the degrees of freedom per component). Noise on the sensor enters the residual as
:math:`-H n_s` and is thereby included, to first order in noise over field. Then

- linear and affine: :math:`\operatorname{Cov}(\operatorname{vec} C) = \Sigma \otimes G^{-1}`
  with :math:`G = \sum w x x^T` and :math:`x = s` or :math:`[s, 1]` (the Gauss-Markov result
  for a multivariate regression; for ``"tls"`` the same, to first order, at its estimate);
- rotation: the information of a small turn :math:`\delta\theta` of
  :math:`R = \exp([\delta\theta]_\times)\hat R` is
  :math:`J = \sum w_i [u_i]_\times^T \Sigma^{-1} [u_i]_\times` with :math:`u_i = \hat R s_i`,
  and the Euler angles' covariance is :math:`T^{-1} J^{-1} T^{-T}` with :math:`T` of
  :func:`magalign.rotation.euler_rate_matrix`.

References
----------
.. [1] G. Wahba, "A Least Squares Estimate of Satellite Attitude", SIAM Review 7(3), 1965.
.. [2] F. L. Markley, "Attitude determination using vector observations and the singular value
   decomposition", J. Astronautical Sciences 36(3), 1988.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import (
    as_choice,
    as_vectors,
    as_weights,
    require_finite,
    require_same_rows,
)
from magalign.calibration import METHODS, PARAMETER_NAMES, Alignment
from magalign.eiv import DEFAULT_NOISE_RATIO, as_noise_ratio, solve_total_least_squares
from magalign.errors import CalibrationWarning
from magalign.excitation import assess
from magalign.moments import AlignmentMoments, accumulate
from magalign.paper import covariance as paper_covariance
from magalign.paper import solve_squared_rows
from magalign.rotation import GIMBAL_LOCK_COS_BETA, euler_rate_matrix, matrix_to_euler

__all__ = [
    "METHODS",
    "MODELS",
    "alignment_moments",
    "fit_alignment",
    "solve_alignment",
]

MODELS = tuple(PARAMETER_NAMES)

# Unknowns per reference component: the fewest samples that determine each model.
_UNKNOWNS_PER_ROW = {
    ("linear", "lstsq"): 3,
    ("affine", "lstsq"): 4,
    ("rotation", "lstsq"): 1,
    ("linear", "quadratic"): 6,
    ("linear", "tls"): 3,
    ("affine", "tls"): 4,
    ("rotation", "tls"): 1,
}
# Solving needs at least this many samples even where the unknowns per row are fewer.
_MINIMUM_SAMPLES = {key: max(unknowns, 2) for key, unknowns in _UNKNOWNS_PER_ROW.items()}

# Euler-angle covariance is not reported this close to gimbal lock: T is nearly singular there
# and the angles' errors, though finite, no longer describe the rotation's.
_COVARIANCE_GIMBAL_COS_BETA = max(GIMBAL_LOCK_COS_BETA, 1e-6)


def _check_noise_ratio(method: str, noise_ratio: float | None) -> float:
    """The noise ratio ``method="tls"`` assumes; refused for the methods that take none."""
    if noise_ratio is None:
        return DEFAULT_NOISE_RATIO
    if method != "tls":
        raise ValueError(
            f"`noise_ratio` is the errors-in-variables assumption of method='tls'; "
            f"method={method!r} takes the sensor's readings as exact and has none."
        )
    return as_noise_ratio(noise_ratio)


def _check_model_method(model: str, method: str) -> None:
    as_choice(model, "model", MODELS)
    as_choice(method, "method", METHODS)
    if method == "quadratic" and model != "linear":
        raise ValueError(
            f"method='quadratic' (the paper's Eq. 5-8) estimates the linear model only, not "
            f"model={model!r}; use method='lstsq' for it."
        )


def alignment_moments(model: str, method: str) -> Callable[..., AlignmentMoments]:
    """The ``from_chunk`` function whose reduction :func:`solve_alignment` needs.

    Parameters
    ----------
    model, method : str
        As for :func:`fit_alignment`.

    Returns
    -------
    callable
        ``from_chunk(reference, sensor, weights=None) -> AlignmentMoments``.
    """
    _check_model_method(model, method)
    return functools.partial(
        AlignmentMoments.from_chunk, intercept=model == "affine", quadratic=method == "quadratic"
    )


def fit_alignment(
    reference: ArrayLike,
    sensor: ArrayLike,
    *,
    model: str = "linear",
    method: str = "lstsq",
    weights: ArrayLike | None = None,
    noise_ratio: float | None = None,
    robust: str | None = None,
) -> Alignment:
    r"""Estimate the map from ``sensor`` readings to ``reference`` readings.

    Finds :math:`H` (and :math:`o`) such that ``reference ≈ H @ sensor + o`` for readings of the
    same field taken together by both sensors while the array turns (Eq. 2).

    Parameters
    ----------
    reference : array_like
        Readings of the reference sensor, shape ``(N, 3)``, nT.
    sensor : array_like
        Readings of the sensor to align, shape ``(N, 3)``, nT, row for row with ``reference``.
    model : {"linear", "affine", "rotation"}, optional
        ``H`` a general matrix (9 parameters), plus an offset (12), or a rotation (3).
    method : {"lstsq", "quadratic", "tls"}, optional
        Direct least squares (default), the paper's squared-row estimator (Eq. 5-8, linear
        model only), or errors in variables (both sensors noisy: :mod:`magalign.eiv`), unbiased
        where the noise is not small against the field (MEMS sensors).
    weights : array_like, optional
        Non-negative weight of each sample, shape ``(N,)``: relative inverse noise variances
        (of both sensors for ``method="tls"``).
    noise_ratio : float, optional
        ``method="tls"`` only: the sensor's noise standard deviation over the reference's,
        dimensionless, >= 0. Default 1 (two sensors of one type); 0 gives least squares. The
        rotation's estimate does not depend on it.
    robust : {"huber", "tukey"}, optional
        Fit with a robust loss by reweighted passes (:mod:`magalign.robust`), so that spikes
        and interference do not move the estimate; :func:`magalign.robust.fit_alignment_robust`
        also returns the weights and the samples judged outliers.

    Returns
    -------
    Alignment
        The estimate with its residuals, covariance and excitation condition.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or length, NaN or inf, too few samples, or an unknown
        model or method.
    DegenerateDataError
        If the readings do not excite every parameter; the message says which and the motion
        that would.

    Warns
    -----
    CalibrationWarning
        If some parameter is only weakly excited, or a covariance cannot be given.

    Examples
    --------
    >>> import magalign as ma
    >>> sim = ma.simulate(500, misalignment=[0.01, -0.02, 0.005], noise=1.0, rng=0)
    >>> fit = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    >>> bool(abs(fit.euler - [0.01, -0.02, 0.005]).max() < 1e-4)
    True
    """
    if robust is not None:
        from magalign.robust import fit_alignment_robust

        if method != "lstsq" or noise_ratio is not None:
            raise ValueError("`robust` reweights direct least squares; use method='lstsq'.")
        return fit_alignment_robust(
            reference, sensor, model=model, loss=robust, weights=weights
        ).result
    from_chunk = alignment_moments(model, method)
    _check_noise_ratio(method, noise_ratio)
    reference_array = as_vectors(reference, "reference", check_finite=False)
    sensor_array = as_vectors(sensor, "sensor", check_finite=False)
    require_same_rows(reference_array, sensor_array, ("reference", "sensor"))
    weight_array = as_weights(weights, sensor_array.shape[0])
    _require_samples(sensor_array.shape[0], model, method)
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite data: reported below
        moments = accumulate(from_chunk, reference_array, sensor_array, weight_array)
    if not moments.is_finite():
        # A NaN or inf in the data makes the moments non-finite: find it for the message.
        require_finite(reference_array, "reference")
        require_finite(sensor_array, "sensor")
        raise ValueError(
            "The readings are too large for their squares to be summed in float64; "
            "express them in a larger unit."
        )
    return solve_alignment(moments, model=model, method=method, noise_ratio=noise_ratio)


def _require_samples(count: int, model: str, method: str) -> None:
    minimum = _MINIMUM_SAMPLES[(model, method)]
    if count < minimum:
        raise ValueError(
            f"The {model} model by method={method!r} needs at least {minimum} samples "
            f"({len(PARAMETER_NAMES[model])} parameters), got {count}."
        )


def solve_alignment(
    moments: AlignmentMoments,
    *,
    model: str = "linear",
    method: str = "lstsq",
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
    noise_ratio: float | None = None,
) -> Alignment:
    """Solve the alignment from reduced moments (the last step of :func:`fit_alignment`).

    Parameters
    ----------
    moments : AlignmentMoments
        Merged statistic of all chunks, built with :func:`alignment_moments`.
    model, method : str
        As for :func:`fit_alignment`; must match what ``moments`` was gathered for.
    unit : str, optional
        Unit of the data, recorded in the result.
    reference_name, sensor_name : str, optional
        Names of the sensors, recorded in the result.
    noise_ratio : float, optional
        As for :func:`fit_alignment` (``method="tls"`` only).

    Returns
    -------
    Alignment
    """
    _check_model_method(model, method)
    ratio = _check_noise_ratio(method, noise_ratio)
    linear = moments.linear
    if linear.intercept != (model == "affine") or (moments.quadratic is None) != (
        method != "quadratic"
    ):
        raise ValueError(f"These moments were not gathered for model={model!r}, method={method!r}.")
    _require_samples(linear.count, model, method)
    mean = linear.gram[:3, 3] / linear.weight if linear.intercept else np.zeros(3)
    excitation = assess(linear.gram[:3, :3] / linear.weight, mean, model)
    notes = list(excitation.warnings)
    dof = linear.count - _UNKNOWNS_PER_ROW[(model, method)]

    offset = np.zeros(3)
    covariance: NDArray[np.float64] | None = None
    if method == "quadratic":
        matrix = solve_squared_rows(moments.quadratic, linear.cross[:, :3])
        residual = linear.residual_at(matrix)
        if dof > 0:
            covariance = paper_covariance(moments.quadratic, matrix, residual / dof)
    elif model == "rotation":
        # Wahba's solution is also the maximum likelihood of method="tls" (magalign.eiv).
        matrix = _wahba(linear.cross)
        residual = linear.residual_at(matrix)
        if dof > 0:
            covariance = _rotation_covariance(matrix, linear.gram, residual / dof, notes)
    else:
        if method == "tls":
            coefficients = solve_total_least_squares(linear, noise_ratio=ratio)
        else:
            coefficients = linear.solution()
        matrix = coefficients[:, :3].copy()
        if model == "affine":
            offset = coefficients[:, 3].copy()
        residual = linear.residual_at(coefficients)
        if dof > 0:
            covariance = _regression_covariance(linear.gram, residual / dof, model)
    if dof <= 0:
        notes.append("No degree of freedom is left to estimate the noise: covariance is None.")
    for note in notes:
        warnings.warn(note, CalibrationWarning, stacklevel=3)
    residual_rms = np.sqrt(np.clip(np.diag(residual), 0.0, None) / linear.weight)
    return Alignment(
        matrix=matrix,
        offset=offset,
        model=model,
        method=method,
        n_samples=linear.count,
        residual_rms=residual_rms,
        covariance=covariance,
        condition_number=excitation.condition_number,
        excitation_ratio=excitation.ratio,
        degrees_of_freedom=max(dof, 0),
        unit=unit,
        reference_name=reference_name,
        sensor_name=sensor_name,
        warnings=tuple(notes),
    )


def _wahba(cross: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation maximising ``trace(Rᵀ B)`` for ``B = Σ w r sᵀ``: SVD with the sign correction."""
    u, _, vt = np.linalg.svd(cross)
    correction = np.diag([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0])
    return u @ correction @ vt


def _scaled_inverse(gram: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of a positive-definite Gram matrix, scaled to a unit diagonal for accuracy."""
    scale = 1.0 / np.sqrt(np.diag(gram))
    return np.linalg.inv(gram * scale[:, None] * scale[None, :]) * scale[:, None] * scale[None, :]


def _regression_covariance(
    gram: NDArray[np.float64], noise: NDArray[np.float64], model: str
) -> NDArray[np.float64]:
    """``Σ ⊗ G⁻¹`` of the coefficients, reordered as ``PARAMETER_NAMES[model]``."""
    k = gram.shape[0]
    by_row = np.kron(noise, _scaled_inverse(gram))  # index: row * k + regressor
    if model == "affine":
        order = [row * k + column for row in range(3) for column in range(3)]
        order += [row * k + 3 for row in range(3)]
        by_row = by_row[np.ix_(order, order)]
    return by_row


def _skew(vector: NDArray[np.float64]) -> NDArray[np.float64]:
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _rotation_covariance(
    rotation: NDArray[np.float64],
    gram: NDArray[np.float64],
    noise: NDArray[np.float64],
    notes: list[str],
) -> NDArray[np.float64] | None:
    """Covariance of the Euler angles ``(alpha, beta, gamma)`` of a Wahba fit, rad²."""
    try:
        np.linalg.cholesky(noise)
    except np.linalg.LinAlgError:
        # Exact data, or residuals confined to a plane or a line: no noise model to speak of.
        notes.append(
            "The residual covariance is singular (exact data, or a rotation that does not fit): "
            "the covariance is None."
        )
        return None
    rotated = rotation @ gram[:3, :3] @ rotation.T  # Σ w u uᵀ with u = R s
    weight_matrix = np.linalg.inv(noise)
    generators = np.array([_skew(axis) for axis in np.eye(3)])  # [u]× = Σ_k u_k E_k
    information = np.einsum("kl,kai,ab,lbj->ij", rotated, generators, weight_matrix, generators)
    turn_covariance = np.linalg.inv(information)
    angles = matrix_to_euler(rotation)
    if abs(np.cos(angles[1])) < _COVARIANCE_GIMBAL_COS_BETA:
        notes.append("beta is at ±90° (gimbal lock): the Euler angles' covariance is None.")
        return None
    to_angles = np.linalg.inv(euler_rate_matrix(angles))
    covariance = to_angles @ turn_covariance @ to_angles.T
    return 0.5 * (covariance + covariance.T)
