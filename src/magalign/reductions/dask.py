"""Dask collections as a source of chunks: every fit's passes run on a cluster.

:class:`DaskSource` holds named Dask arrays of the same rows (a reference and a sensor, an
array's sensors, a current) and their optional weights. It is a
:class:`~magalign.reductions.partitioned.PartitionedSource`: a pass of
:func:`magalign.reductions.engine.reduce` is a graph of ``dask.delayed`` tasks, one per
partition (the chunk loop over the partition's rows, where the rows live, giving its
statistic) and a balanced binary tree of merges, left before right; only the merged statistic
(a few kilobytes) comes back. It runs on whatever scheduler is active: a
``distributed.Client``'s cluster where one exists, else Dask's threads.

Partitions and the chunk grid. The in-memory fit reads its rows in chunks of ``chunk_rows``
rows counted from the first row, and two of its statistics depend (slightly) on where the
chunks are cut: the sensors' noise is measured on the first rows of each chunk
(:data:`~magalign.reductions.noise.NOISE_ROWS_PER_CHUNK`), and the long-run covariance's blocks
start afresh at each chunk. By default (``regroup=True``) the arrays are therefore regrouped
into partitions on that grid, ``chunk_rows`` rows each (``dask.array.Array.rechunk``, a no-op
for arrays already so cut): every partition is then one chunk of the in-memory loop, and a fit
equals the in-memory fit of the same rows to rounding, whatever the partitioning (the
statistics of the partitions are merged in a tree rather than one after the other, and
partitions after the first choose their own anchor). Regrouping moves rows between workers
where the partitions are not on the grid, at every pass: for a fit of many passes (robust,
intrinsic) over a large collection, regroup once and persist (:meth:`DaskSource.persist`).
``regroup=False`` reduces the partitions as they are, no row moved: chunks are still cut on
the grid inside each partition, so partitions that start and end on it give the same result,
and other partitions give a fit that differs from the in-memory one by far less than its
standard errors (noise measured on other rows, batch boundaries of the long-run covariance a
partition boundary away), not by rounding. Partitions of a handful of rows cost digits there:
each takes the residuals of its linear moments about the solution of its own few rows, far
from the joint one, and the merge moves them across that distance (partitions of one row
leave the residual covariance good to about 1e-4; of a thousand rows, to rounding).

Every pass of the public fits is such a reduction, the robust fits' exact medians included
(their radix selection gathers histograms, :mod:`magalign.reductions.residuals`).
:meth:`DaskSource.chunks` is the local pass, for estimators that need neighbouring rows in one
place (the delay search's windows, through ``fit_delay_source``): one partition at a time into
this process, in order, never more than one partition in memory. ``fit_delay`` itself refuses
Dask arrays rather than gather them.

A Dask DataFrame's columns: :meth:`DaskSource.from_dataframe`; the public fits also take Dask
arrays, or data frames of three columns, wherever they take arrays (:func:`lazy_source`).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.engine import Statistic
from magalign.reductions.partitioned import (
    is_lazy,
    merge_pair,
    merge_tree,
    partition_chunks,
    reduce_partition,
)
from magalign.reductions.sources import DEFAULT_CHUNK_ROWS, Chunk

__all__ = ["MISSING_PACKAGE", "DaskSource", "lazy_source", "map_rows"]

MISSING_PACKAGE = "Fitting Dask collections needs dask: pip install 'magalign[dask]'"

StatisticT = TypeVar("StatisticT", bound=Statistic)

# Numeric dtype kinds read as float64 (as numpy.asarray(dtype=float64) would): bool, integers,
# floats. Complex numbers, strings and objects are refused.
_NUMERIC_KINDS = "biuf"


def _dask_array() -> Any:
    try:
        import dask.array
    except ImportError:
        raise ValueError(MISSING_PACKAGE) from None
    return dask.array


def _dask() -> Any:
    try:
        import dask
    except ImportError:
        raise ValueError(MISSING_PACKAGE) from None
    return dask


def _shape_text(shape: tuple[Any, ...]) -> str:
    """A shape as numpy prints it, with ``N`` for a length not yet known."""
    parts = ["N" if isinstance(size, float) else str(size) for size in shape]
    return f"({parts[0]},)" if len(parts) == 1 else "(" + ", ".join(parts) + ")"


def _check_array(array: Any, name: str, width: int | None) -> Any:
    """A Dask array of shape ``(N, width)`` (``(N,)`` for None) with a numeric dtype, as float64."""
    if not hasattr(type(array), "to_delayed"):  # a Delayed answers every attribute
        raise ValueError(
            f"Expected `{name}` to be a Dask array or data frame, got {type(array).__name__}; "
            "give its Dask array (an xarray's `.data`)."
        )
    if getattr(array, "dtype", None) is None or array.dtype.kind not in _NUMERIC_KINDS:
        raise ValueError(
            f"Expected `{name}` to be numeric, got dtype {getattr(array, 'dtype', None)}."
        )
    expected = "(N,)" if width is None else f"(N, {width})"
    if (width is None and array.ndim != 1) or (
        width is not None and (array.ndim != 2 or array.shape[1] != width)
    ):
        raise ValueError(
            f"Expected `{name}` to have shape {expected}, got {_shape_text(array.shape)}."
        )
    return array.astype(np.float64)


class DaskSource:
    """Named Dask arrays of the same rows as a source of chunks, reduced where they live.

    Parameters
    ----------
    arrays : mapping of str to dask.array.Array
        Arrays of ``N`` rows each: ``(N, 3)`` for a sensor, ``(N,)`` for a current or a time,
        in the unit of the fit; any numeric dtype (read as float64). Their row chunks need not
        agree: all are rechunked to the first array's (and to one chunk along the columns).
        Rows whose number is not yet known (arrays made from a data frame) are counted once,
        in one pass for all of them.
    weights : dask.array.Array, optional
        Non-negative weights ``(N,)``.
    regroup : bool, optional
        Regroup the rows into partitions of ``chunk_rows`` rows at each pass, so that a fit
        equals the in-memory fit to rounding (default); False reduces the partitions as they
        are, moving no row between workers (module notes).

    Attributes
    ----------
    names : tuple of str
        The arrays' names, as in every chunk.
    rows : int
        ``N``.
    arrays : dict of str to dask.array.Array
        The float64 arrays, with one row chunking.
    weights : dask.array.Array or None
        The float64 weights, with the same row chunking.
    """

    def __init__(
        self,
        arrays: Mapping[str, Any],
        weights: Any | None = None,
        *,
        regroup: bool = True,
    ) -> None:
        da = _dask_array()
        if not arrays:
            raise ValueError("A Dask source needs at least one array.")
        checked: dict[str, Any] = {}
        for name, array in arrays.items():
            if not is_lazy(array):
                array = da.from_array(np.asarray(array, dtype=np.float64))
            checked[name] = _check_array(array, name, None if array.ndim == 1 else array.shape[1])
        if weights is not None:
            if not is_lazy(weights):
                weights = da.from_array(np.asarray(weights, dtype=np.float64))
            weights = _check_array(weights, "weights", None)
        named = dict(checked) if weights is None else {**checked, "weights": weights}
        known = dict(zip(named, _with_known_rows(list(named.values())), strict=True))
        weights = known.pop("weights", None) if weights is not None else None
        checked = known
        lengths = {name: int(value.shape[0]) for name, value in checked.items()}
        if weights is not None:
            lengths["weights"] = int(weights.shape[0])
        if len(set(lengths.values())) > 1:
            listed = ", ".join(f"`{name}` {rows}" for name, rows in lengths.items())
            raise ValueError(
                f"The arrays must have the same number of rows (one per sample), got {listed}."
            )
        first = next(iter(checked.values()))
        row_chunks = first.chunks[0]
        self.arrays = {name: _rechunked(value, row_chunks) for name, value in checked.items()}
        self.weights = None if weights is None else _rechunked(weights, row_chunks)
        self.names = tuple(self.arrays)
        self.rows = int(first.shape[0])
        self.regroup = bool(regroup)

    @classmethod
    def from_dataframe(
        cls,
        frame: Any,
        arrays: Mapping[str, Sequence[str] | str],
        weights: str | None = None,
        *,
        regroup: bool = True,
    ) -> DaskSource:
        """Columns of a Dask DataFrame as named arrays: the partitions' lengths counted once.

        Parameters
        ----------
        frame : dask.dataframe.DataFrame
            The rows, in order (a recording read with ``dask.dataframe.read_parquet``, say).
        arrays : mapping of str to sequence of str (or str)
            Each array's columns: ``{"reference": ("x1", "y1", "z1"), "sensor": ("x2", "y2",
            "z2")}``; a single column name gives an ``(N,)`` array (a current).
        weights : str, optional
            The column of the weights.
        regroup : bool, optional
            As for :class:`DaskSource`.

        Returns
        -------
        DaskSource
        """
        wanted = [weights] if weights is not None else []
        for columns in arrays.values():
            wanted.extend([columns] if isinstance(columns, str) else list(columns))
        missing = [column for column in wanted if column not in frame.columns]
        if missing:
            raise ValueError(
                f"No column {', '.join(map(repr, missing))} in the data frame; its columns are "
                f"{', '.join(map(str, frame.columns))}."
            )
        lengths = tuple(int(size) for size in frame.map_partitions(len).compute())
        picked = {
            name: frame[columns].to_dask_array(lengths=lengths)
            if isinstance(columns, str)
            else frame[list(columns)].to_dask_array(lengths=lengths)
            for name, columns in arrays.items()
        }
        weight_array = None if weights is None else frame[weights].to_dask_array(lengths=lengths)
        return cls(picked, weight_array, regroup=regroup)

    def partitions(self, chunk_rows: int) -> tuple[dict[str, Any], Any | None]:
        """The arrays and weights as a pass reads them: regrouped onto the grid, or as they are."""
        if not self.regroup or self.rows == 0:
            return self.arrays, self.weights
        grid = _grid(self.rows, chunk_rows)
        arrays = {name: _rechunked(value, grid) for name, value in self.arrays.items()}
        weights = None if self.weights is None else _rechunked(self.weights, grid)
        return arrays, weights

    def persist(self, chunk_rows: int = DEFAULT_CHUNK_ROWS) -> DaskSource:
        """The same rows held in the cluster's memory, regrouped onto the grid of ``chunk_rows``.

        For fits of many passes: each pass then reads the persisted partitions where they are,
        with nothing re-read and no row moved. Fit with the same ``chunk_rows``.
        """
        dask = _dask()
        arrays, weights = self.partitions(chunk_rows)
        names = list(arrays)
        kept = dask.persist(*arrays.values(), *(() if weights is None else (weights,)))
        persisted = dict(zip(names, kept[: len(names)], strict=True))
        return DaskSource(persisted, None if weights is None else kept[-1], regroup=self.regroup)

    def chunks(self, chunk_rows: int) -> Iterator[Chunk]:
        """One pass read into this process, partition by partition, in order (module notes).

        The chunks are those of :meth:`map_reduce` (cut on the grid of ``chunk_rows`` rows
        inside each partition); one partition is held at a time.
        """
        dask = _dask()
        arrays, weights = self.partitions(chunk_rows)
        blocks = {name: value.to_delayed().ravel() for name, value in arrays.items()}
        weight_blocks = None if weights is None else weights.to_delayed().ravel()
        start = 0
        for index, size in enumerate(next(iter(arrays.values())).chunks[0]):
            if size == 0:
                continue
            wanted = [blocks[name][index] for name in self.names]
            if weight_blocks is not None:
                wanted.append(weight_blocks[index])
            values = dask.compute(*wanted)
            part = {
                name: np.asarray(value, dtype=np.float64)
                for name, value in zip(self.names, values, strict=False)
            }
            part_weights = None if weights is None else np.asarray(values[-1], dtype=np.float64)
            yield from partition_chunks(part, part_weights, start, chunk_rows)
            start += int(size)

    def map_reduce(
        self, from_chunk: Callable[..., StatisticT], chunk_rows: int
    ) -> StatisticT | None:
        """One pass reduced where the partitions live (module notes).

        Parameters
        ----------
        from_chunk : callable
            ``from_chunk(chunk, **hints)``, as for :func:`~magalign.reductions.engine.reduce`;
            shipped to the workers, so it must pickle (closures do, through cloudpickle).
        chunk_rows : int
            Rows per chunk of the grid (and per partition where regrouped).

        Returns
        -------
        Statistic or None
            The statistics of the partitions merged in row order; None where no partition
            holds a row.
        """
        dask = _dask()
        arrays, weights = self.partitions(chunk_rows)
        sizes = next(iter(arrays.values())).chunks[0]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
        blocks = {name: value.to_delayed().ravel() for name, value in arrays.items()}
        weight_blocks = None if weights is None else weights.to_delayed().ravel()
        token = uuid.uuid4().hex
        reduce_task = dask.delayed(reduce_partition, pure=False)
        parts = [
            reduce_task(
                from_chunk,
                {name: blocks[name][index] for name in self.names},
                None if weight_blocks is None else weight_blocks[index],
                int(starts[index]),
                chunk_rows,
                dask_key_name=(f"magalign-partition-{token}", index),
            )
            for index, size in enumerate(sizes)
            if size > 0
        ]
        merge_task = dask.delayed(merge_pair, pure=False)
        merged = iter(range(len(parts)))

        def merge(left: Any, right: Any) -> Any:
            key = (f"magalign-merge-{token}", next(merged))
            return merge_task(left, right, dask_key_name=key)

        root = merge_tree(parts, merge)
        if root is None:
            return None
        (total,) = dask.compute(root)
        return total  # type: ignore[no-any-return]

    def require_finite(self, *names: str) -> None:
        """Refuse NaN and infinity in the named arrays, saying how many and where the first is.

        One pass over them (for the message of a fit whose moments were not finite, or the
        check of a robust fit, as for arrays). ``"weights"`` names the weights.
        """
        dask = _dask()
        checks = []
        for name in names:
            values = self.weights if name == "weights" else self.arrays[name]
            if values is not None:
                blocks = values.to_delayed().ravel()
                checks.append(
                    (name, values.chunks[0], [dask.delayed(_non_finite)(b) for b in blocks])
                )
        computed = dask.compute(*[counts for _, _, counts in checks])
        for (name, sizes, _), counts in zip(checks, computed, strict=True):
            total = sum(count for count, _ in counts)
            if total:
                starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
                first = min(
                    int(start) + row
                    for start, (count, row) in zip(starts, counts, strict=True)
                    if count
                )
                raise ValueError(
                    f"`{name}` contains {total} non-finite value(s) (NaN or inf), the "
                    f"first in row {first}; remove or interpolate them first."
                )

    def check_weights(self) -> int:
        """Refuse weights that are not finite, negative or all zero, as for arrays: one pass.

        Returns
        -------
        int
            The rows with a positive weight (``rows`` without weights).
        """
        if self.weights is None:
            return self.rows
        da = _dask_array()
        finite, negative, total, positive = _dask().compute(
            da.isfinite(self.weights).all(),
            (self.weights < 0.0).any(),
            self.weights.sum(),
            (self.weights > 0.0).sum(),
        )
        if not finite:
            self.require_finite("weights")
        if negative:
            raise ValueError("`weights` must be non-negative; got negative values.")
        if not total > 0.0:
            raise ValueError("`weights` are all zero: no sample would be used.")
        return int(positive)


def _non_finite(block: NDArray[np.float64]) -> tuple[int, int]:
    """The number of NaN and inf in a block, and the row of the first (-1 for none)."""
    bad = ~np.isfinite(block)
    count = int(bad.sum())
    rows = bad if bad.ndim == 1 else bad.any(axis=1)
    return count, int(np.argmax(rows)) if count else -1


def _grid(rows: int, chunk_rows: int) -> tuple[int, ...]:
    """Row chunks of ``chunk_rows`` rows from the first row, the last one short."""
    full, rest = divmod(rows, chunk_rows)
    return (chunk_rows,) * full + ((rest,) if rest else ())


def _rechunked(value: Any, row_chunks: tuple[int, ...]) -> Any:
    """``value`` with the given row chunks and one chunk along its columns."""
    target = (tuple(row_chunks), *((value.shape[1],) if value.ndim == 2 else ()))
    if value.chunks == target:
        return value
    return value.rechunk(target)


def _with_known_rows(values: Sequence[Any]) -> list[Any]:
    """The arrays with the size of every row chunk known: one pass for all that lack it.

    New arrays over the same graphs; the inputs are left as they are.
    """
    da = _dask_array()
    unknown = [
        index
        for index, value in enumerate(values)
        if any(np.isnan(size) for size in value.chunks[0])
    ]
    result = list(values)
    if not unknown:
        return result
    dask = _dask()
    counts = [
        [dask.delayed(len)(block) for block in values[index].to_delayed()[:, 0]]
        if values[index].ndim == 2
        else [dask.delayed(len)(block) for block in values[index].to_delayed()]
        for index in unknown
    ]
    for index, sizes in zip(unknown, dask.compute(*counts), strict=True):
        value = values[index]
        rows = tuple(int(size) for size in sizes)
        result[index] = da.Array(
            value.dask, value.name, (rows, *value.chunks[1:]), dtype=value.dtype
        )
    return result


def lazy_source(
    arrays: Mapping[str, Any],
    weights: Any | None = None,
    *,
    widths: Mapping[str, int | None] | None = None,
    labels: Mapping[str, str] | None = None,
) -> DaskSource:
    """The public fits' inputs, where any is a Dask collection, as a :class:`DaskSource`.

    Dask arrays are taken as they are; Dask DataFrames (of three numeric columns, for a
    sensor) and Series (a current, weights) as their values, the lengths of their partitions
    counted in one pass for all of them; numpy arrays (mixed with Dask ones) are cut into the
    Dask arrays' row chunks.

    Parameters
    ----------
    arrays : mapping of str to array-like or Dask collection
        The named inputs, as the fit's keyword arguments are named (``reference``, ``sensor``,
        ``readings``, ``current``), for the messages.
    weights : array-like or Dask collection, optional
        Non-negative weights ``(N,)``.
    widths : mapping of str to int or None, optional
        Each array's expected number of columns (None: a 1-D array); default 3 for every
        array. An array of another shape is refused with the fit's wording.
    labels : mapping of str to str, optional
        How the messages name an array (default: its name), e.g. ``readings['s1']``.

    Returns
    -------
    DaskSource

    Raises
    ------
    ValueError
        For a shape, dtype or number of rows that the fit does not take.
    """
    da = _dask_array()
    widths = {} if widths is None else dict(widths)
    named = dict(arrays)
    if weights is not None:
        named["weights"] = weights
    frames = {name: value for name, value in named.items() if hasattr(type(value), "to_dask_array")}
    if frames:
        dask = _dask()
        lengths = dask.compute(*(frame.map_partitions(len) for frame in frames.values()))
        for (name, frame), sizes in zip(frames.items(), lengths, strict=True):
            named[name] = frame.to_dask_array(lengths=tuple(int(size) for size in sizes))
    lazy = [value for value in named.values() if is_lazy(value)]
    template = lazy[0] if lazy else None
    converted: dict[str, Any] = {}
    for name, value in named.items():
        width = widths.get(name, 3) if name != "weights" else None
        if not is_lazy(value):
            array = np.asarray(value, dtype=np.float64)
            if template is not None and array.ndim >= 1 and len(array) == template.shape[0]:
                chunks = (template.chunks[0], *array.shape[1:])
                value = da.from_array(array, chunks=chunks)
            else:
                value = da.from_array(array)
        label = name if labels is None else labels.get(name, name)
        converted[name] = _check_array(value, label, width)
    weight_array = converted.pop("weights", None)
    return DaskSource(converted, weight_array)


def map_rows(
    function: Callable[..., NDArray[np.float64]],
    values: Any,
    current: Any | None = None,
    *,
    name: str = "sensor",
) -> Any:
    """``function`` of each partition of a Dask array of readings: a lazy Dask array.

    What ``apply`` of a calibration does with a Dask array: ``function(block)`` (or
    ``function(block, current=block_current)``) for every partition, where it lives, when the
    result is computed. The result has the readings' row chunks, rows and order; nothing is
    computed here but, with a current, the lengths of partitions not yet known (one pass), to
    cut the current into them.

    Parameters
    ----------
    function : callable
        ``function(block, current=None) -> ndarray``: the readings of one partition ``(m, 3)``
        (and its current ``(m,)``) to as many corrected rows ``(m, 3)``; it must pickle.
    values : dask.array.Array or array_like
        Readings ``(N, 3)``, numeric (read as float64); Dask, or numpy where the current is.
    current : dask.array.Array or array_like, optional
        A current ``(N,)``, cut into the readings' row chunks.
    name : str, optional
        How messages name the readings.

    Returns
    -------
    dask.array.Array
        Float64 ``(N, 3)``, lazy.
    """
    da = _dask_array()
    if hasattr(type(values), "to_dask_array"):
        raise ValueError(
            f"Expected `{name}` to be an array of shape (N, 3), got a data frame; give "
            "`frame[columns].to_dask_array(lengths=True)`."
        )
    if not is_lazy(values):
        values = da.from_array(np.asarray(values, dtype=np.float64))  # the current's are Dask
    values = _check_array(values, name, 3)
    if values.numblocks[1] != 1:
        values = values.rechunk({1: -1})  # whole rows in every partition
    if current is None:
        return values.map_blocks(_rows, function=function, label=name, dtype=np.float64)
    if not is_lazy(current):
        current = da.from_array(np.asarray(current, dtype=np.float64))
    # The current is cut into the readings' partitions: their lengths must be known.
    values, current = _with_known_rows([values, _check_array(current, "current", None)])
    if current.shape[0] != values.shape[0]:
        raise ValueError(
            f"Expected `current` to have shape ({values.shape[0]},), one value per reading, "
            f"got {_shape_text(current.shape)}."
        )
    current = _rechunked(current, values.chunks[0])
    return da.map_blocks(
        _rows, values, current[:, None], function=function, label=name, dtype=np.float64
    )


def _rows(
    block: NDArray[np.float64],
    current: NDArray[np.float64] | None = None,
    *,
    function: Callable[..., NDArray[np.float64]],
    label: str,
    block_info: Any = None,
) -> NDArray[np.float64]:
    """``function`` of one partition, its NaN and inf refused naming the rows of the whole.

    ``label`` names the readings in messages (``name`` is map_blocks' own keyword).
    """
    location = None if block_info is None else block_info[0]
    for name, values in ((label, block), ("current", current)):
        if values is not None and not np.all(np.isfinite(values)):
            _refuse_non_finite(name, values, location)
    if current is None:
        return function(block)
    return function(block, current=current[:, 0])


def _refuse_non_finite(name: str, values: NDArray[np.float64], location: Any) -> None:
    bad = ~np.isfinite(values)
    row = int(np.argmax(bad.any(axis=1) if bad.ndim == 2 else bad))
    start = None if location is None else location["array-location"][0][0]
    where = (
        f"the first in row {int(start) + row}"
        if start is not None and np.isfinite(start)
        else f"the first in row {row} of partition {location['chunk-location'][0]}"
        if location is not None
        else f"the first in row {row} of its partition"
    )
    raise ValueError(
        f"`{name}` contains {int(bad.sum())} non-finite value(s) (NaN or inf) in one "
        f"partition, {where}; remove or interpolate them first."
    )
