"""Tune a controller over a campaign's Monte Carlo draws (``sfrj tune``, docs/tuning.md).

The campaign's training draws (its own seed) are sampled once and run as one batch of the
loop's compiled program, in which the tuned values are data (a controller config's
``tunable`` fields as ``CaseInputs.options``; the per-case controller parameters ``lam``,
``R_theta``, ``R_1``, ``R_2``, ``sigma_v`` as the cases' leaves): every evaluation of every
method reuses that one program. The objective (:func:`objective_terms`) is a smooth stand-in of
what the study reports, weighted over the feasible training cases:

``iae``    the relative IAE, sum_k |F_k - r_k| / r_k dt [s], with |x| smoothed to
           sqrt(x^2 + d^2) - d (d = 1e-4): the metric ``iae_rel_s`` of campaigns.results.analysis;
``band``   a soft non-convergence: sigmoid(m / 0.1) of the band margin m, a soft maximum
           (log-sum-exp at temperature 0.05) of (|F_k - r_k| / r_k - tol) / tol over each
           segment's convergence window; m <= 0 is converged, so ``band`` ~ the failure rate;
``limit``  the share of steps with u within 2 % of the cowl travel's ends (sigmoid of width
           1 %): time at the travel limit;
``tail``   the mean ``iae`` of the worst 10 % of the feasible training cases (CVaR at 0.9,
           ``lax.top_k``): a mean alone rewards a gain at the stability edge of the hardest
           draws (docs/results.md §6).

Methods, each on the same objective and the same unit box (every parameter mapped to [0, 1]
by its scale: linear, log of the magnitude, or log of 1 - x for a forgetting factor):

``gradient``  JAX gradients through the closed loop (plant, actuator, sensors, controller) with
              optax's Adam, projected onto the box after each step. Forward mode (one tangent
              per parameter, ``jax.jvp`` under ``vmap``) for up to :data:`FORWARD_MAX`
              parameters, else reverse mode (``jax.value_and_grad``); a controller whose gain
              design is a ``lax.while_loop`` (DMAC's Hewer/SDA fallback) has no reverse mode, and
              is differentiated forward whatever the count. In forward mode each case's
              gradient is clipped to :data:`CLIP` times the median case's (:func:`_clipped_sum`:
              limit-cycling cases have exploding sensitivities; docs/tuning.md §5).
``cmaes``     CMA-ES (the ``cmaes`` library that Optuna's CmaEsSampler wraps, by ask/tell:
              Optuna 4.9 deprecated the sampler's start point and step), started at the
              initial point with step 0.2 of the box;
``tpe``       Optuna's TPE sampler (the initial point its first trial).

The true metrics (the convergence rate over feasible cases with its Wilson interval, the median
settle step, the median relative IAE) are computed by the campaign engine itself
(campaigns.execution.engine.run_chunk and campaigns.results.analysis) on *held-out* draws: the same spec with
another seed, cases the optimiser never saw, for the initial controller and for each method's
result.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..api import resolve
from ..core.atomic import atomic_write_bytes, atomic_write_json, atomic_write_parquet
from ..core.errors import BadInput, Inert
from ..execution import engine
from ..execution.pipeline import case_table, run_table
from ..model.controllers import CASE_TUNABLE, controller_file_text
from ..results.analysis import summarize
from ..results.figures import tune_figure
from ..specs import engine_columns
from ..specs.fields import frozen, random_params, spec_hash

#: objective terms and their default weights (module docstring)
TERMS = ("iae", "band", "limit", "tail")
#: the tail term's share of the feasible cases
TAIL_SHARE = 0.1
DEFAULT_OBJECTIVE = {"iae": 1.0}
METHODS = ("gradient", "cmaes", "tpe")
#: the files :func:`tune` writes into ``out`` (and, with ``overwrite``, replaces: all of them, so
#: that no file of an earlier run, e.g. another method's controller file, stays beside them)
OUTPUTS = (*(f"{m}.toml" for m in METHODS), "history.parquet", "summary.json", "tune.png")
#: the gradient method's per-case clipping: each case's gradient at most this many times the
#: median case's (forward mode; docs/tuning.md §5)
CLIP = 10.0
#: forward-mode gradients up to this many parameters (one tangent each), reverse mode above
FORWARD_MAX = 4
#: the smoothing of the objective's terms (module docstring)
ABS_EPS = 1e-4
BAND_TEMP = 0.05
BAND_WIDTH = 0.1
LIMIT_EDGE, LIMIT_WIDTH = 0.02, 0.01


@dataclass(frozen=True)
class Param:
    """One tuned parameter: its name, box [lo, hi], scale and where it enters the loop
    (``option``: a config field, as ``CaseInputs.options``; ``case``: a CaseInputs leaf)."""

    name: str
    lo: float
    hi: float
    scale: str
    where: str

    def to_unit(self, x):
        """The unit coordinate [0, 1] of value ``x``."""
        a, b, t = self._ends()
        return (self._t(x) - a) / (b - a) if t else (x - a) / (b - a)

    def from_unit(self, z, xp=np):
        """The value at unit coordinate ``z`` (``xp``: numpy or jax.numpy)."""
        a, b, t = self._ends()
        w = a + z * (b - a)
        if self.scale == "log":
            return math.copysign(1.0, self.lo) * xp.exp(w)
        if self.scale == "log1m":
            return 1.0 - xp.exp(w)
        return w

    def _t(self, x):
        if self.scale == "log":
            return np.log(abs(x))
        return np.log(1.0 - x)

    def _ends(self):
        if self.scale == "linear":
            return self.lo, self.hi, False
        a, b = float(self._t(self.lo)), float(self._t(self.hi))
        return a, b, True


def parameters(controller: str, names=None, bounds: dict | None = None) -> list[Param]:
    """The tunable parameters of ``controller`` (a registered name): ``names`` (default: every
    tunable config field, or, without any, every per-case parameter the controller reads
    except ``sigma_v``), each with its declared box unless ``bounds`` gives ``{name: (lo,
    hi)}``."""
    from sfrj.control import PRESETS

    cfg = PRESETS[controller]
    avail = {k: (*v, "option") for k, v in type(cfg).tunable.items()}
    avail.update({k: (*CASE_TUNABLE[k], "case") for k in cfg.case_params if k in CASE_TUNABLE})
    if names is None:
        names = list(type(cfg).tunable) or [k for k in cfg.case_params
                                            if k in CASE_TUNABLE and k != "sigma_v"]
    if not names:
        raise BadInput("--params", "", f"a tunable parameter of {controller} (it has none)")
    for name in bounds or {}:
        if name not in names:  # a box for a parameter not tuned would do nothing
            raise BadInput("--bounds", name, "a parameter that is tuned: " + ", ".join(names))
    out = []
    for name in names:
        if name not in avail:
            raise BadInput("--params", name, f"one of the parameters {controller} reads: "
                           + (", ".join(avail) or "none"))
        lo, hi, scale, where = avail[name]
        if bounds and name in bounds:
            lo, hi = (float(v) for v in bounds[name])
            ok = lo < hi and (scale != "log" or lo * hi > 0) and (
                scale != "log1m" or hi < 1.0)
            if not ok:
                raise BadInput(f"--bounds {name}", f"{lo}:{hi}", "lo < hi" + (
                    ", of one sign (a log scale)" if scale == "log" else "")
                    + (", hi < 1" if scale == "log1m" else ""))
        out.append(Param(name, lo, hi, scale, where))
    if len({p.name for p in out}) != len(out):
        raise BadInput("--params", ",".join(names), "each parameter once")
    return out


def parse_objective(text: str | None) -> dict[str, float]:
    """``"iae=1,band=0.5"`` -> weights (``None``: :data:`DEFAULT_OBJECTIVE`); each term of
    :data:`TERMS` at most once, each weight > 0 (a bare term: 1)."""
    if not text:
        return dict(DEFAULT_OBJECTIVE)
    out = {}
    for item in text.split(","):
        name, _, w = item.partition("=")
        name = name.strip()
        if name not in TERMS:
            raise BadInput("--objective", item, "TERM[=WEIGHT],... with TERM one of "
                           + ", ".join(TERMS))
        try:
            weight = float(w) if w.strip() else 1.0
        except ValueError:
            raise BadInput("--objective", item, "a weight that is a number >= 0") from None
        if not weight > 0.0 or not math.isfinite(weight) or name in out:
            # a zero weight would be an input that does nothing: leave the term out instead
            raise BadInput("--objective", item, "each term once, with a finite weight > 0")
        out[name] = weight
    return out


# ---------------------------------------------------------------------------------------------
# The training batch and the objective


def _case_table(spec: dict):
    """The engine's case table of every case of ``spec`` (its seed), in case-id order."""
    n = int(spec["cases"])
    return case_table(spec, np.arange(n))[list(engine_columns(spec))].reset_index(drop=True)


