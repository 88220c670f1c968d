"""Outputs: nothing is ever overwritten, replaced or left half-written (issue 10).

One group of tests per item of the issue, each named after it: inputs overwritten, special files
replaced, races, partial files left, failure messages. The signal tests run the command line in
a subprocess on a recording large enough that the write is in progress when the signal comes.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import signal
import stat
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import magalign as ma
from magalign import _atomic
from magalign._atomic import (
    atomic_path,
    check_outputs,
    remove_stale_partials,
    same_file,
    write_text_atomically,
)
from magalign.cli import main

pa = pytest.importorskip("pyarrow")
pacsv = pytest.importorskip("pyarrow.csv")

from magalign.io.files import write_columns  # noqa: E402  (needs pyarrow)
from magalign.io.tables import open_writer  # noqa: E402

POSIX = pytest.mark.skipif(sys.platform == "win32", reason="POSIX files and signals")

# Rows of the recording the signal tests apply: about 55 MB of CSV, written in about a second,
# long enough to be caught in the middle of the write, short enough for a test of seconds.
BIG_ROWS = 500_000
# How long a subprocess may take to start writing, or to finish, before the test gives up.
PATIENCE_S = 60.0


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main([str(part) for part in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def partials(folder: Path) -> list[str]:
    return sorted(name for name in os.listdir(folder) if name.endswith(".partial"))


def digest(path: Path) -> bytes:
    return path.read_bytes()


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    data = tmp_path / "data.csv"
    code = main(["simulate", "-o", str(data), "--samples", "200", "--seed", "3"])
    assert code == 0
    return data


@pytest.fixture
def calibration(tmp_path: Path, recording: Path) -> Path:
    cal = tmp_path / "cal.json"
    code = main(["fit", str(recording), "--reference", "s1", "--sensor", "s2", "-o", str(cal)])
    assert code == 0
    return cal


@pytest.fixture(scope="module")
def big(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A large recording (sensors a, b) and a calibration of b onto a."""
    folder = tmp_path_factory.mktemp("big")
    rng = np.random.default_rng(8)
    columns = {f"{name}_{axis}": rng.normal(0.0, 3e4, BIG_ROWS) for name in "ab" for axis in "xyz"}
    data = folder / "big.csv"
    write_columns(data, columns)
    sim = ma.simulate(100, misalignment=[0.01, 0.0, 0.0], rng=9)
    fit = ma.fit_alignment(sim.reference, sim.sensor)
    fit = type(fit).from_dict({**fit.to_dict(), "reference_name": "a", "sensor_name": "b"})
    cal = folder / "cal.json"
    ma.save(fit, cal)
    return data, cal


def _default_hangup() -> None:
    """In the child: SIGHUP's default action, even where the tests run under ``nohup``."""
    signal.signal(signal.SIGHUP, signal.SIG_DFL)


