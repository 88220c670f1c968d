r"""Alignment of one sensor to a reference sensor: ``reference ≈ H @ sensor (+ offset)``.

Three models of the map (the paper's Eq. 2 and its premise):

- ``"linear"``, 9 parameters: :math:`r = H s`, a general matrix (Table 1's is not a rotation);
- ``"affine"``, 12 parameters: :math:`r = H s + o`;
- ``"rotation"``, 3 parameters: :math:`r = R s` with :math:`R \in SO(3)`, for two sensors that
  are each already orthogonal and equally scaled.

And three methods:

- ``"tls"`` (default), errors in variables (:mod:`magalign.estimators.tls`): the
  maximum-likelihood estimate when both sensors are noisy, by total least squares of the same
  moments, with the ratio :math:`\kappa = \sigma_s / \sigma_r` of their noise levels
  measured from the sensors' own sample-to-sample differences where the rows are in time
  order (:mod:`magalign.reductions.noise`), taken as 1 where nothing can be measured, or
  declared (``noise_ratio``: 0 for an exact sensor, which is least squares; ``inf`` for an
  exact reference, the reverse regression). Least squares takes the sensor's readings as exact
  and shrinks :math:`H` by about :math:`3\sigma_s^2 / F^2` (3e-4 at a noise of 1% of the field
  :math:`F`), a bias that does not shrink with :math:`N` (2.4 times the Cramér-Rao bound in
  RMS at :math:`N = 10^5`); this does not. For the rotation model Wahba's solution is already
  the maximum likelihood with isotropic noise on both sensors, for any ratio, and ``"tls"``
  returns it;
- ``"lstsq"``, direct least squares of the model,
  :math:`\min \sum_i w_i \lVert r_i - H s_i - o \rVert^2`, linear in the parameters; for the
  rotation model it is Wahba's problem [1]_, solved by the SVD of
  :math:`B = \sum w_i r_i s_i^T = U S V^T` as :math:`R = U \operatorname{diag}(1, 1,
  \det U V^T) V^T`, never a reflection [2]_;
- ``"quadratic"``, the paper's estimator (Eq. 5-8, :mod:`magalign.estimators.paper`), linear
  model only.

The result records the noise model the fit assumed (``Alignment.noise_ratio`` and
``noise_model``).

Current interference. Motors draw current through wires near a drone's compasses, and the
field the wires add grows with the current; the autopilots correct it per axis, ArduPilot by
``COMPASS_MOT`` times the throttle or current, added to the corrected field
(``libraries/AP_Compass/AP_Compass_Backend.cpp``, ``AP_Compass_Backend::correct_field``; the
"Advanced Compass Setup" page of ardupilot.org, section CompassMot) and PX4 by
``CAL_MAGn_XCOMP`` times the battery current or throttle, added to the raw reading
(``src/lib/sensor_calibration/Magnetometer.hpp``, ``Magnetometer::Correct``; the "Compass
Power Compensation" page of docs.px4.io). With a current :math:`c` given
(``current=...``, linear and affine models, least squares and total least squares) the fit is

.. math::

    r \approx H s + o + k c, \qquad k \in \mathbb{R}^3 \ \text{(field unit per current unit)},

one more exact regressor after the constant's column of ones: the same one-pass moments
(:class:`~magalign.reductions.linear.LinearMoments` with ``x = [s, 1, c]``), the same
covariance ``Σ ⊗ G⁻¹`` (or jackknife) with ``k1 k2 k3`` appended, and for ``"tls"`` total
least squares with the exact columns partialled out (:mod:`magalign.estimators.tls`). A
current that does not vary, or that varies in step with the field the sensor reads, cannot be
told from an offset or a scale and is refused (:func:`require_current_excitation`).

Every fit is a reduction (:mod:`magalign.reductions`): one pass over a source of chunks into
fixed-size moments (:class:`~magalign.reductions.alignment.AlignmentMoments`), then a small
solve in :func:`solve_alignment`. In-memory arrays (:func:`fit_alignment`) and files
(:func:`fit_alignment_source` with a :class:`magalign.io.sources.FileSource`) fit with the same
code; :func:`fit_alignment_robust` repeats the pass with weights
(:mod:`magalign.estimators.robust`).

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
  :func:`magalign.rotation.euler_rate_matrix` (:func:`magalign.rotation.turn_information`).

Real residuals are rarely independent. For rows in time order (``time_ordered=True``, the
default) the linear moments keep per-block sums (:mod:`magalign.reductions.batches`), from
which the fit measures the long-run factor of its scores and, where the residuals are
correlated, reports instead the delete-one-batch jackknife over 32 batches of rows
(:mod:`magalign.estimators.long_run`): exactly one Newton step per batch for least squares,
to first order for ``"tls"``; the paper's covariance is scaled by the regression's long-run
factor. ``Alignment.covariance_kind`` says which, ``effective_samples`` what the rows are
worth. Each fit also judges its residual against the field and the sensors' own noise
(:mod:`magalign.estimators.misfit`, :class:`~magalign.errors.MisfitWarning`) and refuses
readings that vary by less than their noise
(:func:`~magalign.estimators.excitation.require_motion`).

References
----------
.. [1] G. Wahba, "A Least Squares Estimate of Satellite Attitude", SIAM Review 7(3), 1965.
.. [2] F. L. Markley, "Attitude determination using vector observations and the singular value
   decomposition", J. Astronautical Sciences 36(3), 1988.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._linalg import inverse_scaled, symmetric
from magalign._validation import (
    as_choice,
    as_count,
    as_name,
    as_noise_ratio,
    as_unit,
    as_vectors,
    as_weights,
    require_finite,
    require_same_rows,
)
from magalign.calibration.alignment import Alignment
from magalign.calibration.robust import RobustFit
from magalign.errors import CalibrationWarning, DegenerateDataError, MisfitWarning, option
from magalign.estimators.excitation import assess, require_motion
from magalign.estimators.long_run import (
    INDEPENDENT,
    UNORDERED,
    LongRun,
    batches_of,
    choose,
    jackknife_covariance,
    newton_deltas,
)
from magalign.estimators.misfit import misfit_message, noise_multiple
from magalign.estimators.paper import covariance as paper_covariance
from magalign.estimators.paper import solve_squared_rows
from magalign.estimators.robust import reweight
from magalign.estimators.tls import DEFAULT_NOISE_RATIO, solve_total_least_squares
from magalign.models import (
    ALIGNMENT_MODELS,
    DEFAULT_ALIGNMENT_MODEL,
    DEFAULT_METHOD,
    INTERFERENCE_MODELS,
    METHODS,
    ROBUST_LOSSES,
    alignment_parameter_names,
    by_row_order,
)
from magalign.reductions.alignment import AlignmentMoments
from magalign.reductions.dask import DaskSource, lazy_source
from magalign.reductions.engine import reduce
from magalign.reductions.linear import LinearMoments
from magalign.reductions.partitioned import is_lazy
from magalign.reductions.sources import DEFAULT_CHUNK_ROWS, ArraySource, Chunk, ChunkSource
from magalign.rotation import matrix_to_euler, turn_information, turn_to_euler

__all__ = [
    "CURRENT_EXCITATION_RATIO",
    "CURRENT_WARNING_RATIO",
    "alignment_moments",
    "alignment_residuals",
    "difference_rms",
    "fit_alignment",
    "fit_alignment_robust",
    "fit_alignment_robust_source",
    "fit_alignment_source",
    "reduce_alignment",
    "require_current_excitation",
    "solve_alignment",
]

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
# A residual covariance whose smallest eigenvalue is below this fraction of its largest is
# singular: float64 rounding of exact residuals leaves about 1e-16 of the largest.
SINGULAR_NOISE_RATIO = 1e-12
# A current whose spread (RMS about its mean) is below this fraction of its RMS does not vary,
# and one whose part not explained by the sensor's readings (and the constant) is below this
# fraction of its spread varies in step with the field: its interference cannot be told from
# an offset or a gain. The same floor as the excitation's refusal of a direction barely seen
# (:mod:`magalign.estimators.excitation`): the coefficient's standard error grows as its
# inverse, a thousand times that of a current spread independently of the field.
CURRENT_EXCITATION_RATIO = 1e-3
# Below this the fit warns: the interference's standard error is then ten times or more what
# the same current spread independently of the field would give (the variance inflation is
# the inverse square of the ratio), as the excitation warns below a coverage of 0.1.
CURRENT_WARNING_RATIO = 0.1
_CURRENT_NAME = "current"


def _check_current(model: str, method: str) -> None:
    """Refuse a current for the models and methods that do not fit its interference."""
    if model not in INTERFERENCE_MODELS:
        raise ValueError(
            f"A current's interference is fitted by model='linear' or 'affine', not "
            f"model={model!r}; use {option('model', repr('affine'), flag_value='affine')}."
        )
    if method == "quadratic":
        raise ValueError(
            "A current's interference is fitted by least squares or errors in variables, not "
            f"the paper's method; use {option('method', repr('tls'), flag_value='tls')}."
        )


def _check_options(
    model: str,
    method: str,
    noise_ratio: float | None,
    loss: str | None = None,
    current: bool = False,
) -> float | None:
    """Refuse an unknown or impossible combination; the declared noise ratio (None: measured)."""
    as_choice(model, "model", ALIGNMENT_MODELS)
    as_choice(method, "method", METHODS)
    if current:
        _check_current(model, method)
    if method == "quadratic" and model != "linear":
        raise ValueError(
            f"method='quadratic' (the paper's Eq. 5-8) estimates the linear model only, not "
            f"model={model!r}; use method='lstsq' for it."
        )
    if loss is not None:
        as_choice(loss, "loss", ROBUST_LOSSES)
        if method == "quadratic":
            raise ValueError(
                f"{option('loss')} reweights least squares or errors in variables, not the "
                f"paper's method; use {option('method', repr('tls'), flag_value='tls')}."
            )
    if noise_ratio is None:
        return None
    if method != "tls":
        raise ValueError(
            f"{option('noise_ratio')} is the errors-in-variables assumption of "
            f"{option('method', repr('tls'), flag_value='tls')}; "
            f"{option('method', repr(method), flag_value=method)} takes the sensor's readings as "
            "exact and has none."
        )
    return as_noise_ratio(noise_ratio)


def _noise_model(
    method: str, declared: float | None, moments: AlignmentMoments, time_ordered: bool
) -> tuple[float | None, str | None]:
    """The noise ratio a fit assumes, and where it comes from (``NOISE_MODELS``)."""
    if method == "lstsq":
        return 0.0, "sensor exact"
    if method != "tls":
        return None, None
    if declared is not None:
        if declared == 0.0:
            return declared, "sensor exact"
        return declared, "reference exact" if math.isinf(declared) else "declared"
    noise = moments.noise
    measured = None if noise is None or not time_ordered else noise.noise_ratio
    if measured is None:
        return DEFAULT_NOISE_RATIO, "equal (not measurable)"
    return measured, "measured"


def alignment_moments(model: str, method: str) -> Callable[..., AlignmentMoments]:
    """The ``from_chunk`` function whose reduction :func:`solve_alignment` needs.

    Parameters
    ----------
    model, method : str
        As for :func:`fit_alignment`.

    Returns
    -------
    callable
        ``from_chunk(reference, sensor, weights=None, **hints) -> AlignmentMoments``.
    """
    _check_options(model, method, None)
    return functools.partial(
        AlignmentMoments.from_chunk, intercept=model == "affine", quadratic=method == "quadratic"
    )


def fit_alignment(
    reference: ArrayLike,
    sensor: ArrayLike,
    *,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    method: str = DEFAULT_METHOD,
    weights: ArrayLike | None = None,
    noise_ratio: float | None = None,
    loss: str | None = None,
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    time_ordered: bool = True,
    current: ArrayLike | None = None,
    current_name: str | None = None,
) -> Alignment:
    r"""Estimate the map from ``sensor`` readings to ``reference`` readings.

    Finds :math:`H` (and :math:`o`) such that ``reference ≈ H @ sensor + o`` for readings of the
    same field taken together by both sensors while the array turns (Eq. 2).

    Parameters
    ----------
    reference : array_like
        Readings of the reference sensor, shape ``(N, 3)``, in ``unit``.
    sensor : array_like
        Readings of the sensor to align, shape ``(N, 3)``, in ``unit``, row for row with
        ``reference``.
    model : {"linear", "affine", "rotation"}, optional
        ``H`` a general matrix (9 parameters), plus an offset (12), or a rotation (3).
    method : {"tls", "lstsq", "quadratic"}, optional
        Errors in variables (default: both sensors noisy, :mod:`magalign.estimators.tls`),
        unbiased where least squares is not (noise not small against the field, many
        samples); direct least squares (the sensor taken as exact); or the paper's
        squared-row estimator (Eq. 5-8, linear model only).
    weights : array_like, optional
        Non-negative weight of each sample, shape ``(N,)``: relative inverse noise variances
        (of both sensors for ``method="tls"``).
    noise_ratio : float, optional
        ``method="tls"`` only: the sensor's noise standard deviation over the reference's,
        dimensionless, >= 0. Default: measured from the sensors' own differences of
        consecutive rows where the rows are in time order and the noise is white
        (:mod:`magalign.reductions.noise`), else 1 (two sensors of one type). 0 declares the
        sensor exact (least squares), ``math.inf`` the reference (the reverse regression).
        The rotation's estimate does not depend on it. The result says which was assumed.
    loss : {"huber", "tukey"}, optional
        Fit with a robust loss by reweighted passes (:mod:`magalign.estimators.robust`), so
        that spikes and interference do not move the estimate; the result records the loss
        and how many samples it set aside, and :func:`fit_alignment_robust` also returns the
        weights and which samples. Default: a plain fit.
    unit : str, optional
        Unit of both sensors' readings (:mod:`magalign.units`), recorded in the result: the
        offset and the residuals are in it. Default nT.
    reference_name, sensor_name : str, optional
        Names of the two sensors, recorded in the result.
    chunk_rows : int, optional
        Rows per chunk of the reduction: memory does not depend on it, only the Python work
        per chunk does.
    time_ordered : bool, optional
        Whether the rows are in time order (default). The covariance is then tested for
        residuals correlated in time and, where they are, is the jackknife over batches of
        rows (:mod:`magalign.estimators.long_run`), and each sensor's noise is measured from
        its differences. Say False for rows gathered from several recordings or shuffled.
    current : array_like, optional
        A motor current (or throttle) at each sample, shape ``(N,)``, finite, in any unit:
        fits ``reference ≈ H @ sensor + offset + k · current`` with the interference ``k``
        (shape ``(3,)``, field unit per current unit) as one more exact regressor (module
        notes), for models ``"linear"`` and ``"affine"`` and methods ``"lstsq"`` and
        ``"tls"``. Default: no current, ``k`` not fitted.
    current_name : str, optional
        The current's name (a column of the data), recorded in the result; default
        ``"current"`` where a current is given.

    Returns
    -------
    Alignment
        The estimate with its residuals, covariance and excitation condition.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or length, NaN or inf, too few samples, or an unknown
        model, method, loss or unit; for a current with the rotation model or the paper's
        method.
    DegenerateDataError
        If the readings do not excite every parameter; the message says which and the motion
        that would. Also for a current that does not vary, or varies in step with the field.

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
    if loss is not None:
        return fit_alignment_robust(
            reference,
            sensor,
            model=model,
            method=method,
            weights=weights,
            noise_ratio=noise_ratio,
            loss=loss,
            unit=unit,
            reference_name=reference_name,
            sensor_name=sensor_name,
            chunk_rows=chunk_rows,
            time_ordered=time_ordered,
            current=current,
            current_name=current_name,
        ).result
    make_source = (
        _lazy_source if any(map(is_lazy, (reference, sensor, weights, current))) else _array_source
    )
    source, options = make_source(
        reference,
        sensor,
        weights,
        model,
        method,
        noise_ratio,
        None,
        unit,
        reference_name,
        sensor_name,
        chunk_rows,
        check_finite=False,
        current=current,
        current_name=current_name,
    )
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite data: reported below
        moments = _reduce(source, model, method, chunk_rows, current is not None)
    if not moments.is_finite():
        # A NaN or inf in the data makes the moments non-finite: find it for the message.
        names = ("reference", "sensor") + (("current",) if current is not None else ())
        if isinstance(source, DaskSource):
            source.require_finite(*names)
        for name in names if isinstance(source, ArraySource) else ():
            require_finite(source.arrays[name], name)
        raise ValueError(
            "The readings are too large for their squares to be summed in float64; "
            "express them in a larger unit."
        )
    return solve_alignment(moments, time_ordered=time_ordered, **options)


