"""Shared fixtures and helpers (imported as ``from conftest import ...``). JAX runs in float64
(enabled by importing sfrj)."""

import json
import os
import shutil
import subprocess
import sys

# The persistent compilation cache of the suite run (tests/run_files.py sets SFRJ_TEST_CACHE):
# a program another file compiled is loaded, not compiled again (results are bitwise the same).
# Without it (pytest run by hand) the test process uses no persistent cache. The crashes that
# once kept it off were the executables' memory maps (campaigns/model/jaxcache.py, MEMO_MAX), not the
# cache. Subprocess tests (the CLI, test_jaxcache, test_readme) keep their own cache settings.
import jax as _jax  # noqa: E402
import pytest

import sfrj as _sfrj  # noqa: F401  (the import enables float64; `sfrj` below is the CLI)

#: the suite run's shared compilation cache (None: pytest run alone)
SUITE_CACHE = (os.path.join(os.environ["SFRJ_TEST_CACHE"], "jax")
               if os.environ.get("SFRJ_TEST_CACHE") else None)
if SUITE_CACHE:
    _jax.config.update("jax_compilation_cache_dir", SUITE_CACHE)
    _jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
else:
    _jax.config.update("jax_enable_compilation_cache", False)

# --- profile (benchmarks/profile_compile.py suite): with SFRJ_PROFILE_DIR set, each test file's
# process records JAX's compile events and writes them to DIR/<file>.json at the end
_PROFILE = os.environ.get("SFRJ_PROFILE_DIR")
if _PROFILE:
    import time as _time

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    from profile_compile import Recorder as _Recorder

    _RECORDER = _Recorder(fingerprints=bool(os.environ.get("SFRJ_PROFILE_FINGERPRINTS")))
    _T0 = _time.perf_counter()
    _TESTS: dict = {}  # per test: wall seconds (setup + call + teardown), compile seconds, programs

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        t, before = _time.perf_counter(), _RECORDER.snapshot()
        yield
        after = _RECORDER.snapshot()
        _TESTS[item.nodeid] = {
            "wall_s": _time.perf_counter() - t,
            "compile_s": (after["seconds"].get("compile", 0.0)
                          - before["seconds"].get("compile", 0.0)),
            "programs": len(after["compiles"]) - len(before["compiles"])}

    def pytest_sessionfinish(session, exitstatus):
        files = sorted({os.path.basename(str(item.fspath)) for item in session.items})
        name = files[0] if len(files) == 1 else "session"
        out = {"file": name, "wall_s": _time.perf_counter() - _T0, "exit": int(exitstatus),
               **_RECORDER.snapshot(), "tests": _TESTS}
        os.makedirs(_PROFILE, exist_ok=True)
        with open(os.path.join(_PROFILE, name.replace(".py", ".json")), "w") as fh:
            json.dump(out, fh)


@pytest.fixture(scope="module")
def cases():
    """The 4 command-step cases (95 N then 105 N over 80 steps, MC1 draws of seed 1, 28-33 km)
    of the loop-against-reference twins (test_reference, test_dmac_incr, test_dmac_lag); a module
    that needs other cases defines its own ``cases`` (test_baselines)."""
    import numpy as np

    from sfrj import loop

    rng = np.random.default_rng(1)
    n = 4
    cmd = np.repeat([[95.0] * 40 + [105.0] * 40], n, axis=0)
    return loop.make_cases(command=cmd, alpha=rng.normal(4.44e-7, 4.44e-8, n),
                           eta_c=rng.normal(0.75, 0.05, n), altitude=[28e3, 30e3, 31e3, 33e3])


@pytest.fixture(scope="session")
def cantera_eq():
    from surrogate import CanteraModel

    return CanteraModel()


@pytest.fixture
def small_tmpfs(tmp_path):
    """``mount(size)``: a freshly mounted tmpfs of ``size`` (e.g. "1m") under ``tmp_path``, a
    disk that fills up (and can be remounted read-only) for root too; unmounted afterwards.
    Skips where this machine gives no mount rights."""
    mounted = []

    def mount(size: str):
        if os.geteuid() != 0 or shutil.which("mount") is None:
            pytest.skip("mounting a tmpfs needs root")
        mnt = tmp_path / f"mnt{len(mounted)}"
        mnt.mkdir()
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)],
                           capture_output=True, text=True)
        if p.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip()}")
        mounted.append(mnt)
        return mnt

    yield mount
    for mnt in mounted:
        subprocess.run(["umount", str(mnt)], check=False)


def fill_disk(mnt, leave: int = 0) -> None:
    """Fill the filesystem at ``mnt`` to ENOSPC (file ``filler``), then free ``leave`` bytes."""
    path = os.path.join(mnt, "filler")
    with open(path, "ab", buffering=0) as fh:
        try:
            while True:
                fh.write(b"\0" * 4096)
        except OSError as exc:
            assert exc.errno == 28, exc
    os.truncate(path, max(os.path.getsize(path) - leave, 0))


