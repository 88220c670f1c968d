"""Sources whose partitions are reduced where they live: the tree of a distributed pass.

A source held by a cluster (:class:`magalign.reductions.dask.DaskSource`) is cut into
*partitions*, consecutive runs of rows, each on some worker. Pulling every row to one process
to run :func:`magalign.reductions.engine.reduce` would defeat the cluster; instead such a source
has one more method, ``map_reduce(from_chunk, chunk_rows)`` (:class:`PartitionedSource`):

1. each partition is reduced to its statistic by the same chunk loop as any other source
   (:func:`reduce_partition`), on the worker that holds it, with hints passed from chunk to
   chunk inside the partition but never across partitions (they run at the same time);
2. the statistics of the partitions are merged in a balanced binary tree
   (:func:`merge_tree`), left before right at every node, so that statistics that keep
   something in row order (the per-block sums of the long-run covariance,
   :class:`~magalign.reductions.batches.RegressionBlocks`) see the rows in order, and the
   statistics about different anchors are rebased where they meet, as in any merge.

:func:`magalign.reductions.engine.reduce` hands a pass to ``map_reduce`` wherever a source has
one, so that every estimator runs on a cluster without knowing it; a
:class:`~magalign.reductions.sources.DerivedSource` of such a source has ``map_reduce`` too, its
functions composed into the per-partition work. Nothing here imports a distributed package:
whether a value is a lazy collection is told by duck typing (:func:`is_lazy`).

A partition with no rows gives no statistic (None), which the tree skips; a pass whose every
partition is empty gives None, as :func:`~magalign.reductions.engine.reduce` does for a source
that yields no chunk.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.engine import Statistic, reduce
from magalign.reductions.sources import Chunk

__all__ = [
    "PartitionedSource",
    "is_lazy",
    "merge_pair",
    "merge_tree",
    "partition_chunks",
    "reduce_partition",
]

StatisticT = TypeVar("StatisticT", bound=Statistic)


class PartitionedSource(Protocol):
    """A source of chunks whose passes can also be reduced partition by partition, in place.

    Attributes
    ----------
    names : tuple of str
        The names of the arrays in every chunk.
    """

    names: tuple[str, ...]

    def chunks(self, chunk_rows: int) -> Iterator[Chunk]:
        """One pass over the rows, in order, read into this process (module notes)."""
        ...

    def map_reduce(
        self, from_chunk: Callable[..., StatisticT], chunk_rows: int
    ) -> StatisticT | None:
        """One pass reduced where the partitions live: their statistics, merged in row order."""
        ...


def is_lazy(value: object) -> bool:
    """Whether ``value`` is a lazy (Dask) collection, told without importing Dask.

    Every Dask collection (array, data frame, series, delayed) implements the collection
    protocol's ``__dask_graph__``; numpy arrays, lists and pandas objects do not, and an
    object that implements it without a graph (an xarray of numpy values) answers None.
    """
    graph = getattr(value, "__dask_graph__", None)
    return callable(graph) and graph() is not None


def partition_chunks(
    arrays: Mapping[str, NDArray[np.float64]],
    weights: NDArray[np.float64] | None,
    start: int,
    chunk_rows: int,
) -> Iterator[Chunk]:
    """The chunks of one partition of rows ``[start, start + rows)``: views, cut on the grid.

    Chunks end at the multiples of ``chunk_rows`` counted from the source's first row (the
    grid of :class:`~magalign.reductions.sources.ArraySource`), so that a partition that starts
    and ends on the grid gives exactly the chunks of the same rows held in memory. A partition
    of no rows gives no chunk.

    Parameters
    ----------
    arrays : mapping of str to numpy.ndarray
        The partition's float64 arrays, row for row.
    weights : numpy.ndarray or None
        The partition's weights.
    start : int
        The index of the partition's first row among the source's rows.
    chunk_rows : int
        Rows per chunk of the grid.

    Yields
    ------
    Chunk
    """
    rows = len(next(iter(arrays.values()))) if arrays else 0
    offset = 0
    while offset < rows:
        position = start + offset
        stop = min(rows, offset + chunk_rows - position % chunk_rows)
        yield Chunk(
            {name: values[offset:stop] for name, values in arrays.items()},
            None if weights is None else weights[offset:stop],
            position,
        )
        offset = stop


def reduce_partition(
    from_chunk: Callable[..., StatisticT],
    arrays: Mapping[str, NDArray[np.float64]],
    weights: NDArray[np.float64] | None,
    start: int,
    chunk_rows: int,
) -> StatisticT | None:
    """One partition's statistic: the one chunk loop over its chunks (:func:`partition_chunks`).

    The hints pass from chunk to chunk inside the partition, none come from other partitions.
    None for a partition of no rows. This is the work done on the worker that holds the rows.
    """
    return reduce(from_chunk, partition_chunks(arrays, weights, start, chunk_rows))


def merge_pair(left: StatisticT | None, right: StatisticT | None) -> StatisticT | None:
    """``left.merge(right)``, left first; a missing statistic (None) is skipped."""
    if left is None:
        return right
    if right is None:
        return left
    return left.merge(right)


def merge_tree(parts: Sequence[Any], merge: Callable[[Any, Any], Any] = merge_pair) -> Any:
    """Merge ``parts`` (in row order) in a balanced binary tree, left before right at each node.

    ``parts`` may be statistics or lazy values standing for them: ``merge(left, right)`` is
    called ``len(parts) - 1`` times, on neighbours only, so that any statistic whose merge keeps
    row order (left before right) gets the rows in order. The depth is
    ``ceil(log2(len(parts)))``. None for no parts.
    """
    level = list(parts)
    if not level:
        return None
    while len(level) > 1:
        paired = [merge(level[i], level[i + 1]) for i in range(0, len(level) - 1, 2)]
        if len(level) % 2:
            paired.append(level[-1])
        level = paired
    return level[0]