def _array_source(
    reference: ArrayLike,
    sensor: ArrayLike,
    weights: ArrayLike | None,
    model: str,
    method: str,
    noise_ratio: float | None,
    loss: str | None,
    unit: str,
    reference_name: str | None,
    sensor_name: str | None,
    chunk_rows: int,
    *,
    check_finite: bool,
    current: ArrayLike | None = None,
    current_name: str | None = None,
) -> tuple[ArraySource, dict[str, Any]]:
    """Every option and array checked, as a source and the keywords of :func:`solve_alignment`."""
    options = _options(
        model, method, noise_ratio, loss, unit, reference_name, sensor_name, chunk_rows, current
    )
    reference_array = as_vectors(reference, "reference", check_finite=check_finite)
    sensor_array = as_vectors(sensor, "sensor", check_finite=check_finite)
    require_same_rows(reference_array, sensor_array, ("reference", "sensor"))
    weight_array = as_weights(weights, sensor_array.shape[0])
    _require_samples(sensor_array.shape[0], model, method)
    if current is None:
        source = ArraySource({"reference": reference_array, "sensor": sensor_array}, weight_array)
        return source, options
    current_array = _as_current(current, sensor_array.shape[0], check_finite=check_finite)
    options["current_name"] = as_name(current_name, "current_name") or _CURRENT_NAME
    arrays = {"reference": reference_array, "sensor": sensor_array, "current": current_array}
    return ArraySource(arrays, weight_array), options


