"""The current's interference that an alignment and an intrinsic calibration may carry.

Both documents hold it alike: ``interference`` (``k``, shape ``(3,)``), ``current_name`` (None
where no current was fitted) and ``current_peak``; both refuse a current given to a calibration
fitted without one, and require it of one fitted with one; both write the three fields only
where a current was fitted, which is what makes their ``format_version`` 2.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign.errors import option

__all__ = ["checked_current", "current_fields", "interference_values"]


def checked_current(
    current: ArrayLike | None, shape: tuple[int, ...], current_name: str | None, what: str
) -> NDArray[np.float64] | None:
    """The current to correct readings of ``shape[:-1]`` rows with; None where none was fitted.

    Parameters
    ----------
    current : array_like or None
        The current at each reading, shape ``shape``, as given to ``apply``.
    shape : tuple of int
        The readings' shape without their last axis: ``(N,)``, or ``()`` for one reading.
    current_name : str or None
        The calibration's fitted current, None where it has none.
    what : str
        The calibration, for messages (``"alignment"``, ``"calibration"``).

    Raises
    ------
    ValueError
        For a current given to a calibration without one, missing from one with one, of the
        wrong shape, or not finite.
    """
    if current_name is None:
        if current is not None:
            raise ValueError(
                f"This {what} was fitted without a current, so {option('current')} "
                "has nothing to correct; leave it out, or refit with the current."
            )
        return None
    if current is None:
        raise ValueError(
            f"This {what} corrects the interference of the current "
            f"{current_name!r}; give it as {option('current')}, one value per reading."
        )
    values = np.asarray(current, dtype=np.float64)
    if values.shape != shape:
        raise ValueError(
            f"Expected {option('current')} to have shape {shape}, one value "
            f"per reading, got {values.shape}."
        )
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{option('current')} holds NaN or inf values.")
    return values


def current_fields(
    current_name: str | None, interference: NDArray[np.float64], current_peak: float | None
) -> dict[str, Any]:
    """The interference's JSON fields; none where no current was fitted.

    Left out rather than null, so that a calibration without a current is written as
    format_version 1 was before the interference existed, byte for byte.
    """
    if current_name is None:
        return {}
    return {
        "current_name": current_name,
        "interference": interference.tolist(),
        "current_peak": current_peak,
    }


def interference_values(values: dict[str, Any]) -> dict[str, Any]:
    """The three fields of validated JSON ``values`` as the documents' keyword arguments.

    Raises
    ------
    ValueError
        For a ``current_name`` without its ``interference``.
    """
    if values["current_name"] is not None and values["interference"] is None:
        raise ValueError(
            "Calibration field 'interference' is missing, but 'current_name' is given: a "
            "fit with a current records its interference."
        )
    return {
        # Zeros and None in files written before, or fitted without a current.
        "interference": np.zeros(3) if values["interference"] is None else values["interference"],
        "current_name": values["current_name"],
        "current_peak": values["current_peak"],
    }
