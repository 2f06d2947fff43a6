"""The physics engine behind the campaigns: a chunk of case rows in, results out.

``run_chunk(spec, cases, keep_histories=...)`` turns the sampled case table into one batched
:class:`sfrj.loop.CaseInputs`, runs it in one compiled call per controller, and returns the
per-step thrust, command, applied cowl radius and rate-limit arrays (for the analysis), the
engine's per-case columns and, when asked, the long-format histories of docs/contracts.md §5.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import fields, replace
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from sfrj import commands, loop
from sfrj.physics import params as P
from sfrj.physics import plant
from sfrj.physics.effects import FAULTS, EffectParams, EffectsConfig, make_effect_params

from .. import specs as specmod
from ..model import jaxcache
from ..model.plant_inputs import equilibrium_model
from ..sampling.cases import sample_cases
from ..specs import ENGINE_COLUMNS
from ..specs.model import preset_config

jaxcache.enable()  # the persistent compilation cache, before the loop first compiles


class ChunkResult(NamedTuple):
    cases: pd.DataFrame
    thrust: np.ndarray  # [n_cases, n_steps] [N], NaN after burnout
    command: np.ndarray  # [n_cases, n_steps] [N]
    histories: pd.DataFrame | None
    r_0: np.ndarray | None = None  # [n_cases, n_steps] [m] the applied cowl radius
    rate_limited: np.ndarray | None = None  # [n_cases, n_steps] bool (only with the actuator)


def table_hash(spec: dict | None = None) -> str:
    """SHA-256 of the equilibrium table file a spec runs on: its ``table`` (a user's file) or
    the shipped default (recorded in the manifest; ``resume`` refuses a campaign whose table
    changed)."""
    import hashlib

    from surrogate.table import default_table_path

    path = (spec or {}).get("table") or default_table_path()
    return "file-sha256:" + hashlib.sha256(Path(path).read_bytes()).hexdigest()


def spec_equilibrium(spec: dict):
    """The equilibrium model of a resolved spec: Cantera, the shipped table or its ``table``."""
    return equilibrium_model(spec.get("equilibrium", "table"), spec.get("table"))


def effects_config(spec: dict) -> EffectsConfig:
    """The static effect switches of a resolved spec (all off without ``[effects]``)."""
    e = spec.get("effects")
    if not e:
        return EffectsConfig()
    return EffectsConfig(
        trajectory=e["trajectory"] != "constant", bounds=e["bounds"], knots=int(e["knots"]),
        actuator=bool(e["actuator"]), actuator_delay=int(e["actuator_delay_steps"]),
        fuel_lag=bool(e["fuel_lag"]), sensors=bool(e["sensors"]),
        sensor_delay=tuple(int(d) for d in e["sensor_delay_steps"]),
        faults=tuple(e["faults"]), bounds_model=e.get("bounds_model", "nominal"))


def loop_config(spec: dict, controller: str) -> loop.LoopConfig:
    """The loop's static options: the spec's effects, and the preset ``controller``
    (``sfrj.control.PRESETS``) with the spec's ``controller_options`` over it: each option the
    preset's config has as a field (``gain_scale``: the PI kinds; ``gain``: DMAC;
    ``noise_variance``: every kind, all of them add the excitation); a resolved spec has no
    other (campaigns.specs.spec.inert_inputs refuses them). Before, ``noise_variance`` reached the
    ``dmac`` kind only."""
    return loop.LoopConfig(n_steps=int(spec["steps"]), dt=float(spec["dt_s"]),
                           effects=effects_config(spec)).with_controller(
        preset_config(controller, spec.get("controller_options")))


def profiles(spec: dict, cases: pd.DataFrame):
    """``(altitude_profile, mach_profile)`` [n_cases, n_steps] of the spec's trajectory (None,
    None for a constant one): a linear ramp in time from (altitude_m, mach) to
    (altitude_end_m, mach_end), or the ``trajectory_table`` interpolated in time (held after
    its last row)."""
    e = spec.get("effects") or {}
    kind = e.get("trajectory", "constant")
    if kind == "constant":
        return None, None
    n, n_steps = len(cases), int(spec["steps"])
    if kind == "ramp":
        w = np.linspace(0.0, 1.0, n_steps)[None, :]
        h0, h1 = cases["altitude_m"].to_numpy(float), cases["altitude_end_m"].to_numpy(float)
        m0 = np.full(n, float(spec["mach"]))
        m1 = cases["mach_end"].to_numpy(float)
        return h0[:, None] + w * (h1 - h0)[:, None], m0[:, None] + w * (m1 - m0)[:, None]
    tab = np.asarray(e["trajectory_table"], float)
    t = np.arange(n_steps) * float(spec["dt_s"])
    h = np.interp(t, tab[:, 0], tab[:, 1])
    m = np.interp(t, tab[:, 0], tab[:, 2])
    return np.broadcast_to(h, (n, n_steps)).copy(), np.broadcast_to(m, (n, n_steps)).copy()


#: case-table column -> EffectParams field (per channel: three columns)
_EFFECT_COLUMNS = {"tau_a_s": "tau_a", "rate_mm_s": "rate", "k_e": "k_e",
                   "kappa_m2_s": "kappa", "beta": "beta", "fault_step": "fault_step",
                   "fault_ke": "fault_ke", "fault_throat": "fault_throat",
                   "model_alpha": "model_alpha", "model_eta_c": "model_eta_c"}
_CHANNEL_COLUMNS = {"noise": ("noise_p_t4", "noise_X_CO", "noise_thrust"),
                    "tau_s": ("tau_p_t4_s", "tau_X_CO_s", "tau_thrust_s")}


def _effect_values(cases: pd.DataFrame) -> dict:
    """The effect magnitudes a case table carries, as :class:`EffectParams` fields."""
    vals = {field: cases[col].to_numpy(float) for col, field in _EFFECT_COLUMNS.items()
            if col in cases}
    for field, cols in _CHANNEL_COLUMNS.items():
        if cols[0] in cases:
            vals[field] = np.stack([cases[c].to_numpy(float) for c in cols], axis=1)
    return vals


def effect_params(spec: dict, cases: pd.DataFrame):
    """The per-case :class:`EffectParams` of a case table (None without effects)."""
    if not effects_config(spec).needs_params:
        return None
    vals = _effect_values(cases)
    if "fault_step" not in vals:
        vals["fault_step"] = np.full(len(cases), np.inf)
    return make_effect_params(len(cases), **vals)


#: the smallest delay buffer of the effects program: every delay up to it (and the study's
#: 0..3 steps) runs in one program; a longer delay doubles it
DELAY_CAPACITY = 4


def _capacity(delay: int) -> int:
    c = DELAY_CAPACITY
    while c < delay:
        c *= 2
    return c


def program_effects(fxc: EffectsConfig) -> EffectsConfig:
    """The effect switches of the compiled program that runs a spec whose effects are ``fxc``
    (docs/dynamics.md §10): the paper's lean program without effects; else *the effects
    program*: every effect and fault on, the trajectory on (a constant flight is a constant
    profile), the bounds from a per-case model, the actuator delay a per-case index into a
    buffer of :func:`_capacity`, the bounds following the trajectory or not by a per-case
    switch. What the spec switches off is off in its cases' data, exactly
    (:func:`program_effect_params`), so one program serves every effect campaign without
    sensors, and one every campaign with sensors of the same delays. The sensors and their
    delays stay structural: with them off by data (zero lag, delay and noise) the measurement
    equals the plant's output exactly, yet the arithmetic on it compiles differently (XLA's
    CPU backend contracts a multiply and an add into one FMA where they meet in one fused
    kernel, and the sensors' selections and buffers move those boundaries), which moves the
    loop by ~1e-13 relative; so do the knots and the actuator delay's capacity (shapes)."""
    if fxc == EffectsConfig():
        return fxc
    return EffectsConfig(
        trajectory=True, bounds="follow", knots=fxc.knots, actuator=True,
        actuator_delay=_capacity(fxc.actuator_delay), fuel_lag=True, sensors=fxc.sensors,
        sensor_delay=fxc.sensor_delay, faults=FAULTS, bounds_model="model")


