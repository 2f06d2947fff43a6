"""The equilibrium protocol: how the plant asks for station-4 chemistry.

An equilibrium model is any object with

- ``f_stoich`` : float, stoichiometric fuel/air mass ratio of the model's air and fuel [-];
- ``lookup(phi_G, T_2, p_4) -> EquilibriumState`` : HP equilibrium of the reactants
  ``phi_G/5.5 C4H6 + (O2 + 3.7619 N2)`` at ``(T_2 [K], p_4 [Pa])`` (docs/physics.md §5, §7),
  traceable by JAX (``jit``/``vmap``), broadcasting over its arguments.

Two implementations exist: the tabulated surrogate (``surrogate.Table``, pure JAX) and direct
Cantera (``surrogate.CanteraModel``, through ``jax.pure_callback``). The same plant code runs on
both, so any difference between them is the surrogate's error alone.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import jax


class EquilibriumState(NamedTuple):
    """HP-equilibrium state at station 4.

    Attributes
    ----------
    T_eq : adiabatic equilibrium temperature [K]
    gamma : frozen cp/cv at the equilibrium state [-]
    R : specific gas constant of the equilibrium mixture [J/(kg K)]
    X_CO : CO mole fraction [-]
    clamped : bool, True where the query fell outside the model's domain and was clamped
        (always False for direct Cantera)
    """

    T_eq: jax.Array
    gamma: jax.Array
    R: jax.Array
    X_CO: jax.Array
    clamped: jax.Array


class EquilibriumModel(Protocol):
    """Structural type of an equilibrium model (see module docstring)."""

    f_stoich: float

    def lookup(self, phi_G, T_2, p_4) -> EquilibriumState:  # pragma: no cover - protocol
        """HP equilibrium at (phi_G [-], T_2 [K], p_4 [Pa]), broadcasting, traceable."""
        ...