def _options(
    model: str,
    method: str,
    noise_ratio: float | None,
    loss: str | None,
    unit: str,
    reference_name: str | None,
    sensor_name: str | None,
    chunk_rows: int,
    current: object | None,
) -> dict[str, Any]:
    """Every option checked, as the keywords of :func:`solve_alignment`."""
    _check_options(model, method, noise_ratio, loss, current is not None)
    as_count(chunk_rows, "chunk_rows")
    return {
        "model": model,
        "method": method,
        "noise_ratio": noise_ratio,
        "unit": as_unit(unit),
        "reference_name": as_name(reference_name, "reference_name"),
        "sensor_name": as_name(sensor_name, "sensor_name"),
    }


def _lazy_source(
    reference: Any,
    sensor: Any,
    weights: Any | None,
    model: str,
    method: str,
    noise_ratio: float | None,
    loss: str | None,
    unit: str,
    reference_name: str | None,
    sensor_name: str | None,
    chunk_rows: int,
    *,
    check_finite: bool,
    current: Any | None = None,
    current_name: str | None = None,
) -> tuple[DaskSource, dict[str, Any]]:
    """:func:`_array_source` of inputs of which one at least is a Dask collection.

    Shapes, dtypes, lengths and weights are checked as for arrays (the weights in one pass);
    finiteness by the moments (or, with ``check_finite``, in one pass of its own).
    """
    options = _options(
        model, method, noise_ratio, loss, unit, reference_name, sensor_name, chunk_rows, current
    )
    arrays = {"reference": reference, "sensor": sensor}
    if current is not None:
        arrays["current"] = current
        options["current_name"] = as_name(current_name, "current_name") or _CURRENT_NAME
    source = lazy_source(arrays, weights, widths={"current": None})
    source.check_weights()
    if check_finite:
        source.require_finite(*arrays)
    _require_samples(source.rows, model, method)
    return source, options


