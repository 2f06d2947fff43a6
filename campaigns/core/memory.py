"""Chunk size from the memory a chunk needs and the case count; the output size on disk.

(issues "Performance": 10^5 cases in <= 4 GB; 17: a plain ``--cases 1000000`` run streams in
chunks of thousands, and a run that cannot fit on the disk is refused before its first chunk.)

A chunk of ``n`` cases x ``n_steps`` steps holds, at its peak, every per-step output of
:func:`sfrj.loop.simulate` three times (the scan's stacked outputs, their case-major copy and the
host arrays of the engine) and, with histories, the long-format history table (built, concatenated
and sorted: about three copies) and its Arrow/Parquet conversion. The constants below are those
byte counts per case and step; ``benchmarks/bench_stream.py`` measures the resulting peak RSS.
"""

from __future__ import annotations

import os

#: bytes per case-step of the loop's outputs (StepOut: 30 float64 + 3 bool), times 3 copies
LOOP_BYTES_PER_CASE_STEP = 3 * (30 * 8 + 3)
#: bytes per case-step of the long-format history table (~33 columns of 8 bytes), ~4 copies
HISTORY_BYTES_PER_CASE_STEP = 4 * 33 * 8
#: resident memory of a worker before its first chunk (Python, JAX, compiled loop, table)
BASE_BYTES = 1 << 30
#: the issue's ceiling on a campaign's peak memory
DEFAULT_CAP_BYTES = 4 << 30
#: Parquet bytes on disk per case of the case table, and per case-step of the history table, an
#: upper bound (measured on mc-alpha-eta: case tables 45 kB per 200 cases in one file, 116 kB in
#: four, 12.8 MB per 10^5 in 50 files; histories 43.5 MB per 200 cases x 1000 steps)
CASE_FILE_BYTES_PER_CASE = 600
HISTORY_FILE_BYTES_PER_CASE_STEP = 240


def available_bytes() -> int:
    """MemAvailable of /proc/meminfo (Linux), else physical memory; 2 GiB if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 2 << 30


def bytes_per_case(n_steps: int, histories: str | bool) -> int:
    """Peak bytes one case adds to a chunk (``histories``: 'all'/'none' or a bool)."""
    keep = histories if isinstance(histories, bool) else histories != "none"
    per_step = LOOP_BYTES_PER_CASE_STEP + (HISTORY_BYTES_PER_CASE_STEP if keep else 0)
    return int(n_steps) * per_step


def default_chunk_size(n_steps: int, histories: str | bool = "none", *, jobs: int = 1,
                       available: int | None = None, cap: int = DEFAULT_CAP_BYTES,
                       fraction: float = 0.5, max_chunk: int = 2000) -> int:
    """Cases per chunk so that ``jobs`` workers together stay within memory.

    The budget is ``min(fraction * available, cap)`` less one :data:`BASE_BYTES` per worker,
    shared by the workers; the chunk is the budget over :func:`bytes_per_case`, at most
    ``max_chunk`` (beyond ~1000 cases a bigger batch is not faster on CPU), rounded down to a
    multiple of 50 when >= 50, and at least 1. The chunk size never changes a case's results
    (sfrj.loop is peer-independent), only memory and speed.

    Parameters
    ----------
    n_steps : steps per case
    histories : the spec's ``histories`` ('all' or 'none'), or a bool
    jobs : worker processes running chunks at the same time
    available : bytes available (default: :func:`available_bytes`)
    cap : ceiling on the campaign's total memory [bytes]
    fraction : share of ``available`` to use
    max_chunk : largest chunk returned
    """
    avail = available_bytes() if available is None else int(available)
    budget = min(fraction * avail, cap) - jobs * BASE_BYTES
    per_worker = budget / max(int(jobs), 1)
    n = int(per_worker // max(bytes_per_case(n_steps, histories), 1))
    n = min(n, max_chunk)
    if n >= 50:
        n -= n % 50
    return max(n, 1)


def chunk_for(cases: int, n_steps: int, histories: str | bool = "none", *, jobs: int = 1,
              **kw) -> int:
    """The ``chunk = "auto"`` size of a campaign of ``cases`` cases: as few chunks as
    :func:`default_chunk_size` (the memory) allows, at least one per worker, of equal size.

    A campaign that fits one chunk runs as one chunk (one batch, one file per kind); a big one
    runs in chunks of up to ``max_chunk`` cases, the last one no smaller than the others (no
    padding beyond one case per chunk). ``kw`` goes to :func:`default_chunk_size`.
    """
    cases = max(int(cases), 1)
    most = default_chunk_size(n_steps, histories, jobs=jobs, **kw)
    n_chunks = max(-(-cases // most), min(max(int(jobs), 1), cases))
    return -(-cases // n_chunks)


def output_bytes(n_cases: int, n_steps: int, histories: str | bool) -> int:
    """Estimated Parquet bytes that ``n_cases`` cases of ``n_steps`` steps write."""
    keep = histories if isinstance(histories, bool) else histories != "none"
    per_case = CASE_FILE_BYTES_PER_CASE + (int(n_steps) * HISTORY_FILE_BYTES_PER_CASE_STEP
                                           if keep else 0)
    return int(n_cases) * per_case


def free_bytes(path) -> int:
    """Free bytes (for this user) on the file system that holds ``path`` or would hold it (its
    nearest existing ancestor)."""
    import shutil
    from pathlib import Path

    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def format_bytes(n: float) -> str:
    """A byte count as people read it (decimal units): ``"721.8 MB"``, ``"3.8 GB"``."""
    for unit in ("B", "kB", "MB", "GB"):
        if abs(n) < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"
