"""The declared fields of a campaign spec (docs/contracts.md §4): every key's type, range, unit,
default and prerequisite ("needs"), the leaf checks that refuse a bad value naming its dotted
field, and the spec-level facts derived from a resolved spec alone (which effect magnitudes it
samples, which parameters are random, its canonical JSON and hash).

:mod:`campaigns.specs.spec` resolves a raw spec with these tables; :mod:`campaigns.specs.schema`
publishes them as pydantic models, the JSON Schema and the key table of docs/contracts.md §4.5.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

from sfrj.control import PRESETS
from sfrj.physics.params import ALPHA_NOMINAL, ALTITUDE_NOMINAL_M, ETA_C_NOMINAL, MACH_0

from ..core.atomic import json_default
from ..model import plant_inputs

#: per-case scalar parameters: nominal value, lo, hi, whether lo is open, unit. The physical
#: ranges are the model's validated ones (campaigns.model.plant_inputs, docs/contracts.md §7): the plant and the
#: shipped table hold over 20-40 km at Mach 2.5-3.8 (the paper's envelope is 23-36 km).
PARAMS: dict[str, tuple[float, float | None, float | None, bool, str]] = {
    "alpha": (ALPHA_NOMINAL, plant_inputs.ALPHA[0], plant_inputs.ALPHA[1], True, ""),
    "eta_c": (ETA_C_NOMINAL, plant_inputs.ETA_C[0], plant_inputs.ETA_C[1], True, ""),
    "altitude_m": (ALTITUDE_NOMINAL_M, plant_inputs.ALTITUDE_KM[0] * 1e3,
                   plant_inputs.ALTITUDE_KM[1] * 1e3, False, "m"),
    "lam": (0.999, 0.0, 1.0, True, ""),
    "R_theta": (1e2, 0.0, None, True, ""),
    "R_1": (1.0, 0.0, None, True, ""),
    "R_2": (1.0, 0.0, None, True, ""),
    "sigma_v": (1e-3, 0.0, None, False, ""),
}


#: per-case magnitudes of the plant effects (docs/dynamics.md): nominal, lo, hi, lo_open, unit,
#: and the [effects] switch that needs them. A resolved spec has them in ``params`` only when
#: that effect is on (so specs without effects resolve, hash and sample exactly as before).
EFFECT_PARAMS: dict[str, tuple[float, float | None, float | None, bool, str, str]] = {
    "altitude_end_m": (ALTITUDE_NOMINAL_M, plant_inputs.ALTITUDE_KM[0] * 1e3,
                       plant_inputs.ALTITUDE_KM[1] * 1e3, False, "m", "ramp"),
    "mach_end": (MACH_0, plant_inputs.MACH[0], plant_inputs.MACH[1], False, "", "ramp"),
    "tau_a_s": (0.0, 0.0, 5.0, False, "s", "actuator"),
    "rate_mm_s": (1e9, 0.0, 1e9, True, "mm/s", "actuator"),
    "k_e": (1.0, 0.0, 10.0, True, "", "actuator"),
    "kappa_m2_s": (1e-7, 0.0, 1e-4, True, "m^2/s", "fuel_lag"),
    "beta": (0.0, 0.0, 1.0, False, "", "fuel_lag"),
    "noise_p_t4": (0.0, 0.0, 0.5, False, "", "sensors"),
    "noise_X_CO": (0.0, 0.0, 0.5, False, "", "sensors"),
    "noise_thrust": (0.0, 0.0, 0.5, False, "", "sensors"),
    "tau_p_t4_s": (0.0, 0.0, 10.0, False, "s", "sensors"),
    "tau_X_CO_s": (0.0, 0.0, 10.0, False, "s", "sensors"),
    "tau_thrust_s": (0.0, 0.0, 10.0, False, "s", "sensors"),
    "fault_step": (500.0, 0.0, 1e7, False, "steps", "faults"),
    "fault_ke": (1.0, 0.0, 10.0, True, "", "effectiveness"),
    "fault_throat": (0.0, -0.5, 0.5, False, "", "throat"),
    # the normalization bounds' own model (effects.bounds_model = "model", docs/dynamics.md §4.1)
    "model_alpha": (ALPHA_NOMINAL, plant_inputs.ALPHA[0], plant_inputs.ALPHA[1], True, "",
                    "bounds_model"),
    "model_eta_c": (ETA_C_NOMINAL, plant_inputs.ETA_C[0], plant_inputs.ETA_C[1], True, "",
                    "bounds_model"),
}


#: what each parameter is (the schema's descriptions, docs/contracts.md §4.5)
PARAM_HELP = {
    "alpha": "regression-law coefficient alpha", "eta_c": "combustion efficiency",
    "altitude_m": "geometric altitude (the start of a ramp)", "lam": "RLS forgetting factor",
    "R_theta": "RLS initial information (P_0 = I / R_theta)", "R_1": "LQI state weight (x I)",
    "R_2": "LQI input weight", "sigma_v": "excitation on u (a std, or a variance with "
    "noise_variance)", "altitude_end_m": "altitude at the end of the ramp",
    "mach_end": "Mach at the end of the ramp", "tau_a_s": "actuator time constant",
    "rate_mm_s": "actuator rate limit", "k_e": "cowl effectiveness (actuator gain)",
    "kappa_m2_s": "fuel thermal diffusivity (lag tau = kappa / rdot^2)",
    "beta": "instant share of the regression (fuel lag)",
    "noise_p_t4": "relative noise std of p_t4", "noise_X_CO": "relative noise std of X_CO",
    "noise_thrust": "relative noise std of the thrust", "tau_p_t4_s": "p_t4 sensor lag",
    "tau_X_CO_s": "X_CO sensor lag", "tau_thrust_s": "thrust sensor lag",
    "fault_step": "step of the faults", "fault_ke": "effectiveness factor after the fault",
    "fault_throat": "relative throat-radius change after the fault (deposition < 0)",
    "model_alpha": "alpha of the normalization bounds' model",
    "model_eta_c": "eta_c of the normalization bounds' model",
}


#: an effect magnitude's switch (EFFECT_PARAMS' last column) as users write it
SWITCH_TEXT = {"ramp": 'effects.trajectory = "ramp"',
               "effectiveness": 'effects.faults = ["effectiveness"]',
               "throat": 'effects.faults = ["throat"]',
               "faults": "effects.faults (non-empty)",
               "bounds_model": 'effects.bounds_model = "model"'}


TRAJECTORIES = ("constant", "ramp", "table")


#: parameters the one-at-a-time sweep may vary (the DMAC hyperparameters)
SWEEPABLE = ("lam", "R_theta", "R_1", "R_2", "sigma_v")


#: the controller presets of the package (sfrj.control.PRESETS at import; user controllers,
#: registered later, are checked by campaigns.model.controllers)
CONTROLLERS = tuple(PRESETS)


EQUILIBRIA = ("table", "cantera")


HISTORIES = ("all", "none")


DISTS = ("normal", "truncnorm", "uniform", "fixed", "lognormal", "beta", "triangular", "choice")


RULES = ("fixed", "reachable-uniform", "reachable-fraction")


#: controller_options: the ControllerConfig fields a spec may override, and their allowed values
#: (noise_variance, gain: DMAC; gain_scale: the PI kinds, a number > 0, docs/controller.md §12;
#: input_lags, output_lags: dmac-incr, integers in [1, 4], docs/controller.md §13.4)
CONTROLLER_OPTIONS = {"noise_variance": (bool, None), "gain": (str, ("hewer", "sda")),
                      "gain_scale": (float, None), "input_lags": (int, None),
                      "output_lags": (int, None)}


MARGIN_MODES = ("width", "relative")


SPEC_FORMAT = 1


def type_name(t) -> str:
    return {str: "a string", int: "an integer", float: "a number", bool: "a boolean",
            dict: "a table", list: "a list"}[t]


#: ``{"dist": "same_as", "param": P}``: the parameter takes P's value in every case (the default
#: end of an altitude ramp is its start)
SAME_AS = {"altitude_end_m": "altitude_m"}


def effect_needs(effects: dict | None) -> set[str]:
    """The switches of a resolved ``[effects]`` that need magnitudes in ``params``."""
    if not effects:
        return set()
    needs = {k for k in ("actuator", "fuel_lag", "sensors") if effects[k]}
    if effects.get("bounds_model") == "model":
        needs.add("bounds_model")
    if effects["trajectory"] == "ramp":
        needs.add("ramp")
    if effects["faults"]:
        needs.add("faults")
        needs |= set(effects["faults"]) & {"effectiveness", "throat"}
    return needs


def active_effect_params(spec: dict) -> list[str]:
    """The effect magnitudes a resolved spec samples (in :data:`EFFECT_PARAMS` order)."""
    needs = effect_needs(spec.get("effects"))
    return [name for name, row in EFFECT_PARAMS.items() if row[5] in needs]


#: the effects' switches at their defaults (an [effects] key at its default changes nothing)
EFFECT_DEFAULTS = {"trajectory": "constant", "bounds": "follow", "knots": 17, "actuator": False,
                    "actuator_delay_steps": 0, "fuel_lag": False, "sensors": False,
                    "sensor_delay_steps": [0, 0, 0], "faults": [], "bounds_model": "nominal"}


#: the controller parameters of [params] and [sweep] that some kind does not read
#: (ControllerConfig.case_params)
CONTROLLER_PARAMS = ("lam", "R_theta", "R_1", "R_2", "sigma_v")


#: what each controller option does (the schema's descriptions, docs/contracts.md §4.5)
OPTION_HELP = {
    "noise_variance": "read sigma_v as a variance (true: the paper's N(0, sigma_v I)) or a "
                      "standard deviation",
    "gain": "hewer (warm Hewer + certificate, SDA-30 fallback) or sda (SDA-30 with the "
            "acceptance test at every step)",
    "gain_scale": "both PI gains times this factor (the PI family), > 0",
    "input_lags": "input increments in the incremental DMAC's regressor (1-4)",
    "output_lags": "output increments in the incremental DMAC's regressor (1-4)",
}


def presets_where(pred) -> str:
    """The presets whose config satisfies ``pred``, as users read them."""
    return ", ".join(name for name, c in PRESETS.items() if pred(c))


def _needs_table() -> dict[str, str]:
    """Each input's prerequisite in words (docs/contracts.md §4.3, §4.5): what
    :func:`inert_inputs` refuses it without. Declared once: the schema's ``needs``, the key
    table and the refusals' messages come from here."""
    kinds = presets_where
    out = {f"params.{k}": f"a controller that reads it ({kinds(lambda c, k=k: k in type(c).case_params)})"
           for k in CONTROLLER_PARAMS}
    for name, row in EFFECT_PARAMS.items():
        out[f"params.{name}"] = SWITCH_TEXT.get(row[5], f"effects.{row[5]} = true")
    out["params.fault_step"] += ", and a law whose whole support is <= steps - 1"
    out["params.fault_ke"] += " and a law whose support is not just {1}"
    out["params.fault_throat"] += " and a law whose support is not just {0}"
    out["params.altitude_m"] = ('effects.trajectory other than "table", or commands.rule = '
                                '"reachable-uniform" (a trajectory table sets the altitude)')
    out["sweep"] = ("a controller that reads the swept params (lam, R_theta, R_1, R_2: "
                    f"{kinds(lambda c: 'lam' in type(c).case_params)}; sigma_v: any)")
    for key in CONTROLLER_OPTIONS:
        out[f"controller_options.{key}"] = (
            "a controller whose config has it ("
            + kinds(lambda c, k=key: k in {f.name for f in dataclasses.fields(c)}) + ")")
    out["controller_options.noise_variance"] += ", and params.sigma_v > 0 (the excitation)"
    moving = ('effects.trajectory = "ramp" (whose end differs from its start: '
              'params.altitude_end_m or params.mach_end) or "table"')
    out.update({
        "effects.actuator_delay_steps": "effects.actuator = true",
        "effects.sensor_delay_steps": "effects.sensors = true",
        "effects.knots": moving,
        "effects.bounds": f"{moving}, and a controller whose normalization follows the "
                          f"envelope ({kinds(lambda c: c.follows_bounds())})",
        "effects.bounds_model": "a controller that normalizes by the bounds "
                                f"({kinds(lambda c: c.uses_bounds)})",
        "effects.faults": '"effectiveness" and "stuck": effects.actuator = true',
        "effects.trajectory_table": 'effects.trajectory = "table"',
        "effects.actuator": "params.tau_a_s > 0, params.rate_mm_s < 1e9, params.k_e other than 1, "
                            "effects.actuator_delay_steps > 0 or an actuator fault (an ideal "
                            "actuator passes u through unchanged)",
        "effects.sensors": "a sensor noise, lag or delay other than 0 (ideal sensors measure the "
                           "plant's output unchanged)",
        "effects.trajectory": '"ramp": params.altitude_end_m or params.mach_end other than its '
                              'start (a ramp that ends where it starts is the constant flight)',
        "table": 'equilibrium = "table"',
    })
    return out