def program_effect_params(spec: dict, cases: pd.DataFrame) -> EffectParams:
    """The per-case effect data of the effects program (:func:`program_effects`) for a spec's
    case table: the spec's magnitudes; the identity of every effect it leaves off, chosen so
    that the program computes exactly (bitwise) what the spec's own switches would: the
    actuator off by its switch (``actuator_on``: r_0 from u, as without it), the fuel lag by
    beta = 1 (the fuel flow and port growth use ``1 rdot + 0 rdot_e``), the sensors by zero
    lag, delay and noise, the faults by a fault step at infinity (and the stuck fault by its
    switch), the bounds' model by its switch (``bounds_nominal``) or values (the case's own
    alpha and eta_c with ``true``)."""
    fxc = effects_config(spec)
    n = len(cases)
    vals = _effect_values(cases)
    if not fxc.fuel_lag:
        vals["beta"] = np.ones(n)
    if not fxc.faults or "fault_step" not in vals:
        vals["fault_step"] = np.full(n, np.inf)
    if fxc.bounds_model == "true":
        vals["model_alpha"] = cases["alpha"].to_numpy(float)
        vals["model_eta_c"] = cases["eta_c"].to_numpy(float)
    return make_effect_params(
        n, **vals, actuator_on=fxc.actuator, stuck_on="stuck" in fxc.faults,
        actuator_delay=fxc.actuator_delay if fxc.actuator else 0,
        follow=fxc.trajectory and fxc.bounds == "follow",
        bounds_nominal=fxc.bounds_model == "nominal")


