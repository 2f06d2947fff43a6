"""Evidence for the ``dmac`` preset: convergence of DMAC variants on the paper's two Monte Carlo
campaigns (200 cases x 1000 steps each, the campaigns' own sampling), measured here.

    .venv/bin/python benchmarks/dmac_variants.py [--seeds 0 1] [--json]

Prints one row per variant: converged cases out of 200 for mc-alpha-eta and mc-altitude-thrust.
Convergence as the campaigns define it (1 % over the last 50 steps of every segment).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import jax
import numpy as np

from campaigns import sampling
from campaigns import specs as specmod
from campaigns.execution import engine
from campaigns.results import analysis
from sfrj import loop
from sfrj.control import dmac

BASE = dmac.Config()
VARIANTS = {
    "paper (dmac-paper)": BASE,
    "+ guard": replace(BASE, sign_guard=True),
    "+ centred bounds": replace(BASE, centred_bounds=True),
    "+ affine regressor": replace(BASE, affine=True),
    "+ guard + K_q0 = -1": replace(BASE, sign_guard=True, kq_init=-1.0),
    "+ guard + centred": replace(BASE, sign_guard=True, centred_bounds=True),
    "+ guard + K_q0 + centred": replace(BASE, sign_guard=True, kq_init=-1.0, centred_bounds=True),
    "+ guard + K_q0 + centred + anti-windup (dmac)": loop.PRESETS["dmac"],
    "dmac + affine": replace(loop.PRESETS["dmac"], affine=True),
    "dmac, delayed timing (Variant B)": replace(loop.PRESETS["dmac"], timing="delayed"),
    "pi (fixed gains)": loop.PRESETS["pi"],
}


def converged(name: str, seed: int, ccfg) -> tuple[int, int]:
    spec = specmod.load(name, {"seed": seed})
    cases = sampling.sample_cases(spec, range(spec["cases"]), engine.reachable_range)
    ci = engine.case_inputs(spec, cases)
    cfg = replace(engine.loop_config(spec, "dmac"), controller=ccfg)
    eq = engine.equilibrium_model(spec["equilibrium"])
    hist, _ = loop.simulate(ci, cfg, eq)
    thrust = np.asarray(hist.thrust)
    res = analysis.analyze_chunk(cases, thrust, np.asarray(hist.command),
                                 tol=spec["convergence"]["tol"],
                                 window=spec["convergence"]["window"])
    return int(res["converged"].sum()), len(res)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for label, ccfg in VARIANTS.items():
        row = {"variant": label}
        t0 = time.perf_counter()
        for seed in args.seeds:
            for camp in ("mc-alpha-eta", "mc-altitude-thrust"):
                k, n = converged(camp, seed, ccfg)
                row[f"{camp}@{seed}"] = f"{k}/{n}"
        row["s"] = round(time.perf_counter() - t0, 1)
        rows.append(row)
        print(" | ".join(str(v) for v in row.values()), flush=True)
        jax.clear_caches()
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