def evaluate(spec: dict, controller: str, values: dict | None = None, params=()) -> dict:
    """The true metrics of ``controller`` with ``values`` (name -> number of ``params``) on
    every case of ``spec``, by the campaign engine and its analysis: ``{"cases", "feasible",
    "converged", "rate", "rate_ci95", "settle_step_median", "segment_settle_step_median",
    "iae_rel_s_median"}`` (the medians over the converged feasible cases, and their segments;
    the IAE's over the feasible ones whose IAE is finite: summarize's rule) and the
    per-case table under ``"table"``."""
    values = values or {}
    spec = resolve(spec)
    table = _case_table(spec)
    name = controller
    options = {p.name: values[p.name] for p in params if p.where == "option"}
    if options:
        name = register_values(controller, options)
    for p in params:
        if p.where == "case":
            table[p.name] = float(values[p.name])
    table["controller"] = name
    spec = spec.replace(controller=name)
    cases, _ = run_table(spec, table)
    feas = cases["feasible"].to_numpy(bool)
    # the campaigns' own summary (campaigns.results.analysis.summarize) over the feasible cases
    s = summarize(cases[feas], spec["name"])

    def num(x):
        return math.nan if x is None else x

    return {"cases": len(cases), "feasible": s["cases"], "converged": s["converged"],
            "rate": num(s["rate"]), "rate_ci95": s["ci95"] if s["cases"] else None,
            "settle_step_median": num(s["settle_step_median"]),
            "segment_settle_step_median": num(s["segment_settle_step_median"]),
            "iae_rel_s_median": num(s["iae_rel_s_median"]),
            "table": cases}


