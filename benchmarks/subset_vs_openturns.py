"""Subset simulation: campaigns.studies.reliability against OpenTURNS' ``SubsetSampling`` on the linear
limit state with a known answer (why the project runs its own; campaigns/studies/reliability.py). Not
part of the test suite; OpenTURNS is not a dependency (``pip install openturns`` to run its
half).

For each implementation, ``--runs`` seeded runs at P_f = Phi(-beta) in ``--d`` dimensions with
``--n`` points per level and p0 = 0.1: the mean estimate, its empirical CoV (the scatter over
the runs) against the median CoV each run reports, and the evaluations per run.

Usage::

    python benchmarks/subset_vs_openturns.py [--beta 4.753] [--d 2] [--n 2000] [--runs 40]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from scipy.stats import norm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def ours(beta, d, n, runs):
    from campaigns.studies.reliability import subset_simulation

    g = lambda u: u.sum(axis=1) / math.sqrt(d) - beta  # noqa: E731
    res = [subset_simulation(g, d, n=n, p0=0.1, max_levels=12, seed=s) for s in range(runs)]
    return [r.pf for r in res], [r.cov for r in res], [r.n_evaluations for r in res]


def openturns(beta, d, n, runs):
    import openturns as ot

    def g(x):
        x = np.asarray(x)
        return (beta - x.sum(axis=1) / math.sqrt(d))[:, None]   # failure: g <= 0

    f = ot.PythonFunction(d, 1, func_sample=g)
    event = ot.ThresholdEvent(ot.CompositeRandomVector(f, ot.RandomVector(ot.Normal(d))),
                              ot.LessOrEqual(), 0.0)
    pf, cov, evals = [], [], []
    for s in range(runs):
        ot.RandomGenerator.SetSeed(s)
        algo = ot.SubsetSampling(event)
        algo.setMaximumOuterSampling(1)
        algo.setBlockSize(n)                # one batch of n points per level
        algo.setConditionalProbability(0.1)
        algo.run()
        r = algo.getResult()
        pf.append(r.getProbabilityEstimate())
        cov.append(r.getCoefficientOfVariation())
        evals.append(n * algo.getStepsNumber())
    return pf, cov, evals


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beta", type=float, default=float(norm.isf(1e-6)))
    ap.add_argument("--d", type=int, default=2)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--runs", type=int, default=40)
    a = ap.parse_args(argv)
    exact = float(norm.cdf(-a.beta))
    print(f"linear limit state, beta {a.beta:.4f} (P_f {exact:.4g}), d {a.d}, n {a.n}, "
          f"{a.runs} runs")
    print(f"{'implementation':<26} {'mean P_f':>10} {'bias':>7} {'emp. CoV':>9} "
          f"{'reported':>9} {'evals':>7}")
    for name, fn in (("campaigns.studies.reliability", ours), ("openturns SubsetSampling", openturns)):
        try:
            pf, cov, ev = fn(a.beta, a.d, a.n, a.runs)
        except ImportError:
            print(f"{name:<26} (not installed)")
            continue
        pf = np.asarray(pf)
        print(f"{name:<26} {pf.mean():10.4g} {pf.mean() / exact - 1:+7.2f} "
              f"{pf.std(ddof=1) / pf.mean():9.2f} {np.median(cov):9.2f} "
              f"{int(np.median(ev)):7d}")


if __name__ == "__main__":
    main()
