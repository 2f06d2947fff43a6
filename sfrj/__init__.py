"""sfrj: the physics and control core of sfrj-mc, in pure JAX (float64).

Modules: ``atmosphere`` (US76), ``inlet``, ``grain`` (regression, friction), ``combustor``,
``nozzle``, ``plant`` (quasi-static solve), ``equilibrium`` (the chemistry protocol),
``control`` (RLS, LQI/DARE, DMAC, PI), ``loop`` (closed loop: ``lax.scan`` + ``vmap``),
``commands`` (command profiles).

``sfrj`` never imports Cantera, pandas, pyarrow, joblib or dask: the plant receives an
equilibrium model as an argument (see :mod:`sfrj.equilibrium`).
"""

import jax

# The whole engine is float64: the Riccati certificates (1e-8 residuals) and the p_4 fixed point
# (1e-8 relative) need it.
jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
