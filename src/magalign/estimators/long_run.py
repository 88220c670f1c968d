r"""Covariances that hold when residuals are correlated in time: the jackknife over batches.

Every fit's covariance by default assumes residuals independent from sample to sample. Real
residuals are not: a field that is not quite uniform along the path, or errors of a reference,
stay correlated over hundreds of samples, and the independent-residual covariance is then too
small by the long-run factor :math:`1 + 2 \sum_{l \geq 1} \rho_l` of the fit's scores (tens to
thousands on real recordings).

For rows in time order, the rows are grouped into :math:`B` consecutive batches of equal
length, and the estimate is recomputed without each batch in turn (the delete-one-batch
jackknife [1]_ [2]_),

.. math::

    \hat C = \frac{B - 1}{B} \sum_{b=1}^{B} (\hat\theta_{(b)} - \bar\theta)
        (\hat\theta_{(b)} - \bar\theta)^T ,

consistent for correlations shorter than a batch. The fits are smooth M-estimators, so each
:math:`\hat\theta_{(b)}` is one Newton step from the full estimate,
:math:`\hat\theta_{(b)} - \hat\theta = (H - H_b)^{-1} g_b`, with :math:`H_b` and :math:`g_b`
the Hessian and score of the batch alone: both come from the fit's own moments, kept per block
of rows (:mod:`magalign.reductions.batches`), so this costs no pass. Unlike plain batch means
of the scores, the jackknife accounts for batches that see the field from different directions
(unequal leverage), which otherwise makes the covariance 10-20 % too small.

Which covariance is reported is decided from the data: under independent residuals
:math:`T = \operatorname{tr}(C_0^{-1} \hat C) / q` (with :math:`C_0` the independent-residual
covariance and :math:`q` parameters) has mean 1 and a standard deviation of at most about
:math:`\sqrt{2 / (B - 1)}` (that of one parameter's :math:`\chi^2_{B-1} / (B - 1)`); a
:math:`T` more than :data:`CORRELATION_SIGMAS` such deviations above 1 (1.76 for 32 batches)
reports the jackknife covariance, else the independent one (whose estimate is far less noisy).
A long-run factor below that threshold goes undetected: standard errors up to 1.3 times too
small. The
jackknife covariance has about :math:`B - 1` degrees of freedom: a normalised error
:math:`e^T \hat C^{-1} e` follows Hotelling's :math:`T^2` rather than :math:`\chi^2`. The
effective number of samples is :math:`N / T`.

References
----------
.. [1] H. R. Künsch, "The jackknife and the bootstrap for general stationary observations",
   Annals of Statistics 17(3), 1989.
.. [2] W. K. Newey, K. D. West, "A simple, positive semi-definite, heteroskedasticity and
   autocorrelation consistent covariance matrix", Econometrica 55(3), 1987 (the long-run
   covariance this estimates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.batches import RegressionBlocks

__all__ = [
    "BATCHES",
    "CORRELATION_SIGMAS",
    "FEW_BATCHES",
    "INDEPENDENT",
    "MIN_BATCHES",
    "UNORDERED",
    "LongRun",
    "batches_of",
    "choose",
    "jackknife_covariance",
    "newton_deltas",
]

# Batches of the jackknife covariance: enough degrees of freedom that its inverse is not
# much inflated (Hotelling's factor (B-1)/(B-q-2) is 1.15 for a rotation, 1.5 for 12
# parameters), few enough that each batch outlasts correlations of a few hundred samples in a
# recording of a minute.
BATCHES = 32
# Fewer batches than this test nothing: the independent-residual covariance is reported.
MIN_BATCHES = 16
# How far above its white-noise mean the long-run factor must lie, in its standard deviations
# under independence, before the jackknife covariance replaces the independent one. Measured on
# white noise: no false alarm in 200 alignment fits of each of the rotation and linear models;
# 3.5 % of intrinsic ellipsoid fits, whose jackknife overstates the variance by about a fifth
# there (each batch of a smooth path sees a narrow range of directions), so that the reported
# errors are then conservative by about a tenth.
CORRELATION_SIGMAS = 3.0

INDEPENDENT = "independent"
UNORDERED = "independent (rows not in time order)"
FEW_BATCHES = "independent (too few rows for batches)"


@dataclass(frozen=True)
class LongRun:
    """Which covariance a fit reports, and what the data said about their correlation.

    Attributes
    ----------
    kind : str
        ``"independent"``, ``"independent (rows not in time order)"``,
        ``"independent (too few rows for batches)"``, or ``"jackknife over B batches"``.
    factor : float or None
        The long-run factor ``T`` (1 for independent residuals); None where not measured.
    effective_samples : float
        ``N / T`` where the jackknife covariance is reported, else ``N``.
    batches : int
        Batches the factor was measured with (0 where not measured).
    covariance : numpy.ndarray or None
        The jackknife covariance of the parameters where it is the one to report, ``(q, q)``.
    """

    kind: str
    factor: float | None
    effective_samples: float
    batches: int
    covariance: NDArray[np.float64] | None = None

    @property
    def correlated(self) -> bool:
        """Whether the jackknife covariance is reported."""
        return self.covariance is not None


def batches_of(blocks: RegressionBlocks, batches: int = BATCHES) -> RegressionBlocks:
    """The blocks summed into about ``batches`` consecutive batches of equal rows."""
    return blocks.grouped(blocks.batches(batches))


def jackknife_covariance(deltas: NDArray[np.float64]) -> NDArray[np.float64]:
    r"""Delete-one-batch jackknife covariance from the leave-one-out changes of the estimate.

    Parameters
    ----------
    deltas : numpy.ndarray
        :math:`\hat\theta_{(b)} - \hat\theta` for each batch, shape ``(B, q)``.

    Returns
    -------
    numpy.ndarray
        ``(B - 1) / B · Σ (δ_b - δ̄)(δ_b - δ̄)ᵀ``, shape ``(q, q)``.
    """
    count = deltas.shape[0]
    centred = deltas - deltas.mean(axis=0)
    return np.asarray((count - 1) / count * (centred.T @ centred), dtype=np.float64)


def newton_deltas(
    hessian: NDArray[np.float64],
    batch_hessians: NDArray[np.float64],
    batch_scores: NDArray[np.float64],
    shares: NDArray[np.float64],
) -> NDArray[np.float64]:
    r"""Leave-one-batch-out changes of an M-estimate by one Newton step each (module docstring).

    .. math::

        \hat\theta_{(b)} - \hat\theta = (H - H_b)^{-1} (g_b - s_b g),
        \qquad g = \sum_b g_b ,

    with the batch scores first centred on their share :math:`s_b` of the total (which is zero
    at an exact solution, and whatever the stopping rule left of it otherwise). The systems
    are solved in the unit-diagonal scaling of :math:`H`, whose parameters may differ in unit
    by many orders of magnitude.

    Parameters
    ----------
    hessian : numpy.ndarray
        :math:`H`, the criterion's Hessian over all rows, ``(q, q)``.
    batch_hessians : numpy.ndarray
        :math:`H_b` of each batch alone, ``(B, q, q)``.
    batch_scores : numpy.ndarray
        :math:`g_b`, each batch's part of the criterion's gradient (with the sign of the
        Newton step: :math:`\hat\theta_{(b)} - \hat\theta \approx (H - H_b)^{-1} g_b` where
        :math:`g = 0`), ``(B, q)``.
    shares : numpy.ndarray
        :math:`s_b`, each batch's share of the weight, summing to 1, ``(B,)``.

    Returns
    -------
    numpy.ndarray
        The changes, shape ``(B, q)``, for :func:`jackknife_covariance`.

    Raises
    ------
    numpy.linalg.LinAlgError
        If some :math:`H - H_b` is singular.
    """
    scores = batch_scores - np.multiply.outer(shares, batch_scores.sum(axis=0))
    scale = 1.0 / np.sqrt(np.diag(hessian))
    remaining = (hessian[None] - batch_hessians) * scale[:, None] * scale[None, :]
    scaled = np.linalg.solve(remaining, (scores * scale)[..., None])[..., 0]
    return np.asarray(scaled * scale, dtype=np.float64)


def choose(
    independent: NDArray[np.float64],
    jackknife: NDArray[np.float64],
    count: int,
    samples: int,
) -> LongRun:
    """Decide between the independent and the jackknife covariance (module docstring).

    Parameters
    ----------
    independent : numpy.ndarray
        ``C₀``, the parameters' covariance under independent residuals, ``(q, q)``.
    jackknife : numpy.ndarray
        ``Ĉ`` of :func:`jackknife_covariance`, same parametrisation, ``(q, q)``.
    count : int
        Its number of batches ``B``.
    samples : int
        Samples of the fit ``N``.

    Returns
    -------
    LongRun
        With ``covariance`` set to ``Ĉ`` where it is the one to report.
    """
    q = independent.shape[0]
    if count < MIN_BATCHES or not np.all(np.isfinite(jackknife)):
        return LongRun(FEW_BATCHES, None, float(samples), count)
    try:
        factor = float(np.trace(np.linalg.solve(independent, jackknife))) / q
    except np.linalg.LinAlgError:
        return LongRun(INDEPENDENT, None, float(samples), count)
    # The spread of T as if one direction carried it all (q = 1): the jackknife's directions
    # are not independent (measured on white noise: a standard deviation of 0.14 for the linear
    # model's 9 parameters over 32 batches, against 0.085 for independent ones).
    spread = np.sqrt(2.0 / (count - 1))
    if factor > 1.0 + CORRELATION_SIGMAS * spread:
        return LongRun(
            f"jackknife over {count} batches", factor, samples / factor, count, jackknife
        )
    return LongRun(INDEPENDENT, factor, float(samples), count)
