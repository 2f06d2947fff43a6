"""Incremental (velocity-form) DMAC: RLS on increments, the LQI gain of the increment model,
u_k = u_{k-1} + du_k (docs/controller.md §13), on the controller interface of
:mod:`sfrj.control.base`.

The positional model of :mod:`sfrj.control.dmac`, xi_{k+1} = A xi_k + B u_k, has no constant: once
the operating point moves far from where the regressors started, its consistent fit is the
*secant* through the origin, not the local slope (docs/controller.md §10, issue 16). On
increments the operating point cancels:

    dxi_{k+1} = A dxi_k + B du_k,    dxi_k = xi_k - xi_{k-1},  du_k = u_k - u_{k-1}

and the identified DC gain C (I - A)^-1 B is the local slope. With the augmented state
x_k = [dxi_k; e_{k-1}] (e_k = r_n - y_n, the normalized tracking error; for a constant command
e_k = e_{k-1} - C dxi_k) the increment model augments exactly as the positional one,
``[[A, 0], [-C, 1]]``, ``[[B], [0]]``, so the gain machinery of :mod:`sfrj.control.lqi` /
:mod:`sfrj.control._hewer` is reused unchanged (acceptance test, sign guard, Lyapunov or SDA
certificate that the augmented closed loop is stable). Per step k, one case (``observe``,
``act``) or the batch (``design``):

1. ``observe``: xi_k = normalized [p_t4, X_CO, thrust] on bounds frozen at step 0 (only their
   widths matter on increments); dxi_k = xi_k - xi_{k-1}; for k >= 2 the RLS update with the
   regressor s [dxi_{k-1}; du_{k-1} (applied)] and the target s dxi_k (s = ``increment_scale``);
2. ``design`` (batch): the LQI gain of the identified increment model with the acceptance test
   (a stabilizing certificate, i.e. spectral radius of the augmented closed loop < 1, the caps,
   and the known-sign guard on its DC gain), keeping the last accepted gain when rejected;
3. ``act``: du_k = K_xi dxi_k + K_q e_{k-1} + v_k; u_k = clip(u_{k-1} + du_k) with u_{k-1} the
   applied input (the velocity form cannot wind up); du_k (applied) = u_k - u_{k-1}.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from ..physics.params import U_MAX, U_MIN
from . import _hewer, dmac, lqi, rls
from .base import (
    N_XI,
    Bounds,
    Controller,
    ControllerConfig,
    ControlOut,
    following,
    initial_bounds,
    normalized_error,
)


@dataclass(frozen=True)
class Config(ControllerConfig):
    """Static options of the incremental DMAC (preset ``dmac-incr`` in
    :data:`sfrj.control.PRESETS`).

    Attributes
    ----------
    sign_guard : accept a gain only if the increment model's DC gain is negative (dT/du < 0)
    kq_init : initial K_q, the gain on e_{k-1} before the first accepted gain (-1: the known
        sign, an integral action of ~0.17 per step at 30 km)
    increment_scale : the RLS runs on s dxi and s du (s = ``increment_scale``): Theta is
        invariant to this joint scaling, so it only weakens the prior R_theta (P_0 = I / R_theta)
        relative to the data by s^2; increments are ~1e-3..1e-1 where the positional regressors
        are O(1), and with s = 1 the paper's R_theta = 1e2 keeps Theta near 0 for the whole run
    error_weight : LQI weight of the tracking-error state relative to the increments,
        Q = R_1 diag(1, 1, 1, error_weight) over [dxi; e_{k-1}]; 1 is the paper's R_1 I. The
        velocity-form cost weights the *increments* of xi, so with 1 the loop is slow where the
        identified slope |g| is small (closed-loop contraction ~ 1 - sqrt(w) |g| per step for
        small w g^2, docs/controller.md §13.1)
    affine : regressor [s dxi; s du; 1], model [A B c] (the gain ignores c): c absorbs the drift of
        xi that the flight condition causes at constant input (on a trajectory), which the
        bias-free increment model can only explain by a unit eigenvalue of A
    lam_c : forgetting factor of the constant c alone (``affine``); 0: the case's lambda (one
        ordinary RLS); otherwise the covariance is inflated by diag(1/lam, ..., 1/lam_c) before
        each update (RLS with one forgetting factor per parameter); ignored without ``affine``
    follow_scaling : normalize with the trajectory's envelope at each step (``bounds = "follow"``
        of the spec); default False: the scaling stays frozen at step 0 whatever the spec says
        (a changing scale would itself be an increment of xi the model does not explain)
    sda_iters : SDA doublings (docs/controller.md §6.3: 30)
    gain : 'hewer' (the fast certified gain with its SDA-30 fallback, docs/controller.md §11) or
        'sda' (SDA-30 with the acceptance test for every case at every step: the reference)
    input_lags, output_lags : n_u, n_y in 1..:data:`MAX_LAGS`: the ARX model on increments
        dxi_{k+1} = sum_{i<n_y} A_i dxi_{k-i} + sum_{j<n_u} B_j du_{k-j} (+ c), Theta =
        [A_0 .. A_{n_y-1}, B_0 .. B_{n_u-1} (, c)], and the LQI gain of its realization on
        z_k = [dxi_k; ..; dxi_{k-n_y+1}; du_{k-1}; ..; du_{k-n_u+1}] (docs/controller.md
        §13.4); 1, 1: the model [A B] above. ``gain = 'hewer'`` needs n_z = 3 n_y + n_u - 1
        <= :data:`sfrj.control._hewer.HEWER_MAX_NZ`
    (and ``noise_variance``, ``centred_bounds`` of :class:`~sfrj.control.base.ControllerConfig`;
    ``anti_windup`` has no effect: the velocity form accumulates the applied input)
    """

    kind: ClassVar[str] = "dmac-incr"
    case_params: ClassVar[tuple[str, ...]] = ("lam", "R_theta", "R_1", "R_2", "sigma_v")
    sign_guard: bool = True
    kq_init: float = -1.0
    increment_scale: float = 100.0
    error_weight: float = 1.0
    affine: bool = False
    lam_c: float = 0.0
    follow_scaling: bool = False
    sda_iters: int = 30
    gain: str = "hewer"
    input_lags: int = 1
    output_lags: int = 1

    def __post_init__(self):
        if not 0.0 <= self.lam_c <= 1.0:
            raise ValueError(f"lam_c must be in [0, 1], got {self.lam_c!r}")
        if self.gain not in ("hewer", "sda"):
            raise ValueError(f"gain must be 'hewer' or 'sda', got {self.gain!r}")
        for name in ("input_lags", "output_lags"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_LAGS:
                raise ValueError(f"{name} must be an integer in [1, {MAX_LAGS}], got {v!r}")
        if self.gain == "hewer" and self.n_z > _hewer.HEWER_MAX_NZ:
            raise ValueError(
                f"gain='hewer' needs 3 output_lags + input_lags - 1 <= {_hewer.HEWER_MAX_NZ}, "
                f"got {self.n_z} (output_lags={self.output_lags}, input_lags={self.input_lags});"
                " use gain='sda'")

    @property
    def n_z(self) -> int:
        """Dimension of the realized state z (3 n_y + n_u - 1)."""
        return lqi.lagged_dims(N_XI, self.output_lags, self.input_lags)

    @property
    def lagged(self) -> bool:
        """Whether the model has lags (``output_lags`` or ``input_lags`` > 1)."""
        return self.input_lags > 1 or self.output_lags > 1

    def follows_bounds(self) -> bool:
        """The scaling follows the envelope only with ``follow_scaling`` (else frozen at k = 0)."""
        return self.follow_scaling


#: the largest ``input_lags`` / ``output_lags``
MAX_LAGS = 4


class Consts(NamedTuple):
    """Per-case constants of a run."""

    bounds: Bounds
    envelope0: Bounds
    lam: jax.Array
    Q: jax.Array  # [n_z+1, n_z+1] R_1 diag(1, .., 1, error_weight) over [z; e_{k-1}]
    R: jax.Array  # [1, 1] R_2


class State(NamedTuple):
    """Carried from step to step."""

    rls: rls.RLSState  # Theta = [A B] (or [A B c]) of the increment model
    K: jax.Array  # [1, n_z + 1] last accepted gain (DMAC sign)
    g_ref: jax.Array  # DC gain at which K was accepted (NaN before)
    xi_prev: jax.Array  # [3] xi_{k-1}
    dxi_prev: jax.Array  # [3] dxi_{k-1}
    e_prev: jax.Array  # e_{k-1} (0 at k = 0)
    u_prev: jax.Array  # applied u_{k-1} (0 at k = 0)
    du_prev: jax.Array  # applied du_{k-1}
    # the older increments (output_lags, input_lags > 1; empty otherwise), 0 before the start:
    # before observe at step k, dxi_{k-2} .. dxi_{k-n_y} and du_{k-2} .. du_{k-n_u}
    dxi_lags: jax.Array  # [n_y - 1, 3]
    du_lags: jax.Array  # [n_u - 1]


class Obs(NamedTuple):
    """The step's intermediate, from ``observe`` through ``design`` to ``act``."""

    dxi: jax.Array
    e: jax.Array
    K_use: jax.Array
    accepted: jax.Array
    dc_gain: jax.Array


