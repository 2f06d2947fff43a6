"""Campaign specs: TOML in, one fully resolved and validated plain ``dict`` out.

A spec is read with :mod:`tomllib`, merged with ``--set key=value`` overrides (dotted keys, values
parsed as TOML literals), then validated *before anything runs*: unknown keys, wrong types and out
of range values raise :class:`~campaigns.core.errors.BadInput` naming the field by its dotted path and
the allowed range (the CLI turns that into exit 2). The result of :func:`resolve` is a plain,
JSON-serializable ``dict`` with every default filled in; it is what the engine receives, what is
hashed (:func:`spec_hash`) and what is stored in ``manifest.json``.

Schema (every key optional unless noted; defaults in brackets)::

    name = "step"                  # [file stem] campaign name
    description = "..."            # [""] one line
    cases = 1                      # [1] number of cases (>= 1); a sweep defaults it to its points
    seed = 0                       # [0] campaign seed (>= 0); case streams derive from (seed, case_id)
    steps = 1000                   # [1000] controller steps per case (>= 1)
    dt_s = 0.05                    # [0.05] controller sample time [s]
    mach = 3.25                    # [3.25] flight Mach number
    controller = "dmac"            # ["dmac"] dmac | dmac-paper | pi
    equilibrium = "table"          # ["table"] table | cantera
    histories = "all"              # ["all"] all | none: keep the per-step history
    chunk = "auto"                 # ["auto"] cases per chunk (the unit of work and of storage);
                                   #   "auto": from the memory available (campaigns.core.memory), fixed
                                   #   when the campaign is created and kept by resume
    stop_at_burnout = false        # [false] true: the run ends at burnout (full burn); burnout is
                                   #   then the end of the last segment, not a failure

    [convergence]                  # docs/contracts.md §4
    tol = 0.01                     # [0.01] relative band, |thrust - command| <= tol * command
    window = 50                    # [50] last steps of every segment that must lie in the band

    [params]                       # per-case scalars: a number (fixed) or a distribution table
    alpha = 4.44e-7                # [4.44e-7] regression-law coefficient alpha
    eta_c = 0.75                   # [0.75] combustion efficiency
    altitude_m = 30000.0           # [30000] geometric altitude [m], 20-40 km (the model's range)
    lam = 0.999                    # [0.999] RLS forgetting factor lambda      (DMAC; refused
                                   #   with another kind, as R_theta, R_1, R_2: §4.3)
    R_theta = 100.0                # [1e2] RLS initial information R_Theta      (DMAC)
    R_1 = 1.0                      # [1] LQI state weight R_1 (times I)         (DMAC)
    R_2 = 1.0                      # [1] LQI input weight R_2                   (DMAC)
    sigma_v = 1e-3                 # [1e-3] excitation sigma_v on u (DMAC): the paper's
                                   #   v ~ N(0, sigma_v I); read as a variance by dmac-paper,
                                   #   as a standard deviation by dmac (noise_variance below)
    # a distribution: {dist = "normal", mean, std} | {dist = "truncnorm", mean, std, lo, hi}
    #                 | {dist = "uniform", lo, hi} | {dist = "fixed", value}
    # a random distribution may add `group = G` (integer >= 1, absent: 1): cases
    #   G*j .. G*j+G-1 share one draw, taken from the stream of (seed, group id j = case_id // G)
    #   instead of (seed, case_id); e.g. the paper's MC2: 40 altitudes x 5 commands

    [controller_options]           # [absent: the preset as it is] options over the preset
    noise_variance = true          #   read sigma_v as a variance (true: dmac-paper's default, the
                                   #   paper's literal N(0, sigma_v I)) or a standard deviation
    gain = "hewer"                 #   hewer (warm Hewer + certificate, SDA-30 fallback) | sda
                                   #   (SDA-30 with the acceptance test at every step: the
                                   #   reference)
    gain_scale = 0.5               #   PI kinds (pi, pi-raw, pi-normalized, pi-scheduled): a
                                   #   factor > 0 on both gains [1]; refused for the others
                                   #   (an option the controller lacks: docs/contracts.md §4.3)

    [commands]                     # the command profile
    rule = "fixed"                 # ["fixed"] fixed | reachable-uniform
    values_N = [100.0]             # fixed: one command per segment [N] (non-empty, > 0)
    segment_steps = [1000]         # steps per segment, summing to `steps`
                                   #   [fixed: [steps] for one command, else an equal split;
                                   #    reachable-uniform: n_commands equal segments]
    n_commands = 5                 # reachable-uniform: commands per case
    margin = 0.05                  # reachable-uniform: the 5 % margin, read per margin_mode
    margin_mode = "width"          # ["width"] width: [F_min + m W, F_max - m W], W = F_max - F_min
                                   #   (m of the range's width cut at each end) | relative:
                                   #   [(1 + m) F_min, (1 - m) F_max]

    [stopping]                     # [absent: run every case] adaptive stopping (docs/studies.md
                                   #   §5): cases run in case-id order and the rule is checked
                                   #   after every chunk; `cases` is the cap. At least one of:
    half_width = 0.01              #   stop once the 95 % Wilson interval of the convergence rate
                                   #   has half-width <= this, in (0, 0.5]
    max_fail_rate = 0.05           #   stop once the 95 % Wilson interval of the failure rate
                                   #   lies wholly above or wholly below this, in (0, 1)
    min_cases = 100                #   [100] never stop before this many cases (>= 1)
    every = 50                     #   [50] cases per chunk under chunk = "auto" (the rule's
                                   #   step), at most the memory's chunk

    [sweep]                        # one-at-a-time sweep (sensitivity): param -> list of values;
    R_theta = [1.0, 10.0]          #   case i runs point i mod n_points of the concatenated lists,
    lam = [0.99, 1.0]              #   all other params as in [params]

    # study designs (docs/studies.md §2-§3, campaigns.specs.designs); absent: plain random sampling
    sampling = "random"            # ["random"] random | sobol | lhs | saltelli: how the random
                                   #   params (sampling.random_params) are drawn; sobol/lhs: a
                                   #   scrambled Sobol' / Latin hypercube design through each
                                   #   law's ppf; saltelli: SALib's design for Sobol' indices
                                   #   (cases = N * (D + 2), N a power of two)
    qmc_replicates = 10            # [10, sobol/lhs only] independent scramblings (>= 2): blocks
                                   #   of consecutive case ids; the rate's interval is the
                                   #   Student-t one over the replicate rates
    design = "inputs.parquet"      # [absent] explicit design (.parquet | .csv): row i = case i,
                                   #   columns named after params replace their draws; relative
                                   #   to the spec file; resolved to {path, sha256, columns};
                                   #   cases defaults to its rows
    [correlation]                  # [absent] Gaussian copula over random params (not saltelli)
    params = ["alpha", "eta_c"]    #   at least 2 random params, each once
    matrix = [[1.0, -0.5], [-0.5, 1.0]]  # symmetric, unit diagonal, positive definite

``reachable-uniform`` draws each case's commands uniformly inside the reachable thrust range at that
case's altitude (``engine.reachable_range``) less the margin at each end (``margin_mode``), from
the stream of (seed, case_id). The paper's MC2 (``mc-altitude-thrust``: 40 altitudes x 5 commands,
one step command per case) is ``n_commands = 1`` with ``params.altitude_m.group = 5``; the
five-command staircase per altitude (``mc-altitude-staircase``) is ``n_commands = 5`` without a
group.

Keys added after a spec format was first used (``group``, ``controller_options``, ``sampling``
with ``qmc_replicates`` or the derived ``saltelli = {N, names, calc_second_order}``,
``[correlation]``, ``design``) appear in the resolved spec only where given, so that the specs
written before them keep their hash (and their results can still be resumed); ``margin_mode`` is
always recorded for ``reachable-uniform``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
import tomllib
from importlib import resources
from pathlib import Path

from sfrj.control import HEWER_MAX_NZ, PRESETS, dmac_incr
from sfrj.physics.effects import BOUNDS_MODELS, FAULTS

from ..core import BadInput, Inert, interval
from ..model import plant_inputs
from ..model.controllers import read_controller_file, require
from .designs import SPEC_KEYS, resolve_designs
from .fields import (
    COMMAND_KEYS,
    CONTROLLER_OPTIONS,
    CONTROLLER_PARAMS,
    DEFAULTS,
    DIST_KEYS,
    DISTS,
    EFFECT_DEFAULTS,
    EFFECT_KEYS,
    EFFECT_PARAMS,
    EQUILIBRIA,
    GRID_KEYS,
    GRID_PREFIXES,
    HISTORIES,
    MARGIN_MODES,
    NEEDS,
    PARAMS,
    RULES,
    SAME_AS,
    SPEC_FORMAT,
    STOPPING_KEYS,
    SWEEPABLE,
    SWITCH_TEXT,
    TOP_KEYS,
    TRAJECTORIES,
    active_effect_params,
    canonical_json,
    check_type,
    check_unknown,
    check_value,
    effect_needs,
    int_at_least,
    presets_where,
    support_is,
    support_max,
    sweep_points,
)

# ----------------------------------------------------------------------------- loading


def builtin_names() -> list[str]:
    """Names of the built-in campaigns (the TOML files shipped in ``campaigns/builtin``)."""
    files = resources.files("campaigns.builtin").iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".toml"))


def _parse_toml(text: str, where: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BadInput(where, "<file>", f"valid TOML ({exc})") from None


def load_raw(name_or_path: str | Path) -> dict:
    """Read a spec as a raw dict: a built-in name or a path to a ``.toml`` file."""
    s = str(name_or_path)
    if s in builtin_names():
        text = resources.files("campaigns.builtin").joinpath(f"{s}.toml").read_text()
        raw = _parse_toml(text, f"builtin {s}")
        raw.setdefault("name", s)
        return raw
    p = Path(s)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise BadInput("spec", s, "a built-in name (" + ", ".join(builtin_names())
                           + ") or an existing .toml file")
        raw = _parse_toml(p.read_text(), str(p))
        raw.setdefault("name", p.stem)
        _anchor_design(raw, p.parent)
        _anchor_table(raw, p.parent)
        _anchor_controller(raw, p.parent)
        return raw
    raise BadInput("spec", s, "a built-in name (" + ", ".join(builtin_names())
                   + ") or an existing .toml file")


def _anchor_design(raw: dict, base: Path) -> None:
    """A relative ``design`` path of a spec file is relative to the file's directory."""
    d = raw.get("design")
    key = "path" if isinstance(d, dict) else None
    path = d.get("path") if key else d
    if isinstance(path, str) and path and not Path(path).expanduser().is_absolute():
        path = str((base / Path(path).expanduser()).resolve())
        if key:
            d[key] = path
        else:
            raw["design"] = path


