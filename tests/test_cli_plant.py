"""``sfrj plant`` / ``sfrj envelope``: JSON contract and bad input (exit 2, one line, no
traceback)."""

import json
import subprocess
import sys

import pytest

from campaigns.cli import main


def test_plant_json_keys(capsys):
    assert main(["plant", "--equilibrium", "cantera", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("thrust_N", "mdot_air_kg_s", "mdot_f_kg_s", "phi_G", "p_4_Pa", "p_t4_Pa", "T_2_K",
                "T_t4_K", "T_eq_K", "gamma_4", "R_4", "X_CO", "u_e_m_s", "u_0_m_s", "p_0_Pa",
                "T_0_K", "rho_0_kg_m3", "rdot_m_s"):
        assert key in res
    assert res["thrust_N"] == pytest.approx(103.1, rel=0.01)


def test_envelope_json(capsys):
    assert main(["envelope", "--altitude-km", "30", "--equilibrium", "cantera", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["thrust_min_N"] == pytest.approx(79.5, rel=0.01)
    assert res["thrust_max_N"] == pytest.approx(131.5, rel=0.01)


@pytest.mark.parametrize(
    "argv, field",
    [(["--r0-mm", "70"], "--r0-mm"), (["--r0-mm", "40"], "--r0-mm"),
     (["--altitude-km", "80"], "--altitude-km"), (["--altitude-km", "-1"], "--altitude-km"),
     (["--alpha=-4e-7"], "--alpha"), (["--eta-c", "-0.1"], "--eta-c"),
     (["--eta-c", "abc"], "--eta-c"), (["--alpha", "nan"], "--alpha"),
     (["--r3-mm", "80"], "--r3-mm"), (["--mach", "inf"], "--mach")],
)
def test_bad_input_exit_2(capsys, argv, field):
    assert main(["plant", "--equilibrium", "cantera", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and "allowed" in err[0]


def test_bad_input_subprocess_no_traceback():
    """The real console entry point: exit 2, one stderr line naming the field, no traceback."""
    p = subprocess.run([sys.executable, "-m", "campaigns.cli", "plant", "--alpha", "-1"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "--alpha" in lines[0] and "(0, 4.44e-06]" in lines[0]
    p = subprocess.run([sys.executable, "-m", "campaigns.cli", "envelope", "--altitude-km",
                        "80"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--altitude-km" in p.stderr and "[20, 40] km" in p.stderr