def start_apply(data: Path, cal: Path, out: Path, *extra: str) -> subprocess.Popen[str]:
    command = [sys.executable, "-m", "magalign", "apply", str(data), "-c", str(cal)]
    return subprocess.Popen(
        [*command, "-o", str(out), "--quiet", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # An ignored SIGHUP is inherited: a command run under nohup rightly ignores it.
        preexec_fn=_default_hangup if hasattr(signal, "SIGHUP") else None,
    )


def wait_for_partial(folder: Path, process: subprocess.Popen[str], count: int = 1) -> None:
    """Wait until ``count`` temporary files beside the output hold data."""
    deadline = time.monotonic() + PATIENCE_S
    while time.monotonic() < deadline:
        names = partials(folder)
        sizes = []
        for name in names:
            with contextlib.suppress(FileNotFoundError):  # moved into place meanwhile
                sizes.append(os.path.getsize(folder / name))
        if len(sizes) >= count and all(size > 0 for size in sizes):
            return
        if process.poll() is not None:
            break
        time.sleep(0.005)
    raise AssertionError(f"the write was not caught in progress: {process.poll()=}")


def write_meanwhile(out: Path, *, replace: bool, meanwhile: Callable[[], object]) -> None:
    """Write ``out`` atomically; ``meanwhile`` acts as another process would during the write."""
    with atomic_path(out, replace=replace) as temporary:
        temporary.write_text("mine\n")
        meanwhile()


# ---------------------------------------------------------------- inputs overwritten


def spellings(tmp_path: Path, target: Path) -> dict[str, Path]:
    """The same file under other names: another spelling, a symbolic link, a hard link."""
    (tmp_path / "sub").mkdir(exist_ok=True)
    link, hard = tmp_path / f"link-{target.name}", tmp_path / f"hard-{target.name}"
    link.symlink_to(target)
    os.link(target, hard)
    return {
        "itself": target,
        "spelled otherwise": tmp_path / "sub" / ".." / target.name,
        "symbolic link": link,
        "hard link": hard,
    }


@POSIX
@pytest.mark.parametrize("array", [False, True], ids=["pair", "array"])
def test_inputs_overwritten_fit_refuses_its_recording_as_output(tmp_path, recording, capsys, array):
    before = digest(recording)
    options = ["--array"] if array else ["--reference", "s1", "--sensor", "s2"]
    for how, out in spellings(tmp_path, recording).items():
        code, _, err = run(["fit", recording, *options, "-o", out, "--force"], capsys)
        assert code == 2, how
        assert "is the input file" in one_line(err), how
        assert digest(recording) == before, how


@POSIX
def test_inputs_overwritten_apply_refuses_its_calibration_as_output(
    tmp_path, recording, calibration, capsys
):
    before = digest(calibration)
    for how, out in spellings(tmp_path, calibration).items():
        code, _, err = run(["apply", recording, "-c", calibration, "-o", out, "--force"], capsys)
        assert code == 2, how
        assert "is the input file" in one_line(err), how
        assert digest(calibration) == before, how
    # And the recording, read through a link, is never the output either.
    link = tmp_path / "alias.csv"
    link.symlink_to(recording)
    data = digest(recording)
    code, _, err = run(["apply", link, "-c", calibration, "-o", recording, "--force"], capsys)
    assert code == 2
    assert "is the input file" in one_line(err)
    assert digest(recording) == data


@POSIX
def test_inputs_overwritten_simulate_refuses_one_file_for_both_outputs(tmp_path, capsys):
    out = tmp_path / "x.csv"
    (tmp_path / "sub").mkdir()
    for truth in (out, tmp_path / "sub" / ".." / "x.csv"):
        code, _, err = run(["simulate", "-o", out, "--samples", "50", "--truth", truth], capsys)
        assert code == 2
        assert re.search(r"Outputs '.*x\.csv' and '.*x\.csv' are one file", one_line(err))
        assert not out.exists()
    # Existing, with --force: the two names of one file through a link or a hard link.
    out.write_text("keep me\n")
    link, hard = tmp_path / "link.json", tmp_path / "hard.json"
    link.symlink_to(out)
    os.link(out, hard)
    for truth in (link, hard):
        argv = ["simulate", "-o", out, "--samples", "50", "--truth", truth, "--force"]
        code, _, err = run(argv, capsys)
        assert code == 2
        assert "are one file" in one_line(err)
        assert out.read_text() == "keep me\n"


def test_inputs_overwritten_simulate_refuses_its_matrix_as_output(tmp_path, capsys):
    matrix = tmp_path / "h.json"
    matrix.write_text("[[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n")
    argv = ["simulate", "-o", tmp_path / "x.csv", "--truth", matrix, "--force"]
    code, _, err = run([*argv, "--misalignment-matrix", matrix, "--samples", "50"], capsys)
    assert code == 2
    assert "is the input file" in one_line(err)
    assert matrix.read_text() == "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n"
    assert not (tmp_path / "x.csv").exists()


@POSIX
def test_inputs_overwritten_same_file_compares_inodes_then_resolved_paths(tmp_path):
    first = tmp_path / "a.csv"
    first.write_text("a\n")
    other = tmp_path / "b.csv"
    other.write_text("a\n")  # the same bytes, another file
    assert same_file(first, tmp_path / "." / "a.csv")
    assert not same_file(first, other)
    dangling = tmp_path / "dangling.csv"
    dangling.symlink_to(tmp_path / "new.csv")
    assert same_file(dangling, tmp_path / "new.csv")  # neither exists: by resolved path
    assert not same_file(tmp_path / "new.csv", tmp_path / "newer.csv")
    with pytest.raises(ValueError, match=r"^Output '.*a\.csv' is the input file"):
        check_outputs([first], inputs=[None, other, tmp_path / "a.csv"], force=True)
    check_outputs([other, None], inputs=[first], force=True)  # distinct: accepted


# ---------------------------------------------------------------- special files replaced


@POSIX
@pytest.mark.parametrize("force", [False, True], ids=["plain", "force"])
def test_special_files_replaced_never_a_device_or_a_link_to_one(
    tmp_path, recording, calibration, capsys, force
):
    link = tmp_path / "null.csv"
    link.symlink_to(os.devnull)
    flags = ["--force"] if force else []
    for out, kind in ((Path(os.devnull), "a character device"), (link, "a link to a character")):
        code, _, err = run(["apply", recording, "-c", calibration, "-o", out, *flags], capsys)
        assert code == 2
        line = one_line(err)
        assert f"it is {kind}" in line
        assert "not a regular file" in line
        assert stat.S_ISCHR(os.stat(os.devnull).st_mode)
        code, _, err = run(
            ["fit", recording, "--reference", "s1", "--sensor", "s2", "-o", out, *flags], capsys
        )
        assert code == 2
        assert "not a regular file" in one_line(err)
    assert link.is_symlink()
    assert os.readlink(link) == os.devnull
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)