def _anchor_table(raw: dict, base: Path) -> None:
    """A relative ``table`` path of a spec file is relative to the file's directory."""
    path = raw.get("table")
    if isinstance(path, str) and path and not Path(path).expanduser().is_absolute():
        raw["table"] = str((base / Path(path).expanduser()).resolve())


def _anchor_controller(raw: dict, base: Path) -> None:
    """A relative controller file (``controller = "FILE.toml"``) of a spec file is relative to
    the file's directory."""
    c = raw.get("controller")
    if isinstance(c, str) and c.endswith(".toml") and not Path(c).expanduser().is_absolute():
        raw["controller"] = str((base / Path(c).expanduser()).resolve())


def _check_controller_file(spec: dict) -> None:
    """A controller file's ``[params]`` (docs/tuning.md §4) are the spec's: each must be the
    spec's fixed value (``--controller FILE`` on the command line sets them), never silently
    dropped."""
    for name, value in read_controller_file(spec["controller"], "controller")["params"].items():
        law = spec["params"][name]
        if law != {"dist": "fixed", "value": value}:
            raise BadInput(f"params.{name}", law.get("value", law.get("dist")),
                           f"{value!r}, the value the controller file {spec['controller']} "
                           "sets (--controller FILE on the command line applies it)")


def _resolve_table(raw: dict, spec: dict) -> None:
    """``table = "PATH"`` (docs/contracts.md §4.4): a user's equilibrium table file instead of
    the shipped one, recorded as its absolute path only where given (older specs keep their
    hash); its contents' hash goes to the manifest (resume refuses a changed table)."""
    if "table" not in raw:
        return
    path = check_type("table", raw["table"], str)
    if spec["equilibrium"] != "table":
        raise Inert("table", path, 'only with equilibrium = "table" (cantera uses no table)')
    p = Path(path).expanduser().resolve()
    if not p.is_file():
        raise BadInput("table", path, "an existing table file (sfrj table build --out FILE)")
    spec["table"] = str(p)


