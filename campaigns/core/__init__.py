"""The bottom layer (docs/architecture.md §1): input errors (:class:`BadInput`, :class:`Inert`),
the one set of atomic writers, and the memory model of a run.
"""

from __future__ import annotations

from . import atomic, errors, memory
from .atomic import (
    TMP_PREFIX,
    atomic_write,
    atomic_write_bytes,
    atomic_write_figure,
    atomic_write_json,
    atomic_write_parquet,
    atomic_write_text,
    json_default,
)
from .errors import (
    BadInput,
    Inert,
    UnknownKeys,
    check_range,
    counted,
    did_you_mean,
    in_range,
    interval,
)
from .memory import (
    BASE_BYTES,
    CASE_FILE_BYTES_PER_CASE,
    DEFAULT_CAP_BYTES,
    HISTORY_BYTES_PER_CASE_STEP,
    HISTORY_FILE_BYTES_PER_CASE_STEP,
    LOOP_BYTES_PER_CASE_STEP,
    available_bytes,
    bytes_per_case,
    chunk_for,
    default_chunk_size,
    format_bytes,
    free_bytes,
    output_bytes,
)

__all__ = [
    "BASE_BYTES",
    "BadInput",
    "CASE_FILE_BYTES_PER_CASE",
    "DEFAULT_CAP_BYTES",
    "HISTORY_BYTES_PER_CASE_STEP",
    "HISTORY_FILE_BYTES_PER_CASE_STEP",
    "Inert",
    "LOOP_BYTES_PER_CASE_STEP",
    "TMP_PREFIX",
    "UnknownKeys",
    "atomic",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_figure",
    "atomic_write_json",
    "atomic_write_parquet",
    "atomic_write_text",
    "available_bytes",
    "bytes_per_case",
    "check_range",
    "chunk_for",
    "counted",
    "default_chunk_size",
    "did_you_mean",
    "errors",
    "format_bytes",
    "free_bytes",
    "in_range",
    "interval",
    "json_default",
    "memory",
    "output_bytes",
]
