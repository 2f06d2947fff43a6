"""The probability that a controller fails, down to 1e-6 (issue "Rare failures"; docs/contracts.md
§8): ``P(margin > 0)`` over a spec's random inputs, by subset simulation (``subset``) or
cross-entropy importance sampling (``importance``, :func:`importance_sampling`) on the batched
engine.

The failure margin is the case column ``margin`` (:func:`campaigns.results.analysis.analyze_case`):
the worst relative tracking error over each segment's convergence window less the band, +inf for
a non-finite run, an unstart or a burnout; ``converged == (margin <= 0)``. By default the event is
a failure *of a reachable command* (``feasible_only``: an infeasible case counts as not failing,
margin -inf, as the campaigns' rate over feasible cases does); ``feasible_only=False`` counts it.

**Standard space.** The spec's random parameters (:func:`campaigns.specs.fields.random_params`, in
that order) are mapped from independent standard normals u through the same quantile functions
the QMC designs use (docs/studies.md §2): ``x_j = F_j^-1(Phi(u_j))``, with a ``[correlation]``
block's Gaussian copula first (``u -> L u`` on its parameters). A normal law's tail beyond the
parameter's physical range (e.g. eta_c > 1 at u > 5 for N(0.75, 0.05)) is evaluated at the
range's edge and counted (``clipped_cases``); a ``truncnorm`` law has no such tail.

**Subset simulation** (Au & Beck 2001) with adaptive conditional sampling (aCS, Papaioannou,
Betz, Zwirglmaier & Straub 2015): level 0 is ``n`` independent points; each level keeps the
``n p0`` points of largest margin as seeds, sets the next threshold b_j at the largest margin
below them, and grows ``n p0`` Markov chains of length ``1 / p0`` (seeds included) inside
``{margin > b_j}``. A candidate is ``rho u + sigma xi`` per dimension (``rho^2 + sigma^2 = 1``:
reversible for the standard normal, so the acceptance test is the threshold alone), ``sigma_i =
min(1, lambda s_i)`` with ``s_i`` the seeds' spread, and ``lambda`` adapted after every chain step
towards an acceptance rate of 0.44. All chains advance together, so each chain step is **one
batch** of ``n p0`` cases through one compiled program (every call has the same chunk, so the
same batch shape). The estimate is ``prod_j p_j`` times the last level's failure fraction; its
coefficient of variation is Au & Beck's ``delta^2 = sum_j (1 - p_j) / (n p_j) (1 + gamma_j)``
with ``gamma_j`` from the chains' indicator autocorrelation (levels taken as uncorrelated: the
usual approximation, checked against repeated runs in tests/test_failure_probability.py).

Why our own and not OpenTURNS' ``SubsetSampling``: on the linear limit state with P_f = 1.0e-6
(d = 2, 2000 points per level, 40 seeds) OpenTURNS 1.27's estimate scattered with an empirical
CoV of 0.87 while it reported 0.29 (its chains make one move per level); this implementation's
scatter and its reported CoV agree (the test above), and every chain step is a batch.

When no failure is found in ``max_levels`` levels the result is a 95 % upper bound, ``bound =
True``: the probability of the last level's domain, ``prod_j p_j``, times the rule of three on
that level's effective samples (``n / (1 + gamma)`` or its distinct points, whichever is fewer;
no CoV then).

**Importance sampling** (``importance``): cross-entropy adaptation of a mean shift in the standard
space, one batch of ``n`` per stage (:func:`importance_sampling`). Where the failures form one
region it is the sharper method (CoV 0.05 at P_f = 1e-6 from 8,000 evaluations on the linear
limit state, against subset simulation's 0.25 from 12,800); subset simulation makes no such
assumption.

FORM/SORM are not offered: the margin is not smooth where a loop goes unstable (it jumps from
-0.009 to > 0), which is where their gradient search would have to converge.

**On disk** (``OUT``): every batch is a campaign of its own (``calls/NNNN/``, an explicit design
``calls/NNNN.parquet`` of the batch's physical inputs, docs/studies.md §3), so each level's cases
are Parquet like any campaign, with their provenance; ``points.parquet`` holds every point (call,
level, u, x, margin); ``reliability.json`` the estimate. The driver is deterministic in (spec,
options, seed): run again on the same ``OUT`` (after a kill, say), it recomputes the same
batches, finds the finished campaigns complete and resumes the interrupted one, so every case
runs exactly once and the estimate is bitwise the same.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import api
from ..api import resolve
from ..core.atomic import atomic_write_figure, atomic_write_json, atomic_write_parquet
from ..core.errors import BadInput, Inert, counted
from ..sampling.standard import StandardSpace, standard_space
from ..specs import ResolvedSpec
from ..specs.fields import spec_hash

#: the options this module's methods take, with their defaults
METHODS = ("subset", "importance")
DEFAULTS = {"n": 2000, "p0": 0.1, "max_levels": 8, "seed": 0, "feasible_only": True}
#: the target acceptance rate of aCS (Papaioannou et al. 2015) and lambda's start
ACS_TARGET, ACS_LAMBDA0 = 0.44, 0.6
#: the stream of the subset simulation's own random numbers (SeedSequence([seed, STREAM]))
STREAM = 7301
RESULT_FORMAT = 1
#: the most points per level (the driver holds every point of the run in memory)
MAX_N = 1_000_000


# ----------------------------------------------------------------------------- standard space


# ----------------------------------------------------------------------------- subset simulation


@dataclass
class Level:
    """One level: its threshold (the margin its domain starts above; -inf for level 0), the
    conditional probability ``p`` of the next domain estimated on it, the chain correlation
    factor ``gamma`` and the level's CoV."""

    threshold: float
    p: float
    gamma: float
    cov: float
    n: int
    acceptance: float | None = None


