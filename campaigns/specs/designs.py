"""The study-design keys of a spec, validated (docs/studies.md §2-§3): ``sampling`` with its
``qmc_replicates`` or the derived ``saltelli`` record, ``[correlation]`` and an explicit ``design``
file (read here, resolved to ``{path, sha256, columns}``). What the designs draw is
:mod:`campaigns.sampling.designs`.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..core import BadInput, in_range, interval
from .fields import EFFECT_PARAMS, PARAMS, active_effect_params, random_params

SAMPLINGS = ("random", "sobol", "lhs", "saltelli")
#: the randomized QMC designs (replicated scramblings)
QMC = ("sobol", "lhs")
QMC_REPLICATES = 10
#: the spec keys this module reads (absent: the plain random sampling of campaigns.sampling)
SPEC_KEYS = frozenset(("sampling", "correlation", "design"))
DESIGN_SUFFIXES = (".parquet", ".csv")


# ----------------------------------------------------------------------------- helpers


def sampling_of(spec: dict) -> str:
    """The spec's ``sampling`` (``"random"`` when absent)."""
    return spec.get("sampling", "random")


def replicate_sizes(cases: int, replicates: int) -> list[int]:
    """Cases per QMC replicate: ``cases // R``, the first ``cases % R`` one more."""
    q, r = divmod(int(cases), int(replicates))
    return [q + (1 if i < r else 0) for i in range(int(replicates))]


def _cholesky(matrix) -> np.ndarray:
    return np.linalg.cholesky(np.asarray(matrix, dtype=float))


# ----------------------------------------------------------------------------- designs


# ----------------------------------------------------------------------------- explicit designs


