"""A model-reference adaptive controller (MIT rule) for the SFRJ thrust loop: a user controller
outside the package (docs/own-controller.md), of another family than the package's DMAC (RLS
identification + LQI) and fixed-gain PIs.

The law, on the envelope-normalized thrust error e_k = r_n - y_n (sfrj.control.base):

    u_{k+1} = sat(u_k + theta_k e_k) + v_k           (integral action, adaptive gain theta)

The quasi-static plant answers y_n = y_n0 + g u with an unknown slope g (< 0: closing the cowl
lowers the thrust), so e_{k+1} = (1 - g theta_k) e_k. The reference model asks for
e_{k+1} = a_m e_k; the model-following error eps_k = e_k - a_m e_{k-1} is driven to zero by the
normalized MIT rule

    theta_k = theta_{k-1} + gamma sign(g) eps_k e_{k-1} / (1 + e_{k-1}^2)

(gradient of eps^2 / 2 in theta with d eps / d theta = -g e_{k-1}; only the sign of g is
assumed known, as the package's sign guard assumes it), frozen after a step whose integrator
hit the cowl travel (where the error model does not hold and the rule would wind theta up). theta starts at theta_0 and is clipped
to [theta_min, theta_max] (a projection that keeps the loop's sign). Tuned by hand at 30 km:
a_m = 0.5 (a 2-step error halving), gamma = 20.

Run it with ``sfrj campaign run mc-alpha-eta --controller examples.mrac:MRAC`` from the
repository root (the current directory is on the path of a module named on the command line).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from sfrj.control import UserController, base
from sfrj.control.base import Bounds, Controller, ControllerConfig, ControlOut
from sfrj.physics.params import U_MAX, U_MIN


@dataclass(frozen=True)
class Config(ControllerConfig):
    """The MRAC's options (frozen: static under jit)."""

    kind: ClassVar[str] = "example-mrac"
    # what `sfrj tune` may change (docs/tuning.md §2): read by the per-case functions only, so
    # tuned values are data of one compiled program
    tunable: ClassVar[dict] = {"gamma": (1.0, 200.0, "log"), "a_m": (0.05, 0.95, "linear")}
    a_m: float = 0.5         # reference model: e_{k+1} = a_m e_k
    gamma: float = 20.0      # adaptation gain
    theta_0: float = -2.0    # initial integral gain on the normalized error [per unit u]
    theta_min: float = -40.0
    theta_max: float = -0.05
    slope_sign: float = -1.0  # the known sign of d thrust / d u


class Consts(NamedTuple):
    """Per-case constants (not carried): the normalization bounds and the envelope at k = 0."""

    bounds: Bounds
    envelope0: Bounds


class State(NamedTuple):
    """Carried by the loop's scan from step to step (its structure never changes)."""

    u: jax.Array       # the integrator (the last input before excitation)
    theta: jax.Array   # the adaptive gain
    e_prev: jax.Array  # e_{k-1} (NaN before the first step)
    saturated: jax.Array  # the last step's integrator hit the cowl travel (no adaptation)


class Obs(NamedTuple):
    """The step's private intermediate: the normalized tracking error."""

    e: jax.Array


_THETA = jnp.zeros((base.N_XI, base.N_XI + 1))  # no identified model: the paper's [A B] shape


def init(case, y0, envelope: Bounds, cfg: Config):
    """One case's constants, initial state and normalization bounds (as the package's PI)."""
    bounds = base.initial_bounds(y0, envelope, cfg)
    state = State(jnp.asarray(0.0), jnp.asarray(cfg.theta_0), jnp.asarray(jnp.nan),
                  jnp.asarray(False))
    return Consts(bounds, envelope), state, bounds


def observe(k, consts: Consts, state: State, y, command, envelope, cfg: Config):
    """Learn from step k's measurement: the normalized error and the MIT-rule update of theta."""
    bounds = (consts.bounds if envelope is None
              else base.following(envelope, consts.envelope0, consts.bounds))
    _, e = base.normalized_error(y, command, bounds)
    # the MIT rule on the model-following error of the last step
    # no adaptation after a saturated step: there e_k = (1 - g theta) e_{k-1} does not hold, and
    # the rule would wind theta up (the adaptation's anti-windup)
    started = jnp.isfinite(state.e_prev) & ~state.saturated
    e_prev = jnp.where(started, state.e_prev, 0.0)
    eps = e - cfg.a_m * e_prev
    step = cfg.gamma * cfg.slope_sign * eps * e_prev / (1.0 + e_prev * e_prev)
    theta = jnp.clip(state.theta + jnp.where(started, step, 0.0), cfg.theta_min, cfg.theta_max)
    return state._replace(theta=theta), Obs(e)


def act(consts: Consts, state: State, obs: Obs, v, cfg: Config):
    """u = sat(u_k + theta e_k) + v, clipped to the cowl travel; the outputs every controller
    reports (ControlOut: no identified model, so Theta = 0 and dc_gain = NaN)."""
    raw = state.u + state.theta * obs.e
    u_int = jnp.clip(raw, U_MIN, U_MAX)
    u = jnp.clip(u_int + v, U_MIN, U_MAX)
    out = ControlOut(z=obs.e, gain_accepted=jnp.asarray(False), dc_gain=jnp.asarray(jnp.nan),
                     K=jnp.array([0.0, 0.0, 0.0, 1.0]) * state.theta, Theta=_THETA)
    return u, State(u_int, state.theta, obs.e, raw != u_int), out


CONTROLLER = Controller(init=init, observe=observe, design=None, act=act)

#: what ``--controller examples.mrac:MRAC`` loads
MRAC = UserController(config=Config(), controller=CONTROLLER)
