"""Profile: where a command's wall time goes (issue "Every question in minutes"). Not part of
the test suite.

Two modes, each printing one table (and ``--json`` for the numbers):

``study`` / ``campaign``  run ``campaigns.studies.adaptation.run_study`` (or ``campaigns.api.run``) in this
    process with JAX's compile events recorded (:mod:`jax.monitoring`) and the campaign layer's
    phases timed, and split the wall time into

    =============  =================================================================
    ``trace``      jaxpr tracing (``/jax/core/compile/jaxpr_trace_duration``)
    ``lower``      jaxpr -> MLIR (``/jax/core/compile/jaxpr_to_mlir_module_duration``)
    ``compile``    XLA compilation (``/jax/core/compile/backend_compile_duration``), one
                   event per distinct program compiled (a persistent-cache hit is not one)
    ``simulate``   running the compiled loop (``campaigns.execution.engine``'s executable calls, until
                   their results are on the host)
    ``analysis``   ``campaigns.execution.pipeline.analyze_result`` (metrics, convergence)
    ``parquet``    ``campaigns.results.store.Store.write_chunk``
    ``other``      the rest (sampling, specs, feasibility ranges, figures, Python)
    =============  =================================================================

    with the number of distinct compiled programs and persistent-cache hits;

``suite``  read the per-file JSON that ``tests/conftest.py`` writes when ``SFRJ_PROFILE_DIR`` is
    set (``SFRJ_PROFILE_DIR=DIR python tests/run_files.py``) and print, per test file and in
    all, the wall time, trace / lower / compile seconds and compiled programs; with
    ``SFRJ_PROFILE_FINGERPRINTS=1`` also each program's fingerprint (a hash of its StableHLO),
    so that one program compiled by several files shows as such (:class:`Recorder`).

Usage::

    python benchmarks/profile_compile.py study [--draws 4] [--steps 1000] [--effects a,b]
        [--controllers pi,dmac] [--no-pi-family] [--out DIR] [--json]
    python benchmarks/profile_compile.py campaign mc-alpha-eta [--out DIR] [--json]
    python benchmarks/profile_compile.py kernel [--controller dmac] [--cases 200] [--steps 1000]
    python benchmarks/profile_compile.py suite DIR [--json]

``kernel`` times the effects programs (campaigns.execution.engine.program: without and with sensors)
against the lean one on the same cases, warm: the per case-step cost of the data switches.

Use ``SFRJ_CACHE_DIR=$(mktemp -d)`` for a cold start (an empty persistent cache).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: JAX's compile-phase events (jax._src.dispatch) -> our phase names
EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "compile"}
CACHE_HIT = "/jax/compilation_cache/cache_hits"


class Recorder:
    """Sums of JAX's compile-phase durations and counts, from :mod:`jax.monitoring` listeners
    (registered once per process; :meth:`snapshot` reads the running totals)."""

    def __init__(self, fingerprints: bool = False):
        import jax

        self.seconds: dict[str, float] = defaultdict(float)
        self.counts: dict[str, int] = defaultdict(int)
        self.compiles: list[float] = []  # each backend compile's seconds, in order
        self.names: list[str] = []  # each backend compile's program name (JAX's fun_name)

        def on_duration(event: str, duration: float, fun_name: str = "?", **_kw):
            name = EVENTS.get(event)
            if name is not None:
                self.seconds[name] += duration
                self.counts[name] += 1
                if name == "compile":
                    self.compiles.append(duration)
                    self.names.append(str(fun_name))

        def on_event(event: str, **_kw):
            if event == CACHE_HIT:
                self.counts["cache_hits"] += 1

        jax.monitoring.register_event_duration_secs_listener(on_duration)
        jax.monitoring.register_event_listener(on_event)
        self.programs: list[dict] = []  # with fingerprints=True: each call of XLA's compile
        if fingerprints:
            self._fingerprint()

    def _fingerprint(self):
        """Record, for each program handed to XLA (compiled or a persistent-cache hit), its
        name, a SHA-256 of its StableHLO bytecode, its main signature and the seconds the call
        took: the same fingerprint in two files is one program compiled twice (or loaded), a
        different fingerprint with the same name and another signature a near-duplicate. Wraps
        ``jax._src.compiler.compile_or_get_cached`` (a private function: a profiling aid only,
        never on the engine's path)."""
        import hashlib

        from jax._src import compiler
        from jax._src.interpreters import mlir

        inner, programs = compiler.compile_or_get_cached, self.programs

        def recorded(backend, computation, *args, **kwargs):
            t0 = time.perf_counter()
            try:
                return inner(backend, computation, *args, **kwargs)
            finally:
                sec = time.perf_counter() - t0
                if sec >= 0.2:
                    main = next((op for op in computation.body.operations
                                 if "main" in str(op.attributes["sym_name"])), None)
                    programs.append({
                        "name": str(computation.operation.attributes["sym_name"]).strip('"'),
                        "sha": hashlib.sha256(
                            mlir.module_to_bytecode(computation)).hexdigest()[:16],
                        "sig": "" if main is None else str(main.attributes["function_type"])[:600],
                        "s": sec})

        compiler.compile_or_get_cached = recorded

    def snapshot(self) -> dict:
        return {"seconds": dict(self.seconds), "counts": dict(self.counts),
                "compiles": list(self.compiles), "names": list(self.names),
                "programs": list(self.programs)}


class Phases:
    """Wall seconds of the campaign layer's phases, by wrapping the functions that do them."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)

    def wrap(self, owner, name: str, phase: str, block: bool = False):
        fn = getattr(owner, name)

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                out = fn(*args, **kwargs)
                if block:
                    import jax

                    out = jax.block_until_ready(out)
                return out
            finally:
                self.seconds[phase] += time.perf_counter() - t0

        setattr(owner, name, timed)

    def install(self):
        from campaigns.execution import engine, runner
        from campaigns.model import jaxcache
        from campaigns.results import store

        self.wrap(runner, "analyze_result", "analysis")
        self.wrap(store.Store, "write_chunk", "parquet")
        compiled = jaxcache.compiled
        phases = self

        def compiled_timed(*args, **kwargs):
            # the compile (inside jaxcache.compiled) is counted by the JAX events; the call of
            # the executable it returns is the simulation
            exe = compiled(*args, **kwargs)

            def run(*a, **k):
                import jax

                t0 = time.perf_counter()
                try:
                    return jax.block_until_ready(exe(*a, **k))
                finally:
                    phases.seconds["simulate"] += time.perf_counter() - t0

            return run

        engine.jaxcache.compiled = compiled_timed
        return self


def table(wall: float, rec: dict, phases: dict) -> list[tuple[str, float]]:
    s = rec["seconds"]
    rows = [(k, s.get(k, 0.0)) for k in ("trace", "lower", "compile")]
    rows += [(k, phases.get(k, 0.0)) for k in ("simulate", "analysis", "parquet")]
    rows.append(("other", wall - sum(v for _, v in rows)))
    return rows


def report(title: str, wall: float, rec: dict, phases: dict, as_json: bool, extra=None):
    rows = table(wall, rec, phases)
    out = {"what": title, "wall_s": wall, "phases_s": dict(rows),
           "programs_compiled": rec["counts"].get("compile", 0),
           "persistent_cache_hits": rec["counts"].get("cache_hits", 0),
           "traces": rec["counts"].get("trace", 0),
           "compile_s_each": sorted(rec["compiles"], reverse=True),
           "compile_by_name": by_name(rec), **(extra or {})}
    if as_json:
        print(json.dumps(out, indent=1))
        return out
    print(f"{title}\nwall {wall:.1f} s; {out['programs_compiled']} programs compiled, "
          f"{out['persistent_cache_hits']} persistent-cache hits, {out['traces']} traces")
    print(f"{'phase':<10} {'s':>9} {'share':>7}")
    for k, v in rows:
        print(f"{k:<10} {v:9.1f} {v / wall:7.1%}")
    big = out["compile_s_each"][:8]
    if big:
        print("largest compiles [s]: " + ", ".join(f"{x:.1f}" for x in big))
    print("compiles by program name (count, s): " + ", ".join(
        f"{n} {c} {t:.1f}" for n, (c, t) in list(out["compile_by_name"].items())[:10]))
    for k, v in (extra or {}).items():
        print(f"{k}: {v}")
    return out


def by_name(rec: dict) -> dict:
    """{program name: [compiles, seconds]}, the most seconds first."""
    agg: dict = defaultdict(lambda: [0, 0.0])
    for name, sec in zip(rec.get("names", []), rec["compiles"], strict=False):
        agg[name][0] += 1
        agg[name][1] += sec
    return dict(sorted(agg.items(), key=lambda kv: -kv[1][1]))


def _study(args) -> None:
    rec = Recorder()
    phases = Phases().install()
    from campaigns.studies import adaptation as study

    kw = {"draws": args.draws, "steps": args.steps, "progress": False,
          "pi_family": not args.no_pi_family}
    if args.effects:
        kw["effects"] = args.effects.split(",")
    if args.controllers:
        kw["controllers"] = tuple(args.controllers.split(","))
    out = Path(args.out or tempfile.mkdtemp(prefix="sfrj-profile-"))
    t0 = time.perf_counter()
    study.run_study(out, **kw)
    wall = time.perf_counter() - t0
    n = sum(len(json.loads((out / "summary.json").read_text())["effects"][e]["rows"])
            for e in json.loads((out / "summary.json").read_text())["effects"])
    report(f"study adaptation {kw} -> {out}", wall, rec.snapshot(), phases.seconds,
           args.json, {"rows": n})


def _campaign(args) -> None:
    rec = Recorder()
    phases = Phases().install()
    from campaigns import api

    out = Path(args.out or tempfile.mkdtemp(prefix="sfrj-profile-"))
    t0 = time.perf_counter()
    c = api.run(args.name, out=out, progress=False)
    wall = time.perf_counter() - t0
    report(f"campaign {args.name} -> {out}", wall, rec.snapshot(), phases.seconds, args.json,
           {"cases": len(c.cases)})


def _kernel(args) -> None:
    """Per case-step cost of the effects program against the lean one, same cases, warm."""
    import jax
    import numpy as np

    from campaigns import specs as S
    from campaigns.execution import engine
    from campaigns.model.plant_inputs import equilibrium_model
    from campaigns.sampling.cases import sample_cases
    from campaigns.specs import engine_columns
    from sfrj import loop

    eq = equilibrium_model("table")
    out = {}
    # an actuator with a lag and sensors with noise (the ideal ones are refused as inert:
    # docs/contracts.md §4.3); the programs are the same for any magnitudes (data)
    for label, over in (("lean", {}),
                        ("effects", {"effects": {"actuator": True}, "params.tau_a_s": 0.1}),
                        ("effects+sensors", {"effects": {"sensors": True},
                                             "params.noise_thrust": 0.01})):
        spec = S.load("mc-alpha-eta", {"cases": args.cases, "steps": args.steps, **over})
        rows = sample_cases(spec, np.arange(args.cases))[list(engine_columns(spec))]
        cfg, ci = engine.program(spec, args.controller, rows.reset_index(drop=True))
        t0 = time.perf_counter()
        exe = loop.simulate.lower(ci, cfg, eq).compile()
        compile_s = time.perf_counter() - t0
        runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(exe(ci, eq))
            runs.append(time.perf_counter() - t0)
        best = sorted(runs)[len(runs) // 2]
        out[label] = {"compile_s": compile_s, "run_s": best,
                      "case_steps_per_s": args.cases * args.steps / best}
    for k in out:
        out[k]["vs_lean"] = out[k]["run_s"] / out["lean"]["run_s"]
    if args.json:
        print(json.dumps(out, indent=1))
        return
    print(f"{args.controller}, {args.cases} cases x {args.steps} steps, median of "
          f"{args.repeats} warm runs")
    print(f"{'program':<16} {'compile s':>9} {'run s':>7} {'Mcase-steps/s':>13} {'vs lean':>8}")
    for k, v in out.items():
        print(f"{k:<16} {v['compile_s']:9.1f} {v['run_s']:7.3f} "
              f"{v['case_steps_per_s'] / 1e6:13.3f} {v['vs_lean']:8.2f}")


def _suite(args) -> None:
    files = sorted(Path(args.dir).glob("*.json"))
    if not files:
        sys.exit(f"no profile files in {args.dir} (run SFRJ_PROFILE_DIR={args.dir} "
                 "python tests/run_files.py)")
    rows = [json.loads(f.read_text()) for f in files]
    rows.sort(key=lambda r: -r["wall_s"])
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    tot = defaultdict(float)
    print(f"{'file':<38} {'wall':>6} {'trace':>6} {'lower':>6} {'compile':>7} {'progs':>5}")
    for r in rows:
        s = r["seconds"]
        n = r["counts"].get("compile", 0)
        print(f"{r['file']:<38} {r['wall_s']:6.0f} {s.get('trace', 0):6.1f} "
              f"{s.get('lower', 0):6.1f} {s.get('compile', 0):7.1f} {n:5d}")
        tot["wall"] += r["wall_s"]
        tot["n"] += n
        for k in ("trace", "lower", "compile"):
            tot[k] += s.get(k, 0.0)
    print(f"{'all (' + str(len(rows)) + ' files)':<38} {tot['wall']:6.0f} {tot['trace']:6.1f} "
          f"{tot['lower']:6.1f} {tot['compile']:7.1f} {int(tot['n']):5d}")
    # the programs by name (JAX's fun_name; profiles written before names were recorded have
    # none): compile seconds and count per (name, file), the largest first
    by = defaultdict(lambda: [0.0, 0])
    for r in rows:
        for name, sec in zip(r.get("names", []), r["compiles"], strict=False):
            if sec >= args.min_s:
                by[(name, r["file"])][0] += sec
                by[(name, r["file"])][1] += 1
    if by:
        print(f"\nprograms of >= {args.min_s:g} s by name and file (compile s, count):")
        for (name, file), (sec, n) in sorted(by.items(), key=lambda kv: -kv[1][0])[:args.top]:
            print(f"{sec:7.1f} {n:4d}  {name:<40} {file}")
    # with SFRJ_PROFILE_FINGERPRINTS=1: the same program (StableHLO fingerprint) handed to XLA
    # in more than one file, and how long each call took (a compile, or a persistent-cache load)
    seen = defaultdict(list)
    for r in rows:
        for p in r.get("programs", []):
            seen[p["sha"]].append((r["file"], p["s"], p["name"]))
    if seen:
        multi = {k: v for k, v in seen.items() if len({f for f, _, _ in v}) > 1}
        big = sum(1 for v in seen.values() if max(s for _, s, _ in v) >= args.min_s)
        print(f"\nfingerprinted programs: {len(seen)} distinct ({big} of >= {args.min_s:g} s), "
              f"{len(multi)} in more than one file:")
        for sha, v in sorted(multi.items(), key=lambda kv: -max(s for _, s, _ in kv[1])):
            print(f"  {sha} {v[0][2]:<28} " + ", ".join(f"{f} {s:.1f} s" for f, s, _ in v))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("study")
    s.add_argument("--draws", type=int, default=200)
    s.add_argument("--steps", type=int, default=1000)
    s.add_argument("--effects")
    s.add_argument("--controllers")
    s.add_argument("--no-pi-family", action="store_true")
    s.add_argument("--out")
    s.add_argument("--json", action="store_true")
    c = sub.add_parser("campaign")
    c.add_argument("name")
    c.add_argument("--out")
    c.add_argument("--json", action="store_true")
    k = sub.add_parser("kernel")
    k.add_argument("--controller", default="dmac")
    k.add_argument("--cases", type=int, default=200)
    k.add_argument("--steps", type=int, default=1000)
    k.add_argument("--repeats", type=int, default=5)
    k.add_argument("--json", action="store_true")
    t = sub.add_parser("suite")
    t.add_argument("dir")
    t.add_argument("--json", action="store_true")
    t.add_argument("--min-s", type=float, default=1.0, help="programs listed by name: at least")
    t.add_argument("--top", type=int, default=40, help="(name, file) rows listed")
    args = ap.parse_args(argv)
    {"study": _study, "campaign": _campaign, "kernel": _kernel, "suite": _suite}[args.what](args)


if __name__ == "__main__":
    main()
