"""``magalign fit - --follow``: a calibration of rows read from standard input as they arrive.

The rows are a CSV table with a header line (the columns and options of ``fit`` for files:
``--reference``, ``--sensor``, ``--columns``, ``--delimiter``, ``--unit``, ``--model``,
``--method``, ``--exact``, ``--current``, ``--intrinsic`` with ``--field``, ``--unordered``),
written by a program that reads a serial port, a socket or a log as it grows. They are folded
into an online estimate (:mod:`magalign.online`), and every ``--every`` seconds one line on
standard error gives the rows read and skipped, the estimate and its coverage (the alignment's
excitation ratio, least-seen over best-seen direction; the intrinsic fit's share of the sphere
of directions), or why there is no estimate yet (none with ``--quiet``). No terminal control
codes: the lines are the same in a terminal, a pipe or a file.

The end of the input, or Ctrl-C (SIGINT), ends the stream: the calibration of every row is
written atomically to ``-o`` and the summary printed, exit 0; a fit that the rows still do not
determine writes nothing, says why and exits 1. A row that does not parse (a wrong number of
fields, a value that is not a finite number, a missing one) is skipped and counted in every
line and in the summary. Options that need several passes or the whole file (``--robust``,
``--fit-delay``, ``--array``, ``--sensor-time``, ``--report``, ``--location``) are refused.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import signal
import sys
import time
import warnings
from collections.abc import Iterator
from types import FrameType
from typing import Any, TextIO

import numpy as np

from magalign._atomic import check_outputs, write_text_atomically
from magalign._validation import as_unit
from magalign.calibration.alignment import Alignment
from magalign.calibration.intrinsic import Intrinsic
from magalign.cli.common import EXIT_OK, columns_of
from magalign.errors import DegenerateDataError, FitError, one_line
from magalign.io._csvtext import as_delimiter, as_encoding, detect_delimiter
from magalign.io.columns import sensor_columns
from magalign.models import DEFAULT_ALIGNMENT_MODEL, DEFAULT_METHOD
from magalign.online import OnlineAlignment, OnlineIntrinsic
from magalign.report import alignment_summary, intrinsic_summary

__all__ = ["DEFAULT_EVERY", "REFUSED", "run_follow"]

DEFAULT_EVERY = 1.0
"""Seconds between two lines of progress, by default."""
# Rows parsed before they are folded into the estimate even if no line is due: the memory of
# the rows waiting stays below a few megabytes.
_BATCH_ROWS = 65_536
# Options that follow cannot honour, and why (each a one-line refusal, exit 2).
REFUSED = (
    ("robust", "reweights every row at every pass"),
    ("fit_delay", "searches lags over the whole recording"),
    ("array", "calibrates every sensor in passes of its own"),
    ("sensor_time", "resamples by splines over neighbouring rows"),
    ("time", "goes with --sensor-time"),
    ("report", "plots the whole recording"),
    ("location", "needs the IGRF field model; give --field"),
    ("date", "goes with --location"),
    ("as_logged", "reads drone logs, not a CSV stream"),
    ("workers", "reads a file on the workers of a cluster"),
    ("scheduler", "reads a file on the workers of a cluster"),
)
# Lines of input before the header row are skipped with --skip-rows, as for files.


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def check_follow_options(arguments: argparse.Namespace) -> None:
    """Refuse, in one line, what ``--follow`` cannot do."""
    if arguments.data != "-":
        raise ValueError(
            f"`--follow` reads standard input: give DATA as -, not {arguments.data!r} "
            f"(e.g. tail -f {arguments.data} | magalign fit - --follow ...)."
        )
    for name, why in REFUSED:
        value = getattr(arguments, name, None)
        if value not in (None, False):
            raise ValueError(f"`{_flag(name)}` does not go with --follow: it {why}.")
    if arguments.output != "text":
        raise ValueError("`--output json` does not go with --follow; the summary is text.")
    if arguments.every is not None and not (math.isfinite(arguments.every) and arguments.every > 0):
        raise ValueError(f"`--every` must be a positive number of seconds, got {arguments.every}.")
    if arguments.intrinsic:
        if arguments.sensor is None:
            raise ValueError("`--intrinsic` with --follow calibrates --sensor on its own: name it.")
        for name in ("reference", "model", "method", "exact"):
            if getattr(arguments, name, None) is not None:
                raise ValueError(
                    f"`{_flag(name)}` does not go with --intrinsic (one sensor's own "
                    "calibration, followed); drop it."
                )
    elif arguments.sensor is None or arguments.reference is None:
        raise ValueError("`fit - --follow` needs --reference and --sensor (or --intrinsic).")
    elif arguments.field is not None:
        raise ValueError("`--field` goes with --intrinsic.")


class _Interrupt:
    """SIGINT sets a flag; it interrupts only a wait for input, never an update half done."""

    def __init__(self) -> None:
        self.requested = False
        self.waiting = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True
        if self.waiting:
            raise KeyboardInterrupt


class _Table:
    """The columns of the stream: which fields hold which arrays, and the rows parsed."""

    def __init__(self, header: list[str], arguments: argparse.Namespace) -> None:
        explicit = columns_of(arguments)
        names = (
            {"readings": arguments.sensor}
            if arguments.intrinsic
            else {
                "reference": arguments.reference,
                "sensor": arguments.sensor,
            }
        )
        index = {name: position for position, name in enumerate(header)}
        self.fields: dict[str, list[int]] = {}
        for key, sensor in names.items():
            triplet = sensor_columns(header, sensor, explicit)
            self.fields[key] = [index[column] for column in triplet]
        if getattr(arguments, "current", None):
            if arguments.current not in index:
                raise ValueError(
                    f"No column {arguments.current!r} (--current) in the header; found "
                    f"{', '.join(header)}."
                )
            self.fields["current"] = [index[arguments.current]]
        self.width = len(header)
        self.rows: dict[str, list[list[float]]] = {key: [] for key in self.fields}
        self.read = 0
        self.skipped = 0

    def add(self, fields: list[str]) -> None:
        """One row of text fields: parsed, or counted as skipped."""
        self.read += 1
        if len(fields) != self.width:
            self.skipped += 1
            return
        try:
            values = {
                key: [float(fields[position]) for position in positions]
                for key, positions in self.fields.items()
            }
        except ValueError:
            self.skipped += 1
            return
        if not all(math.isfinite(value) for row in values.values() for value in row):
            self.skipped += 1
            return
        for key, row in values.items():
            self.rows[key].append(row)

    @property
    def waiting(self) -> int:
        return len(next(iter(self.rows.values())))

    def take(self) -> dict[str, np.ndarray[Any, np.dtype[np.float64]]]:
        """The rows parsed since the last call, as arrays."""
        arrays = {}
        for key, rows in self.rows.items():
            array = np.array(rows, dtype=np.float64).reshape(len(rows), -1)
            arrays[key] = array[:, 0] if key == "current" else array
            rows.clear()
        return arrays


def _lines(stream: TextIO, interrupt: _Interrupt) -> Iterator[str]:
    """The lines of the input until its end or SIGINT."""
    while not interrupt.requested:
        interrupt.waiting = True
        try:
            line = stream.readline()
        except KeyboardInterrupt:
            return
        finally:
            interrupt.waiting = False
        if not line:
            return
        yield line


def _estimator(arguments: argparse.Namespace, unit: str) -> OnlineAlignment | OnlineIntrinsic:
    if arguments.intrinsic:
        return OnlineIntrinsic(
            model=arguments.intrinsic,
            field=arguments.field,
            forgetting=arguments.forgetting,
            half_life=arguments.half_life,
            unit=unit,
            sensor_name=arguments.sensor,
            time_ordered=not arguments.unordered,
            current=arguments.current is not None,
            current_name=arguments.current,
        )
    exact = {"sensor": 0.0, "reference": math.inf}
    return OnlineAlignment(
        model=arguments.model or DEFAULT_ALIGNMENT_MODEL,
        method=arguments.method or DEFAULT_METHOD,
        forgetting=arguments.forgetting,
        half_life=arguments.half_life,
        noise_ratio=None if arguments.exact is None else exact[arguments.exact],
        unit=unit,
        reference_name=arguments.reference,
        sensor_name=arguments.sensor,
        time_ordered=not arguments.unordered,
        current=arguments.current is not None,
        current_name=arguments.current,
    )


def _fold(estimator: OnlineAlignment | OnlineIntrinsic, table: _Table) -> None:
    if not table.waiting:
        return
    arrays = table.take()
    if isinstance(estimator, OnlineIntrinsic):
        estimator.update(arrays["readings"], current=arrays.get("current"))
    else:
        estimator.update(arrays["reference"], arrays["sensor"], current=arrays.get("current"))


def _estimate(estimator: OnlineAlignment | OnlineIntrinsic) -> Alignment | Intrinsic:
    if isinstance(estimator, OnlineIntrinsic):
        return estimator.estimate()
    return estimator.estimate()


def progress_text(
    estimator: OnlineAlignment | OnlineIntrinsic, table: _Table, elapsed: float
) -> str:
    """One line: rows, then the estimate and its coverage, or why there is none yet."""
    rows = f"{table.read} row{'' if table.read == 1 else 's'}" + (
        f" ({table.skipped} skipped)" if table.skipped else ""
    )
    head = f"follow {elapsed:7.1f} s: {rows}"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = _estimate(estimator)
    except (DegenerateDataError, FitError) as error:
        return f"{head}; no estimate yet: {one_line(str(error))}"
    unit = fit.unit
    if isinstance(fit, Intrinsic):
        offset = ", ".join(f"{value:+.5g}" for value in fit.offset)
        gains = ", ".join(f"{value:.5g}" for value in np.linalg.eigvalsh(fit.matrix))
        residual = (
            f"{fit.residual_rms:.3g} {unit}"
            if fit.field is not None
            else f"{fit.residual_rms:.3g} of the field"
        )
        return (
            f"{head}; offset ({offset}) {unit}, gains ({gains}), residual {residual}, "
            f"coverage {fit.coverage:.0%} of the sphere"
        )
    angles = ", ".join(f"{value:+.4f}" for value in np.rad2deg(fit.euler))
    residual = ", ".join(f"{value:.3g}" for value in fit.residual_rms)
    stderr = fit.stderr
    spread = ""
    if stderr is not None and fit.model == "rotation":
        spread = " ± (" + ", ".join(f"{value:.1e}" for value in np.rad2deg(stderr)) + ")°"
    elif stderr is not None:
        spread = f", H to ± {float(np.max(stderr[:9])):.1e}"
    coverage = "" if fit.excitation_ratio is None else f", coverage {fit.excitation_ratio:.3f}"
    return f"{head}; Euler ({angles})°{spread}, residual ({residual}) {unit}{coverage}"


def run_follow(arguments: argparse.Namespace) -> int:
    """Read standard input to its end or SIGINT, printing progress; write the calibration."""
    check_follow_options(arguments)
    check_outputs([arguments.out], inputs=[], force=arguments.force)
    unit = as_unit(arguments.unit)
    estimator = _estimator(arguments, unit)
    every = DEFAULT_EVERY if arguments.every is None else float(arguments.every)
    encoding = as_encoding(arguments.encoding) or "utf-8-sig"
    stream = io.TextIOWrapper(sys.stdin.buffer, encoding=encoding, newline="")
    interrupt = _Interrupt()
    previous = signal.signal(signal.SIGINT, interrupt)
    try:
        table = _read(stream, arguments, estimator, every, interrupt)
    finally:
        signal.signal(signal.SIGINT, previous)
    if table is None:
        raise DegenerateDataError("The input ended before its header line: no rows to fit.")
    _fold(estimator, table)
    fit = _estimate(estimator)  # DegenerateDataError or FitError: exit 1, nothing written
    write_text_atomically(arguments.out, fit.to_json(), replace=arguments.force)
    ended = "interrupted (SIGINT)" if interrupt.requested else "the end of the input"
    if isinstance(fit, Intrinsic):
        print(intrinsic_summary(fit))
        print(f"  rows: {table.read} read, {table.skipped} skipped (not parsed or not finite)")
    else:
        print(alignment_summary(fit, rows_read=table.read, rows_skipped=table.skipped))
    print(f"  stream ended: {ended}")
    print(f"wrote {arguments.out}")
    return EXIT_OK


def _read(
    stream: TextIO,
    arguments: argparse.Namespace,
    estimator: OnlineAlignment | OnlineIntrinsic,
    every: float,
    interrupt: _Interrupt,
) -> _Table | None:
    """Every line of the input into the estimate, a progress line every ``every`` seconds."""
    lines = _lines(stream, interrupt)
    skip = arguments.skip_rows
    for _ in range(skip):
        if next(lines, None) is None:
            return None
    header_line = next(lines, None)
    if header_line is None:
        return None
    delimiter = as_delimiter(arguments.delimiter) or detect_delimiter(header_line)
    header = next(csv.reader([header_line], delimiter=delimiter))
    table = _Table([name.strip() for name in header], arguments)
    start = last = time.monotonic()
    for row in csv.reader(lines, delimiter=delimiter):
        if not row:
            continue  # a blank line: no row
        table.add(row)
        now = time.monotonic()
        if now - last >= every:
            _fold(estimator, table)
            if not arguments.quiet:
                print(progress_text(estimator, table, now - start), file=sys.stderr, flush=True)
            last = now
        elif table.waiting >= _BATCH_ROWS:
            _fold(estimator, table)
    return table
