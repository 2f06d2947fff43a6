"""The closed loop: plant + controller, ``lax.scan`` over steps, ``vmap`` over cases.

Per step k (docs/controller.md §3, Variant A; docs/contracts.md §4: dt = 0.05 s):

1. plant: the cowl is at r_0 = r̄_0 - 0.001 m * u_{k-1} (u_{-1} = 0); the quasi-static plant is
   solved at (r_0, r_3), warm-started from the previous step's fixed point; the controller
   measures y_k = [p_t4, X_CO, thrust];
2. controller (:mod:`sfrj.control.base`): ``observe`` (per case), ``design`` (the whole batch,
   e.g. the DMAC gain) and ``act`` (per case) give u_k in the cowl travel;
3. plant: the port grows, r_3 += rdot dt (the paper's Eq. 3 has '-': sign erratum), until
   burnout at r_3,max, after which the case's outputs are masked (NaN thrust).

The scan carries the plant's state (:class:`PlantState`) and the controller's opaque state side
by side; the loop never names a controller (it looks its functions up once, at trace time,
with :func:`sfrj.control.controller_of`). Every per-case quantity (plant parameters, command
profile, hyperparameters, key) is a batched leaf of :class:`CaseInputs`; every shape- or
branch-setting option is a static field of :class:`LoopConfig`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import control
from .control import PRESETS, Bounds, ControllerConfig, controller_of
from .physics import effects as fx
from .physics import plant
from .physics.effects import EffectParams, EffectsConfig, make_effect_params
from .physics.params import (
    ALPHA_NOMINAL,
    ALTITUDE_NOMINAL_M,
    ETA_C_NOMINAL,
    MACH_0,
    R0_MAX,
    R0_MIN,
    R0_NOMINAL,
    R3_INITIAL,
    R3_MAX,
    U_SCALE,
    PlantConfig,
    PlantParams,
    make_params,
)

__all__ = [
    "PRESETS", "Bounds", "CaseInputs", "ControllerConfig", "LoopConfig", "PlantState",
    "RunSummary", "StepOut", "envelope_bounds", "excitation", "make_cases", "preferred_batch",
    "replace", "shard_count", "simulate",
]


@dataclass(frozen=True)
class LoopConfig:
    """Static options of a closed-loop run."""

    n_steps: int = 1000
    dt: float = 0.05  # [s] controller sample time
    controller: ControllerConfig = field(default_factory=lambda: PRESETS["dmac"])
    plant: PlantConfig = field(default_factory=PlantConfig)
    # p_4 fixed-point passes per step, warm-started: 1e-8 relative while the operating point
    # moves slowly (test_plant); up to ~1e-6 at a fault or on a fast trajectory (test_effects)
    warm_iters: int = 5
    effects: EffectsConfig = field(default_factory=EffectsConfig)  # all off: quasi-static

    def with_controller(self, name_or_cfg) -> LoopConfig:
        """Return a copy with the controller ``name_or_cfg`` (a :data:`PRESETS` name or config)."""
        cfg = PRESETS[name_or_cfg] if isinstance(name_or_cfg, str) else name_or_cfg
        return replace(self, controller=cfg)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class CaseInputs:
    """One case (or, with a leading batch axis on every leaf, a batch of cases)."""

    params: PlantParams
    command: jax.Array  # [n_steps] thrust command [N]
    lam: jax.Array  # RLS forgetting factor
    R_theta: jax.Array  # RLS regularization (P_0 = I / R_theta)
    R_1: jax.Array  # LQI state weight (R_1 I_4)
    R_2: jax.Array  # LQI input weight
    sigma_v: jax.Array  # excitation std (or variance, see ControllerConfig.noise_variance)
    seed: jax.Array  # campaign seed
    case_id: jax.Array  # case id: the excitation key derives from (seed, case_id) alone
    effects: EffectParams | None = None  # per-case effect magnitudes (LoopConfig.effects)
    altitude_profile: jax.Array | None = None  # [n_steps] altitude [m] (trajectory only)
    mach_profile: jax.Array | None = None  # [n_steps] flight Mach (trajectory only)
    # per-case values of the controller config's batched options (``ControllerConfig.batched``,
    # e.g. the PI kinds' gain_scale): they replace the config's fields case by case, so that
    # one compiled program serves every value (None: the config's own values)
    options: dict | None = None


def make_cases(*, command, altitude=None, mach=None, alpha=ALPHA_NOMINAL,
               eta_c=ETA_C_NOMINAL, lam=0.999,
               R_theta=1e2, R_1=1.0, R_2=1.0, sigma_v=1e-3, seed=0, case_id=None, effects=None,
               altitude_profile=None, mach_profile=None, options=None) -> CaseInputs:
    """A batch of cases from broadcastable per-case values; ``command`` is [n_cases, n_steps]
    (or [n_steps], shared). ``effects``: an :class:`~sfrj.physics.effects.EffectParams` with a
    leading case axis, or a dict of its fields (broadcast); ``altitude_profile`` and
    ``mach_profile`` [n_cases, n_steps] (or [n_steps]) for a trajectory (``altitude``/``mach``
    are then their first values unless given; otherwise 30 km and Mach 3.25). ``options``: a
    dict of the controller's batched options (``ControllerConfig.batched``), each broadcast to
    the cases."""
    command = np.atleast_2d(np.asarray(command, float))
    profs = [None if p is None else np.atleast_2d(np.asarray(p, float))
             for p in (altitude_profile, mach_profile)]
    if altitude is None:
        altitude = ALTITUDE_NOMINAL_M if profs[0] is None else profs[0][:, 0]
    if mach is None:
        mach = MACH_0 if profs[1] is None else profs[1][:, 0]
    scal = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, float)) for x in
                                 (altitude, mach, alpha, eta_c, lam, R_theta, R_1, R_2, sigma_v)))
    sizes = [command.shape[0], scal[0].shape[0], 0 if case_id is None else np.size(case_id)]
    sizes += [p.shape[0] for p in profs if p is not None]
    if isinstance(effects, dict):
        sizes += [np.shape(v)[0] for k, v in effects.items()
                  if np.ndim(v) >= (2 if k in ("noise", "tau_s") else 1)]
    n = max(sizes)
    scal = [np.broadcast_to(x, (n,)) for x in scal]
    command = np.broadcast_to(command, (n, command.shape[1]))
    case_id = np.arange(n) if case_id is None else np.broadcast_to(np.asarray(case_id), (n,))
    seed = np.broadcast_to(np.asarray(seed), (n,))
    altitude, mach, alpha, eta_c, lam, R_theta, R_1, R_2, sigma_v = (jnp.asarray(x) for x in scal)
    if isinstance(effects, dict):
        effects = make_effect_params(n, **effects)
    profiles = [None if p is None else jnp.asarray(np.broadcast_to(p, (n, command.shape[1])))
                for p in profs]
    if options:
        options = {k: jnp.asarray(np.broadcast_to(np.asarray(v, float), (n,)))
                   for k, v in options.items()}
    return CaseInputs(make_params(altitude, mach, alpha, eta_c), jnp.asarray(command), lam,
                      R_theta, R_1, R_2, sigma_v, jnp.asarray(seed, jnp.uint32),
                      jnp.asarray(case_id, jnp.uint32), effects, *profiles, options or None)


def case_config(ccfg: ControllerConfig, options: dict | None) -> ControllerConfig:
    """The controller config with the batched ``options`` (one case's values, or the batch's)
    in place of its fields."""
    return ccfg if not options else replace(ccfg, **options)


def envelope_bounds(params: PlantParams, eq, pcfg: PlantConfig, model=None) -> Bounds:
    """Fixed a-priori min-max bounds of [p_t4, X_CO, thrust]: the plant at the case's altitude
    and Mach with *nominal* alpha and eta_c (the controller does not know the true values), over
    the cowl travel x burn corners (docs/controller.md §2: never running min/max). ``model``:
    ``(alpha, eta_c)`` of the model the bounds come from instead of the nominal ones
    (``EffectsConfig.bounds_model``, docs/dynamics.md §4.1)."""
    alpha, eta_c = (ALPHA_NOMINAL, ETA_C_NOMINAL) if model is None else model
    nominal = make_params(params.altitude, params.mach, alpha, eta_c, params.T_t0_override)
    r0 = jnp.array([R0_MIN, R0_MIN, R0_MAX, R0_MAX])
    r3 = jnp.array([R3_INITIAL, R3_MAX, R3_INITIAL, R3_MAX])
    o = plant.solve(nominal, r0, r3, eq, pcfg)
    y = jnp.stack([o.p_t4, o.X_CO, o.thrust])  # [3, 4]
    return Bounds(y.min(axis=1), y.max(axis=1))


class StepOut(NamedTuple):
    """Per-step outputs (the histories of docs/contracts.md §5): the plant's, and the controller's
    :class:`~sfrj.control.ControlOut`; the fields after ``burnt`` are None unless their effect
    is on."""

    thrust: jax.Array  # true thrust [N] (NaN after burnout)
    command: jax.Array
    u: jax.Array
    r_0: jax.Array  # applied cowl radius [m]
    r_3: jax.Array
    p_t4: jax.Array
    X_CO: jax.Array
    phi_G: jax.Array
    gain_accepted: jax.Array
    z: jax.Array  # normalized tracking error r_n - y_n
    K: jax.Array  # [4]
    Theta: jax.Array  # [3, n_reg]
    dc_gain: jax.Array
    clamped: jax.Array
    residual: jax.Array
    burnt: jax.Array
    inlet_margin: jax.Array  # 1 - p_t2/(pi_crit p_t0): < 0 is an unstart
    altitude: jax.Array | None = None  # [m] (trajectory)
    mach: jax.Array | None = None  # (trajectory)
    r_0_cmd: jax.Array | None = None  # [m] the cowl radius the controller commanded (actuator)
    rate_limited: jax.Array | None = None  # the actuator ran at its rate limit (actuator)
    y_meas: jax.Array | None = None  # [3] measured p_t4, X_CO, thrust (sensors)
    rdot_e: jax.Array | None = None  # [m/s] effective regression rate (fuel lag)


class RunSummary(NamedTuple):
    """Per-case summary of a run: the normalization bounds (at step 0), clamped steps, the
    largest plant residual, the burnout step (-1 if none) and the unstart steps."""

    bounds_lo: jax.Array
    bounds_hi: jax.Array
    table_clamped_steps: jax.Array
    max_residual: jax.Array
    burnout_step: jax.Array  # -1 if none
    unstart_steps: jax.Array  # steps (before burnout) with inlet margin < 0


class PlantState(NamedTuple):
    """The plant's part of the loop's carry (one case)."""

    guess: plant.PlantGuess  # the last fixed point (warm start)
    r_3: jax.Array  # fuel-port radius [m]
    burnt: jax.Array  # r_3 reached r_3,max
    u: jax.Array  # the input applied at the last step, u_{k-1}: the cowl is at r̄_0 - U_SCALE u
    dyn: fx.DynState = fx.DynState()  # the effects' states (sfrj.physics.effects)


def measured(o: plant.PlantOutput):
    """What a controller measures: y = [p_t4 [Pa], X_CO [-], thrust [N]]."""
    return jnp.stack([o.p_t4, o.X_CO, o.thrust])


def excitation(case: CaseInputs, n_steps: int, noise_variance: bool):
    """The excitation v_k of one case, k < ``n_steps``: N(0, sigma_v^2) (or N(0, sigma_v) when
    ``noise_variance``), from a key that depends on (seed, case id) alone."""
    key = jax.random.fold_in(jax.random.PRNGKey(case.seed), case.case_id)
    std = jnp.sqrt(case.sigma_v) if noise_variance else case.sigma_v
    return std * jax.random.normal(key, (n_steps,))


def sensor_noise(case: CaseInputs, n_steps: int):
    """Standard normals [n_steps + 1, 3] of the sensors' noise of one case, from (seed, case
    id) and independent of the excitation: row 0 for the controller's initial reading, row
    k + 1 for step k."""
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(case.seed), case.case_id), 1)
    return jax.random.normal(key, (n_steps + 1, fx.N_CHANNELS))


def knot_steps(n_steps: int, knots: int) -> np.ndarray:
    """The steps at which a trajectory's envelope is evaluated (first and last included)."""
    return np.unique(np.round(np.linspace(0, n_steps - 1, knots)).astype(int))


