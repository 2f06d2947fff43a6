"""Resolution of user-facing names to model objects, and the validated ranges of plant inputs.

Kept at the edge (campaigns), so ``sfrj`` stays free of Cantera and file I/O.
"""

from __future__ import annotations

import functools

from sfrj.physics import params as P

from ..core.errors import BadInput, check_range

EQUILIBRIA = ("table", "cantera")

#: The model's validated range (docs/contracts.md §7). The paper's envelope is 23-36 km; the shipped
#: table (p_4 3-150 kPa, T_2 500-1000 K) keeps the plant inside its grid over 20-40 km at Mach
#: 2.5-3.8. Outside, the full-capture inlet and the table are not valid.
ALTITUDE_KM = (20.0, 40.0)
MACH = (2.5, 3.8)
ALPHA = (0.0, 10 * P.ALPHA_NOMINAL)  # (0, 4.44e-6]
ETA_C = (0.0, 1.0)  # (0, 1]
R0_MM = (P.R0_MIN * 1e3, P.R0_MAX * 1e3)
R3_MM = (P.R3_INITIAL * 1e3, P.R3_MAX * 1e3)


def equilibrium_model(name: str, table: str | None = None):
    """The equilibrium model called ``name``: 'table' (the shipped surrogate, or the table file
    ``table``) or 'cantera'."""
    if name == "cantera":
        from surrogate import CanteraModel

        return CanteraModel()
    if name == "table":
        if table is not None:
            return user_table(table)
        from surrogate import default_table

        return default_table()
    raise BadInput("equilibrium", name, "one of: " + ", ".join(EQUILIBRIA))


def check_plant_inputs(*, altitude_km=None, mach=None, r0_mm=None, r3_mm=None, alpha=None,
                       eta_c=None, prefix: str = "--") -> dict:
    """Validate plant inputs (None = not given); returns them as floats. Raises BadInput."""
    out = {}
    if altitude_km is not None:
        out["altitude_km"] = check_range(f"{prefix}altitude-km", altitude_km, *ALTITUDE_KM, "km")
    if mach is not None:
        out["mach"] = check_range(f"{prefix}mach", mach, *MACH)
    if r0_mm is not None:
        out["r0_mm"] = check_range(f"{prefix}r0-mm", r0_mm, *R0_MM, "mm")
    if r3_mm is not None:
        out["r3_mm"] = check_range(f"{prefix}r3-mm", r3_mm, *R3_MM, "mm")
    if alpha is not None:
        out["alpha"] = check_range(f"{prefix}alpha", alpha, *ALPHA, lo_open=True)
    if eta_c is not None:
        out["eta_c"] = check_range(f"{prefix}eta-c", eta_c, *ETA_C, lo_open=True)
    return out


def user_table(path: str):
    """A user's table file, loaded and verified once per file version (path, size, mtime)."""
    import os

    st = os.stat(path)
    return _user_table(str(path), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=4)
def _user_table(path: str, _size: int, _mtime_ns: int):
    from surrogate.table import load_table

    return load_table(path)
