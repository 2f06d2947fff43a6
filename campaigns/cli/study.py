"""``sfrj study adaptation --out DIR``: the adaptation study (campaigns/studies/adaptation.py,
docs/studies.md §8)."""

from __future__ import annotations

import sys


def _list(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def _adaptation(args) -> int:
    import time

    from ..core.errors import BadInput
    from ..studies.adaptation import DEFAULT_CONTROLLERS, run_study
    from ._output import emit_json

    for field, v, lo in (("--draws", args.draws, 1), ("--steps", args.steps, 60)):
        if v < lo:
            raise BadInput(field, v, f"an integer >= {lo}")
    if args.jobs is not None and args.backend == "local":
        raise BadInput("--jobs", args.jobs, "only with --backend joblib or dask (local runs "
                       "in this process)")
    from .campaign import load_controller_flag

    names = []
    for c in _list(args.controllers or ""):
        # a user controller (docs/own-controller.md) or a controller file without [params]
        # (docs/tuning.md §4) named here
        names.append(load_controller_flag(c) if ":" in c or c.endswith(".toml") else c)
    t0 = time.perf_counter()
    s = run_study(args.out, controllers=names or DEFAULT_CONTROLLERS,
                  effects=_list(args.effects) if args.effects else None, draws=args.draws,
                  steps=args.steps, seed=args.seed, backend=args.backend, jobs=args.jobs,
                  progress=not args.no_progress, pi_family=not args.no_pi_family)
    s["wall_s"] = time.perf_counter() - t0
    if args.json:
        emit_json({k: v for k, v in s.items() if k != "effects"}
                  | {"holds_up_to": {e: v["holds_up_to"] for e, v in s["effects"].items()
                                     if "holds_up_to" in v},
                     "not_reached": {e: v["not_reached"] for e, v in s["effects"].items()
                                     if "not_reached" in v}})
        return 0
    print(f"adaptation study: {args.draws} draws x {args.steps} steps, controllers "
          f"{', '.join(s['controllers'])}; {s['wall_s']:.0f} s; results in {args.out}")
    print(f"largest magnitude with rate >= {s['threshold_rate']:.0%} (walking up; '-' = fails "
          "at the first value):")
    ctrls = s["controllers"]
    width = {c: max(14, len(c) + 2) for c in ctrls}  # a user controller's long name too
    print(f"  {'effect':<22}" + "".join(f"{c:>{width[c]}}" for c in ctrls))
    for e, v in s["effects"].items():
        if "not_reached" in v:  # the effect reaches none of these controllers: not run
            print(f"  {e:<22}  not run: {v['not_reached']}")
            continue
        cells = ["-" if v["holds_up_to"][c] is None else f"{v['holds_up_to'][c]:g}"
                 for c in ctrls]
        row = "".join(f"{x:>{width[c]}}" for c, x in zip(ctrls, cells, strict=True))
        print(f"  {e:<22}{row}" + (f"  [{v['unit']}]" if v["unit"] else ""))
    sys.stdout.flush()
    return 0


def _mechanisms(args) -> int:
    import time

    from ..core.errors import BadInput
    from ..studies.mechanisms import run_mechanisms
    from ._output import emit_json

    for field, v, lo in (("--draws", args.draws, 1), ("--steps", args.steps, 60)):
        if v < lo:
            raise BadInput(field, v, f"an integer >= {lo}")
    t0 = time.perf_counter()
    s = run_mechanisms(args.out, effects=_list(args.effects) if args.effects else None,
                       draws=args.draws, steps=args.steps, seed=args.seed,
                       progress=not args.no_progress)
    s["wall_s"] = time.perf_counter() - t0
    if args.json:
        emit_json(s)
        return 0
    print(f"mechanisms: {args.draws} draws x {args.steps} steps; {s['wall_s']:.0f} s; figures in "
          f"{args.out}/figures")
    for e, v in s["effects"].items():
        res = ", ".join(f"{c} {'ok' if o['converged'] else 'failed'}"
                        for c, o in v["outcome"].items())
        print(f"  {e:<22} draw {v['draw']}: {res}")
    sys.stdout.flush()
    return 0


def _interrupted(args) -> str:
    """An interrupted study: each effect's campaign in OUT is a campaign (its chunks written
    stay), and the same command on the same --out continues them."""
    return (f"interrupted: the campaigns' chunks written in {args.out} stay; run the same "
            f"command with --out {args.out} again to continue")


def register(sub) -> None:
    p = sub.add_parser("study", help="multi-campaign studies (the adaptation study)")
    st = p.add_subparsers(dest="study_cmd", required=True)
    a = st.add_parser("adaptation", help="each plant effect's magnitude x every controller")
    a.add_argument("--out", required=True, metavar="DIR", help="results directory")
    a.add_argument("--draws", type=int, default=200, help="(alpha, eta_c) draws per cell")
    a.add_argument("--steps", type=int, default=1000, help="controller steps per case")
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--controllers", default=None,
                   help="comma-separated presets (default: campaigns.studies.adaptation.DEFAULT_CONTROLLERS)")
    a.add_argument("--effects", default=None,
                   help="comma-separated effects (default all: campaigns.studies.adaptation.EFFECTS)")
    a.add_argument("--backend", default="local", choices=("local", "joblib", "dask"))
    a.add_argument("--jobs", type=int, default=None)
    a.add_argument("--no-pi-family", action="store_true",
                   help="skip the PI family (pi-raw x gain_scale) and the trade-off plane")
    a.add_argument("--no-progress", action="store_true")
    a.add_argument("--json", action="store_true")
    a.set_defaults(func=_adaptation, interrupted=_interrupted)
    m = st.add_parser("mechanisms", help="history plots of the study's mechanisms, one per effect")
    m.add_argument("--out", required=True, metavar="DIR", help="results directory")
    m.add_argument("--draws", type=int, default=8,
                   help="the study's first draws to rerun with histories")
    m.add_argument("--steps", type=int, default=1000, help="controller steps per case")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--effects", default=None,
                   help="comma-separated effects (default all: campaigns.studies.mechanisms.MECHANISMS)")
    m.add_argument("--no-progress", action="store_true")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=_mechanisms, interrupted=_interrupted)
