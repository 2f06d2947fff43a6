"""Direct Cantera HP equilibrium on the 20-species SKEL20 phase (docs/physics.md §7).

The phase is built from Cantera's bundled ``nasa_gas.yaml`` (no external file): each species is
copied under its short name, with NASA thermo, into an ideal-gas phase without kinetics. This is
the stand-in for the Ciottoli et al. (2017) skeletal mechanism, whose species list is not public;
for equilibrium only the species *set* matters.
"""

from __future__ import annotations

import functools

import cantera as ct
import numpy as np

#: SKEL20 (docs/physics.md §7): N2 O2 C4H6 H2 H O OH H2O HO2 H2O2 CO CO2 CH3 CH4 CH2O HCO C2H2 C2H3
#: C2H4 CH2CO. Like the paper's skeleton it has no NO.
SKEL20 = (
    "N2 O2 C4H6 H2 H O OH H2O HO2 H2O2 CO CO2 CH3 CH4 CH2O HCO C2H2 C2H3 C2H4 CH2CO".split()
)
#: Five species carry NASA names in nasa_gas.yaml.
NASA_NAMES = {
    "C4H6": "C4H6,butadiene",
    "CH2O": "HCHO,formaldehy",
    "C2H2": "C2H2,acetylene",
    "C2H3": "C2H3,vinyl",
    "CH2CO": "CH2CO,ketene",
}
#: Air for the chemistry: O2 0.21, N2 0.79 by mole (docs/physics.md §1), i.e. O2 + 3.7619 N2.
X_O2_AIR = 0.21
N2_PER_O2 = 0.79 / 0.21
FUEL = "C4H6"
#: mol O2 per mol C4H6 at stoichiometry: C4H6 + 5.5 O2 -> 4 CO2 + 3 H2O.
O2_PER_FUEL_STOICH = 5.5

OUTPUTS = ("T_eq", "gamma", "R", "X_CO")


@functools.cache
def _source_species() -> dict:
    return {s.name: s for s in ct.Species.list_from_file("nasa_gas.yaml")}


def make_phase(species: tuple[str, ...] | None = None) -> ct.Solution:
    """A new ideal-gas phase (no kinetics) holding ``species`` (default SKEL20).

    For the full C/H/O/N set (the NO test) pass ``species=full_species_names()``.
    """
    names = SKEL20 if species is None else species
    src = _source_species()
    out = []
    for name in names:
        s = src[NASA_NAMES.get(name, name)]
        t = ct.Species(name, s.composition)
        t.thermo = s.thermo
        out.append(t)
    return ct.Solution(thermo="ideal-gas", species=out)


def full_species_names() -> tuple[str, ...]:
    """All neutral gas-phase C/H/O/N species of nasa_gas.yaml (the FULL set of docs/physics.md §7).

    Species are kept under their NASA names, except that the fuel and the SKEL20 aliases are
    mapped back to their short names so reactant definitions stay the same.
    """
    reverse = {v: k for k, v in NASA_NAMES.items()}
    names = []
    for name, s in _source_species().items():
        comp = s.composition
        if set(comp) <= {"C", "H", "O", "N"} and s.charge == 0 and "(" not in name:
            names.append(reverse.get(name, name))
    return tuple(names)


def reactants(phi_G: float) -> dict[str, float]:
    """Reactant moles per mole O2: phi_G/5.5 C4H6 + O2 + 3.7619 N2 (docs/physics.md §5)."""
    return {FUEL: phi_G / O2_PER_FUEL_STOICH, "O2": 1.0, "N2": N2_PER_O2}


def f_stoich(gas: ct.Solution | None = None) -> float:
    """Stoichiometric fuel/air mass ratio of this phase's air and fuel [-] (~0.0716)."""
    gas = make_phase() if gas is None else gas
    w = dict(zip(gas.species_names, gas.molecular_weights, strict=True))
    fuel = w[FUEL] / O2_PER_FUEL_STOICH
    air = w["O2"] + N2_PER_O2 * w["N2"]
    return float(fuel / air)


class EquilibriumError(RuntimeError):
    """Cantera failed, or returned a non-physical state, at one point."""


def _check(gas: ct.Solution, element_moles_in: np.ndarray) -> None:
    """Validate an equilibrium state: finite and element-conserving (1e-8 relative)."""
    if not (np.isfinite(gas.T) and np.all(np.isfinite(gas.X)) and gas.T > 200.0):
        raise EquilibriumError(f"non-finite or non-physical state T={gas.T}")
    out = _element_moles(gas)
    scale = max(float(np.max(np.abs(element_moles_in))), 1e-300)
    if np.max(np.abs(out - element_moles_in)) > 1e-8 * scale:
        raise EquilibriumError("element balance violated")


def _element_moles(gas: ct.Solution) -> np.ndarray:
    """Element moles per kg of mixture, for the element-balance check."""
    return np.array(
        [gas.elemental_mass_fraction(e) / gas.atomic_weight(e) for e in gas.element_names]
    )


#: Solvers tried in order; the first is Cantera's default ('auto'), robust over the whole grid.
SOLVERS = ("auto", "gibbs", "vcs")


def equilibrate_point(gas: ct.Solution, phi_G: float, T_2: float, p_4: float,
                      solvers=SOLVERS) -> tuple[float, float, float, float, str]:
    """HP equilibrium of the reactants at (T_2 [K], p_4 [Pa]); returns (T_eq, gamma, R, X_CO,
    solver used). Falls through ``solvers`` on failure; raises :class:`EquilibriumError` when
    every solver fails."""
    last = None
    for solver in solvers:
        try:
            gas.TPX = T_2, p_4, reactants(phi_G)
            e_in = _element_moles(gas)
            gas.equilibrate("HP", solver=solver)
            _check(gas, e_in)
            gamma = gas.cp_mass / gas.cv_mass  # frozen cp/cv at the equilibrium state
            R = ct.gas_constant / gas.mean_molecular_weight
            return float(gas.T), float(gamma), float(R), float(gas["CO"].X[0]), solver
        except (ct.CanteraError, EquilibriumError) as exc:  # try the next solver
            last = exc
    raise EquilibriumError(
        f"HP equilibrium failed at phi_G={phi_G}, T_2={T_2}, p_4={p_4}: {last}"
    )


_GAS = None


def _gas() -> ct.Solution:
    global _GAS
    if _GAS is None:
        _GAS = make_phase()
    return _GAS


def cantera_equilibrium(phi_G, T_2, p_4, gas: ct.Solution | None = None) -> dict[str, np.ndarray]:
    """Direct Cantera HP equilibrium (NumPy in, NumPy out), broadcasting over the arguments.

    Returns a dict with fields ``T_eq [K], gamma [-], R [J/(kg K)], X_CO [-]``.
    """
    gas = _gas() if gas is None else gas
    phi_G, T_2, p_4 = np.broadcast_arrays(
        np.asarray(phi_G, float), np.asarray(T_2, float), np.asarray(p_4, float)
    )
    out = np.empty((4,) + phi_G.shape)
    for idx in np.ndindex(phi_G.shape):
        out[(slice(None),) + idx] = equilibrate_point(gas, phi_G[idx], T_2[idx], p_4[idx])[:4]
    return dict(zip(OUTPUTS, out, strict=True))