def program(spec: dict, controller: str, cases: pd.DataFrame, command=None):
    """``(cfg, inputs)``: the compiled program's static options and its batched inputs for a
    case table. The static options are :func:`loop_config`'s with what can be data lifted out
    of them (issue "Every question in minutes"): the controller's batched options
    (``ControllerConfig.batched``: their defaults in the config, the spec's values per case)
    and the effects (:func:`program_effects`). The results are those of
    ``loop.simulate(case_inputs(...), loop_config(...))`` bitwise (tests/test_program.py)."""
    return lift(spec, cases, loop_config(spec, controller), case_inputs(spec, cases, command))


def lift(spec: dict, cases: pd.DataFrame, cfg: loop.LoopConfig, ci: loop.CaseInputs):
    """``(cfg, inputs)`` of :func:`program` from a spec's own static options ``cfg`` and inputs
    ``ci`` (its case table ``cases``)."""
    ccfg = cfg.controller
    # the batched options and the tunable fields (sfrj tune's, docs/tuning.md §2): data, so
    # that one program serves the preset and every tuned value of it
    lifted = tuple(dict.fromkeys((*ccfg.batched, *type(ccfg).tunable)))
    if lifted:
        defaults = {f.name: f.default for f in fields(ccfg)}
        options = {k: getattr(ccfg, k) for k in lifted}
        cfg = cfg.with_controller(replace(ccfg, **{k: defaults[k] for k in lifted}))
        ci = replace(ci, options={k: jnp.full(len(cases), float(v)) for k, v in options.items()})
    fxp = program_effects(cfg.effects)
    if fxp != cfg.effects:
        if not cfg.effects.trajectory:  # a constant flight: its constant profile
            shape = ci.command.shape
            ci = replace(ci, altitude_profile=jnp.broadcast_to(ci.params.altitude[:, None], shape),
                         mach_profile=jnp.broadcast_to(ci.params.mach[:, None], shape))
        ci = replace(ci, effects=program_effect_params(spec, cases))
        cfg = replace(cfg, effects=fxp)
    return cfg, ci


def semantic_history(hist: loop.StepOut, fxc: EffectsConfig) -> loop.StepOut:
    """The histories of a spec whose effects are ``fxc`` from its program's (which has every
    effect on): the fields of the effects the spec leaves off are None, as its own program's."""
    return hist._replace(
        altitude=hist.altitude if fxc.trajectory else None,
        mach=hist.mach if fxc.trajectory else None,
        r_0_cmd=hist.r_0_cmd if fxc.actuator else None,
        rate_limited=hist.rate_limited if fxc.actuator else None,
        y_meas=hist.y_meas if fxc.sensors else None,
        rdot_e=hist.rdot_e if fxc.fuel_lag else None)


