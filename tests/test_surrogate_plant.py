"""The plant on the shipped table against the same plant on direct Cantera (issue "Surrogate").

The plant code is identical for both equilibrium models, so the difference is the surrogate's
error alone. Tolerance 0.05 % thrust (the issue's); the table's certificate (T_eq 1e-5,
gamma/R 2e-6) predicts ~1e-5, so a broken lookup fails by far.
"""

import jax.numpy as jnp
import numpy as np

from sfrj.physics import params as P
from sfrj.physics import plant


def test_plant_table_vs_cantera_50_points(cantera_eq, table):
    rng = np.random.default_rng(2026)
    n = 50
    h = rng.uniform(23e3, 36e3, n)
    r0 = rng.uniform(P.R0_MIN, P.R0_MAX, n)
    r3 = rng.uniform(P.R3_INITIAL, P.R3_MAX, n)
    alpha = P.ALPHA_NOMINAL * (1 + 0.1 * rng.uniform(-3, 3, n))  # within +-3 sigma
    eta_c = 0.75 + 0.05 * rng.uniform(-3, 3, n)
    pr = P.make_params(altitude=h, alpha=alpha, eta_c=eta_c)
    a = plant.solve(pr, jnp.asarray(r0), jnp.asarray(r3), table)
    b = plant.solve(pr, jnp.asarray(r0), jnp.asarray(r3), cantera_eq)
    assert not np.any(np.asarray(a.clamped))  # the envelope lies inside the grid
    rel = np.abs(np.asarray(a.thrust) / np.asarray(b.thrust) - 1.0)
    assert rel.max() < 5e-4, rel.max()
    np.testing.assert_allclose(a.p_t4, b.p_t4, rtol=5e-4)
    np.testing.assert_allclose(a.X_CO, b.X_CO, rtol=2e-3)
