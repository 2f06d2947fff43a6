"""1-D gas-dynamic relations [STD] (NACA 1135) used by the inlet, combustor and nozzle."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _static_int(x):
    """``x`` as an int where it is a static (Python) number that is one to round-off, else
    None (a traced value, or not an integer)."""
    if isinstance(x, (int, float)) and abs(x - round(x)) < 1e-12:
        return int(round(x))
    return None


def flow_exponent(gamma):
    """e = (gamma + 1) / (2 (gamma - 1)), exactly an integer where one is meant.

    For a static (Python) gamma whose exponent is an integer to round-off (air, gamma = 1.4:
    e = 3), the integer is returned, so powers become multiplications (``lax.integer_pow``)
    instead of ``exp(e log s)``: exact for gamma = 7/5 and ~30x cheaper on the CPU.
    """
    e = (gamma + 1.0) / (2.0 * (gamma - 1.0))
    n = _static_int(e)
    return e if n is None else n


def flow_function(M, gamma):
    """Normalized mass-flow function g(M) = M (1 + (g-1)/2 M^2)^(-(g+1)/(2(g-1))) [-].

    The mass-flow parameter is mfp = mdot sqrt(T_t)/(A p_t) = sqrt(gamma/R) g(M).
    """
    e = flow_exponent(gamma)
    return M * (1.0 + 0.5 * (gamma - 1.0) * M**2) ** (-e)


def subsonic_mach(g_target, gamma, n_iter: int = 8, M_init=None):
    """Subsonic root M of ``flow_function(M, gamma) = g_target`` by Newton's method.

    g is increasing and concave on (0, 1): Newton from below (M_init = 0, or a warm start below
    the root) stays below the root and converges monotonically, quadratically near it. A warm
    start above the root overshoots below it once, then proceeds monotonically. The result is
    clipped to [0, 1) to stay on the subsonic branch; a target above the choking value g(1)
    returns M -> 1 (flagged by the caller's residual, not NaN).

    Each iteration costs one power ``s^-e`` (``s^(-e-1) = s^-e / s``); for a static gamma with
    an integer exponent (air) none (see :func:`flow_exponent`). Warm-started from the
    previous fixed-point pass (the plant does, docs/physics.md §6.1), 2 iterations per pass
    reach round-off (tests/test_plant.py).
    """
    shape = jnp.broadcast_shapes(jnp.shape(g_target), jnp.shape(gamma))
    g_target = jnp.broadcast_to(g_target, shape)
    M = jnp.zeros(shape) if M_init is None else jnp.broadcast_to(M_init, shape)
    e = flow_exponent(gamma)
    half_gm1, half_gp1 = 0.5 * (gamma - 1.0), 0.5 * (gamma + 1.0)

    def newton(_, M):
        M2 = M * M
        s = 1.0 + half_gm1 * M2
        p = s ** (-e)  # integer_pow for air
        g = M * p
        dg = p * (s - half_gp1 * M2) / s  # dg/dM = s^(-e-1) (s - (g+1)/2 M^2), > 0 for M < 1
        return jnp.clip(M + (g_target - g) / dg, 0.0, 1.0 - 1e-9)

    # a rolled loop (not unrolled Python): keeps the compiled graph, and compile time, small
    M = jax.lax.fori_loop(0, n_iter, newton, M)
    return M


def total_to_static_T(M, gamma):
    """T_t/T = 1 + (gamma-1)/2 M^2 [-]."""
    return 1.0 + 0.5 * (gamma - 1.0) * M**2


def choked_flow_coefficient(gamma):
    """Gamma(g) = sqrt(g) (2/(g+1))^((g+1)/(2(g-1))): mdot = Cd A_t p_t Gamma / sqrt(R T_t)."""
    return jnp.sqrt(gamma) * (2.0 / (gamma + 1.0)) ** flow_exponent(gamma)


def static_to_total_p(k, gamma):
    """p/p_t = k^(-gamma/(gamma-1)) for k = T_t/T [-].

    For a static gamma whose exponent is a half-integer to round-off (air: 3.5) this is
    ``k^-3 / sqrt(k)`` (multiplications and one square root instead of ``exp(3.5 log k)``).
    """
    x = gamma / (gamma - 1.0)
    n = _static_int(2.0 * x)  # x = n / 2
    if n is None:
        return k ** (-x)
    return k ** (-(n // 2)) / jnp.sqrt(k) if n % 2 else k ** (-(n // 2))
