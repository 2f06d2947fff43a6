"""Where gradients pay (issue 23 item 2, docs/tuning.md §7): the 32-number gain schedule
``pi-table`` (kp, ki on 4 altitudes x 4 Mach numbers) tuned over the schedule ensemble
(``examples/schedule-ensemble.toml``: climbs, descents, Mach ramps, a lagged and delayed
actuator) by JAX gradients (reverse mode, optax Adam) and by CMA-ES at the same wall-time
budget, against

- ``pi-scheduled`` (the analytic schedule: lp / s(h, M), li / s(h, M) from the plant's slope);
- ``pi-table`` untuned (``pi-scheduled``'s gains at its knots);
- the design-point approach of the industrial tools (MATLAB ``systune`` with ``tunableSurface``:
  the table tuned on the plant linearised at the knots only, with the nominal actuator;
  :func:`sfrj.control.tuning.design_point_table`), then evaluated on the ensemble;
- ``dmac-incr-lag`` (the incremental DMAC that carries an actuator delay).

Every number is on the held-out draws (seed + 1) by the campaign engine and its analysis, and
the objective (the mean smoothed relative IAE, docs/tuning.md §3) on the same draws.

    .venv/bin/python benchmarks/schedule_tuning.py --out DIR [--budget-s 300] [--cases 200]

Each method runs twice at the same budget, at its default step and a smaller one (Adam's lr
0.05 and 0.02, CMA-ES's sigma0 0.2 and 0.05 of the unit box). Writes DIR/tune/ (``sfrj tune``'s
files for the defaults: gradient.toml, cmaes.toml, history.parquet, summary.json, tune.png),
DIR/gradient-lr0.02.toml, DIR/cmaes-sigma00.05.toml, DIR/design-point.toml and
DIR/comparison.json, and prints the table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SPEC = ROOT / "examples" / "schedule-ensemble.toml"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--budget-s", type=float, default=300.0)
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--tau-a-s", type=float, default=0.1, help="the design points' actuator lag "
                    "(the ensemble's mean)")
    ap.add_argument("--no-dmac", action="store_true", help="leave dmac-incr-lag out")
    ap.add_argument("--sigma0-small", type=float, default=0.05,
                    help="a second CMA-ES run's step in the unit box (the first: 0.2)")
    ap.add_argument("--lr-small", type=float, default=0.02,
                    help="a second gradient run's Adam step in the unit box (the first: 0.05)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)

    import numpy as np

    from campaigns.api import resolve
    from campaigns.execution import engine
    from campaigns.specs.fields import spec_hash
    from campaigns.studies import tuner as T
    from sfrj.control import baselines
    from sfrj.control.tuning import design_point_table

    spec = dict(resolve(str(SPEC)), cases=a.cases)
    held = dict(spec, seed=int(spec["seed"]) + 1)
    weights = dict(T.DEFAULT_OBJECTIVE)

    # 1. the design-point table: linear models at the knots, the nominal actuator
    t = time.perf_counter()
    delay = int(spec["effects"]["actuator_delay_steps"])
    dp = design_point_table(engine.spec_equilibrium(spec), a.tau_a_s, delay,
                            float(spec["dt_s"]), baselines.TABLE_ALTITUDES_M,
                            baselines.TABLE_MACHS)
    t_dp = time.perf_counter() - t
    plist = T.parameters("pi-table")
    dp_values = {p.name: dp[p.name] for p in plist}
    dp_file = out / "design-point.toml"
    dp_file.write_text(T.controller_file_text("pi-table", dp_values, plist, {
        "spec": spec["name"], "spec_hash": spec_hash(spec), "method": "design-point",
        "tau_a_s": a.tau_a_s, "actuator_delay_steps": delay,
        "loop_gains": list(dp["loop_gains"][0][0])}))

    # 2. gradient and CMA-ES at the same wall-time budget (iterations: only a cap)
    summary = T.tune(spec, "pi-table", methods=("gradient", "cmaes"), iterations=100_000,
                     budget_s=a.budget_s, out=out / "tune",
                     progress=lambda m: print(m, flush=True))

    # 3. every controller on the held-out draws: engine metrics and the objective
    def row(name, values=None, params=()):
        m = T.evaluate(held, name, values, params)
        m.pop("table")
        base = "pi-table" if params else name
        prob = T.Problem(held, base, list(params), weights)
        z = np.array([p.to_unit(values[p.name]) for p in params]) if params else np.zeros(0)
        m["objective"] = float(prob.value(z)[0])
        return m

    rows = {"pi-scheduled": row("pi-scheduled"),
            "pi-table (untuned)": row("pi-table"),
            "design-point table": row("pi-table", dp_values, plist)}
    for method, res in summary["methods"].items():
        r = dict(res["holdout"])
        r["train_objective"] = res["train_objective"]
        r["evaluations"], r["wall_s"] = res["evaluations"], res["wall_s"]
        rows[f"pi-table, {method}"] = r
    # each method's step size, a second setting at the same budget: Adam's lr (default 0.05 of
    # the unit box) and CMA-ES's sigma0 (default 0.2)
    train = T.Problem(spec, "pi-table", plist, weights)
    float(train.value_and_grad(train.z0)[0])  # compiled before the clock, as in tune()
    for method, label, run in (
            ("gradient", f"lr={a.lr_small:g}",
             lambda: T.run_gradient(train, 100_000, a.lr_small, budget_s=a.budget_s)),
            ("cmaes", f"sigma0={a.sigma0_small:g}",
             lambda: T.run_cmaes(train, 100_000, sigma0=a.sigma0_small, budget_s=a.budget_s))):
        t = time.perf_counter()
        best, hist = run()
        wall = time.perf_counter() - t
        vals = train.values(best)
        r = row("pi-table", vals, plist)
        r["train_objective"] = float(train.value(best)[0])
        r["evaluations"], r["wall_s"] = len(hist), wall
        rows[f"pi-table, {method} {label}"] = r
        print(f"{method} {label}: objective -> {r['train_objective']:.6g} in {len(hist)} "
              f"evaluations, {wall:.1f} s", flush=True)
        (out / f"{method}-{label.replace('=', '')}.toml").write_text(T.controller_file_text(
            "pi-table", vals, plist, {"spec": spec["name"], "spec_hash": spec_hash(spec),
                                      "method": method, "setting": label,
                                      "budget_s": a.budget_s}))
    if not a.no_dmac:
        t = time.perf_counter()
        rows["dmac-incr-lag"] = row("dmac-incr-lag")
        rows["dmac-incr-lag"]["wall_s"] = time.perf_counter() - t
    result = {"spec": spec["name"], "cases": a.cases, "holdout_seed": held["seed"],
              "budget_s": a.budget_s, "design_point": {"tau_a_s": a.tau_a_s, "delay": delay,
                                                       "loop_gains": dp["loop_gains"][0][0],
                                                       "seconds": t_dp},
              "timing_s": summary["timing_s"], "rows": rows}
    (out / "comparison.json").write_text(json.dumps(result, indent=1, default=float))
    print(f"held-out draws (seed {held['seed']}, {a.cases}): rate over feasible [95 % Wilson], "
          "median settle step, median segment settle step, median relative IAE [s], objective")
    for name, r in rows.items():
        ci = r["rate_ci95"] or [float("nan")] * 2
        extra = (f"  ({r['evaluations']} evaluations, {r['wall_s']:.0f} s)"
                 if "evaluations" in r else "")
        print(f"  {name:<22} {r['rate']:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]  "
              f"{r['settle_step_median']:>6g}  {r['segment_settle_step_median']:>5g}  "
              f"{r['iae_rel_s_median']:.4f}  "
              f"{r['objective']:.5f}{extra}")


if __name__ == "__main__":
    main()
