r"""Statistics of residuals for the robust fits: their weighted covariance, and exact medians.

A robust fit (:mod:`magalign.estimators.robust`) normalises each sample's residual by the
scale of the clean majority: a covariance for vector residuals, a median absolute deviation
for scalar ones, then a median of the normalised squares. Both come from passes over the data:

- :class:`ResidualMoments`: :math:`\sum w`, :math:`\sum w^2`, :math:`\sum w e` and
  :math:`\sum w e e^T`, from which the weighted covariance follows exactly as
  :func:`numpy.cov` gives it with ``aweights``;
- :func:`order_statistics`: the values of given ranks among everything a pass yields, exactly,
  by radix selection on the bits of the floats: a histogram of the top 16 bits of every value,
  then of the next 16 within the bucket that holds the rank, and so on (at most four passes),
  or the bucket's own values once it holds few enough to keep. Memory is a histogram of
  65,536 counts, whatever the number of values.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import symmetric
from magalign.reductions.engine import NoHints

__all__ = ["ResidualMoments", "median", "order_statistics"]

_DIGIT_BITS = 16
_DIGITS = 1 << _DIGIT_BITS
# A bucket with at most this many values is kept whole on the next pass and sorted: 64k
# float64 (0.5 MiB), no more than the histogram itself.
_KEEP_VALUES = 1 << 16
_SIGN = np.uint64(1 << 63)


@dataclass(frozen=True, eq=False)
class ResidualMoments(NoHints):
    r"""Weighted sums of residuals :math:`e` (``(m, k)``) over the rows with positive weight.

    Attributes
    ----------
    count : int
        Rows with a positive weight.
    weight, weight_squared : float
        :math:`\sum w` and :math:`\sum w^2`.
    total : numpy.ndarray
        :math:`\sum w e`, shape ``(k,)``.
    outer : numpy.ndarray
        :math:`\sum w e e^T`, shape ``(k, k)``.
    """

    count: int
    weight: float
    weight_squared: float
    total: NDArray[np.float64]
    outer: NDArray[np.float64]

    @classmethod
    def from_residuals(
        cls, residuals: NDArray[np.float64], weights: NDArray[np.float64] | None
    ) -> ResidualMoments:
        """Sums of one chunk's residuals ``(m, k)`` (or ``(m,)``) with optional weights ``(m,)``."""
        residuals = residuals.reshape(len(residuals), -1)
        if weights is None:
            weights = np.ones(len(residuals))
        used = weights > 0.0
        e, w = residuals[used], weights[used]
        return cls(
            int(np.count_nonzero(used)),
            float(w.sum()),
            float(w @ w),
            w @ e,
            (e * w[:, None]).T @ e,
        )

    def merge(self, other: ResidualMoments) -> ResidualMoments:
        """Sums of both chunks."""
        return ResidualMoments(
            self.count + other.count,
            self.weight + other.weight,
            self.weight_squared + other.weight_squared,
            self.total + other.total,
            self.outer + other.outer,
        )

    def covariance(self) -> NDArray[np.float64]:
        """The weighted covariance about the weighted mean, as ``numpy.cov(aweights=w)``."""
        mean = self.total / self.weight
        spread = self.outer - np.outer(self.total, mean)
        return symmetric(spread / (self.weight - self.weight_squared / self.weight))


def _keys(values: NDArray[np.float64]) -> NDArray[np.uint64]:
    """Unsigned integers in the order of the floats: the sign bit flipped, negatives inverted."""
    bits = np.ascontiguousarray(values, dtype=np.float64).view(np.uint64)
    negative = (bits & _SIGN) != 0
    return np.where(negative, ~bits, bits | _SIGN)


def _value(key: int) -> float:
    """The float of a key of :func:`_keys`."""
    unsigned = np.uint64(key)
    bits = unsigned & ~_SIGN if unsigned & _SIGN else ~unsigned
    return float(np.array([bits], dtype=np.uint64).view(np.float64)[0])


