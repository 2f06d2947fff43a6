"""The command line a user expects (issue 36 item 6): did-you-mean on an unknown name (a
controller, a campaign, a spec file, a spec key, a ``--set`` path, a command), every unknown key
of a spec at once, ``sfrj campaign show`` (the resolved spec, each value with its source) and
``sfrj campaign validate`` (a run's up-front checks, nothing simulated). All in process
(conftest's :func:`main_rc`); nothing here compiles or runs a campaign.
"""

from __future__ import annotations

import json
import tomllib

import pytest
from conftest import main_rc

from campaigns import specs as S
from campaigns.core import BadInput, UnknownKeys, did_you_mean


def _rc(capsys, *argv):
    rc = main_rc([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --- did you mean -----------------------------------------------------------------------------
def test_did_you_mean_is_the_closest_or_nothing():
    assert did_you_mean("stepz", ["seed", "steps", "cases"]) == " (did you mean 'steps'?)"
    assert did_you_mean("zzzz", ["seed", "steps"]) == ""
    assert did_you_mean(3, ["steps"]) == ""


@pytest.mark.parametrize(("argv", "hint"), [
    (["campaign", "run", "step", "--controller", "dmca"], "'dmac'"),        # argparse's choices
    (["campaign", "run", "mc-alpha-ete"], "'mc-alpha-eta'"),                  # a built-in name
    (["campaign", "run", "step", "--set", "stepz=10"], "'steps'"),            # a --set path
    (["campaign", "run", "step", "--set", "params.alpah=4e-7"], "'params.alpha'"),
    (["campaign", "run", "step", "--set", "effects.actautor=true"], "'effects.actuator'"),
    (["campaign", "show", "step", "--set", "controller=dmca"], "'dmac'"),     # the spec's check
    (["campaign", "rnu", "step"], "'run'"),                                   # a command
])
def test_an_unknown_name_ends_with_the_closest(capsys, argv, hint):
    rc, out, err = _rc(capsys, *argv)
    assert rc == 2
    assert _one_line(err).endswith(f"(did you mean {hint}?)"), err


def test_a_spec_file_with_typos(capsys, tmp_path):
    spec = tmp_path / "typo.toml"
    spec.write_text('controller = "dmca"\n')
    rc, _, err = _rc(capsys, "campaign", "validate", spec)
    assert rc == 2 and _one_line(err).endswith("(did you mean 'dmac'?)")
    # a missing spec file: the closest .toml beside it
    rc, _, err = _rc(capsys, "campaign", "show", tmp_path / "typi.toml")
    assert rc == 2 and _one_line(err).endswith(f"(did you mean '{tmp_path / 'typo.toml'}'?)")


def test_one_unknown_key_reads_as_before_with_its_suggestion():
    with pytest.raises(BadInput) as e:
        S.resolve({"name": "x", "stepz": 10})
    assert e.value.field == "stepz" and e.value.value == 10
    assert e.value.allowed.startswith("one of the keys cases, chunk")
    assert str(e.value).endswith("(did you mean 'steps'?)")


def test_every_unknown_key_at_once(capsys, tmp_path):
    raw = {"name": "x", "stepz": 10, "params": {"alpah": 4e-7, "eta": 0.7},
           "effects": {"actautor": True}, "nonsense_key_qq": 1}
    with pytest.raises(UnknownKeys) as e:
        S.resolve(raw)
    keys = [k for k, _, _ in e.value.keys]
    assert sorted(keys) == ["effects.actautor", "nonsense_key_qq", "params.alpah", "params.eta",
                            "stepz"]
    assert e.value.field == ", ".join(keys)
    text = str(e.value)
    for hint in ("stepz=10 (did you mean 'steps'?)", "(did you mean 'params.alpha'?)",
                 "(did you mean 'params.eta_c'?)", "(did you mean 'effects.actuator'?)",
                 "nonsense_key_qq=1 (allowed there: cases, chunk"):
        assert hint in text, text
    # the CLI: one line, exit 2
    spec = tmp_path / "typos.toml"
    spec.write_text("stepz = 10\n[params]\nalpah = 4e-7\n")
    rc, _, err = _rc(capsys, "campaign", "validate", spec)
    line = _one_line(err)
    assert rc == 2 and line.startswith("sfrj: error: unknown keys ")
    assert "params.alpah" in line and "stepz" in line


def test_other_errors_keep_the_first():
    with pytest.raises(BadInput) as e:
        S.resolve({"name": "x", "steps": 0, "dt_s": 11.0})
    assert not isinstance(e.value, UnknownKeys) and e.value.field == "steps"


# --- campaign show ----------------------------------------------------------------------------
def test_show_annotates_each_value_with_its_source(capsys, tmp_path):
    spec = tmp_path / "mine.toml"
    spec.write_text('steps = 200\ncontroller = "pi"\n[params]\nalpha = 4.5e-7\n'
                    '[convergence]\nwindow = 20\n')
    rc, out, _ = _rc(capsys, "campaign", "show", spec, "--set", "seed=7",
                     "--set", "params.eta_c.dist=normal", "--set", "params.eta_c.mean=0.75",
                     "--set", "params.eta_c.std=0.01", "--json")
    assert rc == 0
    got = json.loads(out.strip().splitlines()[-1])
    assert got["steps"] == {"value": 200, "source": "file"}
    assert got["seed"] == {"value": 7, "source": "--set"}
    assert got["dt_s"] == {"value": 0.05, "source": "default"}
    assert got["params.alpha.value"] == {"value": 4.5e-7, "source": "file"}
    assert got["params.eta_c.std"] == {"value": 0.01, "source": "--set"}
    assert got["convergence.tol"]["source"] == "default"
    assert got["convergence.window"]["source"] == "file"
    resolved = S.leaves(S.load(str(spec), {"seed": 7, "params.eta_c": {
        "dist": "normal", "mean": 0.75, "std": 0.01}}).as_dict())
    assert {k: v["value"] for k, v in got.items()} == resolved


def test_show_prints_toml_that_reads_back_bit_for_bit(capsys):
    rc, out, _ = _rc(capsys, "campaign", "show", "faults", "--set", "params.alpha.std=1.234567890123e-08")
    assert rc == 0
    lines = out.splitlines()
    assert any(line.startswith("steps = 1000") and line.endswith("# built-in") for line in lines)
    assert any(line.startswith("seed = 0") and line.endswith("# default") for line in lines)
    assert any(line.startswith("params.alpha.std = 1.234567890123e-08")
               and line.endswith("# --set") for line in lines)
    spec = S.load("faults", {"params.alpha.std": 1.234567890123e-08})
    assert tomllib.loads(out) == spec.as_dict()        # every value, every digit


def test_show_of_a_grid_names_its_source(capsys):
    rc, out, _ = _rc(capsys, "campaign", "show", "grid-r1-r2", "--set", "grid.draws=3", "--json")
    got = json.loads(out.strip().splitlines()[-1])
    assert rc == 0 and got["grid.draws"] == {"value": 3, "source": "--set"}
    assert got["grid.axes"]["source"] == "built-in"


# --- campaign validate ------------------------------------------------------------------------
def test_validate_says_ok_and_writes_nothing(capsys, tmp_path):
    out_dir = tmp_path / "out"
    rc, out, _ = _rc(capsys, "campaign", "validate", "mc-alpha-eta", "--cases", "30",
                     "--out", out_dir)
    assert rc == 0 and out.startswith("ok: mc-alpha-eta, 30 cases x 1000 steps, 1 chunk of 30")
    assert not out_dir.exists()
    rc, out, _ = _rc(capsys, "campaign", "validate", "step", "--json", "--out", out_dir)
    s = json.loads(out.strip().splitlines()[-1])
    assert rc == 0 and s["ok"] and s["campaign"] == "step" and s["cases"] == 1
    assert s["n_chunks"] == 1 and s["output_bytes"] > 0


def test_validate_refuses_what_a_run_would(capsys, tmp_path):
    # too much output for the disk (the run's check_disk): exit 2, one line
    rc, _, err = _rc(capsys, "campaign", "validate", "step", "--cases", "100000000000",
                     "--out", tmp_path / "o")
    line = _one_line(err)
    assert rc == 2 and ("invalid histories='all'" in line or "invalid cases=" in line), line
    # a draw outside its range (the run's check_draws)
    rc, _, err = _rc(capsys, "campaign", "validate", "step", "--cases", "2000",
                     "--set", "params.eta_c.dist=normal", "--set", "params.eta_c.mean=0.75",
                     "--set", "params.eta_c.std=0.5", "--out", tmp_path / "o")
    assert rc == 2 and "params.eta_c" in _one_line(err)
    assert not (tmp_path / "o").exists()
