"""``sfrj campaign list | show | validate | run | status | resume`` (docs/contracts.md §2)."""

from __future__ import annotations

import math
import tomllib
from importlib import resources

#: what ``campaign list`` reports of a spec, and its defaults (campaigns.specs.ResolvedSpec's; the test
#: tests/test_cli_startup.py checks the rows against the resolved specs)
_LIST_DEFAULTS = {"cases": 1, "steps": 1000, "description": ""}


class _Choices:
    """argparse ``choices`` read from their module on first use (a check or the help): the
    controller names live in ``sfrj.control`` and the backends in ``campaigns.execution.runner``, which
    import JAX and pandas; ``campaign list`` needs neither."""

    def __init__(self, module: str, name: str):
        self._where = (module, name)
        self._names: tuple | None = None

    def _get(self) -> tuple:
        if self._names is None:
            import importlib

            module, name = self._where
            self._names = tuple(getattr(importlib.import_module(module), name))
        return self._names

    def __iter__(self):
        return iter(self._get())

    def __contains__(self, x) -> bool:
        return x in self._get()

    def __len__(self) -> int:
        return len(self._get())


class ControllerChoices(_Choices):
    """The presets (listed in the help), and any ``module:NAME``: a user controller, loaded and
    checked by :func:`load_controller_flag` (docs/own-controller.md)."""

    def __init__(self):
        super().__init__("campaigns.specs", "CONTROLLERS")

    def __contains__(self, x) -> bool:
        return (isinstance(x, str) and (":" in x or x.endswith(".toml"))
                or super().__contains__(x))


def load_controller_flag(value, overrides: dict | None = None):
    """A ``--controller`` the user gave: a ``module:NAME`` is imported, checked and registered
    here (campaigns.model.controllers.load); a controller file (``FILE.toml``, docs/tuning.md §4) is
    read and registered under its absolute path, its ``[params]`` set as the spec's
    ``params.NAME`` in ``overrides`` (a ``--set`` of the same parameter is refused); a preset
    or entry point is looked up. Returns the name to run (None passes).

    A list (the flag given several times, ``action="append"``): every entry before the last is
    a ``module:NAME``, loaded first, so that a controller file whose base is one of the user's
    own controllers runs (``--controller myint:INT --controller res/t/cmaes.toml``; the user
    named the module, the file still imports nothing: docs/own-controller.md §2); the last is
    the controller to run."""
    if value is None:
        return None
    if isinstance(value, list):
        from ..core.errors import BadInput

        *first, value = value
        for ref in first:
            if ":" not in ref or ref.endswith(".toml"):
                raise BadInput("--controller", ref, "module:NAME where --controller is given "
                               "more than once (every one but the last is a controller of your "
                               "own to load, e.g. the base of the controller file given last)")
            load_controller_flag(ref)
    from ..model.controllers import load, require

    if value.endswith(".toml"):
        from pathlib import Path

        from ..core.errors import BadInput
        from ..model.controllers import load_controller_file

        name, params = load_controller_file(str(Path(value).expanduser().resolve()))
        for k, v in params.items():
            if overrides is None:
                raise BadInput("--controller", value, "a controller file without [params] here")
            if f"params.{k}" in overrides:
                raise BadInput(f"--set params.{k}", overrides[f"params.{k}"],
                               f"absent: the controller file {value} sets it ({v!r})")
            overrides[f"params.{k}"] = v
        return name
    if ":" in value:
        return load(value)
    require(value, field="--controller")
    return value


def _grid_lengths(table: dict) -> list[int]:
    """The lengths of a raw ``[grid]``'s axes (nested tables flattened, ``draws`` left out)."""
    out = []
    for key, value in table.items():
        if isinstance(value, dict):
            out += _grid_lengths(value)
        elif key != "draws":
            out.append(len(value))
    return out


def _builtin_rows() -> list[dict]:
    """name, cases, steps and description of each built-in campaign, from its TOML file alone
    (resolving a spec imports the model's constants, i.e. JAX); a built-in that leaves its case
    count to its sweep is resolved; a grid's is its cells times its draws."""
    rows = []
    files = {f.name[:-5]: f for f in resources.files("campaigns.builtin").iterdir()
             if f.name.endswith(".toml")}
    for name in sorted(files):                      # campaigns.specs.spec.builtin_names()
        raw = tomllib.loads(files[name].read_text())
        if "sweep" in raw and "cases" not in raw:
            from ..specs import load

            s = load(name)
        elif "grid" in raw:  # cells x draws, counted from the file (no import of the model)
            axes = _grid_lengths(raw["grid"])
            s = {**_LIST_DEFAULTS, **raw, "cases": raw["grid"]["draws"] * math.prod(axes)}
        else:
            s = {**_LIST_DEFAULTS, **raw}
        rows.append({"name": name, "cases": s["cases"], "steps": s["steps"],
                     "description": s["description"]})
    return rows