def params_at(pr: PlantParams, case: CaseInputs, k):
    """The case's plant parameters at step(s) ``k`` of its trajectory."""
    return replace(pr, altitude=case.altitude_profile[k], mach=case.mach_profile[k])


def _interp_bounds(k, ks, lo, hi) -> Bounds:
    """Bounds at step ``k``, linear between the knots ``ks`` ([K]; lo, hi [K, 3])."""
    kf = jnp.asarray(k, jnp.float64)
    return Bounds(jax.vmap(lambda c: jnp.interp(kf, ks, c), in_axes=1)(lo),
                  jax.vmap(lambda c: jnp.interp(kf, ks, c), in_axes=1)(hi))


def _init_case(case: CaseInputs, cfg: LoopConfig, eq):
    """The envelope, the cold start at k = 0, the controller's start, the excitation and the
    initial carry of ONE case."""
    fxc = cfg.effects
    pr = case.params
    knots = None
    model = None  # the nominal model: the bounds exactly as without bounds_model
    if fxc.bounds_model == "true":
        model = (pr.alpha, pr.eta_c)
    elif fxc.bounds_model == "model":
        model = (case.effects.model_alpha, case.effects.model_eta_c)
    def envelope_of(model):
        if fxc.trajectory:
            ks = knot_steps(cfg.n_steps, fxc.knots)
            return jax.vmap(lambda k: envelope_bounds(params_at(pr, case, k), eq, cfg.plant,
                                                      model))(ks)
        return envelope_bounds(pr, eq, cfg.plant, model)

    env = envelope_of(model)
    nominal = None if case.effects is None else case.effects.bounds_nominal
    if model is not None and nominal is not None:
        # the nominal model by a per-case switch: its own envelope (the nominal alpha and eta_c
        # as constants, as without bounds_model: XLA folds them, so data of the same value
        # would compile to other roundings), selected exactly
        env0 = envelope_of(None)
        env = Bounds(jnp.where(nominal, env0.lo, env.lo), jnp.where(nominal, env0.hi, env.hi))
    if fxc.trajectory:
        knots = (jnp.asarray(knot_steps(cfg.n_steps, fxc.knots), jnp.float64), env.lo, env.hi)
        envelope = Bounds(env.lo[0], env.hi[0])
        pr0 = params_at(pr, case, 0)
    else:
        envelope = env
        pr0 = pr
    first = plant.solve(pr0, R0_NOMINAL, R3_INITIAL, eq, cfg.plant)  # cold start at k = 0
    y0 = measured(first)
    eps = sensor_noise(case, cfg.n_steps) if fxc.sensors else None
    dyn = fx.DynState()
    if fxc.dynamic:
        dyn = fx.init_state(fxc, case.effects, y0, first.rdot)
    if fxc.sensors:
        y0 = y0 * (1.0 + case.effects.noise * eps[0])  # the controller's initial reading
        eps = eps[1:]
    consts, cstate, bounds = controller_of(cfg.controller).init(
        case, y0, envelope, case_config(cfg.controller, case.options))
    noise = excitation(case, cfg.n_steps, cfg.controller.noise_variance)
    pstate = PlantState(first.guess, jnp.asarray(R3_INITIAL), jnp.asarray(False),
                        jnp.asarray(0.0), dyn)
    return (pr, consts, bounds, knots), (pstate, cstate), (noise, eps)


