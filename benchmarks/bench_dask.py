"""Fits on Dask: throughput against workers, and runs larger than the workers' memory.

Everything is measured side by side in one run, on this machine, and printed as figures and
ratios (timings on a shared machine are noisy: repeat, and read the ratios):

1. **Throughput against workers.** Rows generated on the workers from seeds, a block of
   ``2**20`` rows per task (``dask.array`` of seeded blocks, never held whole), fitted through
   the public API on Dask arrays: the affine least-squares alignment (one pass), the robust
   (Huber) alignment (reweighted passes) and the ellipsoid intrinsic fit (the algebraic pass
   and Gauss-Newton passes). Each on a local cluster of 1 and of 2 worker processes (one
   thread each), as rows per second of the fit (generation included), with the rows per
   second of the generation alone, and the same fits of ``--memory-rows`` rows in memory with
   numpy in this process.
2. **Out of core, generated.** ``--huge-rows`` rows (default 1.5e9: 72 GB of float64, three
   times this machine's 24 GiB) generated and fitted (affine least squares) on 2 workers of
   ``--memory-limit`` each; the peak resident memory of each worker is printed.
3. **Out of core, on disk.** A Parquet dataset of ``--dataset-rows`` rows (default 1e8:
   about 4.8 GB on disk, several times one worker's limit) written by the workers, then
   ``magalign fit DATASET --scheduler ADDRESS`` (the command line as a user runs it) on 2
   workers of ``--memory-limit``, and the same command without a cluster (streamed by one
   process), each with its peak memory.

The sizes of a statistic (bytes pickled, what a worker sends per partition) are printed with
the figures, for the plan in ``docs/scaling.md``.

Run: ``python benchmarks/bench_dask.py`` (its default sizes: an hour or more on 2 cores; the
figures of ``docs/scaling.md`` come from ``--rows 5e6 --memory-rows 4e6 --huge-rows 1e8
--dataset-rows 3e7``, 8 minutes on the shared machine), ``python benchmarks/bench_dask.py
--quick`` (about a minute on an idle 2-core machine; 6 minutes on the shared one). Needs
``magalign[dask]``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import pickle
import resource
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

# One thread per process (the compiled kernels would use every core in each worker), so that
# the columns compare one core, one worker on one core, and two workers on two. Set before numba
# is first imported, here or in a worker (which inherits the environment).
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import magalign as ma

FIELD_NT = 50_000.0
BLOCK_ROWS = 1 << 20
SEED = 2026
# The truth: the sensor reads D @ field + b (soft iron, gains, offset), the reference R @ field;
# so reference = R D^-1 (sensor - b), an affine map, and the sensor's own calibration is D, b.
ROTATION = ma.euler_to_matrix(0.02, -0.03, 0.05)
DISTORTION = np.array([[1.05, 0.02, -0.01], [0.02, 0.97, 0.03], [-0.01, 0.03, 1.01]])
OFFSET_NT = np.array([300.0, -200.0, 100.0])
NOISE_NT = 1.0
TRUE_MATRIX = ROTATION @ np.linalg.inv(DISTORTION)


def generated_block(index: int, rows: int) -> np.ndarray:
    """Rows ``(rows, 6)``: the reference's three columns, then the sensor's, from a seed."""
    rng = np.random.default_rng([SEED, index])
    field = rng.standard_normal((rows, 3))
    field *= FIELD_NT / np.linalg.norm(field, axis=1, keepdims=True)
    block = np.empty((rows, 6))
    block[:, :3] = field @ ROTATION.T + rng.normal(0.0, NOISE_NT, (rows, 3))
    block[:, 3:] = field @ DISTORTION.T + OFFSET_NT + rng.normal(0.0, NOISE_NT, (rows, 3))
    return block


def block_sizes(rows: int) -> list[int]:
    """Blocks of :data:`BLOCK_ROWS` rows, the last one short."""
    full, rest = divmod(rows, BLOCK_ROWS)
    return [BLOCK_ROWS] * full + ([rest] if rest else [])


def generated_array(rows: int) -> Any:
    """A Dask array ``(rows, 6)`` of seeded blocks, made on the workers when computed."""
    import dask
    import dask.array as da

    make = dask.delayed(generated_block, pure=True)
    blocks = [
        da.from_delayed(make(index, size), shape=(size, 6), dtype=np.float64)
        for index, size in enumerate(block_sizes(rows))
    ]
    return da.concatenate(blocks, axis=0)


FITS: dict[str, Callable[[Any, Any], Any]] = {
    "affine lstsq": lambda reference, sensor: ma.fit_alignment(
        reference, sensor, model="affine", method="lstsq", time_ordered=False
    ),
    "affine lstsq, huber": lambda reference, sensor: ma.fit_alignment(
        reference, sensor, model="affine", method="lstsq", loss="huber", time_ordered=False
    ),
    "intrinsic ellipsoid": lambda reference, sensor: ma.fit_intrinsic(
        sensor, field=FIELD_NT, model="ellipsoid", time_ordered=False
    ),
}


def error_of(name: str, result: Any) -> float:
    """How far a fit is from the truth (largest element of the matrix's error)."""
    if name.startswith("intrinsic"):
        # calibrated = M (raw - o) has the field's magnitude: M D is a rotation.
        product = result.matrix @ DISTORTION
        return float(np.abs(product.T @ product - np.eye(3)).max())
    return float(np.abs(result.matrix - TRUE_MATRIX).max())


@contextlib.contextmanager
def cluster(workers: int, memory_limit: str) -> Iterator[Any]:
    """A local cluster of ``workers`` processes of one thread each, and its client."""
    import distributed

    with (
        distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            memory_limit=memory_limit,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        ) as local,
        distributed.Client(local) as client,
    ):
        client.run(warm_up)  # the imports and the compiled kernels' loading, not timed
        yield client