NEEDS = _needs_table()


def support_is(dist: dict, x: float) -> bool:
    """Whether a resolved parameter law takes the value ``x`` alone (its whole support is
    {x}): fixed at x, or a law collapsed onto x (zero spread, an empty interval, one value)."""
    kind = dist["dist"]
    if kind == "fixed":
        return dist["value"] == x
    if kind == "normal":
        return dist["std"] == 0 and dist["mean"] == x
    if kind == "lognormal":
        return dist["sigma"] == 0 and dist["median"] == x
    if kind in ("truncnorm", "uniform", "beta", "triangular"):
        return dist["lo"] == dist["hi"] == x
    if kind == "choice":
        return all(v == x for v in dist["values"])
    return False


def support_max(dist: dict) -> float:
    """The largest value a resolved parameter law can take (inf for a normal or lognormal law)."""
    if dist["dist"] == "fixed":
        return dist["value"]
    if dist["dist"] == "choice":
        return max(dist["values"])
    if dist["dist"] == "lognormal" and dist["sigma"] == 0:
        return dist["median"]
    return dist.get("hi", math.inf)


def sweep_points(spec: dict) -> list[tuple[str, float]]:
    """The sweep's points in order: ``[(param, value), ...]`` (empty without a sweep)."""
    return [(k, v) for k, vals in (spec.get("sweep") or {}).items() for v in vals]


