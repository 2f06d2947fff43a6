"""The results directory of a campaign (docs/contracts.md §5), every file written atomically.

Layout::

    DIR/manifest.json                  resolved spec, hashes, versions, git revision, chunks done
    DIR/cases/chunk-XXXXX.parquet      one row per case
    DIR/histories/chunk-XXXXX.parquet  one row per case and step (long), when histories are kept

Every file is written under a temporary name in its own directory, flushed, then renamed with
``os.replace`` (atomic on POSIX), so a reader sees a file wholly or not at all. A chunk's history
file is written before its case file, and the case file is what marks the chunk done: a chunk is
present iff its case file (and history file, when kept) is a readable Parquet file holding exactly
that chunk's case ids. Anything else (a torn or foreign file, a stray temporary) is detected, and
rerun by ``resume`` or refused by ``load``. Parquet files carry page CRCs, verified by ``run`` and
``resume`` over the whole file and by every read of ``load``: a flipped bit is a damaged chunk,
never silently wrong numbers. A failed write (disk full, file too large, unwritable directory)
raises an OSError naming the file and leaves neither a temporary nor a partial file. The manifest's ``chunks_done`` is a record of progress;
the files are the truth.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import subprocess
import sys
from pathlib import Path

from ..core import BadInput
from ..core.atomic import TMP_PREFIX, atomic_write_json, atomic_write_parquet
from ..specs import chunk_case_ids, n_chunks, spec_hash

MANIFEST = "manifest.json"
LOCK = ".lock"
MANIFEST_FORMAT = 1


class StoreError(BadInput):
    """A results directory that cannot be used as asked (the CLI exits 2 with this message)."""

    def __init__(self, path, problem: str, hint: str = ""):
        self.field, self.value, self.allowed = str(path), problem, hint
        ValueError.__init__(self, f"{path}: {problem}" + (f"; {hint}" if hint else ""))


def now() -> str:
    """UTC time stamp, ISO 8601."""
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


# ----------------------------------------------------------------------------- reading


def read_parquet_verified(path, columns=None, filters=None):
    """Read a chunk file as a pyarrow Table, verifying its page checksums."""
    import pyarrow.parquet as pq

    return pq.read_table(path, columns=columns, filters=filters,
                         page_checksum_verification=True)


# ----------------------------------------------------------------------------- provenance


def versions() -> dict:
    """Versions of Python and of the packages that shape results (not importing them)."""
    from importlib import metadata

    out = {"python": sys.version.split()[0]}
    for dist in ("sfrj-mc", "jax", "jaxlib", "numpy", "scipy", "pandas", "pyarrow", "cantera"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def git_revision() -> str | None:
    """The git commit of the source tree (``+dirty`` when modified), or None outside git."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        if rev.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=here, capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


# ----------------------------------------------------------------------------- the store


