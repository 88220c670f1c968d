"""Compressed CSV recordings (.csv.gz, .csv.bz2, .csv.zst): read as the same CSV, refused clearly.

A compressed file gives exactly the calibration and output that the same file uncompressed
gives; the encoding, the delimiter, the lines above the column names, a field longer than a
block and a cut last line are all found through the decompression; a damaged, truncated or
misnamed compressed file is one line, exit 2, that names it.
"""

from __future__ import annotations

import bz2
import gzip
import warnings
from pathlib import Path

import pytest

pa = pytest.importorskip("pyarrow")

from magalign.cli import main  # noqa: E402 - after the importorskip
from magalign.io.tables import (  # noqa: E402
    InputWarning,
    is_table_name,
    open_table,
    table_format,
)


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    captured = capsys.readouterr()
    return int(code or 0), captured.out, captured.err


def compress(path: Path, codec: str, name: str | None = None) -> Path:
    """``path`` compressed with pyarrow's ``codec`` beside it, as ``name`` or ``path`` + suffix."""
    suffix = {"gzip": ".gz", "bz2": ".bz2", "zstd": ".zst"}[codec]
    target = path.with_name(name or path.name + suffix)
    with pa.CompressedOutputStream(str(target), codec) as sink:
        sink.write(path.read_bytes())
    return target


def codec_available(codec: str) -> None:
    if not pa.Codec.is_available(codec):
        pytest.skip(f"this pyarrow has no {codec} codec")


