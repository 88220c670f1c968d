"""The text of a CSV file around pyarrow's parser: what it is, and what is written back.

Before a CSV file is parsed, a few things are read from its text, each in bounded memory:

- its encoding, from the first bytes (:func:`encoding_problem`): a UTF-16 or UTF-32 byte-order
  mark, NUL bytes (binary, or UTF-16 without a mark), bytes that are not UTF-8 but read as
  Latin-1 / Windows-1252 are each named, with the option that reads them;
- its head (:func:`read_head`): the lines skipped and the column names, to size pyarrow's
  first block (which must hold them all) and to find the delimiter (:func:`detect_delimiter`:
  the commonest of ``,`` ``;`` tab ``|`` in the column names, ``,`` on a tie);
- its end (:func:`read_end`): a last line without its newline whose last value looks cut
  (:func:`looks_cut`) is reported;
- on demand, its longest line (:func:`longest_line`), to grow pyarrow's block for a field of
  many megabytes, and its number of lines (:func:`count_lines`), for messages.

A file named ``.csv.gz``, ``.csv.bz2`` or ``.csv.zst`` is compressed (:data:`COMPRESSIONS`):
each of these reads its text through a decompressing stream (:func:`open_bytes`), in bounded
memory; its end is found by reading it through.

:func:`csv_lines` renders a record batch as CSV lines, each field as pyarrow's CSV writer
renders it but quoted only where it must be (a ``"``, ``,`` or line break inside): text read
from a CSV file is written back byte for byte.
"""

from __future__ import annotations

import codecs
import io
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from magalign.errors import option

__all__ = [
    "COMPRESSIONS",
    "DELIMITERS",
    "LONGEST_LINE_BYTES",
    "InputWarning",
    "csv_lines",
    "detect_delimiter",
    "encoding_problem",
    "looks_cut",
    "open_bytes",
    "read_end",
    "read_head",
]

COMPRESSIONS: dict[str, str] = {".gz": "gzip", ".bz2": "bz2", ".zst": "zstd"}
"""Extension (lower case, after ``.csv``) of a compressed CSV file to pyarrow's codec."""

DELIMITERS = (",", ";", "\t", "|")
"""The delimiters found without being given, in order of preference on a tie."""

LONGEST_LINE_BYTES = 1 << 27
"""The longest line (128 MiB) magalign reads: pyarrow's block must hold it twice over."""

# Bytes read from the end of a file to judge its last line.
_END_BYTES = 1 << 16
# Bytes read at once when counting or measuring lines.
_SCAN_BYTES = 1 << 24
# Byte-order marks, longest first (UTF-32 LE starts like UTF-16 LE), and the codec to name.
_BOMS = (
    (codecs.BOM_UTF32_LE, "UTF-32", "utf-32"),
    (codecs.BOM_UTF32_BE, "UTF-32", "utf-32"),
    (codecs.BOM_UTF16_LE, "UTF-16", "utf-16"),
    (codecs.BOM_UTF16_BE, "UTF-16", "utf-16"),
)
# Bytes that Windows-1252 leaves undefined: text with them is not Windows-1252 either.
_UNDEFINED_CP1252 = frozenset(b"\x81\x8d\x8f\x90\x9d")
_QUOTED_RUN = re.compile(r'"[^"]*"')
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_DELIMITER_NAMES = {",": "','", ";": "';'", "\t": "tab", "|": "'|'"}


class InputWarning(UserWarning):
    """An input is read, but something about it deserves a look.

    A delimiter found rather than given, a last line that looks cut short.
    """


def describe_delimiter(delimiter: str) -> str:
    """A delimiter as a message names it: ``';'``, ``tab``."""
    return _DELIMITER_NAMES.get(delimiter, repr(delimiter))


def delimiter_option(delimiter: str) -> str:
    """The option that gives ``delimiter``, as the caller writes it."""
    flag = "tab" if delimiter == "\t" else f"'{delimiter}'"
    return option("delimiter", repr(delimiter), flag_value=flag)


def as_delimiter(value: str | None) -> str | None:
    """A delimiter given by the caller, checked: one character (``tab`` too, spelt so or escaped).

    Raises
    ------
    ValueError
        For anything but one character other than a quote or a line break.
    """
    if value is None:
        return None
    if not isinstance(value, str):
        raise ValueError(f"Expected {option('delimiter')} to be one character, got {value!r}.")
    text = "\t" if value in ("\\t", "tab", "TAB") else value
    if len(text) != 1 or text in '"\r\n':
        raise ValueError(
            f"Expected {option('delimiter')} to be one character such as ',', ';', '|' or "
            f"tab (not a quote or a line break), got {value!r}."
        )
    return text


