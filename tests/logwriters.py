"""Writers of synthetic drone logs for the tests: ArduPilot DataFlash and PX4 ULog, from arrays.

They are the library's (:mod:`magalign.io.logs.simulated`, which ``magalign example`` uses too);
here under the names the tests import.
"""

from __future__ import annotations

from magalign.io.logs.simulated import (
    FORMATS,
    OLD_MAG,
    TOPICS,
    DataFlashLog,
    ULogFile,
    attitude_messages,
    compass_messages,
    current_messages,
    gps_messages,
    parameters_messages,
    rcou_messages,
    text_messages,
    throttle_messages,
    write_flight_dataflash,
    write_flight_ulog,
)

__all__ = [
    "FORMATS",
    "OLD_MAG",
    "TOPICS",
    "DataFlashLog",
    "ULogFile",
    "attitude_messages",
    "compass_messages",
    "current_messages",
    "gps_messages",
    "parameters_messages",
    "rcou_messages",
    "text_messages",
    "throttle_messages",
    "write_flight_dataflash",
    "write_flight_ulog",
]
