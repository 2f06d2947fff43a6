"""Labelled (xarray) results of a campaign (docs/studies.md §6).

:func:`campaign_dataset` (``Campaign.to_xarray``) turns the case table, and optionally the
per-step histories, into one :class:`xarray.Dataset`:

- the case table's scalar columns are variables along the dimension ``case``, whose index
  coordinate ``case_id`` holds the case ids (``ds.sel(case_id=3)``);
- its list-valued columns (``commands_N``, ``segment_steps``, ``segment_converged``,
  ``segment_settle_steps``, ``command_fractions``) are variables along ``(case, segment)`` when
  every case holds exactly one entry per command segment of the spec; a column of another length
  (``segment_*`` of a ``stop_at_burnout`` case that burned out before its last segment) is
  skipped, and named in ``ds.attrs["skipped_columns"]``;
- with ``histories=True``, every per-step history column is a variable along ``(case, k)``
  (``k`` the step); a history column whose name is also a case column (``altitude_m`` with a
  trajectory) is named ``<name>_k``;
- for a grid campaign (``spec["grid"]``: ``axes`` and ``draws``; case id ``cell * draws +
  draw``, the cell index in C order over the axes), ``case`` is replaced by the grid's
  dimensions ``(axis names..., draw)``, each axis' values its coordinate: a rate map is
  ``ds.converged.mean("draw")``. ``case_id`` and ``cell`` become (non-index) coordinates; the
  case table's ``cell``, ``draw`` and axis columns become the dimensions' coordinates (checked
  against the spec's values).

Where cases are missing (an incomplete campaign), a grid's missing cells are NaN (integer and
boolean variables then become float64) or ``""`` (strings); a complete campaign keeps every
dtype and every value exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..core.errors import BadInput

#: the history columns that index the long format (never variables)
HISTORY_INDEX = ("case_id", "k")


def grid_axes(spec: dict) -> list[dict] | None:
    """The grid axes of a resolved spec (``spec["grid"]["axes"]``), None if it has no grid."""
    grid = spec.get("grid") if isinstance(spec, dict) else None
    if not grid:
        return None
    return list(grid["axes"])


def _is_list(v) -> bool:
    return isinstance(v, list | tuple | np.ndarray)


def list_columns(cases: pd.DataFrame) -> list[str]:
    """The case table's list-valued columns (``commands_N``, ``segment_steps``, ...)."""
    out = []
    for col in cases.columns:
        s = cases[col]
        if s.dtype == object and len(s) and any(_is_list(v) for v in s):
            out.append(col)
    return out


def scalar_columns(cases: pd.DataFrame) -> list[str]:
    """The case table's scalar columns (what ``--by`` may group by)."""
    lists = set(list_columns(cases))
    return [c for c in cases.columns if c not in lists]


def _column_values(s: pd.Series) -> np.ndarray:
    """A scalar column as a NumPy array: numbers and booleans as they are, strings as ``<U``."""
    if pd.api.types.is_bool_dtype(s.dtype) or pd.api.types.is_numeric_dtype(s.dtype):
        return s.to_numpy()
    values = s.tolist()
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=str)
    return s.to_numpy(dtype=object)


def _fill_value(dtype: np.dtype):
    """(dtype, fill) of an array with holes: NaN (ints and bools promoted to float64), "" for
    strings, None for objects."""
    if dtype.kind == "f" or dtype.kind == "c":
        return dtype, math.nan
    if dtype.kind in "iub":
        return np.dtype(np.float64), math.nan
    if dtype.kind == "U":
        return dtype, ""
    return np.dtype(object), None


def _place(values: np.ndarray, index: tuple, shape: tuple, complete: bool) -> np.ndarray:
    """``values`` (one per row, maybe with trailing dims) scattered to ``out[index]`` of an
    array of ``shape`` + the trailing dims; holes (``complete`` False) filled per
    :func:`_fill_value`."""
    full = tuple(shape) + values.shape[1:]
    if complete:
        out = np.empty(full, dtype=values.dtype)
    else:
        dtype, fill = _fill_value(values.dtype)
        out = np.full(full, fill, dtype=dtype)
    out[index] = values
    return out


