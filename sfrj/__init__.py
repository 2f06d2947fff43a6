"""sfrj: the physics and control core of sfrj-mc, in pure JAX (float64).

Packages and modules (docs/architecture.md):

- ``sfrj.physics``: the plant: ``atmosphere`` (US76), ``gasdyn``, ``inlet``, ``grain``
  (regression), ``combustor``, ``nozzle``, ``plant`` (the quasi-static solve), ``params``
  (geometry, constants, ``PlantParams``), ``equilibrium`` (the chemistry protocol);
- ``sfrj.control``: ``rls``, ``lqi`` (LQI/DARE/acceptance on one system), ``_hewer`` (the
  batched fast gain), ``base`` (the controller interface), the controllers ``dmac`` and ``pi``,
  and ``PRESETS``;
- ``sfrj.loop``: the closed loop (``lax.scan`` over steps, ``vmap`` over cases, split over
  devices), above both halves;
- ``sfrj.reference``: the loop's slow twin, case by case in NumPy/SciPy;
- ``sfrj.commands``: command profiles.

``sfrj`` never imports Cantera, pandas, pyarrow, joblib or dask: the plant receives an
equilibrium model as an argument (see :mod:`sfrj.physics.equilibrium`).
"""

import os
import warnings

import jax

# The whole engine is float64: the Riccati certificates (1e-8 residuals) and the p_4 fixed point
# (1e-8 relative) need it.
jax.config.update("jax_enable_x64", True)


def _configure_cpu_devices() -> None:
    """One XLA CPU device per available core (``SFRJ_CPU_DEVICES`` overrides; 1 disables).

    :func:`sfrj.loop.simulate` splits a batch over the default backend's devices (shard_map, one
    thread per device): on CPU this is what uses more than one core for the batched loop, whose
    per-case kernels are too small for XLA's intra-op threads (2.1x on 2 cores). It must happen
    before JAX starts its backends: if the user's code already did, or set
    ``--xla_force_host_platform_device_count`` itself, nothing is changed. On a GPU the default
    backend is the GPU and the CPU device count does not matter.
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    env = os.environ.get("SFRJ_CPU_DEVICES", "").strip()
    n = cores
    if env:
        try:
            n = int(env)
        except ValueError:
            n = 0
        if not 1 <= n <= 64:
            warnings.warn(f"SFRJ_CPU_DEVICES={env!r} ignored: allowed an integer in [1, 64]; "
                          f"using {min(cores, 64)} (the available cores)", stacklevel=2)
            n = cores
    n = max(1, min(n, 64))
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except Exception:  # backends already initialized, or an older JAX: keep its devices
        pass


_configure_cpu_devices()

__version__ = "0.1.0"
