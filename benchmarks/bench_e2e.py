"""Benchmark: what a user waits for (issue 17), every row of its table in one run, for one or
several checkouts side by side (``--tree``, interleaved run by run so that load on a shared
machine hits them alike). Not part of the test suite.

Rows, each a fresh process timed from outside (wall time, median of ``--repeats``):

``numpy``          ``python -c "import numpy"`` (the yardstick of the start-up goal)
``help``           ``sfrj --help``
``list``           ``sfrj campaign list``
``cold``           ``sfrj campaign run mc-alpha-eta`` with an empty compilation cache
``warm``           the same again on the cache the cold run filled
``warm_none``      the same with ``--histories none``
``big``            ``sfrj campaign run mc-alpha-eta --cases N --histories none`` (``--big-cases
                   N``; once per tree; its peak RSS, file count and bytes too)
``kernel``         ``sfrj bench``'s batch and floor kernels (``--kernel``: batch_s, floor_s,
                   compile_s), for the warm/batch ratio

``sfrj`` is run as the console script runs it (``python -c "from campaigns.cli import main;
main()"``) with ``PYTHONPATH`` set to the tree. Usage::

    python benchmarks/bench_e2e.py [--tree PATH ...] [--repeats 5] [--kernel] [--big-cases N]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from campaigns.cli.bench import child_env, sfrj_argv, timed_process  # noqa: E402

RUN = ["campaign", "run", "mc-alpha-eta", "--no-progress"]


def _kernel(tree: str, repeats: int, cwd: str) -> dict:
    args = ["bench", "--json", "--no-sda", "--ref-cases", "1", "--ref-steps", "10",
            "--repeats", str(repeats)]
    env = child_env(tree)
    try:
        r = timed_process(sfrj_argv(*args, "--no-e2e"), env, cwd)
    except RuntimeError:                       # a checkout whose bench has no --no-e2e
        r = timed_process(sfrj_argv(*args), env, cwd)
    out = json.loads(r["stdout"].strip().splitlines()[-1])
    return {k: out[k] for k in ("batch_s", "floor_s", "one_device_s", "compile_s")}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", action="append", default=None,
                    help="checkout to measure (repeatable; default this one)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--kernel", action="store_true", help="also sfrj bench's batch kernel")
    ap.add_argument("--big-cases", type=int, default=0, help="the big streamed run's cases")
    ap.add_argument("--rows", default="numpy,help,list,cold,warm,warm_none",
                    help="comma-separated rows to measure")
    args = ap.parse_args(argv)
    trees = args.tree or [str(ROOT)]
    rows = args.rows.split(",")
    runs: dict = {t: {r: [] for r in rows} for t in trees}
    tmp = Path(tempfile.mkdtemp(prefix="sfrj-e2e-"))
    try:
        for i in range(args.repeats):
            for t, tree in enumerate(trees):
                env = child_env(tree)
                # cwd: a neutral folder (python -c puts the cwd first on sys.path, ahead of
                # PYTHONPATH: run from a checkout, every tree would import that checkout)
                cwd = str(tmp)
                for row, argv_ in (("numpy", [sys.executable, "-c", "import numpy"]),
                                   ("help", sfrj_argv("--help")),
                                   ("list", sfrj_argv("campaign", "list"))):
                    if row in rows:
                        runs[tree][row].append(timed_process(argv_, env, cwd)["wall_s"])
                cache = tmp / f"cache-{t}-{i}"
                cenv = child_env(tree, cache_dir=str(cache))
                for row, extra in (("cold", []), ("warm", []),
                                   ("warm_none", ["--histories", "none"])):
                    if row in rows:
                        out = tmp / f"out-{t}-{i}-{row}"
                        runs[tree][row].append(
                            timed_process(sfrj_argv(*RUN, *extra, "--out", str(out)),
                                          cenv, cwd)["wall_s"])
                        shutil.rmtree(out, ignore_errors=True)
                shutil.rmtree(cache, ignore_errors=True)
        result: dict = {"repeats": args.repeats, "cpus": os.cpu_count(),
                        "loadavg_end": os.getloadavg(), "trees": {}}
        for tree in trees:
            med = {r: statistics.median(v) for r, v in runs[tree].items() if v}
            res = {"median_s": med, "runs_s": runs[tree]}
            if "help" in med and "numpy" in med:
                res["help_vs_numpy"] = med["help"] / med["numpy"]
            if "list" in med and "numpy" in med:
                res["list_vs_numpy"] = med["list"] / med["numpy"]
            if args.kernel:
                res["kernel"] = _kernel(tree, args.repeats, str(tmp))
                if "warm" in med:
                    res["warm_vs_batch"] = med["warm"] / res["kernel"]["batch_s"]
            if args.big_cases:
                out = tmp / "big"
                cache = tmp / "cache-big"
                r = timed_process(sfrj_argv(*RUN, "--cases", str(args.big_cases), "--histories",
                                            "none", "--out", str(out)),
                                  child_env(tree, cache_dir=str(cache)), str(tmp))
                files = list(out.rglob("*.parquet"))
                res["big"] = {"cases": args.big_cases, "wall_s": r["wall_s"],
                              "peak_rss_bytes": r["maxrss_bytes"], "files": len(files),
                              "parquet_bytes": sum(f.stat().st_size for f in files)}
                shutil.rmtree(out, ignore_errors=True)
                shutil.rmtree(cache, ignore_errors=True)
            result["trees"][tree] = res
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for tree, res in result["trees"].items():
        print(f"== {tree}")
        for row, v in res["runs_s"].items():
            if v:
                print(f"  {row:<10} median {statistics.median(v):7.2f} s   "
                      f"range {min(v):.2f}-{max(v):.2f}")
        for k in ("help_vs_numpy", "list_vs_numpy", "warm_vs_batch", "kernel", "big"):
            if k in res:
                print(f"  {k}: {res[k]}")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
