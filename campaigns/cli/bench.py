"""``sfrj bench``: the batched engine against the reference loop (docs/contracts.md §6).

Measured side by side in one process, after compilation, median of ``--repeats`` runs (with the
range), on the ``mc-alpha-eta`` shape (default 200 cases x 1000 steps, controller ``dmac``, the
shipped table):

* ``batch``: :func:`sfrj.loop.simulate`, the default gain (warm Hewer + certificate, SDA-30
  fallback; docs/controller.md §11), the batch split over every device (one per core on CPU);
* ``floor``: the same, but the gain never computed (``gain='none'``): plant + table + RLS +
  control law, what the loop costs without DMAC's gain (issue "Performance");
* ``one_device``: ``batch`` on one device (no split: what one core does);
* ``sda``: the same cases with SDA-30 at every step for every case (the gain the fast path
  replaces; ``--no-sda`` skips it);
* ``reference``: the same plant and controller stepped case by case in Python with direct
  Cantera equilibrium (:class:`surrogate.CanteraModel`) and ``scipy.linalg.solve_discrete_are``
  gains, on a small sample (``--ref-cases`` x ``--ref-steps``); its rate is case-steps per second.

End to end (``--no-e2e`` skips it), each a fresh ``sfrj`` process timed from outside, median
of ``--repeats`` (:func:`end_to_end`; ``benchmarks/bench_e2e.py`` runs the same rows for several
checkouts side by side):

* ``cli_start_s``: ``sfrj --help`` (and ``campaign_list_s``: ``sfrj campaign list``), next to
  ``numpy_import_s``: ``python -c "import numpy"``;
* ``campaign_cold_s``: ``sfrj campaign run mc-alpha-eta`` at the benchmark's shape (``--cases``,
  ``--steps``), histories on, with an empty compilation cache (a fresh ``SFRJ_CACHE_DIR``);
* ``campaign_warm_s``: the same again on the cache the cold run filled (what every later process
  pays); ``campaign_warm_vs_batch`` is its ratio to ``batch_s``.

Timings are wall-clock on a possibly shared machine: the JSON records the load average and the
process CPU time of each timed run.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..core.errors import BadInput


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmark the batched loop against the reference loop")
    p.add_argument("--json", action="store_true", help="print one JSON object last")
    p.add_argument("--cases", type=int, default=200, help="batch size [200]")
    p.add_argument("--steps", type=int, default=1000, help="steps per case [1000]")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per kernel [5]")
    p.add_argument("--ref-cases", type=int, default=2, help="reference loop cases [2]")
    p.add_argument("--ref-steps", type=int, default=100, help="reference loop steps [100]")
    p.add_argument("--no-sda", action="store_true", help="skip the SDA-30-every-step batch")
    p.add_argument("--no-e2e", action="store_true",
                   help="skip the end-to-end figures (start-up, cold and warm campaign)")
    p.set_defaults(func=run)


def _check(args) -> None:
    for name in ("cases", "steps", "repeats", "ref_cases", "ref_steps"):
        v = getattr(args, name)
        if v < 1:
            raise BadInput(f"--{name.replace('_', '-')}", v, "integers >= 1")


def _timed(fn, repeats: int):
    """(first call [s], list of (wall [s], cpu [s]) of ``repeats`` more calls)."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        runs.append((time.perf_counter() - t0, time.process_time() - c0))
    return first, runs, out


def _stats(runs, case_steps: int) -> dict:
    wall = [r[0] for r in runs]
    med = statistics.median(wall)
    return {"median_s": med, "min_s": min(wall), "max_s": max(wall),
            "cpu_median_s": statistics.median(r[1] for r in runs),
            "case_steps_per_s": case_steps / med}


def batch_benchmarks(n_cases: int, n_steps: int, repeats: int, sda: bool = True) -> dict:
    """Compile time and medians of the batched loop: batch, floor, one device, optionally SDA-30."""
    import jax

    # real compilations, not loads from the persistent cache (campaigns/model/jaxcache.py)
    cache_was = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        return _batch_benchmarks(n_cases, n_steps, repeats, sda)
    finally:
        jax.config.update("jax_enable_compilation_cache", cache_was)


