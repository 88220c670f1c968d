"""When the compiled kernels are used, and the calls into them.

The statistics and ``apply`` are written in numpy; where numba is installed
(``pip install 'magalign[fast]'``) two hot loops have compiled twins in
:mod:`magalign.reductions._compiled`, which use every core: the linear moments' block sums
(:func:`block_moments`) and the affine map of ``apply`` (:func:`affine_rows`). They are used
for arrays of more than :data:`KERNEL_MIN_ROWS` rows; below, numba is not even imported, so
that ``import magalign`` and a fit of a small file stay as fast as without it.

The environment variable :data:`KERNELS_VARIABLE` (``MAGALIGN_KERNELS``) chooses, read at
every call:

- ``auto`` (the default): the compiled kernels for large arrays where numba can be imported,
  else numpy;
- ``numpy``: numpy only, whatever is installed;
- ``numba``: the compiled kernels for arrays of every size (a test of the kernels on small
  inputs), an error where numba is missing.

Results agree with the numpy path to rounding (about 1e-13 relative): the sums are added in
another order.

**Threads.** A kernel runs on numba's threads (``NUMBA_NUM_THREADS``, default one per
processor). Unless numba's threading layer was chosen (``NUMBA_THREADING_LAYER``, or
``numba.config.THREADING_LAYER`` set before the first kernel), it is set to ``forksafe``:
a process forked after a fit (``multiprocessing`` on Linux) can then run the kernels itself,
where GNU OpenMP, numba's usual choice, would terminate it. The layer chosen then
(``workqueue`` unless TBB is installed) must not be entered by two threads at once, so calls
into the kernels are serialised by a lock; a kernel already uses every core.
"""

from __future__ import annotations

import os
import threading
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "KERNELS_VARIABLE",
    "KERNEL_MIN_ROWS",
    "MAP_BLOCK_ROWS",
    "accepts",
    "affine_rows",
    "block_moments",
    "compiled",
    "kernel_setting",
]

KERNELS_VARIABLE = "MAGALIGN_KERNELS"
KERNEL_MIN_ROWS = 1 << 17
"""Arrays of at most this many rows stay on the numpy path (under ``auto``): there the fit
takes a few milliseconds, and importing numba and loading the compiled code from its cache
costs half a second to two seconds once per process (docs/performance.md), which a small fit
never earns back."""
MAP_BLOCK_ROWS = 1 << 14
"""Rows per block of work of the affine map: enough to make the per-block cost negligible, few
enough that both threads get many blocks."""
_SETTINGS = ("auto", "numpy", "numba")
_LOCK = threading.Lock()
_module: ModuleType | None = None


def kernel_setting() -> str:
    """The value of ``MAGALIGN_KERNELS``: ``"auto"`` (unset), ``"numpy"`` or ``"numba"``."""
    setting = os.environ.get(KERNELS_VARIABLE, "auto").strip().lower() or "auto"
    if setting not in _SETTINGS:
        raise ValueError(
            f"{KERNELS_VARIABLE}={setting!r} is not one of {', '.join(_SETTINGS)}; "
            f"unset it for the default (auto)."
        )
    return setting


def compiled(rows: int) -> ModuleType | None:
    """The compiled kernels for an array of ``rows`` rows, or None for the numpy path.

    Raises
    ------
    ValueError
        For an unknown ``MAGALIGN_KERNELS``, or ``numba`` there without numba installed.
    """
    global _module
    setting = kernel_setting()
    if setting == "numpy" or (setting == "auto" and rows <= KERNEL_MIN_ROWS):
        return None
    if _module is None:
        try:
            import numba

            config: Any = numba.config  # its settings are set at import, untyped
            if config.THREADING_LAYER == "default":
                # Fork-safe threads (numba's workqueue where neither TBB nor Intel's OpenMP is
                # installed): a child forked after a fit, by multiprocessing say, can use the
                # kernels too; with GNU OpenMP, numba's usual choice, it would be terminated.
                config.THREADING_LAYER = "forksafe"
            from magalign.reductions import _compiled
        except ImportError:
            if setting == "numba":
                raise ValueError(
                    f"{KERNELS_VARIABLE}=numba needs numba: pip install 'magalign[fast]', "
                    f"or unset {KERNELS_VARIABLE}."
                ) from None
            return None
        _module = _compiled
    return _module


