"""``make test``: the suite, one pytest process per test file (``python tests/run_files.py``).

Why not one pytest process: on this project's 2-core CI machines the long-lived suite process
crashed inside XLA's compiler (SIGSEGV / SIGABRT in ``backend_compile_and_load``) after ~260
tests. The cause was found later: every XLA CPU executable maps ~900 memory regions, and a
process that keeps many runs past Linux's ``vm.max_map_count`` (campaigns/model/jaxcache.py,
MEMO_MAX). A fresh interpreter per file bounds what one process keeps, and a crash fails its
own file only (named, with its output) while the rest still run; so it stays.

What the files share: one persistent JAX compilation cache for the run (``SFRJ_TEST_CACHE``, a
temporary folder unless set; ``tests/conftest.py`` turns it on in each test process and for the
CLI subprocesses), so a program that several files compile is compiled once; results are
bitwise the same with or without it. ``SFRJ_CACHE_DIR`` points there too, so no test touches
the user's own cache.

Options: ``-j N`` files at a time (default 2: XLA compiles a program on one thread, and the
suite is mostly compilation, so two files keep both cores of a 2-core machine busy; the
longest files start first); ``-k``/other pytest options after ``--`` go to every file;
``FILES`` (default every ``tests/test_*.py``). Exit status 0 iff every file passed; a file
that collects no test fails (pytest's exit 5), unless ``-k`` or ``-m`` deselected its tests.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: each file's last wall time (an ignored file), to start the longest files first
DURATIONS = ROOT / ".venv" / ".test-durations.json"


def _run(path: Path, extra: list[str], env: dict) -> tuple[Path, int, str, float]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", str(path.relative_to(ROOT)),
                        *extra], cwd=ROOT, capture_output=True, text=True, env=env)
    return path, p.returncode, p.stdout + p.stderr, time.perf_counter() - t0


def _order(files: list[Path]) -> list[Path]:
    """Longest first (the last run's times; else the larger file first), so that two workers
    finish together."""
    try:
        last = json.loads(DURATIONS.read_text())
    except (OSError, ValueError):
        last = {}
    return sorted(files, key=lambda f: (-last.get(f.name, 0.0), -f.stat().st_size))


def _summary(out: str) -> str:
    lines = [line for line in out.strip().splitlines() if line.strip()]
    return lines[-1].strip("= ") if lines else "(no output)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-j", "--jobs", type=int, default=2)
    ap.add_argument("files", nargs="*")
    argv = list(sys.argv[1:] if argv is None else argv)
    # everything after "--" goes to pytest as is (``-k EXPR`` would otherwise leave EXPR as a file)
    cut = argv.index("--") if "--" in argv else len(argv)
    args, extra = ap.parse_known_args(argv[:cut])
    extra = [*extra, *argv[cut + 1:]]
    files = ([Path(f).resolve() for f in args.files] if args.files
             else sorted((ROOT / "tests").glob("test_*.py")))
    t0 = time.perf_counter()
    failed = []
    env = dict(os.environ)
    own_cache = "SFRJ_TEST_CACHE" not in env
    if own_cache:
        env["SFRJ_TEST_CACHE"] = tempfile.mkdtemp(prefix="sfrj-test-cache-")
    env.setdefault("SFRJ_CACHE_DIR", os.path.join(env["SFRJ_TEST_CACHE"], "sfrj"))
    # 5: no tests collected; fine only where -k or -m deselected them on purpose
    selecting = any(a in ("-k", "-m") or a.startswith(("-k=", "-m=")) for a in extra)
    times = {}
    try:
        # a thread per running file: each only waits on its subprocess (no JAX in this process)
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            for path, rc, out, dt in pool.map(lambda f: _run(f, extra, env), _order(files)):
                name = path.relative_to(ROOT)
                ok = rc == 0 or (rc == 5 and selecting)
                times[path.name] = dt
                print(f"{'ok  ' if ok else 'FAIL'} {name}  ({dt:.0f} s)  {_summary(out)}",
                      flush=True)
                if not ok:
                    failed.append(str(name))
                    print(out, flush=True)
    finally:
        if own_cache:
            shutil.rmtree(env["SFRJ_TEST_CACHE"], ignore_errors=True)
    if not args.files and not extra:
        try:
            DURATIONS.write_text(json.dumps(times))
        except OSError:
            pass
    total = time.perf_counter() - t0
    print(f"{len(files) - len(failed)}/{len(files)} test files passed in {total:.0f} s"
          + (": failed " + ", ".join(failed) if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
