"""What the log readers' packages print, kept off the terminal."""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from collections.abc import Iterator

__all__ = ["captured_output"]


@contextlib.contextmanager
def captured_output(into: list[str]) -> Iterator[None]:
    """Standard output and error, down to the file descriptors, gathered into ``into``.

    pymavlink and pyulog print what they skip (bad headers, unknown types, damaged data),
    pymavlink's compiled indexer straight to the file descriptors; the lines become one note
    instead of pages on the terminal.
    """
    streams = (sys.stdout, sys.stderr)
    for stream in streams:
        with contextlib.suppress(Exception):
            stream.flush()
    saved: list[int] = []
    with tempfile.TemporaryFile(mode="w+b") as sink:
        try:
            for fd in (1, 2):
                saved.append(os.dup(fd))
                os.dup2(sink.fileno(), fd)
        except OSError:  # no such descriptors (an embedding host): print through
            for fd, copy in zip((1, 2), saved, strict=False):
                os.dup2(copy, fd)
                os.close(copy)
            saved = []
        text = io.StringIO()
        try:
            with contextlib.redirect_stdout(text), contextlib.redirect_stderr(text):
                yield
        finally:
            for fd, copy in zip((1, 2), saved, strict=True):
                os.dup2(copy, fd)
                os.close(copy)
            sink.seek(0)
            into.append(sink.read().decode("utf-8", "replace") + text.getvalue())
