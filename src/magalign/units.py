"""Units of the magnetic field, by name, and the factors between them.

Every unit a caller names goes through :func:`normalise_unit`, the one normaliser: calibration
records hold the canonical spelling, and :func:`scale_between` converts between them. A fit is
made in the unit of its data and records it; applying a calibration to data in another
physical unit converts its offset (``apply(values, unit=...)``). A unit is one of

========== ============================ ===========
name       meaning                      nT per unit
========== ============================ ===========
``nT``     nanotesla                    1
``uT``     microtesla                   1,000
``mG``     milligauss                   100
``G``      gauss                        100,000
``T``      tesla                        10⁹
``counts`` raw readings of a sensor     none
========== ============================ ===========

``counts`` are the integers an uncalibrated sensor delivers: they have no physical scale, so
they can be neither converted to nor compared with a physical unit. A fit whose result does not
depend on the scale (a matrix between two sensors read in the same counts) works on them, and
its result then applies only to data in counts.
"""

from __future__ import annotations

__all__ = ["UNITS", "normalise_unit", "scale_between"]

UNITS: dict[str, float | None] = {
    "nT": 1.0,
    "uT": 1e3,
    "mG": 100.0,
    "G": 1e5,
    "T": 1e9,
    "counts": None,
}
"""Nanotesla per unit, by canonical name; ``None`` for ``counts`` (no physical scale)."""

# Accepted spellings, case-folded, for each canonical name. No two units differ only in case,
# so matching without case is unambiguous.
_ALIASES: dict[str, str] = {
    **{name.casefold(): name for name in UNITS},
    # The Greek small letter mu, U+03BC; casefold() turns the micro sign U+00B5 into it too.
    "\u03bct": "uT",
    "gauss": "G",
}


def normalise_unit(name: str) -> str:
    """The canonical spelling of a unit name.

    Parameters
    ----------
    name : str
        A unit name, matched without regard to case and surrounding spaces: ``"nT"``,
        ``"uT"`` (also ``"µT"`` and ``"μT"``), ``"mG"``, ``"G"`` (also ``"gauss"``), ``"T"``,
        ``"counts"``.

    Returns
    -------
    str
        One of the keys of :data:`UNITS`.

    Raises
    ------
    ValueError
        For any other name.
    """
    canonical = _ALIASES.get(name.strip().casefold()) if isinstance(name, str) else None
    if canonical is None:
        raise ValueError(f"Unknown unit {name!r}; expected one of {', '.join(UNITS)}.")
    return canonical


def scale_between(from_unit: str, to_unit: str) -> float:
    """The factor ``f`` such that ``value_in_to_unit = value_in_from_unit * f``.

    Parameters
    ----------
    from_unit, to_unit : str
        Unit names, in any spelling :func:`normalise_unit` accepts.

    Returns
    -------
    float
        Exactly ``1.0`` for the same unit (``counts`` to ``counts`` included); e.g. ``1000.0``
        from ``"uT"`` to ``"nT"``.

    Raises
    ------
    ValueError
        For an unknown unit, or between ``counts`` and a physical unit (either way): counts
        have no physical scale.
    """
    source, target = normalise_unit(from_unit), normalise_unit(to_unit)
    if source == target:
        return 1.0
    source_nt, target_nt = UNITS[source], UNITS[target]
    if source_nt is None or target_nt is None:
        physical = target if source_nt is None else source
        raise ValueError(
            f"Cannot convert between {source!r} and {target!r}: counts have no physical scale. "
            f"Fit again on data in {physical}, or declare the data as counts."
        )
    return source_nt / target_nt