def register_values(controller: str, options: dict) -> str:
    """Register ``controller``'s config with ``options`` (numbers for its tunable fields) as a
    preset of its own, ``controller~k=v,...``; returns the name."""
    from sfrj.control import PRESETS

    cfg = dataclasses.replace(PRESETS[controller], **{k: float(v) for k, v in options.items()})
    name = controller + "~" + ",".join(f"{k}={float(v)!r}" for k, v in sorted(options.items()))
    PRESETS.setdefault(name, cfg)
    return name


def _windows(table, n_steps: int, window: int) -> np.ndarray:
    """[n, n_steps] bool: the steps of each case's segments' convergence windows."""
    out = np.zeros((len(table), n_steps), bool)
    for i, seg in enumerate(table["segment_steps"]):
        ends = np.cumsum(np.asarray(seg, int))
        for b in ends:
            b = min(int(b), n_steps)
            out[i, max(b - window, 0):b] = True
    return out


def objective_terms(hist, window_mask, dt: float, tol: float):
    """The per-case smooth terms ``{"iae", "band", "limit"}`` ([n] each, module docstring) of a
    batch's histories ``hist`` (:class:`sfrj.loop.StepOut`)."""
    import jax
    import jax.numpy as jnp

    from sfrj.physics.params import U_MAX

    alive = ~hist.burnt
    cmd = hist.command
    thrust = jnp.where(alive, hist.thrust, cmd)  # after burnout: no error (NaN thrust there)
    rel = (thrust - cmd) / cmd
    a = jnp.sqrt(rel * rel + ABS_EPS ** 2) - ABS_EPS
    iae = jnp.sum(a, axis=1) * dt
    m = jnp.where(window_mask & alive, (a - tol) / tol, -1e3)
    smax = BAND_TEMP * jax.nn.logsumexp(m / BAND_TEMP, axis=1)
    band = jax.nn.sigmoid(smax / BAND_WIDTH)
    edge = jax.nn.sigmoid((jnp.abs(hist.u) - (1.0 - LIMIT_EDGE) * U_MAX)
                          / (LIMIT_WIDTH * U_MAX))
    limit = jnp.sum(jnp.where(alive, edge, 0.0), axis=1) / jnp.maximum(
        jnp.sum(alive, axis=1), 1)
    return {"iae": iae, "band": band, "limit": limit}


class _Static(NamedTuple):
    """What shapes the objective's program (hashable: ``jit``'s static argument); the batch's
    data are arguments, so a training and a held-out batch of one size share the program."""

    cfg: object  # loop.LoopConfig
    params: tuple  # Param, ...
    weights: tuple  # (term, weight), ...
    dt: float
    tol: float
    n_tail: int


def _objective(z, data, st: _Static):
    """``(total, terms)`` of unit coordinates ``z`` on the batch ``data = (ci, eq, mask,
    weight)``."""
    import jax.numpy as jnp

    q, per = _per_case(z, data, st)
    return jnp.sum(q), per


