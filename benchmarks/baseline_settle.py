"""Settle steps of the PI baselines across the flight envelope (docs/controller.md §12).

    PYTHONPATH=. .venv/bin/python benchmarks/baseline_settle.py [--controllers pi pi-raw ...]
        [--fractions 0.4 0.7]

12 cases: altitudes 23, 27.3, 31.7, 36 km x Mach 2.6, 3.2, 3.8, nominal alpha and eta_c, the
command at 40 % of each case's reachable range (campaigns.execution.engine.reachable_range over the run's
burn), 400 steps, via sfrj.loop directly. Prints, per controller, each case's settle step (the
first step from which |F - r| <= 1 % r to the end; -1: not settled) and whether it converged (the
campaigns' rule: the band over the last 50 steps). ``--fractions f1 f2 ...``: a staircase of
equal segments at those fractions instead, the settle step of the last segment counted from its
start.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from campaigns.execution import engine
from campaigns.results import analysis
from sfrj import loop
from surrogate import default_table

STEPS = 400
ALTITUDES_KM = (23.0, 27.33, 31.67, 36.0)
MACHS = (2.6, 3.2, 3.8)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="+",
                    default=["pi", "pi-raw", "pi-normalized", "pi-scheduled", "dmac"])
    ap.add_argument("--fractions", nargs="+", type=float, default=[0.4])
    args = ap.parse_args(argv)
    eq = default_table()
    h, m = (a.ravel() for a in np.meshgrid(np.array(ALTITUDES_KM) * 1e3, MACHS, indexing="ij"))
    F_lo, F_hi = engine.reachable_range(h, mach=m, equilibrium=eq, duration_s=STEPS * 0.05)
    nseg = len(args.fractions)
    seg = [STEPS // nseg] * nseg
    seg[-1] += STEPS - sum(seg)
    frac = np.repeat(args.fractions, seg)
    cmd = F_lo[:, None] + frac[None, :] * (F_hi - F_lo)[:, None]
    cases = loop.make_cases(command=cmd, altitude=h, mach=m)
    print("case  " + "  ".join(f"{x / 1e3:4.1f}km/M{y:.1f}" for x, y in zip(h, m, strict=True)))
    for name in args.controllers:
        t0 = time.perf_counter()
        hist, _ = loop.simulate(cases, loop.LoopConfig(n_steps=STEPS).with_controller(name), eq)
        th = np.asarray(hist.thrust)
        res = [analysis.analyze_case(th[i], cmd[i], seg, tol=0.01, window=50)
               for i in range(h.size)]
        settle = [r["segment_settle_steps"][-1] for r in res]
        conv = sum(r["converged"] for r in res)
        ok = [s for s, r in zip(settle, res, strict=True) if r["converged"]]
        med = f"{np.median(ok):.1f}" if ok else "-"
        print(f"{name:14s} settle {settle}  converged {conv}/{h.size}  median {med}  "
              f"range {min(ok) if ok else '-'}-{max(ok) if ok else '-'}  "
              f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
