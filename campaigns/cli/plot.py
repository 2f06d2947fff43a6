"""``sfrj plot DIR [--out FILE.png]``: the figures that fit the campaign (docs/contracts.md §4)."""

from __future__ import annotations

from pathlib import Path


def _plot(args) -> int:
    from ..api import load
    from ..core.errors import BadInput
    from ..results.figures import KINDS, kinds_for, render
    from ._output import emit_json

    c = load(args.dir)
    kinds = kinds_for(c) if args.kind == "auto" else [args.kind]
    if args.case is not None and "history" not in kinds:
        raise BadInput("--case", args.case, "only with --kind history (or auto where the "
                       f"campaign's figures include it; here: {', '.join(kinds)})")
    if args.out:
        out = Path(args.out)
        if out.suffix.lower() != ".png":
            raise BadInput("--out", args.out, "a .png file name")
        paths = [out] + [out.with_name(f"{out.stem}-{k}{out.suffix}") for k in kinds[1:]]
    else:
        paths = [c.root / "figures" / f"{k}.png" for k in kinds]
    assert set(kinds) <= set(KINDS)
    written = [str(render(c, k, p, case_id=args.case, by=args.by))
               for k, p in zip(kinds, paths, strict=True)]
    if args.json:
        emit_json({"campaign": c.name, "figures": written, "kinds": kinds})
    else:
        for w in written:
            print(w)
    return 0


def register(sub) -> None:
    p = sub.add_parser("plot", help="the figures that fit a campaign")
    p.add_argument("dir", metavar="DIR", help="campaign results directory")
    p.add_argument("--out", default=None, metavar="FILE.png",
                   help="output file (more figures get -KIND suffixes); "
                        "default DIR/figures/KIND.png")
    p.add_argument("--kind", default="auto",
                   choices=("auto", "history", "sensitivity", "scatter", "histories",
                            "convergence", "heatmap", "ecdf", "tornado"),
                   help="which figure (default: what fits the campaign)")
    p.add_argument("--case", type=int, default=None,
                   help="case id for the history figure (default: the first)")
    p.add_argument("--by", default=None, metavar="COL[,COL...]",
                   help="heatmap: the two grid axes to map (others pooled); ecdf: the case "
                        "columns whose groups get one line each (default controller)")
    p.add_argument("--json", action="store_true", help="print {figures: [...]} as JSON")
    p.set_defaults(func=_plot)
