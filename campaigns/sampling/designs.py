"""Study designs of a campaign's random parameters: the draws (docs/studies.md §2, §3; the spec
keys are validated by :mod:`campaigns.specs.designs`).

Beyond plain random sampling (each case from its own streams, :mod:`campaigns.sampling.cases`) a
spec may ask for

``sampling = "sobol" | "lhs"``
    a randomized quasi-Monte Carlo design over the random parameters
    (:func:`campaigns.specs.random_params`): ``qmc_replicates`` (R, default 10) independent
    scramblings of a scrambled Sobol' sequence (``scipy.stats.qmc.Sobol``, ``random_base2`` and
    a prefix) or of a Latin hypercube (``scipy.stats.qmc.LatinHypercube``); replicate r is a
    contiguous block of case ids (the first ``cases % R`` blocks one case longer), its scrambling
    seeded from ``SeedSequence([seed, r, DESIGN_STREAM])``. Each column of the unit design goes
    through its law's quantile (:func:`campaigns.sampling.standard.from_unit`). The summary's
    interval is then the Student-t interval over the R replicate rates
    (:func:`replicate_interval`), not Wilson's (which assumes independent draws).
``sampling = "saltelli"``
    SALib's Saltelli design for first and total Sobol' indices
    (``SALib.sample.sobol.sample(problem, N, calc_second_order=False, scramble=True, seed=rng)``
    with ``problem`` = :func:`campaigns.specs.saltelli_problem` and ``rng`` from
    ``SeedSequence([seed, SALTELLI_STREAM])``), rows in SALib's order (row i = case id i),
    ``cases = N * (D + 2)`` with N a power of two.
``[correlation]``
    a Gaussian copula over some random parameters: normal scores ``z`` (random sampling: the first
    standard normal of each parameter's own case stream; sobol/lhs: ``Phi^-1`` of the unit design)
    are correlated by the Cholesky factor ``L`` of the matrix (``L z``), then mapped by the law's
    quantile at ``Phi(z)`` (:func:`campaigns.sampling.standard.from_normal`).
``design = "inputs.parquet" | "inputs.csv"``
    an explicit design: one row per case (row i = case id i), columns named after spec
    parameters, whose values replace the drawn ones.

Every draw still goes through :func:`campaigns.sampling.cases.draw_param` (so the range check of
normal laws applies), which asks :func:`design_values` first when a spec has one of
:data:`campaigns.specs.designs.SPEC_KEYS`; a spec without them samples exactly as before. The
design of a whole campaign is computed once per spec and process (:func:`functools.lru_cache` on
the spec's canonical JSON without ``chunk``), so every chunk, backend and resume sees the same
rows.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np

from ..core import BadInput
from ..specs import canonical_json, frozen, random_params, saltelli_problem
from ..specs.designs import QMC, read_design, replicate_sizes, sampling_of
from .laws import STREAMS, case_rng
from .standard import cholesky, correlate, from_normal, from_unit

#: SeedSequence stream of the QMC scramblings: replicate r from ``[seed, r, DESIGN_STREAM]``
#: (the case streams are ``[seed, case_id, 1..100]``; never renumber)
DESIGN_STREAM = 200


#: SeedSequence stream of the Saltelli design: ``[seed, SALTELLI_STREAM]``
SALTELLI_STREAM = 201


#: the case-table column holding a case's QMC replicate (sobol / lhs only)
REPLICATE_COLUMN = "qmc_replicate"


def replicate_of(spec: dict, case_ids) -> np.ndarray:
    """The QMC replicate (0 .. R-1) of each case id (contiguous blocks of case ids)."""
    bounds = np.cumsum(replicate_sizes(spec["cases"], spec["qmc_replicates"]))
    return np.searchsorted(bounds, np.asarray(case_ids, dtype=np.int64), side="right")


def _key(spec: dict) -> str:
    """What the design depends on: the spec without ``chunk`` (fixed later by the runner)."""
    return canonical_json({k: v for k, v in spec.items() if k != "chunk"})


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
    """Unit columns ``u`` (one per name) -> the parameters' values (:func:`from_unit`), the
    ``[correlation]`` parameters' columns through their Gaussian copula (normal scores
    ``Phi^-1(u)``, ``L z``, then :func:`from_normal`)."""
    from scipy.special import ndtri

    out = np.empty_like(u, dtype=float)
    corr = spec.get("correlation")
    idx = [names.index(p) for p in corr["params"]] if corr else []
    z = correlate(ndtri(u[:, idx]), cholesky(corr["matrix"])) if idx else None
    for j, name in enumerate(names):
        law = frozen(spec["params"][name])
        out[:, j] = from_normal(law, z[:, idx.index(j)]) if j in idx else from_unit(law, u[:, j])
    return out


@functools.lru_cache(maxsize=4)
def _design_matrix(key: str) -> np.ndarray:
    spec = json.loads(key)
    names = random_params(spec)
    return _to_laws(spec, names, unit_design(spec))


def design_matrix(spec: dict) -> np.ndarray:
    """The values of the random parameters of a sobol / lhs / saltelli spec, ``[cases, D]``
    (columns: ``random_params(spec)``), computed once per spec and process."""
    return _design_matrix(_key(spec))


@functools.lru_cache(maxsize=4)
def _correlated_random(key: str, ids: bytes) -> np.ndarray:
    spec = json.loads(key)
    case_ids = np.frombuffer(ids, dtype=np.int64)
    names = spec["correlation"]["params"]
    z = np.array([[case_rng(spec["seed"], c, STREAMS[p]).standard_normal() for p in names]
                  for c in case_ids], dtype=float).reshape(len(case_ids), len(names))
    z = correlate(z, cholesky(spec["correlation"]["matrix"]))
    return np.stack([from_normal(frozen(spec["params"][p]), z[:, j])
                     for j, p in enumerate(names)], axis=1)


def correlated_random(spec: dict, case_ids) -> np.ndarray:
    """Random sampling with ``[correlation]``: ``[len(case_ids), k]`` values of the correlated
    parameters (columns: ``correlation.params``), from each case's own normal scores."""
    ids = np.ascontiguousarray(np.asarray(list(case_ids), dtype=np.int64))
    return _correlated_random(_key(spec), ids.tobytes())


def design_values(spec: dict, name: str, case_ids: np.ndarray) -> np.ndarray | None:
    """The values of parameter ``name`` for ``case_ids`` that the spec's design fixes, or None
    (then :func:`campaigns.sampling.cases.draw_param` draws them from the case streams as usual).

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


@functools.lru_cache(maxsize=4)
def explicit_table(path: str, sha256: str) -> dict[str, np.ndarray]:
    """The columns of the explicit design file at ``path``, which must still have ``sha256``
    (read once per process)."""
    cols, sha = read_design(path)
    if sha != sha256:
        raise BadInput("design", path, f"the file the spec was resolved with (sha256 {sha256}); "
                       f"it changed since (now {sha})")
    return cols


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