def _list(args) -> int:
    from ._output import emit_json

    rows = _builtin_rows()
    if args.json:
        emit_json({"campaigns": rows})
    else:
        width = max(len(r["name"]) for r in rows)
        for r in rows:
            print(f"{r['name']:<{width}}  {r['description']}")
    return 0


def _backend(args) -> str:
    from ..core.errors import BadInput

    backend = args.backend
    if backend is None:
        backend = "dask" if args.scheduler else "local"
    if args.scheduler and backend != "dask":
        raise BadInput("--scheduler", args.scheduler, "only with --backend dask")
    if args.jobs is not None and (backend == "local" or args.scheduler):
        # the local backend runs in this process; a given scheduler has its own workers
        raise BadInput("--jobs", args.jobs, "only with --backend joblib, or dask without "
                       "--scheduler (the LocalCluster's workers)")
    return backend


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


#: the spec keys `campaign run` has flags for
_FLAGS = ("cases", "seed", "controller", "chunk", "equilibrium", "histories")


def _run(args) -> int:
    from pathlib import Path

    from ..api import load
    from ..execution.runner import run_spec
    from ..specs import load as load_spec
    from ..specs import parse_set

    overrides = dict(parse_set(item) for item in args.set or [])
    controller = load_controller_flag(args.controller, overrides)
    for flag in _FLAGS:
        value = controller if flag == "controller" else getattr(args, flag)
        if value is not None:
            overrides[flag] = value
    if args.table is not None:  # relative to the current directory (a spec file's: to the file)
        overrides["table"] = str(Path(args.table).expanduser().resolve())
    spec = load_spec(args.spec, overrides)
    from ..core.errors import BadInput
    from ..specs import overridden_by_grid

    key = overridden_by_grid(spec, overrides)
    if key is not None:  # an axis sets it in every cell: the override would do nothing
        flag = f"--{key}" if key in _FLAGS else f"--set {key}"
        raise BadInput(flag, overrides[key], f"absent: the spec's grid sets {key} in every cell")
    out = Path(args.out) if args.out else Path("results") / spec["name"]
    args.out_dir = out  # for the message of an interrupt (_interrupted)
    run_spec(spec, out, backend=_backend(args), jobs=args.jobs, scheduler=args.scheduler,
             progress=not args.no_progress)
    return _finish(args, load(out), out)


def _interrupted(args) -> str:
    """What an interrupted ``campaign run`` or ``resume`` did and how to go on: the chunks now
    in the results directory, read back from it (every chunk is written atomically)."""
    out = getattr(args, "out_dir", None)
    if out is None:
        return "interrupted before the campaign started: nothing written"
    from ..core.errors import counted
    from ..results.store import Store
    from ..specs import n_chunks

    store = Store(out)
    if not store.exists():
        return f"interrupted before the campaign started: nothing written to {out}"
    spec = store.read_manifest()["spec"]
    done, _ = store.scan(spec)
    total = n_chunks(spec)
    if len(done) == total:
        return f"interrupted after all {counted(total, 'chunk')} were written: {out} is complete"
    return (f"interrupted after {len(done)} of {total} chunks; resume with sfrj campaign "
            f"resume {out}")


def _resume(args) -> int:
    import sys

    from ..api import resume

    for ref in args.controller or []:  # the user controllers the campaign names, loaded here
        load_controller_flag(ref)
    args.out_dir = args.dir
    c = resume(args.dir, backend=_backend(args), jobs=args.jobs, scheduler=args.scheduler,
               progress=not args.no_progress)
    if c.manifest.get("runs") and c.manifest["runs"][-1].get("chunks_missing") == 0:
        why = " (stopped: " + c.manifest["stopped"]["reason"] + ")" \
            if c.manifest.get("stopped") else ""
        sys.stderr.write(f"sfrj: {args.dir}: complete{why}, nothing to do\n")
    return _finish(args, c, args.dir)


