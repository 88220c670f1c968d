"""A progress line on standard error, for work that takes more than about a second."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import TextIO

__all__ = ["ProgressLine", "expected_rows", "format_duration"]

# Silent for the first second: short runs print nothing. Then at most four updates a second.
_DELAY_S = 1.0
_INTERVAL_S = 0.25
# The bytes read from the start of a text file to measure its bytes per row.
_SAMPLE_BYTES = 1 << 20
# Compressed files, whose size says nothing of their rows: their first bytes.
_COMPRESSED = (b"\x1f\x8b", b"BZh", b"\xfd7zXZ\x00", b"\x28\xb5\x2f\xfd", b"PK\x03\x04")


def _stderr() -> TextIO:
    return sys.stderr


def _monotonic() -> float:
    return time.monotonic()


def format_duration(seconds: float) -> str:
    """A duration as ``M:SS`` or ``H:MM:SS``.

    Parameters
    ----------
    seconds : float
        Duration, s; negative values count as 0.

    Returns
    -------
    str
    """
    whole = max(0, round(seconds))
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def expected_rows(path: str | os.PathLike[str]) -> int | None:
    """The number of rows a recording holds, exactly or estimated, or None if unknown.

    A Parquet file's metadata gives its rows; a text file's size divided by the bytes per line
    of its first megabyte estimates them. Compressed files and anything unreadable give None.

    Parameters
    ----------
    path : str or os.PathLike
        The recording.

    Returns
    -------
    int or None
        Rows (lines for text, header included), at least 1, or None.
    """
    try:
        if not os.path.isfile(path):  # a pipe or device is not read here: only its reader reads
            return None
        with open(path, "rb") as file:
            head = file.read(4)
            if head == b"PAR1":
                import pyarrow.parquet as pq

                return max(1, int(pq.ParquetFile(path).metadata.num_rows))
            if head.startswith(_COMPRESSED):
                return None
            size = os.fstat(file.fileno()).st_size
            sample = head + file.read(_SAMPLE_BYTES - len(head))
    except Exception:  # only an estimate: the reader says what is wrong with the file
        return None
    lines = sample.count(b"\n")
    if len(sample) >= size:  # the whole file: exact
        return max(1, lines + (0 if sample.endswith(b"\n") or not sample else 1))
    if lines == 0:
        return None
    return max(1, round(size * lines / len(sample)))


class ProgressLine:
    """Callable that reports work done, rewriting one line of a terminal.

    Where the total is known (:meth:`expect`) the line shows the percentage and an estimate of
    the time left; otherwise the count and the rate. A fit that reads its data several times
    (robust, delay, array fits) reports each pass: a count that starts again from the
    beginning is the next pass, and the percentage and time left are those of the pass. The
    line is cleared at the end. Nothing is written unless the stream is a terminal (or
    ``force``), nor for the first second, nor more than four times a second.

    Parameters
    ----------
    label : str
        What is being done (``"fit"``, ``"apply"``).
    stream : file-like, optional
        Default standard error.
    enabled : bool, optional
        False for ``--quiet``.
    total : int, optional
        Units of work of a pass (rows, or steps), if known; estimates may be exceeded.
    unit : str, optional
        What is counted: ``"rows"`` (shown in millions) or another word such as ``"steps"``.
    force : bool, optional
        Write even if the stream is not a terminal (tests).
    clock : callable, optional
        Monotonic time in seconds (default `time.monotonic`; tests pass a fake one).
    """

    def __init__(
        self,
        label: str,
        *,
        stream: TextIO | None = None,
        enabled: bool = True,
        total: int | None = None,
        unit: str = "rows",
        force: bool = False,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.label = label
        self.stream = _stderr() if stream is None else stream
        terminal = bool(getattr(self.stream, "isatty", lambda: False)())
        self.enabled = enabled and (terminal or force)
        self.clock = _monotonic if clock is None else clock
        self.total = total if total is not None and total > 0 else None
        self.unit = unit
        self.start = self.clock()
        self.pass_start = self.start
        self.last = 0.0
        self.shown = False
        self.width = 0  # characters of the line drawn, to clear it
        self.passes = 1
        self.rows_before = 0  # work of the passes before this one
        self.rows = 0

    def expect(self, total: int | None) -> None:
        """Set the work of a pass (None: unknown)."""
        self.total = total if total is not None and total > 0 else None

    def __call__(self, rows: int) -> None:
        """Report ``rows`` done so far in the current pass."""
        now = self.clock()
        if rows < self.rows:  # counting from the start again: the next pass
            self.passes += 1
            self.rows_before += self.rows
            self.pass_start = now
        self.rows = rows
        if not self.enabled:
            return
        if now - self.start < _DELAY_S or now - self.last < _INTERVAL_S:
            return
        self.last = now
        self._draw(self._text(now, rows, final=False))

    def _count(self, value: int) -> str:
        if self.unit == "rows":
            return f"{value / 1e6:.2f} M"
        return str(value)

    def _text(self, now: float, rows: int, *, final: bool) -> str:
        which = f"pass {self.passes}, " if self.passes > 1 else ""
        if self.total is None:
            rate = (self.rows_before + rows) / max(now - self.start, 1e-9)
            shown_rate = f"{rate / 1e6:.2f} M" if self.unit == "rows" else f"{rate:.1f}"
            return (
                f"{self.label}: {which}{self._count(rows)} {self.unit}, {shown_rate} {self.unit}/s"
            )
        if final:
            percent, left = 100, "0:00"
        else:
            fraction = min(rows / self.total, 1.0)
            # An estimated total may be passed: say 99 % until the end.
            percent = min(int(fraction * 100), 99)
            elapsed = now - self.pass_start
            left = format_duration(elapsed * (1 - fraction) / fraction) if fraction > 0 else "?"
        # At the end the count is the total (an estimated one was only an estimate).
        done = (rows or self.total) if final else rows
        whole = done if final else max(self.total, done)
        return (
            f"{self.label}: {which}{percent} % ({self._count(done)} of "
            f"{self._count(whole)} {self.unit}), {left} left"
        )

    def _draw(self, text: str) -> None:
        self.stream.write("\r" + text.ljust(self.width))
        self.stream.flush()
        self.width = max(self.width, len(text))
        self.shown = True

    def close(self) -> None:
        """Show 100 % where the total is known, then clear the line, if one was drawn."""
        if not self.shown:
            return
        if self.total is not None:
            self._draw(self._text(self.clock(), self.rows, final=True))
        self.stream.write("\r" + " " * self.width + "\r")
        self.stream.flush()
        self.shown = False
