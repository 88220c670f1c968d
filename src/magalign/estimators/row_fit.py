r"""Nonlinear least squares over rows of 3-vector residuals, with a covariance that holds in time.

The estimators whose model is not one of the linear alignment's (a field in the Earth's frame
fitted with the alignment, a gyroscope's rotation, bias and delay) minimise

.. math::

    S(\theta) = \sum_t r_t(\theta)^T r_t(\theta), \qquad r_t \in \mathbb{R}^3 ,

by Gauss-Newton steps :math:`\delta = -A^{-1} \sum_t J_t^T r_t` with :math:`A = \sum_t J_t^T
J_t` and :math:`J_t = \partial r_t / \partial \theta` (3 × q), halved while they do not lower
:math:`S` [1]_. The covariance of :math:`\hat\theta` is the sandwich

.. math::

    C_0 = \frac{N}{N - q/3}\, A^{-1} \Big( \sum_t J_t^T r_t r_t^T J_t \Big) A^{-1}

for residuals independent from row to row (of any covariance, which may change along the
rows), and the delete-one-batch jackknife over :data:`~magalign.estimators.long_run.BATCHES`
consecutive batches where they are correlated in time, each batch's estimate one Newton step
from the full one (:func:`magalign.estimators.long_run.newton_deltas`); which one is reported
is decided from the data as for every other fit (:func:`magalign.estimators.long_run.choose`).

The rows are held in memory (their Jacobian is ``N × 3 × q`` numbers): these fits are made on
recordings of up to some millions of rows.

References
----------
.. [1] J. Nocedal, S. J. Wright, "Numerical Optimization", 2nd ed., Springer, 2006, §10.3.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import symmetric, unit_diagonal_scale
from magalign.estimators.long_run import (
    BATCHES,
    FEW_BATCHES,
    UNORDERED,
    LongRun,
    choose,
    jackknife_covariance,
    newton_deltas,
)

__all__ = ["RowFit", "RowModel", "fit_rows"]

RowModel = Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]]
"""``model(theta) -> (residuals (N, 3), jacobian (N, 3, q))``."""

# A step this small in units of its own standard error (sqrt(δᵀ A δ / σ²)) ends the iteration;
# so does one whose predicted fall of the sum is below this fraction of it: rounding then
# decides whether a trial is lower (measured: the sum of 3e5 squared residuals varies by 1e-11
# of itself between steps of 1e-7 standard errors), and the halvings would wander.
_STEP_IN_STDERRS = 1e-6
_RESOLVED = 1e-12
# A step that no halving makes lower the sum is rounding's where it is below this.
_STUCK_IN_STDERRS = 1e-2
_HALVINGS = 30


@dataclass(frozen=True, eq=False)
class RowFit:
    r"""The least-squares estimate of :func:`fit_rows` and how well it is known.

    Attributes
    ----------
    parameters : numpy.ndarray
        :math:`\hat\theta`, shape ``(q,)``.
    covariance : numpy.ndarray
        The reported covariance, ``(q, q)``: the jackknife's where :attr:`long_run` found the
        residuals correlated in time, else the independent sandwich :math:`C_0`.
    independent_covariance : numpy.ndarray
        :math:`C_0`, ``(q, q)``.
    long_run : LongRun
        Which covariance is reported, and the long-run factor measured.
    residuals : numpy.ndarray
        :math:`r_t(\hat\theta)`, ``(N, 3)``.
    information : numpy.ndarray
        :math:`A = \sum_t J_t^T J_t` at the estimate, ``(q, q)``.
    iterations : int
        Gauss-Newton steps taken (0 for a start at the minimum).
    converged : bool
        Whether the last step was below a millionth of its standard error.
    """

    parameters: NDArray[np.float64]
    covariance: NDArray[np.float64]
    independent_covariance: NDArray[np.float64]
    long_run: LongRun
    residuals: NDArray[np.float64]
    information: NDArray[np.float64]
    iterations: int
    converged: bool

    @property
    def residual_rms(self) -> NDArray[np.float64]:
        """RMS residual per component, ``(3,)``."""
        return np.asarray(np.sqrt(np.mean(np.square(self.residuals), axis=0)), dtype=np.float64)

    @property
    def stderr(self) -> NDArray[np.float64]:
        """Square roots of the reported covariance's diagonal, ``(q,)``."""
        return np.asarray(np.sqrt(np.clip(np.diag(self.covariance), 0.0, None)), np.float64)


