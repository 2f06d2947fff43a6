"""``sfrj table build | check | info``: the equilibrium table from the command line.

- ``build`` tabulates Cantera HP equilibrium (progress bar on stderr), certifies it on seeded
  held-out points and writes the table file (default: ``table.npz`` here; over the shipped
  package table only with ``--replace-shipped``);
- ``check`` recomputes the certificate on fresh points; exit 1 beyond the table's tolerance;
- ``info`` prints grid, ranges, provenance and the stored certificate.
"""

from __future__ import annotations

from pathlib import Path

from ..core.errors import BadInput

_GRID = (  # (flag, GridSpec field, type, scale to SI, help)
    ("--phi-min", "phi_min", float, 1.0, "lowest phi_G"),
    ("--phi-max", "phi_max", float, 1.0, "highest phi_G"),
    ("--n-phi", "n_phi", int, 1, "phi_G nodes"),
    ("--phi-center", "phi_center", float, 1.0, "phi_G where nodes are densest"),
    ("--phi-width", "phi_width", float, 1.0, "stretching width in phi_G (inf: uniform)"),
    ("--t2-min-k", "T2_min", float, 1.0, "lowest T_2 [K]"),
    ("--t2-max-k", "T2_max", float, 1.0, "highest T_2 [K]"),
    ("--n-t2", "n_T2", int, 1, "T_2 nodes"),
    ("--p4-min-kpa", "p4_min", float, 1e3, "lowest p_4 [kPa]"),
    ("--p4-max-kpa", "p4_max", float, 1e3, "highest p_4 [kPa]"),
    ("--n-p4", "n_p4", int, 1, "p_4 nodes (uniform in log p_4)"),
)


#: `table build`'s output without --out: a user file, never the shipped table
DEFAULT_OUT = "table.npz"


def register(sub) -> None:
    p = sub.add_parser("table", help="build, check or describe the equilibrium table")
    tsub = p.add_subparsers(dest="table_command", required=True, parser_class=type(p))

    b = tsub.add_parser("build", help="tabulate Cantera HP equilibrium and write the table")
    b.add_argument("--out", type=Path, default=None,
                   help=f"output file (default: {DEFAULT_OUT} in the current directory; use it "
                        "with `sfrj campaign run --table FILE`)")
    b.add_argument("--replace-shipped", action="store_true",
                   help="write over the shipped table surrogate/data/default_table.npz: every "
                        "campaign folder made with the old one then refuses to resume")
    b.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    for flag, name, typ, _scale, hlp in _GRID:
        b.add_argument(flag, dest=name, type=typ, default=None,
                       help=f"{hlp} (default: shipped grid)")
    b.add_argument("--method", default=None, help="interpolation: linear, cubic-phi, ...")
    b.add_argument("--on-failure", choices=("raise", "fill"), default="raise",
                   help="nodes where every solver fails: stop (raise) or fill from neighbours")
    b.add_argument("--certify-points", type=int, default=2000,
                   help="held-out points of the stored certificate (default 2000)")
    b.add_argument("--seed", type=int, default=20240601, help="certificate seed")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    b.set_defaults(func=_build)

    c = tsub.add_parser("check", help="held-out points vs direct Cantera; exit 1 beyond tolerance")
    c.add_argument("--table", type=Path, default=None, help="table file (default: shipped)")
    c.add_argument("--points", type=int, default=400, help="held-out points (default 400)")
    c.add_argument("--seed", type=int, default=1, help="seed of the held-out points")
    c.add_argument("--json", action="store_true", help="print a JSON object as the last line")
    c.set_defaults(func=_check)

    i = tsub.add_parser("info", help="grid, ranges, provenance and stored error certificate")
    i.add_argument("--table", type=Path, default=None, help="table file (default: shipped)")
    i.add_argument("--json", action="store_true", help="print a JSON object as the last line")
    i.set_defaults(func=_info)


def _load(path):
    from surrogate.table import TableError, default_table_path, load_table

    path = default_table_path() if path is None else path
    if not Path(path).is_file():
        raise BadInput("table", str(path), "an existing table file")
    try:
        return load_table(path), Path(path)
    except TableError as exc:
        raise BadInput("table", str(path), f"a valid table file ({exc})") from None


def _grid_spec(args):
    """The GridSpec of the grid options; its validation (GridSpec's own) names the flag."""
    from surrogate.table import GridError, GridSpec

    kw = {name: getattr(args, name) * scale for _, name, _, scale, _ in _GRID
          if getattr(args, name) is not None}
    if args.method is not None:
        kw["method"] = args.method
    d = {**GridSpec().to_dict(), **kw}
    d["phi_width"] = float(d["phi_width"])
    try:
        return GridSpec(**d)
    except GridError as exc:
        flags = {name: (flag, scale) for flag, name, _, scale, _ in _GRID}
        flags["method"] = ("--method", 1.0)
        flag, scale = flags.get(exc.field, ("grid", 1.0))
        value = exc.value
        if scale != 1.0:  # back to the flag's unit (kPa)
            value = [v / scale for v in value] if isinstance(value, list) else value / scale
        allowed = exc.allowed
        for name, (f, _) in flags.items():
            allowed = allowed.replace(name, f)
        raise BadInput(flag, value, allowed) from None