def _batch_benchmarks(n_cases: int, n_steps: int, repeats: int, sda: bool) -> dict:
    import jax

    from sfrj import loop
    from surrogate import default_table

    from ..execution import engine

    eq = default_table()
    _, _, cases = engine.builtin_inputs(n_cases, n_steps)
    case_steps = n_cases * n_steps
    dmac = loop.PRESETS["dmac"]
    one_device = jax.jit(loop._simulate, static_argnames="cfg")  # the loop without the split
    variants = {"batch": (dmac, loop.simulate), "floor": (loop.replace(dmac, gain="none"),
                                                          loop.simulate),
                "one_device": (dmac, one_device)}
    if sda:
        variants["sda"] = (loop.replace(dmac, gain="sda"), loop.simulate)
    variants["effects"] = (dmac, loop.simulate)
    fx_cases, fxc = _with_every_effect(cases, n_steps)
    out = {}
    for name, (ccfg, fn) in variants.items():
        c_in = fx_cases if name == "effects" else cases
        cfg = loop.LoopConfig(n_steps=n_steps, controller=ccfg,
                              effects=fxc if name == "effects" else loop.EffectsConfig())
        jax.clear_caches()  # each variant's compile time on its own
        t0 = time.perf_counter()
        compiled = fn.lower(c_in, cfg, eq).compile()
        compile_s = time.perf_counter() - t0
        first, runs, res = _timed(lambda c=compiled, ci=c_in: c(ci, eq), repeats)
        st = _stats(runs, case_steps)
        st.update(compile_s=compile_s, first_run_s=first)
        if name != "floor":
            st["accepted_fraction"] = float(np.mean(np.asarray(res[0].gain_accepted)))
        out[name] = st
    return out


