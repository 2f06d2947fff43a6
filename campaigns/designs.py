"""Study designs of a campaign's random parameters (docs/studies.md §2, §3).

Beyond plain random sampling (each case from its own streams, :mod:`campaigns.sampling`) a spec
may ask for

``sampling = "sobol" | "lhs"``
    a randomized quasi-Monte Carlo design over the random parameters
    (:func:`campaigns.sampling.random_params`): ``qmc_replicates`` (R, default 10) independent
    scramblings of a scrambled Sobol' sequence (``scipy.stats.qmc.Sobol``, ``random_base2`` and
    a prefix) or of a Latin hypercube (``scipy.stats.qmc.LatinHypercube``); replicate r is a
    contiguous block of case ids (the first ``cases % R`` blocks one case longer), its scrambling
    seeded from ``SeedSequence([seed, r, DESIGN_STREAM])``. Each column of the unit design goes
    through its law's ``ppf``. The summary's interval is then the Student-t interval over the R
    replicate rates (:func:`replicate_interval`), not Wilson's (which assumes independent draws).
``sampling = "saltelli"``
    SALib's Saltelli design for first and total Sobol' indices
    (``SALib.sample.sobol.sample(problem, N, calc_second_order=False, scramble=True, seed=rng)``
    with ``problem`` = :func:`campaigns.sampling.saltelli_problem` and ``rng`` from
    ``SeedSequence([seed, SALTELLI_STREAM])``), rows in SALib's order (row i = case id i),
    ``cases = N * (D + 2)`` with N a power of two.
``[correlation]``
    a Gaussian copula over some random parameters: normal scores ``z`` (random sampling: the first
    standard normal of each parameter's own case stream; sobol/lhs: ``Phi^-1`` of the unit design)
    are correlated by the Cholesky factor ``L`` of the matrix (``L z``), then mapped by ``Phi``
    and the law's ``ppf``.
``design = "inputs.parquet" | "inputs.csv"``
    an explicit design: one row per case (row i = case id i), columns named after spec
    parameters, whose values replace the drawn ones.

Every draw still goes through :func:`campaigns.sampling.draw_param` (so the range check of
normal laws applies), which asks :func:`design_values` first when a spec has one of
:data:`SPEC_KEYS`; a spec without them samples exactly as before. The design of a whole campaign
is computed once per spec and process (:func:`functools.lru_cache` on the spec's canonical JSON
without ``chunk``), so every chunk, backend and resume sees the same rows.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from pathlib import Path

import numpy as np

from .errors import BadInput, in_range, interval
from .sampling import STREAMS, case_rng, frozen, random_params, saltelli_problem
from .spec import EFFECT_PARAMS, PARAMS, active_effect_params, canonical_json

SAMPLINGS = ("random", "sobol", "lhs", "saltelli")
#: the randomized QMC designs (replicated scramblings)
QMC = ("sobol", "lhs")
QMC_REPLICATES = 10
#: SeedSequence stream of the QMC scramblings: replicate r from ``[seed, r, DESIGN_STREAM]``
#: (the case streams are ``[seed, case_id, 1..100]``; never renumber)
DESIGN_STREAM = 200
#: SeedSequence stream of the Saltelli design: ``[seed, SALTELLI_STREAM]``
SALTELLI_STREAM = 201
#: the spec keys this module reads (absent: the plain random sampling of campaigns.sampling)
SPEC_KEYS = frozenset(("sampling", "correlation", "design"))
DESIGN_SUFFIXES = (".parquet", ".csv")
#: the case-table column holding a case's QMC replicate (sobol / lhs only)
REPLICATE_COLUMN = "qmc_replicate"


# ----------------------------------------------------------------------------- helpers


def sampling_of(spec: dict) -> str:
    """The spec's ``sampling`` (``"random"`` when absent)."""
    return spec.get("sampling", "random")


def replicate_sizes(cases: int, replicates: int) -> list[int]:
    """Cases per QMC replicate: ``cases // R``, the first ``cases % R`` one more."""
    q, r = divmod(int(cases), int(replicates))
    return [q + (1 if i < r else 0) for i in range(int(replicates))]


def replicate_of(spec: dict, case_ids) -> np.ndarray:
    """The QMC replicate (0 .. R-1) of each case id (contiguous blocks of case ids)."""
    bounds = np.cumsum(replicate_sizes(spec["cases"], spec["qmc_replicates"]))
    return np.searchsorted(bounds, np.asarray(case_ids, dtype=np.int64), side="right")


def _key(spec: dict) -> str:
    """What the design depends on: the spec without ``chunk`` (fixed later by the runner)."""
    return canonical_json({k: v for k, v in spec.items() if k != "chunk"})


