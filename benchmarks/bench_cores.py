"""The compiled kernels against the numpy path, and both against their floors, in one run.

On the same in-memory arrays of N rows (default 1e7), with the best of several repeats, the
two paths alternating within each repeat (``MAGALIGN_KERNELS`` is read at every call):

- ``fit_alignment`` (linear, affine, rotation by least squares) ÷ the floor of one numpy pass
  over the inputs, ``reference.sum() + sensor.sum()``; target :data:`FIT_TARGET`;
- ``Alignment.apply`` and ``Intrinsic.apply`` ÷ the floor of one ``sensor @ H.T + offset``;
  target :data:`APPLY_TARGET` (and, for scale, ÷ one ``sensor.copy()``, which reads and writes
  the rows once: numpy's product is far slower than memory, and slower still on a busy
  machine, where OpenBLAS's threads wait for each other);
- the one-time costs, each in a new process: importing numba and loading the compiled kernels
  from numba's cache, and compiling them (with an empty cache, in a temporary folder).

Run: ``python benchmarks/bench_cores.py [--rows 10000000] [--repeats 7] [--no-compile]``.
On a machine that others share, take the best of several runs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable

import numpy as np

import magalign as ma
from magalign.reductions import _kernels

FIT_TARGET = 1.5  # fit ÷ one numpy pass over the inputs, with the kernels
APPLY_TARGET = 1.2  # apply ÷ one sensor @ H.T + offset, with the kernels
MODELS = ("linear", "affine", "rotation")
PATHS = ("numba", "numpy")


def recording(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A realistic pair: 1° misalignment, 2% gain, 200 nT offset, 1 nT noise, 50,000 nT."""
    directions = rng.standard_normal((n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    sensor = 50_000.0 * directions
    matrix = ma.euler_to_matrix(1.0, -0.5, 0.7, degrees=True) * 1.02
    reference = sensor @ matrix.T + np.array([200.0, -150.0, 80.0])
    sensor += rng.normal(0.0, 1.0, sensor.shape)
    reference += rng.normal(0.0, 1.0, reference.shape)
    return reference, sensor


def timed(function: Callable[[], object]) -> float:
    start = time.perf_counter()
    function()
    return time.perf_counter() - start


def with_path(path: str, function: Callable[[], object]) -> Callable[[], object]:
    def run() -> object:
        os.environ[_kernels.KERNELS_VARIABLE] = path
        return function()

    return run


def best_of(cases: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """The best time of each case, the cases interleaved within every repeat."""
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(repeats):
        for name, function in cases.items():
            best[name] = min(best[name], timed(function))
    return best


def one_time_costs() -> tuple[float, float, float]:
    """Seconds to import numba, to load the kernels from the cache, and to compile them."""
    probe = (
        "import time; t = time.perf_counter(); import numba; a = time.perf_counter() - t; "
        "t = time.perf_counter(); import magalign.reductions._compiled; "
        "print(a, time.perf_counter() - t)"
    )
    subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True)  # fill cache
    cached = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True)
    numba_import, load = map(float, cached.stdout.split())
    with tempfile.TemporaryDirectory(prefix="magalign-numba-cache-") as folder:
        environment = dict(os.environ, NUMBA_CACHE_DIR=folder)
        fresh = subprocess.run(
            [sys.executable, "-c", probe], check=True, capture_output=True, env=environment
        )
    compile_seconds = float(fresh.stdout.split()[1])
    return numba_import, load, compile_seconds


def thread_scaling(repeats: int) -> float:
    """How much faster two threads run a trivially parallel numba loop than one.

    2 on two idle processors; about 1 where the second is busy with other work, and then a
    fit on two threads is no faster than on one either.
    """
    import numba

    @numba.njit(parallel=True)  # type: ignore[misc]
    def work(values: np.ndarray) -> float:
        total = 0.0
        for i in numba.prange(values.shape[0]):
            value = values[i]
            for _ in range(20):
                value = value * 1.0000001 + 1e-9
            total += value
        return total

    values = np.ones(10**7)
    work(values[:10])
    threads = numba.get_num_threads()
    best = {}
    try:
        for count in (1, threads):
            numba.set_num_threads(count)
            best[count] = min(timed(lambda: work(values)) for _ in range(repeats))
    finally:
        numba.set_num_threads(threads)
    return best[1] / best[threads]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=10_000_000, help="N (default 1e7)")
    parser.add_argument("--repeats", type=int, default=7, help="best of this many (default 7)")
    parser.add_argument(
        "--no-compile", action="store_true", help="skip the one-time costs (a fresh compile)"
    )
    arguments = parser.parse_args()
    warnings.simplefilter("ignore", ma.CalibrationWarning)
    kernels = _kernels.compiled(10**9)
    if kernels is None:
        sys.exit("numba is not installed (pip install 'magalign[fast]'): nothing to compare")
    import numba

    n = arguments.rows
    reference, sensor = recording(n, np.random.default_rng(20261214))
    print(
        f"N = {n:,} rows in memory; best of {arguments.repeats}; numba {numba.__version__}, "
        f"{numba.get_num_threads()} threads, {os.cpu_count()} processors"
    )
    for path in PATHS:  # warm up: caches loaded, pages touched
        os.environ[_kernels.KERNELS_VARIABLE] = path
        ma.fit_alignment(reference[:300_000], sensor[:300_000], model="affine", method="lstsq")

    cases: dict[str, Callable[[], object]] = {"floor": lambda: reference.sum() + sensor.sum()}
    for model in MODELS:
        for path in PATHS:
            cases[f"{model} {path}"] = with_path(
                path,
                lambda model=model: ma.fit_alignment(
                    reference, sensor, model=model, method="lstsq"
                ),
            )
    threads = numba.get_num_threads()

    def one_thread() -> object:
        numba.set_num_threads(1)
        try:
            os.environ[_kernels.KERNELS_VARIABLE] = "numba"
            return ma.fit_alignment(reference, sensor, model="affine", method="lstsq")
        finally:
            numba.set_num_threads(threads)

    cases["affine numba, 1 thread"] = one_thread
    times = best_of(cases, arguments.repeats)
    print()
    print(f"{'fit':<10} {'numba ms':>9} {'numpy ms':>9} {'numba/floor':>12} {'numpy/floor':>12}")
    fit_met = []
    for model in MODELS:
        kernel, plain = times[f"{model} numba"], times[f"{model} numpy"]
        fit_met.append(kernel / times["floor"] <= FIT_TARGET)
        print(
            f"{model:<10} {kernel * 1e3:9.1f} {plain * 1e3:9.1f} "
            f"{kernel / times['floor']:12.2f} {plain / times['floor']:12.2f}"
        )
    print(f"{'floor':<10} {times['floor'] * 1e3:9.1f}   (reference.sum() + sensor.sum())")
    single = times["affine numba, 1 thread"]
    print(
        f"affine with the kernels on one thread: {single * 1e3:.1f} ms, "
        f"{single / times['floor']:.2f}x the floor (which is one thread too)"
    )

    alignment = ma.fit_alignment(reference, sensor, model="affine", method="lstsq")
    raw = sensor @ np.diag([1.1, 0.95, 1.02]).T + [300.0, -200.0, 100.0]
    intrinsic = ma.fit_intrinsic(raw[:200_000], field=50_000.0)
    matrix, offset = alignment.matrix, alignment.offset
    apply_cases: dict[str, Callable[[], object]] = {
        "floor": lambda: sensor @ matrix.T + offset,
        "copy": sensor.copy,
    }
    for path in PATHS:
        apply_cases[f"Alignment {path}"] = with_path(path, lambda: alignment.apply(sensor))
        apply_cases[f"Intrinsic {path}"] = with_path(path, lambda: intrinsic.apply(raw))
    apply_times = best_of(apply_cases, arguments.repeats)
    print()
    print(f"{'apply':<10} {'numba ms':>9} {'numpy ms':>9} {'numba/floor':>12} {'numpy/floor':>12}")
    apply_met = []
    for name in ("Alignment", "Intrinsic"):
        kernel, plain = apply_times[f"{name} numba"], apply_times[f"{name} numpy"]
        apply_met.append(kernel / apply_times["floor"] <= APPLY_TARGET)
        print(
            f"{name:<10} {kernel * 1e3:9.1f} {plain * 1e3:9.1f} "
            f"{kernel / apply_times['floor']:12.2f} {plain / apply_times['floor']:12.2f}"
        )
    print(f"{'floor':<10} {apply_times['floor'] * 1e3:9.1f}   (sensor @ H.T + offset)")
    best_apply = min(apply_times["Alignment numba"], apply_times["Intrinsic numba"])
    print(
        f"{'copy':<10} {apply_times['copy'] * 1e3:9.1f}   (sensor.copy(): one read and one "
        f"write of the rows; the kernels' best apply is {best_apply / apply_times['copy']:.2f}x it)"
    )
    os.environ.pop(_kernels.KERNELS_VARIABLE, None)

    print()
    print(
        f"{numba.get_num_threads()} threads ran a trivially parallel loop "
        f"{thread_scaling(arguments.repeats):.2f}x as fast as one (2 on two idle processors)"
    )
    print(
        f"fit within {FIT_TARGET}x the floor with the kernels: "
        f"{'met' if all(fit_met) else 'NOT met'} (linear, affine, rotation)"
    )
    print(
        f"apply within {APPLY_TARGET}x its floor with the kernels: "
        f"{'met' if all(apply_met) else 'NOT met'} (Alignment, Intrinsic)"
    )
    if not arguments.no_compile:
        numba_import, load, compile_seconds = one_time_costs()
        print(
            f"once per process: import numba {numba_import:.2f} s, kernels from the cache "
            f"{load:.2f} s; once per machine: compiling them {compile_seconds:.1f} s"
        )


if __name__ == "__main__":
    main()