def case_inputs(spec: dict, cases: pd.DataFrame, command=None) -> loop.CaseInputs:
    """The batched loop inputs of a case table (one row per case); ``command`` [n_cases,
    n_steps] overrides the piecewise-constant profile of ``commands_N``."""
    n_steps = int(spec["steps"])
    if command is None:
        command = np.stack([commands.piecewise(c, s, n_steps) for c, s in
                            zip(cases["commands_N"], cases["segment_steps"], strict=True)])
    alt_prof, mach_prof = profiles(spec, cases)
    return loop.make_cases(
        command=command, altitude=cases["altitude_m"].to_numpy(float),
        mach=float(spec.get("mach", P.MACH_0)), alpha=cases["alpha"].to_numpy(float),
        eta_c=cases["eta_c"].to_numpy(float), lam=cases["lam"].to_numpy(float),
        R_theta=cases["R_theta"].to_numpy(float), R_1=cases["R_1"].to_numpy(float),
        R_2=cases["R_2"].to_numpy(float), sigma_v=cases["sigma_v"].to_numpy(float),
        seed=cases["seed"].to_numpy(np.int64),
        # the noise keys: (seed, case id), or (seed, draw) in a grid (common random numbers)
        case_id=cases["draw" if "draw" in cases else "case_id"].to_numpy(np.int64),
        effects=effect_params(spec, cases), altitude_profile=alt_prof, mach_profile=mach_prof,
    )


def fraction_commands(spec: dict, cases: pd.DataFrame, eq) -> np.ndarray:
    """The ``reachable-fraction`` rule: command_k = F_lo + f (F_hi - F_lo) [N] at each step,
    with (F_lo, F_hi) the reachable range at nominal alpha and eta_c along the case's
    trajectory (throughout the run's burn, as :func:`reachable_range`), evaluated at
    ``effects.knots`` steps and linear in between; f the segment's fraction."""
    n_steps = int(spec["steps"])
    alt_prof, mach_prof = profiles(spec, cases)
    if alt_prof is None:
        alt_prof = np.repeat(cases["altitude_m"].to_numpy(float)[:, None], n_steps, axis=1)
        mach_prof = np.full_like(alt_prof, float(spec["mach"]))
    knots = int((spec.get("effects") or {}).get("knots", 17))
    ks = loop.knot_steps(n_steps, knots)
    h, m = alt_prof[:, ks], mach_prof[:, ks]
    lo, hi = reachable_range(h.ravel(), mach=m.ravel(), equilibrium=eq,
                             duration_s=n_steps * float(spec["dt_s"]))
    lo, hi = lo.reshape(h.shape), hi.reshape(h.shape)
    k = np.arange(n_steps)
    lo_k = np.stack([np.interp(k, ks, row) for row in lo])
    hi_k = np.stack([np.interp(k, ks, row) for row in hi])
    frac = np.stack([commands.piecewise(f, s, n_steps) for f, s in
                     zip(cases["command_fractions"], cases["segment_steps"], strict=True)])
    return lo_k + frac * (hi_k - lo_k)


def builtin_inputs(n_cases: int, n_steps: int, name: str = "mc-alpha-eta"):
    """The loop inputs of the first ``n_cases`` cases of a built-in campaign (its sampling)."""
    spec = specmod.load(name, {"cases": n_cases})
    table = sample_cases(spec, np.arange(n_cases))[list(ENGINE_COLUMNS)].reset_index(drop=True)
    spec = spec.replace(steps=int(n_steps))  # the command profile cut (or held) to n_steps
    return spec, table, case_inputs(spec, table)


@jax.jit
def _feasible_range(params, r_3_end, eq):
    """A case's reachable thrust range over the cowl travel *throughout the run*: the
    intersection of the ranges at the run's first and last port radius (the burn drifts thrust
    by ~2 %; a command is feasible only if reachable all along)."""
    r3 = jnp.stack([jnp.full_like(r_3_end, P.R3_INITIAL), r_3_end])
    lo = plant.solve(params, P.R0_MIN, r3, eq).thrust
    hi = plant.solve(params, P.R0_MAX, r3, eq).thrust
    return lo.max(axis=0), hi.min(axis=0)


