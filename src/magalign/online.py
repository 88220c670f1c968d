r"""Online estimation: the batch fits' statistics updated as rows arrive, with optional forgetting.

Every fit of magalign is a reduction of mergeable sufficient statistics (``docs/architecture.md``).
Online estimation keeps those statistics and folds each new chunk of rows into them, so that an
estimate can be asked for at any time, in constant memory, while a recording is still being made
(a serial port, a drone's telemetry: ``magalign fit - --follow``).

:class:`OnlineAlignment` (``reference ≈ H @ sensor (+ offset)``)
    keeps the moments of :func:`magalign.fit_alignment`
    (:class:`~magalign.reductions.alignment.AlignmentMoments`). Without forgetting its estimate
    **is** the batch fit of all rows so far, to rounding (1e-12 relative): the same matrix,
    offset, residuals and covariance, including the jackknife over batches of a time-ordered
    recording and the noise measured from the sensors' differences. For that the rows are
    grouped as the batch fit groups them, whatever the sizes of the chunks given to
    :meth:`~OnlineAlignment.update`: into chunks of ``chunk_rows`` rows (the batch fit's
    default, :data:`~magalign.reductions.sources.DEFAULT_CHUNK_ROWS`), whose first
    :data:`~magalign.reductions.noise.NOISE_ROWS_PER_CHUNK` rows are differenced for the noise,
    and blocks of :data:`~magalign.reductions.batches.FINE_BLOCK_ROWS` rows (of
    :data:`~magalign.reductions._blocks.BLOCK_ROWS` in a chunk of more than
    :data:`~magalign.reductions.batches.FINE_CHUNK_ROWS`) for the jackknife. At most one block of
    rows (and the noise window) waits in memory for its block to fill; an estimate includes it.

:class:`OnlineIntrinsic` (``calibrated = M (raw - offset)``, ``|calibrated| = field``)
    cannot be exact: the batch fit's refinement (Levenberg-Marquardt on
    :math:`r_i = \lVert M (x_i - o) \rVert - F`) needs a pass over every row at every step, and
    :math:`r_i` is not polynomial in the rows. It is made in two stages:

    1. *warm-up*: the rows are kept until there are at least ``warm_up_rows`` and the batch fit
       of them succeeds without a warning, its readings in :data:`WARM_UP_COVERAGE` of the
       sphere of directions (or :data:`MAX_WARM_UP_ROWS` are kept); until then the estimate is
       the batch fit of the rows kept (exact);
    2. *linearised refinement*: from then on each row enters through its Gauss-Newton sums
       :math:`[J, r]^T W [J, r]` (:class:`~magalign.reductions.refinement.RefinementSums`),
       linearised at the estimate when it arrives, and a new chunk is re-linearised at the
       updated estimate until the Gauss-Newton step is below
       :data:`~magalign.estimators.intrinsic.STEP_TOLERANCE` of the standard errors. Sums taken
       about one estimate are moved to another by the linear model of the residual,
       :math:`r(\theta + \delta) \approx r(\theta) + J\delta`, i.e.
       :math:`P \to T^T P T` with :math:`T = \begin{pmatrix} I & \delta \\ 0 & 1\end{pmatrix}`,
       which is exact for the quadratic model and merges by addition.

    The difference from the batch fit is the second-order term
    :math:`\tfrac12 \delta^T \nabla^2 r_i\, \delta` that each row's linearisation leaves out,
    with :math:`\delta` the distance from the estimate when the row arrived to the final one:
    of the order of :math:`F (\sigma_\theta / F)^2` per row. Measured on a tumble of 12,000
    readings in chunks of 20 to 1000: 0.0006 to 0.009 of the batch fit's standard errors at a
    noise of 0.2 to 1 % of the field, 0.02 to 0.04 at 5 %; ``tests/test_online.py`` holds it to
    :data:`INTRINSIC_AGREEMENT_STDERR` of them. The covariance, the excitation checks and the
    jackknife are those of the batch fit applied to these sums.

Forgetting
----------
With ``forgetting=λ`` (``0 < λ < 1``, per row) or ``half_life=h`` rows (``λ = 2^{-1/h}``) row
:math:`i` of :math:`n` gets the weight :math:`\lambda^{n-1-i}` (times its own weight), within a
chunk too: a chunk of :math:`m` rows scales the statistics so far by :math:`\lambda^m`, so that
memory stays constant and old rows fade. The estimate is then exactly the batch *weighted* fit
with those weights (matrix, offset, residual RMS). Its covariance is not: the batch fit takes
weights as inverse noise variances and counts :math:`n` rows, so that its covariance would
shrink forever as rows that carry no weight any more pile up. Under forgetting the covariance is
the weighted fit's with the degrees of freedom taken from the effective number of samples
(Kish's), :math:`n_{eff} = (\sum w)^2 / \sum w^2` (:math:`(1 + \lambda) / (1 - \lambda)` for a
long stream), in place of :math:`n`:

.. math::

    \operatorname{Cov} = \frac{S_w}{n_{eff} - p} \otimes G_w^{-1},

which is the sandwich covariance :math:`\sigma^2 G_w^{-1} (\sum w^2 x x^T) G_w^{-1}` of the
weighted estimate for equal noise on every row, wherever the excitation is about the same
throughout the last few half-lives (:math:`\sum w^2 x x^T \approx G_w \sum w^2 / \sum w`). It
describes the estimate's scatter about the truth of the last few half-lives; a truth that drifts
within them adds a lag that it does not include. Under forgetting no batches are kept (the
covariance is of kind "independent", said with the forgetting), and the sensors' noise is
measured from the differences of the last complete window of
:data:`~magalign.reductions.noise.NOISE_ROWS_PER_CHUNK` consecutive rows, unweighted: it is a
property of the sensors, not of the discount.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._linalg import solve_scaled
from magalign._validation import (
    as_choice,
    as_count,
    as_field_magnitude,
    as_name,
    as_unit,
    as_vectors,
    as_weights,
    require_finite,
    require_same_rows,
)
from magalign.calibration.alignment import Alignment
from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import CalibrationWarning, DegenerateDataError, FitError, option
from magalign.estimators.alignment import (
    _UNKNOWNS_PER_ROW,
    _check_options,
    _require_samples,
    require_current_excitation,
    solve_alignment,
)
from magalign.estimators.intrinsic import STEP_TOLERANCE, _result, fit_intrinsic
from magalign.models import (
    DEFAULT_ALIGNMENT_MODEL,
    DEFAULT_INTRINSIC_MODEL,
    DEFAULT_METHOD,
    INTRINSIC_MODELS,
    INTRINSIC_PARAMETER_NAMES,
    intrinsic_parameters,
)
from magalign.reductions._blocks import BLOCK_ROWS
from magalign.reductions.alignment import AlignmentMoments
from magalign.reductions.batches import FINE_BLOCK_ROWS, FINE_CHUNK_ROWS, RegressionBlocks
from magalign.reductions.linear import LinearMoments
from magalign.reductions.noise import NOISE_ROWS_PER_CHUNK, DifferenceNoise
from magalign.reductions.quadratic import QuadraticMoments
from magalign.reductions.refinement import RefinementBlocks, RefinementSums
from magalign.reductions.sources import DEFAULT_CHUNK_ROWS

__all__ = [
    "INTRINSIC_AGREEMENT_STDERR",
    "MAX_RELINEARISATIONS",
    "MAX_WARM_UP_ROWS",
    "WARM_UP_COVERAGE",
    "WARM_UP_ROWS",
    "OnlineAlignment",
    "OnlineIntrinsic",
    "forgetting_factor",
]

FitT = TypeVar("FitT", Alignment, Intrinsic)

# Fine blocks per coarse one: a chunk longer than FINE_CHUNK_ROWS keeps blocks of BLOCK_ROWS.
_FINE_PER_COARSE = BLOCK_ROWS // FINE_BLOCK_ROWS
# Rows the intrinsic fit keeps before it linearises: enough that the estimate the first rows are
# linearised at is within a few tenths of a percent of the field on a tumble, so that their
# second-order error is negligible (module notes).
WARM_UP_ROWS = 500
# The warm-up ends only on a batch fit whose readings point into this share of the sphere of
# directions (and with no warning): rows linearised at a fit from one cap of the sphere would
# carry its error, far beyond the noise (300 standard errors measured on a slow sweep).
WARM_UP_COVERAGE = 0.9
# ... or once this many rows are kept (3 MiB), whatever the fit: memory stays bounded.
MAX_WARM_UP_ROWS = 1 << 17
# Re-linearisations of a new chunk at most; one or two suffice once the estimate has settled.
MAX_RELINEARISATIONS = 5
INTRINSIC_AGREEMENT_STDERR = 0.05
"""How far, in the batch fit's standard errors, the online intrinsic estimate may lie from the
batch fit of the same rows on a tumble (measured: 0.003 at 1 % noise, 0.04 at 5 %)."""


def forgetting_factor(forgetting: float | None, half_life: float | None) -> float | None:
    """The per-row factor ``λ`` of ``forgetting=λ`` or ``half_life=h`` rows (``2^(-1/h)``).

    Parameters
    ----------
    forgetting : float, optional
        ``0 < λ < 1``.
    half_life : float, optional
        Rows after which a row's weight has halved, ``> 0``. Not with ``forgetting``.

    Returns
    -------
    float or None
        ``λ``, or None for no forgetting.
    """
    if forgetting is not None and half_life is not None:
        raise ValueError(f"Give {option('forgetting')} or {option('half_life')}, not both.")
    if half_life is not None:
        if not (isinstance(half_life, (int, float)) and math.isfinite(half_life) and half_life > 0):
            raise ValueError(
                f"Expected {option('half_life')} to be a positive number of rows, got "
                f"{half_life!r}."
            )
        return float(2.0 ** (-1.0 / half_life))
    if forgetting is None:
        return None
    if not (isinstance(forgetting, (int, float)) and 0.0 < forgetting < 1.0):
        raise ValueError(
            f"Expected {option('forgetting')} to be a factor per row between 0 and 1 "
            f"(exclusive), got {forgetting!r}; 1 - 1/N keeps about the last N rows."
        )
    return float(forgetting)


def _discount(factor: float, rows: int) -> NDArray[np.float64]:
    """``λ^(m-1-j)`` for the rows ``j`` of a chunk of ``m``: the newest row has weight 1."""
    return np.asarray(np.power(factor, np.arange(rows - 1, -1, -1, dtype=np.float64)))


def _half_life(factor: float) -> float:
    return math.log(0.5) / math.log(factor)


def _scaled_linear(linear: LinearMoments, factor: float) -> LinearMoments:
    """The moments of the same rows with every weight times ``factor`` (no blocks)."""
    return LinearMoments(
        linear.intercept,
        linear.count,
        linear.weight * factor,
        linear.gram * factor,
        linear.anchor,
        linear.residual * factor,
        linear.residual_regressor * factor,
        None,
        linear.current,
        linear.current_sum * factor,
        linear.current_peak,
    )


def _scaled_quadratic(quadratic: QuadraticMoments, factor: float) -> QuadraticMoments:
    return QuadraticMoments(
        quadratic.count, quadratic.gram * factor, quadratic.cross * factor, quadratic.third * factor
    )


class _Rows:
    """Rows waiting in memory: named arrays appended chunk by chunk, taken from the front."""

    def __init__(self) -> None:
        self.parts: list[dict[str, NDArray[np.float64]]] = []
        self.rows = 0

    def append(self, arrays: dict[str, NDArray[np.float64]]) -> None:
        rows = len(next(iter(arrays.values())))
        if rows:
            self.parts.append(arrays)
            self.rows += rows

    def joined(self) -> dict[str, NDArray[np.float64]]:
        """Every row waiting, as one array per name (the parts joined once)."""
        if len(self.parts) > 1:
            self.parts = [
                {
                    name: np.concatenate([part[name] for part in self.parts])
                    for name in self.parts[0]
                }
            ]
        return self.parts[0] if self.parts else {}

    def take(self, rows: int) -> dict[str, NDArray[np.float64]]:
        """The first ``rows`` rows, removed."""
        arrays = self.joined()
        head = {name: values[:rows] for name, values in arrays.items()}
        rest = {name: values[rows:] for name, values in arrays.items()}
        self.parts, self.rows = [], 0
        self.append(rest)
        return head

    def clear(self) -> None:
        self.parts, self.rows = [], 0


def _checked_weights(weights: ArrayLike, rows: int) -> NDArray[np.float64]:
    """Weights ``(rows,)``, finite, non-negative; unlike a batch fit's, a chunk's may all be 0."""
    array = np.asarray(weights, dtype=np.float64)
    if rows:
        shown = np.where(array == 0.0, 1.0, array)
        as_weights(shown if shown.shape == (rows,) else array, rows)
    return array


def _checked_current(
    current: ArrayLike | None, rows: int, fitted: bool
) -> NDArray[np.float64] | None:
    """The current ``(rows,)`` of a fit made with one; refused for a fit made without."""
    if not fitted:
        if current is not None:
            raise ValueError(
                f"{option('current')} is given, but this fit was made without one; make it "
                "with current=True."
            )
        return None
    if current is None:
        raise ValueError(
            f"This fit was made with a current: give {option('current')} with every chunk."
        )
    array = np.asarray(current, dtype=np.float64)
    if array.shape != (rows,):
        raise ValueError(
            f"Expected {option('current')} to have shape ({rows},), one value per row, got "
            f"{array.shape}."
        )
    require_finite(array, "current")
    return array


def _piece(arrays: dict[str, NDArray[np.float64]], start: int, stop: int) -> dict[str, Any]:
    return {name: values[start:stop] for name, values in arrays.items()}


class OnlineAlignment:
    r"""The alignment ``reference ≈ H @ sensor (+ offset)`` of rows that arrive chunk by chunk.

    The same model, method and options as :func:`magalign.fit_alignment`; the statistics of
    every row so far are kept in constant memory and :meth:`estimate` solves them at any time
    (module notes: exact without forgetting, the weighted fit with it).

    Parameters
    ----------
    model : {"linear", "affine", "rotation"}, optional
        As for :func:`magalign.fit_alignment`.
    method : {"tls", "lstsq", "quadratic"}, optional
        As for :func:`magalign.fit_alignment`.
    forgetting : float, optional
        Exponential forgetting per row, ``0 < λ < 1``: row ``i`` of ``n`` has the weight
        ``λ^(n-1-i)``, about the last ``1 / (1 - λ)`` rows (module notes). Default: none.
    half_life : float, optional
        The same given as the rows after which a row's weight halves, ``λ = 2^(-1/h)``.
    noise_ratio : float, optional
        As for :func:`magalign.fit_alignment` (``method="tls"`` only).
    unit : str, optional
        Unit of both sensors' readings, recorded in the result. Default nT.
    reference_name, sensor_name : str, optional
        Names recorded in the result.
    chunk_rows : int, optional
        The chunks of the batch fit whose result this reproduces (default that of
        :func:`magalign.fit_alignment`); not the sizes given to :meth:`update`, which may be
        anything.
    time_ordered : bool, optional
        As for :func:`magalign.fit_alignment`: the rows arrive in time order (default).
    current : bool, optional
        Fit the interference of a current given to every :meth:`update` (``current=``).
    current_name : str, optional
        The current's name, recorded in the result (default ``"current"``).

    Examples
    --------
    >>> import magalign as ma
    >>> from magalign.online import OnlineAlignment
    >>> sim = ma.simulate(600, noise=1.0, rng=0)
    >>> online = OnlineAlignment(method="lstsq")
    >>> for start in range(0, 600, 100):
    ...     online.update(sim.reference[start:start + 100], sim.sensor[start:start + 100])
    >>> batch = ma.fit_alignment(sim.reference, sim.sensor, method="lstsq")
    >>> bool(abs(online.estimate().matrix - batch.matrix).max() < 1e-12)
    True
    """

    def __init__(
        self,
        *,
        model: str = DEFAULT_ALIGNMENT_MODEL,
        method: str = DEFAULT_METHOD,
        forgetting: float | None = None,
        half_life: float | None = None,
        noise_ratio: float | None = None,
        unit: str = "nT",
        reference_name: str | None = None,
        sensor_name: str | None = None,
        chunk_rows: int = DEFAULT_CHUNK_ROWS,
        time_ordered: bool = True,
        current: bool = False,
        current_name: str | None = None,
    ) -> None:
        _check_options(model, method, noise_ratio, current=bool(current))
        self.model, self.method = model, method
        self.factor = forgetting_factor(forgetting, half_life)
        self.noise_ratio = noise_ratio
        self.unit = as_unit(unit)
        self.reference_name = as_name(reference_name, "reference_name")
        self.sensor_name = as_name(sensor_name, "sensor_name")
        self.chunk_rows = as_count(chunk_rows, "chunk_rows")
        self.time_ordered = bool(time_ordered)
        self.current = bool(current)
        self.current_name = (
            (as_name(current_name, "current_name") or "current") if current else None
        )
        self._rows = 0
        self._window_rows = min(NOISE_ROWS_PER_CHUNK, self.chunk_rows)
        self._window = _Rows()  # the rows differenced for the noise, waiting for their window
        self._noise: DifferenceNoise | None = None
        self._quadratic: QuadraticMoments | None = None
        # Without forgetting: finished chunks, and the chunk being filled (its flushed rows
        # without blocks, their blocks apart, and the rows waiting for a block to fill).
        self._done: LinearMoments | None = None
        self._part: LinearMoments | None = None
        self._fine: RegressionBlocks | None = None
        self._coarse: RegressionBlocks | None = None
        self._tail = _Rows()
        self._fill = 0  # rows of the chunk being filled, waiting ones included
        self._flushed = 0
        # With forgetting: Σ w², for the effective number of samples.
        self._linear: LinearMoments | None = None
        self._squared_weight = 0.0

    # --- what has been seen ------------------------------------------------------------------

    @property
    def rows(self) -> int:
        """Rows given to :meth:`update` so far (any weight)."""
        return self._rows

    @property
    def count(self) -> int:
        """Rows with a positive weight in the statistics (``n_samples`` of the estimate)."""
        if self.factor is not None:
            return 0 if self._linear is None else self._linear.count
        pending = self._tail.joined().get("weights")
        waiting = self._tail.rows if pending is None else int(np.count_nonzero(pending))
        return sum(part.count for part in (self._done, self._part) if part is not None) + waiting

    # --- updates -----------------------------------------------------------------------------

    def update(
        self,
        reference: ArrayLike,
        sensor: ArrayLike,
        *,
        weights: ArrayLike | None = None,
        current: ArrayLike | None = None,
    ) -> None:
        """Fold a chunk of rows into the statistics.

        Parameters
        ----------
        reference, sensor : array_like
            Readings ``(m, 3)`` in the unit of the fit, row for row, finite; any ``m >= 0``.
        weights : array_like, optional
            Non-negative weights ``(m,)`` (relative inverse noise variances), multiplied by the
            forgetting's.
        current : array_like, optional
            The current ``(m,)``, required when the fit was made with ``current=True``.
        """
        arrays = self._checked(reference, sensor, weights, current)
        rows = len(arrays["reference"])
        if rows == 0:
            return
        self._rows += rows
        if self.method == "quadratic":
            part = QuadraticMoments.from_chunk(
                arrays["reference"], arrays["sensor"], self._weights_of(arrays, rows)
            )
            if self._quadratic is None:
                self._quadratic = part
            elif self.factor is None:
                self._quadratic = self._quadratic.merge(part)
            else:
                scaled = _scaled_quadratic(self._quadratic, self.factor**rows)
                self._quadratic = scaled.merge(part)
        if self.factor is not None:
            self._update_forgetting(arrays, rows, self.factor)
            return
        start = 0
        while start < rows:
            stop = min(rows, start + self.chunk_rows - self._fill)
            self._add(_piece(arrays, start, stop))
            start = stop
            if self._fill == self.chunk_rows:
                self._close_chunk()

    def _checked(
        self,
        reference: ArrayLike,
        sensor: ArrayLike,
        weights: ArrayLike | None,
        current: ArrayLike | None,
    ) -> dict[str, NDArray[np.float64]]:
        reference_array = as_vectors(reference, "reference")
        sensor_array = as_vectors(sensor, "sensor")
        require_same_rows(reference_array, sensor_array, ("reference", "sensor"))
        rows = len(sensor_array)
        arrays = {"reference": reference_array, "sensor": sensor_array}
        if weights is not None:
            arrays["weights"] = _checked_weights(weights, rows)
        for waiting in (self._tail, self._window):
            if not waiting.parts:
                continue
            if "weights" in arrays and "weights" not in waiting.parts[0]:
                waiting.parts = [
                    {**part, "weights": np.ones(len(part["sensor"]))} for part in waiting.parts
                ]
            elif "weights" not in arrays and "weights" in waiting.parts[0]:
                arrays["weights"] = np.ones(rows)
        current_array = _checked_current(current, rows, self.current)
        if current_array is not None:
            arrays["current"] = current_array
        return arrays

    def _weights_of(self, arrays: dict[str, Any], rows: int) -> NDArray[np.float64] | None:
        weights: NDArray[np.float64] | None = arrays.get("weights")
        if self.factor is None:
            return weights
        discount = _discount(self.factor, rows)
        return discount if weights is None else discount * weights

    def _statistic(self, arrays: dict[str, Any], weights: NDArray[np.float64] | None) -> Any:
        hints: dict[str, Any] = {}
        for total in (self._part, self._done, self._linear):
            if total is not None:
                hints = dict(total.hints({}))
                break
        return LinearMoments.from_chunk(
            arrays["reference"],
            arrays["sensor"],
            weights,
            intercept=self.model == "affine",
            current=arrays.get("current"),
            **hints,
        )

    def _add_to_window(self, arrays: dict[str, Any]) -> None:
        """The rows differenced for the noise: the first of each chunk (module notes)."""
        wanted = self._window_rows - self._window.rows
        if wanted <= 0:
            return
        rows = len(arrays["sensor"])
        self._window.append(_piece(arrays, 0, min(wanted, rows)))
        if self._window.rows == self._window_rows:
            noise = self._window_noise()
            if self.factor is not None:
                self._noise = noise  # the last complete window: the sensors' noise now
                self._window.clear()
            else:
                self._noise = noise if self._noise is None else self._noise.merge(noise)

    def _window_noise(self) -> DifferenceNoise:
        arrays = self._window.joined()
        return DifferenceNoise.from_chunk(
            arrays["reference"], arrays["sensor"], arrays.get("weights")
        )

    def _update_forgetting(self, arrays: dict[str, Any], rows: int, factor: float) -> None:
        weights = self._weights_of(arrays, rows)
        # The windows of the noise run on, one after another.
        start = 0
        while start < rows:
            stop = min(rows, start + self._window_rows - self._window.rows)
            self._add_to_window(_piece(arrays, start, stop))
            start = stop
        part = dataclasses.replace(self._statistic(arrays, weights), blocks=None)
        factor = factor**rows
        squares = float(np.sum(np.square(weights))) if weights is not None else 0.0
        self._squared_weight = self._squared_weight * factor * factor + squares
        if self._linear is None:
            self._linear = part
        else:
            self._linear = _scaled_linear(self._linear, factor).merge(part)

    def _add(self, arrays: dict[str, Any]) -> None:
        """Rows of the chunk being filled: to the noise window, then to blocks as they fill."""
        if self._fill < self._window_rows:
            self._add_to_window(arrays)
        self._tail.append(arrays)
        self._fill += len(arrays["sensor"])
        while True:
            if self._flushed < FINE_CHUNK_ROWS:
                step = FINE_BLOCK_ROWS
                ready = min(self._tail.rows // step * step, FINE_CHUNK_ROWS - self._flushed)
            else:
                step = BLOCK_ROWS
                ready = self._tail.rows // step * step
            if ready == 0:
                return
            self._flush(self._tail.take(ready), coarse=step == BLOCK_ROWS)

    def _flush(self, arrays: dict[str, Any], *, coarse: bool) -> None:
        """Rows that fill whole blocks, into the chunk's moments and its blocks."""
        for start in range(0, len(arrays["sensor"]), FINE_CHUNK_ROWS):
            # Pieces of at most FINE_CHUNK_ROWS rows, so that their blocks come out fine.
            piece = _piece(arrays, start, start + FINE_CHUNK_ROWS)
            statistic = self._statistic(piece, piece.get("weights"))
            blocks = statistic.blocks
            if coarse:
                blocks = blocks.grouped(np.arange(0, blocks.count, _FINE_PER_COARSE))
            self._merge_part(dataclasses.replace(statistic, blocks=None), blocks, coarse)
            self._flushed += len(piece["sensor"])

    def _merge_part(self, statistic: LinearMoments, blocks: RegressionBlocks, coarse: bool) -> None:
        if self._part is None:
            self._part = statistic
        else:
            merged = self._part.merge(statistic)
            moved = merged.anchor - self._part.anchor
            if np.any(moved):
                self._fine = None if self._fine is None else self._fine.rebased(moved)
                self._coarse = None if self._coarse is None else self._coarse.rebased(moved)
            blocks = blocks.rebased(merged.anchor - statistic.anchor)
            self._part = merged
        if coarse:
            self._coarse = blocks if self._coarse is None else self._coarse.then(blocks)
        else:
            self._fine = blocks if self._fine is None else self._fine.then(blocks)

    def _chunk_total(self) -> LinearMoments | None:
        """The moments of the chunk being filled, with its blocks as the batch fit makes them."""
        part, fine, coarse = self._part, self._fine, self._coarse
        if self._tail.rows:
            arrays = self._tail.joined()
            statistic = self._statistic(arrays, arrays.get("weights"))
            blocks = statistic.blocks
            if self._fill > FINE_CHUNK_ROWS and blocks.count > 1:
                blocks = blocks.grouped(np.zeros(1, dtype=np.int64))
            bare = dataclasses.replace(statistic, blocks=None)
            if part is None:
                part, tail_blocks = bare, blocks
            else:
                merged = part.merge(bare)
                moved = merged.anchor - part.anchor
                fine = None if fine is None else fine.rebased(moved)
                coarse = None if coarse is None else coarse.rebased(moved)
                tail_blocks = blocks.rebased(merged.anchor - bare.anchor)
                part = merged
        else:
            tail_blocks = None
        if part is None:
            return None
        if fine is not None and self._fill > FINE_CHUNK_ROWS:
            fine = fine.grouped(np.arange(0, fine.count, _FINE_PER_COARSE))
        total = RegressionBlocks.empty(part.gram.shape[0])
        for blocks in (fine, coarse, tail_blocks):
            if blocks is not None:
                total = total.then(blocks)
        return dataclasses.replace(part, blocks=total)

    def _close_chunk(self) -> None:
        total = self._chunk_total()
        if total is not None:
            self._done = total if self._done is None else self._done.merge(total)
        self._part = self._fine = self._coarse = None
        self._tail.clear()
        self._window.clear()
        self._fill = self._flushed = 0

    # --- the estimate ------------------------------------------------------------------------

    def moments(self) -> AlignmentMoments | None:
        """The statistics of every row so far, as one pass of the batch fit gathers them.

        Returns
        -------
        AlignmentMoments or None
            None before any row with a positive weight.
        """
        if self.factor is not None:
            linear = self._linear
        else:
            current = self._chunk_total() if self._fill else None
            if self._done is None or current is None:
                linear = self._done if current is None else current
            else:
                linear = self._done.merge(current)
        if linear is None:
            return None
        noise = self._noise
        if (self.factor is None and self._fill and self._fill < self._window_rows) or (
            self.factor is not None and noise is None and self._window.rows
        ):
            partial = self._window_noise()
            noise = partial if noise is None else noise.merge(partial)
        if noise is None:
            noise = DifferenceNoise.from_chunk(np.zeros((0, 3)), np.zeros((0, 3)))
        return AlignmentMoments(linear, self._quadratic, noise)

    def estimate(self) -> Alignment:
        """The alignment of every row so far (module notes), with its covariance.

        Returns
        -------
        Alignment
            As :func:`magalign.fit_alignment` returns it.

        Raises
        ------
        DegenerateDataError
            While the rows do not determine the model (too few, not excited), as the batch fit.
        """
        moments = self.moments()
        if moments is None or moments.linear.count == 0:
            _require_samples(0, self.model, self.method, self.current)
            raise DegenerateDataError("No rows with a positive weight yet.")
        if not moments.is_finite():
            raise ValueError(
                f"The readings are too large to be summed in float64; check the unit "
                f"({option('unit')})."
            )
        options: dict[str, Any] = {}
        if self.current:
            options["current_name"] = self.current_name
        fit = solve_alignment(
            moments,
            model=self.model,
            method=self.method,
            unit=self.unit,
            reference_name=self.reference_name,
            sensor_name=self.sensor_name,
            noise_ratio=self.noise_ratio,
            time_ordered=self.time_ordered,
            **options,
        )
        if self.factor is None:
            return fit
        unknowns = _UNKNOWNS_PER_ROW[(self.model, self.method)] + self.current
        return _forgotten(fit, moments.linear.weight, self._squared_weight, unknowns, self.factor)


