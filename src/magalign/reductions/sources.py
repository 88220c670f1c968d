"""Sources of chunks: where the rows of a recording come from, one pass at a time.

Every estimator reads its data through a :class:`ChunkSource`: an object whose
:meth:`~ChunkSource.chunks` yields the recording's rows in order, as :class:`Chunk` objects of
named arrays, each time it is called. One call is one pass; an estimator that needs several
(the intrinsic refinement, robust reweighting, the delay search) calls it again. In-memory
arrays (:class:`ArraySource`) and files (:class:`magalign.io.sources.FileSource`) are sources;
:class:`DerivedSource` turns one source into another chunk by chunk (calibrated readings,
weights from a robust loss) without holding more than a chunk.

:func:`windows` gives each chunk with a few rows of its neighbours, for estimators whose
per-row values depend on nearby rows (a spline through the samples, lagged products).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "DEFAULT_CHUNK_ROWS",
    "ArraySource",
    "Chunk",
    "ChunkSource",
    "DerivedSource",
    "DerivedStatistic",
    "Window",
    "windows",
]

# Rows per chunk unless told. Chunks of in-memory arrays are views, and every statistic reads
# a chunk in blocks of its own size (magalign.reductions._blocks), so a chunk costs no memory;
# a large one saves the Python work of building and merging a statistic per chunk, which at a
# few thousand rows per chunk adds about a third to the time of a fit.
DEFAULT_CHUNK_ROWS = 1 << 20


@dataclass(frozen=True, eq=False)
class Chunk:
    """Consecutive rows of a recording: named arrays, row for row, and their weights.

    Attributes
    ----------
    arrays : mapping of str to numpy.ndarray
        Float64 arrays of ``rows`` rows each: ``(rows, 3)`` for a sensor, ``(rows,)`` for a
        time column, in the unit of the source.
    weights : numpy.ndarray or None
        Non-negative weights ``(rows,)``; None for equal weights.
    start : int
        Index of the chunk's first row among the rows the source yields (0 for its first).
    """

    arrays: Mapping[str, NDArray[np.float64]]
    weights: NDArray[np.float64] | None = None
    start: int = 0
    rows: int = field(init=False)

    def __post_init__(self) -> None:
        lengths = {len(values) for values in self.arrays.values()}
        if len(lengths) > 1:
            raise ValueError(f"The arrays of a chunk differ in length: {sorted(lengths)}.")
        rows = lengths.pop() if lengths else 0
        if self.weights is not None and len(self.weights) != rows:
            raise ValueError(f"A chunk of {rows} rows has {len(self.weights)} weights.")
        object.__setattr__(self, "rows", rows)

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.arrays[name]

    @property
    def stop(self) -> int:
        """Index after the chunk's last row."""
        return self.start + self.rows


class ChunkSource(Protocol):
    """The rows of a recording, read in chunks, again at every call.

    Attributes
    ----------
    names : tuple of str
        The names of the arrays in every chunk.
    """

    names: tuple[str, ...]

    def chunks(self, chunk_rows: int) -> Iterator[Chunk]:
        """One pass over the rows, in order, in chunks of at most ``chunk_rows`` rows."""
        ...


class ArraySource:
    """In-memory arrays as a source: chunks are views, nothing is copied.

    Parameters
    ----------
    arrays : mapping of str to numpy.ndarray
        Validated float64 arrays of ``N`` rows each.
    weights : numpy.ndarray, optional
        Validated non-negative weights ``(N,)``.
    """

    def __init__(
        self,
        arrays: Mapping[str, NDArray[np.float64]],
        weights: NDArray[np.float64] | None = None,
    ) -> None:
        self.arrays = dict(arrays)
        self.weights = weights
        self.names = tuple(self.arrays)
        lengths = {len(values) for values in self.arrays.values()}
        if len(lengths) > 1:
            raise ValueError(f"The arrays of a source differ in length: {sorted(lengths)}.")
        self.rows = lengths.pop() if lengths else 0

    def chunks(self, chunk_rows: int) -> Iterator[Chunk]:
        """Views of ``chunk_rows`` rows; one (empty) chunk for no rows at all."""
        for start in range(0, max(self.rows, 1), chunk_rows):
            stop = start + chunk_rows
            yield Chunk(
                {name: values[start:stop] for name, values in self.arrays.items()},
                None if self.weights is None else self.weights[start:stop],
                start,
            )