# --- the shipped table -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def table():
    """The shipped equilibrium table (``surrogate.default_table()``, cached by the package)."""
    from surrogate import default_table

    return default_table()


# --- the CLI, in process and as a subprocess ---------------------------------------------------
#: the documented fault hook of campaigns/execution/runner.py; never inherited by a test's subprocesses
KILL = "SFRJ_FAULT_KILL_CHUNK"


def main_rc(argv) -> int:
    """``campaigns.cli.main(argv)``, with argparse's own usage errors (SystemExit) turned into
    their exit code."""
    from campaigns.cli import main

    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


def cli(*args, rc=0):
    """``sfrj ARGS...`` in this process (:func:`main_rc`, stdout and stderr captured): for the
    commands that only read and write results (summary, query, plot, status), where the process
    boundary is not what a test checks and a subprocess would add its start-up (~2-5 s of
    imports) to every call. Asserts the exit status is ``rc``; returns an object with
    ``returncode``, ``stdout`` and ``stderr``, as :func:`sfrj` does."""
    import contextlib
    import io
    from types import SimpleNamespace

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main_rc([str(a) for a in args])
    assert code == rc, f"rc={code}\nstdout:\n{out.getvalue()}\nstderr:\n{err.getvalue()}"
    return SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())


def last_json(out: str) -> dict:
    """The JSON object on the last line of a command's stdout."""
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def env(tmp_path_factory):
    """The environment of every ``sfrj`` subprocess: one persistent JAX compilation cache for the
    session, or for the whole suite run (``SUITE_CACHE``: each batch shape compiles once; results
    are bitwise the same with or without it), storing every program, and no fault hook."""
    cache = SUITE_CACHE or tmp_path_factory.mktemp("jax-cache")
    e = {k: v for k, v in os.environ.items() if k != KILL}
    e.update(JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
             JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return e


#: ``python -c`` prefix that caps the file size (RLIMIT_FSIZE, bytes: its first argument) of its
#: own process, then runs ``python -m campaigns.cli`` with the rest
_FSIZE_CLI = ("import resource, runpy, sys; n = int(sys.argv.pop(1)); "
              "resource.setrlimit(resource.RLIMIT_FSIZE, (n, n)); "
              "runpy.run_module('campaigns.cli', run_name='__main__', alter_sys=True)")


#: the unprivileged user a root test process runs a child as (``sfrj(..., as_nobody=True)``)
NOBODY = 65534


def unprivileged_prefix() -> list[str]:
    """The command prefix that runs a child as :data:`NOBODY` (util-linux ``setpriv``): empty
    for a normal user; skips where root has no ``setpriv``."""
    if os.geteuid() != 0:
        return []
    tool = shutil.which("setpriv")
    if tool is None:
        pytest.skip("running a child as an unprivileged user needs util-linux setpriv")
    return [tool, f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups", "--"]


def sfrj(env, *args, rc=0, timeout=400, extra_env=None, fsize_limit=None, as_nobody=False):
    """Run ``sfrj ARGS...`` (``python -m campaigns.cli``) in ``env`` (+ ``extra_env``); assert its
    exit status is ``rc`` (a negative one: killed by that signal) and return the completed
    process. ``fsize_limit``: the process may write no file past that many bytes (set by the
    child itself: a ``preexec_fn`` would fork this JAX-threaded process, which JAX warns of).
    ``as_nobody``: the child runs as an unprivileged user (:func:`unprivileged_prefix`), so
    that file permissions stop it even where the tests run as root."""
    cmd = ([sys.executable, "-c", _FSIZE_CLI, str(fsize_limit)] if fsize_limit is not None
           else [sys.executable, "-m", "campaigns.cli"])
    if as_nobody:
        cmd = [*unprivileged_prefix(), *cmd]
    p = subprocess.run([*cmd, *args], env={**env, **(extra_env or {})}, capture_output=True,
                       text=True, timeout=timeout)
    assert p.returncode == rc, f"rc={p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    return p


def assert_same_results(a, b):
    """The campaigns in directories ``a`` and ``b`` are complete and bit-identical, and ``b``
    holds every case of its spec once (with its whole history, where histories are kept)."""
    import pandas as pd

    from campaigns.api import load

    ca, cb = load(a), load(b)
    assert ca.complete and cb.complete
    n = cb.spec["cases"]
    assert cb.cases["case_id"].tolist() == list(range(n))            # every case, once
    pd.testing.assert_frame_equal(ca.cases, cb.cases, check_exact=True)
    if cb.spec["histories"] == "all":
        h = cb.histories()
        assert not h.duplicated(["case_id", "k"]).any() and len(h) == n * cb.spec["steps"]
        pd.testing.assert_frame_equal(ca.histories(), h, check_exact=True)
