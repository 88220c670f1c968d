"""The statistic of an alignment fit: linear moments, the sensors' noise, the paper's moments.

:class:`AlignmentMoments` is what one pass of an alignment fit gathers, part by part:

- ``linear`` (:class:`~magalign.reductions.linear.LinearMoments`): the moments every model and
  method is solved from, and the residuals of any estimate;
- ``noise`` (:class:`~magalign.reductions.noise.DifferenceNoise`, gathered unless asked not
  to): each sensor's own white-noise variance per axis, from the differences of consecutive
  rows, for the noise ratio of ``method="tls"`` and for judging a fit's residual against the
  noise. Its public attributes: ``reference_variance`` and ``sensor_variance`` (``(3,)``,
  the data's unit squared), ``reference_sigma`` and ``sensor_sigma`` (RMS over the axes, the
  data's unit), ``count`` (differences used), ``measurable`` (whether they measure noise:
  rows in time order, white noise) with ``reason`` where not, and ``noise_ratio``;
- ``quadratic`` (:class:`~magalign.reductions.quadratic.QuadraticMoments`): the normal
  equations of the paper's method, for ``method="quadratic"`` only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.linear import LinearMoments
from magalign.reductions.noise import DifferenceNoise
from magalign.reductions.quadratic import QuadraticMoments

__all__ = ["AlignmentMoments"]


@dataclass(frozen=True, eq=False)
class AlignmentMoments:
    """Everything one alignment fit needs: the linear moments, the noise, the paper's moments.

    Attributes
    ----------
    linear : LinearMoments
        Moments of ``reference ≈ C @ x``; they also give the residuals of any estimate.
    quadratic : QuadraticMoments or None
        Normal equations of the paper's method (Eq. 8), for ``method="quadratic"``.
    noise : DifferenceNoise or None
        Both sensors' white noise from differences of consecutive rows (module notes); None
        where not gathered.
    """

    linear: LinearMoments
    quadratic: QuadraticMoments | None
    noise: DifferenceNoise | None = None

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
        noise: bool = True,
        current: NDArray[np.float64] | None = None,
    ) -> AlignmentMoments:
        """Statistic of one chunk (options as for :meth:`LinearMoments.from_chunk`).

        ``noise`` gathers :attr:`noise` from the chunk's rows, taken to be in time order;
        ``current`` ``(m,)`` adds the current as a regressor of the linear moments only.
        """
        return cls(
            LinearMoments.from_chunk(
                reference,
                sensor,
                weights,
                intercept=intercept,
                anchor=anchor,
                residual_level=residual_level,
                current=current,
            ),
            QuadraticMoments.from_chunk(reference, sensor, weights) if quadratic else None,
            DifferenceNoise.from_chunk(reference, sensor, weights) if noise else None,
        )

    def merge(self, other: AlignmentMoments) -> AlignmentMoments:
        """Statistic of both chunks together."""
        if (self.quadratic is None) != (other.quadratic is None) or (self.noise is None) != (
            other.noise is None
        ):
            raise ValueError("Cannot merge moments gathered for different methods.")
        quadratic = None
        if self.quadratic is not None and other.quadratic is not None:
            quadratic = self.quadratic.merge(other.quadratic)
        noise = None
        if self.noise is not None and other.noise is not None:
            noise = self.noise.merge(other.noise)
        return AlignmentMoments(self.linear.merge(other.linear), quadratic, noise)

    __add__ = merge

    def is_finite(self) -> bool:
        """Whether every moment is finite (false after a NaN or inf in the data)."""
        return (
            self.linear.is_finite()
            and (self.quadratic is None or self.quadratic.is_finite())
            and (self.noise is None or self.noise.is_finite())
        )

    def hints(self, previous: Mapping[str, Any]) -> Mapping[str, Any]:
        """Keyword arguments for later chunks (see :meth:`LinearMoments.hints`)."""
        return self.linear.hints(previous)