def warm_up() -> None:
    """Import what a fit and the command line use, and run each fit once on a few rows.

    The first large fit of a process imports numba and loads its compiled kernels (about a
    second); that cost is paid once per worker and is left out of the timings.
    """
    __import__("magalign.cli.cluster")
    block = generated_block(10**6, (1 << 17) + 1)  # just above the compiled kernels' threshold
    for fit in FITS.values():
        fit(block[:, :3], block[:, 3:])


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MB (on a worker: that worker's)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1024.0 if sys.platform != "darwin" else peak / 2**20


def worker_peaks(client: Any) -> list[float]:
    return sorted(client.run(peak_rss_mb).values())


def timed(function: Callable[[], Any]) -> tuple[float, Any]:
    start = time.perf_counter()
    result = function()
    return time.perf_counter() - start, result


def statistic_sizes() -> dict[str, int]:
    """Bytes of each statistic a worker sends back per partition (pickled)."""
    from magalign.estimators.alignment import reduce_alignment
    from magalign.reductions.quadric import QuadricScatter
    from magalign.reductions.sources import ArraySource

    block = generated_block(0, 4096)
    source = ArraySource({"reference": block[:, :3], "sensor": block[:, 3:]})
    sizes = {}
    for model, method in (("affine", "lstsq"), ("linear", "tls")):
        moments = reduce_alignment(source, model=model, method=method)
        sizes[f"alignment moments ({model} {method})"] = len(pickle.dumps(moments))
    sizes["ellipsoid scatter"] = len(pickle.dumps(QuadricScatter.from_chunk(block[:, 3:])))
    return sizes


# The robust fit makes tens of passes (docs/scaling.md): it is timed on a fifth of the rows.
ROBUST_SHARE = 5


def _rows_of(name: str, rows: int) -> int:
    return rows // ROBUST_SHARE if "huber" in name else rows


def throughput(rows: int, memory_rows: int, memory_limit: str) -> None:
    print(f"\n1. Throughput: {rows:.3g} rows generated on the workers (blocks of {BLOCK_ROWS})")
    warm_up()
    in_memory = generated_block(0, memory_rows)
    memory_rates = {}
    for name, fit in FITS.items():
        used = in_memory[: _rows_of(name, memory_rows)]
        seconds, _ = timed(lambda fit=fit, used=used: fit(used[:, :3], used[:, 3:]))
        memory_rates[name] = len(used) / seconds
    del in_memory, used  # not held during the cluster runs
    rates: dict[int, dict[str, float]] = {}
    for workers in (1, 2):
        with cluster(workers, memory_limit):
            data = generated_array(rows)
            reference, sensor = data[:, :3], data[:, 3:]
            seconds, _ = timed(lambda data=data: data.sum().compute())
            rates[workers] = {"generation only": rows / seconds}
            for name, fit in FITS.items():
                size = _rows_of(name, rows)
                part = (reference[:size], sensor[:size])
                seconds, result = timed(lambda fit=fit, part=part: fit(*part))
                rates[workers][name] = size / seconds
                rates[workers][name + " error"] = error_of(name, result)
    print(
        f"   {'':24s} {'in memory':>17s} {'1 worker':>12s} {'2 workers':>12s} "
        f"{'2 ÷ 1':>6s} {'error vs truth':>15s}"
    )
    for name in ("generation only", *FITS):
        numpy_rate = f"{memory_rates[name] / 1e6:13.2f} M/s" if name in memory_rates else ""
        error = rates[2].get(name + " error")
        print(
            f"   {name:24s} {numpy_rate:>17s} {rates[1][name] / 1e6:8.2f} M/s "
            f"{rates[2][name] / 1e6:8.2f} M/s {rates[2][name] / rates[1][name]:6.2f} "
            f"{'' if error is None else f'{error:15.2e}'}"
        )
    print(
        f"   (in memory: {memory_rows:.3g} rows held by this process, made before the fit and "
        "not timed; every process limited to one thread: NUMBA_NUM_THREADS=1; the robust "
        f"fit on a {ROBUST_SHARE}th of the rows)"
    )


def _bytes(text: str) -> float:
    from dask.utils import parse_bytes

    return float(parse_bytes(text))


def out_of_core_generated(rows: int, memory_limit: str) -> None:
    size_gb = rows * 6 * 8 / 1e9
    print(
        f"\n2. Out of core, generated: {rows:.3g} rows ({size_gb:.1f} GB of float64) on 2 "
        f"workers of {memory_limit} each"
    )
    with cluster(2, memory_limit) as client:
        data = generated_array(rows)
        before = worker_peaks(client)
        seconds, result = timed(lambda: FITS["affine lstsq"](data[:, :3], data[:, 3:]))
        peaks = worker_peaks(client)
    print(
        f"   affine lstsq: {seconds:.1f} s, {rows / seconds / 1e6:.2f} M rows/s; matrix error "
        f"{error_of('affine lstsq', result):.2e}; worker peak RSS "
        f"{', '.join(f'{peak:.0f}' for peak in peaks)} MB (after warm-up: "
        f"{', '.join(f'{peak:.0f}' for peak in before)} MB); data ÷ one worker's limit: "
        f"{size_gb * 1e9 / _bytes(memory_limit):.1f}"
    )


def write_part(folder: str, index: int, rows: int) -> int:
    """On a worker: part ``index`` of the dataset, from its seed; returns its bytes on disk."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    block = generated_block(index, rows)
    names = [f"mag1_{axis}" for axis in "xyz"] + [f"mag2_{axis}" for axis in "xyz"]
    table = pa.table({name: block[:, column] for column, name in enumerate(names)})
    path = os.path.join(folder, f"part-{index:05d}.parquet")
    pq.write_table(table, path, row_group_size=1 << 18)
    return os.path.getsize(path)


def out_of_core_dataset(rows: int, memory_limit: str, folder: str) -> None:
    import dask

    from magalign.cli import main

    print(f"\n3. Out of core, on disk: a Parquet dataset of {rows:.3g} rows")
    dataset = os.path.join(folder, "survey")
    os.makedirs(dataset)
    sizes = block_sizes(rows)
    with cluster(2, memory_limit) as client:
        parts = [dask.delayed(write_part)(dataset, index, size) for index, size in enumerate(sizes)]
        seconds, written = timed(lambda: dask.compute(*parts))
        total = sum(written)
        print(
            f"   written by 2 workers in {seconds:.1f} s: {len(sizes)} files, {total / 1e9:.2f} GB"
            f" ({total / _bytes(memory_limit):.1f} × one worker's limit of {memory_limit})"
        )
        before = worker_peaks(client)
        address = client.scheduler.address
        command = [
            *("fit", dataset, "--reference", "mag1", "--sensor", "mag2"),
            *("--model", "affine", "--method", "lstsq", "--unordered"),
            *("-o", os.path.join(folder, "cal.json"), "--quiet", "--force", "--output", "json"),
        ]
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
            cluster_seconds, code = timed(lambda: main([*command, "--scheduler", address]))
        peaks = worker_peaks(client)
    if code != 0:
        raise SystemExit(f"magalign fit --scheduler exited with {code}")
    here_before = peak_rss_mb()
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        plain_seconds, code = timed(lambda: main(command))
    if code != 0:
        raise SystemExit(f"magalign fit exited with {code}")
    print(
        f"   magalign fit --scheduler (2 workers): {cluster_seconds:.1f} s, "
        f"{rows / cluster_seconds / 1e6:.2f} M rows/s; worker peak RSS "
        f"{', '.join(f'{peak:.0f}' for peak in peaks)} MB (after writing: "
        f"{', '.join(f'{peak:.0f}' for peak in before)} MB)"
    )
    print(
        f"   magalign fit, no cluster (1 process, streamed): {plain_seconds:.1f} s, "
        f"{rows / plain_seconds / 1e6:.2f} M rows/s; this process's peak RSS "
        f"{peak_rss_mb():.0f} MB (before: {here_before:.0f} MB); cluster ÷ streamed time "
        f"{cluster_seconds / plain_seconds:.2f}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes: about a minute")
    parser.add_argument("--rows", type=float, help="rows of the throughput runs (default 2e7)")
    parser.add_argument("--memory-rows", type=float, help="rows fitted in memory (default 4e6)")
    parser.add_argument("--huge-rows", type=float, help="rows generated out of core (1.5e9)")
    parser.add_argument("--dataset-rows", type=float, help="rows of the Parquet dataset (1e8)")
    parser.add_argument("--memory-limit", default="1GB", help="per worker (default: 1GB)")
    parser.add_argument("--folder", help="where the dataset is written (default: a temp folder)")
    parser.add_argument(
        "--skip", action="append", default=[], choices=("throughput", "generated", "dataset")
    )
    arguments = parser.parse_args()
    quick = arguments.quick
    rows = int(arguments.rows or (2e6 if quick else 2e7))
    memory_rows = int(arguments.memory_rows or (1e6 if quick else 4e6))
    huge_rows = int(arguments.huge_rows or (4e6 if quick else 1.5e9))
    dataset_rows = int(arguments.dataset_rows or (2e6 if quick else 1e8))
    print(
        f"bench_dask: {os.cpu_count()} cores, machine shared (timings noisy); "
        f"numpy {np.__version__}, magalign {ma.__version__}"
    )
    print("   bytes per partition's statistic:", statistic_sizes())
    if "throughput" not in arguments.skip:
        throughput(rows, memory_rows, arguments.memory_limit)
    if "generated" not in arguments.skip:
        out_of_core_generated(huge_rows, arguments.memory_limit)
    if "dataset" not in arguments.skip:
        folder = tempfile.mkdtemp(prefix="bench-dask-", dir=arguments.folder)
        try:
            out_of_core_dataset(dataset_rows, arguments.memory_limit, folder)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
