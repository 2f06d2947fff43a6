"""Nozzle and thrust, station 4 -> e (docs/physics.md §8, paper Eqs. 7-8)."""

from __future__ import annotations

import jax.numpy as jnp

from .params import ETA_N


def exit_velocity(gamma_4, R_4, T_t4, p_t4, p_0, nozzle_eff="velocity", eta_n=ETA_N):
    """Actual exhaust velocity u_e [m/s], ideal expansion to p_0 (paper Eq. 7).

    'velocity': u_e = eta_n u_e,th (the literal reading of the paper, default);
    'KE': u_e = sqrt(eta_n) u_e,th (textbook kinetic-energy efficiency; +6.6 % thrust).
    The pressure ratio is clipped at 1 so an over-expanded query gives u_e = 0, not NaN.
    """
    ratio = jnp.clip(p_0 / p_t4, 0.0, 1.0)
    u_th = jnp.sqrt(2.0 * gamma_4 / (gamma_4 - 1.0) * R_4 * T_t4
                    * (1.0 - ratio ** ((gamma_4 - 1.0) / gamma_4)))
    eff = eta_n if nozzle_eff == "velocity" else jnp.sqrt(eta_n)
    return eff * u_th


def thrust(mdot_a, f, u_e, u_0):
    """Uninstalled thrust F = mdot_a [(1 + f) u_e - u_0] [N] (paper Eq. 8)."""
    return mdot_a * ((1.0 + f) * u_e - u_0)