def _status(args) -> int:
    """``campaign status DIR``: chunks and cases present, complete or not, and why it stopped
    (adaptive stopping); reads the directory, writes nothing."""
    from ..api import load, results_dir
    from ..core.errors import counted
    from ..specs import chunk_case_ids, n_chunks
    from ._output import emit_json

    c = load(results_dir(args.dir))
    n = sum(len(chunk_case_ids(c.spec, i)) for i in c.chunks)
    s = {"campaign": c.name, "complete": c.complete, "chunks_done": len(c.chunks),
         "n_chunks": n_chunks(c.spec), "cases": n, "cases_planned": c.spec["cases"],
         "stopped": c.manifest.get("stopped")}
    if args.json:
        emit_json(s)
        return 0
    print(f"campaign {s['campaign']}: {'complete' if s['complete'] else 'INCOMPLETE'}, "
          f"{s['chunks_done']}/{s['n_chunks']} chunks, {n} of {counted(s['cases_planned'], 'case')}")
    if s["stopped"]:
        from ..results.stopping import describe

        print(f"  {describe(s['stopped'])}")
    elif not s["complete"]:
        print(f"  sfrj campaign resume {args.dir}")
    return 0


def _spec_and_raw(args, overrides: dict):
    """The resolved spec of ``args.spec`` with ``overrides``, its raw spec and what that raw
    spec is (``built-in`` or ``file``): read once, resolved as ``campaign run`` resolves it."""
    from ..core.errors import BadInput
    from ..specs import builtin_names, load_raw, overridden_by_grid, resolve

    raw = load_raw(args.spec)
    spec = resolve(raw, overrides)
    key = overridden_by_grid(spec, overrides)
    if key is not None:  # an axis sets it in every cell: the override would do nothing
        flag = f"--{key}" if key in _FLAGS else f"--set {key}"
        raise BadInput(flag, overrides[key], f"absent: the spec's grid sets {key} in every cell")
    return spec, raw, "built-in" if str(args.spec) in builtin_names() else "file"


def _toml_key(key: str) -> str:
    import re

    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_value(key)


def _toml_value(v) -> str:
    """A value as a TOML literal, every digit kept (a float is its repr)."""
    import json
    from collections.abc import Mapping

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(str(k))} = {_toml_value(x)}"
                               for k, x in v.items() if x is not None) + "}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if hasattr(v, "item"):  # a NumPy scalar
        return _toml_value(v.item())
    return json.dumps(str(v))


def _show(args) -> int:
    """``campaign show NAME|SPEC``: the resolved spec as TOML, each value with its source
    (default, built-in, file, --set); runs nothing."""
    from ..specs import parse_set, value_sources
    from ._output import emit_json

    overrides = dict(parse_set(item) for item in args.set or [])
    spec, raw, kind = _spec_and_raw(args, overrides)
    values = value_sources(spec, raw, overrides, raw_source=kind)
    if args.json:
        emit_json({k: {"value": v, "source": src} for k, (v, src) in values.items()})
        return 0
    print(f"# {spec['name']}: the resolved spec (sfrj campaign show); after each value, where "
          "it came from")
    lines = [(f"{'.'.join(map(_toml_key, k.split('.')))} = {_toml_value(v)}", src)
             for k, (v, src) in values.items() if v is not None]
    width = max((len(text) for text, _ in lines), default=0)
    for text, src in lines:
        print(f"{text:<{min(width, 60)}}  # {src}")
    return 0


def _validate(args) -> int:
    """``campaign validate SPEC``: resolve, then the checks ``campaign run`` makes before any
    simulation (memory, disk, the draws' range, the table file); simulates nothing."""
    from pathlib import Path

    from ..core import memory
    from ..core.errors import counted
    from ..execution.runner import check_disk, check_memory, check_table, resolve_chunk
    from ..results.store import Store
    from ..sampling.cases import check_draws
    from ..specs import parse_set
    from ._output import emit_json

    overrides = dict(parse_set(item) for item in args.set or [])
    if args.cases is not None:
        overrides["cases"] = args.cases
    spec, _, _ = _spec_and_raw(args, overrides)
    out = Path(args.out) if args.out else Path("results") / spec["name"]
    spec = resolve_chunk(spec, out)
    check_memory(spec)
    fresh = not Store(out).exists()
    if fresh:
        check_disk(spec, out, spec["cases"])
    check_draws(spec)
    check_table(spec)
    need_mem = memory.BASE_BYTES + int(spec["chunk"]) * memory.bytes_per_case(
        spec["steps"], spec["histories"])
    need_disk = memory.output_bytes(spec["cases"], spec["steps"], spec["histories"])
    s = {"ok": True, "campaign": spec["name"], "cases": spec["cases"], "steps": spec["steps"],
         "chunk": spec["chunk"], "n_chunks": spec.n_chunks, "memory_bytes": need_mem,
         "memory_available_bytes": memory.available_bytes(), "output_bytes": need_disk,
         "free_bytes": memory.free_bytes(out), "out": str(out), "out_exists": not fresh}
    if args.json:
        emit_json(s)
        return 0
    print(f"ok: {s['campaign']}, {counted(s['cases'], 'case')} x {counted(s['steps'], 'step')}"
          f", {counted(s['n_chunks'], 'chunk')} of {spec['chunk']}, about "
          f"{memory.format_bytes(need_mem)} of memory ({memory.format_bytes(s['memory_available_bytes'])} available), "
          f"about {memory.format_bytes(need_disk)} into {out} ({memory.format_bytes(s['free_bytes'])} free"
          + (", continued: it exists)" if not fresh else ")"))
    return 0