def canonical_json(spec) -> str:
    """The spec as canonical JSON (sorted keys, no spaces): what :func:`spec_hash` hashes (a
    resolved spec's nodes as their plain dicts)."""
    return json.dumps(spec, sort_keys=True, separators=(",", ":"), default=json_default)


def spec_hash(spec: dict) -> str:
    """sha256 (hex) of the canonical JSON of a resolved spec."""
    return hashlib.sha256(canonical_json(spec).encode()).hexdigest()


#: spec fields a grid axis may vary (docs/studies.md §1): top-level keys, and prefixes of dotted
#: ones. The others (cases, seed, steps, chunk, histories, convergence, ...) are the campaign's.
GRID_KEYS = ("controller", "mach", "dt_s", "equilibrium")


GRID_PREFIXES = ("params.", "effects.", "controller_options.", "commands.")


def random_params(spec: dict) -> list[str]:
    """The parameters a resolved spec draws at random, in sampling order (:data:`PARAMS`, then
    the active effect magnitudes): every law that :func:`frozen` does not reduce to a constant,
    except ``same_as`` (a copy of another draw). These are the columns of a space-filling
    design and the default inputs of a sensitivity analysis (docs/studies.md §2, §4)."""
    names = [*PARAMS, *active_effect_params(spec)]
    out = []
    for name in names:
        dist = spec["params"].get(name)
        if dist is None or dist["dist"] == "same_as" or is_constant(dist):
            continue
        out.append(name)
    return out


