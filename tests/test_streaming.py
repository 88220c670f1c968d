"""One reduction engine: every estimator gives the same result whatever the chunks it reads.

Each estimator reads its rows through a source of chunks, in as many passes as it needs. The
result must not depend on where the chunks are cut, nor on whether they come from arrays or a
file read in small batches: the statistics merge exactly (up to rounding), and the estimators
that look at neighbouring rows (the delay's spline and lagged products, the resampling onto
another clock) see the same neighbours across chunk boundaries.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import magalign as ma
from magalign.estimators.alignment import alignment_residuals, fit_alignment_source
from magalign.estimators.array import fit_array_source
from magalign.estimators.delay import fit_delay_source
from magalign.estimators.robust import reweight
from magalign.io.files import sensor_source, write_columns, write_sensors
from magalign.io.sources import FileSource
from magalign.reductions.residuals import median, order_statistics
from magalign.reductions.sources import ArraySource, windows
from magalign.resample import ResampledSource

pytestmark = pytest.mark.filterwarnings("ignore::magalign.CalibrationWarning")

RATE_HZ = 100.0
# Statistics merged in another order agree to rounding: ~1e-13 of O(1) entries after the
# solves (the fits' own tests use the same allowance for merged moments), covariances to ~1e-9.
SAME_RTOL = 1e-9
MATRIX_ATOL = 1e-12
# A delay agrees to far below its standard error (1e-4 samples here): rounding of the sums.
SAME_DELAY_SAMPLES = 1e-9
# The local spline of a window agrees with the spline through every sample to 0.27**40 of the
# field's variation (magalign.resample): rounding, about 1e-11 nT in a 50,000 nT field.
SPLINE_ATOL_NT = 1e-8


@pytest.mark.parametrize(
    ("total", "chunk", "before", "after"),
    [(100, 7, 3, 5), (100, 100, 4, 0), (64, 1, 2, 2), (10, 4, 20, 20), (33, 8, 0, 9)],
)
def test_windows_hold_the_rows_around_each_chunk(total, chunk, before, after):
    values = np.arange(total * 3, dtype=float).reshape(total, 3)
    seen = []
    for window in windows(ArraySource({"v": values}), chunk, before=before, after=after):
        first = max(window.start - before, 0)
        last = min(window.stop + after, total)
        np.testing.assert_array_equal(window["v"], values[first:last])
        np.testing.assert_array_equal(window["v"][window.core], values[window.start : window.stop])
        seen.append((window.start, window.stop))
    assert seen[0][0] == 0
    assert seen[-1][1] == total
    assert all(a[1] == b[0] for a, b in itertools.pairwise(seen))  # no row lost or repeated


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=1, max_size=300),
    st.integers(1, 40),
)
def test_streamed_medians_are_numpys(values, chunk):
    array = np.array(values)
    chunks = [array[start : start + chunk] for start in range(0, len(array), chunk)]
    assert median(lambda: chunks) == np.median(array)
    ordered = np.sort(array)
    ranks = order_statistics(lambda: chunks, lambda count: [0, count - 1, count // 2])
    assert ranks == [ordered[0], ordered[-1], ordered[len(array) // 2]]


def test_a_median_of_many_values_in_one_bucket_is_exact():
    rng = np.random.default_rng(0)
    # 300,000 values within 1e-9 of each other: they share every bucket but the last.
    array = 1.0 + 1e-9 * rng.random(300_000)
    chunks = np.array_split(array, 13)
    assert median(lambda: chunks) == np.median(array)


@pytest.mark.parametrize("chunk_rows", [173, 1000])
@pytest.mark.parametrize("model", ["linear", "rotation"])
def test_the_delay_fit_does_not_depend_on_the_chunks(model, chunk_rows):
    sim = ma.simulate_turning(3000, rate_hz=RATE_HZ, delay_samples=0.3, noise=1.0, rng=1)
    whole = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model=model)
    chunked = ma.fit_delay(
        sim.reference, sim.sensor, rate_hz=RATE_HZ, model=model, chunk_rows=chunk_rows
    )
    assert abs(chunked.delay_samples - whole.delay_samples) < SAME_DELAY_SAMPLES
    np.testing.assert_allclose(chunked.covariance, whole.covariance, rtol=SAME_RTOL)
    np.testing.assert_allclose(
        chunked.alignment.matrix, whole.alignment.matrix, rtol=0, atol=MATRIX_ATOL
    )
    assert chunked.iterations == whole.iterations


@pytest.mark.parametrize("loss", ["huber", "tukey"])
def test_the_robust_fit_does_not_depend_on_the_chunks(loss):
    rng = np.random.default_rng(2)
    sim = ma.simulate(2000, misalignment=[0.01, 0.0, -0.02], noise=1.0, rng=3)
    reference = sim.reference.copy()
    reference[rng.choice(2000, 100, replace=False)] += 1000.0
    whole = ma.fit_alignment_robust(reference, sim.sensor, model="affine", loss=loss)
    chunked = ma.fit_alignment_robust(
        reference, sim.sensor, model="affine", loss=loss, chunk_rows=97
    )
    np.testing.assert_allclose(chunked.result.matrix, whole.result.matrix, rtol=0, atol=MATRIX_ATOL)
    np.testing.assert_allclose(chunked.weights, whole.weights, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(chunked.outliers, whole.outliers)
    assert chunked.iterations == whole.iterations
    assert chunked.result.n_outliers == whole.n_outliers == int(whole.outliers.sum())


def test_the_robust_intrinsic_fit_does_not_depend_on_the_chunks():
    rng = np.random.default_rng(4)
    raw = ma.simulate_array(2000, sensors=2, noise=0.5, rng=5).readings["s2"].copy()
    raw[rng.choice(2000, 60, replace=False)] += 800.0
    whole = ma.fit_intrinsic_robust(raw, field=50_000.0, loss="tukey")
    chunked = ma.fit_intrinsic_robust(raw, field=50_000.0, loss="tukey", chunk_rows=211)
    np.testing.assert_allclose(chunked.result.parameters, whole.result.parameters, rtol=1e-8)
    np.testing.assert_array_equal(chunked.outliers, whole.outliers)


def test_resampling_chunk_by_chunk_is_the_spline_through_every_sample():
    rng = np.random.default_rng(6)
    n = 3000
    sim = ma.simulate_turning(n, rate_hz=RATE_HZ, noise=0.5, rng=7)
    times = np.arange(n) / RATE_HZ
    sensor_times = times + 0.004 + rng.uniform(-3e-4, 3e-4, n)  # its own, jittered clock
    expected = ma.resample(sensor_times, sim.sensor, times, outside="nan")
    inside = np.isfinite(expected).all(axis=1)
    source = ArraySource(
        {
            "reference": sim.reference,
            "sensor": sim.sensor,
            "time": times,
            "sensor_time": sensor_times,
        }
    )
    for chunk_rows in (50, 777, n):
        resampled = ResampledSource(source)
        rows = [chunk for chunk in resampled.chunks(chunk_rows)]
        sensor = np.concatenate([chunk["sensor"] for chunk in rows])
        reference = np.concatenate([chunk["reference"] for chunk in rows])
        assert resampled.rows_outside == int((~inside).sum()) > 0
        np.testing.assert_array_equal(reference, sim.reference[inside])
        np.testing.assert_allclose(sensor, expected[inside], rtol=0, atol=SPLINE_ATOL_NT)


def test_sensor_times_that_go_back_are_refused():
    n = 200
    sim = ma.simulate_turning(n, rate_hz=RATE_HZ, rng=8)
    times = np.arange(n) / RATE_HZ
    sensor_times = times.copy()
    sensor_times[150] = sensor_times[149]
    source = ArraySource(
        {
            "reference": sim.reference,
            "sensor": sim.sensor,
            "time": times,
            "sensor_time": sensor_times,
        }
    )
    with pytest.raises(ValueError, match=r"sensor's times .* strictly increasing"):
        list(ResampledSource(source).chunks(64))


@pytest.fixture
def turning_file(tmp_path):
    """A turning pair written to Parquet, with a time column, read back in small batches."""
    sim = ma.simulate_turning(4000, rate_hz=RATE_HZ, delay_samples=0.25, noise=1.0, rng=9)
    path = tmp_path / "turning.parquet"
    write_sensors(
        path, {"a": sim.reference, "b": sim.sensor}, extra={"t": np.arange(4000) / RATE_HZ}
    )
    return path, sim


def test_a_file_in_small_batches_gives_the_array_fits(turning_file):
    path, sim = turning_file
    roles = {"reference": "a", "sensor": "b"}
    with sensor_source(path, roles, batch_rows=333) as source:
        delay = fit_delay_source(source, rate_hz=RATE_HZ, model="rotation")
        robust = reweight(
            source,
            lambda weighted: fit_alignment_source(weighted, model="rotation"),
            alignment_residuals,
            loss="huber",
            chunk_rows=1 << 20,
        )
        assert source.passes > 10
        assert source.rows_read == source.rows_used == 4000
    in_memory = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
    assert abs(delay.delay_samples - in_memory.delay_samples) < SAME_DELAY_SAMPLES
    np.testing.assert_allclose(delay.covariance, in_memory.covariance, rtol=SAME_RTOL)
    plain = ma.fit_alignment_robust(sim.reference, sim.sensor, model="rotation")
    np.testing.assert_allclose(robust.result.matrix, plain.result.matrix, rtol=0, atol=MATRIX_ATOL)
    assert robust.outliers is None  # a file's rows are not held: counted only
    assert robust.n_outliers == plain.n_outliers


def test_an_array_from_a_file_in_small_batches_is_the_array_fit(tmp_path):
    sim = ma.simulate_array(3000, sensors=3, noise=0.5, rng=10)
    path = tmp_path / "array.csv"
    write_sensors(path, sim.readings)
    with FileSource(
        path,
        arrays={
            "s1": ["s1_x", "s1_y", "s1_z"],
            "s2": ["s2_x", "s2_y", "s2_z"],
            "s3": ["s3_x", "s3_y", "s3_z"],
        },
        batch_rows=500,
    ) as source:
        streamed = fit_array_source(source, reference="s1", field=50_000.0)
    in_memory = ma.fit_array(sim.readings, reference="s1", field=50_000.0)
    for name in ("s1", "s2", "s3"):
        np.testing.assert_allclose(
            streamed.intrinsics[name].parameters, in_memory.intrinsics[name].parameters, rtol=1e-8
        )
    for name in ("s2", "s3"):
        np.testing.assert_allclose(
            streamed.alignments[name].matrix, in_memory.alignments[name].matrix, atol=1e-10
        )


def test_a_file_source_skips_and_counts_rows_with_missing_values(tmp_path):
    values = np.arange(30, dtype=float).reshape(10, 3)
    columns = {"m_x": values[:, 0].copy(), "m_y": values[:, 1].copy(), "m_z": values[:, 2].copy()}
    columns["m_y"][[2, 7]] = np.nan
    path = tmp_path / "gaps.parquet"
    write_columns(path, columns)
    with FileSource(path, arrays={"m": ["m_x", "m_y", "m_z"]}, batch_rows=3) as source:
        rows = np.concatenate([chunk["m"] for chunk in source.chunks(2)])
        assert (source.rows_read, source.rows_used, source.rows_skipped) == (10, 8, 2)
    np.testing.assert_array_equal(rows, np.delete(values, [2, 7], axis=0))
    with (
        FileSource(
            path, arrays={"m": ["m_x", "m_y", "m_z"]}, refuse_missing="no gaps here"
        ) as source,
        pytest.raises(ValueError, match=r"^no gaps here; 2 have missing or non-finite"),
    ):
        list(source.chunks(100))
