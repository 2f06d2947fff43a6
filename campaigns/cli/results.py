"""``sfrj results summary | query | sql``: read a campaign's results (docs/contracts.md §2, §5)."""

from __future__ import annotations

import sys


def _fmt(x, spec=".3f"):
    return "n/a" if x is None else format(x, spec)


def print_summary(s: dict, out=None) -> None:
    """Human-readable summary lines (stdout)."""
    from ..core.errors import counted

    out = out or sys.stdout
    ci = s["ci95"]
    cif = s.get("ci95_feasible", [None, None])
    # Wilson, or the QMC replicates' interval (docs/studies.md §2)
    how, how_f = (s.get(k, "wilson").replace("wilson", "Wilson", 1)
                  for k in ("interval", "interval_feasible"))
    print(f"campaign {s['campaign']}: {s['converged']}/{s['cases']} converged, rate "
          f"{_fmt(s['rate'])} (95 % {how} [{_fmt(ci[0])}, {_fmt(ci[1])}])", file=out)
    print(f"  feasible cases {s['feasible_cases']}: rate {_fmt(s['rate_feasible'])} "
          f"(95 % {how_f} [{_fmt(cif[0])}, {_fmt(cif[1])}])", file=out)
    st = ", ".join(f"{k} {v}" for k, v in s.get("statuses", {}).items())
    seg = s.get("segment_settle_step_median")
    print(f"  statuses: {st}; median settle step {_fmt(s['settle_step_median'], '.1f')}"
          + (f" (per segment {_fmt(seg, '.1f')})" if seg is not None else ""), file=out)
    if "iae_N_s_median" in s:  # the metrics' medians over all cases (analysis.summarize)
        os_ = s.get("overshoot_median")
        print(f"  medians: overshoot {_fmt(None if os_ is None else 100 * os_, '.2f')} %, IAE "
              f"{_fmt(s['iae_N_s_median'], '.2f')} N s ({_fmt(s.get('iae_rel_s_median'), '.4f')}"
              f" s relative), actuator travel {_fmt(s.get('actuator_travel_mm_median'), '.2f')}"
              f" mm, rate-limited {_fmt(s.get('rate_limited_steps_median'), '.0f')} steps, "
              f"unstart {_fmt(s.get('unstart_steps_median'), '.0f')} steps", file=out)
    if s.get("stopped"):
        from ..results.stopping import describe

        print(f"  {describe(s['stopped'])}", file=out)
    if not s.get("complete", True):
        print(f"  INCOMPLETE: {s['cases']} of {counted(s.get('cases_planned'), 'case')} present "
              "(sfrj campaign resume DIR)", file=out)


def check_min_rate(s: dict, min_rate) -> int:
    """Exit code of the user's rate threshold: 1 if the rate is below ``min_rate``."""
    if min_rate is None:
        return 0
    if s["rate"] is None or s["rate"] < min_rate:
        sys.stderr.write(f"sfrj: check failed: rate {_fmt(s['rate'])} < --min-rate "
                         f"{min_rate:g}\n")
        return 1
    return 0


def print_grouped(groups: list[dict], by: list[str], out=None) -> None:
    """One table row per group: its values, cases, converged, rate and 95 % Wilson interval, the
    feasible rate and the median settle step."""
    import pandas as pd

    out = out or sys.stdout
    rows = []
    for g in groups:
        row = {col: g["group"][col] for col in by}
        row.update({"cases": g["cases"], "converged": g["converged"], "rate": _fmt(g["rate"]),
                    "ci95": f"[{_fmt(g['ci95'][0])}, {_fmt(g['ci95'][1])}]",
                    "rate_feasible": _fmt(g["rate_feasible"]),
                    "settle_median": _fmt(g["settle_step_median"], ".1f")})
        rows.append(row)
    name = groups[0]["campaign"] if groups else ""
    print(f"campaign {name}: {len(groups)} groups by {', '.join(by)} (95 % Wilson intervals)",
          file=out)
    with pd.option_context("display.max_rows", None, "display.max_columns", None,
                           "display.width", 200):
        print(pd.DataFrame(rows).to_string(index=False), file=out)


