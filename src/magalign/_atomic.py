"""Outputs: checked before any work, written to a temporary file, moved into place at the end.

Every file magalign writes goes through :func:`atomic_path`, and every command checks its
outputs first with :func:`check_outputs`. The contract (``docs/reliability.md``, "Outputs"):

- An output appears under its final name complete, or not at all. It is written to a temporary
  file beside it, ``.NAME.PID-HOST.RANDOM.partial`` (the writer's process id and a tag of its
  host name), flushed to the disk, then moved into place. Without ``replace`` the move is a hard
  link, which fails if the name exists (or, where a file system has no hard links, a rename that
  does not replace): of two writers of one new file the second is refused, never silently
  replacing the first. With ``replace`` it is a rename over the old file.
- An output is never one of the inputs (compared by device and inode for files that exist, so
  also through other spellings, symbolic and hard links; by resolved path for files that do not
  exist yet), and two outputs of one command are never one file: refused, ``force`` or not.
- An output is a regular file or a name that does not exist yet. A folder, a device, a named
  pipe or a socket is refused, never renamed over nor written to (the output could not be whole
  or absent there). A symbolic link to a regular file, or to a name that does not exist yet, is
  written through: the file it points to is replaced atomically, the link stays a link.
- SIGTERM and SIGHUP while writing remove the temporary file, then act as they would have (the
  handlers are installed only during the write, in the main thread, and restored after). SIGINT
  raises :class:`KeyboardInterrupt`, which removes it likewise. A writer killed by SIGKILL
  cannot clean up: the next write of the same output removes the temporary files of that
  output whose writer, on this host, is no longer alive.
- A failure (permission, read-only or full file system) names the output and the cause in one
  line, never the temporary file.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import signal
import socket
import stat
import sys
import tempfile
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any

from magalign.errors import option

__all__ = [
    "atomic_path",
    "check_outputs",
    "output_target",
    "remove_stale_partials",
    "require_folder",
    "same_file",
    "write_failure",
    "write_text_atomically",
]

PathLike = str | os.PathLike[str]

PARTIAL_SUFFIX = ".partial"
"""The ending of every temporary file."""

# A tag of the host name in the temporary file's name: a process id means something only on the
# host that made it, so a partial file of another host (a shared network folder) is never
# taken for stale.
_HOST_TAG = hashlib.blake2s(socket.gethostname().encode(), digest_size=4).hexdigest()

# The signals whose default action ends the process and which a write cleans up after (SIGINT
# raises KeyboardInterrupt already). SIGHUP does not exist everywhere.
_CLEANUP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name)
)

# link(2) errors that say "this file system has no hard links", not "this name is taken".
_NO_HARD_LINKS = {errno.EPERM, errno.EMLINK, errno.ENOSYS, errno.EXDEV} | {
    getattr(errno, name) for name in ("ENOTSUP", "EOPNOTSUPP") if hasattr(errno, name)
}

# renameat2(2): the current folder, and "fail if the new name exists".
_AT_FDCWD, _RENAME_NOREPLACE = -100, 1

_KINDS = (
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a named pipe (FIFO)"),
    (stat.S_ISSOCK, "a socket"),
)


def _quoted(path: PathLike) -> str:
    return repr(os.fspath(path))


def _exists(path: PathLike) -> str:
    """The refusal of an existing output: the option that allows replacing it, by its name."""
    return f"Output {_quoted(path)} exists; pass {option('force')} to replace it."


def _cause(error: BaseException) -> str:
    """The cause of a failed write, in words, with the fix where there is one."""
    code = error.errno if isinstance(error, OSError) else None
    if code in (errno.EACCES, errno.EPERM):
        return "permission denied; write it to a folder you may write to"
    if code == errno.EROFS:
        return "the file system is read-only; write it elsewhere"
    if code in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
        return "no space left on the device (or the disk quota is reached); free some space"
    if code == errno.EFBIG:
        return "the file is larger than this file system or this process may write"
    if code:
        return os.strerror(code)
    return " ".join(str(error).split()).rstrip(".") or type(error).__name__


def write_failure(path: PathLike, error: BaseException) -> ValueError:
    """The one-line error of a write of ``path`` that failed with ``error``.

    Parameters
    ----------
    path : str or os.PathLike
        The output as the caller named it (not the temporary file).
    error : BaseException
        What the operating system (or pyarrow) said: an OSError's number gives the cause in
        words, another error's message is kept on one line.

    Returns
    -------
    ValueError
        ``Cannot write 'PATH': CAUSE.``, to be raised ``from None``.
    """
    return ValueError(f"Cannot write {_quoted(path)}: {_cause(error)}.")


def require_folder(path: PathLike) -> None:
    """Refuse, in one line, an output whose folder does not exist."""
    folder = Path(path).parent
    if not folder.is_dir():
        raise ValueError(
            f"Cannot write {_quoted(path)}: the folder {_quoted(folder)} does not exist."
        )


def same_file(first: PathLike, second: PathLike) -> bool:
    """Whether two paths name one file: by device and inode, or by resolved path.

    Parameters
    ----------
    first, second : str or os.PathLike
        Any spellings, symbolic or hard links; either may not exist yet.

    Returns
    -------
    bool
        True for the same existing file (also through links), or for the same name once every
        link is resolved (a file that does not exist yet).
    """
    try:
        one, two = os.stat(first), os.stat(second)
    except (OSError, ValueError):
        pass
    else:
        return (one.st_dev, one.st_ino) == (two.st_dev, two.st_ino)
    try:
        return os.path.realpath(first) == os.path.realpath(second)
    except (OSError, ValueError):
        return False


def _kind(mode: int) -> str | None:
    """What a file that is neither regular nor a folder is; None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    for test, kind in _KINDS:
        if test(mode):
            return kind
    return "not a regular file"


