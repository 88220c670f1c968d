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

:class:`QuadraticMoments` holds the normal equations of the paper's estimator (Eq. 7-8), the
regression of each squared reference component on the six quadratic products of the sensor's
components (Eq. 6).

References
----------
.. [1] T. F. Chan, G. H. Golub, R. J. LeVeque, "Algorithms for computing the sample variance:
   analysis and recommendations", The American Statistician 37(3), 1983.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, Self, TypeVar

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "DEFAULT_CHUNK_ROWS",
    "AlignmentMoments",
    "LinearMoments",
    "QuadraticMoments",
    "accumulate",
]

# 8,192 rows of the two (N, 3) inputs and the residuals are 0.6 MiB: a chunk stays in the
# processor's cache between the passes over it, and the Python overhead per chunk stays small.
DEFAULT_CHUNK_ROWS = 8_192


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


# Products of skinny (m, 3) arrays run several times faster in BLAS when two consecutive rows
# are viewed as one row of six: (m/2, 6) blocks whose diagonal 3x3 blocks add up to the result.


def cross_products(left: NDArray[np.float64], right: NDArray[np.float64]) -> NDArray:
    """``Σ left_i right_iᵀ = leftᵀ @ right`` for C-contiguous ``(m, 3)`` arrays; ``(3, 3)``."""
    head = left.shape[0] - left.shape[0] % 2
    blocks = left[:head].reshape(-1, 6).T @ right[:head].reshape(-1, 6)
    total = blocks[:3, :3] + blocks[3:, 3:]  # even rows plus odd rows
    if head < left.shape[0]:
        total += np.outer(left[-1], right[-1])
    return total