def _per_case(z, data, st: _Static):
    """``(q, terms)``: each case's share q_c of the objective (the total is their sum; the
    tail's share is the case's own ``iae`` over the tail's size where the case is among the
    worst) and the terms."""
    import jax
    import jax.numpy as jnp

    from sfrj import loop

    ci, eq, mask, weight = data
    m = ci.command.shape[0]
    opts = dict(ci.options or {})
    leaves = {}
    for i, p in enumerate(st.params):
        x = jnp.full((m,), p.from_unit(z[i], jnp))
        (opts if p.where == "option" else leaves)[p.name] = x
    c = dataclasses.replace(ci, options=opts or None, **leaves)
    hist, _ = loop.simulate(c, st.cfg, eq)
    terms = objective_terms(hist, mask, st.dt, st.tol)
    per = {k: jnp.sum(weight * v) for k, v in terms.items()}
    worst, idx = jax.lax.top_k(jnp.where(weight > 0, terms["iae"], -1.0), st.n_tail)
    per["tail"] = jnp.mean(worst)
    in_tail = jnp.zeros_like(weight).at[idx].set(1.0 / st.n_tail)
    q = jnp.zeros_like(weight)
    for k, w in st.weights:
        if w:
            q = q + w * (in_tail if k == "tail" else weight) * terms[
                "iae" if k == "tail" else k]
    return q, per


def _jitted():
    """The module's compiled functions (made on first use: importing this module imports no
    JAX)."""
    global _FUNCS
    if _FUNCS is None:
        import jax
        import jax.numpy as jnp

        def forward(z, data, st, clip):
            # the value and terms from the jvp's own primal (unbatched under vmap): the loop
            # runs once for the primal and once per tangent, not a second time for the value
            def jvp(t):
                return jax.jvp(lambda x: _per_case(x, data, st), (z,), (t,), has_aux=True)
            q, dq, per = jax.vmap(jvp, out_axes=(None, 0, None))(jnp.eye(z.shape[0]))
            g, n_clipped = _clipped_sum(dq, clip)
            return jnp.sum(q), per, g, n_clipped

        def reverse(z, data, st, clip):
            # per-case clipping needs per-case gradients, which reverse mode does not give
            (v, per), g = jax.value_and_grad(_objective, has_aux=True)(z, data, st)
            return v, per, g, jnp.asarray(0)

        _FUNCS = {"value": jax.jit(_objective, static_argnums=2),
                  "forward": jax.jit(forward, static_argnums=2),
                  "reverse": jax.jit(reverse, static_argnums=2)}
    return _FUNCS


_FUNCS = None


def _clipped_sum(dq, clip):
    """The gradient sum_c g_c of per-case gradients ``dq`` [n_params, n_cases], each case's
    vector clipped to ``clip`` times the median norm of the cases that move (per-sample
    clipping; non-finite ones dropped; ``clip`` <= 0: the exact sum). Returns ``(g, n_clipped)``.

    Why: a case whose closed loop cycles between the travel limits (a limit cycle) has a
    sensitivity that grows exponentially with the horizon (measured on the joint ensemble:
    gradient norms ~1e24 in unit coordinates from a few such cases); the exact sum is then
    a few cases' noise, and Adam, which normalizes the step, follows its sign."""
    import jax.numpy as jnp

    norm = jnp.sqrt(jnp.sum(dq * dq, axis=0))
    finite = jnp.isfinite(norm)
    moving = finite & (norm > 0)
    med = jnp.nanmedian(jnp.where(moving, norm, jnp.nan))
    cap = jnp.where(jnp.isfinite(med), clip * med, jnp.inf)
    scale = jnp.where(finite, jnp.minimum(1.0, cap / jnp.where(norm > 0, norm, 1.0)), 0.0)
    scale = jnp.where(clip > 0, jnp.where(finite, scale, 0.0), 1.0)
    g = jnp.sum(jnp.where(finite | (clip <= 0), dq, 0.0) * scale, axis=1)
    return g, jnp.sum((scale < 1.0) & moving)


def _point(z):
    """The unit coordinates as a fresh host-made array: a point that came out of a gradient is
    replicated over the loop's devices (its sharding), and ``jit`` would compile the objective
    again for that placement (measured: 16-21 s a time, once per run, inside the budget)."""
    import jax.numpy as jnp

    return jnp.asarray(np.asarray(z, np.float64))