def _refuse_special(path: PathLike, mode: int, *, link: bool) -> None:
    """Refuse a device, a named pipe or a socket: never renamed over, never written to."""
    kind = _kind(mode)
    if kind is not None:
        what = f"a link to {kind}" if link else kind
        raise ValueError(
            f"Cannot write {_quoted(path)}: it is {what}, not a regular file; outputs are "
            "written to regular files only (complete or not at all), so give a file name."
        )


def output_target(path: PathLike, *, replace: bool) -> Path:
    """Check an output and return the file to write: ``path``, or where its link points.

    Parameters
    ----------
    path : str or os.PathLike
        The output.
    replace : bool
        Whether an existing regular file may be replaced.

    Returns
    -------
    pathlib.Path
        ``path`` itself, or for a symbolic link the file it points to (written through).

    Raises
    ------
    ValueError
        For a folder, a device, a named pipe or a socket (or a link to one), an existing file
        without ``replace``, or a folder that does not exist.
    """
    given = Path(path)
    try:
        status: os.stat_result | None = os.stat(given)
    except (FileNotFoundError, NotADirectoryError):
        status = None
    except OSError as error:
        raise write_failure(path, error) from None
    link = given.is_symlink()
    if status is not None:
        if stat.S_ISDIR(status.st_mode):
            raise ValueError(f"Cannot write {_quoted(path)}: it is a folder.")
        _refuse_special(path, status.st_mode, link=link)
        if not replace:
            raise ValueError(_exists(path))
    final = Path(os.path.realpath(given)) if link else given
    folder = final.parent
    if not folder.is_dir():
        raise ValueError(
            f"Cannot write {_quoted(path)}: the folder {_quoted(folder)} does not exist."
        )
    return final