def _effective_samples(weight: float, squared_weight: float) -> float:
    """Kish's ``(Σ w)² / Σ w²``."""
    return weight * weight / squared_weight if squared_weight > 0.0 else 0.0


def _forgotten(
    fit: FitT, weight: float, squared_weight: float, unknowns: int, factor: float
) -> FitT:
    """A weighted fit's result with its covariance for the effective number of samples."""
    effective = _effective_samples(weight, squared_weight)
    dof = effective - unknowns
    if not dof > 0.0:
        raise DegenerateDataError(
            f"The forgetting leaves {effective:.3g} effective samples, too few for the "
            f"{fit.model} model's noise; forget more slowly (a longer "
            f"{option('half_life')})."
        )
    covariance = None
    if fit.covariance is not None:
        covariance = fit.covariance * ((fit.n_samples - unknowns) / dof)
    kind = (
        f"independent, exponential forgetting (half-life {_half_life(factor):.4g} rows, "
        f"{effective:.4g} effective samples)"
    )
    return dataclasses.replace(
        fit,
        covariance=covariance,
        degrees_of_freedom=max(int(dof), 1),
        effective_samples=effective,
        covariance_kind=kind,
    )


# --- the per-sensor calibration -------------------------------------------------------------


def _shifted(sums: RefinementSums, delta: NDArray[np.float64]) -> RefinementSums:
    """The Gauss-Newton sums about ``θ + δ`` by the linear model ``r + J δ`` (module notes)."""
    if not np.any(delta):
        return sums
    p = delta.size
    transform = np.eye(p + 1)
    transform[:p, p] = delta
    blocks = sums.blocks
    products = transform.T @ blocks.products @ transform
    normal = sums.normal
    gradient = sums.gradient + normal @ delta
    cost = sums.cost + 2.0 * float(sums.gradient @ delta) + float(delta @ normal @ delta)
    return dataclasses.replace(
        sums,
        cost=max(cost, 0.0),
        gradient=gradient,
        blocks=RefinementBlocks(blocks.rows, blocks.weight, products),
    )