@dataclass
class SubsetResult:
    """A subset simulation's estimate (``bound``: no failure found, ``pf`` is an upper bound)."""

    pf: float
    cov: float
    n_evaluations: int
    levels: list[Level]
    bound: bool
    design_point_u: np.ndarray
    design_point_margin: float
    kind: str = field(default="subset", repr=False)  # the method ("subset", "importance")
    u: np.ndarray = field(default=None, repr=False)  # every point evaluated [N, d]
    margin: np.ndarray = field(default=None, repr=False)    # their margins [N]
    level_of: np.ndarray = field(default=None, repr=False)  # each point's level (stage) [N]

    def summary(self) -> dict:
        """JSON-ready (every float as is; a non-finite one as None)."""
        return {"pf": self.pf, "cov": _json_float(self.cov), "bound": self.bound,
                "n_evaluations": self.n_evaluations, "n_levels": len(self.levels),
                "levels": [{k: _json_float(v) if isinstance(v, float) else v
                            for k, v in asdict(lv).items()} for lv in self.levels],
                "design_point_u": [float(x) for x in self.design_point_u],
                "design_point_beta": float(np.linalg.norm(self.design_point_u)),
                "design_point_margin": _json_float(self.design_point_margin)}


def _json_float(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _gamma(ind: np.ndarray, p: float) -> float:
    """Au & Beck's (2001) correlation factor of a level's indicator chains ``ind [chains, L]``:
    ``2 sum_{tau=1}^{L-1} (1 - tau / L) rho(tau)``."""
    n_c, L = ind.shape
    n = n_c * L
    r0 = p * (1.0 - p)
    if L < 2 or r0 <= 0.0:
        return 0.0
    g = 0.0
    for tau in range(1, L):
        r = np.sum(ind[:, :L - tau] * ind[:, tau:]) / (n - tau * n_c) - p * p
        g += 2.0 * (1.0 - tau / L) * r / r0
    return max(float(g), 0.0)


def _margins(g: Callable[[np.ndarray], np.ndarray], u: np.ndarray) -> np.ndarray:
    """``g(u)`` as a float vector, one margin per point (NaN refused: +-inf are margins)."""
    y = np.asarray(g(u), dtype=float).reshape(-1)
    if y.shape[0] != u.shape[0] or np.isnan(y).any():
        raise ValueError("the limit state returned NaN or the wrong number of margins")
    return y


def _result(kind: str, pf: float, cov: float, levels: list, bound: bool, all_u: list,
            all_y: list, all_lv: list, threshold: float) -> SubsetResult:
    """A method's result from every point it evaluated, with the design point: the failing
    point nearest the origin (the most probable failure point seen), else the largest margin."""
    all_u, all_y, all_lv = np.concatenate(all_u), np.concatenate(all_y), np.concatenate(all_lv)
    fail = all_y > threshold
    if fail.any():
        k = np.flatnonzero(fail)[np.argmin(np.linalg.norm(all_u[fail], axis=1))]
    else:
        k = int(np.argmax(all_y))
    return SubsetResult(pf, cov, int(all_y.size), levels, bound, all_u[k], float(all_y[k]),
                        kind, all_u, all_y, all_lv)


def _chain_shape(n: int, p0: float, prefix: str = "") -> tuple[int, int]:
    """``(n p0, 1 / p0)``: the chains and their length (the top points per stage and the
    stages' share); BadInput on ``{prefix}p0`` unless 1 / p0 is an integer and p0 in (0, 0.5],
    on ``{prefix}n`` unless n is a multiple of it."""
    L = 1.0 / p0 if 0 < p0 < 1 else 0.0
    if not (0 < p0 <= 0.5) or abs(L - round(L)) > 1e-9:
        raise BadInput(f"{prefix}p0", p0, "a fraction in (0, 0.5] whose inverse is an integer "
                       "(e.g. 0.1, 0.2, 0.25)")
    if n % round(L):
        raise BadInput(f"{prefix}n", n, f"a multiple of 1 / p0 = {round(L)} (the chains' length)")
    return n // round(L), round(L)


def _level_cov(p: float, n: int, gamma: float) -> float:
    return math.sqrt((1.0 - p) / (n * p) * (1.0 + gamma)) if p > 0 else math.inf


def subset_simulation(g: Callable[[np.ndarray], np.ndarray], d: int, *, n: int = 2000,
                      p0: float = 0.1, max_levels: int = 8, seed: int = 0,
                      threshold: float = 0.0) -> SubsetResult:
    """Estimate ``P(g(U) > threshold)``, U ~ N(0, I_d), by subset simulation with aCS.

    ``g`` maps a batch of points ``[m, d]`` to their margins ``[m]`` (+inf and -inf allowed; NaN
    is refused). It is called once for level 0 (``n`` points) and once per chain step (``n p0``
    points), so ``1 + (max_levels - 1) (1 / p0 - 1)`` times at most. ``n p0`` and ``1 / p0``
    must be integers. Deterministic in ``seed``.
    """
    n_seeds, L = _chain_shape(n, p0)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), STREAM]))
    u = rng.standard_normal((n, d))
    y = _margins(g, u)
    all_u, all_y, all_lv = [u], [y], [np.zeros(n, np.int64)]
    levels: list[Level] = []
    ind_chains = None          # the current level's samples as chains [n_seeds, L] (level > 0)
    prob, bound = 1.0, False
    b_prev = -math.inf
    acc_rate = None
    for j in range(max_levels):
        order = np.argsort(-y, kind="stable")
        fails = y > threshold
        b_next = y[order[n_seeds]]           # the largest margin below the n p0 best
        # the last level: enough failures, the level budget spent, or the margins do not rise
        # any more (the next threshold no higher, or every top point tied at the maximum: no
        # chain could start strictly above it)
        last = (fails.sum() >= n_seeds or j == max_levels - 1 or not b_next > b_prev
                or not (y > b_next).any())
        if last:
            p = float(fails.mean())
            ind = fails
        else:
            ind = y > b_next
            p = float(ind.mean())
        gamma = 0.0 if ind_chains is None else _gamma(ind[ind_chains], p)
        levels.append(Level(b_prev, p, gamma, _level_cov(p, n, gamma), n, acc_rate))
        if last:
            if p > 0:
                prob *= p
            else:  # no failure on the last level: a 95 % upper bound, the rule of three on
                # the level's effective samples: n / (1 + gamma) (gamma of the level before) or
                # its distinct points, whichever is fewer (rejected moves repeat a point)
                bound = True
                g_prev = levels[-2].gamma if len(levels) > 1 else 0.0
                n_eff = min(n / (1.0 + g_prev), float(np.unique(u, axis=0).shape[0]))
                prob *= min(1.0, 3.0 / n_eff)
            break
        prob *= p
        # seeds: the points above b_next (n p0 of them unless margins tie), cycled to n p0 chains
        above = np.flatnonzero(ind)
        seeds = above[np.arange(n_seeds) % above.size]
        cur_u, cur_y = u[seeds].copy(), y[seeds].copy()
        spread = np.std(u[above], axis=0) if above.size > 1 else np.ones(d)
        chains_u, chains_y = [cur_u.copy()], [cur_y.copy()]
        accepted = 0
        # lambda starts afresh at every level: carried over, a level of low acceptance shrinks
        # it for the next ones until the chains stop moving, and the frozen levels still report
        # p0 each (an estimate 100x too small on the k_e problem of the README)
        lam = ACS_LAMBDA0
        for step in range(1, L):
            sigma = np.minimum(1.0, lam * np.where(spread > 0, spread, 1.0))
            rho = np.sqrt(1.0 - sigma ** 2)
            cand = rho * cur_u + sigma * rng.standard_normal(cur_u.shape)
            cy = _margins(g, cand)
            ok = cy > b_next
            cur_u = np.where(ok[:, None], cand, cur_u)
            cur_y = np.where(ok, cy, cur_y)
            chains_u.append(cur_u.copy())
            chains_y.append(cur_y.copy())
            a = float(ok.mean())
            accepted += int(ok.sum())
            lam = float(np.exp(np.log(lam) + (a - ACS_TARGET) / math.sqrt(step)))
            all_u.append(cand)
            all_y.append(cy)
            all_lv.append(np.full(n_seeds, j + 1, np.int64))
        acc_rate = accepted / (n_seeds * (L - 1))
        # the level's n samples, chain by chain: sample (k, l) is at index k * L + l
        u = np.stack(chains_u, axis=1).reshape(n, d)
        y = np.stack(chains_y, axis=1).reshape(n)
        ind_chains = np.arange(n).reshape(n_seeds, L)
        b_prev = b_next
    cov = math.sqrt(sum(lv.cov ** 2 for lv in levels)) if not bound else math.inf
    return _result("subset", prob, cov, levels, bound, all_u, all_y, all_lv, threshold)