def rls_update_multi(Theta, P, regressor, target, lam):
    """One RLS step with a forgetting factor per parameter (one case).

    The covariance is inflated first, P~ = D P D with D = diag(lam)^-1/2, then updated with unit
    weight: P <- P~ - (P~ phi)(P~ phi)^T / (1 + phi^T P~ phi), symmetrized, and
    Theta <- Theta + (target - Theta phi)(phi^T P_new). With every lam_i equal to lam this is
    :func:`sfrj.control.rls.rls_update` (the same algebra in another order).

    Parameters
    ----------
    Theta : array, shape (n_xi, n_reg)
    P : array, shape (n_reg, n_reg)
    regressor : array, shape (n_reg,)
    target : array, shape (n_xi,)
    lam : array, shape (n_reg,)
        Forgetting factor of each parameter (column of Theta), in (0, 1] [-].

    Returns
    -------
    rls.RLSState
    """
    d = 1.0 / jnp.sqrt(lam)
    Pt = P * d[:, None] * d[None, :]
    Pphi = Pt @ regressor
    P_new = lqi._sym(Pt - jnp.outer(Pphi, Pphi) / (1.0 + regressor @ Pphi))
    return rls.RLSState(Theta + jnp.outer(target - Theta @ regressor, regressor @ P_new), P_new)


