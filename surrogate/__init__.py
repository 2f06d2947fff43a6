"""surrogate: Cantera HP equilibrium, direct and tabulated, behind one protocol.

- :func:`cantera_equilibrium` -- direct Cantera (NumPy in, NumPy out);
- :class:`CanteraModel` -- the same, callable from JAX (``jax.pure_callback``);
- :func:`default_table` -- the shipped interpolation table (pure JAX lookup);
  :class:`Table`, :func:`load_table` -- any table file.

The table and its lookup import without Cantera; the Cantera names (``CanteraModel``,
``cantera_equilibrium``, ``SKEL20``, ``f_stoich``, ``make_phase``) import it on first use.
"""

import importlib

import sfrj  # noqa: F401  (enables float64 in JAX before any array is made)

from .table import Table, TableError, default_table, load_table

#: the names that need Cantera, and their modules (imported on first access, PEP 562)
_LAZY = {"CanteraModel": "cantera_model", "SKEL20": "chemistry",
         "cantera_equilibrium": "chemistry", "f_stoich": "chemistry", "make_phase": "chemistry"}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "CanteraModel",
    "SKEL20",
    "Table",
    "TableError",
    "cantera_equilibrium",
    "default_table",
    "f_stoich",
    "load_table",
    "make_phase",
]