def accepts(*arrays: NDArray[np.float64] | None) -> bool:
    """Whether the kernels take these arrays (None: absent) as they are: aligned float64.

    A field of a packed record array can lie at an address that is not a multiple of 8;
    the kernels are compiled for aligned arrays only, so such arrays take the numpy path.
    """
    return all(
        array is None or (array.dtype == np.float64 and array.flags.aligned) for array in arrays
    )


def block_moments(
    kernels: ModuleType,
    reference: NDArray[np.float64],
    sensor: NDArray[np.float64],
    current: NDArray[np.float64] | None,
    weights: NDArray[np.float64] | None,
    coefficients: NDArray[np.float64],
    intercept: int,
    block_rows: int,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """Each block's distinct sums of products of ``z = [1, c, s, e]`` (``_compiled.MOMENTS``).

    Parameters
    ----------
    kernels : module
        From :func:`compiled`.
    reference, sensor : numpy.ndarray
        Float64 rows ``(m, 3)``, any layout.
    current, weights : numpy.ndarray or None
        ``(m,)`` each, where given.
    coefficients : numpy.ndarray
        The anchor's ``C0ᵀ``, rows in the order ``[1, c, s]``, shape ``(k, 3)``.
    intercept : int
        1 where the constant is a regressor.
    block_rows : int
        Rows per block.

    Returns
    -------
    tuple of numpy.ndarray
        ``(sums, counts, threads)``: ``(blocks, MOMENT_WIDTH)`` sums, the rows of positive
        weight in each block, and the thread that summed each.
    """
    m = sensor.shape[0]
    blocks = -(-m // block_rows)
    sums = np.empty((blocks, kernels.MOMENT_WIDTH))
    counts = np.empty(blocks, dtype=np.int64)
    threads = np.empty(blocks, dtype=np.int64)
    empty = np.empty(0)
    with _LOCK:
        kernels.block_moments(
            np.asarray(reference, dtype=np.float64),
            np.asarray(sensor, dtype=np.float64),
            empty if current is None else np.asarray(current, dtype=np.float64),
            empty if weights is None else np.asarray(weights, dtype=np.float64),
            coefficients,
            intercept,
            0 if current is None else 1,
            block_rows,
            sums,
            counts,
            threads,
        )
    return sums, counts, threads


def affine_rows(
    kernels: ModuleType,
    values: NDArray[np.float64],
    matrix: NDArray[np.float64],
    *,
    before: NDArray[np.float64] | None = None,
    after: NDArray[np.float64] | None = None,
    current: NDArray[np.float64] | None = None,
    before_current: NDArray[np.float64] | None = None,
    after_current: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], bool]:
    """``M (x - p - c q) + u + c v`` for every row ``x``, by the compiled kernel.

    Parameters
    ----------
    kernels : module
        From :func:`compiled`.
    values : numpy.ndarray
        Float64 readings ``(m, 3)``, any layout, not yet checked to be finite.
    matrix : numpy.ndarray
        ``M``, shape ``(3, 3)``.
    before, after : numpy.ndarray, optional
        ``p`` and ``u``, shape ``(3,)``; zero where not given.
    current : numpy.ndarray, optional
        ``c``, shape ``(m,)``, finite.
    before_current, after_current : numpy.ndarray, optional
        ``q`` and ``v``, shape ``(3,)``; zero where not given.

    Returns
    -------
    tuple
        The mapped rows ``(m, 3)``, and whether every reading was finite (the caller refuses
        them where not, with its own message).
    """
    zero = np.zeros(3)

    def vector(value: NDArray[np.float64] | None) -> NDArray[np.float64]:
        return zero if value is None else np.asarray(value, dtype=np.float64)

    m = values.shape[0]
    out = np.empty((m, 3))
    bad = np.empty(-(-m // MAP_BLOCK_ROWS), dtype=np.int64)
    with _LOCK:
        kernels.affine_map(
            np.asarray(values, dtype=np.float64),
            np.asarray(matrix, dtype=np.float64),
            vector(before),
            vector(after),
            np.empty(0) if current is None else np.asarray(current, dtype=np.float64),
            vector(before_current),
            vector(after_current),
            out,
            MAP_BLOCK_ROWS,
            bad,
        )
    return out, not bool(bad.any())