@jax.jit
def _range_at(params, altitude, mach, r_3, eq, r0_lo, r0_hi, throat_scale):
    """Reachable thrust [N] of each case at its (altitude, mach, r_3) [n_cases, n_knots], with
    its own alpha and eta_c, over the cowl travel [r0_lo, r0_hi] and with the throat-area
    factor ``throat_scale`` (arrays of the same shape)."""
    pr = jax.tree_util.tree_map(lambda a: a[:, None], params)
    pr = P.make_params(altitude, mach, pr.alpha, pr.eta_c, pr.T_t0_override)
    mods = plant.PlantMods(throat_scale=throat_scale)
    return (plant.solve(pr, r0_lo, r_3, eq, mods=mods).thrust,
            plant.solve(pr, r0_hi, r_3, eq, mods=mods).thrust)


def _reach_limits(fxc: EffectsConfig, eff, ks, n: int):
    """``(r0_lo, r0_hi, throat_scale)`` [n, len(ks)] at the knot steps ``ks``: the cowl travel
    the actuator's effectiveness allows (``r̄_0 -/+ 1e-3 k_e u_max``, within the physical
    travel; after an effectiveness fault ``k_e fault_ke``) and the throat-area factor."""
    shape = (n, len(ks))
    k_e = jnp.ones(shape)
    ts = jnp.ones(shape)
    if eff is not None:
        after = jnp.asarray(ks)[None, :] >= eff.fault_step[:, None]
        if fxc.actuator:
            k_e = jnp.broadcast_to(eff.k_e[:, None], shape)
        if "effectiveness" in fxc.faults:
            k_e = jnp.where(after, k_e * eff.fault_ke[:, None], k_e)
        if "throat" in fxc.faults:
            ts = jnp.where(after, (1.0 + eff.fault_throat[:, None]) ** 2, 1.0)
    r0_lo = jnp.clip(P.R0_NOMINAL - P.U_SCALE * k_e * P.U_MAX, P.R0_MIN, P.R0_MAX)
    r0_hi = jnp.clip(P.R0_NOMINAL - P.U_SCALE * k_e * P.U_MIN, P.R0_MIN, P.R0_MAX)
    return r0_lo, r0_hi, ts


#: the last :func:`reachable_range` results, keyed by their exact inputs (see there)
_REACH_MEMO: OrderedDict = OrderedDict()
REACH_MEMO_MAX = 64


def reachable_range(altitude_m, *, mach=P.MACH_0, equilibrium="table", duration_s=50.0):
    """Reachable thrust [N] at nominal alpha and eta_c over the cowl travel, throughout the first
    ``duration_s`` of the burn (the port radius after it estimated at the nominal cowl), for the
    mc-altitude-thrust command rule. Returns ``(F_min, F_max)`` arrays.

    The port-radius estimate runs op by op (``plant.solve`` outside ``jit``): each call
    compiles its fixed-point and Newton loop bodies afresh (``jit(scan)``: new closures, new
    programs; ~1 s a call) and jitting it would round differently (~1e-15) and move every
    reachable-fraction campaign's commands. So the results are kept instead, per exact input
    (the altitudes' and Mach numbers' bytes and shapes, the duration, the equilibrium model
    object itself): a grid's batches and the adaptation study's sweeps ask again and again for
    the same draws, and a repeated call returns copies of what the first computed, bitwise."""
    eq = equilibrium_model(equilibrium) if isinstance(equilibrium, str) else equilibrium
    h = np.atleast_1d(np.asarray(altitude_m, float))
    m = np.asarray(mach, float)
    key = (id(eq), h.shape, h.tobytes(), m.shape, m.tobytes(), float(duration_s))
    hit = _REACH_MEMO.get(key)
    if hit is not None and hit[0] is eq:  # (the model kept alive in the entry: no id reuse)
        _REACH_MEMO.move_to_end(key)
        return hit[1].copy(), hit[2].copy()
    pr = P.make_params(altitude=h, mach=mach)
    rdot = plant.solve(pr, P.R0_NOMINAL, P.R3_INITIAL, eq).rdot
    r3_end = jnp.minimum(P.R3_INITIAL + rdot * duration_s, P.R3_MAX)
    lo, hi = (np.asarray(x) for x in _feasible_range(pr, r3_end, eq))
    _REACH_MEMO[key] = (eq, lo.copy(), hi.copy())
    while len(_REACH_MEMO) > REACH_MEMO_MAX:
        _REACH_MEMO.popitem(last=False)
    return lo, hi


