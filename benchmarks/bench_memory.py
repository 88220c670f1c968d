"""Peak memory of every path of ``magalign fit`` and ``magalign apply``, above the baseline.

For each path, at two sizes of one recording (default 5,000,000 and 50,000,000 rows), one run
in a child process of its own prints: the baseline (resident memory after importing every
module the command imports, before any data is read), the peak (the child's high-water mark
of resident memory while the command runs), and the peak minus the baseline, against the
target of 100 MB. A peak that does not grow from the smaller file to the larger one is memory
that does not grow with the rows. Then Parquet→Parquet ``apply_file`` against the floor, a
plain pyarrow read-and-write of the same file (:func:`bench_io.floor`), run side by side,
against the target of 1.2x, and CSV→Parquet against its own floor.

How the baseline is measured: a first child runs the command on a small copy of the recording
and lists the modules it imported; the measuring child imports exactly those, collects
garbage, reads its resident memory (``VmRSS``) as the baseline, resets its high-water mark
(writing ``5`` to ``/proc/self/clear_refs``), runs the command's ``main`` on the large file
and reads the high-water mark (``VmHWM``) as the peak. It also reads the peak of pyarrow's
memory pool (``max_memory``), to tell pyarrow's buffers from numpy's.

The recording: ``t, t_s, s1_x, s1_y, s1_z, s2_x, s2_y, s2_z, current`` (float64), the array
turning smoothly at 100 Hz in a 50,000 nT field (as in ``bench_io.py``, item 5): ``s1`` reads
the field, ``s2`` is a raw sensor (offsets, gains, the misalignment (0.8°, -0.5°, 0.3°)) read
3 ms later (``t_s``), with the interference of a motor current (``current``, 0-20 A) added;
1 nT of noise. It is written once as Parquet (row groups of 2**20 rows), and as CSV only for
the CSV paths; the calibrations that ``apply`` uses are fitted on the small copy.

Run: ``python benchmarks/bench_memory.py [--rows 5000000 50000000] [--dir DIR] [--keep]
[--only NAME ...]``; ``--quick`` for 200,000 and 2,000,000 rows. The large files take a few GB
of disk (Parquet about 70 bytes a row, CSV about 150) and are removed at the end unless
``--keep``. Linux only (``/proc``).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

TARGET_EXCESS_BYTES = 100e6
TARGET_PARQUET_RATIO = 1.2
MB = 1e6
RATE_HZ = 100.0
FIELD_NT = 50_000.0
NOISE_NT = 1.0
MISALIGNMENT_DEGREES = (0.8, -0.5, 0.3)
SENSOR_LAG_S = 0.003
S2_OFFSET_NT = (300.0, -200.0, 150.0)
S2_GAINS = (1.03, 0.98, 1.02)
CURRENT_NT_PER_A = (4.0, -2.0, 1.0)
ELEVATION_DEG_S = 30.0
AZIMUTH_DEG_S = 7.3
COLUMNS = ("t", "t_s", "s1_x", "s1_y", "s1_z", "s2_x", "s2_y", "s2_z", "current")
CHUNK_ROWS = 1 << 20
INPUT_ROW_GROUP_ROWS = 1 << 20
SMALL_ROWS = 20_000
FLOOR_REPEATS = 3
DEFAULT_ROWS = (5_000_000, 50_000_000)
QUICK_ROWS = (200_000, 2_000_000)

PAIR = ["--reference", "s1", "--sensor", "s2"]
FIT = ["fit", "{data}", "-o", "{work}/cal-{name}.json", "--force", "--quiet"]
APPLY = ["apply", "{data}", "-o", "{out}", "--force", "--quiet"]


@dataclass(frozen=True)
class Case:
    """One command: its name, the input it reads (csv, parquet), its arguments."""

    name: str
    source: str
    argv: list[str]
    output: str | None = None  # the output's extension, for apply


CASES = (
    *(
        Case(
            f"fit {method} {model}", "parquet", [*FIT, *PAIR, "--method", method, "--model", model]
        )
        for method in ("lstsq", "tls")
        for model in ("linear", "affine", "rotation")
    ),
    Case("fit quadratic linear", "parquet", [*FIT, *PAIR, "--method", "quadratic"]),
    Case("fit (CSV)", "csv", [*FIT, *PAIR]),
    *(
        Case(
            f"fit --intrinsic {model}",
            "parquet",
            [*FIT, "--sensor", "s2", "--intrinsic", model, "--field", f"{FIELD_NT:g}"],
        )
        for model in ("ellipsoid", "diagonal", "sphere")
    ),
    Case("fit --array", "parquet", [*FIT, "--array", "--field", f"{FIELD_NT:g}"]),
    *(
        Case(f"fit --robust {loss}", "parquet", [*FIT, *PAIR, "--robust", loss])
        for loss in ("huber", "tukey")
    ),
    Case("fit --fit-delay", "parquet", [*FIT, *PAIR, "--fit-delay", "--rate", f"{RATE_HZ:g}"]),
    Case("fit --sensor-time", "parquet", [*FIT, *PAIR, "--time", "t", "--sensor-time", "t_s"]),
    Case("fit --current", "parquet", [*FIT, *PAIR, "--model", "affine", "--current", "current"]),
    *(
        Case(
            f"apply {source}→{output}",
            source,
            [*APPLY, "-c", "{work}/small-alignment.json"],
            output,
        )
        for source in ("csv", "parquet")
        for output in ("csv", "parquet")
    ),
    Case(
        "apply delay parquet→parquet",
        "parquet",
        [*APPLY, "-c", "{work}/small-delay.json"],
        "parquet",
    ),
    Case(
        "apply array parquet→parquet",
        "parquet",
        [*APPLY, "-c", "{work}/small-array.json"],
        "parquet",
    ),
)
# The calibrations apply uses, fitted on the small copy: (file name, arguments of fit).
CALIBRATIONS = (
    ("small-alignment.json", [*PAIR, "--model", "affine"]),
    ("small-delay.json", [*PAIR, "--fit-delay", "--rate", f"{RATE_HZ:g}"]),
    ("small-array.json", ["--array", "--field", f"{FIELD_NT:g}"]),
)


# --- the work of one child process ----------------------------------------------------------


def _status(key: str) -> int:
    """A field of ``/proc/self/status`` in bytes (``VmRSS``, ``VmHWM``)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    raise SystemExit(f"no {key} in /proc/self/status")