def as_encoding(value: str | None) -> str | None:
    """An encoding given by the caller, checked and named as Python's codecs name it.

    ``None`` and UTF-8 come back as ``None``: pyarrow reads UTF-8 itself, with or without a
    byte-order mark.

    Raises
    ------
    ValueError
        For an encoding Python does not know.
    """
    if value is None:
        return None
    try:
        name = codecs.lookup(str(value)).name
    except LookupError:
        raise ValueError(
            f"Unknown encoding {value!r} ({option('encoding')}); e.g. 'utf-8', 'cp1252' "
            "(Windows), 'latin-1', 'utf-16'."
        ) from None
    return None if name in ("utf-8", "utf-8-sig") else name


def ascii_compatible(encoding: str | None) -> bool:
    """Whether line breaks, delimiters and quotes are their ASCII bytes in ``encoding``."""
    if encoding is None:
        return True
    try:
        return '\n\r,;\t|"'.encode(encoding) == b'\n\r,;\t|"'
    except (LookupError, UnicodeError):
        return False


def compression(path: str | os.PathLike[str]) -> str | None:
    """The codec of a compressed file by its extension (``"gzip"``, ...), or None."""
    return COMPRESSIONS.get(Path(path).suffix.lower())


def open_bytes(path: Path) -> IO[bytes]:
    """A file's bytes for reading in order, decompressed where its name says it is compressed.

    A damaged or truncated compressed file raises ``OSError`` where reading meets the damage.
    """
    codec = compression(path)
    if codec is None:
        return path.open("rb")
    import pyarrow as pa

    stream: IO[bytes] = pa.input_stream(str(path), compression=codec)
    return stream


def _line_of(sample: bytes, offset: int) -> int:
    return sample.count(b"\n", 0, offset) + 1


def encoding_problem(sample: bytes, path: str | os.PathLike[str], encoding: str | None) -> str:
    """Why the first bytes of a CSV file are not text in ``encoding`` (UTF-8 by default), or "".

    Parameters
    ----------
    sample : bytes
        The first bytes of the file (perhaps cut inside a character at the end).
    path : str or os.PathLike
        The file, for the message.
    encoding : str or None
        The encoding declared (a codec name), or None for UTF-8.

    Returns
    -------
    str
        A one-line message that names what the bytes look like and the option that reads
        them; empty where they are text in ``encoding``.
    """
    where = repr(os.fspath(path))
    if encoding is not None:
        try:
            codecs.getincrementaldecoder(encoding)().decode(sample, final=False)
        except UnicodeDecodeError as error:
            line = _line_of(sample, error.start)
            place = f" on line {line}" if ascii_compatible(encoding) else ""
            return (
                f"{where} is not {encoding} text: byte 0x{sample[error.start]:02x}{place} is not "
                f"{encoding}; check {option('encoding')}."
            )
        return ""
    for bom, name, codec in _BOMS:
        if sample.startswith(bom):
            return (
                f"{where} is {name} text (it starts with a {name} byte-order mark), not UTF-8; "
                f"read it with {option('encoding', repr(codec), flag_value=codec)}."
            )
    if b"\0" in sample:
        line = _line_of(sample, sample.index(b"\0"))
        return (
            f"{where} is not UTF-8 text: it holds NUL bytes (the first on line {line}), so it is "
            "binary, or UTF-16 or UTF-32 text without a byte-order mark; if it is text, give "
            f"its encoding, e.g. {option('encoding', repr('utf-16-le'), flag_value='utf-16-le')}."
        )
    try:
        codecs.getincrementaldecoder("utf-8")().decode(sample, final=False)
    except UnicodeDecodeError as error:
        byte, line = sample[error.start], _line_of(sample, error.start)
        found = f"byte 0x{byte:02x} on line {line} is not UTF-8"
        if not _UNDEFINED_CP1252.intersection(sample):
            return (
                f"{where} is not UTF-8 text ({found}); it looks like Latin-1/Windows-1252: "
                f"read it with {option('encoding', repr('cp1252'), flag_value='cp1252')}."
            )
        return f"{where} is not UTF-8 text ({found}); give its encoding ({option('encoding')})."
    return ""