def run_chunk(spec: dict, cases: pd.DataFrame, *, keep_histories: bool) -> ChunkResult:
    """Run a chunk of cases (rows as sampled by the campaign) in one compiled batch per
    controller; rows keep their order."""
    eq = spec_equilibrium(spec)
    cases = cases.reset_index(drop=True)
    n, n_steps = len(cases), int(spec["steps"])
    thrust = np.empty((n, n_steps))
    command = np.empty((n, n_steps))
    r_0 = np.empty((n, n_steps))
    rate_limited = None  # the actuator effect's flags, for the analysis' metrics
    extra = {k: np.empty(n, dt) for k, dt in [
        ("thrust_min_N", float), ("thrust_max_N", float), ("table_clamped_steps", np.int64),
        ("nonfinite", bool), ("burnout_step", np.int64), ("n_steps_run", np.int64),
        ("max_plant_residual", float), ("unstart_steps", np.int64)]}
    fxc = effects_config(spec)
    along = fxc.trajectory or fxc.dynamic  # feasibility checked along the run (see below)
    if along:
        extra["feasible"] = np.empty(n, bool)
    cmd_all = None
    if spec["commands"]["rule"] == "reachable-fraction":
        cmd_all = fraction_commands(spec, cases, eq)
        starts = [np.r_[0, np.cumsum(s)[:-1]] for s in cases["segment_steps"]]
        cases = cases.assign(commands_N=[list(map(float, c[st])) for c, st in
                                         zip(cmd_all, starts, strict=True)])
    bounds_cols = {f"bound_{s}_{name}": np.empty(n) for s in ("lo", "hi")
                   for name in ("p_t4_Pa", "X_CO", "thrust_N")}
    hist_parts = []
    for ctrl, idx in cases.groupby("controller", sort=False).indices.items():
        sub = cases.iloc[idx]
        # pad by repeating the last row to loop.preferred_batch: at least loop.MIN_SHARD cases
        # (below it a case's numbers would depend on the batch size) and a multiple of the
        # device count, so that the loop is split over every device
        n_pad = loop.preferred_batch(len(sub)) - len(sub)
        rows = np.r_[np.arange(len(sub)), np.full(n_pad, len(sub) - 1)]
        padded = sub.iloc[rows]
        cfg, ci = program(spec, ctrl, padded, None if cmd_all is None else cmd_all[idx][rows])
        # loop.simulate, through its exported program when a process exported it before
        # (campaigns/model/jaxcache.py: no tracing; the same program, bitwise)
        hist, summ = jaxcache.compiled(loop.simulate, (ci, cfg, eq), static=(1,))(ci, eq)
        keep = slice(0, len(sub))
        hist, summ = jax.tree_util.tree_map(lambda a, k=keep: np.asarray(a)[k], (hist, summ))
        hist = semantic_history(hist, fxc)
        ci = jax.tree_util.tree_map(lambda a, k=keep: a[k], ci)
        th = hist.thrust
        thrust[idx], command[idx] = th, hist.command
        r_0[idx] = hist.r_0
        if hist.rate_limited is not None:
            if rate_limited is None:
                rate_limited = np.zeros((n, n_steps), bool)
            rate_limited[idx] = hist.rate_limited
        if along:
            # the command must be reachable all along the run: checked at knots (the first and
            # last step, and along a trajectory), with the case's own alpha and eta_c, its port
            # radius there, the cowl travel its actuator effectiveness allows and the faults
            # active there (a stuck cowl is not modelled here: such a case counts as free)
            ks = loop.knot_steps(n_steps, fxc.knots if fxc.trajectory else 2)
            if fxc.trajectory:
                alt, mach = ci.altitude_profile[:, ks], ci.mach_profile[:, ks]
            else:
                alt = jnp.broadcast_to(ci.params.altitude[:, None], (len(sub), len(ks)))
                mach = jnp.broadcast_to(ci.params.mach[:, None], alt.shape)
            r0_lo, r0_hi, ts = _reach_limits(fxc, ci.effects, ks, len(sub))
            lo, hi = _range_at(ci.params, alt, mach, jnp.asarray(hist.r_3[:, ks]), eq,
                               r0_lo, r0_hi, ts)
            lo, hi = np.asarray(lo), np.asarray(hi)
            c = hist.command[:, ks]
            extra["feasible"][idx] = np.all((c >= lo) & (c <= hi), axis=1)
            if fxc.trajectory:
                lo, hi = lo[:, -1], hi[:, -1]  # reported: the range at the last step
            else:
                lo, hi = lo.max(axis=1), hi.min(axis=1)  # reported: reachable throughout
        else:
            r3_end = jnp.asarray(hist.r_3[:, -1])
            lo, hi = _feasible_range(ci.params, r3_end, eq)
        extra["thrust_min_N"][idx] = np.asarray(lo)
        extra["thrust_max_N"][idx] = np.asarray(hi)
        extra["unstart_steps"][idx] = np.asarray(summ.unstart_steps)
        extra["table_clamped_steps"][idx] = np.asarray(summ.table_clamped_steps)
        burn = np.asarray(summ.burnout_step)
        extra["burnout_step"][idx] = burn
        alive = ~hist.burnt
        finite = (np.isfinite(th) | ~alive) & np.isfinite(hist.u) & np.all(
            np.isfinite(hist.K), axis=-1)
        extra["nonfinite"][idx] = ~finite.all(axis=1)
        extra["n_steps_run"][idx] = alive.sum(axis=1)
        extra["max_plant_residual"][idx] = np.asarray(summ.max_residual)
        for j, name in enumerate(("p_t4_Pa", "X_CO", "thrust_N")):
            bounds_cols[f"bound_lo_{name}"][idx] = np.asarray(summ.bounds_lo)[:, j]
            bounds_cols[f"bound_hi_{name}"][idx] = np.asarray(summ.bounds_hi)[:, j]
        if keep_histories:
            hist_parts.append(_histories(sub["case_id"].to_numpy(np.int64), hist, spec))
    out = cases.copy()
    for k, v in {**extra, **bounds_cols}.items():
        out[k] = v
    hist_df = None
    if keep_histories:
        hist_df = pd.concat(hist_parts, ignore_index=True).sort_values(
            ["case_id", "k"], kind="stable", ignore_index=True)
    return ChunkResult(out, thrust, command, hist_df, r_0, rate_limited)


