"""The Dask engine against the in-memory fit, measured side by side in one run.

On the same rows (a pair turned through random orientations, time-ordered noise), for each N:

- ``fit_alignment`` of numpy arrays (the in-memory fit, one chunk loop);
- ``fit_alignment`` of the same rows as Dask arrays persisted on a local ``distributed``
  cluster (``--workers`` in-process workers of one thread each), partitions of ``--partition``
  rows: regrouped onto the chunk grid (the default, ``DaskSource(regroup=True)``), and kept as
  they are (``regroup=False``);
- with ``--robust``, a robust (Huber) fit, in memory and on the cluster;
- ``Alignment.apply`` of numpy arrays, and of the Dask arrays computed.

Each time is the best of ``--repeats`` runs, the in-memory and Dask runs alternating; what to
read are the ratios (Dask ÷ in memory) and the largest difference of the fitted matrices (to
show both did the same work). A local cluster on one machine measures the engine's overhead
(graphs, scheduling, the tree of merges), not a cluster's gain: the workers share this
machine's cores with the client.

Run: ``python benchmarks/bench_dask_engine.py [--rows 1000000 4000000] [--repeats 3]
[--robust]``.
"""

from __future__ import annotations

import argparse
import functools
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

import magalign as ma
from magalign.estimators.alignment import fit_alignment_source
from magalign.reductions.dask import DaskSource

Timed = dict[str, tuple[Callable[[], ma.Alignment], Callable[[], ma.Alignment]]]


def seconds(function: Callable[[], Any]) -> tuple[float, Any]:
    start = time.perf_counter()
    result = function()
    return time.perf_counter() - start, result


def cases(sim: Any, reference: Any, sensor: Any, *, robust: bool) -> Timed:
    """Each case: the in-memory fit, and the same fit of the Dask arrays."""
    arrays = {"reference": reference, "sensor": sensor}
    timed: Timed = {
        "fit (lstsq)": (
            lambda: ma.fit_alignment(sim.reference, sim.sensor, method="lstsq"),
            lambda: ma.fit_alignment(reference, sensor, method="lstsq"),
        ),
        "fit (lstsq), partitions kept": (
            lambda: ma.fit_alignment(sim.reference, sim.sensor, method="lstsq"),
            lambda: fit_alignment_source(DaskSource(arrays, regroup=False), method="lstsq"),
        ),
        "fit (tls, affine)": (
            lambda: ma.fit_alignment(sim.reference, sim.sensor, model="affine"),
            lambda: ma.fit_alignment(reference, sensor, model="affine"),
        ),
    }
    if robust:
        timed["robust huber"] = (
            lambda: ma.fit_alignment_robust(sim.reference, sim.sensor).result,
            lambda: ma.fit_alignment_robust(reference, sensor).result,
        )
    return timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, nargs="+", default=[1_000_000, 4_000_000])
    parser.add_argument("--partition", type=int, default=250_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--robust", action="store_true", help="also a robust fit (minutes)")
    arguments = parser.parse_args()

    import dask
    import dask.array as da
    import distributed

    warnings.simplefilter("ignore", ma.CalibrationWarning)
    warnings.filterwarnings("ignore", message="Sending large graph")  # the arrays, once
    cluster = distributed.LocalCluster(
        n_workers=arguments.workers, threads_per_worker=1, processes=False, dashboard_address=":0"
    )
    client = distributed.Client(cluster)
    try:
        for rows in arguments.rows:
            sim = ma.simulate(rows, misalignment=[0.01, -0.02, 0.005], noise=1.0, rng=0)
            chunks = (arguments.partition, 3)
            reference, sensor = dask.persist(
                da.from_array(sim.reference, chunks=chunks),
                da.from_array(sim.sensor, chunks=chunks),
            )
            distributed.wait([reference, sensor])
            print(
                f"N = {rows:,}, partitions of {arguments.partition:,} rows, "
                f"{arguments.workers} workers"
            )
            for name, (in_memory, on_dask) in cases(
                sim, reference, sensor, robust=arguments.robust
            ).items():
                memory_time = dask_time = float("inf")
                for _ in range(arguments.repeats):  # alternating, so that load falls on both
                    elapsed, expected = seconds(in_memory)
                    memory_time = min(memory_time, elapsed)
                    elapsed, actual = seconds(on_dask)
                    dask_time = min(dask_time, elapsed)
                difference = float(np.max(np.abs(actual.matrix - expected.matrix)))
                print(
                    f"  {name:30s} in memory {memory_time:7.3f} s  Dask {dask_time:7.3f} s  "
                    f"ratio {dask_time / memory_time:6.2f}  |dH| {difference:.1e}"
                )
            fit = ma.fit_alignment(sim.reference, sim.sensor, method="lstsq")
            lazy = fit.apply(sensor)
            numpy_apply = min(
                seconds(functools.partial(fit.apply, sim.sensor))[0]
                for _ in range(arguments.repeats)
            )
            dask_apply = min(seconds(lazy.compute)[0] for _ in range(arguments.repeats))
            print(
                f"  {'apply':30s} in memory {numpy_apply:7.3f} s  Dask {dask_apply:7.3f} s  "
                f"ratio {dask_apply / numpy_apply:6.2f}"
            )
    finally:
        client.close()
        cluster.close()


if __name__ == "__main__":
    main()
