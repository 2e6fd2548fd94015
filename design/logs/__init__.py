"""Robot logs: the documented log format, written from a simulated run and read back checked.

Owns the column vocabulary of a log (:mod:`design.logs.format`: what a
computed-torque controller knows each period, per joint, with units, and
the ground-truth columns a simulated run adds), writing a log as CSV or
Parquet, and reading one -- in chunks, so that a day of 1 kHz data needs
constant memory -- with every problem of the data named by column and row
(:mod:`design.logs.read`).  Replay and friction identification read logs
through it.
May import: :mod:`design.errors`, ``sim``, ``numpy`` and, for Parquet,
``pyarrow`` (an optional extra: ``pip install '.[logs]'``).
"""

from design.logs.format import (
    LOG_FORMAT_VERSION,
    QUANTITIES,
    TRUTH_QUANTITIES,
    column_name,
    log_from_run,
    write_log,
)
from design.logs.read import LogChunk, LogData, LogError, LogFlag, LogReader, iter_log, read_log

__all__ = [
    "LOG_FORMAT_VERSION",
    "QUANTITIES",
    "TRUTH_QUANTITIES",
    "LogChunk",
    "LogData",
    "LogError",
    "LogFlag",
    "LogReader",
    "column_name",
    "iter_log",
    "log_from_run",
    "read_log",
    "write_log",
]