def detect_delimiter(header: str) -> str:
    """The commonest of :data:`DELIMITERS` in a line of column names (``,`` on a tie or none).

    Quoted parts of the line are left out, so that a comma inside a quoted name does not count.
    """
    bare = _QUOTED_RUN.sub("", header)
    counts = [(bare.count(candidate), -index) for index, candidate in enumerate(DELIMITERS)]
    best = max(counts)
    return DELIMITERS[-best[1]] if best[0] > 0 else ","


@dataclass(frozen=True)
class Head:
    """The lines of a CSV file up to its column names.

    Attributes
    ----------
    utf8_bytes : int
        Their length once read as UTF-8 (pyarrow's blocks are of UTF-8 text).
    header : str or None
        The line of column names (the first non-blank line after those skipped), without its
        line break; None where the file ends before it.
    """

    utf8_bytes: int
    header: str | None


def read_head(path: Path, skip_rows: int, encoding: str | None) -> Head:
    """The lines skipped and the line of column names of a CSV file, one line at a time.

    Raises
    ------
    ValueError
        For a line among them longer than :data:`LONGEST_LINE_BYTES`.
    """
    total = 0
    header = None
    text = io.TextIOWrapper(
        open_bytes(path), encoding=encoding or "utf-8-sig", errors="replace", newline=""
    )
    with text as handle:
        index = 0
        while True:
            line = handle.readline(LONGEST_LINE_BYTES + 1)
            if not line:
                break
            index += 1
            if len(line) > LONGEST_LINE_BYTES:
                raise ValueError(
                    f"Cannot read {os.fspath(path)!r}: line {index} is longer than "
                    f"{LONGEST_LINE_BYTES >> 20} MiB, more than magalign reads as one line."
                )
            total += len(line.encode("utf-8", errors="replace"))
            if index > skip_rows and line.strip("\r\n"):
                header = line.rstrip("\r\n")
                break
    return Head(total, header)


@dataclass(frozen=True)
class End:
    """The end of a CSV file that does not end with a line break.

    Attributes
    ----------
    last, above : str
        The last line, and the line above it (empty where it is not known: a line longer than
        what is read of the end, or no line above).
    """

    last: str
    above: str


def read_end(path: Path, encoding: str | None) -> End | None:
    """The last two lines of a file whose last byte is not a line break; None otherwise.

    Only the last :data:`_END_BYTES` are read (of a compressed file, the whole is read through
    and its last bytes kept). Files in an encoding whose line breaks are not their ASCII bytes
    (UTF-16, UTF-32) are not judged: None.
    """
    if not ascii_compatible(encoding):
        return None
    if compression(path) is not None:
        start, tail = _streamed_tail(path)
    else:
        with path.open("rb") as handle:
            size = handle.seek(0, os.SEEK_END)
            start = max(0, size - _END_BYTES)
            handle.seek(start)
            tail = handle.read()
    if not tail or tail.endswith((b"\n", b"\r")):
        return None
    lines = tail.split(b"\n")
    text = [line.rstrip(b"\r").decode(encoding or "utf-8", errors="replace") for line in lines]
    whole = len(lines) >= 3 or (start == 0 and len(lines) >= 2)
    return End(text[-1], text[-2] if whole else "")


def _streamed_tail(path: Path) -> tuple[int, bytes]:
    """The offset and bytes of the last :data:`_END_BYTES` of a file read through."""
    tail = b""
    offset = 0
    with open_bytes(path) as handle:
        while chunk := handle.read(_SCAN_BYTES):
            offset += len(chunk)
            tail = (tail + chunk)[-_END_BYTES:]
    return offset - len(tail), tail


def looks_cut(value: str, above: str) -> bool:
    """Whether a number at the very end of a file looks cut short beside the one above it.

    It does when the one above is a number and this one is empty, ends in ``.``, ``e`` or a
    sign, has fewer decimals, or has at least two digits fewer (whole numbers).
    """
    value, above = value.strip(), above.strip()
    if not _NUMBER.fullmatch(above):
        return False
    if not value or value[-1] in ".eE+-":
        return True
    if not _NUMBER.fullmatch(value):
        return False
    mantissa, reference = re.split("[eE]", value)[0], re.split("[eE]", above)[0]
    if "." in reference:
        return "." not in mantissa or len(mantissa.split(".")[1]) < len(reference.split(".")[1])
    return len(mantissa.lstrip("+-")) + 1 < len(reference.lstrip("+-"))


def count_lines(path: Path) -> int:
    """Lines in a file: its line breaks, plus one for a last line without one."""
    count = 0
    last = b"\n"
    with open_bytes(path) as handle:
        while chunk := handle.read(_SCAN_BYTES):
            count += chunk.count(b"\n")
            last = chunk[-1:]
    return count + (last != b"\n")