def _cholesky(matrix) -> np.ndarray:
    return np.linalg.cholesky(np.asarray(matrix, dtype=float))


def _correlate(z: np.ndarray, matrix) -> np.ndarray:
    """Rows of independent normal scores ``z`` -> rows with correlation ``matrix`` (``L z``)."""
    return z @ _cholesky(matrix).T


# ----------------------------------------------------------------------------- designs


def unit_design(spec: dict) -> np.ndarray:
    """The unit design of a sobol / lhs / saltelli spec: ``[cases, D]`` points in (0, 1), column
    j for ``random_params(spec)[j]``, row i for case id i (before correlation and ``ppf``)."""
    from scipy.stats import qmc

    mode = sampling_of(spec)
    d = len(random_params(spec))
    seed = int(spec["seed"])
    if mode == "saltelli":
        from SALib.sample import sobol as salib_sobol

        rng = np.random.default_rng(np.random.SeedSequence([seed, SALTELLI_STREAM]))
        n = spec["cases"] // (d + 2)
        return salib_sobol.sample(saltelli_problem(spec), n, calc_second_order=False,
                                  scramble=True, seed=rng)
    if mode not in QMC:
        raise ValueError(f"no unit design for sampling = {mode!r}")
    blocks = []
    for r, n in enumerate(replicate_sizes(spec["cases"], spec["qmc_replicates"])):
        rng = np.random.default_rng(np.random.SeedSequence([seed, r, DESIGN_STREAM]))
        if mode == "sobol":
            # a power of two, then its prefix: scipy warns (an error under pytest) otherwise
            m = (n - 1).bit_length()          # 2**m >= n (n >= 1)
            blocks.append(qmc.Sobol(d=d, scramble=True, rng=rng).random_base2(m)[:n])
        else:
            blocks.append(qmc.LatinHypercube(d=d, rng=rng).random(n))
    return np.concatenate(blocks, axis=0)


def _to_laws(spec: dict, names: list[str], u: np.ndarray) -> np.ndarray:
    """Unit columns ``u`` (one per name) -> the parameters' values, each by its law's ppf."""
    out = np.empty_like(u, dtype=float)
    for j, name in enumerate(names):
        out[:, j] = frozen(spec["params"][name]).ppf(u[:, j])
    return out


def _apply_copula(spec: dict, names: list[str], u: np.ndarray) -> np.ndarray:
    """Correlate the unit columns of the ``[correlation]`` parameters (Phi^-1, L z, Phi)."""
    corr = spec.get("correlation")
    if not corr:
        return u
    from scipy.special import ndtr, ndtri

    idx = [names.index(p) for p in corr["params"]]
    u = u.copy()
    u[:, idx] = ndtr(_correlate(ndtri(u[:, idx]), corr["matrix"]))
    return u


@functools.lru_cache(maxsize=4)
def _design_matrix(key: str) -> np.ndarray:
    spec = json.loads(key)
    names = random_params(spec)
    return _to_laws(spec, names, _apply_copula(spec, names, unit_design(spec)))


def design_matrix(spec: dict) -> np.ndarray:
    """The values of the random parameters of a sobol / lhs / saltelli spec, ``[cases, D]``
    (columns: ``random_params(spec)``), computed once per spec and process."""
    return _design_matrix(_key(spec))


@functools.lru_cache(maxsize=4)
def _correlated_random(key: str, ids: bytes) -> np.ndarray:
    from scipy.special import ndtr

    spec = json.loads(key)
    case_ids = np.frombuffer(ids, dtype=np.int64)
    names = spec["correlation"]["params"]
    z = np.array([[case_rng(spec["seed"], c, STREAMS[p]).standard_normal() for p in names]
                  for c in case_ids], dtype=float).reshape(len(case_ids), len(names))
    return _to_laws(spec, names, ndtr(_correlate(z, spec["correlation"]["matrix"])))


def correlated_random(spec: dict, case_ids) -> np.ndarray:
    """Random sampling with ``[correlation]``: ``[len(case_ids), k]`` values of the correlated
    parameters (columns: ``correlation.params``), from each case's own normal scores."""
    ids = np.ascontiguousarray(np.asarray(list(case_ids), dtype=np.int64))
    return _correlated_random(_key(spec), ids.tobytes())