def _plant_solve(pr: PlantParams, ps: PlantState, k, fx_p, cfg: LoopConfig, eq):
    """Step 1 of ONE case: the plant at the applied cowl radius (with the effects' states)."""
    fxc = cfg.effects
    if fxc.actuator:
        # the cowl cannot leave its physical travel, whatever the effectiveness k_e
        r_0 = jnp.clip(R0_NOMINAL - U_SCALE * fx.cowl_input(fxc, fx_p, ps.dyn, k), R0_MIN,
                       R0_MAX)
        if fx_p.actuator_on is not None:  # the switch as data: off is exactly the plain cowl
            r_0 = jnp.where(fx_p.actuator_on, r_0, R0_NOMINAL - U_SCALE * ps.u)
    else:
        r_0 = R0_NOMINAL - U_SCALE * ps.u
    mods = None
    if fxc.fuel_lag or "throat" in fxc.faults:
        mods = plant.PlantMods(
            rdot_e=ps.dyn.rdot_e, beta=fx_p.beta if fxc.fuel_lag else None,
            throat_scale=fx.throat_scale(fxc, fx_p, k))
    o = plant.solve(pr, r_0, ps.r_3, eq, cfg.plant, guess=ps.guess, n_iter=cfg.warm_iters,
                    mods=mods)
    return o, r_0


