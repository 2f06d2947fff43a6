"""surrogate: Cantera HP equilibrium, direct and tabulated, behind one protocol.

- :func:`cantera_equilibrium` -- direct Cantera (NumPy in, NumPy out);
- :class:`CanteraModel` -- the same, callable from JAX (``jax.pure_callback``);
- :func:`default_table` -- the shipped interpolation table (pure JAX lookup);
  :class:`Table`, :func:`load_table` -- any table file.
"""

import sfrj  # noqa: F401  (enables float64 in JAX before any array is made)

from .cantera_model import CanteraModel
from .chemistry import SKEL20, cantera_equilibrium, f_stoich, make_phase
from .table import Table, TableError, default_table, load_table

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
