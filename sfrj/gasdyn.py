"""1-D gas-dynamic relations [STD] (NACA 1135) used by the inlet, combustor and nozzle."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def flow_function(M, gamma):
    """Normalized mass-flow function g(M) = M (1 + (g-1)/2 M^2)^(-(g+1)/(2(g-1))) [-].

    The mass-flow parameter is mfp = mdot sqrt(T_t)/(A p_t) = sqrt(gamma/R) g(M).
    """
    e = (gamma + 1.0) / (2.0 * (gamma - 1.0))
    return M * (1.0 + 0.5 * (gamma - 1.0) * M**2) ** (-e)


def subsonic_mach(g_target, gamma, n_iter: int = 8, M_init=None):
    """Subsonic root M of ``flow_function(M, gamma) = g_target`` by Newton's method.

    g is increasing and concave on (0, 1): Newton from below (M_init = 0, or a warm start below
    the root) stays below the root and converges monotonically, quadratically near it. A warm
    start above the root overshoots below it once, then proceeds monotonically. The result is
    clipped to [0, 1) to stay on the subsonic branch; a target above the choking value g(1)
    returns M -> 1 (flagged by the caller's residual, not NaN).
    """
    shape = jnp.broadcast_shapes(jnp.shape(g_target), jnp.shape(gamma))
    g_target = jnp.broadcast_to(g_target, shape)
    M = jnp.zeros(shape) if M_init is None else jnp.broadcast_to(M_init, shape)
    e = (gamma + 1.0) / (2.0 * (gamma - 1.0))

    def newton(_, M):
        s = 1.0 + 0.5 * (gamma - 1.0) * M**2
        g = M * s ** (-e)
        dg = s ** (-e - 1.0) * (s - (gamma + 1.0) * 0.5 * M**2)  # dg/dM, > 0 for M < 1
        return jnp.clip(M + (g_target - g) / dg, 0.0, 1.0 - 1e-9)

    # a rolled loop (not unrolled Python): keeps the compiled graph, and compile time, small
    M = jax.lax.fori_loop(0, n_iter, newton, M)
    return M


def total_to_static_T(M, gamma):
    """T_t/T = 1 + (gamma-1)/2 M^2 [-]."""
    return 1.0 + 0.5 * (gamma - 1.0) * M**2


def choked_flow_coefficient(gamma):
    """Gamma(g) = sqrt(g) (2/(g+1))^((g+1)/(2(g-1))): mdot = Cd A_t p_t Gamma / sqrt(R T_t)."""
    return jnp.sqrt(gamma) * (2.0 / (gamma + 1.0)) ** ((gamma + 1.0) / (2.0 * (gamma - 1.0)))
