r"""Sufficient statistics of the alignment fits: the reductions of DESIGN.md §2.

Every estimator reads its data once, chunk by chunk, into a fixed-size statistic; statistics of
two chunks merge by :meth:`merge` (or ``+``); the estimator then solves a small system. In-memory
arrays (:func:`accumulate`), chunked files and distributed collections all go through the same
``from_chunk`` and ``merge``; only the loop over chunks differs. Memory does not grow with the
number of samples.

:class:`LinearMoments` serves direct least squares of every model. With the regressor
:math:`x = s` (linear) or :math:`x = [s, 1]` (affine) and the response :math:`r` (reference),
the sum of squares at coefficients :math:`C` (shape ``(3, k)``) is

.. math::

    S(C) = \sum_i w_i (r_i - C x_i)(r_i - C x_i)^T .

Written as the normal equations alone (:math:`\sum w x x^T`, :math:`\sum w r x^T`,
:math:`\sum w r r^T`), :math:`S` is the small difference of numbers of order
:math:`N B^2`, which loses about eight digits in a 50,000 nT field. The statistic therefore keeps
the residuals about an *anchor* :math:`C_0` close to the solution,
:math:`e_i = r_i - C_0 x_i`, and the exact identity, with :math:`\Delta = C - C_0`,

.. math::

    S(C) = E - \Delta P - P^T \Delta^T + \Delta G \Delta^T,
    \quad G = \sum w x x^T,\; P = \sum w x e^T,\; E = \sum w e e^T,

in which every term is small where the model fits. Two statistics merge by moving both to a
common anchor (the same identity, :math:`P' = P - G \Delta^T`) and adding; this is the
regression analogue of Chan, Golub and LeVeque's pairwise update of the variance [1]_.

A chunk of any length is read in blocks of :data:`BLOCK_ROWS` rows through one small work
buffer, so memory does not grow with the chunk either. Each block is copied into the buffer as
columns (one contiguous column per component of :math:`s` and of :math:`e`, the residuals formed
there in place) and a single matrix product of those columns with themselves adds the block to
:math:`G`, :math:`P` and :math:`E` at once: BLAS is several times faster on a few long columns
than on many short ``(3,)`` rows.

:class:`QuadraticMoments` holds the normal equations of the paper's estimator (Eq. 7-8), the
regression of each squared reference component on the six quadratic products of the sensor's
components (Eq. 6).

References
----------
.. [1] T. F. Chan, G. H. Golub, R. J. LeVeque, "Algorithms for computing the sample variance:
   analysis and recommendations", The American Statistician 37(3), 1983.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol, Self, TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas

__all__ = [
    "BLOCK_ROWS",
    "DEFAULT_CHUNK_ROWS",
    "AlignmentMoments",
    "LinearMoments",
    "QuadraticMoments",
    "accumulate",
    "reduce_chunks",
]

# Rows per pass of from_chunk: a block of both inputs and its work buffer (about 0.8 MiB) stay
# in the processor's L2 cache between the few passes over them, and the Python overhead per
# block (a handful of calls) stays small beside the work. Larger blocks fall out of cache.
BLOCK_ROWS = 8_192
# Rows per from_chunk call of accumulate(). Chunks are views and from_chunk reads them block by
# block, so a chunk costs no memory; a large one saves the Python work of building and merging a
# statistic per chunk, which at one block per chunk adds about a third to the time.
DEFAULT_CHUNK_ROWS = 1 << 20


def solve_normal_equations(gram: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray:
    """Solve ``gram @ x = rhs`` for a symmetric positive semi-definite ``gram``.

    The columns are scaled to a unit diagonal first (the affine regressor mixes nT with a
    dimensionless 1), and a singular system gets its minimum-norm least-squares solution, which
    still satisfies the normal equations.
    """
    diagonal = np.diag(gram).copy()
    scale = np.where(diagonal > 0.0, 1.0 / np.sqrt(np.where(diagonal > 0.0, diagonal, 1.0)), 0.0)
    scaled = gram * scale[:, None] * scale[None, :]
    try:
        solution = np.linalg.solve(scaled, rhs * scale[:, None])
    except np.linalg.LinAlgError:
        solution = np.linalg.lstsq(scaled, rhs * scale[:, None], rcond=None)[0]
    return solution * scale[:, None]


class Statistic(Protocol):
    """What :func:`accumulate` needs of a sufficient statistic."""

    def merge(self, other: Self) -> Self:
        """Statistic of the union of both chunks."""
        ...

    def hints(self) -> dict[str, Any]:
        """Keyword arguments for ``from_chunk`` of later chunks (where to centre, say)."""
        ...


# --- Blocks as columns -------------------------------------------------------------------------
#
# BLAS is slow on products of skinny (m, 3) arrays of rows (even viewed as (m/2, 6) rows), and
# numpy cannot write residuals next to a copy of the sensor rows without slow strided loops.
# Each block is therefore copied into a work buffer as *columns*: the buffer is a C-ordered
# (k, m) array, i.e. the Fortran-ordered (m, k) matrix Z whose k columns are contiguous. On Z,
# scipy's Fortran BLAS forms the residuals in place (one dgemm with beta = 1, rounded like
# ``r - C0 @ x``) and ZᵀZ, every cross product of the block at once (one more dgemm). The two
# transposing copies are the passes that read the inputs from memory. (numpy's own ``Zᵀ @ Z``
# would call syrk, which is slower here than dgemm.)


def _gemm(
    alpha: float,
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    beta: float,
    c: NDArray[np.float64],
    *,
    trans_a: int = 0,
) -> None:
    """``c ← alpha · op(a) @ b + beta · c`` in place, for Fortran-ordered float64 arrays."""
    result = blas.dgemm(alpha, a, b, beta, c, trans_a=trans_a, overwrite_c=1)
    if result is not c:  # f2py works on a copy of an array it cannot use as is; never expected
        c[...] = result


class _Columns:
    """One block of ``n`` rows held as the columns of a Fortran-ordered ``(n, k)`` matrix.

    ``rows`` is the C-ordered ``(k, n)`` view (row ``i`` is column ``i``, contiguous) and
    ``matrix`` the ``(n, k)`` view that BLAS reads; both share ``buffer``'s first ``k n``
    entries.
    """

    __slots__ = ("matrix", "n", "rows")

    def __init__(self, buffer: NDArray[np.float64], k: int, n: int) -> None:
        self.n = n
        self.rows = buffer[: k * n].reshape(k, n)
        self.matrix = self.rows.T


class _LinearBlock(_Columns):
    """The columns ``z = [1, s, e]`` (affine) or ``[s, e]`` of one block, and their views.

    The views are made once per buffer layout (the first block and a short last one), not for
    every block: the Python time per block is a few percent of its arithmetic.
    """

    __slots__ = ("left", "products", "reference", "regressors", "residuals", "sensor", "weighted")

    def __init__(
        self,
        buffer: NDArray[np.float64],
        weighted_buffer: NDArray[np.float64] | None,
        first: int,
        n: int,
    ) -> None:
        k = first + 3
        super().__init__(buffer, k + 3, n)
        if first:
            self.rows[0] = 1.0  # the constant regressor
        self.sensor, self.reference = self.rows[first:k], self.rows[k:]  # rows to copy into
        self.regressors, self.residuals = self.matrix[:, :k], self.matrix[:, k:]
        self.products = self.matrix[:, first:]  # [s, e]: the right factor of Σ w z [s, e]ᵀ
        # w z, the left factor when weighted (filled per block), else z itself.
        self.weighted = None if weighted_buffer is None else _Columns(weighted_buffer, k + 3, n)
        self.left = self.matrix if self.weighted is None else self.weighted.matrix

    def weigh(self, weights: NDArray[np.float64]) -> None:
        """Fill the weighted columns ``w z`` from the columns as they are now."""
        np.multiply(self.rows, weights, out=self.weighted.rows)


def _row_blocks(m: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of the blocks of ``BLOCK_ROWS`` rows that cover ``m`` rows."""
    return [(start, min(start + BLOCK_ROWS, m)) for start in range(0, m, BLOCK_ROWS)]


