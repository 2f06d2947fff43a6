"""Direct Cantera behind the equilibrium protocol, reachable from JAX via ``jax.pure_callback``.

Slow (about 0.2 ms per point) but exact: the slow twin of the tabulated surrogate. The plant
code is the same for both, so a difference in plant outputs is the surrogate's error alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from sfrj.physics.equilibrium import EquilibriumState

from . import chemistry


def _callback(phi_G, T_2, p_4):
    out = chemistry.cantera_equilibrium(np.asarray(phi_G), np.asarray(T_2), np.asarray(p_4))
    return tuple(np.asarray(out[k], dtype=np.float64) for k in chemistry.OUTPUTS)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class CanteraModel:
    """Equilibrium model calling Cantera for every query (no clamping: every query is exact)."""

    f_stoich: float = field(default_factory=chemistry.f_stoich, metadata=dict(static=True))

    def lookup(self, phi_G, T_2, p_4) -> EquilibriumState:
        """Direct Cantera HP equilibrium through ``jax.pure_callback`` (never clamped)."""
        phi_G, T_2, p_4 = jnp.broadcast_arrays(
            jnp.asarray(phi_G, jnp.float64), jnp.asarray(T_2, jnp.float64),
            jnp.asarray(p_4, jnp.float64),
        )
        shape = jax.ShapeDtypeStruct(phi_G.shape, jnp.float64)
        T_eq, gamma, R, X_CO = jax.pure_callback(
            _callback, (shape,) * 4, phi_G, T_2, p_4, vmap_method="broadcast_all"
        )
        return EquilibriumState(T_eq, gamma, R, X_CO, jnp.zeros(phi_G.shape, bool))
