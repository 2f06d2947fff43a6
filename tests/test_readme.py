"""The README's examples run as written.

- Every ```` ```console ```` block is a job: its lines starting with ``$ sfrj`` run in order, in a
  fresh temporary directory of their own, with the venv's ``sfrj`` (next to this interpreter).
  A command must exit 0, or 1 where its line ends with a ``# exit 1`` comment (a check that is
  meant to fail). Other lines are sample output and are not compared.
- The ```` ```python ```` block under "Python API" is a job too: it runs as a script.
- ```` ```sh ```` and ```` ```toml ```` blocks are documentation only (full-size runs, clusters).

A block preceded by ``<!-- continues -->`` joins the previous block's job (same directory).
The jobs run two at a time in one module-scoped fixture (``SFRJ_README_JOBS``, default 2), with
one shared persistent JAX compilation cache; each job's test reports its own commands. The
README's examples are themselves small (``--cases 8 --set steps=200``), so nothing is appended
to them.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SFRJ = Path(sys.executable).with_name("sfrj")
#: per command [s]; the slowest is a campaign run (JAX compilation, 10-40 s by load)
COMMAND_TIMEOUT = 300
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.S | re.M)
EXIT1 = re.compile(r"#\s*exit 1\b")


CONTINUES = "<!-- continues -->"


def _blocks(kind: str) -> list[tuple[str, bool]]:
    """``(body, continues)`` of the README's fenced blocks of language ``kind``."""
    text = README.read_text()
    return [(m.group(2), text[: m.start()].rstrip().endswith(CONTINUES))
            for m in FENCE.finditer(text) if m.group(1) == kind]


def _commands(body: str) -> list[tuple[str, int]]:
    """``(command line, expected exit status)`` of the ``$ sfrj`` lines of a console block
    (a trailing backslash continues a line)."""
    out, pending = [], ""
    for raw in body.splitlines():
        line = raw.rstrip()
        if pending:
            pending += " " + line.rstrip("\\").strip()
            if not line.endswith("\\"):
                out.append(pending)
                pending = ""
            continue
        if line.startswith("$ sfrj"):
            text = line[2:]
            if text.endswith("\\"):
                pending = text.rstrip("\\").strip()
            else:
                out.append(text)
    return [(cmd, 1 if EXIT1.search(cmd) else 0) for cmd in out]


def _jobs() -> dict[str, list]:
    jobs: dict = {}
    last = None
    for i, (body, continues) in enumerate(_blocks("console")):
        cmds = _commands(body)
        if not cmds:
            continue
        if continues and last is not None:
            jobs[last].extend(cmds)  # same directory, after the previous block
            continue
        first = shlex.split(cmds[0][0], comments=True)
        last = f"console{i}-{'-'.join(first[1:3])}"
        jobs[last] = list(cmds)
    for i, (body, _) in enumerate(_blocks("python")):
        if "import campaigns" in body:
            jobs[f"python{i}-api"] = body
    return jobs


JOBS = _jobs()


def _env(cache: Path) -> dict:
    env = dict(os.environ)
    env["PATH"] = f"{SFRJ.parent}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("MPLBACKEND", "Agg")
    # one persistent JAX compilation cache for all commands: a program several commands compile
    # (the plant at one point, the 8-case batch) is compiled once; in a suite run
    # (tests/run_files.py) the suite's, which the other files' CLI subprocesses use too
    # (tests/conftest.py ``env``), as they already share the exported programs of SFRJ_CACHE_DIR
    from conftest import SUITE_CACHE

    env["JAX_COMPILATION_CACHE_DIR"] = SUITE_CACHE or str(cache)
    return env


def _run_job(name: str, job, workdir: Path) -> list[dict]:
    cwd = workdir / name
    cwd.mkdir()
    if isinstance(job, str):  # a python block
        script = cwd / "snippet.py"
        script.write_text(job)
        steps = [([sys.executable, str(script)], 0, "python snippet.py")]
    else:
        steps = [([str(SFRJ)] + shlex.split(cmd, comments=True)[1:], rc, cmd)
                 for cmd, rc in job]
    results = []
    for argv, expected, shown in steps:
        t0 = time.perf_counter()
        try:
            p = subprocess.run(argv, cwd=cwd, env=_env(workdir / "jax-cache"),
                               capture_output=True, text=True, timeout=COMMAND_TIMEOUT)
            rc, out, err = p.returncode, p.stdout, p.stderr
        except subprocess.TimeoutExpired as exc:
            rc, out, err = "timeout", str(exc.stdout or ""), str(exc.stderr or "")
        results.append({"cmd": shown, "expected": expected, "rc": rc, "stdout": out,
                        "stderr": err, "s": time.perf_counter() - t0})
        if rc != expected:
            break  # later commands of the block may depend on this one
    return results


@pytest.fixture(scope="module")
def ran(request, tmp_path_factory):
    wanted = [item.callspec.params["name"] for item in request.session.items
              if getattr(item, "originalname", "") == "test_readme_job"]
    workdir = tmp_path_factory.mktemp("readme")
    jobs = max(1, int(os.environ.get("SFRJ_README_JOBS", "2")))
    with ThreadPoolExecutor(jobs) as pool:
        futures = {n: pool.submit(_run_job, n, JOBS[n], workdir) for n in wanted}
        return {n: f.result() for n, f in futures.items()}


def test_readme_keeps_the_two_commands():
    text = README.read_text()
    head = text[: text.index("## ")]
    assert "make demo    # creates .venv, installs, runs the main job" in head
    assert ("make test    # creates .venv, installs with the test extra, runs ruff and pytest"
            in head)


def test_readme_has_examples():
    names = " ".join(JOBS)
    for group in ("plant", "campaign-list", "table-info", "python"):
        assert group in names, f"no README example job for {group!r}: {sorted(JOBS)}"
    cmds = [c for job in JOBS.values() if isinstance(job, list) for c, _ in job]
    for sub in ("plant", "envelope", "table info", "table check", "table build",
                "campaign list", "campaign run", "campaign resume", "results summary",
                "results query", "results sql", "plot"):
        assert any(c.startswith(f"sfrj {sub}") for c in cmds), f"no README example of {sub}"


def test_readme_figure_exists():
    for ref in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", README.read_text()):
        path = ROOT / ref
        assert path.is_file(), f"README figure {ref} is missing"
        assert path.stat().st_size < 400_000, f"README figure {ref} is too large"


@pytest.mark.parametrize("name", list(JOBS))
def test_readme_job(name, ran):
    report = []
    for r in ran[name]:
        report.append(f"$ {r['cmd']}  -> exit {r['rc']} ({r['s']:.1f} s)")
        if r["rc"] != r["expected"]:
            pytest.fail("\n".join(report) + f"\nexpected exit {r['expected']}\n--- stdout\n"
                        f"{r['stdout'][-2000:]}\n--- stderr\n{r['stderr'][-3000:]}",
                        pytrace=False)
    print("\n".join(report))
