"""Plant effects in campaigns (docs/dynamics.md): the ``[effects]`` spec section, its validation
(exit 2 naming the field and its range), sampling, the engine's columns, statuses and resume.

The effect models themselves are tested against independent computations in
tests/test_effects.py; here the campaign layer around them."""

import json

import numpy as np
import pandas as pd
import pytest

from campaigns import sampling
from campaigns import specs as S
from campaigns.cli import main
from campaigns.core.errors import BadInput
from campaigns.execution import engine

#: spec hashes of the paper's built-ins before the effects existed (commit 179d741): a spec
#: without [effects] must resolve, hash and therefore resume exactly as before
#: (mc-altitude-thrust is left out: issue "Paper fidelity" changed it on purpose to the paper's
#: layout)
OLD_HASHES = {"step": "5afc289f8eeb", "double-step": "0a294d9e4f7a",
              "sensitivity": "2f9f68b37521", "mc-alpha-eta": "428e3c56add0",
              "full-burn": "a0af09c9c0c5"}
EFFECT_BUILTINS = ("climb-23-36", "mach-ramp", "actuator-lag", "fuel-lag", "sensor-noise",
                   "faults")


def test_specs_without_effects_resolve_and_hash_as_before():
    for name, h in OLD_HASHES.items():
        # issue "Performance: time to first result" let mc-alpha-eta choose its chunk (it set
        # 50): with that one field back, nothing else of the spec moved
        spec = S.load(name, {"chunk": 50} if name == "mc-alpha-eta" else None)
        assert "effects" not in spec
        assert S.spec_hash(spec)[:12] == h
        assert set(spec["params"]) == set(S.PARAMS)  # no effect magnitude sneaks in


def test_effect_builtins_resolve_with_their_magnitudes():
    for name in EFFECT_BUILTINS:
        spec = S.load(name)
        assert spec["description"], name
        assert S.resolve(spec) == spec
        active = S.active_effect_params(spec)
        assert active and set(active) <= set(spec["params"]), name
        json.dumps(spec.as_dict())
    assert S.load("actuator-lag")["params"]["k_e"] == {"dist": "uniform", "lo": 0.5, "hi": 1.5}
    assert S.active_effect_params(S.load("climb-23-36")) == ["altitude_end_m", "mach_end"]
    assert S.active_effect_params(S.load("faults"))[-3:] == ["fault_step", "fault_ke",
                                                            "fault_throat"]


@pytest.mark.parametrize("override, field", [
    ({"effects.trajectory": "spiral"}, "effects.trajectory"),
    ({"effects.bounds": "moving"}, "effects.bounds"),
    ({"effects.knots": 1}, "effects.knots"),
    ({"effects.actuator_delay_steps": -1}, "effects.actuator_delay_steps"),
    ({"effects.sensor_delay_steps": [0, 1]}, "effects.sensor_delay_steps"),
    ({"effects.faults": ["meteor"]}, "effects.faults[0]"),
    ({"effects.bogus": True}, "effects.bogus"),
    ({"effects.actuator": "yes"}, "effects.actuator"),
    ({"effects.actuator": True, "params.tau_a_s": -0.1}, "params.tau_a_s"),
    ({"effects.actuator": True, "params.k_e": 0.0}, "params.k_e"),
    ({"effects.fuel_lag": True, "params.beta": 1.5}, "params.beta"),
    ({"effects.sensors": True, "params.noise_thrust": 0.9}, "params.noise_thrust"),
    ({"params.tau_a_s": 0.1}, "params.tau_a_s"),  # without effects.actuator
    ({"effects.trajectory": "table"}, "effects.trajectory_table"),
    ({"effects.trajectory": "table", "effects.trajectory_table": [[1.0, 30000.0, 3.25]]},
     "effects.trajectory_table[0].t_s"),
    ({"effects.trajectory": "table",
      "effects.trajectory_table": [[0.0, 30000.0, 3.25], [1.0, 50000.0, 3.25]]},
     "effects.trajectory_table[1].altitude_m"),
    ({"effects.trajectory": "ramp", "params.mach_end": 2.0}, "params.mach_end"),
    ({"commands": {"rule": "reachable-fraction", "fractions": [1.2]}}, "commands.fractions[0]"),
])
def test_bad_effect_specs_name_the_field(override, field):
    with pytest.raises(BadInput) as e:
        S.load("mc-alpha-eta", override)
    assert e.value.field == field


