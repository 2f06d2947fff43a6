"""The table's error certificate: held-out random points against direct Cantera.

Points are drawn from a seeded generator (``numpy.random.default_rng(seed)``) uniformly in
phi_G, T_2 and log p_4 over the table's domain; with probability one none is a grid node.
Errors per output:

- T_eq, gamma, R: relative error ``|table - cantera| / |cantera|``;
- X_CO: relative where ``X_CO >= 1e-4`` (``max_rel``, ``p99_rel``), absolute below
  (``max_abs``, ``p99_abs``), since a tiny X_CO matters only in absolute terms.

The certificate passes iff every max is within :data:`TOLERANCE` (the shipped table's
contract: 1e-4 relative for T_eq, gamma, R; 1e-3 relative for X_CO >= 1e-4, 1e-7 absolute below).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from . import chemistry

TOLERANCE = {"T_eq": 1e-4, "gamma": 1e-4, "R": 1e-4, "X_CO_rel": 1e-3, "X_CO_abs": 1e-7}
#: X_CO below this is judged in absolute terms.
X_CO_REL_FLOOR = 1e-4


def sample_points(spec, points: int, seed: int) -> np.ndarray:
    """(points, 3) held-out queries (phi_G, T_2 [K], p_4 [Pa]), seeded, inside the domain."""
    rng = np.random.default_rng(seed)
    u = rng.random((points, 3))
    phi = spec.phi_min + (spec.phi_max - spec.phi_min) * u[:, 0]
    T_2 = spec.T2_min + (spec.T2_max - spec.T2_min) * u[:, 1]
    p_4 = np.exp(np.log(spec.p4_min) + np.log(spec.p4_max / spec.p4_min) * u[:, 2])
    return np.stack([phi, T_2, p_4], axis=1)


def certify(table, points: int = 400, seed: int = 0) -> dict:
    """Errors of ``table`` against direct Cantera on ``points`` seeded held-out points."""
    q = sample_points(table.spec, points, seed)
    ref = chemistry.cantera_equilibrium(q[:, 0], q[:, 1], q[:, 2])
    got = table.lookup(q[:, 0], q[:, 1], q[:, 2])
    out = {"points": int(points), "seed": int(seed)}
    worst = {}
    for name in ("T_eq", "gamma", "R"):
        e = np.abs(np.asarray(getattr(got, name)) - ref[name]) / np.abs(ref[name])
        out[name] = {"max_rel": float(e.max()), "p99_rel": float(np.percentile(e, 99))}
        worst[name] = q[int(np.argmax(e))].tolist()
    x_ref = ref["X_CO"]
    d = np.abs(np.asarray(got.X_CO) - x_ref)
    big = x_ref >= X_CO_REL_FLOOR
    rel = d[big] / x_ref[big]
    ab = d[~big]
    out["X_CO"] = {
        "max_rel": float(rel.max()) if rel.size else 0.0,
        "p99_rel": float(np.percentile(rel, 99)) if rel.size else 0.0,
        "max_abs": float(ab.max()) if ab.size else 0.0,
        "p99_abs": float(np.percentile(ab, 99)) if ab.size else 0.0,
        "n_rel": int(rel.size),
        "n_abs": int(ab.size),
    }
    out["worst_point"] = worst  # (phi_G, T_2, p_4) of each output's max error, for diagnosis
    return out


def violations(cert: dict, tolerance: dict) -> list[str]:
    """The outputs whose certificate errors exceed ``tolerance`` (empty when it passes)."""
    bad = []
    for name in ("T_eq", "gamma", "R"):
        if cert[name]["max_rel"] > tolerance[name]:
            bad.append(f"{name} max_rel {cert[name]['max_rel']:.3g} > {tolerance[name]:.3g}")
    if cert["X_CO"]["max_rel"] > tolerance["X_CO_rel"]:
        bad.append(f"X_CO max_rel {cert['X_CO']['max_rel']:.3g} > {tolerance['X_CO_rel']:.3g}")
    if cert["X_CO"]["max_abs"] > tolerance["X_CO_abs"]:
        bad.append(f"X_CO max_abs {cert['X_CO']['max_abs']:.3g} > {tolerance['X_CO_abs']:.3g}")
    return bad


def with_certificate(table, cert: dict, tolerance: dict):
    """A copy of ``table`` whose provenance holds ``cert`` and ``tolerance``."""
    prov = table.provenance
    prov["certificate"] = cert
    prov["tolerance"] = dict(tolerance)
    prov["certificate_passes"] = not violations(cert, tolerance)
    return dataclasses.replace(table, provenance_json=json.dumps(prov, sort_keys=True))


def tolerance_of(table) -> dict:
    """The tolerance stored in ``table`` (the shipped contract when none is stored)."""
    return dict(table.provenance.get("tolerance", TOLERANCE))