def shift_anchor(
    gram: NDArray[np.float64],
    residual_regressor: NDArray[np.float64],
    residual: NDArray[np.float64],
    delta: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(P', E')`` about the anchor ``C0 + delta`` from ``(G, P, E)`` about ``C0``.

    With ``e' = e - delta @ x``: ``P' = P - G deltaᵀ`` and
    ``E' = E - delta P - Pᵀ deltaᵀ + delta G deltaᵀ`` (exact).
    """
    p = residual_regressor
    moved = residual - delta @ p - p.T @ delta.T + delta @ gram @ delta.T
    return p - gram @ delta.T, 0.5 * (moved + moved.T)


# A block whose residuals about the anchor have a mean square this many times that of the data
# before it met an anchor that does not fit it (the first rows did not determine the solution:
# a stationary start, a turn about one axis, zero weights). Summed as they are, such residuals
# would cost digits when the statistic is moved to the solution; instead the anchor is moved to
# the solution so far and the block's residuals corrected before they are squared. Noise that
# merely grows (a motor switched on) stays far below this ratio.
POOR_ANCHOR_RATIO = 1e4
# Residual mean squares below this fraction of the field's mean square count as exact data.
_EXACT_RESIDUAL_FRACTION = 1e-20


def _residual_level(residual: NDArray[np.float64], weight: float) -> float:
    """Mean square residual per sample, ``trace(E) / Σ w``, nT²."""
    return float(np.trace(residual)) / weight


def _rebase_sums(
    sums: NDArray[np.float64], first: int, weight: float, delta: NDArray[np.float64]
) -> None:
    """Move the sums of :func:`_linear_sums` to residuals about ``C0 + delta``, in place."""
    k = first + 3
    gram, residual_regressor = _regression_blocks(sums, first, weight)
    residual_regressor, residual = shift_anchor(gram, residual_regressor, sums[k:, 3:], delta)
    sums[first:k, 3:] = residual_regressor[:3]
    sums[k:, :3] = residual_regressor[:3].T
    if first:
        sums[0, 3:] = residual_regressor[3]
    sums[k:, 3:] = residual


def _linear_sums(
    reference: NDArray[np.float64],
    sensor: NDArray[np.float64],
    weights: NDArray[np.float64] | None,
    intercept: bool,
    anchor: NDArray[np.float64] | None,
    residual_level: float | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], int, float]:
    """Cross products of ``z = [1, s, e]`` (affine) or ``[s, e]`` over all rows, and the anchor.

    Returns ``(sums, anchor, count, weight)``: ``sums`` is ``Σ w z [s, e]ᵀ``, shape
    ``(k + 3, 6)`` with ``k`` regressors (its first row holds ``Σ w s`` and ``Σ w e`` in the
    affine case), taken about ``anchor``. Without an anchor, the least-squares solution of the
    first block with weight is the anchor. A block that the anchor does not fit (see
    :data:`POOR_ANCHOR_RATIO`, judged against ``residual_level`` or the blocks before it) moves
    the anchor to the solution of all rows so far.
    """
    m = sensor.shape[0]
    first = 1 if intercept else 0  # the constant regressor's column, before s
    k = first + 3
    size = (first + 6) * min(m, BLOCK_ROWS)
    buffer = np.empty(size)
    weighted_buffer = None if weights is None else np.empty(size)
    sums = np.zeros((first + 6, 6), order="F")
    block_sums = np.zeros_like(sums)
    flat_block_sums = block_sums.reshape(-1, order="F")  # a view: block_sums is F-ordered
    traces = np.zeros((2, sums.size))  # selectors of the diagonals of E and of Σ w s sᵀ
    rows = sums.shape[0]
    for index in range(3):
        traces[0, (3 + index) * rows + k + index] = 1.0  # E[index, index] at (k + i, 3 + i)
        traces[1, index * rows + first + index] = 1.0  # Σ w s sᵀ at (first + i, i)
    residual_trace = 0.0
    count, weight = 0, 0.0
    coefficients = None if anchor is None else _residual_map(anchor, first)
    block = None
    block_weights = None
    for start, stop in _row_blocks(m):
        if weights is not None:
            block_weights = weights[start:stop]
            block_weight = float(np.sum(block_weights))
        else:
            block_weight = float(stop - start)
        if not block_weight > 0.0:
            continue  # adds nothing, and must not choose the anchor
        if block is None or block.n != stop - start:  # the first block, and a short last one
            block = _LinearBlock(buffer, weighted_buffer, first, stop - start)
        np.copyto(block.sensor, sensor[start:stop].T)
        np.copyto(block.reference, reference[start:stop].T)  # becomes e = r - C0 x in place
        if coefficients is None:
            # No anchor given: the least-squares solution of this first block, from its own
            # normal equations (the columns still hold r).
            if block_weights is not None:
                block.weigh(block_weights)
            _gemm(1.0, block.left, block.products, 0.0, block_sums, trans_a=1)
            gram, cross = _regression_blocks(block_sums, first, block_weight)
            anchor = solve_normal_equations(gram, cross).T
            coefficients = _residual_map(anchor, first)
        _gemm(-1.0, block.regressors, coefficients, 1.0, block.residuals)
        _block_products(block, block_weights, block_sums)
        # trace(E) and trace(Σ w s sᵀ) of the block in one small product (np.trace thrice per
        # block cost a tenth of the whole fit).
        block_trace, field_trace = traces @ flat_block_sums
        level = residual_trace / weight if weight > 0.0 else residual_level
        if level is not None and (
            block_trace
            > POOR_ANCHOR_RATIO * level * block_weight + _EXACT_RESIDUAL_FRACTION * field_trace
        ):
            # Move the anchor to the solution of everything so far, this block included, and
            # correct this block's residuals before they are squared: e ← e - Δ x.
            total_gram, total_regressor = _regression_blocks(
                sums + block_sums, first, weight + block_weight
            )
            delta = solve_normal_equations(total_gram, total_regressor).T
            _rebase_sums(sums, first, weight, delta)
            anchor = anchor + delta
            coefficients = _residual_map(anchor, first)
            _gemm(-1.0, block.regressors, _residual_map(delta, first), 1.0, block.residuals)
            _block_products(block, block_weights, block_sums)
            residual_trace = float(np.trace(sums[k:, 3:]))
            block_trace = traces[0] @ flat_block_sums
        sums += block_sums
        residual_trace += block_trace
        weight += block_weight
        count += stop - start if block_weights is None else int(np.count_nonzero(block_weights))
    if anchor is None:  # no rows with weight at all
        anchor = np.zeros((3, k))
    return sums, np.asarray(anchor, dtype=np.float64), count, weight


def _block_products(
    block: _LinearBlock, weights: NDArray[np.float64] | None, out: NDArray[np.float64]
) -> None:
    """``out ← Σ w z [s, e]ᵀ`` over one block whose columns hold ``[1, s, e]`` or ``[s, e]``."""
    if weights is not None:
        block.weigh(weights)
    _gemm(1.0, block.left, block.products, 0.0, out, trans_a=1)


def _residual_map(anchor: NDArray[np.float64], first: int) -> NDArray[np.float64]:
    """``C0ᵀ`` with its rows in the order of the columns ``[1, s]`` or ``[s]``; Fortran order."""
    anchor = np.asarray(anchor, dtype=np.float64)
    coefficients = np.empty((first + 3, 3), order="F")
    coefficients[first:] = anchor[:, :3].T
    if first:
        coefficients[0] = anchor[:, 3]
    return coefficients


def _regression_blocks(
    sums: NDArray[np.float64], first: int, weight: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(Σ w x xᵀ, Σ w x yᵀ)`` with ``x = [s, 1]`` or ``s`` from the sums of ``[1, s, y]``.

    ``sums`` is ``Σ w z [s, y]ᵀ`` as built by :func:`_linear_sums` (``y`` is ``r`` or ``e``).
    """
    k = first + 3
    gram = np.empty((k, k))
    block = sums[first:k, :3]
    gram[:3, :3] = 0.5 * (block + block.T)
    cross = np.empty((k, 3))
    cross[:3] = sums[first:k, 3:]
    if first:
        gram[:3, 3] = gram[3, :3] = sums[0, :3]
        gram[3, 3] = weight
        cross[3] = sums[0, 3:]
    return gram, cross


@dataclass(frozen=True, eq=False)
class LinearMoments:
    """Sufficient statistics of ``reference ≈ C @ x`` with ``x = sensor`` or ``[sensor, 1]``.

    Attributes
    ----------
    intercept : bool
        Whether the regressor carries a constant 1 (the affine model's offset).
    count : int
        Samples with a positive weight.
    weight : float
        Sum of the weights (``count`` when unweighted).
    gram : numpy.ndarray
        ``G = Σ w x xᵀ``, shape ``(k, k)`` with ``k = 3`` or ``4``; nT² (and nT, 1).
    anchor : numpy.ndarray
        ``C0``, shape ``(3, k)``: the coefficients the residuals below are taken about.
    residual : numpy.ndarray
        ``E = Σ w e eᵀ`` with ``e = reference - C0 @ x``, shape ``(3, 3)``, nT².
    residual_regressor : numpy.ndarray
        ``P = Σ w x eᵀ``, shape ``(k, 3)``.
    """

    intercept: bool
    count: int
    weight: float
    gram: NDArray[np.float64]
    anchor: NDArray[np.float64]
    residual: NDArray[np.float64]
    residual_regressor: NDArray[np.float64]

    @classmethod
    def from_chunk(
        cls,
        reference: NDArray[np.float64],
        sensor: NDArray[np.float64],
        weights: NDArray[np.float64] | None = None,
        *,
        intercept: bool,
        anchor: NDArray[np.float64] | None = None,
        residual_level: float | None = None,
    ) -> LinearMoments:
        """Statistic of one chunk of validated ``(m, 3)`` arrays and optional ``(m,)`` weights.

        Parameters
        ----------
        reference, sensor : numpy.ndarray
            Float64 arrays of shape ``(m, 3)``, nT, of any length and memory layout: they are
            read block by block and never copied whole.
        weights : numpy.ndarray, optional
            Non-negative weights, shape ``(m,)``.
        intercept : bool
            Regress on ``[sensor, 1]`` (affine) instead of ``sensor``.
        anchor : numpy.ndarray, optional
            Coefficients ``(3, k)`` to take the residuals about, usually the solution of an
            earlier chunk (see :meth:`hints`). Without it the least-squares solution of the
            chunk's first block (of :data:`BLOCK_ROWS` rows: the whole of a shorter chunk) is
            found first, which costs one more product over that block only. A block that the
            anchor does not fit moves it (see :data:`POOR_ANCHOR_RATIO`).
        residual_level : float, optional
            Mean square residual per sample about ``anchor`` of the data it came from, nT²:
            what the chunk's first block is judged against.
        """
        reference = np.asarray(reference, dtype=np.float64)
        sensor = np.asarray(sensor, dtype=np.float64)
        sums, anchor, count, weight = _linear_sums(
            reference, sensor, weights, intercept, anchor, residual_level
        )
        first = 1 if intercept else 0
        gram, residual_regressor = _regression_blocks(sums, first, weight)
        residual = sums[first + 3 :, 3:]
        return cls(
            intercept,
            count,
            weight,
            gram,
            anchor,
            0.5 * (residual + residual.T),
            residual_regressor,
        )

    def is_finite(self) -> bool:
        """Whether every moment is finite (false after a NaN or inf in the data)."""
        return all(
            bool(np.isfinite(value).all())
            for value in (self.gram, self.anchor, self.residual, self.residual_regressor)
        )

    def hints(self) -> dict[str, Any]:
        """Keyword arguments for later chunks: share this anchor, so that merging is a sum.

        Also the mean square residual about it, against which a later chunk judges whether the
        anchor fits its data. Empty while the statistic does not determine a solution (no
        weight yet, or fewer samples than regressors).
        """
        if not (self.weight > 0.0 and self.count > self.gram.shape[0]):
            return {}
        return {
            "anchor": self.anchor,
            "residual_level": _residual_level(self.residual, self.weight),
        }

    def rebased(self, anchor: NDArray[np.float64]) -> LinearMoments:
        """The same statistic with its residuals taken about another ``anchor`` ``(3, k)``."""
        residual_regressor, residual = shift_anchor(
            self.gram, self.residual_regressor, self.residual, anchor - self.anchor
        )
        return LinearMoments(
            self.intercept,
            self.count,
            self.weight,
            self.gram,
            anchor,
            residual,
            residual_regressor,
        )

    def merge(self, other: LinearMoments) -> LinearMoments:
        """Statistic of both chunks together: a sum, once both share one anchor.

        Statistics about different anchors are both moved to the solution of the two together
        first: moving residuals *towards* the solution keeps every sum small, while moving one
        statistic to the other's anchor could take it far from its data and lose digits.
        """
        if other.intercept != self.intercept:
            raise ValueError("Cannot merge moments of regressions with and without an intercept.")
        first, second = self, other
        if not (other.anchor is self.anchor or np.array_equal(other.anchor, self.anchor)):
            gram = self.gram + other.gram
            cross = self.cross + other.cross
            target = solve_normal_equations(gram, cross.T).T
            first, second = self.rebased(target), other.rebased(target)
        return LinearMoments(
            self.intercept,
            self.count + other.count,
            self.weight + other.weight,
            first.gram + second.gram,
            first.anchor,
            first.residual + second.residual,
            first.residual_regressor + second.residual_regressor,
        )

    __add__ = merge

    @property
    def cross(self) -> NDArray[np.float64]:
        """``Σ w reference xᵀ``, shape ``(3, k)``."""
        return self.anchor @ self.gram + self.residual_regressor.T

    def solution(self) -> NDArray[np.float64]:
        """Least-squares coefficients ``C``, shape ``(3, k)``: solve ``C G = Σ w r xᵀ``."""
        return self.anchor + solve_normal_equations(self.gram, self.residual_regressor).T

    def residual_at(self, coefficients: NDArray[np.float64]) -> NDArray[np.float64]:
        """``S(C) = Σ w (r - C x)(r - C x)ᵀ`` for any coefficients ``(3, k)``, in nT²."""
        return self.rebased(np.asarray(coefficients, dtype=np.float64)).residual


@dataclass(frozen=True, eq=False)
class QuadraticMoments:
    """Normal equations of the paper's estimator (Eq. 7-8), for all three rows at once.

    Attributes
    ----------
    count : int
        Samples with a positive weight.
    gram : numpy.ndarray
        ``G₁G₁ᵀ = Σ w b bᵀ`` of the products ``b`` of Eq. 6, shape ``(6, 6)``, nT⁴.
    cross : numpy.ndarray
        ``G₁y = Σ w b yᵀ`` with ``y`` the squared reference components, shape ``(6, 3)``, nT⁴.
    third : numpy.ndarray
        ``Σ w b_j b_l b_m``, shape ``(6, 6, 6)``, nT⁶: the third moments of the products, which
        give the first-order covariance of the estimate (:func:`magalign.paper.covariance`).
    """

    count: int
    gram: NDArray[np.float64]
    cross: NDArray[np.float64]
    third: NDArray[np.float64]

    @classmethod
    def from_chunk(
        cls,
        reference: NDArray[np.float64],
        sensor: NDArray[np.float64],
        weights: NDArray[np.float64] | None = None,
    ) -> QuadraticMoments:
        """Statistic of one chunk of validated ``(m, 3)`` arrays and optional ``(m,)`` weights."""
        reference = np.asarray(reference, dtype=np.float64)
        sensor = np.asarray(sensor, dtype=np.float64)
        m = sensor.shape[0]
        weighted = weights is not None
        rows = min(m, BLOCK_ROWS)
        sensor_buffer = np.empty(3 * rows)
        # Columns b = (B2x², B2y², B2z², B2x·B2y, B2x·B2z, B2y·B2z) of Eq. 6, then y = r².
        buffer = np.empty(9 * rows)
        weighted_buffer = np.empty(6 * rows) if weighted else buffer
        normal = np.zeros((6, 9), order="F")  # [Σ w b bᵀ, Σ w b yᵀ]
        third = np.zeros((6, 6, 6))
        count = 0 if weighted else m
        columns = sensor_columns = weighted_columns = None
        for start, stop in _row_blocks(m):
            if columns is None or columns.n != stop - start:
                columns = _Columns(buffer, 9, stop - start)
                sensor_columns = _Columns(sensor_buffer, 3, stop - start)
                weighted_columns = _Columns(weighted_buffer, 6, stop - start)
            s, b = sensor_columns.rows, columns.rows
            np.copyto(s, sensor[start:stop].T)
            np.multiply(s, s, out=b[:3])
            np.multiply(s[0], s[1:], out=b[3:5])
            np.multiply(s[1], s[2], out=b[5])
            block_reference = reference[start:stop].T
            np.multiply(block_reference, block_reference, out=b[6:])
            left = columns.matrix[:, :6]
            if weighted:
                block_weights = weights[start:stop]
                count += int(np.count_nonzero(block_weights > 0.0))
                np.multiply(b[:6], block_weights, out=weighted_columns.rows)
                left = weighted_columns.matrix
            _gemm(1.0, left, columns.matrix, 1.0, normal, trans_a=1)
            products = b[:6]
            weighted_products = weighted_columns.rows if weighted else products
            for index in range(6):
                third[index] += (weighted_products * products[index]) @ products.T
        gram = normal[:, :6]
        return cls(count, 0.5 * (gram + gram.T), np.ascontiguousarray(normal[:, 6:]), third)

    def is_finite(self) -> bool:
        """Whether every moment is finite."""
        return bool(
            np.isfinite(self.gram).all()
            and np.isfinite(self.cross).all()
            and np.isfinite(self.third).all()
        )

    def merge(self, other: QuadraticMoments) -> QuadraticMoments:
        """Statistic of both chunks together."""
        return QuadraticMoments(
            self.count + other.count,
            self.gram + other.gram,
            self.cross + other.cross,
            self.third + other.third,
        )

    __add__ = merge


@dataclass(frozen=True, eq=False)
class AlignmentMoments:
    """Everything one alignment fit needs: the linear moments, and the paper's where asked.

    Attributes
    ----------
    linear : LinearMoments
        Moments of ``reference ≈ C @ x``; they also give the residuals of any estimate.
    quadratic : QuadraticMoments or None
        Normal equations of the paper's method (Eq. 8), for ``method="quadratic"``.
    """

    linear: LinearMoments
    quadratic: QuadraticMoments | None

    @classmethod
    def from_chunk(
        cls,
        reference: NDArray[np.float64],
        sensor: NDArray[np.float64],
        weights: NDArray[np.float64] | None = None,
        *,
        intercept: bool,
        quadratic: bool,
        anchor: NDArray[np.float64] | None = None,
        residual_level: float | None = None,
    ) -> AlignmentMoments:
        """Statistic of one chunk (options as for :meth:`LinearMoments.from_chunk`)."""
        return cls(
            LinearMoments.from_chunk(
                reference,
                sensor,
                weights,
                intercept=intercept,
                anchor=anchor,
                residual_level=residual_level,
            ),
            QuadraticMoments.from_chunk(reference, sensor, weights) if quadratic else None,
        )

    def merge(self, other: AlignmentMoments) -> AlignmentMoments:
        """Statistic of both chunks together."""
        if (self.quadratic is None) != (other.quadratic is None):
            raise ValueError("Cannot merge moments gathered for different methods.")
        quadratic = None if self.quadratic is None else self.quadratic.merge(other.quadratic)
        return AlignmentMoments(self.linear.merge(other.linear), quadratic)

    __add__ = merge

    def is_finite(self) -> bool:
        """Whether every moment is finite (false after a NaN or inf in the data)."""
        return self.linear.is_finite() and (self.quadratic is None or self.quadratic.is_finite())

    def hints(self) -> dict[str, Any]:
        """Keyword arguments for later chunks (see :meth:`LinearMoments.hints`)."""
        return self.linear.hints()


StatisticT = TypeVar("StatisticT", bound=Statistic)


def reduce_chunks(
    from_chunk: Callable[..., StatisticT],
    chunks: Iterable[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]],
) -> StatisticT | None:
    """Reduce ``(reference, sensor, weights)`` chunks with ``from_chunk`` and ``merge``.

    The running total's :meth:`Statistic.hints` (for the alignment moments, the anchor to take
    residuals about) are passed to ``from_chunk`` for every later chunk, and taken anew whenever
    the total's anchor moves. Files, arrays and distributed collections differ only in how they
    produce the chunks.

    Parameters
    ----------
    from_chunk : callable
        ``from_chunk(reference, sensor, weights, **hints)`` returning the statistic of a chunk.
    chunks : iterable of tuple
        ``(reference, sensor, weights)`` with ``(m, 3)`` arrays in one unit and ``(m,)``
        weights or None.

    Returns
    -------
    Statistic or None
        The merged statistic, or None for no chunks at all.
    """
    total: StatisticT | None = None
    hints: dict[str, Any] = {}
    for reference, sensor, weights in chunks:
        part = from_chunk(reference, sensor, weights, **hints)
        total = part if total is None else total.merge(part)
        latest = total.hints()
        if latest.get("anchor") is not hints.get("anchor"):
            hints = latest  # the anchor moved (or exists now): later chunks share the new one
    return total