def importance_sampling(g: Callable[[np.ndarray], np.ndarray], d: int, *, n: int = 2000,
                        p0: float = 0.1, max_levels: int = 8, seed: int = 0,
                        threshold: float = 0.0) -> SubsetResult:
    """Estimate ``P(g(U) > threshold)``, U ~ N(0, I_d), by cross-entropy adaptive importance
    sampling (Rubinstein & Kroese 2004; the standard-space, mean-shift form): stage t draws ``n``
    points from N(mu_t, I) (one batch), sets b_t to the largest margin below its ``n p0`` best
    (or ``threshold`` once that many fail), and moves mu to the likelihood-ratio-weighted mean of
    the points above b_t. The last stage gives ``mean(1[g > threshold] w)``, ``w = phi(u) /
    phi(u - mu) = exp(|mu|^2 / 2 - u . mu)``, and its CoV from the same sample. One Gaussian
    with unit covariance: for a single failure region (a design point); several regions need
    subset simulation. No failure at the last stage gives ``bound = True`` with the rule of
    three on the weights (``3 max(w) / n``). Deterministic in ``seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), STREAM, 1]))
    n_top, _ = _chain_shape(n, p0)
    mu = np.zeros(d)
    all_u, all_y, all_lv, levels = [], [], [], []
    pf, cov, bound = 0.0, math.inf, False
    for t in range(max_levels):
        u = mu + rng.standard_normal((n, d))
        y = _margins(g, u)
        all_u.append(u)
        all_y.append(y)
        all_lv.append(np.full(n, t, np.int64))
        logw = 0.5 * mu @ mu - u @ mu
        fails = y > threshold
        b = float(np.sort(y)[::-1][n_top])
        last = fails.sum() >= n_top or t == max_levels - 1
        if last:
            iw = np.where(fails, np.exp(logw), 0.0)
            pf = float(iw.mean())
            if pf > 0:
                cov = float(iw.std(ddof=1) / (math.sqrt(n) * pf))
            else:
                bound, pf = True, min(1.0, 3.0 * float(np.exp(logw).max()) / n)
            levels.append(Level(float(mu @ mu) ** 0.5, float(fails.mean()), 0.0,
                                cov if not bound else math.inf, n))
            break
        top = y > b
        if not top.any():  # every top margin tied at the maximum: mu cannot move on
            top = y >= b
        w = np.exp(logw[top] - logw[top].max())
        mu = (w[:, None] * u[top]).sum(axis=0) / w.sum()
        levels.append(Level(float(np.linalg.norm(mu)), float(top.mean()), 0.0, math.nan, n))
    return _result("importance", pf, cov, levels, bound, all_u, all_y, all_lv, threshold)


# ----------------------------------------------------------------------------- the engine


class EngineLimitState:
    """``g(u)``: the margins of a batch of standard-space points, each batch a campaign of its
    own under ``out/calls`` (module docstring). Deterministic: call ``i`` of the same driver
    writes the same design and continues a campaign already there."""

    def __init__(self, spec: dict, out: Path, space: StandardSpace, *, chunk: int,
                 feasible_only: bool = True, seed: int = 0, progress: bool = False):
        self.spec, self.out, self.space = spec, Path(out), space
        self.chunk, self.feasible_only, self.seed = int(chunk), bool(feasible_only), int(seed)
        self.progress = progress
        self.calls = 0
        self.clipped = 0
        self.tables = []

    def call_seed(self, i: int) -> int:
        """The campaign seed of call ``i``: fresh excitation noise per batch (the engine keys it
        on (seed, case id)), from the run's seed alone."""
        return int(np.random.SeedSequence([self.seed, STREAM, i]).generate_state(1)[0] >> 1)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        import pandas as pd

        i = self.calls
        self.calls += 1
        x, clipped = self.space.to_physical(u)
        self.clipped += int(clipped.sum())
        calls = self.out / "calls"
        calls.mkdir(parents=True, exist_ok=True)
        design = calls / f"{i:04d}.parquet"
        df = pd.DataFrame({name: x[:, j] for j, name in enumerate(self.space.names)})
        if design.exists():  # a run before this one wrote it: it must be this very batch
            old = pd.read_parquet(design)
            if list(old.columns) != list(df.columns) or not np.array_equal(
                    old.to_numpy(float), df.to_numpy(float)):
                raise BadInput("--out", str(self.out), "a folder of this reliability run "
                               f"(its batch {i} differs: another spec, seed or options)")
        else:
            atomic_write_parquet(design, df)
        raw = {k: v for k, v in self.spec.items() if k not in ("cases", "correlation")}
        raw.update(design=str(design), seed=self.call_seed(i), histories="none",
                   chunk=self.chunk, name=f"{self.spec['name']}-rel-{i:04d}")
        c = api.run(raw, out=calls / f"{i:04d}", progress=False)
        cases = c.cases.sort_values("case_id")
        m = cases["margin"].to_numpy(float)
        if self.feasible_only:
            m = np.where(cases["feasible"].to_numpy(bool), m, -math.inf)
        t = pd.DataFrame({"call": i, "case_id": cases["case_id"].to_numpy(np.int64)})
        for j, name in enumerate(self.space.names):
            t[f"u_{name}"] = u[:, j]
            t[name] = x[:, j]
        t["clipped"] = clipped
        t["feasible"] = cases["feasible"].to_numpy(bool)
        t["status"] = cases["status"].to_numpy(str)
        t["margin"] = cases["margin"].to_numpy(float)
        self.tables.append(t)
        if self.progress:
            print(f"  batch {i}: {counted(len(m), 'case')}, {int((m > 0).sum())} failing", flush=True)
        return m


