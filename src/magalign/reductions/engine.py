"""The one chunk loop: every estimator's pass over its data (DESIGN.md §2).

A pass reads a :class:`~magalign.reductions.sources.ChunkSource` chunk by chunk into a
fixed-size sufficient statistic: each chunk gives its own (``from_chunk``), and statistics of
two chunks merge by ``merge``. The estimator then solves a small system, or asks for another
pass. Files, in-memory arrays and distributed collections differ only in the source; memory
does not grow with the number of samples. A distributed source reduces each of its partitions
by this loop where it lives and merges the statistics in a tree
(:mod:`magalign.reductions.partitioned`).

Some statistics take *hints* from the total so far into the next chunk (the linear moments'
anchor, so that merging is a sum): :meth:`Statistic.hints`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, Self, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.sources import DEFAULT_CHUNK_ROWS, ArraySource, Chunk, ChunkSource

__all__ = ["Joint", "NoHints", "Statistic", "accumulate", "reduce"]


class Statistic(Protocol):
    """What the loop needs of a sufficient statistic."""

    def merge(self, other: Self) -> Self:
        """Statistic of the union of both chunks."""
        ...

    def hints(self, previous: Mapping[str, Any]) -> Mapping[str, Any]:
        """Keyword arguments for ``from_chunk`` of later chunks.

        ``previous`` are those in use; a statistic whose hints have not changed returns it
        (the same object), so that later chunks keep sharing them.
        """
        ...


class NoHints:
    """Mixin of the statistics that need nothing from the total so far."""

    def hints(self, previous: Mapping[str, Any]) -> Mapping[str, Any]:
        """No hints: ``{}``."""
        return {}


StatisticT = TypeVar("StatisticT", bound=Statistic)


def reduce(
    from_chunk: Callable[..., StatisticT],
    source: ChunkSource | Iterable[Any],
    *,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
) -> StatisticT | None:
    """One pass over ``source``: every chunk's statistic, merged.

    Parameters
    ----------
    from_chunk : callable
        ``from_chunk(chunk, **hints)``: the statistic of one :class:`Chunk`; the hints are
        those of the total so far (:meth:`Statistic.hints`), none for the first chunk.
    source : ChunkSource or iterable
        The rows. A source is asked for a new pass; an iterable (of chunks, or of windows or
        anything ``from_chunk`` takes) is consumed. A source with a ``map_reduce`` method (a
        :class:`~magalign.reductions.partitioned.PartitionedSource`, such as a Dask
        collection's) is handed the pass: its partitions are reduced where they live, each by
        this same loop, and their statistics merged in row order.
    chunk_rows : int, optional
        Rows per chunk asked of a source.

    Returns
    -------
    Statistic or None
        The merged statistic, or None where the pass yielded no chunk at all.
    """
    if hasattr(source, "map_reduce"):
        # A partitioned source (a cluster's) reduces its partitions where they live and
        # merges their statistics in a tree (magalign.reductions.partitioned).
        return cast("StatisticT | None", source.map_reduce(from_chunk, chunk_rows))
    chunks = source.chunks(chunk_rows) if hasattr(source, "chunks") else source
    total: StatisticT | None = None
    hints: Mapping[str, Any] = {}
    for chunk in chunks:
        part = from_chunk(chunk, **hints)
        total = part if total is None else total.merge(part)
        hints = total.hints(hints)
    return total


@dataclass(frozen=True, eq=False)
class Joint(NoHints):
    """Several statistics of the same pass, merged part by part.

    Attributes
    ----------
    parts : tuple
        The statistics. Their hints are not passed on: use it for statistics without any, or
        reduce such statistics in passes of their own.
    """

    parts: tuple[Any, ...]

    def merge(self, other: Joint) -> Joint:
        """Part by part."""
        return Joint(tuple(a.merge(b) for a, b in zip(self.parts, other.parts, strict=True)))


def accumulate(
    from_chunk: Callable[..., StatisticT],
    reference: NDArray[np.float64],
    sensor: NDArray[np.float64],
    weights: NDArray[np.float64] | None = None,
    *,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
) -> StatisticT:
    """Reduce a reference and a sensor held in memory with a ``from_chunk`` of three arrays.

    A convenience of :func:`reduce` for the alignment statistics, whose ``from_chunk`` takes
    ``(reference, sensor, weights, **hints)``
    (:func:`magalign.estimators.alignment.alignment_moments`).

    Parameters
    ----------
    from_chunk : callable
        ``from_chunk(reference, sensor, weights, **hints)``.
    reference, sensor : numpy.ndarray
        Validated arrays of shape ``(N, 3)``.
    weights : numpy.ndarray, optional
        Validated ``(N,)`` non-negative weights.
    chunk_rows : int, optional
        Rows per chunk.

    Returns
    -------
    Statistic
        The merged statistic of all ``N`` rows.
    """
    source = ArraySource({"reference": reference, "sensor": sensor}, weights)

    def of_chunk(chunk: Chunk, **hints: Any) -> StatisticT:
        return from_chunk(chunk["reference"], chunk["sensor"], chunk.weights, **hints)

    # An array source yields at least one chunk, so the total is never None.
    return cast(StatisticT, reduce(of_chunk, source, chunk_rows=chunk_rows))
