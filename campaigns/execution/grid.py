"""Grid campaigns: a Cartesian product of spec fields, crossed with random draws per cell
(docs/studies.md §1).

A resolved grid spec (``spec["grid"] = {"axes": [{"key", "name", "values"}, ...], "draws": D}``,
:func:`campaigns.specs.spec.resolve`) has ``cells x D`` cases: case ``cell * D + draw``, the cell index
in C order over the axes (the last fastest). Cell ``c`` is the campaign
:func:`campaigns.specs.spec.cell_spec` (the spec with the cell's values set and ``cases = D``), and the
grid's draw ``i`` of that cell is that campaign's case ``i``: the same sampled inputs (every
stream keyed by (seed, draw)) and the same excitation and sensor noise (keyed by (seed, draw) in
the engine). So every cell sees the same random inputs (common random numbers), and a cell equals
its own campaign bitwise (tests/test_grid.py).

A chunk is a range of case ids as for any campaign (resume works per chunk). Its cells are
grouped by their static configuration (:func:`static_key`: controller, effect switches,
controller options, steps, ...), and each group runs in batches of one size per campaign
(:func:`batch_size`: a cell's draws), the last padded. Cells that differ only in batched values
(plant parameters, DMAC hyperparameters, effect magnitudes) share a group; cells whose groups
differ only in what the compiled program takes as data (effect switches, delays, a PI's
``gain_scale``: ``campaigns.execution.engine.program``) share its program.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .. import specs as specmod
from ..specs import engine_columns
from .pipeline import case_table, run_table

#: resolved-spec keys that do not change the compiled batch (they are per-case columns, or
#: bookkeeping)
_BATCHED_KEYS = ("params", "cases", "name", "description", "chunk", "commands", "grid")


def static_key(cell: dict) -> str:
    """What must be equal for two cells to share one compiled batch: the resolved cell spec
    without its batched parts (and the command rule, which decides how commands are made)."""
    static = {k: v for k, v in cell.items() if k not in _BATCHED_KEYS}
    static["commands_rule"] = cell["commands"]["rule"]
    # which effect magnitudes exist decides the engine's columns
    static["effect_params"] = specmod.active_effect_params(cell)
    return specmod.canonical_json(static)


def coordinates(spec: dict, case_ids) -> pd.DataFrame:
    """``cell``, ``draw`` and one column per axis (its ``name``) for ``case_ids``."""
    g = spec["grid"]
    ids = np.asarray(case_ids, dtype=np.int64)
    cell, draw = ids // g["draws"], ids % g["draws"]
    shape = [len(a["values"]) for a in g["axes"]]
    idx = np.unravel_index(cell, shape)
    cols = {"case_id": ids, "cell": cell, "draw": draw}
    for axis, j in zip(g["axes"], idx, strict=True):
        cols[axis["name"]] = [axis["values"][int(x)] for x in j]
    return pd.DataFrame(cols)


def batch_size(spec: dict) -> int:
    """The one batch shape of a grid campaign: a cell's draws (or the chunk, when smaller). A
    chunk's group of rows runs in batches of this many, the last padded, so that every batch
    of the campaign (and of every grid with as many draws: the adaptation study's sweeps)
    reuses one compiled program per controller structure."""
    return min(spec["chunk"], spec["cases"], spec["grid"]["draws"])


def compute_grid_chunk(spec: dict, index: int, pad: bool = True):
    """Sample, simulate and analyze chunk ``index`` of a grid campaign: ``(index, cases,
    histories | None)``, as :func:`campaigns.execution.runner.compute_chunk`."""
    ids = np.asarray(spec.chunk_case_ids(index), dtype=np.int64)
    full = min(spec["chunk"], spec["cases"])
    coords = coordinates(spec, ids)
    groups: dict[str, list[tuple[dict, pd.DataFrame]]] = {}
    for cell in np.unique(coords["cell"].to_numpy()):
        cs = specmod.cell_spec(spec, int(cell))
        sel = coords[coords["cell"] == cell]
        draws = sel["draw"].to_numpy()
        rows = case_table(cs, draws, size=full)[list(engine_columns(cs))].copy()
        rows["case_id"] = sel["case_id"].to_numpy()
        rows["draw"] = draws
        groups.setdefault(static_key(cs), []).append((cs, rows))
    keep = spec["histories"] == "all"
    size = batch_size(spec)
    case_parts, hist_parts = [], []
    for members in groups.values():
        cs = members[0][0]
        group = pd.concat([r for _, r in members], ignore_index=True)
        for lo in range(0, len(group), size):
            rows = group.iloc[lo:lo + size].reset_index(drop=True)
            cases, hist = run_table(cs, rows, size=size if pad else None,
                                    spare_from=spec["cases"], keep_histories=keep)
            case_parts.append(cases)
            if hist is not None:
                hist_parts.append(hist)
    out = pd.concat(case_parts, ignore_index=True).sort_values("case_id", kind="stable")
    out = out.reset_index(drop=True)
    if not np.array_equal(out["case_id"].to_numpy(), ids):
        raise RuntimeError(f"grid chunk {index}: the engine returned other case ids")
    for col in coords.columns:  # the grid's coordinates (a params axis: its own column)
        if col not in out.columns:
            out[col] = coords[col].to_numpy()
    hist = None
    if keep and hist_parts:
        hist = pd.concat(hist_parts, ignore_index=True).sort_values(
            ["case_id", "k"], kind="stable", ignore_index=True)
    return index, out, hist