def check_outputs(
    outputs: Iterable[PathLike | None],
    *,
    inputs: Iterable[PathLike | None] = (),
    force: bool = False,
) -> None:
    """Check every output of a command before anything is read, computed or written.

    Parameters
    ----------
    outputs : iterable of str, os.PathLike or None
        The files the command will write (None: an optional output not given).
    inputs : iterable of str, os.PathLike or None
        The files it reads; no output may be one of them, even with ``force``.
    force : bool, optional
        Whether existing outputs may be replaced.

    Raises
    ------
    ValueError
        For an output that is an input, two outputs that are one file, or any refusal of
        :func:`output_target`; also for a folder the process may not write to.
    """
    sources = [source for source in inputs if source]
    given: list[PathLike] = []
    for output in outputs:
        if not output:
            continue
        for source in sources:
            if same_file(output, source):
                raise ValueError(
                    f"Output {_quoted(output)} is the input file; write the output to another "
                    "file (the input is never overwritten)."
                )
        for earlier in given:
            if same_file(output, earlier):
                raise ValueError(
                    f"Outputs {_quoted(earlier)} and {_quoted(output)} are one file; give each "
                    "output a file of its own."
                )
        final = output_target(output, replace=force)
        if not os.access(final.parent, os.W_OK | os.X_OK):
            code = errno.EROFS if _read_only(final.parent) else errno.EACCES
            raise write_failure(output, OSError(code, os.strerror(code)))
        given.append(output)


def _read_only(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


def _alive(pid: int) -> bool:
    """Whether process ``pid`` may be running on this host (in doubt: yes)."""
    if pid <= 0 or pid == os.getpid():
        return True
    if sys.platform == "win32":  # os.kill(pid, 0) is not a probe there
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: alive, another user's
        return True
    return True


def _partial_pattern(final: Path) -> re.Pattern[str]:
    # mkstemp's random part is letters, digits and underscores: no dot, so names do not overlap.
    return re.compile(
        rf"\.{re.escape(final.name)}\.(\d+)-{_HOST_TAG}\.[A-Za-z0-9_]+{re.escape(PARTIAL_SUFFIX)}"
    )


def remove_stale_partials(path: PathLike) -> list[Path]:
    """Remove the temporary files of ``path`` left by writers of this host no longer alive.

    A writer killed by SIGKILL (or a power cut) leaves its ``.NAME.PID-HOST.RANDOM.partial``;
    the next write of the same output calls this. Files of a live process, of another host or
    of another output are left alone.

    Parameters
    ----------
    path : str or os.PathLike
        The output (the file written, after links are resolved).

    Returns
    -------
    list of pathlib.Path
        The files removed.
    """
    final = Path(path)
    folder = final.parent
    pattern = _partial_pattern(final)
    removed: list[Path] = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        match = pattern.fullmatch(name)
        if match is None or _alive(int(match.group(1))):
            continue
        with contextlib.suppress(OSError):
            os.unlink(folder / name)
            removed.append(folder / name)
    return removed


class _Interrupted(BaseException):
    """Raised by the signal handler of a write, to unwind it; never seen by callers."""


class _SignalGuard:
    """SIGTERM and SIGHUP during a write: remove the temporary file, then act as before."""

    def __init__(self, temporary: Path):
        self.temporary = temporary
        self.previous: dict[int, Any] = {}
        self.received: int | None = None
        self.deferred = False

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # only the main thread may set handlers; others get the default
        for number in _CLEANUP_SIGNALS:
            previous = signal.getsignal(number)
            if previous is signal.SIG_IGN or previous is None:
                continue  # ignored (nohup) or set outside Python: leave it so
            self.previous[number] = previous
            signal.signal(number, self._handle)

    def _handle(self, number: int, frame: FrameType | None) -> None:
        if self.received is not None:
            return  # already unwinding
        self.received = number
        if self.deferred:
            return  # the file is being moved into place: finish, then act
        self.temporary.unlink(missing_ok=True)
        raise _Interrupted(number)

    def restore(self) -> None:
        """Put the previous handlers back; then act on a signal received meanwhile."""
        for number, previous in self.previous.items():
            signal.signal(number, previous)
        self.previous = {}
        if self.received is not None:
            number, self.received = self.received, None
            signal.raise_signal(number)  # the default action ends the process here
            raise SystemExit(128 + number)  # a handler of the caller's that returned


def _fsync(path: Path) -> None:
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def _sync_folder(folder: Path) -> None:
    with contextlib.suppress(OSError, AttributeError):
        descriptor = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)