def check_options(method: str, n: int, p0: float, max_levels: int, seed: int) -> None:
    """BadInput for an option out of its range (before any work)."""
    if method not in METHODS:
        raise BadInput("--method", method, " | ".join(METHODS))
    if not isinstance(n, int) or not 100 <= n <= MAX_N:
        # the driver keeps every point in memory (u, x, margins: ~10 floats per input and
        # level); 1e6 points per level over 20 levels is a few GB at most
        raise BadInput("--n", n, f"an integer in [100, {MAX_N}] (points per level)")
    if not isinstance(max_levels, int) or not 1 <= max_levels <= 20:
        raise BadInput("--max-levels", max_levels, "an integer in [1, 20]")
    if not isinstance(seed, int) or seed < 0:
        raise BadInput("--seed", seed, "an integer >= 0")
    _chain_shape(n, p0, prefix="--")


#: the spec keys every batch's campaign sets itself (EngineLimitState.__call__), and what sets
#: them instead: a ``--set`` (an API override) of one is refused whatever its value, a spec's own
#: value other than its default too (``cases``: a spec's campaign size, replaced by the run's)
BATCH_KEYS = {"seed": "--seed (every batch's seed derives from it and the batch number)",
              "chunk": "--n and --p0 (every batch is one chunk of n p0 cases)",
              "cases": "--n, --p0 and --max-levels (n points per level, n p0 per batch)",
              "histories": "nothing: the batches keep no per-step histories"}


