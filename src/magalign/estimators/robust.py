r"""The reweighting engine of the robust fits: iteratively reweighted passes of any estimator.

Real recordings carry spikes, a motor switched on, a sample read twice. Least squares gives
each sample a pull proportional to its residual, so a few spikes of 1000 nT move a fit made
of thousands of clean 1 nT samples. A robust fit gives each sample a weight :math:`w(d)` of its
normalised residual :math:`d` and refits, until the weights settle (iteratively reweighted least
squares [1]_). Every pass is a reduction over the source with the weights computed chunk by
chunk from the last fit, so memory stays constant and files are handled like arrays; no weight
is ever stored.

This module knows no estimator: :func:`reweight` takes the fit to repeat and the residuals of
its result as functions (:func:`magalign.fit_alignment_robust` and
:func:`magalign.fit_intrinsic_robust` pass theirs).

Normalised residual. A vector residual :math:`e_i` (an alignment's
:math:`r_i - H s_i - o`) gives :math:`d_i = \sqrt{e_i^T \hat\Sigma^{-1} e_i}`, with
:math:`\hat\Sigma` the weighted covariance of the residuals of the current fit, rescaled so
that the median of :math:`d_i^2` is that of a :math:`\chi^2_3` variable (2.366): the scale of
the clean majority, not of the spikes. A scalar residual (an intrinsic calibration's
:math:`|M(x - o)| - F`) is centred on its median and normalised by its median absolute
deviation (÷ 0.6745). Medians are exact
(:func:`magalign.reductions.residuals.source_median`), over the samples of positive weight.
Every pass is a reduction over the source, so that a partitioned source (a Dask collection's)
runs the whole robust fit where its rows are.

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

import dataclasses
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from magalign._validation import as_choice
from magalign.calibration.alignment import Alignment
from magalign.calibration.intrinsic import Intrinsic
from magalign.calibration.robust import RobustFit
from magalign.errors import CalibrationWarning, DegenerateDataError, FitError
from magalign.models import ROBUST_LOSSES
from magalign.reductions.engine import NoHints, reduce
from magalign.reductions.residuals import ResidualMoments, source_median
from magalign.reductions.sources import Chunk, ChunkSource, DerivedSource

__all__ = ["HUBER_K", "OUTLIER_DISTANCE", "TUKEY_C", "loss_weights", "reweight"]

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
# A robust fit that keeps less than this share of the data's weight has set aside not spikes
# but the data: warned. Interference rarely touches more than a few percent of a recording.
MIN_KEPT_FRACTION = 0.5
# A robust fit whose matrix differs from the plain fit's by more than this fraction of its size
# (Frobenius norm) has found another solution, not the plain one cleaned of spikes (5 % of
# spikes of 1000 nT move a plain fit by about 1e-3 of its matrix): warned. For an intrinsic
# calibration the offset's change counts too, in units of the field it calibrates to.
MAX_DEPARTURE = 0.05

ResultT = TypeVar("ResultT", Alignment, Intrinsic)
Residuals = Callable[[ResultT, Chunk], NDArray[np.float64]]


def loss_weights(distance: NDArray[np.float64], loss: str) -> NDArray[np.float64]:
    """IRLS weights ``w(d)`` of normalised residuals ``d >= 0`` for ``loss``."""
    if loss == "huber":
        return np.minimum(1.0, HUBER_K / np.maximum(distance, 1e-300))
    ratio = distance / TUKEY_C
    return np.where(ratio < 1.0, (1.0 - ratio**2) ** 2, 0.0)


@dataclass(frozen=True, eq=False)
class _Normaliser:
    """How a fit's residuals become normalised distances ``d``.

    Vector residuals: ``d = sqrt(|L⁻¹ e|² / scale)``; scalar ones: ``|e - centre| / scale``.
    ``scale`` 0 (exact data) makes every distance 0.
    """

    whitening: NDArray[np.float64] | None  # L⁻¹ of the residual covariance's Cholesky factor
    centre: float
    scale: float

    def distances(self, residuals: NDArray[np.float64]) -> NDArray[np.float64]:
        if not self.scale > 0.0:
            return np.zeros(len(residuals))
        if self.whitening is None:
            return np.abs(residuals - self.centre) / self.scale
        whitened = residuals @ self.whitening.T
        return np.asarray(np.sqrt(np.sum(whitened**2, axis=1) / self.scale), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class _Weighting:
    """The weights of one pass: the prior, times the loss of the last fit's distances."""

    result: Alignment | Intrinsic | None  # None: the prior weights alone
    normaliser: _Normaliser | None
    loss: str
    residuals: Callable[..., NDArray[np.float64]]

    def __call__(self, chunk: Chunk) -> NDArray[np.float64]:
        prior = np.ones(chunk.rows) if chunk.weights is None else chunk.weights
        if self.result is None or self.normaliser is None:
            return prior
        distances = self.normaliser.distances(self.residuals(self.result, chunk))
        return prior * loss_weights(distances, self.loss)


