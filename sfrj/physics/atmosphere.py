"""U.S. Standard Atmosphere 1976, 0-47 km geometric, and the freestream at station 0.

docs/physics.md §2. Pure JAX, elementwise, float64. Station 0 is the undisturbed freestream.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

#: [US76] constants
R_EARTH = 6_356_766.0  # [m] effective Earth radius for geopotential height
G0 = 9.80665  # [m/s^2]
R_STAR = 8314.32  # [J/(kmol K)]
M_AIR = 28.9644  # [kg/kmol]
R_AIR = R_STAR / M_AIR  # 287.0531 [J/(kg K)]
GAMMA_AIR = 1.4

#: layers: base geopotential height [m], base temperature [K], lapse rate [K/m], base pressure [Pa]
H_B = (0.0, 11_000.0, 20_000.0, 32_000.0)
T_B = (288.15, 216.65, 216.65, 228.65)
L_B = (-0.0065, 0.0, 0.0010, 0.0028)
P_B = (101_325.0, 22_632.06, 5_474.889, 868.0187)

# The model is valid over 0-47 km geometric (the 32-47 km geopotential layer ends at 47 km);
# campaigns.model.plant_inputs limits user inputs to the plant's narrower validated range.


class Atmosphere(NamedTuple):
    """The US76 freestream at one geometric altitude."""

    T: jnp.ndarray  # static temperature [K]
    p: jnp.ndarray  # static pressure [Pa]
    rho: jnp.ndarray  # density [kg/m^3]
    a: jnp.ndarray  # speed of sound [m/s]


def geopotential(z):
    """Geopotential height H [m] of geometric altitude z [m]."""
    return R_EARTH * z / (R_EARTH + z)


def us76(z) -> Atmosphere:
    """US76 static state at geometric altitude ``z`` [m] (valid 0-47 km; not clipped)."""
    z = jnp.asarray(z, jnp.float64)
    H = geopotential(z)
    T = jnp.zeros_like(H)
    p = jnp.zeros_like(H)
    for i in range(len(H_B)):
        # the layer holding H: the last base at or below H (layer 0 also takes H < 0)
        upper = H_B[i + 1] if i + 1 < len(H_B) else jnp.inf
        in_layer = (H < upper) & ((H >= H_B[i]) | (i == 0))
        Ti = T_B[i] + L_B[i] * (H - H_B[i])
        if L_B[i] != 0.0:
            pi = P_B[i] * (T_B[i] / Ti) ** (G0 * M_AIR / (R_STAR * L_B[i]))
        else:
            pi = P_B[i] * jnp.exp(-G0 * M_AIR * (H - H_B[i]) / (R_STAR * T_B[i]))
        T = jnp.where(in_layer, Ti, T)
        p = jnp.where(in_layer, pi, p)
    rho = p / (R_AIR * T)
    a = jnp.sqrt(GAMMA_AIR * R_AIR * T)
    return Atmosphere(T, p, rho, a)


class Freestream(NamedTuple):
    """Station 0: static state, velocity and calorically perfect total conditions."""

    T_0: jnp.ndarray  # [K]
    p_0: jnp.ndarray  # [Pa]
    rho_0: jnp.ndarray  # [kg/m^3]
    a_0: jnp.ndarray  # [m/s]
    u_0: jnp.ndarray  # [m/s]
    T_t0: jnp.ndarray  # [K]
    p_t0: jnp.ndarray  # [Pa]


def freestream(z, mach, T_t0_override=jnp.nan) -> Freestream:
    """Freestream at altitude ``z`` [m] and flight Mach ``mach`` (docs/physics.md §2).

    ``T_t0_override`` [K]: where finite, replaces the atmosphere's T_t0 (the paper's Table 1 gives
    748.6 K, which is inconsistent with US76 and gamma = 1.4: 705.0 K at 30 km; erratum 3 of
    docs/physics.md §10). Only T_t0 changes; p_t0 stays isentropic from the atmosphere (as in the paper).
    """
    atm = us76(z)
    k = 1.0 + 0.5 * (GAMMA_AIR - 1.0) * mach**2
    T_t0 = atm.T * k
    T_t0 = jnp.where(jnp.isfinite(T_t0_override), T_t0_override, T_t0)
    p_t0 = atm.p * k ** (GAMMA_AIR / (GAMMA_AIR - 1.0))
    return Freestream(atm.T, atm.p, atm.rho, atm.a, mach * atm.a, T_t0, p_t0)