def check_batch_keys(spec: dict, overrides: dict | None) -> None:
    """Inert (exit 2) for a spec key that :class:`EngineLimitState` overwrites in every batch:
    given as an override (``--set``), or a spec's own ``seed`` or ``chunk`` other than its
    default (a spec's ``cases`` and ``histories`` are its campaign's: documented as unused,
    docs/contracts.md §8)."""
    for key in overrides or {}:
        if key in BATCH_KEYS:
            raise Inert(f"--set {key}", overrides[key], "absent: sfrj reliability sets it in "
                        f"every batch; set {BATCH_KEYS[key]}")
    for key in ("seed", "chunk"):
        default = ResolvedSpec.model_fields[key].default
        if spec[key] != default:
            raise Inert(key, spec[key], f"{default!r} (the default) or absent: sfrj "
                        f"reliability sets it in every batch; set {BATCH_KEYS[key]}")


def run_reliability(name_or_spec, out, *, method: str = "subset", n: int = DEFAULTS["n"],
                    p0: float = DEFAULTS["p0"], max_levels: int = DEFAULTS["max_levels"],
                    seed: int = DEFAULTS["seed"], feasible_only: bool = True,
                    overrides: dict | None = None, progress: bool = False) -> dict:
    """Estimate a spec's failure probability into ``out`` (module docstring); returns the
    summary written to ``out/reliability.json``."""
    import pandas as pd

    check_options(method, n, p0, max_levels, seed)
    spec = resolve(name_or_spec, overrides)
    check_batch_keys(spec, overrides)
    space = standard_space(spec)
    out = Path(out)
    options = {"method": method, "n": n, "p0": p0, "max_levels": max_levels, "seed": seed,
               "feasible_only": bool(feasible_only)}
    record = out / "reliability.json"
    if record.exists():
        old = json.loads(record.read_text())
        if old.get("spec_sha256") != spec_hash(spec) or old.get("options") != options:
            raise BadInput("--out", str(out), "a new folder, or the one of this very run (it "
                           "holds another spec or options)")
    elif out.exists() and any(out.iterdir()):
        raise BadInput("--out", str(out), "a new or empty folder, or the one of this very run")
    out.mkdir(parents=True, exist_ok=True)
    if not record.exists():  # the run's record first: a rerun with other options is refused
        atomic_write_json(record, {"format": RESULT_FORMAT, "spec_sha256": spec_hash(spec),
                                   "options": options, "complete": False})
    chunk, _ = _chain_shape(n, p0, prefix="--")  # every batch: n p0 cases, one shape
    g = EngineLimitState(spec, out, space, chunk=chunk, feasible_only=feasible_only, seed=seed,
                         progress=progress)
    t0 = time.perf_counter()
    algo = subset_simulation if method == "subset" else importance_sampling
    res = algo(g, space.d, n=n, p0=p0, max_levels=max_levels, seed=seed)
    wall = time.perf_counter() - t0
    pts = pd.concat(g.tables, ignore_index=True)
    pts["level"] = res.level_of
    # the event itself: margin > 0, and (by default) a reachable command
    pts["failed"] = (pts["margin"] > 0) & (pts["feasible"] | (not feasible_only))
    atomic_write_parquet(out / "points.parquet", pts)
    x_star, _ = space.to_physical(res.design_point_u[None, :])
    summary = {"format": RESULT_FORMAT, "spec_name": spec["name"],
               "spec_sha256": spec_hash(spec), "controller": spec["controller"],
               "options": options, "inputs": space.names, **res.summary(),
               "design_point": {nm: float(v) for nm, v in zip(space.names, x_star[0],
                                                            strict=True)},
               "n_cases": int(len(pts)), "batches": g.calls, "clipped_cases": g.clipped,
               "wall_s": wall, "complete": True}
    atomic_write_json(record, summary)
    levels_figure(out, pts, space.names, res)
    return summary