def saltelli_problem(spec: dict) -> dict:
    """The SALib problem of a resolved spec: ``{"num_vars": D, "names": random_params(spec),
    "bounds": [[0, 1]] * D}`` (the unit cube; each column is mapped by its law's ``ppf``).

    One definition for the design (``sampling = "saltelli"``: :func:`campaigns.sampling.designs.unit_design`,
    docs/studies.md §2) and the analysis (docs/studies.md §4: ``SALib.analyze.sobol.analyze(
    problem, Y, calc_second_order=False)`` on the case table sorted by ``case_id``)."""
    names = random_params(spec)
    return {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}


#: the columns the engine's ``run_chunk`` reads, in order
ENGINE_COLUMNS = ("case_id", "seed", "alpha", "eta_c", "altitude_m", "commands_N",
                  "segment_steps", "controller", "lam", "R_theta", "R_1", "R_2", "sigma_v")


def engine_columns(spec) -> tuple[str, ...]:
    """The columns ``run_chunk`` reads for ``spec``: :data:`ENGINE_COLUMNS` and the active
    effect magnitudes (and the command fractions of the ``reachable-fraction`` rule)."""
    extra = tuple(active_effect_params(spec))
    if spec["commands"]["rule"] == "reachable-fraction":
        extra += ("command_fractions",)
    return ENGINE_COLUMNS + extra


