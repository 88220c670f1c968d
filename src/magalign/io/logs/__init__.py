"""Drone logs read as tables: ArduPilot DataFlash (``.bin``) and PX4 ULog (``.ulg``).

:func:`read_log` gives a log's compasses, raw by default (the onboard correction undone with the
logged parameters), on the instants of the first compass, with the other streams (current,
throttle, attitude, position) beside them: one in-memory table, which every table reader of
:mod:`magalign.io` opens like a CSV or Parquet file (:func:`magalign.io.tables.open_table`).
:func:`log_field` gives the IGRF field at the log's first good GPS fix. The readers need the
optional packages pymavlink (``magalign[ardupilot]``) and pyulog (``magalign[px4]``), imported
when a log is read.
"""

from magalign.io.logs.content import Compass, GpsFixes, LogContent, ParameterLog, Series
from magalign.io.logs.field import FieldAtFix, log_field
from magalign.io.logs.table import (
    LOG_FORMATS,
    LogReading,
    LogTable,
    StreamReport,
    clear_cache,
    log_kind,
    read_content,
    read_log,
)

__all__ = [
    "LOG_FORMATS",
    "Compass",
    "FieldAtFix",
    "GpsFixes",
    "LogContent",
    "LogReading",
    "LogTable",
    "ParameterLog",
    "Series",
    "StreamReport",
    "clear_cache",
    "log_field",
    "log_kind",
    "read_content",
    "read_log",
]
