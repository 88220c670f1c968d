"""A progress line on standard error, for work that takes more than about a second."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["ProgressLine"]

# Silent for the first second: short runs print nothing. Then at most four updates a second.
_DELAY_S = 1.0
_INTERVAL_S = 0.25


class ProgressLine:
    """Callable that reports rows processed, rewriting one line of a terminal.

    A fit that reads its data several times (robust, delay, array fits) reports each pass: a
    count that starts again from the beginning is the next pass.

    Parameters
    ----------
    label : str
        What is being done (``"fit"``, ``"apply"``).
    stream : file-like, optional
        Default standard error. Nothing is written unless it is a terminal.
    enabled : bool, optional
        False for ``--quiet``.
    """

    def __init__(self, label: str, *, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled and bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.monotonic()
        self.last = 0.0
        self.shown = False
        self.passes = 1
        self.rows_before = 0  # rows of the passes before this one
        self.rows = 0

    def __call__(self, rows: int) -> None:
        """Report ``rows`` processed so far in the current pass."""
        if rows < self.rows:  # counting from the start again: the next pass
            self.passes += 1
            self.rows_before += self.rows
        self.rows = rows
        if not self.enabled:
            return
        now = time.monotonic()
        elapsed = now - self.start
        if elapsed < _DELAY_S or now - self.last < _INTERVAL_S:
            return
        self.last = now
        rate = (self.rows_before + rows) / elapsed / 1e6
        which = f"pass {self.passes}, " if self.passes > 1 else ""
        self.stream.write(f"\r{self.label}: {which}{rows / 1e6:.2f} M rows, {rate:.2f} M rows/s ")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        """End the line, if one was drawn."""
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
