"""Speed and memory of ``magalign fit`` and ``magalign apply`` on a large file, in one run.

1. A CSV recording of about ``--gigabytes`` GB (default 2) is generated in a temporary folder
   (``--dir``, default the system's), chunk by chunk: columns ``t, s1_x, ..., s2_z``, two
   sensors turned in a uniform 50,000 nT field, ``s1 = H @ s2`` with a misalignment of
   (0.8°, -0.5°, 0.3°), 1 nT of noise on every component.
2. The I/O floor: a plain pyarrow streaming read of the file (``pyarrow.csv.open_csv`` with its
   defaults and the column types of the first block held;
   ``ParquetFile(pre_buffer=False).iter_batches``), written with ``ParquetWriter`` and its
   defaults (snappy) in row groups of 2**20 rows, as magalign's writer does. The floor's
   CSV→Parquet output is the Parquet copy of the recording that the Parquet cases read.
3. ``magalign.io.files.apply_file`` timed in-process, CSV→Parquet and Parquet→Parquet, against
   the floor of the same input format.
4. ``magalign fit`` and ``magalign apply`` as command-line processes (``python -m magalign``):
   wall time, start-up included.
5. Every path of ``magalign fit`` on one Parquet recording of ``--rows`` rows (default
   5,000,000), side by side: plain; ``--robust tukey`` (reweighted passes); ``--fit-delay
   --rate 100``; ``--time t --sensor-time t_s`` (the sensor's own clock); ``--array --field
   50000`` (every sensor calibrated from raw readings). The recording is made so that every
   path has something to do: the array turns smoothly at 100 Hz (the field's elevation in the
   array frame turns at 30°/s and its azimuth at 7.3°/s, so that its direction sweeps the
   whole sphere and the turning axis keeps changing in the sensors' frame, which tells a delay
   from a misalignment); ``s1`` reads the field; ``s2`` is a raw sensor read 3 ms (0.3 samples)
   later, ``t_s = t + 0.003``, with offsets of a few hundred nT, gains of a few percent and the
   misalignment above; 1 nT of noise on every component. Each path runs in a child of its own
   that calls the command line's ``main`` with the passes over the file counted (a wrapper
   around ``FileSource.chunks``, which costs no memory); the plain fit also runs as ``python -m
   magalign`` without it, and its peak is the one every path is held to. Target: every path's
   peak within 100 MB of it. The table also gives the largest error of the sensor's fitted
   matrix (for ``--array``, of its intrinsic calibration and alignment together, carried into
   the reference's raw frame) against the truth, to show that each path did its work: the
   paths that ignore the 3 ms lag (plain, robust, array) keep an error of a few 1e-4 from it,
   which the delay and clock paths remove; the pair paths' default linear model, which has no
   offset, keeps about 1e-4 from the offset of ``s2``. Each path runs once unless
   ``--repeats``.

Every case runs in a process of its own, so that its peak resident memory (``ru_maxrss`` of that
child, from ``os.wait4``) is its own; the in-process cases time only the work inside the child.
Targets: peak memory under 300 MB for ``fit`` and ``apply``; Parquet→Parquet ``apply_file`` within
1.5x of the floor; every fit path's peak within 100 MB of the plain fit's.

Each case of 2-4 runs ``--repeats`` times (default 3 below 1 GB, where a run takes a second,
else 1); the table shows the best time and the largest peak.

Run: ``python benchmarks/bench_io.py [--gigabytes 2.0] [--rows 5000000] [--dir DIR] [--keep]
[--repeats N] [--fit-paths-only]``; ``--gigabytes 0.2 --rows 200000`` for a quick run. The
generated files are removed at the end unless ``--keep``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the parent never imports numpy (see `run`)
    import numpy as np

TARGET_PEAK_BYTES = 300e6
TARGET_PARQUET_RATIO = 1.5
CHUNK_ROWS = 1 << 20
FIELD_NT = 50_000.0
NOISE_NT = 1.0
MISALIGNMENT_DEGREES = (0.8, -0.5, 0.3)
RATE_HZ = 100.0
COLUMNS = ("t", "s1_x", "s1_y", "s1_z", "s2_x", "s2_y", "s2_z")
ROW_GROUP_ROWS = 1 << 20
MIB = 2**20

# The recording of the fit paths (see the module's docstring, item 5).
PATHS_ROWS = 5_000_000
PATHS_COLUMNS = ("t", "t_s", "s1_x", "s1_y", "s1_z", "s2_x", "s2_y", "s2_z")
ELEVATION_DEG_S = 30.0
AZIMUTH_DEG_S = 7.3  # 73/300 of the elevation's rate: the sweep repeats only every hour
SENSOR_LAG_S = 0.003  # s2 is read this long after s1: 0.3 samples at 100 Hz
S2_OFFSET_NT = (300.0, -200.0, 150.0)
S2_GAINS = (1.03, 0.98, 1.02)
TARGET_PATH_EXCESS_BYTES = 100e6
PAIR = ("--reference", "s1", "--sensor", "s2")
FIT_PATHS = (
    ("plain", [*PAIR]),
    ("robust", [*PAIR, "--robust", "tukey"]),
    ("delay", [*PAIR, "--fit-delay", "--rate", f"{RATE_HZ:g}"]),
    ("clocks", [*PAIR, "--time", "t", "--sensor-time", "t_s"]),
    ("array", ["--array", "--field", f"{FIELD_NT:g}"]),
)


# --- the work of one child process ----------------------------------------------------------


def floor(source: str, out: str) -> int:
    """Stream ``source`` (CSV or Parquet) into a Parquet file with plain pyarrow; rows copied.

    The output has row groups of ``ROW_GROUP_ROWS`` rows, pyarrow's usual size, and
    ``ParquetWriter``'s defaults otherwise (snappy, dictionary pages that fall back to plain).
    magalign's writer (``magalign.io.tables``) makes smaller row groups (at most 2**18 rows or
    8 MiB of batches, for its memory) and dictionary-encodes no floating-point column, which
    costs pyarrow's default writer time and memory on sensor values; with those defaults, many
    small row groups would cost the floor more, through the dictionary pages, and not measure
    I/O.
    """
    import pyarrow as pa
    import pyarrow.csv as csv
    import pyarrow.parquet as pq

    if source.endswith(".csv"):
        # The types that pyarrow infers from the first block, given for the whole file (as
        # magalign does): pyarrow converts faster to a type it is told than to one it inferred.
        schema = csv.open_csv(source).schema
        types = dict(zip(schema.names, schema.types, strict=True))
        batches = csv.open_csv(source, convert_options=csv.ConvertOptions(column_types=types))
    else:
        # pre_buffer=False: pyarrow's default (True) reads ahead, and holds, the whole file.
        batches = pq.ParquetFile(source, pre_buffer=False).iter_batches()
    rows = 0
    writer = None
    pending: list[pa.RecordBatch] = []

    def flush() -> None:
        writer.write_table(pa.Table.from_batches(pending), row_group_size=ROW_GROUP_ROWS)
        pending.clear()

    for batch in batches:
        if writer is None:
            writer = pq.ParquetWriter(out, batch.schema)
        pending.append(batch)
        rows += batch.num_rows
        if sum(part.num_rows for part in pending) >= ROW_GROUP_ROWS:
            flush()
    if writer is not None:
        if pending:
            flush()
        writer.close()
    return rows


def apply_in_process(source: str, out: str, calibration: str) -> int:
    """``magalign.io.files.apply_file`` of ``calibration`` to ``source``; rows written."""
    from magalign.calibration.document import load
    from magalign.io.files import apply_file

    report = apply_file(source, load(calibration), out, force=True)
    return report.rows_written


def output_rows(path: str) -> int:
    """Rows of a Parquet file, from its footer."""
    import pyarrow.parquet as pq

    return pq.ParquetFile(path).metadata.num_rows


def fit_error(calibration: str) -> dict[str, float]:
    """Largest error of the fitted matrix against the truth, and the rows the fit used."""
    import numpy as np

    import magalign as ma

    fitted = ma.load(calibration)
    truth = ma.euler_to_matrix(*MISALIGNMENT_DEGREES, degrees=True)
    return {"error": float(np.abs(fitted.matrix - truth).max()), "rows": fitted.n_samples}


def s2_truth() -> np.ndarray:
    """``H`` of ``s1 = H @ s2 + offset`` in the fit paths' recording.

    ``s2`` reads ``G Mᵀ b + o`` of the field ``b`` that ``s1`` reads (``G`` its gains, ``M``
    its misalignment, ``o`` its offset), so that ``b = M G⁻¹ s2 - M G⁻¹ o``.
    """
    import numpy as np

    import magalign as ma

    turn = ma.euler_to_matrix(*MISALIGNMENT_DEGREES, degrees=True)
    return turn / np.array(S2_GAINS)  # M @ diag(1 / gains)


def field_seen(times: np.ndarray) -> np.ndarray:
    """The field in the array's frame at ``times`` (s): ``|f| Rz(azimuth) Rx(elevation) e_y``."""
    import numpy as np

    elevation = np.deg2rad(ELEVATION_DEG_S) * times
    azimuth = np.deg2rad(AZIMUTH_DEG_S) * times
    level = np.cos(elevation)
    return FIELD_NT * np.column_stack(
        [-np.sin(azimuth) * level, np.cos(azimuth) * level, np.sin(elevation)]
    )


