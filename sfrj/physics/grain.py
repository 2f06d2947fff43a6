"""Fuel grain: regression law and port friction (docs/physics.md §4, §5).

Regression (the Vaught et al. law, paper Eq. 4) with our exponents [EC]:
``rdot = alpha G_a^0.40 (p_4 / 1 MPa)^0.30 T_t2^0.75`` with G_a = mdot_a/(pi r_3^2) the air-only
port mass flux. The paper gives neither exponents nor units; with p_4 in Pa no literature
exponent set is physical for alpha = 4.44e-7 (docs/physics.md §4).
"""

from __future__ import annotations

import jax.numpy as jnp

from .atmosphere import GAMMA_AIR
from .gasdyn import static_to_total_p, total_to_static_T
from .inlet import mach_from_continuity
from .params import F_D, L_F, REG_A, REG_B, REG_C, RHO_F


def regression_coefficient(alpha, G_a, T_t2):
    """The p_4-independent factor of :func:`regression_rate`: rdot = coef (p_4/1 MPa)^0.30.

    Constant over the plant's p_4 fixed point, so it is computed once per solve."""
    return alpha * G_a**REG_A * T_t2**REG_C


def regression_from_coefficient(coef, p_4):
    """rdot [m/s] from :func:`regression_coefficient` and p_4 [Pa] (in MPa, docs/physics.md §4)."""
    return coef * (p_4 / 1e6) ** REG_B


def regression_rate(alpha, G_a, p_4, T_t2):
    """Fuel regression rate rdot [m/s] (paper Eq. 4; p_4 [Pa] enters in MPa, docs/physics.md §4)."""
    return regression_from_coefficient(regression_coefficient(alpha, G_a, T_t2), p_4)


def fuel_flow(rdot, r_3):
    """Fuel mass flow rho_f (2 pi r_3 L_f) rdot [kg/s] (paper Eq. 5)."""
    return RHO_F * 2.0 * jnp.pi * r_3 * L_F * rdot


def port_entrance(mdot_a, T_t2, p_t2, r_3, n_newton=8, M_init=None):
    """(M_3, dp_t [Pa]): port-entrance Mach and port friction total-pressure loss, Eq. 2.

    dp_t = (f_D/4)(L_f/d)(rho_3 u_3^2/2), d = 2 r_3, with the air-only port-entrance state
    (p_t3 = p_t2, T_t3 = T_t2, M_3 from continuity in A_3; ``M_init`` warm-starts it).
    rho_3 u_3^2 = gamma p_3 M_3^2 (ideal gas). Note the paper's '/4': standard Darcy-Weisbach
    is 4x larger; the effect is ~0.08 % of p_t4 either way (docs/physics.md §5).
    """
    A_3 = jnp.pi * r_3**2
    M_3 = mach_from_continuity(mdot_a, T_t2, p_t2, A_3, n_newton=n_newton, M_init=M_init)
    p_3 = p_t2 * static_to_total_p(total_to_static_T(M_3, GAMMA_AIR), GAMMA_AIR)
    dp = (F_D / 4.0) * (L_F / (2.0 * r_3)) * 0.5 * GAMMA_AIR * p_3 * M_3**2
    return M_3, dp

