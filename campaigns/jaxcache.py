"""JAX's persistent compilation cache for the campaign layer (CLI, API, runner workers).

The batched loop takes ~8 s to compile on a 2-core CPU; every ``sfrj`` process, joblib or Dask
worker and notebook kernel would pay it again for the same shapes. With the cache on, a second
process loads the executable from disk instead (a 50-case campaign: 11.6 s -> 3.4 s in all).
The cache key covers the program, the JAX/XLA versions, the flags and the devices, so a code
change compiles afresh; results never depend on whether an executable came from the cache.

Where: ``SFRJ_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/sfrj/jax`` (``~/.cache/sfrj/jax``).
``SFRJ_JAX_CACHE=off`` disables it. A cache directory the user configured in JAX already is left
alone, and an unwritable location just leaves the cache off. Only programs that took at least
1 s to compile are stored (the loop, the envelope), at most 1 GiB in all (LRU).
``sfrj bench`` turns it off for its own timings, so its compile times are real compilations.
"""

from __future__ import annotations

import os
from pathlib import Path

MIN_COMPILE_S = 1.0
MAX_BYTES = 1 << 30


def cache_dir() -> Path:
    env = os.environ.get("SFRJ_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sfrj" / "jax"


def enable() -> Path | None:
    """Turn the persistent cache on (see the module docstring); the directory, or None."""
    import jax

    if os.environ.get("SFRJ_JAX_CACHE", "").lower() in ("0", "off", "false", "no"):
        return None
    if jax.config.jax_compilation_cache_dir:  # the user's own setting wins
        return Path(jax.config.jax_compilation_cache_dir)
    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not os.access(path, os.W_OK):
            return None
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return path
