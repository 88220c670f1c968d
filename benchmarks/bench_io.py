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

Every case runs in a process of its own, so that its peak resident memory (``ru_maxrss`` of that
child, from ``os.wait4``) is its own; the in-process cases time only the work inside the child.
Targets: peak memory under 300 MB for ``fit`` and ``apply``; Parquet→Parquet ``apply_file`` within
1.5x of the floor.

Each case runs ``--repeats`` times (default 3 below 1 GB, where a run takes a second, else 1);
the table shows the best time and the largest peak.

Run: ``python benchmarks/bench_io.py [--gigabytes 2.0] [--dir DIR] [--keep] [--repeats N]``;
``--gigabytes 0.2`` for a quick run. The generated files are removed at the end unless
``--keep``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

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


# --- the work of one child process ----------------------------------------------------------


def floor(source: str, out: str) -> int:
    """Stream ``source`` (CSV or Parquet) into a Parquet file with plain pyarrow; rows copied.

    The output has the layout that magalign's writer gives (``magalign.io.tables``): row groups
    of ``ROW_GROUP_ROWS`` rows, ``ParquetWriter``'s defaults otherwise (snappy, dictionary
    pages that fall back to plain). Many small row groups would cost the floor more than
    magalign, through the dictionary pages, and not measure I/O.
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


def worker(arguments: list[str]) -> None:
    """Child mode: do one piece of work, print what it found as JSON on the last line."""
    kind, *rest = arguments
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
    widths = [max(len(line[i]) for line in [header, *lines]) for i in range(len(header))]
    print(" | ".join(text.ljust(width) for text, width in zip(header, widths, strict=True)))
    print("-+-".join("-" * width for width in widths))
    for line in lines:
        cells = [line[0].ljust(widths[0])]
        cells += [text.rjust(width) for text, width in zip(line[1:], widths[1:], strict=True)]
        print(" | ".join(cells))


def ratio_of(results: dict[str, Row], row: Row) -> float:
    return row.seconds / results[row.floor].seconds if row.floor else 1.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gigabytes", type=float, default=2.0, help="size of the CSV file")
    parser.add_argument("--dir", help="folder for the generated files (default: system temp)")
    parser.add_argument("--keep", action="store_true", help="keep the generated files")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--repeats",
        type=int,
        help="runs of each case, best time kept (default: 3 below 1 GB, else 1)",
    )
    parser.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    if arguments.worker:
        worker(arguments.worker)
        return
    if not arguments.gigabytes > 0:
        parser.error("--gigabytes must be positive")
    if arguments.repeats is not None and arguments.repeats < 1:
        parser.error("--repeats must be at least 1")
    repeats = arguments.repeats or (3 if arguments.gigabytes < 1 else 1)

    work = Path(tempfile.mkdtemp(prefix="magalign-bench-io-", dir=arguments.dir))
    try:
        run(work, arguments.gigabytes, arguments.seed, repeats)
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


if __name__ == "__main__":
    main()
