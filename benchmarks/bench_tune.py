"""What one tuning evaluation costs (docs/tuning.md §6): the forward batch of the objective and
its gradient in forward and reverse mode, side by side in one run, with their first (compiling)
calls.

    .venv/bin/python benchmarks/bench_tune.py [--cases 200] [--steps 1000] [--controller pi-raw]
        [--params kp,ki] [--repeats 5]

Prints one JSON object: the medians [s] of ``repeats`` warm calls of each (``value_s``: the
objective's forward batch; ``grad_MODE_s``), the first-call times, and the ratios gradient /
forward batch (the issue's goal: one gradient <= 4 forward batches).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spec", default="mc-alpha-eta")
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--controller", default="pi-raw")
    ap.add_argument("--params", default=None)
    ap.add_argument("--objective", default="iae=1,band=0.5,tail=1")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--modes", default="forward,reverse")
    a = ap.parse_args(argv)

    import jax

    from campaigns import specs as specmod
    from campaigns.studies import tuner as tune

    spec = specmod.load(a.spec, {"cases": a.cases, "steps": a.steps, "controller": a.controller})
    params = tune.parameters(a.controller, a.params.split(",") if a.params else None)
    t = time.perf_counter()
    prob = tune.Problem(spec, a.controller, params, tune.parse_objective(a.objective))
    out = {"cases": a.cases, "steps": a.steps, "controller": a.controller,
           "params": [p.name for p in params], "setup_s": time.perf_counter() - t,
           "device_count": jax.device_count()}

    def timed(f):
        t = time.perf_counter()
        jax.block_until_ready(f())
        first = time.perf_counter() - t
        runs = []
        for _ in range(a.repeats):
            t = time.perf_counter()
            jax.block_until_ready(f())
            runs.append(time.perf_counter() - t)
        return first, statistics.median(runs)

    out["value_first_s"], out["value_s"] = timed(lambda: prob.value(prob.z0))
    for mode in a.modes.split(","):
        prob.mode = mode
        first, med = timed(lambda: prob.value_and_grad(prob.z0, tune.CLIP))
        out[f"grad_{mode}_first_s"], out[f"grad_{mode}_s"] = first, med
        out[f"grad_{mode}_ratio"] = med / out["value_s"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