def parse_set(item: str) -> tuple[str, object]:
    """Parse one ``--set key=value``: a dotted key and a TOML literal (bare words are strings)."""
    if "=" not in item:
        raise BadInput("--set", item, "key=value with a dotted key and a TOML value")
    key, text = item.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise BadInput("--set", item, "key=value with a dotted key and a TOML value")
    text = text.strip()
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text  # a bare word such as `controller=pi`
    return key, value


def apply_overrides(raw: dict, overrides: dict | None) -> dict:
    """Return a copy of ``raw`` with ``{"a.b": value}`` overrides applied (dotted paths)."""
    out = copy.deepcopy(raw)
    for key, value in (overrides or {}).items():
        parts = key.split(".")
        node = out
        for i, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            elif not isinstance(nxt, dict):
                # `params.alpha = 1e-7` then `--set params.alpha.std=...`: promote to a table
                if ".".join(parts[: i + 1]).startswith("params.") and i == 1:
                    nxt = node[part] = {"dist": "fixed", "value": nxt}
                else:
                    raise BadInput(".".join(parts[: i + 1]), nxt, "a table (for dotted --set)")
            node = nxt
        node[parts[-1]] = copy.deepcopy(value)  # never alias the caller's tables
    return out


# ----------------------------------------------------------------------------- validation


def _resolve_param(name: str, value) -> dict:
    field = f"params.{name}"
    if isinstance(value, dict) and value.get("dist") == "same_as":
        if SAME_AS.get(name) != value.get("param") or set(value) != {"dist", "param"}:
            raise BadInput(f"{field}.dist", "same_as",
                           f"same_as only as {{dist = \"same_as\", param = \"{SAME_AS[name]}\"}}"
                           if name in SAME_AS else "one of " + ", ".join(DISTS))
        return dict(value)
    if not isinstance(value, dict):
        x = check_value(field, check_type(field, value, float), name)
        return {"dist": "fixed", "value": x}
    dist = value.get("dist", "fixed" if "value" in value else None)
    if dist is None:
        raise BadInput(f"{field}.dist", None, "one of " + ", ".join(DISTS))
    dist = check_type(f"{field}.dist", dist, str)
    if dist not in DISTS:
        raise BadInput(f"{field}.dist", dist, "one of " + ", ".join(DISTS))
    keys = DIST_KEYS[dist]
    check_unknown(f"{field}.", value, ("dist", *keys) + (("group",) if dist != "fixed" else ()))
    out: dict = {"dist": dist}
    for k in keys:
        if k not in value:
            raise BadInput(f"{field}.{k}", None, f"a number (required by dist={dist!r})")
        out[k] = check_type(f"{field}.{k}", value[k], float)
    if "group" in value:  # recorded only where given (the hash of older specs is kept)
        out["group"] = int_at_least(f"{field}.group", value["group"], 1)
    if "std" in out and out["std"] < 0:
        raise BadInput(f"{field}.std", out["std"], "[0, inf)")
    # the support must lie inside the parameter's range: bounds are checked here, and normal
    # draws (unbounded support) are checked again when sampled (sampling.py)
    for k in ("value", "mean", "lo", "hi"):
        if k in out:
            check_value(f"{field}.{k}", out[k], name)
    if "lo" in out and out["lo"] > out["hi"]:
        raise BadInput(f"{field}.lo", out["lo"], f"<= {field}.hi = {out['hi']:g}")
    if dist == "truncnorm" and not out["lo"] <= out["mean"] <= out["hi"]:
        # scipy's truncnorm is fine with the mean outside, but it is almost always a typo
        raise BadInput(f"{field}.mean", out["mean"], f"[{out['lo']:g}, {out['hi']:g}] (lo..hi)")
    return out