def residuals_about(
    reference: NDArray[np.float64], sensor: NDArray[np.float64], anchor: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``reference - sensor @ anchor[:, :3].T - anchor[:, 3]`` for ``(m, 3)`` arrays."""
    head = sensor.shape[0] - sensor.shape[0] % 2
    # Block-diagonal [[Aᵀ, 0], [0, Aᵀ]] maps both rows of a (m/2, 6) block at once.
    block_map = np.zeros((6, 6))
    block_map[:3, :3] = block_map[3:, 3:] = anchor[:, :3].T
    residuals = np.empty_like(reference)
    np.matmul(sensor[:head].reshape(-1, 6), block_map, out=residuals[:head].reshape(-1, 6))
    if head < sensor.shape[0]:
        residuals[-1] = anchor[:, :3] @ sensor[-1]
    np.subtract(reference, residuals, out=residuals)
    if anchor.shape[1] == 4:
        # Broadcasting over six contiguous columns is several times faster than over three.
        pairs = residuals[:head].reshape(-1, 6)
        np.subtract(pairs, np.tile(anchor[:, 3], 2), out=pairs)
        if head < sensor.shape[0]:
            residuals[-1] -= anchor[:, 3]
    return residuals


def _column_sums(values: NDArray[np.float64]) -> NDArray[np.float64]:
    # A matrix-vector product is much faster than ``sum(axis=0)`` on (m, 3) rows.
    return np.ones(values.shape[0]) @ values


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
    ) -> LinearMoments:
        """Statistic of one chunk of validated ``(m, 3)`` arrays and optional ``(m,)`` weights.

        Parameters
        ----------
        reference, sensor : numpy.ndarray
            C-contiguous float64 arrays of shape ``(m, 3)``, nT.
        weights : numpy.ndarray, optional
            Non-negative weights, shape ``(m,)``.
        intercept : bool
            Regress on ``[sensor, 1]`` (affine) instead of ``sensor``.
        anchor : numpy.ndarray, optional
            Coefficients ``(3, k)`` to take the residuals about, usually the solution of an
            earlier chunk (see :meth:`hints`). Without it the chunk's own least-squares
            solution is found first, which costs a second pass over the chunk.
        """
        reference = np.ascontiguousarray(reference)
        sensor = np.ascontiguousarray(sensor)
        m = sensor.shape[0]
        if weights is None:
            weighted_sensor, count, weight = sensor, m, float(m)
        else:
            weighted_sensor = sensor * weights[:, None]
            count, weight = int(np.count_nonzero(weights > 0.0)), float(weights.sum())
        k = 4 if intercept else 3
        gram = np.empty((k, k))
        gram[:3, :3] = cross_products(weighted_sensor, sensor)
        if intercept:
            gram[:3, 3] = gram[3, :3] = _column_sums(weighted_sensor)
            gram[3, 3] = weight
        if anchor is None:
            cross = np.empty((3, k))
            cross[:, :3] = cross_products(reference, weighted_sensor)
            if intercept:
                cross[:, 3] = _column_sums(reference) if weights is None else weights @ reference
            anchor = solve_normal_equations(gram, cross.T).T
        anchor = np.asarray(anchor, dtype=np.float64)
        residuals = residuals_about(reference, sensor, anchor)
        weighted_residuals = residuals if weights is None else residuals * weights[:, None]
        residual_regressor = np.empty((k, 3))
        residual_regressor[:3] = cross_products(sensor, weighted_residuals)
        if intercept:
            residual_regressor[3] = _column_sums(weighted_residuals)
        residual = cross_products(weighted_residuals, residuals)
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

    def hints(self) -> dict[str, NDArray[np.float64]]:
        """Keyword arguments for later chunks: share this anchor, so that merging is a sum."""
        return {"anchor": self.anchor}

    def rebased(self, anchor: NDArray[np.float64]) -> LinearMoments:
        """The same statistic with its residuals taken about another ``anchor`` ``(3, k)``."""
        delta = anchor - self.anchor
        p = self.residual_regressor
        residual = self.residual - delta @ p - p.T @ delta.T + delta @ self.gram @ delta.T
        return LinearMoments(
            self.intercept,
            self.count,
            self.weight,
            self.gram,
            anchor,
            0.5 * (residual + residual.T),
            p - self.gram @ delta.T,
        )

    def merge(self, other: LinearMoments) -> LinearMoments:
        """Statistic of both chunks together: a sum, once both share one anchor."""
        if other.intercept != self.intercept:
            raise ValueError("Cannot merge moments of regressions with and without an intercept.")
        shared = other.anchor is self.anchor or np.array_equal(other.anchor, self.anchor)
        moved = other if shared else other.rebased(self.anchor)
        return LinearMoments(
            self.intercept,
            self.count + other.count,
            self.weight + other.weight,
            self.gram + moved.gram,
            self.anchor,
            self.residual + moved.residual,
            self.residual_regressor + moved.residual_regressor,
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
    """

    count: int
    gram: NDArray[np.float64]
    cross: NDArray[np.float64]

    @staticmethod
    def products(sensor: NDArray[np.float64]) -> NDArray[np.float64]:
        """``b = (B2x², B2y², B2z², B2x·B2y, B2x·B2z, B2y·B2z)`` of Eq. 6, shape ``(m, 6)``."""
        x, y, z = sensor[:, 0], sensor[:, 1], sensor[:, 2]
        return np.stack([x * x, y * y, z * z, x * y, x * z, y * z], axis=1)

    @classmethod
    def from_chunk(
        cls,
        reference: NDArray[np.float64],
        sensor: NDArray[np.float64],
        weights: NDArray[np.float64] | None = None,
    ) -> QuadraticMoments:
        """Statistic of one chunk of validated ``(m, 3)`` arrays and optional ``(m,)`` weights."""
        b = cls.products(sensor)
        weighted = b if weights is None else b * weights[:, None]
        count = b.shape[0] if weights is None else int(np.count_nonzero(weights > 0.0))
        return cls(count, weighted.T @ b, weighted.T @ (reference * reference))

    def is_finite(self) -> bool:
        """Whether every moment is finite."""
        return bool(np.isfinite(self.gram).all() and np.isfinite(self.cross).all())

    def merge(self, other: QuadraticMoments) -> QuadraticMoments:
        """Statistic of both chunks together."""
        return QuadraticMoments(
            self.count + other.count, self.gram + other.gram, self.cross + other.cross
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
    ) -> AlignmentMoments:
        """Statistic of one chunk; ``anchor`` as for :meth:`LinearMoments.from_chunk`."""
        return cls(
            LinearMoments.from_chunk(
                reference, sensor, weights, intercept=intercept, anchor=anchor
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

    def hints(self) -> dict[str, NDArray[np.float64]]:
        """Keyword arguments for later chunks (see :meth:`LinearMoments.hints`)."""
        return self.linear.hints()


StatisticT = TypeVar("StatisticT", bound=Statistic)


def accumulate(
    from_chunk: Callable[..., StatisticT],
    reference: NDArray[np.float64],
    sensor: NDArray[np.float64],
    weights: NDArray[np.float64] | None = None,
    *,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
) -> StatisticT:
    """Reduce in-memory arrays chunk by chunk with ``from_chunk`` and ``merge``.

    The first chunk's statistic gives :meth:`Statistic.hints` (for the alignment moments, the
    anchor to take residuals about), passed to ``from_chunk`` for every later chunk.

    Parameters
    ----------
    from_chunk : callable
        ``from_chunk(reference, sensor, weights, **hints)`` returning the statistic of a chunk.
    reference, sensor : numpy.ndarray
        Validated arrays of shape ``(N, 3)``, nT.
    weights : numpy.ndarray, optional
        Validated ``(N,)`` non-negative weights.
    chunk_rows : int, optional
        Rows per chunk.

    Returns
    -------
    Statistic
        The merged statistic of all ``N`` rows.
    """

    def chunk(start: int, **hints: Any) -> StatisticT:
        stop = start + chunk_rows
        part_weights = None if weights is None else weights[start:stop]
        return from_chunk(reference[start:stop], sensor[start:stop], part_weights, **hints)

    total = chunk(0)
    hints = total.hints()
    for start in range(chunk_rows, sensor.shape[0], chunk_rows):
        total = total.merge(chunk(start, **hints))
    return total
