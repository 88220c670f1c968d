"""How magalign lays out the Parquet files it writes: row groups, and the columns with dictionaries.

One policy for every Parquet output, a single file (:class:`magalign.io.tables.TableWriter`) or
the parts of a dataset (:class:`magalign.io.datasets.DatasetWriter`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = ["PARQUET_ROW_GROUP_BYTES", "PARQUET_ROW_GROUP_ROWS", "dictionary_columns"]

# Parquet row groups of about this many rows (or bytes, whichever comes first): every write
# starts a row group, and the ~8,000-row batches of a CSV reader would make a file of thousands
# of tiny ones, slow to read back. The bytes bound keeps the memory of a wide table small: the
# batches of a row group are held until it is written (about 116,000 rows of ten float64
# columns; pyarrow's writer then holds about as much again while it encodes them).
PARQUET_ROW_GROUP_ROWS = 1 << 18
PARQUET_ROW_GROUP_BYTES = 8 << 20


def dictionary_columns(schema: pa.Schema) -> list[str]:
    """The columns a Parquet output dictionary-encodes: all but floating-point ones.

    pyarrow's default tries a dictionary for every column, holding each column's values in a
    hash table and its pages in memory until the dictionary passes 1 MiB and it falls back to
    plain pages. Sensor values hardly ever repeat, so for them that is only cost: measured on
    2,000,000 rows of nine float64 columns, 2.7 s and 73 MB of pyarrow's pool with it, 1.1 s
    and 42 MB without. Text and integer columns (a CSV file's passed-through text, flags,
    counters) keep it, where it pays.
    """
    import pyarrow as pa

    return [
        field.name
        for field in schema
        if not pa.types.is_floating(field.type) and not pa.types.is_nested(field.type)
    ]