def generate_paths(path: str, rows: int, seed: int) -> int:
    """Write the fit paths' recording as Parquet, ``CHUNK_ROWS`` rows at a time; rows written."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    import magalign as ma

    rng = np.random.default_rng(seed)
    turn = ma.euler_to_matrix(*MISALIGNMENT_DEGREES, degrees=True)
    gains, offset = np.array(S2_GAINS), np.array(S2_OFFSET_NT)
    schema = pa.schema([(name, pa.float64()) for name in PATHS_COLUMNS])
    with pq.ParquetWriter(path, schema) as writer:
        for start in range(0, rows, CHUNK_ROWS):
            count = min(CHUNK_ROWS, rows - start)
            times = (start + np.arange(count)) / RATE_HZ
            sensor_times = times + SENSOR_LAG_S
            reference = field_seen(times) + rng.normal(0.0, NOISE_NT, (count, 3))
            # Rows of G Mᵀ b + o, each row of b times M being Mᵀ b.
            sensor = (field_seen(sensor_times) @ turn) * gains + offset
            sensor += rng.normal(0.0, NOISE_NT, (count, 3))
            arrays = [times, sensor_times]
            arrays += [np.ascontiguousarray(column) for column in reference.T]
            arrays += [np.ascontiguousarray(column) for column in sensor.T]
            table = pa.Table.from_arrays(arrays, schema=schema)
            writer.write_table(table, row_group_size=ROW_GROUP_ROWS)
    return rows


def cli_counting_passes(argv: list[str]) -> int:
    """Run the command line's ``main`` on ``argv``, counting the passes over the file.

    Every path reads the file through ``FileSource.chunks``, one call a pass; the wrapper adds a
    counter and nothing else. What the command printed comes first on standard output, then a
    JSON line with the passes started and completed. Returns the command's exit code.
    """
    from magalign.cli.main import main as command_line
    from magalign.io.sources import FileSource

    counts = {"started": 0, "completed": 0}
    chunks = FileSource.chunks

    def counted(self: FileSource, chunk_rows: int) -> Iterator[Any]:
        counts["started"] += 1
        yield from chunks(self, chunk_rows)
        counts["completed"] += 1

    FileSource.chunks = counted
    code = command_line(argv)
    sys.stdout.flush()
    print(json.dumps(counts))
    return code


def check_path_fit(calibration: str) -> dict[str, float]:
    """Largest error of the fitted map of ``s2`` into ``s1``'s raw frame, and the rows used.

    For an array calibration, ``s1 = M1⁻¹ A2 M2 (s2 - o2) + o1`` (each sensor's intrinsic
    matrix ``M``, offset ``o``, the alignment ``A2``): ``M1⁻¹ A2 M2`` is compared.
    """
    import numpy as np

    import magalign as ma

    fitted = ma.load(calibration)
    truth = s2_truth()
    if isinstance(fitted, ma.ArrayCalibration):
        own, other = fitted.intrinsics["s1"], fitted.intrinsics["s2"]
        matrix = np.linalg.solve(own.matrix, fitted.alignments["s2"].matrix @ other.matrix)
        rows = other.n_samples
    else:
        matrix, rows = fitted.matrix, fitted.n_samples
    return {"error": float(np.abs(matrix - truth).max()), "rows": rows}


def worker(arguments: list[str]) -> None:
    """Child mode: do one piece of work, print what it found as JSON on the last line."""
    kind, *rest = arguments
    if kind == "cli":
        # Nothing imported ahead: the child is the command line, as `python -m magalign` is.
        sys.exit(cli_counting_passes(rest))
    # Imports before the clock starts: the in-process cases time the work, not the start-up.
    import pyarrow.csv
    import pyarrow.parquet  # noqa: F401

    if kind in ("apply", "fit-error"):
        import magalign.calibration.document
        import magalign.io.files  # noqa: F401
    start = time.perf_counter()
    if kind == "generate":
        report: dict[str, float] = {
            "rows": generate_csv(Path(rest[0]), float(rest[1]), int(rest[2]))
        }
    elif kind == "floor":
        report = {"rows": floor(*rest)}
    elif kind == "apply":
        report = {"rows": apply_in_process(*rest)}
    elif kind == "rows":
        report = {"rows": output_rows(*rest)}
    elif kind == "fit-error":
        report = fit_error(*rest)
    elif kind == "generate-paths":
        report = {"rows": generate_paths(rest[0], int(rest[1]), int(rest[2]))}
    elif kind == "check-path":
        report = check_path_fit(*rest)
    else:
        raise SystemExit(f"unknown worker {kind!r}")
    report["seconds"] = time.perf_counter() - start
    print(json.dumps(report))


# --- the parent ------------------------------------------------------------------------------


@dataclass
class Child:
    code: int
    wall: float
    peak_bytes: int
    stdout: str
    stderr: str


def run_child(argv: list[str]) -> Child:
    """Run ``argv``; its exit code, wall time and its own peak resident memory."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        process = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err)
        _, status, usage = os.wait4(process.pid, 0)
        wall = time.perf_counter() - start
        process.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        return Child(
            code=process.returncode,
            wall=wall,
            peak_bytes=usage.ru_maxrss * 1024,  # KiB on Linux
            stdout=out.read().decode(),
            stderr=err.read().decode(),
        )


