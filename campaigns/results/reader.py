"""A campaign on disk, read (docs/contracts.md §3, §5): :func:`load` opens a results directory as a
:class:`Campaign` (``.cases``, ``.histories()``, ``.summary()``, ``.sql()``, ``.dataset()``,
``.sensitivity()``), every chunk file's checksums verified on read.
"""

from __future__ import annotations

from pathlib import Path

from .. import specs as specmod
from ..core import BadInput
from .analysis import summarize
from .indices import sensitivity
from .labelled import campaign_dataset
from .stopping import complete
from .store import Store, StoreError, read_parquet_verified


def load(out) -> Campaign:
    """Open a results directory (docs/contracts.md §5)."""
    return Campaign(out)


class Campaign:
    """A campaign on disk: ``.cases``, ``.histories()``, ``.summary()``, ``.sql()``.

    Attributes
    ----------
    root : Path
    manifest : dict
    spec : dict
        The resolved spec it was run with.
    complete : bool
        Every chunk present (under ``[stopping]``: stopped, with every chunk of the stopped
        sample present).
    """

    def __init__(self, out):
        self.store = Store(out)
        self.root = self.store.root
        self.manifest = self.store.read_manifest()
        self.spec = self.manifest["spec"]
        done, bad = self.store.scan(self.spec)
        if bad:
            i, problem = next(iter(bad.items()))
            raise StoreError(self.store.chunk_path("cases", i), problem,
                             "run `sfrj campaign resume DIR` to rerun it")
        self.chunks = done
        self.complete = complete(self.spec, self.manifest, done)
        self._cases = None

    def __repr__(self) -> str:
        n = len(self.chunks)
        return (f"Campaign({self.spec['name']!r}, {str(self.root)!r}, "
                f"{n}/{specmod.n_chunks(self.spec)} chunks)")

    @property
    def name(self) -> str:
        return self.spec["name"]

    @property
    def cases(self):
        """The case table (pandas DataFrame, one row per case, sorted by ``case_id``)."""
        import pandas as pd

        if self._cases is None:
            frames = [self._read("cases", i).to_pandas() for i in self.chunks]
            if frames:
                df = pd.concat(frames, ignore_index=True)
            else:
                df = pd.DataFrame({"case_id": pd.Series(dtype="int64")})
            self._cases = df.sort_values("case_id", kind="stable").reset_index(drop=True)
        return self._cases

    def histories(self, case_ids=None, columns=None):
        """Per-step histories (long format) of ``case_ids`` (all cases if None).

        Raises
        ------
        StoreError
            if the campaign kept no histories.
        """
        import pandas as pd

        if self.spec["histories"] != "all":
            raise StoreError(self.root, "kept no histories (histories = \"none\")",
                             "rerun with --histories all")
        ids = None if case_ids is None else {int(c) for c in _as_list(case_ids)}
        chunk = self.spec["chunk"]
        frames = []
        for i in self.chunks:
            if ids is not None and not any(i * chunk <= c < (i + 1) * chunk for c in ids):
                continue
            filters = None if ids is None else [("case_id", "in", sorted(ids))]
            frames.append(self._read("histories", i, columns=columns,
                                     filters=filters).to_pandas())
        if not frames:
            return pd.DataFrame(columns=columns or ["case_id", "k"])
        df = pd.concat(frames, ignore_index=True)
        if "case_id" in df and "k" in df:
            df = df.sort_values(["case_id", "k"], kind="stable").reset_index(drop=True)
        return df

    def to_xarray(self, histories: bool = False, variables=None):
        """The results as an :class:`xarray.Dataset` (docs/studies.md §6).

        Scalar case columns along ``case`` (index coordinate ``case_id``); the per-segment list
        columns along ``(case, segment)`` (others skipped: ``attrs["skipped_columns"]``); with
        ``histories=True`` every history column along ``(case, k)``. A grid campaign has the
        grid's dimensions ``(axis names..., draw)`` instead of ``case``, so a rate map is
        ``ds.converged.mean("draw")``. See :mod:`campaigns.results.labelled`.

        Parameters
        ----------
        histories : bool
            Add the per-step histories (BadInput for a campaign that kept none).
        variables : list of str, optional
            Only these case and history columns [default all].
        """
        return campaign_dataset(self, histories=histories, variables=variables)

    def _read(self, kind: str, index: int, **kw):
        """One chunk file as a pyarrow Table, page checksums verified; a damaged file is a
        StoreError naming it (resume reruns it)."""
        path = self.store.chunk_path(kind, index)
        try:
            return read_parquet_verified(path, **kw)
        except Exception as exc:  # noqa: BLE001 - any failure to read means a damaged chunk
            raise StoreError(path, f"unreadable {kind} file ({type(exc).__name__}: {exc})",
                             "run `sfrj campaign resume DIR` to rerun it") from None

    def summary(self) -> dict:
        """``campaign, cases, converged, rate, ci95, feasible_cases, rate_feasible,
        settle_step_median`` (plus ``ci95_feasible, statuses, complete, convergence``)."""
        out = summarize(self.cases, self.spec["name"])
        out["complete"] = self.complete
        out["cases_planned"] = self.spec["cases"]
        out["convergence"] = self.manifest.get("convergence")
        if "stopped" in self.manifest:   # adaptive stopping (docs/studies.md §5)
            out["stopped"] = self.manifest["stopped"]
        return out

    def sensitivity(self, output: str, method: str | None = None, inputs=None, seed: int = 0):
        """Global sensitivity of case column ``output`` to the inputs (docs/studies.md §4):
        :func:`campaigns.results.indices.sensitivity` on this campaign."""
        return sensitivity(self, output, method=method, inputs=inputs, seed=seed)

    def sql(self, query: str):
        """Run read-only DuckDB SQL over the campaign's Parquet; tables ``cases`` and
        ``histories`` (docs/studies.md §7).

        Returns a pandas DataFrame.

        Raises
        ------
        BadInput
            (field ``query``) for anything but SELECT statements (COPY, EXPORT, ATTACH, INSTALL,
            LOAD, SET/RESET, CREATE, ...), and for a SELECT that reaches for a file (read_csv,
            read_parquet, glob, a quoted path or URL): nothing is read beyond the campaign's own
            files and nothing is written.
        duckdb.Error
            for other SQL errors (syntax, unknown column).
        """
        import duckdb

        con = self.connect()
        try:
            select_only(con, query, "query", SQL_ALLOWED)
            try:
                return con.execute(query).df()
            except duckdb.PermissionException as exc:
                raise BadInput("query", query,
                               f"{SQL_ALLOWED} ({_first_line(exc)})") from None
        finally:
            con.close()

    def connect(self):
        """A read-only DuckDB connection with tables ``cases`` (and ``histories`` when kept).

        The tables are the campaign's chunk files registered as Arrow datasets (pyarrow reads
        them); the connection itself has no file access at all (``enable_external_access =
        false``, set when it opens and locked with ``lock_configuration = true``): COPY, EXPORT,
        ATTACH, INSTALL/LOAD, read_csv/read_parquet/glob of any path and SET/RESET are refused by
        DuckDB (docs/studies.md §7). In-memory tables and macros it creates vanish with it.
        """
        import tempfile
        import uuid

        import duckdb

        # spills of large sorts/joins (DuckDB's own temporary files, removed on close) go to a
        # private folder under the system temp dir, never the campaign folder or the cwd
        spill = Path(tempfile.gettempdir()) / f"sfrj-duckdb-{uuid.uuid4().hex}"
        con = duckdb.connect(config={"enable_external_access": False,
                                     "lock_configuration": True,
                                     "temp_directory": str(spill)})
        for kind in ("cases", "histories"):
            if kind == "histories" and self.spec["histories"] != "all":
                continue
            files = [str(self.store.chunk_path(kind, i)) for i in self.chunks]
            if files:
                con.register(kind, _dataset(files))
        return con


