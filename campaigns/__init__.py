"""campaigns: specs, sampling, runners, Parquet store, analysis, figures and the ``sfrj`` CLI."""

import sfrj  # noqa: F401  (float64 JAX)

from . import jaxcache

jaxcache.enable()  # the persistent compilation cache (campaigns/jaxcache.py)

from .api import load, run  # noqa: E402, I001  (the notebook API, docs/contracts.md §3)

__all__ = ["load", "run"]
