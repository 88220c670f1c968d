"""Dask as an engine of the fits: the same estimators on partitions, reduced where they live.

Every public fit given Dask arrays (or data frames) runs its passes as a graph of one task per
partition and a tree of merges (magalign.reductions.dask, magalign.reductions.partitioned) and
must give the fit of the same rows held in memory: to rounding where the partitions are
regrouped onto the chunk grid (the default), whatever the partitioning, an empty partition
included. Apply over a Dask array stays lazy and keeps every row in order.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from dataclasses import dataclass

import numpy as np
import pytest

import magalign as ma
from magalign.estimators.alignment import fit_alignment_source, reduce_alignment
from magalign.reductions.engine import NoHints
from magalign.reductions.partitioned import merge_pair, merge_tree
from magalign.reductions.sources import ArraySource, DerivedSource

da = pytest.importorskip("dask.array")
dask = pytest.importorskip("dask")
distributed = pytest.importorskip("distributed")

from magalign.reductions.dask import DaskSource  # noqa: E402 (needs dask)

pytestmark = pytest.mark.filterwarnings("ignore::magalign.CalibrationWarning")

ROWS = 6000
FIELD_NT = 50_000.0
# The same rows in one chunk give the same statistics bit for bit; a merge in a tree instead of
# in sequence (partitions after the first choose their own anchor) changes the rounding of
# sums of order N B^2 in their last digits: estimates agree to ~1e-15 of their size.
SAME_RTOL = 1e-12
# The long-run covariance is built from block scores P_b - G_b (C - C0), small differences of
# sums about the anchor; about different anchors they round differently, by up to ~1e-11 of
# the covariance as measured here (8e-12 at most), far below its own spread (~25 % over 32
# batches).
MERGED_COVARIANCE_RTOL = 1e-10
# Offsets near zero are compared against the field: 1e-12 of 50,000 nT.
OFFSET_ATOL_NT = SAME_RTOL * FIELD_NT
# Partitions as they are (regroup=False) measure the sensors' noise on other rows: a few
# percent of a noise ratio that corrects the matrix by 3 sigma^2 / F^2 (6e-9 here), so the
# matrices differ by ~1e-10, a thousandth of a standard error (5e-7).
KEPT_PARTITIONS_STDERR = 0.01

UNEVEN = (700, 0, 2300, 3000)  # with one empty partition
PARTITIONINGS = [(ROWS,), (1000,) * 6, UNEVEN]


@pytest.fixture(scope="module")
def client():
    """Two in-process workers of one thread each: the scheduler every test here uses."""
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0"
    )
    with distributed.Client(cluster) as connected:
        yield connected
    cluster.close()


@pytest.fixture(scope="module")
def pair():
    """A turning pair in time order with residuals correlated in time (a slow disturbance)."""
    sim = ma.simulate_turning(ROWS, rate_hz=100.0, noise=2.0, rng=1)
    slow = 3.0 * np.sin(2.0 * np.pi * np.arange(ROWS) / 700.0)[:, None]
    rng = np.random.default_rng(3)
    return {
        "reference": sim.reference + slow,
        "sensor": sim.sensor,
        "weights": rng.uniform(0.5, 2.0, ROWS),
        "current": rng.uniform(0.0, 20.0, ROWS),
    }


def lazy(values, partitions):
    return da.from_array(values, chunks=(partitions, *values.shape[1:]))


def relative(actual, expected):
    return float(np.max(np.abs(np.asarray(actual) - expected)) / np.max(np.abs(expected)))


def assert_same_alignment(actual, expected, covariance_rtol=SAME_RTOL):
    assert relative(actual.matrix, expected.matrix) <= SAME_RTOL
    np.testing.assert_allclose(actual.offset, expected.offset, rtol=0, atol=OFFSET_ATOL_NT)
    assert relative(actual.residual_rms, expected.residual_rms) <= SAME_RTOL
    assert (actual.covariance is None) == (expected.covariance is None)
    if expected.covariance is not None:
        assert relative(actual.covariance, expected.covariance) <= covariance_rtol
    assert actual.covariance_kind == expected.covariance_kind
    assert actual.n_samples == expected.n_samples
    assert actual.noise_model == expected.noise_model
    if expected.noise_ratio is None:
        assert actual.noise_ratio is None
    else:
        assert actual.noise_ratio == pytest.approx(expected.noise_ratio, rel=SAME_RTOL)


ALIGNMENT_CASES = [
    ("linear", "tls", ()),
    ("linear", "lstsq", ("weights",)),
    ("linear", "quadratic", ()),
    ("affine", "tls", ("current",)),
    ("affine", "lstsq", ("weights", "current")),
    ("rotation", "tls", ("weights",)),
    ("rotation", "lstsq", ()),
]


@pytest.mark.parametrize("partitions", PARTITIONINGS, ids=["one", "even", "uneven"])
@pytest.mark.parametrize(("model", "method", "extra"), ALIGNMENT_CASES)
def test_an_alignment_on_dask_is_the_in_memory_fit(client, pair, model, method, extra, partitions):
    options = {name: pair[name] for name in extra}
    expected = ma.fit_alignment(
        pair["reference"], pair["sensor"], model=model, method=method, **options
    )
    lazy_options = {name: lazy(values, partitions) for name, values in options.items()}
    actual = ma.fit_alignment(
        lazy(pair["reference"], partitions),
        lazy(pair["sensor"], partitions),
        model=model,
        method=method,
        **lazy_options,
    )
    assert expected.covariance_kind.startswith(("jackknife", "first order"))  # blocks in order
    assert_same_alignment(actual, expected)


@pytest.mark.parametrize(("model", "method", "extra"), ALIGNMENT_CASES)
def test_partitions_merged_in_a_tree_give_the_fit_of_chunks_merged_in_turn(
    client, pair, model, method, extra
):
    """Chunks of 2000 rows: three partitions of one chunk each, anchors rebased where they meet."""
    options = {name: pair[name] for name in extra}
    expected = ma.fit_alignment(
        pair["reference"], pair["sensor"], model=model, method=method, chunk_rows=2000, **options
    )
    lazy_options = {name: lazy(values, UNEVEN) for name, values in options.items()}
    actual = ma.fit_alignment(
        lazy(pair["reference"], UNEVEN),
        lazy(pair["sensor"], UNEVEN),
        model=model,
        method=method,
        chunk_rows=2000,
        **lazy_options,
    )
    assert_same_alignment(actual, expected, MERGED_COVARIANCE_RTOL)


def test_the_blocks_of_the_long_run_covariance_arrive_in_row_order(client, pair):
    arrays = {"reference": pair["reference"], "sensor": pair["sensor"]}
    expected = reduce_alignment(ArraySource(arrays), method="lstsq", chunk_rows=1000).linear
    source = DaskSource({name: lazy(values, UNEVEN) for name, values in arrays.items()})
    actual = reduce_alignment(source, method="lstsq", chunk_rows=1000).linear
    np.testing.assert_array_equal(actual.blocks.rows, expected.blocks.rows)
    solution = expected.solution()
    scores = actual.blocks.scores(solution, actual.anchor)
    reference = expected.blocks.scores(solution, expected.anchor)
    # Scores at the solution are sums of residual-sized terms: compared against their spread.
    assert relative(scores, reference) <= 1e-9
    np.testing.assert_allclose(actual.blocks.gram, expected.blocks.gram, rtol=SAME_RTOL)


@pytest.mark.parametrize(
    ("model", "method", "loss"), [("affine", "tls", "huber"), ("rotation", "lstsq", "tukey")]
)
def test_a_robust_alignment_on_dask_is_the_in_memory_fit(client, pair, model, method, loss):
    rng = np.random.default_rng(4)
    spiked = pair["reference"].copy()
    spiked[rng.choice(ROWS, 60, replace=False)] += 800.0
    expected = ma.fit_alignment_robust(
        spiked, pair["sensor"], model=model, method=method, loss=loss
    )
    # Tukey's two stages make about 200 passes: on Dask's threads rather than the cluster,
    # whose round trip per pass (tens of milliseconds) would make this one test take ten
    # seconds; Huber's run on the cluster.
    with dask.config.set(scheduler="threads" if loss == "tukey" else client):
        actual = ma.fit_alignment_robust(
            lazy(spiked, UNEVEN),
            lazy(pair["sensor"], UNEVEN),
            model=model,
            method=method,
            loss=loss,
        )
    assert_same_alignment(actual.result, expected.result)
    assert actual.n_outliers == expected.n_outliers >= 55
    assert actual.iterations == expected.iterations
    assert actual.weights is None  # counted, not gathered
    assert actual.outliers is None


@pytest.fixture(scope="module")
def array_readings():
    return ma.simulate_array(ROWS, sensors=3, noise=0.5, rng=5).readings


def assert_same_intrinsic(actual, expected):
    assert relative(actual.matrix, expected.matrix) <= SAME_RTOL
    np.testing.assert_allclose(actual.offset, expected.offset, rtol=0, atol=OFFSET_ATOL_NT)
    assert relative(actual.covariance, expected.covariance) <= SAME_RTOL
    assert relative(actual.residual_rms, expected.residual_rms) <= SAME_RTOL
    assert actual.iterations == expected.iterations
    assert actual.covariance_kind == expected.covariance_kind


@pytest.mark.parametrize("model", ["ellipsoid", "diagonal", "sphere"])
@pytest.mark.parametrize("chunk_rows", [2000, 1 << 20])
def test_an_intrinsic_calibration_on_dask_is_the_in_memory_fit(
    client, array_readings, pair, model, chunk_rows
):
    raw = array_readings["s2"]
    weights = pair["weights"]
    expected = ma.fit_intrinsic(
        raw, field=FIELD_NT, model=model, weights=weights, chunk_rows=chunk_rows
    )
    actual = ma.fit_intrinsic(
        lazy(raw, UNEVEN),
        field=FIELD_NT,
        model=model,
        weights=lazy(weights, UNEVEN),
        chunk_rows=chunk_rows,
    )
    assert_same_intrinsic(actual, expected)


def test_an_intrinsic_calibration_with_a_current_on_dask(client, array_readings, pair):
    raw = array_readings["s3"] + np.multiply.outer(pair["current"], [30.0, -20.0, 10.0])
    expected = ma.fit_intrinsic(raw, field=FIELD_NT, current=pair["current"])
    actual = ma.fit_intrinsic(lazy(raw, UNEVEN), field=FIELD_NT, current=pair["current"])
    assert_same_intrinsic(actual, expected)
    np.testing.assert_allclose(actual.interference, expected.interference, rtol=SAME_RTOL)


def test_a_robust_intrinsic_calibration_on_dask(client, array_readings):
    rng = np.random.default_rng(6)
    raw = array_readings["s2"].copy()
    raw[rng.choice(ROWS, 50, replace=False)] += 900.0
    expected = ma.fit_intrinsic_robust(raw, field=FIELD_NT, loss="huber")
    with dask.config.set(scheduler="threads"):  # its 90 passes: as for Tukey's above
        actual = ma.fit_intrinsic_robust(lazy(raw, UNEVEN), field=FIELD_NT, loss="huber")
    assert_same_intrinsic(actual.result, expected.result)
    assert actual.n_outliers == expected.n_outliers > 0


def test_an_array_on_dask_is_the_in_memory_fit(client, array_readings):
    expected = ma.fit_array(array_readings, reference="s1", field=FIELD_NT)
    actual = ma.fit_array(
        {name: lazy(values, UNEVEN) for name, values in array_readings.items()},
        reference="s1",
        field=FIELD_NT,
    )
    for name, intrinsic in expected.intrinsics.items():
        assert_same_intrinsic(actual.intrinsics[name], intrinsic)
    for name, alignment in expected.alignments.items():
        assert_same_alignment(actual.alignments[name], alignment)


def test_a_dask_data_frame_fits_by_its_columns(client, pair):
    dd = pytest.importorskip("dask.dataframe")
    pd = pytest.importorskip("pandas")
    table = pd.DataFrame(
        np.hstack([pair["reference"], pair["sensor"]]), columns=["x1", "y1", "z1", "x2", "y2", "z2"]
    )
    table["w"] = pair["weights"]
    frame = dd.from_pandas(table, npartitions=4)
    expected = ma.fit_alignment(pair["reference"], pair["sensor"], weights=pair["weights"])
    by_columns = ma.fit_alignment(
        frame[["x1", "y1", "z1"]], frame[["x2", "y2", "z2"]], weights=frame["w"]
    )
    assert_same_alignment(by_columns, expected)
    source = DaskSource.from_dataframe(
        frame,
        {"reference": ("x1", "y1", "z1"), "sensor": ("x2", "y2", "z2")},
        weights="w",
    )
    assert source.rows == ROWS
    assert_same_alignment(fit_alignment_source(source), expected)
    with pytest.raises(ValueError, match=r"No column 'x9' in the data frame"):
        DaskSource.from_dataframe(frame, {"reference": ("x9", "y1", "z1")})


def partition_tasks(stream, kind):
    return [task for task in stream.data if str(task["key"]).startswith(f"('magalign-{kind}-")]


def test_a_robust_fit_reads_no_row_into_this_process(client, pair, monkeypatch):
    """Its medians and counts are reductions too: no pass of it reads the rows locally."""

    def refuse(self, chunk_rows):
        raise AssertionError("a local pass")

    monkeypatch.setattr(DaskSource, "chunks", refuse)
    rng = np.random.default_rng(7)
    spiked = pair["reference"][:2000].copy()
    spiked[rng.choice(2000, 20, replace=False)] += 800.0
    with dask.config.set(scheduler="threads"):
        fit = ma.fit_alignment_robust(
            lazy(spiked, (500,) * 4), lazy(pair["sensor"][:2000], (500,) * 4)
        )
    assert fit.n_outliers >= 18


def test_a_pass_runs_one_task_per_partition_on_the_workers(client, pair):
    partitions = (1000,) * 6
    arrays = {name: lazy(pair[name], partitions) for name in ("reference", "sensor")}
    with distributed.get_task_stream(client) as stream:
        fit = fit_alignment_source(DaskSource(arrays), method="lstsq", chunk_rows=1000)
    reduced = partition_tasks(stream, "partition")
    merged = partition_tasks(stream, "merge")
    assert len(reduced) == len(partitions)  # one pass: one task per partition
    assert len(merged) == len(partitions) - 1  # a binary tree
    workers = set(client.scheduler_info()["workers"])
    assert {task["worker"] for task in reduced} <= workers
    assert fit.n_samples == ROWS


def test_partitions_kept_as_they_are_move_no_row(client, pair):
    arrays = {name: lazy(pair[name], UNEVEN) for name in ("reference", "sensor")}
    expected = ma.fit_alignment(pair["reference"], pair["sensor"])
    with distributed.get_task_stream(client) as stream:
        kept = fit_alignment_source(DaskSource(arrays, regroup=False))
    assert len(partition_tasks(stream, "partition")) == 3  # the empty one needs no task
    assert not [task for task in stream.data if "rechunk" in str(task["key"])]
    assert np.all(
        np.abs(kept.matrix - expected.matrix)
        <= KEPT_PARTITIONS_STDERR * expected.stderr.reshape(3, 3)
    )


def test_a_persisted_source_is_read_where_it_is_held(client, pair):
    arrays = {name: lazy(pair[name], UNEVEN) for name in ("reference", "sensor")}
    persisted = DaskSource(arrays).persist(chunk_rows=2000)
    distributed.wait(list(persisted.arrays.values()))  # persisting runs in the background
    assert persisted.arrays["sensor"].chunks[0] == (2000, 2000, 2000)
    with distributed.get_task_stream(client) as stream:
        fit = fit_alignment_source(persisted, chunk_rows=2000)
    assert not [task for task in stream.data if "rechunk" in str(task["key"])]
    expected = ma.fit_alignment(pair["reference"], pair["sensor"], chunk_rows=2000)
    assert_same_alignment(fit, expected, MERGED_COVARIANCE_RTOL)


def test_apply_over_dask_is_lazy_and_keeps_every_row_in_order(client, pair, array_readings):
    fit = ma.fit_alignment(
        pair["reference"], pair["sensor"], model="affine", current=pair["current"]
    )
    sensor = lazy(pair["sensor"], UNEVEN)
    corrected = fit.apply(sensor, current=lazy(pair["current"], (3000, 3000)))
    assert isinstance(corrected, da.Array)
    assert corrected.chunks == sensor.chunks
    np.testing.assert_array_equal(
        corrected.compute(), fit.apply(pair["sensor"], current=pair["current"])
    )
    calibration = ma.fit_array(array_readings, reference="s1", field=FIELD_NT)
    readings = {name: lazy(values, UNEVEN) for name, values in array_readings.items()}
    out = calibration.apply(readings)
    expected = calibration.apply(array_readings)
    for name, values in out.items():
        assert values.chunks == readings[name].chunks
        np.testing.assert_array_equal(values.compute(), expected[name])
    with pytest.raises(ValueError, match=r"give it as `current`"):
        fit.apply(sensor)
    bad = pair["sensor"].copy()
    bad[4321, 2] = np.inf
    lazy_bad = fit.apply(lazy(bad, UNEVEN), current=lazy(pair["current"], UNEVEN))
    with pytest.raises(ValueError, match=r"`sensor` contains 1 non-finite .* first in row 4321;"):
        lazy_bad.compute()  # refused when computed, naming the row among all the rows


def test_dask_inputs_are_checked_as_arrays_are(client, pair):
    reference = lazy(pair["reference"], UNEVEN)
    with pytest.raises(
        ValueError, match=r"Expected `sensor` to have shape \(N, 3\), got \(6000, 2\)"
    ):
        ma.fit_alignment(reference, lazy(pair["sensor"][:, :2], UNEVEN))
    with pytest.raises(ValueError, match=r"same number of rows"):
        ma.fit_alignment(reference, lazy(pair["sensor"][:-1], (ROWS - 1,)))
    bad = pair["sensor"].copy()
    bad[4321, 1] = np.nan
    with pytest.raises(ValueError, match=r"`sensor` contains 1 non-finite value.*row 4321"):
        ma.fit_alignment(reference, lazy(bad, UNEVEN))
    with pytest.raises(ValueError, match=r"`sensor` contains 1 non-finite value.*row 4321"):
        ma.fit_alignment_robust(reference, lazy(bad, UNEVEN))
    with pytest.raises(ValueError, match=r"`weights` must be non-negative"):
        ma.fit_alignment(
            reference, lazy(pair["sensor"], UNEVEN), weights=-lazy(pair["weights"], UNEVEN)
        )
    with pytest.raises(ma.DegenerateDataError, match=r"at least"):
        ma.fit_alignment(reference[:0], lazy(pair["sensor"], UNEVEN)[:0])
    with pytest.raises(ValueError, match=r"Expected `sensor` to be numeric"):
        ma.fit_alignment(reference, da.zeros((ROWS, 3), dtype=complex))


@dataclass(frozen=True)
class Rows(NoHints):
    """A statistic that keeps the rows it saw, in the order merged."""

    rows: tuple[int, ...]

    def merge(self, other: Rows) -> Rows:
        return Rows(self.rows + other.rows)


def test_empty_partitions_and_passes_give_no_statistic():
    assert merge_pair(None, None) is None
    assert merge_tree([]) is None
    merged = merge_tree([None, Rows((1, 2)), None, Rows((3,)), Rows(()), None, Rows((4,))])
    assert merged.rows == (1, 2, 3, 4)
    order = merge_tree(["a", "b", "c", "d", "e"], lambda a, b: f"({a}{b})")
    assert order == "(((ab)(cd))e)"  # neighbours only, left before right
    source = DaskSource({"values": da.zeros((0, 3), chunks=((0,), (3,)))})
    assert source.map_reduce(lambda chunk: pytest.fail("no chunk to reduce"), 10) is None
    assert list(source.chunks(10)) == []


def test_a_local_pass_reads_the_partitions_in_order(client, pair):
    source = DaskSource({"sensor": lazy(pair["sensor"], UNEVEN)}, lazy(pair["weights"], UNEVEN))
    chunks = list(source.chunks(2500))
    assert [chunk.start for chunk in chunks] == [0, 2500, 5000]
    np.testing.assert_array_equal(np.concatenate([c["sensor"] for c in chunks]), pair["sensor"])
    np.testing.assert_array_equal(np.concatenate([c.weights for c in chunks]), pair["weights"])


def calibrated(chunk):
    """A derived source's arrays: the sensor doubled (shipped to the workers by value)."""
    return {"reference": chunk["reference"], "sensor": 2.0 * chunk["sensor"]}