#: what ``Campaign.sql`` and ``sfrj results sql`` accept (the ``allowed`` of their BadInput)
SQL_ALLOWED = ("SELECT statements over the tables cases and histories, read only (no COPY, EXPORT, "
               "ATTACH, INSTALL/LOAD, SET/RESET, CREATE/INSERT; no file or URL reads)")


def _first_line(exc) -> str:
    return str(exc).splitlines()[0]


def select_only(con, query: str, field: str, allowed: str, *, value=None,
                single: bool = False) -> None:
    """Refuse ``query`` (BadInput ``field``, ``value`` [default ``query``]) unless it parses as
    SELECT statements only (exactly one with ``single``).

    SELECT covers ``WITH``, ``FROM ...``, ``VALUES``, ``DESCRIBE``, ``SHOW``, ``SUMMARIZE``,
    ``PIVOT ... IN (...)`` and set operations; everything else (COPY, EXPORT, ATTACH/DETACH,
    INSTALL/LOAD, SET/RESET, PRAGMA, CREATE/INSERT/UPDATE/DROP, PREPARE/EXECUTE, transactions,
    EXPLAIN, a PIVOT without an ``IN`` list, which creates a type first) is refused before
    anything runs. A parse error is left to the caller's execute, which reports it as before.
    """
    import duckdb

    value = query if value is None else value
    try:
        kinds = [st.type for st in con.extract_statements(query)]
    except duckdb.ParserException:
        return
    except ValueError:  # a statement type this duckdb's Python enum does not name
        raise BadInput(field, value, allowed) from None
    for kind in kinds:
        if kind != duckdb.StatementType.SELECT:
            raise BadInput(field, value, f"{allowed}; got {kind.name}")
    if not kinds or (single and len(kinds) > 1):
        raise BadInput(field, value, f"{allowed}; got {len(kinds)} statements")


def _dataset(files: list[str]):
    """The chunk files as one pyarrow dataset, their schemas unified (a column that is all null
    in one chunk takes its type from the others); DuckDB scans it lazily (projection and filter
    pushdown) without file access of its own."""
    import pyarrow as pa
    import pyarrow.dataset as ds
    import pyarrow.parquet as pq

    try:
        schema = pa.unify_schemas([pq.read_schema(f) for f in files], promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        schema = None  # incompatible chunks: the first file's schema, as read_parquet did
    return ds.dataset(files, schema=schema, format="parquet")


def _as_list(x):
    if isinstance(x, int | str):
        return [x]
    return list(x)