class Problem:
    """A tuning problem: the training batch of ``spec`` for ``controller``, the parameters and
    the objective's weights; :meth:`value` and :meth:`value_and_grad` of the unit coordinates
    (each one compiled program per batch shape, reused by every call and every problem of that
    shape)."""

    def __init__(self, spec: dict, controller: str, params: list[Param], weights: dict):
        import jax.numpy as jnp

        from sfrj import loop

        self.spec, self.controller, self.params, self.weights = spec, controller, params, weights
        spec = spec.replace(controller=controller)
        table = _case_table(spec)
        table["controller"] = controller
        n = len(table)
        # the feasible training cases, as the engine decides them for the initial controller
        base = evaluate(spec, controller)["table"]
        feas = base["feasible"].to_numpy(bool)
        n_pad = loop.preferred_batch(n) - n
        rows = np.r_[np.arange(n), np.full(n_pad, n - 1)]
        padded = table.iloc[rows].reset_index(drop=True)
        cmd = None
        eq = engine.spec_equilibrium(spec)
        if spec["commands"]["rule"] == "reachable-fraction":
            cmd = engine.fraction_commands(spec, padded, eq)
        cfg, ci = engine.program(spec, controller, padded, cmd)
        weight = np.r_[feas.astype(float), np.zeros(n_pad)]
        self.n_cases, self.n_feasible = n, int(feas.sum())
        if self.n_feasible == 0:
            raise BadInput("cases", n, "training draws with at least one feasible case")
        conv = spec["convergence"]
        mask = jnp.asarray(_windows(padded, int(spec["steps"]), int(conv["window"])))
        self._data = (ci, eq, mask, jnp.asarray(weight / weight.sum()))
        self._static = _Static(cfg, tuple(params), tuple(sorted(weights.items())),
                               float(spec["dt_s"]), float(conv["tol"]),
                               max(1, math.ceil(TAIL_SHARE * self.n_feasible)))
        self.n_params = len(params)
        self.z0 = np.array([p.to_unit(self.initial(p)) for p in params], float)
        self.mode = "forward" if self.n_params <= FORWARD_MAX else "reverse"

    def value(self, z):
        """``(objective, terms)`` at unit coordinates ``z``."""
        return _jitted()["value"](_point(z), self._data, self._static)

    def initial(self, p: Param) -> float:
        """The parameter's value before tuning: the config's field, or the spec's per-case value
        (its nominal: the mean or value of its law)."""
        from sfrj.control import PRESETS

        if p.where == "option":
            return float(getattr(PRESETS[self.controller], p.name))
        law = self.spec["params"][p.name]
        if law["dist"] in ("lognormal", "triangular", "choice"):  # the median
            f = frozen(law)
            if f is not None:
                return float(f.ppf(0.5))
            return float(law["values"][0] if law["dist"] == "choice" else
                         law.get("median", law.get("lo")))
        return float(law.get("value", law.get("mean", (law.get("lo", 0) + law.get("hi", 0)) / 2)))

    def values(self, z) -> dict:
        """Natural values of unit coordinates ``z``."""
        return {p.name: float(p.from_unit(float(z[i]))) for i, p in enumerate(self.params)}

    def value_and_grad(self, z, clip: float = 0.0):
        """``(objective, terms, gradient in unit coordinates, cases clipped)`` in :attr:`mode`
        (a reverse mode that meets a ``lax.while_loop`` turns to forward). ``clip`` > 0: each
        case's gradient clipped to that many times the median case's (forward mode only;
        :func:`_clipped_sum`); 0: the exact gradient."""
        import jax.numpy as jnp

        z = _point(z)
        c = jnp.asarray(float(clip))
        try:
            return _jitted()[self.mode](z, self._data, self._static, c)
        except Exception as exc:  # reverse mode through a while_loop: forward instead
            if self.mode != "reverse" or "while_loop" not in str(exc):
                raise
            self.mode = "forward"
            return _jitted()["forward"](z, self._data, self._static, c)


# ---------------------------------------------------------------------------------------------
# Methods


def _record(rows, method, it, evals, t0, v, per, z, prob, extra=None):
    row = {"method": method, "iteration": it, "evaluations": evals,
           "wall_s": time.perf_counter() - t0, "objective": float(v)}
    row.update({f"term_{k}": float(x) for k, x in per.items()})
    row.update({f"param_{k}": x for k, x in prob.values(z).items()})
    row.update(extra or {})
    rows.append(row)


def _over(t0: float, budget_s: float | None) -> bool:
    """Whether a method started at ``t0`` has spent its wall-time budget (None: no budget)."""
    return budget_s is not None and time.perf_counter() - t0 >= budget_s