@POSIX
def test_special_files_replaced_never_a_named_pipe(tmp_path, recording, calibration, capsys):
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    code, _, err = run(["apply", recording, "-c", calibration, "-o", fifo, "--force"], capsys)
    assert code == 2
    assert "it is a named pipe (FIFO), not a regular file" in one_line(err)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert partials(tmp_path) == []
    argv = ["simulate", "-o", tmp_path / "x.csv", "--truth", fifo, "--force", "--samples", "50"]
    code, _, err = run(argv, capsys)
    assert code == 2
    assert "named pipe" in one_line(err)
    assert not (tmp_path / "x.csv").exists()  # refused before the recording was written


@POSIX
def test_special_files_replaced_not_even_one_that_appears_during_the_write(tmp_path):
    out = tmp_path / "out.json"
    with pytest.raises(ValueError, match=r"it is a named pipe \(FIFO\), not a regular file"):
        write_meanwhile(out, replace=True, meanwhile=lambda: os.mkfifo(out))  # another process
    assert stat.S_ISFIFO(os.lstat(out).st_mode)
    assert partials(tmp_path) == []


@POSIX
def test_special_files_replaced_a_link_to_a_regular_file_is_written_through(
    tmp_path, recording, calibration, capsys
):
    (tmp_path / "store").mkdir()
    target = tmp_path / "store" / "corrected.csv"
    link = tmp_path / "out.csv"
    link.symlink_to(target)  # dangling: the file it names is created
    code, _, err = run(["apply", recording, "-c", calibration, "-o", link], capsys)
    assert code == 0, err
    assert link.is_symlink()
    assert target.is_file()
    first = target.read_bytes()
    assert first.startswith(b"t,s1_x")
    code, _, err = run(["apply", recording, "-c", calibration, "-o", link], capsys)
    assert code == 2
    assert "exists; pass `--force`" in one_line(err)
    target.write_text("old\n")
    code, _, err = run(["apply", recording, "-c", calibration, "-o", link, "--force"], capsys)
    assert code == 0, err
    assert link.is_symlink()  # the link stays a link
    assert os.readlink(link) == str(target)
    assert target.read_bytes() == first  # the file it points to is replaced
    assert partials(tmp_path) == partials(tmp_path / "store") == []


