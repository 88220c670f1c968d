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
  65,536 counts, whatever the number of values. Each pass is a reduction (histograms add,
  kept keys join), so that over a source (:func:`source_median`) it runs where the rows are,
  on a cluster's partitions too.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign._linalg import symmetric
from magalign.reductions.engine import NoHints, reduce
from magalign.reductions.sources import Chunk, ChunkSource

__all__ = [
    "ResidualMoments",
    "median",
    "order_statistics",
    "select",
    "source_median",
    "source_order_statistics",
]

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


@dataclass(frozen=True, eq=False)
class _Digits(NoHints):
    """What one pass of the selection gathers: digit histograms, and the keys of small buckets.

    ``histograms`` holds one histogram of 65,536 counts per target being counted (the top
    digit's, on the first pass); ``kept`` the matching keys of each target whose bucket is
    kept, as arrays in the order met. Both merge by addition (concatenation), so that a pass
    is a reduction like any other.
    """

    histograms: tuple[NDArray[np.int64], ...]
    kept: tuple[tuple[NDArray[np.uint64], ...], ...]

    def merge(self, other: _Digits) -> _Digits:
        """Counts added, keys joined."""
        return _Digits(
            tuple(a + b for a, b in zip(self.histograms, other.histograms, strict=True)),
            tuple(a + b for a, b in zip(self.kept, other.kept, strict=True)),
        )


@dataclass(frozen=True)
class _DigitPass:
    """One pass's work on an array of values: histograms of the digits asked, keys kept.

    ``top``: the histogram of every value's top digit (the first pass). ``counted``: the
    ``(prefix, bits)`` of each target whose next digit is counted among the values that share
    its prefix; ``kept``: those whose matching keys are kept whole.
    """

    top: bool
    counted: tuple[tuple[int, int], ...]
    kept: tuple[tuple[int, int], ...]

    def __call__(self, array: NDArray[np.float64]) -> _Digits:
        keys = _keys(np.asarray(array, dtype=np.float64).ravel())
        histograms = []
        if self.top:
            digits = (keys >> np.uint64(64 - _DIGIT_BITS)).astype(np.int64)
            histograms.append(np.bincount(digits, minlength=_DIGITS))
        for prefix, bits in self.counted:
            selected = _matching(keys, prefix, bits)
            shift = np.uint64(64 - bits - _DIGIT_BITS)
            digits = ((selected >> shift) & np.uint64(_DIGITS - 1)).astype(np.int64)
            histograms.append(np.bincount(digits, minlength=_DIGITS))
        kept = tuple((_matching(keys, prefix, bits),) for prefix, bits in self.kept)
        return _Digits(tuple(histograms), kept)


Pass = Callable[[Callable[[NDArray[np.float64]], _Digits]], "_Digits | None"]
"""``one_pass(of_values)``: ``of_values`` of every array of values of one pass, merged (None
for a pass without any array)."""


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
    return select(lambda of_values: reduce(of_values, values()), ranks)


def source_order_statistics(
    source: ChunkSource,
    values_of: Callable[[Chunk], NDArray[np.float64]],
    ranks: Callable[[int], Sequence[int]],
    *,
    chunk_rows: int,
) -> list[float]:
    """:func:`order_statistics` of ``values_of(chunk)`` over every chunk of a source.

    Every pass is a :func:`~magalign.reductions.engine.reduce` over the source, so that a
    partitioned source (a cluster's) selects where its rows live: only histograms and the
    keys of one small bucket travel. ``values_of`` must then pickle.
    """
    return select(
        lambda of_values: reduce(_OfChunk(of_values, values_of), source, chunk_rows=chunk_rows),
        ranks,
    )


def source_median(
    source: ChunkSource, values_of: Callable[[Chunk], NDArray[np.float64]], *, chunk_rows: int
) -> float:
    """:func:`median` of ``values_of(chunk)`` over every chunk of a source (2 to 5 passes)."""
    low, high = source_order_statistics(
        source, values_of, lambda count: [(count - 1) // 2, count // 2], chunk_rows=chunk_rows
    )
    return low if low == high else 0.5 * (low + high)


@dataclass(frozen=True)
class _OfChunk:
    """A pass's work on the values of one chunk."""

    of_values: Callable[[NDArray[np.float64]], _Digits]
    values_of: Callable[[Chunk], NDArray[np.float64]]

    def __call__(self, chunk: Chunk) -> _Digits:
        return self.of_values(self.values_of(chunk))


def select(one_pass: Pass, ranks: Callable[[int], Sequence[int]]) -> list[float]:
    """The radix selection of the module notes, each pass made by ``one_pass`` (:data:`Pass`).

    Parameters
    ----------
    one_pass : callable
        ``one_pass(of_values)``: every array of values of one pass given to ``of_values``, the
        results merged; the same values at every call.
    ranks : callable
        As for :func:`order_statistics`.

    Returns
    -------
    list of float
        The value of each rank, in the order of ``ranks(count)``.
    """
    # The first pass: the top digit of every value, which also counts them.
    first = one_pass(_DigitPass(True, (), ()))
    top = np.zeros(_DIGITS, dtype=np.int64) if first is None else first.histograms[0]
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
        digits = one_pass(
            _DigitPass(
                False,
                tuple((target["prefix"], target["bits"]) for target in count_next),
                tuple((target["prefix"], target["bits"]) for target in keep),
            )
        )
        if digits is None:
            raise ValueError("A pass of the values yielded none; the values must not change.")
        for target, store in zip(keep, digits.kept, strict=True):
            ordered = np.sort(np.concatenate(store))
            target["found"] = _value(int(ordered[target["rank"]]))
        for target, histogram in zip(count_next, digits.histograms, strict=True):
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


def _matching(keys: NDArray[np.uint64], prefix: int, bits: int) -> NDArray[np.uint64]:
    """The keys that share a target's prefix (its first ``bits`` bits)."""
    shift = np.uint64(64 - bits)
    return np.asarray(keys[(keys >> shift) == np.uint64(prefix)], dtype=np.uint64)


def median(values: Callable[[], Iterable[NDArray[np.float64]]]) -> float:
    """:func:`numpy.median` of all values of a pass, exactly (module notes): 2 to 5 passes."""
    low, high = order_statistics(values, lambda count: [(count - 1) // 2, count // 2])
    return low if low == high else 0.5 * (low + high)
