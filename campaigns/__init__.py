"""campaigns: specs, sampling, runners, Parquet store, analysis, figures and the ``sfrj`` CLI.

Importing the package is cheap (no JAX, pandas or pyarrow: ``sfrj --help`` starts in the time of
``import numpy``): ``load``, ``run``, ``resume`` (the notebook API, docs/contracts.md §3) and ``tune``
(docs/tuning.md) load on first use, and the
persistent compilation cache (campaigns/model/jaxcache.py) is turned on by the module that compiles the
loop (:mod:`campaigns.execution.engine`) and by the commands that compile plant kernels.
"""

__all__ = ["load", "resume", "run", "tune"]


def __getattr__(name):
    if name == "tune":  # campaigns.tune(spec, controller, ...): docs/tuning.md §1
        from .studies.tuner import tune

        return tune
    if name in __all__:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'campaigns' has no attribute {name!r}")