@POSIX
def test_special_files_replaced_demo_refuses_a_device_among_its_files(tmp_path, capsys):
    folder = tmp_path / "demo"
    folder.mkdir()
    (folder / "table1.csv").symlink_to(os.devnull)
    code, out, err = run(["demo", "--out", folder, "--samples", "200"], capsys)
    assert code == 2
    assert "table1.csv': it is a link to a character device" in one_line(err)
    assert out == ""  # refused before any work
    assert os.listdir(folder) == ["table1.csv"]


# ---------------------------------------------------------------- races


def test_races_the_second_writer_of_a_new_file_is_refused(tmp_path):
    out = tmp_path / "out.csv"
    schema = pa.schema([("a", pa.float64())])
    first, second = open_writer(out, schema), open_writer(out, schema)  # both: out is absent
    first.write_table(pa.table({"a": [1.0]}))
    second.write_table(pa.table({"a": [2.0]}))
    first.close()
    with pytest.raises(ValueError, match=r"^Output '.*out\.csv' exists; pass `force` to replace"):
        second.close()
    assert out.read_text() == "a\n1\n"  # the first one's, whole
    assert partials(tmp_path) == []


def test_races_a_file_made_during_the_write_is_kept_without_force(tmp_path):
    out = tmp_path / "cal.json"
    with pytest.raises(ValueError, match=r"^Output '.*cal\.json' exists; pass `force`"):
        write_meanwhile(out, replace=False, meanwhile=lambda: out.write_text("theirs\n"))
    assert out.read_text() == "theirs\n"
    assert partials(tmp_path) == []
    write_text_atomically(out, "mine\n", replace=True)
    assert out.read_text() == "mine\n"


@POSIX
@pytest.mark.parametrize("rename", [True, False], ids=["renameat2", "check-then-rename"])
def test_races_without_hard_links_a_new_file_is_still_not_replaced(tmp_path, monkeypatch, rename):
    """On a file system without hard links (FAT, some network shares): rename, not replacing."""

    def no_link(source: object, target: object) -> None:
        raise OSError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(_atomic.os, "link", no_link)
    if not rename:
        monkeypatch.setattr(_atomic, "_rename_no_replace", lambda source, target: False)
    out = tmp_path / "out.txt"
    write_text_atomically(out, "first\n", replace=False)
    assert out.read_text() == "first\n"
    new = tmp_path / "new.txt"
    with pytest.raises(ValueError, match=r"^Output '.*new\.txt' exists; pass `force`"):
        write_meanwhile(new, replace=False, meanwhile=lambda: new.write_text("theirs\n"))
    assert new.read_text() == "theirs\n"
    assert partials(tmp_path) == []


@POSIX
def test_races_two_concurrent_applies_one_wins_the_other_is_refused(tmp_path, big):
    data, cal = big
    out = tmp_path / "out.csv"
    for _attempt in range(3):
        processes = [start_apply(data, cal, out) for _ in range(2)]
        try:
            wait_for_partial(tmp_path, processes[0], count=2)  # both writing at once
            overlapped = True
        except AssertionError:
            overlapped = False
        results = [process.communicate(timeout=PATIENCE_S) for process in processes]
        codes = sorted(process.returncode for process in processes)
        if overlapped:
            break
        out.unlink(missing_ok=True)
    else:
        pytest.fail("the two applies never wrote at the same time")
    assert codes == [0, 2], results
    refused = [
        err for process, (_, err) in zip(processes, results, strict=True) if process.returncode == 2
    ]
    assert re.search(r"Output '.*out\.csv' exists; pass `--force`", one_line(refused[0]))
    table = pacsv.read_csv(out)
    assert table.num_rows == BIG_ROWS
    assert partials(tmp_path) == []