def generate(path: str, rows: int, seed: int) -> int:
    """Write the recording (module docstring) as Parquet or CSV, ``CHUNK_ROWS`` at a time."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as csv
    import pyarrow.parquet as pq

    import magalign as ma

    rng = np.random.default_rng(seed)
    turn = ma.euler_to_matrix(*MISALIGNMENT_DEGREES, degrees=True)
    gains, offset = np.array(S2_GAINS), np.array(S2_OFFSET_NT)
    interference = np.array(CURRENT_NT_PER_A)
    schema = pa.schema([(name, pa.float64()) for name in COLUMNS])

    def field_seen(times: np.ndarray) -> np.ndarray:
        elevation = np.deg2rad(ELEVATION_DEG_S) * times
        azimuth = np.deg2rad(AZIMUTH_DEG_S) * times
        level = np.cos(elevation)
        return FIELD_NT * np.column_stack(
            [-np.sin(azimuth) * level, np.cos(azimuth) * level, np.sin(elevation)]
        )

    if path.endswith(".csv"):
        writer = csv.CSVWriter(path, schema)
    else:
        writer = pq.ParquetWriter(path, schema)
    with writer:
        for start in range(0, rows, CHUNK_ROWS):
            count = min(CHUNK_ROWS, rows - start)
            times = (start + np.arange(count)) / RATE_HZ
            sensor_times = times + SENSOR_LAG_S
            # 0-20 A, changing over a few seconds: not a function of the field's direction.
            current = 10.0 + 10.0 * np.sin(0.7 * times) * np.cos(0.13 * times)
            reference = field_seen(times) + rng.normal(0.0, NOISE_NT, (count, 3))
            sensor = (field_seen(sensor_times) @ turn) * gains + offset
            sensor += current[:, None] * interference + rng.normal(0.0, NOISE_NT, (count, 3))
            arrays = [times, sensor_times]
            arrays += [np.ascontiguousarray(column) for column in reference.T]
            arrays += [np.ascontiguousarray(column) for column in sensor.T]
            arrays.append(current)
            table = pa.Table.from_arrays(arrays, schema=schema)
            if path.endswith(".csv"):
                writer.write_table(table)
            else:
                writer.write_table(table, row_group_size=INPUT_ROW_GROUP_ROWS)
    return rows


def modules(argv: list[str]) -> None:
    """Run the command line on ``argv`` (a small file); print the modules it imported."""
    from magalign.cli.main import main

    code = main(argv)
    sys.stdout.flush()
    print(json.dumps({"code": code, "modules": list(sys.modules)}))


def measure(names_file: str, argv: list[str]) -> None:
    """Import the modules listed, read the baseline, run the command, read the peak."""
    with open(names_file) as handle:
        names = json.load(handle)
    if argv[0] in ("fit", "apply"):
        # As those commands do before pyarrow is imported (it then reads the pool's variable).
        from magalign.io.tables import use_streaming_memory_pool

        use_streaming_memory_pool()
    for name in names:
        # A module that imports only as part of another (a test's, ...) is left out.
        with contextlib.suppress(Exception):
            importlib.import_module(name)
    import pyarrow as pa

    from magalign.cli.main import main

    gc.collect()
    baseline = _status("VmRSS")
    resettable = True
    try:
        with open("/proc/self/clear_refs", "w") as refs:
            refs.write("5")  # the high-water mark back to the current resident size
    except OSError:
        resettable = False
    pool_before = pa.default_memory_pool().max_memory()
    start = time.perf_counter()
    code = main(argv)
    seconds = time.perf_counter() - start
    peak = _status("VmHWM")
    sys.stdout.flush()
    report = {
        "code": code,
        "baseline": baseline,
        "peak": peak,
        "resettable": resettable,
        "pool_peak": pa.default_memory_pool().max_memory() - pool_before,
        "seconds": seconds,
    }
    print(json.dumps(report))


def apply_timed(source: str, out: str, calibration: str) -> None:
    """``apply_file`` in-process, imports before the clock; prints the seconds and rows."""
    import pyarrow.csv
    import pyarrow.parquet  # noqa: F401

    from magalign.calibration.document import load
    from magalign.io.files import apply_file

    fitted = load(calibration)
    start = time.perf_counter()
    report = apply_file(source, fitted, out, force=True)
    seconds = time.perf_counter() - start
    print(json.dumps({"rows": report.rows_written, "seconds": seconds}))


def floor_timed(source: str, out: str) -> None:
    """The floor of ``bench_io.py``: a plain pyarrow read of ``source`` written to Parquet."""
    import pyarrow.csv
    import pyarrow.parquet  # noqa: F401

    from bench_io import floor

    start = time.perf_counter()
    rows = floor(source, out)
    print(json.dumps({"rows": rows, "seconds": time.perf_counter() - start}))


def worker(arguments: list[str]) -> None:
    kind, *rest = arguments
    if kind == "generate":
        print(json.dumps({"rows": generate(rest[0], int(rest[1]), int(rest[2]))}))
    elif kind == "modules":
        modules(rest)
    elif kind == "measure":
        measure(rest[0], rest[1:])
    elif kind == "apply":
        apply_timed(*rest)
    elif kind == "floor":
        floor_timed(*rest)
    else:
        raise SystemExit(f"unknown worker {kind!r}")


# --- the parent: small, imports neither numpy nor pyarrow -----------------------------------


@dataclass
class Child:
    code: int
    wall: float
    stdout: str
    stderr: str

    def report(self) -> dict[str, float]:
        return json.loads(self.stdout.strip().splitlines()[-1])


def run_child(argv: list[str]) -> Child:
    start = time.perf_counter()
    done = subprocess.run(argv, stdin=subprocess.DEVNULL, capture_output=True, text=True)
    return Child(done.returncode, time.perf_counter() - start, done.stdout, done.stderr)


def checked(child: Child, what: str) -> Child:
    if child.code != 0:
        sys.exit(f"{what} failed (exit {child.code}):\n{child.stderr}")
    return child


@dataclass
class Result:
    case: Case
    rows: int
    baseline: float = 0.0
    peak: float = 0.0
    pool_peak: float = 0.0
    seconds: float = 0.0
    failure: str | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def excess(self) -> float:
        return self.peak - self.baseline


def fill(argv: list[str], **values: str) -> list[str]:
    return [argument.format(**values) for argument in argv]


def main() -> None:
    if sys.argv[1:2] == ["--worker"]:
        worker(sys.argv[2:])
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, nargs="+", help="sizes of the recording")
    parser.add_argument("--quick", action="store_true", help=f"--rows {QUICK_ROWS}")
    parser.add_argument("--dir", help="folder for the generated files (default: system temp)")
    parser.add_argument("--keep", action="store_true", help="keep the generated files")
    parser.add_argument("--only", nargs="+", help="cases whose name contains one of these")
    parser.add_argument("--no-floor", action="store_true", help="skip the comparison to the floor")
    parser.add_argument("--seed", type=int, default=0)
    arguments = parser.parse_args()
    sizes = arguments.rows or (QUICK_ROWS if arguments.quick else DEFAULT_ROWS)
    cases = [
        case
        for case in CASES
        if not arguments.only or any(part in case.name for part in arguments.only)
    ]
    work = Path(tempfile.mkdtemp(prefix="magalign-bench-memory-", dir=arguments.dir))
    try:
        run(work, sorted(sizes), cases, arguments.seed, not arguments.no_floor)
    finally:
        if arguments.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


def run(work: Path, sizes: list[int], cases: list[Case], seed: int, floors: bool) -> None:
    me = [sys.executable, os.path.abspath(__file__), "--worker"]
    small = {kind: work / f"small.{kind}" for kind in ("parquet", "csv")}
    for path in small.values():
        checked(run_child([*me, "generate", str(path), str(SMALL_ROWS), str(seed)]), "generate")
    for name, options in CALIBRATIONS:
        argv = ["fit", str(small["parquet"]), *options, "-o", str(work / name), "--quiet"]
        checked(run_child([*me, "modules", *argv]), f"fit of {name}")
    # Each case's modules, from a run on the small file.
    names: dict[str, Path] = {}
    for case in cases:
        values = {"data": str(small[case.source]), "work": str(work), "name": "small"}
        values["out"] = str(work / f"small-out.{case.output}")
        child = checked(run_child([*me, "modules", *fill(case.argv, **values)]), case.name)
        names[case.name] = work / f"modules-{len(names)}.json"
        names[case.name].write_text(json.dumps(child.report()["modules"]))

    results: list[Result] = []
    ratios: list[str] = []
    for rows in sizes:
        data = {kind: work / f"recording-{rows}.{kind}" for kind in ("parquet", "csv")}
        kinds = {case.source for case in cases}
        if floors:
            kinds.add("parquet")
        for kind in sorted(kinds):
            child = checked(
                run_child([*me, "generate", str(data[kind]), str(rows), str(seed)]), "gen"
            )
            size = data[kind].stat().st_size / 1e9
            print(
                f"{rows:,} rows: {data[kind].name}, {size:.2f} GB, made in {child.wall:.0f} s",
                flush=True,
            )
        for index, case in enumerate(cases):
            out = work / f"out-{rows}.{case.output}"
            values = {"data": str(data[case.source]), "work": str(work), "out": str(out)}
            values["name"] = str(index)
            result = Result(case, rows)
            child = run_child([*me, "measure", str(names[case.name]), *fill(case.argv, **values)])
            if child.code != 0:
                result.failure = f"exit {child.code}: {child.stderr.strip()[-300:]}"
            else:
                report = child.report()
                result.baseline, result.peak = report["baseline"], report["peak"]
                result.pool_peak, result.seconds = report["pool_peak"], report["seconds"]
                if not report["resettable"]:
                    result.notes.append("high-water mark not reset")
            print(
                f"  {case.name}: {result.excess / MB:+.0f} MB above {result.baseline / MB:.0f} MB"
                f" in {result.seconds:.1f} s"
                + (f" FAILED {result.failure}" if result.failure else ""),
                flush=True,
            )
            results.append(result)
            out.unlink(missing_ok=True)
        if floors:
            ratios += compare_floor(me, work, data, rows, "csv" in kinds)
        for path in data.values():
            path.unlink(missing_ok=True)
    print()
    print_table(results, sizes)
    print()
    for line in ratios:
        print(line)


def compare_floor(
    me: list[str], work: Path, data: dict[str, Path], rows: int, csv: bool
) -> list[str]:
    """``apply_file`` against the floor, alternating, best of :data:`FLOOR_REPEATS` each."""
    calibration = str(work / "small-alignment.json")
    out = work / "floor-out.parquet"
    lines = []
    for kind in ("parquet", "csv") if csv else ("parquet",):
        best = {"apply": float("inf"), "floor": float("inf")}
        for _ in range(FLOOR_REPEATS):
            for what, argv in (
                ("floor", [*me, "floor", str(data[kind]), str(out)]),
                ("apply", [*me, "apply", str(data[kind]), str(out), calibration]),
            ):
                os.sync()
                child = checked(run_child(argv), f"{what} of {kind}")
                best[what] = min(best[what], child.report()["seconds"])
                out.unlink(missing_ok=True)
        ratio = best["apply"] / best["floor"]
        label = "Parquet→Parquet" if kind == "parquet" else "CSV→Parquet"
        verdict = ""
        if kind == "parquet":
            met = "met" if ratio <= TARGET_PARQUET_RATIO else "NOT met"
            verdict = f" (target {TARGET_PARQUET_RATIO}x: {met})"
        lines.append(
            f"{rows:,} rows, {label}: apply_file {best['apply']:.2f} s, "
            f"floor {best['floor']:.2f} s, ratio {ratio:.2f}x{verdict}"
        )
    return lines


def print_table(results: list[Result], sizes: list[int]) -> None:
    header = ["case"]
    for rows in sizes:
        header += [f"{rows / 1e6:g}M base", "peak", "peak-base", "pool", "s"]
    lines = []
    by_case: dict[str, dict[int, Result]] = {}
    for result in results:
        by_case.setdefault(result.case.name, {})[result.rows] = result
    worst = 0.0
    for name, row in by_case.items():
        line = [name]
        for rows in sizes:
            result = row.get(rows)
            if result is None or result.failure is not None:
                line += ["-", "-", "FAILED" if result else "-", "-", "-"]
                continue
            worst = max(worst, result.excess)
            line += [
                f"{result.baseline / MB:.0f}",
                f"{result.peak / MB:.0f}",
                f"{result.excess / MB:+.0f}",
                f"{result.pool_peak / MB:.0f}",
                f"{result.seconds:.1f}",
            ]
        lines.append(line)
    widths = [max(len(line[i]) for line in [header, *lines]) for i in range(len(header))]
    print(
        "  ".join(
            text.rjust(width) if i else text.ljust(width)
            for i, (text, width) in enumerate(zip(header, widths, strict=False))
        )
    )
    for line in lines:
        print(
            "  ".join(
                text.rjust(width) if i else text.ljust(width)
                for i, (text, width) in enumerate(zip(line, widths, strict=False))
            )
        )
    failed = [result for result in results if result.failure is not None]
    met = worst <= TARGET_EXCESS_BYTES and not failed
    print()
    print(
        f"MB = 1e6 bytes; pool: the peak of pyarrow's memory pool during the command. Target "
        f"peak - baseline <= {TARGET_EXCESS_BYTES / MB:.0f} MB on every path and size: "
        f"{'met' if met else 'NOT met'} (largest {worst / MB:+.0f} MB)"
    )
    for result in failed:
        print(f"{result.case.name} at {result.rows:,} rows FAILED: {result.failure}")


if __name__ == "__main__":
    main()