def _with_every_effect(cases, n_steps: int):
    """The ``effects`` kernel's inputs: the same cases with every effect on (a 23 -> 36 km
    climb, actuator with lag, rate limit and one step of delay, fuel lag, sensors with lag,
    delay and noise, an effectiveness and a throat fault at mid-run)."""
    import jax.numpy as jnp

    from sfrj import loop
    from sfrj.physics.effects import EffectsConfig, make_effect_params

    n = cases.command.shape[0]
    fxc = EffectsConfig(trajectory=True, actuator=True, actuator_delay=1, fuel_lag=True,
                        sensors=True, sensor_delay=(0, 0, 1), faults=("effectiveness", "throat"))
    eff = make_effect_params(n, tau_a=0.1, rate=10.0, k_e=1.0, kappa=1e-7, beta=0.3,
                             noise=[0.005, 0.02, 0.005], tau_s=[0.1, 0.0, 0.0],
                             fault_step=n_steps // 2, fault_ke=0.7, fault_throat=0.02)
    alt = jnp.broadcast_to(jnp.linspace(23e3, 36e3, n_steps), (n, n_steps))
    mach = jnp.broadcast_to(cases.params.mach[:, None], (n, n_steps))
    return loop.replace(cases, effects=eff, altitude_profile=alt, mach_profile=mach), fxc


# --- the reference: case by case in Python, Cantera and scipy (sfrj.reference) ---------------


def reference_rate(n_cases: int = 2, n_steps: int = 30) -> dict:
    """Case-steps per second of the reference loop (:func:`sfrj.reference.simulate_reference`:
    Cantera plant, scipy gains), and its thrust next to the batched loop's on the same cases (a
    sanity check, not a tolerance)."""
    from sfrj import loop
    from sfrj.reference import simulate_reference
    from surrogate import CanteraModel

    from ..execution import engine

    eq = CanteraModel()
    _, _, cases = engine.builtin_inputs(n_cases, n_steps)
    cfg = loop.LoopConfig(n_steps=n_steps).with_controller("dmac")
    ref = simulate_reference(cases, cfg, eq)
    fast = np.asarray(loop.simulate(cases, cfg, eq)[0].thrust)
    return {"case_steps_per_s": n_cases * n_steps / ref.elapsed_s, "cases": n_cases,
            "steps": n_steps, "elapsed_s": ref.elapsed_s,
            "max_rel_thrust_vs_batch_cantera": float(np.max(np.abs(fast - ref.thrust)
                                                            / ref.thrust))}


def reference_rate_subprocess(n_cases: int, n_steps: int) -> dict:
    """:func:`reference_rate` in a fresh process with single-threaded BLAS: on a loaded 2-core
    machine multithreaded OpenBLAS makes each 4x4 scipy DARE several times slower
    (benchmarks/bench_dare.py), which would flatter the speedup."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-m", "campaigns.cli.bench", str(n_cases), str(n_steps)],
                       env=env, capture_output=True, text=True, check=True)
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["blas_threads"] = 1
    return out


# --- end to end: fresh sfrj processes, timed from outside ---------------------------------------

#: what the ``sfrj`` console script runs (campaigns.cli:main), as a ``python -c`` program
SFRJ = "import sys; from campaigns.cli import main; sys.exit(main())"


def child_env(pythonpath: str | None = None, cache_dir: str | None = None) -> dict:
    """The environment of a timed ``sfrj`` process: our compilation cache in ``cache_dir`` (a
    JAX cache configured in the environment removed, so that cold means cold)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")
           and k not in ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                         "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "SFRJ_JAX_CACHE")}
    if pythonpath is not None:
        env["PYTHONPATH"] = pythonpath
    if cache_dir is not None:
        env["SFRJ_CACHE_DIR"] = cache_dir
    return env


def timed_process(argv: list[str], env: dict, cwd: str | None = None) -> dict:
    """Run ``argv``; its wall time, CPU time and peak RSS (``os.wait4``), and its stdout.
    A failure raises with its stderr's end."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        p = subprocess.Popen(argv, env=env, cwd=cwd, stdout=out, stderr=err)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        text, etext = out.read().decode(errors="replace"), err.read().decode(errors="replace")
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(argv[-6:])} exited {p.returncode}: {etext[-2000:]}")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime,
            "maxrss_bytes": ru.ru_maxrss * 1024, "stdout": text}


def sfrj_argv(*args: str) -> list[str]:
    return [sys.executable, "-c", SFRJ, *args]


def end_to_end(n_cases: int = 200, n_steps: int = 1000, repeats: int = 5,
               pythonpath: str | None = None, histories_none: bool = False) -> dict:
    """The end-to-end rows (module docstring), median of ``repeats`` each: start-up, then per
    repeat a cold campaign on a fresh cache and a warm one on the cache it filled."""
    if pythonpath is None:   # the processes import this very package, from any folder
        pythonpath = os.pathsep.join(
            [str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")])
    work = tempfile.mkdtemp(prefix="sfrj-bench-cwd-")
    try:
        return _end_to_end(n_cases, n_steps, repeats, pythonpath, histories_none, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _end_to_end(n_cases, n_steps, repeats, pythonpath, histories_none, cwd) -> dict:
    env = child_env(pythonpath)
    rows: dict[str, list[float]] = {"numpy_import_s": [], "cli_start_s": [],
                                    "campaign_list_s": [], "campaign_cold_s": [],
                                    "campaign_warm_s": []}
    if histories_none:
        rows["campaign_warm_histories_none_s"] = []
    for _ in range(repeats):
        rows["numpy_import_s"].append(
            timed_process([sys.executable, "-c", "import numpy"], env, cwd)["wall_s"])
        rows["cli_start_s"].append(timed_process(sfrj_argv("--help"), env, cwd)["wall_s"])
        rows["campaign_list_s"].append(timed_process(sfrj_argv("campaign", "list"),
                                                     env, cwd)["wall_s"])
    run = ["campaign", "run", "mc-alpha-eta", "--no-progress"]
    if (n_cases, n_steps) != (200, 1000):
        run += ["--cases", str(n_cases), "--set", f"steps={n_steps}",
                "--set", f"convergence.window={min(50, n_steps)}"]
    for _ in range(repeats):
        tmp = tempfile.mkdtemp(prefix="sfrj-bench-e2e-")
        try:
            cenv = child_env(pythonpath, cache_dir=os.path.join(tmp, "cache"))
            for key, extra in (("campaign_cold_s", []), ("campaign_warm_s", []),
                               ("campaign_warm_histories_none_s", ["--histories", "none"])):
                if key in rows:
                    out = os.path.join(tmp, key)
                    rows[key].append(timed_process(sfrj_argv(*run, *extra, "--out", out),
                                                   cenv, cwd)["wall_s"])
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    out = {k: statistics.median(v) for k, v in rows.items()}
    out["runs"] = rows
    out["cli_start_vs_numpy"] = out["cli_start_s"] / out["numpy_import_s"]
    return out


def bench(n_cases=200, n_steps=1000, repeats=5, ref_cases=2, ref_steps=100, sda=True,
          e2e=True) -> dict:
    """Everything ``sfrj bench --json`` reports (see the module docstring)."""
    import jax

    from sfrj import loop

    t0 = time.perf_counter()
    b = batch_benchmarks(n_cases, n_steps, repeats, sda=sda)
    ref = reference_rate_subprocess(ref_cases, ref_steps)
    rate = b["batch"]["case_steps_per_s"]
    out = {
        "batch_case_steps_per_s": rate,
        "reference_case_steps_per_s": ref["case_steps_per_s"],
        "speedup": rate / ref["case_steps_per_s"],
        "compile_s": b["batch"]["compile_s"],
        "floor_case_steps_per_s": b["floor"]["case_steps_per_s"],
        "batch_s": b["batch"]["median_s"],
        "floor_s": b["floor"]["median_s"],
        "one_device_s": b["one_device"]["median_s"],
        "effects_s": b["effects"]["median_s"],
        "effects_vs_batch": b["effects"]["median_s"] / b["batch"]["median_s"],
        "devices": jax.device_count(), "split": loop.shard_count(n_cases),
        "cases": n_cases, "steps": n_steps, "repeats": repeats,
        "kernels": b, "reference": ref,
        "device": str(jax.devices()[0]), "cpus": os.cpu_count(),
        "loadavg": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "wall_s": None,
    }
    if sda:
        out["sda_s"] = b["sda"]["median_s"]
        out["sda_case_steps_per_s"] = b["sda"]["case_steps_per_s"]
        out["speedup_vs_sda"] = b["sda"]["median_s"] / b["batch"]["median_s"]
    if e2e:
        e = end_to_end(n_cases, n_steps, repeats)
        runs = e.pop("runs")
        out.update(e)
        out["campaign_warm_vs_batch"] = e["campaign_warm_s"] / out["batch_s"]
        out["end_to_end_runs"] = runs
    out["wall_s"] = time.perf_counter() - t0
    return out


def _table(r: dict) -> str:
    lines = [f"{'kernel':<10} {'median s':>9} {'range s':>15} {'cpu s':>7} {'case-steps/s':>13}"
             f" {'compile s':>9}"]
    for name, st in r["kernels"].items():
        lines.append(f"{name:<10} {st['median_s']:9.3f} {st['min_s']:7.3f}-{st['max_s']:<7.3f} "
                     f"{st['cpu_median_s']:7.3f} {st['case_steps_per_s']:13.0f} "
                     f"{st['compile_s']:9.2f}")
    ref = r["reference"]
    lines.append(f"{'reference':<10} {ref['elapsed_s']:9.3f} {'':>15} {'':>7} "
                 f"{ref['case_steps_per_s']:13.0f}   ({ref['cases']} x {ref['steps']}, Cantera "
                 f"+ scipy)")
    lines.append(f"speedup batch/reference: {r['speedup']:.0f}x"
                 + (f"; batch vs SDA-30 every step: {r['speedup_vs_sda']:.1f}x"
                    if "speedup_vs_sda" in r else ""))
    if "campaign_warm_s" in r:
        lines.append(f"end to end: sfrj --help {r['cli_start_s']:.2f} s (import numpy "
                     f"{r['numpy_import_s']:.2f} s), campaign list {r['campaign_list_s']:.2f} s, "
                     f"campaign cold {r['campaign_cold_s']:.1f} s, warm {r['campaign_warm_s']:.1f}"
                     f" s ({r['campaign_warm_vs_batch']:.1f}x the batch)")
    lines.append(f"load average {r['loadavg']}, {r['cpus']} CPUs, {r['device']} "
                 f"(batch split over {r['split']} of {r['devices']} devices)")
    return "\n".join(lines)


def run(args) -> int:
    from ._output import emit_json

    _check(args)
    r = bench(args.cases, args.steps, args.repeats, args.ref_cases, args.ref_steps,
              sda=not args.no_sda, e2e=not args.no_e2e)
    print(_table(r))
    if args.json:
        emit_json(r)
    return 0


if __name__ == "__main__":  # the reference loop's own process (reference_rate_subprocess)
    import sfrj  # noqa: F401  (float64)

    print(json.dumps(reference_rate(int(sys.argv[1]), int(sys.argv[2]))))