@dataclass(frozen=True, eq=False)
class _Change(NoHints):
    """Largest change of a weight between two weightings, and the new weights' sum."""

    moved: float
    total: float

    def merge(self, other: _Change) -> _Change:
        return _Change(max(self.moved, other.moved), self.total + other.total)


def _normaliser(
    source: ChunkSource,
    result: Alignment | Intrinsic,
    residuals: Callable[..., NDArray[np.float64]],
    weighting: _Weighting,
    chunk_rows: int,
) -> _Normaliser:
    """The scale of the clean majority of ``result``'s residuals (module notes): 3-7 passes.

    The shape of a vector residual's covariance comes from the samples the current weights
    keep; every scale (the medians) from all the samples the prior weights admit, so that a
    fit cannot shrink its own scale by setting samples aside (which let it collapse onto the
    few samples of one resting pose).
    """
    moments = reduce(_UsedResiduals(result, residuals, weighting), source, chunk_rows=chunk_rows)
    if moments is None or moments.count == 0:
        raise FitError(
            "The robust fit gave every sample zero weight; the data do not follow the model at all."
        )

    def median_of(values: _Admitted) -> float:
        return source_median(source, values, chunk_rows=chunk_rows)

    if moments.total.shape == (1,):  # a scalar residual: median and MAD
        centre = median_of(_Admitted(result, residuals))
        spread = median_of(_Admitted(result, residuals, centre=centre))
        return _Normaliser(None, centre, spread * _MAD_TO_SIGMA)
    try:
        whitening = np.linalg.inv(np.linalg.cholesky(moments.covariance()))
    except np.linalg.LinAlgError:  # exact data: nothing to normalise by
        return _Normaliser(np.eye(moments.total.size), 0.0, 0.0)
    squared = median_of(_Admitted(result, residuals, whitening=whitening))
    return _Normaliser(whitening, 0.0, squared / _CHI2_3_MEDIAN)


@dataclass(frozen=True, eq=False)
class _UsedResiduals:
    """A chunk's residuals' moments over the samples the current weights keep."""

    result: Alignment | Intrinsic
    residuals: Callable[..., NDArray[np.float64]]
    weighting: _Weighting

    def __call__(self, chunk: Chunk) -> ResidualMoments:
        weights = self.weighting(chunk)
        used = weights > 0.0
        return ResidualMoments.from_residuals(
            self.residuals(self.result, chunk)[used], weights[used]
        )


@dataclass(frozen=True, eq=False)
class _Admitted:
    """A chunk's residuals of the samples the prior weights admit, for a median.

    As they are; or their distance from ``centre``; or, whitened, their squared norm.
    """

    result: Alignment | Intrinsic
    residuals: Callable[..., NDArray[np.float64]]
    centre: float | None = None
    whitening: NDArray[np.float64] | None = None

    def __call__(self, chunk: Chunk) -> NDArray[np.float64]:
        values = self.residuals(self.result, chunk)
        if chunk.weights is not None:
            values = values[chunk.weights > 0.0]
        if self.centre is not None:
            return np.asarray(np.abs(values - self.centre), dtype=np.float64)
        if self.whitening is not None:
            return np.asarray(np.sum((values @ self.whitening.T) ** 2, axis=1), dtype=np.float64)
        return np.asarray(values, dtype=np.float64)