def _summary_by(args, c) -> int:
    from ..core.errors import counted
    from ..results.analysis import summarize_by
    from ._output import emit_json

    by = [x.strip() for x in args.by.split(",") if x.strip()]
    groups = summarize_by(c.cases, c.name, by)
    if args.json:
        emit_json(groups)
    else:
        print_grouped(groups, by)
        if not c.complete:
            print(f"  INCOMPLETE: {len(c.cases)} of {counted(c.spec['cases'], 'case')} present "
                  "(sfrj campaign resume DIR)")
    rc = 0
    if args.min_rate is not None:
        for g in groups:
            if g["rate"] is None or g["rate"] < args.min_rate:
                sys.stderr.write(f"sfrj: check failed: group {g['group']}: rate "
                                 f"{_fmt(g['rate'])} < --min-rate {args.min_rate:g}\n")
                rc = 1
    return rc


def _summary(args) -> int:
    from ..api import load
    from ._output import emit_json

    if args.by is not None:
        return _summary_by(args, load(args.dir))
    s = load(args.dir).summary()
    if args.json:
        emit_json(s)
    else:
        print_summary(s)
    return check_min_rate(s, args.min_rate)


def _plain_value(x):
    """A case-table cell as JSON: every float with all its digits (Python's shortest round-trip
    repr, as --format csv keeps them; pandas' to_json keeps 10 significant digits and turns
    values below ~5e-11 into 0), a non-finite one as null, arrays and lists as lists."""
    import math

    import numpy as np

    if isinstance(x, np.ndarray | list | tuple):
        return [_plain_value(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if x is None or isinstance(x, str | bool | int | float):
        return x
    if isinstance(x, dict):
        return {str(k): _plain_value(v) for k, v in x.items()}
    from decimal import Decimal

    if isinstance(x, Decimal):   # a DuckDB DECIMAL (results sql)
        return _plain_value(float(x))
    if hasattr(x, "isoformat"):  # a date or time
        return x.isoformat()
    return str(x)


def _records(df) -> list[dict]:
    cols = list(df.columns)
    return [{c: _plain_value(v) for c, v in zip(cols, row, strict=True)}
            for row in df.itertuples(index=False, name=None)]


def _emit_frame(df, fmt: str | None, as_json: bool) -> None:
    import json

    from ..core.errors import BadInput
    from ._output import emit_json

    if as_json and fmt is not None:
        raise BadInput("--format", fmt, "absent with --json (--json prints one JSON object)")
    if as_json:
        emit_json({"count": int(len(df)), "rows": _records(df)})
    elif fmt == "csv":
        sys.stdout.write(df.to_csv(index=False))
    elif fmt == "json":
        sys.stdout.write(json.dumps(_records(df)) + "\n")
    else:
        import pandas as pd

        with pd.option_context("display.max_rows", None, "display.max_columns", None,
                               "display.width", 200):
            print(df.to_string(index=False) if len(df) else "(no rows)")


def _query(args) -> int:
    import duckdb

    from ..api import load
    from ..core.errors import BadInput
    from ..results.reader import select_only

    allowed = ("a SQL boolean expression over case columns, read only (no further statements, "
               "no file reads, no settings)")
    c = load(args.dir)
    con = c.connect()  # no file access (docs/studies.md §7)
    try:
        available = [r[0] for r in con.execute("DESCRIBE cases").fetchall()]
    except duckdb.Error:
        available = []
    if args.columns:
        cols = [x.strip() for x in args.columns.split(",") if x.strip()]
        for col in cols:
            if col not in available:
                raise BadInput("--columns", col, "case columns: " + ", ".join(available))
        select = ", ".join('"' + col + '"' for col in cols)
    else:
        select = "*"
    q = f"SELECT {select} FROM cases"
    if args.where:
        q += f" WHERE {args.where}"
    q += " ORDER BY case_id" if "case_id" in available else ""
    try:
        if args.where:  # one SELECT: `x; COPY ...` is refused before anything runs
            select_only(con, q, "--where", allowed, value=args.where, single=True)
        df = con.execute(q).df()
    except duckdb.Error as exc:
        msg = str(exc).splitlines()[0]
        raise BadInput("--where", args.where, f"{allowed} ({msg})") from None
    finally:
        con.close()
    _emit_frame(df, args.format, args.json)
    return 0


def _sql(args) -> int:
    import duckdb

    from ..api import load
    from ..core.errors import BadInput

    c = load(args.dir)
    try:
        df = c.sql(args.query)  # SELECT only, no file access (docs/studies.md §7)
    except duckdb.Error as exc:
        msg = str(exc).splitlines()[0]
        if (c.spec.get("histories") == "none" and isinstance(exc, duckdb.CatalogException)
                and "histories" in msg):
            raise BadInput("query", args.query, "a SELECT over table cases only: this campaign "
                           "kept no histories (histories = \"none\"); run it with --histories "
                           "all to query them") from None
        raise BadInput("query", args.query,
                       f"DuckDB SELECT over tables cases and histories ({msg})") from None
    _emit_frame(df, args.format, args.json)
    return 0


def _sensitivity(args) -> int:
    import os

    # SALib's delta evaluates thousands of small 1-D kernel densities: with OpenBLAS's threads
    # on a busy machine that is ~15x slower than one thread (docs/studies.md §4); only where
    # NumPy is not loaded yet and the user set nothing
    if "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from ..api import load
    from ..results.indices import format_table, sensitivity, to_json, write_plot
    from ._output import emit_json

    if args.plot is not None and not args.plot.lower().endswith(".png"):
        from ..core.errors import BadInput

        raise BadInput("--plot", args.plot, "a .png file name")
    result = sensitivity(load(args.dir), args.output, method=args.method, inputs=args.inputs,
                         seed=args.seed)
    plot = write_plot(result, args.plot) if args.plot is not None else None
    if args.json:
        emit_json({**to_json(result), "plot": plot})
    else:
        print(format_table(result))
        if plot:
            print(plot)
    return 0


def register(sub) -> None:
    from ._output import number_in

    p = sub.add_parser("results", help="read a campaign's results")
    rs = p.add_subparsers(dest="results_cmd", required=True)

    s = rs.add_parser("summary", help="convergence rates with 95 %% Wilson intervals")
    s.add_argument("dir", help="campaign results directory")
    s.add_argument("--min-rate", type=number_in(0.0, 1.0), default=None,
                   help="exit 1 when the convergence rate is below this (0..1)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--by", default=None, metavar="COL[,COL...]",
                   help="rates per group of cases sharing these case columns' values, e.g. "
                        "R_1,R_2 (--json: a list, one object per group; --min-rate: every "
                        "group must reach it)")
    s.set_defaults(func=_summary)

    q = rs.add_parser("query", help="filter the case table")
    q.add_argument("dir", help="campaign results directory")
    q.add_argument("--where", default=None,
                   help="SQL boolean expression over case columns, e.g. \"status = 'converged'\"")
    q.add_argument("--columns", default=None, help="comma-separated columns")
    q.add_argument("--format", choices=("table", "csv", "json"), default=None,
                   help="table (the default), csv or json; not with --json")
    q.add_argument("--json", action="store_true",
                   help="print one JSON object {count, rows}")
    q.set_defaults(func=_query)

    sq = rs.add_parser("sql", help="DuckDB SQL over tables cases and histories")
    sq.add_argument("dir", help="campaign results directory")
    sq.add_argument("query", help='e.g. "SELECT status, count(*) FROM cases GROUP BY 1"')
    sq.add_argument("--format", choices=("table", "csv", "json"), default=None,
                    help="table (the default), csv or json; not with --json")
    sq.add_argument("--json", action="store_true",
                    help="print one JSON object {count, rows}")
    sq.set_defaults(func=_sql)

    se = rs.add_parser("sensitivity", help="global sensitivity of a case column to the inputs")
    se.add_argument("dir", help="campaign results directory")
    se.add_argument("--output", required=True,
                    help="a numeric or boolean case column: settle_step, final_abs_error_N, "
                         "max_abs_error_late_N, converged, ...")
    se.add_argument("--method", default=None,
                    help="pawn, delta, rbd_fast, sobol (a saltelli design) or mcf (a boolean "
                         "output); default mcf for a boolean output, else pawn")
    se.add_argument("--inputs", default=None,
                    help="comma-separated numeric case columns (default: the parameters the "
                         "campaign draws at random)")
    se.add_argument("--seed", type=int, default=0, help="seed of the bootstrap intervals")
    se.add_argument("--plot", default=None, metavar="FILE.png", help="bar chart of the indices")
    se.add_argument("--json", action="store_true", help="print one JSON object")
    se.set_defaults(func=_sensitivity)
