"""Files in and out: tables (CSV, Parquet), sensor columns, units.

- :mod:`magalign.units`: field units by name and the factors between them;
- :mod:`magalign.io.columns`: which columns hold which sensor (the naming convention);
- :mod:`magalign.io.tables`: CSV and Parquet files read and written in batches, atomically;
- :mod:`magalign.io.recording`: a whole recording read into memory (:func:`read_sensors`).

pyarrow is imported only when a file is read or written, not by ``import magalign``.
"""

from magalign.io.columns import find_sensors
from magalign.io.recording import Recording, read_sensors
from magalign.io.tables import open_table, open_writer
from magalign.units import UNITS

__all__ = ["UNITS", "Recording", "find_sensors", "open_table", "open_writer", "read_sensors"]
