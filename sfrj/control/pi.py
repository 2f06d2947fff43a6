"""The fixed-gain PI baseline on the envelope-normalized thrust error (controller interface of
:mod:`sfrj.control.base`).

u_k = kp e_k + ki (q_k + e_k) + v_k, clipped to the cowl travel, q_{k+1} = q_k + e_k (frozen
while saturated with ``anti_windup``), where e_k = r_n - y_n is the normalized tracking error on
the same min-max bounds as DMAC's. No identification, no batch stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from . import base
from .base import Bounds, Controller, ControllerConfig, ControlOut

#: Gains tuned once at the nominal 30 km point: the plant is quasi-static with normalized slope
#: g ~ -0.167 per unit u, so u_k = kp e_k + ki q_{k+1} with these gains places the loop's poles
#: at 0.750 and -0.334 (the roots of z^2 - (1 - g kp - g ki) z - g kp; docs/controller.md §10,
#: §12).
KP, KI = -1.5, -2.0


@dataclass(frozen=True)
class Config(ControllerConfig):
    """Static PI options.

    Attributes
    ----------
    kp, ki : proportional and integral gains on the normalized error [-]
    gain_scale : factor on both gains (1: as tuned; the "PI family" of docs/controller.md §12) [-]
    (and ``noise_variance``, ``anti_windup``, ``centred_bounds`` of
    :class:`~sfrj.control.base.ControllerConfig`)
    """

    kind: ClassVar[str] = "pi"
    batched: ClassVar[tuple[str, ...]] = ("gain_scale",)
    tunable: ClassVar[dict] = {"kp": (-50.0, -1e-2, "log"), "ki": (-50.0, -1e-2, "log")}
    kp: float = KP
    ki: float = KI
    gain_scale: float = 1.0


class Consts(NamedTuple):
    """Per-case constants: the normalization bounds (and the envelope they started from)."""

    bounds: Bounds
    envelope0: Bounds


class State(NamedTuple):
    """Carried from step to step: the integrator."""

    q: jax.Array  # integrator


class Obs(NamedTuple):
    """The step's normalized tracking error."""

    e: jax.Array


#: a PI identifies nothing: the Theta history is zeros of the paper's [A B] shape
_THETA = jnp.zeros((base.N_XI, base.N_XI + 1))


def init(case, y0, envelope: Bounds, cfg: Config):
    """The bounds (centred on ``y0`` if configured) and q = 0 (one case)."""
    bounds = base.initial_bounds(y0, envelope, cfg)
    return Consts(bounds, envelope), State(jnp.asarray(0.0)), bounds


def observe(k, consts: Consts, state: State, y, command, envelope, cfg: Config):
    """The normalized tracking error (one case)."""
    bounds = (consts.bounds if envelope is None
              else base.following(envelope, consts.envelope0, consts.bounds))
    _, e = base.normalized_error(y, command, bounds)
    return state, Obs(e)


def act(consts: Consts, state: State, obs: Obs, v, cfg: Config):
    """u = s kp e + s ki (q + e) + v (s = ``gain_scale``) clipped to the cowl travel; the
    integrator (one case)."""
    e = obs.e
    kp, ki = cfg.kp * cfg.gain_scale, cfg.ki * cfg.gain_scale  # exact at gain_scale = 1
    u_raw = kp * e + ki * (state.q + e) + v
    u, q_next = base.saturate(u_raw, state.q, e, jnp.asarray(ki), cfg.anti_windup)
    out = ControlOut(z=e, gain_accepted=jnp.asarray(False), dc_gain=jnp.asarray(jnp.nan),
                     K=jnp.array([0.0, 0.0, 0.0, ki]), Theta=_THETA)
    return u, State(q_next), out


CONTROLLER = Controller(init=init, observe=observe, design=None, act=act)