def _plant_advance(ps: PlantState, o: plant.PlantOutput, u, k, fx_p, cfg: LoopConfig):
    """Step 3 of ONE case: the actuator and the fuel lag advance; the port grows (Eq. 3 with
    the sign erratum fixed), burnout at r_3,max. Returns ``(state, rate_limited)``."""
    fxc = cfg.effects
    dyn, limited = ps.dyn, None
    if fxc.actuator:
        dyn, limited = fx.actuate(fxc, fx_p, dyn, u, k, cfg.dt)
        if fx_p.actuator_on is not None:
            limited = limited & fx_p.actuator_on
    rdot = o.rdot
    if fxc.fuel_lag:
        rdot = o.rdot_fuel  # the surface regresses at the rate the fuel flow used
        dyn = fx.fuel_lag(fx_p, dyn, o.rdot, cfg.dt)
    grown = ps.r_3 + rdot * cfg.dt
    return PlantState(o.guess, jnp.minimum(grown, R3_MAX), ps.burnt | (grown >= R3_MAX), u,
                      dyn), limited


def _step_out(ps: PlantState, o, r_0, cmd, u, co: control.ControlOut, extra: dict) -> StepOut:
    burnt = ps.burnt
    return StepOut(
        thrust=jnp.where(burnt, jnp.nan, o.thrust), command=cmd, u=u, r_0=r_0, r_3=ps.r_3,
        p_t4=o.p_t4, X_CO=o.X_CO, phi_G=o.phi_G, gain_accepted=co.gain_accepted, z=co.z,
        K=co.K, Theta=co.Theta, dc_gain=co.dc_gain, clamped=o.clamped & ~burnt,
        residual=jnp.where(burnt, 0.0, o.residual), burnt=burnt, inlet_margin=o.inlet_margin,
        **extra,
    )


