"""Parquet datasets (a folder of Parquet files, or a glob) as the input of fit, apply and info.

No Dask here: a dataset streams file after file through the same reader as one file
(magalign.io.datasets), so its fit equals the fit of the same rows in one file to rounding,
and apply writes a dataset of parts in the input's order.
"""

from __future__ import annotations

import itertools
import json
import os

import numpy as np
import pytest

import magalign as ma
from magalign.cli import main
from magalign.io.columns import convention_columns
from magalign.io.datasets import dataset_files, natural_key
from magalign.io.tables import DEFAULT_BATCH_ROWS, open_table

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

# A dataset is read in the batches of one file of the same rows, so both fits sum the same
# numbers in the same order: equal to the last bits (1e-12 leaves room for none but rounding).
SAME_FIT_RTOL = 1e-12
# More rows than one batch, cut at places that are no multiple of it, so that batches must run
# on from one file into the next for the two fits to agree.
ROWS = 2 * DEFAULT_BATCH_ROWS + 1234
CUTS = (0, 1000, 70_001, 70_002, 100_000, ROWS)


def _table(rows: int, seed: int = 3) -> pa.Table:
    truth = ma.euler_to_matrix(0.02, -0.03, 0.05)
    sim = ma.simulate(rows, misalignment=truth, noise=1.0, rng=seed)
    columns = convention_columns({"mag1": sim.reference, "mag2": sim.sensor})
    return pa.table(
        {
            "t": np.arange(rows) * 0.01,
            "index": pa.array(np.arange(rows), type=pa.int32()),
            "label": pa.array([f"row{i}" for i in range(rows)]),
            **columns,
        }
    )


def _write_dataset(folder, table, cuts=CUTS, names=None):
    """The table cut into parts, written as the files ``names`` (natural order = row order)."""
    folder.mkdir()
    parts = list(itertools.pairwise(cuts))
    names = names or [f"part-{index}.parquet" for index in range(len(parts))]
    for name, (start, stop) in zip(names, parts, strict=True):
        pq.write_table(table.slice(start, stop - start), str(folder / name))
    return folder


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """One file and the same rows as a dataset of five files named part-0 ... part-4."""
    root = tmp_path_factory.mktemp("datasets")
    table = _table(ROWS)
    pq.write_table(table, str(root / "one.parquet"))
    _write_dataset(root / "survey", table)
    return root, table


def _fit(data, out, *extra):
    code = main(
        [
            "fit",
            str(data),
            "--reference",
            "mag1",
            "--sensor",
            "mag2",
            "-o",
            str(out),
            "--quiet",
            *list(extra),
        ]
    )
    assert code == 0
    with open(out, encoding="utf-8") as handle:
        return json.load(handle)


def test_files_are_read_in_natural_order(tmp_path):
    table = _table(40)
    names = ["part-10.parquet", "part-2.parquet", "part-1.parquet", "part-3.pq"]
    # Natural order: part-1, part-2, part-3, part-10; the rows are written so that it is theirs.
    ordered = sorted(names, key=natural_key)
    assert ordered == ["part-1.parquet", "part-2.parquet", "part-3.pq", "part-10.parquet"]
    folder = _write_dataset(tmp_path / "d", table, (0, 5, 17, 18, 40), ordered)
    (folder / "_SUCCESS").write_text("")  # hidden by convention
    (folder / "notes.txt").write_text("not data")  # not Parquet: left out of a folder
    assert [path.name for path in dataset_files(folder)] == ordered
    for given in (folder, os.path.join(folder, "part-*")):
        with open_table(given, batch_rows=7) as reader:
            rows = pa.Table.from_batches(list(reader.batches()))
        assert rows.equals(table)


def test_a_dataset_fits_as_the_same_rows_in_one_file(recording, tmp_path):
    root, _ = recording
    one = _fit(root / "one.parquet", tmp_path / "one.json")
    for data in (root / "survey", os.path.join(root, "survey", "*.parquet")):
        fit = _fit(data, tmp_path / "dataset.json", "--force")
        np.testing.assert_allclose(fit["matrix"], one["matrix"], rtol=SAME_FIT_RTOL, atol=0)
        for key in ("covariance", "residual_rms"):
            np.testing.assert_allclose(fit[key], one[key], rtol=SAME_FIT_RTOL, atol=0)