def _rename_no_replace(source: Path, target: Path) -> bool:
    """rename(2) that fails if ``target`` exists (Linux renameat2); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        library = ctypes.CDLL(None, use_errno=True)
        renameat2 = library.renameat2
    except (OSError, AttributeError):
        return False
    result = renameat2(
        _AT_FDCWD, os.fsencode(source), _AT_FDCWD, os.fsencode(target), _RENAME_NOREPLACE
    )
    if result == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS) or code in _NO_HARD_LINKS:
        return False
    raise OSError(code, os.strerror(code), os.fspath(target))


def _move_into_place(temporary: Path, final: Path, shown: PathLike, replace: bool) -> None:
    """Move the finished temporary file onto ``final``, replacing only with ``replace``."""
    try:
        if replace:
            with contextlib.suppress(FileNotFoundError):
                # What ``final`` is now, not when the write began: never rename over a device.
                mode = os.lstat(final).st_mode
                if not stat.S_ISDIR(mode):
                    _refuse_special(shown, mode, link=Path(shown).is_symlink())
            os.replace(temporary, final)
            return
        try:
            os.link(temporary, final)  # fails if ``final`` exists: no replacing by accident
            return
        except OSError as error:
            if error.errno not in _NO_HARD_LINKS:
                raise
        if _rename_no_replace(temporary, final):
            return
        # Neither: the check and the rename are two steps on this file system.
        if os.path.lexists(final):
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), os.fspath(final))
        os.replace(temporary, final)
    except FileExistsError:
        raise ValueError(_exists(shown)) from None
    except IsADirectoryError:
        raise ValueError(f"Cannot write {_quoted(shown)}: it is a folder.") from None
    except OSError as error:
        raise write_failure(shown, error) from None


@contextlib.contextmanager
def atomic_path(path: PathLike, *, replace: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it onto ``path`` if the block succeeds.

    Parameters
    ----------
    path : str or os.PathLike
        The output. A symbolic link is written through (the file it points to is replaced).
    replace : bool, optional
        Whether an existing file may be replaced (default True). False: refused if it exists,
        whether it did when the block began or appeared while the block ran.

    Yields
    ------
    pathlib.Path
        The temporary file (created empty), to be written by the block.

    Raises
    ------
    ValueError
        For an output that :func:`output_target` refuses, and for a failed write (named by
        ``path`` and the cause).
    """
    final = output_target(path, replace=replace)
    remove_stale_partials(final)
    try:
        handle, name = tempfile.mkstemp(
            prefix=f".{final.name}.{os.getpid()}-{_HOST_TAG}.",
            suffix=PARTIAL_SUFFIX,
            dir=final.parent,
        )
    except OSError as error:
        raise write_failure(path, error) from None
    os.close(handle)
    temporary = Path(name)
    guard = _SignalGuard(temporary)
    try:
        # mkstemp makes the file private (0600); give it the permissions of a new file.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        guard.install()
        try:
            yield temporary
        except OSError as error:
            if error.filename is not None and os.fspath(error.filename) == name:
                raise write_failure(path, error) from None
            raise
        guard.deferred = True
        try:
            _fsync(temporary)  # a delayed write error (a full disk, a network share) shows here
        except OSError as error:
            raise write_failure(path, error) from None
        _move_into_place(temporary, final, path, replace)
        _sync_folder(final.parent)
    finally:
        temporary.unlink(missing_ok=True)
        guard.restore()


def write_text_atomically(path: PathLike, text: str, *, replace: bool = True) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The output (see :func:`atomic_path`).
    text : str
        The whole content.
    replace : bool, optional
        Whether an existing file may be replaced (default True).
    """
    with atomic_path(path, replace=replace) as temporary:
        try:
            temporary.write_text(text, encoding="utf-8")
        except OSError as error:
            raise write_failure(path, error) from None
