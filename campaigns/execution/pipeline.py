"""The one pipeline (docs/architecture.md §1): a resolved spec and case ids (or an explicit case
table) in, analysed case rows and histories out: draw, pad to the batch shape, run the engine,
unpad, analyse.

Every path that simulates cases goes through here: the runner's chunks
(:func:`campaigns.execution.runner.compute_chunk`), a grid's cells (:mod:`campaigns.execution.grid`),
``sfrj tune``'s evaluations (:mod:`campaigns.studies.tuner`), and, through the runner, every
batch of ``sfrj reliability`` and of the studies.

- :func:`case_table` draws the engine's input rows of some case ids (``campaigns.sampling``),
  the ``reachable-uniform`` commands from the reachable range at the padded batch shape.
- :func:`run_table` pads a case table to the batch shape (repeating its last row under spare
  case ids from ``spare_from`` up: never a real case, so nothing is duplicated), runs it through
  :func:`campaigns.execution.engine.run_chunk`, drops the padding and analyses the rows
  (:func:`analyze_result`, campaigns.results.analysis).
- :func:`run_cases` is the two for case ids, checking that the engine returned them in order.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..results.analysis import analyze_chunk
from ..sampling.cases import sample_cases
from ..specs import engine_columns
from . import engine


def reachable_fn(spec: dict, size: int):
    """``engine.reachable_range`` for the ``reachable-uniform`` rule, throughout the run of
    ``spec``, its altitudes padded to ``size`` (one compiled shape per campaign)."""

    def reachable(alt, **kw):
        alt = np.asarray(alt, float)
        n, n_pad = len(alt), max(size - len(alt), 0)
        kw["duration_s"] = spec["steps"] * spec["dt_s"]   # reachable throughout this run
        kw["equilibrium"] = engine.spec_equilibrium(spec)  # the spec's own table, if it has one
        lo, hi = engine.reachable_range(np.pad(alt, (0, n_pad), mode="edge") if n_pad else alt,
                                        **kw)
        return np.asarray(lo)[:n], np.asarray(hi)[:n]

    return reachable


def analyze_result(spec: dict, cases, res, n: int):
    """The convergence columns and metrics (campaigns.results.analysis) of the first ``n`` rows
    of the engine's result ``res`` for ``cases``, by ``spec``'s convergence rule."""
    c = spec["convergence"]
    return analyze_chunk(cases, np.asarray(res.thrust)[:n], np.asarray(res.command)[:n],
                         tol=c["tol"], window=c["window"], stop_at_burnout=spec["stop_at_burnout"],
                         dt=float(spec["dt_s"]), r_0=res.r_0[:n],
                         rate_limited=None if res.rate_limited is None else res.rate_limited[:n])


def case_table(spec: dict, case_ids, *, size: int | None = None) -> pd.DataFrame:
    """Every input row of ``case_ids`` (:func:`campaigns.sampling.cases.sample_cases`: the engine's
    columns first, then the spec's own, e.g. a sweep's ``varied``); ``size`` is the batch shape
    the ``reachable-uniform`` rule's reachable range is computed at (default: the ids')."""
    ids = np.asarray(case_ids, dtype=np.int64)
    needs_reach = spec["commands"]["rule"] == "reachable-uniform"
    reach = reachable_fn(spec, len(ids) if size is None else size) if needs_reach else None
    return sample_cases(spec, ids, reachable=reach)


def run_table(spec: dict, table: pd.DataFrame, *, size: int | None = None,
              spare_from: int | None = None, keep_histories: bool = False, extra=None):
    """Run the engine's case ``table`` (its :func:`engine_columns` and any the engine ignores)
    padded to ``size`` rows, and analyse it: ``(cases, histories | None)`` of the table's rows
    only. ``spare_from``: the first spare case id of the padding (default ``spec["cases"]``);
    ``extra``: columns of the caller's own (a DataFrame of the table's rows) added to the cases
    before the analysis."""
    n = len(table)
    n_pad = max((size or n) - n, 0)
    spare = int(spec["cases"] if spare_from is None else spare_from)
    rows = table
    if n_pad:
        filler = rows.iloc[[n - 1] * n_pad].copy()
        # spare ids beyond the campaign: never a real case, so nothing is duplicated
        filler["case_id"] = spare + np.arange(n_pad, dtype=np.int64)
        rows = pd.concat([rows, filler], ignore_index=True)
    res = engine.run_chunk(spec, rows.reset_index(drop=True), keep_histories=keep_histories)
    cases = res.cases.iloc[:n].reset_index(drop=True)
    if extra is not None:
        for col in extra.columns:       # our own columns (sweep), which the engine never sees
            if col not in cases.columns:
                cases[col] = extra[col].to_numpy()
    cases = analyze_result(spec, cases, res, n)
    hist = None
    if keep_histories and res.histories is not None:
        h = res.histories
        hist = h[h["case_id"] < spare].reset_index(drop=True)
    return cases, hist


def run_cases(spec: dict, case_ids, *, size: int | None = None, keep_histories: bool = False,
              label: str = "cases"):
    """Draw, pad to ``size``, run, unpad and analyse ``case_ids`` of ``spec``: ``(cases,
    histories | None)``, the case rows in the order of ``case_ids`` (checked)."""
    ids = np.asarray(case_ids, dtype=np.int64)
    inputs = case_table(spec, ids, size=size)
    cases, hist = run_table(spec, inputs[list(engine_columns(spec))], size=size,
                            keep_histories=keep_histories, extra=inputs)
    got = cases["case_id"].to_numpy()
    if not np.array_equal(got, ids):
        raise RuntimeError(f"engine returned case ids {got[:5]}... for {label}, "
                           f"expected {ids[:5]}...")
    return cases, hist
