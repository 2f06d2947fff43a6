"""Reproducible tuning of the fixed-gain PI baselines (docs/controller.md §12).

Every baseline is tuned at the nominal point (30 km, Mach 3.25, nominal alpha and eta_c, cowl at
r̄_0, port at r_3,0) so that its nominal closed loop has the same poles as ``pi``'s. On the
quasi-static plant y_{k+1} = f(u_k) the loop of u_k = kp e_k + ki (q_k + e_k) has the
characteristic polynomial z^2 - (1 - g kp - g ki) z - g kp, with g = de/du the slope of the
controller's error with respect to u (up to its sign): the poles depend on the products g kp and
g ki alone. ``pi`` (KP, KI on the envelope-normalized error) has g_pi = 2 s_0 / W_0, with s_0 =
dF/du = -U_SCALE dF/dr_0 [N/mm] (``jax.jacfwd`` of :func:`sfrj.physics.plant.solve`) and W_0 the
width of the a-priori thrust envelope at 30 km (:func:`sfrj.loop.envelope_bounds`). So with
L_p = KP g_pi and L_i = KI g_pi (the loop-gain products):

=================  ====================  ===================================================
baseline           error e               gains
=================  ====================  ===================================================
``pi-raw``         r - F [N]             kp = L_p / s_0, ki = L_i / s_0 [mm/N]
``pi-normalized``  (r - F) / r [-]       kp = L_p F_0 / s_0, ki = L_i F_0 / s_0 [mm] (slope
                                         s_0 / F_0 at the operating point, where r = F_0)
``pi-scheduled``   r - F [N]             kp = L_p / s(h, M), ki = L_i / s(h, M): s on a grid
                                         of altitude x Mach (:func:`slope_grid`), interpolated
=================  ====================  ===================================================

:func:`tune` computes them; ``benchmarks/tune_pi.py`` prints them and writes
:mod:`sfrj.control._pi_tuned` (the numbers the presets use; tests/test_baselines.py checks that
:func:`tune` reproduces them). The equilibrium model is an argument (the shipped table for the
presets): ``sfrj.control`` never loads one.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ..physics import plant
from ..physics.params import (
    ALPHA_NOMINAL,
    ALTITUDE_NOMINAL_M,
    ETA_C_NOMINAL,
    MACH_0,
    R0_NOMINAL,
    R3_INITIAL,
    U_SCALE,
    PlantConfig,
    make_params,
)
from . import _pi_tuned, pi

#: pi's loop-gain products (the start of :func:`design_point_table`'s search)
LP_PI, LI_PI = _pi_tuned.LP, _pi_tuned.LI

#: the schedule's grid: the model's validated range (campaigns.model.plant_inputs: 20-40 km, Mach
#: 2.5-3.8), 1 km x 0.05 Mach (the tuning point 30 km, Mach 3.25 a node; log-bilinear
#: interpolation error: docs/controller.md §12)
ALTITUDES_M = tuple(float(h) for h in np.arange(20_000.0, 40_001.0, 1_000.0))
MACHS = tuple(round(float(m), 2) for m in np.arange(2.5, 3.801, 0.05))


def _thrust(altitude, mach, r_0, eq, pcfg: PlantConfig):
    pr = make_params(altitude, mach, ALPHA_NOMINAL, ETA_C_NOMINAL)
    return plant.solve(pr, r_0, R3_INITIAL, eq, pcfg).thrust


def slope(altitude, mach, eq, pcfg: PlantConfig = PlantConfig()):
    """``(s, F)``: the local slope s = dF/du = -U_SCALE dF/dr_0 [N/mm] (``jax.jacfwd`` of
    :func:`sfrj.physics.plant.solve` in r_0) and the thrust F [N] at the nominal cowl and port,
    nominal alpha and eta_c, at ``altitude`` [m] and ``mach`` (arrays of one shape)."""
    h, m = np.broadcast_arrays(np.asarray(altitude, float), np.asarray(mach, float))
    shape = h.shape

    def one(hh, mm):
        f = lambda r0: _thrust(hh, mm, r0, eq, pcfg)  # noqa: E731
        return -U_SCALE * jax.jacfwd(f)(R0_NOMINAL), f(R0_NOMINAL)

    s, F = jax.jit(jax.vmap(one))(jnp.asarray(h.ravel()), jnp.asarray(m.ravel()))
    return np.asarray(s).reshape(shape), np.asarray(F).reshape(shape)


def slope_grid(eq, altitudes=ALTITUDES_M, machs=MACHS, pcfg: PlantConfig = PlantConfig()):
    """The slope s(h, M) [N/mm] on ``altitudes`` x ``machs`` (an array [len(altitudes),
    len(machs)]), at the nominal cowl and port."""
    H, M = np.meshgrid(np.asarray(altitudes, float), np.asarray(machs, float), indexing="ij")
    s, _ = slope(H, M, eq, pcfg)
    return s


def tune(eq, pcfg: PlantConfig = PlantConfig(), kp: float = pi.KP, ki: float = pi.KI) -> dict:
    """Every baseline's gains from the plant (see the module docstring): a dict of floats
    ``s0, F0, W0, g_pi, LP, LI, KP_RAW, KI_RAW, KP_REL, KI_REL`` and the grid ``ALTITUDES_M,
    MACHS`` (tuples) and ``SLOPES`` (a tuple of tuples [altitude][mach], N/mm)."""
    from ..loop import envelope_bounds  # sfrj.loop imports sfrj.control

    s0, F0 = (float(x) for x in slope(ALTITUDE_NOMINAL_M, MACH_0, eq, pcfg))
    env = envelope_bounds(make_params(ALTITUDE_NOMINAL_M, MACH_0), eq, pcfg)
    W0 = float(env.hi[2] - env.lo[2])
    g_pi = 2.0 * s0 / W0
    LP, LI = kp * g_pi, ki * g_pi
    grid = slope_grid(eq, ALTITUDES_M, MACHS, pcfg)
    if not np.all(grid < 0.0):
        raise ValueError("the schedule needs dF/du < 0 on the whole grid")
    return {
        "s0": s0, "F0": F0, "W0": W0, "g_pi": g_pi, "LP": LP, "LI": LI,
        "KP_RAW": LP / s0, "KI_RAW": LI / s0, "KP_REL": LP * F0 / s0, "KI_REL": LI * F0 / s0,
        "ALTITUDES_M": ALTITUDES_M, "MACHS": MACHS,
        "SLOPES": tuple(tuple(float(x) for x in row) for row in grid),
    }


def linear_step_iae(c_p: float, c_i: float, tau_a_s: float, delay_steps: int, dt: float,
                    n_steps: int = 400) -> float:
    """The IAE [s] of the unit step response of a PI with loop gains ``c_p = kp s``, ``c_i = ki
    s`` on the linear model of a design point: y_k = s x_k, x_{k+1} = x_k + b (u_{k-d} - x_k)
    with b = 1 - exp(-dt / tau_a) (the actuator of sfrj.physics.effects.actuate, 1 without a
    lag) and d = ``delay_steps``, under ``pi-scheduled``'s law (u_k = kp e_k + I_k + ki e_k,
    I_{k+1} = I_k + ki e_k; no travel limit). In loop-gain units the model's slope s drops out:
    e_k = 1 - s x_k / 1 is the same for every s. Inf for a loop that diverges."""
    b = -np.expm1(-dt / tau_a_s) if tau_a_s > 0 else 1.0
    x, integ, iae = 0.0, 0.0, 0.0
    buf = [0.0] * delay_steps  # u_{k-d}, ..., u_{k-1} (in loop-gain units: s u)
    for _ in range(n_steps):
        e = 1.0 - x
        iae += abs(e) * dt
        inc = c_i * e
        u = c_p * e + integ + inc
        integ += inc
        buf.append(u)
        x = x + b * (buf.pop(0) - x)
        if not abs(x) < 1e6:
            return math.inf
    return iae


def design_point_table(eq, tau_a_s: float, delay_steps: int, dt: float,
                       altitudes_m, machs, pcfg: PlantConfig = PlantConfig()) -> dict:
    """The design-point approach of the industrial tools (MATLAB's ``systune`` with
    ``tunableSurface``: a schedule's coefficients tuned on linear models at a grid of design
    points) for ``pi-table``: at each knot (h_I, M_J), the plant linearised at the nominal cowl
    and port (s_IJ = dF/du, :func:`slope`) with the nominal actuator (lag ``tau_a_s``, delay
    ``delay_steps``), and the PI gains that minimise the IAE of its unit step response
    (:func:`linear_step_iae`, Nelder-Mead from ``pi``'s loop gains). Returns ``{"kp_IJ": ..,
    "ki_IJ": .., "slopes": [[s_IJ]], "loop_gains": [[(c_p, c_i)]]}``."""
    from scipy.optimize import minimize

    H, M = np.meshgrid(np.asarray(altitudes_m, float), np.asarray(machs, float), indexing="ij")
    s, _ = slope(H, M, eq, pcfg)
    out: dict = {"slopes": s.tolist(), "loop_gains": []}
    for i in range(H.shape[0]):
        row = []
        for j in range(H.shape[1]):
            # in log loop gains (both > 0: kp, ki < 0 and s < 0), from pi's nominal poles
            res = minimize(lambda w: linear_step_iae(math.exp(w[0]), math.exp(w[1]), tau_a_s,
                                                     delay_steps, dt),
                           np.log([LP_PI, LI_PI]), method="Nelder-Mead",
                           options={"xatol": 1e-8, "fatol": 1e-12, "maxiter": 4000})
            c_p, c_i = (math.exp(w) for w in res.x)
            row.append((c_p, c_i))
            out[f"kp_{i}{j}"], out[f"ki_{i}{j}"] = c_p / s[i, j], c_i / s[i, j]
        out["loop_gains"].append(row)
    return out


def poles(g_kp: float, g_ki: float) -> np.ndarray:
    """The nominal closed-loop poles of a PI whose loop-gain products are ``g kp`` and ``g ki``:
    the roots of z^2 - (1 - g kp - g ki) z - g kp."""
    return np.roots([1.0, -(1.0 - g_kp - g_ki), -g_kp])


def render(tuned: dict) -> str:
    """The source of :mod:`sfrj.control._pi_tuned` for ``tuned`` (:func:`tune`'s dict)."""
    lines = [
        '"""Gains of the PI baselines, written by ``benchmarks/tune_pi.py`` from',
        ":func:`sfrj.control.tuning.tune` on the shipped table (do not edit by hand;",
        'tests/test_baselines.py checks that the tuning reproduces them)."""',
        "",
        "# ruff: noqa: E501",
        "",
    ]
    for key in ("s0", "F0", "W0", "g_pi", "LP", "LI", "KP_RAW", "KI_RAW", "KP_REL", "KI_REL"):
        lines.append(f"{key} = {tuned[key]!r}")
    lines.append(f"ALTITUDES_M = {tuple(tuned['ALTITUDES_M'])!r}")
    lines.append(f"MACHS = {tuple(tuned['MACHS'])!r}")
    lines.append("#: dF/du [N/mm] at the nominal cowl and port, [altitude][mach]")
    lines.append("SLOPES = (")
    for row in tuned["SLOPES"]:
        lines.append(f"    {tuple(row)!r},")
    lines.append(")")
    return "\n".join(lines) + "\n"
