r"""Robust fits: iteratively reweighted passes of the same reductions.

Real recordings carry spikes, a motor switched on, a sample read twice. Least squares gives
each sample a pull proportional to its residual, so a few spikes of 1000 nT move a fit made
of thousands of clean 1 nT samples. A robust fit gives each sample a weight :math:`w(d)` of its
normalised residual :math:`d` and refits, until the weights settle (iteratively reweighted least
squares [1]_): every pass is one reduction over the data with ``weights=``, so memory stays
constant and files are handled like arrays.

Normalised residual. For an alignment, the residual :math:`e_i = r_i - H s_i - o` of a sample
is a 3-vector; :math:`d_i = \sqrt{e_i^T \hat\Sigma^{-1} e_i}` with :math:`\hat\Sigma` the residual
covariance of the current weighted fit, rescaled so that the median of :math:`d_i^2` is that of
a :math:`\chi^2_3` variable (2.366): the scale of the clean majority, not of the spikes. For an
intrinsic calibration the residual is the scalar :math:`|M(x - o)| - F`, normalised by its
median absolute deviation (÷ 0.6745).

Losses:

- ``"huber"``: :math:`w = 1` for :math:`d \le k`, :math:`k/d` beyond (:data:`HUBER_K`):
  convex, a unique solution, 95 % efficient on clean Gaussian data;
- ``"tukey"``: the redescending biweight :math:`w = (1 - (d/c)^2)^2` for :math:`d < c`, 0
  beyond (:data:`TUKEY_C`): gross outliers get no weight at all; started from the Huber
  solution, since a redescending loss has local minima.

References
----------
.. [1] P. J. Huber, E. M. Ronchetti, "Robust Statistics", 2nd ed., Wiley, 2009, §7.8.
.. [2] J. W. Tukey, A. E. Beaton, "The fitting of power series, meaning polynomials,
   illustrated on band-spectroscopic data", Technometrics 16(2), 1974.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import as_choice, as_vectors, as_weights, require_same_rows
from magalign.errors import CalibrationWarning, FitError

__all__ = [
    "HUBER_K",
    "LOSSES",
    "OUTLIER_DISTANCE",
    "TUKEY_C",
    "RobustFit",
    "fit_alignment_robust",
    "fit_intrinsic_robust",
    "loss_weights",
]

LOSSES = ("huber", "tukey")
# Huber's threshold on the normalised residual: 1.345 gives 95 % efficiency for one Gaussian
# component; for the norm of three it is the 90 % point of the chi distribution with 3 degrees
# of freedom, 2.50, which keeps the same efficiency for a vector residual.
HUBER_K = 2.50
# Tukey's biweight cut-off: 4.685 for one component (95 % efficiency); for a 3-vector norm the
# equivalent, sqrt of the chi-square(3) 99.99 % point, 4.70 — nearly the same.
TUKEY_C = 4.70
# Median of a chi-square variable with 3 degrees of freedom, and 1/Φ⁻¹(3/4) for the MAD.
_CHI2_3_MEDIAN = 2.366
_MAD_TO_SIGMA = 1.0 / 0.6745
# Iterations stop when no weight moves by more than this, or after _MAX_ITERATIONS passes.
_WEIGHT_TOLERANCE = 1e-6
_MAX_ITERATIONS = 50
# Samples whose normalised residual at the end exceeds this are reported as outliers: a clean
# Gaussian 3-vector residual does so about once in 10,000 samples (chi-square(3) at 22.1).
OUTLIER_DISTANCE = 4.70


def loss_weights(distance: NDArray[np.float64], loss: str) -> NDArray[np.float64]:
    """IRLS weights ``w(d)`` of normalised residuals ``d >= 0`` for ``loss``."""
    if loss == "huber":
        return np.minimum(1.0, HUBER_K / np.maximum(distance, 1e-300))
    ratio = distance / TUKEY_C
    return np.where(ratio < 1.0, (1.0 - ratio**2) ** 2, 0.0)


@dataclass(frozen=True, eq=False)
class RobustFit:
    """A robust fit and what it made of each sample.

    Attributes
    ----------
    result : Alignment or Intrinsic
        The fit at the final weights (its covariance is that of the weighted fit).
    weights : numpy.ndarray
        Final weight of each sample, ``(N,)``, in [0, 1] (times any weights given).
    outliers : numpy.ndarray
        Samples judged outliers (normalised residual above :data:`OUTLIER_DISTANCE`),
        boolean ``(N,)``.
    loss : str
        ``"huber"`` or ``"tukey"``.
    iterations : int
        Reweighted passes made.
    converged : bool
        Whether the weights settled before the iteration limit.
    """

    result: Any
    weights: NDArray[np.float64]
    outliers: NDArray[np.bool_]
    loss: str
    iterations: int
    converged: bool


def _alignment_distances(
    fit: Any, reference: NDArray[np.float64], sensor: NDArray[np.float64], weights: NDArray
) -> NDArray[np.float64]:
    residuals = reference - fit.apply(sensor)
    used = weights > 0.0
    covariance = np.cov(residuals[used].T, aweights=weights[used])
    try:
        whitened = np.linalg.solve(np.linalg.cholesky(covariance), residuals.T).T
    except np.linalg.LinAlgError:  # exact data: nothing to normalise by
        return np.zeros(len(residuals))
    squared = np.sum(whitened**2, axis=1)
    scale = np.median(squared[used]) / _CHI2_3_MEDIAN
    return np.sqrt(squared / scale) if scale > 0.0 else np.zeros(len(residuals))


def _intrinsic_distances(fit: Any, readings: NDArray[np.float64], weights: NDArray) -> NDArray:
    target = 1.0 if fit.field is None else fit.field
    residuals = np.linalg.norm(fit.apply(readings), axis=1) - target
    used = weights > 0.0
    centre = np.median(residuals[used])
    spread = np.median(np.abs(residuals[used] - centre)) * _MAD_TO_SIGMA
    return np.abs(residuals - centre) / spread if spread > 0.0 else np.zeros(len(residuals))


def _reweight(
    fit_weighted: Callable[[NDArray[np.float64]], Any],
    distances: Callable[[Any, NDArray[np.float64]], NDArray[np.float64]],
    prior: NDArray[np.float64],
    loss: str,
) -> RobustFit:
    """IRLS: Huber from least squares, then (for "tukey") the biweight from Huber's solution."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)  # the passes before the last
        fit = fit_weighted(prior)
        weights = prior
        iterations, converged = 0, False
        for stage in ("huber", loss) if loss == "tukey" else ("huber",):
            converged = False
            for _ in range(_MAX_ITERATIONS):
                new = prior * loss_weights(distances(fit, weights), stage)
                if not new.sum() > 0.0:
                    raise FitError(
                        "The robust fit gave every sample zero weight; the data do not follow "
                        "the model at all."
                    )
                iterations += 1
                moved = np.max(np.abs(new - weights))
                weights = new
                fit = fit_weighted(weights)
                if moved < _WEIGHT_TOLERANCE:
                    converged = True
                    break
    fit = fit_weighted(weights)  # once more, with the fit's own warnings shown
    outliers = (distances(fit, weights) > OUTLIER_DISTANCE) & (prior > 0.0)
    if not converged:
        warnings.warn(
            f"The robust {loss} fit did not settle in {_MAX_ITERATIONS} passes.",
            CalibrationWarning,
            stacklevel=3,
        )
    return RobustFit(fit, weights, outliers, loss, iterations, converged)


