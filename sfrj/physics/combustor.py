"""Combustor, station 2 -> 4 (docs/physics.md §5): fuel flow, phi_G, equilibrium, T_4, M_4, T_t4."""

from __future__ import annotations

import jax.numpy as jnp

from .gasdyn import (
    choked_flow_coefficient,
    flow_exponent,
    static_to_total_p,
    subsonic_mach,
    total_to_static_T,
)
from .params import CD_THROAT, R_4, R_THROAT

A_THROAT = jnp.pi * R_THROAT**2  # 7.980e-3 m^2
A_4 = jnp.pi * R_4**2


def T_4_from_eta(T_2, T_eq, eta_c):
    """Static T_4 = T_2 + eta_c (T_eq - T_2) [K] (paper Eq. 6)."""
    return T_2 + eta_c * (T_eq - T_2)


def choked_state(gamma_4, n_newton=8, M_init=None, throat_scale=None):
    """(M_4, Gamma): the station-4 Mach from the choked area ratio A_4/(Cd A_t), and the
    choked-flow coefficient Gamma = sqrt(g) (2/(g+1))^((g+1)/(2(g-1))), sharing one power (the
    throat's flow function is g(1) = (2/(g+1))^((g+1)/(2(g-1)))).

    M_4 is a function of gamma_4 only (M_4 = 0.338 at the cruise point, docs/physics.md §5).
    Computing M_4 from continuity at fixed A_4 inside the p_4 loop would add a p_4-M_4 feedback
    that doubles the iteration count (§6.1). ``throat_scale``: the throat area's factor (a
    throat-area fault, docs/dynamics.md §5; None = the nominal throat, exactly)."""
    c = (2.0 / (gamma_4 + 1.0)) ** flow_exponent(gamma_4)
    ratio = CD_THROAT * A_THROAT / A_4
    if throat_scale is not None:
        ratio = ratio * throat_scale
    M_4 = subsonic_mach(c * ratio, gamma_4, n_newton, M_init)
    return M_4, jnp.sqrt(gamma_4) * c


def p_t4_choked(mdot_4, R_4, T_t4, gamma_4, Gamma=None, throat_scale=None):
    """Chamber total pressure that passes mdot_4 through the choked throat [Pa] (§6.1);
    ``Gamma``: the choked-flow coefficient if already computed (:func:`choked_state`);
    ``throat_scale``: the throat area's factor (None = nominal)."""
    Gamma = choked_flow_coefficient(gamma_4) if Gamma is None else Gamma
    area = CD_THROAT * A_THROAT if throat_scale is None else CD_THROAT * A_THROAT * throat_scale
    return mdot_4 * jnp.sqrt(R_4 * T_t4) / (area * Gamma)


def static_from_total_p(p_t, M, gamma):
    """p = p_t (1 + (g-1)/2 M^2)^(-g/(g-1)) [Pa]."""
    return p_t * static_to_total_p(total_to_static_T(M, gamma), gamma)
