"""Build the equilibrium table: Cantera HP equilibrium at every grid node, in parallel.

Parallelism: one task per phi_G slice (all T_2 x p_4 nodes of one phi_G), run by joblib's
``loky`` backend (fresh worker processes, never a fork of a process that has imported JAX). The
worker uses only Cantera and NumPy.

Failures
--------
At each node the solvers of :data:`surrogate.chemistry.SOLVERS` are tried in order; each result
is validated (finite, element balance) by :func:`surrogate.chemistry.equilibrate_point`.

- A node where the first solver failed but another succeeded is *retried*: it is kept, and its
  coordinates and solver are recorded in the file (``retried_coords``, ``retried_solver``).
- A node where every solver failed is *failed*. With ``on_failure="raise"`` (the default) the
  build stops with :class:`TableBuildError` naming the count and the first coordinates. With
  ``on_failure="fill"`` each failed node gets the mean of its valid face neighbours in the
  transformed grid, repeated until every node is filled (a discrete harmonic fill); the filled
  coordinates are recorded in the file (``filled_coords``) and the certificate measures the
  result like any other node.

Fault injection (tests, documented): ``SFRJ_FAULT_EQUILIBRIUM="SOLVERS@i,j,k;i,j,k..."`` makes
the given solvers (comma-separated names, or ``all``) raise at the grid nodes of stored index
(i, j, k) (ghost nodes included) when no ``point_fn`` is passed: ``auto@0,0,0`` exercises the
retry with the next solver, ``all@2,1,1`` a node where every solver fails. Cantera runs normally
everywhere else. Unset, the build is untouched.
"""

from __future__ import annotations

import datetime as _dt
import json
import time

import numpy as np

from . import chemistry

#: Point function: ``point_fn(gas, phi_G, T_2, p_4, solvers=(solver,))`` returns
#: ``(T_eq, gamma, R, X_CO, solver)`` or raises. Injectable so tests can make chosen nodes fail.
DEFAULT_POINT_FN = chemistry.equilibrate_point


FAULT_EQUILIBRIUM = "SFRJ_FAULT_EQUILIBRIUM"


class InjectedFailure:
    """Point function raising for ``solvers`` at ``nodes`` [(phi_G, T_2, p_4)], else Cantera
    (the ``SFRJ_FAULT_EQUILIBRIUM`` hook; picklable for the loky workers)."""

    def __init__(self, nodes, solvers):
        self.nodes = [tuple(map(float, n)) for n in nodes]
        self.solvers = None if solvers == "all" else set(solvers)

    def __call__(self, gas, phi_G, T_2, p_4, solvers):
        """Raise an injected solver failure at the listed nodes (the build's fault hook)."""
        hit = any(np.allclose((phi_G, T_2, p_4), n, rtol=1e-12, atol=0.0) for n in self.nodes)
        if hit and (self.solvers is None or solvers[0] in self.solvers):
            raise chemistry.EquilibriumError(f"injected failure ({solvers[0]}, "
                                             f"{FAULT_EQUILIBRIUM})")
        return DEFAULT_POINT_FN(gas, phi_G, T_2, p_4, solvers=solvers)


def _fault_point_fn(spec):
    """The point function of the ``SFRJ_FAULT_EQUILIBRIUM`` hook, or None when it is unset."""
    import os

    hook = os.environ.get(FAULT_EQUILIBRIUM, "").strip()
    if not hook:
        return None
    try:
        names, _, where = hook.partition("@")
        idx = [tuple(int(x) for x in node.split(",")) for node in where.split(";") if node]
        phi, T, p = spec.nodes()
        nodes = [(phi[i], T[j], p[k]) for i, j, k in idx]
    except (ValueError, IndexError) as exc:
        raise ValueError(f"{FAULT_EQUILIBRIUM}={hook!r}: need SOLVERS@i,j,k;... with stored "
                         f"node indices inside {spec.shape} ({exc})") from None
    return InjectedFailure(nodes, "all" if names == "all" else names.split(","))


class TableBuildError(RuntimeError):
    """The build could not produce a valid table (e.g. nodes where every solver failed)."""


_WORKER_GAS = None


def _worker_gas():
    global _WORKER_GAS
    if _WORKER_GAS is None:
        _WORKER_GAS = chemistry.make_phase()
    return _WORKER_GAS


def _slice(point_fn, solvers, phi_G, T_nodes, p_nodes):
    """All nodes of one phi_G slice. Cantera/NumPy only (runs in a worker process).

    Returns (values (nT, np, 4) with NaN at failed nodes, retried [(phi, T, p, solver)],
    failed [(phi, T, p, message)]).
    """
    gas = _worker_gas()
    out = np.full((len(T_nodes), len(p_nodes), 4), np.nan)
    retried, failed = [], []
    for a, T_2 in enumerate(T_nodes):
        for b, p_4 in enumerate(p_nodes):
            errors = []
            for k, solver in enumerate(solvers):
                try:
                    T_eq, gamma, R, X_CO, _ = point_fn(
                        gas, float(phi_G), float(T_2), float(p_4), solvers=(solver,)
                    )
                    y = np.array([T_eq, gamma, R, np.log(X_CO)])
                    if not np.all(np.isfinite(y)):
                        raise chemistry.EquilibriumError(f"non-finite output {y}")
                except Exception as exc:  # noqa: BLE001 - any failure moves to the next solver
                    # Cantera's messages span lines (banners): keep one line per solver
                    errors.append(f"{solver}: {' '.join(str(exc).split())[:300]}")
                    continue
                out[a, b] = y
                if k > 0:
                    retried.append((float(phi_G), float(T_2), float(p_4), solver))
                break
            else:
                failed.append((float(phi_G), float(T_2), float(p_4), "; ".join(errors)))
    return out, retried, failed