def run_gradient(prob: Problem, iterations: int, lr: float = 0.05,
                 clip: float = 0.0, budget_s: float | None = None) -> tuple[np.ndarray, list]:
    """Adam (optax) on the unit coordinates, projected onto [0, 1]; returns the best point seen
    and the history rows (one per gradient evaluation). At most ``iterations`` steps, and none
    started after ``budget_s`` seconds of wall time (the first always runs)."""
    import jax.numpy as jnp
    import optax

    opt = optax.adam(lr)
    z = jnp.asarray(prob.z0)
    state = opt.init(z)
    rows, best, best_v = [], np.asarray(z), math.inf
    t0 = time.perf_counter()
    evals = 0
    for it in range(iterations):
        if it and _over(t0, budget_s):
            break
        v, per, g, n_clipped = prob.value_and_grad(z, clip)
        v = float(v)
        evals += 1
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        _record(rows, "gradient", it, evals, t0, v, per, np.asarray(z), prob,
                {"grad_norm": float(jnp.linalg.norm(g)), "mode": prob.mode,
                 "cases_clipped": int(n_clipped)})
        if v < best_v:
            best, best_v = np.asarray(z), v
        upd, state = opt.update(g, state, z)
        z = jnp.clip(optax.apply_updates(z, upd), 0.0, 1.0)
    return best, rows


def run_cmaes(prob: Problem, iterations: int, seed: int = 0, sigma0: float = 0.2,
              budget_s: float | None = None):
    """CMA-ES (the ``cmaes`` library, the implementation Optuna's CmaEsSampler wraps; Optuna
    4.9 deprecated that sampler's ``x0`` and ``sigma0``, so it is driven here by ask/tell)
    started at the initial point with step ``sigma0`` in the unit box, ``iterations``
    evaluations (the last generation cut at the budget), none started after ``budget_s``
    seconds."""
    from cmaes import CMA

    n = prob.n_params
    opt = CMA(mean=np.asarray(prob.z0, float), sigma=sigma0,
              bounds=np.array([[0.0, 1.0]] * n), seed=seed,
              population_size=max(4 + int(3 * math.log(n)), 4))
    rows, best, best_v = [], np.asarray(prob.z0), math.inf
    t0 = time.perf_counter()
    evals = 0
    while evals < iterations:
        told = []
        for _ in range(opt.population_size):
            z = opt.ask()
            v, per = prob.value(z)
            v = float(v)
            _record(rows, "cmaes", evals, evals + 1, t0, v, per, z, prob)
            evals += 1
            told.append((z, v if math.isfinite(v) else 1e30))
            if v < best_v:
                best, best_v = z, v
            if evals >= iterations or _over(t0, budget_s):
                break
        if _over(t0, budget_s):
            break
        if len(told) == opt.population_size:
            opt.tell(told)
    return best, rows


