"""Start-up (issue 17): ``sfrj --help`` and ``sfrj campaign list`` import no heavy library, and
the lazy pieces that make it so (stub groups, TOML-only list, lazy choices) say what the full
modules say. Each import check runs in a fresh interpreter, where ``sys.modules`` is the truth."""

import json
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: what neither command may import
HEAVY = {"jax", "jaxlib", "sfrj", "numpy", "scipy", "pandas", "pyarrow", "duckdb", "dask",
         "distributed", "matplotlib", "cantera", "surrogate", "joblib", "tqdm"}


def _modules_after(argv: list[str]) -> tuple[set[str], str]:
    probe = ("import sys, json, io, contextlib\n"
             "from campaigns.cli import main\n"
             "out = io.StringIO()\n"
             "with contextlib.redirect_stdout(out):\n"
             "    try:\n"
             f"        rc = main({argv!r})\n"
             "    except SystemExit as e:\n"
             "        rc = e.code\n"
             "print(json.dumps([rc, sorted({m.split('.')[0] for m in sys.modules}), "
             "out.getvalue()]))")
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT,
                       check=True)
    rc, mods, out = json.loads(p.stdout.strip().splitlines()[-1])
    assert rc == 0, p.stderr
    return set(mods), out


@pytest.mark.parametrize("argv", [["--help"], ["campaign", "list"],
                                  ["campaign", "list", "--json"], ["campaign", "--help"],
                                  ["--version"]])
def test_start_up_imports_nothing_heavy(argv):
    mods, out = _modules_after(argv)
    assert not mods & HEAVY, f"sfrj {' '.join(argv)} imported {sorted(mods & HEAVY)}"
    assert out  # it did print


def test_import_campaigns_is_jax_free_until_used():
    p = subprocess.run([sys.executable, "-c", "import sys, campaigns\n"
                        "a = 'jax' in sys.modules\n"
                        "from campaigns.api import load, run\n"
                        "print(a, campaigns.run is run and campaigns.load is load)"],
                       capture_output=True, text=True, cwd=ROOT, check=True)
    assert p.stdout.split() == ["False", "True"]


def test_stub_groups_match_the_modules():
    """``sfrj --help`` lists each group from ``HELP`` without importing it: the same commands
    and one-line help as the modules register."""
    from campaigns import cli

    def commands(parser):
        sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
        return {a.dest: a.help for a in sub._choices_actions}

    full = commands(cli.build_parser())
    assert full == {c: h for g in cli.HELP.values() for c, h in g.items()}
    assert commands(cli.build_parser(["--help"])) == full
    # a command line names one group: that group registered in full, its func set
    args = cli.build_parser(["campaign", "list"]).parse_args(["campaign", "list"])
    assert args.func.__module__ == "campaigns.cli.campaign"


def test_list_rows_are_the_resolved_specs():
    from campaigns import specs as S
    from campaigns.cli.campaign import _LIST_DEFAULTS, _builtin_rows

    rows = _builtin_rows()
    assert [r["name"] for r in rows] == S.builtin_names()
    for r in rows:
        s = S.load(r["name"])
        assert r == {"name": r["name"], "cases": s["cases"], "steps": s["steps"],
                     "description": s["description"]}
    assert all(S.ResolvedSpec.model_fields[k].default == v for k, v in _LIST_DEFAULTS.items())


def test_lazy_choices_are_the_modules_names():
    from campaigns import specs as S
    from campaigns.cli import build_parser
    from campaigns.execution import runner

    p = build_parser(["campaign", "run"])
    run = p._subparsers._group_actions[0].choices["campaign"]._subparsers._group_actions[0]
    acts = {a.dest: a for a in run.choices["run"]._actions}
    assert tuple(acts["controller"].choices) == S.CONTROLLERS
    assert tuple(acts["backend"].choices) == runner.BACKENDS
    assert tuple(acts["equilibrium"].choices) == S.EQUILIBRIA
    assert tuple(acts["histories"].choices) == S.HISTORIES
    assert "pi" in acts["controller"].choices and "bogus" not in acts["controller"].choices