def is_constant(dist: dict) -> bool:
    """Whether a resolved law (not ``same_as``) takes one value only: ``fixed``, a zero spread
    (normal, truncnorm: std = 0; lognormal: sigma = 0), an empty interval (uniform, beta,
    triangular: lo = hi) or one distinct value (choice). :func:`frozen` is None for these."""
    kind = dist["dist"]
    if kind == "fixed":
        return True
    if kind in ("normal", "truncnorm"):
        return dist["std"] == 0
    if kind == "lognormal":
        return dist["sigma"] == 0
    if kind in ("uniform", "beta", "triangular"):
        return dist["hi"] == dist["lo"]
    if kind == "choice":
        return len(set(dist["values"])) == 1
    return False


class ChoiceLaw:
    """The discrete law of ``{dist = "choice", values = [...], weights = [...]}`` with the
    methods of a frozen ``scipy.stats`` law that the sampler and the quantile map call: ``ppf``,
    ``isf``, ``rvs``, ``cdf``, ``sf``.

    The values are sorted (ties keep their order) so that the quantile is monotone; the weights
    (equal when absent) are normalized. ``ppf(p)`` is the smallest value whose CDF is >= p
    (``values[searchsorted(cumsum(w), p)]``), ``isf(q)`` the smallest whose survival is <= q
    (computed from the upper tail's own sums), and ``rvs`` is ``ppf`` of ``random_state.uniform``:
    the numbers of ``scipy.stats.rv_discrete(values=(sorted values, weights)).rvs``
    (tests/test_laws.py)."""

    def __init__(self, values, weights=None):
        import numpy as np

        v = np.asarray(values, dtype=float)
        w = np.ones(v.shape) if weights is None else np.asarray(weights, dtype=float)
        order = np.argsort(v, kind="stable")
        self.values, self.weights = v[order], w[order] / w.sum()
        self._cdf = np.cumsum(self.weights)
        # sf[k] = P(X > values[k]), summed from the top (no 1 - cdf rounding in the upper tail)
        self._sf = np.append(np.cumsum(self.weights[::-1])[::-1][1:], 0.0)

    def ppf(self, p):
        import numpy as np

        k = np.searchsorted(self._cdf, np.asarray(p, dtype=float), side="left")
        return self.values[np.minimum(k, len(self.values) - 1)]

    def isf(self, q):
        import numpy as np

        # the first k with sf[k] <= q (sf is non-increasing)
        k = np.searchsorted(-self._sf, -np.asarray(q, dtype=float), side="left")
        return self.values[np.minimum(k, len(self.values) - 1)]

    def cdf(self, x):
        import numpy as np

        k = np.searchsorted(self.values, np.asarray(x, dtype=float), side="right")
        return np.where(k > 0, self._cdf[np.maximum(k - 1, 0)], 0.0)

    def sf(self, x):
        return 1.0 - self.cdf(x)

    def mean(self) -> float:
        return float(self.weights @ self.values)

    def std(self) -> float:
        return float(math.sqrt(self.weights @ (self.values - self.mean()) ** 2))

    def rvs(self, size=None, random_state=None):
        import numpy as np

        rng = np.random.default_rng() if random_state is None else random_state
        u = rng.uniform(size=size)
        return float(self.ppf(u)) if size is None else self.ppf(u)