def _resolve_segments(field: str, seg, n: int, steps: int) -> list[int]:
    if seg is None:
        if steps % n:
            raise BadInput(field, None, f"a list of {n} segment lengths summing to steps={steps}"
                           f" (steps is not divisible by {n})")
        return [steps // n] * n
    seg = check_type(field, seg, list)
    if len(seg) != n:
        raise BadInput(field, seg, f"a list of {n} integers >= 1 (one per command)")
    seg = [int_at_least(f"{field}[{i}]", s, 1) for i, s in enumerate(seg)]
    if sum(seg) != steps:
        raise BadInput(field, seg, f"integers >= 1 summing to steps={steps}")
    return seg


def _number_list(raw: dict, key: str, what: str, ok, allowed: str) -> list[float]:
    """``commands.<key>``: a non-empty list of numbers, each passing ``ok`` (else BadInput
    naming the entry and ``allowed``)."""
    field = f"commands.{key}"
    if key not in raw:
        raise BadInput(field, None, what)
    vals = check_type(field, raw[key], list)
    if not vals:
        raise BadInput(field, vals, what)
    vals = [check_type(f"{field}[{i}]", v, float) for i, v in enumerate(vals)]
    for i, v in enumerate(vals):
        if not ok(v):
            raise BadInput(f"{field}[{i}]", v, allowed)
    return vals


def _resolve_commands(raw, steps: int) -> dict:
    raw = {"rule": "fixed", "values_N": [100.0]} if raw is None else raw
    raw = check_type("commands", raw, dict)
    rule = check_type("commands.rule", raw.get("rule", "fixed"), str)
    if rule not in RULES:
        raise BadInput("commands.rule", rule, "one of " + ", ".join(RULES))
    check_unknown("commands.", raw, COMMAND_KEYS[rule])
    if rule == "fixed":
        vals = _number_list(raw, "values_N", "a non-empty list of commands > 0 [N]",
                            lambda v: v > 0, "(0, inf) N")
        seg = _resolve_segments("commands.segment_steps", raw.get("segment_steps"), len(vals),
                                steps)
        return {"rule": rule, "values_N": vals, "segment_steps": seg}
    if rule == "reachable-fraction":
        fr = _number_list(raw, "fractions", "a non-empty list of fractions in [0, 1]",
                          lambda v: 0.0 <= v <= 1.0, "[0, 1] (of the reachable range)")
        seg = _resolve_segments("commands.segment_steps", raw.get("segment_steps"), len(fr),
                                steps)
        return {"rule": rule, "fractions": fr, "segment_steps": seg}
    n = int_at_least("commands.n_commands", raw.get("n_commands", 5), 1)
    margin = check_type("commands.margin", raw.get("margin", 0.05), float)
    if not 0 <= margin < 0.5:
        raise BadInput("commands.margin", margin, "[0, 0.5)")
    mode = check_type("commands.margin_mode", raw.get("margin_mode", "width"), str)
    if mode not in MARGIN_MODES:
        raise BadInput("commands.margin_mode", mode, "one of " + ", ".join(MARGIN_MODES))
    seg = _resolve_segments("commands.segment_steps", raw.get("segment_steps"), n, steps)
    return {"rule": rule, "n_commands": n, "margin": margin, "margin_mode": mode,
            "segment_steps": seg}


def _resolve_controller_options(raw) -> dict:
    raw = check_type("controller_options", raw, dict)
    check_unknown("controller_options.", raw, CONTROLLER_OPTIONS)
    out = {}
    for key, value in raw.items():
        t, allowed = CONTROLLER_OPTIONS[key]
        field = f"controller_options.{key}"
        value = check_type(field, value, t)
        if allowed is not None and value not in allowed:
            raise BadInput(field, value, "one of " + ", ".join(allowed))
        if key == "gain_scale" and not value > 0.0:
            raise BadInput(field, value, "a number > 0")
        out[key] = value
    _check_lags(out)
    return out


def _check_lags(options: dict) -> None:
    """``input_lags`` / ``output_lags`` (dmac-incr, docs/controller.md §13.4): integers in
    [1, MAX_LAGS], and with ``gain = "hewer"`` (the default) a realized state of at most
    HEWER_MAX_NZ = 3 output_lags + input_lags - 1 states."""
    for key in ("input_lags", "output_lags"):
        if key in options and not 1 <= options[key] <= dmac_incr.MAX_LAGS:
            raise BadInput(f"controller_options.{key}", options[key],
                           f"an integer in [1, {dmac_incr.MAX_LAGS}]")
    n_z = 3 * options.get("output_lags", 1) + options.get("input_lags", 1) - 1
    if options.get("gain", "hewer") == "hewer" and n_z > HEWER_MAX_NZ:
        key = "input_lags" if "input_lags" in options else "output_lags"
        raise BadInput(f"controller_options.{key}", options[key],
                       f"3 output_lags + input_lags - 1 <= {HEWER_MAX_NZ} with gain = "
                       "'hewer' (or controller_options.gain = 'sda')")


def preset_config(controller: str, options: dict | None):
    """The preset ``controller``'s config with the ``controller_options`` its config has as
    fields over it (the others are refused by :func:`inert_inputs`); options that make an
    invalid config (e.g. ``dmac-incr-lag``'s 4 input lags with ``output_lags = 2`` exceed the
    Hewer gain's state size) raise BadInput naming the option. :func:`resolve` calls it so
    that they are refused before any work; ``campaigns.execution.engine.loop_config`` builds the loop's
    controller with it."""
    ccfg = PRESETS[controller]
    names = {f.name for f in dataclasses.fields(ccfg)}
    options = {k: v for k, v in (options or {}).items() if k in names}
    if not options:
        return ccfg
    try:
        return dataclasses.replace(ccfg, **options)
    except ValueError as exc:  # e.g. the preset's lags with the spec's (docs/controller.md §13.4)
        key = next((k for k in ("input_lags", "output_lags", "gain") if k in options),
                   next(iter(options)))
        raise BadInput(f"controller_options.{key}", options[key],
                       f"a value the {controller} preset accepts: {exc}") from None


def _resolve_stopping(raw) -> dict:
    """The ``[stopping]`` table (docs/studies.md §5): the rule(s) given, ``min_cases`` and
    ``every`` filled in."""
    raw = check_type("stopping", raw, dict)
    check_unknown("stopping.", raw, STOPPING_KEYS)
    out = {}
    for key, (t, ok, allowed, default) in STOPPING_KEYS.items():
        if key not in raw and default is None:
            continue
        field = f"stopping.{key}"
        value = check_type(field, raw.get(key, default), t)
        if not ok(value):
            raise BadInput(field, value, allowed)
        out[key] = value
    if "half_width" not in out and "max_fail_rate" not in out:
        raise BadInput("stopping", raw, "a table with half_width and/or max_fail_rate")
    return out


def _resolve_sweep(raw) -> dict:
    raw = check_type("sweep", raw, dict)
    out = {}
    for name, vals in raw.items():
        field = f"sweep.{name}"
        if name not in SWEEPABLE:
            raise BadInput(field, vals, "a sweep over one of " + ", ".join(SWEEPABLE))
        vals = check_type(field, vals, list)
        if not vals:
            raise BadInput(field, vals, "a non-empty list of values")
        out[name] = [check_value(f"{field}[{i}]", check_type(f"{field}[{i}]", v, float), name)
                     for i, v in enumerate(vals)]
    if not out:
        raise BadInput("sweep", raw, "a table param -> non-empty list of values")
    return out


def _resolve_effects(raw, steps: int) -> dict:
    """The ``[effects]`` table, every switch filled in (docs/dynamics.md)."""
    raw = check_type("effects", raw, dict)
    check_unknown("effects.", raw, EFFECT_KEYS)
    val = {k: check_type(f"effects.{k}", raw[k], t) for k, t in EFFECT_KEYS.items() if k in raw}
    out = {"trajectory": val.get("trajectory", "constant"), "bounds": val.get("bounds", "follow"),
           "knots": val.get("knots", 17), "actuator": val.get("actuator", False),
           "actuator_delay_steps": val.get("actuator_delay_steps", 0),
           "fuel_lag": val.get("fuel_lag", False), "sensors": val.get("sensors", False),
           "sensor_delay_steps": val.get("sensor_delay_steps", [0, 0, 0]),
           "faults": val.get("faults", [])}
    if out["trajectory"] not in TRAJECTORIES:
        raise BadInput("effects.trajectory", out["trajectory"], "one of " + ", ".join(TRAJECTORIES))
    if out["bounds"] not in ("follow", "frozen"):
        raise BadInput("effects.bounds", out["bounds"], "one of follow, frozen")
    if "bounds_model" in val:  # recorded only where given (older specs keep their hash)
        if val["bounds_model"] not in BOUNDS_MODELS:
            raise BadInput("effects.bounds_model", val["bounds_model"],
                           "one of " + ", ".join(BOUNDS_MODELS))
        out["bounds_model"] = val["bounds_model"]
    if not 2 <= out["knots"] <= 1000:
        raise BadInput("effects.knots", out["knots"], "an integer in [2, 1000]")
    if not 0 <= out["actuator_delay_steps"] <= 100:
        raise BadInput("effects.actuator_delay_steps", out["actuator_delay_steps"],
                       "an integer in [0, 100] steps")
    d = out["sensor_delay_steps"]
    if len(d) != 3 or any(isinstance(x, bool) or not isinstance(x, int) or not 0 <= x <= 100
                          for x in d):
        raise BadInput("effects.sensor_delay_steps", d,
                       "a list of 3 integers in [0, 100] steps (p_t4, X_CO, thrust)")
    for i, f in enumerate(out["faults"]):
        if f not in FAULTS:
            raise BadInput(f"effects.faults[{i}]", f, "one of " + ", ".join(FAULTS))
    out["faults"] = sorted(set(out["faults"]), key=FAULTS.index)
    if out["trajectory"] == "table":
        out["trajectory_table"] = _resolve_trajectory_table(val.get("trajectory_table"))
    elif "trajectory_table" in val:
        raise BadInput("effects.trajectory_table", "<table>", 'only with trajectory = "table"')
    return out


def _resolve_trajectory_table(rows) -> list[list[float]]:
    field = "effects.trajectory_table"
    if not rows:
        raise BadInput(field, rows, "a list of [t_s, altitude_m, mach] rows, t_s from 0 up")
    out = []
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != 3:
            raise BadInput(f"{field}[{i}]", row, "a row [t_s, altitude_m, mach]")
        t, h, m = (check_type(f"{field}[{i}]", x, float) for x in row)
        lo_h, hi_h = (x * 1e3 for x in plant_inputs.ALTITUDE_KM)
        if not lo_h <= h <= hi_h:
            raise BadInput(f"{field}[{i}].altitude_m", h, interval(lo_h, hi_h, unit="m"))
        if not plant_inputs.MACH[0] <= m <= plant_inputs.MACH[1]:
            raise BadInput(f"{field}[{i}].mach", m, interval(*plant_inputs.MACH))
        if (i == 0 and t != 0.0) or (i > 0 and t <= out[-1][0]):
            raise BadInput(f"{field}[{i}].t_s", t, "0 for the first row, then increasing [s]")
        out.append([t, h, m])
    return out


def _from_design(spec: dict, name: str) -> bool:
    """Whether an explicit design's column gives parameter ``name`` (its law is then unused)."""
    return name in ((spec.get("design") or {}).get("columns") or ())


def _flat_ramp(spec: dict) -> bool:
    """Whether a resolved ``trajectory = "ramp"`` ends where it starts in every case: the end
    altitude the start's own draw (``same_as``) or the same fixed value, and the end Mach the
    spec's ``mach`` (a ramp with both ends equal is the constant flight)."""
    p = spec["params"]
    if any(_from_design(spec, k) for k in ("altitude_m", "altitude_end_m", "mach_end")):
        return False
    h0, h1 = p["altitude_m"], p["altitude_end_m"]
    same_h = h1.get("dist") == "same_as" or (h0["dist"] == "fixed"
                                              and support_is(h1, h0["value"]))
    return same_h and support_is(p["mach_end"], float(spec["mach"]))


def inert_inputs(spec: dict, given=()) -> list[tuple[str, object, str]]:
    """The inputs of a resolved campaign spec (not a grid: one of its cells) that would take
    no effect in its context (docs/contracts.md §4.3), as ``(field, value, what it needs)``;
    :func:`resolve` refuses the first (a grid: the first that no cell uses).

    A value at its default changes nothing and is not listed, unless its field is in ``given``
    (a grid's axes: set in every cell); an option the controller's config does not have is
    listed whatever its value. The context is the controller (its config's fields,
    ``case_params``, ``uses_bounds``, ``follows_bounds()``) and the effect switches."""
    out: list[tuple[str, object, str]] = []
    given = set(given)

    def changed(field: str, value, default) -> bool:
        return field in given or value != default

    name = spec["controller"]
    ccfg = PRESETS[name]
    reads = type(ccfg).case_params
    for key in CONTROLLER_PARAMS:
        if key not in reads and changed(f"params.{key}", spec["params"][key],
                                        _resolve_param(key, PARAMS[key][0])):
            out.append((f"params.{key}", spec["params"][key],
                        f"{NEEDS[f'params.{key}']}; controller = {name!r} does not"))
    for key, vals in (spec.get("sweep") or {}).items():
        if key not in reads:
            out.append((f"sweep.{key}", vals,
                        f"{NEEDS[f'params.{key}']}; controller = {name!r} does not"))
    names = {f.name for f in dataclasses.fields(ccfg)}
    for key, value in (spec.get("controller_options") or {}).items():
        if key not in names:
            out.append((f"controller_options.{key}", value,
                        f"{NEEDS[f'controller_options.{key}']}; controller = {name!r} has no "
                        f"{key}"))
    if "noise_variance" in (spec.get("controller_options") or {}) and support_is(
            spec["params"]["sigma_v"], 0.0) and not _from_design(spec, "sigma_v") and not any(
            (spec.get("sweep") or {}).get("sigma_v") or ()):
        # u + 0 either way: the reading of sigma_v matters only where there is excitation
        out.append(("controller_options.noise_variance",
                    spec["controller_options"]["noise_variance"],
                    "params.sigma_v > 0 (or a sweep over it): with sigma_v = 0 there is no "
                    "excitation to read as a variance or a standard deviation"))
    e = spec.get("effects")
    if not e:
        return out
    flat = e["trajectory"] == "ramp" and _flat_ramp(spec)
    if flat:
        out.append(("effects.trajectory", "ramp",
                    "params.altitude_end_m or params.mach_end other than the ramp's start "
                    "(params.altitude_m, mach): a ramp that ends where it starts is the "
                    "constant flight"))
    if e["trajectory"] == "table" and spec["commands"]["rule"] != "reachable-uniform":
        # the table sets the altitude and Mach of every step (campaigns.engine.profiles)
        for field, value, default in (
                ("params.altitude_m", spec["params"]["altitude_m"],
                 _resolve_param("altitude_m", PARAMS["altitude_m"][0])),
                ("mach", spec["mach"], DEFAULTS["mach"])):
            if changed(field, value, default):
                out.append((field, value, 'effects.trajectory = "constant" or "ramp", or '
                            'commands.rule = "reachable-uniform" (the trajectory table sets '
                            "the altitude and Mach of every step)"))
    moving = e["trajectory"] != "constant" and not flat
    for key, switch, needs in (
            ("actuator_delay_steps", e["actuator"], NEEDS["effects.actuator_delay_steps"]),
            ("sensor_delay_steps", e["sensors"], NEEDS["effects.sensor_delay_steps"]),
            ("knots", moving, NEEDS["effects.knots"]),
            ("bounds", moving, NEEDS["effects.knots"])):  # the trajectory part of its needs
        if changed(f"effects.{key}", e[key], EFFECT_DEFAULTS[key]) and not switch:
            out.append((f"effects.{key}", e[key], needs))
    if (moving and changed("effects.bounds", e["bounds"], EFFECT_DEFAULTS["bounds"])
            and not ccfg.follows_bounds()):
        out.append(("effects.bounds", e["bounds"],
                    "a controller whose normalization follows the envelope "
                    f"({presets_where(lambda c: c.follows_bounds())}); controller = {name!r} "
                    + ("keeps its scaling frozen at step 0 (follow_scaling = false)"
                       if ccfg.uses_bounds else "does not normalize by the bounds")))
    if (changed("effects.bounds_model", e.get("bounds_model", "nominal"), "nominal")
            and not ccfg.uses_bounds):
        out.append(("effects.bounds_model", e["bounds_model"],
                    f"{NEEDS['effects.bounds_model']}; controller = {name!r} does not"))
    for i, fault in enumerate(e["faults"]):
        if fault in ("effectiveness", "stuck") and not e["actuator"]:
            # the plant takes r_0 from u without the actuator (sfrj/loop.py _plant_solve): the
            # fault would never reach the cowl
            out.append((f"effects.faults[{i}]", fault, "effects.actuator = true (the fault acts "
                        "on the actuator's cowl)"))
    if e.get("bounds_model") == "model" and ccfg.uses_bounds and all(
            support_is(spec["params"][k], EFFECT_PARAMS[k][0]) and not _from_design(spec, k)
            for k in ("model_alpha", "model_eta_c")):
        out.append(("effects.bounds_model", "model",
                    "params.model_alpha or params.model_eta_c other than the nominal values "
                    "(the model at its defaults is the nominal model: bounds_model = "
                    '"nominal")'))
    for i, fault in enumerate(e["faults"]):
        param, identity = {"effectiveness": ("fault_ke", 1.0),
                           "throat": ("fault_throat", 0.0)}.get(fault, (None, None))
        if param and support_is(spec["params"][param], identity) and \
                not _from_design(spec, param):
            out.append((f"effects.faults[{i}]", fault,
                        f"params.{param} other than {identity:g} (a law whose support is not "
                        f"just {{{identity:g}}}: at {identity:g} the fault changes nothing)"))
    if e["faults"]:
        last = int(spec["steps"]) - 1
        hi = support_max(spec["params"]["fault_step"])
        if not hi <= last:
            out.append(("params.fault_step", spec["params"]["fault_step"],
                        f"a step <= steps - 1 = {last} over the law's whole support (a fault at "
                        "or after the last step never happens)"))
    return out


def _refuse_inert(spec: dict) -> None:
    found = inert_inputs(spec)
    if found:
        field, value, needs = found[0]
        raise Inert(field, value, f"only with {needs}")


def resolve(raw: dict, overrides: dict | None = None, *, check_inert: bool = True) -> dict:
    """Validate a raw spec (plus dotted overrides) and return the fully resolved spec.

    ``check_inert``: refuse an input that would take no effect (:func:`inert_inputs`); a grid's
    cells are resolved without it, the grid refusing what no cell uses.

    Raises
    ------
    BadInput
        naming the offending field by its dotted path and the allowed values.
    """
    raw = apply_overrides(raw, overrides)
    check_unknown("", raw, TOP_KEYS)
    if "grid" in raw:
        return _resolve_grid_spec(raw)
    for key, t in TOP_KEYS.items():
        if key in raw and not (key == "chunk" and raw[key] == "auto"):
            raw[key] = check_type(key, raw[key], t)
    if raw.get("format", SPEC_FORMAT) != SPEC_FORMAT:
        raise BadInput("format", raw["format"], f"{SPEC_FORMAT} (the spec format this code reads)")
    spec: dict = {"format": SPEC_FORMAT}
    spec["name"] = raw.get("name", "campaign")
    if not spec["name"] or "/" in spec["name"]:
        raise BadInput("name", spec["name"], "a non-empty name without '/'")
    for key, default in DEFAULTS.items():
        spec[key] = raw.get(key, default)
    spec["seed"] = int_at_least("seed", spec["seed"], 0)
    spec["steps"] = int_at_least("steps", spec["steps"], 1)
    if spec["chunk"] != "auto":  # 'auto' is fixed by the runner (runner.resolve_chunk)
        spec["chunk"] = int_at_least("chunk", spec["chunk"], 1)
    if not 0 < spec["dt_s"] <= 10.0:
        raise BadInput("dt_s", spec["dt_s"], "(0, 10] s")
    if not plant_inputs.MACH[0] <= spec["mach"] <= plant_inputs.MACH[1]:
        raise BadInput("mach", spec["mach"], f"[{plant_inputs.MACH[0]:g}, {plant_inputs.MACH[1]:g}]")
    # a preset, an installed entry point, or a module:NAME this process was given on its
    # command line: a spec never imports code (docs/own-controller.md)
    require(spec["controller"])
    for key, allowed in (("equilibrium", EQUILIBRIA), ("histories", HISTORIES)):
        if spec[key] not in allowed:
            raise BadInput(key, spec[key], "one of " + ", ".join(allowed))

    conv = check_type("convergence", raw.get("convergence", {}), dict)
    check_unknown("convergence.", conv, ("tol", "window"))
    tol = check_type("convergence.tol", conv.get("tol", 0.01), float)
    if not tol > 0:
        raise BadInput("convergence.tol", tol, "(0, inf) (relative)")
    window = int_at_least("convergence.window", conv.get("window", 50), 1)
    spec["convergence"] = {"tol": tol, "window": window}

    params = check_type("params", raw.get("params", {}), dict)
    if "effects" in raw:
        spec["effects"] = _resolve_effects(raw["effects"], spec["steps"])
    active = active_effect_params(spec)
    for name in params:
        if name in EFFECT_PARAMS and name not in active:
            need = EFFECT_PARAMS[name][5]
            switch = SWITCH_TEXT.get(need, f"effects.{need} = true")
            raise BadInput(f"params.{name}", params[name], f"used only with {switch}")
    check_unknown("params.", params, [*PARAMS, *active])
    spec["params"] = {name: _resolve_param(name, params.get(name, PARAMS[name][0]))
                      for name in PARAMS}
    for name in active:
        # a ramp ends where it starts unless told otherwise (the altitude: the same draw)
        default = {"altitude_end_m": {"dist": "same_as", "param": "altitude_m"},
                   "mach_end": spec["mach"]}.get(name, EFFECT_PARAMS[name][0])
        spec["params"][name] = _resolve_param(name, params.get(name, default))

    if spec["controller"].endswith(".toml"):
        _check_controller_file(spec)
    spec["commands"] = _resolve_commands(raw.get("commands"), spec["steps"])
    shortest = min(spec["commands"]["segment_steps"])
    if window > shortest:
        raise BadInput("convergence.window", window,
                       f"[1, {shortest}] (the shortest command segment)")

    if "controller_options" in raw:  # recorded only where given (older specs keep their hash)
        spec["controller_options"] = _resolve_controller_options(raw["controller_options"])
        preset_config(spec["controller"], spec["controller_options"])

    if "sweep" in raw:
        spec["sweep"] = _resolve_sweep(raw["sweep"])
        n_points = len(sweep_points(spec))
        spec["cases"] = raw.get("cases", n_points)
    spec["cases"] = int_at_least("cases", spec["cases"], 1)
    _resolve_designs(raw, spec)
    _resolve_table(raw, spec)
    if "stopping" in raw:  # recorded only where given (older specs keep their hash)
        spec["stopping"] = _resolve_stopping(raw["stopping"])
    if check_inert:
        _refuse_inert(spec)
    return spec


def _resolve_designs(raw: dict, spec: dict) -> None:
    """``sampling``, ``qmc_replicates``, ``[correlation]``, ``design`` (docs/studies.md §2-§3):
    recorded only where given (campaigns.specs.designs.resolve_designs)."""
    if not SPEC_KEYS.isdisjoint(raw) or "qmc_replicates" in raw or "saltelli" in raw:
        resolve_designs(raw, spec)


def load(name_or_path, overrides: dict | None = None) -> dict:
    """Read (built-in name or TOML path), override and validate: the resolved spec."""
    if isinstance(name_or_path, dict):
        return resolve(name_or_path, overrides)
    return resolve(load_raw(name_or_path), overrides)


def spec_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two (resolved) specs."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += spec_diff(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append(f"{prefix}{key}")
    return out


def _fixed_chunk(spec: dict) -> int:
    if not isinstance(spec["chunk"], int):
        raise ValueError("chunk = 'auto' must be fixed before chunks exist "
                         "(campaigns.execution.runner.resolve_chunk)")
    return spec["chunk"]


def n_chunks(spec: dict) -> int:
    """Number of chunks of ``spec['chunk']`` cases."""
    _fixed_chunk(spec)
    return -(-spec["cases"] // spec["chunk"])


def chunk_case_ids(spec: dict, index: int) -> range:
    """Case ids of chunk ``index``."""
    lo = index * spec["chunk"]
    return range(lo, min(lo + spec["chunk"], spec["cases"]))


def convergence_text(spec: dict) -> str:
    """The convergence definition in words (recorded with every result)."""
    c = spec["convergence"]
    return (f"converged iff thrust is finite throughout and, for every command segment, "
            f"|thrust - command| <= {c['tol']:g} * command over the last {c['window']} steps of "
            f"the segment" + ("; the run ends at burnout" if spec["stop_at_burnout"] else ""))


# ----------------------------------------------------------------------------- grids

#: case-table columns an axis name may not take (the grid's own and the engine's identifiers)
_GRID_RESERVED = {"case_id", "seed", "cell", "draw", "status", "converged", "feasible"}


def _flatten_grid(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten_grid(value, path + "."))
        else:
            out[path] = value
    return out


def grid_axis_name(key: str) -> str:
    """The case-table column of a grid axis: the parameter's own column for ``params.NAME``
    (its value is the cell's), else the dotted key with ``_`` for ``.`` (``controller``,
    ``effects_actuator``, ``controller_options_gain``)."""
    return key[len("params."):] if key.startswith("params.") else key.replace(".", "_")


def _drop_inactive_effect_params(raw: dict, set_by_axes=()) -> dict:
    """A cell that switches an effect off keeps no magnitudes of it from the base (they would be
    refused); a magnitude an axis sets stays (and is refused: the axis is wrong)."""
    params = raw.get("params")
    if not isinstance(params, dict):
        return raw
    try:
        needs = effect_needs(_resolve_effects(raw["effects"], 1)) if "effects" in raw else set()
    except BadInput:
        return raw  # resolve() reports it
    keep = {k: v for k, v in params.items()
            if k not in EFFECT_PARAMS or EFFECT_PARAMS[k][5] in needs
            or f"params.{k}" in set_by_axes}
    return {**raw, "params": keep}


def _base_of(raw: dict) -> dict:
    """The spec without its grid (what every cell overrides)."""
    return {k: copy.deepcopy(v) for k, v in raw.items() if k not in ("grid", "cases")}


def cell_raw(base: dict, axes: list[dict], cell: int, draws: int) -> dict:
    """The raw spec of grid cell ``cell`` (C order over ``axes``, the last fastest): ``base``
    with each axis's value set and ``cases = draws`` (the same cell run as its own campaign)."""
    overrides = {"cases": draws}
    for axis, j in zip(axes, _cell_index(axes, cell), strict=True):
        overrides[axis["key"]] = axis["values"][j]
    return _drop_inactive_effect_params(apply_overrides(base, overrides),
                                        {a["key"] for a in axes})


def _cell_index(axes: list[dict], cell: int) -> tuple[int, ...]:
    import numpy as np

    return tuple(int(i) for i in np.unravel_index(cell, [len(a["values"]) for a in axes]))


def n_cells(spec: dict) -> int:
    """Cells of a resolved grid spec (1 without a grid)."""
    g = spec.get("grid")
    return math.prod(len(a["values"]) for a in g["axes"]) if g else 1


def _resolve_grid_spec(raw: dict) -> dict:
    """A spec with ``[grid]``: the spec without it resolved as the campaign's base (it must be
    valid alone), every cell resolved as its own campaign (``cell_raw``: bad values name
    ``grid.KEY[i]``), ``cases`` = cells x draws."""
    grid = check_type("grid", raw["grid"], dict)
    if isinstance(grid.get("axes"), list):  # a resolved spec's grid (resume re-resolves it)
        flat = {"draws": grid.get("draws")}
        flat.update({a["key"]: a["values"] for a in grid["axes"] if isinstance(a, dict)})
    else:
        flat = _flatten_grid(grid)
    if "draws" not in flat:
        raise BadInput("grid.draws", None, "an integer >= 1 (random draws per cell)")
    draws = int_at_least("grid.draws", flat.pop("draws"), 1)
    if not flat:
        raise BadInput("grid", grid, "at least one axis KEY = [values] besides draws")
    if "sweep" in raw:
        raise BadInput("grid", "<table>", "a spec with either [grid] or [sweep], not both")
    for key, why in (("stopping", "a grid runs every cell to grid.draws (stopping would end "
                                  "inside a cell)"),
                     ("design", "a grid draws its cells' inputs (an explicit design is one "
                                "campaign's rows)")):
        if key in raw:
            raise BadInput(key, "<given>", f"absent in a spec with [grid]: {why}")
    axes, names = [], {}
    for key, values in flat.items():
        field = f"grid.{key}"
        if key not in GRID_KEYS and not key.startswith(GRID_PREFIXES):
            raise BadInput(field, values, "an axis over " + ", ".join(GRID_KEYS) + " or a key "
                           "under " + ", ".join(p + "*" for p in GRID_PREFIXES))
        values = check_type(field, values, list)
        if not values:
            raise BadInput(field, values, "a non-empty list of values")
        for i, v in enumerate(values):
            if isinstance(v, dict | list) or isinstance(v, float) and not math.isfinite(v):
                raise BadInput(f"{field}[{i}]", v, "a number, string or boolean")
        if len({json.dumps(v) for v in values}) != len(values):
            raise BadInput(field, values, "distinct values (each is a cell coordinate)")
        name = grid_axis_name(key)
        if name in _GRID_RESERVED or name in names:
            raise BadInput(field, values, f"an axis whose column {name!r} is not taken"
                           + (f" (by grid.{names[name]})" if name in names else ""))
        names[name] = key
        axes.append({"key": key, "name": name, "values": list(values)})
    cells = math.prod(len(a["values"]) for a in axes)
    if "cases" in raw and raw["cases"] != cells * draws:
        raise BadInput("cases", raw["cases"], f"{cells * draws} (cells x grid.draws = {cells} x "
                       f"{draws}) or absent")
    base = _base_of(raw)
    inert = None  # the inputs no cell uses so far: (field, value, needs), by field
    for cell in range(cells):  # every cell must be a valid campaign: refused before anything runs
        idx = _cell_index(axes, cell)
        try:
            cell_spec_ = resolve(cell_raw(base, axes, cell, draws), check_inert=False)
            found = {f: (f, v, n) for f, v, n in
                     inert_inputs(cell_spec_, given=[a["key"] for a in axes])}
            inert = found if inert is None else {f: inert[f] for f in inert if f in found}
            if not inert:
                continue
            if cell == cells - 1:
                field, value, needs = next(iter(inert.values()))
                raise Inert(field, value, f"only with {needs} (in no cell of the grid)")
        except BadInput as exc:
            for axis, j in zip(axes, idx, strict=True):
                if exc.field == axis["key"] or exc.field.startswith(axis["key"] + "."):
                    raise type(exc)(f"grid.{axis['key']}[{j}]", axis["values"][j],
                                    exc.allowed) from None
            raise
    spec = resolve({**base, "cases": cells * draws}, check_inert=False)
    spec["grid"] = {"axes": axes, "draws": draws}
    return spec


def overridden_by_grid(spec: dict, keys) -> str | None:
    """The first of the dotted ``keys`` (overrides given on top of a spec: ``--set``, the CLI's
    flags) that an axis of the resolved grid ``spec`` sets in every cell, so that the override
    would take no effect (None if there is none). The base spec may give an axis's key itself
    (it must be valid alone, e.g. a switch its magnitudes need)."""
    g = spec.get("grid")
    if not g:
        return None
    for key in keys:
        for axis in g["axes"]:
            if key == axis["key"] or key.startswith(axis["key"] + ".") or \
                    axis["key"].startswith(key + "."):
                return key
    return None


def cell_spec(spec: dict, cell: int) -> dict:
    """The resolved spec of grid cell ``cell``: the campaign the cell equals, bitwise
    (docs/studies.md §1; its case ``i`` is the grid's draw ``i`` of that cell)."""
    return _cell_spec(canonical_json(spec), cell)


@functools.lru_cache(maxsize=4096)
def _cell_spec(spec_json: str, cell: int) -> dict:
    spec = json.loads(spec_json)
    g = spec["grid"]
    base = {k: v for k, v in spec.items() if k not in ("grid", "cases")}
    return resolve(cell_raw(base, g["axes"], cell, g["draws"]), check_inert=False)