def init(case, y0, envelope: Bounds, cfg: Config):
    """Frozen bounds (centred on ``y0`` if configured), Theta_0 = 0, P_0 = I / R_theta,
    K_0 = [0 .. 0 kq_init], zero increments and histories (one case)."""
    bounds = initial_bounds(y0, envelope, cfg)
    n_z = cfg.n_z
    Q = case.R_1 * jnp.diag(jnp.array([1.0] * n_z + [cfg.error_weight]))
    R = jnp.reshape(case.R_2, (1, 1))
    K0 = jnp.zeros((1, n_z + 1)).at[0, n_z].set(cfg.kq_init)
    z = jnp.asarray(0.0)
    n_reg = N_XI * cfg.output_lags + cfg.input_lags + int(cfg.affine)
    state = State(rls.rls_init(N_XI, n_reg, case.R_theta), K0, jnp.asarray(jnp.nan),
                  jnp.zeros(N_XI), jnp.zeros(N_XI), z, z, z,
                  jnp.zeros((cfg.output_lags - 1, N_XI)), jnp.zeros(cfg.input_lags - 1))
    return Consts(bounds, envelope, case.lam, Q, R), state, bounds


def observe(k, consts: Consts, state: State, y, command, envelope, cfg: Config):
    """Normalize ``y``, form dxi_k; for k >= 2 the RLS update on increments with the regressor
    s [dxi_{k-1}; ..; dxi_{k-n_y}; du_{k-1}; ..; du_{k-n_u} (; 1)] (one case)."""
    bounds = (following(envelope, consts.envelope0, consts.bounds)
              if envelope is not None and cfg.follow_scaling else consts.bounds)
    xi, e = normalized_error(y, command, bounds)
    dxi = jnp.where(k >= 1, xi - state.xi_prev, 0.0)
    s = cfg.increment_scale
    phi = s * jnp.concatenate([state.dxi_prev, state.dxi_lags.reshape(-1),
                               jnp.reshape(state.du_prev, (1,)), state.du_lags])
    n_lin = phi.shape[0]
    if cfg.affine:
        phi = jnp.concatenate([phi, jnp.ones(1)])
    if cfg.affine and cfg.lam_c > 0.0:
        lam = jnp.concatenate([jnp.full(n_lin, consts.lam), jnp.full(1, cfg.lam_c)])
        new = rls_update_multi(state.rls.Theta, state.rls.P, phi, s * dxi, lam)
    else:
        new = rls.rls_update(state.rls.Theta, state.rls.P, phi, s * dxi, consts.lam)
    upd = k >= 2
    est = rls.RLSState(jnp.where(upd, new.Theta, state.rls.Theta),
                       jnp.where(upd, new.P, state.rls.P))
    n = jnp.shape(e)
    obs = Obs(dxi, e, state.K, jnp.zeros(n, bool), jnp.full(n, jnp.nan))
    dxi_lags = jnp.concatenate([state.dxi_prev[None], state.dxi_lags])[:cfg.output_lags - 1]
    return state._replace(rls=est, xi_prev=xi, dxi_prev=dxi, dxi_lags=dxi_lags), obs