def file_sha256(path) -> str:
    """sha256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_design(path) -> tuple[dict[str, np.ndarray], str]:
    """Read an explicit design (``.parquet`` or ``.csv``): ``({column: float values}, sha256)``.

    Raises BadInput on ``design`` for a missing, unreadable or empty file and on
    ``design.<column>`` for a column that is not numeric."""
    import pandas as pd

    p = Path(path)
    allowed = "a readable .parquet or .csv file, one row per case, columns named after params"
    if p.suffix.lower() not in DESIGN_SUFFIXES:
        raise BadInput("design", str(p), allowed)
    if not p.is_file():
        raise BadInput("design", str(p), allowed + " (no such file)")
    try:
        sha = file_sha256(p)
        df = pd.read_parquet(p) if p.suffix.lower() == ".parquet" else pd.read_csv(p)
    except Exception as exc:  # noqa: BLE001 - any failure to read is bad input
        raise BadInput("design", str(p), f"{allowed} ({type(exc).__name__}: "
                       f"{' '.join(str(exc).split())[:200]})") from None
    if len(df) == 0 or len(df.columns) == 0:
        raise BadInput("design", str(p), allowed + " (it has no rows or no columns)")
    cols = {}
    for col in df.columns:
        try:
            cols[str(col)] = df[col].to_numpy(dtype=float)
        except (TypeError, ValueError):
            raise BadInput(f"design.{col}", "<column>", "numbers (one per case)") from None
    return cols, sha


# ----------------------------------------------------------------------------- validation


def _group_refused(spec: dict, names, why: str) -> None:
    for name in names:
        dist = spec["params"][name]
        if "group" in dist:
            raise BadInput(f"params.{name}.group", dist["group"], f"absent {why}")


def resolve_sampling(raw: dict, spec: dict) -> None:
    """``sampling``, ``qmc_replicates`` and the derived ``saltelli`` record into ``spec``
    (each only where given, or where its sampling needs it)."""
    if "sampling" not in raw:
        for key in ("qmc_replicates", "saltelli"):
            if key in raw:
                raise BadInput(key, raw[key], 'only with sampling = "sobol" or "lhs"'
                               if key == "qmc_replicates" else 'only with sampling = "saltelli"')
        return
    mode = raw["sampling"]  # a SAMPLINGS name (campaigns.specs.model checked it)
    spec["sampling"] = mode
    if mode == "random":
        for key in ("qmc_replicates", "saltelli"):
            if key in raw:
                raise BadInput(key, raw[key], f'not with sampling = "{mode}"')
        return
    names = random_params(spec)
    if not names:
        raise BadInput("sampling", mode, '"random", or a spec with at least one random '
                       "parameter (a params law that is not constant)")
    _group_refused(spec, names, f'under sampling = "{mode}" (a design row is one case)')
    if mode in QMC:
        if "saltelli" in raw:
            raise BadInput("saltelli", raw["saltelli"], 'only with sampling = "saltelli"')
        r = int(raw.get("qmc_replicates", QMC_REPLICATES))
        if r > spec["cases"]:
            raise BadInput("qmc_replicates", r, f"an integer in [2, cases = {spec['cases']}]"
                           " (each replicate holds at least one case)")
        spec["qmc_replicates"] = r
        return
    # saltelli
    if "qmc_replicates" in raw:
        raise BadInput("qmc_replicates", raw["qmc_replicates"],
                       'only with sampling = "sobol" or "lhs"')
    d = len(names)
    n, rem = divmod(spec["cases"], d + 2)
    if rem or n < 2 or n & (n - 1):
        nearby = [k * (d + 2) for k in (2 ** e for e in range(1, 40))]
        below = [c for c in nearby if c < spec["cases"]][-2:]
        above = [c for c in nearby if c > spec["cases"]][:2]
        raise BadInput("cases", spec["cases"],
                       f"N * (D + 2) = N * {d + 2} with N a power of two >= 2 (D = {d} random "
                       f"parameters: {', '.join(names)}); nearby: "
                       + ", ".join(str(c) for c in below + above))
    if "sweep" in spec:
        raise BadInput("sweep", "<table>", 'absent under sampling = "saltelli" (a sweep would '
                       "overwrite the design's columns)")
    record = {"N": n, "names": names, "calc_second_order": False}
    if "saltelli" in raw and raw["saltelli"] != record:
        raise BadInput("saltelli", raw["saltelli"], f"{record} (derived from the spec: leave it "
                       "out)")
    spec["saltelli"] = record


def resolve_correlation(raw: dict, spec: dict) -> None:
    """``[correlation]`` (``params``, ``matrix``) into ``spec`` where given."""
    if "correlation" not in raw:
        return
    corr = dict(raw["correlation"])  # its keys and types: campaigns.specs.model.Correlation
    if sampling_of(spec) == "saltelli":
        raise BadInput("correlation", "<table>", 'absent under sampling = "saltelli" (Sobol\' '
                       "indices of independent inputs)")
    names = random_params(spec)
    allowed = "the random parameters: " + (", ".join(names) if names else "(none in this spec)")
    if "params" not in corr:
        raise BadInput("correlation.params", None, f"a list of at least 2 of {allowed}")
    params = list(corr["params"])
    if len(params) < 2:
        raise BadInput("correlation.params", params, f"a list of at least 2 of {allowed}")
    for i, p in enumerate(params):
        if not isinstance(p, str) or p not in names:
            raise BadInput(f"correlation.params[{i}]", p, f"one of {allowed}")
        if p in params[:i]:
            raise BadInput(f"correlation.params[{i}]", p, "each parameter once")
    _group_refused(spec, params, "for a parameter in [correlation]")
    k = len(params)
    field = "correlation.matrix"
    shape = f"a symmetric {k} x {k} correlation matrix (unit diagonal, positive definite)"
    if "matrix" not in corr:
        raise BadInput(field, None, shape)
    rows = [list(r) for r in corr["matrix"]]
    if len(rows) != k or any(not isinstance(r, list) or len(r) != k for r in rows):
        raise BadInput(field, rows, shape + f" ({k} rows of {k} numbers)")
    m = [[float(x) for x in r] for r in rows]
    for i in range(k):
        if m[i][i] != 1.0:
            raise BadInput(f"{field}[{i}][{i}]", m[i][i], "1 (a unit diagonal)")
        for j in range(k):
            if not -1.0 <= m[i][j] <= 1.0:
                raise BadInput(f"{field}[{i}][{j}]", m[i][j], "[-1, 1]")
            if m[i][j] != m[j][i]:
                raise BadInput(f"{field}[{i}][{j}]", m[i][j], f"= {field}[{j}][{i}] = "
                               f"{m[j][i]:g} (symmetric)")
    try:
        _cholesky(m)
    except np.linalg.LinAlgError:
        raise BadInput(field, m, shape + " (this one is not positive definite)") from None
    spec["correlation"] = {"params": list(params), "matrix": m}


def resolve_design(raw: dict, spec: dict) -> None:
    """``design`` (a path, or the resolved ``{path, sha256, columns}``) into ``spec`` where
    given: the file's absolute path, sha256 and columns; ``cases`` set to its rows."""
    if "design" not in raw:
        return
    value = raw["design"]
    keys = ("path", "sha256", "columns")
    if isinstance(value, dict):
        extra = sorted(set(value) - set(keys))
        if extra:
            raise BadInput(f"design.{extra[0]}", value[extra[0]], "one of the keys "
                           + ", ".join(keys))
        path = value.get("path")
    else:
        path = value
    if not isinstance(path, str) or not path:
        raise BadInput("design", path, "the path of a .parquet or .csv file (one row per case)")
    p = Path(path).expanduser()
    p = (p if p.is_absolute() else Path.cwd() / p).resolve()
    cols, sha = read_design(p)
    allowed_cols = [*PARAMS, *active_effect_params(spec)]
    rows = len(next(iter(cols.values())))
    for col, x in cols.items():
        if col not in allowed_cols:
            raise BadInput(f"design.{col}", "<column>", "a column named after a parameter: "
                           + ", ".join(allowed_cols))
        if col in (spec.get("sweep") or {}):
            raise BadInput(f"design.{col}", "<column>", f"a parameter not swept (sweep.{col})")
        _, lo, hi, lo_open, unit = PARAMS[col] if col in PARAMS else EFFECT_PARAMS[col][:5]
        bad = ~in_range(x, lo, hi, lo_open)
        if bad.any():
            i = int(np.argmax(bad))
            raise BadInput(f"design.{col}", f"{float(x[i])!r} in row {i}",
                           interval(lo, hi, lo_open, unit))
    out = {"path": str(p), "sha256": sha, "columns": list(cols)}
    if isinstance(value, dict):
        for k in ("sha256", "columns"):
            if k in value and value[k] != out[k]:
                raise BadInput(f"design.{k}", value[k], f"{out[k]} (the file's now: it "
                               "changed since the spec was resolved)")
    if "cases" in raw and raw["cases"] != rows:
        raise BadInput("cases", raw["cases"], f"{rows} (the rows of design {p}), or leave it out")
    spec["cases"] = rows
    spec["design"] = out


def resolve_designs(raw: dict, spec: dict) -> None:
    """Validate the keys of docs/studies.md §2-§3 from ``raw`` into the resolved ``spec``
    (called by :func:`campaigns.specs.spec.resolve` once ``params``, ``cases`` and ``sweep`` are
    resolved): ``design`` first (it fixes ``cases``), then ``sampling`` (and its
    ``qmc_replicates`` / ``saltelli``), then ``[correlation]``."""
    if "design" in raw and raw.get("sampling") == "saltelli":
        raise BadInput("design", "<path>", 'absent under sampling = "saltelli" (the rows are '
                       "SALib's design)")
    resolve_design(raw, spec)
    resolve_sampling(raw, spec)
    resolve_correlation(raw, spec)


# ----------------------------------------------------------------------------- intervals