def _exec_options(p) -> None:
    from ._output import number_in

    p.add_argument("--backend", choices=_Choices("campaigns.execution.runner", "BACKENDS"), default=None,
                   metavar="{local,joblib,dask}",
                   help="local (in-process; default), joblib (processes) or dask")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="dask scheduler address (default: a LocalCluster on 127.0.0.1)")
    p.add_argument("--jobs", type=number_in(1, None, integer=True), default=None,
                   help="worker processes for joblib / the dask LocalCluster")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--min-rate", type=number_in(0.0, 1.0), default=None,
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

    sets_help = ("override a spec field: dotted key, TOML value (as campaign run's)")
    sh = cs.add_parser("show", help="the resolved spec as TOML, each value with its source")
    sh.add_argument("spec", metavar="NAME|SPEC.toml", help="built-in name or TOML spec file")
    sh.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=sets_help)
    sh.add_argument("--json", action="store_true",
                    help="one JSON object: {dotted key: {value, source}}")
    sh.set_defaults(func=_show)

    va = cs.add_parser("validate", help="resolve and check a spec as a run would, run nothing")
    va.add_argument("spec", metavar="NAME|SPEC.toml", help="built-in name or TOML spec file")
    va.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=sets_help)
    va.add_argument("--cases", type=int, default=None, help="number of cases")
    va.add_argument("--out", default=None, metavar="DIR",
                    help="the results directory the disk check is for (default results/NAME)")
    va.add_argument("--json", action="store_true", help="print one JSON object")
    va.set_defaults(func=_validate)

    r = cs.add_parser("run", help="run (or continue) a campaign into DIR")
    r.add_argument("spec", metavar="NAME|SPEC.toml", help="built-in name or TOML spec file")
    r.add_argument("--out", default=None, metavar="DIR",
                   help="results directory (default results/NAME); continued if it exists")
    r.add_argument("--cases", type=int, default=None, help="number of cases")
    r.add_argument("--seed", type=int, default=None, help="campaign seed")
    r.add_argument("--controller", choices=ControllerChoices(), default=None, action="append",
                   metavar="NAME", help="controller preset (%(choices)s), an installed entry "
                   "point, module:NAME, a controller of your own (docs/own-controller.md), or a "
                   "controller file FILE.toml (sfrj tune); repeatable: --controller module:NAME "
                   "--controller FILE.toml loads the file's own base first")
    r.add_argument("--chunk", type=_chunk, default=None,
                   help="cases per chunk, or 'auto' (from available memory; the default)")
    r.add_argument("--equilibrium", choices=("table", "cantera"), default=None)
    r.add_argument("--histories", choices=("all", "none"), default=None,
                   help="keep per-step histories (all) or not (none)")
    r.add_argument("--table", default=None, metavar="FILE.npz",
                   help="a table file of `sfrj table build --out` instead of the shipped one "
                        "(equilibrium = table; its hash is recorded, resume refuses a change)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec field: dotted key, TOML value "
                        "(e.g. --set steps=60 --set params.altitude_m=25000 "
                        "--set convergence.window=20)")
    _exec_options(r)
    r.set_defaults(func=_run, interrupted=_interrupted)

    st = cs.add_parser("status", help="chunks and cases present, complete or not, why stopped")
    st.add_argument("dir", metavar="DIR")
    st.add_argument("--json", action="store_true", help="print one JSON object")
    st.set_defaults(func=_status)

    rs = cs.add_parser("resume", help="finish an interrupted campaign (missing chunks only)")
    rs.add_argument("dir", metavar="DIR")
    rs.add_argument("--controller", action="append", default=None, metavar="MODULE:NAME",
                    help="a user controller the campaign names (repeatable): resume imports "
                         "only code named here, never code a manifest names")
    _exec_options(rs)
    rs.set_defaults(func=_resume, interrupted=_interrupted)