def test_apply_of_a_dataset_writes_a_dataset_in_order_with_every_column(recording, tmp_path):
    root, table = recording
    cal = tmp_path / "cal.json"
    _fit(root / "one.parquet", cal)
    out = tmp_path / "corrected"
    assert main(["apply", str(root / "survey"), "-c", str(cal), "-o", str(out), "--quiet"]) == 0
    parts = sorted(os.listdir(out))
    assert parts
    assert all(name.startswith("part-") for name in parts)
    written = pa.concat_tables([pq.read_table(str(out / name)) for name in parts])
    assert written.num_rows == table.num_rows
    assert written.schema == table.schema
    for name in ("t", "index", "label", "mag1_x", "mag1_y", "mag1_z"):
        assert written.column(name).equals(table.column(name)), name
    # The same correction as the one file's.
    single = tmp_path / "single.parquet"
    assert main(["apply", str(root / "one.parquet"), "-c", str(cal), "-o", str(single)]) == 0
    assert written.equals(pq.read_table(str(single)))


def test_an_existing_output_is_replaced_only_with_force_and_only_if_ours(
    recording, tmp_path, capsys
):
    root, _ = recording
    cal = tmp_path / "cal.json"
    _fit(root / "one.parquet", cal)
    out = tmp_path / "corrected"
    command = ["apply", str(root / "survey"), "-c", str(cal), "-o", str(out), "--quiet"]
    assert main(command) == 0
    capsys.readouterr()
    assert main(command) == 2
    assert "exists; pass `--force`" in capsys.readouterr().err
    assert main([*command, "--force"]) == 0
    (out / "notes.txt").write_text("mine")
    assert main([*command, "--force"]) == 2
    error = capsys.readouterr().err
    assert "notes.txt" in error
    assert error.count("\n") == 1
    assert (out / "notes.txt").read_text() == "mine"
    # Never into the input folder, nor onto it.
    for target in (root / "survey", root / "survey" / "out"):
        assert main(["apply", str(root / "survey"), "-c", str(cal), "-o", str(target)]) == 2
        assert "input" in capsys.readouterr().err
    assert not (root / "survey" / "out").exists()


def test_a_file_of_other_columns_is_refused_naming_it(tmp_path, capsys):
    table = _table(30)
    folder = _write_dataset(tmp_path / "d", table, (0, 10, 20, 30))
    pq.write_table(
        table.slice(20).set_column(1, "index", pa.array(range(10), pa.int64())),
        str(folder / "part-2.parquet"),
    )
    assert main(["info", str(folder)]) == 2
    error = capsys.readouterr().err
    assert "part-2.parquet" in error
    assert "'index' as int64" in error
    assert error.count("\n") == 1
    pq.write_table(table.slice(20).drop_columns(["label"]), str(folder / "part-2.parquet"))
    assert (
        main(
            [
                "fit",
                str(folder),
                "--reference",
                "mag1",
                "--sensor",
                "mag2",
                "-o",
                str(tmp_path / "c.json"),
            ]
        )
        == 2
    )
    error = capsys.readouterr().err
    assert "part-2.parquet" in error
    assert "no column 'label'" in error


@pytest.mark.parametrize(
    ("layout", "expected"),
    [
        ("empty", "holds no Parquet files"),
        ("nested", "in its subfolder"),
        ("glob", "matches no file"),
        ("csv", "applies to CSV files only"),
    ],
)
def test_datasets_that_cannot_be_read_are_refused_in_one_line(tmp_path, capsys, layout, expected):
    folder = tmp_path / "d"
    folder.mkdir()
    data, extra = str(folder), []
    if layout == "nested":
        (folder / "year=2024").mkdir()
        pq.write_table(_table(5), str(folder / "year=2024" / "part-0.parquet"))
    elif layout == "glob":
        data = str(folder / "*.parquet")
    elif layout == "csv":
        pq.write_table(_table(5), str(folder / "part-0.parquet"))
        extra = ["--skip-rows", "2"]
    code = main(
        [
            "fit",
            data,
            "--reference",
            "mag1",
            "--sensor",
            "mag2",
            "-o",
            str(tmp_path / "c.json"),
            *extra,
        ]
    )
    error = capsys.readouterr().err
    assert code == 2
    assert expected in error
    assert error.count("\n") == 1


def test_a_value_too_large_is_named_by_its_file_and_row(tmp_path, capsys):
    table = _table(30)
    values = table.column("mag2_x").to_numpy().copy()
    values[24] = 1e80
    folder = _write_dataset(
        tmp_path / "d",
        table.set_column(table.schema.get_field_index("mag2_x"), "mag2_x", pa.array(values)),
        (0, 20, 30),
    )
    assert (
        main(
            [
                "fit",
                str(folder),
                "--reference",
                "mag1",
                "--sensor",
                "mag2",
                "-o",
                str(tmp_path / "c.json"),
            ]
        )
        == 2
    )
    error = capsys.readouterr().err
    assert "row 5 of" in error
    assert "part-1.parquet" in error
    assert "row 25 of the dataset" in error


def test_info_summarises_a_dataset(recording, capsys):
    root, table = recording
    assert main(["info", os.path.join(root, "survey", "*.parquet"), "--output", "json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["rows"] == table.num_rows
