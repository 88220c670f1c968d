"""Input validation for the public entry points, in one place.

Messages name the argument, what was expected and what came, e.g.
"Expected `sensor` to have shape (N, 3), got (5, 4)."
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign.units import normalise_unit


def as_vectors(value: ArrayLike, name: str, *, check_finite: bool = True) -> NDArray[np.float64]:
    """``value`` as a float64 array of shape ``(N, 3)``, without a copy where possible.

    With ``check_finite=False`` the caller promises to check finiteness itself, usually on the
    reduced moments, which costs nothing (a NaN or inf anywhere makes them non-finite), and to
    call :func:`require_finite` only then, for the message.
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"Expected `{name}` to be numeric of shape (N, 3): {error}.") from None
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"Expected `{name}` to have shape (N, 3), got {array.shape}.")
    if check_finite:
        require_finite(array, name)
    return array


def as_vector_or_vectors(value: ArrayLike, name: str) -> NDArray[np.float64]:
    """``value`` as a finite float64 array of shape ``(3,)`` or ``(N, 3)``."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape == (3,):
        require_finite(array, name)
        return array
    return as_vectors(array, name)


def require_finite(array: NDArray[np.float64], name: str) -> None:
    """Refuse NaN and infinity, saying how many and where the first is."""
    bad = ~np.isfinite(array)
    if bad.any():
        count = int(bad.sum())
        first_row = int(np.argwhere(bad)[0][0])
        raise ValueError(
            f"`{name}` contains {count} non-finite value(s) (NaN or inf), the first in row "
            f"{first_row}; remove or interpolate them first."
        )


def require_same_rows(
    first: NDArray[np.float64], second: NDArray[np.float64], names: tuple[str, str]
) -> None:
    """Refuse arrays of different lengths."""
    if first.shape[0] != second.shape[0]:
        raise ValueError(
            f"`{names[0]}` and `{names[1]}` must have the same number of rows (one per sample), "
            f"got {first.shape[0]} and {second.shape[0]}."
        )


def as_weights(value: ArrayLike | None, n: int) -> NDArray[np.float64] | None:
    """``None``, or finite non-negative weights of shape ``(n,)`` with a positive sum."""
    if value is None:
        return None
    weights = np.asarray(value, dtype=np.float64)
    if weights.shape != (n,):
        raise ValueError(f"Expected `weights` to have shape ({n},), got {weights.shape}.")
    require_finite(weights, "weights")
    if (weights < 0.0).any():
        raise ValueError("`weights` must be non-negative; got negative values.")
    if not weights.sum() > 0.0:
        raise ValueError("`weights` are all zero: no sample would be used.")
    return weights


def as_choice(value: str, name: str, options: Iterable[str]) -> str:
    """``value`` if it is one of ``options``; otherwise a message that lists them."""
    options = tuple(options)
    if value not in options:
        listed = ", ".join(repr(option) for option in options)
        raise ValueError(f"Unknown `{name}` {value!r}; expected one of {listed}.")
    return value


def as_matrix(value: ArrayLike, name: str) -> NDArray[np.float64]:
    """``value`` as a finite float64 ``(3, 3)`` array."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3, 3):
        raise ValueError(f"Expected `{name}` to have shape (3, 3), got {array.shape}.")
    require_finite(array, name)
    return array


def as_count(value: int, name: str, *, minimum: int = 1) -> int:
    """``value`` as an integer of at least ``minimum``."""
    if isinstance(value, bool) or int(value) != value:
        raise ValueError(f"Expected `{name}` to be an integer, got {value!r}.")
    if value < minimum:
        raise ValueError(f"Expected `{name}` to be at least {minimum}, got {value}.")
    return int(value)


def as_times(value: ArrayLike, name: str) -> NDArray[np.float64]:
    """``value`` as a finite float64 array of shape ``(N,)``."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"Expected `{name}` to be numeric times of shape (N,): {error}.") from None
    if array.ndim != 1:
        raise ValueError(f"Expected `{name}` to have shape (N,), got {array.shape}.")
    require_finite(array, name)
    return array


def require_increasing(times: NDArray[np.float64], name: str) -> None:
    """Refuse times that repeat or go back, naming the first offending sample."""
    steps = np.diff(times)
    if (steps <= 0.0).any():
        first = int(np.argmax(steps <= 0.0)) + 1
        raise ValueError(
            f"Expected `{name}` to be strictly increasing; sample {first} "
            f"(t={float(times[first])!r}) is not after sample {first - 1} "
            f"(t={float(times[first - 1])!r}). Sort the rows or drop "
            "repeated time stamps first."
        )


def as_positive(value: float, name: str, what: str) -> float:
    """``value`` as a finite float above zero; ``what`` describes it in the message."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"Expected `{name}` to be {what}, got {value!r}.") from None
    if not (np.isfinite(number) and number > 0.0):
        raise ValueError(f"Expected `{name}` to be {what}, got {value!r}.")
    return number


def as_noise(value: float, name: str) -> float:
    """``value`` as a finite standard deviation >= 0 (nT)."""
    try:
        level = float(value)
    except (TypeError, ValueError):
        level = float("nan")
    if isinstance(value, bool) or not (np.isfinite(level) and level >= 0.0):
        raise ValueError(f"Expected `{name}` to be a standard deviation >= 0 in nT, got {value!r}.")
    return level


def as_noise_ratio(value: float) -> float:
    """``value`` as a ratio ``σ_s / σ_r >= 0`` of the sensor's noise to the reference's.

    0 declares the sensor exact, ``inf`` the reference.
    """
    try:
        ratio = float(value)
    except (TypeError, ValueError):
        raise ValueError(
            f"Expected `noise_ratio` to be a number (sensor noise / reference noise), "
            f"got {value!r}."
        ) from None
    if not ratio >= 0.0:  # NaN too
        raise ValueError(
            f"Expected `noise_ratio` to be a ratio >= 0 of the sensor's noise to the "
            f"reference's (0: the sensor is exact, inf: the reference is), got {value!r}."
        )
    return ratio


# A field magnitude must lie within these: the intrinsic refinement's normal matrix holds
# products of up to four readings over the squared field, which overflow float64 beyond them.
# No unit of a real field comes near either end.
LARGEST_VALUE = 1e60
SMALLEST_VALUE = 1e-60


def as_field_magnitude(value: float | None, name: str = "field") -> float | None:
    """``value`` as a positive, finite field magnitude, or None."""
    if value is None:
        return None
    if isinstance(value, bool):
        raise ValueError(f"Expected `{name}` to be a positive number or None, got {value!r}.")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(
            f"Expected `{name}` to be a positive number or None, got {value!r}."
        ) from None
    if not (np.isfinite(number) and SMALLEST_VALUE <= number <= LARGEST_VALUE):
        raise ValueError(
            f"Expected `{name}` to be a positive, finite number or None, got {value!r}."
        )
    return number


def as_name(value: str | None, name: str) -> str | None:
    """``value`` as a sensor name (a non-empty string), or None."""
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise ValueError(f"Expected `{name}` to be a sensor's name (a string), got {value!r}.")
    return value


def as_unit(value: str, name: str = "unit") -> str:
    """``value`` as the canonical spelling of a unit (:func:`magalign.units.normalise_unit`)."""
    if not isinstance(value, str) or not value.strip():
        raise ValueError(
            f"Expected `{name}` to be a unit name such as 'nT' or 'counts', got {value!r}."
        )
    return normalise_unit(value)
