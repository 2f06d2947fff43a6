"""The notebook API: ``campaigns.run(name_or_spec, out=DIR, **overrides)`` and
``campaigns.load(DIR)`` (docs/contracts.md §3).

>>> import campaigns
>>> c = campaigns.run("step", out="results/step", steps=200)          # doctest: +SKIP
>>> c.summary()["rate"], c.cases[["case_id", "status"]]                # doctest: +SKIP
>>> c.sql("SELECT status, count(*) FROM cases GROUP BY status")       # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

from . import spec as specmod
from .errors import BadInput


def _flatten(overrides: dict, prefix: str = "") -> dict:
    """``{"convergence": {"window": 10}}`` -> ``{"convergence.window": 10}``; a dict given for
    ``params.NAME`` replaces that law whole."""
    out = {}
    for key, value in overrides.items():
        path = f"{prefix}{key}"
        whole = path.startswith("params.") and path.count(".") == 1
        if isinstance(value, dict) and not whole:
            out.update(_flatten(value, path + "."))
        else:
            out[path] = value
    return out


def resolve(name_or_spec, overrides: dict | None = None) -> dict:
    """The resolved spec of a built-in name, a TOML path or a (raw or resolved) spec dict, with
    overrides: keyword-style ``{"steps": 60, "convergence": {"window": 10}}`` or dotted keys
    ``{"params.alpha.std": 0.0}``."""
    flat = _flatten(overrides or {})
    if isinstance(name_or_spec, dict):
        return specmod.resolve(name_or_spec, flat)
    return specmod.load(name_or_spec, flat)


def run(name_or_spec, out=None, *, backend: str = "local", jobs: int | None = None,
        scheduler: str | None = None, progress: bool = True, **overrides) -> Campaign:
    """Run (or continue) a campaign and return its :class:`Campaign`.

    Parameters
    ----------
    name_or_spec : str, path or dict
        A built-in name (``step``, ``double-step``, ``sensitivity``, ``mc-alpha-eta``,
        ``mc-altitude-thrust``, ``mc-altitude-staircase``, ``full-burn``), a TOML spec file or
        a spec dict.
    out : path, optional
        Results directory [default ``results/<name>``]. An existing one holding the same spec
        is continued (its missing chunks run); another spec there is refused.
    backend, jobs, scheduler, progress
        See :func:`campaigns.runner.run_spec`.
    **overrides
        Spec fields, e.g. ``cases=6, steps=60, controller="pi",
        convergence={"window": 10}, params={"altitude_m": 25e3}``; dotted keys through
        ``**{"params.alpha.std": 0.0}``.
    """
    from .runner import run_spec

    spec = resolve(name_or_spec, overrides)
    out = Path(out) if out is not None else Path("results") / spec["name"]
    run_spec(spec, out, backend=backend, jobs=jobs, scheduler=scheduler, progress=progress)
    return load(out)


def resume(out, *, backend: str = "local", jobs: int | None = None,
           scheduler: str | None = None, progress: bool = True) -> Campaign:
    """Finish an interrupted campaign: run only its missing chunks.

    Refuses (StoreError) when the stored spec no longer resolves to the same spec (its hash) or
    the equilibrium table changed.
    """
    from .runner import run_spec
    from .store import Store, StoreError

    store = Store(out)
    manifest = store.read_manifest()
    stored = manifest.get("spec")
    if not isinstance(stored, dict):
        raise StoreError(store.manifest_path, "holds no spec")
    try:
        spec = specmod.resolve(stored)
    except BadInput as exc:
        raise StoreError(store.manifest_path, f"its spec no longer validates ({exc})",
                         "start a new campaign") from None
    if specmod.spec_hash(spec) != manifest.get("spec_hash"):
        raise StoreError(store.root, "the spec changed since the campaign started "
                         "(its hash differs from the manifest's)", "start a new campaign")
    run_spec(spec, out, backend=backend, jobs=jobs, scheduler=scheduler, progress=progress,
             resume_only=True)
    return load(out)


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
        Every chunk present.
    """

    def __init__(self, out):
        from .store import Store, StoreError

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
        self.complete = len(done) == specmod.n_chunks(self.spec)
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

        from .store import StoreError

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

    def _read(self, kind: str, index: int, **kw):
        """One chunk file as a pyarrow Table, page checksums verified; a damaged file is a
        StoreError naming it (resume reruns it)."""
        from .store import StoreError, read_parquet_verified

        path = self.store.chunk_path(kind, index)
        try:
            return read_parquet_verified(path, **kw)
        except Exception as exc:  # noqa: BLE001 - any failure to read means a damaged chunk
            raise StoreError(path, f"unreadable {kind} file ({type(exc).__name__}: {exc})",
                             "run `sfrj campaign resume DIR` to rerun it") from None

    def summary(self) -> dict:
        """``campaign, cases, converged, rate, ci95, feasible_cases, rate_feasible,
        settle_step_median`` (plus ``ci95_feasible, statuses, complete, convergence``)."""
        from .analysis import summarize

        out = summarize(self.cases, self.spec["name"])
        out["complete"] = self.complete
        out["cases_planned"] = self.spec["cases"]
        out["convergence"] = self.manifest.get("convergence")
        return out

    def sensitivity(self, output: str, method: str | None = None, inputs=None, seed: int = 0):
        """Global sensitivity of case column ``output`` to the inputs (docs/studies.md §4):
        :func:`campaigns.sensitivity.sensitivity` on this campaign."""
        from .sensitivity import sensitivity

        return sensitivity(self, output, method=method, inputs=inputs, seed=seed)

    def sql(self, query: str):
        """Run DuckDB SQL over the campaign's Parquet; tables ``cases`` and ``histories``.

        Returns a pandas DataFrame.
        """
        con = self.connect()
        try:
            return con.execute(query).df()
        finally:
            con.close()

    def connect(self):
        """A DuckDB connection with views ``cases`` (and ``histories`` when kept)."""
        import duckdb

        con = duckdb.connect()
        for kind in ("cases", "histories"):
            files = [str(self.store.chunk_path(kind, i)) for i in self.chunks]
            if kind == "histories" and self.spec["histories"] != "all":
                continue
            if files:
                lst = ", ".join("'" + f.replace("'", "''") + "'" for f in files)
                con.execute(f"CREATE VIEW {kind} AS SELECT * FROM read_parquet([{lst}])")
        return con


def _as_list(x):
    if isinstance(x, int | str):
        return [x]
    return list(x)