def _scaled_sums(sums: RefinementSums, factor: float) -> RefinementSums:
    blocks = sums.blocks
    return dataclasses.replace(
        sums,
        weight=sums.weight * factor,
        cost=sums.cost * factor,
        residual_sum=sums.residual_sum * factor,
        normal=sums.normal * factor,
        gradient=sums.gradient * factor,
        blocks=RefinementBlocks(blocks.rows, blocks.weight * factor, blocks.products * factor),
    )


class OnlineIntrinsic:
    r"""One sensor's intrinsic calibration from readings that arrive chunk by chunk.

    The model and options of :func:`magalign.fit_intrinsic`; the estimate is the batch fit of
    the first rows, then a linearised refinement as chunks arrive (module notes: how, and how
    far it lies from the batch fit).

    Parameters
    ----------
    model : {"ellipsoid", "diagonal", "sphere"}, optional
        As for :func:`magalign.fit_intrinsic`.
    field : float, optional
        Magnitude of the local field in ``unit``; None calibrates to unit magnitude.
    forgetting, half_life : float, optional
        As for :class:`OnlineAlignment`.
    unit : str, optional
        Unit of the readings, recorded in the result. Default nT.
    sensor_name : str, optional
        Recorded in the result.
    time_ordered : bool, optional
        As for :func:`magalign.fit_intrinsic`.
    warm_up_rows : int, optional
        Rows kept, and fitted by the batch fit, before the refinement is linearised
        (:data:`WARM_UP_ROWS`); more while they do not determine a fit well (module notes).
    current : bool, optional
        Fit the interference ``k`` of a current given to every :meth:`update`,
        ``calibrated = M (raw - offset - k current)``, as :func:`magalign.fit_intrinsic` does.
    current_name : str, optional
        The current's name, recorded in the result (default ``"current"``).
    """

    def __init__(
        self,
        *,
        model: str = DEFAULT_INTRINSIC_MODEL,
        field: float | None = None,
        forgetting: float | None = None,
        half_life: float | None = None,
        unit: str = "nT",
        sensor_name: str | None = None,
        time_ordered: bool = True,
        warm_up_rows: int = WARM_UP_ROWS,
        current: bool = False,
        current_name: str | None = None,
    ) -> None:
        self.model = as_choice(model, "model", INTRINSIC_MODELS)
        self.field = as_field_magnitude(field)
        self.target = 1.0 if self.field is None else self.field
        self.factor = forgetting_factor(forgetting, half_life)
        self.unit = as_unit(unit)
        self.sensor_name = as_name(sensor_name, "sensor_name")
        self.time_ordered = bool(time_ordered)
        self.warm_up_rows = as_count(warm_up_rows, "warm_up_rows")
        self._rows = 0
        self._kept = _Rows()
        self._parameters: NDArray[np.float64] | None = None
        self._sums: RefinementSums | None = None
        self._squared_weight = 0.0
        self._converged = True
        self._iterations = 0
        self._next_attempt = self.warm_up_rows
        self.current = bool(current)
        self.current_name = (
            (as_name(current_name, "current_name") or "current") if current else None
        )
        # The moments of [x, 1, c], for the current's excitation (estimators.intrinsic).
        self._current_moments: LinearMoments | None = None
        self._parameter_count = len(INTRINSIC_PARAMETER_NAMES[self.model]) + 3 * self.current

    @property
    def rows(self) -> int:
        """Readings given to :meth:`update` so far (any weight)."""
        return self._rows

    @property
    def count(self) -> int:
        """Readings with a positive weight in the statistics."""
        if self._sums is not None:
            return self._sums.count
        weights = self._kept.joined().get("weights")
        return self._kept.rows if weights is None else int(np.count_nonzero(weights))

    @property
    def linearised(self) -> bool:
        """Whether the warm-up is over: rows now enter through linearised sums."""
        return self._sums is not None

    def _kept_weights(self) -> NDArray[np.float64] | None:
        arrays = self._kept.joined()
        weights: NDArray[np.float64] | None = arrays.get("weights")
        if self.factor is None:
            return weights
        discount = _discount(self.factor, self._kept.rows)
        return discount if weights is None else discount * weights

    def update(
        self,
        readings: ArrayLike,
        *,
        weights: ArrayLike | None = None,
        current: ArrayLike | None = None,
    ) -> None:
        """Fold a chunk of raw readings in.

        Parameters
        ----------
        readings : array_like
            Raw readings ``(m, 3)`` in the unit of the fit, finite; any ``m >= 0``.
        weights : array_like, optional
            Non-negative weights ``(m,)``, multiplied by the forgetting's.
        current : array_like, optional
            The current ``(m,)``, required when the fit was made with ``current=True``.
        """
        raw = as_vectors(readings, "readings")
        rows = len(raw)
        arrays = {"readings": raw}
        if weights is not None:
            arrays["weights"] = _checked_weights(weights, rows)
        current_array = _checked_current(current, rows, self.current)
        if current_array is not None:
            arrays["current"] = current_array
        if rows == 0:
            return
        self._rows += rows
        if current_array is not None:
            self._add_current_moments(arrays, rows)
        if self._sums is None:
            parts = self._kept.parts
            if "weights" in arrays and parts and "weights" not in parts[0]:
                self._kept.parts = [
                    {**part, "weights": np.ones(len(part["readings"]))} for part in parts
                ]
            elif "weights" not in arrays and parts and "weights" in parts[0]:
                arrays["weights"] = np.ones(rows)
            self._kept.append(arrays)
            self._end_warm_up()
            return
        self._linearise(arrays, rows)

    def _add_current_moments(self, arrays: dict[str, NDArray[np.float64]], rows: int) -> None:
        weights = arrays.get("weights")
        if self.factor is not None:
            discount = _discount(self.factor, rows)
            weights = discount if weights is None else discount * weights
        previous = self._current_moments
        hints = {} if previous is None else dict(previous.hints({}))
        part = LinearMoments.from_chunk(
            arrays["readings"],
            arrays["readings"],
            weights,
            intercept=True,
            current=arrays["current"],
            **hints,
        )
        part = dataclasses.replace(part, blocks=None)
        if previous is None:
            self._current_moments = part
        else:
            if self.factor is not None:
                previous = _scaled_linear(previous, self.factor**rows)
            self._current_moments = previous.merge(part)

    def _batch(self) -> Intrinsic:
        weights = self._kept_weights()
        arrays = self._kept.joined()
        return fit_intrinsic(
            arrays["readings"],
            field=self.field,
            model=self.model,
            weights=weights,
            unit=self.unit,
            sensor_name=self.sensor_name,
            time_ordered=self.time_ordered and self.factor is None,
            current=arrays.get("current"),
            current_name=self.current_name,
        )

    def _end_warm_up(self) -> None:
        """Linearise from here on if the rows kept determine a fit well; keep them otherwise.

        Well: the batch fit of the rows kept succeeds without a warning (no weak excitation,
        its readings in :data:`WARM_UP_COVERAGE` of the sphere of directions or more), or
        :data:`MAX_WARM_UP_ROWS` rows are kept. A failed attempt is tried again once the rows
        kept have grown by a quarter, so that the warm-up costs a few batch fits, not one per
        chunk.
        """
        if self._kept.rows < self._next_attempt:
            return
        self._next_attempt = self._kept.rows + max(self._kept.rows // 4, 1)
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", CalibrationWarning)
                fit = self._batch()
        except (DegenerateDataError, FitError):
            return
        poor = bool(caught) or fit.coverage < WARM_UP_COVERAGE
        if poor and self._kept.rows < MAX_WARM_UP_ROWS:
            return
        parameters = intrinsic_parameters(self.model, fit.offset, fit.matrix)
        if self.current:
            parameters = np.concatenate([parameters, fit.interference])
        weights = self._kept_weights()
        arrays = self._kept.joined()
        self._sums = RefinementSums.from_chunk(
            arrays["readings"],
            weights,
            model=self.model,
            parameters=parameters,
            target=self.target,
            current=arrays.get("current"),
        )
        self._parameters = parameters
        self._squared_weight = (
            float(np.sum(np.square(weights))) if weights is not None else float(self._kept.rows)
        )
        self._converged, self._iterations = fit.converged, fit.iterations
        self._kept.clear()

    def _linearise(self, arrays: dict[str, NDArray[np.float64]], rows: int) -> None:
        """A new chunk's sums, re-linearised at the updated estimate until the step is small."""
        if self._sums is None or self._parameters is None:
            raise ValueError("Nothing to linearise at: the warm-up has not ended.")
        weights = arrays.get("weights")
        old = self._sums
        if self.factor is not None:
            factor = self.factor**rows
            old = _scaled_sums(old, factor)
            discount = _discount(self.factor, rows)
            weights = discount if weights is None else discount * weights
            self._squared_weight *= factor * factor
        squares = float(np.sum(np.square(weights))) if weights is not None else float(rows)
        here = self._parameters
        converged = False
        total = old
        for _ in range(MAX_RELINEARISATIONS):
            chunk = RefinementSums.from_chunk(
                arrays["readings"],
                weights,
                model=self.model,
                parameters=here,
                target=self.target,
                current=arrays.get("current"),
            )
            total = _shifted(old, here - self._parameters).merge(chunk)
            step = solve_scaled(total.normal, -total.gradient)
            if not np.all(np.isfinite(step)):
                raise FitError("The online refinement diverged to non-finite parameters.")
            dof = total.count - here.size
            variance = total.cost / dof if dof > 0 else 0.0
            if float(step @ total.normal @ step) <= STEP_TOLERANCE**2 * variance:
                converged = True
                break
            here = here + step
        self._sums, self._parameters = total, here
        self._squared_weight += squares
        self._converged = converged
        self._iterations += 1

    def estimate(self) -> Intrinsic:
        """The calibration of every reading so far (module notes).

        Returns
        -------
        Intrinsic
            As :func:`magalign.fit_intrinsic` returns it; ``iterations`` counts the batch
            fit's and then one per chunk linearised.

        Raises
        ------
        DegenerateDataError, FitError
            As the batch fit, while the readings do not determine a calibration.
        """
        if self._sums is None or self._parameters is None:
            if self._kept.rows == 0:
                raise DegenerateDataError(
                    f"No readings yet: the {self.model} model needs at least "
                    f"{len(INTRINSIC_PARAMETER_NAMES[self.model]) + 1}."
                )
            fit = self._batch()
            if self.factor is None:
                return fit
            weights = self._kept_weights()
            squares = np.square(weights) if weights is not None else np.ones(self._kept.rows)
            return _forgotten(
                fit,
                float(np.sum(weights)) if weights is not None else float(self._kept.rows),
                float(np.sum(squares)),
                self._parameter_count,
                self.factor,
            )
        note = None
        if self._current_moments is not None:
            # As the batch fit: refused where the current cannot be told apart, else a warning.
            note = require_current_excitation(self._current_moments, self.current_name)
        fit = _result(
            self.model,
            self._parameters,
            self._sums,
            self.target,
            self.field,
            self.unit,
            self.sensor_name,
            self._converged,
            self._iterations,
            self.time_ordered and self.factor is None,
            self.current_name,
            note,
        )
        if self.factor is None:
            return fit
        return _forgotten(
            fit, self._sums.weight, self._squared_weight, self._parameter_count, self.factor
        )