def reweight(
    source: ChunkSource,
    fit: Callable[[ChunkSource], ResultT],
    residuals: Callable[[ResultT, Chunk], NDArray[np.float64]],
    *,
    loss: str,
    chunk_rows: int,
    rows: int | None = None,
) -> RobustFit[ResultT]:
    """Fit with a robust ``loss`` by iteratively reweighted passes of ``fit``.

    Parameters
    ----------
    source : ChunkSource
        The rows, with their prior weights (any given), read again for every pass.
    fit : callable
        ``fit(weighted_source) -> result``: the estimator, applied to the source with the
        weights of a pass in its chunks.
    residuals : callable
        ``residuals(result, chunk)``: each row's residual under a result, ``(m, k)`` for a
        vector residual or ``(m,)`` for a scalar one.
    loss : {"huber", "tukey"}
        The robust loss.
    chunk_rows : int
        Rows per chunk of every pass.
    rows : int, optional
        The number of rows of an in-memory source: the final weights and outlier flags are
        then returned as arrays (``None``: counts only, as for a file).

    Returns
    -------
    RobustFit
        The fit at the final weights, with its ``loss`` and ``n_outliers`` recorded.

    Raises
    ------
    ValueError
        For an unknown loss.
    FitError
        If every sample ends with zero weight.
    """
    as_choice(loss, "loss", ROBUST_LOSSES)
    current = _Weighting(None, None, loss, residuals)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)  # the passes before the last
        plain = result = fit(source)
        iterations, converged = 0, False
        for stage in ("huber", loss) if loss == "tukey" else ("huber",):
            converged = False
            for _ in range(_MAX_ITERATIONS):
                normaliser = _normaliser(source, result, residuals, current, chunk_rows)
                new = _Weighting(result, normaliser, stage, residuals)
                change = _weights_moved(source, current, new, chunk_rows)
                if change is None or not change.total > 0.0:
                    raise FitError(
                        "The robust fit gave every sample zero weight; the data do not follow "
                        "the model at all."
                    )
                iterations += 1
                current = new
                result = _refit(fit, source, current, loss)
                if change.moved < _WEIGHT_TOLERANCE:
                    converged = True
                    break
    result = _refit(fit, source, current, loss)  # once more, its warnings shown
    final = _normaliser(source, result, residuals, current, chunk_rows)
    weights, outliers, outcome = _outcome(
        source, result, residuals, current, final, chunk_rows, rows
    )
    n_outliers = outcome.outliers
    messages = []
    if not converged:
        messages.append(f"The robust {loss} fit did not settle in {_MAX_ITERATIONS} passes.")
    kept = outcome.weight / outcome.prior_weight if outcome.prior_weight > 0.0 else 0.0
    if kept < MIN_KEPT_FRACTION:
        messages.append(
            f"The robust {loss} fit gives the samples only {kept:.0%} of their weight (below "
            f"{MIN_KEPT_FRACTION:.0%}): it has set aside much of the data, not a few spikes; the "
            "model may not describe the recording (compare with the plain fit)."
        )
    departure = _departure(plain, result)
    if departure > MAX_DEPARTURE:
        messages.append(
            f"The robust {loss} fit lands far from the plain fit (its matrix differs by "
            f"{departure:.0%} of its size): it may have settled on a part of the recording "
            "(one resting pose) rather than cleaned the whole of spikes."
        )
    notes = list(result.warnings)
    for message in messages:
        warnings.warn(message, CalibrationWarning, stacklevel=3)
        notes.append(message)
    recorded = dataclasses.replace(result, loss=loss, n_outliers=n_outliers, warnings=tuple(notes))
    return RobustFit(recorded, weights, outliers, loss, iterations, converged, n_outliers)


def _refit(
    fit: Callable[[ChunkSource], ResultT], source: ChunkSource, weighting: _Weighting, loss: str
) -> ResultT:
    """The fit at the weights of ``weighting``; refused where they leave the model undetermined."""
    try:
        return fit(DerivedSource(source, weights=weighting))
    except DegenerateDataError as error:
        raise DegenerateDataError(
            f"The robust {loss} fit set aside so many samples that those left do not determine "
            f"the model: {error}"
        ) from None


