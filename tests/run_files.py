"""``make test``: the suite, one pytest process per test file (``python tests/run_files.py``).

Why not one pytest process: on this project's 2-core CI machines the long-lived suite process
crashed inside XLA's compiler (SIGSEGV / SIGABRT in ``backend_compile_and_load``) after ~260
tests, in ``tests/test_plant.py``, reproducibly from the same prefix of files and never when that
file runs alone (JAX 0.10.2, CPU; the native stack is in the issue notes). Until the cause is
found, every file runs in a fresh interpreter, so one file's accumulated XLA state cannot crash
another's, and a crash fails its own file only (named, with its output) while the rest still run.

Options: ``-j N`` files at a time (default 1: the tests' timeouts were set for one file at a
time on 2 cores); ``-k``/other pytest options after ``--`` go to every file; ``FILES`` (default
every ``tests/test_*.py``). Exit status 0 iff every file passed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(path: Path, extra: list[str]) -> tuple[Path, int, str, float]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", str(path.relative_to(ROOT)),
                        *extra], cwd=ROOT, capture_output=True, text=True)
    return path, p.returncode, p.stdout + p.stderr, time.perf_counter() - t0


def _summary(out: str) -> str:
    lines = [line for line in out.strip().splitlines() if line.strip()]
    return lines[-1].strip("= ") if lines else "(no output)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-j", "--jobs", type=int, default=1)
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
    # a thread per running file: each only waits on its subprocess (no JAX in this process)
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        for path, rc, out, dt in pool.map(lambda f: _run(f, extra), files):
            name = path.relative_to(ROOT)
            # 5: no tests collected (e.g. every test deselected by -k)
            ok = rc in (0, 5)
            print(f"{'ok  ' if ok else 'FAIL'} {name}  ({dt:.0f} s)  {_summary(out)}", flush=True)
            if not ok:
                failed.append(str(name))
                print(out, flush=True)
    total = time.perf_counter() - t0
    print(f"{len(files) - len(failed)}/{len(files)} test files passed in {total:.0f} s"
          + (": failed " + ", ".join(failed) if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
