r"""Per-sensor intrinsic calibration: offset, gains, non-orthogonality and soft iron.

A three-axis magnetometer turned in a uniform field of magnitude :math:`F` reads points on an
ellipsoid, not on a sphere: its offset (hard iron) moves the centre, its gains, the
non-orthogonality of its axes and nearby soft iron stretch and shear it. The calibration maps
the raw readings :math:`x` back onto the sphere,

.. math::

    c = M (x - o), \qquad \lVert c \rVert = F,

with :math:`o` the offset (in the unit of the data) and :math:`M` a 3×3 matrix. Three models:

- ``"sphere"``, 4 parameters: :math:`M = g I` (offset and one gain);
- ``"diagonal"``, 6 parameters: :math:`M = \operatorname{diag}(g_1, g_2, g_3)`;
- ``"ellipsoid"``, 9 parameters: :math:`M` symmetric positive definite.

The gauge. Only :math:`\lVert M (x - o) \rVert` is observed, so :math:`M` is fixed only up to a
rotation: :math:`Q M` fits as well as :math:`M` for every rotation :math:`Q`. Of all those
matrices magalign reports the symmetric positive-definite one, the unique SPD square root of the
ellipsoid's shape matrix :math:`M^T M` (for any :math:`M_0` that calibrates the sensor, the
factor :math:`P` of its polar decomposition :math:`M_0 = R P`). The rotation that remains,
between this calibrated frame and any other (another sensor's, the vehicle's), is exactly what
the alignment step (:func:`magalign.fit_alignment` with ``model="rotation"``) then estimates.

Algebraic start. The readings satisfy the quadric
:math:`z^T A z + 2 b^T z + d = 0`, linear in the ten coefficients
:math:`v = (a, b, c, f, g, h, p, q, r, d)` of the design vector

.. math::

    D(z) = (z_1^2, z_2^2, z_3^2, 2 z_2 z_3, 2 z_1 z_3, 2 z_1 z_2, 2 z_1, 2 z_2, 2 z_3, 1),

with :math:`z` the readings moved and scaled into a unit box. The fit minimises
:math:`v^T S v` with the scatter :math:`S = \sum_i w_i D(z_i) D(z_i)^T` (10×10) under the
constraint :math:`k J - I^2 = 1` with :math:`k = 4`, :math:`I = a + b + c`,
:math:`J = ab + bc + ca - f^2 - g^2 - h^2`, which holds only for ellipsoids, so that a
hyperboloid is never returned (Li and Griffiths [1]_; the constraint can be met by every
ellipsoid whose shortest axis is at least half its longest, and for a more elongated one the
start is a nearby ellipsoid that the refinement carries the rest of the way). With :math:`S`
split into its quadratic (6) and linear-and-constant (4) blocks, the quadratic coefficients
:math:`v_1` solve the generalised eigenproblem

.. math::

    (S_{11} - S_{12} S_{22}^{-1} S_{12}^T)\, v_1 = \mu\, C_1 v_1,
    \qquad v_2 = -S_{22}^{-1} S_{12}^T v_1,

of which the one eigenvector with :math:`v_1^T C_1 v_1 > 0` is taken (:math:`C_1` is the
constraint's matrix). Then :math:`o = -A^{-1} b` and :math:`M = F (A / \kappa)^{1/2}` with
:math:`\kappa = b^T A^{-1} b - d`. The diagonal and sphere models restrict :math:`v` to
:math:`f = g = h = 0` and to :math:`a = b = c` (the latter is Kåsa's sphere fit [2]_).
:math:`S` is a sufficient statistic (:class:`magalign.reductions.quadric.QuadricScatter`):
each chunk of readings gives its own, in the box of its readings; two merge by moving both into
the box of their union (an affine change of coordinates, :math:`z' = \alpha z + \beta`, under
which the design vector transforms linearly, :math:`D(z') = T D(z)`, so :math:`S' = T S T^T`)
and adding. The same scatter gives the mean
and covariance of the readings, from which a recording that never left one plane (a turn about
one axis only: the field then sweeps a circle or a cone) is refused before any fit.

Not an ellipsoid. Where the quadric that fits the readings best without the constraint (the
eigenvector of :math:`S`'s smallest eigenvalue) is not an ellipsoid and leaves less than
1/:data:`NON_ELLIPSOID_RESIDUAL_RATIO` of the algebraic residual of the ellipsoid found, the
readings lie on a hyperboloid (or are too few and noisy to tell one from an ellipsoid), and the
fit is refused with :class:`~magalign.errors.FitError`, whatever the model. So is a refinement
that ends on a matrix that is not positive definite, or whose axes differ by more than
:data:`MAX_AXIS_RATIO` (an unbounded fit).

Refinement. The algebraic fit minimises an algebraic distance that weights the readings
unevenly; it is refined by maximum likelihood for readings whose noise is independent, zero-mean
and isotropic in the calibrated frame, i.e. by least squares on

.. math::

    r_i(\theta) = \lVert M (x_i - o) \rVert - F, \qquad \min_\theta \sum_i w_i r_i^2,

by Levenberg-Marquardt [3]_ with Marquardt's diagonal scaling. Each iteration is one pass over
the source of chunks (:class:`magalign.reductions.refinement.RefinementSums`), accumulating
:math:`J^T W J`, :math:`J^T W r` and :math:`\sum w r^2` (with
:math:`u = M (x - o) / \lVert M (x - o) \rVert`, :math:`\partial r / \partial o = -u^T M` and
:math:`\partial r / \partial M_{jk} = u_j (x - o)_k`). It stops when the Gauss-Newton step would
move the parameters by less than :data:`STEP_TOLERANCE` of their standard errors (or by less
than the rounding of float64).

Current interference. The wires that feed a drone's motors add to the compass's reading a
field that grows with their current (ArduPilot's compassmot: the "Advanced Compass Setup" page
of ardupilot.org, section CompassMot; PX4's "Compass Power Compensation" page of docs.px4.io).
With a current :math:`c` given (``current=...``) the model is

.. math::

    c_{cal} = M (x - o - k c), \qquad k \in \mathbb{R}^3 \ \text{(raw unit per current unit)},

the current's field taken off the raw reading with the offset, as PX4 applies
``CAL_MAGn_XCOMP`` (``src/lib/sensor_calibration/Magnetometer.hpp``, ``Magnetometer::Correct``).
The algebraic start ignores the current (:math:`k = 0`); the refinement gains the three
parameters of :math:`k` after the matrix's (:math:`\partial r / \partial k = -c\, u^T M`), and
the covariance and the jackknife include them. A current that does not vary (an offset) or that
varies in step with the raw reading (an offset and a gain) cannot be told from the rest and is
refused, one whose part not explained by the readings is small warned, by the alignment's rule
(:func:`magalign.estimators.alignment.require_current_excitation`, on the moments of
:math:`[x, 1, c]` from one more pass).

Uncertainty. For residuals independent from reading to reading, the covariance of
:math:`\theta` is :math:`C_0 = \hat\sigma^2 (J^T W J)^{-1}` at the solution with
:math:`\hat\sigma^2 = \sum w r^2 / (n - p)`: the Gauss-Newton approximation, to first order
in the noise over the field. Real residuals are seldom independent: a field that is not quite
uniform along the path, a magnet or a current that comes and goes, a temperature drift of the
offset, stay correlated over many readings, and :math:`C_0` is then too small. For readings in
time order, the last pass (at the solution) also keeps :math:`N_b = J_b^T W_b J_b` and
:math:`g_b = J_b^T W_b r_b` of every block of consecutive rows
(:class:`~magalign.reductions.refinement.RefinementBlocks`); grouped into :math:`B = 32`
batches of equal rows, they give the delete-one-batch jackknife, each batch left out by one
Newton step from the solution,

.. math::

    \hat\theta_{(b)} - \hat\theta = (N - N_b)^{-1} (g_b - s_b g), \qquad
    \hat C = \frac{B - 1}{B} \sum_b (\delta_b - \bar\delta)(\delta_b - \bar\delta)^T,

with :math:`s_b` the batch's share of the weight and :math:`g = \sum_b g_b` (nearly zero at the
solution). :math:`\hat C` replaces :math:`C_0` where the long-run factor
:math:`\operatorname{tr}(C_0^{-1} \hat C) / p` shows a correlation (the rule, and why, in
:mod:`magalign.estimators.long_run`); the result says which it reports
(:attr:`~magalign.Intrinsic.covariance_kind`) and with what effective number of samples. With
``time_ordered=False`` (rows gathered from several recordings, or shuffled) :math:`C_0` is
reported.

Excitation. The information of the fit, :math:`J^T W J`, is compared with what a recording of
the same weight whose directions were spread evenly over the sphere would give,
:math:`H_0 = \sum w \cdot \overline{J^T J}` (the mean over the 12 vertices of an icosahedron, a
spherical 5-design [4]_, which is exact for the degree-4 polynomials :math:`J^T J` of the
direction). The eigenvalues :math:`\lambda` of :math:`J^T W J\, v = \lambda H_0 v` are each 1
for such a recording; their ratio :math:`\lambda_{max} / \lambda_{min}` is the reported
condition number. Below :data:`~magalign.estimators.excitation.DEGENERATE_EXCITATION_RATIO` for
:math:`\sqrt{\lambda_{min} / \lambda_{max}}` the fit is refused with the combination of
parameters that is not determined (two turns about two axes, for example, leave one); below
:data:`~magalign.estimators.excitation.WEAK_EXCITATION_RATIO` it is made with a warning.

References
----------
.. [1] Q. Li and J. G. Griffiths, "Least squares ellipsoid specific fitting", Geometric Modeling
   and Processing 2004, IEEE, pp. 335-340.
.. [2] I. Kåsa, "A circle fitting procedure and its error analysis", IEEE Trans. Instrumentation
   and Measurement 25(1), 1976.
.. [3] D. W. Marquardt, "An algorithm for least-squares estimation of nonlinear parameters",
   J. SIAM 11(2), 1963.
.. [4] P. Delsarte, J. M. Goethals, J. J. Seidel, "Spherical codes and designs", Geometriae
   Dedicata 6, 1977.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from magalign._linalg import inverse_scaled, solve_scaled, symmetric
from magalign._validation import (
    LARGEST_VALUE,
    SMALLEST_VALUE,
    as_choice,
    as_count,
    as_field_magnitude,
    as_name,
    as_unit,
    as_vectors,
    as_weights,
    require_finite,
)
from magalign.calibration.intrinsic import Intrinsic
from magalign.calibration.robust import RobustFit
from magalign.errors import CalibrationWarning, DegenerateDataError, FitError, option
from magalign.estimators.alignment import require_current_excitation
from magalign.estimators.excitation import (
    DEGENERATE_EXCITATION_RATIO,
    WEAK_EXCITATION_RATIO,
    direction_name,
    turn_advice,
)
from magalign.estimators.long_run import (
    BATCHES,
    FEW_BATCHES,
    INDEPENDENT,
    MIN_BATCHES,
    UNORDERED,
    LongRun,
    choose,
    jackknife_covariance,
    newton_deltas,
)
from magalign.estimators.robust import reweight
from magalign.models import (
    DEFAULT_INTRINSIC_MODEL,
    INTRINSIC_MODELS,
    INTRINSIC_PARAMETER_NAMES,
    ROBUST_LOSSES,
    intrinsic_matrix,
    intrinsic_parameters,
)
from magalign.reductions.dask import DaskSource, lazy_source
from magalign.reductions.engine import reduce
from magalign.reductions.linear import LinearMoments
from magalign.reductions.partitioned import is_lazy
from magalign.reductions.quadric import QuadricScatter
from magalign.reductions.refinement import COVERAGE_CELLS, RefinementSums, jacobian
from magalign.reductions.sources import DEFAULT_CHUNK_ROWS, ArraySource, Chunk, ChunkSource

__all__ = [
    "MAX_ITERATIONS",
    "POOR_COVERAGE",
    "fit_intrinsic",
    "fit_intrinsic_robust",
    "fit_intrinsic_robust_source",
    "fit_intrinsic_source",
    "intrinsic_residuals",
]

# Levenberg-Marquardt passes at most. From the algebraic start a tumbled sensor converges in 0
# (the start is already within STEP_TOLERANCE) to about 10; more mean a recording the model does
# not describe, reported as not converged.
MAX_ITERATIONS = 30
# Converged when the Gauss-Newton step moves the parameters by less than this many of their own
# standard errors (Mahalanobis length): further iterations change nothing that the noise lets
# one see.
STEP_TOLERANCE = 1e-3
# ... or when every parameter moves by less than this fraction of its scale (the data's radius
# for the offset, the matrix's norm for its entries): the rounding of float64, a few thousand
# ulps. Exact data stop here.
ROUNDING_STEP = 1e-12
# Marquardt's damping: start, and the factor by which a rejected (accepted) step raises
# (lowers) it. Above the largest damping no step, however short, lowers the cost: the iteration
# stops there.
INITIAL_DAMPING = 1e-3
DAMPING_FACTOR = 10.0
MIN_DAMPING = 1e-12
MAX_DAMPING = 1e12
# Where no step lowers the cost any more, the fit counts as converged if the Gauss-Newton step
# is below this fraction of each parameter's scale: the sum of squares, rounded in its last
# digits, cannot see a smaller one. A larger step that no damping makes useful is a stall.
STALL_STEP = 1e-9
# The fitted ellipsoid's longest axis over its shortest: no magnetometer, even beside soft iron,
# is a hundred times as sensitive along one axis as along another. A fit beyond that has run
# off along a direction the data hardly constrain: an unbounded fit, refused.
MAX_AXIS_RATIO = 100.0
# Refused as not an ellipsoid: the quadric that fits the readings best, unconstrained, is not
# an ellipsoid, and the best ellipsoid leaves more than this many times its algebraic residual
# (a hyperboloid's readings: 18 at 5% noise, 400 at 1%). For an ellipsoid's noisy readings the
# best quadric is an ellipsoid itself wherever they cover a cap of 90° or more (measured up to
# 10% noise); on a cap of 60° or less noise can make it a hyperboloid that fits 4 to 30 times
# better: such readings cannot tell the two apart, and the message says so.
NON_ELLIPSOID_RESIDUAL_RATIO = 4.0
# An algebraic residual below this fraction of the scatter's largest eigenvalue is rounding: the
# quadric passes through the readings exactly (a few hundred ulps of the eigenvalues).
_EXACT_RESIDUAL = 1e-13
# A recording whose calibrated directions miss half of the cells of the coverage grid (all
# readings on one side of the sensor) determines the ellipsoid's far side only by
# extrapolation: warned.
POOR_COVERAGE = 0.5

_MODEL_PARAMETERS = {model: len(names) for model, names in INTRINSIC_PARAMETER_NAMES.items()}
_CURRENT_NAME = "current"


# --- The public fit --------------------------------------------------------------------------


def fit_intrinsic(
    readings: ArrayLike,
    *,
    field: float | None = None,
    model: str = DEFAULT_INTRINSIC_MODEL,
    weights: ArrayLike | None = None,
    loss: str | None = None,
    unit: str = "nT",
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    time_ordered: bool = True,
    current: ArrayLike | None = None,
    current_name: str | None = None,
) -> Intrinsic:
    r"""Estimate a sensor's offset and matrix from readings taken while it turns in a uniform field.

    Finds :math:`o` and :math:`M` such that ``calibrated = matrix @ (raw - offset)`` has the
    magnitude ``field`` for every reading (see the module's notes for the algebraic start, the
    maximum-likelihood refinement and the symmetric gauge of :math:`M`).

    Parameters
    ----------
    readings : array_like
        Raw readings of one sensor, shape ``(N, 3)``, in any unit (nT, counts, ...), while the
        sensor was tumbled through as many orientations as possible in a uniform field.
    field : float, optional
        Magnitude of the local field, in the unit of ``readings`` when that is physical: the
        calibrated readings then have this magnitude and are in the same unit. ``None``
        (default) calibrates to unit magnitude, for counts or an unknown field.
    model : {"ellipsoid", "diagonal", "sphere"}, optional
        ``M`` symmetric positive definite (9 parameters with the offset: gains,
        non-orthogonality, soft iron), diagonal (6: three gains), or a multiple of the identity
        (4: one gain).
    weights : array_like, optional
        Non-negative weight of each reading, shape ``(N,)``: relative inverse noise variances.
        A zero weight drops the reading.
    loss : {"huber", "tukey"}, optional
        Fit with a robust loss on the magnitude residual by reweighted passes
        (:mod:`magalign.estimators.robust`); the result records the loss and how many readings
        it set aside, and :func:`fit_intrinsic_robust` also says which. Default: plain least
        squares.
    unit : str, optional
        Unit of ``readings`` (:mod:`magalign.units`), recorded in the result: the offset is in
        it. Default nT.
    sensor_name : str, optional
        The sensor's name, recorded in the result.
    chunk_rows : int, optional
        Rows per chunk of each pass over the readings.
    time_ordered : bool, optional
        Whether the rows are in time order (default True): the covariance then holds for
        residuals correlated in time (the jackknife over batches, where the data show such a
        correlation; see the module's notes). False reports the covariance of independent
        residuals, of kind ``"independent (rows not in time order)"``.
    current : array_like, optional
        A motor current (or throttle) at each reading, shape ``(N,)``, finite, in any unit:
        fits ``calibrated = matrix @ (raw - offset - k * current)`` with the interference ``k``
        (shape ``(3,)``, unit of ``readings`` per unit of the current) as three more
        parameters of the refinement (module notes). Default: no current, ``k`` not fitted.
    current_name : str, optional
        The current's name (a column of the data), recorded in the result; default
        ``"current"`` where a current is given.

    Returns
    -------
    Intrinsic
        The calibration, with its residuals, covariance (and its kind), excitation condition,
        coverage of the sphere of directions and convergence.

    Raises
    ------
    ValueError
        For readings of the wrong shape, NaN or inf, a field that is not a positive number, an
        unknown model, loss or unit, invalid weights, or a current of the wrong shape or not
        finite.
    DegenerateDataError
        If the readings do not determine the model: fewer readings than parameters, readings
        all in one plane (a turn about one axis only), or a combination of parameters that the
        directions seen leave free; the message says which, and the motion that is missing.
        Also for a current that does not vary, or varies in step with the readings.
    FitError
        If no ellipsoid fits the readings (they lie on a hyperboloid, say), or the refinement
        ends on an unbounded or not positive-definite matrix: such a fit is never returned.

    Warns
    -----
    CalibrationWarning
        For weak excitation, poor coverage of the sphere of directions (below
        :data:`POOR_COVERAGE`), a refinement that did not converge, no degree of freedom
        left for the covariance, or a current that varies mostly in step with the readings.

    Examples
    --------
    >>> import numpy as np
    >>> import magalign as ma
    >>> rng = np.random.default_rng(0)
    >>> directions = rng.standard_normal((2000, 3))
    >>> field = 50_000.0 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    >>> raw = field @ np.diag([1.02, 0.99, 1.01]) + [300.0, -120.0, 45.0]
    >>> fit = ma.fit_intrinsic(raw, field=50_000.0)
    >>> bool(np.allclose(fit.offset, [300.0, -120.0, 45.0]))
    True
    >>> bool(abs(np.linalg.norm(fit.apply(raw), axis=1) - 50_000.0).max() < 1e-6)
    True
    """
    if loss is not None:
        return fit_intrinsic_robust(
            readings,
            field=field,
            model=model,
            weights=weights,
            loss=loss,
            unit=unit,
            sensor_name=sensor_name,
            chunk_rows=chunk_rows,
            time_ordered=time_ordered,
            current=current,
            current_name=current_name,
        ).result
    lazy = any(map(is_lazy, (readings, weights, current)))
    source, options = (_lazy_source if lazy else _array_source)(
        readings,
        weights,
        field,
        model,
        unit,
        sensor_name,
        chunk_rows,
        check_finite=False,
        time_ordered=time_ordered,
        current=current,
        current_name=current_name,
    )

    def refuse_non_finite() -> None:
        if isinstance(source, DaskSource):
            source.require_finite(*source.names)
            return
        require_finite(source.arrays["readings"], "readings")
        if "current" in source.arrays:
            require_finite(source.arrays["current"], "current")

    return _fit(source, non_finite=refuse_non_finite, chunk_rows=chunk_rows, **options)


def _array_source(
    readings: ArrayLike,
    weights: ArrayLike | None,
    field: float | None,
    model: str,
    unit: str,
    sensor_name: str | None,
    chunk_rows: int,
    *,
    check_finite: bool,
    time_ordered: bool,
    current: ArrayLike | None = None,
    current_name: str | None = None,
) -> tuple[ArraySource, dict[str, Any]]:
    """Every option and the readings checked, as a source and the keywords of :func:`_fit`."""
    options = _options(field, model, unit, sensor_name, chunk_rows, time_ordered)
    raw = as_vectors(readings, "readings", check_finite=check_finite)
    weight_array = as_weights(weights, raw.shape[0])
    count = raw.shape[0] if weight_array is None else int(np.count_nonzero(weight_array))
    _require_count(count, model, current is not None)
    arrays = {"readings": raw}
    if current is not None:
        arrays["current"] = _as_current(current, raw.shape[0], check_finite=check_finite)
        options.update(current=True, current_name=_current_name(current_name))
    return ArraySource(arrays, weight_array), options


def _lazy_source(
    readings: Any,
    weights: Any | None,
    field: float | None,
    model: str,
    unit: str,
    sensor_name: str | None,
    chunk_rows: int,
    *,
    check_finite: bool,
    time_ordered: bool,
    current: Any | None = None,
    current_name: str | None = None,
) -> tuple[DaskSource, dict[str, Any]]:
    """:func:`_array_source` of inputs of which one at least is a Dask collection.

    Shapes, dtypes, lengths and weights are checked as for arrays (the weights in one pass);
    finiteness by the statistics (or, with ``check_finite``, in one pass of its own).
    """
    options = _options(field, model, unit, sensor_name, chunk_rows, time_ordered)
    arrays = {"readings": readings}
    if current is not None:
        arrays["current"] = current
        options.update(current=True, current_name=_current_name(current_name))
    source = lazy_source(arrays, weights, widths={"current": None})
    _require_count(source.check_weights(), model, current is not None)
    if check_finite:
        source.require_finite(*arrays)
    return source, options


def _as_current(value: ArrayLike, n: int, *, check_finite: bool) -> NDArray[np.float64]:
    """``value`` as a float64 current of shape ``(n,)``, one value per reading."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (n,):
        raise ValueError(
            f"Expected {option('current')} to have shape ({n},), one value per reading, got "
            f"{array.shape}."
        )
    if check_finite:
        require_finite(array, "current")
    return array


def _current_name(name: str | None) -> str:
    return as_name(name, "current_name") or _CURRENT_NAME


def _options(
    field: float | None,
    model: str,
    unit: str,
    sensor_name: str | None,
    chunk_rows: int,
    time_ordered: bool,
) -> dict[str, Any]:
    as_choice(model, "model", INTRINSIC_MODELS)
    as_count(chunk_rows, "chunk_rows")
    return {
        "field": as_field_magnitude(field),
        "model": model,
        "unit": as_unit(unit),
        "sensor_name": as_name(sensor_name, "sensor_name"),
        "time_ordered": bool(time_ordered),
    }


def _require_count(count: int, model: str, current: bool = False) -> None:
    """Refuse fewer readings than parameters plus one: no degree of freedom for the noise."""
    n_parameters = _MODEL_PARAMETERS[model] + (3 if current else 0)
    if count < n_parameters:
        raise DegenerateDataError(
            f"The {model} model has {n_parameters} parameters and needs at least as many "
            f"readings (with a positive weight), got {count}; record the sensor while turning "
            "it through many orientations."
        )
    if count == n_parameters:
        raise DegenerateDataError(
            f"The {model} model has {n_parameters} parameters and needs at least "
            f"{n_parameters + 1} readings to estimate its noise, got {count}: with no degree "
            "of freedom left its uncertainty is unknown; record more readings."
        )


def fit_intrinsic_source(
    source: ChunkSource,
    *,
    field: float | None = None,
    model: str = DEFAULT_INTRINSIC_MODEL,
    loss: str | None = None,
    unit: str = "nT",
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    time_ordered: bool = True,
    current: bool = False,
    current_name: str | None = None,
) -> Intrinsic:
    """:func:`fit_intrinsic` of the rows of any source of chunks: one pass, then one per step.

    Parameters
    ----------
    source : ChunkSource
        Chunks holding a ``"readings"`` array ``(m, 3)``, finite, in ``unit``, with optional
        weights; in time order (chunk after chunk) unless ``time_ordered`` is False. With
        ``current``, a ``"current"`` array ``(m,)`` too, finite.
    field, model, loss, unit, sensor_name, chunk_rows, time_ordered
        As for :func:`fit_intrinsic`.
    current : bool, optional
        Fit the interference of the chunks' ``"current"`` arrays (as ``current=`` of
        :func:`fit_intrinsic`); one more pass checks that the current can be told apart.
    current_name : str, optional
        The current's name, recorded in the result (default ``"current"``).

    Returns
    -------
    Intrinsic
    """
    options = _options(field, model, unit, sensor_name, chunk_rows, time_ordered)
    if current:
        options.update(current=True, current_name=_current_name(current_name))
    if loss is not None:
        return fit_intrinsic_robust_source(
            source, loss=loss, chunk_rows=chunk_rows, **options
        ).result

    def refuse_non_finite() -> None:
        raise ValueError(
            f"The readings are too large to be summed in float64; check the unit "
            f"({option('unit')})."
        )

    return _fit(source, non_finite=refuse_non_finite, chunk_rows=chunk_rows, **options)


def _fit(
    source: ChunkSource,
    *,
    field: float | None,
    model: str,
    unit: str,
    sensor_name: str | None,
    chunk_rows: int,
    time_ordered: bool,
    non_finite: Callable[[], None],
    current: bool = False,
    current_name: str | None = None,
) -> Intrinsic:
    """The algebraic start from one pass, refined by Levenberg-Marquardt passes."""
    target = 1.0 if field is None else field
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite data: reported below
        scatter = reduce(
            lambda chunk: QuadricScatter.from_chunk(chunk["readings"], chunk.weights),
            source,
            chunk_rows=chunk_rows,
        )
    if scatter is None:
        raise ValueError("No readings to fit: the source yielded none.")
    if not scatter.is_finite():
        non_finite()
    _require_count(scatter.count, model, current)
    largest = float(np.max(np.abs([scatter.low, scatter.high])))
    if not (largest <= LARGEST_VALUE and scatter.scale >= SMALLEST_VALUE):
        raise ValueError(
            f"The readings (up to {largest:.3g} in magnitude, varying by {scatter.scale:.3g}) "
            f"are outside {SMALLEST_VALUE:g} to {LARGEST_VALUE:g}, where the squares of "
            "the Jacobian's entries stay within float64; express them in another unit."
        )
    _require_spread(scatter, model, unit)
    start = _algebraic_fit(scatter, model, target)
    current_scale: float | None = None
    current_note: str | None = None
    if current:
        current_scale, current_note = _current_excitation(source, chunk_rows, current_name)
        start = np.concatenate([start, np.zeros(3)])  # the start ignores the current: k = 0

    def refinement_pass(parameters: NDArray[np.float64]) -> RefinementSums:
        sums = reduce(
            lambda chunk: RefinementSums.from_chunk(
                chunk["readings"],
                chunk.weights,
                model=model,
                parameters=parameters,
                target=target,
                current=chunk["current"] if current else None,
            ),
            source,
            chunk_rows=chunk_rows,
        )
        if sums is None:
            raise ValueError("No readings to fit: the source yielded none.")
        return sums

    parameters, sums, converged, iterations = _refine(
        refinement_pass, model, start, target, current_scale
    )
    return _result(
        model,
        parameters,
        sums,
        target,
        field,
        unit,
        sensor_name,
        converged,
        iterations,
        time_ordered,
        current_name if current else None,
        current_note,
    )


def _current_excitation(
    source: ChunkSource, chunk_rows: int, name: str | None
) -> tuple[float, str | None]:
    """One pass of the moments of ``[x, 1, c]``: the current's RMS, and its refusal or warning.

    A current that does not vary is an offset; one that is an affine function of the raw
    readings is an offset and a gain (the ellipsoid's matrix takes ``k bᵀ`` exactly): the
    alignment's rule on the same Gram matrix (:func:`require_current_excitation`).
    """

    def moments(chunk: Chunk, **hints: Any) -> LinearMoments:
        if "current" not in chunk.arrays:
            raise ValueError(
                f"{option('current')} is asked for, but the source's chunks hold no "
                "'current' array; give one per reading, or fit without it."
            )
        return LinearMoments.from_chunk(
            chunk["readings"],
            chunk["readings"],
            chunk.weights,
            intercept=True,
            current=chunk["current"],
            **hints,
        )

    linear = reduce(moments, source, chunk_rows=chunk_rows)
    if linear is None:
        raise ValueError("No readings to fit: the source yielded none.")
    if not np.all(np.isfinite(linear.gram)):
        raise ValueError(
            f"The current is too large to be summed in float64; check {option('current')}."
        )
    note = require_current_excitation(linear, name)
    last = linear.gram.shape[0] - 1
    return float(np.sqrt(linear.gram[last, last] / linear.weight)), note


def intrinsic_residuals(intrinsic: Intrinsic, chunk: Chunk) -> NDArray[np.float64]:
    """``|calibrated| - field`` of each row of a chunk, ``(m,)``: the magnitude's residual.

    For a fit with a current, the chunk's ``"current"`` interference is taken off as well.
    """
    target = 1.0 if intrinsic.field is None else intrinsic.field
    raw = chunk["readings"]
    if intrinsic.current_name is not None:
        raw = raw - np.multiply.outer(chunk["current"], intrinsic.interference)
    calibrated = (raw - intrinsic.offset) @ intrinsic.matrix.T
    magnitude = np.sqrt(np.einsum("ij,ij->i", calibrated, calibrated))
    return np.asarray(magnitude - target, dtype=np.float64)


def fit_intrinsic_robust(
    readings: ArrayLike,
    *,
    field: float | None = None,
    model: str = DEFAULT_INTRINSIC_MODEL,
    weights: ArrayLike | None = None,
    loss: str = "huber",
    unit: str = "nT",
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    time_ordered: bool = True,
    current: ArrayLike | None = None,
    current_name: str | None = None,
) -> RobustFit[Intrinsic]:
    """Intrinsic calibration with a robust loss on ``|M (x - o)| - field``, and its outliers.

    Iteratively reweighted passes of :func:`fit_intrinsic` (:mod:`magalign.estimators.robust`).

    Parameters
    ----------
    readings : array_like
        Raw readings ``(N, 3)``, in ``unit``.
    field, model, unit, sensor_name, chunk_rows, time_ordered, current, current_name
        As for :func:`fit_intrinsic`.
    weights : array_like, optional
        Prior weights ``(N,)``, multiplied by the robust ones.
    loss : {"huber", "tukey"}, optional
        Robust loss.

    Returns
    -------
    RobustFit
        ``result`` is an :class:`~magalign.Intrinsic`; ``weights`` and ``outliers`` give each
        reading's final weight and whether it was set aside.
    """
    as_choice(loss, "loss", ROBUST_LOSSES)
    lazy = any(map(is_lazy, (readings, weights, current)))
    source, options = (_lazy_source if lazy else _array_source)(
        readings,
        weights,
        field,
        model,
        unit,
        sensor_name,
        chunk_rows,
        check_finite=True,
        time_ordered=time_ordered,
        current=current,
        current_name=current_name,
    )
    # Dask collections: the final weights are counted, not gathered (as for a file).
    rows = None if lazy else source.rows
    return fit_intrinsic_robust_source(
        source, loss=loss, chunk_rows=chunk_rows, rows=rows, **options
    )


def fit_intrinsic_robust_source(
    source: ChunkSource,
    *,
    field: float | None = None,
    model: str = DEFAULT_INTRINSIC_MODEL,
    loss: str = "huber",
    unit: str = "nT",
    sensor_name: str | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    rows: int | None = None,
    time_ordered: bool = True,
    current: bool = False,
    current_name: str | None = None,
) -> RobustFit[Intrinsic]:
    """:func:`fit_intrinsic_robust` of the rows of any source of chunks.

    Parameters
    ----------
    source : ChunkSource
        As for :func:`fit_intrinsic_source`.
    field, model, loss, unit, sensor_name, chunk_rows, time_ordered
        As for :func:`fit_intrinsic_robust`.
    current, current_name
        As for :func:`fit_intrinsic_source`.
    rows : int, optional
        The source's number of rows where it is held in memory: the weights and outlier flags
        are then returned as arrays (None: only counted, as for a file).

    Returns
    -------
    RobustFit
    """
    as_choice(loss, "loss", ROBUST_LOSSES)
    options = _options(field, model, unit, sensor_name, chunk_rows, time_ordered)
    if current:
        options.update(current=True, current_name=_current_name(current_name))
    return reweight(
        source,
        lambda weighted: fit_intrinsic_source(weighted, chunk_rows=chunk_rows, **options),
        intrinsic_residuals,
        loss=loss,
        chunk_rows=chunk_rows,
        rows=rows,
    )


def _require_spread(scatter: QuadricScatter, model: str, unit: str) -> None:
    """Refuse readings confined to a plane: a turn about one axis, which no model survives."""
    _, covariance = scatter.spread()
    eigenvalues, eigenvectors = np.linalg.eigh(covariance / scatter.scale**2)
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    if not eigenvalues[-1] > 0.0:
        raise DegenerateDataError(
            "The readings are all the same: nothing can be determined; record the sensor "
            "while turning it through many orientations."
        )
    ratio = float(np.sqrt(eigenvalues[0] / eigenvalues[-1]))
    if ratio >= DEGENERATE_EXCITATION_RATIO:
        return
    name, axis = direction_name(eigenvectors[:, 0])
    rms = scatter.scale * np.sqrt(eigenvalues)
    gains = {
        "sphere": "the offset along it",
        "diagonal": "the offset along it and the gain of the axis nearest to it",
        "ellipsoid": "the offset along it and the matrix entries that scale and skew it",
    }[model]
    raise DegenerateDataError(
        f"The readings do not determine the {model} model: they hardly vary along {name} "
        f"(spread {rms[0]:.3g} {unit} RMS against {rms[-1]:.3g} {unit} along the strongest "
        f"direction), so they all lie in one plane, as a turn about one axis only gives (the "
        f"field then sweeps a circle or a cone about that axis); {gains} cannot be "
        f"determined; {turn_advice(axis, 'sensor')}."
    )


# --- Algebraic start (Li and Griffiths) ------------------------------------------------------


def _constraint_matrix() -> NDArray[np.float64]:
    """``C`` with ``vᵀ C v = 4J - I²`` for the quadratic coefficients ``(a, b, c, f, g, h)``."""
    constraint = np.zeros((6, 6))
    constraint[:3, :3] = np.ones((3, 3)) - 2.0 * np.eye(3)  # k/2 - 1 = 1 off, -1 on the diagonal
    constraint[3:, 3:] = -4.0 * np.eye(3)  # -k
    return constraint


def _model_basis(model: str) -> tuple[NDArray[np.float64], int]:
    """``L`` with the full coefficients ``v = L v_model``, and the model's quadratic count."""
    if model == "ellipsoid":
        return np.eye(10), 6
    if model == "diagonal":
        return np.eye(10)[:, [0, 1, 2, 6, 7, 8, 9]], 3
    basis = np.zeros((10, 5))
    basis[:3, 0] = 1.0  # a = b = c
    basis[6:, 1:] = np.eye(4)
    return basis, 1


def _quadric(
    coefficients: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """``(A, b, d)`` of ``zᵀ A z + 2 bᵀ z + d`` from the ten coefficients."""
    a, b, c, f, g, h, p, q, r, d = coefficients
    return np.array([[a, h, g], [h, b, f], [g, f, c]]), np.array([p, q, r]), float(d)


def _ellipsoid_of(
    coefficients: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Centre and shape ``(z - c)ᵀ E (z - c) = 1`` of a quadric, or None if no real ellipsoid."""
    shape, linear, constant = _quadric(coefficients)
    try:
        centre = np.asarray(-np.linalg.solve(shape, linear), dtype=np.float64)
    except np.linalg.LinAlgError:
        return None
    kappa = float(-linear @ centre) - constant  # bᵀ A⁻¹ b - d
    if not (np.isfinite(kappa) and kappa != 0.0):
        return None
    normalised = shape / kappa
    if not np.all(np.linalg.eigvalsh(normalised) > 0.0):
        return None
    return centre, normalised


def _algebraic_fit(scatter: QuadricScatter, model: str, target: float) -> NDArray[np.float64]:
    """Li and Griffiths' ellipsoid-specific fit: the start of the refinement (parameters)."""
    basis, n_quadratic = _model_basis(model)
    reduced_basis = basis[:6, :n_quadratic]
    constraint = reduced_basis.T @ _constraint_matrix() @ reduced_basis
    s = basis.T @ scatter.scatter @ basis
    s11, s12, s22 = (
        s[:n_quadratic, :n_quadratic],
        s[:n_quadratic, n_quadratic:],
        s[n_quadratic:, n_quadratic:],
    )
    linear_solve = np.linalg.solve(s22, s12.T)  # S22 is regular: the readings are not planar
    reduced = s11 - s12 @ linear_solve
    reduced = symmetric(reduced)
    eigenvalues, eigenvectors = scipy.linalg.eig(reduced, constraint)
    best = None
    for value, vector in zip(eigenvalues, eigenvectors.T, strict=True):
        vector = np.real(vector)
        size = float(vector @ constraint @ vector)
        if not (np.isfinite(value) and size > 1e-12 * float(vector @ vector)):
            continue
        cost = float(vector @ reduced @ vector) / size
        if best is None or cost < best[0]:
            best = (cost, vector / np.sqrt(size))
    if best is None:
        raise FitError(
            "The algebraic fit found no ellipsoid through the readings (no solution satisfies "
            "the ellipsoid constraint 4J - I² > 0): the readings do not lie on an ellipsoid."
        )
    quadratic = best[1]
    coefficients = basis @ np.concatenate([quadratic, -linear_solve @ quadratic])
    ellipsoid = _ellipsoid_of(coefficients)
    if ellipsoid is None:
        raise FitError(
            "The ellipsoid-constrained algebraic fit gave an imaginary or degenerate quadric: "
            "the readings do not lie on an ellipsoid."
        )
    _refuse_non_ellipsoid(scatter.scatter, coefficients)
    centre, shape = ellipsoid
    # Back from the box coordinates z = (x - centre) / scale.
    offset = scatter.centre + scatter.scale * centre
    eigenvalues, eigenvectors = np.linalg.eigh(shape)
    matrix = target / scatter.scale * (eigenvectors * np.sqrt(eigenvalues)) @ eigenvectors.T
    return intrinsic_parameters(model, offset, symmetric(matrix))


def _refuse_non_ellipsoid(scatter: NDArray[np.float64], coefficients: NDArray[np.float64]) -> None:
    """FitError where the best quadric is not an ellipsoid and fits far better than the one found.

    Both in the full ten coefficients, whatever the model (a sphere fitted to the readings of a
    hyperboloid is refused too), with the algebraic residual ``vᵀ S v`` of a coefficient vector
    of unit length.
    """
    eigenvalues, eigenvectors = np.linalg.eigh(scatter)
    best_quadric = eigenvectors[:, 0]
    if _ellipsoid_of(best_quadric) is not None:
        return
    ellipsoid_residual = float(coefficients @ scatter @ coefficients) / float(
        coefficients @ coefficients
    )
    if ellipsoid_residual <= _EXACT_RESIDUAL * eigenvalues[-1]:
        return  # the ellipsoid fits exactly, as other quadrics may (readings along curves)
    quadric_residual = max(float(eigenvalues[0]), 0.0)
    if ellipsoid_residual > NON_ELLIPSOID_RESIDUAL_RATIO * quadric_residual:
        shape, _, _ = _quadric(best_quadric)
        signs = np.sign(np.linalg.eigvalsh(shape))
        kind = "a hyperboloid" if signs.min() < 0 < signs.max() else "a non-ellipsoid quadric"
        ratio = ellipsoid_residual / quadric_residual if quadric_residual > 0 else np.inf
        raise FitError(
            f"The readings lie on {kind}, not on an ellipsoid: the best ellipsoid leaves "
            f"{ratio:.3g} times the algebraic residual of the best quadric. Either they do "
            "not come from one sensor turned in a uniform field (a field that changed while "
            "the recording was made, iron that moved with the sensor, mixed-up axes), or they "
            "cover too small a part of the sphere for its curvature to show through the "
            "noise (tumble the sensor through more orientations). No calibration is returned."
        )


# --- Refinement (Levenberg-Marquardt) --------------------------------------------------------


def _scales(
    model: str,
    parameters: NDArray[np.float64],
    target: float,
    current_scale: float | None = None,
) -> NDArray[np.float64]:
    """Natural size of each parameter: the data's radius for the offset, |M| for the matrix.

    With a current of RMS ``current_scale``, the radius per that RMS for the interference.
    """
    n_model = _MODEL_PARAMETERS[model]
    matrix = intrinsic_matrix(model, parameters[3:n_model])
    singular = np.linalg.svd(matrix, compute_uv=False)
    radius = target / singular[-1] if singular[-1] > 0 else np.inf
    scales = [np.full(3, radius), np.full(n_model - 3, singular[0])]
    if current_scale is not None:
        scales.append(np.full(3, radius / current_scale))
    return np.concatenate(scales)


def _step_is_negligible(
    step: NDArray[np.float64],
    sums: RefinementSums,
    scales: NDArray[np.float64],
    n_parameters: int,
) -> bool:
    """Whether the Gauss-Newton ``step`` changes nothing the noise or float64 can resolve."""
    if np.all(np.abs(step) <= ROUNDING_STEP * scales):
        return True
    dof = sums.count - n_parameters
    if dof <= 0:
        return False
    variance = sums.cost / dof
    decrease = float(step @ sums.normal @ step)  # Mahalanobis length² times the variance
    return variance > 0.0 and decrease <= STEP_TOLERANCE**2 * variance


def _refine(
    refinement_pass: Callable[[NDArray[np.float64]], RefinementSums],
    model: str,
    start: NDArray[np.float64],
    target: float,
    current_scale: float | None = None,
) -> tuple[NDArray[np.float64], RefinementSums, bool, int]:
    """Levenberg-Marquardt from ``start``: parameters, their sums, converged, passes made.

    ``refinement_pass(parameters)`` is one pass over the readings at those parameters;
    ``current_scale`` the current's RMS where the parameters end with its interference.
    """
    n_parameters = start.size
    parameters = start
    sums = refinement_pass(parameters)
    if not np.isfinite(sums.cost):
        raise FitError(
            "The algebraic start gives non-finite residuals: no calibration can be made."
        )
    damping = INITIAL_DAMPING
    iterations = 0
    while iterations < MAX_ITERATIONS:
        scales = _scales(model, parameters, target, current_scale)
        gauss_newton = solve_scaled(sums.normal, -sums.gradient)
        if _step_is_negligible(gauss_newton, sums, scales, n_parameters):
            return parameters, sums, True, iterations
        while True:
            step = solve_scaled(sums.normal, -sums.gradient, damping=damping)
            trial = parameters + step
            trial_sums = refinement_pass(trial)
            iterations += 1
            if np.isfinite(trial_sums.cost) and trial_sums.cost <= sums.cost:
                parameters, sums = trial, trial_sums
                damping = max(damping / DAMPING_FACTOR, MIN_DAMPING)
                break
            damping *= DAMPING_FACTOR
            if damping > MAX_DAMPING or iterations >= MAX_ITERATIONS:
                # No step, however short, lowers the cost: a minimum to the rounding of the
                # sums where the Gauss-Newton step is tiny, otherwise a stall.
                stalled_at_minimum = bool(np.all(np.abs(gauss_newton) <= STALL_STEP * scales))
                return parameters, sums, stalled_at_minimum, iterations
    gauss_newton = solve_scaled(sums.normal, -sums.gradient)
    converged = _step_is_negligible(
        gauss_newton, sums, _scales(model, parameters, target, current_scale), n_parameters
    )
    return parameters, sums, converged, iterations


# --- Excitation and the result ---------------------------------------------------------------


def _icosahedron() -> NDArray[np.float64]:
    """The 12 unit vertices of an icosahedron: a spherical 5-design."""
    golden = (1.0 + np.sqrt(5.0)) / 2.0
    corners: list[tuple[float, float, float]] = []
    for a in (-1.0, 1.0):
        for b in (-golden, golden):
            corners += [(0.0, a, b), (a, b, 0.0), (b, 0.0, a)]
    vertices = np.array(corners)
    return np.asarray(vertices / np.linalg.norm(vertices, axis=1, keepdims=True), dtype=np.float64)


def _uniform_information(
    model: str, matrix: NDArray[np.float64], weight: float, target: float
) -> NDArray[np.float64]:
    """``H₀``: ``JᵀWJ`` of readings of the same weight spread evenly over the sphere."""
    directions = _icosahedron()
    centred = np.asarray(target * np.linalg.solve(matrix, directions.T).T)  # d = F M⁻¹ u
    derivatives = jacobian(model, directions, centred, matrix)
    return np.asarray(
        weight / directions.shape[0] * (derivatives.T @ derivatives), dtype=np.float64
    )


def _excitation(
    model: str,
    parameters: NDArray[np.float64],
    sums: RefinementSums,
    target: float,
    coverage: float,
) -> tuple[float, float]:
    """Condition number and weakest ratio of the information; refuse what is not determined.

    Of the model's parameters; with a current's interference fitted, the information left to
    them once ``k`` is estimated too (the Schur complement of its block).
    """
    n_model = _MODEL_PARAMETERS[model]
    matrix = intrinsic_matrix(model, parameters[3:n_model])
    uniform = _uniform_information(model, matrix, sums.weight, target)
    scale = 1.0 / np.sqrt(np.diag(uniform))
    information = sums.normal
    if information.shape[0] > n_model:
        block = information[n_model:, n_model:]
        mixed = information[:n_model, n_model:]
        information = symmetric(
            information[:n_model, :n_model] - mixed @ solve_scaled(block, mixed.T)
        )
    eigenvalues, eigenvectors = scipy.linalg.eigh(
        information * scale[:, None] * scale[None, :], uniform * scale[:, None] * scale[None, :]
    )
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    strongest = eigenvalues[-1]
    ratio = float(np.sqrt(eigenvalues[0] / strongest)) if strongest > 0 else 0.0
    condition = float(strongest / eigenvalues[0]) if eigenvalues[0] > 0 else float("inf")
    if ratio < DEGENERATE_EXCITATION_RATIO:
        names = INTRINSIC_PARAMETER_NAMES[model]
        # The weakest combination, each parameter in units of 1/sqrt(H₀ᵢᵢ): its standard error
        # from a full tumble, were it the only parameter fitted (the eigenproblem's scaling).
        weakest = eigenvectors[:, 0].copy()
        weakest /= weakest[np.argmax(np.abs(weakest))]  # largest component +1
        involved = [
            f"{weight:+.2f} {names[i]}" for i, weight in enumerate(weakest) if abs(weight) >= 0.1
        ]
        raise DegenerateDataError(
            f"The readings do not determine the {model} model: the combination "
            f"{' '.join(involved)} (in standard errors of a full tumble) is not determined "
            f"(the directions seen give {eigenvalues[0]:.2g} of a full tumble's information "
            f"about it, against {strongest:.3g} along the best-seen combination; they cover "
            f"{coverage:.0%} of the sphere). Turns about two axes only, or readings from one "
            "side of the sphere only, leave such a combination free: tumble the sensor so "
            "that every axis points up, down and sideways at some time."
        )
    return condition, ratio


def _result(
    model: str,
    parameters: NDArray[np.float64],
    sums: RefinementSums,
    target: float,
    field: float | None,
    unit: str,
    sensor_name: str | None,
    converged: bool,
    iterations: int,
    time_ordered: bool,
    current_name: str | None = None,
    current_note: str | None = None,
) -> Intrinsic:
    n_model = _MODEL_PARAMETERS[model]
    n_parameters = parameters.size  # the model's, then k1 k2 k3 with a current
    if not (np.all(np.isfinite(parameters)) and np.isfinite(sums.cost)):
        raise FitError("The refinement diverged to non-finite parameters: no calibration.")
    offset, matrix = parameters[:3].copy(), intrinsic_matrix(model, parameters[3:n_model])
    eigenvalues = np.linalg.eigvalsh(matrix)
    if not eigenvalues[0] > 0.0:
        raise FitError(
            "The refinement ended on a matrix that is not positive definite (eigenvalues "
            f"{', '.join(f'{value:.3g}' for value in eigenvalues)}): no calibration."
        )
    coverage = float(np.count_nonzero(sums.hits)) / COVERAGE_CELLS
    condition, ratio = _excitation(model, parameters, sums, target, coverage)
    axis_ratio = float(eigenvalues[-1] / eigenvalues[0])
    if axis_ratio > MAX_AXIS_RATIO:
        raise FitError(
            f"The fit is unbounded: its ellipsoid's axes differ by a factor {axis_ratio:.3g} "
            f"(more than {MAX_AXIS_RATIO:g}), beyond any sensor; the readings do not constrain "
            "the ellipsoid's extent along some direction."
        )
    notes = [] if current_note is None else [current_note]
    if ratio < WEAK_EXCITATION_RATIO:
        notes.append(
            f"Weak excitation: some combination of the parameters gets only {1 / condition:.2g} "
            "of the information of the best-seen one, and is poorly determined; tumble the "
            "sensor so that every axis points up, down and sideways."
        )
    if coverage < POOR_COVERAGE:
        notes.append(
            f"Poor coverage: the calibrated readings point into {coverage:.0%} of the sphere of "
            f"directions (below {POOR_COVERAGE:.0%}); the far side of the ellipsoid is "
            "extrapolated. Tumble the sensor through more orientations."
        )
    if not converged:
        notes.append(
            f"The refinement did not converge in {iterations} iterations: the readings may not "
            "follow the model (a field that changed, iron that moved with the sensor)."
        )
    dof = sums.count - n_parameters  # >= 1: _require_count
    covariance = sums.cost / dof * inverse_scaled(sums.normal)
    long_run = _long_run(sums, covariance, time_ordered)
    if long_run.covariance is not None:
        covariance = long_run.covariance
    for note in notes:
        warnings.warn(note, CalibrationWarning, stacklevel=3)
    mean_residual = sums.residual_sum / sums.weight
    mean_magnitude = target + mean_residual
    variance_magnitude = max(sums.cost / sums.weight - mean_residual**2, 0.0)
    return Intrinsic(
        matrix=matrix,
        offset=offset,
        model=model,
        field=None if field is None else target,
        n_samples=sums.count,
        residual_rms=float(np.sqrt(sums.cost / sums.weight)),
        covariance=covariance,
        degrees_of_freedom=dof,
        condition_number=condition,
        magnitude_spread=float(np.sqrt(variance_magnitude) / mean_magnitude),
        coverage=coverage,
        converged=converged,
        iterations=iterations,
        unit=unit,
        sensor_name=sensor_name,
        warnings=tuple(notes),
        covariance_kind=long_run.kind,
        effective_samples=long_run.effective_samples,
        **_current_fields(parameters, n_model, sums, current_name),
    )


def _current_fields(
    parameters: NDArray[np.float64], n_model: int, sums: RefinementSums, name: str | None
) -> dict[str, Any]:
    """The interference's fields of the result: none without a current."""
    if name is None:
        return {}
    return {
        "interference": parameters[n_model : n_model + 3].copy(),
        "current_name": name,
        "current_peak": sums.current_peak,
    }


def _long_run(
    sums: RefinementSums, independent: NDArray[np.float64], time_ordered: bool
) -> LongRun:
    """The jackknife over batches of the parameters from the last pass's blocks, and the choice.

    ``independent`` is :math:`C_0`, ``(p, p)``. Each batch is left out by one Gauss-Newton step
    from the solution, :math:`(N - N_b)^{-1} (g_b - s_b g)` (the module's notes).
    """
    if not time_ordered:
        return LongRun(UNORDERED, None, float(sums.count), 0)
    blocks = sums.blocks
    batches = blocks.grouped(blocks.batches(BATCHES))
    if batches.count < MIN_BATCHES:
        return LongRun(FEW_BATCHES, None, float(sums.count), batches.count)
    try:
        deltas = newton_deltas(
            sums.normal, batches.normal, batches.gradient, batches.weight / sums.weight
        )
    except np.linalg.LinAlgError:  # a batch that alone determines some parameter
        return LongRun(INDEPENDENT, None, float(sums.count), 0)
    return choose(independent, jackknife_covariance(deltas), batches.count, sums.count)
