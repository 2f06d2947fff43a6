"""Inlet and isolator, station 0 -> 2 (docs/physics.md §3).

Full capture (the cowl lip rides the M 3.25 conical shock: no spillage), adiabatic inlet
(T_t2 = T_t0), isolator-exit Mach from 1-D continuity through A_2 = pi r_2^2 [EC].
"""

from __future__ import annotations

import jax.numpy as jnp

from .atmosphere import GAMMA_AIR, R_AIR
from .gasdyn import static_to_total_p, subsonic_mach, total_to_static_T
from .params import MACH_0, R0_NOMINAL


#: MIL-E-5008B reference critical recovery, a diagnostic only (docs/physics.md §3.3)
def pi_crit(mach=MACH_0):
    """Critical total-pressure recovery 1 - 0.075 (M0 - 1)^1.35 [MIL] (0.7759 at M 3.25)."""
    return 1.0 - 0.075 * (mach - 1.0) ** 1.35


def mdot_air(rho_0, u_0, r_0, eps_cap=1.0):
    """Captured air mass flow rho_0 u_0 pi r_0^2 [kg/s] (paper: DeBoskey fits; here full capture)."""
    return eps_cap * rho_0 * u_0 * jnp.pi * r_0**2


def mach_from_continuity(mdot, T_t, p_t, area, gamma=GAMMA_AIR, R=R_AIR, n_newton=8, M_init=None):
    """Subsonic Mach with mdot sqrt(T_t)/(A p_t) = sqrt(gamma/R) g(M) [-]."""
    g_target = mdot * jnp.sqrt(T_t) / (area * p_t) / jnp.sqrt(gamma / R)
    return subsonic_mach(g_target, gamma, n_newton, M_init)


def isolator_exit(mdot_a, T_t2, p_t2, area_2, n_newton=8, M_init=None):
    """(M_2, T_2 [K], p_2 [Pa]) at the isolator exit from continuity (docs/physics.md §3.2)."""
    M_2 = mach_from_continuity(mdot_a, T_t2, p_t2, area_2, n_newton=n_newton, M_init=M_init)
    k = total_to_static_T(M_2, GAMMA_AIR)
    return M_2, T_t2 / k, p_t2 * static_to_total_p(k, GAMMA_AIR)


def paper_recovery(r_0):
    """Paper-literal feed-forward map p_t2/p_t0 (docs/physics.md §3.4), x = (r_0 - 53.58 mm)/5.70 mm."""
    x = (r_0 - R0_NOMINAL) / 5.70e-3
    return 0.38876 + 0.07762 * x + 0.00337 * x**2
