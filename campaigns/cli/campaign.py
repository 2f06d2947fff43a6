"""``sfrj campaign list | run | resume`` (docs/contracts.md §2)."""

from __future__ import annotations

from ..runner import BACKENDS
from ..spec import CONTROLLERS, EQUILIBRIA, HISTORIES


def _list(args) -> int:
    from ..spec import builtin_names, load
    from ._output import emit_json

    rows = []
    for name in builtin_names():
        s = load(name)
        rows.append({"name": name, "cases": s["cases"], "steps": s["steps"],
                     "description": s["description"]})
    if args.json:
        emit_json({"campaigns": rows})
    else:
        width = max(len(r["name"]) for r in rows)
        for r in rows:
            print(f"{r['name']:<{width}}  {r['description']}")
    return 0


def _backend(args) -> str:
    from ..errors import BadInput

    if args.backend is None:
        return "dask" if args.scheduler else "local"
    if args.scheduler and args.backend != "dask":
        raise BadInput("--scheduler", args.scheduler, "only with --backend dask")
    return args.backend


def _finish(args, c, out_dir) -> int:
    from ._output import emit_json
    from .results import check_min_rate, print_summary

    s = c.summary()
    if args.json:
        emit_json({**s, "out": str(out_dir)})
    else:
        print_summary(s)
        print(f"results in {out_dir}")
    return check_min_rate(s, args.min_rate)


def _run(args) -> int:
    from pathlib import Path

    from ..api import load
    from ..runner import run_spec
    from ..spec import load as load_spec
    from ..spec import parse_set

    overrides = dict(parse_set(item) for item in args.set or [])
    for flag in ("cases", "seed", "controller", "chunk", "equilibrium", "histories"):
        value = getattr(args, flag)
        if value is not None:
            overrides[flag] = value
    spec = load_spec(args.spec, overrides)
    out = Path(args.out) if args.out else Path("results") / spec["name"]
    run_spec(spec, out, backend=_backend(args), jobs=args.jobs, scheduler=args.scheduler,
             progress=not args.no_progress)
    return _finish(args, load(out), out)


def _resume(args) -> int:
    from ..api import resume

    c = resume(args.dir, backend=_backend(args), jobs=args.jobs, scheduler=args.scheduler,
               progress=not args.no_progress)
    return _finish(args, c, args.dir)


def _positive_int(text: str) -> int:
    from ..errors import BadInput

    try:
        v = int(text)
    except ValueError:
        raise BadInput("--jobs", text, "an integer >= 1") from None
    if v < 1:
        raise BadInput("--jobs", text, "an integer >= 1")
    return v


def _min_rate(text: str) -> float:
    from ..errors import check_range

    return check_range("--min-rate", text, 0.0, 1.0)


def _exec_options(p) -> None:
    p.add_argument("--backend", choices=BACKENDS, default=None,
                   help="local (in-process; default), joblib (processes) or dask")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="dask scheduler address (default: a LocalCluster on 127.0.0.1)")
    p.add_argument("--jobs", type=_positive_int, default=None,
                   help="worker processes for joblib / the dask LocalCluster")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--min-rate", type=_min_rate, default=None,
                   help="exit 1 when the convergence rate is below this (0..1)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def _chunk(text: str):
    """``--chunk``: 'auto' or an integer (validated, with the field name, by the spec)."""
    try:
        return text if text == "auto" else int(text)
    except ValueError:
        return text


def register(sub) -> None:
    p = sub.add_parser("campaign", help="run Monte Carlo campaigns")
    cs = p.add_subparsers(dest="campaign_cmd", required=True)

    lst = cs.add_parser("list", help="the built-in campaigns")
    lst.add_argument("--json", action="store_true")
    lst.set_defaults(func=_list)

    r = cs.add_parser("run", help="run (or continue) a campaign into DIR")
    r.add_argument("spec", metavar="NAME|SPEC.toml", help="built-in name or TOML spec file")
    r.add_argument("--out", default=None, metavar="DIR",
                   help="results directory (default results/NAME); continued if it exists")
    r.add_argument("--cases", type=int, default=None, help="number of cases")
    r.add_argument("--seed", type=int, default=None, help="campaign seed")
    r.add_argument("--controller", choices=CONTROLLERS, default=None)
    r.add_argument("--chunk", type=_chunk, default=None,
                   help="cases per chunk, or 'auto' (from available memory; the default)")
    r.add_argument("--equilibrium", choices=EQUILIBRIA, default=None)
    r.add_argument("--histories", choices=HISTORIES, default=None,
                   help="keep per-step histories (all) or not (none)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec field: dotted key, TOML value "
                        "(e.g. --set steps=60 --set params.altitude_m=25000 "
                        "--set convergence.window=20)")
    _exec_options(r)
    r.set_defaults(func=_run)

    rs = cs.add_parser("resume", help="finish an interrupted campaign (missing chunks only)")
    rs.add_argument("dir", metavar="DIR")
    _exec_options(rs)
    rs.set_defaults(func=_resume)