def _summary(hist: StepOut, bounds: Bounds) -> RunSummary:
    burn_idx = jnp.argmax(hist.burnt)
    return RunSummary(
        bounds.lo, bounds.hi, jnp.sum(hist.clamped), jnp.max(hist.residual),
        jnp.where(jnp.any(hist.burnt), burn_idx, -1),
        jnp.sum((hist.inlet_margin < 0.0) & ~hist.burnt),
    )


def _simulate(cases: CaseInputs, cfg: LoopConfig, eq):
    ccfg, fxc = cfg.controller, cfg.effects
    ctrl = controller_of(ccfg)
    if fxc.needs_params and cases.effects is None:
        raise ValueError("LoopConfig.effects turns an effect on, but the cases carry no effect "
                         "magnitudes: make_cases(..., effects=dict(...))")
    if fxc.trajectory and cases.altitude_profile is None:
        raise ValueError("LoopConfig.effects.trajectory needs make_cases(..., altitude_profile="
                         "..., mach_profile=...)")
    bad = set(cases.options or ()) - set(ccfg.batched) - set(ccfg.tunable)
    if bad:
        raise ValueError(f"make_cases(options=...): {sorted(bad)} are not batched options of "
                         f"the {ccfg.kind} controller (batched: {list(ccfg.batched)}; "
                         f"tunable: {list(ccfg.tunable)})")
    opts = cases.options
    (pr, consts, bounds, knots), carry0, (noise, eps) = jax.vmap(
        _init_case, in_axes=(0, None, None))(cases, cfg, eq)
    fx_p = cases.effects
    follow = fxc.trajectory and fxc.bounds == "follow"
    solve = jax.vmap(lambda p, s, k, e: _plant_solve(p, s, k, e, cfg, eq),
                     in_axes=(0, 0, None, 0))
    observe = jax.vmap(lambda k, c, s, y, r, env, o: ctrl.observe(k, c, s, y, r, env,
                                                                  case_config(ccfg, o)),
                       in_axes=(None, 0, 0, 0, 0, 0, 0))
    act = jax.vmap(lambda c, s, ob, v, o: ctrl.act(c, s, ob, v, case_config(ccfg, o)))
    advance = jax.vmap(lambda s, o, u, k, e: _plant_advance(s, o, u, k, e, cfg),
                       in_axes=(0, 0, 0, None, 0))
    sense = jax.vmap(lambda e, d, y, n: fx.sense(fxc, e, d, y, n, cfg.dt))
    out = jax.vmap(_step_out)

    def step(carry, inp):
        k, cmd, v, e_k, h_k, M_k = inp
        ps, cs = carry
        pr_k = pr if not fxc.trajectory else replace(pr, altitude=h_k, mach=M_k)
        o, r_0 = solve(pr_k, ps, k, fx_p)
        y = jax.vmap(measured)(o)
        extra = {}
        if fxc.sensors:
            y, dyn = sense(fx_p, ps.dyn, y, e_k)
            ps = ps._replace(dyn=dyn)
            extra["y_meas"] = y
        env = (jax.vmap(_interp_bounds, in_axes=(None, 0, 0, 0))(k, *knots) if follow
               else None)
        if env is not None and fx_p is not None and fx_p.follow is not None:
            env = control.base.Envelope(env.lo, env.hi, fx_p.follow)  # follow or not: data
        cs, ob = observe(k, consts, cs, y, cmd, env, opts)
        if ctrl.design is not None:
            cs, ob = ctrl.design(consts, cs, ob, case_config(ccfg, opts))
        u, cs, co = act(consts, cs, ob, v, opts)
        ps_next, limited = advance(ps, o, u, k, fx_p)
        if fxc.trajectory:
            extra.update(altitude=h_k, mach=M_k)
        if fxc.actuator:
            extra.update(r_0_cmd=R0_NOMINAL - U_SCALE * u, rate_limited=limited)
        if fxc.fuel_lag:
            extra["rdot_e"] = ps.dyn.rdot_e
        return (ps_next, cs), out(ps, o, r_0, cmd, u, co, extra)

    ks = jnp.arange(cfg.n_steps)
    xs = (ks, cases.command.T, noise.T,
          None if eps is None else jnp.swapaxes(eps, 0, 1),
          None if not fxc.trajectory else cases.altitude_profile.T,
          None if not fxc.trajectory else cases.mach_profile.T)
    _, hist = jax.lax.scan(step, carry0, xs)
    hist = jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), hist)  # [case, step, ...]
    return hist, jax.vmap(_summary)(hist, bounds)