class DerivedSource:
    """A source made from another, chunk by chunk: new arrays, new weights, or both.

    Where the source is partitioned (it has ``map_reduce``, as a Dask collection's
    :class:`~magalign.reductions.dask.DaskSource` does), so is the derived source: its
    ``arrays`` and ``weights`` functions are composed with each pass's ``from_chunk`` and run
    where the partitions live (:mod:`magalign.reductions.partitioned`); they must then pickle
    (closures do, through cloudpickle) and must not hold the source itself.

    Parameters
    ----------
    source : ChunkSource
        The rows to derive from; read once per pass of this source.
    arrays : callable, optional
        ``arrays(chunk) -> mapping of str to numpy.ndarray``: the derived chunk's arrays (of
        the same rows). Default: the source's.
    weights : callable, optional
        ``weights(chunk) -> numpy.ndarray or None``: the derived chunk's weights, from the
        source's chunk (its own weights included). Default: the source's.
    names : tuple of str, optional
        The names of the derived arrays (default: the source's).
    """

    # Set on the instance only where the source has it: ``hasattr`` tells a partitioned source.
    map_reduce: Callable[[Callable[..., Any], int], Any]

    def __init__(
        self,
        source: ChunkSource,
        *,
        arrays: Callable[[Chunk], Mapping[str, NDArray[np.float64]]] | None = None,
        weights: Callable[[Chunk], NDArray[np.float64] | None] | None = None,
        names: tuple[str, ...] | None = None,
    ) -> None:
        self.source = source
        self._arrays = arrays
        self._weights = weights
        self.names = source.names if names is None else names
        if hasattr(source, "map_reduce"):
            self.map_reduce = self._map_reduce

    def chunks(self, chunk_rows: int) -> Iterator[Chunk]:
        """The source's chunks, each mapped."""
        for chunk in self.source.chunks(chunk_rows):
            yield _derive(chunk, self._arrays, self._weights)

    def _map_reduce(self, from_chunk: Callable[..., Any], chunk_rows: int) -> Any:
        """The source's ``map_reduce`` of ``from_chunk`` composed with this source's mapping."""
        return self.source.map_reduce(  # type: ignore[attr-defined]
            DerivedStatistic(from_chunk, self._arrays, self._weights), chunk_rows
        )


def _derive(
    chunk: Chunk,
    arrays: Callable[[Chunk], Mapping[str, NDArray[np.float64]]] | None,
    weights: Callable[[Chunk], NDArray[np.float64] | None] | None,
) -> Chunk:
    return Chunk(
        chunk.arrays if arrays is None else arrays(chunk),
        chunk.weights if weights is None else weights(chunk),
        chunk.start,
    )


@dataclass(frozen=True, eq=False)
class DerivedStatistic:
    """``from_chunk`` of the derived chunk of a source's chunk: a derived pass's work.

    The object shipped to where a partition lives: it holds the pass's ``from_chunk`` and the
    derivation's functions, never the source.
    """

    from_chunk: Callable[..., Any]
    arrays: Callable[[Chunk], Mapping[str, NDArray[np.float64]]] | None
    weights: Callable[[Chunk], NDArray[np.float64] | None] | None

    def __call__(self, chunk: Chunk, **hints: Any) -> Any:
        """The statistic of the derived chunk."""
        return self.from_chunk(_derive(chunk, self.arrays, self.weights), **hints)


@dataclass(frozen=True, eq=False)
class Window:
    """A chunk with up to ``before`` rows of the rows before it and ``after`` of those after.

    Attributes
    ----------
    arrays : dict of str to numpy.ndarray
        The arrays over the rows ``[start - lead, stop + trail)`` of the source.
    core : slice
        Where the chunk's own rows lie in :attr:`arrays`: ``slice(lead, lead + rows)``.
    start, stop : int
        The chunk's own rows, as indices among the source's rows.
    last : bool
        Whether no rows follow the window (``trail`` may then be short).
    """

    arrays: dict[str, NDArray[np.float64]]
    core: slice
    start: int
    stop: int
    last: bool

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.arrays[name]


def windows(source: ChunkSource, chunk_rows: int, *, before: int, after: int) -> Iterator[Window]:
    """One pass over ``source``, each chunk with ``before`` rows before it and ``after`` after.

    Fewer where the recording starts or ends. Holds at most the rows of one window beyond
    those of the source's chunks.

    Parameters
    ----------
    source : ChunkSource
        The rows; its chunks' weights are not carried.
    chunk_rows : int
        Rows per chunk of ``source``.
    before, after : int
        Rows of context wanted on each side, >= 0.

    Yields
    ------
    Window
    """
    names = source.names
    pending: dict[str, NDArray[np.float64]] | None = None  # rows [pending_start, ...)
    pending_start = 0
    emitted = 0  # rows whose window has been yielded
    for chunk in source.chunks(chunk_rows):
        if chunk.rows == 0:
            continue
        if pending is None:
            pending = {name: chunk[name] for name in names}
            pending_start = chunk.start
        else:
            pending = {name: np.concatenate([pending[name], chunk[name]]) for name in names}
        available = pending_start + len(pending[names[0]])
        # Yield every chunk-sized run of rows that has ``after`` rows of context behind it.
        while available - after > emitted:
            stop = min(emitted + chunk_rows, available - after)
            yield _window(pending, pending_start, emitted, stop, before, after, last=False)
            emitted = stop
            pending, pending_start = _trim(pending, pending_start, emitted - before)
    if pending is None:
        return
    available = pending_start + len(pending[names[0]])
    while emitted < available:
        stop = min(emitted + chunk_rows, available)
        yield _window(pending, pending_start, emitted, stop, before, after, last=stop == available)
        emitted = stop


def _window(
    pending: dict[str, NDArray[np.float64]],
    pending_start: int,
    start: int,
    stop: int,
    before: int,
    after: int,
    *,
    last: bool,
) -> Window:
    first = max(start - before, pending_start)
    end = stop + after
    arrays = {
        name: values[first - pending_start : end - pending_start]
        for name, values in pending.items()
    }
    lead = start - first
    return Window(arrays, slice(lead, lead + stop - start), start, stop, last)


def _trim(
    pending: dict[str, NDArray[np.float64]], pending_start: int, keep_from: int
) -> tuple[dict[str, NDArray[np.float64]], int]:
    """Drop the rows before ``keep_from`` (copies, so that the chunks they came from are freed)."""
    drop = keep_from - pending_start
    if drop <= 0:
        return pending, pending_start
    return {name: values[drop:].copy() for name, values in pending.items()}, keep_from
