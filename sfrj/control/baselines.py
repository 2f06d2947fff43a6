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
``pi-table``       r_k - F_k [N]             kp_k, ki_k bilinear in a 4 x 4 table of gains
                                             over altitude x Mach; the law of pi-scheduled
=================  ========================  ============================================

F_k is the measured thrust (y[2]), u in the cowl's units (mm), every gain times ``gain_scale``,
u clipped to the cowl travel with conditional integration (``anti_windup``) as ``pi``. s(h, M) =
dF/du [N/mm] is the model's local slope at the nominal cowl and port, computed offline on an
altitude x Mach grid and interpolated bilinearly in log(-s) at the case's known altitude and
Mach (on a trajectory, the profile's value at step k; outside the grid, its edge). The
scheduled PI integrates ki_k e_k (bumpless where the gain moves).

``pi-table`` is the gain schedule a designer tunes (docs/tuning.md §7): its 32 numbers are the
gains themselves, kp and ki at 4 altitudes (23 to 36 km, the study's trajectories) x 4 Mach
numbers (2.8 to 3.7), each a config field ``kp_IJ`` / ``ki_IJ`` (I the altitude's index, J the
Mach's) that ``sfrj tune`` may change; between the knots the gains are bilinear in (h, M), held
at the table's edge outside it. Its defaults are ``pi-scheduled``'s gains at the knots (equal
there; between them ``pi-scheduled`` interpolates its slope on its fine grid). None of them identifies
anything or uses the normalization bounds (``init`` reports the envelope it was given).
"""

from __future__ import annotations

from dataclasses import dataclass, field, make_dataclass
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


def _cell(grid: np.ndarray, x):
    """``(i, t)``: the cell of ``grid`` (increasing) holding ``x``, clipped into the grid (the
    edge held outside), and the position in it, in [0, 1]."""
    x = jnp.clip(x, grid[0], grid[-1])
    i = jnp.clip(jnp.searchsorted(jnp.asarray(grid), x, side="right") - 1, 0, grid.size - 2)
    g = jnp.asarray(grid)
    return i, (x - g[i]) / (g[i + 1] - g[i])


def _flight_condition(case):
    """The case's known altitude [m] and Mach: its profiles on a trajectory (per step), else its
    constant flight condition."""
    if case.altitude_profile is not None:
        return case.altitude_profile, case.mach_profile
    return case.params.altitude, case.params.mach


def scheduled_slope(altitude, mach, cfg: ScheduledConfig):
    """s(h, M) [N/mm]: the grid's slopes interpolated bilinearly in log(-s) at ``altitude`` [m]
    and ``mach`` (arrays of one shape), held at the grid's edge outside it."""
    H = np.asarray(cfg.altitudes_m, float)
    M = np.asarray(cfg.machs, float)
    L = jnp.asarray(np.log(-np.asarray(cfg.slopes, float)))
    i, th = _cell(H, jnp.asarray(altitude, jnp.float64))
    j, tm = _cell(M, jnp.asarray(mach, jnp.float64))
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
    s = scheduled_slope(*_flight_condition(case), cfg)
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


#: ``pi-table``'s knots (docs/tuning.md §7): the study's trajectories span 23-36 km; Mach 2.8-3.7
TABLE_ALTITUDES_M = tuple(float(h) for h in np.linspace(23_000.0, 36_000.0, 4))
TABLE_MACHS = (2.8, 3.1, 3.4, 3.7)


def table_names(gain: str) -> list[str]:
    """The config fields of one gain's table (``"kp"`` or ``"ki"``), row-major [altitude][mach]:
    ``kp_00, kp_01, ..., kp_33``."""
    return [f"{gain}_{i}{j}" for i in range(len(TABLE_ALTITUDES_M))
            for j in range(len(TABLE_MACHS))]


def _slope_np(altitude: float, mach: float) -> float:
    """``pi-scheduled``'s s(h, M) in NumPy (the same log-bilinear interpolation of its grid), for
    the table's defaults at import."""
    H, M = np.asarray(tuned.ALTITUDES_M, float), np.asarray(tuned.MACHS, float)
    L = np.log(-np.asarray(tuned.SLOPES, float))
    i = int(np.clip(np.searchsorted(H, altitude, side="right") - 1, 0, H.size - 2))
    j = int(np.clip(np.searchsorted(M, mach, side="right") - 1, 0, M.size - 2))
    th, tm = (altitude - H[i]) / (H[i + 1] - H[i]), (mach - M[j]) / (M[j + 1] - M[j])
    log_s = ((1 - th) * (1 - tm) * L[i, j] + th * (1 - tm) * L[i + 1, j]
             + (1 - th) * tm * L[i, j + 1] + th * tm * L[i + 1, j + 1])
    return -float(np.exp(log_s))


def _table_defaults() -> dict:
    out = {}
    for i, h in enumerate(TABLE_ALTITUDES_M):
        for j, m in enumerate(TABLE_MACHS):
            s = _slope_np(h, m)
            out[f"kp_{i}{j}"], out[f"ki_{i}{j}"] = tuned.LP / s, tuned.LI / s
    return out


_TABLE0 = _table_defaults()
#: each knot's gain may be tuned, on pi-raw's box (mm/N, negative, log scale)
_TABLE_BOX = (-1.0, -1e-4, "log")

TableConfig = make_dataclass(
    "TableConfig",
    [(name, float, field(default=_TABLE0[name])) for name in table_names("kp") + table_names("ki")]
    + [("gain_scale", float, field(default=1.0)),
       ("altitudes_m", tuple, field(default=TABLE_ALTITUDES_M)),
       ("machs", tuple, field(default=TABLE_MACHS))],
    bases=(ControllerConfig,), frozen=True,
    namespace={
        "__doc__": """``pi-table``: a PI whose gains kp, ki [mm/N] are a 4 x 4 table over altitude x
    Mach (``kp_IJ``, ``ki_IJ``: altitude ``altitudes_m[I]``, Mach ``machs[J]``), bilinear
    between the knots, on the thrust error in N, with ``pi-scheduled``'s law; ``gain_scale``
    multiplies every gain. Defaults: ``pi-scheduled``'s gains at the knots.""",
        "kind": "pi-table",
        "batched": ("gain_scale",),
        "uses_bounds": False,
        "tunable": {name: _TABLE_BOX for name in table_names("kp") + table_names("ki")},
        "__module__": __name__,
    })


def table_gains(altitude, mach, cfg):
    """``(kp, ki)`` [mm/N] of a ``pi-table`` config at ``altitude`` [m] and ``mach`` (arrays of
    one shape): bilinear in the knots' gains, the point held at the table's edge outside it.
    The fields may be traced (per-case data in tuning)."""
    H = np.asarray(cfg.altitudes_m, float)
    M = np.asarray(cfg.machs, float)
    i, th = _cell(H, jnp.asarray(altitude, jnp.float64))
    j, tm = _cell(M, jnp.asarray(mach, jnp.float64))

    def interp(gain):
        T = jnp.stack([jnp.stack([jnp.asarray(getattr(cfg, f"{gain}_{a}{b}"), jnp.float64)
                                  for b in range(M.size)]) for a in range(H.size)])
        return ((1 - th) * (1 - tm) * T[i, j] + th * (1 - tm) * T[i + 1, j]
                + (1 - th) * tm * T[i, j + 1] + th * tm * T[i + 1, j + 1])

    return interp("kp"), interp("ki")


def _init_table(case, y0, envelope: Bounds, cfg):
    """The table's gains at the case's known flight condition (its whole profile on a
    trajectory)."""
    kp, ki = table_gains(*_flight_condition(case), cfg)
    g = cfg.gain_scale
    return Consts(kp * g, ki * g), State(jnp.asarray(0.0)), envelope


RAW = Controller(init=_init_fixed, observe=_observe_raw, design=None, act=_act_fixed)
RELATIVE = Controller(init=_init_fixed, observe=_observe_relative, design=None, act=_act_fixed)
SCHEDULED = Controller(init=_init_scheduled, observe=_observe_raw, design=None,
                       act=_act_scheduled)
TABLE = Controller(init=_init_table, observe=_observe_raw, design=None, act=_act_scheduled)