def design_values(spec: dict, name: str, case_ids: np.ndarray) -> np.ndarray | None:
    """The values of parameter ``name`` for ``case_ids`` that the spec's design fixes, or None
    (then :func:`campaigns.sampling.draw_param` draws them from the case streams as usual).

    An explicit design's column comes first, then the sobol / lhs / saltelli design of the random
    parameters, then the correlated random draws."""
    case_ids = np.asarray(case_ids, dtype=np.int64)
    design = spec.get("design")
    if design and name in design["columns"]:
        return explicit_table(design["path"], design["sha256"])[name][case_ids].copy()
    mode = sampling_of(spec)
    if mode != "random":
        names = random_params(spec)
        if name in names:
            return design_matrix(spec)[case_ids, names.index(name)].copy()
        return None
    corr = spec.get("correlation")
    if corr and name in corr["params"]:
        return correlated_random(spec, case_ids)[:, corr["params"].index(name)].copy()
    return None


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


@functools.lru_cache(maxsize=4)
def explicit_table(path: str, sha256: str) -> dict[str, np.ndarray]:
    """The columns of the explicit design file at ``path``, which must still have ``sha256``
    (read once per process)."""
    cols, sha = read_design(path)
    if sha != sha256:
        raise BadInput("design", path, f"the file the spec was resolved with (sha256 {sha256}); "
                       f"it changed since (now {sha})")
    return cols


# ----------------------------------------------------------------------------- validation


def _group_refused(spec: dict, names, why: str) -> None:
    for name in names:
        dist = spec["params"][name]
        if "group" in dist:
            raise BadInput(f"params.{name}.group", dist["group"], f"absent {why}")


def resolve_sampling(raw: dict, spec: dict) -> None:
    """``sampling``, ``qmc_replicates`` and the derived ``saltelli`` record into ``spec``
    (each only where given, or where its sampling needs it)."""
    from .spec import _check_type, _int_at_least

    if "sampling" not in raw:
        for key in ("qmc_replicates", "saltelli"):
            if key in raw:
                raise BadInput(key, raw[key], 'only with sampling = "sobol" or "lhs"'
                               if key == "qmc_replicates" else 'only with sampling = "saltelli"')
        return
    mode = _check_type("sampling", raw["sampling"], str)
    if mode not in SAMPLINGS:
        raise BadInput("sampling", mode, "one of " + ", ".join(SAMPLINGS))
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
        r = _int_at_least("qmc_replicates", raw.get("qmc_replicates", QMC_REPLICATES), 2)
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
    from .spec import _check_type, _unknown

    if "correlation" not in raw:
        return
    corr = _check_type("correlation", raw["correlation"], dict)
    _unknown("correlation.", corr, ("params", "matrix"))
    if sampling_of(spec) == "saltelli":
        raise BadInput("correlation", "<table>", 'absent under sampling = "saltelli" (Sobol\' '
                       "indices of independent inputs)")
    names = random_params(spec)
    allowed = "the random parameters: " + (", ".join(names) if names else "(none in this spec)")
    if "params" not in corr:
        raise BadInput("correlation.params", None, f"a list of at least 2 of {allowed}")
    params = _check_type("correlation.params", corr["params"], list)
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
    rows = _check_type(field, corr["matrix"], list)
    if len(rows) != k or any(not isinstance(r, list) or len(r) != k for r in rows):
        raise BadInput(field, rows, shape + f" ({k} rows of {k} numbers)")
    m = [[_check_type(f"{field}[{i}][{j}]", x, float) for j, x in enumerate(r)]
         for i, r in enumerate(rows)]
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
        from .spec import _unknown

        _unknown("design.", value, keys)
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
    (called by :func:`campaigns.spec.resolve` once ``params``, ``cases`` and ``sweep`` are
    resolved): ``design`` first (it fixes ``cases``), then ``sampling`` (and its
    ``qmc_replicates`` / ``saltelli``), then ``[correlation]``."""
    if "design" in raw and raw.get("sampling") == "saltelli":
        raise BadInput("design", "<path>", 'absent under sampling = "saltelli" (the rows are '
                       "SALib's design)")
    resolve_design(raw, spec)
    resolve_sampling(raw, spec)
    resolve_correlation(raw, spec)


# ----------------------------------------------------------------------------- intervals


def replicate_interval(rates, level: float = 0.95) -> tuple[float, float, float]:
    """Student-t interval of the mean of independent replicate estimates ``rates``:
    ``(mean, lo, hi)``, ``mean -/+ t_{R-1} s / sqrt(R)`` clipped to [0, 1]; lo = hi = mean when
    every replicate agrees (s = 0)."""
    from scipy import stats

    x = np.asarray(rates, float)
    mean = float(x.mean())
    sem = float(x.std(ddof=1) / math.sqrt(x.size))
    if sem == 0.0:
        return mean, mean, mean
    lo, hi = stats.t.interval(level, x.size - 1, loc=mean, scale=sem)
    return mean, max(0.0, float(lo)), min(1.0, float(hi))
