"""``sfrj report DIR [--out FILE.html]``: one self-contained HTML report of a campaign
(docs/contracts.md §2)."""

from __future__ import annotations


def _report(args) -> int:
    from ..api import load
    from ..core.errors import BadInput
    from ..results.report import write_report
    from ._output import emit_json

    if args.out is not None and not args.out.lower().endswith((".html", ".htm")):
        raise BadInput("--out", args.out, "an .html file name")
    c = load(args.dir)
    path, info = write_report(c, args.out)
    if args.json:
        emit_json({"campaign": c.name, "report": str(path), **info})
    else:
        print(path)
    return 0


def register(sub) -> None:
    p = sub.add_parser("report", help="one self-contained HTML report of a campaign")
    p.add_argument("dir", metavar="DIR", help="campaign results directory")
    p.add_argument("--out", default=None, metavar="FILE.html",
                   help="output file (default DIR/report.html)")
    p.add_argument("--json", action="store_true",
                   help="print {campaign, report, figures, skipped} as JSON")
    p.set_defaults(func=_report)
