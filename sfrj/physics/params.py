"""Constants, geometry and the plant's parameter pytree (docs/physics.md §1).

Nomenclature (paper stations): 0 freestream, 2 combustor entrance (isolator exit), 3 fuel port,
4 aft-mixing end, e nozzle exit; ``t`` before a station number means total (``p_t4``).

=============  ==========================================  =============================
name           meaning [unit]                               paper
=============  ==========================================  =============================
r_0            cowl (capture) radius [m]                    Table 2, Sec. V
r_2            combustor-entrance radius [m]                Table 2
r_3            fuel-port radius [m]                         Eq. 3 (sign erratum fixed)
r_throat       nozzle throat radius [m]                     Table 2 (used by the choke)
r_4            aft-mixing radius [m] (= r_3,max, our choice) --
L_f, rho_f     grain length [m], HTPB density [kg/m^3]      Table 2
alpha          regression coefficient                       Eq. 4 (Vaught law)
eta_c, eta_n   combustion, nozzle efficiency [-]            Eqs. 6, 7
f_D            Darcy friction factor [-]                    Eq. 2
phi_G          global equivalence ratio [-]                 Eq. 5
=============  ==========================================  =============================
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp

MACH_0 = 3.25  # cruise Mach [P] Table 1
ALTITUDE_NOMINAL_M = 30_000.0
R0_MIN = 47.88e-3  # [m] cowl travel [P] Table 2
R0_MAX = 59.28e-3
R0_NOMINAL = 53.58e-3
#: actuator map r_0 = r0_nominal - U_SCALE * u (u in mm, dimensionless O(1)) [P]
U_SCALE = 1e-3
U_MIN = (R0_NOMINAL - R0_MAX) / U_SCALE  # -5.70
U_MAX = (R0_NOMINAL - R0_MIN) / U_SCALE  # +5.70
R_2 = 46.7e-3
R3_INITIAL = 59.2e-3
R3_MAX = 68.6e-3  # grain outer radius: burnout
R_THROAT = 50.4e-3
R_4 = 68.6e-3  # [EC] aft-mixing radius = r_3,max (not given in [P])
L_F = 0.500
RHO_F = 900.0
ALPHA_NOMINAL = 4.44e-7
ETA_C_NOMINAL = 0.75
ETA_N = 0.95
F_D = 0.02
#: regression exponents [EC] docs/physics.md §4: rdot = alpha G^a (p_4/1 MPa)^b T_t2^c
REG_A, REG_B, REG_C = 0.40, 0.30, 0.75
CD_THROAT = 1.0
#: Newton iterations of a subsonic-Mach inversion started from M = 0 (no warm start)
N_NEWTON_COLD = 8
#: envelope of the model (the campaigns and the normalization bounds use 23-36 km)
ALTITUDE_MIN_M, ALTITUDE_MAX_M = 23_000.0, 36_000.0


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PlantParams:
    """Per-case plant parameters (all leaves batchable under ``vmap``).

    Attributes
    ----------
    altitude : geometric altitude [m]
    mach : flight Mach number [-]
    alpha : regression coefficient (docs/physics.md §4 units) [-]
    eta_c : combustion efficiency [-]
    T_t0_override : total temperature override [K]; NaN = from the atmosphere
    """

    altitude: jax.Array = field(default_factory=lambda: jnp.asarray(ALTITUDE_NOMINAL_M))
    mach: jax.Array = field(default_factory=lambda: jnp.asarray(MACH_0))
    alpha: jax.Array = field(default_factory=lambda: jnp.asarray(ALPHA_NOMINAL))
    eta_c: jax.Array = field(default_factory=lambda: jnp.asarray(ETA_C_NOMINAL))
    T_t0_override: jax.Array = field(default_factory=lambda: jnp.asarray(jnp.nan))


def make_params(altitude=ALTITUDE_NOMINAL_M, mach=MACH_0, alpha=ALPHA_NOMINAL,
                eta_c=ETA_C_NOMINAL, T_t0_override=jnp.nan) -> PlantParams:
    """PlantParams with every leaf a float64 array broadcast to a common shape."""
    leaves = jnp.broadcast_arrays(*(jnp.asarray(x, jnp.float64) for x in
                                    (altitude, mach, alpha, eta_c, T_t0_override)))
    return PlantParams(*leaves)


@dataclass(frozen=True)
class PlantConfig:
    """Static (shape- and branch-setting) plant options.

    Attributes
    ----------
    closure : 'choked' (throat sets p_t4, docs/physics.md §6.1, default) or 'paper' (the paper's
        literal feed-forward, §6.2)
    nozzle_eff : 'velocity' (u_e = eta_n u_e,th, default) or 'KE' (u_e = sqrt(eta_n) u_e,th)
    n_iter : fixed-point iterations on p_4 (cold start; 12 reach 1e-9 relative everywhere)
    n_newton : Newton iterations of each subsonic-Mach inversion per fixed-point pass, each
        warm-started from the previous pass (or step): the Mach numbers converge together with
        p_4, so the converged point is the exact one whatever the count (issue "Performance")
    """

    closure: str = "choked"
    nozzle_eff: str = "velocity"
    n_iter: int = 12
    n_newton: int = 2

    def __post_init__(self):
        if self.closure not in ("choked", "paper"):
            raise ValueError(f"closure must be 'choked' or 'paper', got {self.closure!r}")
        if self.nozzle_eff not in ("velocity", "KE"):
            raise ValueError(f"nozzle_eff must be 'velocity' or 'KE', got {self.nozzle_eff!r}")
