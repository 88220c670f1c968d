"""Exceptions and warnings raised by magalign, and how messages name the caller's options.

Bad input is a :class:`ValueError` (or a subclass, so that ``except ValueError`` catches every
input problem); a fit that could not be carried out on valid input is a :class:`FitError`; a
usable but poor fit emits a :class:`CalibrationWarning`.

A message that tells the user what to change names an option. Called from Python, that is a
keyword argument (``skip_rows=2``); run from the command line, the same message names the flag
(``--skip-rows 2``). :func:`option` writes the name in the vocabulary in force, which the
command line sets with :func:`command_line_vocabulary`; the library never spells a flag.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator, Mapping
from contextvars import ContextVar

__all__ = [
    "CalibrationWarning",
    "DegenerateDataError",
    "FitError",
    "MisfitWarning",
    "command_line_vocabulary",
    "one_line",
    "option",
]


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


class MisfitWarning(CalibrationWarning):
    """The model does not describe the data: its residual is a large part of the field.

    The estimate is then the best the model can do, not a calibration, and its standard errors
    (which assume the model holds) understate how wrong it is. The message says how large the
    residual is, what usually causes it and what to try (:mod:`magalign.estimators.misfit`).
    """


MESSAGE_CHARACTERS = 2000
"""The longest message :func:`one_line` keeps whole; a longer one loses its middle."""


_LINE_BREAK = re.compile("\r\n|\r|\n")
# C0 and C1 controls (tab included), DEL, and the Unicode line and paragraph separators.
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def _escape(match: re.Match[str]) -> str:
    code = ord(match.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def one_line(message: str, limit: int = MESSAGE_CHARACTERS) -> str:
    r"""A message as one line of at most about ``limit`` characters.

    Line breaks become spaces; any other control character (one quoted from a file's column
    names, say: a terminal could take it for a line break or an escape sequence) is shown as
    its escape, ``\x1b``. A longer message (one that quotes a 2 MB column name, say) keeps its
    beginning, which names the problem, and its end, which names the fix.

    Parameters
    ----------
    message : str
        The message.
    limit : int, optional
        The number of characters kept (default :data:`MESSAGE_CHARACTERS`).

    Returns
    -------
    str
        The message without line breaks, cut in the middle (marked ``…``) if too long.
    """
    text = _CONTROL.sub(_escape, " ".join(_LINE_BREAK.split(message)))
    if len(text) <= limit:
        return text
    head = (limit * 3) // 4
    tail = limit - head
    return f"{text[:head]} … ({len(text) - limit} characters not shown) … {text[-tail:]}"


# The command line's flag for each keyword argument that messages name; None: Python's names.
_FLAGS: ContextVar[Mapping[str, str] | None] = ContextVar("magalign_flags", default=None)


def option(name: str, value: str | None = None, *, flag_value: str | None = None) -> str:
    """How a message names the option ``name``, in the vocabulary of the caller.

    Parameters
    ----------
    name : str
        The keyword argument, e.g. ``"skip_rows"``.
    value : str, optional
        A value to show with it, as Python source (``"2"``, ``"{'s1': ('bx', 'by', 'bz')}"``).
    flag_value : str, optional
        The same value as the command line writes it (default: ``value``).

    Returns
    -------
    str
        From Python ``skip_rows=2``, or the name alone in backquotes where no value is given;
        from the command line ``--skip-rows 2`` (for a name it has a flag for).
    """
    flags = _FLAGS.get()
    if flags is None or name not in flags:
        return f"`{name}`" if value is None else f"{name}={value}"
    flag = flags[name]
    shown = value if flag_value is None else flag_value
    return f"`{flag}`" if shown is None else f"{flag} {shown}"


@contextlib.contextmanager
def command_line_vocabulary(flags: Mapping[str, str]) -> Iterator[None]:
    """Within the block, :func:`option` names keyword arguments by their flags.

    Parameters
    ----------
    flags : mapping of str to str
        Keyword argument to flag, e.g. ``{"skip_rows": "--skip-rows"}``.
    """
    token = _FLAGS.set(dict(flags))
    try:
        yield
    finally:
        _FLAGS.reset(token)
