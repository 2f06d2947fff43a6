"""A controller of your own, without touching the package (issue 23 item 4,
docs/own-controller.md): ``--controller module:NAME``, the ``sfrj.controllers`` entry points,
and never code a spec names.

Every run is a real ``sfrj`` subprocess on the example of ``examples/mrac.py`` (a
model-reference adaptive controller, MIT rule), at one shape (4 cases x 60 steps, compiled
once for the session through the shared compilation cache):

- it runs from the repository root as ``examples.mrac:MRAC`` and converges the mc-alpha-eta
  draws; the joblib backend (worker processes, which inherit the name) gives the same cases
  bitwise;
- installed as an entry point (a real ``*.dist-info/entry_points.txt`` on the path) a spec may
  name it;
- a spec that names a ``module:NAME`` is refused *without importing it* (the module writes a
  marker file on import: it must not exist), and so is a resume of a campaign that names one,
  unless the user names it again with ``--controller``;
- bad controllers (not a UserController, a vector u, a state that changes its structure) are
  refused before any work with exit 2 and one line saying what is wrong.
"""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import pandas as pd
import pytest
from conftest import sfrj

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--cases", "4", "--set", "steps=60", "--set", "convergence.window=10", "--no-progress"]


def _cwd_env(env, cwd: Path, pythonpath: str | None = None) -> dict:
    e = dict(env)
    e.pop("SFRJ_CONTROLLERS", None)
    if pythonpath:
        e["PYTHONPATH"] = pythonpath
    return e


def run(env, cwd, *args, rc=0, pythonpath=None):
    """``sfrj ARGS`` in directory ``cwd`` (the user's current directory)."""
    old = os.getcwd()
    os.chdir(cwd)
    try:
        return sfrj(_cwd_env(env, cwd, pythonpath), *args, rc=rc)
    finally:
        os.chdir(old)


def one_line(p) -> str:
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    return lines[0]


@pytest.fixture(scope="module")
def mrac_run(env, tmp_path_factory):
    out = tmp_path_factory.mktemp("mrac") / "local"
    p = run(env, ROOT, "campaign", "run", "mc-alpha-eta", "--controller", "examples.mrac:MRAC",
            "--out", str(out), *SMALL, "--json")
    return out, json.loads(p.stdout.strip().splitlines()[-1])


def test_the_example_runs_from_the_command_line(mrac_run):
    out, s = mrac_run
    m = json.loads((out / "manifest.json").read_text())
    assert m["spec"]["controller"] == "examples.mrac:MRAC"
    assert s["converged"] == 4                        # the MRAC regulates the MC1 draws
    cases = pd.read_parquet(out / "cases")
    assert set(cases["controller"]) == {"examples.mrac:MRAC"}


def test_worker_processes_run_it_bitwise(env, mrac_run, tmp_path):
    out, _ = mrac_run
    jl = tmp_path / "joblib"
    run(env, ROOT, "campaign", "run", "mc-alpha-eta", "--controller", "examples.mrac:MRAC",
        "--out", str(jl), *SMALL, "--chunk", "2", "--backend", "joblib", "--jobs", "2")
    a = pd.read_parquet(out / "cases").sort_values("case_id").reset_index(drop=True)
    b = pd.read_parquet(jl / "cases").sort_values("case_id").reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_an_installed_entry_point_may_be_named_by_a_spec(env, tmp_path):
    dist = tmp_path / "site" / "mrac_plugin-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mrac-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[sfrj.controllers]\nmrac = examples.mrac:MRAC\n")
    spec = tmp_path / "ep.toml"
    spec.write_text('name = "ep"\ncontroller = "mrac"\n')
    out = tmp_path / "out"
    run(env, tmp_path, "campaign", "run", str(spec), "--out", str(out), *SMALL,
        pythonpath=f"{tmp_path / 'site'}{os.pathsep}{ROOT}")
    assert json.loads((out / "manifest.json").read_text())["spec"]["controller"] == "mrac"


def test_a_spec_never_imports_code(env, mrac_run, tmp_path):
    (tmp_path / "evil.py").write_text(textwrap.dedent(f"""
        open({str(tmp_path / "IMPORTED")!r}, "w").write("imported")
        from examples.mrac import MRAC as X
    """))
    spec = tmp_path / "evil.toml"
    spec.write_text('name = "evil"\ncontroller = "evil:X"\n')
    p = run(env, tmp_path, "campaign", "run", str(spec), "--out", str(tmp_path / "o"), *SMALL,
            rc=2, pythonpath=str(ROOT))
    line = one_line(p)
    assert "controller='evil:X'" in line and "a spec never imports code" in line
    assert not (tmp_path / "IMPORTED").exists() and not (tmp_path / "o").exists()
    # resuming a campaign that names one: only with the user naming it again
    out, _ = mrac_run
    p = run(env, tmp_path, "campaign", "resume", str(out), "--no-progress", rc=2)
    assert "pass --controller examples.mrac:MRAC" in one_line(p)  # the flag that loads it
    run(env, ROOT, "campaign", "resume", str(out), "--controller", "examples.mrac:MRAC",
        "--no-progress")
    # named on the command line, the user's choice: imported
    p = run(env, tmp_path, "campaign", "run", "step", "--controller", "evil:X", "--out",
            str(tmp_path / "o2"), *SMALL, pythonpath=str(ROOT))
    assert (tmp_path / "IMPORTED").exists()


BAD = {
    "not_a_controller": ("X = 42", "UserController"),
    "vector_u": ("""
        import jax.numpy as jnp
        from examples import mrac
        from sfrj.control import Controller, UserController

        def act(consts, state, obs, v, cfg):
            u, s, out = mrac.act(consts, state, obs, v, cfg)
            return jnp.stack([u, u]), s, out

        X = UserController(mrac.Config(), Controller(mrac.init, mrac.observe, None, act))
        """, "a controller the loop can run"),
    "state_changes": ("""
        from examples import mrac
        from sfrj.control import Controller, UserController

        def act(consts, state, obs, v, cfg):
            u, s, out = mrac.act(consts, state, obs, v, cfg)
            return u, (s, s), out

        X = UserController(mrac.Config(), Controller(mrac.init, mrac.observe, None, act))
        """, "a controller the loop can run"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_a_bad_controller_is_refused_before_any_work(env, tmp_path, name):
    code, why = BAD[name]
    (tmp_path / f"bad_{name}.py").write_text(textwrap.dedent(code))
    p = run(env, tmp_path, "campaign", "run", "step", "--controller", f"bad_{name}:X",
            "--out", str(tmp_path / "o"), *SMALL, rc=2, pythonpath=str(ROOT))
    line = one_line(p)
    assert f"--controller='bad_{name}:X'" in line and why in line, line
    assert not (tmp_path / "o").exists()
