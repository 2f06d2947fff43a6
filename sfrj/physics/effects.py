"""Effects beyond the quasi-static plant: cowl actuator, fuel thermal lag, sensors and faults
(docs/dynamics.md §3). The flight trajectory is per-step plant input (:mod:`sfrj.loop`).

Every effect is a static switch of :class:`EffectsConfig` (off by default: the loop's graph is
then exactly the quasi-static one) plus per-case magnitudes in :class:`EffectParams` (batched
leaves, sampled like any other parameter). The dynamic states live in :class:`DynState`, the
plant's part of the loop's carry. Every function here works on ONE case and is pure JAX.

Per step k (dt the controller sample time):

- actuator (E2): the cowl position ``a`` [u units: 1 = 1 mm of cowl] follows the command
  ``u[k - d]`` through a first-order lag and a rate limit,
  ``a <- a + clip((1 - exp(-dt/tau_a)) (u[k-d] - a), -rho dt, rho dt)``; the cowl sits at
  ``r_0 = r̄_0 - 1e-3 m * k_e a`` (k_e: the unknown effectiveness, nominal 1);
- fuel thermal lag (E3): ``rdot_e <- rdot_e + (1 - exp(-dt/tau)) (rdot_qs - rdot_e)``,
  ``tau = kappa / rdot_e^2``; the fuel flow (and the port growth) use
  ``beta rdot_qs + (1 - beta) rdot_e``; ``rdot_e`` starts at the quasi-static value;
- sensors (E4), per channel (p_t4, X_CO, thrust): a first-order lag, an integer delay, then
  relative Gaussian noise, ``y_m = y_lag[k - d] (1 + sigma eps_k)``;
- faults (E5) from step ``fault_step`` on: effectiveness ``k_e * fault_ke``, a stuck cowl
  (``a`` frozen), a throat-area change (``r_t (1 + fault_throat)``, area factor squared).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

FAULTS = ("effectiveness", "stuck", "throat")
BOUNDS_MODELS = ("nominal", "true", "model")
N_CHANNELS = 3  # p_t4, X_CO, thrust


@dataclass(frozen=True)
class EffectsConfig:
    """Static switches of the effects (all off: the paper's quasi-static plant).

    Attributes
    ----------
    trajectory : altitude and Mach are per-step inputs (``CaseInputs.altitude_profile``,
        ``mach_profile``); the envelope bounds and the feasibility follow them
    bounds : with a trajectory, 'follow' (the normalization bounds follow the flight condition,
        interpolated between ``knots``) or 'frozen' (the bounds of step 0 throughout)
    knots : steps at which the envelope is evaluated along a trajectory (linear in between)
    actuator : the cowl actuator (lag, rate limit, delay, effectiveness)
    actuator_delay : its integer delay d [steps]
    fuel_lag : the fuel thermal lag
    sensors : sensor lag, delay and noise on (p_t4, X_CO, thrust)
    sensor_delay : per channel integer delay [steps]
    faults : subset of ``FAULTS`` active from each case's ``fault_step``
    bounds_model : the model the normalization bounds come from (docs/dynamics.md §4.1):
        'nominal' (nominal alpha and eta_c: the designer's a-priori model), 'true' (the case's
        own alpha and eta_c: a perfect model) or 'model' (per-case ``model_alpha``,
        ``model_eta_c`` of :class:`EffectParams`: a deliberately wrong one)
    """

    trajectory: bool = False
    bounds: str = "follow"
    knots: int = 17
    actuator: bool = False
    actuator_delay: int = 0
    fuel_lag: bool = False
    sensors: bool = False
    sensor_delay: tuple[int, int, int] = (0, 0, 0)
    faults: tuple[str, ...] = ()
    bounds_model: str = "nominal"

    def __post_init__(self):
        if self.bounds_model not in BOUNDS_MODELS:
            raise ValueError(f"bounds_model must be one of {', '.join(BOUNDS_MODELS)}, got "
                             f"{self.bounds_model!r}")
        if len(self.sensor_delay) != N_CHANNELS:
            raise ValueError("sensor_delay needs one delay per channel (p_t4, X_CO, thrust)")
        if self.bounds not in ("follow", "frozen"):
            raise ValueError(f"bounds must be 'follow' or 'frozen', got {self.bounds!r}")
        if self.knots < 2:
            raise ValueError(f"knots must be >= 2, got {self.knots}")
        delays = (self.actuator_delay, *self.sensor_delay)
        if any(isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in delays):
            raise ValueError(f"delays must be integers >= 0 steps, got {delays}")
        if not isinstance(self.knots, int):
            raise ValueError(f"knots must be an integer, got {self.knots!r}")

        bad = set(self.faults) - set(FAULTS)
        if bad:
            raise ValueError(f"unknown faults {sorted(bad)}; known: {', '.join(FAULTS)}")

    @property
    def dynamic(self) -> bool:
        """Whether any effect with a state, or a fault, is on."""
        return self.actuator or self.fuel_lag or self.sensors or bool(self.faults)

    @property
    def needs_params(self) -> bool:
        """Whether the cases must carry :class:`EffectParams` (a dynamic effect, or bounds
        from a per-case model)."""
        return self.dynamic or self.bounds_model == "model"


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class EffectParams:
    """Per-case effect magnitudes (identity values by default; all leaves batchable).

    Attributes
    ----------
    tau_a : actuator time constant [s] (0: none)
    rate : actuator rate limit [u units/s = mm/s] (inf: none)
    k_e : cowl effectiveness [-] (1: nominal)
    kappa : fuel thermal diffusivity [m^2/s] (thermal lag tau = kappa / rdot^2)
    beta : share of the regression that responds at once [-]
    noise : per channel relative noise std [-], shape (3,)
    tau_s : per channel sensor time constant [s], shape (3,)
    fault_step : step of the fault [-] (a float holding an integer)
    fault_ke : effectiveness factor after the fault [-]
    fault_throat : relative throat-radius change after the fault [-]
    model_alpha, model_eta_c : the normalization bounds' model with ``bounds_model = 'model'``
        [m/s/Pa^n, -] (nominal by default)
    """

    tau_a: jax.Array = 0.0
    rate: jax.Array = jnp.inf
    k_e: jax.Array = 1.0
    kappa: jax.Array = 1e-7
    beta: jax.Array = 0.0
    noise: jax.Array = (0.0, 0.0, 0.0)
    tau_s: jax.Array = (0.0, 0.0, 0.0)
    fault_step: jax.Array = jnp.inf
    fault_ke: jax.Array = 1.0
    fault_throat: jax.Array = 0.0
    model_alpha: jax.Array = 4.44e-7  # = params.ALPHA_NOMINAL (effects imports no model)
    model_eta_c: jax.Array = 0.75  # = params.ETA_C_NOMINAL
    # The switches and delays as data (None: as the static EffectsConfig says). With them one
    # compiled program serves every effect campaign (docs/dynamics.md §10): the config's switch
    # on, its actuator delay the buffer's capacity, and each case's own values here.
    actuator_on: jax.Array | None = None  # bool: the cowl actuator acts (else r_0 from u)
    stuck_on: jax.Array | None = None  # bool: the stuck fault is one of the case's faults
    actuator_delay: jax.Array | None = None  # int: delay [steps] <= EffectsConfig.actuator_delay
    follow: jax.Array | None = None  # bool: the bounds follow the trajectory (bounds="follow")
    bounds_nominal: jax.Array | None = None  # bool: the bounds' model is the nominal one


#: the optional per-case switches and delays of :class:`EffectParams` (None unless given)
SWITCHES = {"actuator_on": jnp.bool_, "stuck_on": jnp.bool_, "actuator_delay": jnp.int32,
            "follow": jnp.bool_, "bounds_nominal": jnp.bool_}


def make_effect_params(n: int, **values) -> EffectParams:
    """:class:`EffectParams` for ``n`` cases: each value broadcast to (n,) ((n, 3) per channel);
    the switches and delays of :data:`SWITCHES` only where given."""
    base = EffectParams()
    out = {}
    for name in ("tau_a", "rate", "k_e", "kappa", "beta", "noise", "tau_s", "fault_step",
                 "fault_ke", "fault_throat", "model_alpha", "model_eta_c"):
        v = jnp.asarray(values.pop(name, getattr(base, name)), jnp.float64)
        shape = (n, N_CHANNELS) if name in ("noise", "tau_s") else (n,)
        out[name] = jnp.broadcast_to(v, shape)
    for name, dtype in SWITCHES.items():
        if name in values:
            out[name] = jnp.broadcast_to(jnp.asarray(values.pop(name), dtype), (n,))
    if values:
        raise TypeError(f"unknown effect parameters {sorted(values)}")
    return EffectParams(**out)


class DynState(NamedTuple):
    """The effects' states of one case (None where the effect is off)."""

    a: jax.Array | None = None  # actuator position [u units]
    u_buf: jax.Array | None = None  # [d] last commands, oldest first
    rdot_e: jax.Array | None = None  # effective regression rate [m/s]
    y_lag: jax.Array | None = None  # [3] sensors' lagged values
    y_buf: jax.Array | None = None  # [D, 3] past lagged values, oldest first


def _blend(tau, dt):
    """1 - exp(-dt/tau) of a first-order lag sampled at dt (1 for tau = 0: no lag)."""
    return jnp.where(tau > 0.0, -jnp.expm1(-dt / jnp.where(tau > 0.0, tau, 1.0)), 1.0)


def init_state(cfg: EffectsConfig, p: EffectParams, y0, rdot0) -> DynState:
    """The states at k = 0: the cowl at nominal (a = 0, no past command), the fuel at its
    quasi-static regression ``rdot0``, the sensors settled on ``y0``."""
    st = DynState()
    if cfg.actuator:
        st = st._replace(a=jnp.asarray(0.0), u_buf=jnp.zeros(cfg.actuator_delay))
    if cfg.fuel_lag:
        st = st._replace(rdot_e=jnp.asarray(rdot0))
    if cfg.sensors:
        D = max(cfg.sensor_delay)
        st = st._replace(y_lag=jnp.asarray(y0), y_buf=jnp.broadcast_to(y0, (D, N_CHANNELS)))
    return st


def faulted(p: EffectParams, k):
    """Whether the fault is active at step ``k``."""
    return k >= p.fault_step


def cowl_input(cfg: EffectsConfig, p: EffectParams, st: DynState, k):
    """The effective input that sets the cowl, k_e a (u units), with the effectiveness fault."""
    k_e = p.k_e
    if "effectiveness" in cfg.faults:
        k_e = jnp.where(faulted(p, k), k_e * p.fault_ke, k_e)
    return k_e * st.a


def throat_scale(cfg: EffectsConfig, p: EffectParams, k):
    """The throat-area factor at step ``k`` (None without a throat fault)."""
    if "throat" not in cfg.faults:
        return None
    return jnp.where(faulted(p, k), (1.0 + p.fault_throat) ** 2, 1.0)


def sense(cfg: EffectsConfig, p: EffectParams, st: DynState, y_true, eps, dt):
    """``(y_measured, state)``: lag, delay and relative noise ``eps`` (3 standard normals)."""
    y_lag = st.y_lag + _blend(p.tau_s, dt) * (y_true - st.y_lag)
    y_lag = jnp.where(p.tau_s > 0.0, y_lag, y_true)  # no lag: exactly the true value
    full = jnp.concatenate([st.y_buf, y_lag[None]], axis=0)  # [D + 1, 3], newest last
    D = full.shape[0] - 1
    delayed = jnp.stack([full[D - d, i] for i, d in enumerate(cfg.sensor_delay)])
    return delayed * (1.0 + p.noise * eps), st._replace(y_lag=y_lag, y_buf=full[1:])


def actuate(cfg: EffectsConfig, p: EffectParams, st: DynState, u, k, dt):
    """``(state, rate_limited)``: the actuator after the command ``u`` of step ``k``."""
    if cfg.actuator_delay:
        full = jnp.concatenate([st.u_buf, jnp.reshape(u, (1,))])
        # the case's own delay (<= the buffer's capacity) or the config's: full[0] is u[k - d]
        u_d = full[0] if p.actuator_delay is None else full[cfg.actuator_delay - p.actuator_delay]
        buf = full[1:]
    else:
        u_d, buf = u, st.u_buf
    move = _blend(p.tau_a, dt) * (u_d - st.a)
    lim = p.rate * dt
    limited = jnp.abs(move) > lim
    a = st.a + jnp.clip(move, -lim, lim)
    if "stuck" in cfg.faults:
        stuck = faulted(p, k) if p.stuck_on is None else faulted(p, k) & p.stuck_on
        a, limited = jnp.where(stuck, st.a, a), limited & ~stuck
    return st._replace(a=a, u_buf=buf), limited


def fuel_lag(p: EffectParams, st: DynState, rdot_qs, dt) -> DynState:
    """The effective regression rate after one step toward the quasi-static ``rdot_qs``."""
    tau = p.kappa / st.rdot_e**2
    return st._replace(rdot_e=st.rdot_e + _blend(tau, dt) * (rdot_qs - st.rdot_e))