def test_workers_in_other_processes_run_the_derived_passes(pair):
    """Everything shipped to the workers pickles: the statistics' closures and derived sources."""
    # One worker process (starting one costs seconds on a loaded machine): what crosses
    # to it is pickled exactly as for many.
    cluster = distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0"
    )
    arrays = {name: lazy(pair[name], UNEVEN) for name in ("reference", "sensor")}
    with (
        distributed.Client(cluster, set_as_default=False) as remote,
        dask.config.set(scheduler=remote),
        distributed.get_task_stream(remote) as stream,
    ):
        alignment = ma.fit_alignment(arrays["reference"], arrays["sensor"], chunk_rows=2000)
        doubled = fit_alignment_source(
            DerivedSource(DaskSource(arrays), arrays=calibrated), method="lstsq"
        )
    cluster.close()
    assert len(partition_tasks(stream, "partition")) == 3 + 1
    expected = ma.fit_alignment(pair["reference"], pair["sensor"], chunk_rows=2000)
    assert_same_alignment(alignment, expected, MERGED_COVARIANCE_RTOL)
    in_memory = ma.fit_alignment(pair["reference"], 2.0 * pair["sensor"], method="lstsq")
    assert_same_alignment(doubled, in_memory)


def test_a_fit_without_a_dask_engine_refuses_dask_arrays(pair):
    reference, sensor = (lazy(pair[name], UNEVEN) for name in ("reference", "sensor"))
    with pytest.raises(ValueError, match=r"fit_delay has no Dask engine"):
        ma.fit_delay(reference, sensor, rate_hz=100.0)


def test_magalign_imports_no_dask_of_its_own():
    code = (
        "import sys, numpy as np, magalign as ma\n"
        "sim = ma.simulate(200, misalignment=[0.01, 0.0, 0.0], noise=1.0, rng=0)\n"
        "ma.fit_alignment(sim.reference, sim.sensor).apply(sim.sensor)\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n"
    )
    with warnings.catch_warnings():
        output = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout
    assert output.strip() == "[]"


def test_only_dask_collections_are_taken_as_lazy():
    with pytest.raises(ValueError, match=r"Expected `reference` to be a Dask array or data frame"):
        ma.fit_alignment(dask.delayed(np.ones((10, 3))), np.ones((10, 3)))
