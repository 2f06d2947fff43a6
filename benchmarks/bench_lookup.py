"""Table lookup: cost per point and accuracy, chosen interpolation vs the rejected one.

Both run on the same nodes (the shipped table's): ``cubic-phi`` (Catmull-Rom in phi_G, linear
in T_2 and log p_4; 16 stencil nodes) as shipped, and plain multilinear (8 nodes) on the same
nodes without the phi_G ghost layer. Cost: a batch of 1e5 random in-domain queries under
``jax.jit``, median of 5 timed calls after compilation. Accuracy: the certificate (held-out
points vs direct Cantera).

Run: ``.venv/bin/python benchmarks/bench_lookup.py [--points N] [--batch N]``; prints a table
and, as the last line, one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import surrogate
from surrogate.certificate import certify, sample_points


def linear_twin(table):
    """The multilinear table on the same nodes (the phi_G ghost layer dropped)."""
    spec = dataclasses.replace(table.spec, method="linear")
    g = table.spec.ghosts[0]
    v = table.grid_values()
    v = v[g:v.shape[0] - g]
    assert v.shape[:3] == spec.shape
    return dataclasses.replace(table, values=jnp.asarray(v.reshape(-1, 4)), spec=spec)


def time_lookup(table, q, repeats=5):
    f = jax.jit(lambda t, a, b, c: t.lookup(a, b, c))
    jax.block_until_ready(f(table, *q))
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(table, *q))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) / q[0].shape[0]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=100_000)
    ap.add_argument("--points", type=int, default=400, help="certificate points")
    args = ap.parse_args(argv)
    cubic = surrogate.default_table()
    linear = linear_twin(cubic)
    q = [jnp.asarray(c) for c in sample_points(cubic.spec, args.batch, seed=99).T]
    rows = {}
    for name, tab in (("cubic-phi (chosen)", cubic), ("linear (rejected)", linear)):
        # interleave timing rounds so machine-load drift hits both alike
        rows[name] = {"method": tab.spec.method, "nodes": int(np.prod(tab.spec.shape))}
    for _ in range(3):
        for name, tab in (("cubic-phi (chosen)", cubic), ("linear (rejected)", linear)):
            s = time_lookup(tab, q)
            rows[name]["us_per_point"] = min(rows[name].get("us_per_point", 1e9), s * 1e6)
    for name, tab in (("cubic-phi (chosen)", cubic), ("linear (rejected)", linear)):
        c = certify(tab, points=args.points, seed=4242)
        rows[name].update(T_eq_max_rel=c["T_eq"]["max_rel"], gamma_max_rel=c["gamma"]["max_rel"],
                          R_max_rel=c["R"]["max_rel"], X_CO_max_rel=c["X_CO"]["max_rel"],
                          X_CO_max_abs=c["X_CO"]["max_abs"])
    hdr = (f"{'method':20s} {'nodes':>7s} {'us/pt':>7s} {'T_eq':>9s} {'gamma':>9s} {'R':>9s} "
           f"{'X_CO rel':>9s} {'X_CO abs':>9s}")
    print(f"lookup, batch {args.batch} under jit (best of 3 medians of 5), {jax.devices()[0]}; "
          f"max errors on {args.points} held-out points vs Cantera")
    print(hdr)
    for name, r in rows.items():
        print(f"{name:20s} {r['nodes']:7d} {r['us_per_point']:7.3f} {r['T_eq_max_rel']:9.2e} "
              f"{r['gamma_max_rel']:9.2e} {r['R_max_rel']:9.2e} {r['X_CO_max_rel']:9.2e} "
              f"{r['X_CO_max_abs']:9.2e}")
    print(json.dumps({"batch": args.batch, "results": rows}))


if __name__ == "__main__":
    main()
