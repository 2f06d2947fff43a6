"""Fixed-gain PI baselines without the envelope normalization (controller interface of
:mod:`sfrj.control.base`; docs/controller.md §12).

``pi`` (:mod:`sfrj.control.pi`) acts on the error normalized by each case's a-priori envelope,
which is model knowledge and acts as a gain schedule. These baselines are what a designer builds
without it, each tuned once at the nominal 30 km point to ``pi``'s nominal poles
(:mod:`sfrj.control.tuning`, numbers in :mod:`sfrj.control._pi_tuned`):

=================  ========================  ============================================
kind               error e_k                 law
=================  ========================  ============================================
``pi-raw``         r_k - F_k [N]             u = kp e + ki (q + e) + v, q += e
``pi-normalized``  (r_k - F_k) / r_k [-]     the same
``pi-scheduled``   r_k - F_k [N]             kp_k = lp / s(h_k, M_k), ki_k = li / s(h_k, M_k);
                                             u = kp_k e + (I + ki_k e) + v, I += ki_k e
=================  ========================  ============================================

F_k is the measured thrust (y[2]), u in the cowl's units (mm), every gain times ``gain_scale``,
u clipped to the cowl travel with conditional integration (``anti_windup``) as ``pi``. s(h, M) =
dF/du [N/mm] is the model's local slope at the nominal cowl and port, computed offline on an
altitude x Mach grid and interpolated bilinearly in log(-s) at the case's known altitude and
Mach (on a trajectory, the profile's value at step k; outside the grid, its edge). The
scheduled PI integrates ki_k e_k (bumpless where the gain moves). None of them identifies
anything or uses the normalization bounds (``init`` reports the envelope it was given).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _pi_tuned as tuned
from . import base
from .base import Bounds, Controller, ControllerConfig, ControlOut

#: a PI identifies nothing: the Theta history is zeros of the paper's [A B] shape
_THETA = jnp.zeros((base.N_XI, base.N_XI + 1))


@dataclass(frozen=True)
class RawConfig(ControllerConfig):
    """``pi-raw``: fixed gains on the thrust error in N.

    Attributes
    ----------
    kp, ki : proportional and integral gains [mm/N] (tuned: :mod:`sfrj.control.tuning`)
    gain_scale : factor on both gains (1: as tuned; < 1 more conservative) [-]
    (and ``noise_variance``, ``anti_windup`` of :class:`~sfrj.control.base.ControllerConfig`)
    """

    kind: ClassVar[str] = "pi-raw"
    batched: ClassVar[tuple[str, ...]] = ("gain_scale",)
    uses_bounds: ClassVar[bool] = False  # physical units: no envelope normalization
    tunable: ClassVar[dict] = {"kp": (-1.0, -1e-4, "log"), "ki": (-1.0, -1e-4, "log")}
    kp: float = tuned.KP_RAW
    ki: float = tuned.KI_RAW
    gain_scale: float = 1.0


@dataclass(frozen=True)
class RelativeConfig(ControllerConfig):
    """``pi-normalized``: fixed gains on the relative error (r - F) / r.

    Attributes
    ----------
    kp, ki : proportional and integral gains [mm per unit relative error]
    gain_scale : factor on both gains [-]
    """

    kind: ClassVar[str] = "pi-normalized"
    batched: ClassVar[tuple[str, ...]] = ("gain_scale",)
    uses_bounds: ClassVar[bool] = False  # physical units: no envelope normalization
    tunable: ClassVar[dict] = {"kp": (-100.0, -1e-2, "log"), "ki": (-100.0, -1e-2, "log")}
    kp: float = tuned.KP_REL
    ki: float = tuned.KI_REL
    gain_scale: float = 1.0


@dataclass(frozen=True)
class ScheduledConfig(ControllerConfig):
    """``pi-scheduled``: gains lp / s(h, M), li / s(h, M) on the thrust error in N.

    Attributes
    ----------
    lp, li : loop-gain products (``pi``'s KP, KI times its nominal slope) [-]
    gain_scale : factor on both gains [-]
    altitudes_m, machs : the schedule's grid [m], [-] (increasing)
    slopes : dF/du [N/mm] on the grid, [altitude][mach], all < 0
    """

    kind: ClassVar[str] = "pi-scheduled"
    batched: ClassVar[tuple[str, ...]] = ("gain_scale",)
    uses_bounds: ClassVar[bool] = False  # physical units: no envelope normalization
    tunable: ClassVar[dict] = {"lp": (1e-3, 10.0, "log"), "li": (1e-3, 10.0, "log")}
    lp: float = tuned.LP
    li: float = tuned.LI
    gain_scale: float = 1.0
    altitudes_m: tuple = tuned.ALTITUDES_M
    machs: tuple = tuned.MACHS
    slopes: tuple = tuned.SLOPES


def scheduled_slope(altitude, mach, cfg: ScheduledConfig):
    """s(h, M) [N/mm]: the grid's slopes interpolated bilinearly in log(-s) at ``altitude`` [m]
    and ``mach`` (arrays of one shape), held at the grid's edge outside it."""
    H = np.asarray(cfg.altitudes_m, float)
    M = np.asarray(cfg.machs, float)
    L = jnp.asarray(np.log(-np.asarray(cfg.slopes, float)))

    def cell(grid, x):
        x = jnp.clip(x, grid[0], grid[-1])
        i = jnp.clip(jnp.searchsorted(jnp.asarray(grid), x, side="right") - 1, 0, grid.size - 2)
        g = jnp.asarray(grid)
        return i, (x - g[i]) / (g[i + 1] - g[i])

    i, th = cell(H, jnp.asarray(altitude, jnp.float64))
    j, tm = cell(M, jnp.asarray(mach, jnp.float64))
    log_s = ((1 - th) * (1 - tm) * L[i, j] + th * (1 - tm) * L[i + 1, j]
             + (1 - th) * tm * L[i, j + 1] + th * tm * L[i + 1, j + 1])
    return -jnp.exp(log_s)


class Consts(NamedTuple):
    """Per-case constants: the gains (per step [n_steps] on a trajectory for ``pi-scheduled``)."""

    kp: jax.Array
    ki: jax.Array


class State(NamedTuple):
    """Carried: the integrator (of e for the fixed gains, of ki_k e_k [mm] when scheduled)."""

    q: jax.Array


class Obs(NamedTuple):
    """The step's error and the gains that act on it."""

    e: jax.Array
    kp: jax.Array
    ki: jax.Array


def _init_fixed(case, y0, envelope: Bounds, cfg):
    s = cfg.gain_scale
    return (Consts(jnp.asarray(cfg.kp * s), jnp.asarray(cfg.ki * s)), State(jnp.asarray(0.0)),
            envelope)


def _init_scheduled(case, y0, envelope: Bounds, cfg: ScheduledConfig):
    """The gains at the case's known flight condition (its whole profile on a trajectory)."""
    if case.altitude_profile is not None:
        h, m = case.altitude_profile, case.mach_profile
    else:
        h, m = case.params.altitude, case.params.mach
    s = scheduled_slope(h, m, cfg)
    g = cfg.gain_scale
    return Consts(cfg.lp * g / s, cfg.li * g / s), State(jnp.asarray(0.0)), envelope


def _gains(k, consts: Consts):
    if jnp.ndim(consts.kp) == 1:  # a trajectory: the gains of step k
        return consts.kp[k], consts.ki[k]
    return consts.kp, consts.ki


def _observe_raw(k, consts, state, y, command, envelope, cfg):
    return state, Obs(command - y[2], *_gains(k, consts))


def _observe_relative(k, consts, state, y, command, envelope, cfg):
    return state, Obs((command - y[2]) / command, *_gains(k, consts))


def _out(e, ki):
    return ControlOut(z=e, gain_accepted=jnp.asarray(False), dc_gain=jnp.asarray(jnp.nan),
                      K=jnp.stack([jnp.zeros(()), jnp.zeros(()), jnp.zeros(()), ki]),
                      Theta=_THETA)


def _act_fixed(consts, state: State, obs: Obs, v, cfg):
    """u = kp e + ki (q + e) + v clipped; q += e (frozen in windup)."""
    e = obs.e
    u_raw = obs.kp * e + obs.ki * (state.q + e) + v
    u, q_next = base.saturate(u_raw, state.q, e, obs.ki, cfg.anti_windup)
    return u, State(q_next), _out(e, obs.ki)


def _act_scheduled(consts, state: State, obs: Obs, v, cfg):
    """u = kp_k e + (I + ki_k e) + v clipped; I += ki_k e (frozen in windup)."""
    e, inc = obs.e, obs.ki * obs.e
    u_raw = obs.kp * e + (state.q + inc) + v
    u, q_next = base.saturate(u_raw, state.q, inc, jnp.asarray(1.0), cfg.anti_windup)
    return u, State(q_next), _out(e, obs.ki)


RAW = Controller(init=_init_fixed, observe=_observe_raw, design=None, act=_act_fixed)
RELATIVE = Controller(init=_init_fixed, observe=_observe_relative, design=None, act=_act_fixed)
SCHEDULED = Controller(init=_init_scheduled, observe=_observe_raw, design=None,
                       act=_act_scheduled)