def _as_current(value: ArrayLike, n: int, *, check_finite: bool) -> NDArray[np.float64]:
    """``value`` as a float64 current of shape ``(n,)``."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (n,):
        raise ValueError(
            f"Expected {option('current')} to have shape ({n},), one value per row of "
            f"`sensor`, got {array.shape}."
        )
    if check_finite:
        require_finite(array, "current")
    return array


def _reduce(
    source: ChunkSource, model: str, method: str, chunk_rows: int, current: bool = False
) -> AlignmentMoments:
    """One pass of the alignment moments over chunks holding ``reference`` and ``sensor``.

    With ``current``, the chunks' ``"current"`` arrays ``(m,)`` are one more regressor.
    Unchecked: the moments may be non-finite (:func:`reduce_alignment` checks them).
    """
    from_chunk = alignment_moments(model, method)

    def of_chunk(chunk: Chunk, **hints: Any) -> AlignmentMoments:
        return from_chunk(chunk["reference"], chunk["sensor"], chunk.weights, **hints)

    if current:
        _check_current(model, method)

        def of_chunk(chunk: Chunk, **hints: Any) -> AlignmentMoments:
            return from_chunk(
                chunk["reference"],
                chunk["sensor"],
                chunk.weights,
                current=chunk["current"],
                **hints,
            )

    moments = reduce(of_chunk, source, chunk_rows=chunk_rows)
    if moments is None:
        raise ValueError("No rows to fit: the source yielded none.")
    return moments


def reduce_alignment(
    source: ChunkSource,
    *,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    method: str = DEFAULT_METHOD,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    current: bool = False,
) -> AlignmentMoments:
    """The moments of an alignment fit from one pass over a source, checked.

    Parameters
    ----------
    source : ChunkSource
        Chunks holding ``"reference"`` and ``"sensor"`` arrays ``(m, 3)``, finite, with
        optional weights (and ``"current"`` ``(m,)`` with ``current``).
    model, method, chunk_rows
        As for :func:`fit_alignment`.
    current : bool, optional
        Whether to read the chunks' ``"current"`` arrays as one more regressor.

    Returns
    -------
    AlignmentMoments
        For :func:`solve_alignment`.

    Raises
    ------
    ValueError
        For no rows with a positive weight, or readings too large to be summed in float64.
    """
    _check_options(model, method, None, current=current)
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite sums: reported below
        moments = _reduce(source, model, method, chunk_rows, current)
    if moments.linear.count == 0:
        raise ValueError("No rows with a positive weight to fit.")
    if not moments.is_finite():
        raise ValueError(
            f"The readings are too large to be summed in float64; check the unit "
            f"({option('unit')})."
        )
    return moments


def fit_alignment_source(
    source: ChunkSource,
    *,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    method: str = DEFAULT_METHOD,
    noise_ratio: float | None = None,
    loss: str | None = None,
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    time_ordered: bool = True,
    current: bool = False,
    current_name: str | None = None,
) -> Alignment:
    """:func:`fit_alignment` of the rows of any source of chunks: one pass, or reweighted ones.

    Parameters
    ----------
    source : ChunkSource
        Chunks holding ``"reference"`` and ``"sensor"`` arrays ``(m, 3)``, finite, in ``unit``,
        with optional weights; and with ``current``, a ``"current"`` array ``(m,)``, finite.
    model, method, noise_ratio, loss, unit, reference_name, sensor_name, chunk_rows, time_ordered
        As for :func:`fit_alignment`.
    current : bool, optional
        Fit the interference of the chunks' ``"current"`` arrays (as ``current=`` of
        :func:`fit_alignment`). Default False.
    current_name : str, optional
        The current's name, recorded in the result (default ``"current"``).

    Returns
    -------
    Alignment

    Raises
    ------
    ValueError
        For no rows, too few, or readings too large to be summed in float64.
    """
    if loss is not None:
        return fit_alignment_robust_source(
            source,
            model=model,
            method=method,
            noise_ratio=noise_ratio,
            loss=loss,
            unit=unit,
            reference_name=reference_name,
            sensor_name=sensor_name,
            chunk_rows=chunk_rows,
            time_ordered=time_ordered,
            current=current,
            current_name=current_name,
        ).result
    _check_options(model, method, noise_ratio, current=current)
    moments = reduce_alignment(
        source, model=model, method=method, chunk_rows=chunk_rows, current=current
    )
    if not current:
        return solve_alignment(
            moments,
            model=model,
            method=method,
            noise_ratio=noise_ratio,
            unit=unit,
            reference_name=reference_name,
            sensor_name=sensor_name,
            time_ordered=time_ordered,
        )
    return solve_alignment(
        moments,
        model=model,
        method=method,
        noise_ratio=noise_ratio,
        unit=unit,
        reference_name=reference_name,
        sensor_name=sensor_name,
        time_ordered=time_ordered,
        current_name=as_name(current_name, "current_name") or _CURRENT_NAME,
    )


def difference_rms(moments: AlignmentMoments) -> NDArray[np.float64]:
    """RMS of ``reference - sensor`` per component, from the moments: the misalignment before.

    ``S(C)`` at ``H = I`` (and no offset) of :class:`~magalign.reductions.linear.LinearMoments`,
    exact; weighted RMS for weighted moments, in the data's unit, shape ``(3,)``.
    """
    linear = moments.linear
    identity = np.zeros_like(linear.anchor)
    identity[:, :3] = np.eye(3)
    residual = linear.residual_at(identity)
    return np.sqrt(np.clip(np.diag(residual), 0.0, None) / max(linear.weight, 1.0))


def alignment_residuals(alignment: Alignment, chunk: Chunk) -> NDArray[np.float64]:
    """``reference - apply(sensor)`` of each row of a chunk, ``(m, 3)``, in its unit.

    For a fit with a current, the chunk's ``"current"`` interference is taken off as well.
    """
    fitted = chunk["sensor"] @ alignment.matrix.T + alignment.offset
    if alignment.current_name is not None:
        fitted += np.multiply.outer(chunk["current"], alignment.interference)
    return chunk["reference"] - fitted


def fit_alignment_robust(
    reference: ArrayLike,
    sensor: ArrayLike,
    *,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    method: str = DEFAULT_METHOD,
    weights: ArrayLike | None = None,
    noise_ratio: float | None = None,
    loss: str = "huber",
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    time_ordered: bool = True,
    current: ArrayLike | None = None,
    current_name: str | None = None,
) -> RobustFit[Alignment]:
    """Fit ``reference ≈ H @ sensor (+ offset)`` with a robust loss; say which samples it set aside.

    Iteratively reweighted passes of :func:`fit_alignment` (:mod:`magalign.estimators.robust`).

    Parameters
    ----------
    reference, sensor : array_like
        Readings ``(N, 3)`` in ``unit``, row for row.
    model, method, noise_ratio, unit, reference_name, sensor_name, chunk_rows, time_ordered
        As for :func:`fit_alignment` (not the paper's method): the losses reweight it.
    current, current_name
        As for :func:`fit_alignment`: the interference of a current, fitted at every pass.
    weights : array_like, optional
        Prior weights ``(N,)``, multiplied by the robust ones.
    loss : {"huber", "tukey"}, optional
        Robust loss.

    Returns
    -------
    RobustFit
        ``result`` is an :class:`~magalign.Alignment`; ``weights`` and ``outliers`` give each
        sample's final weight and whether it was set aside.
    """
    lazy = any(map(is_lazy, (reference, sensor, weights, current)))
    source, options = (_lazy_source if lazy else _array_source)(
        reference,
        sensor,
        weights,
        model,
        method,
        noise_ratio,
        loss,
        unit,
        reference_name,
        sensor_name,
        chunk_rows,
        check_finite=True,
        current=current,
        current_name=current_name,
    )
    return fit_alignment_robust_source(
        source,
        loss=loss,
        chunk_rows=chunk_rows,
        # Dask collections: the final weights are counted, not gathered (as for a file).
        rows=None if lazy else source.rows,
        time_ordered=time_ordered,
        current=current is not None,
        **options,
    )


def fit_alignment_robust_source(
    source: ChunkSource,
    *,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    method: str = DEFAULT_METHOD,
    noise_ratio: float | None = None,
    loss: str = "huber",
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    rows: int | None = None,
    time_ordered: bool = True,
    current: bool = False,
    current_name: str | None = None,
) -> RobustFit[Alignment]:
    """:func:`fit_alignment_robust` of the rows of any source of chunks.

    Parameters
    ----------
    source : ChunkSource
        As for :func:`fit_alignment_source`.
    model, method, noise_ratio, loss, unit, reference_name, sensor_name, chunk_rows, time_ordered
        As for :func:`fit_alignment_robust`.
    current, current_name
        As for :func:`fit_alignment_source`.
    rows : int, optional
        The source's number of rows where it is held in memory: the weights and outlier flags
        are then returned as arrays (None: only counted, as for a file).

    Returns
    -------
    RobustFit
    """
    _check_options(model, method, noise_ratio, loss, current)

    def fit_weighted(weighted: ChunkSource) -> Alignment:
        return fit_alignment_source(
            weighted,
            model=model,
            method=method,
            noise_ratio=noise_ratio,
            unit=unit,
            reference_name=reference_name,
            sensor_name=sensor_name,
            chunk_rows=chunk_rows,
            time_ordered=time_ordered,
            current=current,
            current_name=current_name,
        )

    return reweight(
        source,
        fit_weighted,
        alignment_residuals,
        loss=loss,
        chunk_rows=chunk_rows,
        rows=rows,
    )


def _require_samples(count: int, model: str, method: str, current: bool = False) -> None:
    minimum = _MINIMUM_SAMPLES[(model, method)] + current
    if count < minimum:
        names = alignment_parameter_names(model, current)
        raise DegenerateDataError(
            f"The {model} model by method={method!r} needs at least {minimum} samples "
            f"({len(names)} parameters), got {count}."
        )


def require_current_excitation(linear: LinearMoments, name: str | None = None) -> str | None:
    """Refuse a current whose interference the data cannot separate from the rest of the map.

    Two figures of the current ``c`` from the moments, each against
    :data:`CURRENT_EXCITATION_RATIO`: its spread about its mean over its RMS (a current that
    does not vary is an offset), and the RMS of the part of ``c`` that the sensor's readings
    (and the constant, for the affine model) do not explain over its spread: the partial
    variance ``G_cc - g_cxᵀ G_xx⁻¹ g_cx``, a Schur complement of the fit's own Gram matrix (a
    current in step with the field is a gain).

    Parameters
    ----------
    linear : LinearMoments
        Moments gathered with a current.
    name : str, optional
        The current's name, for the message.

    Returns
    -------
    str or None
        A warning where the second figure is below :data:`CURRENT_WARNING_RATIO` (the
        interference is poorly determined), else None.

    Raises
    ------
    DegenerateDataError
        For a current that does not vary, or varies in step with the field.
    """
    if not linear.current:
        return None
    label = repr(name or _CURRENT_NAME)
    gram, weight = linear.gram, linear.weight
    last = gram.shape[0] - 1
    mean_square = gram[last, last] / weight
    mean = linear.current_sum / weight
    spread = max(mean_square - mean * mean, 0.0)
    floor = CURRENT_EXCITATION_RATIO**2
    if not spread > floor * mean_square:
        relative = math.sqrt(spread / mean_square) if mean_square > 0.0 else 0.0
        raise DegenerateDataError(
            f"The current {label} does not vary (its spread is {relative:.2g} of its RMS, "
            f"below {CURRENT_EXCITATION_RATIO:g}): its interference cannot be told from an "
            "offset; record while the motors run through a range of currents, or fit without "
            f"{option('current')}."
        )
    rest = gram[:last, :last]
    mixed = gram[:last, last]
    scale = 1.0 / np.sqrt(np.diag(rest))
    explained = float(
        mixed @ (scale * np.linalg.solve(rest * np.outer(scale, scale), scale * mixed))
    )
    unexplained = max(gram[last, last] - explained, 0.0) / weight
    if not unexplained > floor * spread:
        relative = math.sqrt(unexplained / spread)
        raise DegenerateDataError(
            f"The current {label} varies in step with the field the sensor reads (the part "
            f"the readings do not explain is {relative:.2g} of its spread, below "
            f"{CURRENT_EXCITATION_RATIO:g}): its interference cannot be told from the matrix; "
            "record with the current changing while the sensor turns, or fit without "
            f"{option('current')}."
        )
    relative = math.sqrt(unexplained / spread)
    if relative < CURRENT_WARNING_RATIO:
        return (
            f"The current {label} varies mostly in step with the field the sensor reads (the "
            f"part the readings do not explain is {relative:.2g} of its spread): its "
            f"interference is poorly determined, its standard error {1.0 / relative:.2g} "
            "times that of a current varied while the sensor turns."
        )
    return None


def solve_alignment(
    moments: AlignmentMoments,
    *,
    model: str = DEFAULT_ALIGNMENT_MODEL,
    method: str = DEFAULT_METHOD,
    unit: str = "nT",
    reference_name: str | None = None,
    sensor_name: str | None = None,
    noise_ratio: float | None = None,
    time_ordered: bool = True,
    current_name: str | None = None,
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
        As for :func:`fit_alignment` (``method="tls"`` only); None measures it from
        ``moments.noise`` where measurable and the rows are in time order, else takes 1.
    time_ordered : bool, optional
        Whether the rows were reduced in time order (default): the covariance then holds for
        residuals correlated in time (:mod:`magalign.estimators.long_run`). False reports the
        covariance of independent residuals.
    current_name : str, optional
        For moments gathered with a current: its name, recorded in the result (default
        ``"current"``).

    Returns
    -------
    Alignment

    Raises
    ------
    DegenerateDataError
        For too few samples, readings that do not excite the model, or a current that does
        not vary or varies in step with the field (:func:`require_current_excitation`).
    """
    current = moments.linear.current
    declared = _check_options(model, method, noise_ratio, current=current)
    ratio, noise_model = _noise_model(method, declared, moments, time_ordered)
    unit = as_unit(unit)
    linear = moments.linear
    if linear.intercept != (model == "affine") or (moments.quadratic is None) != (
        method != "quadratic"
    ):
        raise ValueError(f"These moments were not gathered for model={model!r}, method={method!r}.")
    _require_samples(linear.count, model, method, current)
    dof = linear.count - _UNKNOWNS_PER_ROW[(model, method)] - current
    if dof <= 0:
        raise DegenerateDataError(
            f"The {model} model by method={method!r} needs at least "
            f"{linear.count - dof + 1} samples to estimate its noise "
            f"({len(alignment_parameter_names(model, current))} parameters), got "
            f"{linear.count}: with no degree of freedom left its uncertainty is unknown; "
            "record more samples."
        )
    mean = linear.gram[:3, 3] / linear.weight if linear.intercept else np.zeros(3)
    excitation = assess(linear.gram[:3, :3] / linear.weight, mean, model, unit=unit)
    notes = list(excitation.warnings)
    if current:
        current_name = current_name or _CURRENT_NAME
        weak = require_current_excitation(linear, current_name)
        if weak is not None:
            notes.append(weak)

    offset = np.zeros(3)
    interference = np.zeros(3)
    covariance: NDArray[np.float64] | None = None
    if moments.quadratic is not None:
        matrix = solve_squared_rows(moments.quadratic, linear.cross[:, :3])
        residual = linear.residual_at(matrix)
        covariance = paper_covariance(moments.quadratic, matrix, residual / dof)
        long_run = _regression_long_run(linear, matrix, residual / dof, time_ordered)
        if covariance is not None and long_run.correlated:
            # The paper's scores are not the regression's; their long-run factor is taken as
            # the regression's at the same estimate (first order in the misfit).
            factor = float(long_run.factor or 1.0)
            covariance = covariance * factor
            long_run = dataclasses.replace(
                long_run,
                kind=f"first order, scaled by the long-run factor {factor:.3g} of "
                f"{long_run.batches} batches",
                covariance=None,
            )
    elif model == "rotation":
        # Wahba's solution is also the maximum likelihood of method="tls" (estimators.tls).
        matrix = _wahba(linear.cross)
        residual = linear.residual_at(matrix)
        covariance, long_run = _rotation_covariance(
            matrix, linear, residual / dof, notes, time_ordered
        )
    else:
        if method == "tls":
            coefficients = solve_total_least_squares(
                linear, noise_ratio=DEFAULT_NOISE_RATIO if ratio is None else ratio
            )
        else:
            coefficients = linear.solution()
        matrix = coefficients[:, :3].copy()
        if model == "affine":
            offset = coefficients[:, 3].copy()
        if current:
            interference = coefficients[:, -1].copy()
        residual = linear.residual_at(coefficients)
        long_run = _regression_long_run(linear, coefficients, residual / dof, time_ordered)
        covariance = _regression_covariance(linear, residual / dof, model, long_run)
    residual_rms = np.sqrt(np.clip(np.diag(residual), 0.0, None) / linear.weight)
    reference_noise, sensor_noise = _own_noise(moments, time_ordered)
    if sensor_noise is not None:
        # Only the sensor's own noise (its differences) can say that it did not move: the
        # residual would also hold any misfit of the model.
        require_motion(linear.gram[:3, :3] / linear.weight, mean, model, sensor_noise, unit=unit)
    field_rms = float(
        np.sqrt(
            max(np.trace(linear.residual_at(np.zeros_like(linear.anchor))), 0.0) / linear.weight
        )
    )
    multiple = noise_multiple(residual_rms, reference_noise, sensor_noise)
    misfit = misfit_message(model, residual_rms, field_rms, multiple, unit)
    for note in notes:
        warnings.warn(note, CalibrationWarning, stacklevel=3)
    if misfit is not None:
        warnings.warn(misfit, MisfitWarning, stacklevel=3)
        notes.append(misfit)
    fitted_current: dict[str, Any] = {}
    if current:
        fitted_current = {
            "interference": interference,
            "current_name": current_name,
            "current_peak": linear.current_peak,
        }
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
        degrees_of_freedom=dof,
        unit=unit,
        reference_name=reference_name,
        sensor_name=sensor_name,
        warnings=tuple(notes),
        covariance_kind=long_run.kind,
        effective_samples=long_run.effective_samples,
        noise_ratio=ratio,
        noise_model=noise_model,
        field_rms=field_rms,
        reference_noise=reference_noise,
        sensor_noise=sensor_noise,
        **fitted_current,
    )


