"""CLI bad input: exit 2, one line naming the field, and no results directory left behind."""

import json
import subprocess
import sys

import pytest
from conftest import main_rc

from campaigns.cli import main

BAD = [
    (["--set", "bogus=1"], "bogus"),
    (["--set", "steps=many"], "steps"),
    (["--set", "params.eta_c={dist='normal', mean=0.75, std=-0.05}"], "params.eta_c.std"),
    (["--set", "params.altitude_m=80000"], "params.altitude_m"),
    (["--set", "commands.values_N=[]"], "commands.values_N"),
    (["--cases", "0"], "cases"),
    (["--set", "convergence.window=5000"], "convergence.window"),
    (["--set", "convergence.tol=-1"], "convergence.tol"),
    (["--jobs", "0"], "--jobs"),
    (["--min-rate", "2"], "--min-rate"),
    (["--backend", "local", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
]


@pytest.mark.parametrize("extra, field", BAD)
def test_bad_spec_exit_2_names_field_and_writes_nothing(tmp_path, capsys, extra, field):
    out = tmp_path / "out"
    rc = main_rc(["campaign", "run", "step", "--out", str(out), *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert field in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_bad_spec_file_and_unknown_name(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('steps = 60\n[params.altitude_m]\ndist = "uniform"\nlo = 23e3\nhi = 8e4\n')
    assert main(["campaign", "run", str(spec), "--out", str(tmp_path / "o")]) == 2
    assert "params.altitude_m.hi" in capsys.readouterr().err
    assert main(["campaign", "run", "nope", "--out", str(tmp_path / "o")]) == 2
    assert "spec" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_real_exit_code_without_traceback(tmp_path):
    p = subprocess.run([sys.executable, "-m", "campaigns.cli", "campaign", "run", "step",
                        "--out", str(tmp_path / "o"), "--set", "sigma=1"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().startswith("sfrj: error: invalid sigma=")
    assert not (tmp_path / "o").exists()


def test_campaign_list(capsys):
    assert main(["campaign", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["campaigns"]
    assert [r["name"] for r in rows] == sorted([
        "step", "double-step", "sensitivity", "mc-alpha-eta", "mc-altitude-thrust",
        "mc-altitude-staircase", "full-burn", "climb-23-36", "mach-ramp", "actuator-lag",
        "fuel-lag", "sensor-noise", "faults", "grid-r1-r2"])
    desc = {r["name"]: r["description"] for r in rows}
    assert "40 altitudes" in desc["mc-altitude-thrust"] and "x 5" in desc["mc-altitude-thrust"]
    assert "staircase" in desc["mc-altitude-staircase"]
    assert main(["campaign", "list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 14 and all(line.split()[0] for line in lines)