def _departure(plain: Alignment | Intrinsic, robust: Alignment | Intrinsic) -> float:
    """How far the robust fit lies from the plain one, relative to the size of its parameters."""
    size = float(np.linalg.norm(plain.matrix))
    if not size > 0.0:
        return 0.0
    moved = float(np.linalg.norm(robust.matrix - plain.matrix)) / size
    if isinstance(plain, Intrinsic):
        target = 1.0 if plain.field is None else plain.field
        shift = float(np.linalg.norm(plain.matrix @ (robust.offset - plain.offset)))
        moved = max(moved, shift / target)
    return moved


def _weights_moved(
    source: ChunkSource, old: _Weighting, new: _Weighting, chunk_rows: int
) -> _Change | None:
    """How far the weights move from ``old`` to ``new``, and the new ones' sum: one pass."""

    def change(chunk: Chunk) -> _Change:
        before, after = old(chunk), new(chunk)
        moved = float(np.max(np.abs(after - before))) if chunk.rows else 0.0
        return _Change(moved, float(after.sum()))

    return reduce(change, source, chunk_rows=chunk_rows)


@dataclass(frozen=True)
class _Outcome:
    """What the final weights made of the samples: outliers, and the weight kept."""

    outliers: int
    weight: float  # Σ of the final weights
    prior_weight: float  # Σ of the prior weights


def _outcome(
    source: ChunkSource,
    result: Alignment | Intrinsic,
    residuals: Callable[..., NDArray[np.float64]],
    weighting: _Weighting,
    normaliser: _Normaliser,
    chunk_rows: int,
    rows: int | None,
) -> tuple[NDArray[np.float64] | None, NDArray[np.bool_] | None, _Outcome]:
    """The final weights and outliers (arrays where ``rows`` is known), and their sums.

    Without ``rows`` (a file, a cluster's partitions) only the sums are wanted: one
    reduction, which a partitioned source runs where its rows are.
    """
    if rows is None:
        counted = reduce(
            _Counted(result, residuals, weighting, normaliser), source, chunk_rows=chunk_rows
        )
        return None, None, _Outcome(0, 0.0, 0.0) if counted is None else counted.outcome
    weights = np.empty(rows)
    outliers = np.zeros(rows, dtype=bool)
    count, kept, admitted = 0, 0.0, 0.0
    for chunk in source.chunks(chunk_rows):
        prior, flagged, final = _final(result, residuals, weighting, normaliser, chunk)
        count += int(np.count_nonzero(flagged))
        kept += float(final.sum())
        admitted += float(prior.sum())
        weights[chunk.start : chunk.stop] = final
        outliers[chunk.start : chunk.stop] = flagged
    return weights, outliers, _Outcome(count, kept, admitted)


def _final(
    result: Alignment | Intrinsic,
    residuals: Callable[..., NDArray[np.float64]],
    weighting: _Weighting,
    normaliser: _Normaliser,
    chunk: Chunk,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """A chunk's prior weights, its outliers at the end, and its final weights."""
    prior = np.ones(chunk.rows) if chunk.weights is None else chunk.weights
    flagged = (normaliser.distances(residuals(result, chunk)) > OUTLIER_DISTANCE) & (prior > 0.0)
    return prior, flagged, weighting(chunk)


@dataclass(frozen=True, eq=False)
class _Counts(NoHints):
    """:class:`_Outcome` as a statistic: outliers and weights summed chunk by chunk."""

    outcome: _Outcome

    def merge(self, other: _Counts) -> _Counts:
        a, b = self.outcome, other.outcome
        return _Counts(
            _Outcome(a.outliers + b.outliers, a.weight + b.weight, a.prior_weight + b.prior_weight)
        )


@dataclass(frozen=True, eq=False)
class _Counted:
    """A chunk's :class:`_Counts` at the final weights."""

    result: Alignment | Intrinsic
    residuals: Callable[..., NDArray[np.float64]]
    weighting: _Weighting
    normaliser: _Normaliser

    def __call__(self, chunk: Chunk) -> _Counts:
        prior, flagged, final = _final(
            self.result, self.residuals, self.weighting, self.normaliser, chunk
        )
        return _Counts(
            _Outcome(int(np.count_nonzero(flagged)), float(final.sum()), float(prior.sum()))
        )
