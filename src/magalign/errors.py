"""Exceptions and warnings raised by magalign.

Bad input is a :class:`ValueError` (or a subclass, so that ``except ValueError`` catches every
input problem); a fit that could not be carried out on valid input is a :class:`FitError`; a
usable but poor fit emits a :class:`CalibrationWarning`.
"""

from __future__ import annotations

__all__ = ["CalibrationWarning", "DegenerateDataError", "FitError"]


class DegenerateDataError(ValueError):
    """The data do not excite every parameter of the model.

    Raised, for example, when every field direction seen by the sensor lies in one plane (a
    recording that turned about one axis only): the matrix column along the missing direction
    is then not determined. The message names what cannot be determined and the motion that
    would determine it.
    """


class FitError(RuntimeError):
    """A fit on valid input failed (no real solution, no convergence)."""


class CalibrationWarning(UserWarning):
    """The fit is usable but poor: weak excitation, a large residual, an undefined quantity."""