class OpenLoopOut(NamedTuple):
    """Per-step outputs of :func:`open_loop` ([case, step]; None where the effect is off)."""

    thrust: jax.Array  # true thrust [N]
    u: jax.Array  # the input given
    r_0: jax.Array  # applied cowl radius [m]
    r_3: jax.Array
    p_t4: jax.Array
    X_CO: jax.Array
    inlet_margin: jax.Array
    y_meas: jax.Array | None
    rdot_e: jax.Array | None


@functools.partial(jax.jit, static_argnames=("cfg",))
def open_loop(cases: CaseInputs, u, cfg: LoopConfig, eq) -> OpenLoopOut:
    """The plant with its effects (``cfg.effects``) driven by a given input ``u`` [n_cases,
    n_steps] instead of a controller: e.g. the response of thrust to a cowl step through the
    actuator, the fuel lag and the sensors (``sfrj plant --step-response``). Step k applies
    ``u[k]`` after the plant is solved, as the closed loop does."""
    fxc = cfg.effects
    if fxc.dynamic and cases.effects is None:
        raise ValueError("LoopConfig.effects turns an effect on, but the cases carry no effect "
                         "magnitudes: make_cases(..., effects=dict(...))")

    def init(case):
        pr = case.params if not fxc.trajectory else params_at(case.params, case, 0)
        first = plant.solve(pr, R0_NOMINAL, R3_INITIAL, eq, cfg.plant)
        dyn = (fx.init_state(fxc, case.effects, measured(first), first.rdot) if fxc.dynamic
               else fx.DynState())
        eps = sensor_noise(case, cfg.n_steps)[1:] if fxc.sensors else None
        return PlantState(first.guess, jnp.asarray(R3_INITIAL), jnp.asarray(False),
                          jnp.asarray(0.0), dyn), eps

    ps0, eps = jax.vmap(init)(cases)
    fx_p = cases.effects

    def step(ps, inp):
        k, u_k, e_k, h_k, M_k = inp
        pr = (cases.params if not fxc.trajectory
              else replace(cases.params, altitude=h_k, mach=M_k))
        o, r_0 = jax.vmap(lambda p, s, e: _plant_solve(p, s, k, e, cfg, eq))(pr, ps, fx_p)
        y_m = None
        if fxc.sensors:
            y_m, dyn = jax.vmap(lambda e, d, y, n: fx.sense(fxc, e, d, y, n, cfg.dt))(
                fx_p, ps.dyn, jax.vmap(measured)(o), e_k)
            ps = ps._replace(dyn=dyn)
        nxt, _ = jax.vmap(lambda s, o_, u_, e: _plant_advance(s, o_, u_, k, e, cfg))(
            ps, o, u_k, fx_p)
        out = OpenLoopOut(o.thrust, u_k, r_0, ps.r_3, o.p_t4, o.X_CO, o.inlet_margin, y_m,
                          ps.dyn.rdot_e if fxc.fuel_lag else None)
        return nxt, out

    u = jnp.asarray(u, jnp.float64)
    xs = (jnp.arange(cfg.n_steps), u.T, None if eps is None else jnp.swapaxes(eps, 0, 1),
          None if not fxc.trajectory else cases.altitude_profile.T,
          None if not fxc.trajectory else cases.mach_profile.T)
    _, hist = jax.lax.scan(step, ps0, xs)
    return jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), hist)