# ---------------------------------------------------------------- partial files left


@POSIX
@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_partial_files_left_none_after_sigterm_or_sighup(tmp_path, big, name):
    data, cal = big
    number = getattr(signal, name)
    out = tmp_path / "out.csv"
    process = start_apply(data, cal, out)
    try:
        wait_for_partial(tmp_path, process)
        process.send_signal(number)
        _, err = process.communicate(timeout=PATIENCE_S)
    finally:
        if process.poll() is None:
            process.kill()
    # Ended by the signal itself, as it would have been (a shell reports 128 + signum).
    assert process.returncode == -number, err
    assert "Traceback" not in err
    assert not out.exists()
    assert partials(tmp_path) == []


@POSIX
def test_partial_files_left_by_sigkill_are_removed_by_the_next_run(tmp_path, big):
    data, cal = big
    out = tmp_path / "out.csv"
    process = start_apply(data, cal, out)
    try:
        wait_for_partial(tmp_path, process)
        process.kill()
        process.communicate(timeout=PATIENCE_S)
    finally:
        if process.poll() is None:
            process.kill()
    left = partials(tmp_path)
    assert len(left) == 1
    assert left[0].startswith(f".out.csv.{process.pid}-")
    assert not out.exists()
    # The next write of the same output finds it stale (its writer is gone) and removes it.
    rerun = start_apply(data, cal, out)
    _, err = rerun.communicate(timeout=PATIENCE_S)
    assert rerun.returncode == 0, err
    assert partials(tmp_path) == []
    assert pacsv.read_csv(out).num_rows == BIG_ROWS


def dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


@POSIX
def test_partial_files_left_only_stale_ones_of_this_output_and_host_are_removed(tmp_path):
    out = tmp_path / "out.csv"
    host = _atomic._HOST_TAG
    other_host = "0" * 8 if host != "0" * 8 else "1" * 8
    dead, alive = dead_pid(), os.getppid()
    names = {
        "stale": f".out.csv.{dead}-{host}.ab_c12.partial",
        "alive": f".out.csv.{alive}-{host}.xyz.partial",
        "mine": f".out.csv.{os.getpid()}-{host}.xyz.partial",
        "other host": f".out.csv.{dead}-{other_host}.xyz.partial",
        "other output": f".out.csv.old.{dead}-{host}.xyz.partial",
        "older naming": ".out.csv.k2j3h4.partial",
    }
    for name in names.values():
        (tmp_path / name).write_text("x")
    removed = remove_stale_partials(out)
    assert removed == [tmp_path / names["stale"]]
    kept = {name for key, name in names.items() if key != "stale"}
    assert set(partials(tmp_path)) == kept
    write_text_atomically(out, "a\n")  # every write does it; and finds nothing more
    assert set(partials(tmp_path)) == kept


@POSIX
def test_partial_files_left_none_and_handlers_restored_in_process(tmp_path):
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGHUP)
    out = tmp_path / "out.txt"
    with atomic_path(out) as temporary:
        assert temporary.name.startswith(f".out.txt.{os.getpid()}-")
        assert signal.getsignal(signal.SIGTERM) is not before[0]  # installed while writing
        temporary.write_text("a\n")
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGHUP)) == before
    assert out.read_text() == "a\n"
    assert partials(tmp_path) == []