@pytest.fixture(scope="module")
def examples(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("examples")
    assert main(["example", str(folder)]) == 0
    return folder


def read_all(path: Path, **options: object) -> pa.Table:
    with open_table(path, **options) as table:  # type: ignore[arg-type]
        return pa.Table.from_batches(list(table.batches()))


# --- names --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["a.csv.gz", "a.CSV.GZ", "a.csv.bz2", "a.csv.zst"])
def test_compressed_csv_names_are_csv(name):
    assert table_format(name) == "csv"
    assert is_table_name(name)


@pytest.mark.parametrize("name", ["a.parquet.gz", "a.gz", "a.txt.zst"])
def test_other_compressed_names_are_refused(name):
    with pytest.raises(ValueError, match=rf"^'{name}' is compressed; .*\.csv\.gz"):
        table_format(name)
    assert not is_table_name(name)


# --- the same results ---------------------------------------------------------------------------


@pytest.mark.parametrize("codec", ["gzip", "bz2", "zstd"])
def test_fit_and_apply_on_a_compressed_file_give_the_same_results(
    examples, tmp_path, capsys, codec
):
    codec_available(codec)
    turning = compress(examples / "turning.csv", codec)
    survey = compress(examples / "survey.csv", codec)
    assert survey.suffix != ".csv"
    fit = ["fit", "--reference", "mag1", "--sensor", "mag2", "--model", "affine", "-o"]
    assert run([*fit, str(tmp_path / "plain.json"), str(examples / "turning.csv")], capsys)[0] == 0
    code, _out, err = run([*fit, str(tmp_path / "packed.json"), str(turning)], capsys)
    assert code == 0, err
    plain = (tmp_path / "plain.json").read_text()
    assert (tmp_path / "packed.json").read_text() == plain
    apply = ["apply", "-c", str(tmp_path / "plain.json"), "-o"]
    assert run([*apply, str(tmp_path / "a.csv"), str(examples / "survey.csv")], capsys)[0] == 0
    code, _out, err = run([*apply, str(tmp_path / "b.csv"), str(survey)], capsys)
    assert code == 0, err
    assert (tmp_path / "b.csv").read_bytes() == (tmp_path / "a.csv").read_bytes()
    assert len((tmp_path / "a.csv").read_bytes()) > 100_000


def test_apply_writes_a_compressed_output(examples, tmp_path, capsys):
    fit = ["fit", "--reference", "mag1", "--sensor", "mag2", "-o", str(tmp_path / "c.json")]
    assert run([*fit, str(examples / "turning.csv")], capsys)[0] == 0
    apply = ["apply", "-c", str(tmp_path / "c.json"), "-o"]
    assert run([*apply, str(tmp_path / "a.csv"), str(examples / "survey.csv")], capsys)[0] == 0
    code, _, err = run([*apply, str(tmp_path / "a.csv.gz"), str(examples / "survey.csv")], capsys)
    assert code == 0, err
    packed = (tmp_path / "a.csv.gz").read_bytes()
    assert packed[:2] == b"\x1f\x8b"
    assert gzip.decompress(packed) == (tmp_path / "a.csv").read_bytes()
    assert sorted(path.name for path in tmp_path.iterdir()) == ["a.csv", "a.csv.gz", "c.json"]


# --- the text found through the compression -----------------------------------------------------


def test_encoding_delimiter_and_skipped_lines_are_found_through_gzip(tmp_path):
    text = "Fs;50.00\nlogger;Müller\nt;mx;my;mz;note\n" + "".join(
        f"{i};{i}.5;-{i};{2 * i};café\n" for i in range(3000)
    )
    plain = tmp_path / "log.csv"
    plain.write_bytes(text.encode("cp1252"))
    packed = compress(plain, "gzip")
    with pytest.raises(ValueError, match=r"^'.*log\.csv\.gz' is not UTF-8 text .*cp1252"):
        open_table(packed, skip_rows=2)
    with pytest.warns(InputWarning, match=r"';'-separated"):
        table = read_all(packed, skip_rows=2, encoding="cp1252")
    with pytest.warns(InputWarning):
        expected = read_all(plain, skip_rows=2, encoding="cp1252")
    assert table.equals(expected)
    assert table.column_names == ["t", "mx", "my", "mz", "note"]
    assert table.column("note")[0].as_py() == "café"
    assert table.num_rows == 3000


def test_a_field_longer_than_a_block_is_read_again_through_gzip(tmp_path):
    long = "x" * (3 << 20)  # longer than the largest first block
    text = "t,mx,note\n" + "".join(f"{i},{i}.25,n{i}\n" for i in range(200)) + f"200,1.0,{long}\n"
    plain = tmp_path / "long.csv"
    plain.write_text(text)
    table = read_all(compress(plain, "gzip"))
    assert table.num_rows == 201
    assert table.column("note")[200].as_py() == long


def test_a_cut_last_line_is_found_through_gzip(tmp_path):
    plain = tmp_path / "cut.csv"
    plain.write_text("t,mx\n" + "".join(f"{i},{i}.125\n" for i in range(50)) + "50,50.1")
    with pytest.warns(InputWarning, match=r"line 52, looks cut short"):
        assert read_all(compress(plain, "gzip")).num_rows == 51


def test_bz2_reads_the_same_rows(tmp_path):
    plain = tmp_path / "b.csv"
    plain.write_text("t,mx\n" + "".join(f"{i},{i}.5\n" for i in range(1000)))
    packed = tmp_path / "b.csv.bz2"
    packed.write_bytes(bz2.compress(plain.read_bytes()))
    assert read_all(packed).equals(read_all(plain))


# --- damaged and misnamed files -----------------------------------------------------------------


def write_rows(path: Path, rows: int) -> Path:
    path.write_text("t,mag1_x,mag1_y,mag1_z\n" + "".join(f"{i},1.5,2.5,{i}\n" for i in range(rows)))
    return path


@pytest.mark.parametrize("rows", [100, 200_000])  # cut in the first block, and far after it
def test_a_truncated_gzip_is_refused_in_one_line(tmp_path, rows):
    packed = gzip.compress(write_rows(tmp_path / "r.csv", rows).read_bytes())
    cut = tmp_path / "cut.csv.gz"
    cut.write_bytes(packed[: len(packed) // 2])
    with pytest.raises(ValueError, match=r"^Cannot read '.*cut\.csv\.gz': .*damaged or truncated"):
        read_all(cut)


def test_a_truncated_gzip_exits_2_with_one_line(examples, tmp_path, capsys):
    source = gzip.compress((examples / "turning.csv").read_bytes())
    cut = tmp_path / "cut.csv.gz"
    cut.write_bytes(source[: len(source) * 2 // 3])
    argv = ["fit", "--reference", "mag1", "--sensor", "mag2", "-o", str(tmp_path / "c.json")]
    code, out, err = run([*argv, str(cut)], capsys)
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1
    assert "cut.csv.gz" in err
    assert "damaged or truncated" in err
    assert not (tmp_path / "c.json").exists()


def test_a_plain_file_named_gz_is_refused(tmp_path):
    fake = tmp_path / "fake.csv.gz"
    fake.write_bytes(write_rows(tmp_path / "r.csv", 10).read_bytes())
    with pytest.raises(ValueError, match=r"^Cannot read '.*fake\.csv\.gz': it is not gzip-compr"):
        open_table(fake)


@pytest.mark.parametrize("codec", ["gzip", "bz2", "zstd"])
def test_a_compressed_file_named_csv_names_its_extension(tmp_path, codec):
    codec_available(codec)
    plain = write_rows(tmp_path / "r.csv", 10)
    misnamed = compress(plain, codec, "misnamed.csv")
    suffix = {"gzip": ".gz", "bz2": ".bz2", "zstd": ".zst"}[codec]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(
            ValueError, match=rf"is {codec}-compressed, not CSV text; name it \.csv\{suffix} to"
        ):
            open_table(misnamed)
