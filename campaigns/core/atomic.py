"""The package's one set of atomic writers (docs/contracts.md §5): bytes, text, JSON, Parquet and
figures, each written under a temporary name in the target's directory, flushed, fsynced and
renamed with ``os.replace`` (atomic on POSIX), so a reader sees a file wholly or not at all.

An OSError (disk full, file too large, read-only or unwritable directory) leaves no temporary and
the old file (if any) intact; it is re-raised naming the file. Every writer of the package (the
results store, figures, studies, tuning, reliability, the compilation cache's exports) calls one
of these.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

#: the prefix of a writer's temporary files (the store recognises strays by it)
TMP_PREFIX = ".tmp-"


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once: os.umask sets it process-wide while it reads it


def _naming(exc: OSError, path) -> OSError:
    """``exc`` as an OSError whose message names ``path`` (pyarrow's carry no errno)."""
    if exc.errno is not None:
        return OSError(exc.errno, exc.strerror or str(exc), str(path))
    return OSError(f"cannot write {path}: {exc}")


def atomic_write(path, write) -> None:
    """Write ``path`` atomically with ``write(fh)`` (a binary file handle): a temporary in the
    same directory, fsync, rename; the rename itself made durable (the directory fsynced)."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX + path.name + ".", dir=path.parent)
    except OSError as exc:
        raise _naming(exc, path) from exc
    try:
        # mkstemp creates 0600; results are ordinary files, readable as the umask allows
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise _naming(exc, path) from exc
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path, text: str, *, parents: bool = False) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically; ``parents``: create its directory first."""
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, text.encode())


def json_default(obj):
    """``json.dumps``'s ``default`` for the package's typed values: anything with ``as_dict``
    (a resolved spec and its tables, campaigns.specs.model) as that plain dict."""
    if hasattr(obj, "as_dict"):
        return obj.as_dict()
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")


def atomic_write_json(path, obj) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False, default=json_default)
                              + "\n").encode())


def atomic_write_parquet(path, df) -> None:
    """Write a DataFrame as Parquet (zstd, with page checksums) to ``path`` atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    # page CRCs: a flipped bit in a data page is detected on read (check_chunk(verify=True)),
    # not silently decoded into wrong numbers
    atomic_write(path, lambda fh: pq.write_table(table, fh, compression="zstd",
                                                 write_page_checksum=True))


def atomic_write_figure(fig, path, *, dpi: int = 120, close: bool = True) -> Path:
    """Save the matplotlib figure ``fig`` as the PNG ``path`` atomically (its directory created),
    then close it (``close``); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=dpi))
    if close:
        import matplotlib.pyplot as plt

        plt.close(fig)
    return path
