"""``apply`` of many rows in one compiled pass: the readings checked while they are mapped.

An :class:`~magalign.calibration.alignment.Alignment` maps readings by
``H x + o (+ k c)``, an :class:`~magalign.calibration.intrinsic.Intrinsic` by
``M (x - o (- k c))``. In numpy that is a check that every reading is finite (one pass over
them, and a boolean array as large), a matrix product (numpy's product of ``(N, 3)`` rows by
a ``3 x 3`` matrix is several times slower than a pass over memory) and an addition (one more
pass, and a temporary). Where the compiled kernels are in use
(:mod:`magalign.reductions._kernels`), :func:`mapped_rows` does all of it in one parallel pass
that reads each reading once and writes each result once; the readings are refused afterwards,
with the same message, if any was not finite.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import as_vectors, require_finite
from magalign.calibration._interference import checked_current
from magalign.reductions._kernels import accepts, affine_rows, compiled

__all__ = ["mapped_rows"]


def mapped_rows(
    values: ArrayLike,
    name: str,
    matrix: NDArray[np.float64],
    *,
    current: ArrayLike | None,
    current_name: str | None,
    what: str,
    before: NDArray[np.float64] | None = None,
    after: NDArray[np.float64] | None = None,
    interference: NDArray[np.float64] | None = None,
) -> NDArray[np.float64] | None:
    """``matrix @ (x - before - k c) + after + k c`` of every row, or None for numpy to do it.

    The interference ``k`` is subtracted before the matrix where ``before`` is given (an
    intrinsic calibration), added after it otherwise (an alignment).

    Parameters
    ----------
    values : array_like
        The readings, as given to ``apply``; only a numpy array of shape ``(N, 3)`` with more
        than ``KERNEL_MIN_ROWS`` rows (any number under ``MAGALIGN_KERNELS=numba``) is taken
        here, and only where the compiled kernels are in use.
    name : str
        The readings' argument name, for messages.
    matrix : numpy.ndarray
        ``(3, 3)``.
    current, current_name, what
        As for :func:`magalign.calibration._interference.checked_current`.
    before, after : numpy.ndarray, optional
        Offsets ``(3,)``, in the readings' unit.
    interference : numpy.ndarray, optional
        ``k`` ``(3,)``, in the readings' unit per current unit, where a current was fitted.

    Returns
    -------
    numpy.ndarray or None
        The mapped rows ``(N, 3)``, or None where the numpy path serves.

    Raises
    ------
    ValueError
        For readings that are not finite, and as ``checked_current`` does.
    """
    if not isinstance(values, np.ndarray) or values.ndim != 2:
        return None
    kernels = compiled(values.shape[0])
    if kernels is None:
        return None
    readings = as_vectors(values, name, check_finite=False)
    if not accepts(readings):  # not aligned: numpy maps it
        return None
    currents = checked_current(current, readings.shape[:-1], current_name, what)
    inside = before is not None
    mapped, finite = affine_rows(
        kernels,
        readings,
        matrix,
        before=before,
        after=after,
        current=currents,
        before_current=interference if inside else None,
        after_current=None if inside else interference,
    )
    if not finite:
        require_finite(readings, name)
    return mapped