def _fill(values: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Fill ``bad`` nodes by the mean of valid face neighbours, repeated until none is left."""
    values = values.copy()
    bad = bad.copy()
    while bad.any():
        acc = np.zeros_like(values)
        cnt = np.zeros(bad.shape)
        good = ~bad
        for ax in range(3):
            for shift in (1, -1):
                v = np.roll(values, shift, axis=ax)
                g = np.roll(good, shift, axis=ax)
                edge = [slice(None)] * 3
                edge[ax] = 0 if shift == 1 else -1  # np.roll wraps; drop the wrapped face
                g[tuple(edge)] = False
                acc += np.where(g[..., None], v, 0.0)
                cnt += g
        newly = bad & (cnt > 0)
        if not newly.any():
            raise TableBuildError("fill: no valid node to fill from")
        values[newly] = acc[newly] / cnt[newly][:, None]
        bad &= ~newly
    return values


def build_table(grid_spec=None, jobs: int = 2, point_fn=None, solvers=chemistry.SOLVERS,
                on_failure: str = "raise", progress: bool = True, certify_points: int = 0,
                certify_seed: int = 0, tolerance: dict | None = None):
    """Tabulate HP equilibrium over ``grid_spec`` and return a :class:`~surrogate.table.Table`.

    Parameters
    ----------
    grid_spec : GridSpec, default ``GridSpec()`` (the shipped table's grid)
    jobs : worker processes (loky); 1 runs in this process
    point_fn : ``point_fn(gas, phi_G, T_2, p_4, solvers=(solver,))`` -> (T_eq, gamma, R, X_CO,
        solver); default :func:`surrogate.chemistry.equilibrate_point`. Must be picklable.
    solvers : Cantera solvers tried in order at each node
    on_failure : ``"raise"`` (stop with :class:`TableBuildError`) or ``"fill"`` (see module doc)
    progress : show a tqdm progress bar (on stderr)
    certify_points, certify_seed : when > 0, compute the error certificate on this many seeded
        held-out points against direct Cantera and store it in the table
    tolerance : the certificate tolerance stored in the table (default
        :data:`surrogate.certificate.TOLERANCE`)
    """
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    from .table import CHANNELS, GridSpec, Table

    spec = GridSpec() if grid_spec is None else grid_spec
    if int(jobs) != jobs or jobs < 1:
        raise ValueError(f"jobs={jobs!r}: need an integer >= 1")
    if on_failure not in ("raise", "fill"):
        raise ValueError(f"on_failure={on_failure!r}: allowed 'raise', 'fill'")
    if point_fn is None:
        point_fn = _fault_point_fn(spec) or DEFAULT_POINT_FN
    phi_nodes, T_nodes, p_nodes = spec.nodes()
    t0 = time.perf_counter()
    started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    tasks = (delayed(_slice)(point_fn, tuple(solvers), phi, T_nodes, p_nodes)
             for phi in phi_nodes)
    bar = dict(total=len(phi_nodes), desc="table build (phi_G slices)", disable=not progress,
               unit="slice")
    if jobs == 1:
        results = [_slice(point_fn, tuple(solvers), phi, T_nodes, p_nodes)
                   for phi in tqdm(phi_nodes, **bar)]
    else:
        par = Parallel(n_jobs=int(jobs), backend="loky", return_as="generator")
        results = list(tqdm(par(tasks), **bar))
    values = np.stack([r[0] for r in results])
    retried = [x for r in results for x in r[1]]
    failed = [x for r in results for x in r[2]]
    filled = []
    if failed:
        if on_failure == "raise":
            head = ", ".join(f"(phi_G={f[0]:.6g}, T_2={f[1]:.6g} K, p_4={f[2]:.6g} Pa)"
                             for f in failed[:5])
            raise TableBuildError(
                f"HP equilibrium failed with every solver {tuple(solvers)} at {len(failed)} of "
                f"{values[..., 0].size} nodes, e.g. {head}; first error: {failed[0][3]}. "
                "Rebuild with on_failure='fill' (--on-failure fill) to fill them from their "
                "neighbours (recorded in the file)."
            )
        values = _fill(values, np.isnan(values[..., 0]))
        filled = [f[:3] for f in failed]
    duration = time.perf_counter() - t0
    gas = chemistry.make_phase()
    import cantera as ct

    provenance = {
        "species": list(gas.species_names),
        "cantera_version": ct.__version__,
        "air": "O2 0.21 + N2 0.79 by mole (O2 + 3.7619 N2)",
        "fuel": chemistry.FUEL,
        "reactants": "phi_G/5.5 C4H6 + O2 + 3.7619 N2 at (T_2, p_4), HP equilibrium",
        "solvers": list(solvers),
        "channels": list(CHANNELS),
        "built_at": started,
        "build_duration_s": round(duration, 3),
        "jobs": int(jobs),
        "nodes": int(values[..., 0].size),
        "failures": {
            "retried_count": len(retried),
            "retried": [list(r) for r in retried],
            "failed_count": len(failed),
            "fill_rule": ("mean of valid face neighbours, repeated (discrete harmonic fill)"
                          if filled else None),
            "filled": [list(f) for f in filled],
        },
    }
    table = Table(
        values=_as_jax(values.reshape(-1, len(CHANNELS))),
        spec=spec,
        f_stoich=chemistry.f_stoich(gas),
        provenance_json=json.dumps(provenance, sort_keys=True),
    )
    if certify_points > 0:
        from .certificate import TOLERANCE, certify, with_certificate

        cert = certify(table, points=certify_points, seed=certify_seed)
        table = with_certificate(table, cert, TOLERANCE if tolerance is None else tolerance)
    return table


def _as_jax(a):
    import jax.numpy as jnp

    return jnp.asarray(a)