def run_tpe(prob: Problem, iterations: int, seed: int = 0, budget_s: float | None = None):
    """Optuna's TPE sampler on the unit box, the initial point its first trial, ``iterations``
    trials (none started after ``budget_s`` seconds: Optuna's ``timeout``)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    names = [f"z_{p.name}" for p in prob.params]
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=seed))
    study.enqueue_trial({n: float(v) for n, v in zip(names, prob.z0, strict=True)})
    rows = []
    t0 = time.perf_counter()

    def obj(trial):
        z = np.array([trial.suggest_float(n, 0.0, 1.0) for n in names])
        v, per = prob.value(z)
        v = float(v)
        _record(rows, "tpe", trial.number, trial.number + 1, t0, v, per, z, prob)
        return v if math.isfinite(v) else 1e30

    study.optimize(obj, n_trials=1)  # the first trial always runs (Optuna's timeout may not)
    left = None if budget_s is None else budget_s - (time.perf_counter() - t0)
    if iterations > 1 and (left is None or left > 0):
        study.optimize(obj, n_trials=iterations - 1, timeout=left)
    best = np.array([study.best_params[n] for n in names])
    return best, rows


# ---------------------------------------------------------------------------------------------
# The controller file


# ---------------------------------------------------------------------------------------------
# The whole run


def tune(spec: dict, controller: str, *, params=None, bounds=None, objective=None,
         methods=("gradient",), iterations: int = 50, holdout_seed: int | None = None,
         holdout_cases: int | None = None, lr: float = 0.05, clip: float | None = None, out=None,
         progress=None, budget_s: float | None = None, overwrite: bool = True) -> dict:
    """Tune ``controller`` over the draws of the resolved ``spec`` (module docstring).

    Parameters
    ----------
    spec : str, path or dict
        A built-in name, a TOML spec file or a spec dict (not a grid); its ``cases`` and
        ``seed`` are the training draws.
    controller : str
        A registered controller name.
    params, bounds : see :func:`parameters`
    objective : dict or str
        Term weights (:func:`parse_objective`).
    methods : names of :data:`METHODS`
    iterations : gradient steps, and the trials of each Optuna method
    holdout_seed, holdout_cases : the held-out draws (default: seed + 1, the same count)
    lr, clip : the gradient method's Adam step (unit box) and per-case clipping factor
        (:func:`_clipped_sum`; 0: the exact gradient; None: :data:`CLIP` in forward mode).
        Reverse mode (more than :data:`FORWARD_MAX` parameters) gives the exact gradient only:
        a ``clip`` > 0 there is refused
    out : results folder: ``<method>.toml`` (a controller file), ``history.parquet``,
        ``summary.json``, ``tune.png`` (written atomically)
    budget_s : each method's wall-time budget [s] (None: ``iterations`` alone); a method
        stops at whichever comes first, so methods compare at equal wall time
    overwrite : with False, refuse (BadInput ``--out``, before any work) an ``out`` that exists
        and is not empty (``sfrj tune`` without ``--overwrite``); either way :data:`OUTPUTS`
        already there are removed when the new files are written, so none of an earlier run
        stays beside them

    Returns
    -------
    dict : the summary (``summary.json``)
    """
    spec = resolve(spec)  # a built-in name, a TOML path, or a (raw or resolved) spec dict
    if spec.get("grid"):
        raise BadInput("spec", spec["name"], "a campaign without [grid] (tune one controller)")
    weights = parse_objective(objective) if not isinstance(objective, dict) else objective
    plist = parameters(controller, params, bounds)
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods or len(set(methods)) != len(methods):
        raise BadInput("--method", ",".join(bad or methods), "one or more of "
                       + ", ".join(METHODS) + ", each once")
    if iterations < 1:
        raise BadInput("--iterations", iterations, "an integer >= 1")
    if budget_s is not None and not (math.isfinite(budget_s) and budget_s > 0):
        raise BadInput("--budget-s", budget_s, "a number of seconds > 0")
    if out is not None:
        check_out(Path(out), overwrite)
    held = spec.replace(seed=int(spec["seed"]) + 1 if holdout_seed is None else int(holdout_seed),
                        cases=int(holdout_cases or spec["cases"]))
    if held["seed"] == spec["seed"]:
        raise BadInput("--holdout-seed", held["seed"], f"a seed other than the training "
                       f"seed {spec['seed']}")
    _check_holdout_draws(spec)
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    if len(plist) > FORWARD_MAX and clip and "gradient" in methods:
        raise BadInput("--clip", clip, f"0 or left out with {len(plist)} parameters (reverse "
                       f"mode, more than {FORWARD_MAX}: no per-case gradients to clip)")
    prob = Problem(spec, controller, plist, weights)
    t_setup = time.perf_counter() - t0
    if clip is None:
        clip = CLIP if prob.mode == "forward" else 0.0
    say(f"training: {prob.n_cases} draws ({prob.n_feasible} feasible), {len(plist)} "
        f"parameters, setup {t_setup:.1f} s")
    results, rows = {}, []
    initial = {p.name: prob.initial(p) for p in plist}
    t = time.perf_counter()
    v0, _ = prob.value(prob.z0)
    v0 = float(v0)
    t_first = time.perf_counter() - t
    t = time.perf_counter()
    float(prob.value(prob.z0)[0])
    t_forward = time.perf_counter() - t
    t_grad = None
    if budget_s is not None and "gradient" in methods:
        # at equal wall time the methods start warm: the forward program is compiled above
        # (the initial objective), the gradient's here, neither inside a budget
        t = time.perf_counter()
        float(prob.value_and_grad(prob.z0, clip)[0])
        t_grad = time.perf_counter() - t
    for method in methods:
        t = time.perf_counter()
        if method == "gradient":
            best, r = run_gradient(prob, iterations, lr, clip, budget_s=budget_s)
        elif method == "cmaes":
            best, r = run_cmaes(prob, iterations, budget_s=budget_s)
        else:
            best, r = run_tpe(prob, iterations, budget_s=budget_s)
        wall = time.perf_counter() - t
        rows += r
        vals = prob.values(best)
        train = float(prob.value(best)[0])
        results[method] = {"values": vals, "train_objective": train, "wall_s": wall,
                           "evaluations": len(r)}
        say(f"{method}: objective {v0:.6g} -> {train:.6g} in {len(r)} evaluations, "
            f"{wall:.1f} s")
    # the held-out truth, by the campaign engine
    held_prob = Problem(held, controller, plist, weights)
    truth = {"initial": _truth(held, controller, initial, plist)}
    truth["initial"]["objective"] = float(held_prob.value(held_prob.z0)[0])
    for res in results.values():
        z = np.array([p.to_unit(res["values"][p.name]) for p in plist])
        tr = _truth(held, controller, res["values"], plist)
        tr["objective"] = float(held_prob.value(z)[0])
        res["holdout"] = tr
    summary = {
        "spec": spec["name"], "spec_hash": spec_hash(spec), "controller": controller,
        "params": [dataclasses.asdict(p) for p in plist], "objective": weights,
        "initial": initial, "training": {"seed": int(spec["seed"]), "cases": prob.n_cases,
                                         "feasible": prob.n_feasible},
        "holdout": {"seed": held["seed"], "cases": held["cases"], "initial": truth["initial"]},
        "gradient_mode": prob.mode, "gradient_clip": clip if "gradient" in methods else None,
        "iterations": iterations, "budget_s": budget_s,
        "timing_s": {"setup": t_setup, "first_forward": t_first, "forward": t_forward,
                     **({"first_gradient": t_grad} if t_grad is not None else {})},
        "methods": results,
    }
    if out is not None:
        _write(Path(out), summary, rows, spec, controller, plist)
    return summary


def _check_holdout_draws(spec: dict) -> None:
    """Inert (exit 2) where the held-out draws (the spec with another seed) would equal the
    training draws: no parameter drawn from the seed (every law fixed, or given by an explicit
    design's column) and commands not drawn (``reachable-uniform``), so that another seed moves
    only the excitation (and sensor) noise, and the held-out truth would be measured on the very
    cases the optimiser saw."""
    columns = set((spec.get("design") or {}).get("columns") or ())
    if spec["commands"]["rule"] == "reachable-uniform" or set(random_params(spec)) - columns:
        return
    field = "design" if spec.get("design") else "params"
    why = ("its design gives every random parameter" if spec.get("design")
           else "every law is fixed")
    raise Inert(field, "<no input drawn from the seed>",
                "a random law that the seed draws (normal, truncnorm, uniform, ...: not a design "
                'column) or commands.rule = "reachable-uniform": sfrj tune\'s held-out draws are '
                f"the spec's with another seed (--holdout-seed), and here {why}, so they would "
                "be the training draws (only the excitation noise differs)")


def _truth(spec, controller, values, plist) -> dict:
    r = evaluate(spec, controller, values, plist)
    r.pop("table")
    return r


def check_out(out: Path, overwrite: bool) -> None:
    """Refuse (BadInput ``--out``) an ``out`` that is a file, or, without ``overwrite``, a
    folder that holds anything (an earlier run's files, or others)."""
    if out.exists() and not out.is_dir():
        raise BadInput("--out", str(out), "a folder (this is a file)")
    if overwrite or not out.exists():
        return
    held = sorted(p.name for p in out.iterdir())
    if held:
        shown = ", ".join(held[:4]) + (", ..." if len(held) > 4 else "")
        raise BadInput("--out", str(out), f"a new or empty folder, or --overwrite to replace "
                       f"sfrj tune's files there (it holds {shown})")


def _write(out: Path, summary: dict, rows: list, spec: dict, controller: str, plist) -> None:
    import pandas as pd

    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUTS:  # an earlier run's files (another method's controller file, say)
        (out / name).unlink(missing_ok=True)
    for method, res in summary["methods"].items():
        prov = {"spec": spec["name"], "spec_hash": summary["spec_hash"],
                "training_seed": summary["training"]["seed"],
                "training_cases": summary["training"]["cases"],
                "holdout_seed": summary["holdout"]["seed"],
                "objective": ",".join(f"{k}={v!r}" for k, v in summary["objective"].items()),
                "method": method, "iterations": summary["iterations"],
                **({"budget_s": summary["budget_s"]} if summary["budget_s"] else {}),
                "train_objective": res["train_objective"],
                "holdout_objective": res["holdout"]["objective"],
                "holdout_rate": res["holdout"]["rate"]}
        text = controller_file_text(controller, res["values"], plist, prov)
        atomic_write_bytes(out / f"{method}.toml", text.encode())
    history = pd.DataFrame(rows)
    atomic_write_parquet(out / "history.parquet", history)
    atomic_write_json(out / "summary.json", summary)

    tune_figure(history, out / "tune.png")
