"""What keeps the memory of streaming constant: each mechanism, checked where it works.

Peak memory itself is measured by ``benchmarks/bench_memory.py``, not here (a timed or
measured test would fail with the machine's load); these tests hold the mechanisms that the
benchmark found to matter: Parquet column chunks read through a buffer, Parquet row groups of
bounded size without dictionaries for floating-point columns, CSV read in small blocks after
the first, CSV text made a slice at a time, local splines of bounded size, and the command
line's choice of pyarrow's pool.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

import magalign.io.tables as tables  # noqa: E402 - after the importorskip
from magalign.io.datasets import open_dataset_writer  # noqa: E402
from magalign.io.delayed import DelayShift  # noqa: E402
from magalign.io.tables import open_table, open_writer  # noqa: E402

# The module, not the function of that name that magalign exports.
resample = importlib.import_module("magalign.resample")

SIX = ["a", "b", "c", "d", "e", "f"]
# Bytes pyarrow may read of a column chunk at once: a buffer, not the chunk (a column of a row
# group of 2**20 float64 rows is 8 MiB; six of them were held at once without it).
LARGEST_READ_BUFFER = 1 << 20


def test_parquet_column_chunks_are_read_through_a_buffer(tmp_path, monkeypatch):
    opened: list[dict[str, object]] = []
    original = pq.ParquetFile

    def spied(*args, **kwargs):
        opened.append(kwargs)
        return original(*args, **kwargs)

    monkeypatch.setattr(pq, "ParquetFile", spied)
    rng = np.random.default_rng(0)
    table = pa.table({name: rng.normal(size=50_000) for name in SIX})
    path = tmp_path / "one-group.parquet"
    pq.write_table(table, path, row_group_size=50_000)
    with open_table(path, batch_rows=8192) as reader:
        batches = list(reader.batches(SIX, float_columns=SIX))
    assert opened
    assert all(
        options.get("pre_buffer") is False
        and 0 < int(options.get("buffer_size", 0)) <= LARGEST_READ_BUFFER
        for options in opened
    )
    assert max(batch.num_rows for batch in batches) == 8192
    assert pa.Table.from_batches(batches).equals(table)


def _wide_batch(start: int, rows: int) -> pa.RecordBatch:
    """Ten float64 columns and a text column, their values telling the rows apart."""
    index = np.arange(start, start + rows, dtype=np.float64)
    columns = {f"x{k}": index + k / 16 for k in range(10)}
    columns["label"] = pa.array([f"row {int(i)}" for i in index])
    return pa.record_batch(columns)


@pytest.mark.parametrize("bound", ["rows", "bytes"])
def test_parquet_row_groups_are_flushed_at_their_bounds(tmp_path, monkeypatch, bound):
    rows_bound, bytes_bound = (3000, 1 << 30) if bound == "rows" else (1 << 30, 1 << 18)
    monkeypatch.setattr(tables, "PARQUET_ROW_GROUP_ROWS", rows_bound)
    monkeypatch.setattr(tables, "PARQUET_ROW_GROUP_BYTES", bytes_bound)
    path = tmp_path / "out.parquet"
    batches = [_wide_batch(start, 700) for start in range(0, 21_000, 700)]
    batch_bytes = batches[0].nbytes
    with open_writer(path, batches[0].schema) as writer:
        for batch in batches:
            writer.write_batch(batch)
            # Never more held than the bound, plus the batch that reached it.
            assert writer._pending_rows < rows_bound
            assert writer._pending_bytes < bytes_bound
    metadata = pq.ParquetFile(path).metadata
    sizes = [metadata.row_group(i).num_rows for i in range(metadata.num_row_groups)]
    assert sum(sizes) == 21_000
    largest = rows_bound + 700 if bound == "rows" else (bytes_bound // batch_bytes + 1) * 700
    assert max(sizes) <= largest
    assert metadata.num_row_groups > 1
    # Every row, in order, every value exact.
    assert pq.read_table(path).equals(pa.Table.from_batches(batches))


@pytest.mark.parametrize("output", ["file", "dataset"])
def test_parquet_output_dictionary_encodes_only_columns_that_are_not_floating(tmp_path, output):
    batch = _wide_batch(0, 5000).append_column("flag", pa.array(np.arange(5000) % 3))
    if output == "file":
        path = tmp_path / "out.parquet"
        with open_writer(path, batch.schema) as writer:
            writer.write_batch(batch)
    else:  # the parts of a dataset follow the same layout
        with open_dataset_writer(tmp_path / "out", batch.schema) as writer:
            writer.write_batch(batch)
        path = tmp_path / "out" / "part-00000.parquet"
    group = pq.ParquetFile(path).metadata.row_group(0)
    encodings = {group.column(i).path_in_schema: group.column(i).encodings for i in range(12)}
    dictionary = {"PLAIN_DICTIONARY", "RLE_DICTIONARY"}
    for name in (f"x{k}" for k in range(10)):
        assert not dictionary & set(encodings[name]), name
    assert dictionary & set(encodings["label"])
    assert dictionary & set(encodings["flag"])


def _spy_block_sizes(monkeypatch) -> list[int]:
    """The block size of every pyarrow CSV reader opened, in order."""
    import pyarrow.csv as csv

    sizes: list[int] = []
    original = csv.open_csv

    def spied(*args, **kwargs):
        sizes.append(kwargs["read_options"].block_size)
        return original(*args, **kwargs)

    monkeypatch.setattr(csv, "open_csv", spied)
    return sizes


def test_csv_is_read_in_small_blocks_after_the_first(tmp_path, monkeypatch):
    # About 3 MB of text: 40,000 rows of some 75 bytes.
    path = tmp_path / "long.csv"
    rng = np.random.default_rng(1)
    values = rng.normal(size=(40_000, 4)) * 1e4
    path.write_text(
        "a,b,c,d\n" + "".join(",".join(f"{v:.9f}" for v in row) + "\n" for row in values)
    )
    sizes = _spy_block_sizes(monkeypatch)
    with open_table(path) as table:
        rows = sum(batch.num_rows for batch in table.batches(float_columns=["a", "b", "c", "d"]))
    assert rows == 40_000
    first, *reading = sizes
    assert first > tables._MAX_BLOCK_BYTES  # the column types from about 1 MiB of rows
    assert reading
    assert all(size <= tables._MAX_BLOCK_BYTES for size in reading)


def test_csv_column_types_are_still_inferred_from_the_first_mebibyte(tmp_path):
    # A column empty for its first 360 KB of rows, numbers after: inferred from a first block
    # of 256 KiB it would be text. Rows of 18 bytes: 65,536 of them (a batch) fill 1 MiB.
    path = tmp_path / "late.csv"
    empty = "".join(f"{i:016d},\n" for i in range(20_000))
    numbers = "".join(f"{i:016d},{i * 0.5}\n" for i in range(20_000, 60_000))
    assert 1 << 20 > len(empty) > tables._MAX_BLOCK_BYTES
    path.write_text("t,late\n" + empty + numbers)
    with open_table(path) as table:
        assert pa.types.is_floating(table.schema.field("late").type)


def test_csv_text_is_made_a_slice_at_a_time(tmp_path, monkeypatch):
    from magalign.io._csvtext import csv_lines

    calls: list[int] = []

    def counted(batch):
        calls.append(batch.num_rows)
        return csv_lines(batch)

    monkeypatch.setattr(tables, "csv_lines", counted)
    batch = _wide_batch(0, 20_000)
    path = tmp_path / "out.csv"
    with open_writer(path, batch.schema) as writer:
        writer.write_batch(batch)
    assert sum(calls) == 20_000
    assert max(calls) <= tables.CSV_WRITE_ROWS
    assert len(calls) == -(-20_000 // tables.CSV_WRITE_ROWS)
    header = ",".join(batch.schema.names) + "\n"
    assert path.read_bytes() == header.encode() + bytes(csv_lines(batch))


def _spy_spline_samples(monkeypatch) -> list[int]:
    sizes: list[int] = []
    original = resample.spline

    def spied(times, values):
        sizes.append(len(times))
        return original(times, values)

    monkeypatch.setattr(resample, "spline", spied)
    return sizes


# Samples of one local spline at most: a block of instants, its halo on each side, and the
# sample that brackets each end.
LARGEST_SPLINE = resample.SPLINE_BLOCK_ROWS + 2 * resample.SPLINE_HALO + 4


def test_delay_shift_holds_two_batches_and_splines_a_block_at_a_time(monkeypatch):
    sizes = _spy_spline_samples(monkeypatch)
    rate, delay, rows, batch = 100.0, 0.0123, 30_000, 10_000
    times = np.arange(rows) / rate
    field = np.column_stack([np.sin(times), np.cos(0.7 * times), np.sin(0.3 * times + 1)])
    shift: DelayShift[int] = DelayShift(delay)
    out: list[np.ndarray] = []
    for start in range(0, rows, batch):
        stop = start + batch
        done = shift.push(start, times[start:stop], field[start:stop])
        out += [values for _, values, _ in done]
        assert len(shift._pending) <= 2
        assert len(shift._times) <= 2 * batch + 2 * resample.SPLINE_HALO + 2
    out += [values for _, values, _ in shift.finish()]
    shifted = np.concatenate(out)
    assert sizes
    assert max(sizes) <= LARGEST_SPLINE
    # The same values as one spline through every sample, to rounding (module notes).
    whole = resample.CubicSpline(times + delay, field, axis=0, bc_type="not-a-knot")
    inside = times >= times[0] + delay
    assert np.isnan(shifted[~inside]).all()
    np.testing.assert_allclose(shifted[inside], whole(times[inside]), rtol=0, atol=1e-12)


def test_local_spline_agrees_with_one_spline_through_every_sample(monkeypatch):
    sizes = _spy_spline_samples(monkeypatch)
    rng = np.random.default_rng(2)
    times = np.cumsum(rng.uniform(0.5, 1.5, 20_000))
    values = np.column_stack([np.sin(0.1 * times), np.cos(0.05 * times)])
    wanted = np.sort(rng.uniform(times[0], times[-1], 15_000))
    local = resample.local_spline(times, values, wanted)
    assert len(sizes) == -(-15_000 // resample.SPLINE_BLOCK_ROWS)
    assert max(sizes) <= 2 * len(times) * resample.SPLINE_BLOCK_ROWS / len(wanted) + LARGEST_SPLINE
    whole = resample.CubicSpline(times, values, axis=0, bc_type="not-a-knot")(wanted)
    np.testing.assert_allclose(local, whole, rtol=0, atol=1e-12)


def _pool_in_child(environment: dict[str, str]) -> list[str]:
    """The pool a fresh process has after use_streaming_memory_pool, and the variable."""
    code = (
        "import os; from magalign.io.tables import use_streaming_memory_pool as use; "
        "name = use(); import pyarrow as pa; "
        "print(name, pa.default_memory_pool().backend_name, "
        "os.environ.get('ARROW_DEFAULT_MEMORY_POOL'))"
    )
    env = {key: value for key, value in os.environ.items() if key != "ARROW_DEFAULT_MEMORY_POOL"}
    done = subprocess.run(
        [sys.executable, "-c", code],
        env={**env, **environment},
        capture_output=True,
        text=True,
        check=True,
    )
    return done.stdout.split()


@pytest.mark.skipif(sys.platform != "linux", reason="jemalloc is in pyarrow's Linux builds")
def test_the_command_line_streams_with_jemalloc_unless_another_pool_is_chosen():
    try:
        pa.jemalloc_memory_pool()
    except NotImplementedError:
        pytest.skip("this pyarrow has no jemalloc")
    assert _pool_in_child({}) == ["jemalloc", "jemalloc", "jemalloc"]
    assert _pool_in_child({"ARROW_DEFAULT_MEMORY_POOL": "system"}) == [
        "system",
        "system",
        "system",
    ]