class Store:
    """A campaign results directory."""

    def __init__(self, root):
        self.root = Path(root)
        self.manifest_path = self.root / MANIFEST
        self.cases_dir = self.root / "cases"
        self.hist_dir = self.root / "histories"

    # -- manifest
    def exists(self) -> bool:
        return self.manifest_path.is_file()

    def read_manifest(self) -> dict:
        try:
            return json.loads(self.manifest_path.read_text())
        except FileNotFoundError:
            raise StoreError(self.root, "not a campaign results directory (no manifest.json)",
                             "run `sfrj campaign run NAME --out DIR` first") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise StoreError(self.manifest_path, f"unreadable manifest ({exc})") from None

    def write_manifest(self, manifest: dict) -> None:
        manifest["updated"] = now()
        atomic_write_json(self.manifest_path, manifest)

    def new_manifest(self, spec: dict, table_hash: str | None, convergence: str) -> dict:
        t = now()
        return {
            "format": MANIFEST_FORMAT,
            "campaign": spec["name"],
            "spec_hash": spec_hash(spec),
            "table_hash": table_hash,
            "convergence": convergence,
            "cases": spec["cases"],
            "chunk": spec["chunk"],
            "n_chunks": n_chunks(spec),
            "chunks_done": [],
            "complete": False,
            "versions": versions(),
            "git_revision": git_revision(),
            "created": t,
            "updated": t,
            "runs": [],
            "spec": spec,
        }

    def create(self, spec: dict, table_hash: str | None, convergence: str) -> dict:
        """Create the directory layout and the initial manifest; return the manifest."""
        if self.root.exists() and not self.root.is_dir():
            raise StoreError(self.root, "exists and is not a directory")
        if self.root.is_dir() and not self.exists() and any(
                p.name != LOCK for p in self.root.iterdir()):
            raise StoreError(self.root, "exists, is not empty and is not a campaign directory",
                             "choose a new or empty --out")
        self.cases_dir.mkdir(parents=True, exist_ok=True)
        if spec["histories"] == "all":
            self.hist_dir.mkdir(exist_ok=True)
        manifest = self.new_manifest(spec, table_hash, convergence)
        self.write_manifest(manifest)
        return manifest

    @contextlib.contextmanager
    def lock(self):
        """Hold an exclusive advisory lock on the directory while writing (one writer at a
        time; the kernel drops it when the holder dies, even by SIGKILL)."""
        import fcntl

        if self.root.exists() and not self.root.is_dir():
            raise StoreError(self.root, "exists and is not a directory")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.root / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:   # a parent that is a file, a read-only or unwritable place
            raise StoreError(self.root, f"cannot create or write the results directory "
                             f"({exc.strerror or exc})", "choose a writable --out") from None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise StoreError(self.root, "another run is writing to this directory",
                                 "wait for it to finish") from None
            yield self
        finally:
            os.close(fd)

    # -- chunks
    def chunk_path(self, kind: str, index: int) -> Path:
        base = self.cases_dir if kind == "cases" else self.hist_dir
        return base / f"chunk-{index:05d}.parquet"

    def write_chunk(self, index: int, cases, histories=None) -> None:
        """Write one chunk: histories first, then the case file that marks it done."""
        if histories is not None:
            self.hist_dir.mkdir(exist_ok=True)
            atomic_write_parquet(self.chunk_path("histories", index), histories)
        atomic_write_parquet(self.chunk_path("cases", index), cases)

    def check_chunk(self, spec: dict, index: int, verify: bool = False) -> str | None:
        """None if chunk ``index`` is wholly present and sound, else what is wrong with it.

        ``verify``: read every column and check the page checksums (a flipped bit anywhere),
        as ``run`` and ``resume`` do; else only the footer and the ``case_id`` column.
        """
        import numpy as np
        import pyarrow.parquet as pq

        ids = np.asarray(chunk_case_ids(spec, index), dtype=np.int64)
        kinds = ("cases", "histories") if spec["histories"] == "all" else ("cases",)
        for kind in kinds:
            path = self.chunk_path(kind, index)
            if not path.exists():
                return "missing"
            try:
                if verify:
                    t = read_parquet_verified(path)
                    t.to_pandas()        # the pandas metadata too
                else:
                    t = pq.ParquetFile(path).read(columns=["case_id"])
                got = t.column("case_id").to_numpy()
            except Exception as exc:  # noqa: BLE001 - any failure to read means a bad chunk
                return f"unreadable {kind} file ({type(exc).__name__}: {exc})"
            if kind == "cases":
                if not np.array_equal(got, ids):
                    return f"{kind} file holds other case ids"
            elif not np.array_equal(np.unique(got), ids):
                return f"{kind} file holds other case ids"
            elif len(got) != len(ids) * spec["steps"]:
                return f"{kind} file holds {len(got)} rows, not {len(ids)} x {spec['steps']}"
        return None

    def scan(self, spec: dict, verify: bool = False) -> tuple[list[int], dict[int, str]]:
        """(indices of sound chunks, {index: problem} of chunks that are present but bad)."""
        done, bad = [], {}
        for i in range(n_chunks(spec)):
            problem = self.check_chunk(spec, i, verify=verify)
            if problem is None:
                done.append(i)
            elif problem != "missing" or self.chunk_path("cases", i).exists():
                bad[i] = problem
        return done, bad

    def remove_chunk(self, index: int) -> None:
        for kind in ("cases", "histories"):
            self.chunk_path(kind, index).unlink(missing_ok=True)

    def remove_temporaries(self) -> int:
        """Delete temporaries left by a killed writer; return how many."""
        n = 0
        for d in (self.root, self.cases_dir, self.hist_dir):
            if d.is_dir():
                for p in d.glob(TMP_PREFIX + "*"):
                    p.unlink(missing_ok=True)
                    n += 1
        return n
