"""A robust fit and what it made of each sample (:mod:`magalign.estimators.robust`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from magalign.calibration._text import summary_of
from magalign.calibration.alignment import Alignment
from magalign.calibration.intrinsic import Intrinsic

__all__ = ["RobustFit"]

ResultT = TypeVar("ResultT", Alignment, Intrinsic)


@dataclass(frozen=True, eq=False)
class RobustFit(Generic[ResultT]):
    """A robust fit, the weight it gave each sample, and the samples it set aside.

    Attributes
    ----------
    result : Alignment or Intrinsic
        The fit at the final weights (its covariance is that of the weighted fit; its
        ``loss`` and ``n_outliers`` record how it was made).
    weights : numpy.ndarray or None
        Final weight of each sample, ``(N,)``, in [0, 1] (times any weights given). None where
        the fit streamed its rows from a source that is not held in memory (a file): the
        weights are then a function of each row, not a stored array.
    outliers : numpy.ndarray or None
        Samples judged outliers (normalised residual above
        :data:`~magalign.estimators.robust.OUTLIER_DISTANCE`), boolean ``(N,)``; None as for
        :attr:`weights`. :attr:`n_outliers` counts them in every case.
    loss : str
        The robust loss, ``"huber"`` or ``"tukey"``.
    iterations : int
        Reweighted passes made.
    converged : bool
        Whether the weights settled before the iteration limit.
    n_outliers : int
        How many samples were judged outliers.
    """

    result: ResultT
    weights: NDArray[np.float64] | None
    outliers: NDArray[np.bool_] | None
    loss: str
    iterations: int
    converged: bool
    n_outliers: int

    def __repr__(self) -> str:
        state = "converged" if self.converged else "not converged"
        return (
            f"<RobustFit {self.loss}: {self.n_outliers} outliers, {self.iterations} passes "
            f"({state}); {self.result!r}>"
        )

    def summary(self) -> str:
        """The fit's summary, as ``magalign fit --robust`` prints it, and its passes."""
        return f"{summary_of(self.result)}\n  {self.iterations} reweighted passes"

    @property
    def warnings(self) -> tuple[str, ...]:
        """The fit's warnings (those of the final weighted fit and of the reweighting)."""
        return self.result.warnings
