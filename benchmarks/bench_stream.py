"""Benchmark: a large Monte Carlo streamed to Parquet (issue "Performance": 10^5 cases x 1000
steps in <= 15 min on 2 cores, peak memory <= 4 GB). Not part of the test suite.

Runs ``mc-alpha-eta`` with ``--cases`` cases (default 10^5) through the campaign runner into a
results directory, the chunk size from :func:`campaigns.core.memory.default_chunk_size` unless given,
and reports wall time, case rate and the peak RSS of this process and its children.

Usage: ``python benchmarks/bench_stream.py [--cases 100000] [--chunk N] [--histories none]
[--out DIR] [--backend local] [--jobs N]``
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import tempfile
import time
from pathlib import Path


def _peak_rss_bytes() -> dict:
    # ru_maxrss is in KiB on Linux
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    return {"self": own, "children": kids}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--histories", default="none", choices=["none", "all"])
    ap.add_argument("--backend", default="local")
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    import campaigns
    from campaigns.core.memory import default_chunk_size

    jobs = 1 if args.backend == "local" else (args.jobs or 2)
    chunk = args.chunk or default_chunk_size(args.steps, args.histories, jobs=jobs)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="sfrj-stream-"))
    t0 = time.perf_counter()
    c = campaigns.run("mc-alpha-eta", out=out, cases=args.cases, chunk=chunk,
                      histories=args.histories, progress=False, backend=args.backend,
                      **({"jobs": args.jobs} if args.jobs else {}))
    wall = time.perf_counter() - t0
    s = c.summary()
    size = sum(f.stat().st_size for f in out.rglob("*.parquet"))
    r = {"cases": args.cases, "steps": args.steps, "chunk": chunk, "histories": args.histories,
         "backend": args.backend, "wall_s": wall, "cases_per_s": args.cases / wall,
         "case_steps_per_s": args.cases * args.steps / wall, "peak_rss_bytes": _peak_rss_bytes(),
         "parquet_bytes": size, "rate": s["rate"], "complete": s["complete"], "out": str(out)}
    print(json.dumps(r))
    if not args.out:
        shutil.rmtree(out, ignore_errors=True)
    return r


if __name__ == "__main__":
    main()
