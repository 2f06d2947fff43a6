"""``sfrj tune SPEC --controller NAME --out DIR``: tune a controller's numeric options over a
campaign's draws by gradient or derivative-free search (campaigns/tune.py, docs/tuning.md)."""

from __future__ import annotations

import sys


def _list(text: str | None) -> list[str] | None:
    if text is None:
        return None
    return [x.strip() for x in text.split(",") if x.strip()]


def _bounds(items) -> dict:
    from ..core.errors import BadInput

    out = {}
    for item in items or []:
        name, _, rng = item.partition("=")
        lo, _, hi = rng.partition(":")
        try:
            out[name.strip()] = (float(lo), float(hi))
        except ValueError:
            raise BadInput("--bounds", item, "NAME=LO:HI with two numbers") from None
    return out


def _tune(args) -> int:
    from pathlib import Path

    from ..core.errors import BadInput, counted
    from ..specs import load as load_spec
    from ..specs import parse_set
    from ..studies.tuner import check_out, tune
    from ._output import emit_json

    check_out(Path(args.out), args.overwrite)  # before the controller's check and any work
    overrides = dict(parse_set(item) for item in args.set or [])
    from .campaign import load_controller_flag

    controller = load_controller_flag(args.controller, overrides)
    overrides["controller"] = controller
    if args.cases is not None:
        overrides["cases"] = args.cases
    if args.seed is not None:
        overrides["seed"] = args.seed
    spec = load_spec(args.spec, overrides)
    bounds = _bounds(args.bounds)
    params = _list(args.params)
    for flag, v in (("--lr", args.lr), ("--clip", args.clip)):
        if v is not None and "gradient" not in (_list(args.method) or []):
            raise BadInput(flag, v, "only with --method gradient")
    if args.lr is not None and not args.lr > 0:
        raise BadInput("--lr", args.lr, "a number > 0")
    if args.clip is not None and not args.clip >= 0:
        raise BadInput("--clip", args.clip, "a number >= 0 (0: the exact gradient)")
    s = tune(spec, controller, params=params, bounds=bounds, objective=args.objective,
             methods=tuple(_list(args.method) or ()), iterations=args.iterations,
             holdout_seed=args.holdout_seed, holdout_cases=args.holdout_cases,
             lr=0.05 if args.lr is None else args.lr,
             clip=args.clip, out=args.out, budget_s=args.budget_s, overwrite=args.overwrite,
             progress=None if args.json else (lambda m: print(m, flush=True)))
    if args.json:
        emit_json({**s, "out": str(args.out)})
        return 0
    h = s["holdout"]
    print(f"held-out draws (seed {h['seed']}, {counted(h['cases'], 'case')}): rate over feasible, "
          "median settle step, median relative IAE [s], objective")
    rows = [("initial", s["initial"], h["initial"])]
    rows += [(m, r["values"], r["holdout"]) for m, r in s["methods"].items()]
    for name, vals, t in rows:
        ci = t["rate_ci95"] or [float("nan")] * 2
        v = ", ".join(f"{k} = {x:.6g}" for k, x in vals.items())
        print(f"  {name:<9} {t['rate']:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]  "
              f"{t['settle_step_median']:>6g}  {t['iae_rel_s_median']:.4g}  "
              f"{t['objective']:.6g}   {v}")
    print(f"controller files, history.parquet, summary.json and tune.png in {args.out}")
    sys.stdout.flush()
    return 0


def _interrupted(args) -> str:
    """An interrupted ``sfrj tune``: it writes its files at the end, so nothing new is in OUT."""
    return (f"interrupted: nothing written to {args.out} (sfrj tune writes its files when every "
            "method has finished); run the command again")


#: the objective's terms, for the help (campaigns.studies.tuner.TERMS, which imports JAX;
#: tests/test_newcomer.py checks they agree)
TERMS = ("iae", "band", "limit", "tail")


def register(sub) -> None:
    from .campaign import ControllerChoices

    p = sub.add_parser("tune", help="tune a controller over a campaign's draws (gradient, "
                                    "CMA-ES, TPE)")
    p.add_argument("spec", metavar="NAME|SPEC.toml", help="built-in name or TOML spec file: its "
                   "cases and seed are the training draws")
    p.add_argument("--controller", choices=ControllerChoices(), required=True, metavar="NAME",
                   action="append",
                   help="controller preset (%(choices)s), an entry point, module:NAME or a "
                        "controller file FILE.toml; repeatable: --controller module:NAME "
                        "--controller FILE.toml loads the file's own base first")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="results folder: METHOD.toml, history.parquet, summary.json, tune.png; "
                        "a new or empty one, unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="tune into an --out that holds files: sfrj tune's files of an earlier "
                        "run there are replaced (removed first, so none stays stale)")
    p.add_argument("--params", default=None, metavar="A,B",
                   help="the parameters to tune (default: the controller's tunable config "
                        "fields; docs/tuning.md §2)")
    p.add_argument("--bounds", action="append", default=None, metavar="NAME=LO:HI",
                   help="a parameter's box instead of its declared one")
    p.add_argument("--objective", default=None, metavar="TERM=W,...",
                   help="weights of the terms " + ", ".join(TERMS) + " (default iae=1; "
                        "docs/tuning.md §3)")
    p.add_argument("--method", default="gradient", metavar="M,...",
                   help="gradient (optax Adam), cmaes, tpe (Optuna); several: compared")
    p.add_argument("--iterations", type=int, default=50,
                   help="gradient steps and Optuna trials per method (default 50)")
    p.add_argument("--budget-s", type=float, default=None, metavar="S",
                   help="each method's wall-time budget in seconds (stops at this or "
                        "--iterations, whichever first): methods compared at equal wall time")
    p.add_argument("--lr", type=float, default=None,
                   help="the gradient method's Adam step in unit coordinates (default 0.05)")
    p.add_argument("--clip", type=float, default=None,
                   help="the gradient method's per-case clipping, times the median case's "
                        "gradient norm (default 10 in forward mode, up to 4 parameters; 0: the "
                        "exact gradient, the only one of reverse mode; docs/tuning.md §5)")
    p.add_argument("--cases", type=int, default=None, help="training draws (the spec's cases)")
    p.add_argument("--seed", type=int, default=None, help="training seed (the spec's seed)")
    p.add_argument("--holdout-seed", type=int, default=None,
                   help="seed of the held-out draws (default: training seed + 1)")
    p.add_argument("--holdout-cases", type=int, default=None,
                   help="held-out draws (default: as many as the training draws)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec field (as in campaign run)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_tune, interrupted=_interrupted)
