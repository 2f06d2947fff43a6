"""The mechanism history plots of the adaptation study (campaigns/studies/mechanisms.py,
docs/studies.md §9): each mechanism's spec is the study's sweep at one magnitude, its draws are
the study's draws, the chosen draw follows the rule on the case table (recomputed here with
pandas), the plotted local slope is the scalar SciPy interpolant of sfrj.reference, and bad
input exits 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import main_rc

from campaigns import api
from campaigns import specs as specmod
from campaigns.studies.adaptation import EFFECTS, effect_spec
from campaigns.studies.mechanisms import MECHANISMS, mechanism_spec, run_mechanisms, true_slope
from sfrj import control
from sfrj.reference import reference_slope


def test_every_mechanism_is_one_cell_of_its_sweep():
    for e, m in MECHANISMS.items():
        assert e in EFFECTS and m["value"] in EFFECTS[e]["values"], e
        assert {m["loser"], m["winner"]} <= set(m["controllers"]), e
        s = specmod.resolve(mechanism_spec(e, draws=2, steps=100))
        assert specmod.n_cells(s) == len(m["controllers"]) and s["histories"] == "all", e


@pytest.fixture(scope="module")
def mech(tmp_path_factory):
    out = tmp_path_factory.mktemp("mech") / "m"
    s = run_mechanisms(out, effects=["effectiveness"], draws=3, steps=80, progress=False)
    return out, s


def test_chosen_draw_follows_the_rule(mech):
    out, s = mech
    info = s["effects"]["effectiveness"]
    c = api.load(out / "effectiveness")
    cases = c.cases
    assert len(cases) == 3 * len(MECHANISMS["effectiveness"]["controllers"])
    assert (cases["k_e"] == MECHANISMS["effectiveness"]["value"]).all()
    lo = cases[cases["controller"] == info["loser"]].set_index("draw")
    wi = cases[cases["controller"] == info["winner"]].set_index("draw")
    hits = [d for d in sorted(lo.index) if lo.at[d, "feasible"] and not lo.at[d, "converged"]
            and wi.at[d, "converged"]]
    wins = [d for d in sorted(wi.index) if wi.at[d, "feasible"] and wi.at[d, "converged"]]
    assert info["draw"] == (hits[0] if hits else wins[0] if wins else 0)
    assert info["loser_fails_here"] == bool(hits)
    chosen = cases[cases["draw"] == info["draw"]]
    for _, r in chosen.iterrows():
        assert info["outcome"][r["controller"]]["converged"] == bool(r["converged"])
    # the study's draw i is this campaign's draw i (common random numbers)
    study = specmod.resolve(effect_spec("effectiveness", ["pi"], draws=3, steps=80))
    from campaigns.sampling.cases import sample_cases

    st = sample_cases(study, range(3))  # cell 0, draws 0..2: every cell has these draws
    np.testing.assert_array_equal(st["alpha"].to_numpy(), lo.sort_index()["alpha"].to_numpy())
    assert json.loads((out / "mechanisms.json").read_text())["effects"]["effectiveness"][
        "draw"] == info["draw"]
    png = out / "figures" / "mechanism-effectiveness.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_true_slope_is_the_reference_interpolant(mech):
    """The vectorized interpolant against sfrj.reference.reference_slope point by point, the
    same SciPy interpolation of log(-s): round-off (1e-12 relative)."""
    out, _ = mech
    c = api.load(out / "effectiveness")
    case = c.cases.iloc[0]
    h = c.histories(case_ids=[int(case["case_id"])]).sort_values("k")
    s = true_slope(h, case, c.spec)
    cfg = control.PRESETS["pi-scheduled"]
    width = case["bound_hi_thrust_N"] - case["bound_lo_thrust_N"]
    want = 2.0 * case["k_e"] * reference_slope(case["altitude_m"], c.spec["mach"], cfg) / width
    np.testing.assert_allclose(s, want, rtol=1e-12)
    assert (s < 0).all()
    # a trajectory whose bounds follow it has no single normalization: no slope
    follow = {"effects": {"trajectory": "ramp", "bounds": "follow"}, "mach": 3.25}
    assert true_slope(h, case, follow) is None


def test_bad_mechanisms_input_exits_2(tmp_path, capsys):
    rc = main_rc(["study", "mechanisms", "--out", str(tmp_path / "o"), "--effects", "warp"])
    err = capsys.readouterr().err
    assert rc == 2 and "--effects" in err and len(err.strip().splitlines()) == 1