def _normal_equations(
    residuals: NDArray[np.float64], jacobian: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    information = np.einsum("tai,taj->ij", jacobian, jacobian)
    gradient = np.einsum("tai,ta->i", jacobian, residuals)
    return np.asarray(information, np.float64), np.asarray(gradient, np.float64)


def _solve(information: NDArray[np.float64], vector: NDArray[np.float64]) -> NDArray[np.float64]:
    # Unit-diagonal scaling: parameters in rad, nT and samples differ by many decades.
    scale = unit_diagonal_scale(information)
    scaled = information * scale[:, None] * scale[None, :]
    return np.asarray(np.linalg.solve(scaled, vector * scale) * scale, dtype=np.float64)


def fit_rows(
    model: RowModel,
    initial: NDArray[np.float64],
    *,
    time_ordered: bool = True,
    max_iterations: int = 50,
    batches: int = BATCHES,
) -> RowFit:
    """Gauss-Newton least squares of 3-vector residuals, with the covariance of the module notes.

    Parameters
    ----------
    model : callable
        ``model(theta)`` returns the residuals ``(N, 3)`` and their Jacobian ``(N, 3, q)``
        with respect to ``theta``.
    initial : numpy.ndarray
        The starting estimate, ``(q,)``; close enough for Gauss-Newton to converge.
    time_ordered : bool, optional
        Whether the rows are in time order; if not, no jackknife over batches is tried.
    max_iterations : int, optional
        Steps before giving up (the result then has ``converged=False``).
    batches : int, optional
        Consecutive batches of the jackknife.

    Returns
    -------
    RowFit

    Raises
    ------
    numpy.linalg.LinAlgError
        If the information :math:`A` is singular (parameters the rows do not determine).
    """
    theta = np.asarray(initial, dtype=np.float64).copy()
    residuals, jacobian = model(theta)
    cost = float(np.sum(np.square(residuals)))
    count = residuals.shape[0]
    q = theta.size
    dof = max(3 * count - q, 1)
    converged = False
    iterations = 0
    for iterations in range(max_iterations):  # noqa: B007 (used after the loop)
        information, gradient = _normal_equations(residuals, jacobian)
        step = -_solve(information, gradient)
        variance = cost / dof
        decrease = float(step @ information @ step)  # Gauss-Newton's predicted fall of S
        size = np.sqrt(decrease / variance) if variance > 0 else 0.0
        # At the minimum (a start there takes no step): the step is negligible beside its
        # error, or the fall it promises is below what the sum of N squares resolves.
        if size < _STEP_IN_STDERRS or decrease < _RESOLVED * cost:
            converged = True
            break
        scale = 1.0
        for _ in range(_HALVINGS):
            trial = theta + scale * step
            trial_residuals, trial_jacobian = model(trial)
            trial_cost = float(np.sum(np.square(trial_residuals)))
            if np.isfinite(trial_cost) and trial_cost <= cost * (1.0 + 1e-15):
                break
            scale *= 0.5
        else:
            # No step lowers the sum: at its minimum to rounding where the step is a small
            # fraction of a standard error, else stuck.
            converged = size < _STUCK_IN_STDERRS
            break
        theta, residuals, jacobian, cost = trial, trial_residuals, trial_jacobian, trial_cost
    else:
        iterations = max_iterations
    information, _ = _normal_equations(residuals, jacobian)
    scores = np.einsum("tai,ta->ti", jacobian, residuals)
    inverse = np.linalg.inv(information)
    correction = count / max(count - q / 3.0, 1.0)
    independent = symmetric(correction * (inverse @ (scores.T @ scores) @ inverse))
    long_run = _long_run(information, jacobian, scores, independent, time_ordered, batches)
    covariance = independent if long_run.covariance is None else symmetric(long_run.covariance)
    return RowFit(
        parameters=theta,
        covariance=covariance,
        independent_covariance=independent,
        long_run=long_run,
        residuals=residuals,
        information=information,
        iterations=iterations,
        converged=converged,
    )


def _long_run(
    information: NDArray[np.float64],
    jacobian: NDArray[np.float64],
    scores: NDArray[np.float64],
    independent: NDArray[np.float64],
    time_ordered: bool,
    batches: int,
) -> LongRun:
    """The jackknife over consecutive batches, and whether it is the covariance to report."""
    count = scores.shape[0]
    if not time_ordered:
        return LongRun(UNORDERED, None, float(count), 0)
    if count < 2 * batches:
        return LongRun(FEW_BATCHES, None, float(count), 0)
    edges = np.linspace(0, count, batches + 1).round().astype(np.int64)
    batch_information = np.stack(
        [
            np.einsum("tai,taj->ij", jacobian[a:b], jacobian[a:b])
            for a, b in itertools.pairwise(edges)
        ]
    )
    batch_scores = np.add.reduceat(scores, edges[:-1], axis=0)
    shares = np.diff(edges) / count
    try:
        deltas = newton_deltas(information, batch_information, batch_scores, shares)
    except np.linalg.LinAlgError:
        return LongRun(FEW_BATCHES, None, float(count), batches)
    return choose(independent, jackknife_covariance(deltas), batches, count)