def _build(args) -> int:
    from surrogate.build import TableBuildError, build_table
    from surrogate.table import default_table_path

    from ._output import emit_json

    if args.jobs < 1:
        raise BadInput("--jobs", args.jobs, "an integer >= 1")
    if args.certify_points < 0:
        raise BadInput("--certify-points", args.certify_points, "an integer >= 0")
    spec = _grid_spec(args)
    shipped = default_table_path()
    if args.replace_shipped:
        if args.out is not None:
            raise BadInput("--out", str(args.out), "absent with --replace-shipped (it writes "
                           f"{shipped})")
        out = shipped
    else:
        out = Path(DEFAULT_OUT) if args.out is None else args.out
        if Path(out).expanduser().resolve() == shipped.resolve():
            raise BadInput("--out", str(out), "another file than the shipped table, or "
                           "--replace-shipped to write over it")
    _check_writable(out)     # before a build of minutes, not after it
    try:
        table = build_table(spec, jobs=args.jobs, on_failure=args.on_failure,
                            progress=not args.no_progress, certify_points=args.certify_points,
                            certify_seed=args.seed)
    except TableBuildError as exc:
        import sys

        sys.stderr.write(f"sfrj: table build failed: {exc}\n")
        return 1
    try:
        table.save(out)
    except OSError as exc:  # a full disk, a file-size limit: name the file (exit 1)
        if exc.filename is not None:
            raise
        raise OSError(exc.errno, exc.strerror, str(out)) from None
    prov = table.provenance
    summary = {
        "out": str(out),
        "nodes": prov["nodes"],
        "shape": list(spec.shape),
        "file_bytes": Path(out).stat().st_size,
        "build_duration_s": prov["build_duration_s"],
        "retried": prov["failures"]["retried_count"],
        "failed": prov["failures"]["failed_count"],
        "certificate": prov.get("certificate"),
        "certificate_passes": prov.get("certificate_passes"),
    }
    print(f"wrote {out}: {summary['nodes']} nodes {tuple(spec.shape)}, "
          f"{summary['file_bytes'] / 1e6:.2f} MB, built in {summary['build_duration_s']:.1f} s, "
          f"{summary['retried']} retried, {summary['failed']} failed")
    if prov.get("certificate"):
        _print_certificate(prov["certificate"], prov["tolerance"])
    if args.json:
        emit_json(summary)
    return 0


def _check_writable(out: Path) -> None:
    """Refuse (exit 2) an ``--out`` that is a directory or lies where no file can be made."""
    import tempfile

    out = Path(out)
    if out.is_dir():
        raise BadInput("--out", str(out), "a file path (this is a directory)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out.parent):
            pass
    except OSError as exc:
        raise BadInput("--out", str(out), f"a writable file path ({exc.strerror or exc})"
                       ) from None


def _print_certificate(cert: dict, tol: dict) -> None:
    print(f"error certificate ({cert['points']} held-out points, seed {cert['seed']}):")
    for name in ("T_eq", "gamma", "R"):
        print(f"  {name:6s} max_rel {cert[name]['max_rel']:.2e}  p99_rel "
              f"{cert[name]['p99_rel']:.2e}  (tol {tol[name]:.0e})")
    x = cert["X_CO"]
    print(f"  X_CO   max_rel {x['max_rel']:.2e}  p99_rel {x['p99_rel']:.2e}  (tol "
          f"{tol['X_CO_rel']:.0e}, X_CO >= 1e-4, {x['n_rel']} pts)")
    print(f"         max_abs {x['max_abs']:.2e}  p99_abs {x['p99_abs']:.2e}  (tol "
          f"{tol['X_CO_abs']:.0e}, X_CO < 1e-4, {x['n_abs']} pts)")


def _check(args) -> int:
    from surrogate.certificate import certify, tolerance_of, violations

    from ._output import emit_json

    if args.points < 1:
        raise BadInput("--points", args.points, "an integer >= 1")
    table, path = _load(args.table)
    cert = certify(table, points=args.points, seed=args.seed)
    tol = tolerance_of(table)
    bad = violations(cert, tol)
    _print_certificate(cert, tol)
    print("PASS" if not bad else "FAIL: " + "; ".join(bad))
    if args.json:
        emit_json({"table": str(path), "passes": not bad, "violations": bad,
                   "tolerance": tol, **cert})
    return 0 if not bad else 1


def _info(args) -> int:
    from ._output import emit_json

    table, path = _load(args.table)
    prov = table.provenance
    spec = table.spec
    nodes = spec.nodes()
    print(f"table {path} ({path.stat().st_size / 1e6:.2f} MB)")
    print(f"  method {spec.method}, stored shape {spec.shape} (ghost nodes included)")
    print(f"  phi_G  [{spec.phi_min:g}, {spec.phi_max:g}] {spec.n_phi} nodes, uniform in "
          f"asinh((phi_G - {spec.phi_center:g})/{spec.phi_width:g}); spacing "
          f"{min(abs(nodes[0][1:] - nodes[0][:-1])):.4f}..{max(nodes[0][1:] - nodes[0][:-1]):.4f}")
    print(f"  T_2    [{spec.T2_min:g}, {spec.T2_max:g}] K, {spec.n_T2} nodes, uniform")
    print(f"  p_4    [{spec.p4_min:g}, {spec.p4_max:g}] Pa, {spec.n_p4} nodes, uniform in log")
    print(f"  f_stoich {table.f_stoich:.6f}; fuel {prov.get('fuel')}; air {prov.get('air')}")
    print(f"  species ({len(prov.get('species', []))}): {' '.join(prov.get('species', []))}")
    print(f"  Cantera {prov.get('cantera_version')}; built {prov.get('built_at')} in "
          f"{prov.get('build_duration_s')} s on {prov.get('jobs')} jobs")
    f = prov.get("failures", {})
    print(f"  failures: {f.get('retried_count', 0)} retried with another solver, "
          f"{f.get('failed_count', 0)} failed (fill rule: {f.get('fill_rule')})")
    if prov.get("certificate"):
        _print_certificate(prov["certificate"], prov["tolerance"])
    if args.json:
        emit_json({"table": str(path), "grid": spec.to_dict(), "shape": list(spec.shape),
                   "f_stoich": table.f_stoich, "provenance": prov})
    return 0
