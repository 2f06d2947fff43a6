"""DMAC: RLS identification of a local linear model and an LQI gain every step (paper; docs/controller.md
§2-§6, §8-§11), on the controller interface of :mod:`sfrj.control.base`.

Per step k, one case (``observe``, ``act``) or the batch (``design``):

1. ``observe``: xi_k = normalized [p_t4, X_CO, thrust]; for k >= 1 the RLS update with the
   regressor [xi_{k-1}; u_{k-1} (applied); (1 if affine)];
2. ``design`` (batch): the LQI gain of the identified (A, B) with the acceptance test, keeping
   the last gain when rejected: warm Hewer steps certified by a Lyapunov test, SDA-30 where no
   certificate holds (``gain='hewer'``, docs/controller.md §11), or SDA-30 for every case
   (``gain='sda'``, the reference), or none (``gain='none'``);
3. ``act``: u_k = K_xi xi_k + K_q q_k + v_k, clipped to the cowl travel;
   q_{k+1} = q_k + (r_k - y_k) (frozen while saturated with ``anti_windup``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from . import _hewer, lqi, rls
from .base import (
    N_XI,
    Bounds,
    Controller,
    ControllerConfig,
    ControlOut,
    following,
    initial_bounds,
    normalized_error,
    saturate,
)

#: output map: y = C xi is the (normalized) thrust, the third measured state [paper]
C_OUT = jnp.array([[0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Config(ControllerConfig):
    """Static DMAC options (presets in :data:`sfrj.control.PRESETS`).

    Attributes
    ----------
    sign_guard : accept a gain only if the identified DC gain is negative (dT/du < 0 is known a
        priori: a larger u closes the cowl) [ours, docs/controller.md §5]
    affine : regressor [xi; u; 1] instead of the paper's [xi; u] [ours]
    kq_init : initial integral gain K_q (the paper: 0, i.e. K = 0 before the first model)
    timing : 'paper' (Variant A: the gain from data through k is used at k) or 'delayed'
        (Variant B, the group's code v11: the gain used at k is from data through k-1)
    sda_iters : SDA doublings (docs/controller.md §6.3: 30)
    gain : 'hewer' (warm Hewer steps with a Lyapunov certificate, SDA-30 fallback, docs/controller.md §11;
        the default), 'sda' (SDA-30 with the acceptance test at every step: the reference) or
        'none' (no gain is ever computed: K stays at its initial value; the benchmark's floor,
        plant + table + RLS without the gain)
    (and ``noise_variance``, ``anti_windup``, ``centred_bounds`` of
    :class:`~sfrj.control.base.ControllerConfig`)
    """

    kind: ClassVar[str] = "dmac"
    case_params: ClassVar[tuple[str, ...]] = ("lam", "R_theta", "R_1", "R_2", "sigma_v")
    sign_guard: bool = False
    affine: bool = False
    kq_init: float = 0.0
    timing: str = "paper"
    sda_iters: int = 30
    gain: str = "hewer"

    def __post_init__(self):
        if self.timing not in ("paper", "delayed"):
            raise ValueError(f"timing must be 'paper' or 'delayed', got {self.timing!r}")
        if self.gain not in ("hewer", "sda", "none"):
            raise ValueError(f"gain must be 'hewer', 'sda' or 'none', got {self.gain!r}")


class Consts(NamedTuple):
    """Per-case constants of a run."""

    bounds: Bounds
    envelope0: Bounds  # the a-priori envelope at step 0 (for bounds that follow a trajectory)
    lam: jax.Array  # RLS forgetting factor
    Q: jax.Array  # [4, 4] LQI state weight R_1 I
    R: jax.Array  # [1, 1] LQI input weight R_2


class State(NamedTuple):
    """Carried from step to step."""

    rls: rls.RLSState
    K: jax.Array  # [1, 4] last accepted gain (DMAC sign)
    q: jax.Array  # integrator
    xi_prev: jax.Array  # [3]
    u_prev: jax.Array  # last applied input (the regressor's u_{k-1})
    g_ref: jax.Array  # DC gain at which K was last accepted (NaN before): Hewer's warm start


class Obs(NamedTuple):
    """The step's intermediate, from ``observe`` through ``design`` to ``act``."""

    xi: jax.Array
    e: jax.Array
    K_use: jax.Array  # [1, 4] the gain applied at this step
    accepted: jax.Array
    dc_gain: jax.Array


def init(case, y0, envelope: Bounds, cfg: Config):
    """Bounds (centred on ``y0`` if configured), Theta_0 = 0, P_0 = I / R_theta, K_0 = [0 0 0
    K_q0], q = 0 (one case)."""
    n_reg = N_XI + 1 + int(cfg.affine)
    bounds = initial_bounds(y0, envelope, cfg)
    Q = case.R_1 * jnp.eye(N_XI + 1)
    R = jnp.reshape(case.R_2, (1, 1))
    K0 = jnp.zeros((1, N_XI + 1)).at[0, N_XI].set(cfg.kq_init)
    state = State(rls.rls_init(N_XI, n_reg, case.R_theta), K0, jnp.asarray(0.0),
                  jnp.zeros(N_XI), jnp.asarray(0.0), jnp.asarray(jnp.nan))
    return Consts(bounds, envelope, case.lam, Q, R), state, bounds


def observe(k, consts: Consts, state: State, y, command, envelope, cfg: Config):
    """Normalize ``y``; for k >= 1 the RLS update with [xi_{k-1}; u_{k-1} (; 1)] (one case)."""
    bounds = (consts.bounds if envelope is None
              else following(envelope, consts.envelope0, consts.bounds))
    xi, e = normalized_error(y, command, bounds)
    parts = [state.xi_prev, jnp.reshape(state.u_prev, (1,))] + ([jnp.ones(1)] if cfg.affine
                                                                 else [])
    new = rls.rls_update(state.rls.Theta, state.rls.P, jnp.concatenate(parts), xi, consts.lam)
    upd = k >= 1
    est = rls.RLSState(jnp.where(upd, new.Theta, state.rls.Theta),
                       jnp.where(upd, new.P, state.rls.P))
    n = jnp.shape(e)
    obs = Obs(xi, e, state.K, jnp.zeros(n, bool), jnp.full(n, jnp.nan))
    return state._replace(rls=est), obs


def batch_gain(Theta, Q, R, K, g_ref, cfg):
    """The LQI gain of the identified models of the whole BATCH: the SDA reference with its
    acceptance test (``cfg.gain == "sda"``) or the warm Hewer iteration with its certificate;
    ``(GainResult, g_ref)``, the reference DC gain updated where a gain was accepted. Shared by
    the incremental DMAC (:mod:`sfrj.control.dmac_incr`)."""
    if cfg.gain == "sda":
        g = jax.vmap(lambda th, q, r, k: lqi.dmac_gain(
            th, C_OUT, q, r, k, n_xi=N_XI, sign_guard=cfg.sign_guard, iters=cfg.sda_iters))(
            Theta, Q, R, K)
        return g, jnp.where(g.accepted, g.dc_gain, g_ref)
    return _hewer.hewer_gain(Theta, C_OUT, Q, R, K, g_ref, n_xi=N_XI, sign_guard=cfg.sign_guard,
                             iters=cfg.sda_iters)


def design(consts: Consts, state: State, obs: Obs, cfg: Config):
    """The gain for the whole BATCH (every leaf with a leading case axis)."""
    if cfg.gain == "none":
        return state, obs
    g, g_ref = batch_gain(state.rls.Theta, consts.Q, consts.R, state.K, state.g_ref, cfg)
    # Variant A uses the fresh gain now; Variant B uses the carried one (from k-1)
    K_use = g.K if cfg.timing == "paper" else state.K
    return (state._replace(K=g.K, g_ref=g_ref),
            obs._replace(K_use=K_use, accepted=g.accepted, dc_gain=g.dc_gain))


def act(consts: Consts, state: State, obs: Obs, v, cfg: Config):
    """u = K_xi xi + K_q q + v clipped to the cowl travel; the integrator (one case)."""
    K = obs.K_use
    u_raw = K[0, :N_XI] @ obs.xi + K[0, N_XI] * state.q + v
    u, q_next = saturate(u_raw, state.q, obs.e, K[0, N_XI], cfg.anti_windup)
    out = ControlOut(z=obs.e, gain_accepted=obs.accepted, dc_gain=obs.dc_gain, K=K[0],
                     Theta=state.rls.Theta)
    return u, state._replace(q=q_next, xi_prev=obs.xi, u_prev=u), out


CONTROLLER = Controller(init=init, observe=observe, design=design, act=act)
