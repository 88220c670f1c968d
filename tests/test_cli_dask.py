"""fit and apply on a Dask cluster (--scheduler ADDRESS, --workers N): the same calibration and
the same corrected rows as without one, and one-line refusals with exit code 2.

One local cluster of two worker processes serves the module (through --scheduler); one test
starts its own with --workers 2, as a user would. Skipped without dask and distributed.
"""

from __future__ import annotations

import itertools
import json
import os
import sys

import numpy as np
import pytest

import magalign as ma
from magalign.cli import cluster, main
from magalign.io.columns import convention_columns
from magalign.io.tables import DEFAULT_BATCH_ROWS

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pacsv = pytest.importorskip("pyarrow.csv")
pytest.importorskip("dask")
distributed = pytest.importorskip("distributed")

# The cluster sums the same rows as the file path, merged in a tree rather than one after the
# other (and, where rows are missing, cut on a grid of the rows used rather than of the rows
# read): equal to rounding, 1e-12 of each quantity's largest element, nothing else.
SAME_FIT_RTOL = 1e-12
# More rows than two chunks of the grid, cut at places off the grid, so that the partitions
# (one per file) must be regrouped; fewer rows for the fits of many passes.
ROWS = 2 * DEFAULT_BATCH_ROWS + 4321
CUTS = (0, 50_000, 50_001, 120_000, ROWS)
SMALL_ROWS = 20_000
SMALL_CUTS = (0, 7000, 7001, SMALL_ROWS)
# Rows with a missing value, left out and counted by both paths.
MISSING_ROWS = (7, 6000, 7000)


def _table(rows: int) -> pa.Table:
    truth = ma.euler_to_matrix(0.02, -0.03, 0.05)
    sim = ma.simulate(rows, misalignment=truth, noise=1.0, rng=11)
    columns = convention_columns({"mag1": sim.reference, "mag2": sim.sensor + 25.0})
    columns["mag2_y"] = columns["mag2_y"].copy()
    columns["mag2_y"][list(MISSING_ROWS)] = np.nan
    return pa.table(
        {
            "t": np.arange(rows) * 0.01,
            "index": pa.array(np.arange(rows), type=pa.int64()),
            "label": pa.array([f"r{i}" for i in range(rows)]),
            **columns,
        }
    )


def _recording(root, rows, cuts):
    """One file, and the same rows as a dataset of a file per run between ``cuts``."""
    table = _table(rows)
    pq.write_table(table, str(root / "one.parquet"))
    (root / "survey").mkdir()
    for index, (start, stop) in enumerate(itertools.pairwise(cuts)):
        name = str(root / "survey" / f"p-{index}.parquet")
        pq.write_table(table.slice(start, stop - start), name)
    return root, table


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return _recording(tmp_path_factory.mktemp("dask"), SMALL_ROWS, SMALL_CUTS)


@pytest.fixture(scope="module")
def large(tmp_path_factory):
    return _recording(tmp_path_factory.mktemp("large"), ROWS, CUTS)


@pytest.fixture(scope="module")
def scheduler():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as local:
        yield local.scheduler_address