def order_statistics(
    values: Callable[[], Iterable[NDArray[np.float64]]],
    ranks: Callable[[int], Sequence[int]],
) -> list[float]:
    """The values of given ranks among all values of a pass, exactly.

    Parameters
    ----------
    values : callable
        ``values()`` makes one pass: an iterable of 1-D float64 arrays (no NaN), the same
        values at every call.
    ranks : callable
        ``ranks(count)``: the 0-based ranks wanted (``0`` the smallest), given the number of
        values, which the first pass counts.

    Returns
    -------
    list of float
        The value of each rank, in the order of ``ranks(count)``.

    Raises
    ------
    ValueError
        If a pass yields no values, or a rank is not below their number.
    """
    # The first pass: the top digit of every value, which also counts them.
    top = np.zeros(_DIGITS, dtype=np.int64)
    for array in values():
        keys = _keys(np.asarray(array, dtype=np.float64).ravel())
        top += np.bincount(
            (keys >> np.uint64(64 - _DIGIT_BITS)).astype(np.int64), minlength=_DIGITS
        )
    count = int(top.sum())
    wanted = [int(rank) for rank in ranks(count)]
    if not all(0 <= rank < count for rank in wanted):
        raise ValueError(f"Ranks {wanted} are not all among the {count} values.")
    # Per rank: the key's bits found so far (prefix), how many, and its rank among the values
    # that share the prefix; "keep" once the prefix's bucket is small enough to hold.
    state: list[dict[str, Any]] = []
    for rank in wanted:
        target: dict[str, Any] = {"prefix": 0, "bits": 0, "rank": rank, "found": None}
        _descend(target, top)
        state.append(target)
    while any(target["found"] is None for target in state):
        pending = [target for target in state if target["found"] is None]
        keep = [target for target in pending if target["keep"]]
        count_next = [target for target in pending if not target["keep"]]
        histograms = [np.zeros(_DIGITS, dtype=np.int64) for _ in count_next]
        kept: list[list[NDArray[np.uint64]]] = [[] for _ in keep]
        for array in values():
            keys = _keys(np.asarray(array, dtype=np.float64).ravel())
            for target, histogram in zip(count_next, histograms, strict=True):
                selected = _matching(keys, target)
                shift = np.uint64(64 - target["bits"] - _DIGIT_BITS)
                digits = ((selected >> shift) & np.uint64(_DIGITS - 1)).astype(np.int64)
                histogram += np.bincount(digits, minlength=_DIGITS)
            for target, store in zip(keep, kept, strict=True):
                store.append(_matching(keys, target))
        for target, store in zip(keep, kept, strict=True):
            ordered = np.sort(np.concatenate(store))
            target["found"] = _value(int(ordered[target["rank"]]))
        for target, histogram in zip(count_next, histograms, strict=True):
            _descend(target, histogram)
    return [float(target["found"]) for target in state]


def _descend(target: dict[str, Any], histogram: NDArray[np.int64]) -> None:
    """Take the next digit of the target's key from the histogram of that digit."""
    cumulative = np.cumsum(histogram)
    digit = int(np.searchsorted(cumulative, target["rank"], side="right"))
    target["rank"] -= int(cumulative[digit - 1]) if digit else 0
    target["prefix"] = (target["prefix"] << _DIGIT_BITS) | digit
    target["bits"] += _DIGIT_BITS
    target["keep"] = bool(histogram[digit] <= _KEEP_VALUES)
    if target["bits"] == 64:
        target["found"] = _value(target["prefix"])


def _matching(keys: NDArray[np.uint64], target: dict[str, Any]) -> NDArray[np.uint64]:
    """The keys that share the target's prefix."""
    shift = np.uint64(64 - target["bits"])
    return np.asarray(keys[(keys >> shift) == np.uint64(target["prefix"])], dtype=np.uint64)


def median(values: Callable[[], Iterable[NDArray[np.float64]]]) -> float:
    """:func:`numpy.median` of all values of a pass, exactly (module notes): 2 to 5 passes."""
    low, high = order_statistics(values, lambda count: [(count - 1) // 2, count // 2])
    return low if low == high else 0.5 * (low + high)