#: smallest batch per device: XLA rounds batches of 1-2 cases differently (at 1e-13 N), so a
#: case's numbers are bitwise independent of its batch only from 4 cases up (the campaign engine
#: pads smaller batches to this size)
MIN_SHARD = 4


def shard_count(n_cases: int) -> int:
    """Devices :func:`simulate` splits a batch of ``n_cases`` over: the most devices ``d`` of the
    default backend with ``n_cases % d == 0`` and at least :data:`MIN_SHARD` cases each."""
    d = jax.device_count()
    while d > 1 and (n_cases % d or n_cases // d < MIN_SHARD):
        d -= 1
    return d


def preferred_batch(n_cases: int) -> int:
    """The batch size to pad ``n_cases`` to (by repeating a case): at least :data:`MIN_SHARD`
    and, from ``MIN_SHARD`` cases per device up, a multiple of the device count, so that
    :func:`simulate` uses every device."""
    n = max(int(n_cases), MIN_SHARD)
    d = jax.device_count()
    if d > 1 and n >= MIN_SHARD * d:
        n = -(-n // d) * d
    return n


@functools.partial(jax.jit, static_argnames=("cfg",))
def simulate(cases: CaseInputs, cfg: LoopConfig, eq):
    """Run a batch of cases (every leaf of ``cases`` with a leading case axis) in one compiled
    call: a ``lax.scan`` over steps whose body works on the whole batch (the plant and the
    controller's ``observe`` and ``act`` ``vmap``-ped over cases, its ``design`` on the batch).

    The batch is split over the default backend's devices where it divides evenly
    (:func:`shard_count`; ``shard_map``, each device an independent copy of the loop on its
    cases: on CPU one device per core, see :mod:`sfrj`). A case's results depend on its own
    inputs only, never on the other cases of the batch nor on the split
    (tests/test_perf_equivalence.py checks a case alone against the same case in a batch, and
    the split against one device, bitwise).
    """
    d = shard_count(cases.command.shape[0])
    if d == 1:
        return _simulate(cases, cfg, eq)
    from jax.sharding import Mesh, PartitionSpec

    mesh = Mesh(np.array(jax.devices()[:d]), ("cases",))
    split = jax.tree_util.tree_map(lambda _: PartitionSpec("cases"), cases)
    run = jax.shard_map(lambda c, e: _simulate(c, cfg, e), mesh=mesh,
                        in_specs=(split, PartitionSpec()), out_specs=PartitionSpec("cases"),
                        check_vma=False)
    return run(cases, eq)
