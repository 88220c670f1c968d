"""Atomic file writes: a temporary file in the same folder, renamed into place at the end.

An interrupted write leaves no partial file under the final name, and the rename never crosses
a file system.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def require_folder(path: str | os.PathLike[str]) -> None:
    """Refuse, in one line, an output whose folder does not exist."""
    folder = Path(path).parent
    if not folder.is_dir():
        raise ValueError(
            f"Cannot write {os.fspath(path)!r}: the folder {os.fspath(folder)!r} does not exist."
        )


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds."""
    require_folder(path)
    target = Path(path)
    handle, temporary = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=".partial", dir=target.parent or Path(".")
    )
    os.close(handle)
    # mkstemp creates the file private (0600); give it the permissions of an ordinary new file.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o666 & ~umask)
    temporary_path = Path(temporary)
    try:
        yield temporary_path
        os.replace(temporary_path, target)
    finally:
        temporary_path.unlink(missing_ok=True)


def write_text_atomically(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding="utf-8")