def levels_figure(out: Path, pts, names: list[str], res: SubsetResult) -> Path:
    """``out/figures/levels.png``: every level's points in the two inputs that move the design
    point most (its largest |u| components), failures marked, design point starred."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (out / "figures").mkdir(parents=True, exist_ok=True)
    path = out / "figures" / "levels.png"
    order = np.argsort(-np.abs(res.design_point_u), kind="stable")
    fig, ax = plt.subplots(figsize=(6, 4.5))
    if len(names) == 1:
        a = names[0]
        xs = [pts[a], pts["margin"].clip(-1, 1)]
        ax.set_xlabel(a)
        ax.set_ylabel("margin (clipped to [-1, 1])")
    else:
        a, b = names[order[0]], names[order[1]]
        xs = [pts[a], pts[b]]
        ax.set_xlabel(a)
        ax.set_ylabel(b)
    for lv in np.unique(res.level_of):
        m = res.level_of == lv
        ax.scatter(xs[0][m], xs[1][m], s=4, alpha=0.5,
                   label=f"{'level' if res.kind == 'subset' else 'stage'} {lv}")
    f = pts["failed"].to_numpy(bool)
    if f.any():
        ax.scatter(xs[0][f], xs[1][f], s=10, marker="x", color="k", label="failure")
    ax.set_title(f"P_f {'<=' if res.bound else '='} {res.pf:.3g}")
    ax.legend(fontsize=7, markerscale=2)
    fig.tight_layout()
    return atomic_write_figure(fig, path, dpi=100)