def _check_variables(variables, available: list[str]) -> list[str] | None:
    if variables is None:
        return None
    names = [variables] if isinstance(variables, str) else list(variables)
    for name in names:
        if name not in available:
            raise BadInput("variables", name, "case or history columns: " + ", ".join(available))
    return names


def _grid_layout(cases: pd.DataFrame, spec: dict):
    """Dims, shape, per-row index tuple, coordinates and the columns the dims replace, of a grid
    campaign's case table; the table is checked against the spec (``cell``, ``draw``,
    ``case_id = cell * draws + draw`` and the axis columns)."""
    axes = grid_axes(spec)
    draws = int(spec["grid"]["draws"])
    names = [a["name"] for a in axes]
    shape = tuple(len(a["values"]) for a in axes)
    n_cells = int(np.prod(shape, dtype=np.int64))
    for col in ("cell", "draw", *names):
        if col not in cases:
            raise BadInput("cases", col, "a grid case table with columns cell, draw and one per "
                           "axis (" + ", ".join(names) + ")")
    cell = cases["cell"].to_numpy(np.int64)
    draw = cases["draw"].to_numpy(np.int64)
    ids = cases["case_id"].to_numpy(np.int64)
    if np.any((cell < 0) | (cell >= n_cells)) or np.any((draw < 0) | (draw >= draws)):
        raise BadInput("cases", "cell/draw", f"cell in [0, {n_cells}), draw in [0, {draws})")
    if not np.array_equal(ids, cell * draws + draw):
        raise BadInput("cases", "case_id", "cell * draws + draw (the grid's case ids)")
    pos = np.unravel_index(cell, shape)  # C order: the last axis fastest
    coords = {}
    for a, name, p in zip(axes, names, pos, strict=True):
        vals = np.asarray(a["values"])
        got = _column_values(cases[name])
        if not np.array_equal(got, vals[p]):
            raise BadInput(f"cases.{name}", "values", f"the grid axis' values {a['values']} "
                           "at each row's cell")
        coords[name] = (name, vals, {"key": a.get("key", name)})
    coords["draw"] = ("draw", np.arange(draws, dtype=np.int64))
    dims = (*names, "draw")
    full = shape + (draws,)
    index = (*pos, draw)
    replaced = {"cell", "draw", *names}
    extra = {"cell": (tuple(names), np.arange(n_cells, dtype=np.int64).reshape(shape))}
    return dims, full, index, coords, extra, replaced