def _histories(case_ids: np.ndarray, h: loop.StepOut, spec: dict) -> pd.DataFrame:
    """Long format: one row per case and step (docs/contracts.md §5 columns)."""
    n, k = h.thrust.shape
    dt = float(spec["dt_s"])
    cols = {
        "case_id": np.repeat(case_ids, k),
        "k": np.tile(np.arange(k, dtype=np.int64), n),
        "t_s": np.tile(np.arange(k) * dt, n),
        "command_N": h.command.ravel(), "thrust_N": h.thrust.ravel(), "u": h.u.ravel(),
        "r_0_m": h.r_0.ravel(), "r_3_m": h.r_3.ravel(), "p_t4_Pa": h.p_t4.ravel(),
        "X_CO": h.X_CO.ravel(), "phi_G": h.phi_G.ravel(),
        "gain_accepted": h.gain_accepted.ravel(), "z": h.z.ravel(),
        "dc_gain": h.dc_gain.ravel(), "table_clamped": h.clamped.ravel(),
    }
    for j in range(h.K.shape[-1]):
        cols[f"K_{j}"] = h.K[..., j].ravel()
    for i in range(h.Theta.shape[-2]):
        for j in range(h.Theta.shape[-1]):
            cols[f"Theta_{i}_{j}"] = h.Theta[..., i, j].ravel()
    if spec.get("effects"):  # the effects' columns (docs/contracts.md §5), only when asked for
        cols["inlet_margin"] = h.inlet_margin.ravel()
        cols["unstart"] = (h.inlet_margin < 0.0).ravel()
        for name, col in (("altitude", "altitude_m"), ("mach", "mach"), ("r_0_cmd", "r_0_cmd_m"),
                          ("rate_limited", "rate_limited"), ("rdot_e", "rdot_e_m_s")):
            a = getattr(h, name)
            if a is not None:
                cols[col] = a.ravel()
        if h.y_meas is not None:
            for j, col in enumerate(("p_t4_meas_Pa", "X_CO_meas", "thrust_meas_N")):
                cols[col] = h.y_meas[..., j].ravel()
    return pd.DataFrame(cols)