def _own_noise(moments: AlignmentMoments, time_ordered: bool) -> tuple[float | None, float | None]:
    """Each sensor's white noise per axis from its differences, where they measure it."""
    noise = getattr(moments, "noise", None)
    if noise is None or not time_ordered or not noise.measurable:
        return None, None
    return float(noise.reference_sigma), float(noise.sensor_sigma)


def _wahba(cross: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation maximising ``trace(Rᵀ B)`` for ``B = Σ w r sᵀ``: SVD with the sign correction."""
    u, _, vt = np.linalg.svd(cross)
    correction = np.diag([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0])
    return np.asarray(u @ correction @ vt, dtype=np.float64)


def _regression_long_run(
    linear: LinearMoments,
    coefficients: NDArray[np.float64],
    noise: NDArray[np.float64],
    time_ordered: bool,
) -> LongRun:
    """Jackknife over batches of a regression's coefficients ``C`` (3, k), and the choice.

    Without batch ``b`` the least-squares coefficients move by ``S_b (G - G_b)⁻¹`` (transposed:
    ``(G - G_b)⁻¹ S_b`` with the score ``S_b = Σ_b w x eᵀ`` at ``C``), exactly for least
    squares and to first order for the other methods, whose batch scores are first centred on
    their share of the total (the constant part of total least squares' estimating equation).
    The covariance is in the order ``row * k + regressor``.
    """
    if not time_ordered or linear.blocks is None:
        return LongRun(UNORDERED if not time_ordered else INDEPENDENT, None, linear.count, 0)
    k = linear.gram.shape[0]
    coefficients = np.asarray(coefficients, dtype=np.float64)[:, :k]
    batches = batches_of(linear.blocks)
    scores = batches.scores(coefficients, linear.anchor)  # (B, k, 3)
    scores = scores - np.multiply.outer(batches.weight / linear.weight, scores.sum(axis=0))
    remaining = linear.gram[None] - batches.gram
    try:
        deltas = np.linalg.solve(remaining, scores)  # (B, k, 3): the change of Cᵀ
    except np.linalg.LinAlgError:
        return LongRun(INDEPENDENT, None, linear.count, 0)
    by_row = np.swapaxes(deltas, 1, 2).reshape(batches.count, 3 * k)
    independent = np.asarray(np.kron(noise, inverse_scaled(linear.gram)), dtype=np.float64)
    return choose(independent, jackknife_covariance(by_row), batches.count, linear.count)


def _regression_covariance(
    linear: LinearMoments, noise: NDArray[np.float64], model: str, long_run: LongRun
) -> NDArray[np.float64]:
    """Covariance of the coefficients, reordered as ``PARAMETER_NAMES[model]``.

    ``Σ ⊗ G⁻¹`` for independent residuals, the jackknife over batches where the residuals are
    correlated in time (:mod:`magalign.estimators.long_run`).
    """
    if long_run.covariance is not None:
        by_row = long_run.covariance
    else:
        inverse = inverse_scaled(linear.gram)
        by_row = np.asarray(np.kron(noise, inverse), dtype=np.float64)  # row * k + regressor
    order = by_row_order(model, linear.current)
    return np.asarray(by_row[np.ix_(order, order)], dtype=np.float64)


# [e_a]× for the unit vectors e_a: the cross-product matrices a turn's scores are built from.
_SKEW = np.array(
    [
        [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
    ]
)


def _turn_hessian(rotation: NDArray[np.float64], gram: NDArray[np.float64]) -> NDArray[np.float64]:
    """``H = tr(U) I - U`` with ``U = R G Rᵀ``: Hessian of ``Σ w |r - R s|²`` in a small turn.

    ``gram`` is ``(3, 3)`` or a stack ``(B, 3, 3)``.
    """
    rotated = rotation @ gram @ rotation.T
    trace = np.trace(rotated, axis1=-2, axis2=-1)
    return np.asarray(np.multiply.outer(trace, np.eye(3)) - rotated, dtype=np.float64)


def _rotation_long_run(
    rotation: NDArray[np.float64],
    linear: LinearMoments,
    noise: NDArray[np.float64],
    time_ordered: bool,
) -> LongRun:
    """Jackknife over batches of a Wahba fit's small turn ``δ`` of ``R``, and the choice.

    A turn ``δ`` changes the residuals by ``-δ × u`` with ``u = R s``: the criterion's score of
    a batch is ``g_b = Σ_b w u × e`` and its Hessian :func:`_turn_hessian`; without batch ``b``
    the turn moves by ``(H - H_b)⁻¹ g_b``. For independent residuals of covariance ``Σ`` the
    turn's covariance is ``H⁻¹ (Σ w [u]×ᵀ Σ [u]×) H⁻¹``.
    """
    if not time_ordered or linear.blocks is None:
        return LongRun(UNORDERED if not time_ordered else INDEPENDENT, None, linear.count, 0)
    batches = batches_of(linear.blocks)
    moments = rotation @ batches.scores(rotation, linear.anchor)  # Σ u eᵀ =: A per batch
    # u × e = (A₁₂ - A₂₁, A₂₀ - A₀₂, A₀₁ - A₁₀).
    scores = np.stack(
        [
            moments[:, 1, 2] - moments[:, 2, 1],
            moments[:, 2, 0] - moments[:, 0, 2],
            moments[:, 0, 1] - moments[:, 1, 0],
        ],
        axis=1,
    )
    hessian = _turn_hessian(rotation, linear.gram[:3, :3])
    try:
        shares = batches.weight / linear.weight
        deltas = newton_deltas(hessian, _turn_hessian(rotation, batches.gram), scores, shares)
        bread = np.linalg.inv(hessian)
    except np.linalg.LinAlgError:
        return LongRun(INDEPENDENT, None, linear.count, 0)
    rotated = rotation @ linear.gram[:3, :3] @ rotation.T
    meat = np.einsum("ab,aji,jk,bkl->il", rotated, _SKEW, noise, _SKEW)
    independent = np.asarray(bread @ meat @ bread, dtype=np.float64)
    return choose(independent, jackknife_covariance(deltas), batches.count, linear.count)


def _rotation_covariance(
    rotation: NDArray[np.float64],
    linear: LinearMoments,
    noise: NDArray[np.float64],
    notes: list[str],
    time_ordered: bool,
) -> tuple[NDArray[np.float64] | None, LongRun]:
    """Covariance of the Euler angles ``(alpha, beta, gamma)`` of a Wahba fit, rad²."""
    spread = np.linalg.eigvalsh(noise)
    # Relative test, not a Cholesky: rounding leaves a singular covariance tiny but positive.
    if not spread[0] > spread[-1] * SINGULAR_NOISE_RATIO:
        # Exact data, or residuals confined to a plane or a line: no noise model to speak of.
        notes.append(
            "The residual covariance is singular (exact data, or a rotation that does not fit): "
            "the covariance is None."
        )
        return None, LongRun(INDEPENDENT, None, linear.count, 0)
    long_run = _rotation_long_run(rotation, linear, noise, time_ordered)
    if long_run.covariance is not None:
        turn_covariance = long_run.covariance
    else:
        rotated = rotation @ linear.gram[:3, :3] @ rotation.T  # Σ w u uᵀ with u = R s
        weight = np.asarray(np.linalg.inv(noise), dtype=np.float64)  # Σ⁻¹
        turn_covariance = np.asarray(np.linalg.inv(turn_information(rotated, weight)), np.float64)
    to_angles = turn_to_euler(matrix_to_euler(rotation))
    if to_angles is None:
        notes.append("beta is at ±90° (gimbal lock): the Euler angles' covariance is None.")
        return None, long_run
    return symmetric(to_angles @ turn_covariance @ to_angles.T), long_run