def checked(child: Child, what: str) -> Child:
    if child.code != 0:
        sys.exit(f"{what} failed (exit {child.code}):\n{child.stderr}")
    return child


def report_of(child: Child) -> dict[str, float]:
    """The JSON a worker printed last."""
    return json.loads(child.stdout.strip().splitlines()[-1])


def generate_csv(path: Path, gigabytes: float, seed: int) -> int:
    """Write the recording in chunks of ``CHUNK_ROWS`` rows until it holds ``gigabytes`` GB."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as csv

    import magalign as ma

    target = gigabytes * 1e9
    rng = np.random.default_rng(seed)
    matrix = ma.euler_to_matrix(*MISALIGNMENT_DEGREES, degrees=True)
    schema = pa.schema([(name, pa.float64()) for name in COLUMNS])
    rows = 0
    with pa.OSFile(str(path), "wb") as sink:
        sink.write((",".join(COLUMNS) + "\n").encode())
        options = csv.WriteOptions(include_header=False)
        with csv.CSVWriter(sink, schema, write_options=options) as writer:
            while sink.tell() < target:
                count = CHUNK_ROWS
                if rows:
                    row_bytes = sink.tell() / rows
                    count = min(CHUNK_ROWS, max(1, math.ceil((target - sink.tell()) / row_bytes)))
                # The field in the frame of s2, in random directions: the array turned over the
                # sphere in a uniform field; s1 sees it through the misalignment.
                field = rng.standard_normal((count, 3))
                field *= FIELD_NT / np.linalg.norm(field, axis=1, keepdims=True)
                sensor = field + rng.normal(0.0, NOISE_NT, field.shape)
                reference = field @ matrix.T + rng.normal(0.0, NOISE_NT, field.shape)
                arrays = [(rows + np.arange(count)) / RATE_HZ]
                arrays += [np.ascontiguousarray(column) for column in reference.T]
                arrays += [np.ascontiguousarray(column) for column in sensor.T]
                writer.write_batch(pa.record_batch(arrays, schema=schema))
                rows += count
    return rows


@dataclass
class Row:
    case: str
    rows: int
    seconds: float
    peak_bytes: int
    floor: str | None  # key of the floor row to divide by

    @property
    def rate(self) -> float:
        return self.rows / self.seconds / 1e6


def print_rows(header: tuple[str, ...], lines: Sequence[tuple[str, ...]]) -> None:
    """A table: the first column left-aligned, the others right-aligned."""
    widths = [max(len(line[i]) for line in [header, *lines]) for i in range(len(header))]
    print(" | ".join(text.ljust(width) for text, width in zip(header, widths, strict=True)))
    print("-+-".join("-" * width for width in widths))
    for line in lines:
        cells = [line[0].ljust(widths[0])]
        cells += [text.rjust(width) for text, width in zip(line[1:], widths[1:], strict=True)]
        print(" | ".join(cells))


def print_table(results: dict[str, Row]) -> None:
    header = ("case", "rows", "seconds", "M rows/s", "÷ floor", "peak MiB")
    lines = []
    for row in results.values():
        ratio = "1.00 (floor)" if row.floor is None else f"{ratio_of(results, row):.2f}"
        lines.append(
            (
                row.case,
                f"{row.rows:,}",
                f"{row.seconds:.2f}",
                f"{row.rate:.2f}",
                ratio,
                f"{row.peak_bytes / MIB:.0f}",
            )
        )
    print_rows(header, lines)


def ratio_of(results: dict[str, Row], row: Row) -> float:
    return row.seconds / results[row.floor].seconds if row.floor else 1.0


def main() -> None:
    # A worker's arguments are its own (the command line's options among them), not ours.
    if sys.argv[1:2] == ["--worker"]:
        worker(sys.argv[2:])
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gigabytes", type=float, default=2.0, help="size of the CSV file")
    parser.add_argument(
        "--rows",
        type=int,
        default=PATHS_ROWS,
        help="rows of the fit paths' Parquet recording (default: %(default)s)",
    )
    parser.add_argument(
        "--fit-paths-only",
        action="store_true",
        help="run only the comparison of the fit paths (item 5)",
    )
    parser.add_argument("--dir", help="folder for the generated files (default: system temp)")
    parser.add_argument("--keep", action="store_true", help="keep the generated files")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--repeats",
        type=int,
        help="runs of each case, best time kept (default: 3 below 1 GB, else 1; the fit paths 1)",
    )
    arguments = parser.parse_args()
    if not arguments.gigabytes > 0:
        parser.error("--gigabytes must be positive")
    if arguments.rows < 10_000:
        parser.error("--rows must be at least 10000")
    if arguments.repeats is not None and arguments.repeats < 1:
        parser.error("--repeats must be at least 1")
    repeats = arguments.repeats or (3 if arguments.gigabytes < 1 else 1)

    work = Path(tempfile.mkdtemp(prefix="magalign-bench-io-", dir=arguments.dir))
    try:
        if not arguments.fit_paths_only:
            run(work, arguments.gigabytes, arguments.seed, repeats)
            print()
        run_fit_paths(work, arguments.rows, arguments.seed, arguments.repeats or 1)
    finally:
        if arguments.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


def run(work: Path, gigabytes: float, seed: int, repeats: int) -> None:
    # This process stays small and imports neither numpy nor pyarrow: Linux starts a child's
    # ru_maxrss at its parent's peak (the old address space's high-water mark at exec), so
    # all heavy work, generation included, happens in children.
    recording, copy = work / "recording.csv", work / "recording.parquet"
    calibration, out = work / "cal.json", work / "out.parquet"
    me = [sys.executable, os.path.abspath(__file__), "--worker"]
    cli = [sys.executable, "-m", "magalign"]

    child = checked(
        run_child([*me, "generate", str(recording), str(gigabytes), str(seed)]), "generate"
    )
    rows = int(report_of(child)["rows"])
    print(
        f"generated {recording}: {recording.stat().st_size / 1e9:.2f} GB, {rows:,} rows, "
        f"in {child.wall:.1f} s"
    )
    baseline = checked(run_child([*cli, "--version"]), "magalign --version")

    results: dict[str, Row] = {}

    def check_output(path: Path) -> None:
        written = int(report_of(checked(run_child([*me, "rows", str(path)]), "rows"))["rows"])
        if written != rows:
            sys.exit(f"{path} has {written:,} rows, not {rows:,}")

    def measure(
        key: str,
        case: str,
        argv: list[str],
        floor_key: str | None,
        *,
        timed_inside: bool = False,
        output: Path | None = None,
        remove: bool = True,
    ) -> None:
        """Run a case ``repeats`` times; keep the best time and the largest peak.

        ``timed_inside`` for a worker that times its own work (else the process's wall time);
        ``output``, a file checked for every row after each run, and removed unless not
        ``remove``.
        """
        best, peak = float("inf"), 0
        for _ in range(repeats):
            os.sync()  # the previous run's output written back, not during this one
            child = checked(run_child(argv), case)
            seconds = report_of(child)["seconds"] if timed_inside else child.wall
            best, peak = min(best, seconds), max(peak, child.peak_bytes)
            if output is not None:
                check_output(output)
                if remove:
                    output.unlink()
        results[key] = Row(case, rows, best, peak, floor_key)

    # The floors; the first writes the Parquet copy of the recording that the others read.
    argv = [*me, "floor", str(recording), str(copy)]
    measure(
        "floor csv",
        "floor: pyarrow CSV→Parquet",
        argv,
        None,
        timed_inside=True,
        output=copy,
        remove=False,
    )
    argv = [*me, "floor", str(copy), str(out)]
    measure("floor pq", "floor: pyarrow Parquet→Parquet", argv, None, timed_inside=True, output=out)
    sources = {"csv": ("CSV", recording), "pq": ("Parquet", copy)}
    for key, (label, source) in sources.items():
        argv = [*cli, "fit", str(source), "--reference", "s1", "--sensor", "s2"]
        argv += ["-o", str(calibration), "--force", "--quiet"]
        measure(f"fit {key}", f"magalign fit {label} (CLI)", argv, f"floor {key}")
    fitted = report_of(checked(run_child([*me, "fit-error", str(calibration)]), "fit-error"))
    for key, (label, source) in sources.items():
        argv = [*me, "apply", str(source), str(out), str(calibration)]
        case = f"apply_file {label}→Parquet (in-process)"
        measure(f"apply_file {key}", case, argv, f"floor {key}", timed_inside=True, output=out)
    for key, (label, source) in sources.items():
        argv = [*cli, "apply", str(source), "-c", str(calibration), "-o", str(out), "--quiet"]
        measure(
            f"apply {key}",
            f"magalign apply {label}→Parquet (CLI)",
            argv,
            f"floor {key}",
            output=out,
        )

    print(
        f"fit: largest error of H against the truth {fitted['error']:.1e} "
        f"({int(fitted['rows']):,} rows used)"
    )
    print(
        f"start-up: `magalign --version` takes {baseline.wall:.2f} s, "
        f"peak {baseline.peak_bytes / MIB:.0f} MiB"
    )
    print()
    print_table(results)
    print()
    memory = [results[key] for key in ("fit csv", "fit pq", "apply csv", "apply pq")]
    met = all(row.peak_bytes < TARGET_PEAK_BYTES for row in memory)
    each = ", ".join(
        f"{row.case.removesuffix(' (CLI)')} {row.peak_bytes / MIB:.0f} MiB"
        + ("" if row.peak_bytes < TARGET_PEAK_BYTES else " (over)")
        for row in memory
    )
    print(
        f"target peak memory < 300 MB ({TARGET_PEAK_BYTES / MIB:.0f} MiB) for fit and apply: "
        f"{'met' if met else 'NOT met'}: {each}"
    )
    ratio = ratio_of(results, results["apply_file pq"])
    cli_ratio = ratio_of(results, results["apply pq"])
    print(
        f"target Parquet→Parquet apply within {TARGET_PARQUET_RATIO}x of the floor: "
        f"{'met' if ratio <= TARGET_PARQUET_RATIO else 'NOT met'} "
        f"(apply_file {ratio:.2f}x; the command line, start-up included, {cli_ratio:.2f}x)"
    )


@dataclass
class PathResult:
    path: str
    command: str
    seconds: float = float("inf")
    peak_bytes: int = 0
    passes: str = "?"
    rows: int | None = None
    error: float | None = None
    stdout: str = ""
    stderr: str = ""  # the warnings of a run that succeeded
    failure: str | None = None  # the exit code and standard error of a run that failed


def run_fit_paths(work: Path, rows: int, seed: int, repeats: int) -> None:
    """Every path of ``magalign fit`` on one recording, each in a child; the table and verdict."""
    # As in `run`, this process stays small, so that each child's peak is its own.
    recording = work / "turning.parquet"
    me = [sys.executable, os.path.abspath(__file__), "--worker"]
    child = checked(
        run_child([*me, "generate-paths", str(recording), str(rows), str(seed)]), "generate-paths"
    )
    print(
        f"fit paths: one Parquet recording of {rows:,} rows ({recording.stat().st_size / 1e6:.0f} "
        f"MB, row groups of {ROW_GROUP_ROWS:,} rows), generated in {child.wall:.1f} s; s2 read "
        f"{SENSOR_LAG_S * 1e3:g} ms ({SENSOR_LAG_S * RATE_HZ:g} samples) after s1",
        flush=True,
    )

    def measure(path: str, program: list[str], options: list[str]) -> PathResult:
        """Run a path ``repeats`` times: best time, largest peak; then check what it wrote."""
        command = " ".join(["magalign fit DATA", *options])
        result = PathResult(path, command)
        calibration = work / f"cal-{len(results)}.json"
        argv = [*program, "fit", str(recording), *options, "-o", str(calibration)]
        argv += ["--force", "--quiet"]
        for _ in range(repeats):
            os.sync()
            child = run_child(argv)
            if child.code != 0:
                result.failure = f"exit {child.code}: {child.stderr.strip()}"
                print(f"{path}: `{command}` failed, {result.failure}", file=sys.stderr)
                return result
            result.seconds = min(result.seconds, child.wall)
            result.peak_bytes = max(result.peak_bytes, child.peak_bytes)
            result.stdout, result.stderr = child.stdout, child.stderr
        if program[: len(me)] == me:  # the worker that counts passes
            counts = report_of(child)
            started, completed = int(counts["started"]), int(counts["completed"])
            partial = f" (+{started - completed} partial)" if started > completed else ""
            result.passes = f"{completed}{partial}"
        check = run_child([*me, "check-path", str(calibration)])
        if check.code == 0:
            fitted = report_of(check)
            result.rows, result.error = int(fitted["rows"]), fitted["error"]
        else:
            print(f"check of {path} failed (exit {check.code}):\n{check.stderr}", file=sys.stderr)
        print(f"  {path}: done in {result.seconds:.1f} s", flush=True)
        return result

    results: list[PathResult] = []
    # The peak every path is held to: the plain fit as the command line itself, nothing added.
    results.append(
        measure("plain (python -m magalign)", [sys.executable, "-m", "magalign"], [*PAIR])
    )
    for path, options in FIT_PATHS:
        results.append(measure(path, [*me, "cli"], options))
    print()
    print_paths(results)


def print_paths(results: list[PathResult]) -> None:
    """The table of the fit paths, what the delay path found, and the verdict."""
    baseline = results[0]
    header = ("path", "rows used", "seconds", "passes", "peak MiB", "- plain MiB", "max|H-H_true|")
    lines = []
    for result in results:
        if result.failure is not None:
            lines.append((result.path, "-", "-", "-", "-", "-", "FAILED"))
            continue
        excess = "-"
        if baseline.failure is None:
            excess = f"{(result.peak_bytes - baseline.peak_bytes) / MIB:+.1f}"
        lines.append(
            (
                result.path,
                "?" if result.rows is None else f"{result.rows:,}",
                f"{result.seconds:.1f}",
                result.passes,
                f"{result.peak_bytes / MIB:.1f}",
                excess,
                "?" if result.error is None else f"{result.error:.1e}",
            )
        )
    print_rows(header, lines)
    print()
    for result in results:
        print(f"{result.path:<27} `{result.command}`")
    for result in results:
        # What the command said of its work beyond the table: the delay, the reweighting, and
        # any warning.
        found = re.search(r"delay of the sensor: (\S+) ± (\S+) samples", result.stdout)
        if found:
            print(
                f"{result.path}: {found[1]} ± {found[2]} samples found, "
                f"{SENSOR_LAG_S * RATE_HZ:+g} simulated"
            )
        found = re.search(r"robust \w+ fit: (.*)", result.stdout)
        if found:
            print(f"{result.path}: {found[1]}")
        for line in result.stderr.splitlines():
            if line.startswith("magalign: warning:"):
                print(f"{result.path}: {line}")
    for result in results:
        if result.failure is not None:
            print(f"{result.path} FAILED: `{result.command}` {result.failure}")
    print()
    limit = f"{TARGET_PATH_EXCESS_BYTES / 1e6:.0f} MB ({TARGET_PATH_EXCESS_BYTES / MIB:.0f} MiB)"
    if baseline.failure is not None:
        print(f"target every fit path's peak within {limit} of the plain fit's: NOT measured")
        return
    each = []
    met = True
    for result in results[1:]:
        if result.failure is not None:
            each.append(f"{result.path} failed")
            met = False
            continue
        extra = result.peak_bytes - baseline.peak_bytes
        over = extra > TARGET_PATH_EXCESS_BYTES
        met = met and not over
        each.append(f"{result.path} {extra / MIB:+.0f} MiB" + (" (over)" if over else ""))
    print(
        f"target every fit path's peak within {limit} of the plain fit's "
        f"({baseline.peak_bytes / MIB:.0f} MiB): {'met' if met else 'NOT met'}: {', '.join(each)}"
    )


if __name__ == "__main__":
    main()