def lagged_gain(Theta, Q, R, K, g_ref, cfg: Config):
    """The LQI gain of the lagged model's realization for the whole BATCH: SDA-30 with the
    acceptance test on [A_ss B_ss], C_ss (``cfg.gain == "sda"``) or :func:`hewer_gain` on the
    realized entry lists; ``(GainResult, g_ref)`` as :func:`sfrj.control.dmac.batch_gain`."""
    n_y, n_u = cfg.output_lags, cfg.input_lags
    if cfg.gain == "sda":
        C_ss = lqi.lagged_output_map(dmac.C_OUT, n_y, n_u)

        def one(th, q, r, k):
            A_ss, B_ss = lqi.lagged_realization(th, n_y, n_u, N_XI)
            return lqi.dmac_gain(jnp.concatenate([A_ss, B_ss], axis=1), C_ss, q, r, k,
                                 n_xi=cfg.n_z, sign_guard=cfg.sign_guard, iters=cfg.sda_iters)

        g = jax.vmap(one)(Theta, Q, R, K)
        return g, jnp.where(g.accepted, g.dc_gain, g_ref)
    return _hewer.hewer_gain(Theta, dmac.C_OUT, Q, R, K, g_ref, n_xi=N_XI,
                             sign_guard=cfg.sign_guard, iters=cfg.sda_iters,
                             output_lags=n_y, input_lags=n_u)


def design(consts: Consts, state: State, obs: Obs, cfg: Config):
    """The gain of the increment model for the whole BATCH (leading case axis): the same
    gain machinery as DMAC's (:func:`sfrj.control.dmac.batch_gain`; lagged: :func:`lagged_gain`)."""
    gain = lagged_gain if cfg.lagged else dmac.batch_gain
    g, g_ref = gain(state.rls.Theta, consts.Q, consts.R, state.K, state.g_ref, cfg)
    return (state._replace(K=g.K, g_ref=g_ref),
            obs._replace(K_use=g.K, accepted=g.accepted, dc_gain=g.dc_gain))


def act(consts: Consts, state: State, obs: Obs, v, cfg: Config):
    """du = K_z z_k + K_q e_{k-1} + v with z_k = [dxi_k; ..; dxi_{k-n_y+1}; du_{k-1}; ..;
    du_{k-n_u+1}] (dxi_k alone with no lags); u = clip(u_{k-1} + du) (one case)."""
    K = obs.K_use
    n_z = cfg.n_z
    du_old = jnp.concatenate([jnp.reshape(state.du_prev, (1,)), state.du_lags])
    z = jnp.concatenate([obs.dxi, state.dxi_lags.reshape(-1), du_old[:cfg.input_lags - 1]])
    du_raw = K[0, :n_z] @ z + K[0, n_z] * state.e_prev + v
    u = jnp.clip(state.u_prev + du_raw, U_MIN, U_MAX)
    out = ControlOut(z=obs.e, gain_accepted=obs.accepted, dc_gain=obs.dc_gain, K=K[0],
                     Theta=state.rls.Theta)
    return u, state._replace(e_prev=obs.e, u_prev=u, du_prev=u - state.u_prev,
                             du_lags=du_old[:cfg.input_lags - 1]), out


CONTROLLER = Controller(init=init, observe=observe, design=design, act=act)