def test_bad_effect_value_is_exit_2_one_line(tmp_path, capsys):
    rc = main(["campaign", "run", "actuator-lag", "--set", "params.k_e=-1", "--out",
               str(tmp_path / "x")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "params.k_e" in err[0] and "(0, 10]" in err[0]


def test_effect_magnitudes_are_drawn_per_case_and_recorded():
    spec = S.load("actuator-lag", {"cases": 6})
    a = sampling.sample_cases(spec, range(6))
    b = sampling.sample_cases(spec, [4, 5])
    for col in ("tau_a_s", "rate_mm_s", "k_e"):
        assert col in a
        assert 0.5 <= a["k_e"].min() and a["k_e"].max() <= 1.5
        np.testing.assert_array_equal(a[col].to_numpy()[4:], b[col].to_numpy())  # (seed, id)
    assert a["k_e"].nunique() == 6
    assert tuple(spec.engine_columns)[-3:] == ("tau_a_s", "rate_mm_s", "k_e")
    # a spec without effects samples exactly the old columns
    plain = sampling.sample_cases(S.load("mc-alpha-eta", {"cases": 3}), range(3))
    assert tuple(plain.columns) == S.ENGINE_COLUMNS


def test_ramp_profiles_and_fraction_commands(table):
    spec = S.load("climb-23-36", {"cases": 2, "steps": 100})
    cases = sampling.sample_cases(spec, range(2))
    alt, mach = engine.profiles(spec, cases)
    assert alt.shape == (2, 100) and alt[0, 0] == 23000.0 and alt[0, -1] == 36000.0
    np.testing.assert_allclose(np.diff(alt[0]), 13000.0 / 99)
    assert np.all(mach == 3.25)
    cmd = engine.fraction_commands(spec, cases, table)
    lo, hi = engine.reachable_range(np.array([23000.0, 36000.0]), equilibrium=table,
                                    duration_s=100 * 0.05)
    # at the knots the command is exactly 40 % of the nominal reachable range there
    np.testing.assert_allclose(cmd[0, [0, -1]], lo + 0.4 * (hi - lo), rtol=1e-12)
    assert cmd[0, 0] > 2 * cmd[0, -1]  # the range shrinks with the climb


def test_reachable_range_is_kept_per_exact_input(table, monkeypatch):
    """engine.reachable_range keeps its results per exact input (a grid's batches ask again and
    again for the same draws): a repeat returns what the first call computed, bitwise and as
    copies, without computing; another duration, Mach array or model object computes afresh.
    Slow twin: the memo emptied, the same inputs computed again give the same bits."""
    from surrogate.table import default_table_path, load_table

    calls = []
    inner = engine._feasible_range
    monkeypatch.setattr(engine, "_feasible_range", lambda *a: calls.append(1) or inner(*a))
    monkeypatch.setattr(engine, "_REACH_MEMO", type(engine._REACH_MEMO)())
    h = np.array([24000.0, 30000.0, 34500.0])
    lo, hi = engine.reachable_range(h, equilibrium=table, duration_s=5.0)
    lo2, hi2 = engine.reachable_range(h.copy(), equilibrium=table, duration_s=5.0)
    assert len(calls) == 1
    np.testing.assert_array_equal(lo2, lo)
    np.testing.assert_array_equal(hi2, hi)
    lo2[:] = 0.0  # a copy: the kept result is untouched
    np.testing.assert_array_equal(engine.reachable_range(h, equilibrium=table,
                                                         duration_s=5.0)[0], lo)
    engine.reachable_range(h, equilibrium=table, duration_s=6.0)
    engine.reachable_range(h, mach=np.full(3, 3.25), equilibrium=table, duration_s=5.0)
    other = load_table(default_table_path())  # the same file, another model object
    lo3, hi3 = engine.reachable_range(h, equilibrium=other, duration_s=5.0)
    assert len(calls) == 4
    np.testing.assert_array_equal(lo3, lo)  # the same table computes the same bits
    engine._REACH_MEMO.clear()
    lo4, hi4 = engine.reachable_range(h, equilibrium=table, duration_s=5.0)
    assert len(calls) == 5
    np.testing.assert_array_equal(lo4, lo)
    np.testing.assert_array_equal(hi4, hi)


def test_effect_campaigns_run_end_to_end(tmp_path):
    """Each effect's built-in at a small size: its columns in the case table and histories, the
    manifest's spec, and (mach-ramp down to M 2.5 with the cowl opened) an unstart status."""
    from campaigns.api import load, run

    for name in EFFECT_BUILTINS:
        over = {"cases": 4, "chunk": 4, "steps": 120}
        if name == "fuel-lag":
            over["commands.segment_steps"] = [60, 60]
        if name == "faults":  # inside the 120 steps (U(300, 600) would never fault: refused)
            over.update({"params.fault_step.lo": 30.0, "params.fault_step.hi": 90.0})
        out = tmp_path / name
        run(name, out=out, progress=False, **over)
        c = load(out)
        assert len(c.cases) == 4 and c.cases["unstart_steps"].notna().all(), name
        assert json.loads((out / "manifest.json").read_text())["spec"]["effects"], name
        h = c.histories(case_ids=[0])
        assert {"inlet_margin", "unstart"} <= set(h.columns), name
    h = load(tmp_path / "climb-23-36").histories(case_ids=[1])
    assert h["altitude_m"].iloc[0] == 23000.0 and h["altitude_m"].iloc[-1] == 36000.0
    assert "r_0_cmd_m" in load(tmp_path / "actuator-lag").histories(case_ids=[0])
    assert "thrust_meas_N" in load(tmp_path / "sensor-noise").histories(case_ids=[0])
    assert "rdot_e_m_s" in load(tmp_path / "fuel-lag").histories(case_ids=[0])
    # an inlet pushed past its margin: the cowl driven wide open (a command at the top of the
    # range) down to Mach 2.5 (same compiled program as the mach-ramp run above)
    out = tmp_path / "unstart"
    run("mach-ramp", out=out, progress=False, cases=4, chunk=4, steps=120,
        **{"params.mach_end": 2.5, "commands.fractions": [1.0]})
    cases = load(out).cases
    assert (cases["unstart_steps"] > 0).any()
    assert set(cases.loc[cases["unstart_steps"] > 0, "status"]) == {"unstart"}
    assert not cases.loc[cases["status"] == "unstart", "converged"].any()


def test_unstart_status_takes_precedence_over_convergence():
    from campaigns.results.analysis import analyze_case

    t = np.full(100, 100.0)
    ok = analyze_case(t, t, [100], tol=0.01, window=50)
    bad = analyze_case(t, t, [100], tol=0.01, window=50, unstart_steps=3)
    assert ok["status"] == "converged" and bad["status"] == "unstart" and not bad["converged"]
    assert isinstance(pd.DataFrame([bad]), pd.DataFrame)