@POSIX
@pytest.mark.parametrize(
    ("setup", "code", "printed", "written"),
    [
        # A handler of the caller's runs, the write is abandoned, the exit code is 128 + 15.
        ("signal.signal(signal.SIGTERM, lambda *_: print('handled', flush=True))", 143, True, 0),
        # An ignored signal (nohup) stays ignored: the write completes.
        ("signal.signal(signal.SIGTERM, signal.SIG_IGN)", 0, False, 1),
    ],
    ids=["caller-handler", "ignored"],
)
def test_partial_files_left_none_whatever_the_callers_handler(
    tmp_path, setup, code, printed, written
):
    out = tmp_path / "out.csv"
    script = textwrap.dedent(
        f"""
        import os, signal
        import pyarrow as pa
        from magalign.io.tables import open_writer
        {setup}
        table = pa.table({{"a": [1.0, 2.0]}})
        with open_writer({str(out)!r}, table.schema) as writer:
            writer.write_table(table)
            os.kill(os.getpid(), signal.SIGTERM)
            writer.write_table(table)
        """
    )
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=False
    )
    assert result.returncode == code, result.stderr
    assert ("handled" in result.stdout) is printed
    assert "Traceback" not in result.stderr
    assert out.exists() is bool(written)
    assert partials(tmp_path) == []


# ---------------------------------------------------------------- failure messages


def test_failure_messages_read_only_folder_names_the_output(tmp_path, monkeypatch, capsys):
    data = tmp_path / "data.csv"
    assert main(["simulate", "-o", str(data), "--samples", "200"]) == 0
    out = tmp_path / "out.csv"
    # A folder that may not be written (root may write anywhere, so the refusal is simulated).
    monkeypatch.setattr(_atomic.os, "access", lambda path, mode: False)
    code, _, err = run(["fit", data, "--reference", "s1", "--sensor", "s2", "-o", out], capsys)
    assert code == 2
    line = one_line(err)
    assert re.search(
        r"Cannot write '.*out\.csv': (permission denied|the file system is read-o)", line
    )
    assert ".partial" not in line
    monkeypatch.undo()

    def refused(*args: object, **kwargs: object) -> None:
        raise PermissionError(
            errno.EACCES, "Permission denied", str(tmp_path / ".out.csv.x.partial")
        )

    monkeypatch.setattr(_atomic.tempfile, "mkstemp", refused)
    code, _, err = run(["simulate", "-o", out, "--samples", "50"], capsys)
    assert code == 2
    line = one_line(err)
    assert re.fullmatch(
        r"magalign: error: Cannot write '.*out\.csv': permission denied; write it to a folder "
        r"you may write to\.",
        line,
    )
    assert not out.exists()


def test_failure_messages_full_disk_names_the_output(tmp_path, monkeypatch, capsys):
    data = tmp_path / "data.csv"
    assert main(["simulate", "-o", str(data), "--samples", "200"]) == 0
    out = tmp_path / "cal.json"

    def full(descriptor: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_atomic.os, "fsync", full)  # the delayed write error of a full disk
    code, _, err = run(["fit", data, "--reference", "s1", "--sensor", "s2", "-o", out], capsys)
    assert code == 2
    line = one_line(err)
    assert re.search(r"Cannot write '.*cal\.json': no space left on the device", line)
    assert not out.exists()
    assert partials(tmp_path) == []


@POSIX
@pytest.mark.parametrize("output", ["out.csv", "out.parquet", "cal.json"])
def test_failure_messages_file_too_large_names_the_output(tmp_path, big, output):
    """A real write that fails midway (a file size limit, as a full disk would): one line."""
    data, cal = big
    out = tmp_path / output
    if output.endswith(".json"):
        command = ["fit", str(data), "--reference", "a", "--sensor", "b"]
        limit = 1000  # smaller than any calibration
    else:
        command = ["apply", str(data), "-c", str(cal)]
        limit = 1 << 20
    script = textwrap.dedent(
        f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of death
        resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
        from magalign.cli import main
        sys.exit(main({[*command, "-o", str(out), "--quiet"]!r}))
        """
    )
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=False
    )
    assert result.returncode == 2, result.stderr
    line = one_line(result.stderr)
    assert re.fullmatch(
        rf"magalign: error: Cannot write '{re.escape(str(out))}': the file is larger than this "
        r"file system or this process may write\.",
        line,
    )
    assert not out.exists()
    assert partials(tmp_path) == []
