"""``sfrj reliability SPEC --out DIR``: a controller's failure probability, P(margin > 0) over the
spec's random inputs, by subset simulation or cross-entropy importance sampling on the batched
engine (campaigns/studies/reliability.py, docs/contracts.md §8)."""

from __future__ import annotations

import json
import sys


def _reliability(args) -> int:
    from ..core.errors import counted
    from ..specs import parse_set
    from ..studies.reliability import check_options, run_reliability
    from ._output import emit_json

    check_options(args.method, args.n, args.p0, args.max_levels, args.seed)
    overrides = dict(parse_set(item) for item in args.set or [])
    if args.controller is not None:
        from .campaign import load_controller_flag

        overrides["controller"] = load_controller_flag(args.controller)
    s = run_reliability(args.spec, args.out, method=args.method, n=args.n, p0=args.p0,
                        max_levels=args.max_levels, seed=args.seed,
                        feasible_only=not args.count_infeasible, overrides=overrides,
                        progress=not args.no_progress and not args.json)
    if args.json:
        emit_json({**s, "out": str(args.out)})
        return 0
    rel = "<=" if s["bound"] else "="
    cov = "" if s["cov"] is None else f", CoV {s['cov']:.2f}"
    print(f"{s['spec_name']} / {s['controller']}: P_f {rel} {s['pf']:.4g}{cov} "
          f"({'95 % upper bound, no failure found' if s['bound'] else s['options']['method']}); "
          f"{counted(s['n_cases'], 'case')} in {counted(s['batches'], 'batch', 'batches')}, "
          f"{counted(s['n_levels'], 'level')}, "
          f"{s['wall_s']:.0f} s")
    point = ", ".join(f"{k} = {v:.6g}" for k, v in s["design_point"].items())
    kind = "most probable failure point" if s["design_point_margin"] is not None and \
        s["design_point_margin"] > 0 else "largest margin found"
    print(f"design point ({kind}, beta = {s['design_point_beta']:.3f}): {point}")
    print(f"results in {args.out}")
    sys.stdout.flush()
    return 0


def _interrupted(args) -> str:
    """An interrupted ``sfrj reliability``: the batch campaigns finished in OUT/calls stay, and
    the same command on the same --out recomputes the same batches and resumes there."""
    from pathlib import Path

    calls = Path(args.out) / "calls"
    done = 0
    for d in sorted(calls.glob("[0-9]*")) if calls.is_dir() else []:
        try:
            done += bool(json.loads((d / "manifest.json").read_text()).get("complete"))
        except (OSError, ValueError):
            pass
    return (f"interrupted after {done} finished batch campaign{'' if done == 1 else 's'} in "
            f"{calls}; run the same command with --out {args.out} again to resume")


def register(sub) -> None:
    from .campaign import ControllerChoices

    p = sub.add_parser("reliability",
                       help="failure probability P(margin > 0) by subset simulation")
    p.add_argument("spec", metavar="NAME|SPEC.toml", help="built-in name or TOML spec file")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="results directory (continued if it holds this very run)")
    p.add_argument("--method", default="subset",
                   help="subset (subset simulation, the default) or importance (cross-entropy "
                        "importance sampling: one failure region)")
    p.add_argument("--n", type=int, default=2000, help="points per level (default 2000)")
    p.add_argument("--p0", type=float, default=0.1,
                   help="conditional probability per level (default 0.1)")
    p.add_argument("--max-levels", type=int, default=8,
                   help="levels at most (default 8: down to ~1e-8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", choices=ControllerChoices(), default=None, metavar="NAME",
                   action="append",
                   help="controller preset (%(choices)s), an entry point, module:NAME or a "
                        "controller file FILE.toml; repeatable: --controller module:NAME "
                        "--controller FILE.toml loads the file's own base first")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec field (as in campaign run)")
    p.add_argument("--count-infeasible", action="store_true",
                   help="count a case whose command is unreachable as a failure (default: the "
                        "failure of a reachable command only)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_reliability, interrupted=_interrupted)