def frozen(dist: dict):
    """The resolved distribution ``dist`` as a frozen ``scipy.stats`` law (a :class:`ChoiceLaw`
    for ``choice``), or None if constant (:func:`is_constant`).

    - ``lognormal`` (median, sigma): ``lognorm(s=sigma, scale=median)``, ``ln x ~ N(ln median,
      sigma)`` (OpenTURNS' ``LogNormal(muLog = ln median, sigmaLog = sigma)``);
    - ``beta`` (a, b, lo, hi): ``beta(a, b, loc=lo, scale=hi - lo)``;
    - ``triangular`` (lo, mode, hi): ``triang(c=(mode - lo) / (hi - lo), loc=lo, scale=hi - lo)``.
    """
    kind = dist["dist"]
    if is_constant(dist):
        return None
    if kind == "choice":
        return ChoiceLaw(dist["values"], dist.get("weights"))
    from scipy import stats  # imported when used: ~0.5-1 s, and the common laws draw without it

    if kind == "normal":
        return stats.norm(loc=dist["mean"], scale=dist["std"])
    if kind == "truncnorm":
        m, s = dist["mean"], dist["std"]
        return stats.truncnorm((dist["lo"] - m) / s, (dist["hi"] - m) / s, loc=m, scale=s)
    if kind == "uniform":
        return stats.uniform(loc=dist["lo"], scale=dist["hi"] - dist["lo"])
    if kind == "lognormal":
        return stats.lognorm(dist["sigma"], scale=dist["median"])
    if kind == "beta":
        return stats.beta(dist["a"], dist["b"], loc=dist["lo"], scale=dist["hi"] - dist["lo"])
    if kind == "triangular":
        lo, hi = dist["lo"], dist["hi"]
        return stats.triang((dist["mode"] - lo) / (hi - lo), loc=lo, scale=hi - lo)
    raise ValueError(kind)


def n_chunks(spec) -> int:
    """Number of chunks of ``spec["chunk"]`` cases (a resolved spec, or a stored one's dict;
    ``chunk`` must be fixed: campaigns.execution.runner.resolve_chunk)."""
    if not isinstance(spec["chunk"], int):
        raise ValueError("chunk = 'auto' must be fixed before chunks exist "
                         "(campaigns.execution.runner.resolve_chunk)")
    return -(-spec["cases"] // spec["chunk"])


def chunk_case_ids(spec, index: int) -> range:
    """Case ids of chunk ``index``."""
    lo = index * spec["chunk"]
    return range(lo, min(lo + spec["chunk"], spec["cases"]))


def convergence_text(spec) -> str:
    """The convergence definition in words (recorded with every result)."""
    c = spec["convergence"]
    return (f"converged iff thrust is finite throughout and, for every command segment, "
            f"|thrust - command| <= {c['tol']:g} * command over the last {c['window']} steps of "
            f"the segment" + ("; the run ends at burnout" if spec["stop_at_burnout"] else ""))