def longest_line(path: Path) -> int:
    """The length in bytes of the longest line of a file, read in pieces."""
    longest = 0
    start = 0  # offset of the current line's first byte
    offset = 0
    with open_bytes(path) as handle:
        while chunk := handle.read(_SCAN_BYTES):
            breaks = np.flatnonzero(np.frombuffer(chunk, dtype=np.uint8) == 10) + offset
            if len(breaks):
                ends = np.concatenate(([start], breaks + 1))
                longest = max(longest, int(np.diff(ends).max()))
                start = int(breaks[-1]) + 1
            offset += len(chunk)
    return max(longest, offset - start)


def csv_lines(batch: Any) -> Any:
    """A record batch as CSV lines (no header), ``,``-separated, each ending in a line feed.

    Every field is what pyarrow's CSV writer writes for it (numbers, dates, times, decimals
    alike), except text: quoted only where it holds a ``"``, a ``,`` or a line break, so that
    text read from a CSV file comes back as it was. Missing values are empty fields; in a text
    column with missing values an empty text is written ``""``, to tell them apart.

    Parameters
    ----------
    batch : pyarrow.RecordBatch
        Rows to write; a column of a nested type (list, struct, map) is written as JSON text
        (:func:`_json_text`).

    Returns
    -------
    pyarrow.Buffer or bytes
        The text, UTF-8 (empty for no rows).

    Raises
    ------
    ValueError
        For a column that CSV cannot hold, named.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    if batch.num_rows == 0:
        return b""
    binary = pa.large_binary()
    fields = []
    for field, column in zip(batch.schema, batch.columns, strict=True):
        kind = field.type
        if pa.types.is_dictionary(kind):
            column, kind = column.cast(kind.value_type), kind.value_type
        if pa.types.is_nested(kind):
            fields.append(_text_field(_json_text(column).cast(binary)))
        elif pa.types.is_string(kind) or pa.types.is_large_string(kind) or pa.types.is_binary(kind):
            fields.append(_text_field(column.cast(binary)))
        elif pa.types.is_large_binary(kind):
            fields.append(_text_field(column))
        else:
            try:
                fields.append(pc.cast(column, pa.string()).cast(binary))
            except (pa.ArrowNotImplementedError, pa.ArrowInvalid):
                raise ValueError(unwritable_message(field.name, kind)) from None
    separator = pa.scalar(b",", binary)
    rows = pc.binary_join_element_wise(*fields, separator, null_handling="replace")
    lines = pc.binary_join_element_wise(rows, pa.scalar(b"", binary), pa.scalar(b"\n", binary))
    offsets = np.frombuffer(lines.buffers()[1], dtype=np.int64)
    first, last = offsets[lines.offset], offsets[lines.offset + len(lines)]
    return lines.buffers()[2][first:last]


def _json_text(column: Any) -> Any:
    """A nested column (list, struct, map) as JSON text, one value per row; nulls stay null.

    CSV has no nested values: each is written as the JSON of its Python value (``[1, 2]``,
    ``{"a": 1}``; a map as a list of ``[key, value]`` pairs, values JSON cannot hold, such as
    dates, as their text), quoted as any text with a ``,`` or a ``"`` is.
    """
    import pyarrow as pa

    def as_json(value: Any) -> str | None:
        if value is None:
            return None
        return json.dumps(value, ensure_ascii=False, separators=(", ", ": "), default=str)

    return pa.array([as_json(value) for value in column.to_pylist()], type=pa.large_string())


def _text_field(column: Any) -> Any:
    """Text (as large binary) as CSV fields: quoted where needed, ``""`` for empty among nulls."""
    import pyarrow as pa
    import pyarrow.compute as pc

    binary = pa.large_binary()
    needs = pc.match_substring_regex(column, r'[",\r\n]')
    if column.null_count:
        needs = pc.or_kleene(needs, pc.equal(pc.binary_length(column), 0))
    if not pc.any(needs).as_py():
        return column
    quote = pa.scalar(b'"', binary)
    escaped = pc.replace_substring(column, '"', '""')
    quoted = pc.binary_join_element_wise(quote, escaped, quote, pa.scalar(b"", binary))
    return pc.if_else(needs, quoted, column)


def unwritable_message(name: str, kind: Any) -> str:
    """Why a column cannot go to a CSV file, and what to do instead."""
    return (
        f"Column {name!r} holds {kind} values, which a CSV file cannot hold; write the output "
        "as Parquet (a .parquet name) to keep it."
    )
