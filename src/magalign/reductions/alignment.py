"""The statistic of an alignment fit: linear moments, and the paper's quadratic ones where asked."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.linear import LinearMoments
from magalign.reductions.quadratic import QuadraticMoments

__all__ = ["AlignmentMoments"]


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
        quadratic = None
        if self.quadratic is not None and other.quadratic is not None:
            quadratic = self.quadratic.merge(other.quadratic)
        return AlignmentMoments(self.linear.merge(other.linear), quadratic)

    __add__ = merge

    def is_finite(self) -> bool:
        """Whether every moment is finite (false after a NaN or inf in the data)."""
        return self.linear.is_finite() and (self.quadratic is None or self.quadratic.is_finite())

    def hints(self, previous: Mapping[str, Any]) -> Mapping[str, Any]:
        """Keyword arguments for later chunks (see :meth:`LinearMoments.hints`)."""
        return self.linear.hints(previous)