def accumulate(
    from_chunk: Callable[..., StatisticT],
    reference: NDArray[np.float64],
    sensor: NDArray[np.float64],
    weights: NDArray[np.float64] | None = None,
    *,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
) -> StatisticT:
    """Reduce in-memory arrays chunk by chunk with ``from_chunk`` and ``merge``.

    The chunks are views; see :func:`reduce_chunks` for how they are combined.

    Parameters
    ----------
    from_chunk : callable
        ``from_chunk(reference, sensor, weights, **hints)`` returning the statistic of a chunk.
    reference, sensor : numpy.ndarray
        Validated arrays of shape ``(N, 3)``, nT.
    weights : numpy.ndarray, optional
        Validated ``(N,)`` non-negative weights.
    chunk_rows : int, optional
        Rows per chunk; ``from_chunk`` reads each in blocks of :data:`BLOCK_ROWS` rows.

    Returns
    -------
    Statistic
        The merged statistic of all ``N`` rows.
    """
    starts = range(0, max(sensor.shape[0], 1), chunk_rows)
    chunks = (
        (
            reference[start : start + chunk_rows],
            sensor[start : start + chunk_rows],
            None if weights is None else weights[start : start + chunk_rows],
        )
        for start in starts
    )
    return reduce_chunks(from_chunk, chunks)