def fit_alignment_robust(
    reference: ArrayLike,
    sensor: ArrayLike,
    *,
    model: str = "linear",
    loss: str = "huber",
    weights: ArrayLike | None = None,
) -> RobustFit:
    """Fit ``reference ≈ H @ sensor (+ offset)`` with a robust loss (see the module notes).

    Parameters
    ----------
    reference, sensor : array_like
        Readings ``(N, 3)`` in nT, row for row.
    model : {"linear", "affine", "rotation"}, optional
        As for :func:`magalign.fit_alignment` (direct least squares at each pass).
    loss : {"huber", "tukey"}, optional
        Robust loss.
    weights : array_like, optional
        Prior weights ``(N,)``, multiplied by the robust ones.

    Returns
    -------
    RobustFit
        ``result`` is an :class:`~magalign.Alignment`; ``outliers`` marks the samples the fit
        set aside.
    """
    from magalign.align import fit_alignment

    as_choice(loss, "loss", LOSSES)
    reference_array = as_vectors(reference, "reference")
    sensor_array = as_vectors(sensor, "sensor")
    require_same_rows(reference_array, sensor_array, ("reference", "sensor"))
    prior = as_weights(weights, len(sensor_array))
    prior = np.ones(len(sensor_array)) if prior is None else prior

    def fit_weighted(current: NDArray[np.float64]) -> Any:
        return fit_alignment(reference_array, sensor_array, model=model, weights=current)

    def distances(fit: Any, current: NDArray[np.float64]) -> NDArray[np.float64]:
        return _alignment_distances(fit, reference_array, sensor_array, current)

    return _reweight(fit_weighted, distances, prior, loss)


def fit_intrinsic_robust(
    readings: ArrayLike,
    *,
    field: float | None = None,
    model: str = "ellipsoid",
    loss: str = "huber",
    weights: ArrayLike | None = None,
) -> RobustFit:
    """Intrinsic calibration with a robust loss on ``|M (x - o)| - field`` (module notes).

    Parameters
    ----------
    readings : array_like
        Raw readings ``(N, 3)``.
    field, model : optional
        As for :func:`magalign.fit_intrinsic`.
    loss : {"huber", "tukey"}, optional
        Robust loss.
    weights : array_like, optional
        Prior weights ``(N,)``.

    Returns
    -------
    RobustFit
        ``result`` is an :class:`~magalign.Intrinsic`.
    """
    from magalign.intrinsic import fit_intrinsic

    as_choice(loss, "loss", LOSSES)
    readings_array = as_vectors(readings, "readings")
    prior = as_weights(weights, len(readings_array))
    prior = np.ones(len(readings_array)) if prior is None else prior

    def fit_weighted(current: NDArray[np.float64]) -> Any:
        return fit_intrinsic(readings_array, field=field, model=model, weights=current)

    def distances(fit: Any, current: NDArray[np.float64]) -> NDArray[np.float64]:
        return _intrinsic_distances(fit, readings_array, current)

    return _reweight(fit_weighted, distances, prior, loss)