def cases_dataset(cases: pd.DataFrame, spec: dict, *, variables=None, histories=None,
                  attrs: dict | None = None):
    """An :class:`xarray.Dataset` of a case table (and its histories), labelled as the module
    docstring says.

    Parameters
    ----------
    cases : DataFrame
        The case table (``Campaign.cases``), one row per case, with ``case_id``.
    spec : dict
        The resolved spec (its ``commands.segment_steps`` and, for a grid, ``grid``).
    variables : list of str, optional
        Keep only these case / history columns [default all].
    histories : DataFrame, optional
        The long-format histories of these cases (``Campaign.histories()``), with ``case_id``
        and ``k``; None: no ``k`` dimension.
    attrs : dict, optional
        Dataset attributes.

    Returns
    -------
    xarray.Dataset
    """
    import xarray as xr

    if "case_id" not in cases:
        raise BadInput("cases", "case_id", "a case table with a case_id column")
    cases = cases.sort_values("case_id", kind="stable").reset_index(drop=True)
    ids = cases["case_id"].to_numpy(np.int64)
    if len(np.unique(ids)) != len(ids):
        raise BadInput("cases", "case_id", "each case id once")
    lists = list_columns(cases)
    hist_cols = [] if histories is None else [c for c in histories.columns
                                              if c not in HISTORY_INDEX]
    keep = _check_variables(variables, list(cases.columns) + [c for c in hist_cols
                                                             if c not in cases.columns])
    if keep is not None:
        hist_cols = [c for c in hist_cols if c in keep]

    if grid_axes(spec):
        dims, shape, index, coords, extra, replaced = _grid_layout(cases, spec)
        complete = len(ids) == int(np.prod(shape))
        coords["case_id"] = (dims, _place(ids, index, shape, complete))
        coords.update(extra)
    else:
        dims, shape, index, replaced = ("case",), (len(ids),), (np.arange(len(ids)),), set()
        complete = True
        coords = {"case_id": ("case", ids)}
    replaced |= {"case_id"}

    data = {}
    n_seg = len(spec.get("commands", {}).get("segment_steps", []))
    skipped = []
    for col in cases.columns:
        if col in replaced or (keep is not None and col not in keep):
            continue
        if col in lists:
            lengths = {len(v) if _is_list(v) else -1 for v in cases[col]}
            if lengths != {n_seg}:
                skipped.append(col)
                continue
            values = np.stack([np.asarray(v) for v in cases[col]])
            data[col] = ((*dims, "segment"), _place(values, index, shape, complete))
        else:
            data[col] = (dims, _place(_column_values(cases[col]), index, shape, complete))

    if histories is not None and hist_cols:
        h = histories.sort_values(list(HISTORY_INDEX), kind="stable")
        hk = h["k"].to_numpy(np.int64)
        row = np.searchsorted(ids, h["case_id"].to_numpy(np.int64))
        if np.any(row >= len(ids)) or not np.array_equal(ids[np.minimum(row, len(ids) - 1)],
                                                         h["case_id"].to_numpy(np.int64)):
            raise BadInput("histories", "case_id", "the case ids of the case table")
        n_k = int(hk.max()) + 1 if len(hk) else 0
        hcomplete = complete and len(h) == len(ids) * n_k
        hindex = tuple(np.asarray(ix)[row] for ix in index) + (hk,)
        for col in hist_cols:
            name = f"{col}_k" if col in cases.columns else col
            data[name] = ((*dims, "k"), _place(_column_values(h[col]), hindex, shape + (n_k,),
                                               hcomplete))
        coords["k"] = ("k", np.arange(n_k, dtype=np.int64))

    ds = xr.Dataset(data, coords=coords, attrs=dict(attrs or {}))
    if not grid_axes(spec):
        ds = ds.set_xindex("case_id")
    if "segment" in ds.dims:
        ds = ds.assign_coords(segment=np.arange(ds.sizes["segment"], dtype=np.int64))
    ds.attrs["skipped_columns"] = ", ".join(skipped)
    ds.attrs["complete"] = int(complete)
    return ds


def campaign_dataset(c, histories: bool = False, variables=None):
    """``Campaign.to_xarray``: :func:`cases_dataset` of campaign ``c`` (its histories read with
    only the columns asked for).

    Raises
    ------
    BadInput
        ``histories=True`` for a campaign that kept none; a name in ``variables`` that is no
        case or history column; a campaign without a finished chunk.
    """
    cases = c.cases
    if cases.empty:
        raise BadInput("DIR", str(c.root), "a campaign with at least one finished chunk")
    hist = None
    if histories:
        if c.spec["histories"] != "all":
            raise BadInput("histories", True, "False for a campaign that kept no histories "
                           "(histories = \"none\"; rerun with --histories all)")
        import pyarrow.parquet as pq

        first = c.store.chunk_path("histories", c.chunks[0])
        available = [n for n in pq.read_schema(first).names if n not in HISTORY_INDEX]
        names = _check_variables(variables, list(cases.columns)
                                 + [n for n in available if n not in cases.columns])
        cols = available if names is None else [n for n in available if n in names]
        if cols:
            hist = c.histories(columns=[*HISTORY_INDEX, *cols])
    attrs = {"campaign": c.spec["name"], "spec_hash": c.manifest.get("spec_hash", "")}
    ds = cases_dataset(cases, c.spec, variables=variables, histories=hist, attrs=attrs)
    ds.attrs["complete"] = int(bool(c.complete) and bool(ds.attrs["complete"]))
    return ds