def _fit(capsys, data, out, *extra):
    command = ["fit", str(data), "--reference", "mag1", "--sensor", "mag2", "-o", str(out)]
    assert main([*command, "--quiet", "--output", "json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def _same(fit, plain):
    assert fit["rows"] == plain["rows"]
    for key in ("matrix", "offset", "covariance", "residual_rms"):
        # Rounding is relative to the largest element of each quantity (a covariance's
        # off-diagonal elements are near zero beside its diagonal).
        scale = SAME_FIT_RTOL * np.abs(plain[key]).max()
        np.testing.assert_allclose(fit[key], plain[key], rtol=0, atol=scale, err_msg=key)


def test_workers_2_fits_as_without_a_cluster(large, tmp_path, capsys):
    root, _ = large
    options = ("--model", "affine", "--method", "lstsq")
    plain = _fit(capsys, root / "one.parquet", tmp_path / "plain.json", *options)
    assert plain["rows"] == {"read": ROWS, "used": ROWS - 3, "skipped": 3}
    fit = _fit(capsys, root / "survey", tmp_path / "cluster.json", *options, "--workers", "2")
    _same(fit, plain)


@pytest.mark.parametrize(
    "options",
    [(), ("--robust", "huber")],
    ids=["tls", "robust"],
)
def test_a_scheduler_fits_as_without_a_cluster(data, scheduler, tmp_path, capsys, options):
    root, _ = data
    plain = _fit(capsys, root / "survey", tmp_path / "plain.json", *options)
    fit = _fit(
        capsys, root / "survey", tmp_path / "cluster.json", *options, "--scheduler", scheduler
    )
    _same(fit, plain)


def test_an_intrinsic_fit_on_a_cluster_is_the_same(data, scheduler, tmp_path, capsys):
    root, _ = data
    command = ["fit", str(root / "survey"), "--sensor", "mag2", "--intrinsic", "ellipsoid"]
    documents = []
    for extra in ([], ["--scheduler", scheduler]):
        out = tmp_path / f"intrinsic{len(documents)}.json"
        assert main([*command, "-o", str(out), "--quiet", *extra]) == 0
        documents.append(json.loads(out.read_text()))
    plain, fit = documents
    for key in ("matrix", "offset"):
        scale = SAME_FIT_RTOL * np.abs(plain[key]).max()
        np.testing.assert_allclose(fit[key], plain[key], rtol=0, atol=scale, err_msg=key)


def test_apply_on_a_cluster_keeps_every_row_in_order(data, scheduler, tmp_path, capsys):
    root, table = data
    cal = tmp_path / "cal.json"
    _fit(capsys, root / "one.parquet", cal)
    out, plain = tmp_path / "corrected", tmp_path / "plain.parquet"
    assert main(["apply", str(root / "one.parquet"), "-c", str(cal), "-o", str(plain)]) == 0
    command = ["apply", str(root / "survey"), "-c", str(cal), "-o", str(out), "--quiet"]
    assert main([*command, "--scheduler", scheduler]) == 0
    assert "3 rows with missing" in capsys.readouterr().out
    parts = sorted(os.listdir(out))
    assert parts == [f"part-{index:05d}.parquet" for index in range(len(SMALL_CUTS) - 1)]
    written = pa.concat_tables([pq.read_table(str(out / name)) for name in parts])
    assert written.num_rows == table.num_rows
    for name in ("t", "index", "label", "mag1_x", "mag1_y", "mag1_z"):
        assert written.column(name).equals(table.column(name)), name
    assert written.equals(pq.read_table(str(plain)))


def _error(capsys, command):
    code = main(command)
    error = capsys.readouterr().err
    assert error.count("\n") == 1, error
    return code, error


def test_without_dask_the_flags_say_how_to_install_it(data, tmp_path, capsys, monkeypatch):
    root, _ = data
    monkeypatch.setitem(sys.modules, "distributed", None)
    code, error = _error(
        capsys,
        [
            "fit",
            str(root / "one.parquet"),
            "--reference",
            "mag1",
            "--sensor",
            "mag2",
            "-o",
            str(tmp_path / "c.json"),
            "--workers",
            "2",
        ],
    )
    assert code == 2
    assert "pip install 'magalign[dask]'" in error
    assert not (tmp_path / "c.json").exists()


def test_a_scheduler_that_does_not_answer_is_one_line(data, tmp_path, capsys, monkeypatch):
    root, _ = data
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT", "0.5s")
    code, error = _error(
        capsys,
        [
            "fit",
            str(root / "one.parquet"),
            "--reference",
            "mag1",
            "--sensor",
            "mag2",
            "-o",
            str(tmp_path / "c.json"),
            "--scheduler",
            "tcp://127.0.0.1:9",
        ],
    )
    assert code == 2
    assert "Cannot reach a Dask scheduler at 'tcp://127.0.0.1:9'" in error


def test_what_a_cluster_cannot_take_is_refused_before_it_starts(data, tmp_path, capsys):
    root, table = data
    csv = tmp_path / "rec.csv"
    pacsv.write_csv(table.slice(0, 100), str(csv))
    fit = ["fit", "--reference", "mag1", "--sensor", "mag2", "-o", str(tmp_path / "c.json")]
    code, error = _error(capsys, [*fit, str(csv), "--workers", "2"])
    assert code == 2
    assert "convert it to Parquet" in error
    code, error = _error(capsys, [*fit, str(root / "survey"), "--fit-delay", "--workers", "2"])
    assert code == 2
    assert "--fit-delay" in error


def test_a_delay_is_not_applied_on_a_cluster(data, tmp_path, capsys):
    root, _ = data
    cal = tmp_path / "cal.json"
    _fit(capsys, root / "one.parquet", cal)
    document = json.loads(cal.read_text())
    document.update(delay_samples=0.5, delay_stderr_samples=0.01, delay_rate_hz=100.0)
    cal.write_text(json.dumps(document))
    out = tmp_path / "corrected"
    code, error = _error(
        capsys, ["apply", str(root / "survey"), "-c", str(cal), "-o", str(out), "--workers", "1"]
    )
    assert code == 2
    assert "--no-delay" in error
    assert not out.exists()
    assert not [name for name in os.listdir(tmp_path) if name.endswith(".partial")]
